"""The arm holding the handle of an admittance-controlled apparatus (eq 1, 23, 25-26).

The handle renders ``M_a xdd + D xd = f_hand + u`` (``M_a = M_adm + M_handle``
for the admittance, or the stages' moving mass for the simulated rig) and the
arm feels ``u_ext = -f_hand``, so

``(M_q + J^T M_a J) qdd = tau_int - C qd + J^T (u - M_a Jd qd - D J qd)``.

:func:`coupled_acceleration` is that equation once, on components: it runs on
floats or NumPy arrays from Python (:func:`admittance_coupled_acceleration`
is its vectorised form) and compiles inside numba kernels
(:mod:`hapticlab.model.kernel`). Units: rad, rad/s, N m, N, kg, N s/m.
"""

from __future__ import annotations

import numpy as np
from numba.extending import register_jitable

from hapticlab.model.kinematics import arm_trig, jacobian_dot_qd_of_trig, jacobian_of_trig
from hapticlab.model.rigid_body import coriolis_qd_of_s2, inertia_of_c2


@register_jitable
def coupled_acceleration(s1, c1, s12, c12, s2, c2, w1, w2, tau1, tau2, u1, u2, pi, l1, l2, M_a, D):
    """Joint accelerations of the arm on the handle and the handle's velocity and
    acceleration.

    Parameters
    ----------
    s1, c1, s12, c12 : float or array
        ``sin q1, cos q1, sin(q1 + q2), cos(q1 + q2)``
        (:func:`hapticlab.model.kinematics.arm_trig`).
    s2, c2 : float or array
        ``sin q2, cos q2``.
    w1, w2 : float or array
        Joint velocities, rad/s.
    tau1, tau2 : float or array
        Internal joint torques, N m.
    u1, u2 : float or array
        Force driving the handle besides the hand (perturbation, servo), N.
    pi : (3,) sequence
        Base inertial parameters, kg m^2.
    l1, l2 : float
        Segment lengths, m.
    M_a, D : 4-tuples
        ``(M11, M12, M21, M22)`` of the handle's inertia (kg) and damping (N s/m).

    Returns
    -------
    qdd1, qdd2, xd1, xd2, xdd1, xdd2
        Joint accelerations (rad/s^2), handle velocity (m/s) and acceleration (m/s^2).
    """
    Ma11, Ma12, Ma21, Ma22 = M_a
    D11, D12, D21, D22 = D
    J11, J12, J21, J22 = jacobian_of_trig(s1, c1, s12, c12, l1, l2)  # eq 23
    xd1, xd2 = J11 * w1 + J12 * w2, J21 * w1 + J22 * w2
    jq1, jq2 = jacobian_dot_qd_of_trig(s1, c1, s12, c12, w1, w2, l1, l2)
    f1 = u1 - Ma11 * jq1 - Ma12 * jq2 - D11 * xd1 - D12 * xd2
    f2 = u2 - Ma21 * jq1 - Ma22 * jq2 - D21 * xd1 - D22 * xd2
    A11, A12 = Ma11 * J11 + Ma12 * J21, Ma11 * J12 + Ma12 * J22  # M_a J
    A21, A22 = Ma21 * J11 + Ma22 * J21, Ma21 * J12 + Ma22 * J22
    m11, m12, m22 = inertia_of_c2(c2, pi[0], pi[1], pi[2])
    M11 = m11 + J11 * A11 + J21 * A21  # M_q + J^T M_a J
    M12 = m12 + J11 * A12 + J21 * A22
    M21 = m12 + J12 * A11 + J22 * A21
    M22 = m22 + J12 * A12 + J22 * A22
    C1, C2 = coriolis_qd_of_s2(s2, w1, w2, pi[2])
    r1 = tau1 - C1 + J11 * f1 + J21 * f2
    r2 = tau2 - C2 + J12 * f1 + J22 * f2
    det = M11 * M22 - M12 * M21
    qdd1 = (M22 * r1 - M12 * r2) / det
    qdd2 = (M11 * r2 - M21 * r1) / det
    return qdd1, qdd2, xd1, xd2, J11 * qdd1 + J12 * qdd2 + jq1, J21 * qdd1 + J22 * qdd2 + jq2


def admittance_coupled_acceleration(
    q: np.ndarray,
    qd: np.ndarray,
    tau_int: np.ndarray,
    u_pert: np.ndarray,
    pi: np.ndarray,
    l1: float,
    l2: float,
    M_a: np.ndarray,
    D_adm: np.ndarray,
) -> np.ndarray:
    """Joint accelerations of an arm holding an admittance-controlled handle, (..., 2).

    Eq 1 with eq 23 and 25-26 (:func:`coupled_acceleration`, vectorised).

    Parameters
    ----------
    q, qd : (..., 2) arrays
        Joint angles (rad) and velocities (rad/s).
    tau_int : (..., 2) array
        Internal joint torques (N m).
    u_pert : (..., 2) array
        Perturbation force of the handle (N).
    pi : (3,) array
        Base inertial parameters (kg m^2).
    l1, l2 : float
        Segment lengths (m).
    M_a, D_adm : (2, 2) arrays
        Handle + admittance inertia (kg) and admittance damping (N s/m).
    """
    q1, q2 = q[..., 0], q[..., 1]
    qdd1, qdd2 = coupled_acceleration(
        *arm_trig(q1, q2),
        np.sin(q2),
        np.cos(q2),
        qd[..., 0],
        qd[..., 1],
        tau_int[..., 0],
        tau_int[..., 1],
        u_pert[..., 0],
        u_pert[..., 1],
        pi,
        l1,
        l2,
        tuple(np.asarray(M_a, dtype=float).ravel()),
        tuple(np.asarray(D_adm, dtype=float).ravel()),
    )[:2]
    out = np.empty(np.broadcast_shapes(q.shape, qd.shape, tau_int.shape, u_pert.shape))
    out[..., 0] = qdd1
    out[..., 1] = qdd2
    return out
