"""The six-muscle neuromechanical arm: mechanics, muscles, twins, truth, and a session.

Tolerances are stated where they are used; docs/neuromechanical.md has the
measurements behind them.
"""

import numpy as np
import pytest

from hapticlab import design
from hapticlab.analysis.pipeline import AnalysisConfig, analyze_session
from hapticlab.analysis.summary import result_summary
from hapticlab.model.kinematics import external_torque, joint_kinematics
from hapticlab.model.rigid_body import base_regressor, inertia_matrix
from hapticlab.perturbation import direction, force_profile, position_profile
from hapticlab.session import read_session
from hapticlab.sim.arm import ApparatusParameters
from hapticlab.sim.linear_arm import K_Q_SIM, ArmInputs, ArmState, minimum_jerk
from hapticlab.sim.models import DesiredPath
from hapticlab.sim.neuromechanical import (
    DEFAULT_COACTIVATION,
    KATAYAMA_MOMENT_ARMS,
    SELEN_MOMENT_ARMS,
    NeuromechanicalParameters,
    calibrate_coactivation,
    min_effort_activation,
    nonnegative_muscle_stiffness,
)
from hapticlab.sim.session import SimulationConfig, simulate_session

FS = 4000.0
ANGLES = tuple(design.perturbation_angles())  # rad, one perturbed/twin pair each (20)


def _reaches(params: NeuromechanicalParameters, seed: int = 5):
    """20 perturbed reaches (the paper's angles) and their twins, raw output, 1.7 s records."""
    app = ApparatusParameters()
    model = params.build(app, FS)
    N = int(1.7 * FS)
    t = np.arange(N) / FS - 0.3
    desired = DesiredPath(*minimum_jerk(design.DYNAMIC_START, design.DYNAMIC_GOAL, 2.0, t))
    u, _ = force_profile(design.DYNAMIC_T_P1, FS, app.M_adm[0, 0], app.D_adm[0, 0])
    pert = np.zeros((2 * len(ANGLES), u.size, 2))
    for i, angle in enumerate(ANGLES):
        pert[2 * i] = design.DYNAMIC_A_PERT * u[:, None] * direction(angle)
    groups = np.arange(2 * len(ANGLES)) // 2
    rec = model.reach(desired, pert, groups, np.random.default_rng(seed), design.DYNAMIC_TRIGGER_X2)
    return model, app, rec


@pytest.fixture(scope="module")
def reaches():
    return _reaches(NeuromechanicalParameters())


def _variational(model, app, rec, pair: int, n: int):
    """Delta tau_ext and the model Delta Y pi + D Delta qd + K Delta q from onset, (n, 2) each.

    Delta = twin (unperturbed) - perturbed, K and D the per-sample truth.
    """
    arm = model.segments
    i, j = 2 * pair, 2 * pair + 1
    k0 = rec.onset[i]
    sl = slice(k0, k0 + n)
    x, xd, xdd = rec.x[[i, j], sl], rec.xd[[i, j], sl], rec.xdd[[i, j], sl]
    q, qd, qdd = joint_kinematics(x, xd, xdd, arm.l1, arm.l2)
    M_a = app.M_adm + app.M_handle
    u_ext = rec.u_pert[[i, j], sl] - xdd @ M_a.T - xd @ app.D_adm.T
    tau = external_torque(q, u_ext, arm.l1, arm.l2)
    d_tau = tau[1] - tau[0]
    d_Y = base_regressor(q[1], qd[1], qdd[1]) - base_regressor(q[0], qd[0], qdd[0])
    K, D = rec.K_q[i, sl], rec.D_q[i, sl]
    model_tau = (
        d_Y @ arm.pi
        + np.einsum("nij,nj->ni", D, qd[1] - qd[0])
        + np.einsum("nij,nj->ni", K, q[1] - q[0])
    )
    return d_tau, model_tau, (q[1] - q[0], qd[1] - qd[0], d_tau - d_Y @ arm.pi, K, D)


# ------------------------------------------------------------------ mechanics
def test_free_rigid_arm_conserves_energy():
    """No muscles, no apparatus: E = 1/2 qd^T M_q(q) qd stays put over 2 s (midpoint rule)."""
    zero2 = np.zeros((2, 2))
    app = ApparatusParameters(M_adm=zero2, D_adm=zero2, M_handle=zero2)
    params = NeuromechanicalParameters(
        K0=np.zeros(6), K1=np.zeros(6), coactivation=np.zeros(6), feedback_gain=0.0
    )
    arm = params.build(app, FS)
    state = ArmState(q=np.array([[0.5, 1.5], [0.2, 2.0]]), qd=np.array([[2.0, -3.0], [-1.0, 1.5]]))
    zero = np.zeros((2, 2))
    inputs = ArmInputs(zero, zero, np.zeros(2), None, np.ones((2, 6)), zero)
    assert np.abs(arm.internal_torque(state, inputs)).max() == 0.0

    def energy(s):
        return 0.5 * np.einsum("ni,nij,nj->n", s.qd, inertia_matrix(s.q, arm.segments.pi), s.qd)

    E0 = energy(state)
    err = np.empty((int(2 * FS), 2))
    for k in range(err.shape[0]):
        _, state = arm.advance(state, inputs, inputs)
        err[k] = energy(state) / E0 - 1.0
    assert np.abs(state.qd).max() > 0.5  # it moved
    assert np.abs(err).max() < 1e-6  # bounded: measured 2e-7
    quarter = err.shape[0] // 4
    assert np.abs(err[-quarter:]).max() < 2.0 * np.abs(err[:quarter]).max()  # no drift


def test_inertia_is_pi_sim():
    arm = NeuromechanicalParameters().build(ApparatusParameters(), FS)
    np.testing.assert_array_equal(np.round(arm.segments.pi, 4), [0.1945, 0.0737, 0.0838])


# ------------------------------------------------------------------ muscles
def test_moment_arms_choice():
    """Selen et al.'s arms reach K_q,sim with non-negative muscle stiffness, Katayama's cannot."""
    _, res_selen = nonnegative_muscle_stiffness(SELEN_MOMENT_ARMS, K_Q_SIM)
    _, res_katayama = nonnegative_muscle_stiffness(KATAYAMA_MOMENT_ARMS, K_Q_SIM)
    assert res_selen < 1e-9
    assert res_katayama > 0.5  # N m/rad: K12 / K22 <= 0.8 with Katayama's biarticular arms


def test_min_effort_activation_is_the_constrained_optimum():
    """J^T a = tau, a >= 0, and the KKT condition a = max(J_m lambda, 0) for some lambda."""
    J = SELEN_MOMENT_ARMS
    tau = np.random.default_rng(0).normal(scale=2.0, size=(500, 2))
    a = min_effort_activation(tau, J)
    np.testing.assert_allclose(a @ J, tau, atol=1e-12)
    assert a.min() >= 0.0
    for ai in a:
        free = ai > 1e-12
        lam = np.linalg.lstsq(J[free], ai[free], rcond=None)[0]
        np.testing.assert_allclose(ai, np.maximum(J @ lam, 0.0), atol=1e-9)
    np.testing.assert_allclose(min_effort_activation(tau[3], J), a[3], atol=1e-12)


def test_calibration_is_reproducible():
    """calibrate_coactivation gives the defaults and hits K_q,sim on the nominal reach."""
    cal = calibrate_coactivation()
    np.testing.assert_allclose(cal.coactivation, DEFAULT_COACTIVATION, atol=0.01)
    np.testing.assert_allclose(cal.K_q, K_Q_SIM, atol=1e-6)
    np.testing.assert_allclose(cal.D_q, K_Q_SIM / 12.0, atol=1e-6)
    # the impedance varies by about +/- 2 % within the 115 ms window
    assert np.all(cal.K_q_max / cal.K_q_min < 1.05)


# ------------------------------------------------------------------ reaches
def test_truth_stiffness_is_symmetric_positive_definite(reaches):
    _, _, rec = reaches
    np.testing.assert_array_equal(rec.K_q, np.swapaxes(rec.K_q, -1, -2))
    assert np.linalg.eigvalsh(rec.K_q).min() > 1.0  # N m/rad, every trial and sample
    np.testing.assert_allclose(rec.D_q, rec.K_q / 12.0, rtol=1e-12)
    # it varies along the movement (activation-dependent, eq 41)
    assert np.ptp(rec.K_q[0, :, 0, 0]) > 2.0


def test_twins_coincide_before_onset_and_differ_after(reaches):
    _, _, rec = reaches
    for i in range(0, rec.x.shape[0], 2):
        k = rec.onset[i]
        assert rec.onset[i + 1] == k > 0
        assert rec.x[i, k, 1] >= design.DYNAMIC_TRIGGER_X2 > rec.x[i, k - 1, 1]
        np.testing.assert_array_equal(rec.x[i, : k + 1], rec.x[i + 1, : k + 1])
        np.testing.assert_array_equal(rec.K_q[i, : k + 1], rec.K_q[i + 1, : k + 1])
        assert np.abs(rec.x[i, k + 400] - rec.x[i + 1, k + 400]).max() > 1e-3
    # different noise groups differ before onset
    assert np.abs(rec.x[0, : rec.onset[0]] - rec.x[2, : rec.onset[0]]).max() > 1e-5


def test_variational_model_is_exact_until_the_feedback_delay(reaches):
    """Within delta_s of onset twins differ exactly by the time-varying involuntary impedance."""
    model, app, rec = reaches
    d = model.delay_samples
    for pair in range(len(ANGLES)):
        d_tau, model_tau, _ = _variational(model, app, rec, pair, 2 * d)
        err = np.abs(d_tau - model_tau).max(axis=1)
        scale = np.abs(d_tau).max()
        assert err[: d + 1].max() < 1e-9 * scale
        assert err[d + 40 :].max() > 1e-3 * scale  # the delayed feedback acts after delta_s


def test_constant_impedance_fit_is_close_to_the_averaged_truth(reaches):
    """The estimator's assumption (constant D, symmetric K over 115 ms) costs about 1 %.

    Least squares (eq 37-38 without the Cholesky factor) of the exact
    variational data of the 20 pairs against the window average of the
    per-sample truth. The fit weights the late samples of the window, where
    the deviations are largest; K and D rise slightly within the window, so
    the fit is about 1 % above the plain average (measured: 0.4-1.0 %).
    """
    model, app, rec = reaches
    n = model.delay_samples + 1
    rows, rhs, K_mean, D_mean = [], [], [], []
    Z, Z1 = np.zeros((n, 2)), np.zeros((n, 1))
    for pair in range(len(ANGLES)):
        _, _, (dq, dqd, b, K, D) = _variational(model, app, rec, pair, n)
        # unknowns: D11, D12, D21, D22, K11, K12, K22
        rows += [np.hstack([dqd, Z, dq, Z1]), np.hstack([Z, dqd, Z1, dq])]
        rhs += [b[:, 0], b[:, 1]]
        K_mean.append(K.mean(axis=0))
        D_mean.append(D.mean(axis=0))
    theta = np.linalg.lstsq(np.vstack(rows), np.concatenate(rhs), rcond=None)[0]
    D_fit = theta[:4].reshape(2, 2)
    K_fit = np.array([[theta[4], theta[5]], [theta[5], theta[6]]])
    K_true, D_true = np.mean(K_mean, axis=0), np.mean(D_mean, axis=0)
    assert np.abs(K_fit / K_true - 1.0).max() < 0.02
    assert np.abs(D_fit / D_true - 1.0).max() < 0.02


def test_60ms_feedback_acts_inside_the_window():
    model, app, rec = _reaches(NeuromechanicalParameters(feedback_delay=0.060), seed=2)
    d = model.delay_samples
    assert d == 240
    d_tau, model_tau, _ = _variational(model, app, rec, 0, 461)
    err = np.abs(d_tau - model_tau).max(axis=1)
    assert err[: d + 1].max() < 1e-9 * np.abs(d_tau).max()
    assert err[d + 40 :].max() > 1e-3 * np.abs(d_tau).max()


def test_feedforward_cache_only_saves_time(monkeypatch):
    """The loop's a_FF lookup gives what computing a_FF on the spot gives."""
    params = NeuromechanicalParameters(noise_scale=0.0)
    app = ApparatusParameters()
    N = 2000
    t = np.arange(N) / FS - 0.3
    desired = DesiredPath(*minimum_jerk(design.DYNAMIC_START, design.DYNAMIC_GOAL, 2.0, t))
    pert = np.zeros((1, 10, 2))

    def run():
        model = params.build(app, FS)
        return model.reach(desired, pert, np.zeros(1, int), np.random.default_rng(0), 1.0)

    cached = run()
    monkeypatch.setattr(
        "hapticlab.sim.neuromechanical.NeuromechanicalArm.cache_feedforward",
        lambda self, movement: None,
    )
    direct = run()
    np.testing.assert_allclose(cached.x, direct.x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(cached.K_q, direct.K_q, rtol=1e-12)


# ------------------------------------------------------------------ holds
def test_static_hold_follows_the_involuntary_impedance():
    """Position mode: perturbed and held twin differ by Delta Y pi + D Delta qd + K Delta q."""
    model = NeuromechanicalParameters().build(ApparatusParameters(), FS)
    arm = model.segments
    posture = np.array([0.0, 0.45])
    kin = position_profile(design.STATIC_AMPLITUDE, design.STATIC_T_P1, FS)
    u = direction(1.0)
    x = np.stack([posture + kin.pos[:, None] * u, np.broadcast_to(posture, (kin.t.size, 2))])
    xd = np.stack([kin.vel[:, None] * u, np.zeros((kin.t.size, 2))])
    xdd = np.stack([kin.acc[:, None] * u, np.zeros((kin.t.size, 2))])
    rec = model.hold(posture, x, xd, xdd, np.zeros(2, dtype=int), np.random.default_rng(0))
    np.testing.assert_array_equal(rec.K_q[0], rec.K_q[1])  # no feedback: same activation
    q, qd, qdd = joint_kinematics(x, xd, xdd, arm.l1, arm.l2)
    tau = external_torque(q, rec.u_ext, arm.l1, arm.l2)
    d_tau = tau[1] - tau[0]
    model_tau = (
        (base_regressor(q[1], qd[1], qdd[1]) - base_regressor(q[0], qd[0], qdd[0])) @ arm.pi
        + np.einsum("nij,nj->ni", rec.D_q[0], qd[1] - qd[0])
        + np.einsum("nij,nj->ni", rec.K_q[0], q[1] - q[0])
    )
    np.testing.assert_allclose(d_tau, model_tau, atol=1e-9 * np.abs(d_tau).max())
    assert np.linalg.eigvalsh(rec.K_q).min() > 1.0


# ------------------------------------------------------------------ session
@pytest.fixture(scope="module")
def short_session(tmp_path_factory):
    path = tmp_path_factory.mktemp("neuro") / "neuro_seed1.h5"
    cfg = SimulationConfig(seed=1, arm=NeuromechanicalParameters(), dynamic_repeats=1)
    return read_session(simulate_session(path, cfg))


def test_session_analyses_to_the_averaged_truth(short_session):
    """20 perturbed reaches with twins, windows of 10 trials, twin isolation.

    Tolerance 3 % of each truth element (NAE): the same as the linear arm's
    twin test, where only the Savitzky-Golay smoothing costs accuracy; the
    time-varying impedance adds under 1 % (see
    test_constant_impedance_fit_is_close_to_the_averaged_truth). Measured:
    about 1 %.
    """
    s = short_session
    assert len(s.dynamic) == 40 and sum(t.perturbed for t in s.dynamic) == 20
    cfg = AnalysisConfig(method="twin", static_reference="twin", window_trials=10)
    summary = result_summary(analyze_session(s, cfg))
    assert summary["n_windows"] == 11
    nae = summary["nae"]
    assert np.max(nae["pi"]) < 3.0
    assert np.max(nae["D_q"]) < 3.0
    assert np.max(nae["K_q"]) < 3.0
    # the averaged truth of the windows approaches K_q,sim (calibration)
    K_true = np.asarray(summary["truth"]["K_q"])
    np.testing.assert_allclose(K_true, K_Q_SIM, rtol=0.03)
    np.testing.assert_allclose(np.asarray(summary["truth"]["D_q"]), K_true / 12.0, rtol=1e-9)
