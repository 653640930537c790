"""Copy every readable part of a damaged session file into a new file.

:func:`recover_session` reads the metadata, then each trial on its own (a
damaged trial does not stop the others), the recording's sources, trial list,
events and raw streams dataset by dataset, and writes what read, with
checksums, into a new file created exclusively. The original is only read.
Trials are renumbered ``0000, 0001, ...`` per task in their original order (a
resume needs contiguous numbers); each keeps its old name in the attribute
``recovered_from``. See ``docs/running-sessions.md``.
"""

from __future__ import annotations

import os
import re
import shutil
import tempfile
from dataclasses import dataclass, field, replace
from datetime import datetime, timezone
from pathlib import Path

import h5py
import numpy as np

from .model import COMPRESSION, TASKS, SessionFormatError, Trial
from .reader import (
    H5_ERRORS,
    TRIAL_NAME,
    ReadContext,
    h5_message,
    open_session_file,
    read_apparatus,
    read_arm,
    read_pi_truth,
    read_root_attrs,
    read_trial,
)
from .safety import FileLock, check_free_space, create_exclusive, unique_path
from .writer import metadata_groups, root_attrs, write_trial

RECORDING_GROUPS = ("protocol", "rig", "design", "events", "raw", "display")
"""Groups a recorded session has besides the format's; copied dataset by dataset."""


@dataclass
class RecoveryReport:
    """What :func:`recover_session` kept and lost.

    Attributes
    ----------
    source, out : str
        The damaged file and the new one.
    kept : list of (str, str)
        ``(old trial name, new trial name)`` per trial copied.
    lost : list of (str, str)
        ``(where, why)`` per trial, dataset or attribute that did not read.
    copied : int
        Datasets and groups of the recording (sources, events, raw streams) copied.
    """

    source: str
    out: str
    kept: list[tuple[str, str]] = field(default_factory=list)
    lost: list[tuple[str, str]] = field(default_factory=list)
    copied: int = 0

    def lines(self) -> list[str]:
        """A short human-readable summary, one line per lost item."""
        out = [
            f"recovered {len(self.kept)} trial(s) from {self.source} into {self.out} "
            f"({self.copied} recording item(s) copied, {len(self.lost)} lost)"
        ]
        out += [f"  lost {where}: {why}" for where, why in self.lost]
        return out


def _padded_copy(path: str, exc: OSError, folder: str) -> str | None:
    """A copy of a truncated file extended with zeros to the size HDF5 expects, or None."""
    match = re.search(r"eof = (\d+).*stored_eof = (\d+)", str(exc))
    if not match:
        return None
    want = int(match.group(2))
    if want > 64 * os.path.getsize(path) + (1 << 30):
        return None
    tmp = os.path.join(folder, "padded.h5")
    shutil.copyfile(path, tmp)
    with open(tmp, "r+b") as fh:
        fh.truncate(want)
    return tmp


def _open_source(path: str, folder: str) -> h5py.File:
    try:
        return open_session_file(path)
    except SessionFormatError as err:
        try:
            h5py.File(path, "r").close()
        except OSError as exc:
            padded = _padded_copy(path, exc, folder)
            if padded is not None:
                try:
                    return h5py.File(padded, "r")
                except H5_ERRORS:
                    pass
        raise SessionFormatError(path, f"nothing can be recovered: {err}") from None


def _read_dataset(ds: h5py.Dataset) -> np.ndarray:
    """The whole dataset (checksums verified); strings as Python str objects."""
    string = h5py.check_string_dtype(ds.dtype)
    if string is not None and string.length is None:
        return np.asarray(ds.asstr()[()], dtype=object)
    return ds[()]


def _copy_attrs(src: h5py.HLObject, dst: h5py.HLObject, where: str, report: RecoveryReport) -> None:
    try:
        names = list(src.attrs)
    except H5_ERRORS as exc:
        report.lost.append((f"{where} attributes", h5_message(exc)))
        return
    for name in names:
        try:
            dst.attrs[name] = src.attrs[name]
        except H5_ERRORS as exc:
            report.lost.append((f"{where} attribute '{name}'", h5_message(exc)))


def _copy_tree(src: h5py.Group, dst: h5py.Group, report: RecoveryReport) -> None:
    """Copy groups, datasets (verified by reading) and attributes that read."""
    _copy_attrs(src, dst, src.name, report)
    try:
        keys = list(src)
    except H5_ERRORS as exc:
        report.lost.append((src.name, h5_message(exc)))
        return
    for key in keys:
        where = f"{src.name.rstrip('/')}/{key}"
        try:
            link = src.get(key, getlink=True)
            if isinstance(link, (h5py.SoftLink, h5py.ExternalLink)):
                report.lost.append((where, f"a {type(link).__name__}, not copied"))
                continue
            obj = src[key]
            if isinstance(obj, h5py.Group):
                _copy_tree(obj, dst.create_group(key, track_order=True), report)
                continue
            data = _read_dataset(obj)
            kwargs: dict = {}
            if obj.maxshape != obj.shape or obj.chunks is not None:
                kwargs = {"maxshape": obj.maxshape, "chunks": obj.chunks or True}
            if data.dtype == object:
                new = dst.create_dataset(key, data=data, dtype=h5py.string_dtype(), **kwargs)
            else:
                if data.size and _compressed(obj):  # compressed as the source was
                    kwargs |= COMPRESSION
                new = dst.create_dataset(key, data=data, fletcher32=data.size > 0, **kwargs)
            _copy_attrs(obj, new, where, report)
            report.copied += 1
        except H5_ERRORS as exc:
            report.lost.append((where, h5_message(exc)))


def _compressed(ds: h5py.Dataset) -> bool:
    """Whether ``ds`` has a filter besides the checksum and the shuffle (a compressor)."""
    plist = ds.id.get_create_plist()
    plain = (h5py.h5z.FILTER_FLETCHER32, h5py.h5z.FILTER_SHUFFLE)
    return any(plist.get_filter(i)[0] not in plain for i in range(plist.get_nfilters()))


def _read_trials(f: h5py.File, path: str, report: RecoveryReport) -> dict[str, list[Trial]]:
    """Every trial that reads completely, per task in execution order."""
    out: dict[str, list[Trial]] = {task: [] for task in TASKS}
    for task in TASKS:
        try:
            group = f.get(f"{task}/trials")
            keys = sorted(group) if isinstance(group, h5py.Group) else []
        except H5_ERRORS as exc:
            report.lost.append((f"/{task}/trials", h5_message(exc)))
            continue
        for key in keys:
            ctx = ReadContext(path, f"/{task}/trials/{key}")
            if not TRIAL_NAME.fullmatch(key):
                report.lost.append((ctx.trial, "not a trial name"))
                continue
            try:
                out[task].append(read_trial(group, key, task, True, ctx))
            except SessionFormatError as exc:
                why = str(exc).removeprefix(f"{path}: trial {ctx.trial}").lstrip(":, ")
                report.lost.append((ctx.trial, why.split("; run `hapticlab recover")[0]))
    return out


def _renumber(trials: list[Trial]) -> list[Trial]:
    """Trials numbered 0, 1, ...; twins follow their trial or are dropped if it was lost."""
    new_index = {t.index: i for i, t in enumerate(trials)}
    return [
        replace(
            t,
            index=i,
            twin=new_index.get(t.twin) if t.twin is not None else None,
        )
        for i, t in enumerate(trials)
    ]


def default_out(path: str) -> str:
    """``NAME_recovered.h5`` next to ``path`` (numbered if taken)."""
    p = Path(path)
    base = p.with_name(f"{p.stem}_recovered{p.suffix or '.h5'}")
    return next(c for c in unique_path(base) if not os.path.lexists(c))


def recover_session(
    path: str | os.PathLike, out: str | os.PathLike | None = None
) -> RecoveryReport:
    """Copy every complete, checksum-valid trial and the readable metadata into a new file.

    Parameters
    ----------
    path : str or os.PathLike
        The damaged session file; only read.
    out : str or os.PathLike, optional
        The new file (created exclusively); default ``NAME_recovered.h5``.

    Returns
    -------
    RecoveryReport

    Raises
    ------
    SessionFormatError
        If the root metadata, ``/apparatus`` or ``/participant`` do not read:
        without them no trial can be used.
    FileExistsError
        If ``out`` exists.
    """
    path = os.fspath(path)
    out = default_out(path) if out is None else os.fspath(out)
    if os.path.abspath(out) == os.path.abspath(path):
        raise FileExistsError(f"{out}: the recovered file must be a new file")
    if os.path.lexists(out):
        raise FileExistsError(f"{out}: file exists (choose another --out)")
    report = RecoveryReport(source=path, out=out)
    with tempfile.TemporaryDirectory(prefix="hapticlab-recover-") as folder:
        src = _open_source(path, folder)
        try:
            ctx = ReadContext(path)
            try:
                rate, participant, created = read_root_attrs(src, ctx)
                apparatus, arm = read_apparatus(src, ctx), read_arm(src, ctx)
                pi_truth = read_pi_truth(src, ctx)
            except SessionFormatError as exc:
                raise SessionFormatError(path, f"nothing can be recovered: {exc}") from None
            except H5_ERRORS as exc:
                message = f"nothing can be recovered: metadata unreadable ({h5_message(exc)})"
                raise SessionFormatError(path, message) from None
            trials = _read_trials(src, path, report)
            check_free_space(out, os.path.getsize(path))
            lock = FileLock(out)
            try:
                dst = create_exclusive(out)
                try:
                    meta = (rate, participant, created, apparatus, arm, pi_truth)
                    _write(src, dst, report, trials, meta)
                finally:
                    dst.close()
            finally:
                lock.release()
        finally:
            src.close()
    return report


def _write(
    src: h5py.File,
    dst: h5py.File,
    report: RecoveryReport,
    trials: dict[str, list[Trial]],
    meta: tuple,
) -> None:
    """Fill the new file: metadata, recording groups, renumbered trials, run status."""
    rate, participant, created, apparatus, arm, pi_truth = meta
    dst.attrs.update(root_attrs(rate, participant, created))
    for name, attrs in metadata_groups(apparatus, arm, pi_truth).items():
        dst.create_group(name).attrs.update(attrs)
    done = set(dst.attrs) | {"run_status", "run_detail", "run_updated"}
    for name in src.attrs:  # software_version, seed, ...
        if name not in done:
            try:
                dst.attrs[name] = src.attrs[name]
            except H5_ERRORS as exc:
                report.lost.append((f"root attribute '{name}'", h5_message(exc)))
    for name in ("participant",):
        for key in src[name].attrs:
            if key not in dst[name].attrs:
                try:
                    dst[name].attrs[key] = src[name].attrs[key]
                except H5_ERRORS as exc:
                    report.lost.append((f"/{name} attribute '{key}'", h5_message(exc)))
    for name in RECORDING_GROUPS:
        try:
            group = src.get(name)
        except H5_ERRORS as exc:
            report.lost.append((f"/{name}", h5_message(exc)))
            continue
        if isinstance(group, h5py.Group):
            _copy_tree(group, dst.create_group(name, track_order=True), report)
    for task in TASKS:
        for old, trial in zip(trials[task], _renumber(trials[task]), strict=True):
            write_trial(dst, trial)
            dst[trial.name].attrs["recovered_from"] = old.name
            report.kept.append((old.name, trial.name))
    if "run_status" in src.attrs or "design" in dst:
        lost_trials = sum(1 for where, _ in report.lost if "/trials/" in where)
        dst.attrs["run_status"] = "recovered"
        dst.attrs["run_detail"] = f"from {report.source}: {lost_trials} trial(s) lost"
        dst.attrs["run_updated"] = datetime.now(timezone.utc).isoformat(timespec="milliseconds")
    dst.flush()
