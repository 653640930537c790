"""Write hapticlab session files (format version 1).

The layout is documented in ``docs/data-format.md``. :class:`SessionWriter`
writes the session metadata when it is created and then one trial at a time,
flushing the file after every trial, so that a crash loses at most the trial
being written. :func:`write_session` writes a whole in-memory
:class:`~hapticlab.session.model.Session`.

All quantities are in SI units (m, N, s, rad, kg).
"""

from __future__ import annotations

import os
from datetime import datetime, timezone
from types import TracebackType

import h5py
import numpy as np

from .model import (
    COMPRESSION,
    FORMAT_NAME,
    FORMAT_VERSION,
    MODES,
    TASKS,
    Apparatus,
    ArmGeometry,
    Session,
    Trial,
)
from .quantise import STEP_ATTR, TRIAL_STEPS, quantise
from .reader import CRC_ATTR, data_crc32
from .safety import (
    FileIdentity,
    FileLock,
    check_free_space,
    create_exclusive,
    guard_write,
    temporary_sibling,
)

SAMPLE_DATASETS = ("x", "f_sensor", "u_pert")
TRUTH_DATASETS = {"K_q": "K_q_truth", "D_q": "D_q_truth"}  # dataset name -> Trial field


def _float_array(value: object, shape: tuple[int, ...], what: str) -> np.ndarray:
    """``value`` as a finite float64 array of ``shape``; ValueError otherwise."""
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != shape:
        raise ValueError(f"{what} must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{what} must be finite")
    return arr


def _samples(value: object, n: int | None, what: str, tail: tuple[int, ...] = (2,)) -> np.ndarray:
    """``value`` as a finite float64 array of shape ``(n, *tail)`` (any ``n`` if None)."""
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim != 1 + len(tail) or arr.shape[1:] != tail:
        shape = ", ".join(["N", *map(str, tail)])
        raise ValueError(f"{what} must have shape ({shape}), got {arr.shape}")
    if n is not None and arr.shape[0] != n:
        raise ValueError(f"{what} has {arr.shape[0]} samples but x has {n}")
    bad = np.flatnonzero(~np.isfinite(arr.reshape(arr.shape[0], -1)).all(axis=1))
    if bad.size:
        raise ValueError(f"{what} has a non-finite value at sample {bad[0]}")
    return arr


def check_trial(trial: Trial) -> None:
    """Cheap consistency checks of a trial before it is written; ValueError if bad."""
    if trial.task not in TASKS:
        raise ValueError(f"trial task must be one of {TASKS}, got {trial.task!r}")
    if not 0 <= int(trial.index) <= 9999:
        raise ValueError(f"trial index must be in 0..9999, got {trial.index}")
    name = trial.name
    if trial.mode not in MODES:
        raise ValueError(f"{name}: mode must be one of {MODES}, got {trial.mode!r}")
    n = _samples(trial.x, None, f"{name}: x").shape[0]
    for key in SAMPLE_DATASETS[1:]:
        _samples(getattr(trial, key), n, f"{name}: {key}")
    for key in TRUTH_DATASETS.values():
        if getattr(trial, key) is not None:
            _samples(getattr(trial, key), n, f"{name}: {key}", tail=(2, 2))
    if trial.perturbed and not 0 <= trial.onset < n:
        raise ValueError(f"{name}: perturbed trial needs 0 <= onset < {n}, got {trial.onset}")
    if not trial.perturbed and trial.onset != -1:
        raise ValueError(f"{name}: unperturbed trial needs onset -1, got {trial.onset}")
    if trial.task == "static" and trial.posture is None:
        raise ValueError(f"{name}: static trial needs a posture")
    if trial.posture is not None:
        _float_array(trial.posture, (2,), f"{name}: posture")


def _write_trial_group(group: h5py.Group, trial: Trial) -> None:
    """Write datasets and attributes of ``trial`` into the (empty) ``group``."""
    for key in SAMPLE_DATASETS:
        _create_checked(
            group,
            key,
            np.asarray(getattr(trial, key), dtype=np.float64),
            compress=True,
            step=TRIAL_STEPS.get(key),
        )
    attrs = group.attrs
    attrs["perturbed"] = np.bool_(trial.perturbed)
    attrs["onset"] = np.int64(trial.onset)
    attrs["angle"] = np.float64(trial.angle)
    attrs["mode"] = str(trial.mode)
    attrs["block"] = np.int64(trial.block)
    if trial.posture is not None:
        attrs["posture"] = np.asarray(trial.posture, dtype=np.float64)
    if trial.aborted:
        attrs["aborted"] = np.bool_(True)
    if trial.abort_reason:
        attrs["abort_reason"] = str(trial.abort_reason)
    if trial.design_index is not None:
        attrs["design_index"] = np.int64(trial.design_index)
    if trial.twin is not None:
        attrs["twin"] = np.int64(trial.twin)
    truth = {key: getattr(trial, field) for key, field in TRUTH_DATASETS.items()}
    truth = {key: value for key, value in truth.items() if value is not None}
    if truth:
        truth_group = group.create_group("truth")
        for key, value in truth.items():
            # float32, uncompressed: the truth of a muscle model changes every sample, so
            # gzip gains little and would cost the writer's CPU next to the control loop
            _create_checked(truth_group, key, np.asarray(value, dtype=np.float32))


def _create_checked(
    group: h5py.Group, key: str, data: np.ndarray, compress: bool = False, step: float | None = None
) -> None:
    """A dataset with two checksums: Fletcher32 per chunk, CRC-32 of the whole in an attribute.

    The filter names a damaged chunk; the attribute (in the object header,
    itself checksummed) also catches damage to the chunk index, which moves
    intact chunks. ``compress`` adds :data:`~hapticlab.session.model.COMPRESSION`
    (the checksum then covers the compressed chunk). ``step`` rounds the values to its
    multiples first (:func:`~hapticlab.session.quantise.quantise`) and is stored with them.
    """
    data = np.ascontiguousarray(data if step is None else quantise(data, step))
    filters = COMPRESSION if compress and data.size else {}
    ds = group.create_dataset(key, data=data, fletcher32=True, **filters)
    if step is not None:
        ds.attrs[STEP_ATTR] = np.float64(step)
    ds.attrs[CRC_ATTR] = np.uint32(data_crc32(data))


def trial_bytes(trial: Trial) -> int:
    """Bytes a trial takes on disk, about (its arrays, float64 samples, float32 truth)."""
    n = int(np.asarray(trial.x).shape[0])
    truth = sum(getattr(trial, key) is not None for key in TRUTH_DATASETS.values())
    return n * (len(SAMPLE_DATASETS) * 2 * 8 + truth * 4 * 4) + 64 * 1024


def write_trial(file: h5py.File, trial: Trial, path: str | None = None) -> str:
    """Write one trial into an open session file and flush it.

    The trial is checked, written into an anonymous group and linked under its
    name (``/<task>/trials/<index:04d>``) only once complete, so a crash while
    writing leaves no partial trial in the file.

    Parameters
    ----------
    file : h5py.File
        Session file open for writing (its metadata already written).
    trial : Trial
        Trial to write; its ``task`` and ``index`` give the group name.
    path : str, optional
        Name of the file for messages (default ``file.filename``; differs
        once a file written beside its target was renamed).

    Returns
    -------
    str
        HDF5 path of the written trial group, e.g. ``/dynamic/trials/0007``.

    Raises
    ------
    ValueError
        If the trial is inconsistent (shapes, sample counts, task, mode,
        onset, posture) or a trial of that name was already written.
    SessionDiskFull
        If the disk has no room for the trial (checked before anything is
        written) or HDF5 fails for lack of space.
    """
    path = path or file.filename
    check_trial(trial)
    name = trial.name
    if name in file:
        raise ValueError(f"{path}: trial {name} already written")
    check_free_space(path, trial_bytes(trial))

    def write() -> None:
        group = file.create_group(None)
        _write_trial_group(group, trial)
        file.require_group(f"/{trial.task}/trials")[f"{trial.index:04d}"] = group
        file.flush()

    guard_write(path, write)
    return name


class SessionWriter:
    """Write a session file trial by trial.

    The file is created and the session metadata (root, ``/apparatus``,
    ``/participant`` and, if given, ``/truth``) are written at construction.
    Use as a context manager, or call :meth:`close`.

    Parameters
    ----------
    path : str or os.PathLike
        File to create.
    sample_rate_hz : float
        Sample rate of all trial records in Hz.
    participant_id : str
    apparatus : Apparatus
        Admittance and handle parameters (kg, N s/m, kg).
    arm : ArmGeometry
        Arm segment lengths (m) and shoulder position in the apparatus frame (m).
    pi_truth : (3,) array, optional
        Simulation only: base inertial parameters in kg m^2.
    created : str, optional
        ISO 8601 creation time; defaults to now in UTC.
    overwrite : bool
        Replace an existing file instead of raising FileExistsError: the
        session is written to a temporary file in the same folder, renamed
        over ``path`` at :meth:`close` (atomically; an error before leaves
        ``path`` as it was).

    Raises
    ------
    FileExistsError
        If ``path`` exists and ``overwrite`` is False (the file is created
        exclusively, so two writers cannot both take a name).
    SessionLocked
        If another writer holds ``path`` (e.g. a run recording into it).

    Examples
    --------
    >>> with SessionWriter(path, sample_rate_hz=1000.0, participant_id="P01",
    ...                    apparatus=apparatus, arm=arm) as writer:  # doctest: +SKIP
    ...     for trial in trials:
    ...         writer.add_trial(trial)
    """

    def __init__(
        self,
        path: str | os.PathLike,
        *,
        sample_rate_hz: float,
        participant_id: str,
        apparatus: Apparatus,
        arm: ArmGeometry,
        pi_truth: np.ndarray | None = None,
        created: str | None = None,
        overwrite: bool = False,
    ) -> None:
        self.path = os.fspath(path)
        attrs = root_attrs(sample_rate_hz, participant_id, created)
        groups = metadata_groups(apparatus, arm, pi_truth)
        if not overwrite and os.path.lexists(self.path):
            raise FileExistsError(f"{self.path}: file exists (pass overwrite=True to replace it)")
        self._lock = FileLock(self.path)
        self._tmp = temporary_sibling(self.path) if overwrite else None
        try:
            self._file = create_exclusive(self._tmp or self.path)
            self._identity = FileIdentity(self._tmp or self.path)
            self._file.attrs.update(attrs)
            for group_name, group_attrs in groups.items():
                self._file.create_group(group_name).attrs.update(group_attrs)
            guard_write(self.path, self._file.flush)
        except BaseException:
            self._abandon()
            raise

    def add_trial(self, trial: Trial) -> str:
        """Write one trial and flush the file.

        The trial is written into an anonymous group that is linked under its
        name (``/<task>/trials/<index:04d>``) only once complete, so a crash
        while writing leaves no partial trial in the file.

        Parameters
        ----------
        trial : Trial
            Trial to write; its ``task`` and ``index`` give the group name.

        Returns
        -------
        str
            HDF5 path of the written trial group, e.g. ``/dynamic/trials/0007``.

        Raises
        ------
        ValueError
            If the trial is inconsistent (shapes, sample counts, task, mode,
            onset, posture) or a trial of that name was already written.
        """
        if not self._file:
            raise ValueError(f"{self.path}: writer is closed")
        self._identity.check()
        return write_trial(self._file, trial)

    def close(self) -> None:
        """Close the file and, with ``overwrite``, rename it over the target (idempotent)."""
        try:
            if self._file:
                self._file.close()
                if self._tmp is not None:
                    self._identity.check()
                    os.replace(self._tmp, self.path)
                    self._tmp = None
        finally:
            self._abandon()

    def _abandon(self) -> None:
        """Close the file, delete an unrenamed temporary file, release the lock."""
        file = getattr(self, "_file", None)
        if file:
            file.close()
        if self._tmp is not None and os.path.exists(self._tmp):
            os.unlink(self._tmp)
        self._tmp = None
        self._lock.release()

    def __enter__(self) -> SessionWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if exc_type is None:
            self.close()
        else:  # an overwrite that failed leaves the old file as it was
            self._abandon()


def root_attrs(sample_rate_hz: float, participant_id: str, created: str | None) -> dict:
    """Root attributes of a session file."""
    rate = float(sample_rate_hz)
    if not (np.isfinite(rate) and rate > 0):
        raise ValueError(f"sample_rate_hz must be positive and finite, got {sample_rate_hz}")
    if created is None:
        created = datetime.now(timezone.utc).isoformat(timespec="seconds")
    return {
        "format": FORMAT_NAME,
        "format_version": np.int64(FORMAT_VERSION),
        "sample_rate_hz": np.float64(rate),
        "participant": str(participant_id),
        "created": str(created),
    }


def metadata_groups(
    apparatus: Apparatus, arm: ArmGeometry, pi_truth: np.ndarray | None
) -> dict[str, dict]:
    """Attributes of the ``/apparatus``, ``/participant`` and optional ``/truth`` groups."""
    groups = {
        "apparatus": {
            key: _float_array(getattr(apparatus, key), (2, 2), f"apparatus.{key}")
            for key in ("M_adm", "D_adm", "M_handle")
        }
        | {"force_delay_s": _float_array(apparatus.force_delay_s, (), "force_delay_s")[()]},
        "participant": {
            "l1": _float_array(arm.l1, (), "arm.l1")[()],
            "l2": _float_array(arm.l2, (), "arm.l2")[()],
            "shoulder": _float_array(arm.shoulder, (2,), "arm.shoulder"),
        },
    }
    if pi_truth is not None:
        groups["truth"] = {"pi": _float_array(pi_truth, (3,), "pi_truth")}
    return groups


def write_session(path: str | os.PathLike, session: Session, overwrite: bool = False) -> None:
    """Write a whole session to ``path``.

    Parameters
    ----------
    path : str or os.PathLike
        File to create.
    session : Session
        Session to write; static trials first, then dynamic ones.
    overwrite : bool
        Replace an existing file instead of raising FileExistsError.

    Raises
    ------
    ValueError
        If a trial is inconsistent, listed under the wrong task, or its
        ``twin`` names no trial of the same task. Nothing is written then.
    """
    for task in TASKS:
        trials = getattr(session, task)
        indices = {t.index for t in trials}
        for trial in trials:
            if trial.task != task:
                raise ValueError(f"trial {trial.name} is listed under session.{task}")
            check_trial(trial)
            if trial.twin is not None and trial.twin not in indices:
                raise ValueError(f"{trial.name}: twin {trial.twin} is not a {task} trial")
    with SessionWriter(
        path,
        sample_rate_hz=session.sample_rate_hz,
        participant_id=session.participant_id,
        apparatus=session.apparatus,
        arm=session.arm,
        pi_truth=session.pi_truth,
        created=session.created or None,
        overwrite=overwrite,
    ) as writer:
        for trial in [*session.static, *session.dynamic]:
            writer.add_trial(trial)
