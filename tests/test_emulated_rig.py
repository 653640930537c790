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

import numpy as np
import pytest

from hapticlab.apparatus.manipulandum import manipulandum_from_rig
from hapticlab.control.loop import ControlLoop
from hapticlab.devices.lifecycle import DeviceFault
from hapticlab.rig import Rig

ROOT = Path(__file__).resolve().parents[1]
EMULATED = ROOT / "devices" / "emulated.yaml"


def emulated_text(sync_wait_s: float | None = None) -> str:
    """devices/emulated.yaml on bus channels of its own (tests stay isolated); with
    ``sync_wait_s`` the backends wait that long (wall time) for a missing answer to
    SYNC instead of 0.2 s."""
    tag = uuid.uuid4().hex[:8]
    text = EMULATED.read_text()
    for channel in ("hapticlab-motion", "hapticlab-ft"):
        text = text.replace(f"channel: {channel}", f"channel: {channel}-{tag}")
    if sync_wait_s is not None:
        wait = f"sync_wait_s: {sync_wait_s}"
        text = text.replace("      node_id: 1\n", f"      node_id: 1\n      {wait}\n")
        text = text.replace("{bus: ft, mode: sync}", f"{{bus: ft, mode: sync, {wait}}}")
        assert text.count(wait) == 2
    return text


@pytest.fixture
def held():
    """The emulated rig up, the manipulandum enabled and holding (a few cycles run)."""
    rig = Rig.from_text(emulated_text(sync_wait_s=0.005), "emulated.yaml")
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
    assert "bus 'motion': 55.6 %" in run.stdout and "bus 'ft': 32.5 %" in run.stdout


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


SMALL = """\
protocol: small
seed: 11
tasks: [static, dynamic]
static:
  postures: [[0.0, 0.45]]
  angles_deg: [15, 105]
dynamic:
  blocks: 2
  trials_per_block: 3
  perturbed_per_block: 1
  angles_deg: [15, 105]
"""


def test_a_session_runs_unattended_over_the_emulated_buses_and_analyses(tmp_path):
    """``hapticlab run ... --rig devices/emulated.yaml --yes`` then ``hapticlab analyze``
    (a short protocol; the full experiment's figures are in docs/emulators.md)."""
    rig = tmp_path / "emulated.yaml"
    rig.write_text(emulated_text())
    protocol = tmp_path / "small.yaml"
    protocol.write_text(SMALL)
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
