"""jfit (joint fit of per-trial nuisance torques, a pi correction and D, K) on the test bed."""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from hapticlab.analysis.choices import method_info
from hapticlab.analysis.joint_fit import joint_fit, ramp_columns
from hapticlab.analysis.metrics import nae
from hapticlab.analysis.pipeline import AnalysisConfig, analyze_session
from hapticlab.analysis.plausibility import disagreement_warnings
from hapticlab.analysis.summary import impedance_truth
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


def test_jfit_is_registered_as_a_method_that_needs_pi():
    info = method_info("jfit")
    assert info.origin == "hapticlab" and info.refines_with_estimate and not info.highpass


def test_jfit_recovers_the_stiffness_where_fji_does_not(small):
    """On testbed.SMALL FJI's K error is 28 % (a collapsed K22), jfit's 14 % (measured)."""
    session = read_session(small)
    results = {m: analyze_session(session, AnalysisConfig(method=m)) for m in ("fji", "jfit")}
    assert k_nae(results["jfit"]) < 20.0
    assert k_nae(results["fji"]) > 20.0
    iso = results["jfit"].dynamic.isolation
    assert iso.method == "jfit" and np.all(np.isfinite(iso.unperturbed.x))
    # the pipeline's estimate on the moved reference is the joint fit's (one window here)
    np.testing.assert_allclose(
        results["jfit"].K_q, np.asarray(iso.details["joint_K"]), rtol=0.05, atol=0.5
    )
    assert not any(w.code == "isolation_disagreement" for r in results.values() for w in r.warnings)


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
