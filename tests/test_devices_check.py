"""``hapticlab devices check``: every device up, read, down; a table; exit 0, 1 or 2."""

from __future__ import annotations

import math

import pytest
from test_rig import CALLS, RIG, line_of, register_fakes, simulated_available, write_rig

from hapticlab.cli import main
from hapticlab.devices.check import CheckRow, check_rig, format_table
from hapticlab.devices.lifecycle import LifecycleState
from hapticlab.rig import Rig


@pytest.fixture(autouse=True)
def fakes():
    register_fakes()
    CALLS.clear()
    yield
    CALLS.clear()


def test_check_rig_all_ok(tmp_path):
    with Rig.load(write_rig(tmp_path)) as rig:
        rows = check_rig(rig, reads=20)
        assert [r.device for r in rows] == ["x1", "x2", "force", "mocap"]
        assert all(r.ok and r.error == "" for r in rows), rows
        assert all(r.state == "active→unconfigured ok" for r in rows)
        assert all(d.state is LifecycleState.UNCONFIGURED for d in rig.devices.values())
    x1, _, force, mocap = rows
    assert (x1.kind, x1.backend) == ("stage", "fake")
    assert x1.reading == "x = 0.000123 m, v = 0.000 m/s"
    assert force.reading == "f = [0.01, -0.02, 0.00] N"
    assert mocap.reading.startswith("3 markers, 0 missing, frame ")
    assert x1.rate == pytest.approx(1000.0)
    assert force.rate == pytest.approx(1000.0)
    # 100 Hz motion capture read at 1 kHz: read on until three frames were seen
    assert mocap.rate == pytest.approx(100.0)
    # stages were enabled and disabled again, nothing else
    x1_calls = [c for d, c in CALLS if d == "x1" and c != "read"]
    assert x1_calls == [
        "configure",
        "activate",
        "enable",
        "disable",
        "disable",
        "deactivate",
        "cleanup",
    ]


def test_failing_device_is_reported_and_the_others_still_checked(tmp_path):
    text = RIG.replace("options: {rate_hz: 1000}", "options: {rate_hz: 1000, fail_at: read}")
    text = text.replace("options: {axis: 0}", "options: {axis: 0, fault: overcurrent}")
    with Rig.load(write_rig(tmp_path, text)) as rig:
        rows = {r.device: r for r in check_rig(rig, reads=10)}
        assert rig.device("x1").state is LifecycleState.FAULT
    assert not rows["force"].ok and "fake read failure" in rows["force"].error
    assert rows["force"].state == "fault (read failed)"
    assert not rows["x1"].ok and "overcurrent" in rows["x1"].error
    assert rows["x2"].ok and rows["mocap"].ok


def test_stale_force_sensor_fails(tmp_path):
    text = RIG.replace("options: {rate_hz: 1000}", "options: {frozen_counter: true}")
    with Rig.load(write_rig(tmp_path, text)) as rig:
        row = check_rig(rig, reads=10)[2]
        assert rig.force_sensor.state is LifecycleState.UNCONFIGURED
    assert not row.ok and "stale" in row.error and math.isnan(row.rate)


def test_format_table_is_fixed_width():
    rows = [
        CheckRow("x1", "stage", "fake", "active→unconfigured ok", "x = 0 m", 1000.0, True),
        CheckRow(
            "force_sensor_1",
            "force_sensor",
            "ati",
            "fault (read failed)",
            "",
            math.nan,
            False,
            "read failed: timeout",
        ),
    ]
    lines = format_table(rows).splitlines()
    assert lines[0].split() == ["device", "kind", "backend", "state", "reading", "rate", "status"]
    assert lines[2].index("stage") == lines[3].index("force_sensor  ") == lines[0].index("kind")
    assert "1000 Hz" in lines[2] and lines[2].endswith("ok")
    assert lines[3].endswith("FAIL: read failed: timeout")


def test_cli_all_ok_exit_0(tmp_path, capsys):
    assert main(["devices", "check", "--rig", str(write_rig(tmp_path)), "--reads", "5"]) == 0
    out = capsys.readouterr().out
    for name in ("x1", "x2", "force", "mocap"):
        assert f"\n{name} " in out
    assert "all 4 devices ok" in out


def test_cli_failing_device_exit_1(tmp_path, capsys):
    text = RIG.replace(
        "kind: motion_capture\n    backend: fake\n",
        "kind: motion_capture\n    backend: fake\n    options: {fail_at: configure}\n",
    )
    assert main(["devices", "check", "--rig", str(write_rig(tmp_path, text))]) == 1
    out = capsys.readouterr().out
    row = next(line for line in out.splitlines() if line.startswith("mocap "))
    assert "FAIL: mocap: configure failed: fake configure failure" in row
    assert "1 of 4 device(s) failed: mocap" in out


def test_cli_config_error_exit_2(tmp_path, capsys):
    text = RIG.replace("force_limit: 100.0", "force_limit: lots")
    path = write_rig(tmp_path, text)
    assert main(["devices", "check", "--rig", str(path)]) == 2
    err = capsys.readouterr().err
    assert f"error: {path}:{line_of(text, 'force_limit')}: safety.force_limit: " in err
    assert "Traceback" not in err
    assert main(["devices", "check", "--rig", str(tmp_path / "none.yaml")]) == 2


@pytest.mark.skipif(
    not simulated_available(),
    reason="simulated backends not written yet",
)
def test_cli_default_simulated_rig_passes(capsys):
    assert main(["devices", "check"]) == 0
    out = capsys.readouterr().out
    for name in ("stage_x1", "stage_x2", "force", "mocap"):
        assert name in out
