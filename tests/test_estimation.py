"""Least squares of eq 30-35 and the PSD-constrained fit of eq 36-38."""

import numpy as np
import pytest

from hapticlab.analysis.estimation import (
    VariationalDynamics,
    dynamic_normal_equations,
    estimate_dynamic,
    estimate_static,
    normal_equations,
    quadratic_cost,
    sliding_window_sums,
    solve_cholesky_nlls,
    solve_psd_closed_form,
)

PI = np.array([0.1945, 0.0737, 0.0838])
D = np.array([[2.42, 1.20], [1.20, 1.42]])
K = np.array([[29.05, 14.37], [14.37, 17.08]])


def synthetic(rng, n=30, w=200, pi=PI, D=D, K=K, noise=0.0):
    """Variational dynamics that satisfy eq 20 exactly (plus optional noise)."""
    dq = rng.normal(0, 0.01, (n, w, 2)).cumsum(axis=1) / 10
    dqd = rng.normal(0, 0.1, (n, w, 2))
    dY = rng.normal(0, 5.0, (n, w, 2, 3))
    dtau = dY @ pi + dqd @ D.T + dq @ K.T + noise * rng.standard_normal((n, w, 2))
    return VariationalDynamics(dq=dq, dqd=dqd, dY=dY, dtau=dtau)


def test_static_least_squares_recovers_exact_parameters():
    vd = synthetic(np.random.default_rng(0))
    est = estimate_static(vd, 200)
    np.testing.assert_allclose(est.pi, PI, rtol=1e-9)
    np.testing.assert_allclose(est.D, D, rtol=1e-9)
    np.testing.assert_allclose(est.K, K, rtol=1e-9)


def test_static_interval_start_is_respected():
    vd = synthetic(np.random.default_rng(1))
    vd.dtau[:, :20] += 100.0  # garbage before the interval
    est = estimate_static(vd, 150, start=20)
    np.testing.assert_allclose(est.pi, PI, rtol=1e-9)


def test_dynamic_recovers_parameters_in_every_window():
    vd = synthetic(np.random.default_rng(2), n=25)
    est = estimate_dynamic(vd, PI, 200, window_trials=20)
    assert est.n_windows == 6
    np.testing.assert_allclose(est.D, np.broadcast_to(D, est.D.shape), rtol=1e-6)
    np.testing.assert_allclose(est.K, np.broadcast_to(K, est.K.shape), rtol=1e-6)
    assert est.cross_check_error < 1e-6


def test_sixty_trials_give_41_windows():
    G = np.ones((60, 7, 7))
    sums = sliding_window_sums((G,), 20)[0]
    assert sums.shape[0] == 41 and np.all(sums == 20)


def random_problem(rng, K_true):
    vd = synthetic(rng, n=20, w=60, K=K_true, noise=0.05)
    G, g, c = (a.sum(axis=0, keepdims=True) for a in dynamic_normal_equations(vd, PI, 60))
    return G, g, c


@pytest.mark.parametrize("seed", range(6))
def test_closed_form_and_nlls_agree_and_are_globally_optimal(seed):
    """Also with an indefinite true 'stiffness', where the optimum is on the PSD boundary."""
    rng = np.random.default_rng(seed)
    K_true = K if seed % 2 == 0 else np.array([[5.0, 9.0], [9.0, 2.0]])  # indefinite
    G, g, c = random_problem(rng, K_true)
    D_cf, K_cf, cost_cf = solve_psd_closed_form(G, g, c)
    D_nl, K_nl, cost_nl = solve_cholesky_nlls(G, g, c)
    assert np.linalg.eigvalsh(K_cf[0])[0] >= -1e-9
    assert cost_cf[0] <= cost_nl[0] * (1 + 1e-9) + 1e-12
    np.testing.assert_allclose(K_cf, K_nl, atol=1e-4 * np.abs(K_cf).max())
    np.testing.assert_allclose(D_cf, D_nl, atol=1e-4 * np.abs(D_cf).max())
    # no random PSD point is better
    for _ in range(300):
        L = np.tril(rng.normal(0, 3, (2, 2)))
        Kr = L @ L.T
        p = np.concatenate(
            [D_cf[0].ravel() + rng.normal(0, 0.05, 4), [Kr[0, 0], Kr[0, 1], Kr[1, 1]]]
        )
        assert quadratic_cost(p, G[0], g[0], c[0]) >= cost_cf[0] - 1e-9


def test_normal_equations_match_explicit_lstsq():
    rng = np.random.default_rng(9)
    A = rng.normal(size=(3, 40, 2, 7))
    b = rng.normal(size=(3, 40, 2))
    G, g, c = normal_equations(A, b)
    Af = A.reshape(-1, 7)
    np.testing.assert_allclose(G.sum(0), Af.T @ Af, rtol=1e-12)
    np.testing.assert_allclose(g.sum(0), Af.T @ b.ravel(), rtol=1e-12)
    assert c.sum() == pytest.approx(b.ravel() @ b.ravel())
