"""``hapticlab info``: what a session file holds, from its metadata."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import pytest

from hapticlab.cli import main
from hapticlab.protocols.operator import AutoOperator
from hapticlab.protocols.session import run_session
from hapticlab.session.info import format_info, session_info

SIMULATED = Path(__file__).resolve().parents[1] / "devices" / "simulated.yaml"


@pytest.fixture
def recorded(small, tmp_path) -> Path:
    result = run_session(small, SIMULATED, "P07", tmp_path, yes=True, operator=AutoOperator())
    assert result.summary.status == "completed"
    return result.path


def test_info_of_a_recorded_session(recorded, capsys):
    info = session_info(recorded)
    assert info["participant"] == "P07" and info["format_version"] == 1
    assert info["protocol"]["name"] == "small"
    assert info["status"]["status"] == "completed" and not info["status"]["writer"]
    assert info["trial_list"] == {"entries": 8, "completed": 8}
    static, dynamic = info["trials"]["static"], info["trials"]["dynamic"]
    assert sum(c["completed"] for c in static.values()) == 2
    assert {b: c["completed"] for b, c in dynamic.items()} == {"0": 3, "1": 3}
    assert sum(c["perturbed"] for c in dynamic.values()) == 2
    with h5py.File(recorded, "r") as f:
        events = f["events/segment_00/t"].shape[0]
        samples = f["raw/segment_00/samples/t"].shape[0]
    assert info["events"] == events > 0
    assert info["segments"][0]["streams"]["samples"] == samples
    loop = info["loop"]
    assert loop["runs"] == 3 and loop["rate_hz"] == 4000.0 and loop["clock"] == "simulated"
    assert loop["cycles"] == samples  # one raw sample per control cycle
    assert info["size_bytes"] == recorded.stat().st_size
    text = format_info(info)
    assert "P07" in text and "small" in text and "completed" in text

    assert main(["info", str(recorded), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["trials"] == info["trials"]


def test_info_of_a_file_that_is_no_session_exits_2(tmp_path, capsys):
    path = tmp_path / "other.h5"
    with h5py.File(path, "w") as f:
        f.attrs["format"] = "something else"
    assert main(["info", str(path)]) == 2
    assert "not a hapticlab session" in capsys.readouterr().err
    assert main(["info", str(tmp_path / "missing.h5")]) == 2
