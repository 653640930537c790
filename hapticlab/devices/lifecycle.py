"""The lifecycle every device shares (after ros2_control's hardware lifecycle).

::

    UNCONFIGURED --configure--> INACTIVE --activate--> ACTIVE
         ^                         |  ^                  |
         +--------cleanup----------+  +---deactivate-----+
    any --error--> FAULT --reset--> UNCONFIGURED
    any --shutdown--> FINALIZED

Readings are allowed in INACTIVE and ACTIVE; commands that move or change
anything only in ACTIVE. A refused command raises :class:`DeviceStateError`,
never passes silently. A backend exception during a transition or an
operation puts the device in FAULT and is raised as :class:`DeviceFault`.
"""

from __future__ import annotations

import enum
from collections.abc import Callable
from typing import Any, TypeVar

T = TypeVar("T")


class LifecycleState(str, enum.Enum):
    """Lifecycle states of a device."""

    UNCONFIGURED = "unconfigured"
    INACTIVE = "inactive"
    ACTIVE = "active"
    FAULT = "fault"
    FINALIZED = "finalized"


class DeviceError(RuntimeError):
    """Base class of device errors; ``device`` names the device."""

    def __init__(self, device: str, message: str) -> None:
        super().__init__(f"{device}: {message}")
        self.device = device


class DeviceStateError(DeviceError):
    """An operation was refused because the device is in the wrong state."""


class DeviceFault(DeviceError):
    """The device (or its backend) failed; the device is now in FAULT."""


class Device:
    """Lifecycle and error handling common to all devices.

    Subclasses hold a backend with the methods ``configure`` (returning a
    dict of identity information), ``activate``, ``deactivate``, ``cleanup``
    and ``reset_fault``; they guard their own operations with :meth:`_require`
    and run backend calls through :meth:`_call`.

    Parameters
    ----------
    name : str
        Device name (the key in the rig file).
    backend : object
        The backend implementing the device.
    backend_name : str
        Name the backend was registered under (for messages and tables).
    """

    kind = "device"

    def __init__(self, name: str, backend: Any, backend_name: str = "") -> None:
        self.name = name
        self.backend = backend
        self.backend_name = backend_name or type(backend).__name__
        self.state = LifecycleState.UNCONFIGURED
        self.fault_reason: str | None = None
        self.identity: dict[str, str] = {}

    # ------------------------------------------------------------------ helpers
    def _require(self, action: str, *states: LifecycleState) -> None:
        if self.state not in states:
            allowed = " or ".join(s.value for s in states)
            raise DeviceStateError(
                self.name, f"cannot {action} while {self.state.value} (needs {allowed})"
            )

    def _call(self, action: str, fn: Callable[..., T], *args: Any) -> T:
        """Run a backend call; any exception faults the device."""
        try:
            return fn(*args)
        except Exception as exc:  # noqa: BLE001 - every backend failure is a fault
            error = self._failed(action, exc)
            if error is exc:
                raise
            raise error from exc

    def _failed(self, action: str, exc: Exception) -> DeviceError:
        """The error to raise for a backend exception in ``action`` (the device faults)."""
        if isinstance(exc, DeviceError):
            if self.state is not LifecycleState.FAULT:
                self.state = LifecycleState.FAULT
            return exc
        self.set_fault(f"{action} failed: {exc}")
        return DeviceFault(self.name, f"{action} failed: {exc}")

    def set_fault(self, reason: str) -> None:
        """Enter FAULT with ``reason`` (for faults reported by readings or supervisors)."""
        self.state = LifecycleState.FAULT
        self.fault_reason = reason

    # ------------------------------------------------------------------ lifecycle
    def configure(self) -> None:
        """UNCONFIGURED -> INACTIVE: open the connection, read identity, set parameters."""
        self._require("configure", LifecycleState.UNCONFIGURED)
        self.identity = dict(self._call("configure", self.backend.configure) or {})
        self.state = LifecycleState.INACTIVE

    def activate(self) -> None:
        """INACTIVE -> ACTIVE: start cyclic communication; commands are accepted."""
        self._require("activate", LifecycleState.INACTIVE)
        self._call("activate", self.backend.activate)
        self.state = LifecycleState.ACTIVE

    def deactivate(self) -> None:
        """ACTIVE -> INACTIVE: stop commanding (stages are disabled first)."""
        self._require("deactivate", LifecycleState.ACTIVE)
        self._call("deactivate", self.backend.deactivate)
        self.state = LifecycleState.INACTIVE

    def cleanup(self) -> None:
        """INACTIVE -> UNCONFIGURED: release the connection."""
        self._require("clean up", LifecycleState.INACTIVE)
        self._call("cleanup", self.backend.cleanup)
        self.state = LifecycleState.UNCONFIGURED

    def reset(self) -> None:
        """FAULT -> UNCONFIGURED: clear the fault in the backend; configure again after."""
        self._require("reset", LifecycleState.FAULT)
        self._call("reset", self.backend.reset_fault)
        self.state = LifecycleState.UNCONFIGURED
        self.fault_reason = None

    def shutdown(self) -> None:
        """Any state -> FINALIZED, best effort and never raising: used by cleanup paths."""
        if self.state is LifecycleState.FINALIZED:
            return
        steps = []
        if self.state is LifecycleState.ACTIVE:
            steps.append(self.backend.deactivate)
        if self.state is not LifecycleState.UNCONFIGURED:
            steps.append(self.backend.cleanup)
        for step in steps:
            try:
                step()
            except Exception:  # noqa: BLE001, S110 - shutdown must go on
                pass
        self.state = LifecycleState.FINALIZED

    def bring_up(self) -> None:
        """Configure (if needed) and activate."""
        if self.state is LifecycleState.UNCONFIGURED:
            self.configure()
        if self.state is LifecycleState.INACTIVE:
            self.activate()

    def bring_down(self) -> None:
        """Deactivate (if active) and clean up (if inactive)."""
        if self.state is LifecycleState.ACTIVE:
            self.deactivate()
        if self.state is LifecycleState.INACTIVE:
            self.cleanup()

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.name!r}, {self.backend_name}, {self.state.value})"
