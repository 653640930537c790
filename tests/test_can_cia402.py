"""The CiA 402 stage backend against the CiA 402 drive emulator, over a virtual CAN bus.

Every test builds a rig through ``Rig.from_text`` (buses, simulation,
emulators, devices) on its own virtual channel. The expected-frames tests
compare the exact frames on the bus (a :class:`BusSniffer`) with those the
protocol prescribes, in the spirit of PyMeasure's ``expected_protocol``.
"""

from __future__ import annotations

import math
import re
import struct
import time
import uuid

import pytest
import yaml
from scripted_bus import SYNC, pdo_mapping, sdo_download, sdo_upload

from hapticlab.config import ConfigError
from hapticlab.devices.can import cia402_objects as co
from hapticlab.devices.can.bus import rig_bus_loads
from hapticlab.devices.can.sniffer import BusSniffer, Frame
from hapticlab.devices.lifecycle import DeviceFault, LifecycleState
from hapticlab.rig import Rig

pytestmark = pytest.mark.emulated

DT = 1e-3
"""Control period of the test rigs, s (rate_hz 1000)."""

TWO_PDOS = {
    "rpdo": [["controlword", "target_position"], ["velocity_offset"]],
    "tpdo": [["statusword", "position_actual"], ["velocity_actual", "following_error"]],
}


# ---------------------------------------------------------------------- helpers
def rig_text(channel, x1=None, x2=None, emu1=None, emu2=None, start=(0.0, -0.15)):
    """A two-drive CAN rig with a simulated force sensor (YAML text)."""
    spec = {
        "rig": "can-test",
        "clock": "simulated",
        "rate_hz": 1 / DT,
        "apparatus": {
            "stages": ["stage_x1", "stage_x2"],
            "force_sensor": "force",
            "motion_capture": None,
        },
        "simulation": {
            "seed": 0,
            "physics_rate_hz": 4000,
            "participant": "none",
            "start_position": list(start),
        },
        "buses": {"motion": {"interface": "virtual", "channel": channel}},
        "emulators": {
            "drive_x1": {
                "kind": "cia402_drive",
                "bus": "motion",
                "options": {"node_id": 1, "axis": 0, **(emu1 or {})},
            },
            "drive_x2": {
                "kind": "cia402_drive",
                "bus": "motion",
                "options": {"node_id": 2, "axis": 1, **(emu2 or {})},
            },
        },
        "devices": {
            "stage_x1": {
                "kind": "stage",
                "backend": "canopen_cia402",
                "options": {"bus": "motion", "node_id": 1, **(x1 or {})},
            },
            "stage_x2": {
                "kind": "stage",
                "backend": "canopen_cia402",
                "options": {"bus": "motion", "node_id": 2, **(x2 or {})},
            },
            "force": {"kind": "force_sensor", "backend": "simulated"},
        },
    }
    return yaml.safe_dump(spec, sort_keys=False)


@pytest.fixture
def make_rig():
    """``make_rig(**kw) -> (rig, channel)`` on a fresh virtual channel; shut down after."""
    rigs = []

    def make(**kw):
        channel = f"cia402-{uuid.uuid4().hex[:12]}"
        rig = Rig.from_text(rig_text(channel, **kw))
        rigs.append(rig)
        return rig, channel

    yield make
    for rig in rigs:
        rig.shutdown()


def frames(exchanges) -> list[Frame]:
    """The frames of scripted exchanges (``tests/scripted_bus.py``) in bus order."""
    return [f for sent, replies in exchanges for f in (sent, *replies)]


def sdo_read(node, index, sub, value: bytes):
    """Frames of an expedited SDO upload (CiA 301): request and response."""
    return frames(sdo_upload(node, index, sub, value))


def sdo_write(node, index, sub, value: bytes):
    """Frames of an expedited SDO download (CiA 301): request and response."""
    return frames(sdo_download(node, index, sub, value))


def sdo_read_string(node, index, text: str):
    """Frames of a segmented SDO upload of a string."""
    head = struct.pack("<HB", index, 0)
    data = text.encode()
    frames = sdo_read(node, index, 0, b"")[:1]
    frames.append(Frame(0x580 + node, b"\x41" + head + struct.pack("<I", len(data))))
    for k, start in enumerate(range(0, len(data), 7)):
        chunk = data[start : start + 7]
        toggle = 0x10 * (k % 2)
        last = 0x01 if start + 7 >= len(data) else 0
        frames.append(Frame(0x600 + node, bytes([0x60 | toggle]) + bytes(7)))
        response = bytes([toggle | (7 - len(chunk)) << 1 | last]) + chunk.ljust(7, b"\0")
        frames.append(Frame(0x580 + node, response))
    return frames


def u8(v):
    return struct.pack("<B", v)


def u16(v):
    return struct.pack("<H", v)


def u32(v):
    return struct.pack("<I", v)


def pdo_save(node, number, cob_id, entries, tx=False):
    """Frames of canopen's ``PdoMap.save``: disable, type 1, mapping, enable (CiA 301)."""
    comm = (0x1800 if tx else 0x1400) + number - 1
    return frames(pdo_mapping(node, comm, cob_id, entries, rtr_off=tx))


def pdo(cob_id, fmt, *values):
    return Frame(cob_id, struct.pack("<" + fmt, *values))


def up(rig, *names):
    """Configure and activate the named stages (default both)."""
    for name in names or ("stage_x1", "stage_x2"):
        rig.device(name).bring_up()


def run_until(predicate, timeout_s=1.0):
    """Wait (wall time) until ``predicate()``; True if it came."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.005)
    return predicate()


# ---------------------------------------------------------------------- expected frames
def test_configure_sends_the_expected_sdo_frames(make_rig):
    rig, channel = make_rig()
    x1 = rig.device("stage_x1")
    with BusSniffer(channel) as sniffer:
        x1.configure()
        x1.activate()
        frames = sniffer.frames(ids={0x000, 0x601, 0x581})
        bootups = sniffer.frames(ids={0x701})
    name = "hapticlab emulated CiA 402 drive"
    expected = [Frame(0x000, bytes([0x82, 1]))]  # NMT reset communication, node 1
    expected += sdo_read(1, 0x1000, 0, u32(0x00020192))  # device type: CiA 402 servo
    expected += sdo_read(1, 0x1018, 1, u32(0xAB))
    expected += sdo_read(1, 0x1018, 2, u32(0x402))
    expected += sdo_read(1, 0x1018, 3, u32(1))
    expected += sdo_read(1, 0x1018, 4, u32(1))
    expected += sdo_read(1, 0x6502, 0, u32(0xA0))  # CSP and homing
    expected += sdo_read_string(1, 0x1008, name)
    expected += sdo_write(1, 0x1017, 0, u16(100))  # heartbeat 100 ms
    expected += sdo_write(1, 0x1006, 0, u32(1000))  # cycle period 1000 µs
    expected += sdo_write(1, 0x6065, 0, u32(5000))  # following error window 5 mm
    expected += pdo_save(1, 1, 0x201, [0x60400010, 0x607A0020])
    expected += pdo_save(1, 2, 0x301, [])
    expected += pdo_save(1, 1, 0x181, [0x60410010, 0x60640020], tx=True)
    expected += pdo_save(1, 2, 0x281, [], tx=True)
    expected += [Frame(0x000, bytes([0x01, 1]))]  # NMT start
    expected += sdo_write(1, 0x6060, 0, u8(8))  # activate: CSP
    expected += sdo_read(1, 0x6061, 0, u8(8))
    assert frames == expected
    assert bootups[0] == Frame(0x701, b"\x00")  # the boot-up message
    assert x1.identity["vendor_id"] == "0x000000AB"
    assert x1.identity["model"] == name
    assert x1.identity["node_id"] == "1"


def test_state_walk_frames_and_statuswords(make_rig):
    rig, channel = make_rig(start=(0.0123, -0.15))
    up(rig, "stage_x1")
    x1 = rig.device("stage_x1")
    counts = 12300  # 0.0123 m of a 1 µm encoder
    with BusSniffer(channel) as sniffer:
        x1.enable()
        frames = sniffer.frames(ids={0x080, 0x181, 0x201})
    rx = [pdo(0x201, "Hi", cw, counts) for cw in (0x00, 0x06, 0x07, 0x0F)]
    tx = [pdo(0x181, "Hi", sw, counts) for sw in (0x0240, 0x0231, 0x0233, 0x1237)]
    expected = [SYNC, tx[0], rx[0], SYNC, tx[0]]  # target := actual; the walk starts
    for k in (1, 2, 3):  # shutdown, switch on, enable operation: one SYNC each
        expected += [rx[k], SYNC, tx[k]]
    assert frames == expected
    assert rig.emulators["drive_x1"].state == "OPERATION ENABLED"


def test_one_cycle_frames(make_rig):
    rig, channel = make_rig(x1=TWO_PDOS, start=(0.0123, -0.15))
    up(rig, "stage_x1")
    x1 = rig.device("stage_x1")
    x1.enable()
    with BusSniffer(channel) as sniffer:
        x1.command_position(0.0123, 0.0)
        feedback = x1.read()
        x1.command_position(0.0123, 0.02)  # velocity offset 0.02 m/s in 0.1 counts/s
        frames = sniffer.frames(ids={0x080, 0x181, 0x281, 0x201, 0x301})
    assert frames == [
        Frame(0x201, bytes.fromhex("0f00 0c300000")),  # controlword, 12300 counts
        Frame(0x301, bytes.fromhex("00000000")),
        SYNC,
        Frame(0x181, bytes.fromhex("3712 0c300000")),  # OPERATION ENABLED, CSP following
        Frame(0x281, bytes(8)),  # velocity 0, following error 0
        Frame(0x201, bytes.fromhex("0f00 0c300000")),
        Frame(0x301, struct.pack("<i", 200_000)),  # 0.02 m/s = 2e4 counts/s = 2e5 units
    ]
    assert feedback.position == pytest.approx(0.0123, abs=1e-12)
    assert feedback.enabled and feedback.fault is None


# ---------------------------------------------------------------------- power states
def test_state_walk_to_operation_enabled_and_back(make_rig):
    rig, _ = make_rig()
    up(rig)
    x1, x2 = rig.stages
    drive = rig.emulators["drive_x1"]
    assert drive.state == "SWITCH ON DISABLED"
    assert not x1.read().enabled
    x1.enable()
    assert drive.state == "OPERATION ENABLED"
    assert x1.read().enabled
    assert rig.emulators["drive_x2"].state == "SWITCH ON DISABLED"  # only x1 walked
    x1.disable()
    assert drive.state == "SWITCH ON DISABLED"
    assert not x1.read().enabled
    x1.enable()
    rig.bring_down()  # deactivate disables
    assert drive.state == "SWITCH ON DISABLED"
    assert run_until(lambda: drive.nmt_state == "STOPPED")


def test_controlword_by_sdo_when_not_mapped(make_rig):
    lab = {"rpdo": [["target_position", "velocity_offset"]]}  # as devices/emulated.yaml
    rig, channel = make_rig(x1=lab, start=(0.0123, -0.15))
    up(rig, "stage_x1")
    x1 = rig.device("stage_x1")
    with BusSniffer(channel) as sniffer:
        x1.enable()
        frames = sniffer.frames(ids={0x601, 0x201})
    writes = [f for f in frames if f.can_id == 0x601]
    assert writes == [sdo_write(1, 0x6040, 0, u16(cw))[0] for cw in (0x06, 0x07, 0x0F)]
    assert frames[0] == pdo(0x201, "ii", 12300, 0)  # target := actual, before the walk
    assert rig.emulators["drive_x1"].state == "OPERATION ENABLED"
    x1.read()
    x1.command_position(0.0124, 0.01)
    rig.clock.sleep(DT)
    assert x1.read().enabled
    x1.disable()
    assert rig.emulators["drive_x1"].state == "SWITCH ON DISABLED"


def test_stuck_walk_names_the_state(make_rig):
    rig, _ = make_rig(x1={"state_timeout_s": 0.1, "sync_wait_s": 0.01})
    up(rig, "stage_x1")
    x1 = rig.device("stage_x1")
    assert not x1.read().enabled
    rig.emulators["drive_x1"].drop_tpdo(10**6)  # from now on the drive never answers SYNC
    message = "stuck in SWITCH ON DISABLED .* to OPERATION ENABLED; no TPDO answered"
    with pytest.raises(DeviceFault, match=message):
        x1.enable()
    assert x1.state is LifecycleState.FAULT


def test_every_read_answers_this_cycles_sync(make_rig):
    # x2's walk sends SYNCs x1 never uses; x1 must still get this cycle's data
    rig, _ = make_rig()
    up(rig)
    x1, x2 = rig.stages
    x1.enable()
    x2.enable()
    for _ in range(5):
        rig.clock.sleep(DT)
        f1, f2 = x1.read(), x2.read()
        assert f1.timestamp == f2.timestamp == rig.clock.now()


# ---------------------------------------------------------------------- CSP following
def follow(rig, cycles=600, amplitude=0.02, frequency=2.0):
    """Drive x1 along a raised cosine (x2 holds); the errors against the reference of
    the previous cycle (the CSP delay: a setpoint acts at the next SYNC)."""
    x1, x2 = rig.stages
    x1.enable()
    x2.enable()
    clock = rig.clock
    t0 = clock.now()
    w = 2 * math.pi * frequency

    def ref(t):
        return amplitude * (1 - math.cos(w * t)) / 2, amplitude * w / 2 * math.sin(w * t)

    errors, velocity_errors = [], []
    for k in range(cycles):
        f1, f2 = x1.read(), x2.read()
        t = f1.timestamp - t0
        if k > 2:
            errors.append(f1.position - ref(t - DT)[0])
            velocity_errors.append(f1.velocity - ref(t - DT)[1])
        assert f1.fault is None and f2.fault is None
        x1.command_position(*ref(clock.now() + DT - t0))
        x2.command_position(-0.15, 0.0)
        clock.sleep(DT)
    return max(map(abs, errors)), max(map(abs, velocity_errors))


def test_csp_following_default_mapping(make_rig):
    # measured: 12.5 µm and 3.2 mm/s (velocity from position differences) at
    # 0.126 m/s peak; without the one-cycle delay the error is about v * dt = 126 µm
    rig, _ = make_rig()
    up(rig)
    position_error, velocity_error = follow(rig)
    assert position_error < 25e-6
    assert velocity_error < 6e-3


def test_csp_following_with_velocity_offset(make_rig):
    # measured: 1.5 µm and 2.2 mm/s with the velocity feed-forward (0x60B1) mapped
    rig, _ = make_rig(x1=TWO_PDOS)
    up(rig)
    position_error, velocity_error = follow(rig)
    assert position_error < 4e-6
    assert velocity_error < 5e-3


# ---------------------------------------------------------------------- faults
def read_for(device, seconds: float) -> list:
    """Read ``device`` every millisecond for ``seconds`` of wall time, as a control loop."""
    out = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        out.append(device.read())
        time.sleep(0.001)
    return out


def test_heartbeat_loss_is_a_fault_and_reset_clears_it(make_rig):
    # The emulated drive's heartbeat is produced on a thread in wall time. The longest
    # silence seen by reads every 1 ms over 4 s with 20 ms heartbeats was 31 ms on a quiet
    # machine and 49 ms with two CPU hogs on two cores: a limit of 7.5 x 20 = 150 ms is
    # three times that.
    rig, _ = make_rig(x1={"heartbeat_ms": 20, "heartbeat_timeout_factor": 7.5})
    up(rig, "stage_x1")
    x1 = rig.device("stage_x1")
    drive = rig.emulators["drive_x1"]
    assert all(f.fault is None for f in read_for(x1, 0.2))  # heartbeats every 20 ms
    drive.stop_heartbeat()
    feedback = None
    end = time.monotonic() + 10.0  # liveness only: the loss comes after 150 ms of reads
    while time.monotonic() < end:
        feedback = x1.read()
        if feedback.fault is not None:
            break
        time.sleep(0.001)
    found = re.search(r"drive stage_x1 \(node 1\): heartbeat lost for (\d+) ms", feedback.fault)
    assert found is not None, feedback.fault
    assert int(found.group(1)) >= 150
    assert x1.state is LifecycleState.FAULT
    drive.resume_heartbeat()
    x1.reset()
    x1.bring_up()
    assert x1.read().fault is None


def test_a_gap_between_reads_is_not_a_heartbeat_loss(make_rig):
    """The master cannot tell a drive's silence from its own scheduling gap (a busy host
    runs neither the reader nor the bus thread): between two reads at most one
    heartbeat period counts as silence."""
    # lost after 150 ms of silence; the margin after the gap is the other test's
    rig, _ = make_rig(x1={"heartbeat_ms": 20, "heartbeat_timeout_factor": 7.5})
    up(rig, "stage_x1")
    x1 = rig.device("stage_x1")
    drive = rig.emulators["drive_x1"]
    assert x1.read().fault is None
    drive.stop_heartbeat()
    time.sleep(0.6)  # no read for 30 heartbeat periods, no heartbeat either
    assert x1.read().fault is None  # counted as one period of silence, not 600 ms
    drive.resume_heartbeat()
    assert all(f.fault is None for f in read_for(x1, 0.1))


def test_drive_fault_sends_emcy_and_reset_clears_it(make_rig):
    rig, _ = make_rig()
    up(rig)
    x1 = rig.device("stage_x1")
    x1.enable()
    drive = rig.emulators["drive_x1"]
    drive.inject_drive_fault(0x2310, "overcurrent")
    assert run_until(lambda: x1.backend._emcy_text is not None)
    feedback = x1.read()
    assert "EMCY 0x2310 (Current" in feedback.fault
    assert not feedback.enabled
    assert x1.state is LifecycleState.FAULT
    assert drive.state == "FAULT"
    assert drive.world.stage_fault(0) == "overcurrent"
    x1.reset()  # fault-reset edge, latches cleared
    assert drive.state == "SWITCH ON DISABLED"
    assert drive.world.stage_fault(0) is None
    x1.bring_up()
    x1.enable()
    feedback = x1.read()
    assert feedback.enabled and feedback.fault is None


def test_enable_in_fault_is_refused(make_rig):
    rig, _ = make_rig()
    up(rig, "stage_x1")
    x1 = rig.device("stage_x1")
    rig.emulators["drive_x1"].inject_drive_fault()
    with pytest.raises(DeviceFault, match="drive in FAULT .*reset the fault first"):
        x1.enable()
    # disable is the safe stop: it never refuses a faulted drive
    x1.backend.disable()


def test_world_fault_and_following_error_become_emcy(make_rig):
    rig, _ = make_rig(x1={"following_error_window_m": 0.001})
    up(rig)
    x1, x2 = rig.stages
    x1.enable()
    x2.enable()
    drive1, drive2 = rig.emulators["drive_x1"], rig.emulators["drive_x2"]
    with drive1.world.lock:
        drive1.world.inject_stage_fault(1, "encoder cable")  # the world's x2 axis
    feedback = x2.read()  # the SYNC on which the drive notices (EMCY before TPDO)
    assert "EMCY 0x1000 (Generic Error)" in feedback.fault
    assert x2.fault_reason == feedback.fault
    assert drive2.state == "FAULT"
    x1.read()
    x1.command_position(0.004, 0.0)  # 4 mm in one cycle: beyond the 1 mm window
    assert "EMCY 0x8611 (Monitoring: following error)" in x1.read().fault
    assert drive1.state == "FAULT"


def test_sdo_timeout_in_configure_names_the_operation(make_rig):
    # 0.1 s: four times the longest answer measured with two CPU hogs on two cores (25 ms)
    rig, _ = make_rig(x1={"sdo_timeout_s": 0.1})
    rig.emulators["drive_x1"].mute_sdo(True)
    x1 = rig.device("stage_x1")
    message = r"SDO read 0x1000 \(device type\) from node 1 timed out after 0.1 s"
    with pytest.raises(DeviceFault, match=message):
        x1.configure()
    assert x1.state is LifecycleState.FAULT
    rig.emulators["drive_x1"].mute_sdo(False)
    x1.reset()
    x1.bring_up()  # the node was removed and is added again
    assert x1.state is LifecycleState.ACTIVE


def test_sdo_timeout_in_activate_names_the_operation(make_rig):
    rig, _ = make_rig(x1={"sdo_timeout_s": 0.1})  # see the test above
    x1 = rig.device("stage_x1")
    x1.configure()
    rig.emulators["drive_x1"].mute_sdo(True)
    message = r"SDO write 0x6060 \(modes of operation = 8 .*\) to node 1 timed out"
    with pytest.raises(DeviceFault, match=message):
        x1.activate()


def test_no_boot_up_is_a_clear_error(make_rig):
    rig, _ = make_rig(x2={"node_id": 5, "boot_timeout_s": 0.05})
    with pytest.raises(DeviceFault, match=r"drive stage_x2 \(node 5\): no boot-up message"):
        rig.device("stage_x2").configure()


def test_missing_tpdo_keeps_the_timestamp(make_rig):
    rig, _ = make_rig(x1={"sync_wait_s": 0.1})  # 4 x the 25 ms answer measured under load
    up(rig, "stage_x1")
    x1 = rig.device("stage_x1")
    clock = rig.clock
    clock.sleep(DT)
    first = x1.read().timestamp
    assert first == clock.now()
    rig.emulators["drive_x1"].drop_tpdo(3)
    for _ in range(3):
        clock.sleep(DT)
        assert x1.read().timestamp == first  # no answer: the old SYNC's time
    clock.sleep(DT)
    assert x1.read().timestamp == clock.now()  # answers again


# ---------------------------------------------------------------------- units
def test_direction_and_offset_map_counts(make_rig):
    units = {"direction": -1, "offset_m": 0.05, "counts_per_metre": 2e6}
    rig, channel = make_rig(x1=units, emu1=units, start=(0.01, -0.15))
    up(rig, "stage_x1")
    x1 = rig.device("stage_x1")
    x1.enable()
    with BusSniffer(channel) as sniffer:
        feedback = x1.read()
        x1.command_position(0.0101, 0.0)
        frames = sniffer.frames(ids={0x181, 0x201})
    counts = round((0.01 - 0.05) * 2e6 * -1)  # +80000
    target = round((0.0101 - 0.05) * 2e6 * -1)  # +79800
    assert frames == [pdo(0x181, "Hi", 0x1237, counts), pdo(0x201, "Hi", 0x0F, target)]
    assert feedback.position == pytest.approx(0.01, abs=1e-12)
    for k in range(1, 201):  # 10 mm in 0.2 s
        x1.read()
        x1.command_position(0.01 + 0.01 * k / 200, 0.0)
        rig.clock.sleep(DT)
    for _ in range(100):
        x1.read()
        x1.command_position(0.02, 0.0)
        rig.clock.sleep(DT)
    assert x1.read().position == pytest.approx(0.02, abs=1e-6)
    world = rig.emulators["drive_x1"].world
    assert world.record_at(rig.clock.now())[1] == pytest.approx(0.02, abs=1e-6)


def test_homing_clears_the_power_on_offset(make_rig):
    rig, _ = make_rig(emu1={"power_on_offset_m": 0.01}, start=(0.002, -0.15))
    up(rig, "stage_x1")
    x1 = rig.device("stage_x1")
    assert x1.read().position == pytest.approx(0.012, abs=1e-9)
    x1.home()
    feedback = x1.read()
    assert feedback.position == pytest.approx(0.002, abs=1e-9)
    assert feedback.enabled
    assert rig.emulators["drive_x1"].mode == co.MODE_CSP
    x1.command_position(0.002, 0.0)  # holds: no jump after homing
    rig.clock.sleep(DT)
    assert x1.read().position == pytest.approx(0.002, abs=1e-6)


# ---------------------------------------------------------------------- options and budget
def test_bad_options_in_the_rig_file():
    channel = f"cia402-{uuid.uuid4().hex[:12]}"
    text = rig_text(channel, x1={"rpdo": [["controlword", "target_position", "velocity_offset"]]})
    with pytest.raises(ConfigError, match="devices.stage_x1.options.rpdo.*needs 10 bytes"):
        Rig.from_text(text)
    text = rig_text(channel, x2={"node_id": 1})
    with pytest.raises(ConfigError, match="node 1 on bus 'motion' is already used by stage_x1"):
        Rig.from_text(text)


def test_bus_load_is_declared(make_rig):
    rig, _ = make_rig()
    (load,) = rig_bus_loads(rig.context)
    labels = {(t.device, t.label): t for t in load.traffic}
    assert labels[("stage_x1", "RPDO1")].dlc == 6
    assert labels[("stage_x2", "TPDO1")].per_second == 1000
    assert labels[("stage_x1", "heartbeat")].per_second == 10
    assert ("SYNC", "SYNC") in {(t.device, t.label) for t in load.traffic}
    assert 0.4 < load.fraction < 0.6  # 2 x (RPDO + TPDO) of 6 bytes at 1 kHz + SYNC
    channel = f"cia402-{uuid.uuid4().hex[:12]}"
    with pytest.raises(ConfigError, match="exceeds 90 %"):
        Rig.from_text(rig_text(channel, x1=TWO_PDOS, x2=TWO_PDOS))


def test_emulator_refuses_a_remap_of_a_valid_pdo(make_rig):
    from canopen.sdo import SdoAbortedError

    rig, _ = make_rig()
    up(rig, "stage_x1")
    node = rig.device("stage_x1").backend.node
    with pytest.raises(SdoAbortedError) as info:
        node.sdo[0x1600][0].raw = 0  # RPDO1 is valid: CiA 301 forbids
    assert info.value.code == 0x08000022
    with pytest.raises(SdoAbortedError) as info:
        node.sdo[0x6060].raw = 3  # profile velocity: not supported
    assert info.value.code == 0x06090030


def test_emulator_identity_accepts_strings_and_the_eds_has_the_objects():
    import canopen

    from hapticlab.devices.emulators.cia402 import Cia402DriveEmulator

    o = Cia402DriveEmulator.Options(node_id=3, axis=1, vendor_id="0xAB", serial_number="1234")
    assert (o.vendor_id, o.serial_number) == (0xAB, 1234)
    od = canopen.import_od(str(co.packaged_eds()), 3)
    required = [0x1000, 0x1001, 0x1005, 0x1006, 0x1016, 0x1017, 0x1018, 0x1400, 0x1401]
    required += [0x1600, 0x1601, 0x1800, 0x1801, 0x1A00, 0x1A01, 0x603F, 0x6040, 0x6041]
    required += [0x6060, 0x6061, 0x6064, 0x6065, 0x606C, 0x607A, 0x607C, 0x6098, 0x60B1]
    required += [0x60F4, 0x6502]
    assert [f"0x{i:04X}" for i in required if i not in od] == []
    assert od[0x1400][1].default == 0x203  # $NODEID + 0x200
    assert od[0x1800][1].default == 0x40000183
