"""Emulators of the real devices, speaking their real protocols, in-process.

A rig file's ``emulators:`` section starts them before the devices are built
(``devices/emulated.yaml``), so the real backends talk, over a python-can
``virtual`` bus or a TCP socket on 127.0.0.1, to a drive, a force sensor or a
camera system that behaves like the hardware. Behind the protocol, every
emulator reads and moves the rig's one simulated world (``rig.world``,
:class:`~hapticlab.devices.simulated.world.SimulatedWorld`), so the apparatus
physics behind the bus is the simulation's (``docs/emulators.md``).

An emulator is a class with a nested pydantic ``Options`` model and the
constructor ``Emulator(options, context, bus)`` (``bus``: the name of its
CAN bus, or None), and the methods ``start()`` and ``close()``. The kinds are
the registry :data:`~hapticlab.devices.registry.EMULATOR_KINDS` (the rig looks
them up there by name and never imports this package itself).
"""

from __future__ import annotations

from hapticlab.clock import GridClock
from hapticlab.devices.registry import EMULATOR_KINDS, grid_clock, grid_context

__all__ = [
    "EMULATOR_KINDS",
    "GridClock",
    "grid_clock",
    "grid_context",
]
