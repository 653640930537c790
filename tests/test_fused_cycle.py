"""The fused device I/O and the compiled control cycle give the data of the devices used
one by one (bit for bit), and step aside outside their plain case."""

from __future__ import annotations

import numpy as np
import pytest

from hapticlab.apparatus import control_cycle as cc
from hapticlab.apparatus.config import ApparatusSection
from hapticlab.apparatus.exercise import ReachingExercise
from hapticlab.apparatus.manipulandum import RECORD_CHANNELS, Mode, manipulandum_from_rig
from hapticlab.clock import SimulatedClock
from hapticlab.control.loop import ControlLoop
from hapticlab.devices import ForceSensor, FusedDevices, ServoStage, fused_devices
from hapticlab.devices.registry import BackendContext
from hapticlab.devices.simulated.backends import (
    SimulatedForceSensorBackend,
    SimulatedStageBackend,
    shared_world,
)
from hapticlab.devices.simulated.world import SimulationSection
from hapticlab.rig import DEFAULT_RIG, Rig
from hapticlab.session.recorder import MemorySink, SampleRecorder

DT = 1.0 / 4000


def devices(**stage_options):
    """Two simulated stages (x1 on axis 0, x2 on axis 1) and a sensor on one new world,
    brought up, the stages enabled."""
    ctx = BackendContext(
        SimulatedClock(),
        rate_hz=4000.0,
        sections={"simulation": SimulationSection(), "apparatus": ApparatusSection()},
    )
    stages = []
    for axis in (0, 1):
        name = f"stage_x{axis + 1}"
        opts = SimulatedStageBackend.Options(axis=axis, **stage_options)
        stages.append(ServoStage(name, SimulatedStageBackend(opts, ctx.for_device(name))))
    opts = SimulatedForceSensorBackend.Options()
    sensor = ForceSensor("force", SimulatedForceSensorBackend(opts, ctx.for_device("force")))
    for d in (*stages, sensor):
        d.bring_up()
    for s in stages:
        s.enable()
    return ctx, stages, sensor


def test_fused_devices_read_and_command_as_the_devices_one_by_one():
    ctx_a, stages_a, sensor_a = devices(velocity_resolution=1e-6)
    ctx_b, stages_b, sensor_b = devices(velocity_resolution=1e-6)
    fused = fused_devices(stages_a, sensor_a)
    assert isinstance(fused, FusedDevices)
    xv, wrench = np.zeros(4), np.zeros(6)
    for k in range(400):
        for ctx in (ctx_a, ctx_b):
            ctx.clock.sleep_until(k * DT)
        got = fused.read(xv, wrench)
        assert got is not None
        fb1, fb2 = (s.read() for s in stages_b)
        w = sensor_b.read()
        assert xv.tolist() == [fb1.position, fb2.position, fb1.velocity, fb2.velocity]
        assert wrench.tolist() == w.wrench.tolist()
        assert got == (w.counter, w.saturated, fb1.timestamp) and fb1.timestamp == fb2.timestamp
        # a setpoint that moves both axes, from the positions just read
        x1, x2 = xv[0] + 2e-5 * np.sin(k / 40), xv[1] - 1e-5
        assert fused.command(x1, 0.01, x2, -0.02)
        stages_b[0].command_position(x1, 0.01)
        stages_b[1].command_position(x2, -0.02)
    world_a, world_b = shared_world(ctx_a), shared_world(ctx_b)
    assert world_a.segment(0) == world_b.segment(0)
    assert world_a.segment(1) == world_b.segment(1)


def test_fused_devices_step_aside_outside_the_plain_case():
    ctx, stages, sensor = devices()
    fused = fused_devices(stages, sensor)
    xv, wrench = np.zeros(4), np.zeros(6)
    assert fused.read(xv, wrench) is not None
    # outside the travel, or a disabled stage: commanded one by one (which raises)
    lo, hi = stages[0].travel
    assert not fused.command(hi + 1e-3, 0.0, 0.0, 0.0)
    stages[1].disable()
    assert not fused.command(0.0, 0.0, 0.0, 0.0)
    stages[1].enable()
    # an injected stale sensor: read one by one
    sensor.backend.inject_stale()
    assert fused.read(xv, wrench) is None
    sensor.backend.clear_stale()
    # a stage not ACTIVE
    stages[0].deactivate()
    assert fused.read(xv, wrench) is None
    # a stage with a latency or a setpoint delay: no fused I/O for these
    ctx2, stages2, sensor2 = devices(latency_s=0.001)
    assert fused_devices(stages2, sensor2).read(xv, wrench) is None
    ctx3, stages3, sensor3 = devices(setpoint_delay_periods=1)
    assert not fused_devices(stages3, sensor3).command(0.0, 0.0, -0.15, 0.0)


def reach(fused: bool, tmp_path):
    """A reach on the default simulated rig; the devices fused or used one by one."""
    with Rig.load(DEFAULT_RIG) as rig:
        rig.bring_up()
        sink = MemorySink()
        recorder = SampleRecorder(sink, RECORD_CHANNELS)
        m = manipulandum_from_rig(rig, recorder)
        assert m._fused is not None  # the simulated rig's devices are fused
        if not fused:
            m._fused = None
        m.tare()
        m.enable()
        exercise = ReachingExercise.on_rig(m, rig, duration_s=1.5)
        ControlLoop(rig.clock, rig.spec.rate_hz).run(exercise)
        recorder.close()
        return sink.data(), m


def test_the_manipulandum_records_the_same_samples_with_the_devices_fused(tmp_path):
    a, m = reach(True, tmp_path)
    b, _ = reach(False, tmp_path)
    assert m.trip is None and np.any(a["mode"] == Mode.ADMITTANCE)
    for name in a:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)


def test_the_control_buffer_names_a_limit_before_changing_anything():
    """A limit that fails returns LIMIT_FAILED with the state untouched (the supervisor
    then names the trip and the cycle runs again without the checks)."""
    with Rig.load(DEFAULT_RIG) as rig:
        rig.bring_up()
        m = manipulandum_from_rig(rig)
        m.enable()
        m.step(0, rig.clock.now())
        m.x[1] = 1.0  # far outside the workspace
        state = (m._c.copy(), m._sample.copy())
        code = cc.control_cycle(
            m._c,
            0.0,
            1,
            True,
            0.0,
            1,
            False,
            0.0,
            0.0,
            m._sample,
            m._mats,
            m._path,
            m._pert_rows,
            m.admittance.state,
        )
        assert code == cc.LIMIT_FAILED
        assert np.array_equal(m._c[cc.C_SAFETY + 8 :], state[0][cc.C_SAFETY + 8 :])
        # the command and u_pert as they were (t, the mode and the counter are this cycle's)
        cmd = slice(cc.ROW_X_CMD, cc.ROW_MODE)
        assert np.array_equal(m._sample[cmd], state[1][cmd])


@pytest.mark.parametrize("mode", [Mode.HOLD, Mode.DISABLED])
def test_the_row_records_the_mode_after_a_trip(mode):
    with Rig.load(DEFAULT_RIG) as rig:
        rig.bring_up()
        sink = MemorySink()
        recorder = SampleRecorder(sink, RECORD_CHANNELS)
        m = manipulandum_from_rig(rig, recorder)
        if mode is Mode.HOLD:
            m.enable()
        t = rig.clock.now()
        m.step(0, t)
        m.emergency_stop()
        m.step(1, t + DT)
        recorder.close()
        d = sink.data()
    assert d["mode"].tolist() == [int(mode), int(Mode.TRIPPED)]
