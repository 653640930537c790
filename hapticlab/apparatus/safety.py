"""The safety supervisor: always on, checked every control cycle.

It watches the measured handle state and the devices and reports the first
violated limit as a :class:`SafetyTrip`; the manipulandum then stops motion
safely (hold, then disable) and keeps recording. The limits come from the
rig file's ``safety:`` section (:class:`hapticlab.apparatus.config.SafetySection`).

Checks, in order:

- ``stage_fault``: a stage reports a fault (or raised one);
- ``workspace``: the handle leaves the workspace box;
- ``speed``: the handle speed exceeds the limit of the mode (``speed_limit``
  when the apparatus moves by itself, ``admittance_speed_limit`` when the
  participant drives it);
- ``force``: the horizontal force on the sensor exceeds ``force_limit``;
- ``saturation``: the force sensor reports a saturated channel;
- ``stale_sensor`` / ``stale_stage``: the sensor's sample counter or a
  stage's feedback time has not changed for ``stale_after_s``.

Trips raised from outside the cycle's checks (:meth:`Manipulandum.raise_trip
<hapticlab.apparatus.manipulandum.Manipulandum.raise_trip>`): ``device_fault`` (a
device raised), ``motion_capture`` (markers lost or no frames during a trial,
``markers_lost_after_s``) and ``operator``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from hapticlab.apparatus.config import SafetySection

TRIP_CODES = (
    "stage_fault",
    "device_fault",
    "workspace",
    "speed",
    "force",
    "saturation",
    "stale_sensor",
    "stale_stage",
    "motion_capture",
    "operator",
)
"""Reasons a trip can have (``operator``: an emergency stop asked by a person)."""


@dataclass(frozen=True)
class SafetyTrip:
    """Why and when the supervisor stopped the apparatus.

    Attributes
    ----------
    code : str
        One of :data:`TRIP_CODES`.
    message : str
        Operator-facing explanation with the measured value and the limit.
    time : float
        Clock time of the cycle that tripped, s.
    cycle : int
        Index of the control cycle that tripped.
    """

    code: str
    message: str
    time: float
    cycle: int

    def as_attrs(self) -> dict[str, str | float | int]:
        """The trip as HDF5-friendly attributes."""
        return asdict(self)


class SafetySupervisor:
    """Checks one cycle's measurements against the rig's limits.

    Parameters
    ----------
    limits : SafetySection
    workspace : ((float, float), (float, float))
        Allowed handle box per axis, m (apparatus frame).
    """

    def __init__(self, limits: SafetySection, workspace: tuple) -> None:
        self.limits = limits
        self.lo = np.array([workspace[0][0], workspace[1][0]], dtype=float)
        self.hi = np.array([workspace[0][1], workspace[1][1]], dtype=float)
        self._lo1, self._lo2 = float(self.lo[0]), float(self.lo[1])
        self._hi1, self._hi2 = float(self.hi[0]), float(self.hi[1])
        self._counter: int | None = None
        self._counter_since = 0.0
        self._stage_stamp: list[float | None] = [None, None]
        self._stage_since = [0.0, 0.0]
        # the limits as floats, for the common cycle's one condition (check)
        self._speed_limits = (float(limits.speed_limit), float(limits.admittance_speed_limit))
        self._force_limit = float(limits.force_limit)
        self._stale_after = float(limits.stale_after_s)

    def inside(self, x1: float, x2: float) -> bool:
        """True when the position (m, apparatus frame) lies inside the workspace box."""
        return self._lo1 <= x1 <= self._hi1 and self._lo2 <= x2 <= self._hi2

    def reset(self, t: float) -> None:
        """Forget the watchdog history (after a pause or a re-enable), at clock time t."""
        self._counter = None
        self._counter_since = t
        self._stage_stamp = [None, None]
        self._stage_since = [t, t]

    def check(
        self,
        t: float,
        cycle: int,
        x: np.ndarray,
        v: np.ndarray,
        f: np.ndarray,
        admittance: bool,
        sensor_counter: int,
        saturated: bool,
        stage_stamps: tuple[float, float],
        stage_faults: tuple[str | None, str | None],
    ) -> SafetyTrip | None:
        """The first violated limit this cycle, or None.

        Parameters
        ----------
        t : float
            Clock time, s.
        cycle : int
        x, v : (2,) arrays
            Handle position (m) and velocity (m/s), apparatus frame.
        f : (2,) array
            Horizontal force on the sensor, N.
        admittance : bool
            True while the participant drives the handle.
        sensor_counter : int
            Force-sensor sample counter.
        saturated : bool
            Force-sensor saturation flag.
        stage_stamps : (float, float)
            Timestamps of the two stages' feedback, s.
        stage_faults : (str or None, str or None)
        """
        lim = self.limits
        # the common cycle, every check passed, in one condition on Python floats
        # (the same comparisons as below; any failure takes the detailed path)
        x1, x2 = float(x[0]), float(x[1])
        v1, v2 = float(v[0]), float(v[1])
        f1, f2 = float(f[0]), float(f[1])
        if (
            stage_faults[0] is None
            and stage_faults[1] is None
            and self._lo1 <= x1 <= self._hi1
            and self._lo2 <= x2 <= self._hi2
            and not math.hypot(v1, v2) > self._speed_limits[admittance]
            and not math.hypot(f1, f2) > self._force_limit
            and not saturated
        ):
            if sensor_counter != self._counter:
                self._counter = sensor_counter
                self._counter_since = t
            elif t - self._counter_since > self._stale_after:
                return self._stale_sensor(t, cycle, sensor_counter)
            s1, s2 = stage_stamps
            stamps, since = self._stage_stamp, self._stage_since
            if s1 != stamps[0]:
                stamps[0] = s1
                since[0] = t
            elif t - since[0] > self._stale_after:
                return self._stale_stage(t, cycle, 0)
            if s2 != stamps[1]:
                stamps[1] = s2
                since[1] = t
            elif t - since[1] > self._stale_after:
                return self._stale_stage(t, cycle, 1)
            return None
        for axis, fault in enumerate(stage_faults):
            if fault is not None:
                return SafetyTrip("stage_fault", f"stage x{axis + 1} fault: {fault}", t, cycle)
        if not self.inside(float(x[0]), float(x[1])):
            return SafetyTrip(
                "workspace",
                f"handle at [{x[0]:+.4f}, {x[1]:+.4f}] m left the workspace "
                f"[{self.lo[0]}, {self.hi[0]}] x [{self.lo[1]}, {self.hi[1]}] m",
                t,
                cycle,
            )
        speed = math.hypot(float(v[0]), float(v[1]))
        limit = lim.admittance_speed_limit if admittance else lim.speed_limit
        if speed > limit:
            mode = "admittance" if admittance else "position"
            return SafetyTrip(
                "speed",
                f"handle speed {speed:.3f} m/s above the {mode}-mode limit {limit} m/s",
                t,
                cycle,
            )
        force = math.hypot(float(f[0]), float(f[1]))
        if force > lim.force_limit:
            return SafetyTrip(
                "force", f"force {force:.1f} N above the limit {lim.force_limit} N", t, cycle
            )
        if saturated:
            return SafetyTrip("saturation", "force sensor saturated", t, cycle)
        if sensor_counter != self._counter:
            self._counter = sensor_counter
            self._counter_since = t
        elif t - self._counter_since > lim.stale_after_s:
            return self._stale_sensor(t, cycle, sensor_counter)
        for axis, stamp in enumerate(stage_stamps):
            if stamp != self._stage_stamp[axis]:
                self._stage_stamp[axis] = stamp
                self._stage_since[axis] = t
            elif t - self._stage_since[axis] > lim.stale_after_s:
                return self._stale_stage(t, cycle, axis)
        return None

    def _stale_sensor(self, t: float, cycle: int, sensor_counter: int) -> SafetyTrip:
        limit = self.limits.stale_after_s
        return SafetyTrip(
            "stale_sensor",
            f"force sensor sample {sensor_counter} unchanged for "
            f"{1e3 * (t - self._counter_since):.1f} ms (limit {1e3 * limit} ms)",
            t,
            cycle,
        )

    def _stale_stage(self, t: float, cycle: int, axis: int) -> SafetyTrip:
        return SafetyTrip(
            "stale_stage",
            f"stage x{axis + 1} feedback unchanged for "
            f"{1e3 * (t - self._stage_since[axis]):.1f} ms",
            t,
            cycle,
        )
