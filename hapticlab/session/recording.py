"""The session file of a live run (``hapticlab run``).

A :class:`SessionRecording` is a session file of format version 1 (see
``docs/data-format.md``) that also holds what a live run needs to be audited
and resumed: the protocol and rig sources, the drawn trial list, the raw
streams of the control loop, the loop timing, an event log and the run status.
These extra groups are optional for readers; :func:`~hapticlab.session.read_session`
ignores them.

Everything is flushed to the operating system at :meth:`SessionRecording.add_trial`,
:meth:`~SessionRecording.flush_events` and :meth:`~SessionRecording.set_status`
(and by the raw recorders after every chunk), so a file whose process was
killed between those calls reopens with :meth:`SessionRecording.resume` and
reads with ``read_session``. Each open of the file (create, then every
resume) is a *segment*: raw streams, loop timing and events are stored per
segment, trials are not.

All quantities are in SI units (m, N, s, rad, kg).
"""

from __future__ import annotations

import contextlib
import operator
import os
import re
import threading
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from datetime import datetime, timezone
from types import TracebackType
from typing import Any

import h5py
import numpy as np

from .errors import SessionDiskFull, SessionFileLost, SessionLocked, SessionWriteError
from .model import (
    COMPRESSION,
    FORMAT_NAME,
    TASKS,
    Apparatus,
    ArmGeometry,
    SessionFormatError,
    Trial,
)
from .quantise import DURATION_STEP, STEP_ATTR, quantise
from .reader import (
    H5_ERRORS,
    ReadContext,
    as_bool,
    as_float,
    as_int,
    as_str,
    damage_advice,
    open_error,
    read_apparatus,
    read_arm,
    read_root_attrs,
)
from .recorder import Channel, HDF5StreamSink, RecorderError, SampleRecorder
from .safety import (
    LIBVER,
    FileIdentity,
    FileLock,
    check_free_space,
    create_exclusive,
    guard_write,
    temporary_sibling,
    unique_path,
)
from .writer import metadata_groups, root_attrs, write_trial

GEOMETRY_SOURCES = ("typed", "motion capture")
"""Allowed values of :attr:`ParticipantInfo.source`."""

TRIAL_LIST = "design/trial_list"
LOOP_TIMING = "loop_timing"
DISPLAY = "display"
DISPLAY_COLUMNS: dict[str, tuple[Any, tuple[int, ...]]] = {
    "flip_time": (np.float64, ()),
    "sample_time": (np.float64, ()),
    "cursor": (np.float64, (2,)),
    "cursor_visible": (np.bool_, ()),
    "mode": (np.int8, ()),
    "segment": (np.int32, ()),
}
"""Datasets of ``/display``: dtype and shape of one frame's row."""
EVENT_STRINGS = ("source", "dest", "trigger", "detail")
SEGMENT_NAME = re.compile(r"segment_(\d+)")
TRIAL_NAME = re.compile(r"\d{4}")
_EVENT_CHUNK = 1024
_TIMING_CHUNK = 16384


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="milliseconds")


def _check_name(name: str, what: str) -> str:
    """``name`` as a valid HDF5 link name (non-empty, no ``/``); ValueError otherwise."""
    if not isinstance(name, str) or not name or "/" in name or name in (".", ".."):
        raise ValueError(f"invalid {what} name {name!r}")
    return name


@dataclass(frozen=True, eq=False)
class ParticipantInfo:
    """The participant of a run and how the arm geometry was obtained.

    Attributes
    ----------
    participant_id : str
        Identifier (root attribute ``participant`` of the session file).
    handedness : str
        E.g. ``"right"``.
    l1, l2 : float
        Upper-arm and forearm lengths in m (> 0).
    shoulder : (2,) array
        Shoulder position in the apparatus frame in m (stored as a read-only
        float64 copy).
    l1_sd, l2_sd : float
        Standard deviation of the length measurements in m (0 when typed).
    source : str
        ``"typed"`` or ``"motion capture"``.
    """

    participant_id: str
    handedness: str
    l1: float
    l2: float
    shoulder: np.ndarray
    l1_sd: float = 0.0
    l2_sd: float = 0.0
    source: str = "typed"

    def __post_init__(self) -> None:
        if not isinstance(self.participant_id, str) or not self.participant_id:
            raise ValueError(
                f"participant_id must be a non-empty string, got {self.participant_id!r}"
            )
        if not isinstance(self.handedness, str):
            raise ValueError(f"handedness must be a string, got {self.handedness!r}")
        if self.source not in GEOMETRY_SOURCES:
            raise ValueError(f"source must be one of {GEOMETRY_SOURCES}, got {self.source!r}")
        for key in ("l1", "l2", "l1_sd", "l2_sd"):
            value = float(getattr(self, key))
            positive = key in ("l1", "l2")
            if not np.isfinite(value) or (value <= 0 if positive else value < 0):
                rule = "positive" if positive else "non-negative"
                raise ValueError(f"{key} must be finite and {rule}, got {value}")
            object.__setattr__(self, key, value)
        shoulder = np.array(self.shoulder, dtype=np.float64)
        if shoulder.shape != (2,) or not np.all(np.isfinite(shoulder)):
            raise ValueError(f"shoulder must be a finite (2,) array, got {self.shoulder!r}")
        shoulder.flags.writeable = False
        object.__setattr__(self, "shoulder", shoulder)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, ParticipantInfo):
            return NotImplemented
        return all(
            np.array_equal(getattr(self, f.name), getattr(other, f.name)) for f in fields(self)
        )

    __hash__ = None  # type: ignore[assignment]  # holds an array

    def arm(self) -> ArmGeometry:
        """The arm geometry of format v1 (``/participant`` l1, l2, shoulder)."""
        return ArmGeometry(l1=self.l1, l2=self.l2, shoulder=self.shoulder.copy())


def _table_columns(table: Mapping[str, Any]) -> dict[str, np.ndarray]:
    """Check the trial list table; columns as arrays.

    Bytes columns (``S``) are kept as they are; unicode and object-of-str
    columns become unicode arrays (stored as variable-length UTF-8).
    """
    if not table:
        raise ValueError("trial_list_table has no columns")
    columns: dict[str, np.ndarray] = {}
    rows = None
    for name, values in table.items():
        _check_name(name, "trial list column")
        arr = np.asarray(values)
        if arr.ndim == 0:
            raise ValueError(f"trial list column {name!r} must be an array, got a scalar")
        if rows is None:
            rows = arr.shape[0]
        elif arr.shape[0] != rows:
            raise ValueError(f"trial list column {name!r} has {arr.shape[0]} rows, not {rows}")
        if arr.dtype.kind == "O" and not all(isinstance(v, str) for v in arr.flat):
            raise ValueError(f"trial list column {name!r}: object columns must hold strings")
        if arr.dtype.kind in "OU":
            arr = arr.astype(str)
        elif arr.dtype.kind not in "biufS":
            raise ValueError(f"trial list column {name!r} has unsupported dtype {arr.dtype}")
        columns[name] = arr
    index = columns.get("design_index")
    if index is None:
        raise ValueError("trial_list_table needs a 'design_index' column")
    if index.ndim != 1 or index.dtype.kind not in "iu":
        raise ValueError(f"'design_index' must be a 1-D integer column, got {index.dtype}")
    if np.unique(index).size != index.size:
        raise ValueError("'design_index' values must be unique")
    return columns


def _write_table(group: h5py.Group, columns: Mapping[str, np.ndarray]) -> None:
    for name, arr in columns.items():
        if arr.dtype.kind == "U":
            group.create_dataset(name, data=arr.astype(object), dtype=h5py.string_dtype())
        else:
            group.create_dataset(name, data=arr, fletcher32=arr.size > 0)


class _SessionStreamSink(HDF5StreamSink):
    """An :class:`HDF5StreamSink` with compressed, checksummed chunks that refuses to fill the disk.

    Every dataset has :data:`~hapticlab.session.model.COMPRESSION` and the
    Fletcher32 filter (applied after it); before each chunk the free space
    is checked, so a full disk stops the stream at its last complete chunk
    (:class:`SessionDiskFull`) instead of failing half-way through HDF5's
    metadata.
    """

    FLETCHER32 = True
    COMPRESSION = COMPRESSION

    def __init__(self, file: h5py.File, group: str, path: str) -> None:
        super().__init__(file, group)
        self._path = path

    def _flush(self) -> None:
        guard_write(self._path, self._file.flush)

    def write_chunk(self, arrays: Mapping[str, np.ndarray], n: int) -> None:
        need = sum(np.asarray(a[:n]).nbytes for a in arrays.values()) * 2
        check_free_space(self._path, need)
        guard_write(self._path, lambda: super(_SessionStreamSink, self).write_chunk(arrays, n))


def read_table(file: h5py.File, path: str) -> dict[str, np.ndarray]:
    group = file.get(TRIAL_LIST)
    if not isinstance(group, h5py.Group):
        raise SessionFormatError(path, f"no /{TRIAL_LIST} group: not a recorded session")
    columns = {}
    for name, ds in group.items():
        if not isinstance(ds, h5py.Dataset):
            raise SessionFormatError(path, f"/{TRIAL_LIST}/{name} is not a dataset")
        string = h5py.check_string_dtype(ds.dtype)
        if string is not None and string.length is None:  # variable-length text
            columns[name] = np.asarray(ds.asstr()[()], dtype=str)
        else:
            columns[name] = ds[()]
    try:
        return _table_columns(columns)
    except ValueError as exc:
        raise SessionFormatError(path, f"/{TRIAL_LIST}: {exc}") from None


def _attr(obj: h5py.HLObject, name: str, decode: Any, ctx: ReadContext) -> Any:
    if name not in obj.attrs:
        raise ctx.error(f"missing attribute '{name}' on {obj.name} (not a recorded session?)")
    return decode(obj.attrs[name], name, ctx)


class SessionRecording:
    """The session file of a live run, written trial by trial.

    Make one with :meth:`create` or reopen one with :meth:`resume`; use as a
    context manager or call :meth:`close`.

    Attributes
    ----------
    lock : threading.RLock
        Held around every h5py call made by this object and by its raw
        recorders' writer threads. Hold it to touch :attr:`file` directly
        while recorders are open. Do not wait for a recorder (e.g.
        ``recorder.flush(wait=True)``) while holding it.

    Notes
    -----
    ``log_event`` may be called from any thread (it only appends to a
    thread-safe buffer). The other methods are meant for the thread that runs
    the session; a raw recorder's ``write``/``flush``/``close`` for the
    thread that runs the loop (see :class:`~hapticlab.session.recorder.SampleRecorder`).
    """

    def __init__(
        self,
        file: h5py.File,
        segment: int,
        *,
        software_version: str | None,
        previous_status: tuple[str, str] | None,
        path: str,
        file_lock: FileLock,
    ) -> None:
        """Use :meth:`create` or :meth:`resume`."""
        self.lock = threading.RLock()
        self._file = file
        self._path = path
        self._file_lock = file_lock
        self._identity = FileIdentity(path)
        self._failed: SessionWriteError | None = None
        self._segment = int(segment)
        self._previous_status = previous_status
        self._events: deque[tuple[float, str, str, str, str]] = deque()
        self._recorders: list[SampleRecorder] = []
        self._load()
        self._start_segment(software_version)

    # -- construction -------------------------------------------------------------

    @classmethod
    def create(
        cls,
        path: str | os.PathLike,
        *,
        sample_rate_hz: float,
        participant: ParticipantInfo,
        apparatus: Apparatus,
        protocol_text: str,
        protocol_file: str,
        rig_text: str,
        rig_file: str,
        seed: int,
        trial_list_table: Mapping[str, np.ndarray],
        software_version: str,
        pi_truth: np.ndarray | None = None,
        overwrite: bool = False,
        unique: bool = False,
    ) -> SessionRecording:
        """Create the file and write the metadata, sources and trial list (segment 0).

        Parameters
        ----------
        path : str or os.PathLike
            File to create.
        sample_rate_hz : float
            Sample rate of the trial records in Hz.
        participant : ParticipantInfo
        apparatus : Apparatus
            Admittance and handle parameters (kg, N s/m, kg).
        protocol_text, protocol_file : str
            YAML source of the protocol and the file it was read from.
        rig_text, rig_file : str
            YAML source of the rig file and its path.
        seed : int
            Seed the trial list was drawn with.
        trial_list_table : mapping of str to array
            The drawn trial list, one array per column, one row per trial;
            needs an integer ``design_index`` column with unique values.
            String columns are stored as UTF-8 strings.
        software_version : str
            Version of the software that runs the session.
        pi_truth : (3,) array, optional
            Simulation only: base inertial parameters in kg m^2.
        overwrite : bool
            Replace an existing file instead of raising FileExistsError. The
            metadata are written to a temporary file in the same folder that
            is then renamed over ``path`` (atomically): the old file is never
            truncated in place.
        unique : bool
            If ``path`` is taken (exists or locked), use ``stem_1.h5``,
            ``stem_2.h5``, ... instead (see :attr:`path`); for a run's
            automatic file name.

        Raises
        ------
        ValueError
            If a value is malformed (nothing is written then).
        FileExistsError
            If ``path`` exists and neither ``overwrite`` nor ``unique`` is set.
        SessionLocked
            If another writer holds ``path`` (its lock file ``path.lock``).
        SessionDiskFull
            If the disk has no room for the metadata.
        """
        path = os.fspath(path)
        if not isinstance(participant, ParticipantInfo):
            raise TypeError(f"participant must be a ParticipantInfo, got {type(participant)}")
        columns = _table_columns(trial_list_table)
        root = root_attrs(sample_rate_hz, participant.participant_id, None)
        groups = metadata_groups(apparatus, participant.arm(), pi_truth)
        texts = {
            "protocol_text": protocol_text,
            "protocol_file": protocol_file,
            "rig_text": rig_text,
            "rig_file": rig_file,
            "software_version": software_version,
        }
        for key, value in texts.items():
            if not isinstance(value, str):
                raise ValueError(f"{key} must be a string, got {type(value).__name__}")
        seed = operator.index(seed)
        if unique and not overwrite:
            for candidate in unique_path(path):
                try:
                    file_lock = FileLock(candidate)
                except SessionLocked:
                    continue
                if os.path.lexists(candidate):
                    file_lock.release()
                    continue
                try:
                    file = create_exclusive(candidate)
                except FileExistsError:
                    file_lock.release()
                    continue
                path = candidate
                tmp = None
                break
            else:
                raise FileExistsError(f"{path}: every numbered name is taken")
        else:
            if not overwrite and os.path.lexists(path):
                raise FileExistsError(f"{path}: file exists (pass overwrite=True to replace it)")
            file_lock = FileLock(path)
            tmp = temporary_sibling(path) if overwrite else None
            try:
                file = create_exclusive(tmp or path)
            except BaseException:
                file_lock.release()
                raise
        try:
            file.attrs.update(root)
            file.attrs["software_version"] = software_version
            file.attrs["seed"] = np.int64(seed)
            file.attrs["run_status"] = "running"
            file.attrs["run_detail"] = ""
            file.attrs["run_updated"] = _now()
            for name, attrs in groups.items():
                file.create_group(name).attrs.update(attrs)
            info = file["participant"].attrs
            info["handedness"] = participant.handedness
            info["l1_sd"] = np.float64(participant.l1_sd)
            info["l2_sd"] = np.float64(participant.l2_sd)
            info["geometry_source"] = participant.source
            for name, text, source in (
                ("protocol", protocol_text, protocol_file),
                ("rig", rig_text, rig_file),
            ):
                group = file.create_group(name)
                group.attrs["file"] = source
                group.attrs["text"] = text
            _write_table(file.create_group(TRIAL_LIST, track_order=True), columns)
            guard_write(path, file.flush)
            if tmp is not None:
                os.replace(tmp, path)
                tmp = None
            return cls(
                file,
                0,
                software_version=software_version,
                previous_status=None,
                path=path,
                file_lock=file_lock,
            )
        except BaseException:
            # interrupted or failed before the metadata were complete: the file (created
            # exclusively, so ours) holds no trial and is removed, while the lock still
            # keeps every other writer away from it
            with contextlib.suppress(*H5_ERRORS):
                file.close()
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp if tmp is not None else path)
            file_lock.release()
            raise

    @classmethod
    def resume(
        cls, path: str | os.PathLike, *, software_version: str | None = None
    ) -> SessionRecording:
        """Reopen a recording (after a crash or a stop) to add trials in a new segment.

        The completed trials, attempts and next indices are taken from the
        linked trial groups; the segment is 1 + the highest segment found
        under ``/raw`` and ``/events``. The run status is set to
        ``"running"``; the status found in the file is kept in
        :attr:`previous_status` and in the new segment's attributes.

        Parameters
        ----------
        path : str or os.PathLike
            A file made by :meth:`create`.
        software_version : str, optional
            Version of the software that resumes; stored on the new segment.

        Raises
        ------
        SessionFormatError
            If the file is missing, not HDF5, not a hapticlab session, has
            no ``/design/trial_list``, or is damaged (truncated, unreadable
            metadata); the message names the file and what to do.
        SessionLocked
            If another writer holds the file (its lock, or HDF5's own).
        """
        path = os.fspath(path)
        if not os.path.exists(path):
            raise SessionFormatError(path, "file not found")
        if not os.path.isfile(path) or not h5py.is_hdf5(path):
            raise SessionFormatError(path, "not an HDF5 file")
        file_lock = FileLock(path)
        try:
            file = h5py.File(path, "a", libver=LIBVER)
        except OSError as exc:
            file_lock.release()
            if "unable to lock file" in str(exc).lower():
                raise SessionLocked(path, "another process has the file open for writing") from None
            raise open_error(path, exc) from None
        except BaseException:
            file_lock.release()
            raise
        try:
            ctx = ReadContext(path)
            fmt = file.attrs.get("format")
            if fmt is None or as_str(fmt, "format", ctx) != FORMAT_NAME:
                raise ctx.error(f"not a hapticlab session (root attribute 'format' is {fmt!r})")
            if not isinstance(file.get(TRIAL_LIST), h5py.Group):
                raise ctx.error(f"no /{TRIAL_LIST} group: not a recorded session")
            segments = [-1]
            for top in ("raw", "events"):
                group = file.get(top)
                if isinstance(group, h5py.Group):
                    for key in group:
                        match = SEGMENT_NAME.fullmatch(key)
                        if match:
                            segments.append(int(match.group(1)))
            previous = (
                _attr(file, "run_status", as_str, ctx),
                _attr(file, "run_detail", as_str, ctx),
            )
            return cls(
                file,
                max(segments) + 1,
                software_version=software_version,
                previous_status=previous,
                path=path,
                file_lock=file_lock,
            )
        except BaseException as exc:
            with contextlib.suppress(*H5_ERRORS):
                file.close()
            file_lock.release()
            if isinstance(exc, H5_ERRORS) and not isinstance(exc, SessionFormatError):
                raise SessionFormatError(
                    path, f"damaged file, cannot be resumed ({exc}); {damage_advice(path)}"
                ) from None
            raise

    def _load(self) -> None:
        """Read back metadata, trial list and trial attributes (checks the file)."""
        f, path = self._file, self._path
        ctx = ReadContext(path)
        self._sample_rate_hz, participant_id, self._created = read_root_attrs(f, ctx)
        self._seed = _attr(f, "seed", as_int, ctx)
        self._software_version = _attr(f, "software_version", as_str, ctx)
        self._apparatus = read_apparatus(f, ctx)
        arm = read_arm(f, ctx)
        info = f["participant"]
        self._participant = ParticipantInfo(
            participant_id=participant_id,
            handedness=_attr(info, "handedness", as_str, ctx),
            l1=arm.l1,
            l2=arm.l2,
            shoulder=arm.shoulder,
            l1_sd=_attr(info, "l1_sd", as_float, ctx),
            l2_sd=_attr(info, "l2_sd", as_float, ctx),
            source=_attr(info, "geometry_source", as_str, ctx),
        )
        texts = {}
        for name in ("protocol", "rig"):
            group = f.get(name)
            if not isinstance(group, h5py.Group):
                raise ctx.error(f"missing group '/{name}' (not a recorded session?)")
            texts[name] = (_attr(group, "text", as_str, ctx), _attr(group, "file", as_str, ctx))
        self._protocol_text, self._protocol_file = texts["protocol"]
        self._rig_text, self._rig_file = texts["rig"]
        self._table = read_table(f, path)
        self._rows = {int(d): i for i, d in enumerate(self._table["design_index"])}

        self._next = dict.fromkeys(TASKS, 0)
        self._completed: set[int] = set()
        self._attempts: dict[int, int] = {}
        for task in TASKS:
            trials = f.get(f"{task}/trials")
            if trials is None:
                continue
            names = sorted(trials)
            for i, key in enumerate(names):
                tctx = ReadContext(path, f"/{task}/trials/{key}")
                if not TRIAL_NAME.fullmatch(key) or int(key) != i:
                    raise tctx.error(f"trial groups of '{task}' must be numbered 0000..{i:04d}")
                attrs = trials[key].attrs
                if "design_index" not in attrs:
                    continue
                index = as_int(attrs["design_index"], "design_index", tctx)
                aborted = "aborted" in attrs and as_bool(attrs["aborted"], "aborted", tctx)
                self._count(index, aborted)
            self._next[task] = len(names)

    def _count(self, design_index: int, aborted: bool) -> None:
        self._attempts[design_index] = self._attempts.get(design_index, 0) + 1
        if not aborted:
            self._completed.add(design_index)

    def _start_segment(self, software_version: str | None) -> None:
        """Create ``/raw/segment_NN`` and an empty ``/events/segment_NN``; flush."""
        with self.lock:
            f = self._file
            raw = f.create_group(self._raw_path)
            raw.attrs["started"] = _now()
            if software_version is not None:
                raw.attrs["software_version"] = str(software_version)
            if self._previous_status is not None:
                raw.attrs["previous_status"], raw.attrs["previous_detail"] = self._previous_status
            events = f.create_group(self._events_path)
            events.create_dataset(
                "t",
                shape=(0,),
                maxshape=(None,),
                dtype=np.float64,
                chunks=(_EVENT_CHUNK,),
                fletcher32=True,
            )
            for key in EVENT_STRINGS:
                events.create_dataset(
                    key,
                    shape=(0,),
                    maxshape=(None,),
                    dtype=h5py.string_dtype(),
                    chunks=(_EVENT_CHUNK,),
                )
            if self._previous_status is None:
                self._write_status("running", "")
            else:
                self._write_status("running", f"resumed in segment {self._segment:02d}")
            f.flush()

    # -- properties ---------------------------------------------------------------

    @property
    def path(self) -> str:
        return self._path

    @property
    def file(self) -> h5py.File:
        """The open file (hold :attr:`lock` while recorders are open)."""
        return self._file

    @property
    def seed(self) -> int:
        return self._seed

    @property
    def protocol_text(self) -> str:
        return self._protocol_text

    @property
    def protocol_file(self) -> str:
        return self._protocol_file

    @property
    def rig_text(self) -> str:
        return self._rig_text

    @property
    def rig_file(self) -> str:
        return self._rig_file

    @property
    def sample_rate_hz(self) -> float:
        return self._sample_rate_hz

    @property
    def participant(self) -> ParticipantInfo:
        return self._participant

    @property
    def apparatus(self) -> Apparatus:
        return self._apparatus

    @property
    def software_version(self) -> str:
        """Version given to :meth:`create` (root attribute)."""
        return self._software_version

    @property
    def created(self) -> str:
        """ISO 8601 creation time of the file."""
        return self._created

    @property
    def trial_list_table(self) -> dict[str, np.ndarray]:
        """The trial list as stored (copies; bytes columns as bytes, text as unicode arrays)."""
        return {key: value.copy() for key, value in self._table.items()}

    @property
    def completed(self) -> set[int]:
        """``design_index`` of every linked, non-aborted trial."""
        return set(self._completed)

    @property
    def attempts(self) -> dict[int, int]:
        """``design_index`` -> number of linked attempts (aborted ones included)."""
        return dict(self._attempts)

    @property
    def segment(self) -> int:
        """Index of the current run segment: 0 after create, +1 on each resume."""
        return self._segment

    @property
    def previous_status(self) -> tuple[str, str] | None:
        """``(run_status, run_detail)`` found by :meth:`resume`; None after create."""
        return self._previous_status

    @property
    def _raw_path(self) -> str:
        return f"raw/segment_{self._segment:02d}"

    @property
    def _events_path(self) -> str:
        return f"events/segment_{self._segment:02d}"

    def _check_open(self) -> None:
        if not self._file:
            raise ValueError(f"{self._path}: recording is closed")

    def check_file(self) -> None:
        """Check the file is still the one this recording writes.

        Raises
        ------
        SessionFileLost
            If the path was deleted or now names another file (e.g. replaced
            by a copy or by another writer's rename).
        """
        try:
            self._identity.check()
        except SessionFileLost as exc:
            self._failed = exc  # nothing more is written into whatever the path is now
            raise

    def _check_writable(self) -> None:
        """Before a write: open, no earlier failed write, the file still in place."""
        self._check_open()
        if self._failed is not None:
            raise type(self._failed)(self._path, self._failed.args[0].split(": ", 1)[-1])
        self.check_file()

    def _guarded(self, action: Any) -> Any:
        """Run a write; remember a failed one (the file is not written again)."""
        try:
            return guard_write(self._path, action)
        except SessionDiskFull as exc:
            if exc.__cause__ is not None:  # HDF5 failed mid-write, not the free-space check
                self._failed = exc
            raise

    # -- trials -------------------------------------------------------------------

    def next_index(self, task: str) -> int:
        """Execution-order index of the next trial group of ``task``.

        It is the number of trial groups of the task in the file (aborted
        attempts included).
        """
        if task not in TASKS:
            raise ValueError(f"task must be one of {TASKS}, got {task!r}")
        return self._next[task]

    def add_trial(self, trial: Trial) -> str:
        """Write one trial and the buffered events, and flush the file.

        The trial is written into an anonymous group linked under its name
        only once complete (:func:`~hapticlab.session.writer.write_trial`).

        Parameters
        ----------
        trial : Trial
            ``trial.index`` must equal ``next_index(trial.task)``;
            ``trial.design_index`` must be a row of the trial list (of the
            same task, if the list has a ``task`` column) that is not
            completed yet. Aborted attempts (``trial.aborted``) are stored
            like the others and do not complete their row.

        Returns
        -------
        str
            HDF5 path of the trial group, e.g. ``/dynamic/trials/0007``.

        Raises
        ------
        ValueError
            If the trial breaks one of the rules above or is inconsistent
            (see ``write_trial``); nothing is written then.
        """
        with self.lock:
            self._check_writable()
            design_index = self._check_new_trial(trial)
            # checks the trial, writes it, flushes
            name = self._guarded(lambda: write_trial(self._file, trial, self._path))
            self._next[trial.task] += 1
            self._count(design_index, bool(trial.aborted))
            self._guarded(lambda: self._write_events() and self._file.flush())
        return name

    def _check_new_trial(self, trial: Trial) -> int:
        """The trial's design index, after checking it fits the run (ValueError if not)."""
        expected = self.next_index(trial.task)
        if trial.index != expected:
            raise ValueError(
                f"{self._path}: trial {trial.name} has index {trial.index}, "
                f"the next {trial.task} index is {expected}"
            )
        if trial.design_index is None:
            raise ValueError(f"{self._path}: trial {trial.name} has no design_index")
        design_index = int(trial.design_index)
        row = self._rows.get(design_index)
        if row is None:
            raise ValueError(
                f"{self._path}: trial {trial.name}: design_index {design_index} "
                "is not in the trial list"
            )
        listed = self._table["task"][row] if "task" in self._table else trial.task
        listed = listed.decode("utf-8") if isinstance(listed, bytes) else str(listed)
        if listed != trial.task:
            raise ValueError(
                f"{self._path}: trial {trial.name}: design_index {design_index} is a "
                f"{listed} trial in the trial list"
            )
        if design_index in self._completed:
            raise ValueError(
                f"{self._path}: trial {trial.name}: design_index {design_index} is completed"
            )
        return design_index

    # -- raw streams and timing ---------------------------------------------------

    def raw_recorder(
        self, name: str, channels: Sequence[Channel], chunk_samples: int = 4096
    ) -> SampleRecorder:
        """A recorder streaming into ``/raw/segment_NN/<name>/<channel>``.

        The recorder's writer thread holds :attr:`lock` around its h5py calls
        and flushes the file after every chunk. Close it (from the loop's
        thread) when the stream ends; :meth:`close` closes the ones left open.

        Parameters
        ----------
        name : str
            Stream name (not ``"loop_timing"``), unique within the segment.
        channels : sequence of Channel
        chunk_samples : int
            Samples per chunk (each chunk is one write and flush).

        Raises
        ------
        ValueError
            If the name is invalid or used in this segment already.
        RecorderError
            If the datasets cannot be created.
        """
        self._check_open()
        _check_name(name, "raw stream")
        if name == LOOP_TIMING:
            raise ValueError(f"raw stream name {LOOP_TIMING!r} is reserved")
        group = f"{self._raw_path}/{name}"
        with self.lock:
            if group in self._file:
                raise ValueError(f"{self._path}: /{group} exists already")
        self._check_writable()
        sink = _SessionStreamSink(self._file, group, self._path)
        sink.lock = self.lock
        recorder = SampleRecorder(sink, channels, chunk_samples=chunk_samples)
        self._recorders.append(recorder)
        return recorder

    def store_loop_timing(
        self,
        name: str,
        attrs: Mapping[str, Any],
        cycle_starts: np.ndarray,
        compute: np.ndarray,
    ) -> None:
        """Store the timing of a control-loop run in ``/raw/segment_NN/loop_timing/<name>``.

        Storing the same name again in the segment appends the cycles and
        replaces the attributes by those of the latest run.

        Parameters
        ----------
        name : str
            E.g. ``"block_00"``.
        attrs : mapping
            Summary, e.g. ``LoopTiming.as_attrs()`` (scalars, strings, arrays).
        cycle_starts : (cycles,) array
            Clock time of each cycle start in s (stored as float64).
        compute : (cycles,) array
            Wall time of each step in s (stored as float32).
            ``ControlLoop.cycle_times()`` returns both.
        """
        self._check_open()
        _check_name(name, "loop timing")
        starts = np.asarray(cycle_starts, dtype=np.float64)
        durations = np.asarray(compute, dtype=np.float32)
        if starts.ndim != 1 or durations.shape != starts.shape:
            raise ValueError(
                f"cycle_starts and compute must be 1-D of equal length, "
                f"got {starts.shape} and {durations.shape}"
            )
        for key, value in attrs.items():
            if value is None:
                raise ValueError(f"loop timing attribute {key!r} is None")
        path = f"{self._raw_path}/{LOOP_TIMING}/{name}"
        with self.lock:
            self._check_writable()
            check_free_space(self._path, 2 * (starts.nbytes + durations.nbytes))
            self._guarded(lambda: self._append_timing(path, attrs, starts, durations))

    def _append_timing(
        self, path: str, attrs: Mapping[str, Any], starts: np.ndarray, durations: np.ndarray
    ) -> None:
        group = self._file.get(path)
        if group is None:
            group = self._file.create_group(path)
            for key, dtype in (("cycle_starts", np.float64), ("compute", np.float32)):
                group.create_dataset(
                    key,
                    shape=(0,),
                    maxshape=(None,),
                    dtype=dtype,
                    chunks=(_TIMING_CHUNK,),
                    fletcher32=True,
                    **COMPRESSION,
                )
            group["compute"].attrs[STEP_ATTR] = np.float64(DURATION_STEP)
            group.create_dataset(
                "run_offsets",
                shape=(0,),
                maxshape=(None,),
                dtype=np.int64,
                chunks=(64,),
                fletcher32=True,
            )
        start = group["cycle_starts"].shape[0]
        durations = quantise(np.asarray(durations, dtype=np.float32), DURATION_STEP)
        for key, values in (("cycle_starts", starts), ("compute", durations)):
            ds = group[key]
            ds.resize(start + values.size, axis=0)
            ds[start:] = values
        offsets = group["run_offsets"]
        offsets.resize(offsets.shape[0] + 1, axis=0)
        offsets[-1] = start
        for key, value in attrs.items():
            group.attrs[key] = value
        group.attrs["runs"] = np.int64(offsets.shape[0])
        self._file.flush()

    # -- the participant's screen --------------------------------------------------

    def store_display_frames(
        self, frames: Mapping[str, np.ndarray], attrs: Mapping[str, Any] | None = None
    ) -> int:
        """Append frames of the participant's screen to ``/display`` (``docs/data-format.md``).

        Parameters
        ----------
        frames : mapping
            ``flip_time`` and ``sample_time`` (frames,) s on the session clock,
            ``cursor`` (frames, 2) m, ``cursor_visible`` (frames,) bool and
            ``mode`` (frames,) int (other keys are ignored).
        attrs : mapping, optional
            What the display reported (driver, vsync, ...), stored as attributes.

        Returns
        -------
        int
            The number of frames appended.
        """
        self._check_open()
        n = int(np.asarray(frames["flip_time"]).shape[0])
        columns = {
            key: np.asarray(frames[key], dtype=dtype).reshape((n, *shape))
            for key, (dtype, shape) in DISPLAY_COLUMNS.items()
            if key != "segment"
        }
        columns["segment"] = np.full(n, self._segment, dtype=np.int32)
        with self.lock:
            self._check_writable()
            check_free_space(self._path, 2 * sum(c.nbytes for c in columns.values()))
            self._guarded(lambda: self._append_display(columns, attrs or {}))
        return n

    def _append_display(self, columns: dict[str, np.ndarray], attrs: Mapping[str, Any]) -> None:
        group = self._file.get(DISPLAY)
        if group is None:
            group = self._file.create_group(DISPLAY)
            for key, (dtype, shape) in DISPLAY_COLUMNS.items():
                group.create_dataset(
                    key,
                    shape=(0, *shape),
                    maxshape=(None, *shape),
                    dtype=dtype,
                    chunks=(1024, *shape),
                    fletcher32=True,
                )
        start = group["flip_time"].shape[0]
        n = columns["flip_time"].shape[0]
        for key, values in columns.items():
            ds = group[key]
            ds.resize(start + n, axis=0)
            ds[start:] = values
        for key, value in attrs.items():
            group.attrs[key] = value
        self._file.flush()

    # -- events and status --------------------------------------------------------

    def log_event(self, t: float, source: str, dest: str, trigger: str, detail: str = "") -> None:
        """Buffer one event (thread-safe, no I/O); :meth:`flush_events` writes it.

        Parameters
        ----------
        t : float
            Time of the event in s, on the run's clock.
        source, dest : str
            What the event comes from and goes to (e.g. states of the run).
        trigger : str
            What caused it.
        detail : str
        """
        self._events.append((float(t), source, dest, trigger, detail))

    def flush_events(self) -> None:
        """Append the buffered events to ``/events/segment_NN`` and flush the file."""
        with self.lock:
            self._check_writable()
            self._guarded(lambda: (self._write_events(), self._file.flush()))

    def _write_events(self) -> int:
        """Append the buffered events (caller holds the lock and flushes); their number."""
        n = len(self._events)
        if not n:
            return 0
        rows = [self._events.popleft() for _ in range(n)]
        group = self._file[self._events_path]
        start = group["t"].shape[0]
        group["t"].resize(start + n, axis=0)
        group["t"][start:] = [row[0] for row in rows]
        for i, key in enumerate(EVENT_STRINGS, start=1):
            ds = group[key]
            ds.resize(start + n, axis=0)
            ds[start:] = np.array([str(row[i]) for row in rows], dtype=object)
        return n

    def events(self, segment: int | None = None) -> dict[str, np.ndarray]:
        """Events written to the file for ``segment`` (default: the current one).

        Returns
        -------
        dict
            ``t`` (float64, s) and ``source``, ``dest``, ``trigger``,
            ``detail`` (unicode arrays); buffered events are not included.
        """
        self._check_open()
        seg = self._segment if segment is None else int(segment)
        with self.lock:
            group = self._file[f"events/segment_{seg:02d}"]
            out = {"t": group["t"][()]}
            for key in EVENT_STRINGS:
                out[key] = np.asarray(group[key].asstr()[()], dtype=str)
        return out

    def set_status(self, status: str, detail: str = "") -> None:
        """Set the run status (root and current segment attributes); flush with the events.

        Parameters
        ----------
        status : str
            E.g. ``"running"``, ``"completed"``, ``"stopped by operator"``,
            ``"safety trip"``.
        detail : str
            Free text, e.g. the safety limit that tripped.
        """
        if not isinstance(status, str) or not status:
            raise ValueError(f"status must be a non-empty string, got {status!r}")
        with self.lock:
            self._check_writable()

            def write() -> None:
                self._write_events()
                self._write_status(status, str(detail))
                self._file.flush()

            self._guarded(write)

    def _write_status(self, status: str, detail: str) -> None:
        now = _now()
        for obj in (self._file, self._file[self._raw_path]):
            obj.attrs["run_status"] = status
            obj.attrs["run_detail"] = detail
            obj.attrs["run_updated"] = now

    # -- closing ------------------------------------------------------------------

    def close(self) -> None:
        """Close raw recorders left open, write the buffered events, close the file.

        Calling it again does nothing. The lock file is released. After a
        failed write (disk full) or with the file lost nothing more is
        written: the file keeps what its last successful flush wrote.

        Raises
        ------
        RecorderError
            If a recorder left open failed (the file is closed anyway).
        SessionWriteError
            If the final write fails (disk full, file lost) and no earlier
            write had failed; or a recorder failed for that reason.
        """
        if not self._file:
            return
        error: Exception | None = None
        try:
            for recorder in self._recorders:
                try:
                    recorder.close()
                except RecorderError as exc:
                    cause = exc.__cause__
                    error = error or (cause if isinstance(cause, SessionWriteError) else exc)
            self._recorders.clear()
            with self.lock:
                if self._failed is None:
                    try:
                        self.check_file()
                        self._guarded(lambda: (self._write_events(), self._file.flush()))
                    except SessionWriteError as exc:
                        error = error or exc
                if isinstance(error, SessionDiskFull) and self._failed is None:
                    self._mark_disk_full(error)
        finally:
            with self.lock, contextlib.suppress(*H5_ERRORS):
                self._file.close()
            self._file_lock.release()
        if error is not None and self._failed is None:
            raise error

    def _mark_disk_full(self, error: SessionDiskFull) -> None:
        """Record a full disk as the run status if the run left it ``running`` (best effort)."""
        with contextlib.suppress(SessionWriteError, *H5_ERRORS):
            if as_str(self._file.attrs.get("run_status", ""), "run_status", ReadContext("")) == (
                "running"
            ):
                detail = str(error).split(": ", 1)[-1]
                self._guarded(lambda: (self._write_status("disk full", detail), self._file.flush()))

    def __enter__(self) -> SessionRecording:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
