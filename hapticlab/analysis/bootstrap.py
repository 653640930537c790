"""Confidence intervals of pi-hat, D-hat, K-hat by a nonparametric bootstrap over trials.

What is resampled
    Trials, the independent units of a session. Each replicate draws
    multinomial counts (resampling with replacement) over the perturbed static
    trials and, independently, over the perturbed dynamic trials, and uses the
    counts as weights on the per-trial normal equations:

    - pi: the least squares of eq 30-35 (with the per-trial drift removal the
      pipeline uses, :func:`hapticlab.analysis.estimation.remove_drift`) over
      the weighted static trials; the replicate's pi is the first three
      elements of its zeta.
    - D, K: every sliding window's normal equations of eq 38 become the
      weighted sums of its trials' normal equations (a trial keeps its place
      in the execution order; its count weights it in every window that holds
      it). ``b = Delta tau - Delta Y pi`` (eq 37) depends on pi, so each
      replicate uses its *own* pi: the per-trial products ``A^T A``,
      ``A^T Delta tau``, ``A^T Delta Y``, ``Delta tau^T Delta tau``,
      ``Delta Y^T Delta tau``, ``Delta Y^T Delta Y`` are computed once, and a
      replicate's window normal equations are linear combinations of them.
      The windows are solved by the closed-form global optimum over D and
      positive semi-definite K (:func:`solve_psd_batch`, which gives the same
      solution as :func:`hapticlab.analysis.estimation.solve_psd_closed_form`,
      vectorised over windows; both equal the paper's NLLS solution, which
      :class:`hapticlab.analysis.estimation.DynamicEstimate` cross-checks).
      The replicate's statistic is the mean over windows, as the reported
      ``D_q`` and ``K_q``.

What is held fixed
    The isolation of the unperturbed movement (FJI cut-offs from the ESDs
    averaged over all trials, the GOM mean, ...) and the signal conditioning:
    the bootstrap is conditional on them, which makes 1000 replicates cost a
    small fraction of the analysis. The static task's reference (the state at
    onset) is per trial, so nothing is held fixed there.
    :mod:`hapticlab.analysis.reisolation` re-runs the isolation in every
    replicate instead (the command line's default), at one isolation per
    replicate; its static task is this module's.

What the interval means
    Percentile intervals (default 95 %) of the replicates: sampling variation
    of the estimate over trials with this isolation. They contain neither the
    isolation's variation with the trials nor its bias (for instance FJI's
    stiffness bias), so they cover the truth at the nominal rate only where
    the isolation is exact and the estimator unbiased (docs/robustness.md,
    "Coverage of the intervals").

Units: pi in kg m^2, D in N m s/rad, K in N m/rad.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hapticlab.analysis.choices import DEFAULT_LEVEL, DEFAULT_N_BOOT, DEFAULT_SEED
from hapticlab.analysis.estimation import (
    N_STATIC_PARAMS,
    VariationalDynamics,
    dynamic_observation_matrix,
    normal_equations,
    params_to_matrices,
    quadratic_cost,
    remove_drift,
    static_observation_matrix,
)
from hapticlab.analysis.pipeline import AnalysisResult, samples
from hapticlab.model.kinematics import endpoint_impedance
from hapticlab.model.rigid_body import inertia_matrix

MIN_TRIALS = 10
"""Fewest perturbed trials per task for intervals: n trials have only C(2n-1, n)
distinct resamples, and resamples of a few distinct trials leave parts of zeta
unidentified (2 trials: 3 resamples, 2 of them a single trial)."""
_CHUNK = 250
"""Replicates per vectorised block (bounds memory: about 30 MB per block for 60 trials)."""


# ----------------------------------------------------------------------------- per-trial terms


def static_trial_equations(
    vd: VariationalDynamics, n_samples: int, start: int = 0, drift_order: int | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Per-trial normal equations of eq 35, as :func:`estimate_static` forms them.

    Parameters
    ----------
    vd : VariationalDynamics
        Of all perturbed static trials.
    n_samples, start, drift_order
        As :func:`hapticlab.analysis.estimation.estimate_static`.

    Returns
    -------
    G : (n, 11, 11) array
        ``X^T X`` of every trial (eq 32, 34) after the drift removal.
    g : (n, 11) array
        ``X^T Delta tau`` of every trial (eq 33).
    """
    vd = vd.interval(start, n_samples)
    A = static_observation_matrix(vd)
    b = vd.dtau
    if drift_order is not None:
        A, b = remove_drift(A, b, drift_order)
    G, g, _ = normal_equations(A, b)
    return G, g


@dataclass
class DynamicTrialProducts:
    """Per-trial products from which eq 38's normal equations follow for any pi.

    With ``A`` the rows of ``D Delta q_dot + K Delta q`` (eq 38) and
    ``b = Delta tau - Delta Y pi`` (eq 37), summed over samples and axes:
    ``A^T A = G``, ``A^T b = h - H pi``,
    ``b^T b = e - 2 pi . f + pi^T F pi``.

    Attributes
    ----------
    G : (n, 7, 7) array
        ``A^T A``.
    h : (n, 7) array
        ``A^T Delta tau``.
    H : (n, 7, 3) array
        ``A^T Delta Y``.
    e : (n,) array
        ``Delta tau^T Delta tau``.
    f : (n, 3) array
        ``Delta Y^T Delta tau``.
    F : (n, 3, 3) array
        ``Delta Y^T Delta Y``.
    """

    G: np.ndarray
    h: np.ndarray
    H: np.ndarray
    e: np.ndarray
    f: np.ndarray
    F: np.ndarray

    @property
    def n_trials(self) -> int:
        return int(self.G.shape[0])

    def normal_equations(self, pi: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per-trial ``A^T A``, ``A^T b``, ``b^T b`` for the base parameters ``pi`` (3,)."""
        pi = np.asarray(pi, dtype=float)
        g = self.h - self.H @ pi
        c = self.e - 2.0 * self.f @ pi + np.einsum("i,nij,j->n", pi, self.F, pi)
        return self.G, g, c


def dynamic_trial_products(
    vd: VariationalDynamics, n_samples: int, start: int = 0
) -> DynamicTrialProducts:
    """Per-trial products of the dynamic task over the estimation interval.

    Parameters
    ----------
    vd : VariationalDynamics
        Of the perturbed dynamic trials, in execution order.
    n_samples, start
        As :func:`hapticlab.analysis.estimation.dynamic_normal_equations`.
    """
    vd = vd.interval(start, n_samples)
    X = np.concatenate([dynamic_observation_matrix(vd), vd.dY], axis=-1)  # (n, W, 2, 10)
    XX, Xb, bb = normal_equations(X, vd.dtau)
    return DynamicTrialProducts(
        G=XX[:, :7, :7], h=Xb[:, :7], H=XX[:, :7, 7:], e=bb, f=Xb[:, 7:], F=XX[:, 7:, 7:]
    )


# ----------------------------------------------------------------------------- solvers


def solve_psd_batch(
    G: np.ndarray, g: np.ndarray, c: np.ndarray, n_angles: int = 360
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Global optimum of eq 38 over D and PSD K, vectorised over all windows.

    The same algorithm and result as
    :func:`hapticlab.analysis.estimation.solve_psd_closed_form`, whose
    rank-one branch (unconstrained K indefinite: ``K = lambda u u^T``,
    ``lambda >= 0``, angle of ``u`` on a grid refined twice) loops over
    windows at about 6 ms each; here the branch runs on all indefinite windows
    at once. Both equal the paper's NLLS solution of eq 38 (the pipeline's
    cross-check). A bootstrap of 1000 replicates of 41 windows meets a few
    hundred indefinite windows even when the point estimate has none.

    Parameters
    ----------
    G, g, c : (m, 7, 7), (m, 7), (m,) arrays
        Normal equations of ``m`` windows.
    n_angles : int
        Grid points of the angle search.

    Returns
    -------
    D, K : (m, 2, 2) arrays
        N m s/rad and N m/rad.
    cost : (m,) array
        ``||A p - b||^2`` at the optimum, N^2 m^2.
    """
    p = np.linalg.solve(G, g[..., None])[..., 0]
    cost = c - np.einsum("mi,mi->m", p, g)  # = quadratic_cost(p, G, g, c) where G p = g
    _, K = params_to_matrices(p)
    bad = np.nonzero(np.linalg.eigvalsh(K)[:, 0] < 0.0)[0]
    if bad.size:
        p[bad], cost[bad] = _rank_one_batch(G[bad], g[bad], c[bad], n_angles)
    D, K = params_to_matrices(p)
    return D, K, cost


def _rank_one_batch(
    G: np.ndarray, g: np.ndarray, c: np.ndarray, n_angles: int
) -> tuple[np.ndarray, np.ndarray]:
    """Best ``(D, K = lambda u u^T, lambda >= 0)`` of every window, (m, 7) and (m,).

    For ``u = [cos t, sin t]`` and ``w = [cos^2 t, cos t sin t, sin^2 t]``
    (``K = lambda w`` in ``[K11, K12, K22]``), eliminating D from the normal
    equations leaves ``lambda = s.w / (w^T S w)`` with the Schur complement
    ``S = G_kk - G_kd G_dd^-1 G_dk`` and ``s = g_k - G_kd G_dd^-1 g_d``; the
    cost is ``||A p - b||^2`` of D alone minus ``max(s.w, 0)^2 / (w^T S w)``
    (lambda clipped to 0: K = 0). The angle grid and its two refinements are
    those of :func:`hapticlab.analysis.estimation._rank_one_optimum`.
    """
    m = G.shape[0]
    Gdd, Gdk, Gkk = G[:, :4, :4], G[:, :4, 4:], G[:, 4:, 4:]
    sol = np.linalg.solve(Gdd, np.concatenate([g[:, :4, None], Gdk], axis=-1))
    a, Bm = sol[..., 0], sol[..., 1:]  # G_dd^-1 g_d (m, 4), G_dd^-1 G_dk (m, 4, 3)
    S = Gkk - np.einsum("mpk,mpl->mkl", Gdk, Bm)
    s = g[:, 4:] - np.einsum("mpk,mp->mk", Gdk, a)
    rows = np.arange(m)

    def weights(theta: np.ndarray) -> np.ndarray:
        cs, sn = np.cos(theta), np.sin(theta)
        return np.stack([cs * cs, cs * sn, sn * sn], axis=-1)  # (m, t, 3)

    def gain(theta: np.ndarray) -> np.ndarray:
        """Cost reduction over D alone of the best lambda >= 0 at each angle."""
        w = weights(theta)
        sw = np.maximum(np.einsum("mtk,mk->mt", w, s), 0.0)
        return sw * sw / np.einsum("mtk,mkl,mtl->mt", w, S, w)

    theta = np.broadcast_to(np.linspace(0.0, np.pi, n_angles, endpoint=False), (m, n_angles))
    reduction = gain(theta)
    for _ in range(2):
        best = np.argmax(reduction, axis=1)
        step = theta[:, 1] - theta[:, 0]
        centre = theta[rows, best]
        theta = np.linspace(centre - step, centre + step, n_angles, axis=1)
        reduction = gain(theta)
    w = weights(theta[rows, np.argmax(reduction, axis=1)])  # (m, 3)
    lam = np.maximum(np.einsum("mk,mk->m", w, s), 0.0) / np.einsum("mk,mkl,ml->m", w, S, w)
    p = np.concatenate(
        [a - np.einsum("mpk,mk->mp", Bm, w) * lam[:, None], w * lam[:, None]], axis=1
    )
    return p, quadratic_cost(p, G, g, c)


# ----------------------------------------------------------------------------- bootstrap


@dataclass
class BootstrapIntervals:
    """Percentile bootstrap intervals over trials (see the module docstring).

    Attributes
    ----------
    pi_ci : (3, 2) array
        Lower and upper bound of each base inertial parameter, kg m^2.
    D_ci, K_ci : (2, 2, 2) arrays
        ``[i, j, 0]`` lower and ``[i, j, 1]`` upper bound of D_ij (N m s/rad)
        and K_ij (N m/rad), means over the sliding windows.
    pi_boot : (n_boot, 3) array
        Replicates of pi.
    D_boot, K_boot : (n_boot, 2, 2) arrays
        Replicates of the means over windows of D and K.
    pi_hat : (3,) array
        pi of the unit weights (every trial once): the point estimate.
    D_hat, K_hat : (2, 2) arrays
        Means over windows at unit weights and ``pi_hat`` (closed-form
        solver; equal to the pipeline's D_q, K_q within the solver
        cross-check).
    n_boot : int
    level : float
        Confidence level, e.g. 0.95.
    seed : int
    n_static_trials, n_dynamic_trials : int
        Perturbed trials resampled in each task.
    window_trials : int
        Trials per sliding window.
    isolation : str
        ``fixed`` (this module: the isolation held fixed) or ``rerun`` (the
        isolation re-run in every replicate, :mod:`hapticlab.analysis.reisolation`).
    n_failed : int
        Replicates left out because their re-isolation or estimation failed
        (``rerun`` only; ``n_boot`` counts the others).
    replicate_warnings : dict
        ``rerun``: code -> replicates whose isolation raised that warning
        (a fallback taken in some resamples).
    n_unperturbed_trials : int
        ``rerun``: unperturbed dynamic trials resampled (0 for ``fixed``).
    D_bias, K_bias : (2, 2) arrays or None
        ``rerun``: the isolation's bias term, subtracted from the lower and
        added to the upper bound of ``D_ci``, ``K_ci`` (the percentile
        interval of the replicates is ``D_ci -/+ D_bias``); the isolation's
        ``details["isolation_spread_D"]`` and ``["isolation_spread_K"]`` where
        the method gives them (jfit: :func:`hapticlab.analysis.joint_fit.isolate_jfit`),
        else None (the intervals are the replicates' alone).
    """

    pi_ci: np.ndarray
    D_ci: np.ndarray
    K_ci: np.ndarray
    pi_boot: np.ndarray
    D_boot: np.ndarray
    K_boot: np.ndarray
    pi_hat: np.ndarray
    D_hat: np.ndarray
    K_hat: np.ndarray
    n_boot: int
    level: float
    seed: int
    n_static_trials: int
    n_dynamic_trials: int
    window_trials: int
    isolation: str = "fixed"
    n_failed: int = 0
    replicate_warnings: dict = field(default_factory=dict)
    n_unperturbed_trials: int = 0
    D_bias: np.ndarray | None = None
    K_bias: np.ndarray | None = None

    @classmethod
    def from_replicates(
        cls, pi_boot: np.ndarray, D_boot: np.ndarray, K_boot: np.ndarray, level: float, **rest
    ) -> BootstrapIntervals:
        """The intervals of the replicates at ``level`` (percentile); ``rest``: the other fields.

        A ``D_bias`` / ``K_bias`` in ``rest`` widens the intervals by that much at each end.
        """
        D_ci = widened(percentile_interval(D_boot, level), rest.get("D_bias"))
        K_ci = widened(percentile_interval(K_boot, level), rest.get("K_bias"))
        return cls(
            pi_ci=percentile_interval(pi_boot, level),
            D_ci=D_ci,
            K_ci=K_ci,
            pi_boot=pi_boot,
            D_boot=D_boot,
            K_boot=K_boot,
            level=float(level),
            **rest,
        )

    @property
    def pi_se(self) -> np.ndarray:
        """Bootstrap standard error of pi (SD of the replicates), kg m^2."""
        return self.pi_boot.std(axis=0, ddof=1)

    @property
    def D_se(self) -> np.ndarray:
        """Bootstrap standard error of the mean D over windows, N m s/rad."""
        return self.D_boot.std(axis=0, ddof=1)

    @property
    def K_se(self) -> np.ndarray:
        """Bootstrap standard error of the mean K over windows, N m/rad."""
        return self.K_boot.std(axis=0, ddof=1)

    def description(self) -> str:
        """One line saying what the interval is."""
        bias = self.D_bias is not None or self.K_bias is not None
        return interval_note(self.level, self.n_boot, self.seed, self.isolation, bias)


ISOLATION_NOTES = {
    "fixed": "isolation held fixed",
    "rerun": "isolation re-run in every replicate",
}
"""How each :data:`~hapticlab.analysis.choices.BOOTSTRAP_ISOLATIONS` is named under a table."""


def interval_note(
    level: float, n_boot: int, seed: int, isolation: str = "fixed", bias: bool = False
) -> str:
    """One line saying what the bootstrap intervals are (under a table of estimates)."""
    return (
        f"[lower, upper]: {level * 100:g} % percentile bootstrap over trials, "
        f"{n_boot} replicates (seed {seed}), {ISOLATION_NOTES[isolation]}"
        + (", D and K widened by the isolation's spread" if bias else "")
    )


def widened(ci: np.ndarray, bias: np.ndarray | None) -> np.ndarray:
    """``ci`` (..., 2) with ``bias`` (...) subtracted from the lower, added to the upper bound."""
    if bias is None:
        return ci
    b = np.abs(np.asarray(bias, dtype=float))
    return np.stack([ci[..., 0] - b, ci[..., 1] + b], axis=-1)


def percentile_interval(replicates: np.ndarray, level: float) -> np.ndarray:
    """Percentile interval over the first axis; bounds on a new last axis of length 2."""
    alpha = 1.0 - level
    q = np.quantile(replicates, [alpha / 2.0, 1.0 - alpha / 2.0], axis=0)
    return np.moveaxis(q, 0, -1)


def multinomial_counts(rng: np.random.Generator, n: int, n_boot: int) -> np.ndarray:
    """Counts of each of ``n`` trials in ``n_boot`` resamples of size ``n``, (n_boot, n)."""
    return rng.multinomial(n, np.full(n, 1.0 / n), size=n_boot)


def window_membership(n_trials: int, window_trials: int) -> np.ndarray:
    """(m, n) 0/1 matrix: trial ``i`` is in sliding window ``j`` (as ``sliding_window_sums``)."""
    size = min(window_trials, n_trials)
    m = n_trials - size + 1
    i = np.arange(n_trials)
    j = np.arange(m)[:, None]
    return ((i >= j) & (i < j + size)).astype(float)


def _dynamic_counts(
    rng: np.random.Generator, membership: np.ndarray, n_boot: int, max_redraws: int = 100
) -> np.ndarray:
    """Multinomial counts over the dynamic trials, redrawn while a window is empty.

    A window whose trials were all left out has no normal equations; such a
    replicate is redrawn (the bootstrap is then conditional on every window
    holding a trial; with windows of 20 of 60 trials that happens about once
    in 10^10 replicates).
    """
    n = membership.shape[1]
    counts = multinomial_counts(rng, n, n_boot)
    for _ in range(max_redraws):
        empty = np.nonzero((counts @ membership.T == 0).any(axis=1))[0]
        if empty.size == 0:
            return counts
        counts[empty] = multinomial_counts(rng, n, empty.size)
    raise ValueError("bootstrap replicates keep leaving a window without trials")


def static_solutions(G: np.ndarray, g: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """zeta of eq 35 for every row of trial weights, (B, 11)."""
    p = N_STATIC_PARAMS
    Gw = (weights @ G.reshape(G.shape[0], p * p)).reshape(-1, p, p)
    gw = weights @ g
    return np.linalg.solve(Gw, gw[..., None])[..., 0]


def _dynamic_means(
    products: DynamicTrialProducts,
    membership: np.ndarray,
    weights: np.ndarray,
    pi: np.ndarray,
    n_angles: int = 360,
) -> tuple[np.ndarray, np.ndarray]:
    """Means over windows of D and K for rows of trial weights and their pi, (B, 2, 2) each.

    ``membership`` (m, n) from :func:`window_membership`, ``weights`` (B, n),
    ``pi`` (B, 3). A window's normal equations are the weighted sums of its
    trials' (eq 37-38 with the replicate's pi).
    """
    n = products.n_trials
    B = weights.shape[0]
    m = membership.shape[0]
    parts = (products.G, products.h, products.H, products.e[:, None], products.f, products.F)
    flat = np.concatenate([a.reshape(n, -1) for a in parts], axis=1)  # (n, 90)
    # weighted sums over every window (as sliding_window_sums), one matmul for all terms
    window_weights = (weights[:, None, :] * membership[None]).reshape(B * m, n)
    sums = (window_weights @ flat).reshape(B, m, flat.shape[1])
    sizes = [int(np.prod(a.shape[1:])) for a in parts]
    G, h, H, e, f, F = (
        x.reshape((B, m) + a.shape[1:])
        for x, a in zip(np.split(sums, np.cumsum(sizes)[:-1], axis=2), parts, strict=True)
    )
    pi_col = pi[:, None, :, None]  # (B, 1, 3, 1)
    g = h - (H @ pi_col)[..., 0]
    c = e[..., 0] + (((F @ pi_col)[..., 0] - 2.0 * f) @ pi[:, :, None])[..., 0]
    D, K, _ = solve_psd_batch(G.reshape(B * m, 7, 7), g.reshape(B * m, 7), c.reshape(-1), n_angles)
    return D.reshape(B, m, 2, 2).mean(axis=1), K.reshape(B, m, 2, 2).mean(axis=1)


def bootstrap_trials(
    static_equations: tuple[np.ndarray, np.ndarray],
    dynamic_products: DynamicTrialProducts,
    window_trials: int,
    n_boot: int = DEFAULT_N_BOOT,
    level: float = DEFAULT_LEVEL,
    seed: int = DEFAULT_SEED,
    propagate_pi: bool = True,
) -> BootstrapIntervals:
    """Bootstrap over trials of pi (eq 35) and the window means of D, K (eq 37-38).

    Parameters
    ----------
    static_equations : (G (n_s, 11, 11), g (n_s, 11))
        Per-trial normal equations of the static task
        (:func:`static_trial_equations`).
    dynamic_products : DynamicTrialProducts
        Per-trial products of the perturbed dynamic trials in execution order
        (:func:`dynamic_trial_products`).
    window_trials : int
        Trials per sliding window (fewer trials than that give one window).
    n_boot : int
        Replicates, at least 2.
    level : float
        Confidence level in (0, 1).
    seed : int
        Seed of :func:`numpy.random.default_rng`; the static counts are drawn
        first, then the dynamic counts.
    propagate_pi : bool
        True (default): each replicate's D, K use its own pi in eq 37, so the
        uncertainty of pi reaches D and K. False holds pi at the point
        estimate in the dynamic task (to measure what pi contributes; the
        intervals of D and K are then too narrow).

    Returns
    -------
    BootstrapIntervals
    """
    if n_boot < 2:
        raise ValueError(f"n_boot must be at least 2, got {n_boot}")
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must be in (0, 1), got {level}")
    G_s, g_s = static_equations
    n_s, n_d = G_s.shape[0], dynamic_products.n_trials
    membership = window_membership(n_d, window_trials)
    rng = np.random.default_rng(seed)
    static_w = multinomial_counts(rng, n_s, n_boot).astype(float)
    dynamic_w = _dynamic_counts(rng, membership, n_boot).astype(float)

    pi_hat = static_solutions(G_s, g_s, np.ones((1, n_s)))[0, :3]
    D_hat, K_hat = _dynamic_means(dynamic_products, membership, np.ones((1, n_d)), pi_hat[None])
    pi_boot = np.empty((n_boot, 3))
    D_boot = np.empty((n_boot, 2, 2))
    K_boot = np.empty((n_boot, 2, 2))
    try:
        for a in range(0, n_boot, _CHUNK):  # blocks of replicates, each fully vectorised
            s = slice(a, min(a + _CHUNK, n_boot))
            pi_boot[s] = static_solutions(G_s, g_s, static_w[s])[:, :3]
            pi_dyn = pi_boot[s] if propagate_pi else np.broadcast_to(pi_hat, pi_boot[s].shape)
            D_boot[s], K_boot[s] = _dynamic_means(
                dynamic_products, membership, dynamic_w[s], pi_dyn
            )
    except np.linalg.LinAlgError as exc:
        raise ValueError(
            f"a bootstrap replicate has singular normal equations ({exc}): too few or too "
            "similar trials for a bootstrap"
        ) from exc
    return BootstrapIntervals.from_replicates(
        pi_boot,
        D_boot,
        K_boot,
        level,
        pi_hat=pi_hat,
        D_hat=D_hat[0],
        K_hat=K_hat[0],
        n_boot=int(n_boot),
        seed=int(seed),
        n_static_trials=int(n_s),
        n_dynamic_trials=int(n_d),
        window_trials=int(min(window_trials, n_d)),
    )


def result_trial_terms(
    result: AnalysisResult,
) -> tuple[tuple[np.ndarray, np.ndarray], DynamicTrialProducts]:
    """Per-trial terms of both tasks of an analysis, with the pipeline's intervals and drift.

    The static interval and drift order follow
    :func:`hapticlab.analysis.pipeline.static_estimate`; the dynamic interval
    ``T_est_dynamic`` from the onset.
    """
    cfg = result.config
    fs = result.session.sample_rate_hz
    st_vd = result.static.variational
    if cfg.static_drift_order is None:
        static = static_trial_equations(
            st_vd, samples(cfg.T_est_static, fs), result.static.conditioned.lead
        )
    else:
        n = result.static.conditioned.lead + samples(
            cfg.T_est_static + cfg.static_drift_after_s, fs
        )
        static = static_trial_equations(st_vd, n, 0, cfg.static_drift_order)
    dynamic = dynamic_trial_products(
        result.dynamic.variational,
        samples(cfg.T_est_dynamic, fs),
        result.dynamic.conditioned.lead,
    )
    return static, dynamic


def bootstrap_result(
    result: AnalysisResult,
    n_boot: int = DEFAULT_N_BOOT,
    level: float = DEFAULT_LEVEL,
    seed: int = DEFAULT_SEED,
) -> BootstrapIntervals | None:
    """Bootstrap intervals of an analysis (conditional on its isolation).

    None if ``n_boot`` is 0 or a task has fewer than :data:`MIN_TRIALS`
    perturbed trials (:func:`skip_reason`).

    Parameters
    ----------
    result : AnalysisResult
    n_boot : int
        Replicates; 0 turns the bootstrap off.
    level : float
        Confidence level in (0, 1) (0.95: the 2.5 % and 97.5 % percentiles).
    seed : int
    """
    if n_boot == 0 or skip_reason(result) is not None:
        return None
    static, dynamic = result_trial_terms(result)
    return bootstrap_trials(
        static, dynamic, result.config.window_trials, n_boot=n_boot, level=level, seed=seed
    )


def skip_reason(result: AnalysisResult, min_trials: int = MIN_TRIALS) -> str | None:
    """Why an analysis gets no bootstrap intervals (too few trials), or None."""
    n_s = result.static.conditioned.n_perturbed
    n_d = result.dynamic.conditioned.n_perturbed
    if min(n_s, n_d) >= min_trials:
        return None
    return (
        f"{n_s} static and {n_d} perturbed dynamic trials; the bootstrap needs at least "
        f"{min_trials} in each task"
    )


@dataclass
class EndpointReplicates:
    """Cartesian endpoint matrices of every replicate at one posture (section 3.3.2).

    Attributes
    ----------
    M_x, D_x, K_x : (n_boot, 2, 2) arrays
        kg, N s/m, N/m.
    """

    M_x: np.ndarray
    D_x: np.ndarray
    K_x: np.ndarray


def endpoint_replicates(
    boot: BootstrapIntervals, q: np.ndarray, l1: float, l2: float
) -> EndpointReplicates:
    """``J^-T M_q(pi_b) J^-1`` and likewise D_x, K_x for every replicate at joint angles q.

    Parameters
    ----------
    boot : BootstrapIntervals
    q : (2,) array
        Joint angles (rad) of the posture, e.g. the mean onset posture.
    l1, l2 : float
        Segment lengths, m.
    """
    q = np.asarray(q, dtype=float)
    M = inertia_matrix(np.broadcast_to(q, (boot.n_boot, 2)), boot.pi_boot.T)
    return EndpointReplicates(
        M_x=endpoint_impedance(M, q, l1, l2),
        D_x=endpoint_impedance(boot.D_boot, q, l1, l2),
        K_x=endpoint_impedance(boot.K_boot, q, l1, l2),
    )
