"""Joint impedance torque law of the linear arm (eq 5-6).

``tau = b - K (q - q_d) - D (qd - qd_d)`` with ``b`` the torque the
impedance adds to (feedforward, noise, delayed voluntary feedback). Used by
:class:`hapticlab.sim.linear_arm.LinearArm` on arrays and by the simulated
world's compiled kernel (:mod:`hapticlab.model.kernel`) on floats
(``register_jitable``). Units: rad, rad/s, N m.
"""

from __future__ import annotations

from numba.extending import register_jitable


@register_jitable
def impedance_torque(e1, e2, ed1, ed2, b1, b2, K, D):
    """``b - K e - D ed`` for the error ``e = q - q_d`` and its rate ``ed``.

    Parameters
    ----------
    e1, e2, ed1, ed2 : float or array
        Joint error (rad) and its rate (rad/s).
    b1, b2 : float or array
        Torque the impedance adds to, N m.
    K, D : 4-tuples
        ``(K11, K12, K21, K22)`` of the stiffness (N m/rad) and damping (N m s/rad).
    """
    K11, K12, K21, K22 = K
    D11, D12, D21, D22 = D
    return (
        b1 - (K11 * e1 + K12 * e2) - (D11 * ed1 + D12 * ed2),
        b2 - (K21 * e1 + K22 * e2) - (D21 * ed1 + D22 * ed2),
    )
