"""jfit (joint fit of per-trial nuisance torques, a pi correction and D, K) on the test bed."""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from hapticlab.analysis import joint_fit as joint_fit_module
from hapticlab.analysis.bootstrap import percentile_interval, widened
from hapticlab.analysis.choices import method_info
from hapticlab.analysis.isolation import IsolationContext, isolate
from hapticlab.analysis.joint_fit import isolate_jfit, joint_estimate, joint_fit, ramp_columns
from hapticlab.analysis.metrics import nae
from hapticlab.analysis.pipeline import AnalysisConfig, TaskEstimator, analyze_session
from hapticlab.analysis.plausibility import disagreement_warnings
from hapticlab.analysis.reisolation import ReplicateJob, WindowEstimator, bootstrap_reisolated
from hapticlab.analysis.summary import bootstrap_note, impedance_truth, result_summary
from hapticlab.session import read_session
from hapticlab.sim import testbed as tb

D_OK = np.array([[2.4, 1.2], [1.2, 1.4]])
K_OK = np.array([[29.0, 14.4], [14.4, 17.1]])


@pytest.fixture(scope="module")
def small(tmp_path_factory) -> Path:
    return tb.write_case(tb.SMALL, tmp_path_factory.mktemp("jfit") / "small.h5")


def k_nae(result) -> float:
    """Mean NAE (%) of the three distinct stiffness elements, as benchmarks/robustness.py."""
    _, K_true = impedance_truth(result)
    e = nae(K_true, result.dynamic_estimate.K).mean(axis=0) * 100
    return float(np.mean([e[0, 0], e[0, 1], e[1, 1]]))


def test_jfit_is_registered_as_a_method_that_needs_what_mfji_needs():
    info, mfji = method_info("jfit"), method_info("mfji")
    assert info.origin == "hapticlab" and info.refines_with_estimate and info.highpass
    assert info.needs_null_trials and info.keep_after_s == mfji.keep_after_s > 0


def test_jfit_recovers_the_stiffness_where_fji_does_not(small):
    """On testbed.SMALL FJI's K error is 28 % (a collapsed K22), mFJI's 22 %, jfit's 11 %."""
    session = read_session(small)
    results = {m: analyze_session(session, AnalysisConfig(method=m)) for m in ("fji", "jfit")}
    assert k_nae(results["jfit"]) < 20.0
    assert k_nae(results["fji"]) > 20.0
    iso = results["jfit"].dynamic.isolation
    assert iso.method == "jfit" and np.all(np.isfinite(iso.unperturbed.x))
    assert iso.details["reference"] == "mfji" and iso.details["model_converged"]
    assert iso.base is not None and iso.base.x.shape == iso.unperturbed.x.shape
    # the pipeline's estimate on the moved reference is the joint fit's (one window here)
    np.testing.assert_allclose(
        results["jfit"].K_q, np.asarray(iso.details["joint_K"]), rtol=0.05, atol=0.5
    )
    assert not any(w.code == "isolation_disagreement" for r in results.values() for w in r.warnings)


def test_a_replicate_with_the_full_data_reference_reproduces_the_estimate_without_mfji(small):
    """The bootstrap's warm start: every trial drawn once and mFJI's rows given -> same D, K."""
    session = read_session(small)
    result = analyze_session(session, AnalysisConfig(method="jfit"))
    ct = result.dynamic.conditioned
    est = TaskEstimator(session, ct, result.pi, result.config)
    n_est = result.dynamic_estimate.n_samples
    context = IsolationContext(
        session.apparatus, None, session, n_est, result.pi, est, result.dynamic.isolation.base
    )
    calls = []
    with pytest.MonkeyPatch.context() as mp:  # mFJI must not run
        mp.setattr(joint_fit_module, "isolate_mfji", lambda *a: calls.append(a))
        iso = isolate(ct, "jfit", context)
    assert calls == []
    np.testing.assert_allclose(est(iso).K, result.dynamic_estimate.K, rtol=1e-9)
    np.testing.assert_allclose(est(iso).D, result.dynamic_estimate.D, rtol=1e-9)


def test_the_bootstrap_hands_each_replicate_its_drawn_rows_of_the_reference(small):
    session = read_session(small)
    result = analyze_session(session, AnalysisConfig(method="jfit"))
    base = result.dynamic.isolation.base
    job = ReplicateJob(
        session, result.dynamic.conditioned, "jfit", isolate_jfit, True, None, 10, 20, base
    )
    est = WindowEstimator(result.dynamic.conditioned, result.pi, 0.3, 0.3, 10, 20)
    drawn = np.array([3, 0, 3, 1])
    context = job.context(session, est, drawn)
    np.testing.assert_array_equal(context.reference.x, base.x[[0, 1, 3, 3]])
    assert job.context(session, est).reference is None  # the check of the pipeline's context


def test_the_joint_fit_recovers_known_parameters_under_per_trial_ramps():
    """Synthetic eq 38 rows: b = A p + Y dpi + ramp_i t; the fit returns p, dpi and the ramps."""
    rng = np.random.default_rng(3)
    n, S, dt = 30, 60, 1e-3
    A = rng.normal(size=(n, S, 2, 7))
    Y = rng.normal(size=(n, S, 2, 3))
    D, K = np.array([[2.0, 0.5], [0.4, 1.5]]), np.array([[20.0, 8.0], [8.0, 12.0]])
    p = np.concatenate([D.ravel(), [K[0, 0], K[0, 1], K[1, 1]]])
    dpi = np.array([0.01, -0.004, 0.003])
    cols = ramp_columns(S, 5, dt)
    slopes = rng.normal(scale=3.0, size=(n, 2))
    b = A @ p + Y @ dpi + (slopes @ cols.T).reshape(n, S, 2)
    fit = joint_fit(A, Y, b, cols)
    np.testing.assert_allclose(fit.D, D, atol=1e-6)
    np.testing.assert_allclose(fit.K, K, atol=1e-6)
    np.testing.assert_allclose(fit.delta_pi, dpi, atol=1e-8)
    np.testing.assert_allclose(fit.ramps, slopes, atol=1e-6)


def test_disagreement_with_the_joint_fit_is_flagged_and_agreement_is_not():
    assert disagreement_warnings("gom", D_OK, K_OK * 1.3, D_OK, K_OK) == []
    w = disagreement_warnings("gom", D_OK, K_OK * 2.5, D_OK, K_OK)
    assert [x.code for x in w] == ["isolation_disagreement"]
    assert "gom" in w[0].message and "150%" in w[0].message
    w = disagreement_warnings("erd", D_OK * 0.3, K_OK, D_OK, K_OK)  # damping 70 % off
    assert [x.code for x in w] == ["isolation_disagreement"]
    assert disagreement_warnings("gom", D_OK, K_OK * np.nan, D_OK, K_OK) == []


def test_a_method_whose_isolation_fails_is_flagged_on_a_constructed_session(tmp_path):
    """testbed cohort-mix with fewer trials: GOM's K is far off (146 % on the full case)."""
    case = replace(tb.CASES["cohort-mix"], name="mixed", n_perturbed=20, n_null=2, static_angles=4)
    session = read_session(tb.write_case(case, tmp_path / "mixed.h5"))
    result = analyze_session(session, AnalysisConfig(method="gom"))
    assert k_nae(result) > 50.0  # the check is not trivial: GOM has failed here
    assert "isolation_disagreement" in [w.code for w in result.warnings]


def test_the_intervals_are_widened_by_the_spread_over_the_two_references(small):
    """jfit's bias term: |joint fit on mFJI's reference - on GOM's|, added at both ends."""
    session = read_session(small)
    result = analyze_session(session, AnalysisConfig(method="jfit"))
    iso = result.dynamic.isolation
    ct, arm = result.dynamic.conditioned, session.arm
    n_est = result.dynamic_estimate.n_samples
    on_gom = joint_estimate(ct, result.pi, arm, session.apparatus, n_est)[2]
    spread_K = np.asarray(iso.details["isolation_spread_K"])
    np.testing.assert_allclose(spread_K, np.abs(np.asarray(iso.details["joint_K"]) - on_gom.K))
    assert spread_K.max() > 0.0
    boot = bootstrap_reisolated(result, 4)
    np.testing.assert_array_equal(boot.K_bias, spread_K)
    raw = percentile_interval(boot.K_boot, boot.level)
    np.testing.assert_allclose(boot.K_ci[..., 0], raw[..., 0] - spread_K)
    np.testing.assert_allclose(boot.K_ci[..., 1], raw[..., 1] + spread_K)
    assert "widened by the isolation's spread" in boot.description()
    summary = result_summary(result, n_boot=4, bootstrap=boot, boot_isolation="rerun")
    assert np.allclose(summary["bootstrap"]["K_q_bias"], spread_K)
    assert "widened" in bootstrap_note(summary)


def test_widened_moves_each_bound_outward_by_the_bias():
    ci = np.array([[[1.0, 2.0], [3.0, 5.0]]])
    out = widened(ci, np.array([[0.5, -1.0]]))  # a negative spread counts by its size
    np.testing.assert_array_equal(out, [[[0.5, 2.5], [2.0, 6.0]]])
    assert widened(ci, None) is ci
