"""The simulated world: apparatus physics, participant coupling, determinism."""

import math

import numpy as np
import pytest
from pydantic import ValidationError

from hapticlab.apparatus.config import ApparatusSection
from hapticlab.devices.simulated.participant import NoiseStream
from hapticlab.devices.simulated.world import SimulatedWorld, SimulationSection
from hapticlab.model import kernel
from hapticlab.model.coupling import admittance_coupled_acceleration
from hapticlab.model.kernel import evaluate
from hapticlab.model.kinematics import (
    forward_kinematics,
    inverse_kinematics,
    jacobian,
    jacobian_dot,
    solve2,
)
from hapticlab.model.rigid_body import coriolis_matrix, inertia_matrix
from hapticlab.sim.linear_arm import ArmInputs, ArmState, simulate_admittance
from hapticlab.sim.noise import brownian_noise

FS = 4000.0
DT = 1.0 / FS


def world(**kwargs) -> SimulatedWorld:
    return SimulatedWorld(SimulationSection(**kwargs), ApparatusSection())


def arm_eval(w: SimulatedWorld, q1, q2, w1, w2, t, tau1, tau2) -> tuple:
    """The coupled arm + handle of ``w`` at one instant with its present servo inputs
    (:func:`hapticlab.model.kernel.evaluate`): (qdd1, qdd2, x1, x2, v1, v2, a1, a2, u1, u2)."""
    b = w._buf.tolist()
    arm = tuple(b[kernel.ARM : kernel.ARM + 11])
    s1 = tuple(b[kernel.SERVO1 : kernel.SERVO1 + 4])
    s2 = tuple(b[kernel.SERVO2 : kernel.SERVO2 + 4])
    return evaluate(q1, q2, w1, w2, t, tau1, tau2, arm, s1, w.segment(0), s2, w.segment(1))


def run(w: SimulatedWorld, duration: float):
    """Records of every physics sample over ``duration`` from the present."""
    out = []
    k0 = w.step_index
    for k in range(int(round(duration * FS))):
        out.append(w.record_at((k0 + k) * DT))
    return np.array(out)


# ---------------------------------------------------------------------- section
def test_section_defaults_and_validation():
    s = SimulationSection()
    assert s.physics_rate_hz == 4000 and s.participant == "linear" and s.participant_noise
    assert s.shoulder == (0.0, -0.45) and s.start_position == (0.0, -0.15)
    assert s.stage_mass == (2.0, 2.0) and s.friction == (5.0, 5.0)
    with pytest.raises(ValidationError):
        SimulationSection(unknown=1)
    with pytest.raises(ValidationError):
        SimulationSection(physics_rate_hz=0)
    with pytest.raises(ValidationError):
        SimulationSection(participant="robot")
    with pytest.raises(ValidationError):
        s.seed = 3  # frozen


def test_initial_state():
    w = world()
    p = w.present()
    assert p.time == 0.0
    np.testing.assert_allclose(p.position, [0.0, -0.15], atol=1e-12)
    np.testing.assert_array_equal(p.velocity, [0.0, 0.0])
    q, qd = w.joint_state()
    np.testing.assert_allclose(q, inverse_kinematics(np.array([0.0, 0.30]), 0.29, 0.34))
    assert not w.axis_enabled(0) and not w.axis_enabled(1)
    assert w.participant.mode == "follow"
    assert world(participant="none").participant is None


# ---------------------------------------------------------------------- physics pieces
def test_scalar_dynamics_match_admittance_coupled_acceleration():
    w = world(participant_noise=False)
    w.enable_axis(0)
    w.enable_axis(1)
    w.set_setpoint(0, 0.01, 0.05, t=0.0)
    w.set_setpoint(1, -0.12, -0.02, t=0.0)
    w.set_external_force([3.0, -2.0])
    rng = np.random.default_rng(5)
    M_a = np.diag(w.moving_mass)
    D = np.diag(w.friction + w.Kd)
    pi = w.participant.segments.pi
    for _ in range(20):
        q = inverse_kinematics(np.array([0.0, 0.30]), 0.29, 0.34) + rng.normal(0, 0.2, 2)
        qd = rng.normal(0, 1.0, 2)
        tau = rng.normal(0, 2.0, 2)
        t = rng.uniform(0.001, 0.1)
        qdd1, qdd2, x1, x2, v1, v2, a1, a2, u1, u2 = arm_eval(w, *q, *qd, t, *tau)
        x = forward_kinematics(q, 0.29, 0.34) + w.shoulder
        # the drive reaches a setpoint one interpolation period (here dt) after it is
        # given, then extrapolates with the velocity feed-forward
        s = t - w.dt
        x_r = np.array([0.01 + 0.05 * s, -0.12 - 0.02 * s])
        u = w.Kp * (x_r - x) + w.Kd * np.array([0.05, -0.02]) + np.array([3.0, -2.0])
        ref = admittance_coupled_acceleration(q, qd, tau, u, pi, 0.29, 0.34, M_a, D)
        np.testing.assert_allclose([qdd1, qdd2], ref, rtol=1e-10, atol=1e-9)
        np.testing.assert_allclose([x1, x2], x, atol=1e-14)
        np.testing.assert_allclose([u1, u2], u, rtol=1e-12)
        J = jacobian(q, 0.29, 0.34)
        np.testing.assert_allclose([v1, v2], J @ qd, atol=1e-13)
        a = J @ ref + jacobian_dot(q, qd, 0.29, 0.34) @ qd
        np.testing.assert_allclose([a1, a2], a, rtol=1e-9, atol=1e-9)


def test_compiled_linear_torque_matches_internal_torque():
    """The kernel's impedance law with the prepared inputs is LinearArm.internal_torque."""
    w = world()
    p = w.participant
    assert p.compiled
    p.reach((0.02, 0.05), 0.5)
    w.advance_to(0.3)  # feedback on after delta_v
    k = w.step_index
    rng = np.random.default_rng(2)
    for _ in range(5):
        q1, q2, w1, w2 = rng.normal(0.8, 0.3, 4)
        p.prepare(k, q1, q2, w1, w2)
        fast_now = p.torque(q1, q2, w1, w2, False)
        fast_mid = p.torque(q1 + 0.01, q2, w1, w2 - 0.1, True)
        p.compiled = False
        p.prepare(k, q1, q2, w1, w2)
        slow_now = p.torque(q1, q2, w1, w2, False)
        slow_mid = p.torque(q1 + 0.01, q2, w1, w2 - 0.1, True)
        # and directly through LinearArm.internal_torque
        direct = p.arm.internal_torque(ArmState(np.array([[q1, q2]]), np.array([[w1, w2]])), p._now)
        p.compiled = True
        np.testing.assert_allclose(fast_now, slow_now, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(fast_mid, slow_mid, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(slow_now, direct[0], rtol=1e-15)
    assert isinstance(p._now, ArmInputs) and p._now.delayed_error is not None


@pytest.mark.parametrize("kind", ["linear", "neuromechanical"])
def test_rendered_admittance_world_equals_simulate_admittance(kind):
    """Disabled stages whose carriage is M_adm with friction D_adm render the ideal
    admittance exactly: the world then reproduces simulate_admittance (same midpoint
    rule, same inputs), with a constant external force as the perturbation."""
    app = ApparatusSection()
    sim = SimulationSection(
        participant=kind, participant_noise=False, stage_mass=app.M_adm, friction=app.D_adm
    )
    w = SimulatedWorld(sim, app)
    w.set_external_force([4.0, -3.0])
    p = w.participant
    duration = 0.6 if kind == "linear" else 0.3
    p.reach((0.03, 0.0), duration)
    mv = p._movement
    N = mv.q.shape[0] + int(0.2 * FS)  # continue holding the goal with feedback
    last = mv.q.shape[0] - 1
    idx = np.minimum(np.arange(N), last)
    movement = type(mv)(mv.q[idx], mv.qd[idx], mv.qdd[idx], mv.tau_ff[idx], mv.x[idx])
    x = run(w, N * DT)[:, 1:3]
    if kind == "linear":
        noise = np.zeros((1, N, 2))
    else:
        noise = np.ones((1, N, 6))
        p.arm.cache_feedforward(movement)
    pert = np.broadcast_to([4.0, -3.0], (1, N + 1, 2)).copy()
    ref = simulate_admittance(p.arm, movement, noise, pert, trigger_x2=-1.0)
    np.testing.assert_allclose(x, ref.x[0] + w.shoulder, atol=1e-12)
    assert np.abs(x[-1] - x[0]).max() > 0.01  # it moved


def test_cached_present_and_step_are_the_evaluation_exactly():
    """The present sample is cached per physics sample and re-evaluated when the inputs
    change; both it and the midpoint step (the kernel) equal kernel.evaluate bit for bit."""
    w = world(seed=2, physics_substeps=1)  # one midpoint step per sample
    p = w.participant
    p.reach((0.02, 0.03), 0.5)
    w.advance_to(0.25)  # the reach's delayed feedback is on
    w.enable_axis(0)
    w.enable_axis(1)
    D = [float(v) for v in w.friction + w.Kd]
    Ma, Mh = w.moving_mass.tolist(), w.M_handle.tolist()
    dt, h = w.dt, 0.5 * w.dt
    for n in range(6):
        w.record_at(w.time)  # evaluated (and cached) with the old inputs
        w.set_setpoint(0, 0.001 * n, 0.01, t=w.time - 0.001)
        w.set_setpoint(1, -0.15 + 0.0005 * n, -0.01)
        if n % 2:
            w.set_external_force([0.5 * n, -1.0])
        fe = w.external_force.tolist()
        k, t = w.step_index, w.time
        q1, q2, w1, w2 = w._state
        rec = w.record_at(t)
        p.prepare(k, q1, q2, w1, w2)  # the same inputs again (idempotent)
        tau = p.torque(q1, q2, w1, w2, False)
        qdd1, qdd2, x1, x2, v1, v2, a1, a2, u1, u2 = arm_eval(w, q1, q2, w1, w2, t, *tau)
        fh = (Ma[0] * a1 - u1 + D[0] * v1, Ma[1] * a2 - u2 + D[1] * v2)
        f = (fh[0] + fe[0] - Mh[0] * a1, fh[1] + fe[1] - Mh[1] * a2)
        assert rec == (t, x1, x2, v1, v2, a1, a2, *f)
        hq1, hq2, hw1, hw2 = q1 + h * w1, q2 + h * w2, w1 + h * qdd1, w2 + h * qdd2
        tau_mid = p.torque(hq1, hq2, hw1, hw2, True)
        m = arm_eval(w, hq1, hq2, hw1, hw2, t + h, *tau_mid)
        w.advance_to((k + 1) * DT)
        assert w.step_index == k + 1
        assert w._state == (q1 + dt * hw1, q2 + dt * hw2, w1 + dt * m[0], w2 + dt * m[1])
        assert w.record_at(t) == rec  # the ring holds the sample as stepped from


def _torque_at_reference(p, q1, q2, w1, w2, lam):
    """ArmParticipant.torque_at as the interpolation of torque() it stands for."""
    if lam == 1.0:
        return p.torque(q1, q2, w1, w2, True)
    t01, t02 = p.torque(q1, q2, w1, w2, False)
    if lam == 0.0:
        return t01, t02
    t11, t12 = p.torque(q1, q2, w1, w2, True)
    return t01 + lam * (t11 - t01), t02 + lam * (t12 - t02)


@pytest.mark.parametrize("mode", ["follow", "reach", "neuromechanical"])
def test_substeps_are_midpoint_steps_of_the_evaluation(mode):
    """The substeps of a sample with a servo on (the kernel, or the Python loop for the
    neuromechanical arm, with its plan and the participant's torque_at) equal the
    midpoint steps of kernel.evaluate bit for bit, one servo axis on or both."""
    w = world(seed=4, participant="neuromechanical" if mode == "neuromechanical" else "linear")
    p = w.participant
    if mode != "follow":
        p.reach((0.02, 0.03), 0.5)
    w.advance_to(0.2)  # the reach's delayed feedback is on
    w.enable_axis(0)
    n, dt = w.substeps, w.dt
    assert n == 4
    hs, hh, scale = dt / n, 0.5 * dt / n, 2.0 / dt
    for j in range(8):
        if j == 4:
            w.enable_axis(1)
        w.set_setpoint(0, 0.001 * j, 0.01, t=w.time - 0.0005)
        w.set_setpoint(1, -0.15 + 0.0005 * j, -0.01)
        k, t = w.step_index, w.time
        w.record_at(t)  # the present sample, prepared and cached
        qdd1, qdd2, _ = w._present()
        q1, q2, w1, w2 = w._state
        p.prepare(k, q1, q2, w1, w2)  # the inputs the world formed (idempotent)
        for i in range(n):  # the substeps from kernel.evaluate
            s = i * hs
            if i:
                tau = _torque_at_reference(p, q1, q2, w1, w2, s * scale)
                assert p.torque_at(q1, q2, w1, w2, s * scale) == tau
                qdd1, qdd2 = arm_eval(w, q1, q2, w1, w2, t + s, *tau)[:2]
            hq1, hq2 = q1 + hh * w1, q2 + hh * w2
            hw1, hw2 = w1 + hh * qdd1, w2 + hh * qdd2
            tau = _torque_at_reference(p, hq1, hq2, hw1, hw2, (s + hh) * scale)
            m1, m2 = arm_eval(w, hq1, hq2, hw1, hw2, t + s + hh, *tau)[:2]
            q1, q2 = q1 + hs * hw1, q2 + hs * hw2
            w1, w2 = w1 + hs * m1, w2 + hs * m2
        w.advance_to((k + 1) * DT)
        assert w.step_index == k + 1
        assert w._state == (q1, q2, w1, w2)


def _servo_path_records(substeps):
    """Records of a held arm moved by the 200 Hz servo along the static perturbation."""
    from hapticlab.perturbation import direction, position_profile

    w = world(participant_noise=False, physics_substeps=substeps)
    w.enable_axis(0)
    w.enable_axis(1)
    x0 = np.array(w.record_at(0.0)[1:3])
    kin = position_profile(0.008, 0.160, FS)
    u = direction(math.radians(45.0))
    pre, n = 400, kin.pos.shape[0]
    out = []
    for k in range(pre + n + 400):
        t = k * DT
        out.append(w.record_at(t))
        i = min(max(k - pre, 0), n - 1)
        on = pre <= k < pre + n
        for axis in range(2):
            pos = x0[axis] + (kin.pos[i] * u[axis] if on else 0.0)
            w.set_setpoint(axis, pos, kin.vel[i] * u[axis] if on else 0.0, t)
    return np.array(out), pre, n


@pytest.mark.parametrize("substeps", [None, 1])
def test_sampled_acceleration_is_that_of_the_sampled_positions(substeps):
    """The acceleration of a sample (and so its sensor force) is the second derivative
    of the sampled positions while a stiff servo drives the arm. One midpoint step
    per 250 us sample renders the 200 Hz servo's force 1.3 % off (omega h = 0.31),
    which the analysis saw as a 2 % smaller pi (docs/decisions.md D34)."""
    from hapticlab.analysis.conditioning import repeated_integral
    from hapticlab.analysis.savgol import savgol_filter_batch

    r, pre, n = _servo_path_records(substeps)
    seg = np.hstack([repeated_integral(r[:, 1:3], 1, DT), repeated_integral(r[:, 5:7], 3, DT)])
    f = savgol_filter_batch([seg], DT, (3,))[0][0]
    s = slice(pre, pre + n)
    xdd, a = f[s, 0:2], f[s, 2:4]
    ratio = np.einsum("ij,ij->j", a, xdd) / np.einsum("ij,ij->j", xdd, xdd)
    if substeps is None:
        np.testing.assert_allclose(ratio, 1.0, atol=1e-3)
    else:
        assert np.all(ratio < 0.99)  # the bias this guards against


def test_sensor_force_is_the_arm_force_of_eq_1():
    """f_sensor = -u_ext + f_ext - M_handle xdd with u_ext = J^-T (M_q qdd + C qd - tau_int)."""
    w = world()
    w.advance_to(0.1)
    w.enable_axis(0)
    w.enable_axis(1)
    w.set_setpoint(0, 0.004, 0.02)
    w.set_setpoint(1, -0.148, 0.01)
    w.set_external_force([1.5, 0.5])
    w.participant.reach((0.0, 0.0), 1.0)
    w.advance_to(0.4)
    p = w.participant
    l1, l2, pi = p.l1, p.l2, p.segments.pi
    for _ in range(3):
        w.advance_to(w.time + 0.05)
        r = w.record_at(w.time)
        q, qd = w.joint_state()
        p.prepare(w.step_index, *q, *qd)
        tau = np.array(p.torque(*q, *qd, False))
        J = jacobian(q, l1, l2)
        a = np.array(r[5:7])
        qdd = solve2(J, a - jacobian_dot(q, qd, l1, l2) @ qd)
        u_ext = solve2(J.T, inertia_matrix(q, pi) @ qdd + coriolis_matrix(q, qd, pi) @ qd - tau)
        expected = -u_ext + np.array([1.5, 0.5]) - np.diag(ApparatusSection().M_handle) @ a
        np.testing.assert_allclose(r[7:9], expected, rtol=1e-8, atol=1e-8)


# ---------------------------------------------------------------------- determinism
def test_determinism_under_the_seed():
    a = run(world(seed=3), 0.5)
    b = run(world(seed=3), 0.5)
    c = run(world(seed=4), 0.5)
    np.testing.assert_array_equal(a, b)
    assert np.abs(a[:, 1:] - c[:, 1:]).max() > 1e-6
    assert np.abs(a[:, 1:3] - a[0, 1:3]).max() > 1e-6  # the noise moves the free handle


def test_results_do_not_depend_on_how_the_world_is_advanced():
    a = world(seed=1)
    b = world(seed=1)
    a.advance_to(0.8)
    for k in range(1, 3201):
        b.advance_to(k * DT * 0.999999999 + 1e-7)  # odd read times
        b.present()
    np.testing.assert_array_equal(a.record_at(0.8), b.record_at(0.8))
    np.testing.assert_array_equal(a.record_at(0.55), b.record_at(0.55))


def test_noise_stream_is_brownian_noise_without_seams():
    n = 5000
    stream = NoiseStream(np.random.default_rng(7), 1, FS, 12.5, 2.0, 0.25, 0.0, chunk_s=0.3)
    got = np.array([stream.rows(k)[0][0, 0] for k in range(n)])
    ref = 0.25 * brownian_noise(np.random.default_rng(7), (1, n), FS, 12.5, 2.0)[0]
    np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-14)
    off = NoiseStream(np.random.default_rng(7), 6, FS, 12.5, 2.0, 0.1, 1.0, enabled=False)
    now, mid = off.rows(123456)
    np.testing.assert_array_equal(now, np.ones((1, 6)))
    np.testing.assert_array_equal(mid, np.ones((1, 6)))


def test_advance_never_goes_backwards_and_counts_steps():
    w = world(participant="none")
    w.advance_to(0.01)
    assert w.step_index == 40
    w.advance_to(0.005)
    assert w.step_index == 40
    w.advance_to(0.010249)
    assert w.step_index == 40
    w.advance_to(0.01025)
    assert w.step_index == 41
    assert world(participant="none").record_at(-0.01)[0] == 0.0
    assert w.record_at(-0.01)[0] == 0.0
    with pytest.raises(LookupError):
        w.advance_to(1.0)
        w.record_at(0.2)


# ---------------------------------------------------------------------- stages, no participant
def test_enabled_stages_converge_to_a_held_setpoint():
    w = world(participant="none")
    w.enable_axis(0)
    w.enable_axis(1)
    w.set_setpoint(0, 0.005)
    w.set_setpoint(1, -0.152)
    w.advance_to(0.5)
    np.testing.assert_allclose(w.present().position, [0.005, -0.152], atol=1e-5)
    w.advance_to(0.6)
    np.testing.assert_allclose(w.present().position, [0.005, -0.152], atol=1e-8)


def test_stage_tracks_a_ramp_with_velocity_feed_forward():
    errors = {}
    for ff in (True, False):
        w = world(participant="none")
        w.enable_axis(0)
        v = 0.1
        err = []
        for k in range(2000):  # a 2 kHz setpoint stream for 1 s
            t = k * 5e-4
            w.advance_to(t)
            w.set_setpoint(0, v * t, v if ff else 0.0, t)
            if t >= 0.5:  # the drive reaches each setpoint one setpoint period later
                err.append(w.present().position[0] - v * (t - 5e-4))
        errors[ff] = np.abs(err).max()
    assert errors[True] < 1e-5
    assert errors[False] > 3 * errors[True]


def test_free_handle_under_an_external_force():
    """(m_stage + M_handle) xdd + b xd = F, and the sensor reads F - M_handle xdd."""
    w = world(participant="none")
    F = np.array([2.0, -1.0])
    w.set_external_force(F)
    rec = run(w, 1.0)
    t = rec[:, 0]
    m = np.array(SimulationSection().stage_mass) + np.array(ApparatusSection().M_handle)
    b = np.array(SimulationSection().friction)
    tau = m / b
    v_exact = F / b * (1 - np.exp(-t[:, None] / tau))
    x_exact = np.array([0.0, -0.15]) + F / b * (t[:, None] - tau * (1 - np.exp(-t[:, None] / tau)))
    a_exact = F / m * np.exp(-t[:, None] / tau)
    late = t > 0.1
    np.testing.assert_allclose(rec[late, 3:5], v_exact[late], rtol=5e-3)
    np.testing.assert_allclose(rec[late, 1:3] - [0.0, -0.15], x_exact[late] - [0, -0.15], rtol=5e-3)
    np.testing.assert_allclose(rec[:, 5:7], a_exact, rtol=5e-3)
    np.testing.assert_allclose(m * rec[:, 5:7] + b * rec[:, 3:5], F[None].repeat(len(t), 0))
    M_h = np.array(ApparatusSection().M_handle)
    np.testing.assert_allclose(rec[:, 7:9], F - M_h * rec[:, 5:7], rtol=1e-12)


def test_stage_fault_removes_the_motor_force():
    w = world(participant="none")
    w.enable_axis(0)
    w.set_external_force([1.0, 0.0])
    w.advance_to(0.3)
    held = w.present().position[0]
    assert abs(held) < 1e-4  # the servo holds against 1 N
    w.inject_stage_fault(0, "overcurrent")
    assert w.stage_fault(0) == "overcurrent" and not w.axis_enabled(0)
    with pytest.raises(RuntimeError):
        w.enable_axis(0)
    w.advance_to(0.6)
    assert w.present().position[0] - held > 1e-3  # pushed away freely
    w.clear_stage_fault(0)
    assert w.stage_fault(0) is None
    w.enable_axis(0)


# ---------------------------------------------------------------------- markers
def test_markers_follow_the_arm_geometry():
    w = world(marker_height=0.02)
    w.participant.reach((0.05, 0.05), 0.5)
    w.advance_to(0.3)
    m = w.markers()
    np.testing.assert_allclose(m["shoulder"], [0.0, -0.45, 0.02])
    assert math.isclose(np.linalg.norm(m["elbow"] - m["shoulder"]), 0.29, rel_tol=1e-12)
    assert math.isclose(np.linalg.norm(m["hand"] - m["elbow"]), 0.34, rel_tol=1e-12)
    np.testing.assert_allclose(m["hand"][:2], w.present().position)
    q, _ = w.joint_state()
    np.testing.assert_allclose(
        m["elbow"][:2], w.shoulder + 0.29 * np.array([np.cos(q[0]), np.sin(q[0])])
    )
    body = w.bodies()["handle"]
    np.testing.assert_allclose(body.position, m["hand"])
    np.testing.assert_array_equal(body.rotation, np.eye(3))
    assert set(world(participant="none").markers()) == {"hand"}


# ---------------------------------------------------------------------- participant
def test_reach_intention_flags_and_goal():
    w = world(participant_noise=False)
    p = w.participant
    assert not p.reaching and not p.reach_done and p.goal is None
    p.reach((0.0, 0.10), 0.5)
    assert p.reaching and not p.reach_done
    w.advance_to(0.499)
    assert p.reaching
    w.advance_to(0.5)
    assert p.reach_done and not p.reaching
    np.testing.assert_allclose(p.goal, [0.0, 0.10])
    with pytest.raises(ValueError):
        p.reach((0.0, 0.5), 1.0)  # out of reach
    p.follow()
    assert p.mode == "follow" and not p.reach_done


def test_hold_intention_resists_the_stages():
    """Holding, the arm pushes back against a stage displacement with its stiffness."""
    w = world(participant_noise=False)
    w.participant.hold((0.0, -0.15))
    w.enable_axis(1)
    w.set_setpoint(1, -0.14)
    w.advance_to(0.5)
    f_hold = w.present().force[1]
    w2 = world(participant_noise=False)
    w2.enable_axis(0)  # both axes held: the compliant arm cannot drift along x1
    w2.enable_axis(1)
    w2.set_setpoint(1, -0.14)
    w2.advance_to(0.5)
    f_follow = w2.present().force[1]
    assert abs(f_follow) < 0.05  # compliant arm, (nearly) at rest: (almost) no force
    assert f_hold < -1.0  # pushed forward, the hand pushes back (force on the sensor)


def test_truth_of_the_linear_arm():
    w = world()
    tr = w.truth()
    assert set(tr) == {"pi", "l1", "l2", "shoulder", "K_q", "D_q"}
    np.testing.assert_allclose(tr["K_q"], [[29.05, 14.37], [14.37, 17.08]])
    np.testing.assert_allclose(tr["D_q"], tr["K_q"] / 12)
    np.testing.assert_allclose(tr["shoulder"], [0.0, -0.45])
    assert world(participant="none").truth() is None


def test_neuromechanical_participant_holds():
    w = world(participant="neuromechanical")
    p = w.participant
    p.hold((0.0, -0.15))
    w.enable_axis(0)
    w.set_setpoint(0, 0.003)
    K0 = w.truth()["K_q"]
    w.advance_to(0.25)
    K1 = w.truth()["K_q"]
    assert np.all(np.isfinite(w.present().force))
    assert np.linalg.eigvalsh(K1).min() > 0
    assert not np.allclose(K0, K1)  # signal-dependent noise changes the activation
    np.testing.assert_allclose(K1, K1.T)
    assert abs(w.present().position[0] - 0.003) < 1e-3
