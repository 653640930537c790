"""Read and validate hapticlab session files (format version 1).

The layout is documented in ``docs/data-format.md``. :func:`read_session`
checks everything a later analysis relies on and raises
:class:`~hapticlab.session.model.SessionFormatError` naming the file, the trial
group and the dataset or attribute at fault. Unknown groups, datasets and
attributes are ignored, so other tools may store more than the format asks for.

All quantities are in SI units (m, N, s, rad, kg).
"""

from __future__ import annotations

import os
import re
import zlib

import h5py
import hdf5plugin  # noqa: F401 - registers the Blosc filter of the session files with HDF5
import numpy as np

from .model import (
    FORMAT_NAME,
    MODES,
    TASKS,
    Apparatus,
    ArmGeometry,
    Session,
    SessionFormatError,
    Trial,
)
from .safety import lock_holder

SUPPORTED_VERSIONS = (1,)
SAMPLE_DATASETS = ("x", "f_sensor", "u_pert")
TRUTH_DATASETS = {"K_q": "K_q_truth", "D_q": "D_q_truth"}  # dataset name -> Trial field
TRIAL_NAME = re.compile(r"\d{4}")

MAX_FORCE_DELAY_S = 0.1
"""Largest accepted ``/apparatus`` ``force_delay_s``, s (a sensor's group delay)."""

SAMPLE_RATE_RANGE_HZ = (1.0, 1.0e6)
"""Accepted root ``sample_rate_hz``, Hz: anything outside is a damaged or foreign file."""

MAX_SEGMENT_M = 1.5
"""Longest accepted arm segment (``/participant`` ``l1``, ``l2``), m."""

MAX_SHOULDER_M = 5.0
"""Largest accepted shoulder coordinate (``/participant`` ``shoulder``), m."""

MAX_APPARATUS = 1.0e5
"""Largest accepted magnitude of an ``/apparatus`` matrix entry (kg, N s/m)."""

CRC_ATTR = "crc32"
"""Attribute of a trial dataset: CRC-32 of its stored bytes (C order, stored dtype)."""


def data_crc32(data: np.ndarray) -> int:
    """CRC-32 of an array's bytes in C order (what :data:`CRC_ATTR` holds)."""
    return zlib.crc32(np.ascontiguousarray(data).tobytes())


H5_ERRORS = (OSError, RuntimeError, KeyError, TypeError, ValueError, OverflowError, IndexError)
"""What h5py raises on a damaged file (bad checksums, addresses, links, decoding)."""


def damage_advice(path: str) -> str:
    """What to do about a damaged file, one clause."""
    return f"run `hapticlab recover {path}` to copy every readable trial to a new file"


def h5_message(exc: BaseException) -> str:
    """h5py's message without its 'Unable to synchronously ...' preamble, one line."""
    text = " ".join(str(exc).split())
    return (
        text.replace("Unable to synchronously ", "").replace("Unable to ", "") or type(exc).__name__
    )


def open_error(path: str, exc: BaseException) -> SessionFormatError:
    """A SessionFormatError for an HDF5 file that cannot be opened."""
    text = str(exc)
    if "unable to lock file" in text.lower():
        holder = lock_holder(path) or "another process"
        return SessionFormatError(
            path, f"{holder} is writing it; wait for its run to end (or read a copy)"
        )
    match = re.search(r"eof = (\d+).*stored_eof = (\d+)", text)
    if "truncated" in text and match:
        have, want = int(match.group(1)), int(match.group(2))
        return SessionFormatError(
            path,
            f"the file is truncated ({have} of {want} bytes: an interrupted copy or a full "
            f"disk); {damage_advice(path)}",
        )
    return SessionFormatError(
        path, f"damaged file, HDF5 cannot open it ({h5_message(exc)}); {damage_advice(path)}"
    )


def data_error(exc: BaseException, label: str, ctx: ReadContext) -> SessionFormatError:
    """A SessionFormatError for a dataset whose data cannot be read."""
    text = str(exc).lower()
    if "fletcher" in text or "checksum" in text or "filter returned failure" in text:
        what = "checksum mismatch: the data was changed after writing"
    else:
        what = f"unreadable data ({h5_message(exc)})"
    return ctx.error(f"{what}; {damage_advice(ctx.path)}", dataset=label)


_MISSING = object()


class ReadContext:
    """Where we are in the file, to build :class:`SessionFormatError` messages."""

    def __init__(self, path: str, trial: str = "") -> None:
        self.path = path
        self.trial = trial

    def error(self, message: str, dataset: str = "") -> SessionFormatError:
        return SessionFormatError(self.path, message, trial=self.trial, dataset=dataset)


# --- attribute decoding ------------------------------------------------------------------


def _get_attr(obj: h5py.HLObject, name: str, ctx: ReadContext, *, required: bool = True) -> object:
    """Raw value of attribute ``name`` of ``obj`` (``_MISSING`` if absent and optional)."""
    if name in obj.attrs:
        return obj.attrs[name]
    if required:
        raise ctx.error(f"missing required attribute '{name}' on {obj.name}")
    return _MISSING


def _scalar(value: object) -> object:
    """Unwrap a one-element array (as written by some tools) to a scalar."""
    arr = np.asarray(value)
    return arr.reshape(()).item() if arr.size == 1 and arr.dtype != object else value


def as_str(value: object, name: str, ctx: ReadContext) -> str:
    value = value.reshape(()).item() if isinstance(value, np.ndarray) and value.size == 1 else value
    if isinstance(value, bytes):
        return value.decode("utf-8")
    if isinstance(value, str):
        return str(value)
    raise ctx.error(f"attribute '{name}' must be a string, got {value!r}")


def as_int(value: object, name: str, ctx: ReadContext) -> int:
    value = _scalar(value)
    is_number = isinstance(value, (int, float)) and not isinstance(value, bool)
    if is_number and float(value).is_integer():
        return int(value)
    raise ctx.error(f"attribute '{name}' must be an integer, got {value!r}")


def as_bool(value: object, name: str, ctx: ReadContext) -> bool:
    value = _scalar(value)
    if isinstance(value, (bool, int)) and value in (0, 1):
        return bool(value)
    raise ctx.error(f"attribute '{name}' must be a boolean, got {value!r}")


def as_float(value: object, name: str, ctx: ReadContext, *, finite: bool = True) -> float:
    value = _scalar(value)
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        if finite and not np.isfinite(value):
            raise ctx.error(f"attribute '{name}' must be finite, got {value!r}")
        return float(value)
    raise ctx.error(f"attribute '{name}' must be a number, got {value!r}")


def _as_array(value: object, shape: tuple[int, ...], name: str, ctx: ReadContext) -> np.ndarray:
    """A finite float64 array of ``shape``."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ctx.error(f"attribute '{name}' must be numeric, got {value!r}") from None
    if arr.shape != shape:
        raise ctx.error(f"attribute '{name}' must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ctx.error(f"attribute '{name}' must be finite, got {arr.tolist()}")
    return arr


# --- datasets ----------------------------------------------------------------------------


def _get_dataset(group: h5py.Group, key: str, ctx: ReadContext, label: str = "") -> h5py.Dataset:
    label = label or key
    obj = group.get(key)
    if obj is None:
        raise ctx.error("missing required dataset", dataset=label)
    if not isinstance(obj, h5py.Dataset):
        raise ctx.error("is not a dataset", dataset=label)
    if obj.dtype.kind not in "fiu":
        raise ctx.error(f"must hold real numbers, got dtype {obj.dtype}", dataset=label)
    return obj


def _check_shape(
    ds: h5py.Dataset, n: int | None, tail: tuple[int, ...], label: str, ctx: ReadContext
) -> None:
    """Check ``ds.shape == (n, *tail)`` (any ``n`` if None) without reading the data."""
    shape = ds.shape
    if len(shape) != 1 + len(tail) or shape[1:] != tail:
        expected = "(" + ", ".join(["N", *map(str, tail)]) + ")"
        raise ctx.error(f"shape must be {expected}, got {shape}", dataset=label)
    if n is not None and shape[0] != n:
        raise ctx.error(f"has {shape[0]} samples but 'x' has {n}", dataset=label)


def _read_samples(ds: h5py.Dataset, label: str, ctx: ReadContext) -> np.ndarray:
    """Read ``ds`` as float64 and reject non-finite samples, naming the first one.

    A sum over the record is finite exactly when every sample is (values of
    physical signals are far from overflow), so the per-sample check runs only
    for a record whose sum is not.
    """
    try:
        raw = ds[()]
        stored = ds.attrs.get(CRC_ATTR)
    except H5_ERRORS as exc:
        raise data_error(exc, label, ctx) from None
    if stored is not None and data_crc32(raw) != int(np.asarray(stored).reshape(-1)[0]):
        message = "checksum mismatch: the data was changed after writing"
        raise ctx.error(f"{message}; {damage_advice(ctx.path)}", dataset=label)
    data = np.asarray(raw, dtype=np.float64)
    if not np.isfinite(data.sum()):
        bad = np.flatnonzero(~np.isfinite(data.reshape(data.shape[0], -1)).all(axis=1))
        if bad.size:
            raise ctx.error(f"non-finite value at sample {bad[0]}", dataset=label)
    return data


# --- session parts -----------------------------------------------------------------------


def read_root_attrs(f: h5py.File, ctx: ReadContext) -> tuple[float, str, str]:
    """Check format name and version; return (sample_rate_hz, participant, created)."""
    fmt = _get_attr(f, "format", ctx, required=False)
    if fmt is _MISSING:
        raise ctx.error(f"missing root attribute 'format' (expected {FORMAT_NAME!r})")
    fmt = as_str(fmt, "format", ctx)
    if fmt != FORMAT_NAME:
        raise ctx.error(f"root attribute 'format' is {fmt!r}, expected {FORMAT_NAME!r}")
    version = as_int(_get_attr(f, "format_version", ctx), "format_version", ctx)
    if version not in SUPPORTED_VERSIONS:
        raise ctx.error(
            f"unsupported format_version {version}; supported versions: "
            + ", ".join(map(str, SUPPORTED_VERSIONS))
        )
    rate = as_float(_get_attr(f, "sample_rate_hz", ctx), "sample_rate_hz", ctx)
    low, high = SAMPLE_RATE_RANGE_HZ
    if not low <= rate <= high:
        raise ctx.error(f"attribute 'sample_rate_hz' must be in [{low:g}, {high:g}] Hz, got {rate}")
    participant = as_str(_get_attr(f, "participant", ctx), "participant", ctx)
    created = as_str(_get_attr(f, "created", ctx), "created", ctx)
    return rate, participant, created


def _get_group(parent: h5py.Group, key: str, ctx: ReadContext) -> h5py.Group:
    obj = parent.get(key)
    where = f"{parent.name.rstrip('/')}/{key}"
    if obj is None:
        raise ctx.error(f"missing required group '{where}'")
    if not isinstance(obj, h5py.Group):
        raise ctx.error(f"'{where}' must be a group")
    return obj


def read_apparatus(f: h5py.File, ctx: ReadContext) -> Apparatus:
    group = _get_group(f, "apparatus", ctx)
    values = {
        key: _as_array(_get_attr(group, key, ctx), (2, 2), key, ctx)
        for key in ("M_adm", "D_adm", "M_handle")
    }
    for key, value in values.items():
        if np.abs(value).max() > MAX_APPARATUS:
            raise ctx.error(
                f"attribute '{key}' of /apparatus has an entry beyond ±{MAX_APPARATUS:g}: "
                f"{value.tolist()}"
            )
    delay = 0.0
    raw = _get_attr(group, "force_delay_s", ctx, required=False)
    if raw is not _MISSING:
        delay = as_float(raw, "force_delay_s", ctx)
        if not 0.0 <= delay <= MAX_FORCE_DELAY_S:
            raise ctx.error(
                f"attribute 'force_delay_s' of /apparatus must be in [0, {MAX_FORCE_DELAY_S}] s, "
                f"got {delay}"
            )
    return Apparatus(**values, force_delay_s=delay)


def read_arm(f: h5py.File, ctx: ReadContext) -> ArmGeometry:
    group = _get_group(f, "participant", ctx)
    lengths = {key: as_float(_get_attr(group, key, ctx), key, ctx) for key in ("l1", "l2")}
    for key, value in lengths.items():
        if not 0 < value <= MAX_SEGMENT_M:
            raise ctx.error(
                f"attribute '{key}' of /participant must be in (0, {MAX_SEGMENT_M}] m, got {value}"
            )
    shoulder = _as_array(_get_attr(group, "shoulder", ctx), (2,), "shoulder", ctx)
    if np.abs(shoulder).max() > MAX_SHOULDER_M:
        raise ctx.error(
            f"attribute 'shoulder' of /participant must be within ±{MAX_SHOULDER_M} m, "
            f"got {shoulder.tolist()}"
        )
    return ArmGeometry(l1=lengths["l1"], l2=lengths["l2"], shoulder=shoulder)


def read_pi_truth(f: h5py.File, ctx: ReadContext) -> np.ndarray | None:
    group = f.get("truth")
    if not isinstance(group, h5py.Group) or "pi" not in group.attrs:
        return None
    return _as_array(group.attrs["pi"], (3,), "pi", ctx)


# --- trials ------------------------------------------------------------------------------


def _read_onset(group: h5py.Group, perturbed: bool, n: int, ctx: ReadContext) -> int:
    onset = as_int(_get_attr(group, "onset", ctx), "onset", ctx)
    if perturbed and not 0 <= onset < n:
        raise ctx.error(f"attribute 'onset' = {onset} of a perturbed trial is outside 0..{n - 1}")
    if not perturbed and onset != -1:
        raise ctx.error(f"attribute 'onset' = {onset} of an unperturbed trial must be -1")
    return onset


def _read_truth(group: h5py.Group, n: int, with_truth: bool, ctx: ReadContext) -> dict:
    """Trial fields K_q_truth/D_q_truth from the optional ``truth`` subgroup."""
    truth = group.get("truth")
    if truth is None:
        return {}
    if not isinstance(truth, h5py.Group):
        raise ctx.error("'truth' must be a group", dataset="truth")
    fields = {}
    for key, field in TRUTH_DATASETS.items():
        if key not in truth:
            continue
        label = f"truth/{key}"
        ds = _get_dataset(truth, key, ctx, label)
        _check_shape(ds, n, (2, 2), label, ctx)
        if with_truth:
            fields[field] = _read_samples(ds, label, ctx)
    return fields


def _read_trial(
    group: h5py.Group, task: str, index: int, with_truth: bool, ctx: ReadContext
) -> Trial:
    datasets = {key: _get_dataset(group, key, ctx) for key in SAMPLE_DATASETS}
    _check_shape(datasets["x"], None, (2,), "x", ctx)
    n = datasets["x"].shape[0]
    for key in SAMPLE_DATASETS[1:]:
        _check_shape(datasets[key], n, (2,), key, ctx)
    samples = {key: _read_samples(ds, key, ctx) for key, ds in datasets.items()}

    attr = group.attrs
    perturbed = as_bool(_get_attr(group, "perturbed", ctx), "perturbed", ctx)
    onset = _read_onset(group, perturbed, n, ctx)
    angle = as_float(_get_attr(group, "angle", ctx), "angle", ctx, finite=False)
    mode = as_str(_get_attr(group, "mode", ctx), "mode", ctx)
    if mode not in MODES:
        raise ctx.error(f"attribute 'mode' is {mode!r}, expected one of {MODES}")
    block = as_int(_get_attr(group, "block", ctx), "block", ctx)
    posture = None
    if task == "static" or "posture" in attr:
        posture = _as_array(_get_attr(group, "posture", ctx), (2,), "posture", ctx)
    optional = {
        "twin": as_int,
        "aborted": as_bool,
        "abort_reason": as_str,
        "design_index": as_int,
    }
    extras = {key: decode(attr[key], key, ctx) for key, decode in optional.items() if key in attr}
    return Trial(
        task=task,
        index=index,
        **samples,
        perturbed=perturbed,
        onset=onset,
        angle=angle,
        mode=mode,
        block=block,
        posture=posture,
        **extras,
        **_read_truth(group, n, with_truth, ctx),
    )


def _read_task(f: h5py.File, task: str, with_truth: bool, path: str) -> list[Trial]:
    """Trials of ``task`` sorted by index; empty if the task group is absent."""
    if task not in f:
        return []
    trials_group = _get_group(_get_group(f, task, ReadContext(path)), "trials", ReadContext(path))
    trials = []
    for key in sorted(trials_group):
        ctx = ReadContext(path, f"{trials_group.name}/{key}")
        if not TRIAL_NAME.fullmatch(key):
            raise ctx.error("trial group name must be 4 digits (execution order, e.g. '0007')")
        trials.append(read_trial(trials_group, key, task, with_truth, ctx))
    _check_twins(trials, path)
    return trials


def read_trial(
    trials_group: h5py.Group, key: str, task: str, with_truth: bool, ctx: ReadContext
) -> Trial:
    """Read the trial ``key`` of ``trials_group``; any damage is a SessionFormatError."""
    try:
        link = trials_group.get(key, getlink=True)
        if isinstance(link, (h5py.SoftLink, h5py.ExternalLink)):
            raise ctx.error(
                f"trial is a {type(link).__name__} (a session file links trials in place); "
                + damage_advice(ctx.path)
            )
        group = trials_group[key]
        if not isinstance(group, h5py.Group):
            raise ctx.error("trial must be a group")
        return _read_trial(group, task, int(key), with_truth, ctx)
    except SessionFormatError:
        raise
    except H5_ERRORS as exc:
        raise ctx.error(f"damaged trial ({h5_message(exc)}); {damage_advice(ctx.path)}") from None


def _check_twins(trials: list[Trial], path: str) -> None:
    indices = {t.index for t in trials}
    for trial in trials:
        if trial.twin is not None and trial.twin not in indices:
            raise SessionFormatError(
                path,
                f"attribute 'twin' = {trial.twin} names no trial of task '{trial.task}'",
                trial=trial.name,
            )


# --- entry point -------------------------------------------------------------------------


def open_session_file(path: str) -> h5py.File:
    """Open ``path`` read-only, turning h5py errors into SessionFormatError."""
    if not os.path.exists(path):
        raise SessionFormatError(path, "file not found")
    if not os.path.isfile(path) or not h5py.is_hdf5(path):
        raise SessionFormatError(path, "not an HDF5 file")
    try:
        return h5py.File(path, "r")
    except H5_ERRORS as exc:
        raise open_error(path, exc) from None


def _warnings(f: h5py.File, path: str) -> list[str]:
    """Warnings about a readable file: a run still marked running, a writer holding it."""
    out = []
    status = f.attrs.get("run_status")
    if isinstance(status, bytes):
        status = status.decode("utf-8", "replace")
    if status == "running":
        holder = lock_holder(path)
        if holder:
            out.append(
                f"warning: {path}: a run ({holder}) is still writing it; this is what it "
                "had written so far"
            )
        else:
            out.append(
                f"warning: {path}: the run status is still 'running': its run was killed; "
                f"trials it had not finished are missing (continue it with "
                f"`hapticlab run --resume {path}`)"
            )
    return out


def read_session(path: str | os.PathLike, *, with_truth: bool = True) -> Session:
    """Read and validate a session file.

    Parameters
    ----------
    path : str or os.PathLike
        Session file (HDF5, format ``hapticlab.session`` version 1).
    with_truth : bool
        Read the simulation truth arrays ``truth/K_q`` (N m/rad) and
        ``truth/D_q`` (N m s/rad) of the trials. If False they are left as
        None (their shapes are still checked); ``/truth`` ``pi`` is always read.

    Returns
    -------
    Session
        Trials of each task sorted by index, ``path`` set to ``path``.

    Raises
    ------
    SessionFormatError
        If the file is missing, not HDF5, or does not follow the format. The
        message names the trial group (e.g. ``/dynamic/trials/0007``) and the
        dataset or attribute at fault.
    """
    path = os.fspath(path)
    ctx = ReadContext(path)
    with open_session_file(path) as f:
        try:
            rate, participant, created = read_root_attrs(f, ctx)
            apparatus = read_apparatus(f, ctx)
            arm = read_arm(f, ctx)
            pi_truth = read_pi_truth(f, ctx)
            static, dynamic = (_read_task(f, task, with_truth, path) for task in TASKS)
            warnings = _warnings(f, path)
        except SessionFormatError:
            raise
        except H5_ERRORS as exc:
            raise SessionFormatError(
                path, f"damaged file ({h5_message(exc)}); {damage_advice(path)}"
            ) from None
    return Session(
        sample_rate_hz=rate,
        participant_id=participant,
        created=created,
        apparatus=apparatus,
        arm=arm,
        static=static,
        dynamic=dynamic,
        pi_truth=pi_truth,
        path=path,
        warnings=warnings,
    )


def read_truth_windows(
    path: str | os.PathLike, task: str, windows: list[tuple[int, int, int]]
) -> list[tuple[np.ndarray, np.ndarray] | None]:
    """Read parts of the simulation truth without loading whole records.

    Parameters
    ----------
    path : str or os.PathLike
        Session file.
    task : str
        ``"static"`` or ``"dynamic"``.
    windows : list of (index, start, stop)
        Trial execution index and sample range.

    Returns
    -------
    list of (K_q, D_q) or None
        Per window the slices ``truth/K_q[start:stop]`` (N m/rad) and
        ``truth/D_q[start:stop]`` (N m s/rad), each (stop - start, 2, 2); None
        where the trial has no truth.
    """
    path = os.fspath(path)
    out: list[tuple[np.ndarray, np.ndarray] | None] = []
    with open_session_file(path) as f:
        for index, start, stop in windows:
            name = f"/{task}/trials/{index:04d}"
            ctx = ReadContext(path, name)
            truth = f.get(f"{name}/truth")
            if not isinstance(truth, h5py.Group) or any(k not in truth for k in TRUTH_DATASETS):
                out.append(None)
                continue
            parts = []
            for key in ("K_q", "D_q"):
                part = np.asarray(truth[key][start:stop], dtype=np.float64)
                if not np.isfinite(part).all():
                    raise ctx.error("non-finite value", dataset=f"truth/{key}")
                parts.append(part)
            out.append((parts[0], parts[1]))
    return out
