"""The methods a backend implements, one protocol per device kind.

A backend is the only code that talks to hardware (or to the simulated
world); the device classes in :mod:`hapticlab.devices.stage`,
:mod:`~hapticlab.devices.force_sensor` and :mod:`~hapticlab.devices.motion_capture`
add the lifecycle, the checks and the units contract on top. Backends take
and return SI units and convert to counts or raw values themselves.

Every backend also offers the lifecycle hooks ``configure() -> dict``
(identity information such as vendor, model, serial, firmware),
``activate()``, ``deactivate()``, ``cleanup()`` and ``reset_fault()``.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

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

    A backend may also define ``setpoint_delay_s`` (float, s): the time from
    :meth:`write_setpoint` until the drive acts on the setpoint (a CiA 402
    drive with synchronous RPDOs: one SYNC period). Missing means 0.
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

    A backend may also define ``group_delay_s`` (float, s): how far the
    content of a sample lags the instant it is read (the sensor's filter or
    averaging and its latency). Missing means 0.

    A backend that decimates a faster stream may also define
    ``records_period_mean`` (True) and ``period_mean()``: the mean wrench of
    the control period's samples at its last ``read``, which a session
    records while the control loop uses the newest sample;
    ``group_delay_s`` is then the delay of that mean.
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
