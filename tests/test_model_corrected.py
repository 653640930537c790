"""Model-corrected FJI (mfji): FJI's high-pass distortion removed with the estimated model."""

import numpy as np
import pytest

from hapticlab.analysis.conditioning import _jerks, condition_task
from hapticlab.analysis.coupled_model import simulate_coupled_model
from hapticlab.analysis.isolation import (
    IsolationContext,
    feedback_jerk_isolation,
    integrate_from_onset,
    isolate,
    unperturbed_from_feedback_jerk,
)
from hapticlab.analysis.model_corrected import HORIZON_S, fade, highpass_distortion
from hapticlab.analysis.pipeline import AnalysisConfig, analyze_session
from hapticlab.analysis.summary import result_summary
from hapticlab.session import read_session


@pytest.fixture(scope="module")
def twin_session(twin_session_path):
    return read_session(twin_session_path, with_truth=True)


@pytest.fixture(scope="module")
def dynamic(twin_session):
    return condition_task(twin_session, "dynamic", 0.115 + HORIZON_S)


@pytest.fixture(scope="module")
def results(twin_session):
    return {m: analyze_session(twin_session, AnalysisConfig(method=m)) for m in ("fji", "mfji")}


def test_distortion_is_what_fji_makes_of_a_known_response(twin_session, dynamic):
    """FJI is linear in the jerk record: adding -Delta''' to the twins' jerks changes FJI's
    Delta by H(Delta) = Delta + distortion, for any Delta that starts at window sample 0."""
    ct = dynamic
    fji = feedback_jerk_isolation(ct, twin_session.apparatus)
    by_index = {t.index: t for t in twin_session.dynamic}
    twin_jerks = _jerks([by_index[int(i)] for i in ct.twin], twin_session, ct.sg_window)
    n, S = ct.n_perturbed, ct.n_window
    t = np.arange(S) * ct.dt
    # a slow and a fast pulse on the two axes, different per trial, faded at the end
    amp = np.linspace(0.5, 1.5, n)[:, None]
    delta_jerk = (
        np.stack(
            [amp * 40.0 * np.sin(2 * np.pi * 3.0 * t), amp * 25.0 * np.sin(2 * np.pi * 9.0 * t)],
            axis=-1,
        )
        * fade(S, ct.dt)[None, :, None]
    )
    shifted = []
    for j, start, dj in zip(twin_jerks, ct.window_start, delta_jerk, strict=True):
        rec = j.copy()
        m = min(S, rec.shape[0] - start)
        rec[start : start + m] -= dj[:m]
        shifted.append(rec)
    base = unperturbed_from_feedback_jerk(ct, twin_jerks, fji.cutoff_hz, twin_session.apparatus)
    moved = unperturbed_from_feedback_jerk(ct, shifted, fji.cutoff_hz, twin_session.apparatus)
    c = highpass_distortion(ct, delta_jerk, fji.cutoff_hz)
    delta = integrate_from_onset(delta_jerk, ct.dt)
    for got, want in ((moved.xdd - base.xdd, delta[0] + c.xdd), (moved.x - base.x, delta[2] + c.x)):
        np.testing.assert_allclose(got, want, atol=1e-9 * np.abs(want).max())
    # a response near the cut-off loses a sizeable part of its position
    rel = np.abs(c.x).max(axis=(0, 1)) / np.abs(delta[2]).max(axis=(0, 1))
    assert rel[0] > 0.1


def test_coupled_model_with_the_true_impedance_reproduces_the_twin_difference(
    twin_session, dynamic
):
    """The linear arm is the estimation's model: driven from the twin with the true pi, D, K,
    the coupled model's Delta x over T_est is the twins' difference to a fraction of it."""
    ct = dynamic
    by_index = {t.index: t for t in twin_session.dynamic}
    trials = [by_index[int(i)] for i in ct.index]
    D = np.mean([t.D_q_truth[o] for t, o in zip(trials, ct.onset, strict=True)], axis=0)
    K = np.mean([t.K_q_truth[o] for t, o in zip(trials, ct.onset, strict=True)], axis=0)
    sim = simulate_coupled_model(
        ct.twin_window,
        ct.u_pert,
        twin_session.pi_truth,
        D,
        K,
        twin_session.arm.l1,
        twin_session.arm.l2,
        twin_session.apparatus,
        ct.dt,
    )
    stop = ct.lead + int(round(0.115 / ct.dt))
    real = (ct.twin_window.x - ct.window.x)[:, :stop]
    model = (ct.twin_window.x - sim.kinematics.x)[:, :stop]
    err = np.sqrt(np.mean((model - real) ** 2)) / np.sqrt(np.mean(real**2))
    assert err < 0.05


def test_mfji_removes_most_of_fjis_stiffness_and_damping_error(results):
    nae = {m: result_summary(r)["nae"] for m, r in results.items()}
    k = {m: np.abs(np.ravel(v["K_q"])[[0, 1, 3]]).mean() for m, v in nae.items()}
    d = {m: np.abs(np.ravel(v["D_q"])).mean() for m, v in nae.items()}
    assert k["mfji"] < 0.6 * k["fji"]
    assert d["mfji"] < d["fji"]
    details = results["mfji"].dynamic.isolation.details
    assert details["model_converged"] and 1 <= details["model_iterations"] <= 6
    assert result_summary(results["mfji"])["isolation"]["model_converged"] is True


def test_mfji_keeps_the_base_cutoffs_and_improves_the_isolation(results):
    np.testing.assert_array_equal(results["mfji"].cutoff_hz, results["fji"].cutoff_hz)
    nrmse = {m: result_summary(r)["nrmse"] for m, r in results.items()}
    assert nrmse["mfji"]["x"][0] < nrmse["fji"]["x"][0]


def test_mfji_is_not_a_plain_isolation(dynamic, twin_session):
    with pytest.raises(ValueError, match="iterates with the estimation"):
        isolate(dynamic, "mfji", IsolationContext(twin_session.apparatus))


def test_mfji_with_fixed_cutoffs_corrects_fji(twin_session, results):
    cut = results["fji"].cutoff_hz
    fixed = analyze_session(twin_session, AnalysisConfig(method="mfji", cutoff_hz=cut))
    np.testing.assert_array_equal(fixed.cutoff_hz, cut)
    assert "leakage_z" not in fixed.dynamic.isolation.details  # FJI, not aFJI, as the base
    np.testing.assert_allclose(fixed.K_q, results["mfji"].K_q, rtol=1e-6)
