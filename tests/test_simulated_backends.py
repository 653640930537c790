"""The simulated stage, force-sensor and motion-capture backends, through the device classes."""

import math

import numpy as np
import pytest
from pydantic import ValidationError

from hapticlab.apparatus.config import ApparatusSection
from hapticlab.clock import SimulatedClock
from hapticlab.devices import ForceSensor, LifecycleState, MotionCapture, ServoStage
from hapticlab.devices.backends import ForceSensorBackend, MotionCaptureBackend, StageBackend
from hapticlab.devices.lifecycle import DeviceStateError
from hapticlab.devices.registry import BackendContext, backend_class
from hapticlab.devices.simulated.backends import (
    NoiseRows,
    SimulatedForceSensorBackend,
    SimulatedMotionCaptureBackend,
    SimulatedStageBackend,
    shared_world,
)
from hapticlab.devices.simulated.world import SimulationSection

DT = 1.0 / 4000


def make_context(**sim) -> BackendContext:
    return BackendContext(
        SimulatedClock(),
        rate_hz=4000.0,
        sections={"simulation": SimulationSection(**sim), "apparatus": ApparatusSection()},
    )


def make_stage(ctx, axis, name=None, **options):
    name = name or f"stage_x{axis + 1}"
    backend = SimulatedStageBackend(
        SimulatedStageBackend.Options(axis=axis, **options), ctx.for_device(name)
    )
    return ServoStage(name, backend)


def make_sensor(ctx, name="force", **options):
    opts = SimulatedForceSensorBackend.Options(**options)
    return ForceSensor(name, SimulatedForceSensorBackend(opts, ctx.for_device(name)))


def make_mocap(ctx, name="mocap", **options):
    opts = SimulatedMotionCaptureBackend.Options(**options)
    return MotionCapture(name, SimulatedMotionCaptureBackend(opts, ctx.for_device(name)))


# ---------------------------------------------------------------------- registry and protocols
def test_entry_points_and_protocols():
    assert backend_class("stage", "simulated") is SimulatedStageBackend
    assert backend_class("force_sensor", "simulated") is SimulatedForceSensorBackend
    assert backend_class("motion_capture", "simulated") is SimulatedMotionCaptureBackend
    ctx = make_context(participant="none")
    stage, sensor, mocap = make_stage(ctx, 0), make_sensor(ctx), make_mocap(ctx)
    assert isinstance(stage.backend, StageBackend)
    assert isinstance(sensor.backend, ForceSensorBackend)
    assert isinstance(mocap.backend, MotionCaptureBackend)
    assert stage.backend.world is sensor.backend.world is mocap.backend.world is shared_world(ctx)
    with pytest.raises(ValidationError):
        SimulatedStageBackend.Options(axis=2)
    with pytest.raises(ValidationError):
        SimulatedForceSensorBackend.Options(rate=1000)
    with pytest.raises(ValidationError):
        SimulatedMotionCaptureBackend.Options(labels={"knee": "knee"})
    stage.configure()
    assert stage.identity["vendor"] == "hapticlab" and stage.identity["serial"] == "stage_x1"
    assert sensor.full_scale == (200.0, 200.0, 400.0, 20.0, 20.0, 20.0)


def test_world_defaults_without_sections():
    ctx = BackendContext(SimulatedClock())
    world = shared_world(ctx)
    assert world.simulation == SimulationSection() and world.apparatus == ApparatusSection()


# ---------------------------------------------------------------------- stage
def test_stage_holds_and_quantises():
    ctx = make_context(participant="none")
    stage = make_stage(ctx, 1, encoder_resolution=1e-5, velocity_resolution=1e-3)
    stage.bring_up()
    fb = stage.read()
    assert fb.position == pytest.approx(-0.15) and not fb.enabled and fb.fault is None
    stage.enable()
    stage.command_position(-0.1449, 0.0)
    ctx.clock.sleep(0.5)
    fb = stage.read()
    assert fb.enabled and fb.timestamp == 0.5
    assert abs(fb.position - (-0.1449)) < 1e-5
    assert fb.position / 1e-5 == pytest.approx(round(fb.position / 1e-5), abs=1e-6)
    assert fb.velocity == 0.0  # below the velocity resolution
    true = shared_world(ctx).present().position[1]
    assert abs(fb.position - true) <= 0.5e-5 + 1e-12 and fb.position != true


def test_stage_position_latency():
    ctx = make_context(participant="none")
    stage = make_stage(ctx, 0, latency_s=0.01, encoder_resolution=0.0)
    stage.bring_up()
    stage.enable()
    stage.command_position(0.0, 0.05)  # a ramp from t = 0
    ctx.clock.sleep(0.3)
    world = shared_world(ctx)
    assert stage.read().position == world.sample_at(0.29).position[0]


def test_stage_setpoint_delay_in_periods():
    """``setpoint_delay_periods: 2``: a setpoint acts two control periods after it is
    written (the drive's segment starts then, as a buffering CSP drive's would), and the
    stage declares the delay the admittance leads by."""
    ctx = make_context(participant="none")
    stage = make_stage(ctx, 0, setpoint_delay_periods=2, encoder_resolution=0.0)
    assert stage.setpoint_delay_s == pytest.approx(2 / 4000.0)
    stage.bring_up()
    stage.enable()
    world = shared_world(ctx)
    stage.command_position(0.001, 0.0)
    for _ in range(2):
        assert world.segment(0)[8] == 0.0  # the setpoint has not acted yet
        ctx.clock.sleep(1 / 4000.0)
        stage.read()
    assert world.segment(0)[8] == pytest.approx(0.001)
    assert world.segment(0)[0] == pytest.approx(2 / 4000.0)


def test_power_on_offset_until_homed():
    ctx = make_context(participant="none")
    stage = make_stage(ctx, 0, power_on_offset=0.0123, encoder_resolution=0.0)
    stage.bring_up()
    assert stage.read().position == pytest.approx(0.0123)
    stage.enable()
    stage.command_position(0.0123 + 0.002)  # in the stage's (offset) coordinates
    ctx.clock.sleep(0.4)
    assert shared_world(ctx).present().position[0] == pytest.approx(0.002, abs=1e-6)
    stage.home()
    assert stage.enabled and stage.read().enabled
    assert stage.read().position == pytest.approx(0.002, abs=1e-6)
    stage.command_position(0.0)
    ctx.clock.sleep(0.4)
    assert stage.read().position == pytest.approx(0.0, abs=1e-6)


def test_stage_fault_injection_and_reset():
    ctx = make_context(participant="none")
    stage = make_stage(ctx, 0)
    stage.bring_up()
    stage.enable()
    ctx.clock.sleep(0.01)
    world = shared_world(ctx)
    world.inject_stage_fault(0, "following error")
    fb = stage.read()
    assert fb.fault == "following error" and not fb.enabled
    assert stage.state is LifecycleState.FAULT and stage.fault_reason == "following error"
    with pytest.raises(DeviceStateError):
        stage.command_position(0.0)
    stage.reset()
    assert stage.state is LifecycleState.UNCONFIGURED and world.stage_fault(0) is None
    stage.bring_up()
    stage.enable()
    assert stage.read().fault is None and stage.read().enabled
    stage.deactivate()
    assert not world.axis_enabled(0)


# ---------------------------------------------------------------------- force sensor
def test_force_sensor_counter_latency_and_repeats():
    ctx = make_context(participant="none")
    sensor = make_sensor(ctx, rate_hz=1000.0, latency_s=0.002)
    sensor.bring_up()
    ctx.clock.sleep_until(0.0105)
    s = sensor.read()
    assert s.counter == math.floor((0.0105 - 0.002) * 1000)
    assert s.timestamp == pytest.approx(s.counter / 1000)
    ctx.clock.sleep(0.0003)
    again = sensor.read()
    assert again.counter == s.counter and np.array_equal(again.wrench, s.wrench)
    ctx.clock.sleep(0.0007)
    assert sensor.read().counter == s.counter + 1


def test_force_sensor_averages_the_physics_samples_of_its_period():
    """At 1 kHz on 4 kHz physics a sample is the mean of the 4 physics samples ending at
    its tick (D47), 1.5 physics periods (+ latency) behind it; at the physics rate, or
    with ``average: false``, it is the physics sample at the tick."""
    ctx = make_context(participant="none")
    quiet = dict(noise_force=0.0, noise_moment=0.0, bias=(0.0,) * 6)
    mean = make_sensor(ctx, "mean", rate_hz=1000.0, **quiet)
    point = make_sensor(ctx, "point", rate_hz=1000.0, average=False, **quiet)
    late = make_sensor(ctx, "late", rate_hz=1000.0, latency_s=0.002, **quiet)
    full = make_sensor(ctx, "full", rate_hz=4000.0, **quiet)
    for sensor in (mean, point, late, full):
        sensor.bring_up()
    world = shared_world(ctx)
    world.set_external_force([10.0, -5.0])  # the free handle accelerates: f_sensor changes
    ctx.clock.sleep_until(0.0105)
    physics = np.array([world.record_at(k * DT)[7:9] for k in range(37, 43)])  # samples 37..42
    assert np.ptp(physics[:4, 0]) > 1e-3  # the force does change within the period
    assert mean.read().counter == 10  # tick 10 at 10 ms: physics samples 37..40
    np.testing.assert_allclose(mean.read().wrench[:2], physics[:4].mean(axis=0), rtol=0, atol=1e-12)
    np.testing.assert_array_equal(point.read().wrench[:2], physics[3])
    assert full.read().counter == 42
    np.testing.assert_array_equal(full.read().wrench[:2], physics[5])
    assert mean.group_delay_s == pytest.approx(1.5 * DT)
    assert point.group_delay_s == 0.0 and full.group_delay_s == 0.0
    assert late.group_delay_s == pytest.approx(1.5 * DT + 0.002)
    # a latency is resolved to whole sample periods: a read at a tick returns the tick
    # 1 ms old for 0.5 ms, and the delay says so (issue 18)
    half = make_sensor(ctx, "half", rate_hz=1000.0, latency_s=0.0005, **quiet)
    half.bring_up()
    ctx.clock.sleep_until(0.012)
    assert half.read().counter == 11
    assert half.group_delay_s == pytest.approx(1.5 * DT + 0.001)
    assert mean.backend.configure()["group_delay_s"] == "0.000375"
    with pytest.raises(ValueError, match="must divide the physics rate"):
        make_sensor(ctx, "odd", rate_hz=3000.0)


def test_force_sensor_noise_is_deterministic_and_independent_of_reads():
    def samples(read_every, name="force"):
        ctx = make_context(participant="none", seed=2)
        sensor = make_sensor(ctx, name)
        sensor.bring_up()
        out = {}
        for k in range(0, 400, read_every):
            ctx.clock.sleep_until(k * DT)
            s = sensor.read()
            out[s.counter] = s.wrench
        return out

    a, b, c = samples(1), samples(4), samples(4, name="other")
    for n, w in b.items():
        np.testing.assert_array_equal(a[n], w)
    assert not np.array_equal(b[396], c[396])
    assert np.std([w[0] for w in a.values()]) == pytest.approx(0.05, rel=0.2)


def test_noise_rows_are_the_generator_stream_in_order():
    ref = np.random.default_rng(9).standard_normal((200, 3))
    scale = np.array([1.0, 0.5, 2.0])
    arrays = NoiseRows(np.random.default_rng(9), 3, block=7)
    lists = NoiseRows(np.random.default_rng(9), 3, scale=scale, as_list=True, block=7)
    n = 0
    for count in (1, 1, 5, 2, 7, 1, 30, 3, 1, 14, 6, 8, 1, 1, 1, 50, 9):
        n += count
        np.testing.assert_array_equal(arrays.skip_to_last(count), ref[n - 1])
        row = lists.skip_to_last(count)
        assert isinstance(row, list) and row == (scale * ref[n - 1]).tolist()


def test_force_sensor_noise_is_its_generator_stream():
    """Tick n carries row n of default_rng([seed, crc32(name)]) (drawn in blocks, in order)."""
    import zlib

    ctx = make_context(participant="none", seed=5)
    sensor = make_sensor(ctx, "force", noise_force=0.05, noise_moment=0.005)
    sensor.bring_up()
    ref = np.random.default_rng([5, zlib.crc32(b"force")]).standard_normal((9000, 6))
    std = np.array([0.05] * 3 + [0.005] * 3)
    clean = np.array([0.0, 0.0, 9.81 * 0.25, 0.0, 0.0, 0.0])  # the free handle at rest
    bias = np.array(SimulatedForceSensorBackend.Options().bias)
    first = sensor.read()
    kept = first.wrench.copy()
    for n in (0, 1, 2, 3, 7, 8, 4095, 4096, 4097, 8999):
        ctx.clock.sleep_until(n * DT)
        s = sensor.read()
        assert s.counter == n
        np.testing.assert_array_equal(s.wrench, clean + bias + std * ref[n])
    np.testing.assert_array_equal(first.wrench, kept)  # a returned wrench is never reused


def test_force_sensor_bias_weight_tare_and_moments():
    ctx = make_context(participant="none")
    sensor = make_sensor(ctx, noise_force=0.0, noise_moment=0.0)
    sensor.bring_up()
    w0 = sensor.read().wrench
    np.testing.assert_allclose(w0, [0.6, -0.4, 2.5 + 9.81 * 0.25, 0.02, -0.01, 0.005], atol=1e-12)
    sensor.tare()
    np.testing.assert_allclose(sensor.read().wrench, 0.0, atol=1e-12)
    world = shared_world(ctx)
    world.set_external_force([3.0, -2.0])
    ctx.clock.sleep(0.05)
    w = sensor.read().wrench
    a = world.present().acceleration
    np.testing.assert_allclose(w[:2], [3.0, -2.0] - 0.25 * a, rtol=1e-9)
    np.testing.assert_allclose(w[3:5], [-0.05 * w[1], 0.05 * w[0]], rtol=1e-9)
    assert w[2] == pytest.approx(0.0, abs=1e-12)


def test_force_sensor_tare_with_noise_removes_the_bias():
    ctx = make_context(participant="none")
    sensor = make_sensor(ctx)
    sensor.bring_up()
    before = sensor.read().wrench
    assert before[0] == pytest.approx(0.6, abs=0.25)
    sensor.tare()
    means = []
    for k in range(1, 401):
        ctx.clock.sleep_until(k * DT)
        means.append(sensor.read().wrench)
    m = np.mean(means, axis=0)
    assert np.all(np.abs(m[:3]) < 0.25) and np.all(np.abs(m[3:]) < 0.025)


def test_force_sensor_saturation():
    ctx = make_context(participant="none")
    sensor = make_sensor(ctx, full_scale=(50, 50, 400, 20, 20, 20))
    sensor.bring_up()
    assert not sensor.read().saturated
    shared_world(ctx).set_external_force([80.0, 0.0])
    ctx.clock.sleep(0.001)
    s = sensor.read()
    assert s.saturated and s.wrench[0] == pytest.approx(50.0)


def test_force_sensor_stale_injection_freezes_the_counter():
    ctx = make_context(participant="none")
    sensor = make_sensor(ctx)
    sensor.bring_up()
    ctx.clock.sleep(0.01)
    s = sensor.read()
    sensor.backend.inject_stale()
    ctx.clock.sleep(0.01)
    frozen = sensor.read()
    assert frozen.counter == s.counter and np.array_equal(frozen.wrench, s.wrench)
    sensor.backend.clear_stale()
    assert sensor.read().counter == s.counter + 40


# ---------------------------------------------------------------------- motion capture
def test_mocap_markers_and_geometry():
    ctx = make_context(marker_height=0.03)
    mocap = make_mocap(ctx)
    mocap.bring_up()
    assert mocap.marker_names == ("shoulder", "elbow", "hand")
    shared_world(ctx).participant.reach((0.05, 0.0), 0.5)
    for k in range(1, 60):
        ctx.clock.sleep_until(k * 0.0051)
        f = mocap.read()
        assert f.frame == math.floor(ctx.clock.now() * 100 + 1e-9)
        assert f.timestamp == pytest.approx(f.frame / 100) and not f.missing
        m = f.markers
        tol = 6 * 2e-4 * math.sqrt(2)
        assert abs(np.linalg.norm(m["elbow"] - m["shoulder"]) - 0.29) < tol
        assert abs(np.linalg.norm(m["hand"] - m["elbow"]) - 0.34) < tol
        assert abs(m["hand"][2] - 0.03) < 6 * 2e-4
        truth = shared_world(ctx).sample_at(f.timestamp).position
        np.testing.assert_allclose(f.bodies["handle"].position[:2], truth, atol=6 * 2e-4)
        np.testing.assert_array_equal(f.bodies["handle"].rotation, np.eye(3))


def test_mocap_dropout_and_missing_labels():
    ctx = make_context()
    mocap = make_mocap(ctx, dropout=0.2, labels={"hand": "HND", "elbow": "ELB"})
    mocap.bring_up()
    assert set(mocap.marker_names) == {"HND", "ELB"}
    lost = 0
    for k in range(1, 501):
        ctx.clock.sleep_until(k * 0.01)
        f = mocap.read()
        lost += len(f.missing)
        for label in f.missing:
            assert np.all(np.isnan(f.markers[label]))
    assert lost / 1000 == pytest.approx(0.2, abs=0.05)
    clean = make_mocap(make_context(), name="m2")
    clean.bring_up()
    clean.backend.inject_missing("elbow")
    f = clean.read()
    assert f.missing == frozenset({"elbow"}) and np.all(np.isnan(f.markers["elbow"]))
    clean.backend.clear_missing("elbow")
    assert not clean.read().missing
    with pytest.raises(ValueError):
        clean.backend.inject_missing("knee")


def test_mocap_without_participant_sees_only_the_hand():
    ctx = make_context(participant="none")
    mocap = make_mocap(ctx)
    mocap.bring_up()
    f = mocap.read()
    assert f.missing == frozenset({"shoulder", "elbow"})
    np.testing.assert_allclose(f.markers["hand"][:2], [0.0, -0.15], atol=2e-3)


# ---------------------------------------------------------------------- the rendered admittance
def test_reach_through_a_rendered_admittance():
    """An admittance loop at 4 kHz on the devices: read the force, integrate
    M_adm xdd + D_adm xd = f_sensor by explicit Euler, command position + velocity.
    The participant's reach (shoulder frame [0, 0.30] -> [0, 0.55]) arrives at the goal."""
    ctx = make_context(seed=0)
    stages = [make_stage(ctx, 0), make_stage(ctx, 1)]
    sensor = make_sensor(ctx)
    for d in (*stages, sensor):
        d.bring_up()
    sensor.tare()
    x = np.array([s.read().position for s in stages])
    v = np.zeros(2)
    for s in stages:
        s.enable()
    app = ApparatusSection()
    M, D = np.array(app.M_adm), np.array(app.D_adm)
    world = shared_world(ctx)
    goal = np.array([0.0, 0.10])
    world.participant.reach(goal, 2.0)
    clock = ctx.clock
    for _ in range(int(2.5 * 4000)):
        f = sensor.read().wrench[:2]
        a = (f - D * v) / M
        x = x + DT * v
        v = v + DT * a
        for i, s in enumerate(stages):
            s.command_position(float(x[i]), float(v[i]))
        clock.sleep(DT)
    hand = world.present().position
    assert np.linalg.norm(hand - goal) < 5e-3
    assert np.linalg.norm(hand - x) < 1e-3  # the stages track the rendered admittance
    assert world.participant.reach_done
    assert all(s.read().fault is None for s in stages)
