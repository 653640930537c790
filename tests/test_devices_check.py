"""``hapticlab devices check``: every device up, read, down; a table; exit 0, 1 or 2."""

from __future__ import annotations

import errno
import math
import socket
from pathlib import Path

import pytest
from test_rig import CALLS, RIG, line_of, register_fakes, write_rig

import hapticlab
from hapticlab.cli import main
from hapticlab.devices.check import CheckRow, check_rig, failure_hint, format_table
from hapticlab.devices.lifecycle import DeviceFault, LifecycleState
from hapticlab.rig import DEFAULT_RIG, Rig, default_rig_path

ROOT = Path(__file__).resolve().parents[1]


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


def test_cli_default_simulated_rig_passes(capsys):
    assert main(["devices", "check"]) == 0
    out = capsys.readouterr().out
    for name in ("stage_x1", "stage_x2", "force", "mocap"):
        assert name in out


# ---------------------------------------------------------------------- the default rig
def test_default_rig_is_package_data_and_the_checkout_copy_is_equal():
    """The default rig ships inside the package (``pip install .`` without the source tree
    has it); ``devices/simulated.yaml`` is a copy for users of a checkout and must not drift."""
    package = Path(hapticlab.__file__).resolve().parent
    assert default_rig_path() == DEFAULT_RIG == package / "data" / "simulated.yaml"
    copy = ROOT / "devices" / "simulated.yaml"
    assert copy.read_bytes() == DEFAULT_RIG.read_bytes(), (
        "devices/simulated.yaml differs from hapticlab/data/simulated.yaml: edit both"
    )
    pyproject = (ROOT / "pyproject.toml").read_text()
    assert '"hapticlab" = ["data/*.yaml"]' in pyproject  # shipped by a non-editable install


# ---------------------------------------------------------------------- missing hardware
def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _lab_rig(tmp_path: Path, **replace: str) -> tuple[Path, int]:
    """The lab template, its QTM host a closed port on this machine (refused at once)."""
    port = _free_port()
    text = (ROOT / "devices" / "lab.yaml").read_text()
    text = text.replace("host: 192.168.1.10", "host: 127.0.0.1").replace(
        "port: 22223", f"port: {port}\n      connect_timeout_s: 1.0"
    )
    for old, new in replace.items():
        assert old in text
        text = text.replace(old, new)
    path = tmp_path / "lab.yaml"
    path.write_text(text)
    return path, port


def _rows(out: str) -> dict[str, str]:
    return {
        line.split()[0]: line
        for line in out.splitlines()
        if line.split()[:1] in (["stage_x1"], ["stage_x2"], ["force"], ["mocap"])
    }


def test_cli_lab_template_without_hardware_reports_every_device_with_hints(tmp_path, capsys):
    """The lab template on a machine without its CAN buses and QTM host: every device has
    a row, each failure a hint naming the interface, channel or host and what to do."""
    path, port = _lab_rig(tmp_path)
    assert main(["devices", "check", "--rig", str(path)]) == 1
    captured = capsys.readouterr()
    out = captured.out
    assert "Traceback" not in out + captured.err
    rows = _rows(out)
    assert list(rows) == ["stage_x1", "stage_x2", "force", "mocap"]
    hints = {
        line.split(":")[1].strip(): line for line in out.splitlines() if line.startswith("hint: ")
    }
    assert set(hints) == {"stage_x1", "stage_x2", "force", "mocap"}
    for name, channel in (("stage_x1", "can0"), ("stage_x2", "can0"), ("force", "can1")):
        assert "FAIL: " in rows[name]
        # no SocketCAN on this machine (Errno 97), or no such interface on a CAN-capable one
        assert "failed to create" in rows[name] or "bring up failed" in rows[name]
        assert f"channel {channel!r}" in hints[name]
        assert "modprobe can_raw" in hints[name] or "ip link set" in hints[name]
    assert "FAIL: " in rows["mocap"] and "bring up failed" in rows["mocap"]
    assert f"QTM at 127.0.0.1:{port} does not answer" in hints["mocap"]
    assert "RT protocol enabled" in hints["mocap"]
    assert "4 of 4 device(s) failed: stage_x1, stage_x2, force, mocap" in out


def test_cli_socketcan_channel_that_does_not_exist(tmp_path, capsys):
    path, _ = _lab_rig(tmp_path, **{"channel: can1": "channel: nosuchcan7"})
    assert main(["devices", "check", "--rig", str(path)]) == 1
    out = capsys.readouterr().out
    hint = next(line for line in out.splitlines() if line.startswith("hint: force: "))
    assert "bus 'ft' (socketcan channel 'nosuchcan7')" in hint
    # Errno 97 here (no SocketCAN); Errno 19 (no such device) on a Linux with CAN
    assert "modprobe can_raw" in hint
    assert "FAIL: " in _rows(out)["stage_x1"]  # the other bus is reported as well


@pytest.mark.parametrize(
    ("code", "text", "expected"),
    [
        (errno.ENODEV, "No such device", "no interface 'can0': plug in the adapter"),
        (errno.ENETDOWN, "Network is down", "the interface is down: `sudo ip link set can0 up"),
        (errno.EPERM, "Operation not permitted", "run as a user with CAP_NET_RAW"),
        (errno.EAFNOSUPPORT, "Address family not supported", "this kernel has no SocketCAN"),
    ],
)
def test_bus_hints_by_error_number(tmp_path, code, text, expected):
    path, _ = _lab_rig(tmp_path)
    with Rig.load(path, keep_going=True) as rig:
        fault = DeviceFault("stage_x1", "backend could not be created")
        fault.__cause__ = OSError(code, text)
        hint = failure_hint(rig, "stage_x1", fault)
    assert hint.startswith("bus 'motion' (socketcan channel 'can0')")
    assert expected in hint
    if code in (errno.ENODEV, errno.ENETDOWN):
        assert "type can bitrate 1000000" in hint


def test_missing_eds_hint(tmp_path):
    path, _ = _lab_rig(tmp_path)
    with Rig.load(path, keep_going=True) as rig:
        fault = DeviceFault("stage_x1", "backend could not be created")
        fault.__cause__ = FileNotFoundError("EDS file '/opt/lab/x.eds' not found")
        hint = failure_hint(rig, "stage_x1", fault)
    assert "/opt/lab/x.eds" in hint and "options.eds" in hint


def test_rig_without_keep_going_still_raises(tmp_path):
    path, _ = _lab_rig(tmp_path)
    with pytest.raises(DeviceFault, match="stage_x1: backend 'canopen_cia402' could not be"):
        Rig.load(path)
