"""``ServoStage``: one linear axis of the manipulandum (SI units: m, m/s)."""

from __future__ import annotations

from hapticlab.devices.backends import SetpointDelay, StageBackend
from hapticlab.devices.lifecycle import (
    Device,
    DeviceError,
    DeviceStateError,
    LifecycleState,
)
from hapticlab.devices.readings import StageFeedback

_ACTIVE = LifecycleState.ACTIVE
_READABLE = (LifecycleState.INACTIVE, LifecycleState.ACTIVE)


class StageLimitError(DeviceError):
    """A setpoint outside the stage's travel limits was refused."""


class ServoStage(Device):
    """A linear servo stage: enable/disable, position setpoints, feedback, homing.

    Motion (``enable``, ``command_position``, ``home``) is accepted only in
    ACTIVE; ``command_position`` also needs the power stage enabled. Disabling
    is accepted in every state but FINALIZED, because it is the safe stop.

    Parameters
    ----------
    name : str
    backend : StageBackend
    backend_name : str
    travel : (float, float)
        Software travel limits in m; setpoints outside raise
        :class:`StageLimitError`.
    """

    kind = "stage"

    def __init__(
        self,
        name: str,
        backend: StageBackend,
        backend_name: str = "",
        travel: tuple[float, float] = (-0.2, 0.2),
    ) -> None:
        super().__init__(name, backend, backend_name)
        if not travel[0] < travel[1]:
            raise ValueError(f"{name}: travel {travel} must be (min, max) with min < max")
        self.travel = (float(travel[0]), float(travel[1]))
        self.enabled = False

    @property
    def setpoint_delay_s(self) -> float:
        """Time from :meth:`command_position` until the drive starts acting on it, s.

        The backend's :class:`~hapticlab.devices.backends.SetpointDelay` (0
        when it has not that capability): a CiA 402
        drive applies a synchronous RPDO at the next SYNC, one control period
        after it was sent. The admittance commands that much further ahead.
        """
        backend = self.backend
        return float(backend.setpoint_delay_s) if isinstance(backend, SetpointDelay) else 0.0

    def enable(self) -> None:
        """Power stage on; the stage holds where it is."""
        self._require("enable", _ACTIVE)
        self._call("enable", self.backend.enable)
        self.enabled = True

    def disable(self) -> None:
        """Power stage off. Never refused before FINALIZED; errors fault the device."""
        if self.state is LifecycleState.FINALIZED:
            raise DeviceStateError(self.name, "cannot disable while finalized")
        self.enabled = False
        if self.state is LifecycleState.UNCONFIGURED:
            return
        self._call("disable", self.backend.disable)

    def command_position(self, position_m: float, velocity_m_s: float = 0.0) -> None:
        """Position setpoint in m with velocity feed-forward in m/s (cyclic use)."""
        if self.state is not _ACTIVE or not self.enabled:
            self._require("command a position", _ACTIVE)
            raise DeviceStateError(self.name, "cannot command a position while disabled")
        lo, hi = self.travel
        if not lo <= position_m <= hi:
            raise StageLimitError(
                self.name, f"setpoint {position_m:.6f} m outside travel [{lo}, {hi}] m"
            )
        try:
            self.backend.write_setpoint(position_m, velocity_m_s)
        except Exception as exc:  # noqa: BLE001 - every backend failure is a fault
            error = self._failed("write a setpoint", exc)
            if error is exc:
                raise
            raise error from exc

    def read(self) -> StageFeedback:
        """Position, velocity, enable and fault state. A reported fault faults the device."""
        if self.state is not _ACTIVE and self.state is not LifecycleState.INACTIVE:
            self._require("read", *_READABLE)
        try:
            feedback = self.backend.read()
        except Exception as exc:  # noqa: BLE001 - every backend failure is a fault
            error = self._failed("read", exc)
            if error is exc:
                raise
            raise error from exc
        if feedback.fault is not None:
            self.enabled = False
            self.set_fault(feedback.fault)
        return feedback

    def home(self) -> None:
        """Run the homing procedure (blocking; the stage is enabled afterwards)."""
        self._require("home", _ACTIVE)
        self._call("home", self.backend.home)
        self.enabled = True

    def deactivate(self) -> None:
        """Disable the power stage, then ACTIVE -> INACTIVE."""
        self._require("deactivate", _ACTIVE)
        self.disable()
        super().deactivate()
