"""Export a session to NWB (Neurodata Without Borders) and read it back.

:func:`to_nwb` writes a :class:`~hapticlab.session.model.Session` (and, for a
recorded session, the extras of its HDF5 file: handedness, rig and protocol
texts, trial list, events) as an NWB 2 file with pynwb; :func:`read_nwb`
rebuilds the same ``Session`` from such a file, so ``hapticlab analyze``
gives the same estimates from either file. The mapping is documented in
``docs/nwb.md``.

pynwb is an optional dependency (``pip install 'hapticlab[nwb]'``); this
module imports it only inside its functions.

All quantities are in SI units (m, N, s, rad, kg); times are in s on the
session clock (``docs/nwb.md``, "Times").
"""

from __future__ import annotations

import os
import re
import uuid
from dataclasses import dataclass, field
from datetime import datetime, timezone
from typing import Any

import numpy as np

from .model import TASKS, Apparatus, ArmGeometry, Session, SessionFormatError, Trial
from .quantise import POSITION_STEP
from .reader import read_session
from .writer import check_trial

INSTALL_HINT = "pip install 'hapticlab[nwb]'"
"""How to get the optional NWB dependencies."""

MODULE = "hapticlab"
"""Processing module that holds hapticlab's metadata tables."""

TRIAL_GAP_S = 1.0
"""Gap between trials on the synthetic timeline of a session without a clock, s."""

SEXES = ("M", "F", "U", "O")
"""NWB's sex codes: male, female, unknown, other."""

_SEGMENT = re.compile(r"segment_(\d+)")
_DURATION = re.compile(
    r"P(?=\d|T\d)(\d+Y)?(\d+M)?(\d+W)?(\d+D)?(T(?=\d)(\d+H)?(\d+M)?(\d+(\.\d+)?S)?)?"
)


def check_age(age: str) -> str:
    """``age`` if it is an ISO 8601 duration (``P27Y``) or a range (``P18Y/P30Y``, ``P18Y/``).

    Raises
    ------
    ValueError
        Naming the expected form.
    """
    parts = str(age).split("/")
    ok = len(parts) == 1 and _DURATION.fullmatch(parts[0]) is not None
    if len(parts) == 2:
        ok = _DURATION.fullmatch(parts[0]) is not None and (
            parts[1] == "" or _DURATION.fullmatch(parts[1]) is not None
        )
    if not ok:
        raise ValueError(
            f"age {age!r} is not an ISO 8601 duration such as P27Y, or a range such as "
            "P18Y/P30Y or P18Y/"
        )
    return str(age)


class NWBUnavailableError(ImportError):
    """pynwb is not installed."""


def _pynwb():
    try:
        import pynwb
    except ImportError:
        raise NWBUnavailableError(f"NWB export needs pynwb: {INSTALL_HINT}") from None
    return pynwb


# --- extras of a recorded session --------------------------------------------------------


@dataclass
class RecordingExtras:
    """What a recorded session file holds beyond the ``Session`` model.

    Attributes
    ----------
    root : dict
        Root attributes other than format v1's (``software_version``, ``seed``,
        ``run_status``, ...), as str / int / float.
    participant : dict
        ``handedness``, ``l1_sd``, ``l2_sd``, ``geometry_source`` where stored.
    protocol_text, protocol_file, rig_text, rig_file : str
        YAML sources and the paths they were read from ('' if absent).
    trial_list : dict of str to ndarray
        Columns of ``/design/trial_list`` (empty if absent).
    events : dict of str to ndarray
        ``t`` (s, session clock), ``segment``, ``source``, ``dest``, ``trigger``,
        ``detail`` over all segments (empty if absent).
    segments : list of dict
        Per segment: ``segment``, ``offset_s`` (added to its clock times),
        and its ``started``, ``run_status``, ``run_detail`` attributes.
    starts : dict of (str, int) to float
        Session-clock time of each trial's first sample, found in the raw
        ``samples`` stream (empty when not every trial was found there).
    """

    root: dict[str, Any] = field(default_factory=dict)
    participant: dict[str, Any] = field(default_factory=dict)
    protocol_text: str = ""
    protocol_file: str = ""
    rig_text: str = ""
    rig_file: str = ""
    trial_list: dict[str, np.ndarray] = field(default_factory=dict)
    events: dict[str, np.ndarray] = field(default_factory=dict)
    segments: list[dict[str, Any]] = field(default_factory=list)
    starts: dict[tuple[str, int], float] = field(default_factory=dict)


def _plain(value: Any) -> Any:
    """An HDF5 attribute value as str, int, float or bool (arrays as lists)."""
    if isinstance(value, bytes):
        return value.decode("utf-8")
    if isinstance(value, np.ndarray):
        return value.item() if value.size == 1 else value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value


def _strings(ds) -> np.ndarray:
    return np.asarray(ds.asstr()[()], dtype=str) if ds.dtype.kind in "OS" else ds[()]


def _iso_seconds(text: str) -> float | None:
    try:
        stamp = datetime.fromisoformat(str(text))
    except ValueError:
        return None
    if stamp.tzinfo is None:
        stamp = stamp.replace(tzinfo=timezone.utc)
    return stamp.timestamp()


def _segments(f) -> list[int]:
    found = set()
    for parent in ("raw", "events"):
        group = f.get(parent)
        if group is not None:
            found |= {int(m.group(1)) for k in group if (m := _SEGMENT.fullmatch(k))}
    return sorted(found)


def _segment_offsets(f, numbers: list[int]) -> list[dict[str, Any]]:
    """Each segment's attributes and the offset that puts its clock on segment 0's.

    A resumed run's clock starts anew; its times are moved by the wall time
    between the segments' starts, and at least past the previous segment's
    last sample or event, so that the session clock never runs backwards.
    """
    rows: list[dict[str, Any]] = []
    first_wall = None
    end = -np.inf
    for n in numbers:
        raw = f.get(f"raw/segment_{n:02d}")
        attrs = {k: _plain(raw.attrs[k]) for k in raw.attrs} if raw is not None else {}
        times = []
        if raw is not None and "samples/t" in raw:
            t = raw["samples/t"]
            if t.shape[0]:
                times += [float(t[0]), float(t[-1])]
        ev = f.get(f"events/segment_{n:02d}/t")
        if ev is not None and ev.shape[0]:
            times += [float(np.min(ev[()])), float(np.max(ev[()]))]
        wall = _iso_seconds(attrs.get("started", ""))
        offset = 0.0
        if rows:
            offset = wall - first_wall if wall is not None and first_wall is not None else 0.0
            if times:
                offset = max(offset, end - min(times) + TRIAL_GAP_S)
        elif wall is not None:
            first_wall = wall
        if times:
            end = max(times) + offset
        rows.append(
            {
                "segment": n,
                "offset_s": float(offset),
                "started": str(attrs.get("started", "")),
                "run_status": str(attrs.get("run_status", "")),
                "run_detail": str(attrs.get("run_detail", "")),
            }
        )
    return rows


def _find_starts(f, session: Session, segments: list[dict[str, Any]]) -> dict:
    """Session-clock start of every trial, by matching its ``x`` in the raw stream.

    The raw ``samples`` stream stores every cycle's handle position as float32
    beside the clock time; a trial's record is a run of those cycles, so its
    positions occur there: to float32's rounding and the trial's storage step
    (:data:`~hapticlab.session.quantise.POSITION_STEP`, D65), far below the
    encoders' increment by which successive moving samples differ. Empty unless
    every trial is found.
    """
    streams = []
    for seg in segments:
        raw = f.get(f"raw/segment_{seg['segment']:02d}/samples")
        if raw is not None and "t" in raw and "x" in raw:
            streams.append((raw["t"][()], raw["x"][()].astype(np.float64), seg["offset_s"]))
    if not streams:
        return {}
    starts = {}
    for trial in session.static + session.dynamic:
        x = np.asarray(trial.x, dtype=np.float64)
        tol = np.spacing(np.abs(x).astype(np.float32)).astype(np.float64) + POSITION_STEP
        n = x.shape[0]
        # probe samples: the first, the first that differs from it, the middle, the last;
        # candidates must match all of them before the whole record is compared
        moved = np.flatnonzero((np.abs(x - x[0]) > tol).any(axis=1))
        probes = sorted({0, int(moved[0]) if moved.size else 0, n // 2, n - 1})
        for t, rx, offset in streams:
            if rx.ndim != 2 or rx.shape[1] != 2 or rx.shape[0] < n:
                continue
            last = rx.shape[0] - n + 1
            ok = np.ones(last, dtype=bool)
            for j in probes:
                ok &= (np.abs(rx[j : j + last] - x[j]) <= tol[j]).all(axis=1)
            hits = np.flatnonzero(ok)
            match = next((i for i in hits if (np.abs(rx[i : i + n] - x) <= tol).all()), None)
            if match is not None:
                starts[(trial.task, trial.index)] = float(t[match]) + offset
                break
        else:
            return {}
    return starts


def read_extras(path: str | os.PathLike, session: Session) -> RecordingExtras:
    """The recording extras of the HDF5 session file ``path`` (all optional).

    Parameters
    ----------
    path : str or os.PathLike
        The session file ``session`` was read from.
    session : Session
        Its trials, to place them on the session clock.
    """
    import h5py

    path = os.fspath(path)
    extras = RecordingExtras()
    with h5py.File(path, "r") as f:
        v1_root = {"format", "format_version", "sample_rate_hz", "participant", "created"}
        extras.root = {k: _plain(v) for k, v in f.attrs.items() if k not in v1_root}
        part = f.get("participant")
        if part is not None:
            keys = ("handedness", "l1_sd", "l2_sd", "geometry_source")
            extras.participant = {k: _plain(part.attrs[k]) for k in keys if k in part.attrs}
        for name in ("protocol", "rig"):
            group = f.get(name)
            if group is not None:
                setattr(extras, f"{name}_text", str(_plain(group.attrs.get("text", ""))))
                setattr(extras, f"{name}_file", str(_plain(group.attrs.get("file", ""))))
        table = f.get("design/trial_list")
        if table is not None:
            extras.trial_list = {k: _strings(ds) for k, ds in table.items()}
        extras.segments = _segment_offsets(f, _segments(f))
        columns: dict[str, list] = {
            k: [] for k in ("t", "segment", "source", "dest", "trigger", "detail")
        }
        for seg in extras.segments:
            group = f.get(f"events/segment_{seg['segment']:02d}")
            if group is None or "t" not in group:
                continue
            t = group["t"][()] + seg["offset_s"]
            columns["t"].append(t)
            columns["segment"].append(np.full(t.shape, seg["segment"], dtype=np.int64))
            for key in ("source", "dest", "trigger", "detail"):
                columns[key].append(_strings(group[key]) if key in group else np.full(t.shape, ""))
        if columns["t"]:
            extras.events = {k: np.concatenate(v) for k, v in columns.items()}
        extras.starts = _find_starts(f, session, extras.segments)
    return extras


# --- writing -----------------------------------------------------------------------------


def _start_time(created: str) -> datetime:
    """``created`` as an aware datetime (UTC if it names no zone); ValueError if malformed."""
    text = str(created).strip()
    try:
        stamp = datetime.fromisoformat(text[:-1] + "+00:00" if text.endswith("Z") else text)
    except ValueError:
        raise ValueError(f"'created' = {created!r} is not an ISO 8601 time") from None
    return stamp if stamp.tzinfo is not None else stamp.replace(tzinfo=timezone.utc)


def _timeline(session: Session, starts: dict) -> tuple[list[Trial], np.ndarray, str]:
    """Trials in time order, their start times (s) and the timeline's kind."""
    trials = session.static + session.dynamic
    dt = session.dt
    if starts and all((t.task, t.index) in starts for t in trials):
        order = sorted(trials, key=lambda t: starts[(t.task, t.index)])
        t0 = np.array([starts[(t.task, t.index)] for t in order])
        ends = t0 + np.array([t.n_samples * dt for t in order])
        if np.all(t0[1:] >= ends[:-1]):
            return order, t0, "recorded"
    t0 = np.zeros(len(trials))
    now = 0.0
    for i, trial in enumerate(trials):
        t0[i] = now
        now += trial.n_samples * dt + TRIAL_GAP_S
    return trials, t0, "synthetic"


def _column(name: str, description: str, data: Any):
    from hdmf.common import VectorData

    return VectorData(name=name, description=description, data=data)


def _table(name: str, description: str, columns: list):
    from hdmf.common import DynamicTable

    return DynamicTable(name=name, description=description, columns=columns)


def _compressed(data: np.ndarray):
    from hdmf.backends.hdf5.h5_utils import H5DataIO

    return H5DataIO(data=data, compression="gzip", compression_opts=4, shuffle=True)


def _devices(nwbfile, rig_text: str, rig_file: str) -> None:
    """One NWB Device per device of the rig file (kind, backend, options)."""
    import yaml

    rig = {}
    if rig_text:
        try:
            rig = yaml.safe_load(rig_text) or {}
        except yaml.YAMLError:
            rig = {}
    devices = rig.get("devices") if isinstance(rig, dict) else None
    if not isinstance(devices, dict) or not devices:
        nwbfile.create_device(
            name="apparatus",
            description="2-DoF admittance manipulandum (the session file holds no rig file)",
        )
        return
    where = f" (rig '{rig.get('rig', '')}', {rig_file})" if rig_file else ""
    for name, spec in devices.items():
        spec = spec if isinstance(spec, dict) else {}
        description = (
            f"{spec.get('kind', 'device')}, backend {spec.get('backend', '?')}, "
            f"options {spec.get('options', {})}{where}"
        )
        nwbfile.create_device(name=str(name), description=description)


def _subject(session: Session, extras: RecordingExtras, age: str | None, sex: str):
    from pynwb.file import Subject

    p = extras.participant
    arm = session.arm
    lengths = f"upper arm l1 = {arm.l1:.4f} m, forearm l2 = {arm.l2:.4f} m"
    if "l1_sd" in p:
        lengths += f" (SD {p['l1_sd']:.4f} m, {p['l2_sd']:.4f} m)"
    text = (
        f"handedness: {p.get('handedness', 'unknown')}; {lengths}; shoulder at "
        f"({arm.shoulder[0]:.4f}, {arm.shoulder[1]:.4f}) m in the apparatus frame"
    )
    if "geometry_source" in p:
        text += f"; arm geometry {p['geometry_source']}"
    if session.pi_truth is not None:
        text += "; simulated participant (hapticlab.sim)"
    return Subject(
        subject_id=session.participant_id,
        species="Homo sapiens",
        sex=sex,
        age=None if age is None else check_age(age),
        description=text,
    )


def _trials_table(nwbfile, order: list[Trial], t0: np.ndarray, rate: float, starts: np.ndarray):
    """The NWB trials table: every attribute of every trial, one row each."""
    cols = {
        "task": "'static' or 'dynamic'",
        "task_index": "execution order within the task (NNNN of the HDF5 trial group)",
        "block": "block number",
        "perturbed": "the trial carries a perturbation",
        "angle": "perturbation direction, rad (NaN if none)",
        "onset": "sample index of the perturbation start in the trial's record (-1 if none)",
        "onset_time": "session-clock time of the perturbation start, s (NaN if none)",
        "mode": "'admittance' or 'position'",
        "posture": "static posture in the apparatus frame, m (NaN for dynamic trials)",
        "aborted": "aborted attempt: kept, skipped by the analysis",
        "abort_reason": "why the attempt was aborted ('' if not aborted)",
        "design_index": "row of the drawn trial list (-1 if not known)",
        "twin": "simulation only: task_index of the unperturbed twin trial (-1 if none)",
        "record_start": "first sample of the trial's record in the handle_position, "
        "sensor_force and perturbation_force series",
        "record_samples": "number of samples of the trial's record",
    }
    for name, description in cols.items():
        nwbfile.add_trial_column(name=name, description=description)
    for trial, start, first in zip(order, t0, starts, strict=True):
        n = trial.n_samples
        posture = np.full(2, np.nan) if trial.posture is None else np.asarray(trial.posture)
        nwbfile.add_trial(
            start_time=float(start),
            stop_time=float(start + n / rate),
            task=trial.task,
            task_index=int(trial.index),
            block=int(trial.block),
            perturbed=bool(trial.perturbed),
            angle=float(trial.angle),
            onset=int(trial.onset),
            onset_time=float(start + trial.onset / rate) if trial.onset >= 0 else np.nan,
            mode=trial.mode,
            posture=posture.astype(np.float64),
            aborted=bool(trial.aborted),
            abort_reason=str(trial.abort_reason or ""),
            design_index=-1 if trial.design_index is None else int(trial.design_index),
            twin=-1 if trial.twin is None else int(trial.twin),
            record_start=int(first),
            record_samples=int(n),
        )


def _metadata_module(nwbfile, session: Session, extras: RecordingExtras, timeline: str) -> None:
    """hapticlab's metadata tables in the processing module ``hapticlab``."""
    module = nwbfile.create_processing_module(
        name=MODULE,
        description="hapticlab session metadata: sample rate, apparatus (eq 25-26), arm "
        "geometry, simulation truth, run sources, trial list, segments and events; "
        "read back by hapticlab.session.nwb.read_nwb",
    )
    root = {k: v for k, v in extras.root.items() if isinstance(v, (str, int, float, bool))}
    info = [
        _column(
            "sample_rate_hz", "sample rate of every trial record, Hz", [session.sample_rate_hz]
        ),
        _column("participant", "participant identifier", [session.participant_id]),
        _column("created", "creation time of the session file, ISO 8601", [session.created]),
        _column("timeline", "'recorded' (run clock) or 'synthetic' (no clock)", [timeline]),
    ]
    info += [_column(k, f"root attribute '{k}' of the session file", [v]) for k, v in root.items()]
    module.add(_table("session", "session-level attributes", info))
    app = session.apparatus
    module.add(
        _table(
            "apparatus",
            "admittance and handle parameters of the manipulandum (eq 25-26)",
            [
                _column("M_adm", "rendered admittance inertia, kg", [app.M_adm]),
                _column("D_adm", "rendered admittance damping, N s/m", [app.D_adm]),
                _column("M_handle", "inertia of the handle above the sensor, kg", [app.M_handle]),
                _column("force_delay_s", "lag of sensor_force behind x, s", [app.force_delay_s]),
            ],
        )
    )
    arm = session.arm
    part = [
        _column("l1", "upper-arm length, m", [arm.l1]),
        _column("l2", "forearm length, m", [arm.l2]),
        _column("shoulder", "shoulder position in the apparatus frame, m", [arm.shoulder]),
    ]
    part += [_column(k, f"participant attribute '{k}'", [v]) for k, v in extras.participant.items()]
    module.add(_table("participant", "arm geometry of the participant", part))
    if session.pi_truth is not None:
        module.add(
            _table(
                "truth",
                "simulation only: true base inertial parameters (eq 12)",
                [_column("pi", "base inertial parameters, kg m^2", [session.pi_truth])],
            )
        )
    sources = [
        (name, getattr(extras, f"{name}_file"), getattr(extras, f"{name}_text"))
        for name in ("protocol", "rig")
        if getattr(extras, f"{name}_text")
    ]
    if sources:
        module.add(
            _table(
                "sources",
                "YAML sources of the run and the paths they were read from; the texts are "
                "/general/protocol (protocol) and /general/data_collection (rig)",
                [
                    _column("source", "'protocol' or 'rig'", [s[0] for s in sources]),
                    _column("file", "path the source was read from", [s[1] for s in sources]),
                ],
            )
        )
    if extras.trial_list:
        module.add(
            _table(
                "trial_list",
                "the drawn trial list (/design/trial_list of the session file)",
                [
                    _column(k, f"trial list column '{k}'", np.asarray(v))
                    for k, v in extras.trial_list.items()
                ],
            )
        )
    if extras.segments:
        keys = {
            "segment": "NN of /raw/segment_NN and /events/segment_NN",
            "offset_s": "added to the segment's clock times to put them on the session clock, s",
            "started": "wall time the segment began, ISO 8601",
            "run_status": "run status as last set in the segment",
            "run_detail": "free text about that status",
        }
        module.add(
            _table(
                "segments",
                "opens of the session file by a run; offset_s moves the segment's clock "
                "onto the session clock, s",
                [_column(k, d, [s[k] for s in extras.segments]) for k, d in keys.items()],
            )
        )
    if extras.events and extras.events["t"].size:
        descriptions = {
            "t": "time of the event on the session clock, s",
            "segment": "segment of the run that logged it",
            "source": "state or component the event leaves",
            "dest": "state or component it goes to",
            "trigger": "what caused it",
            "detail": "free text",
        }
        module.add(
            _table(
                "events",
                "event log of the run (state changes, aborts, prompts)",
                [_column(k, d, extras.events[k]) for k, d in descriptions.items()],
            )
        )


def _series(nwbfile, session: Session, order: list[Trial], t0: np.ndarray) -> np.ndarray:
    """Concatenated per-trial series; the first sample of each trial in them."""
    from pynwb import TimeSeries
    from pynwb.behavior import Position, SpatialSeries

    dt = session.dt
    counts = np.array([t.n_samples for t in order], dtype=np.int64)
    firsts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
    stamps = np.concatenate(
        [s + np.arange(t.n_samples) * dt for s, t in zip(t0, order, strict=True)]
    )

    def joined(key: str) -> np.ndarray:
        return np.concatenate([np.asarray(getattr(t, key), dtype=np.float64) for t in order])

    position = SpatialSeries(
        name="handle_position",
        description="handle position of every trial's record, concatenated in time order "
        "(trials table: record_start, record_samples)",
        data=_compressed(joined("x")),
        reference_frame="apparatus frame of the manipulandum (x1, x2), m",
        unit="meters",
        timestamps=_compressed(stamps),
    )
    nwbfile.add_acquisition(Position(name="Position", spatial_series=position))
    nwbfile.add_acquisition(
        TimeSeries(
            name="sensor_force",
            description="horizontal force of the handle on the force sensor (x1, x2); lags "
            "the position by the apparatus force_delay_s",
            data=_compressed(joined("f_sensor")),
            unit="N",
            timestamps=position,
        )
    )
    nwbfile.add_stimulus(
        TimeSeries(
            name="perturbation_force",
            description="commanded perturbation force (x1, x2), zeros where there is none",
            data=_compressed(joined("u_pert")),
            unit="N",
            timestamps=position,
        )
    )
    truth = [k for k in ("K_q_truth", "D_q_truth") if all(getattr(t, k) is not None for t in order)]
    if truth:
        module = nwbfile.processing[MODULE]
        units = {"K_q_truth": "N m/rad", "D_q_truth": "N m s/rad"}
        for key in truth:
            data = np.concatenate([np.asarray(getattr(t, key), dtype=np.float32) for t in order])
            module.add(
                TimeSeries(
                    name=key,
                    description=f"simulation only: true joint {key[0]} along each trial (2x2)",
                    data=_compressed(data),
                    unit=units[key],
                    timestamps=position,
                )
            )
    return firsts


def to_nwb(
    session: Session,
    path: str | os.PathLike,
    *,
    extras: RecordingExtras | None = None,
    age: str | None = None,
    sex: str = "U",
    experimenter: list[str] | None = None,
    institution: str | None = None,
    overwrite: bool = False,
) -> str:
    """Write ``session`` as an NWB file.

    Parameters
    ----------
    session : Session
        E.g. from :func:`~hapticlab.session.read_session`.
    path : str or os.PathLike
        Output file (``.nwb``).
    extras : RecordingExtras, optional
        The recording extras of the session's file (:func:`read_extras`):
        handedness, rig and protocol texts, trial list, events and the trials'
        times on the run's clock. Without them the trials are laid on a
        synthetic timeline, one after another with ``TRIAL_GAP_S`` between.
    age : str, optional
        The participant's age, ISO 8601 (``P27Y``, or a range ``P18Y/P30Y``).
        A session file does not hold it; NWB's inspector counts a subject
        without age (or birth date) as a critical finding.
    sex : str
        One of :data:`SEXES` (default ``"U"``, unknown).
    experimenter : list of str, optional
    institution : str, optional
    overwrite : bool
        Replace an existing file.

    Returns
    -------
    str
        The path written.

    Raises
    ------
    NWBUnavailableError
        If pynwb is not installed.
    FileExistsError
        If ``path`` exists and ``overwrite`` is False.
    ValueError
        If ``age`` or ``sex`` is malformed.
    """
    pynwb = _pynwb()
    if sex not in SEXES:
        raise ValueError(f"sex {sex!r} is not one of {', '.join(SEXES)}")
    path = os.fspath(path)
    if os.path.exists(path) and not overwrite:
        raise FileExistsError(path)
    extras = extras if extras is not None else RecordingExtras()
    if not session.static and not session.dynamic:
        raise ValueError("the session has no trials")
    start_time = _start_time(session.created)
    order, t0, timeline = _timeline(session, extras.starts)
    n_static, n_dynamic = len(session.static), len(session.dynamic)
    nwbfile = pynwb.NWBFile(
        session_description=(
            f"hapticlab session of participant {session.participant_id}: {n_static} static "
            f"and {n_dynamic} dynamic trials of the involuntary arm impedance experiment "
            "(Boerner, Endo & Hirche 2020)"
        ),
        identifier=str(uuid.uuid4()),
        session_start_time=start_time,
        session_id=session.participant_id.replace("/", "_"),
        experiment_description="Involuntary human-arm impedance by feedback jerk isolation: "
        "static posture and dynamic reaching tasks with force perturbations on a 2-DoF "
        "admittance manipulandum",
        protocol=extras.protocol_text or None,
        data_collection=extras.rig_text or None,
        keywords=["arm impedance", "manipulandum", "perturbation", "motor control"],
        source_script="hapticlab export",
        source_script_file_name="hapticlab/session/nwb.py",
        experimenter=experimenter or None,
        institution=institution,
    )
    nwbfile.subject = _subject(session, extras, age, sex)
    _devices(nwbfile, extras.rig_text, extras.rig_file)
    _metadata_module(nwbfile, session, extras, timeline)
    firsts = _series(nwbfile, session, order, t0)
    _trials_table(nwbfile, order, t0, session.sample_rate_hz, firsts)
    root, ext = os.path.splitext(path)
    tmp = f"{root}.part{ext or '.nwb'}"  # written whole, then renamed
    with pynwb.NWBHDF5IO(tmp, "w") as io:
        io.write(nwbfile)
    os.replace(tmp, path)
    return path


def export_nwb(h5_path: str | os.PathLike, nwb_path: str | os.PathLike, **options: Any) -> str:
    """Export the HDF5 session file ``h5_path`` (with its recording extras) to NWB.

    ``options`` are those of :func:`to_nwb` (``age``, ``sex``, ``overwrite``, ...).
    Raises :class:`SessionFormatError` for a file ``read_session`` rejects.
    """
    _pynwb()
    session = read_session(h5_path)
    return to_nwb(session, nwb_path, extras=read_extras(h5_path, session), **options)


# --- reading -----------------------------------------------------------------------------


def _one(module, table: str, column: str, path: str, default: Any = None) -> Any:
    """The value of ``column`` in the one-row table ``table`` of the hapticlab module."""
    where = f"processing/{MODULE}/{table}"
    if table not in module.data_interfaces:
        if default is not None:
            return default
        raise SessionFormatError(path, "missing table", dataset=where)
    tab = module[table]
    if column not in tab.colnames:
        if default is not None:
            return default
        raise SessionFormatError(path, "missing column", dataset=f"{where}/{column}")
    data = tab[column].data
    if len(data) != 1:
        raise SessionFormatError(path, f"must have 1 row, has {len(data)}", dataset=where)
    return data[0]


def _array(value: Any, shape: tuple[int, ...], label: str, path: str) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != shape or not np.all(np.isfinite(arr)):
        raise SessionFormatError(path, f"must be a finite array of shape {shape}", dataset=label)
    return arr


def _text(value: Any) -> str:
    return value.decode("utf-8") if isinstance(value, bytes) else str(value)


def _read_trials(nwb, module, path: str, with_truth: bool) -> tuple[list[Trial], list[Trial]]:
    table = nwb.trials
    if table is None:
        raise SessionFormatError(path, "missing trials table", dataset="intervals/trials")
    cols = {}
    for name in (
        "task",
        "task_index",
        "block",
        "perturbed",
        "angle",
        "onset",
        "mode",
        "posture",
        "aborted",
        "abort_reason",
        "design_index",
        "twin",
        "record_start",
        "record_samples",
    ):
        if name not in table.colnames:
            raise SessionFormatError(path, "missing column", dataset=f"intervals/trials/{name}")
        cols[name] = table[name].data[:]
    acq = nwb.acquisition
    try:
        position = acq["Position"]["handle_position"]
        series = {
            "x": position.data[:],
            "f_sensor": acq["sensor_force"].data[:],
            "u_pert": nwb.stimulus["perturbation_force"].data[:],
        }
    except KeyError as exc:
        raise SessionFormatError(path, f"missing series {exc}") from None
    names = [k for k in ("K_q_truth", "D_q_truth") if with_truth and k in module.data_interfaces]
    truth = {key: module[key].data[:] for key in names}
    trials: dict[str, list[Trial]] = {task: [] for task in TASKS}
    for row in range(len(cols["task"])):
        task = _text(cols["task"][row])
        index = int(cols["task_index"][row])
        name = f"/{task}/trials/{index:04d}"
        first, n = int(cols["record_start"][row]), int(cols["record_samples"][row])
        if task not in TASKS:
            raise SessionFormatError(path, f"task {task!r} is not one of {TASKS}", trial=name)
        if first < 0 or n < 1 or first + n > series["x"].shape[0]:
            raise SessionFormatError(
                path, f"record {first}+{n} is outside the series", trial=name, dataset="x"
            )
        part = slice(first, first + n)
        posture = np.asarray(cols["posture"][row], dtype=np.float64)
        design_index, twin = int(cols["design_index"][row]), int(cols["twin"][row])
        trial = Trial(
            task=task,
            index=index,
            **{k: np.asarray(v[part], dtype=np.float64) for k, v in series.items()},
            perturbed=bool(cols["perturbed"][row]),
            onset=int(cols["onset"][row]),
            angle=float(cols["angle"][row]),
            mode=_text(cols["mode"][row]),
            block=int(cols["block"][row]),
            posture=None if task == "dynamic" and np.all(np.isnan(posture)) else posture,
            twin=None if twin < 0 else twin,
            aborted=bool(cols["aborted"][row]),
            abort_reason=_text(cols["abort_reason"][row]),
            design_index=None if design_index < 0 else design_index,
            **{k: np.asarray(v[part], dtype=np.float64) for k, v in truth.items()},
        )
        try:
            check_trial(trial)
        except ValueError as exc:
            raise SessionFormatError(path, str(exc), trial=name) from None
        trials[task].append(trial)
    for task in TASKS:
        trials[task].sort(key=lambda t: t.index)
        indices = [t.index for t in trials[task]]
        if len(set(indices)) != len(indices):
            raise SessionFormatError(path, f"two {task} trials share a task_index")
    return trials["static"], trials["dynamic"]


def read_nwb(path: str | os.PathLike, *, with_truth: bool = True) -> Session:
    """Read an NWB file written by :func:`to_nwb` back into a ``Session``.

    Parameters
    ----------
    path : str or os.PathLike
    with_truth : bool
        Read the simulation truth series ``K_q_truth`` (N m/rad) and
        ``D_q_truth`` (N m s/rad) into the trials; if False they stay None,
        as with :func:`~hapticlab.session.read_session`.

    Returns
    -------
    Session
        The session as :func:`~hapticlab.session.read_session` reads it from
        the HDF5 file it was exported from (truth arrays included), with
        ``path`` set to ``path``.

    Raises
    ------
    SessionFormatError
        If the file is missing, not NWB, or not a hapticlab export; the
        message names the file and the NWB object at fault.
    NWBUnavailableError
        If pynwb is not installed.
    """
    pynwb = _pynwb()
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise SessionFormatError(path, "file not found")
    io = None
    try:
        io = pynwb.NWBHDF5IO(path, "r")
        nwb = io.read()
    except Exception as exc:  # pynwb raises many types for a file it cannot read
        if io is not None:
            io.close()
        raise SessionFormatError(path, f"not a readable NWB file ({type(exc).__name__})") from None
    with io:
        if MODULE not in nwb.processing:
            raise SessionFormatError(path, "not a hapticlab export", dataset=f"processing/{MODULE}")
        module = nwb.processing[MODULE]
        rate = float(_one(module, "session", "sample_rate_hz", path))
        if not np.isfinite(rate) or rate <= 0:
            raise SessionFormatError(path, "must be positive", dataset="session/sample_rate_hz")
        apparatus = Apparatus(
            **{
                key: _array(_one(module, "apparatus", key, path), (2, 2), key, path)
                for key in ("M_adm", "D_adm", "M_handle")
            },
            force_delay_s=float(_one(module, "apparatus", "force_delay_s", path)),
        )
        arm = ArmGeometry(
            l1=float(_one(module, "participant", "l1", path)),
            l2=float(_one(module, "participant", "l2", path)),
            shoulder=_array(_one(module, "participant", "shoulder", path), (2,), "shoulder", path),
        )
        pi_truth = None
        if "truth" in module.data_interfaces:
            pi_truth = _array(_one(module, "truth", "pi", path), (3,), "truth/pi", path)
        static, dynamic = _read_trials(nwb, module, path, with_truth)
        return Session(
            sample_rate_hz=rate,
            participant_id=_text(_one(module, "session", "participant", path)),
            created=_text(_one(module, "session", "created", path)),
            apparatus=apparatus,
            arm=arm,
            static=static,
            dynamic=dynamic,
            pi_truth=pi_truth,
            path=path,
        )
