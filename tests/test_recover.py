"""Damaged session files: one-line errors with advice, and `hapticlab recover`."""

from __future__ import annotations

import os
from pathlib import Path

import h5py
import numpy as np
import pytest
from test_recording import create, make_trial

from hapticlab.cli import main
from hapticlab.session import SessionFormatError, read_session
from hapticlab.session.recorder import Channel
from hapticlab.session.recording import SessionRecording
from hapticlab.session.recover import recover_session


def _recorded(path: Path, *, close: bool = True) -> SessionRecording:
    """A recording with static trials 0-3 and dynamic trial 4, a raw stream and events."""
    rec = create(path)
    recorder = rec.raw_recorder("samples", [Channel("t")], chunk_samples=64)
    for i in range(200):
        recorder.write((i * 1e-3,))
    recorder.close()
    rec.log_event(0.5, "idle", "trial", "start")
    for row in range(5):
        rec.add_trial(make_trial(rec, row))
    if close:
        rec.set_status("completed")
        rec.close()
    return rec


def _flip_in(path: Path, dataset: str) -> None:
    """Flip one bit in the middle of the stored data of ``dataset``."""
    with h5py.File(path, "r") as f:
        info = f[dataset].id.get_chunk_info(0)
    with open(path, "r+b") as fh:
        fh.seek(info.byte_offset + info.size // 2)
        byte = fh.read(1)[0]
        fh.seek(info.byte_offset + info.size // 2)
        fh.write(bytes([byte ^ 0x04]))


def test_flipped_sample_bit_is_a_checksum_mismatch_naming_trial_and_dataset(tmp_path):
    path = tmp_path / "s.h5"
    _recorded(path)
    _flip_in(path, "static/trials/0002/f_sensor")
    with pytest.raises(SessionFormatError) as info:
        read_session(path)
    message = str(info.value)
    assert "trial /static/trials/0002, dataset 'f_sensor'" in message
    assert "checksum mismatch: the data was changed after writing" in message
    assert f"hapticlab recover {path}" in message
    assert "\n" not in message


def test_recover_keeps_every_intact_trial_and_the_new_file_resumes(tmp_path, capsys):
    path = tmp_path / "s.h5"
    _recorded(path)
    before = read_session(path)
    _flip_in(path, "static/trials/0001/x")
    original = path.read_bytes()
    out = tmp_path / "new.h5"
    assert main(["recover", str(path), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "recovered 4 trial(s)" in printed and "lost /static/trials/0001" in printed
    assert path.read_bytes() == original  # the original is only read
    session = read_session(out)
    kept = [t.design_index for t in session.static]
    assert kept == [0, 2, 3] and [t.index for t in session.static] == [0, 1, 2]
    np.testing.assert_array_equal(session.static[1].x, before.static[2].x)
    assert [t.design_index for t in session.dynamic] == [4]
    with h5py.File(out, "r") as f:
        assert f["static/trials/0001"].attrs["recovered_from"] == "/static/trials/0002"
        assert f["raw/segment_00/samples/t"].shape == (200,)
        assert f["raw/segment_00/samples/t"].fletcher32
        assert f.attrs["run_status"] == "recovered"
    resumed = SessionRecording.resume(out)
    assert resumed.completed == {0, 2, 3, 4} and resumed.next_index("static") == 3
    assert resumed.segment == 1
    resumed.add_trial(make_trial(resumed, 1))  # the lost trial can be redone
    resumed.close()
    assert [t.design_index for t in read_session(out).static] == [0, 2, 3, 1]


def test_truncated_file_read_resume_and_recover(tmp_path, capsys):
    path = tmp_path / "s.h5"
    _recorded(path)
    os.truncate(path, path.stat().st_size - 200)  # an interrupted copy
    for action in (lambda: read_session(path), lambda: SessionRecording.resume(path)):
        with pytest.raises(SessionFormatError) as info:
            action()
        message = str(info.value)
        assert "truncated" in message and "hapticlab recover" in message
        assert "another process" not in message and "\n" not in message
    assert main(["analyze", str(path)]) == 2
    assert "hapticlab recover" in capsys.readouterr().err
    report = recover_session(path)
    assert Path(report.out).name == "s_recovered.h5"
    session = read_session(report.out)
    assert len(session.static) == 4 and len(session.dynamic) == 1


def test_file_truncated_before_its_index_gives_one_line(tmp_path, capsys):
    path = tmp_path / "s.h5"
    _recorded(path)
    os.truncate(path, path.stat().st_size // 2)  # HDF5 writes group indices late
    assert main(["recover", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert "nothing can be recovered" in err and "\n" not in err
    assert not (tmp_path / "s_recovered.h5").exists()


def test_recover_refuses_to_overwrite_and_reports_unrecoverable_files(tmp_path, capsys):
    path = tmp_path / "s.h5"
    _recorded(path)
    existing = tmp_path / "taken.h5"
    existing.write_bytes(b"keep")
    assert main(["recover", str(path), "--out", str(existing)]) == 2
    assert existing.read_bytes() == b"keep"
    junk = tmp_path / "junk.h5"
    junk.write_bytes(b"not hdf5 at all")
    assert main(["recover", str(junk)]) == 2
    err = capsys.readouterr().err
    assert "junk.h5" in err and "Traceback" not in err


def test_running_status_gives_a_warning(tmp_path, capsys):
    path = tmp_path / "s.h5"
    rec = _recorded(path, close=False)
    live = read_session(path).warnings
    assert len(live) == 1 and f"pid {os.getpid()}" in live[0] and "still writing" in live[0]
    rec.close()  # status still "running", like a killed run
    session = read_session(path)
    assert len(session.warnings) == 1 and "still 'running'" in session.warnings[0]
    assert "killed" in session.warnings[0] and "--resume" in session.warnings[0]
    rec = SessionRecording.resume(path)
    rec.set_status("completed")
    rec.close()
    assert read_session(path).warnings == []


@pytest.mark.parametrize(
    "damage",
    [
        lambda f: (
            f.__delitem__("static/trials/0001")
            or f.__setitem__("static/trials/0001", h5py.SoftLink("/nowhere"))
        ),
        lambda f: (
            f.__delitem__("static/trials/0001")
            or f.__setitem__("static/trials/0001", h5py.ExternalLink("gone.h5", "/x"))
        ),
    ],
    ids=["soft", "external"],
)
def test_dangling_link_at_a_trial(tmp_path, damage):
    path = tmp_path / "s.h5"
    _recorded(path)
    with h5py.File(path, "a") as f:
        damage(f)
    with pytest.raises(SessionFormatError, match=r"trial /static/trials/0001: trial is a"):
        read_session(path)
    report = recover_session(path, tmp_path / "r.h5")
    assert [old for old, _ in report.kept][:2] == ["/static/trials/0000", "/static/trials/0002"]
    assert report.lost[0][0] == "/static/trials/0001"
