"""``ForceSensor``: the 6-axis force/torque sensor under the handle (N, N m)."""

from __future__ import annotations

from hapticlab.devices.backends import ForceSensorBackend
from hapticlab.devices.lifecycle import Device, LifecycleState
from hapticlab.devices.readings import WrenchSample

_READABLE = (LifecycleState.INACTIVE, LifecycleState.ACTIVE)


class ForceSensor(Device):
    """A force/torque sensor: wrench, bias removal (tare), saturation, sample counter.

    Readings are allowed in INACTIVE and ACTIVE; ``tare`` changes the sensor's
    state and needs ACTIVE.
    """

    kind = "force_sensor"

    def __init__(self, name: str, backend: ForceSensorBackend, backend_name: str = "") -> None:
        super().__init__(name, backend, backend_name)

    @property
    def full_scale(self) -> tuple[float, ...]:
        """Full scale of ``[fx, fy, fz, mx, my, mz]`` in N and N m."""
        return tuple(self.backend.full_scale)

    def read(self) -> WrenchSample:
        """The newest wrench sample (the force of the handle on the sensor)."""
        self._require("read", *_READABLE)
        return self._call("read", self.backend.read)

    def tare(self) -> None:
        """Zero the sensor at its present load (nobody touching the handle)."""
        self._require("tare", LifecycleState.ACTIVE)
        self._call("tare", self.backend.tare)
