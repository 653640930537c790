"""Null trials: a session's unperturbed reaches with a pseudo-onset, to measure isolation error.

An unperturbed reach crosses the trigger level like a perturbed one, but
nothing perturbs it: its true variational dynamics are zero (Delta x =
Delta xd = Delta xdd = Delta u_ext = 0). Running an isolation method on such
trials, with a pseudo-onset at the first sample at or after the crossing (the
trigger's own rule), measures that method's error on the session's own data,
per axis and per signal (issue 7). What it cannot show is how a method
distorts a real feedback response (FJI's high-pass removes part of it below
its cut-off): for fji and rfji the null error is a lower bound of the error on
perturbed trials.

The perturbed trials' cut-offs are kept fixed (the null task has no
unperturbed trials of its own for eq 24); each null trial is left out of its
own reference where a method averages unperturbed trials (rfji).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hapticlab.analysis.choices import method_info
from hapticlab.analysis.conditioning import ConditionedTask, window_kinematics
from hapticlab.analysis.isolation import Isolation, IsolationContext, isolate
from hapticlab.session.model import Apparatus, Session

SIGNALS = ("x", "xd", "xdd", "u_ext")


@dataclass
class NullError:
    """Error of one isolation method on null trials over the estimation interval.

    Each entry maps a signal (``x`` m, ``xd`` m/s, ``xdd`` m/s^2, ``u_ext`` N)
    to a (2,) array per axis.

    Attributes
    ----------
    method : str
    rms : dict
        RMS over trials and samples.
    bias : dict
        Mean error over trials and samples.
    bias_se : dict
        Standard error of ``bias`` over trials (per-trial means).
    rms_t : dict
        (W, 2) RMS over trials per sample: an error band for the isolated
        variational kinematics.
    n_trials : int
    """

    method: str
    rms: dict
    bias: dict
    bias_se: dict
    rms_t: dict
    n_trials: int


class NullTrialError(ValueError):
    """Fewer than two unperturbed trials of the task can serve as null trials."""


def usable_null_trials(session: Session, ct: ConditionedTask) -> tuple[list, np.ndarray, list]:
    """The unperturbed trials that can be null trials, their pseudo-onsets, the others' names.

    A null trial needs a trigger crossing with the estimation window (and the
    filter's lead before it) inside its record; the trials that do not have
    one are left out (their names are returned, for the warning), the others
    kept.

    Returns
    -------
    trials : list of Trial
    pseudo : (m,) int array
        Pseudo-onset sample of each kept trial.
    dropped : list of str
        Names of the unperturbed trials left out.
    """
    if ct.up_crossing is None:
        raise NullTrialError("null trials need the trigger crossings of a dynamic task")
    up = [t for t in session.trials(ct.task) if not t.perturbed]
    trials, pseudo, dropped = [], [], []
    for t, c in zip(up, ct.up_crossing, strict=True):
        p = int(np.ceil(c - 1e-9)) if np.isfinite(c) else -1
        if not np.isfinite(c) or p < ct.lead or p - ct.lead + ct.n_window > t.n_samples:
            dropped.append(t.name)
            continue
        trials.append(t)
        pseudo.append(p)
    return trials, np.array(pseudo, dtype=int), dropped


def null_task(session: Session, ct: ConditionedTask) -> ConditionedTask:
    """The dynamic task's unperturbed trials as "perturbed" trials with a pseudo-onset.

    Unperturbed trials that never reach the trigger level, or whose window
    would leave the record, are left out (:func:`usable_null_trials`).

    Parameters
    ----------
    session : Session
    ct : ConditionedTask
        The conditioned dynamic task (its crossings, window length and filter).

    Raises
    ------
    NullTrialError
        If fewer than two unperturbed trials are usable.
    """
    trials, pseudo, dropped = usable_null_trials(session, ct)
    if len(trials) < 2:
        raise NullTrialError(
            f"null trials need two unperturbed {ct.task} trials that reach the trigger level "
            f"with the estimation window inside the record; {len(trials)} do"
        )
    up_pos = {int(i): k for k, i in enumerate(ct.up_index)}
    keep = [up_pos[t.index] for t in trials]
    window, u_pert = window_kinematics(
        trials, session, pseudo - ct.lead, ct.n_window, ct.sg_window, ct.force_source
    )
    index = np.array([t.index for t in trials])
    n = len(trials)
    return ConditionedTask(
        task=ct.task,
        mode=ct.mode,
        dt=ct.dt,
        index=index,
        onset=pseudo,
        angle=np.full(n, np.nan),
        block=np.array([t.block for t in trials]),
        posture=np.full((n, 2), np.nan),
        twin=index.copy(),  # left out of its own mean (rfji)
        lead=ct.lead,
        window=window,
        u_pert=u_pert,
        jerk=[ct.up_jerk[k] for k in keep],
        up_index=ct.up_index,
        up_jerk=ct.up_jerk,
        twin_window=None,
        sg_window=ct.sg_window,
        trigger_x2=ct.trigger_x2,
        crossing=ct.up_crossing[keep],
        up_crossing=ct.up_crossing,
        force_source=ct.force_source,
        trigger_axis=ct.trigger_axis,
        trigger_sign=ct.trigger_sign,
    )


def null_error(null: ConditionedTask, iso: Isolation, n_est: int) -> NullError:
    """Error of an isolation run on :func:`null_task` over ``n_est`` samples from the onset."""
    sl = slice(null.lead, null.lead + n_est)
    rms, bias, se, rms_t = {}, {}, {}, {}
    for k in SIGNALS:
        err = (getattr(iso.unperturbed, k) - getattr(null.window, k))[:, sl]
        per_trial = err.mean(axis=1)
        rms[k] = np.sqrt((err**2).mean(axis=(0, 1)))
        bias[k] = err.mean(axis=(0, 1))
        se[k] = per_trial.std(axis=0, ddof=1) / np.sqrt(err.shape[0])
        rms_t[k] = np.sqrt((err**2).mean(axis=0))
    return NullError(iso.method, rms, bias, se, rms_t, int(err.shape[0]))


def null_calibration(
    session: Session,
    ct: ConditionedTask,
    apparatus: Apparatus,
    method: str,
    cutoff_hz: np.ndarray | None,
    n_est: int,
) -> NullError:
    """Run ``method`` on the session's null trials and measure its error.

    A high-pass method (``MethodInfo.highpass``) runs at the perturbed trials'
    cut-offs, so it must accept fixed ones; a method that uses null trials
    itself or iterates with the estimate cannot be calibrated on them.

    Parameters
    ----------
    cutoff_hz : (2,) array or None
        The cut-offs the method used on the perturbed trials (fji, rfji).
    n_est : int
        Samples of the estimation interval (T_est = 115 ms).
    """
    info = method_info(method)
    if info.needs_null_trials or info.refines_with_estimate:
        raise ValueError(f"{method} uses null trials itself; it cannot be measured on them")
    null = null_task(session, ct)
    cut = None if cutoff_hz is None or not np.all(np.isfinite(cutoff_hz)) else cutoff_hz
    if info.highpass and cut is None:
        raise ValueError(f"{method} on null trials needs the perturbed trials' cut-offs")
    context = IsolationContext(apparatus, cut if info.highpass else None)
    return null_error(null, isolate(null, method, context), n_est)
