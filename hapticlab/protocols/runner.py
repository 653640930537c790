"""Runs a protocol's trial list on the manipulandum through the state machine.

One :class:`ExperimentRunner` per session run. Each block of the trial list
runs as one control-loop run; the machine (:mod:`hapticlab.protocols.machine`)
advances once per cycle on the session clock, so a simulated session is
reproducible and runs faster than real time. Operator prompts happen only
between loop runs (block boundaries, pauses, safety trips), with the stages
disabled.

Positions in the protocol are in the shoulder frame; the runner adds the
shoulder position (apparatus frame) measured at the start of the session.
"""

from __future__ import annotations

import math
import queue
import signal
import threading
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np

from hapticlab.apparatus.loop_process import LoopProcessDied, ManipulandumProxy
from hapticlab.apparatus.manipulandum import Manipulandum, Mode
from hapticlab.control.loop import ControlLoop
from hapticlab.devices import LifecycleState
from hapticlab.devices.lifecycle import DeviceError
from hapticlab.perturbation import direction, force_profile, position_profile
from hapticlab.protocols.design import DesignEntry
from hapticlab.protocols.live import LiveSnapshot
from hapticlab.protocols.machine import build_machine
from hapticlab.protocols.operator import InputClosed, Operator
from hapticlab.protocols.outputs import Display
from hapticlab.session.errors import SessionWriteError
from hapticlab.session.model import Trial

DISPLAY_RATE_HZ = 240.0
"""Rate at which the cursor is published to the display: a few samples per frame of a
60 Hz screen, so that the newest sample a frame shows is at most a few ms old."""
MAX_TRIPS_IN_A_ROW = 3
MAX_ATTEMPTS = 5
"""Attempts of one design entry in one run before it is left unfinished (for --resume)."""
STOPPED = "stopped by operator"
"""Run status of a session the operator ended (Ctrl-C twice, abort, a declined prompt)."""
LOOP_DIED = "loop process died"
"""Run status of a session whose loop process ended or stopped answering."""


class Interrupts:
    """Ctrl-C handling: the first pauses at the next trial boundary, the second stops now.

    While the operator is asked something (:meth:`prompting`), Ctrl-C raises
    ``KeyboardInterrupt`` instead, so that a prompt never waits on after it:
    the runner ends the session there, with the stages disabled.
    """

    def __init__(self, operator: Operator | None = None) -> None:
        self.operator = operator
        self.pause_requested = False
        self.stop_now = False
        self._previous = None

    def _handler(self, signum, frame) -> None:  # noqa: ARG002 - signal handler signature
        if not self.pause_requested:
            self.pause_requested = True
            if self.operator is not None:
                self.operator.info(
                    "\nCtrl-C: pausing at the next trial boundary (Ctrl-C again stops motion now)"
                )
        else:
            self.stop_now = True

    def install(self) -> None:
        if threading.current_thread() is threading.main_thread():
            self._previous = signal.signal(signal.SIGINT, self._handler)

    def restore(self) -> None:
        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)
            self._previous = None

    @contextmanager
    def prompting(self) -> Iterator[None]:
        """Ctrl-C raises ``KeyboardInterrupt`` inside the block (a prompt is waiting)."""
        if self._previous is None:
            yield
            return
        signal.signal(signal.SIGINT, signal.default_int_handler)
        try:
            yield
        finally:
            signal.signal(signal.SIGINT, self._handler)


class TrialQueue:
    """The entries of one block still to run; an aborted entry goes back in later.

    Like PsychoPy's TrialHandler2: the aborted entry is inserted at a random
    position among the entries still to come (the end when none are left).
    """

    def __init__(self, entries: Sequence[DesignEntry], rng: np.random.Generator) -> None:
        self.entries = list(entries)
        self.rng = rng

    def __len__(self) -> int:
        return len(self.entries)

    def pop(self) -> DesignEntry | None:
        return self.entries.pop(0) if self.entries else None

    def requeue(self, entry: DesignEntry) -> None:
        where = int(self.rng.integers(1, len(self.entries) + 1)) if self.entries else 0
        self.entries.insert(where, entry)


class TrialWriter:
    """Writes finished trials on a thread of its own so the loop does no file I/O."""

    def __init__(self, recording, on_written=None) -> None:
        self.recording = recording
        self.on_written = on_written
        """Called on the writer thread with each trial once it is in the file."""
        self._queue: queue.Queue = queue.Queue()
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="hapticlab-trials", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while True:
            trial = self._queue.get()
            try:
                if trial is None:
                    return
                if self._error is None:
                    self.recording.add_trial(trial)
                    self.recording.flush_events()
                    if self.on_written is not None:
                        self.on_written(trial)
            except BaseException as exc:  # noqa: BLE001 - surfaced on the loop's thread
                self._error = exc
            finally:
                self._queue.task_done()

    def submit(self, trial: Trial) -> None:
        self.check()
        self._queue.put(trial)

    def drain(self) -> None:
        """Wait until every submitted trial is written."""
        self._queue.join()
        self.check()

    def check(self) -> None:
        if isinstance(self._error, SessionWriteError):
            raise self._error
        if self._error is not None:
            raise RuntimeError(f"writing a trial failed: {self._error}") from self._error

    def close(self) -> None:
        self._queue.put(None)
        self._thread.join()
        self.check()


@dataclass
class RunSummary:
    """The outcome of a run."""

    status: str = "running"
    detail: str = ""
    completed: int = 0
    aborted: int = 0
    remaining: int = 0
    abort_reasons: dict[str, int] = field(default_factory=dict)
    trips: list[str] = field(default_factory=list)
    total: int = 0
    """Entries of the whole trial list."""
    done_before: int = 0
    """Entries completed before this run (by earlier segments of a resumed session)."""


class ExperimentRunner:
    """The trial list on the manipulandum, trial by trial, block by block.

    Parameters
    ----------
    spec : ProtocolSpec
        The validated protocol (``hapticlab.protocols.schema``).
    entries : sequence of DesignEntry
        The entries to run (all of the drawn list, or the unfinished ones on resume).
    manipulandum : Manipulandum or ManipulandumProxy
        Enabled; its recorder already set. A proxy runs each loop run in the
        loop process (:mod:`hapticlab.apparatus.loop_process`) and the runner's
        per-cycle work here, once per sample received.
    rig : Rig
        For the clock, the rate and device recovery after a fault.
    recording : SessionRecording
    operator : Operator
    display : Display
    shoulder : (2,) array
        Shoulder position in the apparatus frame, m.
    seed : int
        Seeds the re-queue positions.
    interrupts : Interrupts
    mocap_recorder : SampleRecorder or None
        Receives motion-capture frames (t, frame, markers, missing).
    total_entries : int, optional
        Entries of the whole trial list (default: ``entries``).
    live : LiveSnapshot, optional
        Written for the operator's live view (:mod:`hapticlab.protocols.live`):
        a few plain assignments every ``live.every`` cycles, the rest at state
        changes and trial ends.
    """

    def __init__(
        self,
        spec,
        entries: Sequence[DesignEntry],
        manipulandum: Manipulandum,
        rig,
        recording,
        operator: Operator,
        display: Display,
        shoulder: np.ndarray,
        seed: int,
        interrupts: Interrupts,
        mocap_recorder=None,
        total_entries: int | None = None,
        live: LiveSnapshot | None = None,
    ) -> None:
        self.spec = spec
        self.m = manipulandum
        self.remote = isinstance(manipulandum, ManipulandumProxy)
        """The control cycle runs in a loop process; the runner acts on its samples."""
        self._path_seq = 0
        self.rig = rig
        self.clock = rig.clock
        self.rate = float(rig.spec.rate_hz)
        self.recording = recording
        self.operator = operator
        self.display = display
        self.shoulder = np.asarray(shoulder, dtype=float)
        self.interrupts = interrupts
        self.mocap_recorder = mocap_recorder
        self.rng = np.random.default_rng([int(seed), 1])
        self.total = total_entries if total_entries is not None else len(entries)
        self.done_before = self.total - len(entries)
        self.summary = RunSummary(total=self.total, done_before=self.done_before)
        self.blocks = _blocks(entries)
        self._index = {
            "static": recording.next_index("static"),
            "dynamic": recording.next_index("dynamic"),
        }
        self._cycle = 0
        self._t = self.clock.now()
        self._exit: str | None = None
        self._trips_in_a_row = 0
        self._beep_at: float | None = None
        self.screen = rig.display
        """The rig's participant screen (a device of kind ``display``), or None."""
        self._attempts: dict[int, int] = {}
        self.entry: DesignEntry | None = None
        self.queue = TrialQueue([], self.rng)
        self._prepare_profiles()
        self._display_every = max(1, int(round(self.rate / DISPLAY_RATE_HZ)))
        self._mocap_every = max(1, int(round(self.rate / 100.0)))
        self._mocap_frame = -1
        self._mocap_seen_at = self._t  # clock time of the last new frame
        self._markers_seen_at: dict[str, float] = {}
        self._last_state = "boundary"
        build_machine(self, after_state_change="_on_state_change")
        self._ticks = {
            "boundary": self._tick_boundary,
            "static_move": self._tick_until_held("arrived"),
            "static_settle": self._tick_until_time("settled"),
            "static_wait": self._tick_until_time("waited"),
            "static_perturb": self._tick_until_held("perturbed"),
            "static_record": self._tick_record,
            "dynamic_return": self._tick_until_held("arrived"),
            "dynamic_ready": self._tick_ready,
            "dynamic_reach": self._tick_reach,
            "dynamic_goal": self._tick_record,
            "paused": _nothing,
            "blockdone": _nothing,
            "done": _nothing,
        }
        self._stored = 0
        self.live = live
        if live is not None:
            live.blocks = len(self.blocks)
            live.speed_limit = float(self.m.safety.speed_limit)
            live.admittance_speed_limit = float(self.m.safety.admittance_speed_limit)
            live.force_limit = float(self.m.safety.force_limit)
        self._live_every = live.every if live is not None else 0
        self.writer = TrialWriter(recording, self._written)

    # ------------------------------------------------------------------ setup
    def _prepare_profiles(self) -> None:
        fs = self.rate
        st, dy = self.spec.static, self.spec.dynamic
        if st is not None:
            kin = position_profile(st.perturbation.amplitude, st.perturbation.T_p1, fs)
            self._static_pos, self._static_vel = kin.pos, kin.vel
        if dy is not None:
            u, _ = force_profile(dy.perturbation.T_p1, fs, self.m.M_adm[0, 0], self.m.D_adm[0, 0])
            self._dynamic_force = dy.perturbation.amplitude * u
            self._dynamic_T_pert = u.size / fs
            self._start = self.shoulder + np.asarray(dy.start, dtype=float)
            self._goal = self.shoulder + np.asarray(dy.goal, dtype=float)
            self._trigger = (1, float(self.shoulder[1] + dy.trigger_x2))

    # ------------------------------------------------------------------ run
    def run(self) -> RunSummary:
        """Run every block; returns the summary (also when stopped early)."""
        self.interrupts.install()
        self._t_first = self.clock.now()
        try:
            try:
                self.display.boundary(self.rig.spec.apparatus.workspace)
                for name, entries in self.blocks:
                    if not self._run_block(name, entries):
                        break
                else:
                    self.summary.status = "completed"
            except KeyboardInterrupt:
                self._stopped(STOPPED, "Ctrl-C at a prompt: motion stopped")
            except InputClosed:
                self._stopped(STOPPED, "end of input at a prompt: motion stopped")
            except LoopProcessDied as exc:
                detail = f"{exc}: the stages are no longer controlled by hapticlab"
                self._log("loop_process_died", detail)
                self.operator.info(f"LOOP PROCESS DIED: {detail}. The session ends here.")
                self._stopped(LOOP_DIED, str(exc))
            finally:
                self.interrupts.restore()
                self._safe_stop()
                self.writer.close()
                self._finish_display()
        except BaseException as exc:
            self.summary.status = "failed"
            self.summary.detail = f"{type(exc).__name__}: {exc}"
            raise
        finally:
            self.summary.remaining = self.total - self.done_before - self.summary.completed
            try:
                self.recording.flush_events()
            except SessionWriteError:
                pass  # the error in flight (or the status write after it) reports it
        return self.summary

    def _confirm(self, question: str, default: bool) -> bool:
        with self.interrupts.prompting():
            return self.operator.confirm(question, default)

    def _run_block(self, name: str, entries: list[DesignEntry]) -> bool:
        """Run one block; False when the session must stop."""
        pause = self.spec.dynamic.pause_between_blocks if self.spec.dynamic else True
        if pause and not self._confirm(f"Start {name} ({len(entries)} trials)?", True):
            return self._stopped(STOPPED, f"declined to start {name}")
        self.queue = TrialQueue(entries, self.rng)
        live = self.live
        if live is not None:
            live.block = name
            live.block_index += 1
        self._log("block_start", name)
        run = 0
        while True:
            self._exit = None
            if self.remote:
                if live is not None:
                    live.loop, live.k = None, 0
                timing, starts, compute = self.m.run(self._remote_step)
                self._cycle = self.m.next_cycle
            else:
                loop = ControlLoop(self.clock, self.rate, realtime=not self.clock.simulated)
                if live is not None:
                    live.loop, live.k = loop, 0
                timing = loop.run(self._step)
                starts, compute = loop.cycle_times()
            self.recording.store_loop_timing(
                f"{name.replace(' ', '_')}_{run:02d}", timing.as_attrs(), starts, compute
            )
            run += 1
            self._store_frames()
            self.writer.drain()
            reason = self._exit
            if reason == "block_done":
                self._log("block_end", name)
                self.next_block()
                return True
            if reason == "stop":
                return self._stopped(STOPPED, "Ctrl-C twice: motion stopped")
            if reason == "trip":
                if not self._recover():
                    return self._stopped("safety trip", self.summary.trips[-1])
            elif reason == "pause":
                with self.interrupts.prompting():
                    choice = self.operator.choose(
                        "Paused at a trial boundary.", ("resume", "skip", "abort"), "resume"
                    )
                self.interrupts.pause_requested = False
                if choice == "abort":
                    self.finish()
                    return self._stopped(STOPPED, "aborted at a pause")
                if choice == "skip" and len(self.queue):
                    skipped = self.queue.pop()
                    self._log("skip", f"design entry {skipped.design_index}")
                self.resume()
                self.m.enable()

    def _stopped(self, status: str, detail: str) -> bool:
        self.summary.status, self.summary.detail = status, detail
        return False

    def _safe_stop(self) -> None:
        try:
            if self.m.mode is Mode.ADMITTANCE:
                self.m.stop_admittance()
            self.m.disable()
        except Exception:  # noqa: BLE001 - cleanup must go on
            pass

    def _recover(self) -> bool:
        """After a completed safe stop: ask, reset faulted devices, clear and re-enable."""
        trip = self.m.trip
        self.summary.trips.append(f"{trip.code}: {trip.message}")
        self._trips_in_a_row += 1
        self.operator.info(f"SAFETY TRIP ({trip.code}): {trip.message}. Motion stopped.")
        if self._trips_in_a_row > MAX_TRIPS_IN_A_ROW or not self._confirm(
            "Clear the trip and continue with the next trial?", False
        ):
            return False
        for device in self.rig.devices.values():
            if device.state is LifecycleState.FAULT:
                device.reset()
                device.bring_up()
        if self.remote:
            self.m.reset_faulted_devices()  # the loop process's stages and sensor
        self.m.clear_trip()
        self.m.enable()
        return True

    # ------------------------------------------------------------------ the cycle
    def _step(self, k: int, t: float) -> bool:
        self.m.step(self._cycle, t)
        return self._after_step(k, t)

    def _remote_step(self, k: int, cycle: int, t: float) -> bool:
        """The per-cycle work for a sample of the loop process (its cycle ``cycle``)."""
        self._cycle = cycle
        return self._after_step(k, t)

    def _after_step(self, k: int, t: float) -> bool:
        """The main process's work of cycle ``k`` at ``t``: the machine, displays, mocap."""
        self._t = t
        m = self.m
        if self.interrupts.stop_now and m.trip is None:
            m.emergency_stop("Ctrl-C twice")
        self._ticks[self.state](t)
        if self._beep_at is not None and t >= self._beep_at:
            scheduled, self._beep_at = self._beep_at, None
            self.display.beep()  # the timing beep, 2 s after the go cue, whatever the state
            self._log("beep", f"scheduled {scheduled:.6f} s")
        if self._cycle % self._display_every == 0:
            self.display.cursor(m.x)
        if self.mocap_recorder is not None and self._cycle % self._mocap_every == 0:
            self._record_mocap(t)
        if self._live_every and self._cycle % self._live_every == 0:
            live = self.live
            i = live.n % live.size
            live.path[i] = m.x
            live.velocity[i] = m.v
            live.force[i] = m.wrench[:2]
            live.k, live.t, live.trip, live.mode = k, t, m.trip, m.mode
            live.n += 1
        self._cycle += 1
        return self._exit is None

    def _record_mocap(self, t: float) -> None:
        mocap = self.rig.motion_capture
        names = mocap.marker_names
        try:
            frame = mocap.read()
        except DeviceError as exc:
            self._mocap_lost(t, f"motion capture failed: {exc}")
            return
        if frame.frame != self._mocap_frame:
            self._mocap_frame = frame.frame
            self._mocap_seen_at = t
            pts = np.array([frame.markers.get(n, (np.nan,) * 3) for n in names], dtype=float)
            miss = np.array([n in frame.missing for n in names])
            self.mocap_recorder.write((t, frame.frame, pts, miss))
            for n in names:
                if n not in frame.missing:
                    self._markers_seen_at[n] = t
        self._watch_markers(t, names)

    def _watch_markers(self, t: float, names: Sequence[str]) -> None:
        """Trip when, during a trial, frames stop or a marker stays lost: the trial would not be
        the recording the operator thinks it is."""
        if self.state == "boundary":  # between trials nothing depends on the markers
            self._mocap_seen_at = t
            self._markers_seen_at = dict.fromkeys(names, t)
            return
        limit = self.m.safety.markers_lost_after_s
        if t - self._mocap_seen_at > limit:
            self._mocap_lost(
                t, f"no motion-capture frame for {t - self._mocap_seen_at:.2f} s (limit {limit} s)"
            )
            return
        lost = [n for n in names if t - self._markers_seen_at.get(n, t) > limit]
        if lost:
            self._mocap_lost(
                t, f"marker(s) {', '.join(lost)} lost for more than {limit} s: check the cameras"
            )

    def _mocap_lost(self, t: float, message: str) -> None:
        if self.m.trip is None:
            self.m.raise_trip("motion_capture", message)

    # ------------------------------------------------------------------ boundary
    def _tick_boundary(self, t: float) -> None:
        m = self.m
        if self.interrupts.stop_now:
            if m.trip is None or m.stopped:  # after the hold, the stages are off
                self._exit = "stop"
            return
        if m.trip is not None:
            if m.stopped:
                self._exit = "trip"
            return
        if (self.interrupts.pause_requested or not self.queue) and not self._at_rest():
            return  # the loop run ends only with the stages holding still
        if self.interrupts.pause_requested:
            self.pause()
            self._exit = "pause"
            return
        entry = self.queue.pop()
        if entry is None:
            self.end_block()
            self._exit = "block_done"
            return
        self.entry = entry
        if self.live is not None:
            self.live.task = entry.task
        if entry.task == "static":
            self.begin_static()
        else:
            self.begin_dynamic()

    def _at_rest(self) -> bool:
        """True once the stages hold still; else brake the admittance to a hold first.

        A loop run must not end with the handle in admittance mode: between
        runs (the operator's prompt, the block's storage) nothing renders it,
        and the drives extrapolate their last setpoint at its velocity (the
        last trial of a dynamic block ends moving, 10-20 mm/s). The next run's
        first cycle then finds the handle mm away and the brake starts from a
        stale state: a force or speed trip at the block's start.
        """
        m = self.m
        if m.mode is Mode.ADMITTANCE:
            m.stop_admittance()
            self.display.release()
        return m.mode is not Mode.ADMITTANCE and m.mode is not Mode.POSITION

    # ------------------------------------------------------------------ generic ticks
    def _tick_until_held(self, trigger: str):
        def tick(t: float) -> None:
            if self._check_trip():
                return
            if self.m.mode is Mode.HOLD:
                self.trigger(trigger)

        return tick

    def _tick_until_time(self, trigger: str):
        def tick(t: float) -> None:
            if self._check_trip():
                return
            if t >= self._until:
                self.trigger(trigger)

        return tick

    def _tick_record(self, t: float) -> None:
        if self._check_trip():
            return
        if t >= self._until:
            self._store(aborted=False)
            self.recorded()

    def _check_trip(self) -> bool:
        trip = self.m.trip
        if trip is not None:
            self._abort(f"safety trip ({trip.code}): {trip.message}")
            return True
        return False

    # ------------------------------------------------------------------ static task
    def on_enter_static_move(self, event) -> None:
        self.display.release()
        self._posture = self.shoulder + np.asarray(self.entry.posture, dtype=float)
        self.m.move_to(self._posture)

    def on_enter_static_settle(self, event) -> None:
        self.display.hold_still(self._posture)
        self._until = self._t + self.spec.static.settle

    def on_enter_static_wait(self, event) -> None:
        st = self.spec.static
        n = int(math.ceil((self.entry.wait + st.record_after + 0.1) * self.rate)) + 2
        self.m.capture_begin(n)
        self._onset = -1
        self._until = self._t + self.entry.wait

    def on_enter_static_perturb(self, event) -> None:
        u = direction(self.entry.angle)
        x = self._posture + self._static_pos[:, None] * u
        v = self._static_vel[:, None] * u
        self._onset = self.m.capture_count  # the path's first cycle is the next sample
        self._onset_t = self._t + 1.0 / self.rate
        self.m.follow_path(x, v)
        if self.remote:
            self._path_seq = self.m.last_path_seq  # its first cycle: when the loop applied it
        self.display.cursor_visible(False)  # hidden from the perturbation to the trial's end
        self._log("cursor", "hidden")

    def on_enter_static_record(self, event) -> None:
        if self.remote:
            # the path is done (HOLD), so the loop process has applied it: its first
            # sample is the onset (the in-process loop applies it at the next cycle)
            applied = self.m.applied(self._path_seq)
            if applied is not None:
                _, self._onset_t, self._onset = applied
        self._until = self._onset_t + self.spec.static.record_after - 1.0 / self.rate

    # ------------------------------------------------------------------ dynamic task
    def on_enter_dynamic_return(self, event) -> None:
        self.display.release()
        self.m.stop_admittance()
        self.m.move_to(self._start)

    def on_enter_dynamic_ready(self, event) -> None:
        dy = self.spec.dynamic
        self.m.start_admittance()
        n = self.entry.wait + dy.max_duration + dy.goal_hold + dy.record_after_goal + 0.2
        self.m.capture_begin(int(math.ceil(n * self.rate)) + 2)
        self._until = self._t + self.entry.wait
        self._onset = -1
        self.display.hold_still(self._start)
        self.display.target(self._goal)

    def _tick_ready(self, t: float) -> None:
        if self._check_trip():
            return
        x = self.m.x
        if math.hypot(x[0] - self._start[0], x[1] - self._start[1]) > (
            self.spec.dynamic.start_tolerance
        ):
            self._abort("moved before the go cue")
        elif t >= self._until:
            self.go()

    def on_enter_dynamic_reach(self, event) -> None:
        dy = self.spec.dynamic
        self._t_go = self._t
        self._beep_at = self._t + dy.beep_at
        self._in_goal_since: float | None = None
        self._cursor_hidden = False
        if self.entry.perturbed:
            force = self._dynamic_force[:, None] * direction(self.entry.angle)
            self.m.arm_perturbation(force, self._trigger)
        self.display.go(self._goal, dy.movement_duration)

    def _tick_reach(self, t: float) -> None:
        if self._check_trip():
            return
        dy = self.spec.dynamic
        m = self.m
        if m.perturbation_onset is not None and dy.hide_cursor_during_perturbation:
            inside = (self._cycle - m.perturbation_onset) / self.rate < self._dynamic_T_pert
            if inside != self._cursor_hidden:
                self._cursor_hidden = inside
                self.display.cursor_visible(not inside)
                self._log("cursor", "hidden" if inside else "shown")
        if t - self._t_go > dy.max_duration:
            self._abort("too slow")
            return
        x = m.x
        if math.hypot(x[0] - self._goal[0], x[1] - self._goal[1]) <= dy.goal_radius:
            if self._in_goal_since is None:
                self._in_goal_since = t
            elif t - self._in_goal_since >= dy.goal_hold:
                self.reached()
        else:
            self._in_goal_since = None

    def on_enter_dynamic_goal(self, event) -> None:
        self._until = self._t + self.spec.dynamic.record_after_goal

    # ------------------------------------------------------------------ trials
    def _store(self, aborted: bool, reason: str = "") -> None:
        entry = self.entry
        m = self.m
        try:
            cap = m.capture_end()
        except RuntimeError:
            cap = None  # aborted before recording started
        if cap is None or cap["t"].shape[0] < 2:
            return  # aborted before anything was recorded (the abort event says why)
        n = cap["t"].shape[0]
        onset = -1
        if entry.task == "static":
            onset = self._onset if 0 <= self._onset < n else -1
        elif entry.perturbed and m.perturbation_onset is not None:
            first_cycle = self._cycle - (n - 1)
            onset = m.perturbation_onset - first_cycle
            onset = onset if 0 <= onset < n else -1
        perturbed = entry.perturbed and onset >= 0
        if entry.perturbed and not perturbed and not aborted:
            aborted, reason = True, "perturbation did not fire"
        task = entry.task
        trial = Trial(
            task=task,
            index=self._index[task],
            x=cap["x"].copy(),
            f_sensor=cap["f_sensor"].copy(),
            u_pert=cap["u_pert"].copy(),
            perturbed=perturbed,
            onset=onset if perturbed else -1,
            angle=float(entry.angle) if perturbed else float("nan"),
            mode="position" if task == "static" else "admittance",
            block=int(entry.block),
            posture=self._posture.copy() if task == "static" else None,
            aborted=aborted,
            abort_reason=reason if aborted else None,
            design_index=int(entry.design_index),
        )
        self._index[task] += 1
        self.writer.submit(trial)
        if self.live is not None:
            self.live.aborted += int(aborted)
        if aborted:
            self.summary.aborted += 1
            key = reason.split(":")[0]
            self.summary.abort_reasons[key] = self.summary.abort_reasons.get(key, 0) + 1
        else:
            self.summary.completed += 1
            self._trips_in_a_row = 0

    def _abort(self, reason: str) -> None:
        entry = self.entry
        self._log("abort", f"design entry {entry.design_index}: {reason}")
        self._store(aborted=True, reason=reason)
        if self.m.mode is Mode.ADMITTANCE:
            self.m.stop_admittance()
        self.m.cancel_perturbation()
        self.display.release()
        self._attempts[entry.design_index] = self._attempts.get(entry.design_index, 0) + 1
        if self._attempts[entry.design_index] < MAX_ATTEMPTS:
            self.queue.requeue(entry)
        else:
            self._log("give_up", f"design entry {entry.design_index}: {MAX_ATTEMPTS} attempts")
        self.abort()

    def _written(self, trial: Trial) -> None:
        """Progress, reported once a completed trial is in the file (writer thread)."""
        if not trial.aborted:
            self._stored += 1
            if self.live is not None:
                self.live.done = self.done_before + self._stored
                self.live.wall_done.append(time.perf_counter())
            self._progress()

    def _progress(self) -> None:
        done = self.done_before + self._stored
        per_trial = (self._t - self._t_first) / max(self._stored, 1)
        left = (self.total - done) * per_trial
        self.operator.progress(
            f"trial {done}/{self.total} done, {self.summary.aborted} aborted, "
            f"about {left / 60:.1f} min {'of simulated time ' if self.clock.simulated else ''}left"
        )

    # ------------------------------------------------------------------ the screen's log
    def _store_frames(self) -> None:
        """Store the frames the screen showed during the last loop run (``/display``)."""
        if self.screen is None:
            return
        frames = self.screen.take_frames()
        if frames["flip_time"].shape[0]:
            self.recording.store_display_frames(frames, _display_attrs(self.screen))

    def _finish_display(self) -> None:
        """At the end of the run: stop the screen, store its last frames and the beeps.

        Each beep the sound backend played becomes a ``beep_played`` event at
        the session time of the play call; with a measured onset (the disk
        audio driver) the detail gives the onset and the latency from the
        scheduled time.
        """
        screen = self.screen
        if screen is None:
            return
        try:
            sound = screen.finish()
            self._store_frames()
        except Exception as exc:  # noqa: BLE001 - the data of the run is already stored
            self.operator.info(f"warning: the participant's screen: {exc}")
            return
        if not sound:
            return
        onsets = list(sound.get("onsets", ()))
        played = list(sound.get("played", ()))
        for i, (t_req, wall_req, wall_play) in enumerate(played):
            t_play = t_req + (wall_play - wall_req)
            detail = f"requested {t_req:.6f} s, play call +{1e3 * (wall_play - wall_req):.2f} ms"
            if len(onsets) == len(played):
                t_onset = t_req + (onsets[i] - wall_req)
                detail += (
                    f", onset {t_onset:.6f} s (+{1e3 * (onsets[i] - wall_play):.2f} ms "
                    f"after the play call, {sound.get('driver', '')} audio)"
                )
            self.recording.log_event(t_play, self.state, self.state, "beep_played", detail)

    # ------------------------------------------------------------------ events
    def _on_state_change(self, event) -> None:
        self.recording.log_event(self._t, self._last_state, self.state, event.event.name)
        if self.live is not None:
            self.live.state = self.state
            self.live.events.append((self._t, f"{event.event.name} -> {self.state}"))
        self._last_state = self.state

    def _log(self, trigger: str, detail: str) -> None:
        self.recording.log_event(self._t, self.state, self.state, trigger, detail)
        if self.live is not None:
            self.live.events.append((self._t, f"{trigger} {detail}".strip()))


def _nothing(t: float) -> None:
    pass


def _display_attrs(screen) -> dict:
    """The screen's report (driver, vsync, size) as HDF5 attributes."""
    out: dict = {"device": screen.name, "backend": screen.backend_name}
    for key, value in screen.info.items():
        out[key] = value if isinstance(value, (bool, int, float, str)) else str(value)
    return out


def _blocks(entries: Sequence[DesignEntry]) -> list[tuple[str, list[DesignEntry]]]:
    """Entries grouped into blocks in order: the static task, then each dynamic block."""
    blocks: list[tuple[str, list[DesignEntry]]] = []
    for e in entries:
        name = "static task" if e.task == "static" else f"dynamic block {e.block + 1}"
        if not blocks or blocks[-1][0] != name:
            blocks.append((name, []))
        blocks[-1][1].append(e)
    return blocks
