"""``hapticlab run`` on a terminal (a pty): refusals, validated answers, Ctrl-C, end of input."""

from __future__ import annotations

import os
import pty
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import h5py
import pytest
from tiny_protocol import tiny_protocol

from hapticlab.protocols.operator import AutoOperator
from hapticlab.protocols.session import run_session

ROOT = Path(__file__).resolve().parents[1]
SIMULATED = ROOT / "devices" / "simulated.yaml"
WAIT_S = 120.0
"""Longest wait for an expected line (a guard against a hang, not a timing assertion)."""

TINY = tiny_protocol(settle_s=2.0)
"""Three static trials, each long enough (2 s settling) to press Ctrl-C during the next."""


class Terminal:
    """``hapticlab run ARGS`` with stdin, stdout and stderr on a pty."""

    def __init__(self, args: list[str], cwd: Path) -> None:
        master, slave = pty.openpty()
        self.master = master
        env = dict(os.environ, PYTHONPATH=str(ROOT))
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "hapticlab.cli", "run", *args],
            stdin=slave,
            stdout=slave,
            stderr=slave,
            cwd=cwd,
            env=env,
            start_new_session=True,
        )
        os.close(slave)
        self.text = ""
        self._lock = threading.Lock()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        while True:
            try:
                chunk = os.read(self.master, 4096)
            except OSError:
                return
            if not chunk:
                return
            with self._lock:
                self.text += chunk.decode(errors="replace")

    def expect(self, needle: str, after: int = 0) -> int:
        """Wait until ``needle`` appears after position ``after``; returns the end of it."""
        deadline = time.monotonic() + WAIT_S
        while time.monotonic() < deadline:
            with self._lock:
                i = self.text.find(needle, after)
            if i >= 0:
                return i + len(needle)
            if self.proc.poll() is not None:
                self._reader.join(5)
                with self._lock:
                    i = self.text.find(needle, after)
                if i >= 0:
                    return i + len(needle)
                break
            time.sleep(0.02)
        raise AssertionError(f"{needle!r} did not appear; the terminal shows:\n{self.text}")

    def send(self, text: str) -> None:
        os.write(self.master, text.encode())

    def ctrl_c(self) -> None:
        os.kill(self.proc.pid, signal.SIGINT)

    def wait(self) -> int:
        try:
            code = self.proc.wait(WAIT_S)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
        self._reader.join(5)
        os.close(self.master)
        return code


@pytest.fixture
def tiny(tmp_path) -> Path:
    path = tmp_path / "tiny.yaml"
    path.write_text(TINY)
    return path


def start(tiny: Path, out: Path) -> Terminal:
    args = [str(tiny), "--rig", str(SIMULATED), "--participant", "T1", "--out", str(out)]
    return Terminal(args, ROOT)


def session_files(out: Path) -> list[Path]:
    return sorted(out.glob("*.h5")) if out.exists() else []


def test_without_a_terminal_and_without_yes_nothing_starts(tiny, tmp_path):
    out = tmp_path / "out"
    proc = subprocess.run(
        [sys.executable, "-m", "hapticlab.cli", "run", str(tiny), "--participant", "T1"]
        + ["--rig", str(SIMULATED), "--out", str(out)],
        stdin=subprocess.DEVNULL,
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=WAIT_S,
    )
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        "hapticlab: error: stdin is not a terminal, so nobody can confirm the prompts: "
        "pass --yes for unattended runs"
    ]
    assert proc.stdout == "" and session_files(out) == []


def test_a_bad_handedness_is_asked_again_and_ctrl_c_once_pauses(tiny, tmp_path):
    out = tmp_path / "out"
    term = start(tiny, out)
    at = term.expect("Handedness (right/left) [right]: ")
    term.send("\x1b[C\n")  # a stray arrow key
    at = term.expect("please answer one of right, left", at)
    at = term.expect("Handedness (right/left) [right]: ", at)
    term.send("left\n")
    at = term.expect("Use the measured arm geometry? [Y/n]: ", at)
    term.send("maybe\n")
    at = term.expect("please answer y or n", at)
    term.send("\n")
    at = term.expect("tare the force sensor now? [Y/n]: ", at)
    term.send("y\n")
    at = term.expect("Start static task (3 trials)? [Y/n]: ", at)
    term.send("\n")
    at = term.expect("trial 1/3 done", at)
    term.ctrl_c()
    at = term.expect("Ctrl-C: pausing at the next trial boundary", at)
    at = term.expect("Paused at a trial boundary. (resume/skip/abort) [resume]: ", at)
    term.send("resume\n")
    at = term.expect("Session completed: 3 trials completed", at)
    assert term.wait() == 0
    assert "Traceback" not in term.text
    (path,) = session_files(out)
    with h5py.File(path, "r") as f:
        assert f["participant"].attrs["handedness"] == "left"
        assert f.attrs["run_status"] == "completed"


def test_ctrl_c_twice_stops_motion_and_ends_a_resumable_session(tiny, tmp_path):
    out = tmp_path / "out"
    term = start(tiny, out)
    for prompt in ("Handedness", "arm geometry?", "tare the force sensor", "Start static task"):
        term.expect(prompt)
        term.send("\n")
    at = term.expect("trial 1/3 done")
    term.ctrl_c()
    at = term.expect("Ctrl-C: pausing", at)
    term.ctrl_c()
    at = term.expect("Session stopped by operator (Ctrl-C twice: motion stopped): ", at)
    # the second Ctrl-C aborts the trial in progress, or lands after it ended
    done = re.match(r"([12]) trials completed, ([01]) attempts aborted, (\d) left", term.text[at:])
    assert done is not None and int(done[1]) + int(done[3]) == 3, term.text[at : at + 80]
    at = term.expect("Continue with: hapticlab run --resume", at)
    assert term.wait() == 1
    assert "Traceback" not in term.text and "Clear the trip" not in term.text
    (path,) = session_files(out)
    with h5py.File(path, "r") as f:
        assert f.attrs["run_status"] == "stopped by operator"
    result = run_session(None, None, None, resume=path, operator=AutoOperator())
    assert result.summary.status == "completed" and result.summary.completed == int(done[3])


def test_ctrl_c_during_start_up_is_one_line_and_leaves_no_file(tiny, tmp_path):
    out = tmp_path / "out"
    term = start(tiny, out)
    term.expect("Handedness (right/left) [right]: ")
    term.ctrl_c()
    term.expect("hapticlab: Ctrl-C during start-up: the session stopped before anything moved")
    assert term.wait() == 1
    assert "Traceback" not in term.text and "KeyboardInterrupt" not in term.text
    assert session_files(out) == []


def test_ctrl_c_at_the_first_block_prompt_marks_the_file_stopped(tiny, tmp_path):
    out = tmp_path / "out"
    term = start(tiny, out)
    for prompt in ("Handedness", "arm geometry?", "tare the force sensor"):
        term.expect(prompt)
        term.send("\n")
    term.expect("Start static task (3 trials)? [Y/n]: ")
    term.ctrl_c()
    term.expect("Session stopped by operator (Ctrl-C at a prompt: motion stopped): 0 trials")
    assert term.wait() == 1
    assert "Traceback" not in term.text
    (path,) = session_files(out)
    with h5py.File(path, "r") as f:
        assert f.attrs["run_status"] == "stopped by operator"


def test_end_of_input_at_a_prompt_stops_and_is_not_a_yes(tiny, tmp_path):
    out = tmp_path / "out"
    term = start(tiny, out)
    term.expect("Handedness (right/left) [right]: ")
    term.send("\x04")  # Ctrl-D: end of input
    term.expect("end of input at the prompt")
    assert term.wait() == 1
    assert "Traceback" not in term.text and session_files(out) == []
