"""The emulated rig (``devices/emulated.yaml``): the real backends over the emulated
buses, the apparatus on top, and every bus fault tripping the safety supervisor.

Each fault is injected through an emulator while the manipulandum holds the
handle in its control loop (simulated clock); the test checks the trip's code
and operator message, and that the safe stop (hold, then disable) completed.
"""

from __future__ import annotations

import subprocess
import sys
import time
import uuid
from pathlib import Path

import h5py
import numpy as np
import pytest

from hapticlab.apparatus.manipulandum import manipulandum_from_rig
from hapticlab.control.loop import ControlLoop
from hapticlab.devices.lifecycle import DeviceFault
from hapticlab.rig import Rig

pytestmark = pytest.mark.emulated

ROOT = Path(__file__).resolve().parents[1]
EMULATED = ROOT / "devices" / "emulated.yaml"


def emulated_text() -> str:
    """devices/emulated.yaml on bus channels of its own (tests stay isolated)."""
    tag = uuid.uuid4().hex[:8]
    text = EMULATED.read_text()
    for channel in ("hapticlab-motion", "hapticlab-ft"):
        text = text.replace(f"channel: {channel}", f"channel: {channel}-{tag}")
    return text


@pytest.fixture
def held():
    """The emulated rig up, the manipulandum enabled and holding (a few cycles run).

    On its simulated clock the transport is lock-step (``docs/emulators.md``, Time):
    the answers that come are at the backend before its wait starts, whatever the
    machine's load, and a silent device costs the backend's own wait, half a period
    of wall time (so ten stale cycles trip within milliseconds)."""
    rig = Rig.from_text(emulated_text(), "emulated.yaml")
    try:
        rig.bring_up()
        m = manipulandum_from_rig(rig)
        m.tare()
        m.enable()
        m.hold()
        loop = ControlLoop(rig.clock, rig.spec.rate_hz)
        loop.run(m.step, duration_s=0.05)
        assert m.trip is None
        yield rig, m, loop
    finally:
        rig.shutdown()


def run_until_trip(m, loop, wall_s: float = 5.0) -> None:
    deadline = time.monotonic() + wall_s
    while m.trip is None and time.monotonic() < deadline:
        loop.run(m.step, duration_s=0.02)
    assert m.trip is not None, "no trip"
    loop.run(m.step, duration_s=m.safety.hold_s + 0.05)  # the hold, then the disable
    assert m.stopped


def test_devices_check_passes_on_the_emulated_rig(tmp_path):
    rig = tmp_path / "emulated.yaml"
    rig.write_text(emulated_text())
    cmd = [sys.executable, "-m", "hapticlab.cli", "devices", "check", "--rig", str(rig)]
    run = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stdout + run.stderr
    assert "all 4 devices ok" in run.stdout
    assert "bus 'motion': 55.6 %" in run.stdout and "bus 'ft': 54.0 %" in run.stdout


def test_the_force_sensor_declares_the_emulated_boards_delay(held):
    """devices/emulated.yaml states the JR3 board's delay by hand (a real backend cannot
    ask an emulator): it must be the delay of the board's samples, here 0 (point
    samples; an averaging board made this rig's loop unstable, D47). The recorded
    period mean of two 2 kHz pairs adds half an async period (D49)."""
    rig, m, _ = held
    board = rig.emulators["jr3"].sensor
    assert board.group_delay_s == 0.0
    assert rig.force_sensor.records_period_mean
    assert rig.force_sensor.group_delay_s == pytest.approx(board.group_delay_s + 0.00025)
    # the loop runs on the newest pair, the recorded wrench is the period's mean
    assert np.array_equal(m.wrench, rig.force_sensor.period_mean())
    assert not np.array_equal(m.f, m.wrench[:2])  # two noisy samples differ


def test_the_held_handle_stays_put_over_the_buses(held):
    rig, m, loop = held
    x0 = m.x.copy()
    loop.run(m.step, duration_s=0.5)
    assert m.trip is None
    assert np.abs(m.x - x0).max() < 5e-5  # the linear arm leans on the handle a little


def test_drive_fault_with_emcy_trips_naming_the_code(held):
    rig, m, loop = held
    rig.emulators["drive_x2"].inject_drive_fault(0x2310, "over-current")
    run_until_trip(m, loop)
    assert m.trip.code == "stage_fault"
    assert "stage_x2" in m.trip.message and "0x2310" in m.trip.message


def test_heartbeat_loss_trips(held):
    rig, m, loop = held
    rig.emulators["drive_x1"].stop_heartbeat()
    run_until_trip(m, loop)
    assert m.trip.code == "stage_fault"
    assert "heartbeat lost" in m.trip.message and "stage_x1" in m.trip.message


def test_missing_tpdos_trip_as_a_stale_stage(held):
    rig, m, loop = held
    rig.emulators["drive_x1"].drop_tpdo(10_000)
    run_until_trip(m, loop)
    assert m.trip.code == "stale_stage"


def test_force_sensor_counter_gap_trips(held):
    rig, m, loop = held
    rig.emulators["jr3"].skip_frames(3)
    run_until_trip(m, loop)
    assert m.trip.code == "device_fault"
    assert "JR3 counter gap" in m.trip.message and "3 frames lost" in m.trip.message


def test_force_sensor_gone_silent_trips_as_stale(held):
    rig, m, loop = held
    rig.emulators["jr3"].stop()
    run_until_trip(m, loop)
    assert m.trip.code == "stale_sensor"


def test_sdo_timeout_names_the_operation():
    rig = Rig.from_text(emulated_text(), "emulated.yaml")
    try:
        rig.emulators["drive_x1"].mute_sdo(True)
        with pytest.raises(DeviceFault) as err:
            rig.bring_up()
        assert "stage_x1" in str(err.value) and "SDO" in str(err.value)
    finally:
        rig.shutdown()


@pytest.mark.slow
def test_a_session_runs_unattended_over_the_emulated_buses_and_analyses(tmp_path, small):
    """``hapticlab run ... --rig devices/emulated.yaml --yes`` then ``hapticlab analyze``
    (a short protocol; the full experiment's figures are in docs/emulators.md)."""
    rig = tmp_path / "emulated.yaml"
    rig.write_text(emulated_text())
    protocol = small
    cli = [sys.executable, "-m", "hapticlab.cli"]
    run = subprocess.run(
        [*cli, "run", str(protocol), "--rig", str(rig), "--participant", "EM", "--yes"]
        + ["--out", str(tmp_path)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    assert "Session completed: 8 trials completed, 0 attempts aborted" in run.stdout
    (path,) = tmp_path.glob("EM_small_*.h5")
    analysed = subprocess.run(
        [*cli, "analyze", str(path)], cwd=ROOT, capture_output=True, text=True, timeout=300
    )
    assert analysed.returncode == 0, analysed.stderr
    assert "pi1" in analysed.stdout and "K22" in analysed.stdout
    # the force sensor's delay, declared by the backend, is in the file (D47)
    with h5py.File(path) as f:
        assert f["apparatus"].attrs["force_delay_s"] == pytest.approx(0.00025)


def test_the_lab_template_is_valid_and_within_the_bus_budget():
    from hapticlab.devices.can.bus import rig_bus_loads

    tag = uuid.uuid4().hex[:8]
    text = (ROOT / "devices" / "lab.yaml").read_text()
    # the lab's SocketCAN channels as virtual buses: the rig builds, nothing is opened
    text = text.replace("interface: socketcan, channel: can0", f"channel: lab0-{tag}")
    text = text.replace("interface: socketcan, channel: can1", f"channel: lab1-{tag}")
    with Rig.from_text(text, "lab.yaml") as rig:
        assert rig.warnings == []
        loads = {load.bus: round(100 * load.fraction, 1) for load in rig_bus_loads(rig.context)}
    assert loads == {"motion": 55.6, "ft": 32.5}


def test_the_admittance_leads_by_the_drives_setpoint_delay(held):
    """A synchronous RPDO acts at the next SYNC: the CiA 402 stages declare one period
    of setpoint delay and the admittance commands that much further ahead (D36)."""
    rig, m, loop = held
    period = 1.0 / rig.spec.rate_hz
    assert [s.setpoint_delay_s for s in rig.stages] == [period, period]
    assert m.admittance.lead_s == pytest.approx(1.5 * period)


def test_eq_25_holds_over_the_buses_during_a_perturbation(held):
    """What the analysis relies on (eq 25-26), rendered over the emulated buses: during
    a 40 N perturbation of the held arm, M_adm xdd + D_adm xd = f_sensor + u_pert to a
    fraction of a newton (measured 0.11 / 0.13 N rms; 0.93 / 1.45 N before D36)."""
    from scipy.signal import savgol_filter

    from hapticlab.apparatus.manipulandum import RECORD_CHANNELS
    from hapticlab.perturbation import direction, force_profile
    from hapticlab.session.recorder import MemorySink, SampleRecorder

    rig, m, loop = held
    fs = rig.spec.rate_hz
    sink = MemorySink()
    m.recorder = SampleRecorder(sink, RECORD_CHANNELS)
    m.start_admittance()
    rig.world.participant.hold(m.x.copy())
    loop.run(m.step, duration_s=0.3)
    k0 = int(round(0.3 * fs))
    u, _ = force_profile(0.070, int(fs), 5.0, 20.0)
    m.arm_perturbation(40.0 * u[:, None] * direction(np.pi / 3))
    loop.run(m.step, duration_s=0.5)
    m.recorder.close({})
    d = sink.data()
    w, dt = 25, 1.0 / fs
    xd = savgol_filter(d["x"], w, 5, deriv=1, delta=dt, axis=0)
    xdd = savgol_filter(d["x"], w, 5, deriv=2, delta=dt, axis=0)
    f = savgol_filter(d["wrench"][:, :2], w, 5, axis=0)
    u_pert = savgol_filter(d["u_pert"], w, 5, axis=0)
    error = (u_pert + f - xdd @ m.M_adm.T - xd @ m.D_adm.T)[k0 : k0 + int(0.115 * fs)]
    assert np.sqrt((error**2).mean(axis=0)).max() < 0.4


def _quiet(text: str) -> str:
    """No neural or sensor noise, 10 nm position quantisation: the rigs' own dynamics."""
    text = text.replace(
        "  participant: linear", "  participant: linear\n  participant_noise: false", 1
    )
    return text


def _perturbed_reach(text: str):
    from can_force_rig import recording_manipulandum

    from hapticlab.apparatus.exercise import ReachingExercise

    with Rig.from_text(text, "rig.yaml") as rig:
        m, recorder, sink = recording_manipulandum(rig)
        exercise = ReachingExercise.on_rig(m, rig, duration_s=9.0)
        ControlLoop(rig.clock, rig.spec.rate_hz).run(exercise)
        recorder.close({})
        (onset,) = exercise.log.onsets
        return sink.data(), onset


@pytest.mark.slow
def test_a_perturbed_reach_over_the_buses_follows_the_simulated_rig():
    """The emulated rig against the simulated rig at the same 1 kHz, noise-free: the
    handle's response to a perturbation agrees within 15 um (measured 8 um of 3 mm; 43 um
    while the lead held the perturbation force over the drives' delay, D38)."""
    simulated = (ROOT / "devices" / "simulated.yaml").read_text()
    simulated = simulated.replace("rate_hz: 4000 ", "rate_hz: 1000 ", 1)
    quiet_sensor = "{rate_hz: 4000, noise_force: 0.0, noise_moment: 0.0}"  # point samples
    simulated = simulated.replace("{rate_hz: 4000, noise_force: 0.05}", quiet_sensor)
    assert quiet_sensor in simulated
    for axis in (0, 1):
        simulated = simulated.replace(
            f"{{axis: {axis}, encoder_resolution: 1.0e-6}}",
            f"{{axis: {axis}, encoder_resolution: 1.0e-8}}",
        )
    emulated = emulated_text()
    # the newest 2 kHz pair drives the loop: the point sample at the SYNC (D49)
    quiet_board = "{rate_hz: 2000, average: false, noise_force: 0.0, noise_moment: 0.0}"
    board = "      sensor: {rate_hz: 2000, average: false}"
    emulated = emulated.replace(board, f"      sensor: {quiet_board}")
    assert quiet_board in emulated
    for node, axis in ((1, 0), (2, 1)):
        emulated = emulated.replace(
            f"{{node_id: {node}, axis: {axis}}}",
            f"{{node_id: {node}, axis: {axis}, counts_per_metre: 1.0e8}}",
        )
    emulated = emulated.replace("counts_per_metre: 1.0e6", "counts_per_metre: 1.0e8")
    a, onset_a = _perturbed_reach(_quiet(simulated))
    b, onset_b = _perturbed_reach(_quiet(emulated))
    assert onset_a == onset_b
    window = slice(onset_a, onset_a + 60)
    response = np.abs(a["x"][window] - a["x"][onset_a]).max()
    assert response > 2e-3  # the perturbation moved the handle by millimetres
    assert np.abs(a["x"][window] - b["x"][window]).max() < 15e-6


@pytest.mark.parametrize(
    "sensor, period",
    [
        ("{rate_hz: 2000, average: false, latency_s: 0.00025}", "0.0005"),  # 0.25 ms old
        ("{rate_hz: 1000, average: true}", "0.001"),  # the period's mean (D47)
    ],
    ids=["quarter-period-old", "period-mean"],
)
def test_a_delayed_force_sample_does_not_trip_the_band_split_lead(sensor, period):
    """Issue 18: the board's samples 0.25 ms old (a filter, an async timer) made the plain
    lead oscillate at 250-300 Hz and trip within 20 ms of admittance on (D49), as did the
    board's mean of the control period (0.375 ms behind); with the
    band-split lead (``lead_bands_hz: [250, 12]``) a 40 N perturbation of the held arm
    runs through without a trip."""
    from hapticlab.perturbation import direction, force_profile

    text = emulated_text().replace("sensor: {rate_hz: 2000, average: false}", f"sensor: {sensor}")
    text = text.replace("async_period_s: 0.0005", f"async_period_s: {period}")
    text = text.replace(
        "  shoulder_fallback: [0.0, -0.45]\n",
        "  shoulder_fallback: [0.0, -0.45]\n  lead_bands_hz: [250.0, 12.0]\n",
        1,
    )
    assert sensor in text and f"async_period_s: {period}" in text and "lead_bands_hz" in text
    with Rig.from_text(text, "emulated.yaml") as rig:
        rig.bring_up()
        m = manipulandum_from_rig(rig)
        m.tare()
        m.enable()
        loop = ControlLoop(rig.clock, rig.spec.rate_hz)
        loop.run(m.step, duration_s=0.05)
        m.start_admittance()
        rig.world.participant.hold(m.x.copy())
        loop.run(m.step, duration_s=0.1)
        u, _ = force_profile(0.070, int(rig.spec.rate_hz), 5.0, 20.0)
        m.arm_perturbation(40.0 * u[:, None] * direction(np.pi / 3))
        loop.run(m.step, duration_s=0.3)
        assert m.trip is None
        assert np.abs(m.f).max() < 40.0
