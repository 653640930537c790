"""Plausibility of an analysis result: warnings for estimates no arm can have.

The analysis always returns numbers; these checks say when the numbers cannot
be an arm's impedance, so that an absurd value is never reported silently.
Each check gives an :class:`AnalysisWarning` with a stable ``code`` and a
message that says what to look at. What the model implies:

- **Inertia** (eq 12-13): ``M_q(q) = [[pi1 + pi2 + 2 pi3 c2, pi2 + pi3 c2],
  [pi2 + pi3 c2, pi2]]``. Eq 12 with positive masses, lengths and moments of
  inertia gives ``pi1 > 0``, ``pi2 > 0``, ``pi3 > 0`` and ``pi1 pi2 > pi3^2``
  (``det M_q = pi1 pi2 - pi3^2 cos^2 q2``), so ``M_q`` is positive definite at
  every elbow angle. ``inertia_not_pd`` reports where it is not at the
  session's own postures; ``pi_sign`` and ``pi_inconsistent`` where no
  masses and inertias give the estimate.
- **Damping and stiffness** (eq 17, 36-38): the involuntary impedance of a
  passive-like arm dissipates and restores, so the symmetric parts of D and
  K are positive definite (``damping_not_pd``, ``stiffness_not_pd``). K is
  constrained positive semi-definite (K = L L^T), so a collapse shows as a
  (numerically) zero eigenvalue rather than a negative one.
- **Identifiability**: a stiffness diagonal smaller than its spread over the
  sliding windows (``stiffness_below_spread``) is not distinguishable from
  zero by this session.
- **Agreement with the joint fit** (``isolation_disagreement``): the
  session's D and K are estimated a second time by the joint fit of
  :mod:`hapticlab.analysis.joint_fit` (GOM's reference with per-trial
  nuisance torques; within 10 % of the truth on every case of the independent
  test bed); a method whose D or K differs from it by more than
  :data:`DISAGREEMENT` (mean relative difference over the elements) has
  likely failed to isolate the unperturbed movement. This catches what the
  checks above cannot: a positive definite, well-identified and wrong
  estimate (docs/robustness.md).
- **Finite values** (``non_finite``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

PD_RTOL = 1e-6
"""An eigenvalue at or below this fraction of the largest counts as zero."""

DISAGREEMENT = 0.5
"""Mean relative difference of D or K from the joint fit's above which a method is warned of
(docs/robustness.md: the real methods' errors below it are those of working isolations)."""


@dataclass(frozen=True)
class AnalysisWarning:
    """Something the reader of an estimate must know: a fallback taken or an implausible value.

    Attributes
    ----------
    code : str
        Stable identifier (e.g. ``"damping_not_pd"``, ``"cutoff_fallback"``).
    message : str
        One sentence: what happened and what to look at.
    """

    code: str
    message: str

    def as_dict(self) -> dict:
        return {"code": self.code, "message": self.message}


def _fmt(a: np.ndarray) -> str:
    return "[" + ", ".join(f"{v:.4g}" for v in np.ravel(a)) + "]"


def _min_eig(matrix: np.ndarray) -> tuple[float, float]:
    """Smallest and largest eigenvalue of the symmetric part of a 2x2 matrix."""
    vals = np.linalg.eigvalsh(0.5 * (matrix + matrix.T))
    return float(vals[0]), float(vals[-1])


def inertia_warnings(pi: np.ndarray, q2: np.ndarray | None = None) -> list[AnalysisWarning]:
    """Checks of pi against eq 12-13 (module docstring).

    Parameters
    ----------
    pi : (3,) array
        Base inertial parameters, kg m^2.
    q2 : array, optional
        Elbow angles (rad) of the session's postures, where ``M_q`` must be
        positive definite.
    """
    pi = np.asarray(pi, dtype=float)
    if not np.all(np.isfinite(pi)):
        return [AnalysisWarning("non_finite", f"pi = {_fmt(pi)} is not finite")]
    out = []
    bad = [f"pi{k + 1} = {pi[k]:.4g}" for k in range(3) if pi[k] <= 0.0]
    if bad:
        out.append(
            AnalysisWarning(
                "pi_sign",
                f"{', '.join(bad)} kg m^2: eq 12 makes every base inertial parameter positive; "
                "check the static task's force and position records",
            )
        )
    elif pi[0] * pi[1] <= pi[2] ** 2:
        out.append(
            AnalysisWarning(
                "pi_inconsistent",
                f"pi1 pi2 = {pi[0] * pi[1]:.4g} <= pi3^2 = {pi[2] ** 2:.4g}: no positive masses "
                "and inertias give this pi (eq 12); the inertia matrix is singular at some "
                "elbow angle",
            )
        )
    if q2 is not None and np.size(q2):
        c2 = np.cos(np.asarray(q2, dtype=float))
        det = pi[0] * pi[1] - (pi[2] * c2) ** 2
        if pi[1] <= 0.0 or np.any(det <= 0.0):
            out.append(
                AnalysisWarning(
                    "inertia_not_pd",
                    "the inertia matrix M_q(q) of eq 13 with this pi is not positive definite "
                    "at the session's postures (an arm's inertia always is); the static-task "
                    "estimate is not usable",
                )
            )
    return out


def impedance_warnings(
    D: np.ndarray, K: np.ndarray, K_sd: np.ndarray | None = None
) -> list[AnalysisWarning]:
    """Checks of the mean damping and stiffness over windows (module docstring).

    Parameters
    ----------
    D, K : (2, 2) arrays
        N m s/rad and N m/rad.
    K_sd : (2, 2) array, optional
        Spread of K over the sliding windows.
    """
    D, K = np.asarray(D, dtype=float), np.asarray(K, dtype=float)
    bad = [name for name, m in (("D", D), ("K", K)) if not np.all(np.isfinite(m))]
    if bad:
        return [AnalysisWarning("non_finite", f"{' and '.join(bad)} not finite")]
    out = []
    lo, hi = _min_eig(D)
    if lo <= PD_RTOL * max(abs(hi), 0.0):
        out.append(
            AnalysisWarning(
                "damping_not_pd",
                f"damping D = {_fmt(D)} N m s/rad is not positive definite (smallest "
                f"eigenvalue of its symmetric part {lo:.3g}): the isolation of the unperturbed "
                "movement has likely failed; compare --method mfji or gom and look at esd.png "
                "and variational.png of --report",
            )
        )
    lo, hi = _min_eig(K)
    d_lo, d_hi = _min_eig(D)
    # a stiffness whose torque over ~0.1 s is below 0.1 % of the damping's is zero
    floor = max(PD_RTOL * abs(hi), 1e-2 * max(d_hi, 0.0))
    if lo <= floor:
        out.append(
            AnalysisWarning(
                "stiffness_not_pd",
                f"stiffness K = {_fmt(K)} N m/rad is not positive definite (smallest "
                f"eigenvalue {lo:.3g}): K has collapsed onto the positive semi-definite "
                "constraint; the high-pass cut-off may be too high for the stiffness response "
                "(compare --method mfji, or --cutoff with lower values)",
            )
        )
    if K_sd is not None:
        K_sd = np.asarray(K_sd, dtype=float)
        small = [
            f"K{i + 1}{i + 1} = {K[i, i]:.3g} (SD {K_sd[i, i]:.3g})"
            for i in range(2)
            if np.isfinite(K_sd[i, i]) and K_sd[i, i] > 0.0 and abs(K[i, i]) < K_sd[i, i]
        ]
        if small:
            out.append(
                AnalysisWarning(
                    "stiffness_below_spread",
                    f"{', '.join(small)} N m/rad: smaller than its spread over the sliding "
                    "windows, so not distinguishable from zero in this session",
                )
            )
    return out


def relative_difference(matrix: np.ndarray, reference: np.ndarray, symmetric: bool) -> float:
    """Mean of ``|m - r| / |r|`` over the elements (the three distinct ones if ``symmetric``)."""
    m, r = np.asarray(matrix, dtype=float), np.asarray(reference, dtype=float)
    idx = [(0, 0), (0, 1), (1, 1)] if symmetric else [(0, 0), (0, 1), (1, 0), (1, 1)]
    return float(np.mean([abs(m[i] - r[i]) / max(abs(r[i]), 1e-12) for i in idx]))


def disagreement_warnings(
    method: str, D: np.ndarray, K: np.ndarray, D_joint: np.ndarray, K_joint: np.ndarray
) -> list[AnalysisWarning]:
    """``isolation_disagreement`` if D or K differ from the joint fit's by more than
    :data:`DISAGREEMENT` (module docstring).

    Parameters
    ----------
    method : str
        The method that gave ``D`` and ``K`` (for the message).
    D, K : (2, 2) arrays
        Its mean damping (N m s/rad) and stiffness (N m/rad) over windows.
    D_joint, K_joint : (2, 2) arrays
        The joint fit's of the same session.
    """
    if not all(np.all(np.isfinite(a)) for a in (D, K, D_joint, K_joint)):
        return []
    dD = relative_difference(D, D_joint, symmetric=False)
    dK = relative_difference(K, K_joint, symmetric=True)
    if max(dD, dK) <= DISAGREEMENT:
        return []
    return [
        AnalysisWarning(
            "isolation_disagreement",
            f"{method}'s D and K differ from the joint fit's (--method jfit) of this session by "
            f"{dD:.0%} and {dK:.0%} (mean over the elements): its isolation of the unperturbed "
            "movement has likely failed; compare --method jfit",
        )
    ]
