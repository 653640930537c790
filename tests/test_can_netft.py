"""The Net F/T-over-CAN backend against its box emulator, through the rig file path.

No hardware: python-can ``virtual`` buses, one channel per test.
"""

from __future__ import annotations

import can_force_rig
import numpy as np
import pytest

from hapticlab.config import ConfigError
from hapticlab.devices.can import netft_frames as nf
from hapticlab.devices.can.sniffer import BusSniffer
from hapticlab.devices.lifecycle import DeviceFault, LifecycleState

pytestmark = pytest.mark.emulated

RATE = can_force_rig.RATE
BASE = 0x008  # the base address of netft_node's example (NODE_ID 8)
CAL = {"counts_per_force": 1e6, "counts_per_torque": 1e6}  # a typical Net F/T calibration
# 16-bit scale factors giving 64 counts/N and 800 counts/(N m) in short format
FACTORS = [15625, 15625, 15625, 1250, 1250, 1250]


def channel() -> str:
    return can_force_rig.channel("netft")


def backend_options(**extra) -> dict:
    return {"bus": "ft", "base_address": BASE, **CAL, **extra}


def rig_text(
    ch: str,
    sensor_options: dict | None = None,
    emulator_options: dict | None = None,
    emulator: bool = True,
    backend: str = "netft_can",
    sensor_name: str = "force",
) -> str:
    """A rig: two simulated stages and a force sensor (netft_can on bus ``ft`` by default)."""
    return can_force_rig.force_rig_text(
        ch,
        backend=backend,
        sensor_options=sensor_options if sensor_options is not None else backend_options(),
        emulator_kind="netft",
        emulator_options={"base_address": BASE} if emulator_options is None else emulator_options,
        emulator=emulator,
        sensor_name=sensor_name,
    )


open_rig = can_force_rig.open_rig
cycle = can_force_rig.cycle


# ---------------------------------------------------------------------- codec
# ---------------------------------------------------------------------- expected frames
# the handle's weight 9.81 * 0.25 = 2.4525 N loads fz: bias 1.5475 makes fz 4 N
QUIET = {"noise_force": 0.0, "noise_moment": 0.0, "bias": [10.0, -5.0, 1.5475, 0.5, -0.25, 0.125]}
WRENCH = [10.0, -5.0, 4.0, 0.5, -0.25, 0.125]


def test_expected_frames_short_format():
    ch = channel()
    text = rig_text(
        ch,
        sensor_options=backend_options(format="short", short_scale_factors=FACTORS),
        emulator_options={"base_address": BASE, "short_scale_factors": FACTORS, "sensor": QUIET},
    )
    with BusSniffer(ch) as sniffer, open_rig(text) as rig:
        for stage in rig.stages:
            stage.bring_up()
            stage.enable()  # the handle is held: no load on the sensor but its weight
        force = rig.force_sensor
        force.bring_up()
        s0 = cycle(rig)
        force.tare()
        s1 = cycle(rig)
        force.bring_down()
        frames = sniffer.frames()
        load = force.backend.bus.load()
    # by hand, 64 counts/N, 800 counts/(N m), int16 little-endian:
    # fx 10 N = 640 = 0x0280, tx 0.5 N m = 400 = 0x0190, fy -5 N = -320 = 0xFEC0,
    # ty -0.25 N m = -200 = 0xFF38; fz 4 N = 256 = 0x0100, tz 0.125 N m = 100 = 0x0064;
    # status 0; sample number = the simulated sensor's 4 kHz tick: 0, 4, 8
    xy = bytes.fromhex("8002 9001 c0fe 38ff")
    assert frames == [
        (0x008, b"\x02"),  # configure: request short data (a ping)
        (0x00D, xy),
        (0x00E, bytes.fromhex("0001 6400 0000 0000")),
        (0x008, b"\x02"),  # read at t = 1 ms
        (0x00D, xy),
        (0x00E, bytes.fromhex("0001 6400 0000 0400")),
        (0x008, b"\x04"),  # bias (no answer)
        (0x008, b"\x02"),  # read at t = 2 ms: zeroed
        (0x00D, bytes(8)),
        (0x00E, bytes.fromhex("0000 0000 0000 0800")),
    ]  # activate and deactivate send nothing
    np.testing.assert_allclose(s0.wrench, WRENCH, atol=1e-12)
    np.testing.assert_allclose(s1.wrench, 0.0, atol=1e-12)
    assert (s0.counter, s1.counter) == (4, 8)
    assert s0.timestamp == pytest.approx(1e-3) and s1.timestamp == pytest.approx(2e-3)
    assert s0.saturated is False
    assert force.identity["full_scale_source"] == "format range"
    assert force.full_scale == pytest.approx([32767 / 64] * 3 + [32767 / 800] * 3)
    # one request (dlc 1, 65 bits) and two 8-byte replies (135 bits) per 1 kHz cycle
    assert load.frames_per_second == pytest.approx(3000.0)
    assert load.fraction == pytest.approx(0.335)


def test_expected_frames_long_format():
    ch = channel()
    text = rig_text(ch, emulator_options={"base_address": BASE, "sensor": QUIET})
    with BusSniffer(ch) as sniffer, open_rig(text) as rig:
        for stage in rig.stages:
            stage.bring_up()
            stage.enable()
        rig.force_sensor.bring_up()
        sniffer.clear()
        s = cycle(rig)
        frames = sniffer.frames()
        load = rig.force_sensor.backend.bus.load()
    # 1e6 counts/N and /(N m), int32 little-endian: 10 N = 0x00989680, 0.5 N m = 0x0007A120,
    # -5 N = 0xFFB3B4C0, -0.25 N m = 0xFFFC2F70, 4 N = 0x003D0900, 0.125 N m = 0x0001E848
    assert frames == [
        (0x008, b"\x01"),  # request long data
        (0x009, bytes.fromhex("80969800 20a10700")),
        (0x00A, bytes.fromhex("c0b4b3ff 702ffcff")),
        (0x00B, bytes.fromhex("00093d00 48e80100")),
        (0x00C, bytes.fromhex("00000000 04000000")),  # status 0, sample 4
    ]
    np.testing.assert_allclose(s.wrench, WRENCH, atol=1e-12)
    assert s.counter == 4
    assert load.frames_per_second == pytest.approx(5000.0)
    assert load.fraction == pytest.approx(0.605)


# ---------------------------------------------------------------------- against the simulation
@pytest.mark.parametrize(
    ("fmt", "units", "cpt", "cycles"),
    [
        ("short", ("N", "N-m"), 1e6, 300),
        ("long", ("N", "N-m"), 1e6, 100),
        ("short", ("lbf", "lbf-in"), 1e5, 100),  # 20 N m = 177 lbf-in: 28322 counts
    ],
)
def test_reading_matches_the_simulated_sensor(fmt, units, cpt, cycles):
    """Same seed, same sensor name and options: the Net F/T path differs from the
    simulated sensor only by the quantisation, at most half a count per channel
    (``0.5 / counts_per_si``); the counter is the simulated sensor's sample counter."""
    ch = channel()
    sensor = {"noise_force": 0.2, "noise_moment": 0.02}
    factors = [6250, 6250, 12500, 625, 625, 625]
    box = {
        "force_units": units[0],
        "torque_units": units[1],
        "short_scale_factors": factors,
        "counts_per_torque": cpt,
    }
    backend = backend_options(format=fmt, **box)
    netft = open_rig(
        rig_text(
            ch,
            sensor_options=backend,
            emulator_options={"base_address": BASE, "sensor": sensor, **box},
        )
    )
    ref = open_rig(can_force_rig.reference_rig_text(ch, sensor))
    with netft, ref:
        can_force_rig.hold_under_force(netft, ref)
        bound = 0.5 / netft.force_sensor.backend._per_si
        worst, a = can_force_rig.compare_with_reference(
            netft, ref, cycles, bound, lambda k, a, b: a.counter == b.counter
        )
        assert np.all(worst > 0)  # the quantisation is really there
        assert abs(a.wrench[0] - 3.6) < 1.0  # the external force (plus 0.6 N bias) is seen


# ---------------------------------------------------------------------- faults
def test_no_answer_at_configure_names_the_request():
    text = rig_text(
        channel(),
        sensor_options=backend_options(response_timeout_s=0.02),
        emulator_options={"base_address": 0x010},  # another box: nobody answers 0x008
    )
    with open_rig(text) as rig:
        with pytest.raises(DeviceFault, match=r"no answer to request long data \(0x008 01\)"):
            rig.force_sensor.bring_up()
        assert rig.force_sensor.state is LifecycleState.FAULT


def test_missed_polls_are_stale_then_a_fault():
    ch = channel()
    options = backend_options(format="short", short_scale_factors=FACTORS)
    options.update(response_timeout_s=can_force_rig.MISS_WAIT_S, max_missed_polls=2)
    with open_rig(rig_text(ch, sensor_options=options)) as rig:
        rig.bring_up()
        emu, backend = rig.emulators["ft_emu"], rig.force_sensor.backend
        last = cycle(rig)
        emu.stop()
        s = cycle(rig)  # tolerated: the previous sample again (the supervisor sees it stale)
        assert (s.counter, s.timestamp) == (last.counter, last.timestamp)
        emu.resume()
        assert cycle(rig).counter > last.counter  # the run of misses ends
        emu.stop()
        for _ in range(2):
            cycle(rig)
        with pytest.raises(
            DeviceFault,
            match=r"no answer to request short data \(0x008 02\) in 3 consecutive polls",
        ):
            cycle(rig)
        assert rig.force_sensor.state is LifecycleState.FAULT
        assert backend.missed_polls == 4


def test_bad_frame_length_faults_the_device():
    with open_rig(rig_text(channel())) as rig:
        rig.bring_up()
        cycle(rig)
        rig.emulators["ft_emu"].truncate_next_reply(6)
        with pytest.raises(
            DeviceFault,
            match=r"reply 0x009 to request long data \(0x008 01\) carries 6 bytes, 8 expected",
        ):
            cycle(rig)


def test_status_word_faults_the_device_unless_masked():
    options = backend_options(format="short", short_scale_factors=FACTORS)
    with open_rig(rig_text(channel(), sensor_options=options)) as rig:
        rig.bring_up()
        cycle(rig)
        rig.emulators["ft_emu"].set_status(0x8001)
        with pytest.raises(DeviceFault, match=r"status word 0x8001"):
            cycle(rig)
        assert rig.force_sensor.state is LifecycleState.FAULT
    # the status at configure already
    with open_rig(rig_text(channel())) as rig:
        rig.emulators["ft_emu"].set_status(0x40000000)
        with pytest.raises(DeviceFault, match=r"status word 0x40000000"):
            rig.force_sensor.bring_up()
    # bits outside status_mask are ignored
    options = backend_options(status_mask=0x0FFF)
    with open_rig(rig_text(channel(), sensor_options=options)) as rig:
        rig.bring_up()
        rig.emulators["ft_emu"].set_status(0x80010000)
        assert cycle(rig).counter >= 0


def test_saturation_flagged():
    ch = channel()
    options = backend_options(
        format="short", short_scale_factors=FACTORS, full_scale=[200, 200, 400, 20, 20, 20]
    )
    emulator = {"base_address": BASE, "short_scale_factors": FACTORS}
    with open_rig(rig_text(ch, sensor_options=options, emulator_options=emulator)) as rig:
        before, loaded, released = can_force_rig.saturate_and_release(rig)
        assert before.saturated is False
        assert loaded.saturated is True  # 500 N, beyond the 200 N full scale of fx
        assert loaded.wrench[0] == pytest.approx(200.0)  # the simulated sensor clips at full scale
        assert released.saturated is False
    # without full_scale: only a count at the integer limit is saturation
    with open_rig(rig_text(channel())) as rig:
        rig.bring_up()
        emu = rig.emulators["ft_emu"]
        assert cycle(rig).saturated is False
        emu.saturate("tz")
        s = cycle(rig)
        assert s.saturated is True and s.wrench[5] == pytest.approx(nf.INT32_MAX / 1e6)
        emu.clear_saturation()
        assert cycle(rig).saturated is False


def test_identifiers_clashing_with_canopen_are_refused():
    import canopen

    with open_rig(rig_text(channel(), sensor_options=backend_options(base_address=0x07C))) as rig:
        with pytest.raises(DeviceFault, match=r"collide with 0x080 \(SYNC\)"):
            rig.force_sensor.bring_up()
    options = backend_options(base_address=0x180)
    emulator = {"base_address": 0x180}
    with open_rig(rig_text(channel(), sensor_options=options, emulator_options=emulator)) as rig:
        network = rig.force_sensor.backend.bus.network
        network.add_node(canopen.RemoteNode(3, canopen.ObjectDictionary()))
        with pytest.raises(DeviceFault, match=r"0x183 \(TPDO1 of CANopen node 3\)"):
            rig.force_sensor.bring_up()


def test_group_delay_from_the_options():
    with open_rig(rig_text(channel(), sensor_options=backend_options(group_delay_s=5e-4))) as rig:
        rig.force_sensor.bring_up()
        assert rig.force_sensor.group_delay_s == pytest.approx(5e-4)
    with open_rig(rig_text(channel())) as rig:
        assert rig.force_sensor.group_delay_s == 0.0


# ---------------------------------------------------------------------- bad options
@pytest.mark.parametrize(
    ("options", "message"),
    [
        (backend_options(format="short"), "short_scale_factors"),
        (backend_options(base_address=0x7FA), "base_address"),
        (backend_options(format="poll"), "format"),
        (backend_options(force_units="lb"), "force_units"),
        (backend_options(full_scale=[1, 1, 1, 1, 1, -1]), "full_scale"),
        (backend_options(rate=5), "rate"),
        ({"bus": "ft", "base_address": BASE, "counts_per_torque": 1e6}, "counts_per_force"),
        (backend_options(bus="nope"), "unknown bus 'nope'; the rig defines: ft"),
    ],
)
def test_bad_backend_options(options, message):
    with pytest.raises(ConfigError, match=message):
        open_rig(rig_text(channel(), sensor_options=options, emulator=False))


def test_bad_emulator_options():
    small = {"base_address": BASE, "short_scale_factors": [100, 6250, 12500, 625, 625, 625]}
    with pytest.raises(ConfigError, match="fx full scale is 2000000 counts in the short format"):
        open_rig(rig_text(channel(), emulator_options=small))
    with pytest.raises(ConfigError, match="base_address"):
        open_rig(rig_text(channel(), emulator_options={}))
