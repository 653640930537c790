"""The linear arm: twins, trigger, and exactness of the variational model (eq 20)."""

import numpy as np
import pytest

from hapticlab import design
from hapticlab.model.kinematics import external_torque, inverse_kinematics, joint_kinematics
from hapticlab.model.rigid_body import base_regressor
from hapticlab.perturbation import direction, force_profile, position_profile
from hapticlab.sim.arm import ApparatusParameters
from hapticlab.sim.linear_arm import (
    LinearArm,
    LinearArmParameters,
    desired_movement,
    minimum_jerk,
    position_mode_force,
    simulate_admittance,
)
from hapticlab.sim.noise import brownian_noise

FS = 4000.0


@pytest.fixture(scope="module")
def reach_pair():
    """One perturbed reach and its twin (same noise), raw simulator output."""
    params = LinearArmParameters()
    app = ApparatusParameters()
    N = int(3.0 * FS)
    t = np.arange(N) / FS - 0.3
    x, xd, xdd = minimum_jerk(design.DYNAMIC_START, design.DYNAMIC_GOAL, 2.0, t)
    desired = desired_movement(x, xd, xdd, params.arm, app, admittance=True)
    rng = np.random.default_rng(5)
    noise = params.noise_torque * brownian_noise(rng, (2, N), FS).T
    u, _ = force_profile(design.DYNAMIC_T_P1, FS, 5.0, 20.0)
    pert = np.zeros((2, u.size, 2))
    pert[0] = 40.0 * u[:, None] * direction(2.0)
    rec = simulate_admittance(
        LinearArm(params, app, 1 / FS), desired, np.stack([noise, noise]), pert, 0.40
    )
    return params, app, rec


def test_twins_identical_before_onset_and_trigger_at_040(reach_pair):
    _, _, rec = reach_pair
    k = rec.onset[0]
    assert rec.onset[0] == rec.onset[1] > 0
    np.testing.assert_array_equal(rec.x[0, : k + 1], rec.x[1, : k + 1])
    assert rec.x[0, k, 1] >= 0.40 > rec.x[0, k - 1, 1]
    assert np.abs(rec.x[0, k + 400] - rec.x[1, k + 400]).max() > 1e-4  # the perturbation acts


def test_variational_model_is_exact_until_the_voluntary_delay(reach_pair):
    """Delta tau_ext = Delta Y pi + D Delta qd + K Delta q holds to rounding in [0, delta_v)."""
    params, app, rec = reach_pair
    arm = params.arm
    k0 = rec.onset[0]
    d = int(round(params.delta_v * FS))
    sl = slice(k0, k0 + 2 * d)
    q, qd, qdd = joint_kinematics(rec.x[:, sl], rec.xd[:, sl], rec.xdd[:, sl], arm.l1, arm.l2)
    M_a = app.M_adm + app.M_handle
    u_ext = rec.u_pert[:, sl] - rec.xdd[:, sl] @ M_a.T - rec.xd[:, sl] @ app.D_adm.T  # eq 25
    tau = external_torque(q, u_ext, arm.l1, arm.l2)
    # Delta = unperturbed (twin, index 1) - perturbed (index 0)
    d_tau = tau[1] - tau[0]
    d_Y = base_regressor(q[1], qd[1], qdd[1]) - base_regressor(q[0], qd[0], qdd[0])
    model = d_Y @ arm.pi + (qd[1] - qd[0]) @ params.D_q.T + (q[1] - q[0]) @ params.K_q.T
    err = np.abs(d_tau - model).max(axis=1)
    scale = np.abs(d_tau).max()
    assert err[:d].max() < 1e-9 * scale
    assert err[d + 40 :].max() > 1e-4 * scale  # voluntary feedback after delta_v breaks it


def test_static_position_mode_model_is_exact():
    params = LinearArmParameters()
    arm = params.arm
    posture = np.array([[0.0, 0.45]])
    kin = position_profile(0.008, 0.160, FS)
    u = direction(1.0)
    x = posture[:, None] + kin.pos[None, :, None] * u
    xd, xdd = kin.vel[None, :, None] * u, kin.acc[None, :, None] * u
    rng = np.random.default_rng(0)
    noise = params.noise_torque * brownian_noise(rng, (2, kin.t.size), FS).T[None]
    u_p = position_mode_force(params, x, xd, xdd, posture, noise)
    u_0 = position_mode_force(
        params, np.broadcast_to(posture[:, None], x.shape), 0 * xd, 0 * xdd, posture, noise
    )
    q, qd, qdd = joint_kinematics(x[0], xd[0], xdd[0], arm.l1, arm.l2)
    q0 = inverse_kinematics(posture[0], arm.l1, arm.l2)
    d_tau = external_torque(np.broadcast_to(q0, q.shape), u_0[0], arm.l1, arm.l2) - external_torque(
        q, u_p[0], arm.l1, arm.l2
    )
    d_Y = -base_regressor(q, qd, qdd)  # unperturbed posture: Y(q0, 0, 0) = 0
    model = d_Y @ arm.pi + (0 - qd) @ params.D_q.T + (q0 - q) @ params.K_q.T
    np.testing.assert_allclose(d_tau, model, atol=1e-9 * np.abs(d_tau).max())


def test_noise_is_reproducible_and_rate_independent():
    a = brownian_noise(np.random.default_rng(1), (2, 40000), 4000.0)
    b = brownian_noise(np.random.default_rng(1), (2, 40000), 4000.0)
    np.testing.assert_array_equal(a, b)
    c = brownian_noise(np.random.default_rng(2), (2, 80000), 8000.0)
    assert a[:, 8000:].std() == pytest.approx(c[:, 16000:].std(), rel=0.35)
