"""The emulators' end of a python-can ``virtual`` bus, in lock-step on a simulated clock.

The CAN emulators of a rig open their own end of a ``virtual`` bus
(:func:`emulator_network`, one canopen network shared by the emulators on that
bus): python-can's virtual interface connects bus instances of one process on
the same channel, in order and without loss, and an instance does not receive
its own frames. The real backends are on the master's end
(:class:`~hapticlab.devices.can.bus.CanBus`) and know nothing of this module.

Lock-step (a simulated clock)
-----------------------------
On a simulated clock, time stands still while the emulators answer on their
receive thread in wall time, and the real backends wait for an answer at most
half a control period of wall time (they cannot know the clock's kind). So on
a simulated clock this module also builds the master's end of the bus, before
any backend asks for it (``BackendContext.shared[("can_bus", name)]``, the key
of :func:`~hapticlab.devices.can.bus.master_bus`), and joins both ends with a
:class:`VirtualLink`: every frame the master sends returns only once the
emulators' receive thread has handled every frame the master sent and the
master's receive thread has handled every frame the emulators sent (their
answers included). The answer to a SYNC, a poll or a command is therefore at
the backend before its ``send`` returns, and a simulated session is
deterministic whatever the machine's load. An emulator that produces frames on
the clock's advance (the JR3 board streaming in async mode,
:meth:`~hapticlab.clock.SimulatedClock.add_listener`) calls
:meth:`VirtualLink.settle` after sending them. On a real-time clock the two
ends are plain virtual-bus instances and nothing waits (``benchmarks/can_loop.py``).
"""

from __future__ import annotations

import threading
import time
from typing import Any

import can
from can.interfaces.virtual import VirtualBus

from hapticlab.devices.can.bus import BUS_KEY, NOTIFIER_CYCLE_S, CanBus, bus_section

EMULATOR_KEY = "can_emulator_network"
"""``BackendContext.shared`` key prefix of the emulators' end of bus ``name``."""

SETTLE_TIMEOUT_S = 2.0
"""Longest wall-time wait of :meth:`VirtualLink.settle`, s: long, since on a simulated
clock waiting costs no simulated time; an emulator that never answers a frame still
handles it (the wait ends when it has), so this bounds only a stuck receive thread."""

MASTER = "master"
EMULATOR = "emulator"


class VirtualLink:
    """The frames sent and handled by the two ends of one virtual bus.

    Parameters
    ----------
    lockstep : bool
        True on a simulated clock: :meth:`settle` waits; False: it returns at once.

    Attributes
    ----------
    sent, handled : dict of str to int
        Frames sent by each end (``"master"``, ``"emulator"``) and frames each
        end's receive thread has handed to all its subscribers.
    """

    def __init__(self, lockstep: bool) -> None:
        self.lockstep = bool(lockstep)
        self.sent = {MASTER: 0, EMULATOR: 0}
        self.handled = {MASTER: 0, EMULATOR: 0}
        self.closed = False
        self._threads: dict[str, int] = {}
        self._cond = threading.Condition()

    def count_sent(self, side: str) -> None:
        with self._cond:
            self.sent[side] += 1

    def count_handled(self, side: str) -> None:
        """On ``side``'s receive thread, after its subscribers had the frame."""
        with self._cond:
            self._threads[side] = threading.get_ident()
            self.handled[side] += 1
            self._cond.notify_all()

    def close(self) -> None:
        with self._cond:
            self.closed = True
            self._cond.notify_all()

    def _settled(self, me: int) -> bool:
        """Each end has handled what the other sent (an end's own receive thread does
        not wait for itself)."""
        handled, sent, threads = self.handled, self.sent, self._threads
        return (handled[EMULATOR] >= sent[MASTER] or threads.get(EMULATOR) == me) and (
            handled[MASTER] >= sent[EMULATOR] or threads.get(MASTER) == me
        )

    def settle(self) -> bool:
        """Lock-step: wait until both ends have handled every frame sent so far.

        Returns
        -------
        bool
            False when :data:`SETTLE_TIMEOUT_S` of wall time passed first (the
            backend's own wait then finds its answer missing, as on a real bus).
        """
        if not self.lockstep:
            return True
        me = threading.get_ident()
        deadline = time.monotonic() + SETTLE_TIMEOUT_S
        with self._cond:
            while not (self.closed or self._settled(me)):
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return False
                self._cond.wait(remaining)
        return True


class _LinkedBus(VirtualBus):
    """One end of a virtual bus that counts what it sends (the master's end settles)."""

    def __init__(self, link: VirtualLink, side: str, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self._link = link
        self._side = side

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        super().send(msg, timeout)
        self._link.count_sent(self._side)
        if self._side == MASTER:
            self._link.settle()


class _Handled(can.Listener):
    """The last listener of an end's notifier: the frame reached every subscriber."""

    def __init__(self, link: VirtualLink, side: str) -> None:
        self._link = link
        self._side = side

    def on_message_received(self, msg: can.Message) -> None:
        self._link.count_handled(self._side)


def _linked_network(section, link: VirtualLink, side: str):
    """A canopen network on its own :class:`_LinkedBus` instance of the channel."""
    import canopen

    network = canopen.Network()
    network.NOTIFIER_CYCLE = NOTIFIER_CYCLE_S
    network.bus = _LinkedBus(link, side, channel=section.channel, **section.options)
    network.listeners.append(_Handled(link, side))
    network.connect()  # the notifier on the bus set above
    return network


class _EmulatorEnd:
    """The emulators' network on a virtual bus and its link (closed with the rig)."""

    def __init__(self, context, name: str) -> None:
        section = bus_section(context, name)
        if section.interface != "virtual":
            raise ValueError(
                f"emulators run on a 'virtual' bus only (in-process), not {section.interface!r}"
            )
        master_key = (BUS_KEY, name)
        lockstep = bool(getattr(context.clock, "simulated", False)) and (
            master_key not in context.shared
        )
        self.link = VirtualLink(lockstep)
        self.network = _linked_network(section, self.link, EMULATOR)
        if lockstep:
            master = _linked_network(section, self.link, MASTER)
            context.get_shared(
                master_key,
                lambda: CanBus(name, section, context.clock, context.rate_hz, network=master),
            )

    def close(self) -> None:
        self.link.close()
        try:
            self.network.disconnect()
        except Exception:  # noqa: BLE001, S110 - closing must not raise
            pass


def _end(context, name: str) -> _EmulatorEnd:
    return context.get_shared((EMULATOR_KEY, name), lambda: _EmulatorEnd(context, name))


def emulator_network(context, name: str):
    """The emulators' end of the virtual bus ``name``: a canopen Network shared by the
    emulators on that bus (its own python-can bus instance, so the master's frames
    reach it and its frames reach the master); on a simulated clock the master's end
    is built with it, in lock-step (see the module docstring)."""
    return _end(context, name).network


def emulator_link(context, name: str) -> VirtualLink:
    """The :class:`VirtualLink` of the virtual bus ``name`` (its :meth:`~VirtualLink.settle`
    for frames an emulator sends on its own, not in answer to one)."""
    return _end(context, name).link


__all__ = [
    "EMULATOR_KEY",
    "SETTLE_TIMEOUT_S",
    "VirtualLink",
    "emulator_link",
    "emulator_network",
]
