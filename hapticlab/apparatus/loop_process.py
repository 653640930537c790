"""The control cycle in a process of its own: its server side and the main process's proxy.

With ``loop: {process: true}`` in the rig file the stages, the force sensor,
the safety supervisor and the admittance (eq 26) run in a dedicated process
(:class:`LoopServer`, started by :mod:`hapticlab.protocols.loop_host`), on the
real-time clock, under ``SCHED_FIFO`` when granted. The state machine, the
HDF5 writer, prompts and displays stay in the main process, which drives the
manipulandum through :class:`ManipulandumProxy`: the same methods and state
the runner uses on a :class:`~hapticlab.apparatus.manipulandum.Manipulandum`.

Three channels connect the processes (``docs/control-loop.md``, "The loop process"):

- the **sample ring** (loop -> main, :data:`SAMPLE`): every cycle's packed
  sample (:data:`~hapticlab.apparatus.manipulandum.RECORD_CHANNELS`, exactly
  the row the in-process loop records) and the manipulandum's status: cycle,
  last command applied, trips, perturbation onset;
- the **command ring** (main -> loop, :data:`COMMAND`): the runner's commands
  during a loop run, applied at the start of the next cycle of the loop process;
- the **event ring** (loop -> main, :data:`EVENT`): a trip's code and message,
  a refused command;
- a pipe for what happens between loop runs (enable, disable, tare, clear a
  trip, start a run and get its timing back), where nothing is real time.

Latency: a command reaches the loop a cycle or more after the sample the
runner acted on. The proxy therefore reports the mode the pending commands
will set (as the in-process manipulandum does at once) until the loop has
applied them, and records at which cycle each path command took effect, so
that a trial's onset index is that of the in-process loop.
"""

from __future__ import annotations

import gc
import math
import os
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from hapticlab.apparatus.capture import CapturesTrials, TrialCapture
from hapticlab.apparatus.config import ApparatusSection, SafetySection
from hapticlab.apparatus.manipulandum import RECORD_CHANNELS, Manipulandum, Mode
from hapticlab.apparatus.safety import TRIP_CODES, SafetyTrip
from hapticlab.control.loop import ControlLoop, LoopTiming
from hapticlab.control.realtime import realtime_for_all_threads
from hapticlab.control.shm_ring import RingFull, ShmRing

# ---------------------------------------------------------------------------- wire formats
_OFFSETS: dict[str, slice] = {}
_at = 0
for _c in RECORD_CHANNELS:
    _OFFSETS[_c.name] = slice(_at, _at + math.prod(_c.shape))
    _at += math.prod(_c.shape)
ROW_WIDTH = _at
"""Values of one packed sample (the channels of RECORD_CHANNELS, flattened)."""
del _at, _c

SAMPLE = np.dtype(
    [
        ("row", np.float64, (ROW_WIDTH,)),
        ("k", np.int64),  # cycle index in the loop run
        ("cycle", np.int64),  # cycle index of the session (the manipulandum's)
        ("acked", np.int64),  # seq of the last command applied before this cycle's step
        ("trips", np.int64),  # trips so far (a new one: its event is in the event ring)
        ("onset", np.int64),  # the perturbation's onset cycle, -1: none
        ("dropped", np.int64),  # samples the full ring refused so far
    ]
)
"""One record of the sample ring."""

TEXT_BYTES = 240
EVENT = np.dtype(
    [
        ("kind", np.int8),  # EVENT_TRIP or EVENT_REFUSED
        ("code", np.int16),  # index in TRIP_CODES
        ("time", np.float64),
        ("cycle", np.int64),
        ("text", f"S{TEXT_BYTES}"),
    ]
)
"""One record of the event ring."""
EVENT_TRIP, EVENT_REFUSED = 1, 2

_IDLE_MODES = (Mode.DISABLED, Mode.STOPPED)
"""Modes in which nothing steps between loop runs (the stages are off)."""

(
    OP_HOLD,
    OP_FOLLOW_PATH,
    OP_MOVE_TO,
    OP_START_ADMITTANCE,
    OP_STOP_ADMITTANCE,
    OP_ARM_PERTURBATION,
    OP_CANCEL_PERTURBATION,
    OP_RAISE_TRIP,
    OP_EMERGENCY_STOP,
    OP_DISABLE,
    OP_STOP_RUN,
    OP_CUE,
) = range(1, 13)
"""Command codes of the command ring (OP_CUE: a cue to a simulated participant)."""


def command_dtype(max_rows: int) -> np.dtype:
    """A command record with room for a path or force profile of ``max_rows`` rows."""
    return np.dtype(
        [
            ("op", np.int32),
            ("seq", np.int64),
            ("n", np.int32),  # rows used
            ("a", np.float64, (4,)),  # small arguments
            ("text", f"S{TEXT_BYTES}"),
            ("rows", np.float64, (int(max_rows), 4)),
        ]
    )


def _text(value) -> str:
    """A text field of a record (NumPy drops the padding NULs in ``item()``)."""
    return np.asarray(value).item().decode("utf-8", "replace")


def _encode(text: str) -> bytes:
    return text.encode("utf-8")[:TEXT_BYTES]


class LoopProcessDied(RuntimeError):
    """The loop process ended or stopped answering; the stages are no longer controlled."""


@dataclass(frozen=True)
class LoopRings:
    """The names of the three rings and the command rows, to attach in the loop process."""

    samples: str
    commands: str
    events: str
    max_rows: int


# ---------------------------------------------------------------------------- loop side
class RingRecorder:
    """The loop process's recorder: the manipulandum's packed row goes into the ring's slot.

    :meth:`Manipulandum.step` calls :meth:`write_packed` with its sample; the
    server reserved the slot before the step and publishes it after adding
    the status fields.
    """

    channels = RECORD_CHANNELS

    def __init__(self) -> None:
        self.rows: np.ndarray | None = None
        """The ring's rows, (capacity, ROW_WIDTH), a view set by the server."""
        self.slot = -1
        """The reserved slot, -1 when the ring is full (or between runs): nothing written."""

    def write_packed(self, row: np.ndarray) -> None:
        if self.slot >= 0:
            self.rows[self.slot] = row  # one row copy, no view made


class LoopServer:
    """The loop process's side: the manipulandum, the rings and the loop runs.

    Parameters
    ----------
    manipulandum : Manipulandum
        Built on this process's devices with a :class:`RingRecorder`.
    recorder : RingRecorder
    rings : LoopRings
    conn : multiprocessing.connection.Connection
        The pipe to the main process.
    priority : int
        ``SCHED_FIFO`` priority of the loop runs.
    cue : callable or None
        ``cue(kind, a)`` for :data:`OP_CUE` (a simulated participant's cue).
    calls : dict of str to callable
        Extra between-run calls by name (e.g. resetting faulted devices).
    realtime_threads : bool
        Before each run, move the process's other threads (its bus threads)
        to ``SCHED_FIFO`` at ``priority`` too
        (:func:`~hapticlab.control.realtime.realtime_for_all_threads`).
    """

    def __init__(
        self,
        manipulandum: Manipulandum,
        recorder: RingRecorder,
        rings: LoopRings,
        conn,
        *,
        priority: int = 80,
        cue: Callable[[int, np.ndarray], None] | None = None,
        calls: dict[str, Callable] | None = None,
        realtime_threads: bool = True,
    ) -> None:
        self.m = manipulandum
        self.recorder = recorder
        self.conn = conn
        self.priority = int(priority)
        self.realtime_threads = realtime_threads
        self.cue = cue
        self.calls = dict(calls or {})
        self.samples = ShmRing.attach(rings.samples, SAMPLE)
        self.commands = ShmRing.attach(rings.commands, command_dtype(rings.max_rows))
        self.events = ShmRing.attach(rings.events, EVENT)
        records = self.samples.records
        recorder.rows = records["row"]  # (capacity, ROW_WIDTH) view
        # the status columns as views made once: a cycle assigns into them by index
        self._k, self._cycle, self._acked = records["k"], records["cycle"], records["acked"]
        self._trips, self._onset = records["trips"], records["onset"]
        self._dropped = records["dropped"]
        self._mask = self.samples.capacity - 1
        self._event = np.zeros((), dtype=EVENT)
        self.cycle = 0
        self.acked = 0
        self.trips = 0
        self.dropped = 0
        self._trip_seen: SafetyTrip | None = None
        self._stop = False
        self._parent = os.getppid()
        if realtime_threads:
            realtime_for_all_threads(self.priority)
        rate = manipulandum.rate_hz
        # a run of up to 30 min needs no growth of the timing arrays (no copy in a cycle)
        self.loop = ControlLoop(
            manipulandum.clock,
            rate,
            realtime=True,
            max_cycles_hint=int(rate * 1800),
            pause_gc=True,
        )

    # ------------------------------------------------------------------ the cycle
    def _apply(self, c: np.void) -> None:
        m = self.m
        op = int(c["op"])
        a = c["a"]
        n = int(c["n"])
        if op == OP_HOLD:
            m.hold(None if math.isnan(a[0]) else a[:2].copy())
        elif op == OP_FOLLOW_PATH:
            rows = c["rows"]
            m.follow_path(rows[:n, :2].copy(), rows[:n, 2:].copy(), speed_check_from=int(a[0]))
        elif op == OP_MOVE_TO:
            m.move_to(a[:2].copy(), None if math.isnan(a[2]) else float(a[2]))
        elif op == OP_START_ADMITTANCE:
            m.start_admittance()
        elif op == OP_STOP_ADMITTANCE:
            m.stop_admittance()
        elif op == OP_ARM_PERTURBATION:
            trigger = None if a[0] < 0 else (int(a[0]), float(a[1]))
            m.arm_perturbation(c["rows"][:n, :2].copy(), trigger)
        elif op == OP_CANCEL_PERTURBATION:
            m.cancel_perturbation()
        elif op == OP_RAISE_TRIP:
            m.raise_trip(TRIP_CODES[int(a[0])], _text(c["text"]))
        elif op == OP_EMERGENCY_STOP:
            m.emergency_stop(_text(c["text"]))
        elif op == OP_DISABLE:
            m.disable()
        elif op == OP_STOP_RUN:
            self._stop = True
        elif op == OP_CUE and self.cue is not None:
            self.cue(int(a[0]), a[1:].copy())

    def _drain_commands(self) -> None:
        commands = self.commands
        while (c := commands.peek()) is not None:
            try:
                self._apply(c)
            except (RuntimeError, ValueError) as exc:  # a race with a trip, a refused path
                self._push_event(EVENT_REFUSED, 0, f"command {int(c['op'])}: {exc}")
            self.acked = int(c["seq"])
            commands.release()

    def _push_event(self, kind: int, code: int, text: str) -> None:
        e = self._event
        e["kind"], e["code"] = kind, code
        e["time"], e["cycle"] = self.m.clock.now(), self.cycle
        e["text"] = _encode(text)
        self.events.push(e)  # a full event ring loses the event, never a sample

    def _step(self, k: int, t: float) -> bool:
        self._drain_commands()
        samples = self.samples
        w = samples.written
        full = w - samples.read >= samples.capacity
        i = w & self._mask
        self.recorder.slot = -1 if full else i
        m = self.m
        m.step(self.cycle, t)
        trip = m.trip
        if trip is not None and trip is not self._trip_seen:
            self._trip_seen = trip
            self.trips += 1
            self._push_event(EVENT_TRIP, TRIP_CODES.index(trip.code), trip.message)
        if full:
            self.dropped += 1
            if trip is None:  # the main process stopped taking samples: stop safely
                m.raise_trip("device_fault", "the main process stopped taking samples")
        else:
            self._k[i] = k
            self._cycle[i] = self.cycle
            self._acked[i] = self.acked
            self._trips[i] = self.trips
            onset = m.perturbation_onset
            self._onset[i] = -1 if onset is None else onset
            self._dropped[i] = self.dropped
            samples.publish()
        self.cycle += 1
        if not (k & 255) and os.getppid() != self._parent and m.trip is None:
            m.raise_trip("operator", "the main process ended")
        return not self._stop

    def run(self) -> tuple[LoopTiming, np.ndarray, np.ndarray, int]:
        """One loop run until the main process sends :data:`OP_STOP_RUN`."""
        self._stop = False
        if self.realtime_threads:
            # the bus threads the cycle waits for (the devices may have started new ones)
            realtime_for_all_threads(self.priority)
        gc.collect()
        gc.freeze()  # the objects alive now are never scanned again
        timing = self.loop.run(self._step)
        starts, compute = self.loop.cycle_times()
        return timing, starts, compute, self.cycle

    # ------------------------------------------------------------------ between runs
    def state(self) -> dict:
        """The manipulandum's state for the proxy after a between-run call."""
        m = self.m
        return {
            "mode": int(m.mode),
            "trip": m.trip,
            "x": m.x.copy(),
            "v": m.v.copy(),
            "wrench": m.wrench.copy(),
            "onset": m.perturbation_onset,
            "cycle": self.cycle,
        }

    def hold_between_runs(self) -> None:
        """Keep the cycle going between loop runs while the stages are enabled.

        Between runs (a prompt, the block's storage) the cycle still reads the
        devices, lets the supervisor check them and commands the hold, on the
        loop's grid, until the main process sends a request; nothing is
        recorded. In one process nothing steps between runs and the drives
        extrapolate their last setpoint; a drive that watches the SYNC (a real
        one, or the emulator's ``sync_timeout_periods``) would quick-stop
        instead, and the supervisor would not watch a participant pushing the
        handle during a prompt. A trip here takes its safe stop as in a run.
        """
        m = self.m
        conn = self.conn
        clock = m.clock
        period = m.period
        self.recorder.slot = -1  # no sample leaves the process between runs
        deadline = clock.now()
        while m.mode not in _IDLE_MODES and not conn.poll():
            deadline += period
            clock.sleep_until(deadline)
            now = clock.now()
            if now - deadline > period:
                deadline = now - (now - deadline) % period  # keep the phase, skip the rest
            m.step(self.cycle, deadline)
            self.cycle += 1
        # a trip here reaches the main process in the state of its call and, as an
        # event, in the first cycle of the next run

    def serve(self) -> None:
        """Answer the main process until it says ``shutdown`` or goes away."""
        conn = self.conn
        while True:
            try:
                self.hold_between_runs()
                msg = conn.recv()
            except (EOFError, OSError):
                return  # the main process is gone
            what = msg[0]
            if what == "shutdown":
                conn.send(("ok", None, self.state()))
                return
            try:
                if what == "run":
                    result = self.run()
                elif what == "call":
                    name, args = msg[1], msg[2]
                    fn = self.calls.get(name) or getattr(self.m, name)
                    result = fn(*args)
                else:
                    raise ValueError(f"unknown request {what!r}")
            except Exception as exc:  # noqa: BLE001 - raised again in the main process
                conn.send(("error", f"{type(exc).__name__}: {exc}", self.state()))
                continue
            conn.send(("ok", result, self.state()))

    def close(self) -> None:
        self.recorder.slot = -1
        self.recorder.rows = None
        self._k = self._cycle = self._acked = self._trips = self._onset = None
        self._dropped = None
        for ring in (self.samples, self.commands, self.events):
            ring.close()


# ---------------------------------------------------------------------------- main side
_PREDICTED = {
    OP_HOLD: Mode.HOLD,
    OP_FOLLOW_PATH: Mode.POSITION,
    OP_MOVE_TO: Mode.POSITION,
    OP_START_ADMITTANCE: Mode.ADMITTANCE,
    OP_DISABLE: Mode.DISABLED,
}

DEAD_AFTER_S = 0.25
"""A loop run whose samples stop for this long is dead (the process is killed): long
enough for a busy machine, short enough that the drives' own SYNC watchdog and this
notice come within the same fraction of a second."""


class ManipulandumProxy(CapturesTrials):
    """The manipulandum of a loop process, seen from the main process.

    It has the methods and state :class:`~hapticlab.protocols.runner.ExperimentRunner`
    uses on a :class:`~hapticlab.apparatus.manipulandum.Manipulandum`; it
    records every sample it receives into ``recorder`` (the HDF5 writer stays
    in the main process; the rows are the in-process loop's) and captures the
    trial's samples itself.

    Parameters
    ----------
    process : multiprocessing.Process
        The loop process (its sentinel tells a crash).
    conn : Connection
        The pipe to its :class:`LoopServer`.
    rings : (ShmRing, ShmRing, ShmRing)
        Samples, commands, events (this process created them).
    section, safety : ApparatusSection, SafetySection
    rate_hz : float
    clock : Clock
    recorder : SampleRecorder or None
    """

    def __init__(
        self,
        process,
        conn,
        rings: tuple[ShmRing, ShmRing, ShmRing],
        section: ApparatusSection,
        safety: SafetySection,
        rate_hz: float,
        clock,
        recorder=None,
    ) -> None:
        self.process = process
        self.conn = conn
        self.samples, self.commands, self.events = rings
        self.section = section
        self.safety = safety
        self.rate_hz = float(rate_hz)
        self.period = 1.0 / self.rate_hz
        self.clock = clock
        if recorder is not None and tuple(recorder.channels) != RECORD_CHANNELS:
            raise ValueError("the manipulandum's recorder must record RECORD_CHANNELS")
        self.recorder = recorder
        self.M_adm, self.D_adm, self.M_handle = section.matrices()
        self.max_rows = self.commands.records["rows"].shape[1]
        self.x = np.zeros(2)
        self.v = np.zeros(2)
        self.wrench = np.zeros(6)
        self.u_pert = np.zeros(2)
        self.trip: SafetyTrip | None = None
        self.cycle = -1
        self.next_cycle = 0
        """The session cycle of the next sample (the runner's cycle counter after a run)."""
        self.dropped = 0
        self.refused: list[str] = []
        """Commands the loop process refused (a race with a trip), as messages."""
        self.running = False
        self._mode = Mode.DISABLED
        self._predicted = Mode.DISABLED
        self._sent = 0
        self._acked = 0
        self._trips = 0
        self._onset = -1
        self._arm_seq = 0
        self.last_path_seq = 0
        """Seq of the last :meth:`follow_path` or :meth:`move_to` command."""
        self._applied: dict[int, tuple[int, float, int]] = {}
        self._capture = TrialCapture()
        self._event = np.zeros((), dtype=EVENT)
        self._dead: str | None = None
        o = _OFFSETS
        self._sx, self._sv, self._sw = o["x"], o["v"], o["wrench"]
        self._su, self._it, self._im = o["u_pert"], o["t"].start, o["mode"].start
        self._fx = slice(o["wrench"].start, o["wrench"].start + 2)

    # ------------------------------------------------------------------ state
    @property
    def mode(self) -> Mode:
        """The mode: the last sample's, or the one the commands not yet applied will set."""
        sampled = self._mode
        if self._acked >= self._sent or sampled in (Mode.TRIPPED, Mode.STOPPED):
            return sampled
        return self._predicted

    @property
    def stopped(self) -> bool:
        """True once a trip has disabled the stages."""
        return self.mode is Mode.STOPPED

    @property
    def perturbation_onset(self) -> int | None:
        """Cycle at which the last perturbation started (None before it fires)."""
        if self._arm_seq > self._acked or self._onset < 0:
            return None
        return self._onset

    def applied(self, seq: int) -> tuple[int, float, int] | None:
        """(cycle, t, capture index) of the sample at which command ``seq`` took effect."""
        return self._applied.get(seq)

    # ------------------------------------------------------------------ commands
    def _require_enabled(self, action: str) -> None:
        if self.trip is not None:
            raise RuntimeError(
                f"cannot {action}: safety trip ({self.trip.code}: {self.trip.message}); "
                "clear_trip() after fixing the cause"
            )
        if self.mode is Mode.DISABLED:
            raise RuntimeError(f"cannot {action}: the stages are disabled (call enable())")

    def _command(self, op: int, a=(), rows=None, text: str = "", call=None) -> None:
        """Send a command: by the ring during a run, by the pipe between runs."""
        if not self.running:
            name, args = call
            self._call(name, *args)
            return
        slot = self.commands.reserve()
        if slot is None:
            raise RingFull("the loop process has not taken the last commands (ring full)")
        self._sent += 1
        slot["op"] = op
        slot["seq"] = self._sent
        slot["a"] = np.nan
        if len(a):
            slot["a"][: len(a)] = a
        slot["text"] = _encode(text)
        n = 0
        if rows is not None:
            n = rows.shape[0]
            if n > self.max_rows:
                raise ValueError(
                    f"a profile of {n} rows is longer than the command ring's {self.max_rows}"
                )
            slot["rows"][:n, : rows.shape[1]] = rows
        slot["n"] = n
        self.commands.publish()
        mode = _PREDICTED.get(op)
        if op == OP_STOP_ADMITTANCE:
            mode = Mode.POSITION if self.mode is Mode.ADMITTANCE else None
        if mode is not None:
            self._predicted = mode
        elif self._acked >= self._sent - 1:
            self._predicted = self._mode

    def hold(self, position: np.ndarray | None = None) -> None:
        """Hold ``position`` (m; default: where the handle is)."""
        self._require_enabled("hold")
        a = (math.nan,) if position is None else tuple(np.asarray(position, dtype=float))
        self._command(OP_HOLD, a, call=("hold", (position,)))

    def follow_path(self, x: np.ndarray, v: np.ndarray, *, speed_check_from: int = 0) -> None:
        """Follow the path ``x`` (N, 2) m with velocities ``v`` (N, 2) m/s from the next cycle."""
        self._require_enabled("follow a path")
        x = np.asarray(x, dtype=float)
        v = np.asarray(v, dtype=float)
        if x.ndim != 2 or x.shape[1] != 2 or v.shape != x.shape:
            raise ValueError("path x and v must both have shape (N, 2)")
        rows = np.concatenate([x, v], axis=1)
        self._command(
            OP_FOLLOW_PATH,
            (speed_check_from,),
            rows,
            call=("follow_path", (x, v, speed_check_from)),
        )
        self.last_path_seq = self._sent

    def move_to(self, target: np.ndarray, duration: float | None = None) -> None:
        """Minimum-jerk move to ``target`` (m) in position mode (computed in the loop process)."""
        target = np.asarray(target, dtype=float)
        a = (target[0], target[1], math.nan if duration is None else float(duration))
        self._command(OP_MOVE_TO, a, call=("move_to", (target, duration)))
        self.last_path_seq = self._sent

    def start_admittance(self) -> None:
        """Render eq 26 from the next cycle of the loop process."""
        self._require_enabled("start admittance")
        self._command(OP_START_ADMITTANCE, call=("start_admittance", ()))

    def stop_admittance(self) -> None:
        """Leave admittance mode (the loop process brakes, then holds)."""
        if self.mode is not Mode.ADMITTANCE:
            return
        self._command(OP_STOP_ADMITTANCE, call=("stop_admittance", ()))

    def arm_perturbation(self, force: np.ndarray, trigger: tuple[int, float] | None = None) -> None:
        """Add the force profile ``force`` (P, 2) N to u_pert (see Manipulandum)."""
        force = np.asarray(force, dtype=float)
        if force.ndim != 2 or force.shape[1] != 2:
            raise ValueError("the perturbation force must have shape (P, 2)")
        a = (-1.0, 0.0) if trigger is None else (float(trigger[0]), float(trigger[1]))
        self._command(OP_ARM_PERTURBATION, a, force, call=("arm_perturbation", (force, trigger)))
        self._arm_seq = self._sent

    def cancel_perturbation(self) -> None:
        """Drop an armed or running perturbation."""
        self._command(OP_CANCEL_PERTURBATION, call=("cancel_perturbation", ()))

    def raise_trip(self, code: str, message: str) -> None:
        """Trip the loop's supervisor from outside its checks (e.g. motion capture lost)."""
        if code not in TRIP_CODES:
            raise ValueError(f"unknown trip code {code!r}; known: {', '.join(TRIP_CODES)}")
        self._command(
            OP_RAISE_TRIP,
            (TRIP_CODES.index(code),),
            text=message,
            call=("raise_trip", (code, message)),
        )
        self._provisional_trip(code, message)

    def emergency_stop(self, message: str = "stop requested by the operator") -> None:
        """Trip now (code ``operator``): hold, then disable."""
        self._command(OP_EMERGENCY_STOP, text=message, call=("emergency_stop", (message,)))
        self._provisional_trip("operator", message)

    def _provisional_trip(self, code: str, message: str) -> None:
        # the in-process manipulandum trips at the call: so does the proxy, until the
        # loop's own trip (its time and cycle) arrives
        if self.trip is None:
            self.trip = SafetyTrip(code, message, self.clock.now(), self.cycle)
            self._predicted = Mode.TRIPPED

    def enable(self) -> None:
        """Power both stages and hold (between loop runs)."""
        self._call("enable")

    def disable(self) -> None:
        """Power both stages off (never refused; nothing to do when the loop process is gone)."""
        if self._dead is not None:
            return
        self._command(OP_DISABLE, call=("disable", ()))

    def tare(self) -> None:
        """Zero the force sensor (between loop runs)."""
        self._call("tare")

    def clear_trip(self) -> None:
        """Forget a completed trip (between loop runs)."""
        self._call("clear_trip")
        self.trip = None

    def reset_faulted_devices(self) -> None:
        """Reset and bring up again the loop process's devices in FAULT (between runs)."""
        self._call("reset_faulted_devices")

    def cue(self, kind: int, a: tuple[float, ...]) -> None:
        """A cue to the simulated participant of the loop process's world."""
        if self.running:
            self._command(OP_CUE, (kind, *a))
        else:
            self._call("cue", kind, np.asarray(a, dtype=float))

    # ------------------------------------------------------------------ the pipe
    def _died(self, why: str) -> LoopProcessDied:
        if self._dead is None:
            code = self.process.exitcode
            if code is None:
                self.process.kill()  # hung: make sure its devices stop with it
                self.process.join(1.0)
                code = self.process.exitcode
            if code is not None and code < 0:
                try:
                    name = signal.Signals(-code).name
                except ValueError:
                    name = str(-code)
                why += f" (killed by {name})"
            elif code is not None:
                why += f" (exit code {code})"
            self._dead = why
        return LoopProcessDied(self._dead)

    def receive(self, timeout: float | None = None):
        deadline = None if timeout is None else time.monotonic() + timeout
        while not self.conn.poll(0.05):
            if self.process.exitcode is not None:
                raise self._died("the loop process ended")
            if deadline is not None and time.monotonic() > deadline:
                raise self._died("the loop process did not answer")
        try:
            return self.conn.recv()
        except (EOFError, OSError) as exc:
            raise self._died(f"the loop process's pipe closed ({exc})") from None

    def _call(self, name: str, *args):
        if self._dead is not None:
            raise LoopProcessDied(self._dead)
        try:
            self.conn.send(("call", name, args))
        except (BrokenPipeError, OSError):
            raise self._died("the loop process's pipe is broken") from None
        status, result, state = self.receive(30.0)
        self._set_state(state)
        if status == "error":
            raise RuntimeError(f"loop process: {result}")
        return result

    def _set_state(self, state: dict) -> None:
        self._mode = self._predicted = Mode(state["mode"])
        self.trip = state["trip"]
        self.x[:] = state["x"]
        self.v[:] = state["v"]
        self.wrench[:] = state["wrench"]
        onset = state["onset"]
        self._onset = -1 if onset is None else int(onset)
        self._acked = self._sent
        self.next_cycle = int(state["cycle"])

    def shutdown(self, timeout: float = 10.0) -> None:
        """Ask the loop process to stop its devices and end; kill it if it does not."""
        if self._dead is None and self.process.is_alive():
            try:
                self.conn.send(("shutdown",))
                self.receive(timeout)
            except (LoopProcessDied, BrokenPipeError, OSError):
                pass
        self.process.join(timeout)
        if self.process.is_alive():
            self.process.kill()
            self.process.join(1.0)
        for ring in (self.samples, self.commands, self.events):
            ring.close()

    # ------------------------------------------------------------------ a loop run
    def _take(self, s: np.void) -> None:
        """One received sample: record it, update the state, capture it."""
        row = s["row"]
        if self.recorder is not None:
            self.recorder.write_packed(row)
        self.x[:] = row[self._sx]
        self.v[:] = row[self._sv]
        self.wrench[:] = row[self._sw]
        self.u_pert[:] = row[self._su]
        self._mode = Mode(int(row[self._im]))
        t = float(row[self._it])
        cycle = int(s["cycle"])
        self.cycle = cycle
        self.next_cycle = cycle + 1
        self._onset = int(s["onset"])
        self.dropped = int(s["dropped"])
        trips = int(s["trips"])
        if trips != self._trips:
            self._trips = trips
            self._read_events()
        acked = int(s["acked"])
        index = self._capture.count
        if acked != self._acked:
            seq = self.last_path_seq
            if self._acked < seq <= acked:
                self._applied[seq] = (cycle, t, index)
            self._acked = acked
            if len(self.events):
                self._read_events()
        self._capture.append(t, self.x, row[self._fx], self.u_pert)

    def _read_events(self) -> None:
        e = self._event
        while self.events.pop_into(e):
            text = _text(e["text"])
            if int(e["kind"]) == EVENT_TRIP:
                code = TRIP_CODES[int(e["code"])]
                self.trip = SafetyTrip(code, text, float(e["time"]), int(e["cycle"]))
            else:
                self.refused.append(text)

    def run(
        self, step: Callable[[int, int, float], bool], poll_s: float | None = None
    ) -> tuple[LoopTiming, np.ndarray, np.ndarray]:
        """One loop run: ``step(k, cycle, t)`` for every sample until it returns False.

        The samples after the one whose step returned False (the loop process
        runs on until the stop command reaches it) are recorded and update the
        state, without a step. Returns the loop process's timing of the run and
        its cycle start times and compute durations.

        Raises
        ------
        LoopProcessDied
            The loop process ended, or its samples stopped for :data:`DEAD_AFTER_S`.
        """
        if self._dead is not None:
            raise LoopProcessDied(self._dead)
        poll_s = self.period / 4 if poll_s is None else poll_s
        self.conn.send(("run",))
        self.running = True
        samples = self.samples
        stopping = False
        reply = None
        last_seen = time.monotonic()
        try:
            while reply is None:
                s = samples.peek()
                if s is None:
                    if stopping and self.conn.poll():
                        reply = self.receive()
                        break
                    now = time.monotonic()
                    if self.process.exitcode is not None:
                        raise self._died("the loop process ended during a loop run")
                    if now - last_seen > DEAD_AFTER_S:
                        raise self._died(
                            f"the loop process sent no sample for {DEAD_AFTER_S * 1e3:.0f} ms"
                        )
                    time.sleep(poll_s)
                    continue
                last_seen = time.monotonic()
                self._take(s)
                samples.release()
                if not stopping:
                    try:
                        keep = step(int(s["k"]), self.cycle, float(s["row"][self._it]))
                    except BaseException:
                        self._abandon_run()
                        raise
                    if not keep:
                        self._send_stop()
                        stopping = True
            while (s := samples.peek()) is not None:  # published before the reply
                self._take(s)
                samples.release()
        finally:
            self.running = False
        status, result, state = reply
        if status == "error":
            raise RuntimeError(f"loop process: {result}")
        timing, starts, compute, next_cycle = result
        self.next_cycle = next_cycle
        self._read_events()
        return timing, starts, compute

    def _send_stop(self) -> None:
        slot = self.commands.reserve()
        while slot is None:  # never drop the stop: wait for the loop to take commands
            if self.process.exitcode is not None:
                raise self._died("the loop process ended during a loop run")
            time.sleep(self.period)
            slot = self.commands.reserve()
        self._sent += 1
        slot["op"], slot["seq"], slot["n"] = OP_STOP_RUN, self._sent, 0
        self.commands.publish()

    def _abandon_run(self) -> None:
        """The main process's step raised: stop the run, drain its samples, then re-raise."""
        try:
            self._send_stop()
            while True:
                s = self.samples.peek()
                if s is not None:
                    self._take(s)
                    self.samples.release()
                elif self.conn.poll(0.05):
                    self.conn.recv()
                    break
                elif self.process.exitcode is not None:
                    break
            while (s := self.samples.peek()) is not None:
                self._take(s)
                self.samples.release()
        except Exception:  # noqa: BLE001, S110 - the step's exception is the one to report
            pass
