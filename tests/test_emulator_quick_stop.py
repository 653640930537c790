"""A drive emulator whose master goes silent performs a quick stop (``sync_timeout_periods``).

The watchdog counts wall time from the last SYNC the drive received in
OPERATION ENABLED (``hapticlab/devices/emulators/cia402.py``). The tests
assert states and positions after a silence many times the timeout, never a
wall-time bound, so a busy machine only makes them wait longer.
"""

from __future__ import annotations

import time
import uuid

import pytest
from test_can_cia402 import DT, rig_text

from hapticlab.devices.can import cia402_objects as co
from hapticlab.rig import Rig

pytestmark = pytest.mark.emulated

TIMEOUT_PERIODS = 20
"""The drive's SYNC timeout in the tests: 20 control periods, 20 ms of wall time."""

SILENCE_S = 0.5
"""The master's silence in the tests, s: 25 timeouts, so a stall of the watchdog thread on a
busy machine (tens of ms, docs/emulators.md) still sees it."""


@pytest.fixture
def rig():
    channel = f"quickstop-{uuid.uuid4().hex[:12]}"
    text = rig_text(
        channel,
        x1={"rpdo": [["target_position", "velocity_offset"]]},  # the velocity it extrapolates
        emu1={"sync_timeout_periods": TIMEOUT_PERIODS},
    )
    rig = Rig.from_text(text)
    yield rig
    rig.shutdown()


def _enabled_and_synced(rig):
    x1 = rig.device("stage_x1")
    x1.bring_up()
    x1.enable()
    for _ in range(5):  # a few control cycles: each read sends a SYNC
        x1.read()
        rig.clock.sleep(DT)
    return x1, rig.emulators["drive_x1"]


def _wait_for(predicate, timeout_s=5.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and not predicate():
        time.sleep(0.01)
    return predicate()


def test_silence_after_syncs_quick_stops_and_the_statusword_shows_it(rig):
    x1, drive = _enabled_and_synced(rig)
    assert drive.state == "OPERATION ENABLED"
    time.sleep(SILENCE_S)
    assert _wait_for(lambda: drive.state == "QUICK STOP ACTIVE")
    assert drive.quick_stops == 1
    word = drive.statusword
    mask, value = co.STATES["QUICK STOP ACTIVE"]
    assert word & mask == value
    assert not word & (1 << 5)  # bit 5 "quick stop" is 0 while it is active (CiA 402)
    assert word & co.SW_VOLTAGE_ENABLED


def test_a_quick_stopped_stage_holds_still(rig):
    x1, drive = _enabled_and_synced(rig)
    x1.command_position(x1.read().position + 5e-5, 0.05)  # moving at 0.05 m/s
    x1.read()
    time.sleep(SILENCE_S)
    assert _wait_for(lambda: drive.state == "QUICK STOP ACTIVE")
    world, clock = rig.world, rig.clock
    clock.sleep(0.5)  # half a second of simulated time, nobody commanding
    with world.lock:
        before = world.sample_at(clock.now()).position[0]
    clock.sleep(1.0)
    with world.lock:
        after = world.sample_at(clock.now()).position[0]
    assert abs(after - before) < 1e-4  # held; without the quick stop it moves 50 mm (0.05 m/s)


def test_no_quick_stop_before_the_first_sync_or_when_disabled(rig):
    x1 = rig.device("stage_x1")
    x1.bring_up()
    drive = rig.emulators["drive_x1"]
    time.sleep(SILENCE_S)  # operational, switch on disabled, no SYNC: nothing to stop
    assert drive.quick_stops == 0
    x1, drive = _enabled_and_synced(rig)
    x1.disable()
    time.sleep(SILENCE_S)
    assert drive.state == "SWITCH ON DISABLED"
    assert drive.quick_stops == 0


def test_the_other_drive_without_the_option_never_quick_stops(rig):
    x2 = rig.device("stage_x2")
    x2.bring_up()
    x2.enable()
    x2.read()
    time.sleep(SILENCE_S)
    assert rig.emulators["drive_x2"].state == "OPERATION ENABLED"
    assert rig.emulators["drive_x2"].quick_stops == 0
