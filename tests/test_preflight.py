"""Output checks before anything moves: unwritable or full ``--out`` is one line, exit 2."""

from __future__ import annotations

import errno
import shutil
import tempfile
from collections import namedtuple
from pathlib import Path

import pytest

from hapticlab.apparatus.manipulandum import RECORD_CHANNELS
from hapticlab.cli import main
from hapticlab.protocols import preflight
from hapticlab.protocols.design import draw_trial_list
from hapticlab.protocols.schema import load_protocol
from hapticlab.rig import Rig
from hapticlab.session.errors import SessionOutputError

ROOT = Path(__file__).resolve().parents[1]
SIMULATED = ROOT / "devices" / "simulated.yaml"
SMALL = ROOT / "protocols" / "small.yaml"


@pytest.fixture
def no_bring_up(monkeypatch):
    """Fails the test if the devices are brought up (the check must come first)."""

    def refuse(self):
        raise AssertionError("the devices were brought up before the output was checked")

    monkeypatch.setattr(Rig, "bring_up", refuse)


def run_cli(out, capsys) -> tuple[int, str]:
    args = ["run", str(SMALL), "--rig", str(SIMULATED), "--participant", "P1", "--out", str(out)]
    code = main([*args, "--yes"])
    err = capsys.readouterr().err
    return code, err


def test_an_existing_file_given_as_folder(tmp_path, capsys, no_bring_up):
    out = tmp_path / "taken"
    out.write_text("not a folder")
    code, err = run_cli(out, capsys)
    assert code == 2
    assert err.strip().splitlines() == [
        f"hapticlab: error: output: {out}: is a file, not a folder; give a folder with --out"
    ]
    assert out.read_text() == "not a folder"


def test_a_path_under_a_file(tmp_path, capsys, no_bring_up):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    code, err = run_cli(blocker / "sub" / "dir", capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert f"is under a file ({blocker})" in err and "Traceback" not in err


def test_a_read_only_folder(tmp_path, capsys, monkeypatch, no_bring_up):
    # the tests may run as root, who writes anywhere: the refusal HDF5 would meet is simulated
    def read_only(*args, **kwargs):
        raise OSError(errno.EROFS, "Read-only file system")

    monkeypatch.setattr(tempfile, "mkstemp", read_only)
    code, err = run_cli(tmp_path, capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert "cannot write a session file here (Read-only file system)" in err
    assert list(tmp_path.iterdir()) == []


def test_a_folder_is_created_and_the_probe_removed(tmp_path):
    out = preflight.check_folder(tmp_path / "a" / "b")
    assert out.is_dir() and list(out.iterdir()) == []


def test_too_little_free_space(tmp_path, capsys, monkeypatch, no_bring_up):
    usage = namedtuple("usage", "total used free")
    monkeypatch.setattr(shutil, "disk_usage", lambda path: usage(12 << 20, 11 << 20, 1 << 20))
    code, err = run_cli(tmp_path, capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert "disk full: 1.0 MB free, the session needs about" in err
    assert list(tmp_path.iterdir()) == []


def test_the_estimate_of_the_small_protocol_is_above_its_recorded_size():
    # protocols/small.yaml on the simulated rig (4 kHz) records a 22 MB file
    loaded = load_protocol(SMALL)
    entries = draw_trial_list(loaded.spec, 11)
    n = preflight.expected_bytes(loaded.spec, entries, 4000.0, RECORD_CHANNELS)
    assert 22e6 < n < 40e6
    assert preflight.channel_bytes(RECORD_CHANNELS) == 8 + 4 * (2 + 2 + 2 + 2 + 6 + 2) + 1 + 8
    with pytest.raises(SessionOutputError, match="disk full"):
        preflight.check_space(".", shutil.disk_usage(".").free)
