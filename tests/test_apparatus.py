"""The simulated rig driven by the control loop: admittance, safety trips, determinism."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from hapticlab.apparatus.admittance import step_response
from hapticlab.apparatus.exercise import ReachingExercise
from hapticlab.apparatus.manipulandum import RECORD_CHANNELS, Mode, manipulandum_from_rig
from hapticlab.control.loop import ControlLoop
from hapticlab.rig import Rig
from hapticlab.session.recorder import MemorySink, SampleRecorder

ROOT = Path(__file__).resolve().parents[1]
SIMULATED = ROOT / "devices" / "simulated.yaml"


def make_rig(tmp_path: Path, *, rate_hz: float = 4000, **simulation) -> Rig:
    """The simulated rig with ``simulation`` fields and the loop rate overridden."""
    spec = yaml.safe_load(SIMULATED.read_text())
    spec["rate_hz"] = rate_hz
    spec["simulation"].update(simulation)
    path = tmp_path / "rig.yaml"
    path.write_text(yaml.safe_dump(spec))
    return Rig.load(path)


class Bench:
    """A brought-up rig, its manipulandum, an in-memory recorder and a loop."""

    def __init__(self, rig: Rig) -> None:
        self.rig = rig
        rig.bring_up()
        self.sink = MemorySink()
        self.recorder = SampleRecorder(self.sink, RECORD_CHANNELS, chunk_samples=1024)
        self.m = manipulandum_from_rig(rig, self.recorder)
        self.world = rig.world
        self.loop = ControlLoop(rig.clock, rig.spec.rate_hz)
        self.cycles = 0  # cycle numbers continue across runs
        self.m.tare()

    def run(self, duration_s: float, hook=None):
        def step(k, t):
            self.m.step(self.cycles + k, t)
            if hook is not None:
                hook(self.cycles + k, t)
            return True

        timing = self.loop.run(step, duration_s=duration_s)
        self.cycles += timing.cycles
        return timing

    def data(self) -> dict[str, np.ndarray]:
        self.recorder.close()
        return self.sink.data()

    def close(self) -> None:
        self.rig.shutdown()


@pytest.fixture
def free_handle(tmp_path):
    bench = Bench(make_rig(tmp_path, participant="none"))
    yield bench
    bench.close()


def test_force_step_renders_the_admittance_within_one_percent(free_handle):
    """A force step on the free handle: (M_adm + M_handle) xdd + D_adm xd = F (eq 25-26)."""
    b = free_handle
    b.m.enable()
    b.run(0.1)
    b.m.start_admittance()
    x0 = b.m.x.copy()
    F = np.array([1.5, 2.0])  # moves the handle 6 and 7 cm in 1 s
    b.world.set_external_force(F)
    t_on = b.rig.clock.now()
    b.run(1.0)
    d = b.data()
    after = d["t"] >= t_on
    t = d["t"][after] - t_on
    M = b.m.M_adm[0, 0] + b.m.M_handle[0, 0]
    D = b.m.D_adm[0, 0]
    for axis in range(2):
        x_ref, v_ref = step_response(M, D, F[axis], t)
        dx = d["x"][after, axis] - x0[axis]
        assert np.max(np.abs(dx - x_ref)) < 0.01 * np.max(np.abs(x_ref))
        assert np.max(np.abs(d["v"][after, axis] - v_ref)) < 0.01 * np.max(np.abs(v_ref))


def run_until_stopped(b: Bench, hook, max_s: float = 2.0):
    b.m.enable()
    b.run(0.05)
    b.m.start_admittance()
    b.run(max_s, hook)
    return b.data()


def assert_safe_stop(b: Bench, d: dict, code: str):
    trip = b.m.trip
    assert trip is not None and trip.code == code, trip
    assert b.m.mode is Mode.STOPPED
    assert all(not s.enabled for s in b.rig.stages)
    # every cycle was recorded, before and after the trip
    assert d["t"].size == b.m.cycle + 1
    assert np.all(np.diff(d["t"]) > 0)
    tripped = np.flatnonzero(d["mode"] == Mode.TRIPPED)
    # the cycle that tripped (or, for a stop asked between cycles, the next one)
    period = 1.0 / b.rig.spec.rate_hz
    assert tripped.size > 0 and trip.time - 1e-9 <= d["t"][tripped[0]] <= trip.time + 1.5 * period
    # the stages held the position of the trip, then were disabled
    hold = d["x_cmd"][tripped]
    assert np.allclose(hold, hold[0])
    assert np.all(d["mode"][tripped[-1] + 1 :] == Mode.STOPPED)


@pytest.mark.parametrize(
    ("code", "force"),
    [("workspace", [0.0, 8.0]), ("speed", [0.0, 30.0]), ("force", [0.0, 150.0])],
)
def test_limit_trips_stop_motion_and_keep_the_data(free_handle, code, force):
    b = free_handle
    d = run_until_stopped(b, lambda k, t: b.world.set_external_force(np.array(force)))
    assert_safe_stop(b, d, code)


def test_stale_sensor_trips(free_handle):
    b = free_handle
    sensor = b.rig.force_sensor.backend
    d = run_until_stopped(b, lambda k, t: sensor.inject_stale() if t > 0.3 else None)
    assert_safe_stop(b, d, "stale_sensor")
    assert b.m.trip.time == pytest.approx(0.3 + b.rig.spec.safety.stale_after_s, abs=2e-3)


def test_stage_fault_trips_and_the_other_stage_holds(free_handle):
    b = free_handle
    d = run_until_stopped(
        b, lambda k, t: b.world.inject_stage_fault(1, "following error") if t > 0.3 else None
    )
    assert_safe_stop(b, d, "stage_fault")
    assert "following error" in b.m.trip.message


def test_operator_stop(free_handle):
    b = free_handle
    d = run_until_stopped(b, lambda k, t: b.m.emergency_stop() if k == 1000 else None, 1.0)
    assert_safe_stop(b, d, "operator")


def test_refusals_before_motion(free_handle):
    b = free_handle
    with pytest.raises(RuntimeError, match="disabled"):
        b.m.start_admittance()
    b.m.enable()
    with pytest.raises(ValueError, match="workspace"):
        b.m.follow_path(np.full((10, 2), 0.3), np.zeros((10, 2)))
    with pytest.raises(ValueError, match="speed limit"):
        b.m.follow_path(np.zeros((10, 2)), np.full((10, 2), 0.3))
    with pytest.raises(ValueError, match="force limit"):
        b.m.arm_perturbation(np.full((10, 2), 200.0))
    b.data()


def scenario(tmp_path: Path, seed: int, duration_s: float = 60.0):
    """``duration_s`` of reaching with the linear arm at 1 kHz on the simulated clock."""
    b = Bench(make_rig(tmp_path, rate_hz=1000, seed=seed))
    try:
        b.m.enable()
        shoulder = np.asarray(b.rig.spec.apparatus.shoulder_fallback)
        ex = ReachingExercise(
            b.m,
            start=shoulder + [0.0, 0.30],
            goal=shoulder + [0.0, 0.55],
            trigger_x2=shoulder[1] + 0.40,
            participant=b.world.participant,
            duration_s=duration_s,
        )
        wall = time.perf_counter()
        timing = b.loop.run(ex)
        wall = time.perf_counter() - wall
        return b.data(), ex.log, timing, wall
    finally:
        b.close()


def test_simulated_clock_scenario_is_fast_and_reproducible(tmp_path):
    # 30 s: five reaches (one every 5.5 s: 2.5 s of reach and dwell, the move back, 0.5 s
    # of wait), every second one perturbed; twice, for the reproducibility
    d1, log1, timing, wall = scenario(tmp_path, seed=3, duration_s=30.0)
    assert timing.duration_s == pytest.approx(30.0, abs=0.01)
    # its speed against real time is a wall-time figure that a busy machine changes:
    # benchmarks/loop.py measures it; here only what the simulated clock guarantees
    assert log1.trip is None
    assert len(log1.reach_starts) >= 5 and len(log1.onsets) >= 3
    goal_x2 = -0.45 + 0.55
    assert abs(d1["x"][:, 1].max() - goal_x2) < 0.02  # the participant reached the goal
    d2, log2, _, _ = scenario(tmp_path, seed=3, duration_s=30.0)
    for name in d1:
        np.testing.assert_array_equal(d1[name], d2[name])
    assert log1.onsets == log2.onsets


def test_admittance_holds_during_a_perturbation(tmp_path):
    """Eq 25 is what the analysis uses: during a 40 N perturbation of the held arm the
    motion must obey M_adm xdd + D_adm xd = f_sensor + u_pert to a fraction of a newton
    (the arm's own variational force is a few newtons)."""
    from scipy.signal import savgol_filter

    from hapticlab.perturbation import direction, force_profile

    b = Bench(make_rig(tmp_path))
    try:
        b.m.enable()
        b.run(0.2)
        b.m.start_admittance()
        b.world.participant.hold(b.m.x.copy())
        b.run(0.3)
        k0 = b.cycles
        u, _ = force_profile(0.070, 4000, 5.0, 20.0)
        b.m.arm_perturbation(40.0 * u[:, None] * direction(np.pi / 3))
        b.run(0.5)
        d = b.data()
    finally:
        b.close()
    fs, w = 4000, 101
    xd = savgol_filter(d["x"], w, 5, deriv=1, delta=1 / fs, axis=0)
    xdd = savgol_filter(d["x"], w, 5, deriv=2, delta=1 / fs, axis=0)
    f = savgol_filter(d["wrench"][:, :2], w, 5, axis=0)
    u_pert = savgol_filter(d["u_pert"], w, 5, axis=0)
    error = (u_pert + f - xdd @ b.m.M_adm.T - xd @ b.m.D_adm.T)[k0 : k0 + 460]  # 115 ms
    assert np.sqrt((error**2).mean(axis=0)).max() < 0.4  # N (0.11-0.17 N measured)


def test_lead_ramp_is_the_first_order_hold_of_the_admittance():
    """AdmittanceModel.lead_ramp (D38): the state a lead ahead with a ramp force, as an
    ODE solver integrates it; with no rate it is the held-force lead."""
    from scipy.integrate import solve_ivp

    from hapticlab.apparatus.admittance import AdmittanceModel

    M, D = np.diag([5.0, 4.0]), np.diag([20.0, 15.0])
    model = AdmittanceModel(M, D, 1e-3, 1.5e-3)
    model.state[:] = [0.01, -0.02, 0.1, 0.05]
    f0, rate = np.array([2.0, -1.0]), np.array([300.0, 100.0])

    def rhs(t, y):
        return np.concatenate([y[2:], np.linalg.solve(M, f0 + rate * t - D @ y[2:])])

    exact = solve_ivp(rhs, (0.0, 1.5e-3), model.state.copy(), rtol=1e-12, atol=1e-15).y[:, -1]
    np.testing.assert_allclose(model.lead_ramp(f0, rate), exact, rtol=0, atol=1e-12)
    np.testing.assert_allclose(model.lead_ramp(f0, np.zeros(2)), model.lead(f0), atol=1e-15)
