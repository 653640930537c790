"""The manipulandum's devices in one read and one command per control cycle.

When the two stages' and the force sensor's backends share a
:class:`~hapticlab.devices.backends.FusedIO` (the simulated backends on one world),
:class:`FusedDevices` reads all three in one call and commands both stages in one
call, with the front ends' checks (lifecycle state, enable, travel) in front. It gives
the same values as the devices' own ``read`` and ``command_position``; whenever a
device is not in the plain case (not ACTIVE, disabled, a setpoint outside the travel,
a fault, an injected fault, a delayed reading) it declines and the caller uses the
devices one by one, which raise and fault as always.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from hapticlab.devices.backends import FusedCycle, FusedIO
from hapticlab.devices.force_sensor import ForceSensor
from hapticlab.devices.lifecycle import LifecycleState
from hapticlab.devices.stage import ServoStage

_ACTIVE = LifecycleState.ACTIVE


class FusedDevices:
    """Two stages and a force sensor behind one :class:`FusedIO`.

    Parameters
    ----------
    stages : (ServoStage, ServoStage)
        The x1 and x2 axes.
    force_sensor : ForceSensor
    io : FusedIO
        Their backends' shared reader and commander.
    """

    def __init__(self, stages: Sequence[ServoStage], force_sensor: ForceSensor, io: FusedIO):
        self.stages = (stages[0], stages[1])
        self.force_sensor = force_sensor
        self.io = io
        (self._lo1, self._hi1), (self._lo2, self._hi2) = stages[0].travel, stages[1].travel

    def read(self, xv: np.ndarray, wrench: np.ndarray) -> tuple[int, bool, float] | None:
        """Read both stages and the sensor (:meth:`FusedIO.read`): ``[x1, x2, xd1, xd2]``
        into ``xv``, the wrench into ``wrench``; ``(counter, saturated, timestamp)``, or
        None when a device must be read on its own."""
        s1, s2 = self.stages
        if s1.state is not _ACTIVE or s2.state is not _ACTIVE:
            return None
        if self.force_sensor.state is not _ACTIVE:
            return None
        return self.io.read(xv, wrench)

    def command(self, x1: float, v1: float, x2: float, v2: float) -> bool:
        """Both setpoints (m, m/s) in one call; False, with nothing sent, when a stage
        must be commanded on its own (it then raises as ``command_position`` does)."""
        s1, s2 = self.stages
        if not (
            s1.enabled
            and s2.enabled
            and s1.state is _ACTIVE
            and s2.state is _ACTIVE
            and self._lo1 <= x1 <= self._hi1
            and self._lo2 <= x2 <= self._hi2
        ):
            return False
        return self.io.command(x1, v1, x2, v2)


def fused_devices(stages: Sequence[ServoStage], force_sensor: ForceSensor) -> FusedDevices | None:
    """The devices' :class:`FusedDevices` when their backends offer one
    (:class:`~hapticlab.devices.backends.FusedCycle`), else None."""
    backends = (stages[0].backend, stages[1].backend)
    sensor = force_sensor.backend
    if not all(isinstance(b, FusedCycle) for b in (*backends, sensor)):
        return None
    io = sensor.fused_cycle(backends, sensor)
    return None if io is None else FusedDevices(stages, force_sensor, io)
