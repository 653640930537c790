"""Backends registered by name through entry points.

A backend is a class with a nested pydantic model ``Options`` (its fields in
the rig file) and a constructor ``Backend(options, context)``. hapticlab
registers its own backends in ``pyproject.toml``; a lab adds one without
editing hapticlab by declaring, in its own package::

    [project.entry-points."hapticlab.stage_backends"]
    mydrive = "mylab.drives:MyDriveBackend"

Groups: ``hapticlab.stage_backends``, ``hapticlab.force_sensor_backends``,
``hapticlab.motion_capture_backends``. :func:`register_backend` adds one at
run time (tests, notebooks).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from importlib.metadata import entry_points
from typing import Any, TypeVar

from hapticlab.clock import Clock

KINDS = ("stage", "force_sensor", "motion_capture")
"""Device kinds; each has its own entry-point group."""

T = TypeVar("T")

_registered: dict[tuple[str, str], type] = {}


class UnknownBackendError(LookupError):
    """No backend of that name for that kind; the message lists the known ones."""


def entry_point_group(kind: str) -> str:
    """The entry-point group of a device kind."""
    if kind not in KINDS:
        raise ValueError(f"unknown device kind {kind!r}; known: {', '.join(KINDS)}")
    return f"hapticlab.{kind}_backends"


def register_backend(kind: str, name: str, backend: type) -> None:
    """Register ``backend`` under ``name`` for ``kind`` at run time (wins over entry points)."""
    entry_point_group(kind)
    _registered[(kind, name)] = backend


def known_backends(kind: str) -> list[str]:
    """Names of the backends available for ``kind``, sorted."""
    group = entry_point_group(kind)
    names = {ep.name for ep in entry_points(group=group)}
    names.update(n for (k, n) in _registered if k == kind)
    return sorted(names)


def backend_class(kind: str, name: str) -> type:
    """The backend class registered as ``name`` for ``kind``.

    Raises
    ------
    UnknownBackendError
        With the list of known backends of that kind.
    """
    group = entry_point_group(kind)
    if (kind, name) in _registered:
        return _registered[(kind, name)]
    for ep in entry_points(group=group):
        if ep.name == name:
            return ep.load()
    known = ", ".join(known_backends(kind)) or "none"
    raise UnknownBackendError(f"unknown {kind} backend {name!r}; known: {known}")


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
        Resources shared between the backends of one rig (the simulated world,
        a CAN bus), created once by :meth:`get_shared`.
    """

    clock: Clock
    device: str = ""
    rate_hz: float = 1000.0
    sections: dict[str, Any] = field(default_factory=dict)
    shared: dict[str, Any] = field(default_factory=dict)

    def get_shared(self, key: str, factory: Callable[[], T]) -> T:
        """The shared resource ``key``, created by ``factory()`` on first use."""
        if key not in self.shared:
            self.shared[key] = factory()
        return self.shared[key]

    def for_device(self, device: str) -> BackendContext:
        """The same context naming another device (resources stay shared)."""
        return BackendContext(self.clock, device, self.rate_hz, self.sections, self.shared)
