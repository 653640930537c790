"""Estimation of the unperturbed movement: FJI (section 2.2.1) and the baselines (3.1.3).

Each method returns the estimated unperturbed kinematics and external force
``{x*, xd*, xdd*, u_ext*}`` over the estimation windows of the perturbed
trials. Variational quantities follow the paper's sign: ``Delta = * - actual``
(unperturbed minus perturbed, section 2.1.3).

"At onset" below means at the reference instant, window sample 0, which lies
half a Savitzky-Golay window before the perturbation onset: the symmetric
smoothing filter lets the perturbation leak into the smoothed signals that
far back, so that is the last sample where the variational state is truly
zero (see ``ConditionedTask.lead``). Anchoring at the onset sample itself
instead biases every method, the stiffness most.

Methods
-------
fji
    Feedback jerk isolation: high-pass (Butterworth, order 10, biquads,
    forward-backward) the jerks of the perturbed records at the per-axis
    cut-offs where the feedback ESD exceeds the unperturbed ESD (eq 24); the
    filtered jerk is the feedback jerk ``-Delta x'''``, integrated from the
    onset with zero initial conditions to the variational acceleration,
    velocity and position.
rfji
    Residual feedback jerk isolation (hapticlab's, issue 7): FJI on the jerks
    minus the mean unperturbed jerk aligned at the trigger crossing
    (:mod:`hapticlab.analysis.residual_jerk`, docs/residual-jerk-isolation.md).
afji
    Adaptive FJI (hapticlab's, issue 7): FJI, with rfji on the axes where the
    session's null trials show FJI leaking the movement's jerk
    (:mod:`hapticlab.analysis.adaptive`).
mfji
    Model-corrected FJI (hapticlab's, issue 7): aFJI with the high-pass
    distortion of the estimated model's response removed, iterated with the
    estimate; it needs pi and the estimation, so it runs in
    :func:`hapticlab.analysis.pipeline.analyze_session`
    (:mod:`hapticlab.analysis.model_corrected`).
gom
    Gomi & Kawato (1997): the averaged unbiased dynamics of all perturbed
    trials (each minus its onset value, aligned at onset) plus the trial's
    own onset value.
erd
    Erden & Billard (2015): the constant value at onset; velocity and
    acceleration of a constant are zero.
twin
    Simulation only: the unperturbed twin trial itself (the truth the
    others are measured against).
jfit
    Joint fit (hapticlab's, issue 16): GOM's reference plus per-trial
    nuisance torque ramps and a correction of pi, fitted jointly with D, K
    (:mod:`hapticlab.analysis.joint_fit`).

In admittance mode the unperturbed force is eq 25-26 applied to the estimated
unperturbed kinematics (u_pert = 0), for fji, rfji, gom and twin; erd keeps the
force at onset, as its authors do.

Every method is registered in
:data:`hapticlab.analysis.choices.ISOLATION_METHODS` as a function
``method(ct, context) -> Isolation`` (the ``isolate_*`` functions here and in
the modules above) with what it needs as data
(:class:`hapticlab.analysis.choices.MethodInfo`); :func:`isolate` runs one by
name.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy import signal
from scipy.integrate import cumulative_trapezoid

from hapticlab.analysis.choices import ISOLATION_METHODS, check_fixed_cutoffs, method_info
from hapticlab.analysis.conditioning import ConditionedTask, Kinematics, unperturbed_force
from hapticlab.analysis.estimation import DynamicEstimate
from hapticlab.analysis.plausibility import AnalysisWarning
from hapticlab.analysis.spectra import JerkSpectra, cutoff_warnings, jerk_spectra
from hapticlab.session.model import Apparatus, Session

HP_ORDER = 10
"""Order of the Butterworth high-pass filter (section 2.2.1)."""

PAD_S = 1.0
"""Edge extension of records before the forward-backward high-pass, in s."""


@dataclass
class Isolation:
    """Result of an isolation method on one task.

    Attributes
    ----------
    method : str
    unperturbed : Kinematics
        Estimated unperturbed kinematics and force, (n, W, 2).
    spectra : JerkSpectra or None
        ESDs behind the cut-offs (fji with the ESD rule only).
    cutoff_hz : (2,) array
        High-pass cut-offs per axis in Hz (fji, rfji, afji); NaN for the other
        methods.
    details : dict
        Method-specific facts for the summary (afji: ``leakage_z``,
        ``residual_axes``).
    warnings : list of AnalysisWarning
        Fallbacks the method took (e.g. a cut-off without an ESD crossing).
    base : Kinematics or None
        The unperturbed estimate this isolation refines (jfit: mFJI's), (n, W, 2);
        the re-isolating bootstrap hands its drawn rows to the replicates
        (``IsolationContext.reference``). None for the other methods.
    """

    method: str
    unperturbed: Kinematics
    spectra: JerkSpectra | None = None
    cutoff_hz: np.ndarray = field(default_factory=lambda: np.full(2, np.nan))
    details: dict = field(default_factory=dict)
    warnings: list[AnalysisWarning] = field(default_factory=list)
    base: Kinematics | None = None


def highpass_sos(cutoff_hz: float, sample_rate_hz: float, order: int = HP_ORDER) -> np.ndarray:
    """Butterworth high-pass as second-order sections (section 2.2.1).

    The transfer-function form of an order-10 filter at 2 Hz and 4 kHz is
    numerically unstable; second-order sections are not.
    """
    return signal.butter(order, cutoff_hz, btype="highpass", fs=sample_rate_hz, output="sos")


def highpass_filtfilt(
    records: list[np.ndarray], cutoff_hz: np.ndarray, sample_rate_hz: float
) -> list[np.ndarray]:
    """Zero-phase high-pass of each axis of each record at the axis' cut-off.

    Applied forward and backward over whole records (the attenuation at the
    cut-off is therefore -6 dB). Records are extended at both ends with their
    edge value for up to one second (about the filter's transient at 2 Hz);
    jerks of records that start and end at rest are zero there.
    """
    soses = [highpass_sos(float(fc), sample_rate_hz) for fc in cutoff_hz]
    pad = int(round(sample_rate_hz * PAD_S))
    out = []
    for r in records:
        y = np.empty_like(r)
        padlen = min(r.shape[0] - 1, pad)
        for axis, sos in enumerate(soses):
            y[:, axis] = signal.sosfiltfilt(sos, r[:, axis], padtype="constant", padlen=padlen)
        out.append(y)
    return out


def integrate_from_onset(jerk_window: np.ndarray, dt: float) -> tuple[np.ndarray, ...]:
    """Variational acceleration, velocity, position by integration from onset.

    Zero initial conditions at window sample 0, the last sample that the
    perturbation does not reach through the smoothing filter (see
    ``ConditionedTask.lead``): the perturbation starts from the unperturbed
    state. Trapezoidal rule.

    Parameters
    ----------
    jerk_window : (n, W, 2) array
        Variational jerk from the reference instant (m/s^3).

    Returns
    -------
    d_xdd, d_xd, d_x : (n, W, 2) arrays
    """
    d_xdd = cumulative_trapezoid(jerk_window, dx=dt, axis=1, initial=0.0)
    d_xd = cumulative_trapezoid(d_xdd, dx=dt, axis=1, initial=0.0)
    d_x = cumulative_trapezoid(d_xd, dx=dt, axis=1, initial=0.0)
    return d_xdd, d_xd, d_x


def with_unperturbed_force(
    ct: ConditionedTask, x: np.ndarray, xd: np.ndarray, xdd: np.ndarray, apparatus: Apparatus
) -> Kinematics:
    """Attach the unperturbed force: eq 25-26 in admittance mode, onset value otherwise."""
    if ct.mode == "admittance":
        u = unperturbed_force(ct.mode, xd, xdd, apparatus)
    else:
        u = np.broadcast_to(ct.window.u_ext[:, :1], ct.window.u_ext.shape).copy()
    return Kinematics(x, xd, xdd, u)


def feedback_jerk_isolation(
    ct: ConditionedTask, apparatus: Apparatus, cutoff_hz: np.ndarray | None = None
) -> Isolation:
    """Feedback jerk isolation, section 2.2.1 (eq 24 for the cut-offs).

    Parameters
    ----------
    ct : ConditionedTask
        Needs unperturbed records for the ESD unless ``cutoff_hz`` is given.
    apparatus : Apparatus
    cutoff_hz : (2,) array, optional
        Fixed per-axis cut-offs in Hz instead of the ESD rule.
    """
    spectra = None
    if cutoff_hz is None:
        if not ct.up_jerk:
            raise ValueError(
                f"feedback jerk isolation needs unperturbed {ct.task} trials for the ESDs "
                "(or fixed cut-offs)"
            )
        spectra = jerk_spectra(ct.up_jerk, ct.jerk, ct.dt)
        cutoff_hz = spectra.cutoff_hz
    iso = unperturbed_from_feedback_jerk(ct, ct.jerk, cutoff_hz, apparatus)
    cut = np.asarray(cutoff_hz, dtype=float)
    return Isolation("fji", iso, spectra, cut, warnings=cutoff_warnings(spectra))


def unperturbed_from_feedback_jerk(
    ct: ConditionedTask, jerks: list[np.ndarray], cutoff_hz: np.ndarray, apparatus: Apparatus
) -> Kinematics:
    """Steps 4-6 of FJI (section 2.2.1) on whole jerk records.

    The zero-phase high-pass of each record at the per-axis cut-offs is the
    feedback jerk, perturbed minus unperturbed = -Delta jerk; integrated from
    window sample 0 with zero initial conditions it gives the variational
    acceleration, velocity and position, and ``x* = x + Delta x`` etc.; the
    unperturbed force by eq 25-26 (:func:`with_unperturbed_force`).

    Parameters
    ----------
    jerks : list of (N_i, 2) arrays
        Whole-record jerks of the perturbed trials (m/s^3): the measured ones
        (FJI) or residuals (rFJI).
    cutoff_hz : (2,) array
    """
    hp = highpass_filtfilt(jerks, np.asarray(cutoff_hz), 1.0 / ct.dt)
    n = ct.n_window
    jerk_fb = np.stack([h[o : o + n] for h, o in zip(hp, ct.window_start, strict=True)])
    d_xdd, d_xd, d_x = integrate_from_onset(-jerk_fb, ct.dt)
    w = ct.window
    return with_unperturbed_force(ct, w.x + d_x, w.xd + d_xd, w.xdd + d_xdd, apparatus)


def averaged_unbiased_dynamics(ct: ConditionedTask, apparatus: Apparatus) -> Isolation:
    """Gomi & Kawato (1997) reference (section 3.1.3).

    ``s*_i(t) = s_i(0) + mean_j [s_j(t) - s_j(0)]`` for position, velocity and
    acceleration, with ``t`` from onset and the mean over all perturbed trials
    of the task; it works because the perturbation directions cancel.
    """
    w = ct.window

    def unbiased(a):
        return a[:, :1] + (a - a[:, :1]).mean(axis=0, keepdims=True)

    return Isolation(
        "gom", with_unperturbed_force(ct, unbiased(w.x), unbiased(w.xd), unbiased(w.xdd), apparatus)
    )


def onset_reference(ct: ConditionedTask, method: str = "erd") -> Isolation:
    """Constant state at onset: Erden & Billard (2015), and the static posture.

    ``x* = x(0)``, ``xd* = xdd* = 0`` (derivatives of a constant), ``u* = u(0)``.
    In the static task the unperturbed posture is held by the stages, so this
    reference is exact up to neural noise.
    """
    w = ct.window
    x = np.broadcast_to(w.x[:, :1], w.x.shape).copy()
    zeros = np.zeros_like(w.x)
    u = np.broadcast_to(w.u_ext[:, :1], w.u_ext.shape).copy()
    return Isolation(method, Kinematics(x, zeros, zeros.copy(), u))


def twin_reference(ct: ConditionedTask) -> Isolation:
    """The simulated unperturbed twin as the unperturbed movement (truth)."""
    if ct.twin_window is None:
        raise ValueError(f"the {ct.task} task has no unperturbed twins (simulation only)")
    return Isolation("twin", ct.twin_window)


@dataclass(frozen=True)
class IsolationContext:
    """What an isolation method may use besides the conditioned task.

    What each method needs of it is its
    :class:`~hapticlab.analysis.choices.MethodInfo`; :func:`isolate` checks
    that before the method runs.

    Attributes
    ----------
    apparatus : Apparatus
        For the unperturbed force of admittance-mode trials (eq 25-26).
    cutoff_hz : (2,) array or None
        Fixed per-axis high-pass cut-offs in Hz instead of the method's own.
    session : Session or None
        The session of the task (its null trials; ``needs_null_trials``).
    n_est : int or None
        Samples of the estimation interval from the onset (``needs_null_trials``).
    pi : (3,) array or None
        The static task's inertial parameters (``refines_with_estimate``).
    estimate : callable or None
        ``estimate(isolation) -> DynamicEstimate``: D and K (eq 36-38) from an
        isolation of this task (``refines_with_estimate``).
    reference : Kinematics or None
        A warm start: the full-data analysis's ``Isolation.base`` for this
        task's perturbed trials (the re-isolating bootstrap's replicates,
        :mod:`hapticlab.analysis.reisolation`). A method that refines another
        method's isolation (jfit refines mFJI's) starts from it instead of
        running that method again; the others ignore it.
    """

    apparatus: Apparatus
    cutoff_hz: np.ndarray | None = None
    session: Session | None = None
    n_est: int | None = None
    pi: np.ndarray | None = None
    estimate: Callable[[Isolation], DynamicEstimate] | None = None
    reference: Kinematics | None = None


IsolationMethod = Callable[[ConditionedTask, IsolationContext], Isolation]
"""The one signature of every registered isolation method."""


def isolate_fji(ct: ConditionedTask, context: IsolationContext) -> Isolation:
    """fji as a registered method (:func:`feedback_jerk_isolation`)."""
    return feedback_jerk_isolation(ct, context.apparatus, context.cutoff_hz)


def isolate_gom(ct: ConditionedTask, context: IsolationContext) -> Isolation:
    """gom as a registered method (:func:`averaged_unbiased_dynamics`)."""
    return averaged_unbiased_dynamics(ct, context.apparatus)


def isolate_erd(ct: ConditionedTask, context: IsolationContext) -> Isolation:
    """erd as a registered method (:func:`onset_reference`)."""
    return onset_reference(ct)


def isolate_twin(ct: ConditionedTask, context: IsolationContext) -> Isolation:
    """twin as a registered method (:func:`twin_reference`)."""
    return twin_reference(ct)


def check_context(method: str, context: IsolationContext) -> None:
    """ValueError if ``context`` lacks what ``method`` needs (its ``MethodInfo``)."""
    info = method_info(method)
    if context.cutoff_hz is not None:
        check_fixed_cutoffs(method)
    if info.refines_with_estimate and (context.estimate is None or context.pi is None):
        raise ValueError(
            f"{method} iterates with the estimation: "
            "use hapticlab.analysis.pipeline.analyze_session"
        )
    if info.needs_null_trials and (context.session is None or context.n_est is None):
        raise ValueError(
            f"{method} needs the session (for its null trials) and the estimation interval"
        )


def isolate(ct: ConditionedTask, method: str, context: IsolationContext) -> Isolation:
    """Run the registered isolation ``method`` on a conditioned task.

    Raises
    ------
    hapticlab.registry.UnknownChoiceError
        If ``method`` is not registered (the message lists the known ones).
    ValueError
        If ``context`` lacks what the method needs (:func:`check_context`).
    """
    check_context(method, context)
    run: IsolationMethod = ISOLATION_METHODS.load(method)
    return run(ct, context)
