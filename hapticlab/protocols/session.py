"""``hapticlab run``: a protocol on a rig, from the first prompt to the closed file.

The order of things, so that a wrong input never moves a device: load and
validate the protocol and the rig (errors name file, line and field), check
the protocol against the rig's limits, draw the trial list; then bring the
devices up, ask for the participant's data (arm lengths measured by motion
capture or typed), check the limits again with the measured shoulder, create
the session file with the trial list, and only then tare, enable and run.
Whatever happens, the stages are disabled, the recorders flushed, the run
status written and the devices shut down.
"""

from __future__ import annotations

import os
import re
import sys
from dataclasses import dataclass
from datetime import datetime
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import TextIO

import numpy as np

from hapticlab.apparatus.arm_geometry import ArmMeasurement, ArmMeasurementError, measure_arm
from hapticlab.apparatus.manipulandum import RECORD_CHANNELS, manipulandum_from_rig
from hapticlab.protocols.design import (
    draw_trial_list,
    resolve_seed,
    trial_list_from_table,
    trial_list_table,
)
from hapticlab.protocols.limits import check_against_rig
from hapticlab.protocols.live import LiveOperator, LiveSnapshot, LiveView
from hapticlab.protocols.loop_host import LoopHost, start_loop_process
from hapticlab.protocols.operator import (
    AutoOperator,
    InputClosed,
    Operator,
    TerminalOperator,
    require_terminal,
)
from hapticlab.protocols.outputs import Display, Displays, NullDisplay, SimulatedParticipantDisplay
from hapticlab.protocols.preflight import (
    check_output,
    check_resume_rig,
    expected_bytes,
    read_stored,
)
from hapticlab.protocols.runner import STOPPED, ExperimentRunner, Interrupts, RunSummary
from hapticlab.protocols.schema import load_protocol, parse_protocol
from hapticlab.rig import Rig, default_rig_path
from hapticlab.session.errors import (
    SessionDiskFull,
    SessionFileLost,
    SessionLocked,
    SessionOutputError,
    SessionWriteError,
)
from hapticlab.session.model import Apparatus
from hapticlab.session.quantise import MARKER_STEP
from hapticlab.session.recorder import Channel
from hapticlab.session.recording import ParticipantInfo, SessionRecording
from hapticlab.session.safety import check_unlocked

TYPICAL_L1, TYPICAL_L2 = 0.29, 0.34
"""Defaults offered when arm lengths are typed, m."""


def software_version() -> str:
    try:
        return f"hapticlab {version('hapticlab')}"
    except PackageNotFoundError:
        return "hapticlab (not installed)"


@dataclass
class RunResult:
    """Where the data went and how the run ended."""

    path: Path
    summary: RunSummary


def _simulated_participant(rig: Rig):
    return rig.simulated_participant


def _display(rig: Rig, display: Display | None, loop: LoopHost | None = None) -> Display:
    displays: list[Display] = []
    participant = _simulated_participant(rig)
    if participant is not None:
        displays.append(SimulatedParticipantDisplay(participant))
    cues = None if loop is None else loop.participant_display()
    if cues is not None:
        displays.append(cues)  # the participant of the loop process's world
    if rig.display is not None:
        displays.append(rig.display)  # the participant's screen of the rig file
    displays.append(display or NullDisplay())
    return Displays(displays)


HANDS = ("right", "left")
LENGTH_RANGE = (0.1, 0.6)
"""Arm segment lengths accepted when typed, m (an adult's upper arm and forearm)."""
SHOULDER_RANGE = (-1.0, 1.0)
"""Shoulder coordinates accepted when typed, m (apparatus frame)."""


def _participant_info(
    rig: Rig, operator: Operator, participant_id: str, handedness: str | None
) -> ParticipantInfo:
    hand = handedness or operator.choose("Handedness", HANDS, "right")
    measured: ArmMeasurement | None = None
    if rig.motion_capture is not None:
        operator.info("Measuring the arm with motion capture (keep the arm still) ...")
        try:
            measured = measure_arm(rig.motion_capture, rig.clock)
        except ArmMeasurementError as exc:
            operator.info(f"motion capture could not measure the arm: {exc}")
    if measured is not None:
        operator.info(
            f"  upper arm l1 = {measured.l1:.4f} m (sd {1e3 * measured.l1_sd:.2f} mm), "
            f"forearm l2 = {measured.l2:.4f} m (sd {1e3 * measured.l2_sd:.2f} mm), "
            f"shoulder = [{measured.shoulder[0]:+.4f}, {measured.shoulder[1]:+.4f}] m "
            f"({measured.n_frames} frames)"
        )
        if operator.confirm("Use the measured arm geometry?", True):
            return ParticipantInfo(
                participant_id,
                hand,
                measured.l1,
                measured.l2,
                measured.shoulder,
                measured.l1_sd,
                measured.l2_sd,
                "motion capture",
            )
    fallback = rig.spec.apparatus.shoulder_fallback
    l1 = operator.ask_number("Upper-arm length l1 in m", TYPICAL_L1, *LENGTH_RANGE)
    l2 = operator.ask_number("Forearm length l2 (elbow to handle) in m", TYPICAL_L2, *LENGTH_RANGE)
    sx = operator.ask_number("Shoulder x1 in m (apparatus frame)", fallback[0], *SHOULDER_RANGE)
    sy = operator.ask_number("Shoulder x2 in m (apparatus frame)", fallback[1], *SHOULDER_RANGE)
    typed = ArmMeasurement.typed(l1, l2, [sx, sy])
    return ParticipantInfo(participant_id, hand, typed.l1, typed.l2, typed.shoulder)


def _file_name(participant_id: str, protocol: str) -> str:
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    safe = re.sub(r"[^A-Za-z0-9_.-]", "_", f"{participant_id}_{protocol}")
    return f"{safe}_{stamp}.h5"


def _mocap_channels(rig: Rig) -> tuple[Channel, ...] | None:
    mocap = rig.motion_capture
    if mocap is None:
        return None
    n = len(mocap.marker_names)
    return (
        Channel("t", ()),
        Channel("frame", (), np.int64),
        Channel("markers", (n, 3), step=MARKER_STEP),
        Channel("missing", (n,), np.bool_),
    )


def _expected_bytes(loaded, rig: Rig, entries) -> int:
    return expected_bytes(
        loaded.spec, entries, rig.spec.rate_hz, RECORD_CHANNELS, _mocap_channels(rig)
    )


def run_session(
    protocol_path: str | Path | None,
    rig_path: str | Path | None,
    participant_id: str | None,
    out_dir: str | Path = ".",
    *,
    yes: bool = False,
    resume: str | Path | None = None,
    operator: Operator | None = None,
    display: Display | None = None,
    handedness: str | None = None,
    seed: int | None = None,
    file: str | Path | None = None,
    live: bool | TextIO = False,
) -> RunResult:
    """Run a protocol (or continue a session file with ``resume``) and return the result.

    ``seed`` overrides the protocol's seed of the trial list (both are stored).
    ``file`` names the new session file exactly (it must not exist); by default
    it is ``PARTICIPANT_PROTOCOL_STAMP.h5`` in ``out_dir``, numbered if taken.
    Without ``operator`` and ``yes``, stdin must be a terminal. ``live`` draws
    the operator's live view (:mod:`hapticlab.protocols.live`) on stdout while
    the trials run (for a terminal; the prompts stop it while they wait); a
    text stream instead of True gets the view drawn as on a terminal.

    Raises
    ------
    hapticlab.config.ConfigError
        A bad protocol or rig, before any device moves.
    NoTerminal
        Prompts are needed and stdin is not a terminal (pass ``yes``).
    SessionOutputError
        The output folder cannot take the file or its disk is too full (before anything moves).
    RigMismatch
        ``resume`` with a rig whose rate, devices or apparatus differ from the file's.
    InputClosed
        End of input at a start-up prompt (nothing moved; a file created is marked stopped).
    SessionWriteError
        The file could not be written during the session (it stopped safely).
    KeyboardInterrupt
        Ctrl-C during start-up (nothing moved; a file created is marked stopped).
    """
    if operator is None:
        if not yes:
            require_terminal()
        operator = AutoOperator() if yes else TerminalOperator()
    recording: SessionRecording | None = None
    stored = None
    if resume is not None:
        check_unlocked(resume)  # a live run's file: say so before anything else
        stored = read_stored(resume)
        loaded = parse_protocol(stored.protocol_text, stored.protocol_file)
        entries = trial_list_from_table(stored.trial_list_table)
        todo = [e for e in entries if e.design_index not in stored.completed]
        if not todo:
            operator.info(
                f"{stored.path}: the session is finished ({len(entries)} of {len(entries)} "
                f"trials completed, status {stored.run_status!r}): nothing to do"
            )
            n = len(entries)
            summary = RunSummary("completed", "nothing to do", total=n, done_before=n)
            return RunResult(Path(stored.path), summary)
        rig = (
            Rig.load(rig_path)
            if rig_path is not None
            else Rig.from_text(stored.rig_text, stored.rig_file, part="auto")
        )
    else:
        if protocol_path is None or participant_id is None:
            raise ValueError("a new session needs a protocol and a participant id")
        loaded = load_protocol(protocol_path)
        rig = Rig.load(rig_path if rig_path is not None else default_rig_path(), part="auto")
        entries = todo = []
    loop: LoopHost | None = None
    try:
        if stored is not None:
            check_resume_rig(stored, rig)
            check_output(Path(stored.path).parent, _expected_bytes(loaded, rig, todo))
            if not os.access(stored.path, os.W_OK):
                raise SessionOutputError(stored.path, "the session file is not writable")
            recording = SessionRecording.resume(resume, software_version=software_version())
            seed = recording.seed + recording.segment
            operator.info(
                f"Resuming {recording.path}: {len(entries) - len(todo)} of {len(entries)} "
                f"trials done, {len(todo)} to go (segment {recording.segment})"
            )
        else:
            check_against_rig(loaded, rig.spec, rig_file=str(rig.path))
            seed = resolve_seed(loaded.spec) if seed is None else int(seed)
            entries = todo = draw_trial_list(loaded.spec, seed)
            if file is not None:
                out_dir = Path(file).parent
                if os.path.lexists(file):
                    raise SessionOutputError(str(file), "exists; choose another session file")
            check_output(out_dir, _expected_bytes(loaded, rig, entries))
        for warning in rig.warnings:
            operator.info(f"warning: {warning}")
        if rig.part == "host":
            loop = start_loop_process(rig)  # before the rig's devices: it sets time 0
            operator.info(f"Loop process {loop.pid}: {loop.info.realtime}")
        rig.bring_up()
        if recording is None:
            info = _participant_info(rig, operator, participant_id, handedness)
            check_against_rig(loaded, rig.spec, shoulder=info.shoulder, rig_file=str(rig.path))
            recording = _create(loaded, rig, info, out_dir, seed, entries, file, loop)
            operator.info(f"Session file: {recording.path}")
        summary = _run(
            loaded, rig, recording, operator, display, todo, len(entries), seed, live, loop
        )
        return RunResult(Path(recording.path), summary)
    finally:
        _close(rig, recording, loop)


def _create(
    loaded,
    rig: Rig,
    info: ParticipantInfo,
    out_dir,
    seed: int,
    entries,
    file=None,
    loop: LoopHost | None = None,
):
    """Create the session file with the participant, the sources and the trial list.

    An automatic name that is taken gets a numbered suffix (two runs started
    together never share a file); a ``file`` named by the user is created
    exclusively or not at all. Interrupted half-way (Ctrl-C),
    :meth:`SessionRecording.create` removes the partial file: it holds no trial
    yet, and a file left ``running`` would look like a crashed session.
    """
    M_adm, D_adm, M_handle = rig.spec.apparatus.matrices()
    participant = _simulated_participant(rig)
    pi_truth = None if participant is None else np.asarray(participant.truth()["pi"])
    if loop is not None:  # the force sensor and the world are the loop process's
        pi_truth, force_delay_s = loop.info.pi_truth, loop.info.force_delay_s
    else:
        force_delay_s = rig.force_sensor.group_delay_s
    path = (
        Path(file)
        if file is not None
        else Path(out_dir) / _file_name(info.participant_id, loaded.name)
    )
    return SessionRecording.create(
        path,
        sample_rate_hz=rig.spec.rate_hz,
        participant=info,
        apparatus=Apparatus(
            M_adm=M_adm,
            D_adm=D_adm,
            M_handle=M_handle,
            force_delay_s=force_delay_s,
        ),
        protocol_text=loaded.text,
        protocol_file=str(loaded.path),
        rig_text=rig.text,
        rig_file=str(rig.path),
        seed=seed,
        trial_list_table=trial_list_table(entries),
        software_version=software_version(),
        pi_truth=pi_truth,
        unique=file is None,
    )


def _close(rig: Rig, recording: SessionRecording | None, loop: LoopHost | None = None) -> None:
    """Shut the devices down and close the file; an error here never hides the first one."""
    in_flight = sys.exc_info()[1] is not None
    try:
        if loop is not None:
            loop.shutdown()  # its stages first: disabled, then its devices shut down
        rig.shutdown()
    finally:
        if recording is not None:
            try:
                recording.close()
            except Exception:
                if not in_flight:
                    raise


def _run(
    loaded, rig, recording, operator, display, todo, total, seed, live=False, loop=None
) -> RunSummary:
    summary = RunSummary(status="failed", total=total, done_before=total - len(todo))
    samples = mocap = None
    view = snapshot = None
    try:
        samples = recording.raw_recorder("samples", RECORD_CHANNELS)
        channels = _mocap_channels(rig)
        mocap = recording.raw_recorder("markers", channels) if channels else None
        recording.set_status("running")
        if loop is not None:
            m = loop.proxy
            m.recorder = samples  # the loop process's samples are written here
        else:
            m = manipulandum_from_rig(rig, samples)
        if operator.confirm("Nobody touching the handle: tare the force sensor now?", True):
            m.tare()
        m.enable()
        run_operator = operator
        if live:
            snapshot = LiveSnapshot(
                rig.spec.rate_hz, total, total - len(todo), rig.spec.apparatus.workspace
            )
            view = LiveView(snapshot, None if live is True else live)
            run_operator = LiveOperator(operator, view)
        runner = ExperimentRunner(
            loaded.spec,
            todo,
            m,
            rig,
            recording,
            run_operator,
            _display(rig, display, loop),
            np.asarray(recording.participant.shoulder),
            seed,
            Interrupts(operator),
            mocap_recorder=mocap,
            total_entries=total,
            live=snapshot,
        )
        if view is not None:
            view.start()
        try:
            summary = runner.run()
        finally:
            if view is not None:
                view.stop()
    except KeyboardInterrupt:
        summary.status, summary.detail = STOPPED, "Ctrl-C before the first trial"
        raise
    except InputClosed:
        summary.status, summary.detail = STOPPED, "end of input at a prompt"
        raise
    except SessionWriteError as exc:
        summary.status, summary.detail = "failed", describe_write_error(exc)
        raise
    finally:
        _finish(recording, summary, (samples, mocap))
    operator.info(format_summary(summary, recording.path))
    return summary


def _finish(recording, summary: RunSummary, recorders) -> None:
    """Close the raw streams and write the run status, as far as the file still takes it."""
    in_flight = sys.exc_info()[1] is not None
    for rec in recorders:
        if rec is not None:
            try:
                rec.close()
            except Exception:
                if not in_flight:
                    raise
    try:
        recording.set_status(summary.status, summary.detail)
    except Exception:
        if not in_flight:
            raise


def write_error_kind(exc: SessionWriteError) -> str:
    """A short name of a write error for the operator: "disk full", "file lost", ..."""
    if isinstance(exc, SessionDiskFull):
        return "disk full"
    if isinstance(exc, SessionFileLost):
        return "session file lost"
    if isinstance(exc, SessionLocked):
        return "session file locked"
    return "cannot write the session file"


def describe_write_error(exc: SessionWriteError) -> str:
    """``KIND: FILE: what happened``, the kind said once (the message may start with it)."""
    kind = write_error_kind(exc)
    body = str(exc).removeprefix(f"{exc.path}: ").removeprefix(f"{kind}: ")
    return f"{kind}: {exc.path}: {body}"


def format_summary(summary: RunSummary, path) -> str:
    in_session = summary.done_before + summary.completed
    counted = f"{summary.completed} trials completed"
    if summary.done_before:
        counted = (
            f"{in_session} of {summary.total} trials completed in the session "
            f"({summary.completed} in this run)"
        )
    lines = [
        f"Session {summary.status}"
        + (f" ({summary.detail})" if summary.detail else "")
        + f": {counted}, {summary.aborted} attempts aborted, "
        f"{summary.remaining} left.",
    ]
    for reason, n in sorted(summary.abort_reasons.items()):
        lines.append(f"  aborted: {reason} x{n}")
    for trip in summary.trips:
        lines.append(f"  safety trip: {trip}")
    lines.append(f"Data: {path}")
    if summary.remaining:
        lines.append(f"Continue with: hapticlab run --resume {path}")
    lines.append(f"Analyse with: hapticlab analyze {path}")
    return "\n".join(lines)
