"""Planar two-link arm kinematics in the shoulder frame (paper eq 21-23).

Joint angles follow the paper: ``q1`` is the shoulder angle from the x1 axis,
``q2`` the elbow angle relative to the upper arm (positive = flexed, elbow on
the right of the shoulder-hand line, as for a right arm). Positions are in m,
angles in rad, forces in N, torques in N m. All functions broadcast over
leading axes, so a whole stack of trials ``(n_trials, n_samples, 2)`` is
transformed at once.

The equations are written once, on the components (``arm_trig``,
``jacobian_of_trig``, ``hand_of_trig``, ``jacobian_dot_qd_of_trig``): plain
arithmetic that runs on floats or NumPy arrays from Python and compiles inside
numba kernels (``register_jitable``), so the vectorised functions here and the
simulated world's compiled kernel (:mod:`hapticlab.model.kernel`) share them.
"""

from __future__ import annotations

import numpy as np
from numba.extending import register_jitable


@register_jitable
def arm_trig(q1, q2):
    """``sin q1, cos q1, sin(q1 + q2), cos(q1 + q2)`` (floats or arrays)."""
    q12 = q1 + q2
    return np.sin(q1), np.cos(q1), np.sin(q12), np.cos(q12)


@register_jitable
def hand_of_trig(s1, c1, s12, c12, l1, l2, o1, o2):
    """Endpoint position (m) in a frame whose origin is at ``-o`` in the shoulder frame:
    ``o + FK(q)`` (``o = 0``: the shoulder frame)."""
    return o1 + l1 * c1 + l2 * c12, o2 + l1 * s1 + l2 * s12


@register_jitable
def jacobian_of_trig(s1, c1, s12, c12, l1, l2):
    """Endpoint Jacobian ``J = dx/dq`` as ``(J11, J12, J21, J22)`` in m/rad."""
    return -l1 * s1 - l2 * s12, -l2 * s12, l1 * c1 + l2 * c12, l2 * c12


@register_jitable
def jacobian_dot_qd_of_trig(s1, c1, s12, c12, w1, w2, l1, l2):
    """``Jd(q, qd) qd`` (m/s^2), the velocity part of the endpoint acceleration."""
    w1s, w12 = w1 * w1, w1 + w2
    w12s = w12 * w12
    return -l1 * c1 * w1s - l2 * c12 * w12s, -l1 * s1 * w1s - l2 * s12 * w12s


def inverse_kinematics(x: np.ndarray, l1: float, l2: float) -> np.ndarray:
    """Joint angles from the endpoint position, eq 21-22.

    Parameters
    ----------
    x : (..., 2) array
        Endpoint (hand) position in the shoulder frame in m.
    l1, l2 : float
        Upper-arm and forearm lengths in m.

    Returns
    -------
    (..., 2) array
        ``[q1, q2]`` in rad. Raises ValueError if a point is out of reach.
    """
    x = np.asarray(x, dtype=float)
    c2 = (x[..., 0] ** 2 + x[..., 1] ** 2 - l1**2 - l2**2) / (2.0 * l1 * l2)
    if np.any(np.abs(c2) > 1.0):
        raise ValueError("endpoint out of reach of the arm (eq 22 has no solution)")
    q2 = np.arccos(c2)  # eq 22
    q1 = np.arctan2(x[..., 1], x[..., 0]) - np.arctan2(
        l2 * np.sin(q2), l1 + l2 * np.cos(q2)
    )  # eq 21 (quadrant-correct arctan)
    return np.stack([q1, q2], axis=-1)


def forward_kinematics(q: np.ndarray, l1: float, l2: float) -> np.ndarray:
    """Endpoint position in the shoulder frame (m) from joint angles (rad)."""
    q = np.asarray(q, dtype=float)
    return np.stack(hand_of_trig(*arm_trig(q[..., 0], q[..., 1]), l1, l2, 0.0, 0.0), axis=-1)


def elbow_position(q: np.ndarray, l1: float) -> np.ndarray:
    """Elbow position in the shoulder frame (m)."""
    return l1 * np.stack([np.cos(q[..., 0]), np.sin(q[..., 0])], axis=-1)


def _trig(q: np.ndarray) -> tuple[np.ndarray, ...]:
    """sin q1, cos q1, sin(q1 + q2), cos(q1 + q2)."""
    return arm_trig(q[..., 0], q[..., 1])


def _jacobian_from_trig(trig, l1: float, l2: float) -> np.ndarray:
    J11, J12, J21, J22 = jacobian_of_trig(*trig, l1, l2)
    J = np.empty(np.shape(J11) + (2, 2))
    J[..., 0, 0], J[..., 0, 1], J[..., 1, 0], J[..., 1, 1] = J11, J12, J21, J22
    return J


def _jacobian_dot_from_trig(trig, qd: np.ndarray, l1: float, l2: float) -> np.ndarray:
    s1, c1, s12, c12 = trig
    w1, w12 = qd[..., 0], qd[..., 0] + qd[..., 1]
    Jd = np.empty(s1.shape + (2, 2))
    Jd[..., 0, 0] = -l1 * c1 * w1 - l2 * c12 * w12
    Jd[..., 0, 1] = -l2 * c12 * w12
    Jd[..., 1, 0] = -l1 * s1 * w1 - l2 * s12 * w12
    Jd[..., 1, 1] = -l2 * s12 * w12
    return Jd


def jacobian(q: np.ndarray, l1: float, l2: float) -> np.ndarray:
    """Endpoint Jacobian ``J = dx/dq``, shape (..., 2, 2), in m/rad."""
    return _jacobian_from_trig(_trig(q), l1, l2)


def jacobian_dot(q: np.ndarray, qd: np.ndarray, l1: float, l2: float) -> np.ndarray:
    """Time derivative of the Jacobian, shape (..., 2, 2), in m/(rad s)."""
    return _jacobian_dot_from_trig(_trig(q), qd, l1, l2)


def solve2(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Solve ``A y = b`` for stacks of 2x2 systems by Cramer's rule, (..., 2).

    Much faster than ``np.linalg.solve`` for millions of tiny systems; the
    arm's Jacobian is far from singular inside the workspace.
    """
    det = A[..., 0, 0] * A[..., 1, 1] - A[..., 0, 1] * A[..., 1, 0]
    y0 = (A[..., 1, 1] * b[..., 0] - A[..., 0, 1] * b[..., 1]) / det
    y1 = (A[..., 0, 0] * b[..., 1] - A[..., 1, 0] * b[..., 0]) / det
    return np.stack([y0, y1], axis=-1)


def joint_kinematics(
    x: np.ndarray, xd: np.ndarray, xdd: np.ndarray, l1: float, l2: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Joint angles, velocities and accelerations from endpoint kinematics.

    ``q`` by eq 21-22, ``qd = J^-1 xd`` and ``qdd = J^-1 (xdd - Jd qd)``.

    Parameters
    ----------
    x, xd, xdd : (..., 2) arrays
        Endpoint position (m), velocity (m/s) and acceleration (m/s^2) in the
        shoulder frame.

    Returns
    -------
    q, qd, qdd : (..., 2) arrays in rad, rad/s, rad/s^2
    """
    q = inverse_kinematics(x, l1, l2)
    trig = _trig(q)
    J = _jacobian_from_trig(trig, l1, l2)
    qd = solve2(J, xd)
    Jd = _jacobian_dot_from_trig(trig, qd, l1, l2)
    rhs = xdd - np.einsum("...ij,...j->...i", Jd, qd)
    qdd = solve2(J, rhs)
    return q, qd, qdd


def external_torque(q: np.ndarray, u_ext: np.ndarray, l1: float, l2: float) -> np.ndarray:
    """Joint torques of an endpoint force, eq 23: ``tau_ext = J^T(q) u_ext`` (N m)."""
    return np.einsum("...ji,...j->...i", jacobian(q, l1, l2), u_ext)


def endpoint_impedance(matrix_q: np.ndarray, q: np.ndarray, l1: float, l2: float) -> np.ndarray:
    """Cartesian endpoint counterpart ``J^-T A J^-1`` of a joint-space matrix.

    Used for the endpoint inertia, damping and stiffness (section 3.3.2). For
    stiffness this neglects the force-dependent term ``dJ^T/dq u_ext``, which
    is small for the forces of a reaching task.
    """
    Jinv = np.linalg.inv(jacobian(q, l1, l2))
    return np.einsum("...ki,...kl,...lj->...ij", Jinv, matrix_q, Jinv)
