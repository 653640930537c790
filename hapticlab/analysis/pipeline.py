"""The whole analysis of one session: static task -> pi, dynamic task -> D, K.

1. Condition both tasks (Savitzky-Golay, shoulder frame, u_ext by eq 25-26).
2. Static task: the unperturbed posture is the state at onset (the stages hold
   it); least squares for zeta (eq 30-35) over all static trials with
   T_est = 400 ms; keep pi. By default a slow drift of each trial's
   unperturbed torque (neural noise) is fitted alongside and the fit extends
   200 ms past the perturbation; ``static_drift_order=None`` is the paper's
   plain estimator (docs/analysis.md, "Static task").
3. Dynamic task: isolate the unperturbed movement with the chosen method
   (FJI, GOM, ERD; the twin in simulation); variational dynamics (eq 19-23);
   D and K = L L^T (eq 36-38) over sliding windows of 20 perturbed trials
   with T_est = 115 ms. mfji then repeats isolation and estimation with the
   high-pass distortion of the estimated model's response removed.

The analysis reads only the session (it knows nothing of devices).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from hapticlab import design
from hapticlab.analysis.conditioning import ConditionedTask, condition_task
from hapticlab.analysis.estimation import (
    DynamicEstimate,
    StaticEstimate,
    VariationalDynamics,
    estimate_dynamic,
    estimate_static,
    variational_dynamics,
)
from hapticlab.analysis.isolation import Isolation, isolate, onset_reference, twin_reference
from hapticlab.analysis.model_corrected import (
    HORIZON_S,
    MAX_ITERATIONS,
    converged,
    corrected_isolation,
)
from hapticlab.analysis.plausibility import (
    AnalysisWarning,
    impedance_warnings,
    inertia_warnings,
)
from hapticlab.model.kinematics import inverse_kinematics
from hapticlab.session.model import Session


@dataclass
class AnalysisConfig:
    """Settings of :func:`analyze_session` (paper values by default, SI units).

    Attributes
    ----------
    method : {"fji", "rfji", "afji", "mfji", "gom", "erd", "twin"}
        Isolation of the unperturbed movement in the dynamic task (mfji:
        aFJI corrected with the estimated model, iterated with the estimate;
        :mod:`hapticlab.analysis.model_corrected`).
    T_est_static, T_est_dynamic : float
        Estimation intervals in s (400 ms and 115 ms).
    window_trials : int
        Perturbed trials per least-squares solution (20).
    solver : {"nlls", "closed_form"}
        Reported solution of eq 38 (the other is the cross-check).
    cutoff_hz : (2,) array or None
        Fixed FJI cut-offs instead of the ESD rule.
    keep_s : float or None
        Duration kept after each onset in s, for sweeps of T_est; None keeps
        just the task's T_est.
    static_reference : {"onset", "twin"}
        Unperturbed reference of the static task.
    static_drift_order : int or None
        Order of the per-trial polynomial drift of the unperturbed torque
        fitted with pi in the static task (see
        :func:`hapticlab.analysis.estimation.remove_drift`); None is the
        paper's estimator (constant unperturbed torque over T_est).
    static_drift_after_s : float
        With drift: the fit runs from the reference instant to
        ``T_est_static + static_drift_after_s`` after onset, so the samples
        after the perturbation (where the variational state is zero again)
        anchor the drift.
    external_force : {"sensor", "admittance"}
        Measured external force of admittance-mode (dynamic) trials: the force
        sensor (default: it measures the force on the handle whatever the
        rendering) or eq 25-26 on the measured
        kinematics (the paper's, exact only for an exactly rendered
        admittance); :data:`hapticlab.analysis.conditioning.FORCE_SOURCES`.
        The estimated unperturbed force is eq 25-26 on the estimated
        kinematics either way.
    """

    method: str = "fji"
    T_est_static: float = design.STATIC_T_EST
    T_est_dynamic: float = design.DYNAMIC_T_EST
    window_trials: int = design.WINDOW_TRIALS
    solver: str = "nlls"
    cutoff_hz: np.ndarray | None = None
    keep_s: float | None = None
    static_reference: str = "onset"
    static_drift_order: int | None = 3
    static_drift_after_s: float = 0.2
    external_force: str = "sensor"


@dataclass
class TaskAnalysis:
    """Conditioned data, isolation and variational dynamics of one task."""

    conditioned: ConditionedTask
    isolation: Isolation
    variational: VariationalDynamics


@dataclass
class AnalysisResult:
    """Estimates of one session.

    Attributes
    ----------
    session : Session
    config : AnalysisConfig
    static, dynamic : TaskAnalysis
    static_estimate : StaticEstimate
    dynamic_estimate : DynamicEstimate
    warnings : list of AnalysisWarning
        Fallbacks the analysis took and implausible estimates
        (:mod:`hapticlab.analysis.plausibility`), in the order found.
    """

    session: Session
    config: AnalysisConfig
    static: TaskAnalysis
    dynamic: TaskAnalysis
    static_estimate: StaticEstimate
    dynamic_estimate: DynamicEstimate
    warnings: list[AnalysisWarning] = field(default_factory=list)

    @property
    def pi(self) -> np.ndarray:
        return self.static_estimate.pi

    @property
    def D_q(self) -> np.ndarray:
        """Mean damping over windows, N m s/rad."""
        return self.dynamic_estimate.D.mean(axis=0)

    @property
    def K_q(self) -> np.ndarray:
        """Mean stiffness over windows, N m/rad."""
        return self.dynamic_estimate.K.mean(axis=0)

    @property
    def D_q_sd(self) -> np.ndarray:
        return _sd(self.dynamic_estimate.D)

    @property
    def K_q_sd(self) -> np.ndarray:
        return _sd(self.dynamic_estimate.K)

    @property
    def cutoff_hz(self) -> np.ndarray:
        return self.dynamic.isolation.cutoff_hz


def _sd(a: np.ndarray) -> np.ndarray:
    """SD over windows; NaN (undefined, null in the JSON) with a single window."""
    return a.std(axis=0, ddof=1) if a.shape[0] > 1 else np.full(a.shape[1:], np.nan)


def analyze_task(session: Session, task: str, method: str, config: AnalysisConfig) -> TaskAnalysis:
    """Condition, isolate and form the variational dynamics of one task."""
    T_est = config.T_est_static if task == "static" else config.T_est_dynamic
    if task == "static" and config.static_drift_order is not None:
        T_est += config.static_drift_after_s
    keep = T_est if config.keep_s is None else max(config.keep_s, T_est)
    refined = REFINED_METHODS.get(method) if task == "dynamic" else None
    if refined is not None:  # the model's response past T_est
        keep = max(keep, T_est + refined.horizon_s)
    ct = condition_task(session, task, keep, force_source=config.external_force)
    if task == "static":
        iso = twin_reference(ct) if method == "twin" else onset_reference(ct, "onset")
    else:
        n_est = samples(config.T_est_dynamic, session.sample_rate_hz)
        base = method if refined is None else refined.base(config)
        iso = isolate(ct, base, session.apparatus, config.cutoff_hz, session, n_est)
    vd = variational_dynamics(ct.window, iso.unperturbed, session.arm.l1, session.arm.l2)
    return TaskAnalysis(ct, iso, vd)


def samples(T: float, sample_rate_hz: float) -> int:
    """Samples in an interval of T seconds from onset, onset included."""
    return int(round(T * sample_rate_hz)) + 1


def static_estimate(static: TaskAnalysis, cfg: AnalysisConfig, fs: float) -> StaticEstimate:
    """pi from the static task: eq 30-35, optionally with per-trial drift (see AnalysisConfig)."""
    lead = static.conditioned.lead
    try:
        if cfg.static_drift_order is None:
            return estimate_static(static.variational, samples(cfg.T_est_static, fs), lead)
        n = lead + samples(cfg.T_est_static + cfg.static_drift_after_s, fs)
        return estimate_static(static.variational, n, 0, cfg.static_drift_order)
    except np.linalg.LinAlgError:
        raise ValueError(
            "static task: the least squares of eq 35 is singular, so pi cannot be estimated "
            "(do the static records move? the position and force records of the static "
            "trials carry no perturbation response)"
        ) from None


def analyze_session(session: Session, config: AnalysisConfig | None = None) -> AnalysisResult:
    """Estimate pi (static task) and D, K (dynamic task) of one session."""
    cfg = config or AnalysisConfig()
    fs = session.sample_rate_hz
    static = analyze_task(
        session, "static", "twin" if cfg.static_reference == "twin" else "onset", cfg
    )
    st = static_estimate(static, cfg, fs)
    dynamic = analyze_task(session, "dynamic", cfg.method, cfg)
    dy = dynamic_estimate(dynamic, st.pi, cfg, fs)
    refined = REFINED_METHODS.get(cfg.method)
    if refined is not None:
        dynamic, dy = refined.refine(session, dynamic, dy, st.pi, cfg)
    result = AnalysisResult(session, cfg, static, dynamic, st, dy)
    result.warnings = collect_warnings(result)
    return result


def collect_warnings(result: AnalysisResult) -> list[AnalysisWarning]:
    """The isolation's fallbacks, the trigger axis and the plausibility checks of a result."""
    ct = result.dynamic.conditioned
    out = list(result.dynamic.isolation.warnings)
    if ct.trigger_axis != 1:
        out.append(
            AnalysisWarning(
                "trigger_axis",
                "the reaches move along x1, not x2: trigger crossings (null trials, the "
                "alignment of residual FJI) are read on x1",
            )
        )
    arm = result.session.arm
    postures = np.concatenate([c.window.x[:, c.lead] for c in (result.static.conditioned, ct)])
    try:
        q2 = inverse_kinematics(postures, arm.l1, arm.l2)[:, 1]
    except ValueError:
        q2 = None
    out += inertia_warnings(result.pi, q2)
    out += impedance_warnings(result.D_q, result.K_q, result.K_q_sd)
    return out


def dynamic_estimate(
    dynamic: TaskAnalysis, pi: np.ndarray, cfg: AnalysisConfig, fs: float
) -> DynamicEstimate:
    """D and K from the dynamic task: eq 36-38 over sliding windows of trials."""
    return estimate_dynamic(
        dynamic.variational,
        pi,
        samples(cfg.T_est_dynamic, fs),
        cfg.window_trials,
        cfg.solver,
        dynamic.conditioned.lead,
    )


def model_corrected_estimate(
    session: Session,
    dynamic: TaskAnalysis,
    estimate: DynamicEstimate,
    pi: np.ndarray,
    cfg: AnalysisConfig,
) -> tuple[TaskAnalysis, DynamicEstimate]:
    """mfji's iteration (:mod:`hapticlab.analysis.model_corrected`, steps 2-4).

    ``dynamic`` holds the base isolation (aFJI) and ``estimate`` its D, K. The
    model is simulated with the mean D, K over windows; the isolation's
    ``details`` record the iterations run and whether they converged.

    mfji's estimate is the iteration's fixed point. If there is none (the
    corrected movement leaves the arm's reach, a value is not finite, or the
    stiffness has not settled after :data:`MAX_ITERATIONS`), the base
    isolation's estimate is returned with a warning that says why
    (``details["model_fallback"]`` is then true).
    """
    base_dynamic, base_estimate = dynamic, estimate
    ct, base = dynamic.conditioned, dynamic.isolation
    current = base.unperturbed
    arm, fs = session.arm, session.sample_rate_hz
    done = False
    it = 0
    failure = None
    while it < MAX_ITERATIONS and not done:
        it += 1
        D, K = estimate.D.mean(axis=0), estimate.K.mean(axis=0)
        try:
            with np.errstate(all="ignore"):
                iso = corrected_isolation(ct, base, current, pi, D, K, arm, session.apparatus)
            if not all(np.all(np.isfinite(a)) for a in (iso.unperturbed.x, iso.unperturbed.xd)):
                raise ValueError("the model's response is not finite")
            vd = variational_dynamics(ct.window, iso.unperturbed, arm.l1, arm.l2)
            dynamic = TaskAnalysis(ct, iso, vd)
            estimate = dynamic_estimate(dynamic, pi, cfg, fs)
        except (ValueError, np.linalg.LinAlgError) as exc:
            failure = f"iteration {it}: {exc}"
            break
        current = iso.unperturbed
        done = converged(K, estimate.K.mean(axis=0))
    if not done:
        reason = failure or f"the stiffness had not settled after {it} iterations"
        iso = Isolation(
            base.method,
            base.unperturbed,
            base.spectra,
            base.cutoff_hz,
            dict(base.details),
            [
                *base.warnings,
                AnalysisWarning(
                    "mfji_fallback",
                    f"model-corrected FJI found no fixed point ({reason}); the estimate is "
                    f"{base.method}'s, the isolation mfji starts from",
                ),
            ],
        )
        iso.details.update({"model_iterations": it, "model_converged": False})
        iso.details["model_fallback"] = True
        return TaskAnalysis(ct, iso, base_dynamic.variational), base_estimate
    iso.details.update({"model_iterations": it, "model_converged": True, "model_fallback": False})
    return dynamic, estimate


@dataclass(frozen=True)
class RefinedMethod:
    """An isolation that needs the estimate: it starts from a base isolation and
    refines isolation and estimate together (mfji).

    Attributes
    ----------
    base : callable
        ``base(config) -> str``, the isolation method to start from.
    horizon_s : float
        Kept past T_est for the refinement, s.
    refine : callable
        ``refine(session, dynamic, estimate, pi, config) -> (dynamic, estimate)``.
    """

    base: Callable[[AnalysisConfig], str]
    horizon_s: float
    refine: Callable[..., tuple[TaskAnalysis, DynamicEstimate]]


REFINED_METHODS: dict[str, RefinedMethod] = {
    # aFJI corrected by the estimated model's response; with fixed cut-offs FJI
    "mfji": RefinedMethod(
        base=lambda cfg: "afji" if cfg.cutoff_hz is None else "fji",
        horizon_s=HORIZON_S,
        refine=model_corrected_estimate,
    ),
}
"""Isolation methods that refine with the estimate; the others are one pass of
:func:`~hapticlab.analysis.isolation.isolate`."""
