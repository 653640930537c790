"""Involuntary impedance estimation (paper section 2.2.3, eq 19-20 and 30-38).

Static task: ordinary least squares for ``zeta = [pi, D, K]`` (eq 30-35) over
all static trials. Dynamic task: with ``pi`` inserted, damping ``D`` and a
symmetric positive semi-definite stiffness ``K`` (eq 36-38) over sliding
windows of perturbed trials. Two solvers for the dynamic problem agree:

- ``nlls``: the paper's non-linear least squares in ``K = L L^T`` (eq 38);
- ``closed_form``: the global optimum of the same convex problem: the
  unconstrained linear least squares if its ``K`` is positive semi-definite,
  else the best rank-one ``K = lambda u u^T`` (lambda >= 0) found by a search
  over the angle of ``u``.

Both work on per-trial normal equations (``A^T A``, ``A^T b``, ``b^T b``),
which are summed over the trials of a window; a window is therefore solved in
microseconds whatever the number of samples.

Units: rad, N m; D in N m s/rad, K in N m/rad, pi in kg m^2.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import linalg, optimize

from hapticlab.analysis.conditioning import Kinematics
from hapticlab.model.kinematics import external_torque, joint_kinematics
from hapticlab.model.rigid_body import base_regressor

N_STATIC_PARAMS = 11
"""Length of zeta, eq 30: pi (3), D (4), K (4)."""
N_DYNAMIC_PARAMS = 7
"""D (4) and the three elements of the symmetric K (eq 36)."""


@dataclass
class VariationalDynamics:
    """Variational joint dynamics over the estimation windows, ``Delta = * - actual``.

    Attributes
    ----------
    dq, dqd : (n, W, 2) arrays
        Variational joint angles (rad) and velocities (rad/s).
    dY : (n, W, 2, 3) array
        ``Delta Y = Y(q*, qd*, qdd*) - Y(q, qd, qdd)`` (eq 19), rad/s^2.
    dtau : (n, W, 2) array
        Variational external torque ``tau*_ext - tau_ext`` (N m, eq 23).
    """

    dq: np.ndarray
    dqd: np.ndarray
    dY: np.ndarray
    dtau: np.ndarray

    def interval(self, start: int, n_samples: int) -> VariationalDynamics:
        """Samples ``start .. start + n_samples - 1`` of every window."""
        s = slice(start, start + n_samples)
        return VariationalDynamics(self.dq[:, s], self.dqd[:, s], self.dY[:, s], self.dtau[:, s])

    def select(self, trials) -> VariationalDynamics:
        return VariationalDynamics(
            self.dq[trials], self.dqd[trials], self.dY[trials], self.dtau[trials]
        )


def variational_dynamics(
    measured: Kinematics, unperturbed: Kinematics, l1: float, l2: float
) -> VariationalDynamics:
    """Variational dynamics of eq 19-20 from Cartesian kinematics.

    Joint kinematics by eq 21-22 and the Jacobian, torques by eq 23, for the
    measured (perturbed) and the estimated unperturbed movement.
    """
    q, qd, qdd = joint_kinematics(measured.x, measured.xd, measured.xdd, l1, l2)
    qs, qds, qdds = joint_kinematics(unperturbed.x, unperturbed.xd, unperturbed.xdd, l1, l2)
    tau = external_torque(q, measured.u_ext, l1, l2)
    tau_s = external_torque(qs, unperturbed.u_ext, l1, l2)
    dY = base_regressor(qs, qds, qdds) - base_regressor(q, qd, qdd)
    return VariationalDynamics(dq=qs - q, dqd=qds - qd, dY=dY, dtau=tau_s - tau)


def _matrix_rows(v: np.ndarray) -> np.ndarray:
    """Rows of ``M v`` with respect to the four elements ``[M11, M12, M21, M22]``."""
    rows = np.zeros(v.shape[:-1] + (2, 4))
    rows[..., 0, 0:2] = v
    rows[..., 1, 2:4] = v
    return rows


def _symmetric_rows(v: np.ndarray) -> np.ndarray:
    """Rows of ``K v`` for symmetric ``K`` with respect to ``[K11, K12, K22]``."""
    rows = np.zeros(v.shape[:-1] + (2, 3))
    rows[..., 0, 0] = v[..., 0]
    rows[..., 0, 1] = v[..., 1]
    rows[..., 1, 1] = v[..., 0]
    rows[..., 1, 2] = v[..., 1]
    return rows


def static_observation_matrix(vd: VariationalDynamics) -> np.ndarray:
    """Independent-variable matrix X of eq 34 for ``zeta`` of eq 30, (n, W, 2, 11)."""
    return np.concatenate([vd.dY, _matrix_rows(vd.dqd), _matrix_rows(vd.dq)], axis=-1)


def dynamic_observation_matrix(vd: VariationalDynamics) -> np.ndarray:
    """Rows of ``D dqd + K dq`` (eq 38) for ``[D11, D12, D21, D22, K11, K12, K22]``."""
    return np.concatenate([_matrix_rows(vd.dqd), _symmetric_rows(vd.dq)], axis=-1)


def normal_equations(A: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, ...]:
    """Per-trial ``A^T A``, ``A^T b`` and ``b^T b`` summed over samples and axes.

    Parameters
    ----------
    A : (n, W, 2, p) array
    b : (n, W, 2) array

    Returns
    -------
    G : (n, p, p), g : (n, p), c : (n,)
    """
    n, p = A.shape[0], A.shape[-1]
    A2 = A.reshape(n, -1, p)
    b2 = b.reshape(n, -1)
    G = np.matmul(A2.transpose(0, 2, 1), A2)
    g = np.matmul(A2.transpose(0, 2, 1), b2[..., None])[..., 0]
    c = np.einsum("ni,ni->n", b2, b2)
    return G, g, c


@dataclass
class StaticEstimate:
    """Least-squares solution of eq 35 over all static trials.

    Attributes
    ----------
    pi : (3,) array
        Base inertial parameters (eq 12), kg m^2.
    D, K : (2, 2) arrays
        Damping and (unconstrained) stiffness of the posture task.
    pi_se : (3,) array
        Standard errors of pi from the residual variance (ordinary least squares).
    n_samples : int
        Samples per trial used.
    rss : float
        Residual sum of squares of eq 45 (per dimension, N^2 m^2).
    n_points : int
        Data points (samples x trials) of the fit.
    """

    pi: np.ndarray
    D: np.ndarray
    K: np.ndarray
    pi_se: np.ndarray
    n_samples: int
    rss: float
    n_points: int


def remove_drift(A: np.ndarray, b: np.ndarray, order: int) -> tuple[np.ndarray, np.ndarray]:
    """Project out a per-trial polynomial in time from A and b (Frisch-Waugh-Lovell).

    Equivalent to adding, for every trial and torque axis, nuisance
    regressors ``1, t, ..., t^order`` for a slowly drifting unperturbed
    torque, and discarding their coefficients.

    Parameters
    ----------
    A : (n, W, 2, p) array
    b : (n, W, 2) array
    order : int
    """
    W = A.shape[1]
    P = np.vander(np.linspace(-1.0, 1.0, W), order + 1)  # (W, k), well conditioned
    P_pinv = np.linalg.pinv(P)
    A_fit = np.einsum("wk,nkip->nwip", P, np.einsum("kw,nwip->nkip", P_pinv, A))
    b_fit = np.einsum("wk,nki->nwi", P, np.einsum("kw,nwi->nki", P_pinv, b))
    return A - A_fit, b - b_fit


def estimate_static(
    vd: VariationalDynamics, n_samples: int, start: int = 0, drift_order: int | None = None
) -> StaticEstimate:
    """Estimate ``zeta`` of eq 30 by least squares, eq 31-35.

    Parameters
    ----------
    vd : VariationalDynamics
        Of all perturbed static trials.
    n_samples : int
        Samples in the fitted interval (the paper: T_est = 400 ms from onset).
    start : int
        Window sample where the interval starts.
    drift_order : int, optional
        If given, the unperturbed torque of each trial may drift like a
        polynomial of this order in time over the interval (see
        :func:`remove_drift`); None is the paper's estimator, which takes the
        unperturbed torque as the constant held at onset.
    """
    vd = vd.interval(start, n_samples)
    A = static_observation_matrix(vd)
    b = vd.dtau
    n_nuisance = 0
    if drift_order is not None:
        A, b = remove_drift(A, b, drift_order)
        n_nuisance = A.shape[0] * 2 * (drift_order + 1)
    G, g, c = (s.sum(axis=0) for s in normal_equations(A, b))
    zeta = linalg.solve(G, g, assume_a="pos")
    cost = float(zeta @ G @ zeta - 2.0 * zeta @ g + c)
    n_eq = A.shape[0] * A.shape[1] * 2
    sigma2 = max(cost, 0.0) / max(n_eq - N_STATIC_PARAMS - n_nuisance, 1)
    cov = sigma2 * linalg.inv(G)
    return StaticEstimate(
        pi=zeta[:3].copy(),
        D=zeta[3:7].reshape(2, 2),
        K=zeta[7:11].reshape(2, 2),
        pi_se=np.sqrt(np.diag(cov)[:3]),
        n_samples=n_samples,
        rss=max(cost, 0.0) / 2.0,
        n_points=A.shape[0] * A.shape[1],
    )


def dynamic_normal_equations(
    vd: VariationalDynamics, pi_hat: np.ndarray, n_samples: int, start: int = 0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-trial normal equations of eq 38 with ``b = Delta tau - Delta Y pi`` (eq 37).

    Over window samples ``start .. start + n_samples - 1`` (the estimation interval).
    """
    vd = vd.interval(start, n_samples)
    b = vd.dtau - vd.dY @ np.asarray(pi_hat)
    return normal_equations(dynamic_observation_matrix(vd), b)


def sliding_window_sums(arrays: tuple[np.ndarray, ...], size: int) -> tuple[np.ndarray, ...]:
    """Sums over windows of ``size`` consecutive trials (60 trials, 20 -> 41 windows)."""
    out = []
    for a in arrays:
        if a.shape[0] < size:
            raise ValueError(f"{a.shape[0]} perturbed trials are fewer than a window of {size}")
        cs = np.concatenate([np.zeros((1,) + a.shape[1:]), np.cumsum(a, axis=0)])
        out.append(cs[size:] - cs[:-size])
    return tuple(out)


def params_to_matrices(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``[D11, D12, D21, D22, K11, K12, K22]`` (..., 7) -> D, K (..., 2, 2)."""
    D = p[..., :4].reshape(p.shape[:-1] + (2, 2))
    K = np.stack([p[..., 4], p[..., 5], p[..., 5], p[..., 6]], axis=-1).reshape(D.shape)
    return D, K


def quadratic_cost(p: np.ndarray, G: np.ndarray, g: np.ndarray, c: np.ndarray) -> np.ndarray:
    """``||A p - b||^2`` from the normal equations, broadcast over leading axes."""
    return np.einsum("...i,...ij,...j->...", p, G, p) - 2.0 * np.einsum("...i,...i->...", p, g) + c


def solve_psd_closed_form(
    G: np.ndarray, g: np.ndarray, c: np.ndarray, n_angles: int = 360
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Global optimum of eq 38 over D and positive semi-definite symmetric K.

    The problem is a convex quadratic over the PSD cone. If the unconstrained
    least-squares K is PSD it is the optimum; otherwise the optimum lies on
    the cone's boundary, ``K = lambda u u^T`` with ``lambda >= 0`` and
    ``u = [cos t, sin t]``: for each angle ``t`` the problem is linear in
    ``(D, lambda)``; ``t`` is found on a grid and refined on a finer grid
    around the best point (resolution below 0.01 degree).

    Parameters
    ----------
    G, g, c : (m, 7, 7), (m, 7), (m,) arrays
        Normal equations of ``m`` windows.

    Returns
    -------
    D, K : (m, 2, 2) arrays
    cost : (m,) array
        ``||A p - b||^2`` at the optimum.
    """
    p = np.linalg.solve(G, g[..., None])[..., 0]
    D, K = params_to_matrices(p)
    cost = quadratic_cost(p, G, g, c)
    indefinite = np.linalg.eigvalsh(K)[:, 0] < 0.0
    for m in np.nonzero(indefinite)[0]:
        p_m, cost_m = _rank_one_optimum(G[m], g[m], float(c[m]), n_angles)
        p[m], cost[m] = p_m, cost_m
    D, K = params_to_matrices(p)
    return D, K, cost


def _rank_one_optimum(
    G: np.ndarray, g: np.ndarray, c: float, n_angles: int
) -> tuple[np.ndarray, float]:
    """Best ``(D, K = lambda u u^T, lambda >= 0)`` for one window."""

    def solve_angles(theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        T = np.zeros((theta.size, 7, 5))
        T[:, :4, :4] = np.eye(4)
        cs, sn = np.cos(theta), np.sin(theta)
        T[:, 4, 4], T[:, 5, 4], T[:, 6, 4] = cs * cs, cs * sn, sn * sn
        Gt = np.einsum("tpi,pq,tqj->tij", T, G, T)
        gt = np.einsum("tpi,p->ti", T, g)
        y = np.linalg.solve(Gt, gt[..., None])[..., 0]
        negative = y[:, 4] < 0.0
        if np.any(negative):  # lambda clipped to 0: K = 0, D alone
            yd = np.linalg.solve(G[:4, :4], g[:4])
            y[negative] = np.append(yd, 0.0)
        pt = np.einsum("tpi,ti->tp", T, y)
        return pt, quadratic_cost(pt, G, g, c)

    theta = np.linspace(0.0, np.pi, n_angles, endpoint=False)
    pt, cost = solve_angles(theta)
    for _ in range(2):
        best = int(np.argmin(cost))
        step = theta[1] - theta[0]
        theta = np.linspace(theta[best] - step, theta[best] + step, n_angles)
        pt, cost = solve_angles(theta)
    best = int(np.argmin(cost))
    return pt[best], float(cost[best])


def solve_cholesky_nlls(
    G: np.ndarray, g: np.ndarray, c: np.ndarray, p0: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Non-linear least squares of eq 38 with ``K = L L^T``, L lower triangular.

    The residual ``f(xi)`` of eq 38 is replaced by the 7-vector
    ``R p(xi) - R^-T g`` with ``R^T R = A^T A``, whose squared norm differs
    from ``||f||^2`` by a constant, so the minimiser is the same.

    Parameters
    ----------
    G, g, c : (m, 7, 7), (m, 7), (m,) arrays
        Normal equations of ``m`` windows.
    p0 : (m, 7) array, optional
        Starting ``[D, K]``; default: the unconstrained least-squares D and
        the diagonal of its K made positive.
    """
    m = G.shape[0]
    p_unc = np.linalg.solve(G, g[..., None])[..., 0]
    if p0 is None:
        p0 = p_unc.copy()
        p0[:, 5] = 0.0
        p0[:, 4] = np.maximum(np.abs(p_unc[:, 4]), 1e-3)
        p0[:, 6] = np.maximum(np.abs(p_unc[:, 6]), 1e-3)
    P = np.empty((m, 7))
    cost = np.empty(m)
    for w in range(m):
        R = linalg.cholesky(G[w], lower=False)
        z = linalg.solve_triangular(R, g[w], trans="T")

        def params(xi):
            L11, L21, L22 = xi[4], xi[5], xi[6]
            return np.concatenate([xi[:4], [L11 * L11, L11 * L21, L21 * L21 + L22 * L22]])

        def residual(xi, R=R, z=z):
            return R @ params(xi) - z

        def jac(xi, R=R):
            L11, L21, L22 = xi[4], xi[5], xi[6]
            dp = np.zeros((7, 7))
            dp[:4, :4] = np.eye(4)
            dp[4, 4] = 2.0 * L11
            dp[5, 4], dp[5, 5] = L21, L11
            dp[6, 5], dp[6, 6] = 2.0 * L21, 2.0 * L22
            return R @ dp

        K0 = np.array([[p0[w, 4], p0[w, 5]], [p0[w, 5], p0[w, 6]]])
        ev = np.linalg.eigvalsh(K0)
        if ev[0] <= 0.0:
            K0 = K0 + (1e-3 - ev[0]) * np.eye(2)
        L0 = np.linalg.cholesky(K0)
        xi0 = np.concatenate([p0[w, :4], [L0[0, 0], L0[1, 0], L0[1, 1]]])
        sol = optimize.least_squares(
            residual, xi0, jac=jac, method="lm", xtol=1e-14, ftol=1e-14, gtol=1e-14
        )
        P[w] = params(sol.x)
        cost[w] = float(quadratic_cost(P[w], G[w], g[w], c[w]))
    D, K = params_to_matrices(P)
    return D, K, cost


@dataclass
class DynamicEstimate:
    """Damping and stiffness of every sliding window (eq 36-38).

    Attributes
    ----------
    D, K : (m, 2, 2) arrays
        Per window; N m s/rad and N m/rad.
    cost : (m,) array
        Residual ``||f||^2`` of eq 38 at the optimum (N^2 m^2).
    windows : (m, 2) int array
        First and one-past-last position (in the perturbed trial order) of
        each window.
    n_samples : int
        Samples per trial in the estimation interval.
    solver : str
    D_cross, K_cross : (m, 2, 2) arrays
        The other solver's solution (cross-check).
    n_points : int
        Data points (samples x trials) of one window's fit.
    """

    D: np.ndarray
    K: np.ndarray
    cost: np.ndarray
    windows: np.ndarray
    n_samples: int
    solver: str
    D_cross: np.ndarray
    K_cross: np.ndarray
    n_points: int

    @property
    def n_windows(self) -> int:
        return int(self.D.shape[0])

    @property
    def cross_check_error(self) -> float:
        """Largest difference between the two solvers relative to the largest element."""
        scale = max(np.abs(self.K).max(), np.abs(self.D).max(), 1e-12)
        return float(
            max(np.abs(self.D - self.D_cross).max(), np.abs(self.K - self.K_cross).max()) / scale
        )


def estimate_dynamic(
    vd: VariationalDynamics,
    pi_hat: np.ndarray,
    n_samples: int,
    window_trials: int = 20,
    solver: str = "nlls",
    start: int = 0,
) -> DynamicEstimate:
    """Damping and PSD stiffness over sliding windows of perturbed trials (eq 36-38).

    Parameters
    ----------
    vd : VariationalDynamics
        Of the perturbed dynamic trials, in execution order.
    pi_hat : (3,) array
        Base inertial parameters from the static task.
    n_samples : int
        Samples in the estimation interval (T_est = 115 ms).
    window_trials : int
        Trials per window (20); fewer trials than that give one window.
    solver : {"nlls", "closed_form"}
        Which solution is reported; the other is kept as a cross-check.
    start : int
        Window sample of the onset.
    """
    per_trial = dynamic_normal_equations(vd, pi_hat, n_samples, start)
    size = min(window_trials, per_trial[0].shape[0])
    G, g, c = sliding_window_sums(per_trial, size)
    D_cf, K_cf, cost_cf = solve_psd_closed_form(G, g, c)
    D_nl, K_nl, cost_nl = solve_cholesky_nlls(G, g, c)
    starts = np.arange(G.shape[0])
    windows = np.stack([starts, starts + size], axis=1)
    n_points = size * n_samples
    if solver == "nlls":
        return DynamicEstimate(
            D_nl, K_nl, cost_nl, windows, n_samples, solver, D_cf, K_cf, n_points
        )
    if solver == "closed_form":
        return DynamicEstimate(
            D_cf, K_cf, cost_cf, windows, n_samples, solver, D_nl, K_nl, n_points
        )
    raise ValueError(f"unknown solver {solver!r}; known: nlls, closed_form")
