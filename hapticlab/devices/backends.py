"""The methods a backend implements, one protocol per device kind.

A backend is the only code that talks to hardware (or to the simulated
world); the device classes in :mod:`hapticlab.devices.stage`,
:mod:`~hapticlab.devices.force_sensor` and :mod:`~hapticlab.devices.motion_capture`
add the lifecycle, the checks and the units contract on top. Backends take
and return SI units and convert to counts or raw values themselves.

Every backend also offers the lifecycle hooks ``configure() -> dict``
(identity information such as vendor, model, serial, firmware),
``activate()``, ``deactivate()``, ``cleanup()`` and ``reset_fault()``.

Optional features are typed capabilities, each a ``runtime_checkable``
protocol that a backend (or its class) satisfies by defining the member:
:class:`SetpointDelay`, :class:`GroupDelay`, :class:`PeriodMean`,
:class:`RigCheck`, :class:`WorldUser` and :class:`FusedCycle`. The device front
ends ask ``isinstance(backend, ...)`` instead of looking attributes up by name.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np

from hapticlab.devices.readings import MocapFrame, StageFeedback, WrenchSample


@runtime_checkable
class LifecycleBackend(Protocol):
    def configure(self) -> dict[str, str]: ...
    def activate(self) -> None: ...
    def deactivate(self) -> None: ...
    def cleanup(self) -> None: ...
    def reset_fault(self) -> None: ...


@runtime_checkable
class StageBackend(LifecycleBackend, Protocol):
    """One linear servo axis.

    A backend may also have the capability :class:`SetpointDelay`.
    """

    def enable(self) -> None:
        """Power stage on; the drive holds its current position."""
        ...

    def disable(self) -> None:
        """Power stage off (must work in any state, it is the safe stop)."""
        ...

    def write_setpoint(self, position_m: float, velocity_m_s: float) -> None:
        """Cyclic synchronous position setpoint with velocity feed-forward."""
        ...

    def read(self) -> StageFeedback: ...

    def home(self) -> None:
        """Establish the position reference (blocking until done)."""
        ...


@runtime_checkable
class ForceSensorBackend(LifecycleBackend, Protocol):
    """A 6-axis force/torque sensor.

    A backend may also have the capabilities :class:`GroupDelay` and
    :class:`PeriodMean`.
    """

    full_scale: tuple[float, ...]
    """Full scale of the six channels, N and N m."""

    def read(self) -> WrenchSample: ...

    def tare(self) -> None:
        """Zero the sensor at the current load (bias removal)."""
        ...


@runtime_checkable
class MotionCaptureBackend(LifecycleBackend, Protocol):
    """A motion-capture system streaming labelled markers and rigid bodies."""

    marker_names: tuple[str, ...]

    def read(self) -> MocapFrame:
        """The newest frame."""
        ...


# ---------------------------------------------------------------------------- capabilities
@runtime_checkable
class SetpointDelay(Protocol):
    """A stage backend whose drive acts on a setpoint some time after it is written.

    ``setpoint_delay_s`` (float, s): the time from ``write_setpoint`` until the
    drive acts on the setpoint (a CiA 402 drive with synchronous RPDOs: one
    SYNC period). A backend without it has no delay.
    """

    setpoint_delay_s: float


@runtime_checkable
class GroupDelay(Protocol):
    """A force-sensor backend whose samples lag the instant they are read.

    ``group_delay_s`` (float, s): the delay of a sample's content (the
    sensor's filter or averaging and its latency). A backend without it has
    no delay.
    """

    group_delay_s: float


@runtime_checkable
class PeriodMean(Protocol):
    """A force-sensor backend that decimates a faster stream.

    When ``records_period_mean`` is True, ``period_mean()`` is the mean wrench
    of the control period's samples at the last ``read``, which a session
    records while the control loop uses the newest sample; the backend's
    ``group_delay_s`` is then the delay of that mean.
    """

    records_period_mean: bool

    def period_mean(self) -> np.ndarray: ...


@runtime_checkable
class RigCheck(Protocol):
    """A backend class that checks its options against the rest of the rig.

    ``check_in_rig(options, rate_hz, sections)`` is a classmethod that raises
    ``ValueError`` when the options do not fit the rig (the loop rate, another
    section); the rig runs it when the file is loaded, before anything is built.
    """

    def check_in_rig(self, options: Any, rate_hz: float, sections: dict[str, Any]) -> None: ...


@runtime_checkable
class WorldUser(Protocol):
    """A backend or emulator class that runs on the rig's simulated world.

    With ``uses_world`` True the rig builds its world (``rig.world``,
    ``context.world``) before the devices, even when the file has no
    ``simulation:`` section (the world then takes its defaults).
    """

    uses_world: bool


@runtime_checkable
class FusedIO(Protocol):
    """The two stages and the force sensor of a manipulandum read in one call and
    commanded in one call (:class:`FusedCycle`), with the same results as their own
    ``read`` and ``write_setpoint`` in the manipulandum's order (stage x1, stage x2,
    sensor; x1, x2)."""

    def read(self, xv: np.ndarray, wrench: np.ndarray) -> tuple[int, bool, float] | None:
        """Write ``[x1, x2, xd1, xd2]`` (m, m/s) into ``xv`` and the wrench into
        ``wrench``; return the sensor's counter, its saturation flag and the stages'
        timestamp (s). None, with nothing read, when a device is not in the plain case
        this call covers (then each is read on its own)."""
        ...

    def command(self, x1: float, v1: float, x2: float, v2: float) -> bool:
        """Both stages' setpoints (m, m/s); False, with nothing written, when a stage
        is not in the plain case (then each is commanded on its own)."""
        ...


@runtime_checkable
class FusedCycle(Protocol):
    """A stage or force-sensor backend that can serve the manipulandum's devices
    together (the simulated backends on one world): ``fused_cycle(stages, sensor)``
    takes the two stage backends (x1, x2) and the sensor backend and gives their
    :class:`FusedIO`, or None when they do not share one."""

    def fused_cycle(self, stages: tuple[Any, Any], sensor: Any) -> FusedIO | None: ...


__all__ = [
    "ForceSensorBackend",
    "FusedCycle",
    "FusedIO",
    "GroupDelay",
    "LifecycleBackend",
    "MotionCaptureBackend",
    "PeriodMean",
    "RigCheck",
    "SetpointDelay",
    "StageBackend",
    "WorldUser",
]
