"""Checks before anything moves: the output folder and its disk; a resumed file's rig.

``hapticlab run`` calls :func:`check_output` after the protocol and the rig
are validated and before the devices come up, the arm is measured or the
operator is asked anything, so that an unwritable or full disk is a one-line
error and not a failure in the middle of a session. On ``--resume``,
:func:`read_stored` reads what the file says without opening a new segment
and :func:`check_resume_rig` refuses a rig that would mix sample rates,
devices or apparatus parameters in one file.
"""

from __future__ import annotations

import math
import os
import shutil
import tempfile
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from hapticlab.config import ConfigError, parse_yaml, validate
from hapticlab.rig import RigFile
from hapticlab.session.errors import SessionOutputError
from hapticlab.session.model import Apparatus, SessionFormatError
from hapticlab.session.reader import (
    ReadContext,
    as_bool,
    as_int,
    as_str,
    open_session_file,
    read_apparatus,
    read_root_attrs,
)
from hapticlab.session.recorder import Channel
from hapticlab.session.recording import TRIAL_LIST, read_table

MOVE_ALLOWANCE_S = 2.0
"""Time expected per trial for the moves in position mode (to a posture, back to the start), s."""

CAPTURE_BYTES_PER_SAMPLE = 8 * (1 + 2 + 2 + 2)
"""A trial record per sample: t, x (2), f_sensor (2), u_pert (2), float64."""

MOCAP_RATE_HZ = 100.0
"""The runner stores motion-capture frames at most at this rate."""

SAFETY_FACTOR = 1.25
"""Room asked for beyond the estimate: aborted attempts run again, HDF5 overhead."""

OVERHEAD_BYTES = 2 * 1024**2
"""Metadata, trial list, events and loop timing of a session, bytes."""


def channel_bytes(channels: Iterable[Channel]) -> int:
    """Bytes of one sample of ``channels`` (a raw stream's row)."""
    return sum(
        int(np.dtype(c.dtype).itemsize) * int(np.prod(c.shape, dtype=np.int64)) for c in channels
    )


def trial_seconds(spec, entry) -> float:
    """The expected duration of one trial (moves, waits, the movement, recording), s."""
    if entry.task == "static":
        st = spec.static
        return MOVE_ALLOWANCE_S + st.settle + float(entry.wait) + st.record_after
    dy = spec.dynamic
    return (
        MOVE_ALLOWANCE_S
        + float(entry.wait)
        + dy.movement_duration
        + dy.goal_hold
        + dy.record_after_goal
    )


def expected_bytes(
    spec,
    entries: Sequence,
    rate_hz: float,
    raw_channels: Sequence[Channel],
    mocap_channels: Sequence[Channel] | None = None,
) -> int:
    """The expected size of a session file of ``entries`` on a rig at ``rate_hz``, bytes.

    Every control cycle writes one row of ``raw_channels`` and, while a trial
    records, one trial sample; motion capture adds one row of
    ``mocap_channels`` per frame.
    """
    seconds = sum(trial_seconds(spec, e) for e in entries)
    per_second = rate_hz * (channel_bytes(raw_channels) + CAPTURE_BYTES_PER_SAMPLE)
    if mocap_channels:
        per_second += min(rate_hz, MOCAP_RATE_HZ) * channel_bytes(mocap_channels)
    return int(math.ceil(seconds * per_second)) + OVERHEAD_BYTES


def _megabytes(n: int) -> str:
    return f"{n / 1024**2:.1f} MB"


def check_folder(folder: str | Path) -> Path:
    """Create ``folder`` if needed and prove it takes a file (a temporary one, removed).

    Raises
    ------
    SessionOutputError
        The folder is a file, lies under a file, cannot be created or is not writable.
    """
    folder = Path(folder)
    for parent in (folder, *folder.parents):
        if parent.exists() and not parent.is_dir():
            what = "is a file, not a folder" if parent == folder else f"is under a file ({parent})"
            raise SessionOutputError(str(folder), f"{what}; give a folder with --out")
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".hapticlab-probe-", dir=folder)
        os.close(fd)
        os.remove(probe)
    except OSError as exc:
        reason = exc.strerror or str(exc)
        raise SessionOutputError(
            str(folder), f"cannot write a session file here ({reason}); give another --out"
        ) from None
    return folder


def check_space(folder: str | Path, needed: int) -> None:
    """Raise :class:`SessionOutputError` unless ``folder``'s disk has ``needed`` bytes free."""
    free = shutil.disk_usage(folder).free
    want = int(needed * SAFETY_FACTOR)
    if free < want:
        raise SessionOutputError(
            str(folder),
            f"disk full: {_megabytes(free)} free, the session needs about {_megabytes(want)}; "
            "free some space or give another --out",
        )


def check_output(folder: str | Path, needed: int) -> Path:
    """:func:`check_folder` then :func:`check_space`; returns the folder."""
    folder = check_folder(folder)
    check_space(folder, needed)
    return folder


# ---------------------------------------------------------------------------- resume
class RigMismatch(ValueError):
    """The rig given for a resume differs from the rig the session file was recorded on."""


@dataclass
class StoredSession:
    """What a session file says, read without writing to it (before a resume)."""

    path: str
    sample_rate_hz: float
    apparatus: Apparatus
    rig_text: str
    rig_file: str
    protocol_text: str
    protocol_file: str
    trial_list_table: dict
    completed: set[int]
    run_status: str


def read_stored(path: str | Path) -> StoredSession:
    """Read the metadata, the trial list and the completed entries of a session file.

    Raises
    ------
    SessionFormatError
        The file is missing, not HDF5 or not a recorded hapticlab session.
    """
    path = os.fspath(path)
    ctx = ReadContext(path)
    try:
        with open_session_file(path) as f:
            rate, _, _ = read_root_attrs(f, ctx)
            apparatus = read_apparatus(f, ctx)
            texts = {}
            for name in ("rig", "protocol"):
                group = f.get(name)
                if not isinstance(group, h5py.Group):
                    raise ctx.error(f"missing group '/{name}' (not a recorded session?)")
                texts[name] = (
                    as_str(group.attrs.get("text"), "text", ctx),
                    as_str(group.attrs.get("file"), "file", ctx),
                )
            if not isinstance(f.get(TRIAL_LIST), h5py.Group):
                raise ctx.error(f"no /{TRIAL_LIST} group: not a recorded session")
            table = read_table(f, path)
            completed: set[int] = set()
            for task in ("static", "dynamic"):
                trials = f.get(f"{task}/trials")
                for key in trials if isinstance(trials, h5py.Group) else ():
                    attrs = trials[key].attrs
                    if "design_index" not in attrs:
                        continue
                    if "aborted" in attrs and as_bool(attrs["aborted"], "aborted", ctx):
                        continue
                    completed.add(as_int(attrs["design_index"], "design_index", ctx))
            status = f.attrs.get("run_status", "")
            status = status.decode() if isinstance(status, bytes) else str(status)
    except OSError as exc:
        raise SessionFormatError(path, f"cannot be read ({exc})") from None
    return StoredSession(
        path,
        rate,
        apparatus,
        texts["rig"][0],
        texts["rig"][1],
        texts["protocol"][0],
        texts["protocol"][1],
        table,
        completed,
        status,
    )


def _devices(spec) -> dict:
    """The device set of a rig spec: name -> (kind, travel), and the apparatus roles."""
    app = spec.apparatus
    roles = {
        "apparatus.stages": list(app.stages),
        "apparatus.force_sensor": app.force_sensor,
        "apparatus.motion_capture": app.motion_capture,
    }
    devices = {n: (e.kind, e.travel) for n, e in spec.devices.items()}
    return {"devices": devices, **roles}


def _differs(a, b) -> bool:
    return not np.allclose(np.asarray(a, dtype=float), np.asarray(b, dtype=float), rtol=1e-9)


def check_resume_rig(stored: StoredSession, rig) -> None:
    """Refuse ``rig`` for a resume of ``stored`` unless rate, devices and apparatus match.

    Raises
    ------
    RigMismatch
        Naming the first field that differs, its value in the file and in the rig.
    """
    where = f"{stored.path}: cannot resume on rig {rig.path or rig.spec.rig!r}"
    M_adm, D_adm, M_handle = rig.spec.apparatus.matrices()
    pairs = [
        ("rate_hz", stored.sample_rate_hz, float(rig.spec.rate_hz)),
        ("apparatus.M_adm", stored.apparatus.M_adm, M_adm),
        ("apparatus.D_adm", stored.apparatus.D_adm, D_adm),
        ("apparatus.M_handle", stored.apparatus.M_handle, M_handle),
    ]
    if getattr(rig, "part", "all") != "host":
        # a loop process's force sensor is not built here: its options, which give the
        # delay, are compared with the other devices' entries below
        pairs.append(
            ("force delay (s)", stored.apparatus.force_delay_s, rig.force_sensor.group_delay_s)
        )
    for name, in_file, in_rig in pairs:
        if _differs(in_file, in_rig):
            raise RigMismatch(
                f"{where}: {name} is {_show(in_file)} in the file and {_show(in_rig)} in the rig"
            )
    try:
        source = parse_yaml(stored.rig_text, stored.rig_file)
        recorded = _devices(validate(RigFile, source.data, source))
    except ConfigError:
        return  # a rig text this version cannot read: rate and apparatus were checked
    given = _devices(rig.spec)
    for name, in_file in recorded.items():
        if in_file != given[name]:
            raise RigMismatch(
                f"{where}: {name} is {_show(in_file)} in the file and {_show(given[name])} "
                "in the rig"
            )


def _show(value) -> str:
    if isinstance(value, np.ndarray):
        flat = value.ravel() if value.shape != (2, 2) else np.diag(value)
        return "[" + ", ".join(f"{v:g}" for v in flat) + "]"
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)
