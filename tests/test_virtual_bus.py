"""The emulators' end of a virtual bus: lock-step with the master on a simulated clock.

``hapticlab/devices/emulators/virtual_bus.py`` (``docs/emulators.md``, Time): on a
simulated clock a frame the master sends returns only once the emulators have
handled it and the master has handled their answers; on a real-time clock the
two ends are plain virtual-bus instances. And the simulated clock's listeners,
on which an emulated board streams.
"""

from __future__ import annotations

import threading
import time
import uuid

import pytest

from hapticlab.clock import RealTimeClock, SimulatedClock
from hapticlab.devices.can.bus import BUS_KEY, CanBusSection, master_bus
from hapticlab.devices.emulators import virtual_bus
from hapticlab.devices.emulators.virtual_bus import emulator_link, emulator_network
from hapticlab.devices.registry import BackendContext

pytestmark = pytest.mark.emulated


def _context(clock) -> BackendContext:
    section = CanBusSection(interface="virtual", channel=f"vb-test-{uuid.uuid4().hex}")
    return BackendContext(clock, "", 1000.0, {"buses": {"b": section}}, {})


def _close(context: BackendContext) -> None:
    for resource in reversed(list(context.shared.values())):
        resource.close()


def _echo(network, answers: int = 2):
    """An emulated device: ``answers`` frames 0x181 for every SYNC it sees."""

    def on_sync(can_id, data, timestamp):
        for k in range(answers):
            network.send_message(0x181, bytes([k]))

    network.subscribe(0x80, on_sync)


def test_on_a_simulated_clock_the_answers_are_there_when_the_send_returns():
    context = _context(SimulatedClock())
    try:
        _echo(emulator_network(context, "b"))
        assert (BUS_KEY, "b") in context.shared  # the master's end, built with it
        bus = master_bus(context, "b")
        got: list[bytes] = []
        bus.subscribe(0x181, lambda can_id, data, t: got.append(bytes(data)))
        for n in range(1, 201):
            bus.send(0x80, b"")
            assert len(got) == 2 * n  # no wait: both answers already handled
        link = emulator_link(context, "b")
        assert link.lockstep
        assert link.sent == {"master": 200, "emulator": 400}
        assert link.handled == {"master": 400, "emulator": 200}
    finally:
        _close(context)


def test_on_a_real_time_clock_the_ends_are_plain_virtual_buses():
    context = _context(RealTimeClock())
    try:
        _echo(emulator_network(context, "b"))
        assert (BUS_KEY, "b") not in context.shared  # the backends open the master's end
        assert not emulator_link(context, "b").lockstep
        bus = master_bus(context, "b")
        got: list[bytes] = []
        done = threading.Event()

        def on_answer(can_id, data, t):
            got.append(bytes(data))
            if len(got) == 2:
                done.set()

        bus.subscribe(0x181, on_answer)
        bus.send(0x80, b"")
        assert done.wait(5.0)  # the answers come, on the receive thread
        assert got == [b"\x00", b"\x01"]
    finally:
        _close(context)


def test_a_stuck_emulator_is_waited_for_at_most_the_settle_timeout(monkeypatch):
    monkeypatch.setattr(virtual_bus, "SETTLE_TIMEOUT_S", 0.05)
    context = _context(SimulatedClock())
    release = threading.Event()
    try:
        network = emulator_network(context, "b")
        network.subscribe(0x80, lambda can_id, data, t: release.wait(10.0))
        bus = master_bus(context, "b")
        link = emulator_link(context, "b")
        start = time.monotonic()
        bus.send(0x80, b"")  # the emulator's receive thread is stuck in its callback
        assert time.monotonic() - start >= 0.05
        assert link.handled["emulator"] == 0
        release.set()
        assert link.settle()  # handled once released
        assert link.handled["emulator"] == 1
    finally:
        release.set()
        _close(context)


def test_the_simulated_clocks_listeners_see_every_advance():
    clock = SimulatedClock()
    seen: list[float] = []

    class Board:
        def on_advance(self, t: float) -> None:
            seen.append(t)

    board = Board()
    clock.add_listener(board.on_advance)
    clock.sleep_until(0.5)
    clock.sleep_until(0.25)  # not an advance
    clock.sleep(0.25)
    clock.sleep(0.0)  # nor this
    assert seen == [0.5, 0.75]
    clock.remove_listener(board.on_advance)  # a new bound method, equal to the one added
    clock.sleep(1.0)
    assert seen == [0.5, 0.75]
