"""The JR3-over-CAN backend against its firmware emulator, through the rig file path.

No hardware: python-can ``virtual`` buses, one channel per test.
"""

from __future__ import annotations

import math
import time

import can_force_rig
import numpy as np
import pytest

from hapticlab.clock import RealTimeClock
from hapticlab.config import ConfigError
from hapticlab.devices.can import jr3_frames as jf
from hapticlab.devices.can.sniffer import BusSniffer
from hapticlab.devices.lifecycle import DeviceFault, LifecycleState
from hapticlab.devices.simulated.backends import shared_world

pytestmark = pytest.mark.emulated

RATE = can_force_rig.RATE
open_rig = can_force_rig.open_rig
cycle = can_force_rig.cycle


def channel() -> str:
    return can_force_rig.channel("jr3")


def rig_text(
    ch: str,
    sensor_options: dict | None = None,
    emulator_options: dict | None = None,
    emulator: bool = True,
    backend: str = "jr3_can",
    sensor_name: str = "force",
    seed: int = 3,
) -> str:
    """A rig: two simulated stages and a force sensor (jr3_can on bus ``ft`` by default)."""
    return can_force_rig.force_rig_text(
        ch,
        backend=backend,
        sensor_options={"bus": "ft", "node_id": 1} if sensor_options is None else sensor_options,
        emulator_kind="jr3",
        emulator_options=emulator_options if emulator_options is not None else {"node_id": 1},
        emulator=emulator,
        sensor_name=sensor_name,
        seed=seed,
    )


# ---------------------------------------------------------------------- codec
# ---------------------------------------------------------------------- expected frames
def test_expected_frames_of_configure_activate_read_tare():
    ch = channel()
    sensor = {
        "noise_force": 0.0,
        "noise_moment": 0.0,
        "full_scale": [256, 256, 512, 25.6, 25.6, 25.6],
        # the handle's weight 9.81 * 0.25 = 2.4525 N loads fz: bias 1.5475 makes fz 4 N
        "bias": [10.0, -5.0, 1.5475, 0.5, -0.25, 0.125],
    }
    text = rig_text(
        ch,
        sensor_options={"bus": "ft", "node_id": 5, "filter_cutoff_hz": 10.25},
        emulator_options={"node_id": 5, "sensor": sensor, "zero_on_start": False},
    )
    with BusSniffer(ch) as sniffer, open_rig(text) as rig:
        for stage in rig.stages:
            stage.bring_up()
            stage.enable()  # the handle is held: no load on the sensor but its weight
        force = rig.force_sensor
        force.bring_up()
        assert force.full_scale == pytest.approx((256, 256, 512, 25.6, 25.6, 25.6))
        s0 = cycle(rig)
        force.tare()
        s1 = cycle(rig)
        force.bring_down()
        frames = sniffer.frames()
    ok = bytes([jf.STATE_READY])
    assert frames == [
        (0x705, b""),  # bootup of the board (emulator start)
        (0x405, b""),  # get state (ping)
        (0x105, ok),
        (0x285, b""),  # stop
        (0x105, ok),
        (0x485, b""),  # get full scales (forces): 256, 256, 512 N
        (0x105, bytes.fromhex("00 0001 0001 0002")),
        (0x505, b""),  # get full scales (moments): 256, 256, 256 N dm
        (0x105, bytes.fromhex("00 0001 0001 0001")),
        (0x185, bytes.fromhex("0104")),  # start sync, 10.25 Hz = 1025 = 0x0401
        (0x105, ok),
        (0x080, b""),  # SYNC of the cycle
        (0x605, bytes.fromhex("8002 c0fe 8000 0000")),  # 10, -5, 4 N; counter 0
        (0x685, bytes.fromhex("4001 60ff 5000 0000")),  # 0.5, -0.25, 0.125 N m
        (0x305, b""),  # zero offsets
        (0x105, ok),
        (0x080, b""),
        (0x605, bytes.fromhex("0000 0000 0000 0100")),  # zeroed; counter 1
        (0x685, bytes.fromhex("0000 0000 0000 0100")),
        (0x285, b""),  # stop (deactivate)
        (0x105, ok),
    ]
    np.testing.assert_allclose(s0.wrench, [10.0, -5.0, 4.0, 0.5, -0.25, 0.125], atol=1e-12)
    assert (s0.counter, s1.counter) == (0, 1)
    assert s0.timestamp == pytest.approx(1e-3) and s1.timestamp == pytest.approx(2e-3)
    np.testing.assert_allclose(s1.wrench, 0.0, atol=1e-12)
    assert force.identity["full_scale_source"] == "sensor"
    assert force.group_delay_s == pytest.approx(1.0 / (2.0 * math.pi * 10.25))


def test_group_delay_from_the_options_and_the_filter():
    """``group_delay_s`` is the option plus the first-order filter's 1 / (2 pi f_c); it
    follows a cut-off changed by set filter, and 0 Hz (unfiltered) adds nothing."""
    ch = channel()
    options = {"bus": "ft", "node_id": 1, "group_delay_s": 0.000375}
    with open_rig(rig_text(ch, sensor_options=options)) as rig:
        force = rig.force_sensor
        force.bring_up()
        assert force.group_delay_s == pytest.approx(0.000375)
        force.backend.set_filter(200.0)
        assert force.group_delay_s == pytest.approx(0.000375 + 1.0 / (400.0 * math.pi))
        force.backend.set_filter(0.0)
        assert force.group_delay_s == pytest.approx(0.000375)


# ---------------------------------------------------------------------- against the simulation
def test_sync_reading_matches_the_simulated_sensor():
    """Same seed, same sensor name and options: the JR3 path differs from the simulated
    sensor only by the int16 quantisation, at most half a count = full_scale / 32768
    per channel (fs = 200, 200, 400 N, 20 N m: 6.1 mN, 12.2 mN, 0.61 mN m)."""
    ch = channel()
    sensor = {"noise_force": 0.2, "noise_moment": 0.02}
    jr3 = open_rig(
        rig_text(ch, emulator_options={"node_id": 1, "sensor": sensor, "zero_on_start": False})
    )
    ref = open_rig(can_force_rig.reference_rig_text(ch, sensor))
    with jr3, ref:
        can_force_rig.hold_under_force(jr3, ref)
        fs = np.array(jr3.force_sensor.full_scale)
        worst, a = can_force_rig.compare_with_reference(
            jr3, ref, 300, fs / 32768, lambda k, a, b: a.counter == k
        )
        assert np.all(worst > 0)  # the quantisation is really there
        assert abs(a.wrench[0] - 3.6) < 1.0  # the external force (plus 0.6 N bias) is seen


# ---------------------------------------------------------------------- faults
def test_counter_gap_faults_the_device():
    ch = channel()
    with open_rig(rig_text(ch)) as rig:
        rig.bring_up()
        emu = rig.emulators["ft_emu"]
        for k in range(5):
            assert cycle(rig).counter == k
        emu.skip_frames(3)
        with pytest.raises(
            DeviceFault, match=r"JR3 counter gap: expected 5, got 8 \(3 frames lost\)"
        ):
            cycle(rig)
        assert rig.force_sensor.state is LifecycleState.FAULT


def test_counter_gap_within_tolerance_and_wraparound():
    ch = channel()
    text = rig_text(ch, sensor_options={"bus": "ft", "node_id": 1, "max_counter_gap": 3})
    with open_rig(text) as rig:
        rig.bring_up()
        emu = rig.emulators["ft_emu"]
        emu.counter = 0xFFFD  # the uint16 counter wraps: the unwrapped one goes on
        assert [cycle(rig).counter for _ in range(5)] == [0, 1, 2, 3, 4]
        assert emu.counter == 2
        emu.skip_frames(3)  # tolerated
        assert cycle(rig).counter == 8


def test_saturation_flagged():
    ch = channel()
    with open_rig(rig_text(ch)) as rig:
        before, loaded, released = can_force_rig.saturate_and_release(rig)
        assert before.saturated is False
        assert loaded.saturated is True  # 500 N, beyond the 200 N full scale of fx
        assert loaded.wrench[0] == pytest.approx(200.0)  # sent at full scale
        assert released.saturated is False
        rig.emulators["ft_emu"].saturate("mz")  # int16 limit
        s = cycle(rig)
        assert s.saturated is True and s.wrench[5] == pytest.approx(32767 * 20 / 16384)


def test_stale_when_the_emulator_stops():
    ch = channel()
    text = rig_text(
        ch, sensor_options={"bus": "ft", "node_id": 1, "sync_wait_s": can_force_rig.MISS_WAIT_S}
    )
    with open_rig(text) as rig:
        rig.bring_up()
        emu = rig.emulators["ft_emu"]
        last = cycle(rig)
        emu.stop()
        for _ in range(3):
            s = cycle(rig)
            assert (s.counter, s.timestamp) == (last.counter, last.timestamp)
        emu.resume()
        s = cycle(rig)
        assert s.counter == last.counter + 1 and s.timestamp > last.timestamp


def test_corrupt_pair_is_rejected():
    ch = channel()
    options = {
        "bus": "ft",
        "node_id": 1,
        "sync_wait_s": can_force_rig.MISS_WAIT_S,
        "max_counter_gap": 1,
    }
    with open_rig(rig_text(ch, sensor_options=options)) as rig:
        rig.bring_up()
        backend = rig.force_sensor.backend
        last = cycle(rig)
        rig.emulators["ft_emu"].corrupt_next_frame()
        s = cycle(rig)  # the pair's counters differ: no new sample
        assert s.counter == last.counter and backend.rejected_frames == 1
        assert cycle(rig).counter == last.counter + 2  # that pair is lost: a gap of 1


def test_async_mode_streams_on_its_own_timer():
    """On a real-time clock the board streams on its wall-time timer, unprompted."""
    ch = channel()
    text = rig_text(
        ch,
        sensor_options={"bus": "ft", "node_id": 1, "mode": "async", "async_period_s": 0.002},
    )
    with BusSniffer(ch) as sniffer, open_rig(text, clock=RealTimeClock()) as rig:
        rig.bring_up()
        time.sleep(0.05)
        first = cycle(rig)
        time.sleep(0.05)
        second = cycle(rig)
        assert second.counter > first.counter >= 0
        assert (0x201, bytes.fromhex("0000 d0070000")) in sniffer.frames([0x201])
        assert not sniffer.frames([0x080])  # no SYNC in async mode
        load = rig.force_sensor.backend.bus.load()
        assert load.frames_per_second == pytest.approx(1000.0)  # 2 frames / 2 ms


ASYNC_MEAN = {
    "bus": "ft",
    "node_id": 1,
    "mode": "async",
    "async_period_s": 0.0005,
    "period_mean": True,
}
"""A board streaming at 2 kHz, the backend averaging each 1 ms control period (D49)."""


def test_async_on_a_simulated_clock_keeps_the_newest_and_the_period_mean():
    """On a simulated clock the emulated board streams on simulated time: each advance
    of the clock sends the 2 kHz pairs due by then, received before the sleep returns,
    and the backend sends nothing (no SYNC, as on a real-time clock). Every read's
    newest pair is the board's sample at the read (the simulated sensor's, to half a
    count), its period mean the mean of the two samples of the period (of one at the
    first read, when the stream starts), and the counter advances by 2 per period. A
    jump of the clock restarts the board's timer at the new time, without a counter
    gap and without the jump's backlog."""
    ch = channel()
    sensor = {"rate_hz": 2000, "average": False, "noise_force": 0.2, "noise_moment": 0.02}
    jr3 = open_rig(
        rig_text(
            ch,
            sensor_options=ASYNC_MEAN,
            emulator_options={"node_id": 1, "sensor": sensor, "zero_on_start": False},
        )
    )
    ref = open_rig(can_force_rig.reference_rig_text(ch, sensor))
    with BusSniffer(ch) as sniffer, jr3, ref:
        can_force_rig.hold_under_force(jr3, ref)
        force = jr3.force_sensor
        assert force.records_period_mean
        assert force.group_delay_s == pytest.approx(0.00025)  # (2 - 1) / 2 async periods
        half = np.array(force.full_scale) / 32768 + 1e-12
        ref.clock.sleep(0.5 / RATE)  # the reference reads at the two ticks of a period
        first = None
        for k in range(200):
            early = ref.force_sensor.read()
            ref.clock.sleep(0.5 / RATE)
            late = ref.force_sensor.read()
            ref.clock.sleep(0.5 / RATE)
            a = cycle(jr3)
            first = a.counter if first is None else first
            assert a.counter == first + 2 * k
            assert np.all(np.abs(a.wrench - late.wrench) <= half)
            # the stream starts at the first read: its mean is of that one pair
            mean = 0.5 * (early.wrench + late.wrench) if k else a.wrench
            assert np.all(np.abs(force.period_mean() - mean) <= half)
        assert np.abs(force.period_mean() - a.wrench).max() > 1e-3  # two different samples
        assert not sniffer.frames([0x080])  # the backend marks no read
        jr3.clock.sleep(2.0)  # the jump restarts the timer: one pair at its end
        assert force.read().counter == a.counter + 1
        b = cycle(jr3)
        assert b.counter == a.counter + 3  # no counter gap, no backlog
        assert cycle(jr3).counter == b.counter + 2
        assert force.backend.bus.load().frames_per_second == pytest.approx(4000.0)


def test_the_manipulandum_records_the_period_mean_and_controls_with_the_newest():
    """With ``period_mean`` the loop's force (safety, admittance) is the newest pair and
    the recorded wrench each cycle's period mean (D49)."""
    from hapticlab.control.loop import ControlLoop

    sensor = {"rate_hz": 2000, "average": False, "noise_force": 0.2}
    text = rig_text(channel(), sensor_options=ASYNC_MEAN, emulator_options={"sensor": sensor})
    with open_rig(text) as rig:
        m, recorder, sink = can_force_rig.recording_manipulandum(rig)
        m.hold()
        shared_world(rig.context).set_external_force([3.0, -2.0])
        newest, means = [], []

        def step(k, t):
            m.step(k, t)
            newest.append(m.f.copy())
            means.append(rig.force_sensor.period_mean()[:2].copy())
            return True

        ControlLoop(rig.clock, rig.spec.rate_hz).run(step, duration_s=0.1)
        recorder.close({})
        recorded = sink.data()["wrench"][:, :2]
    assert m.trip is None
    assert np.array_equal(recorded, np.array(means))
    assert np.abs(recorded - np.array(newest)).max() > 0.05  # not the newest pair
    assert abs(recorded[-50:, 0].mean() - 3.0) < 0.2  # the external force is recorded


# ---------------------------------------------------------------------- bad options
@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"bus": "ft", "node_id": 0}, "node_id"),
        ({"bus": "ft", "node_id": 128}, "node_id"),
        ({"bus": "ft", "node_id": 1, "mode": "poll"}, "mode"),
        ({"bus": "ft", "node_id": 1, "full_scale": [1, 1, 1, 1, 1, -1]}, "full_scale"),
        ({"bus": "ft", "node_id": 1, "filter_cutoff_hz": 700}, "filter_cutoff_hz"),
        ({"bus": "ft", "node_id": 1, "mode": "async", "async_period_s": 1.5e-6}, "whole"),
        ({"bus": "ft", "node_id": 1, "period_mean": True}, "period_mean needs mode: async"),
        ({**ASYNC_MEAN, "async_period_s": 0.0003}, "whole number of async periods"),
        ({"bus": "ft", "node_id": 1, "rate": 5}, "rate"),
        ({"bus": "nope", "node_id": 1}, "unknown bus 'nope'; the rig defines: ft"),
        ({"node_id": 1}, "bus"),
    ],
)
def test_bad_backend_options(options, message):
    with pytest.raises(ConfigError, match=message):
        open_rig(rig_text(channel(), sensor_options=options, emulator=False))


def test_bad_emulator_options():
    bad_fs = {"node_id": 1, "sensor": {"full_scale": [200, 200, 400, 20.05, 20, 20]}}
    with pytest.raises(ConfigError, match="not representable"):
        open_rig(rig_text(channel(), emulator_options=bad_fs))
    with pytest.raises(ConfigError, match="noise_forse"):
        open_rig(rig_text(channel(), emulator_options={"node_id": 1, "sensor": {"noise_forse": 1}}))


def test_no_answer_and_not_initialized():
    text = rig_text(
        channel(),
        sensor_options={"bus": "ft", "node_id": 1, "response_timeout_s": 0.02},
        emulator_options={"node_id": 2},  # another board: nobody answers node 1
    )
    with open_rig(text) as rig:
        with pytest.raises(DeviceFault, match="no acknowledge to get state"):
            rig.force_sensor.bring_up()
    text = rig_text(channel(), emulator_options={"node_id": 1, "ready": False})
    with open_rig(text) as rig, pytest.raises(DeviceFault, match="not initialized"):
        rig.force_sensor.bring_up()


def test_full_scale_from_options_skips_the_query_and_rotation():
    ch = channel()
    text = rig_text(
        ch,
        sensor_options={
            "bus": "ft",
            "node_id": 1,
            "full_scale": [200, 200, 400, 20, 20, 20],
            "mounting_angle_deg": 90,
        },
        emulator_options={
            "node_id": 1,
            "zero_on_start": False,
            "sensor": {"noise_force": 0, "noise_moment": 0, "bias": [1, 0, 0, 0, 0, 0]},
        },
    )
    with BusSniffer(ch) as sniffer, open_rig(text) as rig:
        rig.bring_up()
        s = cycle(rig)
        assert not sniffer.frames([0x481, 0x501])
    assert rig.force_sensor.identity["full_scale_source"] == "options"
    # sensor x is apparatus y for a 90 degree mounting
    np.testing.assert_allclose(s.wrench[:2], [0.0, 1.0], atol=1e-3)


def test_node_id_clashing_with_a_canopen_node_is_refused():
    import canopen

    with open_rig(rig_text(channel())) as rig:
        network = rig.force_sensor.backend.bus.network
        network.add_node(canopen.RemoteNode(1, canopen.ObjectDictionary()))
        with pytest.raises(DeviceFault, match="collide"):
            rig.force_sensor.bring_up()
