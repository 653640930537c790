"""File safety of session writers: advisory locks, exclusive creation, lost files, full disks.

Every writer of a session file holds an advisory lock (``fcntl.flock``) on a
sidecar file ``FILE.h5.lock`` for as long as it writes (see
``docs/data-format.md``). The lock file holds the writer's pid so a refused
writer can name it. The lock is on a sidecar, not on the HDF5 file itself,
because HDF5 takes its own ``flock`` on the file it opens, which would
conflict with ours within one process.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TypeVar

import h5py

from .errors import (
    SessionDiskFull,
    SessionFileLost,
    SessionLocked,
    SessionOutputError,
    SessionWriteError,
)

T = TypeVar("T")

LOCK_SUFFIX = ".lock"
MIN_FREE_BYTES = 1 << 20
"""Free space kept in reserve beyond what a write needs, bytes (HDF5 metadata, events)."""

LIBVER = ("v108", "v108")
"""HDF5 format of new files: version-2 object headers (they carry a checksum), and no
file-consistency flags (format v110 would make a killed run's file unopenable without h5clear)."""


def lock_path(path: str | os.PathLike) -> str:
    """Path of the sidecar lock file of session file ``path``."""
    return os.fspath(path) + LOCK_SUFFIX


def _holder(lock_file: str) -> str:
    try:
        pid = Path(lock_file).read_text().strip()
    except OSError:
        return ""
    return f" (pid {pid})" if pid.isdigit() else ""


class FileLock:
    """Exclusive advisory lock on ``FILE.h5.lock``, held until :meth:`release`.

    Parameters
    ----------
    path : str or os.PathLike
        The session file to lock (the sidecar is ``path + ".lock"``).

    Raises
    ------
    SessionLocked
        If another process (or another writer in this one) holds the lock.
    SessionOutputError
        If the lock file cannot be created (e.g. the folder is not writable).
    """

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = os.fspath(path)
        self.lock_file = lock_path(self.path)
        self._fd: int | None = None
        for _ in range(10):  # the lock file may be unlinked by its holder while we open it
            try:
                fd = os.open(self.lock_file, os.O_RDWR | os.O_CREAT, 0o644)
            except OSError as exc:
                raise SessionOutputError(
                    self.path, f"cannot create its lock file ({exc.strerror})"
                ) from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as exc:
                os.close(fd)
                if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                    raise SessionLocked(
                        self.path,
                        f"locked by another writer{_holder(self.lock_file)}; "
                        "is a run still writing it?",
                    ) from None
                raise SessionWriteError(self.path, f"cannot lock ({exc.strerror})") from None
            try:
                same = os.fstat(fd).st_ino == os.stat(self.lock_file).st_ino
            except FileNotFoundError:
                same = False
            if same:
                os.ftruncate(fd, 0)
                os.write(fd, f"{os.getpid()}\n".encode())
                self._fd = fd
                return
            os.close(fd)
        raise SessionLocked(self.path, "lock file keeps changing; another writer is busy with it")

    @property
    def held(self) -> bool:
        return self._fd is not None

    def release(self) -> None:
        """Remove the lock file and release the lock (idempotent)."""
        if self._fd is None:
            return
        with contextlib.suppress(OSError):
            os.unlink(self.lock_file)
        os.close(self._fd)
        self._fd = None


def lock_holder(path: str | os.PathLike) -> str | None:
    """``"pid N"`` (or ``"another writer"``) if a writer holds ``path``'s lock, else None.

    Only tests the lock (a shared lock taken and dropped at once); creates nothing.
    """
    try:
        fd = os.open(lock_path(path), os.O_RDONLY)
    except OSError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except OSError:
        return _holder(lock_path(path)).strip(" ()") or "another writer"
    else:
        fcntl.flock(fd, fcntl.LOCK_UN)
        return None
    finally:
        os.close(fd)


def check_unlocked(path: str | os.PathLike) -> None:
    """Raise :class:`SessionLocked` if a writer holds ``path``'s lock (does not keep it)."""
    if os.path.exists(lock_path(path)):
        FileLock(path).release()


class FileIdentity:
    """Device and inode of a file, to notice it was deleted or replaced."""

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = os.fspath(path)
        st = os.stat(self.path)
        self.key = (st.st_dev, st.st_ino)

    def check(self) -> None:
        """Raise :class:`SessionFileLost` if the path is gone or names another file."""
        try:
            st = os.stat(self.path)
        except FileNotFoundError:
            raise SessionFileLost(
                self.path, "the session file was deleted while it was being written"
            ) from None
        except OSError as exc:
            raise SessionFileLost(
                self.path, f"the session file cannot be reached ({exc.strerror})"
            ) from None
        if (st.st_dev, st.st_ino) != self.key:
            raise SessionFileLost(
                self.path,
                "the session file was replaced by another file while it was being written",
            )


def is_disk_full(exc: BaseException) -> bool:
    """Whether ``exc`` (an OSError, possibly from h5py) says the disk is full."""
    if isinstance(exc, SessionDiskFull):
        return True
    if not isinstance(exc, OSError):
        return False
    if exc.errno in (errno.ENOSPC, errno.EDQUOT):
        return True
    text = str(exc).lower()
    return "no space left" in text or "disk quota" in text or "errno = 28" in text


def check_free_space(path: str | os.PathLike, needed_bytes: int) -> None:
    """Raise :class:`SessionDiskFull` unless the file system of ``path`` has room.

    ``needed_bytes`` plus :data:`MIN_FREE_BYTES` must be free, so that a write
    never fails half-way and the file's metadata can still be flushed.
    """
    folder = os.path.dirname(os.path.abspath(os.fspath(path)))
    try:
        st = os.statvfs(folder)
    except OSError:
        return
    free = st.f_bavail * st.f_frsize
    if free < needed_bytes + MIN_FREE_BYTES:
        raise SessionDiskFull(
            os.fspath(path),
            f"disk full: {free / 1e6:.1f} MB free, the next write needs "
            f"{(needed_bytes + MIN_FREE_BYTES) / 1e6:.1f} MB; every earlier trial is kept",
        )


def guard_write(path: str, action: Callable[[], T]) -> T:
    """Run ``action``; an out-of-space OSError becomes :class:`SessionDiskFull`."""
    try:
        return action()
    except SessionWriteError:
        raise
    except OSError as exc:
        if is_disk_full(exc):
            raise SessionDiskFull(
                path, "disk full: the write failed; every earlier trial is kept"
            ) from exc
        raise


def create_exclusive(path: str | os.PathLike) -> h5py.File:
    """Create a new HDF5 file at ``path``, failing if anything exists there.

    HDF5's exclusive mode opens with ``O_CREAT | O_EXCL``, so two writers
    cannot both create the same name.

    Raises
    ------
    FileExistsError
        If ``path`` exists.
    """
    path = os.fspath(path)
    if os.path.lexists(path):
        raise FileExistsError(errno.EEXIST, "file exists (pass overwrite=True to replace it)", path)
    try:
        return h5py.File(path, "x", libver=LIBVER)
    except FileExistsError:
        raise
    except OSError as exc:
        if os.path.lexists(path) and "exist" in str(exc).lower():
            raise FileExistsError(errno.EEXIST, "file exists", path) from None
        if is_disk_full(exc):
            raise SessionDiskFull(path, "disk full: cannot create the session file") from exc
        raise


def temporary_sibling(path: str | os.PathLike) -> str:
    """A fresh, not yet existing name in the folder of ``path`` for a write-then-rename."""
    path = os.fspath(path)
    folder, name = os.path.split(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix=f".{name}.", suffix=".tmp", dir=folder)
    os.close(fd)
    os.unlink(tmp)
    return tmp


def unique_path(path: str | os.PathLike) -> Iterator[str]:
    """``path``, then ``stem_1.h5``, ``stem_2.h5``, ... (names to try on collision)."""
    p = Path(path)
    yield os.fspath(p)
    for i in range(1, 1000):
        yield os.fspath(p.with_name(f"{p.stem}_{i}{p.suffix}"))
