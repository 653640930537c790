"""The estimated model simulated back (section 3.2, eq 43-45, Table 2B).

"We define the estimated model output to be the simulation output that is
obtained by inserting the estimated BIP vector, damping and stiffness into the
model of the arm (within the estimation interval), and the real value to be
the corresponding simulation output of the original simulation."

Here the estimated model is the rigid body with ``pi_hat`` (eq 1, via the base
parameters) whose internal torque is the unperturbed one minus the estimated
involuntary impedance, ``tau_int = tau*_int - K_hat (q - q*) - D_hat (qd - qd*)``
(eq 17), coupled to the admittance apparatus. ``tau*_int`` is what ``pi_hat``
needs to move along the unperturbed twin. Started from the twin's state at
the reference instant and driven by the trial's perturbation force, it gives
the variational external torque of the model, compared with the real one.
Needs unperturbed twins (simulation).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hapticlab.analysis.coupled_model import simulate_coupled_model
from hapticlab.analysis.isolation import twin_reference
from hapticlab.analysis.metrics import information_criteria, rss
from hapticlab.analysis.pipeline import AnalysisResult, samples
from hapticlab.model.kinematics import external_torque, joint_kinematics

N_MODEL_PARAMS = 10
"""pi (3), D (4), symmetric K (3)."""


def simulate_variational_torque(
    result: AnalysisResult, trials: np.ndarray, D: np.ndarray, K: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Variational external torque of the estimated model and the real one.

    Parameters
    ----------
    result : AnalysisResult
        Of a session with twins.
    trials : (m,) int array
        Positions of the perturbed trials (in the task's perturbed order).
    D, K : (2, 2) arrays
        Estimated damping and stiffness inserted into the model.

    Returns
    -------
    model, real : (m, n_est, 2) arrays
        ``Delta tau_ext`` over the estimation interval (N m).
    """
    ct = result.dynamic.conditioned
    session = result.session
    l1, l2 = session.arm.l1, session.arm.l2
    n_est = samples(result.config.T_est_dynamic, session.sample_rate_hz)
    stop = ct.lead + n_est
    twin = twin_reference(ct).unperturbed[trials, :stop]
    sim = simulate_coupled_model(
        twin, ct.u_pert[trials, :stop], result.pi, D, K, l1, l2, session.apparatus, ct.dt
    )
    qs = joint_kinematics(twin.x, twin.xd, twin.xdd, l1, l2)[0]
    tau_s = external_torque(qs, twin.u_ext, l1, l2)
    model = tau_s - external_torque(sim.q, sim.kinematics.u_ext, l1, l2)
    meas = ct.window[trials, :stop]
    q_m = joint_kinematics(meas.x, meas.xd, meas.xdd, l1, l2)[0]
    real = tau_s - external_torque(q_m, meas.u_ext, l1, l2)
    est = slice(ct.lead, stop)
    return model[:, est], real[:, est]


@dataclass
class SimulatedFit:
    """RSS, AIC, BIC of the estimated model simulated back, per window (Table 2B)."""

    rss: np.ndarray
    aic: np.ndarray
    bic: np.ndarray


def simulated_fit(result: AnalysisResult) -> SimulatedFit:
    """Eq 43-45 with the model output simulated back, for every sliding window.

    ``k`` = samples of the estimation interval x trials of the window,
    ``p`` = 10 (pi, D, symmetric K), ``n`` = 2.
    """
    dy = result.dynamic_estimate
    out = {"rss": [], "aic": [], "bic": []}
    for w, (a, b) in enumerate(dy.windows):
        model, real = simulate_variational_torque(result, np.arange(a, b), dy.D[w], dy.K[w])
        value = rss(real.reshape(-1, 2), model.reshape(-1, 2))
        crit = information_criteria(value, real.shape[0] * real.shape[1], N_MODEL_PARAMS)
        out["rss"].append(crit.rss)
        out["aic"].append(crit.aic)
        out["bic"].append(crit.bic)
    return SimulatedFit(**{k: np.asarray(v) for k, v in out.items()})
