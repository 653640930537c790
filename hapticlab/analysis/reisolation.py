"""Bootstrap intervals with the isolation re-run in every replicate (issue 16 item 4).

The fixed-isolation bootstrap (:mod:`hapticlab.analysis.bootstrap`) holds the
isolation of the unperturbed movement fixed, so its intervals leave out the
isolation's error, which on the independent test bed is the larger part
(docs/robustness.md, "Coverage of the intervals"). Here every replicate is the dynamic task of
a *resampled session* analysed again with the session's isolation method:

1. static task: multinomial counts over the perturbed static trials weight
   their per-trial normal equations (eq 35, the drift removal of the
   pipeline), as in the fixed bootstrap; the replicate's pi is its own;
2. dynamic task: perturbed trials are drawn with replacement within their
   perturbation direction (:func:`direction_strata`: the design's balance,
   which GOM's mean relies on, is kept), unperturbed trials (the ESDs of eq
   24, rFJI's mean jerk, the null trials of aFJI and mFJI) independently; the
   replicate's conditioned task holds the drawn trials in execution order (a
   trial drawn twice appears twice, side by side), its session view the same
   raw records (:func:`resample_task`, :func:`resample_session`);
3. the registered isolation method runs on it through the strategy interface
   (its function from :data:`~hapticlab.analysis.choices.ISOLATION_METHODS`,
   checked once by :func:`hapticlab.analysis.isolation.check_context`, with the
   pipeline's :class:`~hapticlab.analysis.isolation.IsolationContext`): FJI's cut-offs
   come from the replicate's ESDs, GOM's mean from its trials, mFJI iterates
   its model correction with the replicate's pi and estimates. A method
   registered later gets the same treatment without code here;
4. D, K (eq 36-38) over the sliding windows of the resampled trials, solved
   by the closed-form PSD optimum vectorised over windows
   (:func:`hapticlab.analysis.bootstrap.solve_psd_batch`, the same solution
   as the pipeline's NLLS); the statistic is the mean over windows, and its
   deviation from the estimate is scaled by :func:`stratum_scale` (the
   within-direction resampling's smaller spread to the plain bootstrap's).

What stays fixed: the signal conditioning (per trial, so resampling trials
resamples it) and the trigger level and axis inferred from all trials. What
the intervals cannot hold: a bias of the isolation that every resample
shares (FJI's low stiffness: its high-pass removes the slow part of every
trial's feedback response alike).

A replicate whose isolation or estimation raises ``ValueError`` (a singular
window, a method that cannot run on the resample) is left out and counted
(``BootstrapIntervals.n_failed``); the warnings the replicates' isolations
raised are counted by code (``replicate_warnings``).

Cost: one isolation per replicate (FJI: its ESDs and high-pass; mFJI: its
iterations), so :data:`hapticlab.analysis.choices.DEFAULT_N_BOOT_RERUN`
replicates by default, on ``workers`` processes
(:func:`hapticlab.parallel.map_unordered`). The replicates' counts are drawn in
this process from ``seed`` before any runs, so the intervals do not depend on
the number of workers.

Units: pi in kg m^2, D in N m s/rad, K in N m/rad.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, replace

import numpy as np

from hapticlab.analysis.bootstrap import (
    BootstrapIntervals,
    bootstrap_result,
    multinomial_counts,
    result_trial_terms,
    skip_reason,
    solve_psd_batch,
    static_solutions,
)
from hapticlab.analysis.choices import (
    BOOTSTRAP_ISOLATIONS,
    DEFAULT_BOOTSTRAP_ISOLATION,
    DEFAULT_LEVEL,
    DEFAULT_SEED,
    ISOLATION_METHODS,
    method_info,
)
from hapticlab.analysis.conditioning import ConditionedTask, Kinematics
from hapticlab.analysis.estimation import (
    DynamicEstimate,
    dynamic_normal_equations,
    sliding_window_sums,
    variational_dynamics,
)
from hapticlab.analysis.isolation import (
    Isolation,
    IsolationContext,
    IsolationMethod,
    check_context,
)
from hapticlab.analysis.pipeline import AnalysisResult, samples
from hapticlab.parallel import map_unordered
from hapticlab.registry import check_option
from hapticlab.session.model import Session

MIN_UNPERTURBED = 2
"""Fewest unperturbed trials the dynamic task needs for them to be resampled
(fewer are kept as they are: one trial has only itself to draw)."""


# ----------------------------------------------------------------------------- resampling


def resample_task(ct: ConditionedTask, perturbed: np.ndarray, unperturbed: np.ndarray):
    """The conditioned task of the drawn trials (positions, sorted: execution order).

    Parameters
    ----------
    ct : ConditionedTask
    perturbed : (n,) int array
        Positions of the drawn perturbed trials in ``ct`` (repeats allowed).
    unperturbed : (m,) int array
        Positions of the drawn unperturbed trials in ``ct.up_index``.

    Returns
    -------
    ConditionedTask
        Every per-trial field indexed; the rest (filter, lead, trigger level
        and axis, mode) as in ``ct``.
    """
    p = np.sort(np.asarray(perturbed, dtype=int))
    u = np.sort(np.asarray(unperturbed, dtype=int))

    def pick(a):
        return None if a is None else a[p]

    return replace(
        ct,
        index=ct.index[p],
        onset=ct.onset[p],
        angle=ct.angle[p],
        block=ct.block[p],
        posture=ct.posture[p],
        twin=ct.twin[p],
        window=ct.window[p],
        u_pert=ct.u_pert[p],
        jerk=[ct.jerk[i] for i in p] if ct.jerk else [],
        up_index=ct.up_index[u],
        up_jerk=[ct.up_jerk[j] for j in u] if ct.up_jerk else [],
        twin_window=pick(ct.twin_window),
        crossing=pick(ct.crossing),
        up_crossing=None if ct.up_crossing is None else ct.up_crossing[u],
    )


def resample_session(
    session: Session, task: str, perturbed: np.ndarray, unperturbed: np.ndarray
) -> Session:
    """A view of ``session`` whose ``task`` holds the drawn trials (and no other task).

    ``perturbed`` and ``unperturbed`` are positions among the task's perturbed
    and unperturbed (not aborted) trials, as in :func:`resample_task`; the
    unperturbed ones come in the same order as the resampled task's
    ``up_index`` (what :func:`hapticlab.analysis.null_trials.null_task`
    relies on). The other task is left empty (the replicates re-isolate one
    task). Records are shared, not copied.
    """
    trials = session.trials(task)
    pert = [t for t in trials if t.perturbed]
    unpert = [t for t in trials if not t.perturbed]
    drawn = [pert[i] for i in np.sort(perturbed)] + [unpert[j] for j in np.sort(unperturbed)]
    other = "static" if task == "dynamic" else "dynamic"
    return replace(session, **{task: drawn, other: []}, warnings=[])


# ----------------------------------------------------------------------------- one replicate


@dataclass
class WindowEstimator:
    """D and K of isolations of one (resampled) task: eq 36-38 by the batched closed form.

    The replicate's counterpart of :class:`hapticlab.analysis.pipeline.TaskEstimator`:
    the same sliding windows and estimation interval, solved by
    :func:`hapticlab.analysis.bootstrap.solve_psd_batch` (the global optimum,
    equal to the pipeline's NLLS), so an isolation method that refines with
    the estimate (``MethodInfo.refines_with_estimate``) gets it as its
    context's ``estimate``. The returned :class:`DynamicEstimate` has solver
    ``closed_form`` and carries its own solution as the cross-check.
    """

    ct: ConditionedTask
    pi: np.ndarray
    l1: float
    l2: float
    n_est: int
    window_trials: int

    def __call__(self, iso: Isolation) -> DynamicEstimate:
        """D, K of every sliding window with ``iso`` as unperturbed movement (eq 19-20, 36-38)."""
        vd = variational_dynamics(self.ct.window, iso.unperturbed, self.l1, self.l2)
        per_trial = dynamic_normal_equations(vd, self.pi, self.n_est, self.ct.lead)
        size = min(self.window_trials, per_trial[0].shape[0])
        G, g, c = sliding_window_sums(per_trial, size)
        D, K, cost = solve_psd_batch(G, g, c)
        starts = np.arange(G.shape[0])
        windows = np.stack([starts, starts + size], axis=1)
        return DynamicEstimate(
            D, K, cost, windows, self.n_est, "closed_form", D, K, size * self.n_est
        )


@dataclass
class ReplicateJob:
    """What every replicate of one session shares (pickled once per worker).

    Attributes
    ----------
    session : Session
        Only the dynamic task's trials are needed (null trials).
    ct : ConditionedTask
        The conditioned dynamic task of the analysis.
    method : str
        The registered isolation method.
    run : callable
        Its function, ``run(ct, context) -> Isolation``, loaded once (a
        registry look-up reads the installed entry points, tens of ms).
    refines : bool
        The method's ``MethodInfo.refines_with_estimate``.
    cutoff_hz : (2,) array or None
        Fixed cut-offs of the analysis (``AnalysisConfig.cutoff_hz``).
    n_est : int
        Samples of the dynamic estimation interval.
    window_trials : int
    reference : Kinematics or None
        The full-data isolation's ``base`` (jfit: mFJI's unperturbed estimate),
        whose drawn rows are each replicate's ``IsolationContext.reference``.
    """

    session: Session
    ct: ConditionedTask
    method: str
    run: IsolationMethod
    refines: bool
    cutoff_hz: np.ndarray | None
    n_est: int
    window_trials: int
    reference: Kinematics | None = None

    def context(
        self,
        session: Session,
        estimator: WindowEstimator,
        perturbed: np.ndarray | None = None,
    ) -> IsolationContext:
        """The isolation context of a replicate, as the pipeline builds it.

        With ``perturbed`` (the drawn positions) and a ``reference``, the
        context carries the reference's drawn rows (a warm start).
        """
        reference = None
        if self.reference is not None and perturbed is not None:
            reference = self.reference[np.sort(np.asarray(perturbed, dtype=int))]
        return IsolationContext(
            session.apparatus,
            self.cutoff_hz,
            session,
            self.n_est,
            estimator.pi if self.refines else None,
            estimator if self.refines else None,
            reference,
        )

    def replicate(
        self, perturbed: np.ndarray, unperturbed: np.ndarray, pi: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, list[str]]:
        """Mean D, K over windows of one resample, and the codes of its isolation's warnings."""
        ct = resample_task(self.ct, perturbed, unperturbed)
        session = resample_session(self.session, self.ct.task, perturbed, unperturbed)
        arm = session.arm
        estimator = WindowEstimator(ct, pi, arm.l1, arm.l2, self.n_est, self.window_trials)
        iso = self.run(ct, self.context(session, estimator, perturbed))
        est = estimator(iso)
        return est.D.mean(axis=0), est.K.mean(axis=0), [w.code for w in iso.warnings]


def run_replicates(
    job: ReplicateJob, perturbed: np.ndarray, unperturbed: np.ndarray, pi: np.ndarray
) -> list[tuple[np.ndarray, np.ndarray, list[str]] | str]:
    """Replicates ``perturbed[b], unperturbed[b], pi[b]``, in order; a failed one as its message.

    Module-level, so a process pool can run it on a block of replicates.
    """
    out: list = []
    for p, u, pi_b in zip(perturbed, unperturbed, pi, strict=True):
        try:
            with np.errstate(all="ignore"):
                D, K, codes = job.replicate(p, u, pi_b)
            if not (np.all(np.isfinite(D)) and np.all(np.isfinite(K))):
                raise ValueError("the replicate's estimate is not finite")
            out.append((D, K, codes))
        except (ValueError, np.linalg.LinAlgError) as exc:
            out.append(f"{type(exc).__name__}: {exc}")
    return out


def drawn_positions(rng: np.random.Generator, n: int, n_boot: int) -> np.ndarray:
    """(n_boot, n) sorted positions of ``n_boot`` resamples with replacement of ``n`` trials."""
    counts = multinomial_counts(rng, n, n_boot)
    return np.stack([np.repeat(np.arange(n), c) for c in counts])


def direction_strata(angle: np.ndarray) -> np.ndarray:
    """Stratum of each perturbed trial: its perturbation direction, singletons pooled.

    The design perturbs every direction equally often, and methods that
    average perturbed trials (GOM) rely on the directions cancelling; a
    resample that keeps each direction's count keeps that balance. A
    direction with a single trial cannot be resampled on its own, so those
    trials form one stratum together (all of them, if every direction has
    one trial: the plain bootstrap).

    Returns
    -------
    (n,) int array
        Stratum labels 0 .. H-1.
    """
    a = np.round(np.mod(np.nan_to_num(np.asarray(angle, dtype=float)), 2 * np.pi), 6)
    _, label, count = np.unique(a, return_inverse=True, return_counts=True)
    label = label.reshape(-1)
    single = count[label] < 2
    label = np.where(single, -1, label)
    return np.unique(label, return_inverse=True)[1].reshape(-1)


def drawn_stratified(rng: np.random.Generator, strata: np.ndarray, n_boot: int) -> np.ndarray:
    """(n_boot, n) sorted positions: each stratum resampled with replacement at its own size."""
    parts = []
    for h in range(int(strata.max()) + 1):
        members = np.flatnonzero(strata == h)
        parts.append(members[drawn_positions(rng, members.size, n_boot)])
    return np.sort(np.concatenate(parts, axis=1), axis=1)


def stratum_scale(strata: np.ndarray) -> float:
    """``sqrt((n - 1) / (n - H))``: the stratified replicates' spread to the plain bootstrap's.

    Resampling ``n_h`` trials within each of H strata gives a variance of about
    ``(n - H) / n`` of the within-stratum spread, the plain bootstrap
    ``(n - 1) / n``; the replicates' deviations from the estimate are scaled
    by this factor (1 for a single stratum), so both conventions agree.
    """
    n, H = strata.size, int(strata.max()) + 1
    return float(np.sqrt((n - 1) / (n - H))) if n > H else 1.0


# ----------------------------------------------------------------------------- the bootstrap


def bootstrap_reisolated(
    result: AnalysisResult,
    n_boot: int,
    level: float = DEFAULT_LEVEL,
    seed: int = DEFAULT_SEED,
    workers: int = 1,
) -> BootstrapIntervals:
    """Percentile intervals of pi, D, K with the isolation re-run in every replicate.

    Parameters
    ----------
    result : AnalysisResult
        The analysis (its method, settings, conditioned tasks).
    n_boot : int
        Replicates, at least 2.
    level : float
        Confidence level in (0, 1).
    seed : int
        Seed of :func:`numpy.random.default_rng`: static counts, then the
        perturbed and unperturbed dynamic draws, all before any replicate runs.
    workers : int
        Processes (:func:`hapticlab.parallel.map_unordered`); 1 runs here.

    Raises
    ------
    ValueError
        Bad settings, or more than half of the replicates failed.
    """
    if n_boot < 2:
        raise ValueError(f"n_boot must be at least 2, got {n_boot}")
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must be in (0, 1), got {level}")
    cfg = result.config
    ct = result.dynamic.conditioned
    (G_s, g_s), _ = result_trial_terms(result)
    rng = np.random.default_rng(seed)
    static_w = multinomial_counts(rng, G_s.shape[0], n_boot).astype(float)
    pi_boot_all = static_solutions(G_s, g_s, static_w)[:, :3]
    strata = direction_strata(ct.angle)
    perturbed = drawn_stratified(rng, strata, n_boot)
    m = ct.up_index.size
    if m >= MIN_UNPERTURBED:
        unperturbed = drawn_positions(rng, m, n_boot)
    else:
        unperturbed = np.broadcast_to(np.arange(m), (n_boot, m))
    job = ReplicateJob(
        replace(result.session, static=[]),
        ct,
        cfg.method,
        ISOLATION_METHODS.load(cfg.method),
        method_info(cfg.method).refines_with_estimate,
        cfg.cutoff_hz,
        samples(cfg.T_est_dynamic, result.session.sample_rate_hz),
        cfg.window_trials,
        result.dynamic.isolation.base,
    )
    arm = result.session.arm
    check_context(  # what isolate() checks before a method runs, once for all replicates
        cfg.method,
        job.context(result.session, WindowEstimator(ct, result.pi, arm.l1, arm.l2, job.n_est, 1)),
    )
    blocks = np.array_split(np.arange(n_boot), max(1, min(workers, n_boot)))
    jobs = [(job, perturbed[b], unperturbed[b], pi_boot_all[b]) for b in blocks]
    done: list = [None] * n_boot
    for k, out in map_unordered(run_replicates, jobs, workers=workers):
        if isinstance(out, Exception):
            raise out
        for b, r in zip(blocks[k], out, strict=True):
            done[b] = r
    ok = [b for b in range(n_boot) if not isinstance(done[b], str)]
    failed = [done[b] for b in range(n_boot) if isinstance(done[b], str)]
    if len(ok) < max(2, n_boot // 2):
        raise ValueError(
            f"{len(failed)} of {n_boot} bootstrap replicates with re-isolation failed "
            f"(first: {failed[0]})"
        )
    scale = stratum_scale(strata)
    D_boot = result.D_q + scale * (np.stack([done[b][0] for b in ok]) - result.D_q)
    K_boot = result.K_q + scale * (np.stack([done[b][1] for b in ok]) - result.K_q)
    pi_boot = pi_boot_all[ok]
    codes = Counter(c for b in ok for c in set(done[b][2]))
    D_bias, K_bias = isolation_spread(result.dynamic.isolation)
    return BootstrapIntervals.from_replicates(
        pi_boot,
        D_boot,
        K_boot,
        level,
        pi_hat=result.pi.copy(),
        D_hat=result.D_q,
        K_hat=result.K_q,
        n_boot=len(ok),
        seed=int(seed),
        n_static_trials=int(G_s.shape[0]),
        n_dynamic_trials=int(ct.n_perturbed),
        window_trials=int(min(cfg.window_trials, ct.n_perturbed)),
        isolation="rerun",
        n_failed=len(failed),
        replicate_warnings=dict(sorted(codes.items())),
        n_unperturbed_trials=int(m),
        D_bias=D_bias,
        K_bias=K_bias,
    )


def isolation_spread(iso: Isolation) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The isolation's bias term of D and K, ``details["isolation_spread_D"/"_K"]``, or None.

    A bias every resample shares stays outside the replicates' spread; a
    method that can size it (jfit: the difference between its joint fits on
    two admissible references) puts it in its details, and the intervals are
    widened by it at both ends.
    """
    d = iso.details
    if "isolation_spread_D" not in d or "isolation_spread_K" not in d:
        return None, None
    return np.asarray(d["isolation_spread_D"], float), np.asarray(d["isolation_spread_K"], float)


def session_intervals(
    result: AnalysisResult,
    n_boot: int,
    level: float = DEFAULT_LEVEL,
    seed: int = DEFAULT_SEED,
    isolation: str = DEFAULT_BOOTSTRAP_ISOLATION,
    workers: int = 1,
) -> BootstrapIntervals | None:
    """The analysis's bootstrap intervals: isolation re-run (default) or held fixed.

    None if ``n_boot`` is 0 or a task has too few perturbed trials
    (:func:`hapticlab.analysis.bootstrap.skip_reason`).

    Parameters
    ----------
    result : AnalysisResult
    n_boot : int
        Replicates; 0 turns the bootstrap off.
    level, seed
        As :func:`bootstrap_reisolated`.
    isolation : {"rerun", "fixed"}
        :data:`hapticlab.analysis.choices.BOOTSTRAP_ISOLATIONS`: ``rerun``
        (:func:`bootstrap_reisolated`) or ``fixed``
        (:func:`hapticlab.analysis.bootstrap.bootstrap_result`, conditional on
        the isolation; fast, but it leaves the isolation's error out).
    workers : int
        Processes for ``rerun``.
    """
    check_option("bootstrap isolation", isolation, BOOTSTRAP_ISOLATIONS)
    if n_boot == 0 or skip_reason(result) is not None:
        return None
    if isolation == "fixed":
        return bootstrap_result(result, n_boot, level, seed)
    return bootstrap_reisolated(result, n_boot, level, seed, workers)
