"""The ATI Net F/T CAN backend on a scripted bus: exact frames, no emulator, milliseconds.

The bytes are written from the sources of ``docs/devices-netft.md``: ATI manual
9620-05-NET FT §15 (a one-byte request on the base address: request short
``0x02``, bias ``0x04``; Table 15.2, the short replies on base+5 and base+6;
INT = int16, DINT = int32, little-endian; counts per unit force/torque) and
``netft_node.cpp`` (request long ``0x01``, clear threshold latch ``0x08``; the
long replies on base+1..base+4: int32 Fx, Tx / Fy, Ty / Fz, Tz / status,
sample number). No saturation flag is in the protocol: the backend flags a
count at its format's limit or at the rated full scale.
"""

from __future__ import annotations

import struct

import numpy as np
import pytest
from scripted_bus import (
    Frame,
    ScriptedBus,
    scripted_context,
)

from hapticlab.devices.can import netft_frames as nf
from hapticlab.devices.can.netft import NetFtError, NetFtForceSensorBackend

pytestmark = pytest.mark.protocol

BASE = 0x008
REQUEST_LONG = Frame(BASE, b"\x01")
REQUEST_SHORT = Frame(BASE, b"\x02")
FACTORS = [15625, 15625, 15625, 1250, 1250, 1250]
"""16-bit scale factors giving 64 counts/N and 800 counts/(N m) in short format."""


def make_box(bus: ScriptedBus, **options) -> NetFtForceSensorBackend:
    kw = {"counts_per_force": 1e6, "counts_per_torque": 1e6, **options}
    o = NetFtForceSensorBackend.Options(bus="ft", base_address=BASE, **kw)
    return NetFtForceSensorBackend(o, scripted_context(bus, "force", name="ft"))


def long_answer(fx, fy, fz, tx, ty, tz, status=0, sample=0) -> list[Frame]:
    """The four replies to request long (int32 counts, little-endian)."""
    return [
        Frame(BASE + 1, struct.pack("<ii", fx, tx)),
        Frame(BASE + 2, struct.pack("<ii", fy, ty)),
        Frame(BASE + 3, struct.pack("<ii", fz, tz)),
        Frame(BASE + 4, struct.pack("<Ii", status, sample)),
    ]


def test_long_format_counts_per_unit_to_newtons(bus):
    # 1e6 counts per N and per N m: 12.5 N, -3 N, 40 N; -0.25, 0.5, 0.125 N m
    answer = long_answer(12_500_000, -3_000_000, 40_000_000, -250_000, 500_000, 125_000)
    bus.expect([(REQUEST_LONG, answer)])  # configure polls once
    box = make_box(bus)
    box.configure()
    answer = long_answer(12_500_000, -3_000_000, 40_000_000, -250_000, 500_000, 125_000, 0, 41)
    bus.expect([(REQUEST_LONG, answer)])
    box.clock.sleep(0.002)
    sample = box.read()
    np.testing.assert_allclose(sample.wrench, [12.5, -3, 40, -0.25, 0.5, 0.125], atol=1e-12)
    assert sample.timestamp == 0.002  # the clock time of the request
    assert sample.counter == 41 and not sample.saturated
    # bias and clear threshold latch: one byte each on the base address, no answer
    bus.expect([(Frame(BASE, b"\x04"), []), (Frame(BASE, b"\x08"), [])])
    box.tare()
    box.clear_threshold_latch()


def test_short_format_with_the_16_bit_scale_factors(bus):
    # count = value x counts per unit / scale factor: 1e6 / 6250 = 160 counts/N (x, y),
    # 1e6 / 12500 = 80 counts/N (z), 1e6 / 625 = 1600 counts/(N m)
    factors = (6250, 6250, 12500, 625, 625, 625)
    xy = Frame(BASE + 5, struct.pack("<hhhh", 1600, 800, -320, -400))  # Fx, Tx, Fy, Ty
    z = Frame(BASE + 6, struct.pack("<hhHh", 1600, 200, 0, -1))  # Fz, Tz, status, sample
    bus.expect([(REQUEST_SHORT, [xy, z]), (REQUEST_SHORT, [xy, z])])
    box = make_box(bus, format="short", short_scale_factors=factors)
    box.configure()
    sample = box.read()
    np.testing.assert_allclose(sample.wrench, [10, -2, 20, 0.5, -0.25, 0.125], atol=1e-12)
    assert sample.counter == 0xFFFF  # the sample number is unsigned


def test_saturation_at_the_rated_full_scale_and_at_the_format_limit(bus):
    full_scale = (100, 100, 200, 5, 5, 5)
    bus.expect([(REQUEST_LONG, long_answer(0, 0, 0, 0, 0, 0))])
    box = make_box(bus, full_scale=full_scale)
    box.configure()
    bus.expect([(REQUEST_LONG, long_answer(0, 0, 199_999_999, 0, 0, 0, 0, 1))])
    assert not box.read().saturated
    bus.expect([(REQUEST_LONG, long_answer(0, 0, 200_000_000, 0, 0, 0, 0, 2))])  # 200 N
    assert box.read().saturated
    bus.expect([(REQUEST_LONG, long_answer(0, 0, 0, 0, 0, -(2**31), 0, 3))])  # int32 limit
    assert box.read().saturated


def test_a_status_word_is_a_fault(bus):
    bus.expect([(REQUEST_LONG, long_answer(0, 0, 0, 0, 0, 0))])
    box = make_box(bus)
    box.configure()
    bus.expect([(REQUEST_LONG, long_answer(0, 0, 0, 0, 0, 0, status=0x80000001, sample=1))])
    with pytest.raises(NetFtError, match="status word 0x80000001"):
        box.read()
    with pytest.raises(NetFtError, match="status word"):  # kept until reset
        box.read()


def test_a_short_reply_is_a_fault(bus):
    answer = long_answer(0, 0, 0, 0, 0, 0)
    answer[0] = Frame(BASE + 1, bytes(6))
    bus.expect([(REQUEST_LONG, answer)])
    with pytest.raises(NetFtError, match="reply 0x009 .* carries 6 bytes, 8 expected"):
        make_box(bus).configure()


def test_unanswered_polls_return_the_last_sample_then_fault(bus):
    # every answer is delivered before the read waits: one that is not there never comes
    bus.expect([(REQUEST_LONG, long_answer(0, 0, 0, 0, 0, 0, 0, 5))])
    box = make_box(bus, max_missed_polls=1, response_timeout_s=0.001)
    box.configure()
    bus.expect([(REQUEST_LONG, long_answer(1_000_000, 0, 0, 0, 0, 0, 0, 6))])
    last = box.read()
    bus.expect([(REQUEST_LONG, [])])
    assert box.read() is last  # one missed poll is tolerated
    bus.expect([(REQUEST_LONG, [])])
    with pytest.raises(NetFtError, match=r"no answer to request long data \(0x008 01\) in 2"):
        box.read()


# ---------------------------------------------------------------------- codec
def test_codec_matches_the_manual_and_netft_node():
    # requests: {base, dlc 1, byte} (manual Tables 15.2-15.3; netft_node.cpp get_*_request)
    assert nf.request(8, long=True) == (0x008, b"\x01")
    assert nf.request(8, long=False) == (0x008, b"\x02")
    assert nf.command(8, nf.Command.BIAS) == (0x008, b"\x04")
    assert nf.command(8, nf.Command.CLEAR_THRESHOLD_LATCH) == (0x008, b"\x08")
    assert nf.reply_ids(8, long=True) == (0x009, 0x00A, 0x00B, 0x00C)
    assert nf.reply_ids(8, long=False) == (0x00D, 0x00E)
    assert nf.parse_command(b"\x02") is nf.Command.REQUEST_SHORT
    assert nf.parse_command(b"\x03") is None and nf.parse_command(b"") is None
    # manual §15.2: "0x56 0x02 represents 0x0256"; 0F CF DA FD is -35991793
    frames = nf.short_frames(8, (0x0256, 0, 0, 0, 0, 0), 0, 0)
    assert frames[0].data[:2] == bytes([0x56, 0x02])
    (f0,) = nf.long_frames(8, (-35991793, 0, 0, 0, 0, 0), 0, 0)[:1]
    assert f0.data[:4] == bytes.fromhex("0FCFDAFD")
    # short: base+5 = Fx, Tx, Fy, Ty; base+6 = Fz, Tz, status, sample (int16 each)
    short = nf.short_frames(8, (1, 2, 3, -4, -5, -6), status=0x8001, sample=70000)
    assert short == (
        (0x00D, bytes.fromhex("0100 fcff 0200 fbff")),
        (0x00E, bytes.fromhex("0300 faff 0180 7011")),  # 70000 wraps to 0x1170
    )
    r = nf.decode(dict(short), 8, long=False)
    assert r == nf.Reading((1, 2, 3, -4, -5, -6), 0x8001, 70000 & 0xFFFF)
    # long: base+1..+3 = int32 F, int32 T per axis; base+4 = status, sample
    long = nf.long_frames(8, (1, 2, 3, -4, -5, -6), status=0x80000001, sample=2**32 + 5)
    assert long[0] == (0x009, bytes.fromhex("01000000 fcffffff"))
    assert long[2] == (0x00B, bytes.fromhex("03000000 faffffff"))
    assert long[3] == (0x00C, bytes.fromhex("01000080 05000000"))
    assert nf.decode(dict(long), 8, long=True) == nf.Reading((1, 2, 3, -4, -5, -6), 0x80000001, 5)
    with pytest.raises(nf.NetFtProtocolError, match=r"reply 0x00E carries 6 bytes, 8 expected"):
        nf.decode({0x00D: bytes(8), 0x00E: bytes(6)}, 8, long=False)
    with pytest.raises(nf.NetFtProtocolError, match="missing"):
        nf.decode({0x00D: bytes(8)}, 8, long=False)
    with pytest.raises(nf.NetFtProtocolError, match="0x000..0x7F9"):
        nf.reply_ids(0x7FA, long=False)
    with pytest.raises(nf.NetFtProtocolError, match="short count"):
        nf.short_frames(8, (40000, 0, 0, 0, 0, 0), 0, 0)


def test_scaling_and_quantisation():
    per = nf.counts_per_si(1e6, 1e6)
    np.testing.assert_allclose(per, 1e6)
    # box in lbf and lbf-in: 1e6 counts per lbf = 1e6 / 4.448... counts per N
    per = nf.counts_per_si(1e6, 2e6, "lbf", "lbf-in")
    np.testing.assert_allclose(per[:3], 1e6 / 4.4482216152605)
    np.testing.assert_allclose(per[3:], 2e6 / 0.112984829027616)
    per = nf.counts_per_si(1e6, 1e6, scale_factors=FACTORS)
    np.testing.assert_allclose(per, [64, 64, 64, 800, 800, 800])
    rng = np.random.default_rng(0)
    w = rng.uniform(-1, 1, (200, 6)) * np.array([200, 200, 400, 20, 20, 20])
    back = np.array([nf.from_counts(nf.to_counts(row, per, long=False), per) for row in w])
    assert np.all(np.abs(back - w) <= 0.5 / per + 1e-12)
    assert nf.to_counts((1e6, -1e6, 0, 0, 0, 0), per, long=False)[:2] == [32767, -32768]
    assert nf.at_limit((32767, 0, 0), long=False) and not nf.at_limit((32766, -32767, 0), False)
    assert nf.full_scale_counts((200, 200, 400, 20, 20, 20), per) == (
        12800,
        12800,
        25600,
        16000,
        16000,
        16000,
    )
    with pytest.raises(nf.NetFtProtocolError, match="unknown force unit"):
        nf.counts_per_si(1e6, 1e6, "lb")
    with pytest.raises(nf.NetFtProtocolError, match="scale factors"):
        nf.counts_per_si(1e6, 1e6, scale_factors=[1, 1, 1, 1, 1, 0])
