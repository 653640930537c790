"""Residual feedback jerk isolation (rfji): FJI after removing the mean movement's jerk.

FJI (section 2.2.1) separates the feedback jerk from the voluntary jerk by
frequency alone: the high-pass cut-off (eq 24) must sit above the voluntary
movement's band and below the feedback's. For fast movements (T_mov = 1 s)
those bands overlap and FJI loses to GOM (the paper's Table 1B). Most of the
voluntary jerk, however, is common to all reaches: rfji subtracts from every
whole jerk record the mean jerk of the task's unperturbed records, aligned in
time at the trigger crossing (where the perturbation onset lies), and runs FJI
unchanged on the residual:

1. ``r_i(t) = j_i(t) - mean_m j_m(t - c_i + c_m)``, ``c`` the fractional
   sample of each record's trigger crossing (ConditionedTask.crossing,
   up_crossing); records are at rest outside their extent (jerk 0);
2. the cut-offs by eq 24 from the ESDs (eq 23) of the residuals of the
   perturbed and unperturbed records (each unperturbed record left out of its
   own mean);
3. the residuals high-passed and integrated from window sample 0 exactly as
   FJI does (eq 24 ff.); ``u_ext*`` by eq 25-26.

Since the mean jerk is the same for every trial, what the high-pass must
separate from the feedback jerk is only the trial-to-trial variation. In
simulation-design sessions a perturbed trial's twin shares its noise and is
left out of its mean.

Assumptions: every reach of the task has the same target and duration up to
trial-to-trial variation (true for one block design); the trigger fires at
one x2 level, inferred from the records (conditioning.trigger_level). It
fails like FJI when the feedback and trial-to-trial variation share a band,
and it is no better than FJI when the mean is a poor model of the trials
(e.g. reaches to different targets mixed in one task).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hapticlab.analysis.conditioning import ConditionedTask
from hapticlab.analysis.isolation import (
    Isolation,
    IsolationContext,
    unperturbed_from_feedback_jerk,
)
from hapticlab.analysis.spectra import cutoff_warnings, jerk_spectra
from hapticlab.session.model import Apparatus

CUTOFF_RULES = ("residual", "max")
"""``residual``: eq 24 on the residual ESDs; ``max``: per axis the larger of
that and FJI's eq-24 cut-off on the raw jerks."""


@dataclass
class ResidualJerks:
    """Jerks of a task's records minus the aligned mean unperturbed jerk (m/s^3).

    Attributes
    ----------
    perturbed : list of (N_i, 2) arrays
        Residual of each perturbed record (its twin left out of the mean).
    unperturbed : list of (N_m, 2) arrays
        Residual of each unperturbed record (itself left out).
    """

    perturbed: list
    unperturbed: list


def _aligned(record: np.ndarray, crossing: float, rel: np.ndarray) -> np.ndarray:
    """``record`` read at ``crossing + rel`` samples (linear interpolation, 0 outside)."""
    grid = np.arange(record.shape[0], dtype=float)
    return np.stack(
        [np.interp(rel + crossing, grid, record[:, a], left=0.0, right=0.0) for a in range(2)],
        axis=1,
    )


def residual_jerks(ct: ConditionedTask) -> ResidualJerks:
    """Residual jerks of step 1 (module docstring) for every record of a dynamic task.

    The unperturbed records are put on one grid of integer samples relative
    to their crossings and summed; each record then reads the sum (minus the
    record left out) at its own fractional offset.

    Raises
    ------
    ValueError
        Without unperturbed trials or crossings, or if fewer than two
        unperturbed trials reach the trigger.
    """
    if ct.crossing is None or ct.up_crossing is None or not ct.up_jerk:
        raise ValueError(
            f"residual jerk isolation needs unperturbed {ct.task} trials and trigger crossings"
        )
    use = np.flatnonzero(~np.isnan(ct.up_crossing))
    if use.size < 2:
        raise ValueError(
            f"residual jerk isolation needs two unperturbed {ct.task} trials that reach the "
            f"trigger level x{ct.trigger_axis + 1} = {ct.trigger_sign * ct.trigger_x2:.4f} m; "
            f"{use.size} do"
        )
    records = [ct.up_jerk[k] for k in use]
    cross = ct.up_crossing[use]
    lengths = [r.shape[0] for r in ct.jerk + ct.up_jerk]
    all_cross = np.concatenate([ct.crossing, cross])
    lo = int(np.floor(-all_cross.max())) - 2
    hi = int(np.ceil(max(lengths) - all_cross.min())) + 2
    rel = np.arange(lo, hi + 1, dtype=float)
    on_grid = np.stack([_aligned(r, c, rel) for r, c in zip(records, cross, strict=True)])
    total = on_grid.sum(axis=0)
    pos = {int(ct.up_index[k]): j for j, k in enumerate(use)}

    def residual(record: np.ndarray, crossing: float, leave_out: int | None) -> np.ndarray:
        s, count = total, len(records)
        if leave_out is not None:
            s, count = total - on_grid[leave_out], count - 1
        mean = _aligned(s / count, -lo, np.arange(record.shape[0]) - crossing)
        return record - mean

    pert = [
        residual(j, c, pos.get(int(t)))
        for j, c, t in zip(ct.jerk, ct.crossing, ct.twin, strict=True)
    ]
    unpert = [
        residual(j, c, pos[int(i)])
        for j, c, i in zip(ct.up_jerk, ct.up_crossing, ct.up_index, strict=True)
        if int(i) in pos
    ]
    return ResidualJerks(pert, unpert)


def residual_jerk_isolation(
    ct: ConditionedTask,
    apparatus: Apparatus,
    cutoff_hz: np.ndarray | None = None,
    cutoff_rule: str = "residual",
) -> Isolation:
    """Residual feedback jerk isolation (module docstring; FJI of section 2.2.1 on residuals).

    Parameters
    ----------
    ct : ConditionedTask
        A dynamic task with unperturbed trials (``crossing``, ``up_crossing``).
    apparatus : Apparatus
    cutoff_hz : (2,) array, optional
        Fixed per-axis cut-offs in Hz instead of eq 24.
    cutoff_rule : {"residual", "max"}
        See :data:`CUTOFF_RULES`.
    """
    if cutoff_rule not in CUTOFF_RULES:
        raise ValueError(f"unknown cut-off rule {cutoff_rule!r}; known: {', '.join(CUTOFF_RULES)}")
    residual = residual_jerks(ct)
    spectra = None
    if cutoff_hz is None:
        spectra = jerk_spectra(residual.unperturbed, residual.perturbed, ct.dt)
        cutoff_hz = spectra.cutoff_hz
        if cutoff_rule == "max":
            raw = jerk_spectra(ct.up_jerk, ct.jerk, ct.dt).cutoff_hz
            cutoff_hz = np.maximum(cutoff_hz, raw)
    # the high-passed residual is perturbed - unperturbed = -Delta jerk, as in FJI
    iso = unperturbed_from_feedback_jerk(ct, residual.perturbed, cutoff_hz, apparatus)
    name = "rfji" if cutoff_rule == "residual" else f"rfji_{cutoff_rule}"
    cut = np.asarray(cutoff_hz, dtype=float)
    return Isolation(name, iso, spectra, cut, warnings=cutoff_warnings(spectra, "residual jerks"))


def isolate_rfji(ct: ConditionedTask, context: IsolationContext) -> Isolation:
    """rfji as a registered method (:func:`residual_jerk_isolation`, cut-offs by eq 24)."""
    return residual_jerk_isolation(ct, context.apparatus, context.cutoff_hz)
