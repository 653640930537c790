"""``ForceSensor``: the 6-axis force/torque sensor under the handle (N, N m)."""

from __future__ import annotations

import numpy as np

from hapticlab.devices.backends import ForceSensorBackend, GroupDelay, PeriodMean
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

    @property
    def group_delay_s(self) -> float:
        """Delay of the measured force behind the instant it is read, s.

        The backend's :class:`~hapticlab.devices.backends.GroupDelay` (0 when
        it has not that capability): the sensor's
        filter or averaging and its latency. The session file stores it and
        the analysis advances the force by it (``docs/data-format.md``).
        """
        backend = self.backend
        return float(backend.group_delay_s) if isinstance(backend, GroupDelay) else 0.0

    @property
    def records_period_mean(self) -> bool:
        """True when the sensor reports, besides its newest sample, the mean of the
        samples of each control period (a backend with the capability
        :class:`~hapticlab.devices.backends.PeriodMean` that has it on).

        Then :meth:`read`'s newest sample feeds the control loop (no averaging
        delay in the admittance) and :meth:`period_mean` is what a session
        records; :attr:`group_delay_s` is the delay of that mean.
        """
        backend = self.backend
        return isinstance(backend, PeriodMean) and bool(backend.records_period_mean)

    def period_mean(self) -> np.ndarray:
        """Mean wrench of the control period's samples at the last :meth:`read`,
        ``[fx, fy, fz, mx, my, mz]`` in N and N m; only when
        :attr:`records_period_mean`."""
        return self.backend.period_mean()

    def read(self) -> WrenchSample:
        """The newest wrench sample (the force of the handle on the sensor)."""
        if self.state is not LifecycleState.ACTIVE and self.state is not LifecycleState.INACTIVE:
            self._require("read", *_READABLE)
        try:
            return self.backend.read()
        except Exception as exc:  # noqa: BLE001 - every backend failure is a fault
            error = self._failed("read", exc)
            if error is exc:
                raise
            raise error from exc

    def tare(self) -> None:
        """Zero the sensor at its present load (nobody touching the handle)."""
        self._require("tare", LifecycleState.ACTIVE)
        self._call("tare", self.backend.tare)
