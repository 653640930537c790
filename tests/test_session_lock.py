"""Session files nothing can silently damage: exclusive creation, locks, lost files, full disks."""

from __future__ import annotations

import contextlib
import errno
import os
import subprocess
import sys
import textwrap
import uuid
from collections import namedtuple
from pathlib import Path

import h5py
import numpy as np
import pytest
from test_recording import create, make_trial
from test_session_io import make_session

from hapticlab.session import SessionWriter, read_session, write_session
from hapticlab.session import safety as safety_module
from hapticlab.session.errors import SessionDiskFull, SessionFileLost, SessionLocked
from hapticlab.session.recorder import Channel, RecorderError
from hapticlab.session.recording import SessionRecording

ROOT = Path(__file__).resolve().parents[1]


def _writer(path, **kwargs) -> SessionWriter:
    s = make_session()
    return SessionWriter(
        path,
        sample_rate_hz=s.sample_rate_hz,
        participant_id=s.participant_id,
        apparatus=s.apparatus,
        arm=s.arm,
        **kwargs,
    )


# --- exclusive creation and atomic overwrite ----------------------------------------------


def test_new_files_are_created_exclusively(tmp_path):
    path = tmp_path / "s.h5"
    path.write_bytes(b"precious")
    with pytest.raises(FileExistsError, match="exists"):
        _writer(path)
    with pytest.raises(FileExistsError, match="exists"):
        create(path)
    assert path.read_bytes() == b"precious"
    with pytest.raises(FileExistsError):  # the HDF5 create itself is O_EXCL
        safety_module.create_exclusive(path)


def test_unique_name_takes_a_suffix_on_collision(tmp_path):
    path = tmp_path / "P01_test.h5"
    first = create(path, unique=True)
    second = create(path, unique=True)  # the first still holds its file and lock
    try:
        assert first.path == str(path)
        assert second.path == str(tmp_path / "P01_test_1.h5")
    finally:
        first.close()
        second.close()
    third = create(path, unique=True)
    third.close()
    assert third.path == str(tmp_path / "P01_test_2.h5")


def test_overwrite_is_atomic_and_a_failed_one_keeps_the_old_file(tmp_path):
    path = tmp_path / "s.h5"
    write_session(path, make_session())
    before = path.read_bytes()
    with pytest.raises(RuntimeError, match="boom"), _writer(path, overwrite=True) as writer:
        writer.add_trial(make_session().static[0])
        assert path.read_bytes() == before  # written beside, not in place
        raise RuntimeError("boom")
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.h5"]  # no temp or lock file
    session = make_session()
    session.participant_id = "P99"
    write_session(path, session, overwrite=True)
    assert read_session(path).participant_id == "P99"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.h5"]


# --- the advisory lock ----------------------------------------------------------------------


def test_overwrite_and_resume_refuse_a_file_a_run_holds(tmp_path):
    path = tmp_path / "live.h5"
    rec = create(path)
    rec.add_trial(make_trial(rec, 0))
    size = path.stat().st_size
    with pytest.raises(
        SessionLocked, match=rf"live\.h5: locked by another writer \(pid {os.getpid()}\)"
    ):
        write_session(path, make_session(), overwrite=True)
    with pytest.raises(SessionLocked):
        SessionRecording.resume(path)
    assert path.stat().st_size == size
    rec.add_trial(make_trial(rec, 1))  # the run goes on
    rec.close()
    assert not (tmp_path / "live.h5.lock").exists()
    assert len(read_session(path).static) == 2
    SessionRecording.resume(path).close()  # free again


def test_a_second_process_cannot_overwrite_a_live_session(tmp_path):
    path = tmp_path / "live.h5"
    rec = create(path)
    rec.add_trial(make_trial(rec, 0))
    code = textwrap.dedent(
        f"""
        import sys
        sys.path.insert(0, {str(ROOT / "tests")!r})
        from test_session_io import make_session
        from hapticlab.session import write_session
        from hapticlab.session.errors import SessionLocked
        try:
            write_session({str(path)!r}, make_session(), overwrite=True)
        except SessionLocked as exc:
            print(exc)
            sys.exit(3)
        """
    )
    done = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 3, done.stderr
    assert f"pid {os.getpid()}" in done.stdout
    rec.add_trial(make_trial(rec, 1))
    rec.close()
    assert len(read_session(path).static) == 2


def test_a_stale_lock_file_does_not_block(tmp_path):
    path = tmp_path / "s.h5"
    (tmp_path / "s.h5.lock").write_text("999999\n")  # left by a killed run: no flock held
    write_session(path, make_session())
    assert read_session(path).static


# --- the file deleted or replaced during the run -------------------------------------------


@pytest.mark.parametrize("how", ["deleted", "replaced"])
def test_recording_notices_its_file_is_lost(tmp_path, how):
    path = tmp_path / "s.h5"
    rec = create(path)
    rec.add_trial(make_trial(rec, 0))
    if how == "deleted":
        path.unlink()
    else:
        other = tmp_path / "other.h5"
        other.write_bytes(b"x")
        os.replace(other, path)
    with pytest.raises(SessionFileLost, match=how):
        rec.add_trial(make_trial(rec, 1))
    with pytest.raises(SessionFileLost):
        rec.set_status("completed")
    rec.close()  # no error: the loss was reported already


# --- a full disk ----------------------------------------------------------------------------


def test_free_space_check_stops_before_a_trial_is_written(tmp_path, monkeypatch):
    path = tmp_path / "s.h5"
    rec = create(path)
    rec.add_trial(make_trial(rec, 0))
    real = os.statvfs
    Fake = namedtuple("Fake", "f_bavail f_frsize")
    monkeypatch.setattr(safety_module.os, "statvfs", lambda p: Fake(10, 4096))
    with pytest.raises(SessionDiskFull, match=r"s\.h5: disk full"):
        rec.add_trial(make_trial(rec, 1))
    monkeypatch.setattr(safety_module.os, "statvfs", real)
    rec.set_status("disk full")
    rec.close()
    assert len(read_session(path).static) == 1
    resumed = SessionRecording.resume(path)
    assert resumed.completed == {0} and resumed.previous_status[0] == "disk full"
    resumed.add_trial(make_trial(resumed, 1))
    resumed.close()


def test_enospc_from_hdf5_becomes_disk_full_and_the_file_stays_readable(tmp_path, monkeypatch):
    path = tmp_path / "s.h5"
    rec = create(path)
    rec.add_trial(make_trial(rec, 0))

    def full(self):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(h5py.File, "flush", full)
    with pytest.raises(SessionDiskFull, match="disk full") as info:
        rec.add_trial(make_trial(rec, 1))
    assert isinstance(info.value.__cause__, OSError)
    with pytest.raises(SessionDiskFull):  # nothing more is written
        rec.flush_events()
    monkeypatch.undo()
    rec.close()  # no error: reported already
    session = read_session(path)
    assert [t.design_index for t in session.static][:1] == [0]
    SessionRecording.resume(path).close()


@pytest.fixture
def small_tmpfs():
    """A 3 MB tmpfs, if this process may mount one (else the test is skipped)."""
    mount = Path(f"/tmp/hapticlab-tmpfs-{uuid.uuid4().hex[:8]}")
    mount.mkdir()
    done = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=3m", "tmpfs", str(mount)], capture_output=True
    )
    if done.returncode != 0:
        mount.rmdir()
        pytest.skip("cannot mount a tmpfs here")
    try:
        yield mount
    finally:
        subprocess.run(["umount", str(mount)], check=False)
        mount.rmdir()


def test_full_tmpfs_stops_cleanly_and_stays_resumable(small_tmpfs):
    path = small_tmpfs / "s.h5"
    rec = create(path)
    rec.add_trial(make_trial(rec, 0))
    recorder = rec.raw_recorder("samples", [Channel("t"), Channel("x", (2,))], chunk_samples=4096)
    stopped = None
    rng = np.random.default_rng(0)
    try:
        # random positions, which compression cannot shrink: about 100 KB a chunk, so
        # the 3 MB fill within ~30 chunks
        for i in range(2000):
            x = rng.random((4096, 2))
            try:
                for j in range(4096):
                    recorder.write((float(i), x[j]))
                recorder.flush(wait=True)
            except RecorderError as exc:
                stopped = exc
                break
        assert stopped is not None and isinstance(stopped.__cause__, SessionDiskFull)
        with pytest.raises(SessionDiskFull, match="disk full"):
            rec.close()
    finally:
        if stopped is None:  # let the fixture unmount the tmpfs
            with contextlib.suppress(Exception):
                rec.close()
    session = read_session(path)
    assert len(session.static) == 1 and session.warnings == []
    with h5py.File(path, "r") as f:
        assert f.attrs["run_status"] == "disk full"
        t = f["raw/segment_00/samples/t"][()]  # readable up to its last complete chunk
    assert t.size > 0 and t.size % 4096 == 0
    assert np.all(np.diff(t[::4096]) == 1.0)


def test_cli_simulate_overwrite_refuses_a_live_session(tmp_path, capsys):
    from hapticlab.cli import main

    path = tmp_path / "live.h5"
    rec = create(path)
    rec.add_trial(make_trial(rec, 0))
    size = path.stat().st_size
    assert main(["simulate", str(path), "--overwrite", "--t-mov", "1.0"]) == 2
    err = capsys.readouterr().err.strip()
    assert "locked by another writer" in err and "\n" not in err
    assert path.stat().st_size == size
    rec.close()
    assert len(read_session(path).static) == 1


def test_cli_resume_of_a_locked_file_is_one_line(tmp_path, capsys):
    from hapticlab.cli import main

    path = tmp_path / "live.h5"
    rec = create(path)
    try:
        assert main(["run", "--resume", str(path), "--yes"]) == 2
    finally:
        rec.close()
    err = capsys.readouterr().err.strip()
    assert "locked by another writer" in err and "\n" not in err


def test_recording_overwrite_replaces_the_file_atomically(tmp_path):
    path = tmp_path / "s.h5"
    path.write_bytes(b"old")
    rec = create(path, overwrite=True)
    assert rec.path == str(path) and h5py.is_hdf5(path)  # renamed in place at once
    rec.add_trial(make_trial(rec, 0))
    rec.close()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.h5"]
    assert len(read_session(path).static) == 1


def test_a_path_under_a_file_is_one_clear_error(tmp_path):
    from hapticlab.session.errors import SessionOutputError

    (tmp_path / "afile").write_text("x")
    with pytest.raises(SessionOutputError, match=r"afile/s\.h5: cannot create its lock file"):
        write_session(tmp_path / "afile" / "s.h5", make_session())
