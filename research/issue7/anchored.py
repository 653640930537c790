"""Derivative-anchored reference: a third isolation method beside FJI and GOM (issue 7).

The unperturbed movement of a perturbed trial is estimated as

1. the **mean reference** ``r(t)``: the mean of the task's unperturbed trials
   (``source="unperturbed"``), each aligned in time at its trigger crossing
   (the fractional sample where the hand's x2 first reaches the trigger,
   from the raw positions; linear interpolation between the samples of the
   Savitzky-Golay-filtered kinematics), evaluated at the same time from the
   crossing as each sample of the perturbed trial's window; or the mean of
   the perturbed trials' windows aligned at onset, as GOM averages
   (``source="perturbed"``; the perturbation responses cancel over the
   directions);
2. plus a **quadratic correction** ``c0 + c1 t + c2 t^2 / 2`` that matches the
   perturbed trial's position, velocity and acceleration at the reference
   instant (window sample 0, half a Savitzky-Golay window before the onset:
   the last sample the perturbation does not reach through the filter, see
   ``ConditionedTask.lead``)::

       c0 = x(0) - r(0),  c1 = xd(0) - rd(0),  c2 = xdd(0) - rdd(0)
       x*   = r   + c0 + c1 t + c2 t^2 / 2
       xd*  = rd  + c1 + c2 t
       xdd* = rdd + c2

   with ``t`` from window sample 0. All of ``x, xd, xdd`` of both the trial
   and the reference come from the pipeline's one Savitzky-Golay filter
   (:func:`hapticlab.analysis.conditioning._window_kinematics`), so the
   derivative chain holds exactly between them.

If the trial's unperturbed movement is ``u(t) = r(t) + d(t)``, the estimate's
error is the Taylor remainder of ``d`` beyond second order:
``d(t) - d(0) - d'(0) t - d''(0) t^2/2 ~ d'''(0) t^3 / 6``: only the
trial-to-trial variation's third and higher derivatives over the ~126 ms
window remain. No cut-off frequency is involved.

The unperturbed force is eq 25-26 applied to the estimate (admittance mode),
as for FJI and GOM.

In simulation-design sessions (twins) a perturbed trial's own twin is left out
of its mean reference (it shares the trial's noise: including it would leak
the truth with weight 1/m).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hapticlab import design
from hapticlab.analysis.conditioning import (  # trigger_crossing: now in the package
    ConditionedTask,
    Kinematics,
    _window_kinematics,
    trigger_crossing,
)
from hapticlab.analysis.isolation import Isolation, _with_force
from hapticlab.session.model import Apparatus, Session

SOURCES = ("unperturbed", "perturbed")
MARGIN = 2
"""Extra grid samples on each side of the aligned unperturbed windows."""


@dataclass
class AlignedTrials:
    """Trials' kinematics on a common time grid relative to their trigger crossing.

    Attributes
    ----------
    index : (m,) int array
        Execution index of each trial.
    crossing : (m,) array
        Fractional record sample of the trigger crossing.
    rel0 : int
        Grid sample 0 is ``rel0`` samples after the crossing.
    kin : Kinematics
        (m, G, 2) arrays; grid sample ``k`` is at ``crossing + rel0 + k``.
    jerk : (m, G, 2) array or None
        Savitzky-Golay jerk on the same grid (from ``ct.up_jerk``).
    """

    index: np.ndarray
    crossing: np.ndarray
    rel0: int
    kin: Kinematics
    jerk: np.ndarray | None = None


def _interp_rows(a: np.ndarray, start: np.ndarray, n: int) -> np.ndarray:
    """Rows of ``a`` (m, N, 2) linearly interpolated at ``start[i] + k``, k < n."""
    base = np.floor(start).astype(int)
    frac = (start - base)[:, None, None]
    idx = base[:, None] + np.arange(n)[None, :]
    rows = np.arange(a.shape[0])[:, None]
    return (1.0 - frac) * a[rows, idx] + frac * a[rows, idx + 1]


def align_unperturbed(
    session: Session,
    ct: ConditionedTask,
    trigger_x2: float = design.DYNAMIC_TRIGGER_X2,
    margin: int = MARGIN,
) -> AlignedTrials:
    """Kinematics of the task's unperturbed trials aligned at their trigger crossing.

    The grid covers ``[-lead - margin, n_window - lead + margin]`` samples from
    the crossing, enough for every perturbed window (whose sample 0 lies
    between ``lead + 1`` and ``lead`` samples before its crossing).
    Filtering is the pipeline's (:func:`_window_kinematics`, same window).
    """
    shoulder = session.arm.shoulder
    trials = [t for t in session.trials(ct.task) if not t.perturbed]
    if not trials:
        raise ValueError(f"the {ct.task} task has no unperturbed trials to average")
    cross = np.array([trigger_crossing(t.x[:, 1] - shoulder[1], trigger_x2) for t in trials])
    if np.any(np.isnan(cross)):
        raise ValueError("an unperturbed trial never reaches the trigger")
    rel0 = -ct.lead - margin
    G = ct.n_window + 2 * margin + 1
    starts = np.floor(cross).astype(int) + rel0
    kin, _ = _window_kinematics(trials, session, starts, G + 1, ct.sg_window)
    frac = cross - np.floor(cross)
    out = [_interp_rows(getattr(kin, k), frac, G) for k in ("x", "xd", "xdd", "u_ext")]
    index = np.array([t.index for t in trials])
    jerk = None
    if ct.up_jerk and np.array_equal(index, ct.up_index):
        jerk = np.stack(
            [
                _interp_rows(j[None, s : s + G + 1], np.array([f]), G)[0]
                for j, s, f in zip(ct.up_jerk, starts, frac, strict=True)
            ]
        )
    return AlignedTrials(index, cross, rel0, Kinematics(*out), jerk)


def perturbed_crossings(
    session: Session, ct: ConditionedTask, trigger_x2: float = design.DYNAMIC_TRIGGER_X2
) -> np.ndarray:
    """Fractional trigger crossing of each perturbed trial (raw positions before onset)."""
    shoulder = session.arm.shoulder
    by_index = {t.index: t for t in session.trials(ct.task)}
    out = np.empty(ct.n_perturbed)
    for i, (idx, onset) in enumerate(zip(ct.index, ct.onset, strict=True)):
        x2 = by_index[int(idx)].x[: int(onset) + 1, 1] - shoulder[1]
        c = trigger_crossing(x2, trigger_x2)
        out[i] = float(onset) if np.isnan(c) else c
    return out


def anchor(
    ref: Kinematics,
    actual: Kinematics,
    dt: float,
    order: int = 2,
    jerk_gap: np.ndarray | None = None,
) -> Kinematics:
    """Add the polynomial correction that matches ``actual`` at window sample 0.

    ``order`` 2 anchors position, velocity and acceleration (the method);
    1 position and velocity; 0 position only; 3 also the jerk, for which
    ``jerk_gap`` (n, 2), the trial's jerk minus the reference's at sample 0,
    is needed. Returns positions, velocities, accelerations (``u_ext`` of
    ``ref`` is passed through unchanged).
    """
    t = (np.arange(ref.x.shape[1]) * dt)[None, :, None]
    c0 = actual.x[:, :1] - ref.x[:, :1]
    c1 = actual.xd[:, :1] - ref.xd[:, :1] if order >= 1 else 0.0 * c0
    c2 = actual.xdd[:, :1] - ref.xdd[:, :1] if order >= 2 else 0.0 * c0
    c3 = jerk_gap[:, None, :] if order >= 3 else 0.0 * c0
    return Kinematics(
        ref.x + c0 + c1 * t + c2 * t**2 / 2 + c3 * t**3 / 6,
        ref.xd + c1 + c2 * t + c3 * t**2 / 2,
        ref.xdd + c2 + c3 * t,
        ref.u_ext,
    )


def mean_reference(
    aligned: AlignedTrials,
    offset: np.ndarray,
    n: int,
    exclude: np.ndarray | None = None,
) -> Kinematics:
    """Mean of the aligned trials at ``offset[i] + k`` samples from the crossing, k < n.

    ``exclude[i]``: execution index left out of trial i's mean (-1 for none).
    """
    m = aligned.index.size
    pos = {int(ix): j for j, ix in enumerate(aligned.index)}
    start = offset - aligned.rel0
    if np.any(start < 0) or np.any(start + n >= aligned.kin.x.shape[1]):
        raise ValueError("perturbed windows reach outside the aligned unperturbed grid")
    out = []
    for key in ("x", "xd", "xdd", "u_ext"):
        a = getattr(aligned.kin, key)
        total = a.sum(axis=0)
        rows = np.broadcast_to(total, (offset.size,) + total.shape).copy()
        count = np.full(offset.size, m, dtype=float)
        if exclude is not None:
            for i, e in enumerate(exclude):
                j = pos.get(int(e))
                if j is not None:
                    rows[i] -= a[j]
                    count[i] -= 1
        rows /= count[:, None, None]
        out.append(_interp_rows(rows, start, n))
    return Kinematics(*out)


def _mean_jerk_at0(aligned: AlignedTrials, offset: np.ndarray, exclude: np.ndarray) -> np.ndarray:
    """Mean aligned unperturbed jerk at each trial's window sample 0, (n, 2)."""
    pos = {int(ix): j for j, ix in enumerate(aligned.index)}
    start = offset - aligned.rel0
    per = np.stack([_interp_rows(aligned.jerk, np.full(aligned.index.size, s), 1)[:, 0] for s in start])
    out = np.empty((offset.size, 2))
    for i in range(offset.size):
        keep = np.ones(aligned.index.size, bool)
        j = pos.get(int(exclude[i])) if exclude is not None else None
        if j is not None:
            keep[j] = False
        out[i] = per[i, keep].mean(axis=0)
    return out


def anchored_reference(
    ct: ConditionedTask,
    apparatus: Apparatus,
    aligned: AlignedTrials | None = None,
    crossing: np.ndarray | None = None,
    source: str = "unperturbed",
    order: int = 2,
) -> Isolation:
    """Derivative-anchored reference (module docstring).

    Parameters
    ----------
    ct : ConditionedTask
    apparatus : Apparatus
    aligned : AlignedTrials
        The task's unperturbed trials aligned at their crossing
        (:func:`align_unperturbed`); needed for ``source="unperturbed"``.
    crossing : (n,) array, optional
        Fractional trigger crossing of each perturbed trial; default its onset
        sample (integer alignment).
    source : {"unperturbed", "perturbed"}
        What the mean reference averages.
    order : int
        Highest derivative anchored (2: position, velocity, acceleration).
    """
    w = ct.window
    n = ct.n_window
    if source == "unperturbed":
        if aligned is None:
            raise ValueError("the unperturbed source needs the aligned unperturbed trials")
        cross = ct.onset.astype(float) if crossing is None else np.asarray(crossing, float)
        # window sample 0 of trial i is (onset - lead) - crossing samples from its crossing
        offset = (ct.onset - ct.lead) - cross
        ref = mean_reference(aligned, offset, n, ct.twin)
        if order >= 3:
            if aligned.jerk is None:
                raise ValueError("jerk anchoring needs the unperturbed jerks")
            ref_jerk = _mean_jerk_at0(aligned, offset, ct.twin)
    elif source == "perturbed":
        if order >= 3:
            jw = np.stack([j[s] for j, s in zip(ct.jerk, ct.window_start, strict=True)])
            ref_jerk = np.broadcast_to(jw.mean(axis=0), jw.shape)
        ref = Kinematics(
            *(
                np.broadcast_to(getattr(w, k).mean(axis=0, keepdims=True), w.x.shape)
                for k in ("x", "xd", "xdd", "u_ext")
            )
        )
    else:
        raise ValueError(f"unknown source {source!r}; known: {', '.join(SOURCES)}")
    gap = None
    if order >= 3:
        own = np.stack([j[s] for j, s in zip(ct.jerk, ct.window_start, strict=True)])
        gap = own - ref_jerk
    est = anchor(ref, w, ct.dt, order, gap)
    name = "anc" if source == "unperturbed" else "ancg"
    return Isolation(name, _with_force(ct, est.x, est.xd, est.xdd, apparatus))


# --- variant: FJI on the residual from the aligned mean movement ------------------------------


def aligned_mean_records(
    targets: list[np.ndarray],
    target_cross: np.ndarray,
    sources: list[np.ndarray],
    source_cross: np.ndarray,
    exclude: np.ndarray | None = None,
) -> list[np.ndarray]:
    """For each target record, the mean of the source records aligned at the trigger crossing.

    Source ``m`` is read at ``k + source_cross[m] - target_cross[i]`` (linear
    interpolation, zero outside the source record: jerks of records at rest).
    ``exclude[i]`` is the position of a source left out for target ``i`` (-1: none).
    """
    out = []
    for i, (tgt, ct_i) in enumerate(zip(targets, target_cross, strict=True)):
        k = np.arange(tgt.shape[0], dtype=float)
        acc = np.zeros_like(tgt, dtype=float)
        count = 0
        for m, (src, cm) in enumerate(zip(sources, source_cross, strict=True)):
            if exclude is not None and exclude[i] == m:
                continue
            grid = np.arange(src.shape[0], dtype=float)
            for a in range(tgt.shape[1]):
                acc[:, a] += np.interp(k + cm - ct_i, grid, src[:, a], left=0.0, right=0.0)
            count += 1
        out.append(acc / count)
    return out


@dataclass
class ResidualJerks:
    """Jerks of a task's records minus the aligned mean unperturbed jerk.

    Attributes
    ----------
    perturbed : list of (N_i, 2) arrays
        Residual jerk of each perturbed record (its twin left out of the mean).
    unperturbed : list of (N_m, 2) arrays
        Residual jerk of each unperturbed record (itself left out).
    """

    perturbed: list
    unperturbed: list


def residual_jerks(ct: ConditionedTask, aligned: AlignedTrials, crossing: np.ndarray) -> ResidualJerks:
    """Residual jerks for :func:`residual_jerk_isolation` (whole records)."""
    pos = {int(ix): j for j, ix in enumerate(aligned.index)}
    twin_pos = np.array([pos.get(int(t), -1) for t in ct.twin])
    mean_p = aligned_mean_records(ct.jerk, crossing, ct.up_jerk, aligned.crossing, twin_pos)
    mean_u = aligned_mean_records(
        ct.up_jerk, aligned.crossing, ct.up_jerk, aligned.crossing, np.arange(len(ct.up_jerk))
    )
    return ResidualJerks(
        [j - r for j, r in zip(ct.jerk, mean_p, strict=True)],
        [j - r for j, r in zip(ct.up_jerk, mean_u, strict=True)],
    )


def residual_jerk_isolation(
    ct: ConditionedTask,
    apparatus: Apparatus,
    residual: ResidualJerks,
    cutoff_hz: np.ndarray | None = None,
):
    """FJI (eq 24 cut-offs, same high-pass and integration) on residual jerks.

    The aligned mean movement is subtracted from the jerk before the
    high-pass, so the filter only has to separate the feedback jerk from the
    trial-to-trial variation, not from the movement itself.
    Returns ``(Isolation, JerkSpectra or None)``.
    """
    from hapticlab.analysis.isolation import highpass_filtfilt, integrate_from_onset
    from hapticlab.analysis.spectra import jerk_spectra

    spectra = None
    if cutoff_hz is None:
        spectra = jerk_spectra(residual.unperturbed, residual.perturbed, ct.dt)
        cutoff_hz = spectra.cutoff_hz
    hp = highpass_filtfilt(residual.perturbed, np.asarray(cutoff_hz), 1.0 / ct.dt)
    n = ct.n_window
    jerk_fb = np.stack([h[o : o + n] for h, o in zip(hp, ct.window_start, strict=True)])
    d_xdd, d_xd, d_x = integrate_from_onset(-jerk_fb, ct.dt)
    w = ct.window
    iso = _with_force(ct, w.x + d_x, w.xd + d_xd, w.xdd + d_xdd, apparatus)
    return Isolation("rfji", iso, spectra, np.asarray(cutoff_hz, dtype=float)), spectra


# --- null-trial calibration -------------------------------------------------------------------


def null_task(session: Session, ct: ConditionedTask, aligned: AlignedTrials) -> ConditionedTask:
    """The task's unperturbed trials as "perturbed" trials with a pseudo-onset at the trigger.

    Pseudo-onset: the first sample at or after the trigger crossing (the
    simulator's and the trigger's rule). Their true variational dynamics are
    zero, so any isolation method run on this task measures its own error.
    ``twin`` is each trial's own index, so :func:`anchored_reference` leaves
    the trial out of its own mean. Jerks are the unperturbed jerks; there are
    no unperturbed trials of the null task (FJI needs fixed cut-offs, e.g.
    those of the real task).
    """
    up = [t for t in session.trials(ct.task) if not t.perturbed]
    pseudo = np.ceil(aligned.crossing - 1e-9).astype(int)
    win, up_force = _window_kinematics(up, session, pseudo - ct.lead, ct.n_window, ct.sg_window)
    n = len(up)
    return ConditionedTask(
        task=ct.task,
        mode=ct.mode,
        dt=ct.dt,
        index=aligned.index.copy(),
        onset=pseudo,
        angle=np.full(n, np.nan),
        block=np.array([t.block for t in up]),
        posture=np.full((n, 2), np.nan),
        twin=aligned.index.copy(),
        lead=ct.lead,
        window=win,
        u_pert=up_force,
        jerk=list(ct.up_jerk),
        up_index=np.zeros(0, dtype=int),
        up_jerk=[],
        twin_window=None,
        sg_window=ct.sg_window,
    )


def null_errors(null: ConditionedTask, iso: Isolation, n_est: int) -> dict[str, dict[str, np.ndarray]]:
    """Error of an isolation run on :func:`null_task` over the estimation interval.

    Returns per signal (``x, xd, xdd, u_ext``): ``rms`` (2,) per axis over
    trials and samples, ``bias`` (2,) mean error, ``bias_se`` (2,) its
    standard error over trials, ``rms_t`` (W, 2) RMS over trials per sample
    (a data-driven error band for the isolated variational kinematics).
    """
    sl = slice(null.lead, null.lead + n_est)
    out = {}
    for k in ("x", "xd", "xdd", "u_ext"):
        err = (getattr(iso.unperturbed, k) - getattr(null.window, k))[:, sl]
        per_trial = err.mean(axis=1)
        out[k] = {
            "rms": np.sqrt((err**2).mean(axis=(0, 1))),
            "bias": err.mean(axis=(0, 1)),
            "bias_se": per_trial.std(axis=0, ddof=1) / np.sqrt(err.shape[0]),
            "rms_t": np.sqrt((err**2).mean(axis=0)),
        }
    return out
