"""A real-time clock's late cycles: the simulated world on the cycle grid (D32) and the
bumpless admittance restart after a stall (D35), on a scripted clock."""

from __future__ import annotations

import contextlib

import numpy as np
import pytest
import yaml

from hapticlab.apparatus import manipulandum
from hapticlab.apparatus.exercise import ReachingExercise
from hapticlab.apparatus.manipulandum import (
    RECORD_CHANNELS,
    Mode,
    manipulandum_from_rig,
)
from hapticlab.clock import GridClock
from hapticlab.control.loop import ControlLoop
from hapticlab.rig import DEFAULT_RIG, Rig
from hapticlab.session.recorder import MemorySink, SampleRecorder


class ScriptedRealTimeClock:
    """A real-time clock (``simulated = False``) whose every wake-up is 1 us late, and
    ``stalls[n]`` s late at the n-th sleep."""

    simulated = False

    def __init__(self, stalls: dict[int, float] | None = None) -> None:
        self.t = 0.000_123_4  # off every grid, as a wall clock is
        self.cycle_time = None
        self.stalls = stalls or {}
        self.sleeps = 0

    def now(self) -> float:
        return self.t

    def publish_cycle(self, t) -> None:
        self.cycle_time = t

    def sleep_until(self, t: float) -> None:
        self.sleeps += 1
        self.t = max(self.t + 1e-7, t + self.stalls.get(self.sleeps, 1e-6))

    def sleep(self, duration: float) -> None:
        self.sleep_until(self.t + duration)


def test_grid_clock_gives_the_running_cycle_on_the_physics_grid():
    clock = ScriptedRealTimeClock()
    grid = GridClock(clock, 1000.0, quantum_s=2.5e-4)
    clock.t = 1.000_37
    assert grid.now() == pytest.approx(1.00025)  # no loop: the wall time, rounded
    clock.publish_cycle(1.000_123)
    clock.t = 1.003  # however late the cycle is
    assert grid.now() == pytest.approx(1.0)
    clock.publish_cycle(None)
    assert grid.now() == pytest.approx(1.003)


@contextlib.contextmanager
def scripted_rig(clock):
    """The default rig at 1 kHz on ``clock``, brought up, with an enabled manipulandum."""
    spec = yaml.safe_load(DEFAULT_RIG.read_text())
    spec.update(clock="realtime", rate_hz=1000)
    spec["devices"]["force"]["options"]["rate_hz"] = 1000
    with Rig.from_text(yaml.safe_dump(spec), "rig.yaml", clock=clock) as rig:
        rig.bring_up()
        sink = MemorySink()
        recorder = SampleRecorder(sink, RECORD_CHANNELS)
        m = manipulandum_from_rig(rig, recorder)
        m.enable()
        yield rig, m, recorder, sink


def reach_with(stalls: dict[int, float], restart: bool = True, monkeypatch=None):
    clock = ScriptedRealTimeClock(stalls)
    if not restart:
        monkeypatch.setattr(manipulandum, "RESTART_AFTER_STALL", False)
    with scripted_rig(clock) as (rig, m, recorder, sink):
        exercise = ReachingExercise.on_rig(m, rig, duration_s=2.5)
        timing = ControlLoop(clock, 1000.0).run(exercise)
        recorder.close(timing.as_attrs())
        data = sink.data()
    adm = data["mode"] == 3
    return exercise.log.trip, np.abs(data["wrench"][adm, :2]).max(), adm.sum()


def test_a_stall_in_admittance_is_restarted_bumplessly(monkeypatch):
    trip, peak, n = reach_with({})
    assert trip is None and n > 1000
    assert peak < 8.0  # the reach itself: 5.7 N
    # a 13 ms stall in the middle of the reach (cycle 1500, the handle at 0.2 m/s)
    trip, stalled_peak, _ = reach_with({1500: 0.0133})
    assert trip is None
    assert stalled_peak < 40.0  # measured 23 N
    # without the restart the admittance continues as if no time had passed, while the
    # drives extrapolated the reference for 13 ms: the stiff servo yanks the handle back
    trip, _, _ = reach_with({1500: 0.0133}, restart=False, monkeypatch=monkeypatch)
    assert trip is not None and trip.code in ("force", "speed")


def move_with(stalls: dict[int, float], rejoin: bool = True, monkeypatch=None):
    """A 0.1 m minimum-jerk move in position mode on the scripted real-time clock."""
    clock = ScriptedRealTimeClock(stalls)
    if not rejoin:
        monkeypatch.setattr(manipulandum, "MAX_REJOIN_STALL_S", -1.0)  # never rejoin
    with scripted_rig(clock) as (_, m, recorder, sink):
        m.move_to(m.x + np.array([0.0, 0.1]))

        def step(k: int, t: float) -> bool:
            m.step(k, t)
            return k < 100 or m.mode is Mode.POSITION or m.mode is Mode.TRIPPED

        timing = ControlLoop(clock, 1000.0).run(step, max_cycles=5000)
        recorder.close(timing.as_attrs())
        data = sink.data()
    return m.trip, np.abs(data["wrench"][:, :2]).max(), data


def test_a_stall_in_position_mode_rejoins_the_path_bumplessly(monkeypatch):
    trip, peak, _ = move_with({})
    assert trip is None and peak < 5.0
    # a 34 ms stall (a machine whose hypervisor takes the CPU away) early in the move,
    # where the path accelerates: the drives extrapolated a straight line meanwhile
    trip, stalled_peak, data = move_with({150: 0.034})
    assert trip is None
    assert stalled_peak < 20.0
    assert np.diff(data["t"]).max() > 0.03  # the stall happened
    # the first setpoint after the stall continues the drives' extrapolated reference
    j = int(np.argmax(np.diff(data["t"])))
    dt = data["t"][j + 1] - data["t"][j]
    extrapolated = data["x_cmd"][j] + data["v_cmd"][j] * dt
    assert np.abs(data["x_cmd"][j + 1] - extrapolated).max() < 2e-5
    # commanding the path's row at once: the drives close the gap within one period
    trip, peak_without, _ = move_with({150: 0.034}, rejoin=False, monkeypatch=monkeypatch)
    assert trip is not None or peak_without > 3 * stalled_peak
