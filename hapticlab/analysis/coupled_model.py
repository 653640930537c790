"""The estimated arm model coupled to the admittance apparatus, simulated from a reference.

The model is the one the estimation fits: the rigid body of eq 1 with the
base inertial parameters ``pi``, whose internal torque departs from the
unperturbed one by the involuntary impedance (eq 17),

    ``tau_int = tau*_int - K (q - q*) - D (qd - qd*)``,

holding the handle of the admittance (eq 25-26,
:func:`hapticlab.model.coupling.admittance_coupled_acceleration`).
``tau*_int`` is the torque that moves the model along the given unperturbed
reference (inverse dynamics, eq 1). Started from the reference's state at
window sample 0 (where the variational state is zero) and driven by the
trial's perturbation force, the model's movement minus the reference is the
variational response the impedance ``(D, K)`` predicts.

Used to simulate the estimated model back (:mod:`hapticlab.analysis.model_response`,
Table 2B) and to correct FJI's high-pass distortion
(:mod:`hapticlab.analysis.model_corrected`). SI units; joint quantities in
rad, N m.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hapticlab.analysis.conditioning import Kinematics
from hapticlab.model.coupling import admittance_coupled_acceleration
from hapticlab.model.kinematics import (
    external_torque,
    forward_kinematics,
    jacobian,
    jacobian_dot,
    joint_kinematics,
)
from hapticlab.model.rigid_body import coriolis_matrix, inertia_matrix
from hapticlab.session.model import Apparatus


@dataclass
class CoupledResponse:
    """Movement of the coupled model, (n, S, 2) arrays.

    Attributes
    ----------
    q, qd, qdd : arrays
        Joint angles (rad), velocities (rad/s), accelerations (rad/s^2).
    kinematics : Kinematics
        Endpoint position, velocity, acceleration (shoulder frame, m) and the
        external force on the arm by eq 25-26 (N).
    """

    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    kinematics: Kinematics


def simulate_coupled_model(
    reference: Kinematics,
    u_pert: np.ndarray,
    pi: np.ndarray,
    D: np.ndarray,
    K: np.ndarray,
    l1: float,
    l2: float,
    apparatus: Apparatus,
    dt: float,
) -> CoupledResponse:
    """The model (module docstring) driven by ``u_pert`` from the reference's first state.

    Semi-implicit Euler at the sample period, vectorised over trials.

    Parameters
    ----------
    reference : Kinematics
        Unperturbed kinematics and external force, (n, S, 2), from window
        sample 0.
    u_pert : (n, S, 2) array
        Perturbation force over the same samples (N).
    pi : (3,) array
        Base inertial parameters (kg m^2).
    D, K : (2, 2) arrays
        Joint damping (N m s/rad) and stiffness (N m/rad).
    l1, l2 : float
        Segment lengths (m).
    apparatus : Apparatus
        Admittance parameters (``M_adm``, ``M_handle``, ``D_adm``).
    dt : float
        Sample period (s).
    """
    M_a = apparatus.M_adm + apparatus.M_handle
    qs, qds, qdds = joint_kinematics(reference.x, reference.xd, reference.xdd, l1, l2)
    tau_s = external_torque(qs, reference.u_ext, l1, l2)
    tau_int_s = (
        np.einsum("...ij,...j->...i", inertia_matrix(qs, pi), qdds)
        + np.einsum("...ij,...j->...i", coriolis_matrix(qs, qds, pi), qds)
        - tau_s
    )
    q, qd = qs[:, 0].copy(), qds[:, 0].copy()
    q_rec = np.empty_like(qs)
    qd_rec = np.empty_like(qs)
    qdd_rec = np.empty_like(qs)
    for k in range(qs.shape[1]):
        tau_int = tau_int_s[:, k] - (q - qs[:, k]) @ K.T - (qd - qds[:, k]) @ D.T
        qdd = admittance_coupled_acceleration(
            q, qd, tau_int, u_pert[:, k], pi, l1, l2, M_a, apparatus.D_adm
        )
        q_rec[:, k], qd_rec[:, k], qdd_rec[:, k] = q, qd, qdd
        qd = qd + qdd * dt
        q = q + qd * dt
    J = jacobian(q_rec, l1, l2)
    xd = np.einsum("...ij,...j->...i", J, qd_rec)
    xdd = np.einsum("...ij,...j->...i", J, qdd_rec) + np.einsum(
        "...ij,...j->...i", jacobian_dot(q_rec, qd_rec, l1, l2), qd_rec
    )
    u = u_pert - xdd @ M_a.T - xd @ apparatus.D_adm.T  # eq 25-26
    x = forward_kinematics(q_rec, l1, l2)
    return CoupledResponse(q_rec, qd_rec, qdd_rec, Kinematics(x, xd, xdd, u))
