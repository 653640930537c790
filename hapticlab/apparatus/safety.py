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

The limits of a cycle (:func:`limits_hold`) and the watchdogs (:func:`watchdog_update`)
are one implementation for two callers: the manipulandum's compiled control cycle
(:mod:`hapticlab.apparatus.control_cycle`, which numba compiles them into) and
:meth:`SafetySupervisor.check` (plain Python); the watchdogs' state is one float64 array
(:attr:`SafetySupervisor.watch`, NaN for "not seen yet"). Compiled and in Python the
speed and force ``hypot`` may differ in the last bit, which matters only at a limit.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
from numba.extending import register_jitable

from hapticlab.apparatus.config import SafetySection

STORE_SIZE = 14
"""Values of a supervisor's store: the limits (8, :attr:`SafetySupervisor.limit_values`),
then the watchdogs' state (6, :attr:`SafetySupervisor.watch`)."""
W_COUNTER, W_COUNTER_SINCE, W_STAMP, W_SINCE = 0, 1, 2, 4
"""Offsets in the watchdogs' state: the sensor counter last seen and since when, the
two stages' feedback timestamps last seen (2) and since when (2)."""
STALE_SENSOR, STALE_STAGE_1, STALE_STAGE_2 = 1, 2, 3
""":func:`watchdog_update`'s codes of a stale reading (0: none)."""


@register_jitable
def limits_hold(x1, x2, v1, v2, f1, f2, saturated, lo1, hi1, lo2, hi2, speed_limit, force_limit):
    """True when the handle is inside the workspace box, its speed ``hypot(v)`` at most
    ``speed_limit``, the force ``hypot(f)`` at most ``force_limit`` and the sensor not
    saturated (m, m/s, N)."""
    return (
        lo1 <= x1 <= hi1
        and lo2 <= x2 <= hi2
        and not math.hypot(v1, v2) > speed_limit
        and not math.hypot(f1, f2) > force_limit
        and not saturated
    )


@register_jitable
def watchdog_update(watch, t, counter, s1, s2, stale_after):
    """Update the watchdogs ``watch`` at clock time ``t`` (s) with the sensor counter and
    the stages' feedback timestamps ``s1``, ``s2``; a value that changed restarts its
    watchdog. Returns the first stale reading (:data:`STALE_SENSOR`, ...; unchanged for
    more than ``stale_after`` s) or 0; after a stale one the later ones are not updated."""
    if counter != watch[W_COUNTER]:
        watch[W_COUNTER] = counter
        watch[W_COUNTER_SINCE] = t
    elif t - watch[W_COUNTER_SINCE] > stale_after:
        return STALE_SENSOR
    if s1 != watch[W_STAMP]:
        watch[W_STAMP] = s1
        watch[W_SINCE] = t
    elif t - watch[W_SINCE] > stale_after:
        return STALE_STAGE_1
    if s2 != watch[W_STAMP + 1]:
        watch[W_STAMP + 1] = s2
        watch[W_SINCE + 1] = t
    elif t - watch[W_SINCE + 1] > stale_after:
        return STALE_STAGE_2
    return 0


@register_jitable
def limits_and_watchdogs(
    watch, t, x1, x2, v1, v2, f1, f2, saturated, counter, s1, s2, limits, admittance
):
    """One cycle's checks when no stage reports a fault: -1 when a limit fails (nothing
    updated), else :func:`watchdog_update`'s code. ``limits`` is
    :attr:`SafetySupervisor.limit_values`."""
    speed_limit = limits[5] if admittance else limits[4]
    if not limits_hold(
        x1,
        x2,
        v1,
        v2,
        f1,
        f2,
        saturated,
        limits[0],
        limits[1],
        limits[2],
        limits[3],
        speed_limit,
        limits[6],
    ):
        return -1
    return watchdog_update(watch, t, counter, s1, s2, limits[7])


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
    store : (STORE_SIZE,) float64 array, optional
        Where the limits and the watchdogs' state live (default: an array of its own;
        the manipulandum passes a part of its control buffer).
    """

    def __init__(
        self, limits: SafetySection, workspace: tuple, store: np.ndarray | None = None
    ) -> None:
        self.limits = limits
        self.lo = np.array([workspace[0][0], workspace[1][0]], dtype=float)
        self.hi = np.array([workspace[0][1], workspace[1][1]], dtype=float)
        self._lo1, self._lo2 = float(self.lo[0]), float(self.lo[1])
        self._hi1, self._hi2 = float(self.hi[0]), float(self.hi[1])
        self.store = np.zeros(STORE_SIZE) if store is None else store
        self.limit_values = self.store[:8]
        self.limit_values[:] = np.array(
            [
                self._lo1,
                self._hi1,
                self._lo2,
                self._hi2,
                limits.speed_limit,
                limits.admittance_speed_limit,
                limits.force_limit,
                limits.stale_after_s,
            ],
            dtype=float,
        )
        """``[lo1, hi1, lo2, hi2, speed_limit, admittance_speed_limit, force_limit,
        stale_after_s]`` (m, m/s, N, s) for the compiled checks."""
        self.watch = self.store[8:]
        self.watch[:] = (np.nan, 0.0, np.nan, np.nan, 0.0, 0.0)
        """The watchdogs' state (:data:`W_COUNTER`, ...; NaN: not seen since the reset)."""

    def inside(self, x1: float, x2: float) -> bool:
        """True when the position (m, apparatus frame) lies inside the workspace box."""
        return self._lo1 <= x1 <= self._hi1 and self._lo2 <= x2 <= self._hi2

    def reset(self, t: float) -> None:
        """Forget the watchdog history (after a pause or a re-enable), at clock time t."""
        w = self.watch
        w[W_COUNTER] = w[W_STAMP] = w[W_STAMP + 1] = np.nan
        w[W_COUNTER_SINCE] = w[W_SINCE] = w[W_SINCE + 1] = t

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
        s1, s2 = stage_stamps
        if stage_faults[0] is None and stage_faults[1] is None:
            code = limits_and_watchdogs(
                self.watch,
                t,
                float(x[0]),
                float(x[1]),
                float(v[0]),
                float(v[1]),
                float(f[0]),
                float(f[1]),
                bool(saturated),
                float(sensor_counter),
                float(s1),
                float(s2),
                self.limit_values,
                bool(admittance),
            )
            if code >= 0:  # every limit holds: the watchdogs' verdict
                return self.stale_trip(code, t, cycle, sensor_counter)
        # a limit failed: name it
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
        # every limit holds after all (the compiled hypot and Python's may differ in
        # the last bit at a limit): the watchdogs decide
        code = watchdog_update(
            self.watch, t, float(sensor_counter), float(s1), float(s2), lim.stale_after_s
        )
        return self.stale_trip(code, t, cycle, sensor_counter)

    def stale_trip(self, code: int, t: float, cycle: int, sensor_counter: int) -> SafetyTrip | None:
        """The trip of :func:`watchdog_update`'s ``code`` (None for 0) at clock time ``t``
        (s) in ``cycle``."""
        if code == 0:
            return None
        if code == STALE_SENSOR:
            return self._stale_sensor(t, cycle, sensor_counter)
        return self._stale_stage(t, cycle, code - STALE_STAGE_1)

    def _stale_sensor(self, t: float, cycle: int, sensor_counter: int) -> SafetyTrip:
        limit = self.limits.stale_after_s
        return SafetyTrip(
            "stale_sensor",
            f"force sensor sample {sensor_counter} unchanged for "
            f"{1e3 * (t - self.watch[W_COUNTER_SINCE]):.1f} ms (limit {1e3 * limit} ms)",
            t,
            cycle,
        )

    def _stale_stage(self, t: float, cycle: int, axis: int) -> SafetyTrip:
        return SafetyTrip(
            "stale_stage",
            f"stage x{axis + 1} feedback unchanged for "
            f"{1e3 * (t - self.watch[W_SINCE + axis]):.1f} ms",
            t,
            cycle,
        )
