"""Model-corrected FJI (mfji): FJI's high-pass distortion removed with the estimated model.

FJI (section 2.2.1) takes the high-passed jerk of a perturbed record as the
feedback jerk ``-Delta x'''``. The high-pass removes the movement's jerk, but
also the low-frequency part of the feedback jerk itself: the isolated
variational kinematics are ``H(Delta)`` instead of ``Delta``, where ``H`` is
FJI's operator (zero-phase high-pass at the eq-24 cut-offs, then integration
from window sample 0). The loss grows with time after onset and is largest in
the position, so it biases the stiffness most: on the validation study it is
the larger part of FJI's stiffness error, larger than the movement FJI lets
through (``benchmarks/fji_error_sources.py``, docs/residual-jerk-isolation.md).

FJI is linear in the jerk record at fixed cut-offs, so the distortion of a
*known* variational response is computable: ``H(Delta) - Delta``. mfji
predicts the response with the impedance just estimated and removes its
distortion, then estimates again:

1. the base isolation, aFJI (:mod:`hapticlab.analysis.adaptive`; FJI where
   nothing leaks; FJI when the cut-offs are fixed), and the estimates
   ``D, K`` from it (eq 36-38);
2. the estimated model (eq 1 with ``pi``, the impedance of eq 17, coupled to
   the admittance by eq 25-26; :mod:`hapticlab.analysis.coupled_model`)
   simulated along the current unperturbed estimate from window sample 0
   over ``T_est`` plus :data:`HORIZON_S`, driven by the trial's perturbation
   force; its variational jerk faded to zero over the last :data:`TAPER_S`;
3. ``Delta_c = H(x) - [H(Delta_m) - Delta_m]`` over the window, with the base
   isolation's cut-offs and jerk records; the unperturbed force by eq 25-26;
4. ``D, K`` estimated again; steps 2-4 repeat until the stiffness changes by
   less than :data:`TOLERANCE` (relative) or :data:`MAX_ITERATIONS`.

The correction needs the response beyond the estimation interval because the
zero-phase filter reaches about 100 ms forward: the distortion inside the
interval depends on the response after it. Assumptions: the impedance model
describes the response over ``T_est + HORIZON_S`` well enough to predict its
low-frequency content (the reflexes after 115 ms change it); pi from the
static task. It cannot
remove what the high-pass lets through of the movement (that is aFJI's job)
and it does not change the null-trial error (the model's response to no
perturbation is zero). SI units throughout.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hapticlab.analysis.adaptive import isolate_afji
from hapticlab.analysis.choices import MODEL_HORIZON_S
from hapticlab.analysis.conditioning import ConditionedTask, Kinematics
from hapticlab.analysis.coupled_model import simulate_coupled_model
from hapticlab.analysis.isolation import (
    Isolation,
    IsolationContext,
    feedback_jerk_isolation,
    highpass_filtfilt,
    integrate_from_onset,
    with_unperturbed_force,
)
from hapticlab.analysis.plausibility import AnalysisWarning
from hapticlab.session.model import Apparatus, ArmGeometry

HORIZON_S = MODEL_HORIZON_S
"""Model response simulated past the estimation interval, in s (registered as
mfji's ``keep_after_s``, so the pipeline keeps that much of every record)."""
TAPER_S = 0.1
"""Last part of the horizon over which the model's variational jerk fades (cosine), in s."""
MAX_ITERATIONS = 6
"""Most correction-and-estimation rounds (the iteration usually converges in fewer; one that
has not by then is taken to have no fixed point)."""
TOLERANCE = 1e-3
"""Relative change of the stiffness (Frobenius norm) that ends the iteration."""


@dataclass
class Correction:
    """FJI's distortion of a variational response, ``H(Delta) - Delta``, (n, S, 2) arrays."""

    xdd: np.ndarray
    xd: np.ndarray
    x: np.ndarray


def fade(n_samples: int, dt: float, taper_s: float = TAPER_S) -> np.ndarray:
    """Weights 1 ... 1 then a half cosine to 0 over the last ``taper_s`` seconds."""
    w = np.ones(n_samples)
    nt = min(n_samples, int(round(taper_s / dt)))
    if nt:
        w[n_samples - nt :] = 0.5 * (1.0 + np.cos(np.pi * np.arange(1, nt + 1) / nt))
    return w


def highpass_distortion(
    ct: ConditionedTask, delta_jerk: np.ndarray, cutoff_hz: np.ndarray
) -> Correction:
    """``H(Delta) - Delta`` of a variational jerk given from window sample 0.

    Parameters
    ----------
    ct : ConditionedTask
        For record lengths, window starts and the sample period.
    delta_jerk : (n, S, 2) array
        ``Delta x'''`` from window sample 0 (m/s^3); zero before it and after it.
    cutoff_hz : (2,) array
        The isolation's per-axis cut-offs (Hz).

    Each record is rebuilt at its own length with the jerk in place, so the
    high-pass sees exactly what it sees in FJI (the perturbed record's jerk is
    ``-Delta x'''`` plus the unperturbed one).
    """
    n, S = delta_jerk.shape[:2]
    records = []
    for i, start in enumerate(ct.window_start):
        rec = np.zeros_like(ct.jerk[i])
        m = min(S, rec.shape[0] - start)
        rec[start : start + m] = -delta_jerk[i, :m]
        records.append(rec)
    hp = highpass_filtfilt(records, np.asarray(cutoff_hz), 1.0 / ct.dt)
    W = ct.n_window
    fb = np.stack([h[o : o + W] for h, o in zip(hp, ct.window_start, strict=True)])
    h_xdd, h_xd, h_x = integrate_from_onset(-fb, ct.dt)  # H(Delta)
    d_xdd, d_xd, d_x = integrate_from_onset(delta_jerk[:, :W], ct.dt)  # Delta
    return Correction(h_xdd - d_xdd, h_xd - d_xd, h_x - d_x)


def model_variational_jerk(
    ct: ConditionedTask,
    reference: Kinematics,
    pi: np.ndarray,
    D: np.ndarray,
    K: np.ndarray,
    arm: ArmGeometry,
    apparatus: Apparatus,
) -> np.ndarray:
    """Step 2: the estimated model's ``Delta x'''`` along ``reference``, faded, (n, S, 2)."""
    sim = simulate_coupled_model(reference, ct.u_pert, pi, D, K, arm.l1, arm.l2, apparatus, ct.dt)
    d_xdd = reference.xdd - sim.kinematics.xdd
    jerk = np.gradient(d_xdd, ct.dt, axis=1)
    return jerk * fade(jerk.shape[1], ct.dt)[None, :, None]


def corrected_isolation(
    ct: ConditionedTask,
    base: Isolation,
    current: Kinematics,
    pi: np.ndarray,
    D: np.ndarray,
    K: np.ndarray,
    arm: ArmGeometry,
    apparatus: Apparatus,
) -> Isolation:
    """Steps 2-3: the base isolation minus the distortion of the model's response.

    Parameters
    ----------
    ct : ConditionedTask
        Windows of at least :func:`window_samples` samples.
    base : Isolation
        The high-pass isolation being corrected (its cut-offs are used).
    current : Kinematics
        The current unperturbed estimate (the model's reference).
    pi, D, K : arrays
        Current estimates (kg m^2; N m s/rad; N m/rad).
    """
    jerk = model_variational_jerk(ct, current, pi, D, K, arm, apparatus)
    c = highpass_distortion(ct, jerk, base.cutoff_hz)
    b = base.unperturbed
    un = with_unperturbed_force(ct, b.x - c.x, b.xd - c.xd, b.xdd - c.xdd, apparatus)
    return Isolation(
        "mfji", un, base.spectra, base.cutoff_hz, dict(base.details), list(base.warnings)
    )


def converged(K_old: np.ndarray, K_new: np.ndarray, tol: float = TOLERANCE) -> bool:
    """Relative change of the stiffness below ``tol`` (Frobenius norm)."""
    scale = max(float(np.linalg.norm(K_new)), 1e-12)
    return float(np.linalg.norm(K_new - K_old)) / scale < tol


def isolate_mfji(ct: ConditionedTask, context: IsolationContext) -> Isolation:
    """mfji as a registered method: steps 1-4 of the module docstring.

    The base isolation is aFJI, or FJI at the context's fixed cut-offs; the
    context's ``estimate`` gives D, K (eq 36-38) of each isolation and ``pi``
    is the static task's. The model is simulated with the mean D, K over
    windows; ``details`` record the iterations run and whether they
    converged.

    mfji's isolation is the iteration's fixed point. If there is none (the
    corrected movement leaves the arm's reach, a value is not finite, or the
    stiffness has not settled after :data:`MAX_ITERATIONS`), the base
    isolation is returned with a warning that says why
    (``details["model_fallback"]`` is then true).
    """
    if context.estimate is None or context.pi is None or context.session is None:
        raise ValueError(
            "model-corrected FJI iterates with the estimation: "
            "use hapticlab.analysis.pipeline.analyze_session"
        )
    if context.cutoff_hz is None:
        base = isolate_afji(ct, context)
    else:
        base = feedback_jerk_isolation(ct, context.apparatus, context.cutoff_hz)
    estimate = context.estimate(base)
    pi, arm = context.pi, context.session.arm
    current = base.unperturbed
    done = False
    it = 0
    failure = None
    while it < MAX_ITERATIONS and not done:
        it += 1
        D, K = estimate.D.mean(axis=0), estimate.K.mean(axis=0)
        try:
            with np.errstate(all="ignore"):
                iso = corrected_isolation(ct, base, current, pi, D, K, arm, context.apparatus)
            if not all(np.all(np.isfinite(a)) for a in (iso.unperturbed.x, iso.unperturbed.xd)):
                raise ValueError("the model's response is not finite")
            estimate = context.estimate(iso)
        except (ValueError, np.linalg.LinAlgError) as exc:
            failure = f"iteration {it}: {exc}"
            break
        current = iso.unperturbed
        done = converged(K, estimate.K.mean(axis=0))
    if not done:
        reason = failure or f"the stiffness had not settled after {it} iterations"
        fallback = AnalysisWarning(
            "mfji_fallback",
            f"model-corrected FJI found no fixed point ({reason}); the estimate is "
            f"{base.method}'s, the isolation mfji starts from",
        )
        iso = Isolation(
            base.method,
            base.unperturbed,
            base.spectra,
            base.cutoff_hz,
            dict(base.details),
            [*base.warnings, fallback],
        )
        iso.details.update({"model_iterations": it, "model_converged": False})
        iso.details["model_fallback"] = True
        return iso
    iso.details.update({"model_iterations": it, "model_converged": True, "model_fallback": False})
    return iso
