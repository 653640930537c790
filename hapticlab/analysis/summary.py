"""Derived results of an analysis: truth, fit criteria, endpoint ellipses, T_est sweep."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hapticlab.analysis.bootstrap import (
    DEFAULT_LEVEL,
    DEFAULT_SEED,
    ISOLATION_NOTES,
    BootstrapIntervals,
    interval_note,
    skip_reason,
)
from hapticlab.analysis.choices import DEFAULT_BOOTSTRAP_ISOLATION
from hapticlab.analysis.estimation import (
    N_DYNAMIC_PARAMS,
    estimate_dynamic,
    estimate_static,
)
from hapticlab.analysis.isolation import twin_reference
from hapticlab.analysis.metrics import information_criteria, mean_sd, nae, nrmse
from hapticlab.analysis.pipeline import AnalysisResult, samples
from hapticlab.analysis.reisolation import session_intervals
from hapticlab.model.kinematics import endpoint_impedance, inverse_kinematics
from hapticlab.model.rigid_body import inertia_matrix
from hapticlab.session import read_truth_windows


def _estimation_slice(result: AnalysisResult, task: str) -> slice:
    ta = result.static if task == "static" else result.dynamic
    T = result.config.T_est_static if task == "static" else result.config.T_est_dynamic
    lead = ta.conditioned.lead
    return slice(lead, lead + samples(T, result.session.sample_rate_hz))


def impedance_truth(result: AnalysisResult) -> tuple[np.ndarray, np.ndarray] | None:
    """True D_q, K_q per sliding window (simulation only), each (m, 2, 2).

    The truth of a window is the element-wise mean of the recorded
    ``truth/D_q`` and ``truth/K_q`` over the estimation interval of its trials
    (section 3.2). Truth not loaded with the session is read from its file,
    only over the estimation intervals.
    """
    ct = result.dynamic.conditioned
    session = result.session
    n = samples(result.config.T_est_dynamic, session.sample_rate_hz)
    by_index = {t.index: t for t in session.dynamic}
    trials = [by_index[int(i)] for i in ct.index]
    if all(t.K_q_truth is not None and t.D_q_truth is not None for t in trials):
        parts = [
            (t.K_q_truth[t.onset : t.onset + n], t.D_q_truth[t.onset : t.onset + n]) for t in trials
        ]
    elif session.path:
        parts = read_truth_windows(
            session.path, "dynamic", [(t.index, t.onset, t.onset + n) for t in trials]
        )
        if any(p is None for p in parts):
            return None
    else:
        return None
    K = np.stack([k.mean(axis=0) for k, _ in parts])
    D = np.stack([d.mean(axis=0) for _, d in parts])
    w = result.dynamic_estimate.windows
    return (
        np.stack([D[a:b].mean(axis=0) for a, b in w]),
        np.stack([K[a:b].mean(axis=0) for a, b in w]),
    )


def variational_nrmse(result: AnalysisResult) -> dict[str, np.ndarray] | None:
    """NRMSE (eq 42) of the estimated variational dynamics per perturbed trial.

    Needs unperturbed twins (simulation); keys ``x``, ``xd``, ``xdd``, ``u_ext``.
    """
    ct = result.dynamic.conditioned
    if ct.twin_window is None:
        return None
    sl = _estimation_slice(result, "dynamic")
    truth = twin_reference(ct).unperturbed[:, sl]
    est = result.dynamic.isolation.unperturbed[:, sl]
    meas = ct.window[:, sl]
    return {
        k: nrmse(getattr(truth, k) - getattr(meas, k), getattr(est, k) - getattr(meas, k))
        for k in ("x", "xd", "xdd", "u_ext")
    }


def fit_criteria(result: AnalysisResult) -> dict[str, float]:
    """RSS, AIC, BIC (eq 43-45) of the dynamic fit, mean over windows.

    The model output is the fitted ``D dq_dot + K dq`` against
    ``b = Delta tau_ext - Delta Y pi`` (eq 37-38) on the method's own
    variational dynamics; ``k`` = samples x trials of a window,
    ``p`` = 7 (D and the symmetric K).
    """
    dy = result.dynamic_estimate
    rss = dy.cost / 2.0  # eq 45 divides the two-dimensional sum by n = 2
    crit = [information_criteria(float(r), dy.n_points, N_DYNAMIC_PARAMS) for r in rss]
    return {
        "rss": float(np.mean([c.rss for c in crit])),
        "aic": float(np.mean([c.aic for c in crit])),
        "bic": float(np.mean([c.bic for c in crit])),
        "k": dy.n_points,
        "p": N_DYNAMIC_PARAMS,
    }


@dataclass
class EndpointImpedance:
    """Cartesian endpoint inertia, damping, stiffness at the mean onset posture.

    Attributes
    ----------
    x : (2,) array
        Hand position (shoulder frame, m) where the matrices are evaluated.
    q : (2,) array
        Joint angles there (rad).
    M_x, D_x, K_x : (2, 2) arrays
        kg, N s/m, N/m.
    """

    x: np.ndarray
    q: np.ndarray
    M_x: np.ndarray
    D_x: np.ndarray
    K_x: np.ndarray


def endpoint_impedance_at_onset(result: AnalysisResult) -> EndpointImpedance:
    """Endpoint ``M_x = J^-T M_q J^-1`` and likewise D_x, K_x (section 3.3.2, Figure 11)."""
    ct = result.dynamic.conditioned
    x = ct.window.x[:, ct.lead].mean(axis=0)
    arm = result.session.arm
    q = inverse_kinematics(x, arm.l1, arm.l2)
    return EndpointImpedance(
        x=x,
        q=q,
        M_x=endpoint_impedance(inertia_matrix(q, result.pi), q, arm.l1, arm.l2),
        D_x=endpoint_impedance(result.D_q, q, arm.l1, arm.l2),
        K_x=endpoint_impedance(result.K_q, q, arm.l1, arm.l2),
    )


def ellipse(matrix: np.ndarray, n_points: int = 100) -> np.ndarray:
    """Points of the ellipse ``{A u : |u| = 1}`` of the symmetric part of a 2x2 matrix, (n, 2)."""
    sym = 0.5 * (matrix + matrix.T)
    vals, vecs = np.linalg.eigh(sym)
    t = np.linspace(0.0, 2.0 * np.pi, n_points)
    circle = np.stack([np.cos(t), np.sin(t)])
    return (vecs @ np.diag(np.abs(vals)) @ circle).T


@dataclass
class IntervalSweep:
    """Estimates for several estimation intervals (Figure 12).

    Attributes
    ----------
    T_static : (a,) array, s
    pi : (a, 3) array
    T_dynamic : (b,) array, s
    D_mean, D_sd, K_mean, K_sd : (b, 2, 2) arrays (over windows)
    """

    T_static: np.ndarray
    pi: np.ndarray
    T_dynamic: np.ndarray
    D_mean: np.ndarray
    D_sd: np.ndarray
    K_mean: np.ndarray
    K_sd: np.ndarray


def t_est_sweep(
    result: AnalysisResult,
    T_static: np.ndarray | None = None,
    T_dynamic: np.ndarray | None = None,
) -> IntervalSweep:
    """Re-estimate with other estimation intervals (paper Figure 12).

    Intervals longer than the kept windows (``AnalysisConfig.keep_s``) are
    dropped. The dynamic sweep keeps the static pi of the result and uses the
    closed-form solver of eq 38 (the same optimum as the NLLS, about ten times
    faster: the sweep solves every window at every interval).
    """
    fs = result.session.sample_rate_hz
    keep_static = result.static.conditioned.n_window - result.static.conditioned.lead
    keep_dynamic = result.dynamic.conditioned.n_window - result.dynamic.conditioned.lead
    if T_static is None:
        T_static = np.arange(0.05, 0.401, 0.025)
    if T_dynamic is None:
        T_dynamic = np.arange(0.04, 0.251, 0.015)
    T_static = np.asarray([T for T in T_static if samples(T, fs) <= keep_static])
    T_dynamic = np.asarray([T for T in T_dynamic if samples(T, fs) <= keep_dynamic])
    st_vd, st_lead = result.static.variational, result.static.conditioned.lead
    pi = np.stack([estimate_static(st_vd, samples(T, fs), st_lead).pi for T in T_static])
    # the sweep uses the paper's plain estimator over [0, T]: drift fitting needs the
    # samples after the perturbation, which a short T does not have
    dy_vd, dy_lead = result.dynamic.variational, result.dynamic.conditioned.lead
    D_mean, D_sd, K_mean, K_sd = [], [], [], []
    for T in T_dynamic:
        est = estimate_dynamic(
            dy_vd, result.pi, samples(T, fs), result.config.window_trials, "closed_form", dy_lead
        )
        dm, ds = mean_sd(est.D)
        km, ks = mean_sd(est.K)
        D_mean.append(dm)
        D_sd.append(ds)
        K_mean.append(km)
        K_sd.append(ks)
    return IntervalSweep(
        T_static, pi, T_dynamic, np.array(D_mean), np.array(D_sd), np.array(K_mean), np.array(K_sd)
    )


def json_safe(obj):
    """Copy of a JSON-like tree with numpy values as Python ones and non-finite floats as None."""
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_safe(obj.tolist())
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, float | np.floating):
        return float(obj) if np.isfinite(obj) else None
    return obj


def _list(a) -> list:
    return np.asarray(a, dtype=float).tolist()


def bootstrap_summary(boot: BootstrapIntervals) -> dict:
    """The ``*_ci`` keys and the ``bootstrap`` block of :func:`result_summary`.

    ``pi_ci`` (3 x [lower, upper], kg m^2), ``D_ci`` (2 x 2 x [lower, upper],
    N m s/rad), ``K_ci`` (N m/rad); ``bootstrap``: ``n_boot``, ``level``,
    ``seed``, ``isolation`` (``rerun`` or ``fixed``), ``method`` (one line),
    the bootstrap standard errors ``pi_se``, ``D_q_se``, ``K_q_se``, the
    resampled trial counts and, for ``rerun``, ``n_failed`` (replicates left
    out) and ``replicate_warnings`` (code -> replicates whose isolation raised it);
    ``D_q_bias``, ``K_q_bias``: the isolation's bias term added at both ends of
    ``D_ci``, ``K_ci`` (jfit's isolation spread), or null.
    """
    return {
        "pi_ci": _list(boot.pi_ci),
        "D_ci": _list(boot.D_ci),
        "K_ci": _list(boot.K_ci),
        "bootstrap": {
            "n_boot": boot.n_boot,
            "level": boot.level,
            "seed": boot.seed,
            "isolation": boot.isolation,
            "method": "percentile bootstrap over trials (static task: multinomial weights on "
            "the per-trial normal equations; dynamic task: "
            + (
                "perturbed trials resampled within their direction and unperturbed trials "
                "resampled, the isolation re-run on every resample; "
                if boot.isolation == "rerun"
                else "multinomial weights on the per-trial normal equations; "
            )
            + f"each replicate's own pi in eq 37), {ISOLATION_NOTES[boot.isolation]}",
            "pi_se": _list(boot.pi_se),
            "D_q_se": _list(boot.D_se),
            "K_q_se": _list(boot.K_se),
            "n_static_trials": boot.n_static_trials,
            "n_dynamic_trials": boot.n_dynamic_trials,
            "n_unperturbed_trials": boot.n_unperturbed_trials,
            "n_failed": boot.n_failed,
            "replicate_warnings": dict(boot.replicate_warnings),
            "D_q_bias": None if boot.D_bias is None else _list(boot.D_bias),
            "K_q_bias": None if boot.K_bias is None else _list(boot.K_bias),
        },
    }


def bootstrap_note(summary: dict) -> str | None:
    """One line saying what the ``*_ci`` intervals of a summary are, or why there are none.

    None if no bootstrap was asked for.
    """
    b = summary.get("bootstrap")
    if b is None:
        return None
    if "skipped" in b:
        return f"no bootstrap intervals: {b['skipped']}"
    bias = b.get("D_q_bias") is not None or b.get("K_q_bias") is not None
    return interval_note(b["level"], b["n_boot"], b["seed"], b.get("isolation", "fixed"), bias)


def result_summary(
    result: AnalysisResult,
    *,
    n_boot: int = 0,
    ci_level: float = DEFAULT_LEVEL,
    boot_seed: int = DEFAULT_SEED,
    bootstrap: BootstrapIntervals | None = None,
    boot_isolation: str = DEFAULT_BOOTSTRAP_ISOLATION,
) -> dict:
    """JSON-ready summary of one analysis.

    Keys: ``pi`` (3), ``D_q``, ``K_q`` (2x2 means over windows), ``D_q_sd``,
    ``K_q_sd``, ``cutoff_hz`` (2; NaN -> null for methods without cut-off),
    ``n_windows``; and ``pi_se``, ``method``, ``solver``, settings, ``fit``;
    with truth in the file also ``truth`` and ``nae`` (NAE in %, mean and SD
    over windows; ``D_q``, ``K_q`` and their NAE null when the file holds
    only the true pi, as a simulated rig's session does), with twins ``nrmse``
    (%, mean and SD over trials); ``warnings`` (list of ``{code, message}``,
    :attr:`~hapticlab.analysis.pipeline.AnalysisResult.warnings`); with a
    bootstrap ``pi_ci``, ``D_ci``, ``K_ci`` and ``bootstrap`` (see
    :func:`bootstrap_summary`).

    Parameters
    ----------
    result : AnalysisResult
    n_boot : int
        Bootstrap replicates (:func:`hapticlab.analysis.reisolation.session_intervals`);
        0 (the default, as the summary is also a building block of studies)
        leaves the intervals out.
    ci_level : float
        Confidence level of the percentile intervals.
    boot_seed : int
        Seed of the replicates.
    bootstrap : BootstrapIntervals, optional
        Intervals already computed for this result; overrides the three above.
    boot_isolation : {"rerun", "fixed"}
        The isolation in the replicates (:data:`~hapticlab.analysis.choices.BOOTSTRAP_ISOLATIONS`).

    With ``n_boot`` > 0 but too few trials for a bootstrap, ``bootstrap`` is
    ``{"n_boot": 0, "skipped": reason}`` and the ``*_ci`` keys are missing.
    """
    if bootstrap is None and n_boot:
        bootstrap = session_intervals(result, n_boot, ci_level, boot_seed, boot_isolation)
    dy = result.dynamic_estimate
    cut = [None if not np.isfinite(c) else float(c) for c in result.cutoff_hz]
    out: dict = {
        "session": result.session.path,
        "participant": result.session.participant_id,
        "method": result.config.method,
        "external_force": result.config.external_force,
        "solver": dy.solver,
        "pi": _list(result.pi),
        "pi_se": _list(result.static_estimate.pi_se),
        "D_q": _list(result.D_q),
        "K_q": _list(result.K_q),
        "D_q_sd": _list(result.D_q_sd),
        "K_q_sd": _list(result.K_q_sd),
        "cutoff_hz": cut,
        "isolation": json_safe(result.dynamic.isolation.details),
        "n_windows": dy.n_windows,
        "window_trials": int(dy.windows[0, 1] - dy.windows[0, 0]),
        "n_static_trials": result.static.conditioned.n_perturbed,
        "n_dynamic_perturbed": result.dynamic.conditioned.n_perturbed,
        "T_est_static_s": result.config.T_est_static,
        "T_est_dynamic_s": result.config.T_est_dynamic,
        "solver_cross_check": dy.cross_check_error,
        "fit": fit_criteria(result),
        "warnings": [w.as_dict() for w in result.warnings],
    }
    if bootstrap is not None:
        out.update(bootstrap_summary(bootstrap))
    elif n_boot and skip_reason(result) is not None:
        out["bootstrap"] = {"n_boot": 0, "skipped": skip_reason(result)}
    truth = impedance_truth(result)
    pi_true = result.session.pi_truth
    if pi_true is not None:
        # a simulated rig's session holds the arm's pi (/truth) but not always D, K along
        # the trials; then the truth and NAE of D, K are null
        out["truth"] = {"pi": _list(pi_true), "D_q": None, "K_q": None}
        out["nae"] = {"pi": _list(nae(pi_true, result.pi) * 100)}
        out["nae"].update({k: None for k in ("D_q", "D_q_sd", "K_q", "K_q_sd")})
    if pi_true is not None and truth is not None:
        D_true, K_true = truth
        nae_D = nae(D_true, dy.D) * 100
        nae_K = nae(K_true, dy.K) * 100
        out["truth"].update({"D_q": _list(D_true.mean(axis=0)), "K_q": _list(K_true.mean(axis=0))})
        out["nae"].update(
            {
                "D_q": _list(nae_D.mean(axis=0)),
                "D_q_sd": _list(mean_sd(nae_D)[1]),
                "K_q": _list(nae_K.mean(axis=0)),
                "K_q_sd": _list(mean_sd(nae_K)[1]),
            }
        )
    errors = variational_nrmse(result)
    if errors is not None:
        out["nrmse"] = {
            k: [float(v.mean() * 100), float(mean_sd(v)[1] * 100)] for k, v in errors.items()
        }
    return out
