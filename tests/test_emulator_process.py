"""The emulators in their own process (``devices/emulated-rt.yaml``, ``kind: process``).

Each test loads the rig file with free ports (two xdist workers must not share
29536 and 22223), so the rig starts its own emulator process; the real backends
reach it over python-can's socketcand interface and QTM RT on 127.0.0.1. The
tests assert what the devices report and what the child process does, never a
wall-time rate (the process runs in real time; a busy machine slows it).
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from hapticlab.config import ConfigError
from hapticlab.devices.can import cia402_objects as co
from hapticlab.devices.check import check_rig, transport_lines
from hapticlab.rig import Rig

pytestmark = pytest.mark.emulated

ROOT = Path(__file__).resolve().parents[1]
RIG = ROOT / "devices" / "emulated-rt.yaml"

WAIT_S = 20.0
"""How long a child may take to go away on a busy machine, s."""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def rig_text(**drive_options) -> str:
    """devices/emulated-rt.yaml on free ports (and extra options for both drives)."""
    spec = yaml.safe_load(RIG.read_text())
    can_port, qtm_port = free_port(), free_port()
    for bus in spec["buses"].values():
        bus["options"]["port"] = can_port
    options = spec["emulators"]["hardware"]["options"]
    options["socketcand_port"] = can_port
    options["emulators"]["qtm"]["options"]["port"] = qtm_port
    for name in ("drive_x1", "drive_x2"):
        options["emulators"][name]["options"].update(drive_options)
    spec["devices"]["mocap"]["options"]["port"] = qtm_port
    return yaml.safe_dump(spec, sort_keys=False)


def gone(pid: int) -> bool:
    """The process ``pid`` has ended (a zombie nobody reaps counts as ended)."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except FileNotFoundError:
        return True
    return "\nState:\tZ" in status


def wait_gone(pid: int) -> bool:
    deadline = time.monotonic() + WAIT_S
    while time.monotonic() < deadline and not gone(pid):
        time.sleep(0.05)
    return gone(pid)


@pytest.fixture
def rig():
    rig = Rig.from_text(rig_text())
    yield rig
    rig.shutdown()


def test_every_device_checks_ok_over_socketcand_and_the_child_ends_with_the_rig(rig):
    process = rig.emulators["hardware"]
    assert rig.world is None  # the world is in the other process
    assert process.pid != os.getpid() and not gone(process.pid)
    assert process.ports["socketcand"] == rig.spec.buses["motion"]["options"]["port"]
    rows = check_rig(rig, reads=20)
    assert [(r.device, r.ok) for r in rows] == [
        ("stage_x1", True),
        ("stage_x2", True),
        ("force", True),
        ("mocap", True),
    ], [r.error for r in rows]
    port = process.ports["socketcand"]
    motion, ft = transport_lines(rig)
    assert motion.startswith(f"bus 'motion': socketcand 'motion' at 127.0.0.1:{port} (TCP); ")
    assert f"round trip socketcand echo 127.0.0.1:{port}: p50 " in motion
    assert ft.startswith("bus 'ft': socketcand 'ft'") and "p50" in ft
    pid = process.pid
    rig.shutdown()
    assert wait_gone(pid)


def test_the_participant_behind_the_process_answers(rig):
    participant = rig.simulated_participant
    assert participant is rig.emulators["hardware"].participant
    truth = participant.truth()
    assert truth["pi"].shape == (3,) and truth["l1"] > 0
    participant.reach([0.0, -0.1], 0.8)
    participant.hold([0.0, -0.1])
    participant.follow()


def test_a_silent_master_finds_its_drive_quick_stopped(rig):
    x1 = rig.device("stage_x1")
    x1.bring_up()
    x1.enable()
    for _ in range(5):
        x1.read()
        rig.clock.sleep(1e-3)
    time.sleep(1.0)  # 2 timeouts of the file's 0.5 s
    bus = rig.context.shared[("can_bus", "motion")]
    word = int.from_bytes(bus.network[1].sdo.upload(co.STATUSWORD, 0), "little")
    mask, value = co.STATES["QUICK STOP ACTIVE"]
    assert word & mask == value


def test_the_child_ends_when_its_master_is_killed():
    script = textwrap.dedent(
        f"""
        import os, signal, sys
        from hapticlab.rig import Rig
        rig = Rig.from_text({rig_text()!r})
        print(rig.emulators["hardware"].pid, flush=True)
        os.kill(os.getpid(), signal.SIGKILL)
        """
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    master = subprocess.run(  # noqa: S603
        [sys.executable, "-c", script], capture_output=True, text=True, env=env, timeout=300
    )
    assert master.returncode == -9, master.stderr
    child = int(master.stdout.split()[0])
    assert wait_gone(child)  # its stdin ended with the master


def test_an_external_process_served_by_hand(tmp_path):
    spec = yaml.safe_load(rig_text())
    spec["emulators"]["hardware"]["options"]["launch"] = "external"
    path = tmp_path / "rig.yaml"
    path.write_text(yaml.safe_dump(spec, sort_keys=False))
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    server = subprocess.Popen(  # noqa: S603
        [sys.executable, "-m", "hapticlab.cli", "emulators", "serve", "--rig", str(path)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        ready = server.stdout.readline()
        assert ready.startswith("hapticlab-emulators ready "), server.stderr.read()
        with Rig.load(path) as rig:
            assert rig.emulators["hardware"].pid is None  # not the rig's child
            x1 = rig.device("stage_x1")
            x1.bring_up()
            assert x1.read().fault is None
    finally:
        server.terminate()  # SIGTERM: it closes its servers and exits 0
        assert server.wait(WAIT_S) == 0


def test_a_world_without_participant_gives_no_link():
    spec = yaml.safe_load(rig_text())
    spec["emulators"]["hardware"]["options"]["simulation"]["participant"] = "none"
    with Rig.from_text(yaml.safe_dump(spec, sort_keys=False)) as rig:
        assert rig.emulators["hardware"].ports["socketcand"] > 0
        assert rig.simulated_participant is None  # as rig.world.participant on a world without


def test_a_bus_on_another_port_than_the_process_is_refused():
    spec = yaml.safe_load(rig_text())
    spec["buses"]["ft"]["options"]["port"] = 1
    with pytest.raises(ConfigError, match="port 1, the process serves socketcand_port"):
        Rig.from_text(yaml.safe_dump(spec, sort_keys=False))


def host_of(text: str, **options):
    """The emulator process's host of ``text``, built in this process (free ports)."""
    from hapticlab.config import parse_yaml
    from hapticlab.devices.emulators.process import EmulatorHost, EmulatorProcess
    from hapticlab.rig import parse_rig

    spec, sections, _, emulators = parse_rig(parse_yaml(text, "rig.yaml"))
    (opts,) = [o for cls, o, _ in emulators.values() if cls is EmulatorProcess]
    opts = opts.model_copy(update=options)
    return EmulatorHost(spec.rate_hz, sections, dict(sections["buses"]), opts)


@pytest.mark.parametrize("can_id", [0x000, 0x080], ids=["nmt", "sync"])
def test_the_world_stands_at_time_0_until_the_masters_first_nmt_or_sync(can_id):
    import can

    host = host_of(rig_text())
    try:
        time.sleep(0.3)  # the world's thread ticks every ms; no SYNC yet
        assert not host.world_started.is_set()
        host.world.sync()
        assert host.world.time == 0.0
        port = host.ports["socketcand"]
        with can.Bus(interface="socketcand", host="127.0.0.1", port=port, channel="motion") as bus:
            data = b"\x01\x00" if can_id == 0 else b""  # NMT: start all nodes
            bus.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))
            assert host.world_started.wait(WAIT_S)
            time.sleep(0.2)
            host.world.sync()
            assert 0.1 <= host.world.time < WAIT_S
    finally:
        host.close()


def test_world_start_serve_runs_the_world_from_the_start():
    host = host_of(rig_text(), world_start="serve")
    try:
        assert host.world_started.is_set()
        time.sleep(0.2)
        host.world.sync()
        assert host.world.time >= 0.1
    finally:
        host.close()


def drift_of_the_free_handle(participant_start: str) -> float:
    """How far (m) the disabled handle moves in the world's first 1.5 s, no cue given."""
    host = host_of(rig_text(), world_start="serve", participant_start=participant_start)
    try:
        assert host.world.participant.mode == participant_start
        with host.world.lock:
            x0 = host.world.present().position
            host.world.advance_to(host.world.time + 1.5)
            return float(np.hypot(*(host.world.present().position - x0)))
    finally:
        host.close()


def test_the_participant_holds_the_free_handle_still_until_the_first_sync():
    held, followed = drift_of_the_free_handle("hold"), drift_of_the_free_handle("follow")
    assert held < 0.01 < followed  # 4.6 mm vs 21 mm (seed 0)


def test_the_first_sync_lets_a_holding_participant_follow():
    import can

    host = host_of(rig_text())
    try:
        port = host.ports["socketcand"]
        with can.Bus(interface="socketcand", host="127.0.0.1", port=port, channel="motion") as bus:
            bus.send(can.Message(arbitration_id=0x000, data=b"\x01\x00", is_extended_id=False))
            assert host.world_started.wait(WAIT_S)
            time.sleep(0.3)
            assert host.world.participant.mode == "hold"  # NMT starts the world, not the arm
            bus.send(can.Message(arbitration_id=0x080, data=b"", is_extended_id=False))
            deadline = time.monotonic() + WAIT_S
            while host.world.participant.mode == "hold" and time.monotonic() < deadline:
                time.sleep(0.01)
            assert host.world.participant.mode == "follow"
    finally:
        host.close()
