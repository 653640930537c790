"""The operator's live view of a run (``hapticlab run`` on a terminal).

The control loop must never wait for the view, so the two share no lock:
the runner writes plain attributes of a :class:`LiveSnapshot` (every
:attr:`LiveSnapshot.every` cycles a few assignments: the handle's position,
velocity and sensor force into ring buffers, the cycle and the time; and, at
state changes and trial ends, the state, the trial counts, the last events),
and :class:`LiveView` reads them a few times a second on rich's refresh
thread to draw the view: task, block, trial i/N, the state, a wall-clock ETA
(remaining trials times the measured wall time per trial, so a simulated run
that is slower or faster than real time is estimated right), the handle's path
in the workspace, the force as a sparkline, the safety supervisor's status,
the loop's timing (rate, p99 lateness and compute, overruns) over the last
second of cycles, and the last events. A torn read (a value written while it
is read) only shows a stale number for one refresh.

While the operator is asked something the view is stopped
(:class:`LiveOperator`), so the prompt is an ordinary terminal line.
"""

from __future__ import annotations

import math
import sys
import time
from collections import deque
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from typing import Any, TextIO

import numpy as np

SPARK = "▁▂▃▄▅▆▇█"
REFRESH_HZ = 4.0
"""Redraws per second."""
PUBLISH_HZ = 50.0
"""Samples of the handle per simulated second in the snapshot's ring buffers."""
SPARK_SAMPLES = 50
"""Samples of the force sparkline (1 s at :data:`PUBLISH_HZ`)."""
TIMING_WINDOW_S = 1.0
"""The loop's timing is shown over this much of the latest cycles, s."""


class LiveSnapshot:
    """What the runner publishes for the view: plain attributes, no lock.

    Parameters
    ----------
    rate_hz : float
        The loop's rate (sets :attr:`every`).
    total : int
        Entries of the whole trial list.
    done_before : int
        Entries completed before this run (a resumed session).
    workspace : ((x1_min, x1_max), (x2_min, x2_max))
        The apparatus workspace, m.
    size : int
        Samples kept in the ring buffers (the path's length).
    """

    def __init__(
        self,
        rate_hz: float,
        total: int,
        done_before: int,
        workspace: Sequence[Sequence[float]],
        size: int = 250,
    ) -> None:
        self.every = max(1, int(round(rate_hz / PUBLISH_HZ)))
        """The runner publishes the handle every this many cycles."""
        self.rate_hz = float(rate_hz)
        self.size = int(size)
        self.path = np.full((self.size, 2), np.nan)
        self.velocity = np.zeros((self.size, 2))
        self.force = np.zeros((self.size, 2))
        self.n = 0
        """Samples written into the ring buffers (the next goes to ``n % size``)."""
        self.k = 0
        """Cycle of the loop run in progress at the latest sample."""
        self.t = 0.0
        self.loop: Any = None
        """The :class:`~hapticlab.control.loop.ControlLoop` running now."""
        self.workspace = tuple(tuple(map(float, a)) for a in workspace)
        self.total = int(total)
        self.done_before = int(done_before)
        self.done = int(done_before)
        self.aborted = 0
        self.block = ""
        self.block_index = 0
        self.blocks = 0
        self.task = ""
        self.state = ""
        self.trip: Any = None
        self.mode: Any = None
        self.speed_limit = math.nan
        """The supervisor's speed limit in position mode, m/s."""
        self.admittance_speed_limit = math.nan
        """Its speed limit in admittance mode, m/s."""
        self.force_limit = math.nan
        self.events: deque[tuple[float, str]] = deque(maxlen=6)
        self.wall_start = time.perf_counter()
        self.wall_done: deque[float] = deque(maxlen=50)
        """Wall clock (``perf_counter``) at each completed trial, the latest 50."""


def _eta(s: LiveSnapshot) -> str:
    """Wall-clock time left: remaining trials times the measured wall time per trial."""
    done = s.done - s.done_before
    left = s.total - s.done
    if left <= 0:
        return "done"
    if done < 1:
        return "estimating"
    walls = list(s.wall_done)
    if len(walls) >= 2:  # the latest trials: the rate of the block in progress
        per = (walls[-1] - walls[0]) / (len(walls) - 1)
    else:
        per = (walls[-1] - s.wall_start) / done
    return _duration(per * left)


def _duration(seconds: float) -> str:
    seconds = max(0, int(round(seconds)))
    h, rem = divmod(seconds, 3600)
    m, sec = divmod(rem, 60)
    return f"{h} h {m:02d} min" if h else f"{m} min {sec:02d} s"


def sparkline(values: np.ndarray, top: float) -> str:
    """``values`` (>= 0) as block characters scaled to ``top``."""
    if values.size == 0:
        return ""
    scaled = np.clip(values / max(top, 1e-9), 0.0, 1.0) * (len(SPARK) - 1)
    return "".join(SPARK[int(round(v))] for v in scaled)


def workspace_plot(s: LiveSnapshot, path: np.ndarray, width: int = 44, height: int = 13) -> str:
    """The workspace as a box of characters, the handle's recent path in it (x1 right, x2 up)."""
    (a0, a1), (b0, b1) = s.workspace
    grid = [[" "] * width for _ in range(height)]
    ok = np.isfinite(path).all(axis=1)
    pts = path[ok]
    if pts.size:
        cols = np.clip(((pts[:, 0] - a0) / (a1 - a0) * (width - 1)).round(), 0, width - 1)
        rows = np.clip(((b1 - pts[:, 1]) / (b1 - b0) * (height - 1)).round(), 0, height - 1)
        for c, r in zip(cols.astype(int), rows.astype(int), strict=True):
            grid[r][c] = "·"
        grid[int(rows[-1])][int(cols[-1])] = "●"
    top = "┌" + "─" * width + "┐"
    bottom = "└" + "─" * width + "┘"
    return "\n".join([top, *("│" + "".join(row) + "│" for row in grid), bottom])


class LiveView:
    """Draws a :class:`LiveSnapshot` with rich's ``Live`` until stopped.

    Parameters
    ----------
    snapshot : LiveSnapshot
    stream : text stream, optional
        The terminal (default stdout). Another stream (a benchmark's) is drawn
        into as if it were a terminal.
    """

    def __init__(self, snapshot: LiveSnapshot, stream: TextIO | None = None) -> None:
        from rich.console import Console

        self.snapshot = snapshot
        self.console = Console(
            file=stream or sys.stdout, force_terminal=True if stream is not None else None
        )
        self._live: Any = None
        self._rate = (0, time.perf_counter(), 0.0, 0.0)  # (k, wall, sim t, cycles per wall s)
        self._overruns = 0
        self._seen = (None, 0)  # (loop, cycles counted for the overruns)

    # -- lifecycle ------------------------------------------------------------------

    def start(self) -> None:
        from rich.live import Live

        if self._live is None:
            self._live = Live(
                get_renderable=self.render,
                console=self.console,
                refresh_per_second=REFRESH_HZ,
                transient=True,  # a prompt replaces the view; it is drawn again below
                redirect_stdout=False,
                redirect_stderr=False,
            )
            self._live.start()

    def stop(self) -> None:
        if self._live is not None:
            self._live.stop()
            self._live = None

    @contextmanager
    def paused(self) -> Iterator[None]:
        """The view stopped inside the block (a prompt is on the terminal)."""
        running = self._live is not None
        self.stop()
        try:
            yield
        finally:
            if running:
                self.start()

    @property
    def running(self) -> bool:
        """Whether the view is drawn now."""
        return self._live is not None

    def print(self, message: str) -> None:
        """A line above the view (or a plain line while it is stopped)."""
        self.console.print(message, markup=False, highlight=False)

    # -- drawing --------------------------------------------------------------------

    def _timing(self, s: LiveSnapshot) -> str:
        loop, k = s.loop, s.k
        if loop is None:
            return "loop: not running"
        window = max(2, int(TIMING_WINDOW_S * s.rate_hz))
        starts, compute, lateness = loop.recent_cycles(k, window)
        if starts.size < 2:
            return "loop: starting"
        period = 1.0 / s.rate_hz
        seen_loop, counted = self._seen
        if seen_loop is not loop:
            counted = 0
        _, new_compute, new_late = loop.recent_cycles(k, max(0, k - counted))
        self._overruns += int(np.count_nonzero((new_compute > period) | (new_late > period)))
        self._seen = (loop, k)
        k0, wall0, _, cps = self._rate
        wall = time.perf_counter()
        if wall - wall0 > 0.5:
            d = k - k0
            cps = d / (wall - wall0) if d > 0 else cps
            self._rate = (k, wall, s.t, cps)
        clock_rate = (starts.size - 1) / max(starts[-1] - starts[0], 1e-12)
        speed = f", {cps:,.0f} cycles per wall s ({cps / s.rate_hz:.2f}x real time)" if cps else ""
        clock = "simulated" if loop.clock.simulated else "real"
        return (
            f"loop: {clock_rate:,.0f} Hz on the {clock} clock"
            f"{speed}\n      last {starts.size} cycles: "
            f"p99 lateness {np.percentile(lateness, 99) * 1e6:.1f} µs, "
            f"p99 compute {np.percentile(compute, 99) * 1e6:.1f} µs; "
            f"overruns {self._overruns} in this block"
        )

    def _safety(self, s: LiveSnapshot, speed: float, force: float) -> str:
        trip = s.trip
        if trip is not None:
            return f"[bold red]SAFETY TRIP ({trip.code}): {trip.message}[/]"
        mode = getattr(s.mode, "name", str(s.mode)).lower()
        limit = s.admittance_speed_limit if mode == "admittance" else s.speed_limit
        return (
            f"[green]safety ok[/] ({mode}): speed {speed:.3f} / {limit:g} m/s, "
            f"force {force:.1f} / {s.force_limit:g} N"
        )

    def render(self) -> Any:
        """The view of the snapshot now (called on rich's refresh thread).

        One text of fixed-width lines (no tables to lay out), so a redraw
        costs little of the interpreter the loop shares.
        """
        from rich.markup import escape
        from rich.text import Text

        s = self.snapshot
        n, size = s.n, s.size
        order = np.arange(max(0, n - size), n) % size
        path = s.path[order]
        force = np.hypot(*s.force[order].T) if order.size else np.zeros(0)
        vel = float(np.hypot(*s.velocity[order[-1]])) if order.size else 0.0
        f_now = float(force[-1]) if force.size else 0.0
        pos = path[-1] if path.size else np.array([np.nan, np.nan])
        spark = force[-SPARK_SAMPLES:]
        right = [
            f"handle x = [{pos[0]:+.3f}, {pos[1]:+.3f}] m",
            f"force |f| {f_now:6.2f} N, last {spark.size / PUBLISH_HZ:.1f} s:",
            sparkline(spark, max(5.0, float(spark.max()) if spark.size else 0.0)),
            self._safety(s, vel, f_now),
            "last events:",
            *(f"  {t:8.2f} s  {escape(text)}" for t, text in list(s.events)),
        ]
        plot = workspace_plot(s, path).split("\n")
        right += [""] * (len(plot) - len(right))
        head = (
            f"[bold]{escape(s.task or '-')}[/] · {escape(s.block or '-')} "
            f"({s.block_index}/{s.blocks}) · trial [bold]{s.done}/{s.total}[/] done, "
            f"{s.aborted} aborted · state [cyan]{escape(s.state or '-')}[/] · "
            f"ETA [bold]{_eta(s)}[/] (wall clock) · t = {s.t:.1f} s"
        )
        lines = [
            "[bold]hapticlab run[/]",
            head,
            *(f"{p}  {r}" for p, r in zip(plot, right, strict=True)),
            *escape(self._timing(s)).split("\n"),
        ]
        text = Text.from_markup("\n".join(lines), overflow="ellipsis")
        text.no_wrap = True
        return text


class LiveOperator:
    """An :class:`~hapticlab.protocols.operator.Operator` that stops the view to prompt.

    Messages and progress lines go above the view (the terminal keeps the log
    of the trials it always had; the view shows the run now).
    """

    def __init__(self, operator: Any, view: LiveView) -> None:
        self.operator = operator
        self.view = view

    def ask_number(self, question: str, default: float, low: float, high: float) -> float:
        with self.view.paused():
            return self.operator.ask_number(question, default, low, high)

    def confirm(self, question: str, default: bool = True) -> bool:
        with self.view.paused():
            return self.operator.confirm(question, default)

    def choose(self, question: str, options: Sequence[str], default: str) -> str:
        with self.view.paused():
            return self.operator.choose(question, options, default)

    def info(self, message: str) -> None:
        if not self.view.running:
            self.operator.info(message)
        else:
            self.view.print(message)

    def progress(self, text: str) -> None:
        if not self.view.running:
            self.operator.progress(text)
        else:
            self.view.print(text)
