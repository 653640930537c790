"""Rigs for the CAN force-sensor backend tests (``test_can_jr3.py``, ``test_can_netft.py``).

Two simulated stages and one force sensor on a python-can ``virtual`` bus of
its own, with the sensor's emulator; or the same rig with the simulated sensor,
as the reference a CAN path must reproduce up to its quantisation.
"""

from __future__ import annotations

import json
import uuid
from collections.abc import Callable

import numpy as np
import pytest

from hapticlab.clock import SimulatedClock
from hapticlab.devices.readings import WrenchSample
from hapticlab.devices.simulated.backends import shared_world
from hapticlab.rig import Rig

RATE = 1000.0
"""Control rate of the test rigs, Hz."""

MISS_WAIT_S = 0.1
"""Wall-time wait for an answer in the tests that also make answers go missing (the
``sync_wait_s`` option; the backends cap their read's wait at half a control period,
0.5 ms here). On these rigs' simulated clock the lock-step transport delivers an answer
that comes before the backend's wait starts, so an answer that comes is never counted as
missed, whatever the load (``docs/emulators.md``, Time)."""


def channel(prefix: str) -> str:
    """A virtual-bus channel no other test uses."""
    return f"{prefix}-test-{uuid.uuid4().hex}"


def force_rig_text(
    ch: str,
    *,
    backend: str,
    sensor_options: dict,
    emulator_kind: str,
    emulator_options: dict,
    emulator: bool = True,
    sensor_name: str = "force",
    seed: int = 3,
) -> str:
    """The rig file (JSON is YAML): stages ``stage_x1``, ``stage_x2``, the sensor
    ``sensor_name`` with ``backend``; a CAN backend gets bus ``ft`` on channel ``ch``;
    with ``emulator`` the emulator ``ft_emu`` of ``emulator_kind`` sits on that bus."""
    spec: dict = {
        "rig": f"{emulator_kind}-test",
        "clock": "simulated",
        "rate_hz": RATE,
        "apparatus": {
            "stages": ["stage_x1", "stage_x2"],
            "force_sensor": sensor_name,
            "motion_capture": None,
        },
        "simulation": {"seed": seed, "physics_rate_hz": 4000, "participant": "none"},
        "devices": {
            "stage_x1": {"kind": "stage", "backend": "simulated", "options": {"axis": 0}},
            "stage_x2": {"kind": "stage", "backend": "simulated", "options": {"axis": 1}},
            sensor_name: {"kind": "force_sensor", "backend": backend, "options": sensor_options},
        },
    }
    if backend != "simulated":
        spec["buses"] = {"ft": {"interface": "virtual", "channel": ch}}
    if emulator:
        spec["emulators"] = {
            "ft_emu": {"kind": emulator_kind, "bus": "ft", "options": emulator_options}
        }
    return json.dumps(spec)


def reference_rig_text(ch: str, sensor_options: dict) -> str:
    """The same rig with the simulated sensor named ``ft_emu`` (the emulator's name keys
    the noise stream, so both rigs draw the same noise)."""
    return force_rig_text(
        ch,
        backend="simulated",
        sensor_options=sensor_options,
        emulator_kind="simulated",
        emulator_options={},
        emulator=False,
        sensor_name="ft_emu",
    )


def open_rig(text: str, clock=None) -> Rig:
    return Rig.from_text(text, clock=clock if clock is not None else SimulatedClock())


def cycle(rig: Rig) -> WrenchSample:
    """One control period later, the sensor's reading."""
    rig.clock.sleep(1.0 / RATE)
    return rig.force_sensor.read()


def recording_manipulandum(rig: Rig):
    """Bring the rig up; its manipulandum tared and enabled, recording every cycle into
    memory. Returns ``(manipulandum, recorder, sink)``."""
    from hapticlab.apparatus.manipulandum import RECORD_CHANNELS, manipulandum_from_rig
    from hapticlab.session.recorder import MemorySink, SampleRecorder

    rig.bring_up()
    sink = MemorySink()
    recorder = SampleRecorder(sink, RECORD_CHANNELS)
    m = manipulandum_from_rig(rig, recorder)
    m.tare()
    m.enable()
    return m, recorder, sink


def hold(rig: Rig) -> None:
    """Bring the rig up, the stages enabled and holding the handle."""
    rig.bring_up()
    for stage in rig.stages:
        stage.enable()


def hold_under_force(*rigs: Rig) -> None:
    """:func:`hold` each rig with a 3 / -2 N external force on the handle."""
    for rig in rigs:
        hold(rig)
        shared_world(rig.context).set_external_force([3.0, -2.0])


def saturate_and_release(rig: Rig) -> tuple[WrenchSample, WrenchSample, WrenchSample]:
    """Held, then 500 N along x1 (beyond a 200 N full scale) for 3 cycles, then none
    for 3: the samples before, at the end of the load and at the end of the release."""
    hold(rig)
    world = shared_world(rig.context)
    before = cycle(rig)
    world.set_external_force([500.0, 0.0])
    for _ in range(3):
        loaded = cycle(rig)
    world.set_external_force([0.0, 0.0])
    for _ in range(3):
        released = cycle(rig)
    return before, loaded, released


def compare_with_reference(
    can: Rig,
    ref: Rig,
    cycles: int,
    bound: np.ndarray,
    counters_agree: Callable[[int, WrenchSample, WrenchSample], bool],
) -> tuple[np.ndarray, WrenchSample]:
    """Read both sensors ``cycles`` times (after :func:`hold_under_force`); every
    channel of the CAN path must be within ``bound`` (plus rounding) of the
    reference's. Returns the largest error per channel and the last CAN sample."""
    worst = np.zeros(6)
    a = None
    for k in range(cycles):
        a, b = cycle(can), cycle(ref)
        assert counters_agree(k, a, b), (k, a.counter, b.counter)
        assert a.timestamp == pytest.approx(b.timestamp, abs=1e-9)
        assert a.saturated is False and b.saturated is False
        err = np.abs(a.wrench - b.wrench)
        assert np.all(err <= bound + 1e-12 + 1e-9 * np.abs(b.wrench)), (k, err, bound)
        worst = np.maximum(worst, err)
    return worst, a
