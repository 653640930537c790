"""hapticlab run on the simulated rig: refusals before motion, aborts, pause, crash and resume."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
from tiny_protocol import tiny_protocol

from hapticlab.cli import main
from hapticlab.protocols.operator import AutoOperator
from hapticlab.protocols.outputs import NullDisplay
from hapticlab.protocols.session import run_session
from hapticlab.session import read_session

ROOT = Path(__file__).resolve().parents[1]
SIMULATED = ROOT / "devices" / "simulated.yaml"


def completed_design_indices(path: Path) -> list[int]:
    session = read_session(path, with_truth=False)
    return sorted(t.design_index for task in ("static", "dynamic") for t in session.trials(task))


def test_a_bad_protocol_fails_before_any_motion(tmp_path, capsys, small_protocol_text):
    bad = tmp_path / "bad.yaml"
    bad.write_text(small_protocol_text.replace("blocks: 2", "blocks: two"))
    assert main(["run", str(bad), "--participant", "P", "--out", str(tmp_path), "--yes"]) == 2
    err = capsys.readouterr().err
    assert "bad.yaml:8: dynamic.blocks" in err
    assert not list(tmp_path.glob("*.h5"))  # nothing recorded, nothing moved


def test_a_protocol_beyond_the_rig_limits_fails_before_any_motion(
    tmp_path, capsys, small_protocol_text
):
    far = tmp_path / "far.yaml"
    far.write_text(
        small_protocol_text.replace("postures: [[0.0, 0.45]]", "postures: [[0.0, 0.70]]")
    )
    assert main(["run", str(far), "--participant", "P", "--out", str(tmp_path), "--yes"]) == 2
    err = capsys.readouterr().err
    assert "far.yaml:5: static.postures.0" in err and "workspace" in err
    assert not list(tmp_path.glob("*.h5"))


@pytest.mark.slow
def test_small_session_completes_and_records_everything(small, tmp_path):
    result = run_session(small, SIMULATED, "P01", tmp_path, yes=True, operator=AutoOperator())
    assert result.summary.status == "completed"
    assert completed_design_indices(result.path) == list(range(8))
    with h5py.File(result.path) as f:
        assert f.attrs["run_status"] == "completed"
        assert "text" in f["protocol"].attrs and "text" in f["rig"].attrs
        raw = f["raw/segment_00"]
        assert raw["samples/wrench"].shape[1] == 6
        assert raw["markers/markers"].shape[1:] == (3, 3)
        assert len(raw["loop_timing"]) >= 3  # one loop run per block
        triggers = [
            t.decode() if isinstance(t, bytes) else t for t in f["events/segment_00/trigger"][:]
        ]
        assert "begin_static" in triggers and "reached" in triggers and "beep" in triggers


class StallOnce(NullDisplay):
    """Keeps the simulated participant at the start after the first go cue: 'too slow'."""

    def __init__(self, participant_of):
        self.participant_of = participant_of
        self.stalled = False

    def go(self, target, duration):
        if not self.stalled:
            self.stalled = True
            self.participant_of().hold(np.array([0.0, -0.15]))  # the start, apparatus frame


@pytest.mark.slow
def test_an_aborted_trial_is_run_again_and_both_attempts_are_kept(small, tmp_path, monkeypatch):
    from hapticlab.protocols import session as session_module

    holder = {}
    original = session_module._simulated_participant

    def capture(rig):
        holder["p"] = original(rig)
        return holder["p"]

    monkeypatch.setattr(session_module, "_simulated_participant", capture)
    display = StallOnce(lambda: holder["p"])
    result = run_session(small, SIMULATED, "P02", tmp_path, yes=True, display=display)
    assert result.summary.status == "completed"
    assert result.summary.abort_reasons == {"too slow": 1}
    session = read_session(result.path, with_truth=False)
    everything = session.trials("dynamic", include_aborted=True)
    aborted = [t for t in everything if t.aborted]
    assert len(aborted) == 1 and aborted[0].abort_reason == "too slow"
    rerun = [t for t in session.trials("dynamic") if t.design_index == aborted[0].design_index]
    assert len(rerun) == 1 and rerun[0].index > aborted[0].index
    assert completed_design_indices(result.path) == list(range(8))


class PauseOnce(AutoOperator):
    """Sends Ctrl-C at the second go cue and records the pause prompt."""

    def __init__(self):
        super().__init__()
        self.asked = []

    def choose(self, question, options, default):
        self.asked.append(question)
        return "resume" if question.startswith("Paused") else default


class CtrlCAtSecondGo(NullDisplay):
    def __init__(self):
        self.gos = 0

    def go(self, target, duration):
        self.gos += 1
        if self.gos == 2:
            os.kill(os.getpid(), signal.SIGINT)


@pytest.mark.slow
def test_ctrl_c_pauses_at_the_next_boundary_and_resumes(small, tmp_path):
    operator = PauseOnce()
    result = run_session(
        small, SIMULATED, "P03", tmp_path, yes=True, operator=operator, display=CtrlCAtSecondGo()
    )
    assert operator.asked == ["Handedness", "Paused at a trial boundary."]
    assert result.summary.status == "completed" and result.summary.aborted == 0
    with h5py.File(result.path) as f:
        triggers = [
            t.decode() if isinstance(t, bytes) else t for t in f["events/segment_00/trigger"][:]
        ]
    i = triggers.index("pause")
    assert triggers[i - 1] == "recorded"  # the trial in progress finished first
    assert "resume" in triggers[i:]
    assert completed_design_indices(result.path) == list(range(8))


@pytest.mark.slow
def test_sigkill_mid_trial_then_resume_runs_every_trial_exactly_once(small, tmp_path):
    cmd = [
        sys.executable,
        "-m",
        "hapticlab.cli",
        "run",
        str(small),
        "--participant",
        "P04",
        "--out",
        str(tmp_path),
        "--yes",
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True, cwd=ROOT)
    for line in proc.stdout:
        if line.startswith("trial 4/8 done"):
            break
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    (path,) = tmp_path.glob("P04_*.h5")
    before = read_session(path, with_truth=False)
    done_before = {t.design_index: t for task in ("static", "dynamic") for t in before.trials(task)}
    assert 4 <= len(done_before) < 8
    resumed = subprocess.run(
        [sys.executable, "-m", "hapticlab.cli", "run", "--resume", str(path), "--yes"],
        capture_output=True,
        text=True,
        cwd=ROOT,
    )
    assert resumed.returncode == 0, resumed.stdout + resumed.stderr
    assert completed_design_indices(path) == list(range(8))  # each design entry exactly once
    after = read_session(path, with_truth=False)
    for task in ("static", "dynamic"):
        for t in after.trials(task):
            if t.design_index in done_before:  # nothing completed before the kill was lost
                np.testing.assert_array_equal(t.x, done_before[t.design_index].x)
    with h5py.File(path) as f:
        assert f.attrs["run_status"] == "completed"
        assert "segment_01" in f["raw"]


class HideHandAtFirstGo(NullDisplay):
    """Hides the hand marker from the motion capture at the first go cue."""

    def __init__(self, rig_holder):
        self.rig_holder = rig_holder
        self.gos = 0

    def go(self, target, duration):
        self.gos += 1
        if self.gos == 1:
            self.rig_holder["rig"].motion_capture.backend.inject_missing("hand")


class FixTheCameras(AutoOperator):
    """Shows the hand marker again before clearing a trip, as an operator would."""

    def __init__(self, rig_holder):
        super().__init__()
        self.rig_holder = rig_holder

    def confirm(self, question, default=True):
        if question.startswith("Clear the trip"):
            assert default is False  # after a stop the default does not move
            self.rig_holder["rig"].motion_capture.backend.clear_missing("hand")
            return True
        return super().confirm(question, default)


@pytest.mark.slow
def test_markers_lost_during_a_trial_trip_and_the_trial_is_run_again(small, tmp_path, monkeypatch):
    from hapticlab.protocols import session as session_module

    holder = {}
    original = session_module._display

    def capture(rig, display, loop=None):
        holder["rig"] = rig
        return original(rig, display, loop)

    monkeypatch.setattr(session_module, "_display", capture)
    result = run_session(
        small,
        SIMULATED,
        "P05",
        tmp_path,
        operator=FixTheCameras(holder),
        display=HideHandAtFirstGo(holder),
    )
    assert result.summary.status == "completed"
    (trip,) = result.summary.trips
    assert trip == "motion_capture: marker(s) hand lost for more than 0.5 s: check the cameras"
    assert result.summary.abort_reasons == {"safety trip (motion_capture)": 1}
    assert completed_design_indices(result.path) == list(range(8))


TINY = tiny_protocol()


def test_a_full_disk_mid_session_stops_safely_in_one_line(tmp_path, capsys, monkeypatch):
    from hapticlab.session.errors import SessionDiskFull
    from hapticlab.session.recording import SessionRecording

    original = SessionRecording.add_trial
    calls = []
    disabled = []

    def add_trial(self, trial):
        calls.append(trial.design_index)
        if len(calls) == 2:
            raise SessionDiskFull(self.path, "disk full: no space left on device")
        return original(self, trial)

    monkeypatch.setattr(SessionRecording, "add_trial", add_trial)
    from hapticlab.apparatus.manipulandum import Manipulandum

    disable = Manipulandum.disable

    def record_disable(self):
        disabled.append(self.mode)
        return disable(self)

    monkeypatch.setattr(Manipulandum, "disable", record_disable)
    protocol = tmp_path / "tiny.yaml"
    protocol.write_text(TINY)
    out = tmp_path / "out"
    args = ["run", str(protocol), "--rig", str(SIMULATED), "--participant", "D1", "--out", str(out)]
    code = main([*args, "--yes"])
    err = capsys.readouterr().err
    assert code == 1
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert err.startswith("hapticlab: disk full: ") and "stopped safely" in err
    assert disabled  # the stages were switched off
    (path,) = out.glob("*.h5")
    with h5py.File(path, "r") as f:
        assert f.attrs["run_status"] == "failed"
        assert f.attrs["run_detail"].startswith("disk full: ")
    assert completed_design_indices(path) == [0]  # the trial written before is kept
    monkeypatch.setattr(SessionRecording, "add_trial", original)
    assert main(["run", "--resume", str(path), "--yes"]) == 0
    assert completed_design_indices(path) == [0, 1, 2]


def test_a_status_write_that_fails_at_the_end_is_one_line(tmp_path, capsys, monkeypatch):
    from hapticlab.session.errors import SessionFileLost
    from hapticlab.session.recording import SessionRecording

    original = SessionRecording.set_status

    def set_status(self, status, detail=""):
        if status != "running":
            raise SessionFileLost(self.path, "the file was deleted while it was written")
        return original(self, status, detail)

    monkeypatch.setattr(SessionRecording, "set_status", set_status)
    protocol = tmp_path / "tiny.yaml"
    protocol.write_text(TINY)
    args = ["run", str(protocol), "--rig", str(SIMULATED), "--participant", "L1"]
    assert main([*args, "--out", str(tmp_path / "out"), "--yes"]) == 1
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert err.startswith("hapticlab: session file lost: ")
