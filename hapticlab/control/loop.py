"""Fixed-rate control loop with per-cycle timing statistics.

:class:`ControlLoop` calls a step function once per period of a
:class:`~hapticlab.clock.Clock`, at the scheduled times
``t_k = t0 + k / rate_hz``, measures how well it kept the schedule and returns
the summary as a :class:`LoopTiming`. Semantics, the overrun policy and the
meaning of every statistic are in ``docs/control-loop.md``.
"""

from __future__ import annotations

import gc
import math
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np

from hapticlab.clock import Clock

from .realtime import RealtimeStatus, request_realtime, restore_scheduling

Step = Callable[[int, float], bool]
"""``step(k, t) -> keep_going``: cycle index and its scheduled time in s."""

DEFAULT_CAPACITY = 65536
"""Cycles preallocated when neither ``max_cycles`` nor ``duration_s`` bounds the run."""

# With a real clock the GIL switch interval is lowered to period / 20 (>= 10 µs) during a run.
# With the default 5 ms interval a busy Python thread holds the GIL for whole periods and the
# loop loses most of its cycles (measured in docs/control-loop.md).


@dataclass(frozen=True)
class LoopTiming:
    """Timing summary of one :meth:`ControlLoop.run`.

    Times ending in ``_us`` are microseconds, rounded to the nanosecond; the
    clock's times are used for periods and lateness, :func:`time.perf_counter`
    (wall time) for compute durations, so with a simulated clock jitter and
    lateness are 0 while compute times are real. Statistics of an empty set
    (no cycle, or one cycle for the period jitter) are 0.

    Attributes
    ----------
    rate_hz : float
        Nominal rate.
    cycles : int
        Step calls that returned (a step that raised is not counted).
    duration_s : float
        Clock time from t0 to the end of the run: the deadline after the last
        cycle (or the end of its step, if later; or the exception).
    achieved_rate_hz : float
        ``(cycles - 1) / (last start - first start)``; 0 for fewer than two
        cycles.
    period_jitter_us_p50, period_jitter_us_p99, period_jitter_us_max : float
        ``|start[k+1] - start[k] - 1/rate_hz|`` over successive cycle starts.
    lateness_us_p50, lateness_us_p99, lateness_us_max : float
        Cycle start minus its scheduled deadline (before any re-anchoring).
    compute_us_p50, compute_us_p99, compute_us_max : float
        Wall time spent in the step function.
    overruns : int
        Cycles that are a late start or a compute overrun (or both; each cycle
        counted once).
    late_starts : int
        Cycles that started more than one period after their deadline (each
        skips the deadlines it missed).
    compute_overruns : int
        Cycles whose step took longer than one period (wall time).
    skipped_deadlines : int
        Deadlines of the schedule that passed without a cycle, because of late
        starts: ``floor(lateness / period)`` summed over the late starts.
    realtime_requested, realtime_granted : bool
        Whether ``SCHED_FIFO`` was asked for and obtained.
    realtime_message : str
        :attr:`RealtimeStatus.message`, or "" when not requested.
    clock : str
        ``"simulated"`` or ``"realtime"``.
    """

    rate_hz: float
    cycles: int
    duration_s: float
    achieved_rate_hz: float
    period_jitter_us_p50: float
    period_jitter_us_p99: float
    period_jitter_us_max: float
    lateness_us_p50: float
    lateness_us_p99: float
    lateness_us_max: float
    compute_us_p50: float
    compute_us_p99: float
    compute_us_max: float
    overruns: int
    late_starts: int
    compute_overruns: int
    skipped_deadlines: int
    realtime_requested: bool
    realtime_granted: bool
    realtime_message: str
    clock: str

    def as_attrs(self, prefix: str = "") -> dict[str, float | int | str | bool]:
        """The fields as plain Python scalars, keys prefixed, for HDF5 attributes.

        Parameters
        ----------
        prefix : str
            Prepended to every key, e.g. ``"loop_"``.
        """
        return {prefix + key: value for key, value in asdict(self).items()}


def _stats_us(values: np.ndarray) -> tuple[float, float, float]:
    """(p50, p99, max) of ``values`` (s) in µs rounded to ns; zeros when empty."""
    if values.size == 0:
        return 0.0, 0.0, 0.0
    p50, p99 = np.percentile(values, [50.0, 99.0])
    vmax = np.max(values)
    return tuple(round(float(v) * 1e6, 3) for v in (p50, p99, vmax))  # type: ignore[return-value]


class ControlLoop:
    """Call a step function at a fixed rate on a clock.

    Parameters
    ----------
    clock : Clock
        Time source; :class:`~hapticlab.clock.SimulatedClock` runs as fast as
        the step allows, :class:`~hapticlab.clock.RealTimeClock` in real time.
    rate_hz : float
        Nominal rate (> 0).
    realtime : bool
        Request ``SCHED_FIFO`` for the calling thread during :meth:`run`
        (:func:`~hapticlab.control.realtime.request_realtime`) and restore the
        previous policy afterwards. A refusal is recorded in the timing, not
        raised.
    max_cycles_hint : int or None
        Cycles to preallocate timing arrays for when a run has neither
        ``max_cycles`` nor ``duration_s`` (default 65536; the arrays double
        when full, which costs one copy in the cycle that fills them).
    pause_gc : bool or None
        Disable Python's cyclic garbage collector during the run (after one
        collection), so that no collection of the old generations lands in a
        cycle. Default: the value of ``realtime``.

    Notes
    -----
    With a real-time (non-simulated) clock the run also lowers the
    interpreter's GIL switch interval (:func:`sys.setswitchinterval`) to a
    twentieth of the period, at least 10 µs and at most the current value,
    and restores it afterwards, so that another Python thread holding the
    GIL, e.g. a recorder's writer, delays a cycle by about that much instead
    of up to 5 ms.
    """

    def __init__(
        self,
        clock: Clock,
        rate_hz: float,
        *,
        realtime: bool = False,
        max_cycles_hint: int | None = None,
        pause_gc: bool | None = None,
    ) -> None:
        rate_hz = float(rate_hz)
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"rate_hz must be a positive number, got {rate_hz}")
        if max_cycles_hint is not None and max_cycles_hint < 1:
            raise ValueError(f"max_cycles_hint must be >= 1, got {max_cycles_hint}")
        self.clock = clock
        self.rate_hz = rate_hz
        self.period_s = 1.0 / rate_hz
        self.realtime = bool(realtime)
        self.max_cycles_hint = max_cycles_hint
        self.pause_gc = self.realtime if pause_gc is None else bool(pause_gc)
        self._stop_requested = False
        self._running = threading.Lock()
        self._timing: LoopTiming | None = None
        self._n = 0
        self._starts = np.empty(0)
        self._compute = np.empty(0, dtype=np.float32)
        self._lateness = np.empty(0)

    # -- control ------------------------------------------------------------------

    def stop(self) -> None:
        """End the current run before its next cycle.

        Safe from another thread or from inside the step; the flag is checked
        at the top of every cycle, so a step that calls it is the last one. A
        call before :meth:`run` starts has no effect (each run clears it).
        """
        self._stop_requested = True

    @property
    def timing(self) -> LoopTiming | None:
        """Timing of the last finished run (also after a run ended by an exception)."""
        return self._timing

    def cycle_times(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-cycle timing of the last run, for storage.

        Returns
        -------
        start_times : ndarray, shape (cycles,), float64
            Clock time at which each cycle's step was called, s.
        compute_durations : ndarray, shape (cycles,), float32
            Wall time of each step, s.
        """
        n = self._n
        return self._starts[:n].copy(), self._compute[:n].copy()

    def recent_cycles(self, end: int, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Timing of cycles ``[end - n, end)`` of the run in progress, for a monitor thread.

        The step receives ``k``; a monitor told ``end = k`` reads the cycles
        before it while the loop runs (copies, no lock: the loop never waits
        for a reader). Returns start times (s), compute durations (s) and
        lateness (s), shortened where fewer cycles exist.
        """
        starts, compute, lateness = self._starts, self._compute, self._lateness
        end = max(0, min(int(end), starts.size, compute.size, lateness.size))
        lo = max(0, end - int(n))
        return starts[lo:end].copy(), compute[lo:end].copy(), lateness[lo:end].copy()

    def cycle_lateness(self) -> np.ndarray:
        """Per-cycle start minus deadline of the last run, s (float64, shape (cycles,))."""
        return self._lateness[: self._n].copy()

    # -- run ----------------------------------------------------------------------

    def _capacity(self, duration_s: float | None, max_cycles: int | None) -> int:
        bounds = []
        if max_cycles is not None:
            bounds.append(max_cycles)
        if duration_s is not None:
            # At most ceil(duration * rate) grid deadlines lie in [0, duration);
            # re-anchoring only moves deadlines later. +1 for rounding.
            bounds.append(math.ceil(duration_s * self.rate_hz) + 1)
        if bounds:
            return max(1, min(bounds))
        return self.max_cycles_hint or DEFAULT_CAPACITY

    def _allocate(self, capacity: int) -> None:
        self._starts = np.empty(capacity, dtype=np.float64)
        self._compute = np.empty(capacity, dtype=np.float32)
        self._lateness = np.empty(capacity, dtype=np.float64)

    def _grow(self) -> None:
        n = self._starts.size
        for name in ("_starts", "_compute", "_lateness"):
            old = getattr(self, name)
            new = np.empty(2 * n, dtype=old.dtype)
            new[:n] = old
            setattr(self, name, new)

    def run(
        self,
        step: Step,
        *,
        duration_s: float | None = None,
        max_cycles: int | None = None,
    ) -> LoopTiming:
        """Run ``step`` once per period until it returns False or a bound is hit.

        Cycle ``k`` waits for its deadline ``t_k = t0 + k / rate_hz`` (``t0``
        is ``clock.now()`` at the start), calls ``step(k, t_k)`` and records its
        start and compute time. A cycle that starts more than one period late
        takes the latest deadline of the grid that has passed (it is passed
        that ``t``, at most one period before its start; the grid keeps its
        phase, so the simulated world's samples stay aligned); the
        deadlines before it are skipped and counted in ``skipped_deadlines``. The run returns at the
        deadline after its last cycle (not earlier), so a following run's
        ``t0`` continues the grid; a run ended by an exception returns at once.

        Parameters
        ----------
        step : callable
            ``step(k, t) -> bool``; a falsy return ends the run after this cycle.
        duration_s : float or None
            Run only cycles whose deadline is before ``t0 + duration_s``.
        max_cycles : int or None
            Run at most this many cycles.

        Returns
        -------
        LoopTiming
            Also available as :attr:`timing`. If ``step`` raises, the timing is
            finalised, attached to the exception as ``exc.loop_timing`` and the
            exception propagates.
        """
        if duration_s is not None and not duration_s >= 0:
            raise ValueError(f"duration_s must be >= 0, got {duration_s}")
        if max_cycles is not None and max_cycles < 0:
            raise ValueError(f"max_cycles must be >= 0, got {max_cycles}")
        if not self._running.acquire(blocking=False):
            raise RuntimeError("ControlLoop.run is already running")
        try:
            return self._run(step, duration_s, max_cycles)
        finally:
            self._running.release()

    def _run(self, step: Step, duration_s: float | None, max_cycles: int | None) -> LoopTiming:
        clock = self.clock
        simulated = bool(getattr(clock, "simulated", False))
        self._allocate(self._capacity(duration_s, max_cycles))
        self._n = 0
        self._timing = None
        self._stop_requested = False

        status: RealtimeStatus | None = request_realtime() if self.realtime else None
        gc_was_enabled = gc.isenabled()
        if self.pause_gc:
            gc.collect()
            gc.disable()
        switch_interval = sys.getswitchinterval()
        if not simulated:
            sys.setswitchinterval(min(switch_interval, max(self.period_s / 20, 1e-5)))

        rate = self.rate_hz
        period = self.period_s
        end_rel = math.inf if duration_s is None else float(duration_s)
        limit = sys.maxsize if max_cycles is None else int(max_cycles)
        now = clock.now
        sleep_until = clock.sleep_until
        # a real-time clock is told which cycle runs (the simulated world's grid)
        publish = getattr(clock, "publish_cycle", None)
        perf = time.perf_counter
        starts, compute, lateness = self._starts, self._compute, self._lateness
        capacity = starts.size
        skipped = 0
        k = 0
        t0 = now()
        t_end = t0
        anchor_rel = 0.0  # deadline of cycle anchor_k, relative to t0
        anchor_k = 0
        try:
            while not self._stop_requested and k < limit:
                rel = anchor_rel + (k - anchor_k) / rate
                if rel >= end_rel:
                    break
                deadline = t0 + rel
                sleep_until(deadline)
                start = now()
                late = start - deadline
                t = deadline
                if late > period:
                    # the grid keeps its phase: this cycle takes the latest deadline
                    # passed, the ones before it are skipped
                    missed = int(late // period)
                    skipped += missed
                    anchor_rel = rel + missed * period
                    anchor_k = k
                    t = t0 + anchor_rel
                if k == capacity:
                    self._grow()
                    starts, compute, lateness = self._starts, self._compute, self._lateness
                    capacity = starts.size
                if publish is not None:
                    publish(t)
                p0 = perf()
                keep_going = step(k, t)
                p1 = perf()
                starts[k] = start
                compute[k] = p1 - p0
                lateness[k] = late
                k += 1
                if not keep_going:
                    break
            if k:
                # The last cycle owns its period: end at the next deadline, so that
                # back-to-back runs continue the grid instead of repeating a time.
                sleep_until(t0 + anchor_rel + (k - anchor_k) / rate)
            t_end = now()
        except BaseException as exc:
            t_end = now()
            self._n = k
            self._finish(status, gc_was_enabled, switch_interval)
            timing = self._summarise(t0, t_end, skipped, status, simulated)
            try:
                exc.loop_timing = timing  # type: ignore[attr-defined]
            except (AttributeError, TypeError):  # exception types without a __dict__
                pass
            raise
        self._n = k
        self._finish(status, gc_was_enabled, switch_interval)
        return self._summarise(t0, t_end, skipped, status, simulated)

    def _finish(
        self, status: RealtimeStatus | None, gc_was_enabled: bool, switch_interval: float
    ) -> None:
        """Undo the run's changes to the interpreter and the scheduler."""
        publish = getattr(self.clock, "publish_cycle", None)
        if publish is not None:
            publish(None)  # no cycle runs any more
        sys.setswitchinterval(switch_interval)
        if self.pause_gc and gc_was_enabled:
            gc.enable()
        if status is not None:
            restore_scheduling(status)

    def _summarise(
        self,
        t0: float,
        t_end: float,
        skipped: int,
        status: RealtimeStatus | None,
        simulated: bool,
    ) -> LoopTiming:
        n = self._n
        period = self.period_s
        starts = self._starts[:n]
        compute = self._compute[:n].astype(np.float64)
        lateness = self._lateness[:n]
        jitter = np.abs(np.diff(starts) - period)
        span = float(starts[-1] - starts[0]) if n >= 2 else 0.0
        late_mask = lateness > period
        compute_mask = compute > period
        j50, j99, jmax = _stats_us(jitter)
        l50, l99, lmax = _stats_us(lateness)
        c50, c99, cmax = _stats_us(compute)
        self._timing = LoopTiming(
            rate_hz=self.rate_hz,
            cycles=int(n),
            duration_s=float(t_end - t0),
            achieved_rate_hz=(n - 1) / span if span > 0 else 0.0,
            period_jitter_us_p50=j50,
            period_jitter_us_p99=j99,
            period_jitter_us_max=jmax,
            lateness_us_p50=l50,
            lateness_us_p99=l99,
            lateness_us_max=lmax,
            compute_us_p50=c50,
            compute_us_p99=c99,
            compute_us_max=cmax,
            overruns=int(np.count_nonzero(late_mask | compute_mask)),
            late_starts=int(np.count_nonzero(late_mask)),
            compute_overruns=int(np.count_nonzero(compute_mask)),
            skipped_deadlines=int(skipped),
            realtime_requested=status is not None,
            realtime_granted=bool(status is not None and status.granted),
            realtime_message="" if status is None else status.message,
            clock="simulated" if simulated else "realtime",
        )
        return self._timing
