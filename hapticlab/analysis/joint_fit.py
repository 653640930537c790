"""Joint fit of isolation and impedance (jfit): per-trial nuisance torques fitted with D, K.

Every isolation method estimates a perturbed trial's unperturbed movement from
*other* records (GOM: the mean of the task's perturbed trials; FJI: the
high-pass of the trial's own jerk), so it misses what is particular to the
trial. On the independent test bed (docs/robustness.md,
``benchmarks/isolation_errors.py``) a trial's unperturbed acceleration drifts
away from any such reference by 0.03-0.05 m/s^2 RMS over the estimation
interval, driven by the arm's slow torque noise; through the admittance's and
the arm's inertia (eq 1, 25-26) that is a torque error as large as the
stiffness torque ``K Delta q`` itself, smooth and growing from onset, and the
least squares of eq 38 put much of it into K. mFJI's isolation has a second
error of the same shape: its model correction (eq 1 with constant D, K over
the filter's reach past ``T_est``) misses what the arm does later (the bed's
delayed voluntary loop), and the high-pass's loss of that part is smooth too.

Whatever the reference misses, the residual of eq 38 about it is the torque
that would move the arm from the reference to the trial's true unperturbed
movement: zero at window sample 0 (the last sample the perturbation does not
reach, where the trial's own state is its unperturbed state) and, over
``T_est``, close to a ramp in time, since the noise and the voluntary
command change slowly (below about 3 Hz). jfit makes that ramp an unknown of
the fit:

1. the reference ``s*_i`` is model-corrected FJI's isolation
   (:func:`hapticlab.analysis.model_corrected.isolate_mfji`: aFJI with the
   high-pass distortion of the estimated model's response removed), which
   starts from the trial's own state at window sample 0 and follows the
   trial's own movement (its isolated Delta x is close to the twin's; GOM's
   mean, the reference of this fit before, adds the mean change of position
   to the trial's onset position and so misses the trial's own velocity:
   Delta x NRMSE 21-48 % on the validation study against mFJI's 1-5 %);
2. about it, eq 37-38 get two more unknowns per trial, a joint-torque ramp
   ``c_i t`` from window sample 0 (the nuisance torque), and three for the
   session, a correction ``delta pi`` of the static task's inertial
   parameters (the residual is ``b - A [D, K] - Delta Y delta pi - c_i t``);
3. ``D, K = L L^T``, ``delta pi`` and every ``c_i`` minimise the residual over
   all perturbed trials jointly: the ramps are projected out of each trial
   (Frisch-Waugh-Lovell) and ``delta pi`` out of the sum (Schur complement),
   and eq 38 is solved on what remains (:func:`joint_fit`);
4. the isolation is the reference moved by the response of the estimated
   model (eq 1 with ``pi``, D and K, coupled to the admittance by eq 25-26;
   :func:`hapticlab.analysis.coupled_model.simulate_coupled_model`) to each
   trial's fitted nuisance torque ``c_i t + Delta Y_i delta pi``: about it the
   residual of eq 38 with the static task's pi is the joint fit's, so the
   pipeline's sliding windows (and the bootstrap) estimate D and K from it as
   from any isolation.

``delta pi`` is there because the ramps make D and K sensitive to the inertia:
the perturbation's torque is mostly inertial, and once the ramps have taken
the slow part of the residual, a 1 % error of pi biases K by 10-20 % on the
test bed (with the static task's pi, K NAE up to 25 %; with the joint
correction within 10 %, docs/robustness.md). The dynamic task identifies
``delta pi`` well (its accelerations are large).

The perturbation response cannot hide in the ramps only as far as it is not
a ramp from window sample 0 (the force pulse, eq 27-29, rises from zero and
reverses, and its direction changes from trial to trial). What the ramps
cost is the part of the response a ramp can explain: on the exact reference
(twin) with the true pi, K moves by 1-5 % on the test bed, but by 20 % on the
validation study's fast reach (``tmov1``), whose arm's response over
``T_est`` is not that of a constant D, K: there the ramps take a part of it
that is linear in the perturbation's direction (docs/robustness.md, "The
joint fit on mFJI's isolation").

:func:`joint_estimate` with GOM's reference (cheap: no model iterations) is
the cross-check of every other method
(:func:`hapticlab.analysis.plausibility.disagreement_warnings`).

Assumptions: dynamic task in admittance mode (eq 25-26); the trial-to-trial
variation of the unperturbed movement's torque is, over ``T_est`` after
window sample 0, linear in time; the perturbation directions vary across the
trials. SI units throughout.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hapticlab.analysis.conditioning import ConditionedTask, Kinematics
from hapticlab.analysis.coupled_model import simulate_coupled_model
from hapticlab.analysis.estimation import (
    VariationalDynamics,
    dynamic_observation_matrix,
    params_to_matrices,
    solve_cholesky_nlls,
    variational_dynamics,
)
from hapticlab.analysis.isolation import (
    Isolation,
    IsolationContext,
    averaged_unbiased_dynamics,
    with_unperturbed_force,
)
from hapticlab.analysis.model_corrected import isolate_mfji
from hapticlab.model.kinematics import jacobian, joint_kinematics, solve2
from hapticlab.session.model import Apparatus, ArmGeometry

N_RAMPS = 2
"""Nuisance unknowns per trial: a joint-torque ramp on each joint."""


@dataclass
class JointFit:
    """Result of step 3 (module docstring).

    Attributes
    ----------
    D, K : (2, 2) arrays
        The session's damping (N m s/rad) and PSD stiffness (N m/rad).
    delta_pi : (3,) array
        Correction of the static task's pi (kg m^2).
    ramps : (n, 2) array
        Each trial's nuisance-torque slope per joint, N m/s.
    """

    D: np.ndarray
    K: np.ndarray
    delta_pi: np.ndarray
    ramps: np.ndarray


def ramp_columns(n_samples: int, start: int, dt: float) -> np.ndarray:
    """Columns (2 S, 2) of a unit joint-torque ramp per joint, ``t`` from window sample 0.

    Rows are ordered as the residual of eq 38 flattened over (sample, joint),
    for the samples ``start .. start + n_samples - 1`` of the window.
    """
    t = (start + np.arange(n_samples)) * dt
    cols = np.zeros((n_samples, 2, N_RAMPS))
    cols[:, 0, 0] = t
    cols[:, 1, 1] = t
    return cols.reshape(-1, N_RAMPS)


def joint_fit(A: np.ndarray, Y: np.ndarray, b: np.ndarray, ramps: np.ndarray) -> JointFit:
    """Step 3: D, K (eq 38, K = L L^T), delta pi and the ramps by joint least squares.

    Parameters
    ----------
    A : (n, S, 2, 7) array
        Rows of ``D dqd + K dq`` over the estimation interval (eq 38).
    Y : (n, S, 2, 3) array
        ``Delta Y`` (eq 19) over the same samples, the columns of ``delta pi``.
    b : (n, S, 2) array
        ``Delta tau - Delta Y pi`` with the static task's pi (eq 37), N m.
    ramps : (2 S, 2) array
        The nuisance columns of every trial (:func:`ramp_columns`).
    """
    n = b.shape[0]
    X = np.concatenate([A, Y], axis=-1).reshape(n, -1, 10)
    y = b.reshape(n, -1)
    ramps_pinv = np.linalg.pinv(ramps)  # the ramps projected out of every trial (FWL)
    Xq = X - ramps @ (ramps_pinv @ X)
    yq = y - (ramps @ (ramps_pinv @ y.T)).T
    Xf = Xq.reshape(-1, 10)
    G = Xf.T @ Xf
    g = Xf.T @ yq.reshape(-1)
    c = float(yq.reshape(-1) @ yq.reshape(-1))
    # delta pi out of the sum (Schur complement), then eq 38 with K = L L^T
    G_pp_inv = np.linalg.inv(G[7:, 7:])
    G7 = G[:7, :7] - G[:7, 7:] @ G_pp_inv @ G[7:, :7]
    g7 = g[:7] - G[:7, 7:] @ G_pp_inv @ g[7:]
    c7 = c - g[7:] @ G_pp_inv @ g[7:]
    D, K, _ = solve_cholesky_nlls(G7[None], g7[None], np.array([c7]))
    p = np.concatenate([D[0].ravel(), [K[0, 0, 0], K[0, 0, 1], K[0, 1, 1]]])
    delta_pi = G_pp_inv @ (g[7:] - G[7:, :7] @ p)
    r = y - X @ np.concatenate([p, delta_pi])
    slopes = np.linalg.lstsq(ramps, r.T, rcond=None)[0].T
    D_fit, K_fit = params_to_matrices(p)
    return JointFit(D_fit, K_fit, delta_pi, slopes)


def nuisance_force(
    ct: ConditionedTask,
    ref: Kinematics,
    Y: np.ndarray,
    fit: JointFit,
    arm: ArmGeometry,
) -> np.ndarray:
    """Each trial's nuisance torque of step 4 as an endpoint force over the window, (n, W, 2).

    ``tau_n = c_i t + Delta Y_i delta pi`` (N m) on the joints, mapped to the
    endpoint by ``J(q*)^-T`` so that the coupled model, which takes forces at
    the handle, applies it.
    """
    t = np.arange(ct.n_window) * ct.dt
    tau = fit.ramps[:, None, :] * t[None, :, None] + Y @ fit.delta_pi
    q_ref = joint_kinematics(ref.x, ref.xd, ref.xdd, arm.l1, arm.l2)[0]
    J = jacobian(q_ref, arm.l1, arm.l2)
    return solve2(np.swapaxes(J, -1, -2), tau)


def moved_reference(
    ct: ConditionedTask,
    ref: Kinematics,
    force: np.ndarray,
    pi: np.ndarray,
    fit: JointFit,
    arm: ArmGeometry,
    apparatus: Apparatus,
) -> Kinematics:
    """Step 4: ``ref`` moved by the estimated model's response to the nuisance force.

    The response is the model driven by the force minus the model undriven, so
    the integrator's own drift from the reference cancels.
    """

    n = force.shape[0]
    both = Kinematics(*(np.concatenate([a, a]) for a in (ref.x, ref.xd, ref.xdd, ref.u_ext)))
    u = np.concatenate([force, np.zeros_like(force)])  # driven and free in one batch
    sim = simulate_coupled_model(both, u, pi, fit.D, fit.K, arm.l1, arm.l2, apparatus, ct.dt)
    x, xd, xdd = (
        getattr(ref, k) + getattr(sim.kinematics, k)[:n] - getattr(sim.kinematics, k)[n:]
        for k in ("x", "xd", "xdd")
    )
    return with_unperturbed_force(ct, x, xd, xdd, apparatus)


def joint_estimate(
    ct: ConditionedTask,
    pi: np.ndarray,
    arm: ArmGeometry,
    apparatus: Apparatus,
    n_est: int,
    reference: Kinematics | None = None,
) -> tuple[Kinematics, VariationalDynamics, JointFit]:
    """Steps 2-3 about a reference: its variational dynamics over the window and the joint fit.

    Parameters
    ----------
    ct : ConditionedTask
        The dynamic task (admittance mode).
    pi : (3,) array
        The static task's inertial parameters, kg m^2.
    n_est : int
        Samples of the estimation interval from the onset.
    reference : Kinematics, optional
        The unperturbed estimate the fit starts from (jfit: mFJI's isolation);
        GOM's averaged unbiased dynamics if not given (the cross-check of the
        other methods, :func:`hapticlab.analysis.pipeline.cross_check_warnings`).
    """
    ref = averaged_unbiased_dynamics(ct, apparatus).unperturbed if reference is None else reference
    vd = variational_dynamics(ct.window, ref, arm.l1, arm.l2)
    part = vd.interval(ct.lead, n_est)
    A = dynamic_observation_matrix(part)
    b = part.dtau - part.dY @ pi
    return ref, vd, joint_fit(A, part.dY, b, ramp_columns(n_est, ct.lead, ct.dt))


def isolate_jfit(ct: ConditionedTask, context: IsolationContext) -> Isolation:
    """jfit as a registered method: steps 1-4 of the module docstring.

    Needs what mFJI needs (the static task's ``pi``, the session and the
    estimation in the context: ``MethodInfo.refines_with_estimate``); fixed
    cut-offs go to mFJI. mFJI's fallbacks (aFJI's plain FJI, no fixed point of
    the model correction) are the reference's and stay in the warnings.
    ``details`` hold mFJI's, and the joint fit's ``D``, ``K``, ``delta_pi`` and
    the RMS of the ramps per joint (N m/s); ``base`` is mFJI's unperturbed
    estimate. ``isolation_spread_D`` and ``_K`` are the element-wise
    differences between this joint fit and the joint fit on GOM's reference
    (:func:`joint_estimate` without one): how much D, K move with the choice
    of an admissible reference, a bias no resample of the trials shows; the
    re-isolating bootstrap widens its intervals by it
    (:func:`hapticlab.analysis.reisolation.isolation_spread`).

    Given the context's ``reference`` (a bootstrap replicate's rows of the
    full-data ``base``), the fit starts from it and mFJI does not run:
    the replicate re-fits the ramps, ``delta pi``, D and K on its trials, with
    each trial's mFJI isolation that of the full data (mFJI's cut-offs and
    model correction depend on the other trials only through the ESDs and
    D, K; re-running it costs about 2 s a replicate on a paper-sized session).
    """
    if context.pi is None or context.session is None:
        raise ValueError(
            "the joint fit needs pi and the session: "
            "use hapticlab.analysis.pipeline.analyze_session"
        )
    if ct.mode != "admittance":
        raise ValueError(f"the joint fit needs a task in admittance mode, not {ct.mode!r}")
    if context.reference is not None:  # a bootstrap replicate: the full-data mFJI's rows
        base = Isolation("mfji", context.reference, cutoff_hz=np.full(2, np.nan))
    else:
        base = isolate_mfji(ct, context)
    arm, apparatus, pi = context.session.arm, context.apparatus, np.asarray(context.pi)
    n_est = ct.n_window - ct.lead if context.n_est is None else context.n_est
    ref, vd, fit = joint_estimate(ct, pi, arm, apparatus, n_est, base.unperturbed)
    with np.errstate(all="ignore"):
        force = nuisance_force(ct, ref, vd.dY, fit, arm)
        moved = moved_reference(ct, ref, force, pi, fit, arm, apparatus)
    details = dict(base.details)
    if context.reference is None:  # not in a replicate: the bias term of the intervals
        try:
            alt = joint_estimate(ct, pi, arm, apparatus, n_est)[2]
        except (ValueError, np.linalg.LinAlgError):  # no spread: the intervals are unwidened
            alt = None
        if alt is not None:
            details["isolation_spread_D"] = np.abs(fit.D - alt.D).tolist()
            details["isolation_spread_K"] = np.abs(fit.K - alt.K).tolist()
    details.update(
        {
            "reference": base.method,
            "joint_D": fit.D.tolist(),
            "joint_K": fit.K.tolist(),
            "delta_pi": fit.delta_pi.tolist(),
            "ramp_rms": np.sqrt((fit.ramps**2).mean(axis=0)).tolist(),
        }
    )
    return Isolation(
        "jfit",
        moved,
        base.spectra,
        base.cutoff_hz,
        details,
        list(base.warnings),
        base=base.unperturbed,
    )
