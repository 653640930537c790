"""Backends, emulators and simulated worlds chosen by name, and the context backends get.

Every choice is a :class:`hapticlab.registry.Registry` (one mechanism): a
table of ``"module:attribute"`` targets, imported only when a rig file names
them, so this module (and the rig that uses it) imports nothing of the
simulation or of a device driver. A lab adds its own without editing
hapticlab by declaring, in its own package::

    [project.entry-points."hapticlab.stage_backends"]
    mydrive = "mylab.drives:MyDriveBackend"

A backend is a class with a nested pydantic model ``Options`` (its fields in
the rig file) and a constructor ``Backend(options, context)``. Groups:
``hapticlab.stage_backends``, ``hapticlab.force_sensor_backends``,
``hapticlab.motion_capture_backends``, ``hapticlab.display_backends`` (:data:`BACKENDS`),
``hapticlab.emulators`` (:data:`EMULATOR_KINDS`) and ``hapticlab.worlds``
(:data:`WORLDS`). :func:`register_backend` adds a backend at run time (tests,
notebooks).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, TypeVar

from hapticlab.clock import Clock, GridClock
from hapticlab.registry import Registry, UnknownChoiceError

KINDS = ("stage", "force_sensor", "motion_capture", "display")
"""Device kinds; each has its own registry and entry-point group."""

T = TypeVar("T")


def entry_point_group(kind: str) -> str:
    """The entry-point group of a device kind."""
    if kind not in KINDS:
        raise ValueError(f"unknown device kind {kind!r}; known: {', '.join(KINDS)}")
    return f"hapticlab.{kind}_backends"


def _backends(kind: str, builtins: dict[str, str]) -> Registry:
    registry = Registry(f"{kind.replace('_', ' ')} backend", group=entry_point_group(kind))
    for name, target in builtins.items():
        registry.builtin(name, target)
    return registry


BACKENDS: Mapping[str, Registry] = MappingProxyType(
    {
        "stage": _backends(
            "stage",
            {
                "simulated": "hapticlab.devices.simulated.backends:SimulatedStageBackend",
                "canopen_cia402": "hapticlab.devices.can.cia402:Cia402StageBackend",
            },
        ),
        "force_sensor": _backends(
            "force_sensor",
            {
                "simulated": "hapticlab.devices.simulated.backends:SimulatedForceSensorBackend",
                "jr3_can": "hapticlab.devices.can.jr3:Jr3ForceSensorBackend",
                "netft_can": "hapticlab.devices.can.netft:NetFtForceSensorBackend",
            },
        ),
        "motion_capture": _backends(
            "motion_capture",
            {
                "simulated": "hapticlab.devices.simulated.backends:SimulatedMotionCaptureBackend",
                "qtm_rt": "hapticlab.devices.qtm.backend:QtmRtMotionCaptureBackend",
            },
        ),
        "display": _backends(
            "display",
            {
                "none": "hapticlab.devices.display.backend:NoDisplayBackend",
                "window": "hapticlab.devices.display.backend:WindowDisplayBackend",
            },
        ),
    }
)
"""Device kind -> the registry of its backends."""

EMULATOR_KINDS = Registry("emulator kind", group="hapticlab.emulators")
"""Emulators of the rig's ``emulators:`` section, by kind (``docs/emulators.md``).

An emulator is a class with a nested pydantic ``Options`` model, the
constructor ``Emulator(options, context, bus)`` (``bus``: the name of its CAN
bus, or None) and the methods ``start()`` and ``close()``."""
EMULATOR_KINDS.builtin("cia402_drive", "hapticlab.devices.emulators.cia402:Cia402DriveEmulator")
EMULATOR_KINDS.builtin("jr3", "hapticlab.devices.emulators.jr3:Jr3Emulator")
EMULATOR_KINDS.builtin("netft", "hapticlab.devices.emulators.netft:NetFtEmulator")
EMULATOR_KINDS.builtin("qtm_rt", "hapticlab.devices.emulators.qtm:QtmRtEmulator")
EMULATOR_KINDS.builtin("process", "hapticlab.devices.emulators.process:EmulatorProcess")

WORLDS = Registry("simulated world", group="hapticlab.worlds")
"""Simulated worlds, named by the ``world:`` key of the rig's ``simulation:`` section.

A world class has a nested pydantic model ``Options`` (the rest of the
section) and a classmethod ``from_context(context)``; the rig builds one
when its file has a ``simulation:`` section or a device or emulator runs on
a world (:class:`~hapticlab.devices.backends.WorldUser`)."""
WORLDS.builtin("simulated", "hapticlab.devices.simulated.world:SimulatedWorld")

DEFAULT_WORLD = "simulated"
"""The world of a ``simulation:`` section without ``world:``."""


class UnknownBackendError(UnknownChoiceError):
    """No backend of that name for that kind; the message lists the known ones."""


def register_backend(kind: str, name: str, backend: type) -> None:
    """Register ``backend`` under ``name`` for ``kind`` at run time (wins over entry points).

    Registering a name again replaces the earlier run-time backend.
    """
    entry_point_group(kind)
    BACKENDS[kind].add(name, backend, replace=True)


def known_backends(kind: str) -> list[str]:
    """Names of the backends available for ``kind``, sorted."""
    entry_point_group(kind)
    return sorted(BACKENDS[kind].names())


def backend_class(kind: str, name: str) -> type:
    """The backend class registered as ``name`` for ``kind``.

    Raises
    ------
    UnknownBackendError
        With the list of known backends of that kind.
    """
    entry_point_group(kind)
    if name not in BACKENDS[kind]:
        known = ", ".join(known_backends(kind)) or "none"
        raise UnknownBackendError(f"unknown {kind} backend {name!r}; known: {known}")
    return BACKENDS[kind].load(name)


@dataclass
class BackendContext:
    """What a backend may use besides its options.

    Attributes
    ----------
    clock : Clock
        The session clock.
    device : str
        Name of the device being built.
    rate_hz : float
        Control-loop rate of the rig, Hz.
    sections : dict
        The rig file's validated top-level sections by name (e.g.
        ``"simulation"``), for backends that share a resource configured there.
    shared : dict
        Resources shared between the backends of one rig (a CAN bus), created
        once by :meth:`get_shared`.
    world : object or None
        The rig's simulated world (:data:`WORLDS`), None on a real rig.
    emulators : dict
        The rig's started emulators by name (a backend that talks to one finds
        its address there).
    """

    clock: Clock
    device: str = ""
    rate_hz: float = 1000.0
    sections: dict[str, Any] = field(default_factory=dict)
    shared: dict[str, Any] = field(default_factory=dict)
    world: Any = None
    emulators: dict[str, Any] = field(default_factory=dict)

    def get_shared(self, key: Any, factory: Callable[[], T]) -> T:
        """The shared resource ``key``, created by ``factory()`` on first use."""
        if key not in self.shared:
            self.shared[key] = factory()
        return self.shared[key]

    def for_device(self, device: str) -> BackendContext:
        """The same context naming another device (resources stay shared)."""
        return BackendContext(
            self.clock,
            device,
            self.rate_hz,
            self.sections,
            self.shared,
            self.world,
            self.emulators,
        )


class _GridClockKey:
    """``BackendContext.shared`` key of the rig's :class:`GridClock`."""


def grid_clock(context: BackendContext) -> GridClock:
    """The rig's one :class:`~hapticlab.clock.GridClock` (shared by the world and the emulators).

    Its grid is the physics step of the ``simulation`` section (none without one).
    """

    def build() -> GridClock:
        simulation = (context.sections or {}).get("simulation")
        rate = getattr(simulation, "physics_rate_hz", None)
        return GridClock(context.clock, context.rate_hz, 1.0 / rate if rate else None)

    return context.get_shared(_GridClockKey, build)


def grid_context(context: BackendContext) -> BackendContext:
    """``context`` on the rig's :class:`GridClock` (the same shared resources and world).

    The simulated world is built with it, and so are the simulated backends an
    emulator wraps.
    """
    return BackendContext(
        grid_clock(context),
        context.device,
        context.rate_hz,
        context.sections,
        context.shared,
        context.world,
        context.emulators,
    )


__all__ = [
    "BACKENDS",
    "DEFAULT_WORLD",
    "EMULATOR_KINDS",
    "KINDS",
    "WORLDS",
    "BackendContext",
    "UnknownBackendError",
    "backend_class",
    "entry_point_group",
    "grid_clock",
    "grid_context",
    "known_backends",
    "register_backend",
]
