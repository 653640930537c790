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

import math
from dataclasses import dataclass, field

import numpy as np

from hapticlab import design
from hapticlab.analysis.choices import (
    DEFAULT_FORCE_SOURCE,
    DEFAULT_METHOD,
    DEFAULT_SOLVER,
    FORCE_SOURCES,
    SOLVERS,
    STATIC_REFERENCES,
    check_fixed_cutoffs,
    method_info,
)
from hapticlab.analysis.conditioning import ConditionedTask, condition_task
from hapticlab.analysis.estimation import (
    DynamicEstimate,
    StaticEstimate,
    VariationalDynamics,
    estimate_dynamic,
    estimate_static,
    variational_dynamics,
)
from hapticlab.analysis.isolation import (
    Isolation,
    IsolationContext,
    isolate,
    onset_reference,
    twin_reference,
)
from hapticlab.analysis.joint_fit import joint_estimate
from hapticlab.analysis.plausibility import (
    AnalysisWarning,
    disagreement_warnings,
    impedance_warnings,
    inertia_warnings,
)
from hapticlab.model.kinematics import inverse_kinematics
from hapticlab.registry import check_option
from hapticlab.session.model import Session


def _seconds(name: str, value: object, zero: bool = False) -> float:
    """``value`` as a float if finite and > 0 (>= 0 with ``zero``), else ValueError."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise ValueError(f"{name} must be a number of seconds, got {value!r}")
    if not (math.isfinite(value) and (value >= 0 if zero else value > 0)):
        bound = ">= 0" if zero else "positive"
        raise ValueError(f"{name} must be finite and {bound}, got {value!r}")
    return float(value)


def _whole(name: str, value: object, low: int) -> int:
    """``value`` if it is an integer >= ``low``, else ValueError naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
        raise ValueError(f"{name} must be an integer of at least {low}, got {value!r}")
    return int(value)


@dataclass(frozen=True)
class AnalysisConfig:
    """Settings of :func:`analyze_session` (paper values by default, SI units).

    Checked when constructed: a choice that is not among the allowed ones is a
    :class:`hapticlab.registry.UnknownChoiceError` that lists them, a number
    out of range a ValueError. Frozen: change one with
    :func:`dataclasses.replace` (which checks again).

    Attributes
    ----------
    method : str
        Isolation of the unperturbed movement in the dynamic task, one of
        :data:`hapticlab.analysis.choices.ISOLATION_METHODS` (fji, rfji, afji,
        mfji, gom, erd, twin, jfit and any a lab registered; docs/analysis.md).
    T_est_static, T_est_dynamic : float
        Estimation intervals in s (400 ms and 115 ms).
    window_trials : int
        Perturbed trials per least-squares solution (20).
    solver : {"nlls", "closed_form"}
        Reported solution of eq 38 (the other is the cross-check).
    cutoff_hz : (2,) array or None
        Fixed high-pass cut-offs in Hz instead of the method's own (for the
        methods whose ``MethodInfo.fixed_cutoffs`` is true); ignored by
        methods without a high-pass.
    keep_s : float or None
        Duration kept after each onset in s, for sweeps of T_est; None keeps
        just the task's T_est.
    static_reference : {"onset", "twin"}
        Unperturbed reference of the static task
        (:data:`hapticlab.analysis.choices.STATIC_REFERENCES`).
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
        admittance); :data:`hapticlab.analysis.choices.FORCE_SOURCES`.
        The estimated unperturbed force is eq 25-26 on the estimated
        kinematics either way.
    """

    method: str = DEFAULT_METHOD
    T_est_static: float = design.STATIC_T_EST
    T_est_dynamic: float = design.DYNAMIC_T_EST
    window_trials: int = design.WINDOW_TRIALS
    solver: str = DEFAULT_SOLVER
    cutoff_hz: np.ndarray | None = None
    keep_s: float | None = None
    static_reference: str = "onset"
    static_drift_order: int | None = 3
    static_drift_after_s: float = 0.2
    external_force: str = DEFAULT_FORCE_SOURCE

    def __post_init__(self) -> None:
        method_info(self.method)  # an unknown method is an error that lists the known ones
        check_option("static_reference", self.static_reference, STATIC_REFERENCES)
        check_option("solver", self.solver, SOLVERS)
        check_option("force source", self.external_force, FORCE_SOURCES)
        set_ = object.__setattr__  # frozen: normalise the numbers once, here
        set_(self, "T_est_static", _seconds("T_est_static", self.T_est_static))
        set_(self, "T_est_dynamic", _seconds("T_est_dynamic", self.T_est_dynamic))
        set_(self, "window_trials", _whole("window_trials", self.window_trials, 1))
        if self.keep_s is not None:
            set_(self, "keep_s", _seconds("keep_s", self.keep_s))
        if self.static_drift_order is not None:
            set_(
                self, "static_drift_order", _whole("static_drift_order", self.static_drift_order, 0)
            )
        after = _seconds("static_drift_after_s", self.static_drift_after_s, zero=True)
        set_(self, "static_drift_after_s", after)
        if self.cutoff_hz is not None:
            cut = np.array(self.cutoff_hz, dtype=float)
            if cut.shape != (2,) or not np.all(np.isfinite(cut) & (cut > 0)):
                raise ValueError(
                    "cutoff_hz must be two finite positive frequencies in Hz, "
                    f"got {self.cutoff_hz!r}"
                )
            cut.flags.writeable = False
            set_(self, "cutoff_hz", cut)
            check_fixed_cutoffs(self.method)


STATIC_REFERENCE = {"onset": lambda ct: onset_reference(ct, "onset"), "twin": twin_reference}
"""The static task's reference of each :data:`~hapticlab.analysis.choices.STATIC_REFERENCES`."""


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


def _kept(T_est: float, config: AnalysisConfig, after_s: float = 0.0) -> float:
    """Seconds kept after each onset: T_est (plus ``after_s``), or ``keep_s`` if longer."""
    keep = T_est if config.keep_s is None else max(config.keep_s, T_est)
    return max(keep, T_est + after_s) if after_s else keep


def analyze_static(session: Session, config: AnalysisConfig) -> TaskAnalysis:
    """Condition the static task and form its variational dynamics about the reference."""
    T_est = config.T_est_static
    if config.static_drift_order is not None:
        T_est += config.static_drift_after_s
    ct = condition_task(session, "static", _kept(T_est, config), force_source=config.external_force)
    iso = STATIC_REFERENCE[config.static_reference](ct)
    vd = variational_dynamics(ct.window, iso.unperturbed, session.arm.l1, session.arm.l2)
    return TaskAnalysis(ct, iso, vd)


@dataclass
class TaskEstimator:
    """D and K (eq 36-38) of isolations of one conditioned dynamic task.

    An isolation method that refines with the estimate
    (``MethodInfo.refines_with_estimate``) gets this as its context's
    ``estimate``; each isolation is estimated once (remembered by its
    unperturbed kinematics), so the pipeline's final estimate of the method's
    result is the one the method saw.
    """

    session: Session
    conditioned: ConditionedTask
    pi: np.ndarray
    config: AnalysisConfig
    _done: dict = field(default_factory=dict, init=False, repr=False)

    def analysis(self, iso: Isolation) -> tuple[TaskAnalysis, DynamicEstimate]:
        """The task's analysis with ``iso`` and its estimate."""
        key = id(iso.unperturbed)
        if key not in self._done:
            arm = self.session.arm
            vd = variational_dynamics(self.conditioned.window, iso.unperturbed, arm.l1, arm.l2)
            task = TaskAnalysis(self.conditioned, iso, vd)
            est = dynamic_estimate(task, self.pi, self.config, self.session.sample_rate_hz)
            self._done[key] = (iso.unperturbed, vd, est)  # holds the key's object alive
        _, vd, est = self._done[key]
        return TaskAnalysis(self.conditioned, iso, vd), est

    def __call__(self, iso: Isolation) -> DynamicEstimate:
        return self.analysis(iso)[1]


def analyze_dynamic(
    session: Session, config: AnalysisConfig, pi: np.ndarray
) -> tuple[TaskAnalysis, DynamicEstimate]:
    """Condition the dynamic task, isolate with ``config.method`` and estimate D, K.

    What the method needs comes from its registered
    :class:`~hapticlab.analysis.choices.MethodInfo`: the record kept past
    T_est (``keep_after_s``), and for a method that refines with the
    estimate, ``pi`` and a :class:`TaskEstimator` in its context.
    """
    info = method_info(config.method)
    keep = _kept(config.T_est_dynamic, config, info.keep_after_s)
    ct = condition_task(session, "dynamic", keep, force_source=config.external_force)
    estimator = TaskEstimator(session, ct, pi, config)
    context = IsolationContext(
        session.apparatus,
        config.cutoff_hz,
        session,
        samples(config.T_est_dynamic, session.sample_rate_hz),
        pi if info.refines_with_estimate else None,
        estimator if info.refines_with_estimate else None,
    )
    iso = isolate(ct, config.method, context)
    return estimator.analysis(iso)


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
    static = analyze_static(session, cfg)
    st = static_estimate(static, cfg, session.sample_rate_hz)
    dynamic, dy = analyze_dynamic(session, cfg, st.pi)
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
    out += cross_check_warnings(result)
    return out


CROSS_CHECK_EXEMPT = ("jfit",)
"""Methods not cross-checked against the joint fit (the joint fit itself)."""


def cross_check_warnings(result: AnalysisResult) -> list[AnalysisWarning]:
    """The method's D, K against the joint fit's of the same session (``isolation_disagreement``).

    Skipped for the joint fit itself and where the joint fit cannot run (a
    dynamic task not in admittance mode, a singular fit).
    """
    if (
        result.config.method in CROSS_CHECK_EXEMPT
        or result.dynamic.conditioned.mode != "admittance"
    ):
        return []
    cfg, session = result.config, result.session
    n_est = samples(cfg.T_est_dynamic, session.sample_rate_hz)
    try:
        with np.errstate(all="ignore"):
            fit = joint_estimate(
                result.dynamic.conditioned, result.pi, session.arm, session.apparatus, n_est
            )[2]
    except (ValueError, np.linalg.LinAlgError):
        return []
    return disagreement_warnings(cfg.method, result.D_q, result.K_q, fit.D, fit.K)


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
