"""The JR3 CAN backend on a scripted bus: exact frames, no emulator, milliseconds.

The bytes are written from the firmware's documentation (roboticslab-uc3m
``jr3-mbed-firmware-can``, ``main.cpp`` at ``06ff3ecf`` and its README's CAN
protocol table; ``jr3-mbed-firmware`` README for the scaling), as listed in
``docs/devices-jr3.md``: identifier = operation + node id; acknowledge 0x100
(state 0 ready, 1 not initialized; after a full-scale query three uint16 full
scales, N or N dm); start sync 0x180 (uint16 cut-off in 0.01 Hz); start async
0x200 (cut-off, uint32 period in µs); stop 0x280; zero offsets 0x300; get state
0x400; get full scales 0x480 / 0x500; force and moment data 0x600 / 0x680
(three int16 counts of full scale / 16384 and a uint16 frame counter), sent at
each SYNC (0x080) in sync mode.
"""

from __future__ import annotations

import struct

import numpy as np
import pytest
from scripted_bus import (
    SYNC,
    Frame,
    ScriptedBus,
    scripted_context,
)

from hapticlab.devices.can import jr3_frames as jf
from hapticlab.devices.can.jr3 import Jr3Error, Jr3ForceSensorBackend

pytestmark = pytest.mark.protocol

NODE = 1
READY = Frame(0x101, b"\x00")
"""The acknowledge, state ready."""


def make_sensor(bus: ScriptedBus, **options) -> Jr3ForceSensorBackend:
    o = Jr3ForceSensorBackend.Options(bus="ft", node_id=NODE, **options)
    return Jr3ForceSensorBackend(o, scripted_context(bus, "force", name="ft"))


def data(op: int, c0: int, c1: int, c2: int, counter: int) -> Frame:
    """A force (0x600) or moment (0x680) frame: int16 x 3, uint16 counter, little-endian."""
    return Frame(op + NODE, struct.pack("<hhhH", c0, c1, c2, counter))


# full scales as the board reports them: fx, fy 200 N, fz 400 N; moments 20 N m = 200 N dm
CONFIGURE = [
    (Frame(0x401, b""), [READY]),  # get state (ping)
    (Frame(0x281, b""), [READY]),  # stop
    (Frame(0x481, b""), [Frame(0x101, bytes.fromhex("00 c800 c800 9001"))]),  # 200, 200, 400 N
    (Frame(0x501, b""), [Frame(0x101, bytes.fromhex("00 c800 c800 c800"))]),  # 200 N dm x 3
]
START_SYNC = [(Frame(0x181, bytes([0x01, 0x04])), [READY])]  # cut-off 1025 x 0.01 Hz


def test_configure_queries_the_full_scales_and_a_sync_reads_one_pair_in_si_units(bus):
    bus.expect(CONFIGURE + START_SYNC)
    sensor = make_sensor(bus, filter_cutoff_hz=10.25)
    identity = sensor.configure()
    sensor.activate()
    assert sensor.full_scale == pytest.approx((200, 200, 400, 20, 20, 20))
    assert identity["full_scale_source"] == "sensor"
    # one SYNC, answered by the force and the moment frame of counter 7:
    # fx 8192 / 16384 x 200 N = 100 N, fy -50 N, fz 12288 / 16384 x 400 N = 300 N;
    # mx 4096 / 16384 x 20 N m = 5 N m, my -10 N m, mz 0
    answer = [data(0x600, 8192, -4096, 12288, 7), data(0x680, 4096, -8192, 0, 7)]
    bus.expect([(SYNC, answer)])
    sensor.clock.sleep(0.001)
    sample = sensor.read()
    np.testing.assert_allclose(sample.wrench, [100, -50, 300, 5, -10, 0], rtol=0, atol=1e-12)
    assert not sample.saturated
    assert sample.timestamp == 0.001  # the clock time of the SYNC
    first = sample.counter
    # at full scale (|count| >= 16384): saturated; the counter advances by one
    answer = [data(0x600, 16384, 0, 0, 8), data(0x680, 0, 0, -32768, 8)]
    bus.expect([(SYNC, answer)])
    sample = sensor.read()
    assert sample.saturated and sample.counter == first + 1
    assert sample.wrench[0] == pytest.approx(200.0)
    # zero offsets and stop are acknowledged
    bus.expect([(Frame(0x301, b""), [READY]), (Frame(0x281, b""), [READY])])
    sensor.tare()
    sensor.deactivate()


def test_a_counter_gap_is_a_fault(bus):
    bus.expect(CONFIGURE[:2] + START_SYNC)
    sensor = make_sensor(bus, filter_cutoff_hz=10.25, full_scale=(200, 200, 400, 20, 20, 20))
    sensor.configure()  # full scales from the options: no queries
    sensor.activate()
    bus.expect([(SYNC, [data(0x600, 0, 0, 0, 0xFFFF), data(0x680, 0, 0, 0, 0xFFFF)])])
    sensor.read()
    bus.expect([(SYNC, [data(0x600, 0, 0, 0, 3), data(0x680, 0, 0, 0, 3)])])  # 0, 1, 2 lost
    with pytest.raises(Jr3Error, match="JR3 counter gap: .*3 frames lost"):
        sensor.read()


def test_a_moment_frame_of_another_counter_is_rejected(bus):
    bus.expect(CONFIGURE[:2] + START_SYNC)
    # every answer is delivered before the read waits: a pair that is not there now never
    # comes, so the wait for it can be short
    sensor = make_sensor(
        bus, filter_cutoff_hz=10.25, full_scale=(200, 200, 400, 20, 20, 20), sync_wait_s=0.001
    )
    sensor.configure()
    sensor.activate()
    bus.expect([(SYNC, [data(0x600, 1, 1, 1, 5), data(0x680, 1, 1, 1, 5)])])
    good = sensor.read()
    bus.expect([(SYNC, [data(0x600, 2, 2, 2, 6), data(0x680, 2, 2, 2, 9)])])
    stale = sensor.read()  # no complete pair: the previous sample, unchanged
    assert (stale.counter, stale.timestamp) == (good.counter, good.timestamp)
    assert sensor.rejected_frames == 1


def test_start_async_as_the_firmware_readme_gives_it(bus):
    # README: "cansend can0 201#C80010270000" starts an ASYNC publisher on ID 1 with a
    # period of 10 ms and a cut-off of 2 Hz
    bus.expect(CONFIGURE[:2] + [(Frame(0x201, bytes.fromhex("C80010270000")), [READY])])
    sensor = make_sensor(
        bus, mode="async", async_period_s=0.010, filter_cutoff_hz=2.0, full_scale=(1,) * 6
    )
    sensor.configure()
    sensor.activate()


def test_a_board_without_its_sensor_is_refused(bus):
    bus.expect([(Frame(0x401, b""), [Frame(0x101, b"\x01")])])  # state 1: not initialized
    with pytest.raises(Jr3Error, match="state 0x01 .*not initialized"):
        make_sensor(bus).configure()


# ---------------------------------------------------------------------- codec
def test_codec_matches_the_firmware_documentation():
    # README of jr3-mbed-firmware-can: "cansend can0 201#C80010270000" starts an ASYNC
    # publisher on ID 1 with a period of 10 ms and a cut-off of 2 Hz
    assert jf.start_async(1, 2.0, 0.010) == (0x201, bytes.fromhex("C80010270000"))
    # start sync: cut-off in 0.01 Hz (README: 1025 = 10.25 Hz)
    assert jf.start_sync(1, 10.25) == (0x181, bytes([0x01, 0x04]))
    assert jf.parse_cutoff(bytes([0x01, 0x04])) == pytest.approx(10.25)
    assert jf.parse_period(bytes.fromhex("C80010270000")) == pytest.approx(0.010)
    assert jf.command(jf.Op.ZERO_OFFS, 0x12) == (0x312, b"")
    assert jf.split_id(0x685) == (jf.Op.MOMENTS, 5)
    # acknowledge of a full-scale query: state + 3 x uint16 (N, or N dm for moments)
    assert jf.ack(3, 0, (115, 111, 185)) == (0x103, bytes.fromhex("00 7300 6f00 b900"))
    assert jf.parse_ack(bytes.fromhex("00 7300 6f00 b900")) == (0, (115, 111, 185))
    assert jf.full_scales_from_wire((115, 111, 185), (56, 52, 61)) == pytest.approx(
        (115, 111, 185, 5.6, 5.2, 6.1)
    )
    with pytest.raises(jf.Jr3ProtocolError, match="not representable"):
        jf.full_scales_to_wire((200, 200, 400, 20.05, 20, 20))
    with pytest.raises(jf.Jr3ProtocolError, match="655.35"):
        jf.encode_cutoff(700.0)
    with pytest.raises(jf.Jr3ProtocolError, match="1..127"):
        jf.cob_id(jf.Op.STOP, 0)


def test_data_frames_by_hand_and_round_trip():
    fs = (256.0, 256.0, 512.0, 25.6, 25.6, 25.6)  # 64, 64, 32 counts/N; 640 counts/(N m)
    wrench = (10.0, -5.0, 4.0, 0.5, -0.25, 0.125)
    force, moment = jf.wrench_frames(7, wrench, fs, counter=0x1234)
    # by hand: 10 N * 64 = 640 = 0x0280; -5 * 64 = -320 = 0xFEC0; 4 * 32 = 128 = 0x0080;
    # 0.5 * 640 = 320 = 0x0140; -0.25 * 640 = -160 = 0xFF60; 0.125 * 640 = 80 = 0x0050;
    # counter 0x1234; int16/uint16 little-endian
    assert force == (0x607, bytes.fromhex("8002 c0fe 8000 3412"))
    assert moment == (0x687, bytes.fromhex("4001 60ff 5000 3412"))
    (f, c1), (m, c2) = jf.parse_data(force.data), jf.parse_data(moment.data)
    assert c1 == c2 == 0x1234
    np.testing.assert_allclose(jf.from_counts((*f, *m), fs), wrench, rtol=0, atol=0)
    # quantisation: at most half a count, full_scale / 32768
    rng = np.random.default_rng(0)
    w = rng.uniform(-1, 1, (200, 6)) * np.array(fs)
    back = np.array([jf.from_counts(jf.to_counts(row, fs), fs) for row in w])
    assert np.all(np.abs(back - w) <= np.array(fs) / 32768 + 1e-12)
    assert jf.to_counts((1e6, -1e6, 0, 0, 0, 0), fs)[:2] == [32767, -32768]
    assert jf.saturated_counts((16384, 0, 0)) and not jf.saturated_counts((16383, -16383, 0))
    with pytest.raises(jf.Jr3ProtocolError, match="8 bytes"):
        jf.parse_data(b"\x00" * 6)
