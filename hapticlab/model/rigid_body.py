"""Rigid-body dynamics of the planar two-link arm and its base regressor (eq 1, 8-13).

The coupled arm + handle dynamics (eq 25-26) are in :mod:`hapticlab.model.coupling`.

Units: angles in rad, torques in N m, inertial parameters in kg m^2.
"""

from __future__ import annotations

import numpy as np
from numba.extending import register_jitable


@register_jitable
def inertia_of_c2(c2, pi0, pi1, pi2):
    """Joint-space inertia ``M_q`` of eq 1 as ``(M11, M12 = M21, M22)`` from ``cos q2``
    and the base parameters (floats or arrays; compiles inside numba kernels)."""
    p2c = pi2 * c2
    return pi0 + pi1 + 2.0 * p2c, pi1 + p2c, pi1


@register_jitable
def coriolis_qd_of_s2(s2, w1, w2, pi2):
    """Coriolis/centrifugal torque ``C(q, qd) qd`` of eq 1 from ``sin q2``, (c1, c2) N m."""
    h = pi2 * s2
    return -h * w2 * (w1 + (w1 + w2)), h * (w1 * w1)


def base_parameters(
    m1: float, m2: float, l1: float, lc1: float, lc2: float, I1: float, I2: float
) -> np.ndarray:
    """Base inertial parameter vector, eq 12 (with eq 11 for the parallel axis).

    Parameters
    ----------
    m1, m2 : float
        Masses of upper arm and forearm (+hand) in kg.
    l1 : float
        Upper-arm length in m.
    lc1, lc2 : float
        Distances from the joints to the links' centres of mass in m.
    I1, I2 : float
        Moments of inertia about the centres of mass in kg m^2.

    Returns
    -------
    (3,) array
        ``[I1 + m1 lc1^2 + m2 l1^2, I2 + m2 lc2^2, m2 lc2 l1]`` in kg m^2.
    """
    return np.array([I1 + m1 * lc1**2 + m2 * l1**2, I2 + m2 * lc2**2, m2 * lc2 * l1])


def base_regressor(q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
    """Base regressor matrix, eq 13: ``Y(q, qd, qdd) pi = M(q) qdd + C(q, qd) qd``.

    Parameters
    ----------
    q, qd, qdd : (..., 2) arrays
        Joint angles (rad), velocities (rad/s), accelerations (rad/s^2).

    Returns
    -------
    (..., 2, 3) array
    """
    s2, c2 = np.sin(q[..., 1]), np.cos(q[..., 1])
    qd1, qd2 = qd[..., 0], qd[..., 1]
    qdd1, qdd2 = qdd[..., 0], qdd[..., 1]
    Y = np.empty(q.shape[:-1] + (2, 3))
    Y[..., 0, 0] = qdd1
    Y[..., 0, 1] = qdd1 + qdd2
    Y[..., 0, 2] = (2.0 * qdd1 + qdd2) * c2 - (2.0 * qd1 * qd2 + qd2**2) * s2
    Y[..., 1, 0] = 0.0
    Y[..., 1, 1] = qdd1 + qdd2
    Y[..., 1, 2] = qdd1 * c2 + qd1**2 * s2
    return Y


def inertia_matrix(q: np.ndarray, pi: np.ndarray) -> np.ndarray:
    """Joint-space inertia ``M_q(q)`` of eq 1 from the base parameters, (..., 2, 2) kg m^2."""
    M11, M12, M22 = inertia_of_c2(np.cos(q[..., 1]), pi[0], pi[1], pi[2])
    M = np.empty(q.shape[:-1] + (2, 2))
    M[..., 0, 0] = M11
    M[..., 0, 1] = M[..., 1, 0] = M12
    M[..., 1, 1] = M22
    return M


def coriolis_matrix(q: np.ndarray, qd: np.ndarray, pi: np.ndarray) -> np.ndarray:
    """Coriolis/centrifugal matrix ``C(q, qd)`` of eq 1 (Christoffel form), (..., 2, 2)."""
    h = pi[2] * np.sin(q[..., 1])
    C = np.empty(q.shape[:-1] + (2, 2))
    C[..., 0, 0] = -h * qd[..., 1]
    C[..., 0, 1] = -h * (qd[..., 0] + qd[..., 1])
    C[..., 1, 0] = h * qd[..., 0]
    C[..., 1, 1] = 0.0
    return C


def inverse_dynamics(q: np.ndarray, qd: np.ndarray, qdd: np.ndarray, pi: np.ndarray) -> np.ndarray:
    """``tau_int + tau_ext = Y(q, qd, qdd) pi`` (eq 8 with the base regressor), (..., 2) N m."""
    return base_regressor(q, qd, qdd) @ np.asarray(pi)
