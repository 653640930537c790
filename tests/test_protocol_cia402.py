"""The CiA 402 stage backend on a scripted bus: exact frames, no emulator, milliseconds.

Every byte below is written from the specifications, not from the code: CiA 301
for NMT, SDO, SYNC, PDO mapping, EMCY and the predefined connection set
(RPDO1/2 on 0x200/0x300 + node, TPDO1/2 on 0x180/0x280 + node, EMCY on
0x080 + node); CiA 402 for the objects (controlword 0x6040, statusword 0x6041,
modes 0x6060/0x6061, position actual 0x6064, following error window 0x6065,
velocity actual 0x606C, target position 0x607A, velocity offset 0x60B1,
following error 0x60F4, supported modes 0x6502), the statusword of each power
state and the controlword of each transition; and the packaged EDS (two RPDOs
and two TPDOs). See ``docs/devices-canopen.md`` and ``docs/testing.md``.
"""

from __future__ import annotations

import struct

import can
import pytest
from pydantic import ValidationError
from scripted_bus import (
    SYNC,
    Frame,
    ScriptedBus,
    bootup,
    nmt,
    pdo_mapping,
    scripted_context,
    sdo_abort,
    sdo_download,
    sdo_upload,
)

from hapticlab.devices.can import cia402_objects as co
from hapticlab.devices.can.cia402 import Cia402Error, Cia402StageBackend

pytestmark = pytest.mark.protocol

NODE = 1
HEARTBEAT_MS = 500
"""Long enough that no heartbeat is due while a test runs (none is scripted)."""

# CiA 402 statusword (0x6041) of the power states, with bit 4 (voltage enabled) and
# bit 9 (remote) set; bit 12 in CSP: the drive follows the target
SW_SWITCH_ON_DISABLED = 0x0250  # x1xx 0000
SW_READY_TO_SWITCH_ON = 0x0231  # x01x 0001
SW_SWITCHED_ON = 0x0233  # x01x 0011
SW_OPERATION_ENABLED = 0x1237  # x01x 0111, bit 12
SW_FAULT = 0x0218  # x0xx 1000

# CiA 402 controlword (0x6040) of the transitions
CW_DISABLE_VOLTAGE, CW_SHUTDOWN, CW_SWITCH_ON, CW_ENABLE_OPERATION = 0x00, 0x06, 0x07, 0x0F
CW_FAULT_RESET = 0x80

TWO_PDOS = {
    "rpdo": [["controlword", "target_position"], ["velocity_offset"]],
    "tpdo": [["statusword", "position_actual"], ["velocity_actual", "following_error"]],
}


def u8(v: int) -> bytes:
    return struct.pack("<B", v)


def u16(v: int) -> bytes:
    return struct.pack("<H", v)


def u32(v: int) -> bytes:
    return struct.pack("<I", v)


def rpdo1(controlword: int, target: int) -> Frame:
    """RPDO1 (0x200 + node): controlword UNSIGNED16, target position INTEGER32."""
    return Frame(0x200 + NODE, struct.pack("<Hi", controlword, target))


def tpdo1(statusword: int, position: int) -> Frame:
    """TPDO1 (0x180 + node): statusword UNSIGNED16, position actual INTEGER32."""
    return Frame(0x180 + NODE, struct.pack("<Hi", statusword, position))


def configure_script(two_pdos: bool = False) -> list:
    """NMT reset communication to NMT start, for node 1 at 1 kHz (cycle 1000 µs), a 1 µm
    encoder and the default following-error window of 5 mm (5000 counts)."""
    s = [(nmt(0x82, NODE), [bootup(NODE)])]  # reset communication; boot-up answers
    s += sdo_upload(NODE, 0x1000, 0, u32(0x00020192))  # device type: profile 402, servo
    s += sdo_upload(NODE, 0x1018, 1, u32(0x000000AB))  # vendor-ID
    s += sdo_upload(NODE, 0x1018, 2, u32(0x00000402))  # product code
    s += sdo_upload(NODE, 0x1018, 3, u32(0x00010000))  # revision number
    s += sdo_upload(NODE, 0x1018, 4, u32(4711))  # serial number
    s += sdo_upload(NODE, 0x6502, 0, u32(0x000000A0))  # supported modes: CSP (7), homing (5)
    request = sdo_upload(NODE, 0x1008, 0, b"")[0][0]  # device name: none, abort 0x06020000
    s += [(request, [sdo_abort(NODE, 0x1008, 0, 0x06020000)])]
    s += sdo_download(NODE, 0x1017, 0, u16(HEARTBEAT_MS))  # producer heartbeat time
    s += sdo_download(NODE, 0x1006, 0, u32(1000))  # communication cycle period, µs
    s += sdo_download(NODE, 0x6065, 0, u32(5000))  # following error window, counts
    controlword, target, velocity_offset = 0x60400010, 0x607A0020, 0x60B10020
    statusword, position, velocity, following = 0x60410010, 0x60640020, 0x606C0020, 0x60F40020
    rpdo2 = [velocity_offset] if two_pdos else []
    tpdo2 = [velocity, following] if two_pdos else []
    s += pdo_mapping(NODE, 0x1400, 0x201, [controlword, target], rtr_off=False)
    s += pdo_mapping(NODE, 0x1401, 0x301, rpdo2, rtr_off=False)
    s += pdo_mapping(NODE, 0x1800, 0x181, [statusword, position], rtr_off=True)
    s += pdo_mapping(NODE, 0x1801, 0x281, tpdo2, rtr_off=True)
    s += [(nmt(0x01, NODE), [])]  # start remote node
    return s


ACTIVATE = [
    *sdo_download(NODE, 0x6060, 0, u8(8)),  # modes of operation: cyclic synchronous position
    *sdo_upload(NODE, 0x6061, 0, u8(8)),  # modes of operation display
]


def enable_script(counts: int, two_pdos: bool = False) -> list:
    """Target := actual (and velocity offset 0), then shutdown, switch on, enable
    operation: one SYNC each, answered by every synchronous TPDO."""
    still = [Frame(0x280 + NODE, bytes(8))] if two_pdos else []  # TPDO2: velocity 0, error 0
    s = [(SYNC, [tpdo1(SW_SWITCH_ON_DISABLED, counts), *still])]  # the actual position
    s += [(rpdo1(CW_DISABLE_VOLTAGE, counts), [])]  # target := actual, before any transition
    if two_pdos:
        s += [(Frame(0x300 + NODE, bytes(4)), [])]  # RPDO2: velocity offset 0
    s += [(SYNC, [tpdo1(SW_SWITCH_ON_DISABLED, counts), *still])]
    for command, answer in (
        (CW_SHUTDOWN, SW_READY_TO_SWITCH_ON),
        (CW_SWITCH_ON, SW_SWITCHED_ON),
        (CW_ENABLE_OPERATION, SW_OPERATION_ENABLED),
    ):
        s += [(rpdo1(command, counts), []), (SYNC, [tpdo1(answer, counts), *still])]
    return s


def make_stage(bus: ScriptedBus, **options) -> Cia402StageBackend:
    o = Cia402StageBackend.Options(bus="motion", node_id=NODE, heartbeat_ms=HEARTBEAT_MS, **options)
    return Cia402StageBackend(o, scripted_context(bus, "stage_x1"))


def enabled_stage(bus: ScriptedBus, counts: int = 12300, **options) -> Cia402StageBackend:
    two = options.get("rpdo") is not None
    bus.expect(configure_script(two) + ACTIVATE + enable_script(counts, two))
    stage = make_stage(bus, **options)
    stage.configure()
    stage.activate()
    stage.enable()
    bus.done()
    return stage


# ---------------------------------------------------------------------- NMT and SDO
def test_configure_and_activate_frames_and_identity():
    with ScriptedBus(configure_script() + ACTIVATE) as bus:
        stage = make_stage(bus)
        identity = stage.configure()
        stage.activate()
    assert identity["vendor_id"] == "0x000000AB"
    assert identity["product_code"] == "0x00000402"
    assert identity["model"] == "product 0x00000402"  # no device name (SDO abort)
    assert identity["serial"] == "4711"


def test_a_drive_that_is_not_cia402_is_refused():
    script = [(nmt(0x82, NODE), [bootup(NODE)])]
    script += sdo_upload(NODE, 0x1000, 0, u32(0x00000191))  # profile 401: I/O module
    with ScriptedBus(script) as bus:
        with pytest.raises(Cia402Error, match="not a CiA 402 drive .*0x00000191"):
            make_stage(bus).configure()


def test_an_sdo_abort_names_the_operation():
    script = configure_script()
    request = sdo_download(NODE, 0x6060, 0, u8(8))[0][0]
    script += [(request, [sdo_abort(NODE, 0x6060, 0, 0x06090030)])]  # value range exceeded
    with ScriptedBus(script) as bus:
        stage = make_stage(bus)
        stage.configure()
        with pytest.raises(Cia402Error, match=r"SDO write 0x6060 .* refused .*0x06090030"):
            stage.activate()


# ---------------------------------------------------------------------- power state machine
def test_enable_walks_the_state_machine_one_sync_per_step_and_deactivate_disables(bus):
    stage = enabled_stage(bus)
    # deactivate: disable voltage by RPDO, confirmed at the next SYNC; NMT pre-operational
    bus.expect(
        [(rpdo1(CW_DISABLE_VOLTAGE, 12300), []), (SYNC, [tpdo1(SW_SWITCH_ON_DISABLED, 12300)])]
    )
    bus.expect([(nmt(0x80, NODE), [])])
    stage.deactivate()
    bus.done()


def test_cleanup_disables_and_stops_the_node(bus):
    stage = enabled_stage(bus)
    bus.expect(
        [(rpdo1(CW_DISABLE_VOLTAGE, 12300), []), (SYNC, [tpdo1(SW_SWITCH_ON_DISABLED, 12300)])]
    )
    bus.expect([(nmt(0x02, NODE), [])])  # stop remote node
    stage.cleanup()
    bus.done()
    assert stage.node is None


# ---------------------------------------------------------------------- cyclic data
def test_setpoint_rpdos_and_feedback_tpdos_in_si_units(bus):
    stage = enabled_stage(bus, **TWO_PDOS)
    # 12.5 mm and 0.02 m/s: 12500 counts, velocity offset 0.02 m/s x 1e6 counts/m x 10
    # units per count/s (0.1 counts/s) = 200000
    bus.expect([(rpdo1(CW_ENABLE_OPERATION, 12500), [])])
    bus.expect([(Frame(0x301, struct.pack("<i", 200_000)), [])])
    stage.clock.sleep(0.001)
    stage.write_setpoint(0.0125, 0.02)
    # the SYNC: TPDO1 (statusword, 12490 counts) and TPDO2 (velocity actual 199000
    # units, following error 10 counts)
    tpdo2 = Frame(0x281, struct.pack("<ii", 199_000, 10))
    bus.expect([(SYNC, [tpdo1(SW_OPERATION_ENABLED, 12490), tpdo2])])
    feedback = stage.read()
    bus.done()
    assert feedback.position == pytest.approx(0.01249, abs=1e-12)
    assert feedback.velocity == pytest.approx(0.0199, abs=1e-12)
    assert feedback.enabled and feedback.fault is None
    assert feedback.timestamp == 0.001  # the clock time of the SYNC


def test_direction_and_offset_in_the_counts(bus):
    units = {"direction": -1, "offset_m": 0.05, "counts_per_metre": 2e6}
    # the window of 5 mm is 10000 counts of this encoder
    script = configure_script()
    window = sdo_download(NODE, 0x6065, 0, u32(5000))
    i = script.index(window[0])
    script[i] = sdo_download(NODE, 0x6065, 0, u32(10000))[0]
    bus.expect(script + ACTIVATE + enable_script(80000))
    stage = make_stage(bus, **units)
    stage.configure()
    stage.activate()
    stage.enable()
    # 0.0101 m: (0.0101 - 0.05) x 2e6 x -1 = 79800 counts
    bus.expect([(rpdo1(CW_ENABLE_OPERATION, 79800), [])])
    stage.write_setpoint(0.0101, 0.0)
    bus.expect([(SYNC, [tpdo1(SW_OPERATION_ENABLED, 80000)])])
    assert stage.read().position == pytest.approx(0.01, abs=1e-12)
    bus.done()


# ---------------------------------------------------------------------- faults
def test_emcy_is_a_fault_and_reset_sends_the_fault_reset_edge(bus):
    stage = enabled_stage(bus)
    # at the SYNC the drive reports EMCY 0x2310 (continuous over-current), error register
    # 0x03 (generic, current), then its TPDO in FAULT
    emcy = Frame(0x080 + NODE, bytes.fromhex("1023 03 0000000000"))
    bus.expect([(SYNC, [emcy, tpdo1(SW_FAULT, 12300)])])
    feedback = stage.read()
    assert not feedback.enabled
    assert "EMCY 0x2310" in feedback.fault and "error register 0x03" in feedback.fault
    # reset: statusword, fault reset (bit 7 rising), the drive leaves FAULT and sends
    # EMCY error reset (0x0000), then disable voltage
    error_reset = Frame(0x080 + NODE, bytes(8))
    bus.expect([(SYNC, [tpdo1(SW_FAULT, 12300)])])
    bus.expect([(rpdo1(CW_FAULT_RESET, 12300), [])])
    bus.expect([(SYNC, [error_reset, tpdo1(SW_SWITCH_ON_DISABLED, 12300)])])
    bus.expect([(rpdo1(CW_DISABLE_VOLTAGE, 12300), [])])
    stage.reset_fault()
    bus.expect([(SYNC, [tpdo1(SW_SWITCH_ON_DISABLED, 12300)])])
    assert stage.read().fault is None
    bus.done()


def test_statusword_fault_without_emcy_is_a_fault(bus):
    stage = enabled_stage(bus)
    bus.expect([(SYNC, [tpdo1(SW_FAULT, 12300)])])
    assert "in FAULT (statusword 0x0218)" in stage.read().fault
    bus.done()


# ---------------------------------------------------------------------- heartbeat
PERIOD = HEARTBEAT_MS / 1000
"""The heartbeat period written to 0x1017, s; the drive is lost after 3 periods (1.5 s)."""

STEP = 0.125
"""Reads of the heartbeat tests, s apart on the scripted clock (exact in binary)."""


def heartbeat(state: int = 0x05) -> Frame:
    """A heartbeat (CiA 301: 0x700 + node, the NMT state: 0x05 operational, 0 boot-up)."""
    return Frame(0x700 + NODE, bytes([state]))


class ScriptedClock:
    """The heartbeat monitor's wall clock, set by the test."""

    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def read_at(stage, bus, clock: ScriptedClock, t: float):
    """One control cycle at wall time ``t``: SYNC, TPDO1, the reading."""
    clock.t = t
    bus.expect([(SYNC, [tpdo1(SW_OPERATION_ENABLED, 12300)])])
    return stage.read()


@pytest.fixture
def monitored(bus):
    """An enabled stage whose heartbeat monitor reads a :class:`ScriptedClock`."""
    clock = ScriptedClock()
    bus.expect(configure_script() + ACTIVATE + enable_script(12300))
    stage = make_stage(bus)
    stage.heartbeat_clock = clock
    stage.configure()
    stage.activate()
    stage.enable()
    return stage, clock


def test_a_silent_drive_is_lost_after_three_periods_of_reads(bus, monitored):
    stage, clock = monitored
    for k in range(1, 9):  # a heartbeat every period, reads every STEP: never lost
        if k % 4 == 0:
            clock.t = k * STEP
            bus.deliver(heartbeat())
        assert read_at(stage, bus, clock, k * STEP).fault is None
    # the last heartbeat at 1.0 s; silent for 1.5 s at 2.5 s is not yet more than 3 periods
    for k in range(9, 21):
        assert read_at(stage, bus, clock, k * STEP).fault is None, k
    fault = read_at(stage, bus, clock, 21 * STEP).fault  # 1.625 s of silence
    assert fault == "drive stage_x1 (node 1): heartbeat lost for 1625 ms"
    assert read_at(stage, bus, clock, 22 * STEP).fault == fault  # latched
    clock.t = 23 * STEP
    bus.deliver(heartbeat())
    assert read_at(stage, bus, clock, 23 * STEP).fault == fault  # until reset_fault


def test_a_gap_between_reads_counts_one_period_of_silence(bus, monitored):
    stage, clock = monitored
    clock.t = 1.0
    bus.deliver(heartbeat())
    assert read_at(stage, bus, clock, 1.0).fault is None
    # the host ran neither the reader nor the bus thread for 9 s: one period counts
    assert read_at(stage, bus, clock, 10.0).fault is None
    # reads every cycle again, no heartbeat: 0.5 s + 8 x 0.125 s = 1.5 s is not lost
    for k in range(1, 9):
        assert read_at(stage, bus, clock, 10.0 + k * STEP).fault is None, k
    assert "heartbeat lost for 1625 ms" in read_at(stage, bus, clock, 10.0 + 9 * STEP).fault


def test_a_boot_up_message_while_monitored_is_a_reboot(bus, monitored):
    stage, clock = monitored
    bus.deliver(heartbeat(0x00))
    assert (
        read_at(stage, bus, clock, 0.0).fault
        == "drive stage_x1 (node 1): the drive rebooted (boot-up message)"
    )


# ---------------------------------------------------------------------- units and options
def test_scaling_round_trip():
    s = co.Scaling(counts_per_metre=1e6, direction=-1, offset_m=0.1, velocity_units_per_count_s=10)
    assert s.to_counts(0.0123) == 87700  # (0.0123 - 0.1) m x 1e6 x -1
    assert s.to_metres(87700) == pytest.approx(0.0123)
    assert s.to_velocity_units(0.02) == -200_000
    assert s.to_m_s(-200_000) == pytest.approx(0.02)
    with pytest.raises(ValueError, match="INTEGER32"):
        s.to_counts(1e4)


def options(**kw):
    return Cia402StageBackend.Options(bus="motion", node_id=1, **kw)


@pytest.mark.parametrize(
    ("kw", "message"),
    [
        ({"rpdo": [["controlword", "target_position", "velocity_offset"]]}, "needs 10 bytes"),
        ({"tpdo": [["statusword", "torque_actual"]]}, "unknown object 'torque_actual'"),
        ({"rpdo": [["controlword", "statusword"]]}, "statusword .* sent by the drive"),
        ({"rpdo": [["controlword"]]}, "target_position must be in an RPDO"),
        ({"tpdo": [["statusword"], ["statusword", "position_actual"]]}, "mapped twice"),
        ({"tpdo": []}, "give 1 to 4 TPDOs"),
        ({"node_id": 128}, "less than or equal to 127"),
        ({"direction": 2}, "direction"),
    ],
)
def test_bad_options_are_clear(kw, message):
    if "node_id" in kw:
        with pytest.raises(ValidationError, match=message):
            Cia402StageBackend.Options(bus="motion", **kw)
        return
    with pytest.raises(ValidationError, match=message):
        options(**kw)


# ---------------------------------------------------------------------- the scripted bus
def test_the_scripted_bus_fails_on_an_unexpected_and_on_a_missing_frame():
    bus = ScriptedBus([(nmt(0x82, NODE), [bootup(NODE)])])
    with pytest.raises(AssertionError, match="the script expects"):
        bus.send(can.Message(arbitration_id=0x601, data=b"\x40"))
    with pytest.raises(AssertionError, match="the script expects"):
        bus.done()
    bus.expect([(SYNC, [])])
    with pytest.raises(AssertionError, match="1 expected frame"):
        bus.done()
    bus.shutdown()
