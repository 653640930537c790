"""Tests of the session file of a live run (hapticlab.session.recording)."""

from __future__ import annotations

import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import h5py
import numpy as np
import pytest

from hapticlab.session import Apparatus, SessionFormatError, Trial, read_session
from hapticlab.session.recorder import Channel
from hapticlab.session.recording import ParticipantInfo, SessionRecording

N = 40
RATE = 1000.0
PROTOCOL = "name: test protocol\nstatic:\n  repetitions: 1\n"
RIG = "stage:\n  backend: simulated\n"


def trial_list() -> dict[str, np.ndarray]:
    """4 static rows (design_index 0..3), then 3 dynamic rows (4..6)."""
    n_static, n_dynamic = 4, 3
    n = n_static + n_dynamic
    posture = np.full((n, 2), np.nan)
    posture[:n_static] = [[0.0, 0.4], [0.05, 0.4], [-0.05, 0.4], [0.0, 0.45]]
    return {
        "design_index": np.arange(n),
        "task": np.array(["static"] * n_static + ["dynamic"] * n_dynamic),
        "block": np.array([0, 0, 1, 1, 0, 0, 1]),
        "posture": posture,
        "perturbed": np.array([True, False, True, False, True, True, False]),
        "angle": np.array([0.5, np.nan, 1.5, np.nan, 2.0, 3.0, np.nan]),
        "wait": np.array([1.1, 1.2, 1.3, 1.4, 0.0, 0.0, 0.0]),
    }


def participant() -> ParticipantInfo:
    return ParticipantInfo(
        participant_id="P03",
        handedness="right",
        l1=0.31,
        l2=0.34,
        shoulder=np.array([0.0, -0.45]),
        l1_sd=0.004,
        l2_sd=0.005,
        source="motion capture",
    )


def apparatus() -> Apparatus:
    return Apparatus(
        M_adm=np.diag([5.0, 5.0]), D_adm=np.diag([2.0, 2.0]), M_handle=np.diag([0.4, 0.4])
    )


def create(path, **overrides) -> SessionRecording:
    kwargs = dict(
        sample_rate_hz=RATE,
        participant=participant(),
        apparatus=apparatus(),
        protocol_text=PROTOCOL,
        protocol_file="protocols/test.yaml",
        rig_text=RIG,
        rig_file="rigs/sim.yaml",
        seed=1234,
        trial_list_table=trial_list(),
        software_version="0.1.0",
    )
    kwargs.update(overrides)
    return SessionRecording.create(path, **kwargs)


def make_trial(rec: SessionRecording, row: int, **overrides) -> Trial:
    """The trial of ``row`` of :func:`trial_list`, at the next index of its task."""
    table = rec.trial_list_table
    task = table["task"][row]
    task = task.decode() if isinstance(task, bytes) else str(task)
    rng = np.random.default_rng(row)
    fields = dict(
        task=task,
        index=rec.next_index(task),
        x=rng.normal(scale=0.1, size=(N, 2)),
        f_sensor=rng.normal(size=(N, 2)),
        u_pert=np.zeros((N, 2)),
        perturbed=False,
        onset=-1,
        angle=float("nan"),
        mode="admittance",
        block=int(table["block"][row]),
        posture=table["posture"][row] if task == "static" else None,
        design_index=row,
    )
    fields.update(overrides)
    return Trial(**fields)


def test_create_round_trip(tmp_path):
    path = tmp_path / "run.h5"
    with create(path) as rec:
        assert rec.segment == 0
        assert rec.completed == set() and rec.attempts == {}
        assert rec.next_index("static") == rec.next_index("dynamic") == 0
    with SessionRecording.resume(path) as rec:
        table = rec.trial_list_table
        expected = trial_list()
        assert list(table) == list(expected)  # column order kept
        for key, values in expected.items():
            assert table[key].dtype.kind == values.dtype.kind, key
            np.testing.assert_array_equal(table[key], values)
        assert rec.seed == 1234
        assert rec.protocol_text == PROTOCOL and rec.protocol_file == "protocols/test.yaml"
        assert rec.rig_text == RIG and rec.rig_file == "rigs/sim.yaml"
        assert rec.sample_rate_hz == RATE
        assert rec.software_version == "0.1.0"
        p = rec.participant
        assert p == participant()
        assert p != ParticipantInfo("P03", "right", 0.31, 0.34, np.array([0.0, -0.44]))
        assert (p.participant_id, p.handedness, p.source) == ("P03", "right", "motion capture")
        assert (p.l1, p.l2, p.l1_sd, p.l2_sd) == (0.31, 0.34, 0.004, 0.005)
        np.testing.assert_array_equal(p.shoulder, [0.0, -0.45])
        np.testing.assert_array_equal(rec.apparatus.M_adm, np.diag([5.0, 5.0]))

    with h5py.File(path, "r") as f:
        assert f.attrs["seed"] == 1234
        assert f.attrs["software_version"] == "0.1.0"
        assert f.attrs["participant"] == "P03"
        assert f["participant"].attrs["geometry_source"] == "motion capture"
        assert f["protocol"].attrs["text"] == PROTOCOL
        assert f["rig"].attrs["file"] == "rigs/sim.yaml"
        assert h5py.check_string_dtype(f["design/trial_list/task"].dtype) is not None
    session = read_session(path)  # a valid format v1 file with no trials
    assert session.participant_id == "P03"
    assert session.static == [] and session.dynamic == []
    assert session.arm.l1 == 0.31


def test_bytes_and_object_columns_round_trip(tmp_path):
    """A fixed-width bytes column (as protocols.design writes ``task``) stays bytes;
    object columns of str come back as unicode."""
    table = trial_list()
    table["task"] = table["task"].astype("S8")
    table["note"] = np.array(["a", "bé", "", "d", "e", "f", "g"], dtype=object)
    path = tmp_path / "run.h5"
    with create(path, trial_list_table=table) as rec:
        stored = rec.trial_list_table
        assert stored["task"].dtype == np.dtype("S8")
        np.testing.assert_array_equal(stored["task"], table["task"])
        rec.add_trial(make_trial(rec, 4))
        with pytest.raises(ValueError, match="static trial in the trial list"):
            rec.add_trial(make_trial(rec, 0, task="dynamic", index=1, posture=None))
    with SessionRecording.resume(path) as rec:
        stored = rec.trial_list_table
        assert stored["task"].dtype == np.dtype("S8")
        assert stored["note"].dtype.kind == "U" and stored["note"][1] == "bé"
        assert rec.completed == {4}


def test_create_checks(tmp_path):
    path = tmp_path / "run.h5"
    table = trial_list()
    del table["design_index"]
    with pytest.raises(ValueError, match="design_index"):
        create(path, trial_list_table=table)
    table = trial_list()
    table["wait"] = table["wait"][:-1]
    with pytest.raises(ValueError, match="rows"):
        create(path, trial_list_table=table)
    assert not path.exists()
    with pytest.raises(ValueError, match="source"):
        ParticipantInfo("P1", "right", 0.3, 0.3, np.zeros(2), source="guess")
    with pytest.raises(ValueError, match="l2"):
        ParticipantInfo("P1", "right", 0.3, -0.3, np.zeros(2))
    create(path).close()
    with pytest.raises(FileExistsError):
        create(path)
    create(path, overwrite=True).close()


def test_trials_attempts_and_abort(tmp_path):
    path = tmp_path / "run.h5"
    with create(path) as rec:
        assert rec.add_trial(make_trial(rec, 0)) == "/static/trials/0000"
        rec.add_trial(make_trial(rec, 1, aborted=True, abort_reason="left the posture"))
        rec.add_trial(make_trial(rec, 1))  # the re-run
        rec.add_trial(make_trial(rec, 4))
        assert rec.completed == {0, 1, 4}
        assert rec.attempts == {0: 1, 1: 2, 4: 1}
        assert rec.next_index("static") == 3
        assert rec.next_index("dynamic") == 1

        with pytest.raises(ValueError, match="next static index is 3"):
            rec.add_trial(make_trial(rec, 2, index=5))
        with pytest.raises(ValueError, match="completed"):
            rec.add_trial(make_trial(rec, 0))
        with pytest.raises(ValueError, match="not in the trial list"):
            rec.add_trial(make_trial(rec, 2, design_index=99))
        with pytest.raises(ValueError, match="no design_index"):
            rec.add_trial(make_trial(rec, 2, design_index=None))
        with pytest.raises(ValueError, match="dynamic trial in the trial list"):
            rec.add_trial(make_trial(rec, 5, task="static", index=3, posture=np.zeros(2)))
        assert rec.next_index("static") == 3  # nothing written by the failures

    with h5py.File(path, "r") as f:
        aborted = f["static/trials/0001"].attrs
        assert bool(aborted["aborted"]) is True
        assert aborted["abort_reason"] == "left the posture"
        assert aborted["design_index"] == 1
        rerun = f["static/trials/0002"].attrs
        assert "aborted" not in rerun and rerun["design_index"] == 1

    session = read_session(path)
    assert [t.design_index for t in session.trials("static")] == [0, 1]
    all_static = session.trials("static", include_aborted=True)
    assert [(t.index, t.design_index, t.aborted) for t in all_static] == [
        (0, 0, False),
        (1, 1, True),
        (2, 1, False),
    ]
    assert all_static[1].abort_reason == "left the posture"

    with SessionRecording.resume(path) as rec:  # counts are rebuilt from the file
        assert rec.completed == {0, 1, 4}
        assert rec.attempts == {0: 1, 1: 2, 4: 1}
        assert (rec.next_index("static"), rec.next_index("dynamic")) == (3, 1)
        with pytest.raises(ValueError, match="task"):
            rec.next_index("reach")


def test_events(tmp_path):
    path = tmp_path / "run.h5"
    with create(path) as rec:
        rec.log_event(0.0, "idle", "static", "start", "block 0")
        rec.log_event(1.5, "static", "hold", "posture reached")
        assert rec.events()["t"].size == 0  # buffered only
        rec.flush_events()
        rec.log_event(2.25, "hold", "perturb", "wait elapsed", "ünïcode ok")
        rec.add_trial(make_trial(rec, 0))  # writes buffered events too
        rec.log_event(3.0, "perturb", "idle", "done")  # written by close
    with h5py.File(path, "r") as f:
        events = f["events/segment_00"]
        np.testing.assert_array_equal(events["t"][()], [0.0, 1.5, 2.25, 3.0])
        assert list(events["source"].asstr()[()]) == ["idle", "static", "hold", "perturb"]
        assert list(events["trigger"].asstr()[()])[:2] == ["start", "posture reached"]
        assert list(events["detail"].asstr()[()]) == ["block 0", "", "ünïcode ok", ""]
    with SessionRecording.resume(path) as rec:
        old = rec.events(0)
        assert list(old["dest"]) == ["static", "hold", "perturb", "idle"]
        assert rec.events()["t"].size == 0  # the new segment starts empty


def test_raw_recorder_and_loop_timing(tmp_path):
    path = tmp_path / "run.h5"
    channels = [Channel("t"), Channel("x", (2,)), Channel("state", (), np.int8)]
    with create(path) as rec:
        recorder = rec.raw_recorder("loop", channels, chunk_samples=16)
        assert recorder.sink.lock is rec.lock
        for k in range(50):
            recorder.write((k / RATE, [k, -k], k % 3))
        rec.add_trial(make_trial(rec, 4))  # while the recorder is open
        recorder.close({"rate_hz": RATE})
        with pytest.raises(ValueError, match="exists already"):
            rec.raw_recorder("loop", channels)
        with pytest.raises(ValueError, match="reserved"):
            rec.raw_recorder("loop_timing", channels)

        starts = np.arange(10) / RATE
        compute = np.full(10, 2e-5, dtype=np.float32)
        rec.store_loop_timing("block_00", {"cycles": 10, "clock": "simulated"}, starts, compute)
        rec.store_loop_timing(
            "block_00", {"cycles": 5, "clock": "simulated"}, starts[:5], compute[:5]
        )
        rec.store_loop_timing("block_01", {"cycles": 3}, starts[:3], compute[:3])
        with pytest.raises(ValueError, match="equal length"):
            rec.store_loop_timing("block_02", {}, starts, compute[:3])
    with h5py.File(path, "r") as f:
        raw = f["raw/segment_00/loop"]
        np.testing.assert_array_equal(raw["t"][()], np.arange(50) / RATE)
        np.testing.assert_array_equal(raw["x"][()][:, 1], -np.arange(50))
        assert raw["state"].dtype == np.int8
        assert raw.attrs["rate_hz"] == RATE
        timing = f["raw/segment_00/loop_timing/block_00"]
        np.testing.assert_array_equal(timing["cycle_starts"][()], np.r_[starts, starts[:5]])
        assert timing["compute"].dtype == np.float32 and timing["compute"].shape == (15,)
        np.testing.assert_array_equal(timing["run_offsets"][()], [0, 10])
        assert timing.attrs["cycles"] == 5 and timing.attrs["runs"] == 2
        assert timing.attrs["clock"] == "simulated"
        assert f["raw/segment_00/loop_timing/block_01/cycle_starts"].shape == (3,)
    assert len(read_session(path).dynamic) == 1


def test_close_closes_open_recorders(tmp_path):
    path = tmp_path / "run.h5"
    rec = create(path)
    recorder = rec.raw_recorder("loop", [Channel("t")], chunk_samples=8)
    for k in range(20):
        recorder.write((float(k),))
    rec.close()
    rec.close()  # idempotent
    assert recorder.closed
    with h5py.File(path, "r") as f:
        assert f["raw/segment_00/loop/t"].shape == (20,)
    with pytest.raises(ValueError, match="closed"):
        rec.add_trial(make_trial(rec, 0, index=0))


def test_status_and_resume_segments(tmp_path):
    path = tmp_path / "run.h5"
    with create(path) as rec:
        assert rec.previous_status is None
        assert rec.file.attrs["run_status"] == "running"
        assert rec.file["raw/segment_00"].attrs["run_status"] == "running"
        rec.add_trial(make_trial(rec, 0))
        rec.set_status("stopped by operator", "pressed stop")
    with h5py.File(path, "r") as f:
        assert f.attrs["run_status"] == "stopped by operator"
        assert f.attrs["run_detail"] == "pressed stop"
        assert "run_updated" in f.attrs
        assert f["raw/segment_00"].attrs["run_status"] == "stopped by operator"

    with SessionRecording.resume(path, software_version="0.1.1") as rec:
        assert rec.segment == 1
        assert rec.previous_status == ("stopped by operator", "pressed stop")
        assert rec.completed == {0}
        rec.add_trial(make_trial(rec, 1))
        rec.set_status("safety trip", "force limit 60 N")
    with SessionRecording.resume(path) as rec:
        assert rec.segment == 2
        assert rec.previous_status == ("safety trip", "force limit 60 N")
        rec.set_status("completed")
    with h5py.File(path, "r") as f:
        assert f.attrs["run_status"] == "completed"
        assert f.attrs["run_detail"] == ""
        seg1 = f["raw/segment_01"].attrs
        assert seg1["previous_status"] == "stopped by operator"
        assert seg1["run_status"] == "safety trip"
        assert seg1["software_version"] == "0.1.1"
        assert sorted(f["events"]) == ["segment_00", "segment_01", "segment_02"]
    assert [t.design_index for t in read_session(path).static] == [0, 1]


def test_resume_rejects_non_session_files(tmp_path):
    missing = tmp_path / "missing.h5"
    with pytest.raises(SessionFormatError, match="missing.h5: file not found"):
        SessionRecording.resume(missing)
    text = tmp_path / "notes.txt"
    text.write_text("not hdf5")
    with pytest.raises(SessionFormatError, match="notes.txt: not an HDF5 file"):
        SessionRecording.resume(text)
    other = tmp_path / "other.h5"
    with h5py.File(other, "w") as f:
        f["data"] = np.zeros(3)
    with pytest.raises(SessionFormatError, match="other.h5: not a hapticlab session"):
        SessionRecording.resume(other)
    plain = tmp_path / "plain.h5"  # a format v1 session, but not made by a run
    with create(plain) as rec:
        rec.add_trial(make_trial(rec, 0))
    with h5py.File(plain, "a") as f:
        del f["design"]
    with pytest.raises(SessionFormatError, match="plain.h5: no /design/trial_list"):
        SessionRecording.resume(plain)
    with h5py.File(plain, "r") as f:  # resume wrote nothing
        assert sorted(f["raw"]) == ["segment_00"]


KILL_SCRIPT = """
import os, signal, sys
import numpy as np
sys.path.insert(0, {tests!r})
from test_recording import create, make_trial
from hapticlab.session.recorder import Channel

rec = create({path!r})
for design_index in (0, 1, 4):
    rec.add_trial(make_trial(rec, design_index))
rec.log_event(0.5, "a", "b", "flushed")
rec.flush_events()
recorder = rec.raw_recorder("loop", [Channel("t"), Channel("x", (2,))], chunk_samples=64)
for k in range(64 * 5):
    recorder.write((k * 1e-3, [k, k]))
recorder.flush(wait=True)  # 320 samples on disk
for k in range(30):
    recorder.write((1.0, [0.0, 0.0]))  # in the open chunk: lost
rec.log_event(1.0, "b", "c", "buffered only")  # lost
os.kill(os.getpid(), signal.SIGKILL)
"""


def test_resume_after_sigkill(tmp_path):
    path = tmp_path / "killed.h5"
    script = KILL_SCRIPT.format(tests=str(Path(__file__).parent), path=str(path))
    proc = subprocess.run([sys.executable, "-c", textwrap.dedent(script)], capture_output=True)
    assert proc.returncode == -signal.SIGKILL, proc.stderr.decode()

    with SessionRecording.resume(path) as rec:
        assert rec.completed == {0, 1, 4}
        assert rec.attempts == {0: 1, 1: 1, 4: 1}
        assert (rec.next_index("static"), rec.next_index("dynamic")) == (2, 1)
        assert rec.segment == 1
        assert rec.previous_status == ("running", "")  # the killed run never ended
        assert list(rec.events(0)["trigger"]) == ["flushed"]
        with rec.lock:
            raw = rec.file["raw/segment_00/loop"]
            assert raw["t"].shape == (320,)
            np.testing.assert_array_equal(raw["x"][()][:, 0], np.arange(320))
        rec.add_trial(make_trial(rec, 2, aborted=True, abort_reason="operator abort"))
        rec.add_trial(make_trial(rec, 2))
        rec.add_trial(make_trial(rec, 5))
        assert rec.completed == {0, 1, 2, 4, 5}

    session = read_session(path)
    assert len(session.trials("static")) + len(session.trials("dynamic")) == 5
    assert len(session.trials("static", include_aborted=True)) == 4
    assert [t.design_index for t in session.dynamic] == [4, 5]
