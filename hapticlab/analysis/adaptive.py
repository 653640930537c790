"""Adaptive FJI (afji): FJI, or residual FJI on the axes where null trials show FJI leaking.

FJI (section 2.2.1) fails in one known way: when the voluntary movement's
jerk reaches above the eq-24 cut-off (fast reaches, T_mov = 1 s), the
high-pass keeps part of the movement and calls it feedback. That part is the
same in every reach, so on null trials (the task's unperturbed reaches with a
pseudo-onset at the trigger crossing, whose true Δ is 0;
:mod:`hapticlab.analysis.null_trials`) it shows as a *mean* error: FJI's
Δx bias over the null trials is many standard errors from zero. Residual FJI
(:mod:`hapticlab.analysis.residual_jerk`) removes the mean movement's jerk
first and fixes exactly that case, but where FJI does not leak, subtracting a
mean of m trials only adds its 1/m share of the trial-to-trial variation and
moves the cut-off (docs/residual-jerk-isolation.md).

afji therefore decides per axis from the session's own null trials:

1. FJI on the perturbed trials (eq 24 cut-offs);
2. FJI on the null trials with those cut-offs; per axis the leakage statistic
   ``z_a = |mean Δx error| / its standard error`` over the T_est interval;
3. axes with ``z_a > LEAKAGE_Z`` take residual FJI's jerk and cut-off, the
   others keep FJI's; the unperturbed kinematics follow as in FJI (steps 4-6).

Without detected leakage afji *is* FJI. The threshold 4 keeps the chance that
a leak-free axis switches below 1e-4 for a normal statistic; on the validation
study FJI's z stays well below it wherever the reach is slow enough for FJI and
well above it for the fast reaches (docs/residual-jerk-isolation.md).
"""

from __future__ import annotations

import numpy as np

from hapticlab.analysis.conditioning import ConditionedTask
from hapticlab.analysis.isolation import (
    Isolation,
    IsolationContext,
    feedback_jerk_isolation,
    unperturbed_from_feedback_jerk,
)
from hapticlab.analysis.null_trials import (
    NullTrialError,
    null_error,
    null_task,
    usable_null_trials,
)
from hapticlab.analysis.plausibility import AnalysisWarning
from hapticlab.analysis.residual_jerk import residual_jerks
from hapticlab.analysis.spectra import cutoff_warnings, jerk_spectra
from hapticlab.session.model import Apparatus, Session

LEAKAGE_Z = 4.0
"""Null-trial |bias| / SE of FJI's Δx above which an axis switches to residual FJI."""


def leakage_statistic(
    session: Session, ct: ConditionedTask, apparatus: Apparatus, cutoff_hz: np.ndarray, n_est: int
) -> np.ndarray:
    """Per axis ``|mean Δx error| / SE`` of FJI on the session's null trials (step 2).

    Parameters
    ----------
    cutoff_hz : (2,) array
        FJI's cut-offs on the perturbed trials, Hz.
    n_est : int
        Samples of the estimation interval from the onset.
    """
    null = null_task(session, ct)
    err = null_error(null, feedback_jerk_isolation(null, apparatus, cutoff_hz), n_est)
    se = np.where(err.bias_se["x"] > 0, err.bias_se["x"], np.inf)
    return np.abs(err.bias["x"]) / se


def adaptive_feedback_jerk_isolation(
    ct: ConditionedTask,
    apparatus: Apparatus,
    session: Session,
    n_est: int,
    z_max: float = LEAKAGE_Z,
) -> Isolation:
    """afji (module docstring): FJI, with residual FJI on the axes where FJI leaks.

    Parameters
    ----------
    ct : ConditionedTask
        A dynamic task with unperturbed trials.
    apparatus : Apparatus
    session : Session
        The session of ``ct`` (its unperturbed records make the null trials).
    n_est : int
        Samples of the estimation interval (T_est = 115 ms) from the onset.
    z_max : float
        Leakage threshold (:data:`LEAKAGE_Z`).

    Returns
    -------
    Isolation
        ``details`` holds ``leakage_z`` (2,) and ``residual_axes`` (2,) bool.

    Fallbacks (each named in the isolation's ``warnings``): unperturbed trials
    whose window leaves the record are left out of the null trials; with
    fewer than two usable null trials afji is plain FJI. Crossings are read
    on the axis the reaches move along (``ct.trigger_axis``).
    """
    if not ct.up_jerk:
        raise ValueError(f"adaptive FJI needs unperturbed {ct.task} trials (ESDs and null trials)")
    fji = feedback_jerk_isolation(ct, apparatus)
    warnings = list(fji.warnings)
    try:
        _, _, dropped = usable_null_trials(session, ct)
        z = leakage_statistic(session, ct, apparatus, fji.cutoff_hz, n_est)
    except NullTrialError as exc:
        warnings.append(
            AnalysisWarning(
                "afji_plain_fji",
                f"adaptive FJI fell back to plain FJI: {exc} (trials too short for the "
                "estimation window or that never reach the trigger level)",
            )
        )
        details = {"leakage_z": [None, None], "residual_axes": [False, False]}
        return Isolation("afji", fji.unperturbed, fji.spectra, fji.cutoff_hz, details, warnings)
    if dropped:
        warnings.append(
            AnalysisWarning(
                "null_trials_dropped",
                f"{len(dropped)} unperturbed trial(s) left out of the null trials (first "
                f"{dropped[0]}): no trigger crossing with the estimation window inside the "
                "record",
            )
        )
    switch = z > z_max
    details = {"leakage_z": z.tolist(), "residual_axes": switch.tolist()}
    if not switch.any():
        return Isolation("afji", fji.unperturbed, fji.spectra, fji.cutoff_hz, details, warnings)
    residual = residual_jerks(ct)
    spectra_r = jerk_spectra(residual.unperturbed, residual.perturbed, ct.dt)
    warnings += cutoff_warnings(spectra_r, "residual jerks")
    cutoff = np.where(switch, spectra_r.cutoff_hz, fji.cutoff_hz)
    jerks = [np.where(switch, r, j) for r, j in zip(residual.perturbed, ct.jerk, strict=True)]
    iso = unperturbed_from_feedback_jerk(ct, jerks, cutoff, apparatus)
    return Isolation("afji", iso, fji.spectra, cutoff, details, warnings)


def isolate_afji(ct: ConditionedTask, context: IsolationContext) -> Isolation:
    """afji as a registered method (:func:`adaptive_feedback_jerk_isolation`).

    Needs the context's session and estimation interval (its null trials); it
    chooses its own cut-offs.
    """
    if context.session is None or context.n_est is None:
        raise ValueError("adaptive FJI needs the session and the estimation interval")
    if context.cutoff_hz is not None:
        raise ValueError("adaptive FJI chooses its cut-offs; fixed cut-offs need fji")
    return adaptive_feedback_jerk_isolation(ct, context.apparatus, context.session, context.n_est)
