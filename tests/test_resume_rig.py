"""Resume safety: another rig is refused, a finished session is left alone, counts are whole."""

from __future__ import annotations

import os
import shutil
import signal
from pathlib import Path

import h5py
import pytest
from tiny_protocol import tiny_protocol

from hapticlab.cli import main
from hapticlab.protocols.operator import AutoOperator
from hapticlab.protocols.outputs import NullDisplay
from hapticlab.protocols.preflight import RigMismatch
from hapticlab.protocols.session import run_session
from hapticlab.rig import Rig
from hapticlab.session import read_session

ROOT = Path(__file__).resolve().parents[1]
SIMULATED = ROOT / "devices" / "simulated.yaml"

TINY = tiny_protocol()
"""Three static trials: a session of a few seconds on the simulated rig."""


class CtrlCTwiceAtSecondTrial(NullDisplay):
    """Presses Ctrl-C twice while the second trial settles."""

    def __init__(self):
        self.holds = 0

    def hold_still(self, position):
        self.holds += 1
        if self.holds == 2:
            os.kill(os.getpid(), signal.SIGINT)
            os.kill(os.getpid(), signal.SIGINT)


class Recorder(AutoOperator):
    def __init__(self):
        super().__init__()
        self.lines = []

    def info(self, message):
        self.lines.append(message)
        super().info(message)


def segments(path) -> list[str]:
    with h5py.File(path, "r") as f:
        return sorted(f["raw"])


def status(path) -> tuple[str, str]:
    with h5py.File(path, "r") as f:
        return str(f.attrs["run_status"]), str(f.attrs["run_detail"])


@pytest.fixture(scope="module")
def stopped_once(tmp_path_factory) -> Path:
    """A tiny session stopped by Ctrl-C twice after its first trial (made once)."""
    folder = tmp_path_factory.mktemp("stopped")
    protocol = folder / "tiny.yaml"
    protocol.write_text(TINY)
    result = run_session(
        protocol,
        SIMULATED,
        "R1",
        folder,
        operator=AutoOperator(),
        display=CtrlCTwiceAtSecondTrial(),
    )
    assert result.summary.status == "stopped by operator"
    assert result.summary.detail == "Ctrl-C twice: motion stopped"
    assert result.summary.completed == 1 and result.summary.remaining == 2
    return result.path


@pytest.fixture
def stopped(stopped_once, tmp_path) -> Path:
    """A copy of the stopped session for one test."""
    return Path(shutil.copy(stopped_once, tmp_path / stopped_once.name))


def test_ctrl_c_twice_stops_cleanly_and_the_file_resumes_with_whole_counts(stopped):
    assert status(stopped) == ("stopped by operator", "Ctrl-C twice: motion stopped")
    session = read_session(stopped, with_truth=False)
    assert [t.design_index for t in session.trials("static")] == [0]
    operator = Recorder()
    result = run_session(None, None, None, resume=stopped, operator=operator)
    assert result.summary.status == "completed"
    assert result.summary.completed == 2 and result.summary.remaining == 0
    final = [line for line in operator.lines if line.startswith("Session completed")]
    assert final[0].startswith(
        "Session completed: 3 of 3 trials completed in the session (2 in this run)"
    )
    assert sorted(t.design_index for t in read_session(stopped).trials("static")) == [0, 1, 2]


MOCAP = "  mocap:\n    kind: motion_capture\n    backend: simulated\n    options: {rate_hz: 100}"


def _rig_variant(tmp_path, old: str, new: str) -> Path:
    text = SIMULATED.read_text()
    assert old in text
    path = tmp_path / "other.yaml"
    path.write_text(text.replace(old, new))
    return path


@pytest.mark.parametrize(
    ("old", "new", "message"),
    [
        ("rate_hz: 4000 ", "rate_hz: 1000 ", "rate_hz is 4000 in the file and 1000 in the rig"),
        (
            "M_adm: [5.0, 5.0]",
            "M_adm: [6.0, 5.0]",
            "apparatus.M_adm is [5, 5] in the file and [6, 5] in the rig",
        ),
        (
            "force:\n    kind: force_sensor",
            "force2:\n    kind: force_sensor",
            None,  # the apparatus names a device the rig file lacks: a ConfigError first
        ),
        (MOCAP, MOCAP + "\n  spare:\n    kind: force_sensor\n    backend: simulated", "devices is"),
    ],
)
def test_resume_on_another_rig_is_refused_naming_the_field(
    stopped, tmp_path, capsys, monkeypatch, old, new, message
):
    other = _rig_variant(tmp_path, old, new)
    before = segments(stopped)
    monkeypatch.setattr(Rig, "bring_up", lambda self: pytest.fail("devices brought up"))
    code = main(["run", "--resume", str(stopped), "--rig", str(other), "--yes"])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1 and "Traceback" not in err
    if message is not None:
        assert message in err and "cannot resume on rig" in err
    assert segments(stopped) == before
    assert status(stopped)[0] == "stopped by operator"


def test_resume_on_the_same_rig_file_is_accepted(stopped):
    result = run_session(None, SIMULATED, None, resume=stopped, operator=AutoOperator())
    assert result.summary.status == "completed"


def test_a_finished_session_is_not_touched(stopped, capsys):
    run_session(None, None, None, resume=stopped, operator=AutoOperator())
    before = segments(stopped), os.stat(stopped).st_mtime_ns
    capsys.readouterr()
    assert main(["run", "--resume", str(stopped), "--yes"]) == 0
    out = capsys.readouterr().out
    assert "the session is finished (3 of 3 trials completed" in out and "nothing to do" in out
    assert "tare" not in out
    assert (segments(stopped), os.stat(stopped).st_mtime_ns) == before


def test_rig_mismatch_is_a_value_error_with_the_file_name(stopped, tmp_path):
    from hapticlab.protocols.preflight import check_resume_rig, read_stored

    other = _rig_variant(tmp_path, "D_adm: [20.0, 20.0]", "D_adm: [20.0, 25.0]")
    rig = Rig.load(other)
    try:
        with pytest.raises(RigMismatch, match=rf"{stopped.name}: .*apparatus.D_adm"):
            check_resume_rig(read_stored(stopped), rig)
    finally:
        rig.shutdown()


def test_a_truncated_file_is_one_line(stopped, tmp_path, capsys):
    cut = tmp_path / "cut.h5"
    cut.write_bytes(stopped.read_bytes()[: stopped.stat().st_size // 2])
    assert main(["run", "--resume", str(cut), "--yes"]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert str(cut) in err


def test_two_runs_with_the_same_automatic_name_get_two_files(tmp_path, monkeypatch):
    """Runs started in the same second by the same participant never share a file."""
    import hapticlab.protocols.session as session_module

    protocol = tmp_path / "tiny.yaml"
    protocol.write_text(TINY)
    monkeypatch.setattr(session_module, "_file_name", lambda pid, name: f"{pid}_{name}.h5")
    paths = [
        run_session(protocol, SIMULATED, "P1", tmp_path, yes=True, operator=Recorder()).path
        for _ in range(2)
    ]
    assert [p.name for p in paths] == ["P1_tiny.h5", "P1_tiny_1.h5"]
    for path in paths:
        assert len(read_session(path).static) == 3


def test_a_named_session_file_is_created_exactly_or_refused_before_bring_up(tmp_path):
    protocol = tmp_path / "tiny.yaml"
    protocol.write_text(TINY)
    target = tmp_path / "runs" / "P2.h5"
    result = run_session(protocol, SIMULATED, "P2", yes=True, operator=Recorder(), file=target)
    assert result.path == target and len(read_session(target).static) == 3
    assert main(["run", str(protocol), "--participant", "P2", "--yes", "--file", str(target)]) == 2
    assert len(read_session(target).static) == 3
