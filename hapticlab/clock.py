"""Clocks: the one source of time for the control loop, timeouts and waits.

Everything time-based in hapticlab reads a :class:`Clock`. Hardware runs on
:class:`RealTimeClock`; simulation runs on :class:`SimulatedClock`, whose
``sleep_until`` returns at once after moving time forward, so a simulated
session runs as fast as the computation allows and is reproducible: the same
commands at the same clock times give the same result.

Times are in seconds from the clock's start.
"""

from __future__ import annotations

import time
from typing import Protocol, runtime_checkable


@runtime_checkable
class Clock(Protocol):
    """A monotonic time source that can wait."""

    simulated: bool
    """True when time advances only by sleeping (no relation to wall time)."""

    def now(self) -> float:
        """Seconds since the clock started."""
        ...

    def sleep_until(self, t: float) -> None:
        """Return once ``now() >= t`` (at once when already past)."""
        ...

    def sleep(self, duration: float) -> None:
        """Wait ``duration`` seconds (``sleep_until(now() + duration)``)."""
        ...


class RealTimeClock:
    """Wall-clock time from :func:`time.perf_counter`.

    ``sleep_until`` sleeps in the OS until ``spin_s`` before the deadline and
    then spins, which trades a little CPU for wake-up jitter of a few
    microseconds instead of the scheduler's tens to hundreds.

    Parameters
    ----------
    spin_s : float
        Busy-wait margin in s (0 disables spinning).
    origin : float or None
        The :func:`time.perf_counter` value that is time 0 (default: now). The
        loop process gets its session's origin, so both processes read the same
        time (``perf_counter`` is ``CLOCK_MONOTONIC``, one clock for the machine).
    """

    simulated = False

    def __init__(self, spin_s: float = 2e-4, origin: float | None = None) -> None:
        self._t0 = time.perf_counter() if origin is None else float(origin)
        self.spin_s = float(spin_s)
        self.cycle_time: float | None = None
        """Scheduled time of the control cycle running now (set by the control loop
        through :meth:`publish_cycle`), None when no loop runs; read by
        :class:`GridClock`."""

    @property
    def origin(self) -> float:
        """The :func:`time.perf_counter` value of time 0.

        Settable before anything reads the clock: a session with a loop
        process takes the loop process's origin, so that the simulated world
        it builds starts near time 0 as it does in one process.
        """
        return self._t0

    @origin.setter
    def origin(self, value: float) -> None:
        self._t0 = float(value)

    def publish_cycle(self, t: float | None) -> None:
        """The control loop starts the cycle scheduled at ``t`` (s); None: it stopped."""
        self.cycle_time = t

    def now(self) -> float:
        return time.perf_counter() - self._t0

    def sleep_until(self, t: float) -> None:
        remaining = t - self.now()
        if remaining > self.spin_s:
            time.sleep(remaining - self.spin_s)
        while self.now() < t:
            pass

    def sleep(self, duration: float) -> None:
        self.sleep_until(self.now() + duration)


class SimulatedClock:
    """Simulated time: starts at ``start`` and moves only when slept on.

    Whatever must happen as simulated time passes, and not only when asked (an
    emulated board streaming on its own timer), registers a listener
    (:meth:`add_listener`): it is called with the new time after every advance,
    on the thread that advanced the clock, before that ``sleep`` returns.

    Parameters
    ----------
    start : float
        Initial time in s.
    """

    simulated = True

    def __init__(self, start: float = 0.0) -> None:
        self._t = float(start)
        self._listeners: tuple = ()

    def now(self) -> float:
        return self._t

    def add_listener(self, callback) -> None:
        """Call ``callback(t)`` after every advance of the clock to ``t``, s."""
        self._listeners = (*self._listeners, callback)

    def remove_listener(self, callback) -> None:
        """Stop calling ``callback`` (a callback not registered is ignored)."""
        self._listeners = tuple(c for c in self._listeners if c != callback)

    def sleep_until(self, t: float) -> None:
        if t > self._t:
            self._t = float(t)
            for callback in self._listeners:
                callback(self._t)

    def sleep(self, duration: float) -> None:
        if duration > 0:
            self._t += float(duration)
            for callback in self._listeners:
                callback(self._t)


class GridClock:
    """A clock as the simulated world sees it: time moves with the control cycles.

    On a simulated clock, the clock itself (``now()`` passes through). On a
    real-time clock, ``now()`` is the scheduled time of the control cycle that
    is running (:attr:`RealTimeClock.cycle_time`, published by the control
    loop; however long the cycle takes), or the clock's time when no loop
    runs; either rounded to the nearest multiple of ``quantum_s`` (the physics
    step). So the simulated world (and the emulators behind it) advance by
    whole control cycles however late a cycle wakes up, as a SYNC-locked drive
    samples on its SYNC and not on the scheduler's jitter, and a cycle's reads
    and setpoints fall on one physics sample. ``sleep_until``
    and ``sleep`` are the clock's own.

    Parameters
    ----------
    clock : Clock
    rate_hz : float
        The control-loop rate of the rig.
    quantum_s : float, optional
        Grid of the returned times, s (default: the control period).
    """

    def __init__(self, clock: Clock, rate_hz: float, quantum_s: float | None = None) -> None:
        self.clock = clock
        self.rate_hz = float(rate_hz)
        self.period = 1.0 / self.rate_hz
        self.quantum_s = float(quantum_s) if quantum_s else self.period
        self._per_quantum = 1.0 / self.quantum_s
        self.simulated = bool(getattr(clock, "simulated", False))

    def now(self) -> float:
        t = self.clock.now()
        if self.simulated:
            return t
        cycle = getattr(self.clock, "cycle_time", None)
        return round((t if cycle is None else cycle) * self._per_quantum) * self.quantum_s

    def sleep_until(self, t: float) -> None:
        self.clock.sleep_until(t)

    def sleep(self, duration: float) -> None:
        self.clock.sleep(duration)


def make_clock(kind: str) -> RealTimeClock | SimulatedClock:
    """The clock named ``kind``: ``"realtime"`` or ``"simulated"``."""
    if kind == "realtime":
        return RealTimeClock()
    if kind == "simulated":
        return SimulatedClock()
    raise ValueError(f"unknown clock {kind!r}; known: realtime, simulated")
