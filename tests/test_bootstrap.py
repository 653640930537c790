"""The bootstrap over trials: coverage on synthetic data with known truth, and its wiring.

Coverage: per-trial variational dynamics from a known linear model (eq 20 with
the static task's zeta of eq 30, and eq 37-38 with pi, D and a positive
definite K), plus noise that is correlated within a trial, differs in scale
between trials and is independent across trials; the static task also carries
a cubic drift of the unperturbed torque (removed as the pipeline does). Over
200 data sets the 95 % percentile intervals must cover the truth at a rate
consistent with 95 % (binomial: between 88 % and 99 % for every element). The
same test would fail for intervals 30 % too narrow and for D, K intervals that
ignore the uncertainty of pi (both checked below).
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from hapticlab import cli
from hapticlab.analysis.bootstrap import (
    BootstrapIntervals,
    DynamicTrialProducts,
    bootstrap_result,
    bootstrap_trials,
    dynamic_trial_products,
    endpoint_replicates,
    percentile_interval,
    skip_reason,
    solve_psd_batch,
    static_trial_equations,
    window_membership,
)
from hapticlab.analysis.estimation import (
    VariationalDynamics,
    dynamic_normal_equations,
    dynamic_observation_matrix,
    estimate_static,
    normal_equations,
    sliding_window_sums,
    solve_psd_closed_form,
)
from hapticlab.analysis.pipeline import AnalysisConfig, analyze_session
from hapticlab.analysis.report import figure_ellipses, parameter_rows, summary_markdown
from hapticlab.analysis.summary import (
    bootstrap_note,
    endpoint_impedance_at_onset,
    json_safe,
    result_summary,
)
from hapticlab.cli import main
from hapticlab.model.kinematics import endpoint_impedance
from hapticlab.session import read_session

# ----------------------------------------------------------------------------- synthetic data

PI = np.array([0.19, 0.074, 0.084])  # kg m^2
D_STATIC = np.array([[3.0, 1.0], [1.0, 2.0]])  # N m s/rad
K_STATIC = np.array([[60.0, 20.0], [20.0, 40.0]])  # N m/rad
D_TRUE = np.array([[2.3, 1.2], [1.1, 1.4]])
K_TRUE = np.array([[25.0, 8.0], [8.0, 15.0]])  # eigenvalues 10.6 and 29.4: PSD bound inactive
MIX_D = 3.0 * np.array(
    [[[1.0, 0.5], [0.2, 0.8]], [[0.4, -0.6], [0.7, 0.3]], [[-0.5, 0.3], [0.6, -1.0]]]
)
MIX_K = 30.0 * np.array(
    [[[0.6, 0.4], [0.3, 1.0]], [[-0.8, 0.2], [0.5, 0.5]], [[0.3, -0.7], [0.9, 0.2]]]
)
"""dY = ... + MIX_D dqd + MIX_K dq per base parameter (1/s and 1/s^2)."""
N_STATIC, W_STATIC = 100, 60
N_DYNAMIC, W_DYNAMIC, WINDOW = 60, 40, 20
N_DATASETS = 200
N_BOOT = 200
N_FIXED_PI = 40
LEVEL = 0.95
COVERAGE_BOUNDS = (0.88, 0.99)  # 95 % of 200: P(outside) < 1e-3 per element


def _smooth(rng: np.random.Generator, shape: tuple[int, ...], length: int) -> np.ndarray:
    """Moving averages of white noise along axis 1 (unit variance, correlated over samples)."""
    n, W = shape[:2]
    c = np.cumsum(rng.standard_normal((n, W + length) + shape[2:]), axis=1)
    return (c[:, length:] - c[:, :-length]) / np.sqrt(length)


def synthetic_task(
    rng: np.random.Generator,
    n: int,
    W: int,
    D: np.ndarray,
    K: np.ndarray,
    noise: float,
    noise_samples: int,
    drift: float = 0.0,
) -> VariationalDynamics:
    """``dtau = dY pi + D dqd + K dq + noise (+ cubic drift)`` for n trials of W samples.

    The noise (N m) is a moving average over ``noise_samples`` samples
    (correlated within a trial), with a scale that differs between trials.

    dY (rad/s^2) is mostly a linear function of dqd and dq, as the variational
    accelerations of a perturbed arm are, so an error in pi moves D-hat and
    K-hat (eq 37).
    """
    dq = 0.01 * _smooth(rng, (n, W, 2), 30)  # rad
    dqd = 0.1 * _smooth(rng, (n, W, 2), 10)  # rad/s
    dY = (
        0.3 * _smooth(rng, (n, W, 2, 3), 10)
        + np.einsum("kab,nwb->nwak", MIX_D, dqd)
        + np.einsum("kab,nwb->nwak", MIX_K, dq)
    )
    scale = rng.uniform(0.5, 1.5, size=(n, 1, 1))
    dtau = dY @ PI + dqd @ D.T + dq @ K.T + noise * scale * _smooth(rng, (n, W, 2), noise_samples)
    if drift:
        poly = np.vander(np.linspace(-1.0, 1.0, W), 4)
        dtau = dtau + np.einsum("wk,nki->nwi", poly, drift * rng.standard_normal((n, 4, 2)))
    return VariationalDynamics(dq, dqd, dY, dtau)


def synthetic_sessions(n_sets: int, seed: int) -> list[tuple]:
    """Per-trial terms of ``n_sets`` independent synthetic sessions.

    All trials are drawn at once and the per-trial terms (which are per trial)
    computed in one call each, then split by session. Each entry: static and
    dynamic VariationalDynamics, static normal equations, dynamic products.
    """
    rng = np.random.default_rng(seed)
    n_s, n_d = n_sets * N_STATIC, n_sets * N_DYNAMIC
    static = synthetic_task(rng, n_s, W_STATIC, D_STATIC, K_STATIC, 0.3, 4, drift=0.05)
    dynamic = synthetic_task(rng, n_d, W_DYNAMIC, D_TRUE, K_TRUE, 0.02, 8)
    G, g = static_trial_equations(static, W_STATIC, 0, 3)
    products = dynamic_trial_products(dynamic, W_DYNAMIC)
    out = []
    for k in range(n_sets):
        s_k = slice(k * N_STATIC, (k + 1) * N_STATIC)
        d_k = slice(k * N_DYNAMIC, (k + 1) * N_DYNAMIC)
        p_k = DynamicTrialProducts(
            *(getattr(products, name)[d_k] for name in ("G", "h", "H", "e", "f", "F"))
        )
        out.append((static.select(s_k), dynamic.select(d_k), (G[s_k], g[s_k]), p_k))
    return out


def synthetic_terms(seed: int) -> tuple:
    """One synthetic session (see :func:`synthetic_sessions`)."""
    return synthetic_sessions(1, seed)[0]


def _covered(ci: np.ndarray, truth: np.ndarray, shrink: float = 1.0) -> np.ndarray:
    """Whether ``truth`` lies in ``ci`` shrunk by ``shrink`` about its midpoint."""
    mid = ci.mean(axis=-1)
    half = 0.5 * (ci[..., 1] - ci[..., 0]) * shrink
    return np.abs(truth - mid) <= half


def _coverage(boots: list[BootstrapIntervals], shrink: float = 1.0) -> np.ndarray:
    """Coverage of pi1..3, D11, D12, D21, D22, K11, K12, K22 over data sets, (10,)."""
    hits = [
        np.concatenate(
            [
                _covered(b.pi_ci, PI, shrink),
                _covered(b.D_ci, D_TRUE, shrink).ravel(),
                _covered(b.K_ci, K_TRUE, shrink).ravel()[[0, 1, 3]],
            ]
        )
        for b in boots
    ]
    return np.mean(hits, axis=0)


@pytest.fixture(scope="module")
def coverage_runs():
    """Intervals of 200 synthetic sessions; for the first 40 also with pi held fixed."""
    boots, fixed = [], []
    for k, (_, _, static, dynamic) in enumerate(synthetic_sessions(N_DATASETS, 2020)):
        boots.append(bootstrap_trials(static, dynamic, WINDOW, N_BOOT, LEVEL, seed=k))
        if k < N_FIXED_PI:
            fixed.append(
                bootstrap_trials(static, dynamic, WINDOW, N_BOOT, LEVEL, k, propagate_pi=False)
            )
    return boots, fixed


def test_coverage_of_the_truth_is_nominal(coverage_runs):
    boots, _ = coverage_runs
    cov = _coverage(boots)
    lo, hi = COVERAGE_BOUNDS
    assert np.all(cov >= lo) and np.all(cov <= hi), cov
    assert 0.92 <= cov.mean() <= 0.98, cov.mean()


def test_coverage_test_fails_for_too_narrow_intervals(coverage_runs):
    """Intervals 30 % narrower (a bug) would not pass the coverage test."""
    boots, _ = coverage_runs
    cov = _coverage(boots, shrink=0.7)
    assert cov.min() < COVERAGE_BOUNDS[0] and cov.mean() < 0.92, cov


def test_d_and_k_need_the_uncertainty_of_pi(coverage_runs):
    """Holding pi fixed in eq 37 makes the D and K intervals far too narrow here."""
    _, fixed = coverage_runs
    cov = _coverage(fixed)
    assert np.all(cov[3:] < COVERAGE_BOUNDS[0]), cov
    np.testing.assert_array_equal(cov[:3], _coverage(coverage_runs[0][: len(fixed)])[:3])


def test_bootstrap_standard_error_matches_the_spread_over_data_sets(coverage_runs):
    boots, _ = coverage_runs
    est = np.array([np.concatenate([b.pi_hat, b.D_hat.ravel(), b.K_hat.ravel()]) for b in boots])
    se = np.array([np.concatenate([b.pi_se, b.D_se.ravel(), b.K_se.ravel()]) for b in boots])
    ratio = se.mean(axis=0) / est.std(axis=0, ddof=1)
    assert np.all((ratio > 0.8) & (ratio < 1.25)), ratio


# ----------------------------------------------------------------------------- building blocks


def test_unit_weights_reproduce_the_estimators():
    static_vd, dynamic_vd, static, dynamic = synthetic_terms(1)
    boot = bootstrap_trials(static, dynamic, WINDOW, n_boot=10, seed=1)
    st = estimate_static(static_vd, W_STATIC, 0, 3)
    np.testing.assert_allclose(boot.pi_hat, st.pi, rtol=1e-10)
    G, g, c = dynamic_normal_equations(dynamic_vd, boot.pi_hat, W_DYNAMIC)
    Gp, gp, cp = dynamic.normal_equations(boot.pi_hat)
    np.testing.assert_allclose(Gp, G, rtol=1e-10)
    np.testing.assert_allclose(gp, g, rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(cp, c, rtol=1e-8)
    D, K, _ = solve_psd_closed_form(*sliding_window_sums((G, g, c), WINDOW))
    np.testing.assert_allclose(boot.D_hat, D.mean(axis=0), rtol=1e-8)
    np.testing.assert_allclose(boot.K_hat, K.mean(axis=0), rtol=1e-8)


def test_window_membership_matches_sliding_window_sums():
    a = np.random.default_rng(0).standard_normal((60, 3))
    (sums,) = sliding_window_sums((a,), 20)
    M = window_membership(60, 20)
    assert M.shape == (41, 60)
    np.testing.assert_allclose(M @ a, sums, atol=1e-12)
    assert window_membership(15, 20).shape == (1, 15)  # fewer trials: one window of all


def test_batched_psd_solver_equals_closed_form_on_indefinite_windows():
    """The rank-one branch (K on the PSD boundary) gives the same optimum as the loop."""
    rng = np.random.default_rng(3)
    vd = synthetic_task(rng, 30, 40, D_TRUE, np.array([[20.0, 0.0], [0.0, -8.0]]), 0.05, 8)
    G, g, c = normal_equations(dynamic_observation_matrix(vd), vd.dtau - vd.dY @ PI)
    G, g, c = sliding_window_sums((G, g, c), 5)
    p = np.linalg.solve(G, g[..., None])[..., 0]
    assert np.mean(p[:, 4] * p[:, 6] - p[:, 5] ** 2 < 0.0) > 0.5  # most windows indefinite
    D1, K1, cost1 = solve_psd_closed_form(G, g, c)
    D2, K2, cost2 = solve_psd_batch(G, g, c)
    scale = np.abs(K1).max()
    np.testing.assert_allclose(K2, K1, atol=1e-5 * scale)
    np.testing.assert_allclose(D2, D1, atol=1e-5 * np.abs(D1).max())
    np.testing.assert_allclose(cost2, cost1, rtol=1e-8)
    assert np.all(np.linalg.eigvalsh(K2)[:, 0] >= -1e-9 * scale)


def test_percentile_interval_shape_and_order():
    reps = np.random.default_rng(0).standard_normal((4000, 2, 2))
    ci = percentile_interval(reps, 0.9)
    assert ci.shape == (2, 2, 2)
    np.testing.assert_allclose(ci[..., 0], -1.645, atol=0.1)
    np.testing.assert_allclose(ci[..., 1], 1.645, atol=0.1)


def test_bad_settings_are_rejected():
    _, _, static, dynamic = synthetic_terms(0)
    with pytest.raises(ValueError, match="n_boot"):
        bootstrap_trials(static, dynamic, WINDOW, n_boot=1)
    with pytest.raises(ValueError, match="level"):
        bootstrap_trials(static, dynamic, WINDOW, n_boot=10, level=95.0)


# ----------------------------------------------------------------------------- on a session


@pytest.fixture(scope="module")
def result(twin_session_path):
    return analyze_session(read_session(twin_session_path, with_truth=False), AnalysisConfig())


@pytest.fixture(scope="module")
def boot(result):
    return bootstrap_result(result, n_boot=300, seed=0)


def test_session_bootstrap_is_reproducible_and_seeded(result, boot):
    again = bootstrap_result(result, n_boot=300, seed=0)
    np.testing.assert_array_equal(again.pi_boot, boot.pi_boot)
    np.testing.assert_array_equal(again.K_boot, boot.K_boot)
    np.testing.assert_array_equal(again.K_ci, boot.K_ci)
    other = bootstrap_result(result, n_boot=300, seed=1)
    assert not np.array_equal(other.K_boot, boot.K_boot)
    assert boot.n_boot == 300 and boot.level == 0.95 and boot.seed == 0
    assert boot.pi_ci.shape == (3, 2) and boot.D_ci.shape == boot.K_ci.shape == (2, 2, 2)
    assert boot.D_boot.shape == (300, 2, 2)


def test_session_intervals_surround_the_estimate(result, boot):
    np.testing.assert_allclose(boot.pi_hat, result.pi, rtol=1e-9)
    np.testing.assert_allclose(boot.D_hat, result.D_q, rtol=1e-5)
    np.testing.assert_allclose(boot.K_hat, result.K_q, rtol=1e-5)
    for est, ci, se in (
        (result.pi, boot.pi_ci, boot.pi_se),
        (result.D_q, boot.D_ci, boot.D_se),
        (result.K_q, boot.K_ci, boot.K_se),
    ):
        assert np.all(ci[..., 0] < est) and np.all(est < ci[..., 1])
        width = ci[..., 1] - ci[..., 0]
        assert np.all(width > 2.0 * se) and np.all(width < 6.0 * se)  # ~3.9 SE for a normal
        assert np.all(width < 0.5 * np.abs(est))
    np.testing.assert_array_equal(boot.K_ci[0, 1], boot.K_ci[1, 0])  # symmetric K


def test_endpoint_replicates(result, boot):
    ep = endpoint_impedance_at_onset(result)
    arm = result.session.arm
    er = endpoint_replicates(boot, ep.q, arm.l1, arm.l2)
    assert er.M_x.shape == er.D_x.shape == er.K_x.shape == (300, 2, 2)
    np.testing.assert_allclose(er.K_x[7], endpoint_impedance(boot.K_boot[7], ep.q, arm.l1, arm.l2))
    np.testing.assert_allclose(er.M_x.mean(axis=0), ep.M_x, rtol=0.02)


def test_summary_json_and_markdown_carry_the_intervals(result, boot):
    off = result_summary(result, n_boot=0)
    assert "pi_ci" not in off and "bootstrap" not in off
    assert bootstrap_result(result, n_boot=0) is None
    s = result_summary(result, bootstrap=boot)
    data = json.loads(json.dumps(json_safe(s), allow_nan=False))
    assert np.asarray(data["pi_ci"]).shape == (3, 2)
    assert np.asarray(data["D_ci"]).shape == (2, 2, 2)
    assert np.asarray(data["K_ci"]).shape == (2, 2, 2)
    assert data["bootstrap"]["n_boot"] == 300 and data["bootstrap"]["level"] == 0.95
    assert data["bootstrap"]["seed"] == 0
    np.testing.assert_allclose(data["K_ci"], boot.K_ci)
    header, rows = parameter_rows(s)
    assert "95 % interval" in header
    assert rows[0][3] == f"[{boot.pi_ci[0, 0]:.4f}, {boot.pi_ci[0, 1]:.4f}]"
    text = summary_markdown(result, s, [])
    assert "percentile bootstrap over trials, 300 replicates" in text
    assert "isolation held fixed" in text
    assert "not the isolation's error" in text
    assert "not the isolation's error" not in summary_markdown(result, off, [])
    fig = figure_ellipses(result, s, boot)
    labels = [t.get_text() for legend in fig.legends for t in legend.get_texts()]
    assert "bootstrap replicates (50 of 300)" in labels


def test_cli_prints_and_writes_the_intervals(
    result, twin_session_path, tmp_path, capsys, monkeypatch
):
    # the analysis itself is tested in test_cli.py; reuse this module's result
    monkeypatch.setattr(cli, "analyze_session", lambda session, config: result)
    out = tmp_path / "r.json"
    argv = ["analyze", str(twin_session_path), "--json", str(out), "--bootstrap", "200"]
    argv += ["--bootstrap-isolation", "fixed"]  # the re-isolating one: test_reisolation.py
    assert main([*argv, "--ci-level", "0.9"]) == 0
    text = capsys.readouterr().out
    assert "90 % interval" in text
    assert "90 % percentile bootstrap over trials, 200 replicates" in text
    data = json.loads(out.read_text())
    assert np.asarray(data["K_ci"]).shape == (2, 2, 2)
    assert data["bootstrap"] == {**data["bootstrap"], "n_boot": 200, "level": 0.9, "seed": 0}
    lo, hi = np.asarray(data["pi_ci"]).T
    assert np.all(lo < np.asarray(data["pi"])) and np.all(np.asarray(data["pi"]) < hi)


def test_cli_rejects_bad_bootstrap_settings(twin_session_path, capsys):
    assert main(["analyze", str(twin_session_path), "--bootstrap", "-3"]) == 2
    assert main(["analyze", str(twin_session_path), "--ci-level", "95"]) == 2
    assert "--ci-level" in capsys.readouterr().err


def test_too_few_trials_give_no_intervals_and_say_why(result, monkeypatch):
    from hapticlab.analysis import bootstrap, reisolation, summary

    assert skip_reason(result) is None
    assert "at least 1000 in each task" in skip_reason(result, 1000)
    for module in (bootstrap, reisolation, summary):
        monkeypatch.setattr(module, "skip_reason", lambda r: "2 static and 2 dynamic trials")
    assert bootstrap_result(result, n_boot=100) is None
    s = result_summary(result, n_boot=100)
    assert "pi_ci" not in s and s["bootstrap"]["n_boot"] == 0
    assert bootstrap_note(s) == "no bootstrap intervals: 2 static and 2 dynamic trials"
    assert "interval" not in " ".join(parameter_rows(s)[0])
