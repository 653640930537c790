"""The simulated world's per-sample physics, compiled (numba, cached on disk).

The world (:class:`hapticlab.devices.simulated.world.SimulatedWorld`) is a
two-link arm whose hand holds the handle of two servo stages: per axis
``m_tot xdd = F - b xd + f_hand + f_ext`` with the CSP servo
``F = Kp (x_r - x) + Kd (v_r - xd)``. With the arm it is the coupled system of
:func:`hapticlab.model.coupling.coupled_acceleration` with ``M_a = diag(m_tot)``,
``D = diag(b + Kd)`` and ``u = Kp (x_r - x) + Kd v_r + f_ext``. One physics
sample is ``n`` explicit midpoint steps (``n = 1`` with the servo off); the
arm's inputs between the sample and half a sample later are interpolated
linearly in time (``lam``: time after the sample in half samples).

Everything here is composed of the model's ``register_jitable`` functions
(kinematics, coupling, setpoint, impedance): the equations are those of the
vectorised model functions, compiled. Argument conventions (tuples of floats):

- ``arm``: ``(l1, l2, sh1, sh2, pi0, pi1, pi2, m_tot1, m_tot2, M_handle1, M_handle2)``
  with ``sh`` the shoulder in the apparatus frame;
- ``servo1``, ``servo2``: ``(Kp, Kd, f_ext, b + Kd)`` of an axis (``Kp = Kd = 0``:
  the servo is off), ``seg1``, ``seg2``: its setpoint segment
  (:mod:`hapticlab.model.setpoint`);
- ``now``, ``mid``: the linear arm's inputs at the sample and half a sample later,
  ``(q_d1, q_d2, qd_d1, qd_d2, b1, b2)`` (:func:`hapticlab.model.impedance.impedance_torque`),
  ``K``, ``D``: its joint stiffness and damping (zero while it follows the handle).

numba compiles each function on first use and keeps the machine code in its
cache (``__pycache__`` next to this file, or ``NUMBA_CACHE_DIR``): the first
run in a fresh install compiles, later ones load. numba tracks only this file
for the cache: after editing a model function this module calls, touch this file.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numba.extending import register_jitable

from hapticlab.model.coupling import coupled_acceleration
from hapticlab.model.impedance import impedance_torque
from hapticlab.model.kinematics import arm_trig, hand_of_trig
from hapticlab.model.setpoint import servo_force


@register_jitable
def _evaluate(q1, q2, w1, w2, t, tau1, tau2, arm, servo1, seg1, servo2, seg2):
    """The coupled arm + handle at one instant:
    ``(qdd1, qdd2, x1, x2, v1, v2, a1, a2, u1, u2)`` (apparatus frame)."""
    l1, l2, sh1, sh2, pi0, pi1, pi2, m1, m2 = (
        arm[0],
        arm[1],
        arm[2],
        arm[3],
        arm[4],
        arm[5],
        arm[6],
        arm[7],
        arm[8],
    )
    s1, c1, s12, c12 = arm_trig(q1, q2)
    x1, x2 = hand_of_trig(s1, c1, s12, c12, l1, l2, sh1, sh2)
    u1 = servo_force(servo1[0], servo1[1], servo1[2], seg1, t, x1)
    u2 = servo_force(servo2[0], servo2[1], servo2[2], seg2, t, x2)
    qdd1, qdd2, v1, v2, a1, a2 = coupled_acceleration(
        s1,
        c1,
        s12,
        c12,
        np.sin(q2),
        np.cos(q2),
        w1,
        w2,
        tau1,
        tau2,
        u1,
        u2,
        (pi0, pi1, pi2),
        l1,
        l2,
        (m1, 0.0, 0.0, m2),
        (servo1[3], 0.0, 0.0, servo2[3]),
    )
    return qdd1, qdd2, x1, x2, v1, v2, a1, a2, u1, u2


@register_jitable
def _record(t, ev, arm, servo1, servo2):
    """The physics sample ``(t, x1, x2, v1, v2, a1, a2, f1, f2)`` of an evaluation, with
    ``f = f_hand + f_ext - M_handle xdd`` the force of the handle on the sensor and
    ``f_hand = m_tot xdd - u + D xd`` the hand's force on the handle."""
    _, _, x1, x2, v1, v2, a1, a2, u1, u2 = ev
    fh1 = arm[7] * a1 - u1 + servo1[3] * v1
    fh2 = arm[8] * a2 - u2 + servo2[3] * v2
    return (
        t,
        x1,
        x2,
        v1,
        v2,
        a1,
        a2,
        fh1 + servo1[2] - arm[9] * a1,
        fh2 + servo2[2] - arm[10] * a2,
    )


@register_jitable
def linear_torque_at(q1, q2, w1, w2, lam, now, mid, K, D):
    """The linear arm's ``tau_int`` (N m) at ``lam`` half samples after the sample: the
    torques with the inputs ``now`` (``lam = 0``) and ``mid`` (``lam = 1``),
    interpolated linearly (extrapolated for ``lam > 1``)."""
    t11, t12 = impedance_torque(
        q1 - mid[0], q2 - mid[1], w1 - mid[2], w2 - mid[3], mid[4], mid[5], K, D
    )
    if lam == 1.0:
        return t11, t12
    t01, t02 = impedance_torque(
        q1 - now[0], q2 - now[1], w1 - now[2], w2 - now[3], now[4], now[5], K, D
    )
    if lam == 0.0:
        return t01, t02
    return t01 + lam * (t11 - t01), t02 + lam * (t12 - t02)


@njit(cache=True)
def evaluate(q1, q2, w1, w2, t, tau1, tau2, arm, servo1, seg1, servo2, seg2):
    """:func:`_evaluate` for a caller in Python (an arm whose torque is not compiled)."""
    return _evaluate(q1, q2, w1, w2, t, tau1, tau2, arm, servo1, seg1, servo2, seg2)


@njit(cache=True)
def arm_sample(state, t, tau1, tau2, arm, servo1, seg1, servo2, seg2):
    """The sample at ``t`` of the arm in ``state`` with the torque ``tau``:
    ``(qdd1, qdd2, record)``."""
    q1, q2, w1, w2 = state
    ev = _evaluate(q1, q2, w1, w2, t, tau1, tau2, arm, servo1, seg1, servo2, seg2)
    return ev[0], ev[1], _record(t, ev, arm, servo1, servo2)


@njit(cache=True)
def linear_arm_sample(state, t, arm, servo1, seg1, servo2, seg2, now, mid, K, D):
    """The present sample of the linear arm: ``(qdd1, qdd2, record)``."""
    q1, q2, w1, w2 = state
    tau1, tau2 = linear_torque_at(q1, q2, w1, w2, 0.0, now, mid, K, D)
    ev = _evaluate(q1, q2, w1, w2, t, tau1, tau2, arm, servo1, seg1, servo2, seg2)
    return ev[0], ev[1], _record(t, ev, arm, servo1, servo2)


@njit(cache=True)
def linear_arm_step(state, t, hs, hh, lams, arm, servo1, seg1, servo2, seg2, now, mid, K, D):
    """One physics sample of the linear arm: ``(record, next_state)``.

    ``len(lams) // 2 + 1`` midpoint steps of ``hs`` (half ``hh``) from the
    sample at ``t``; ``lams`` are the interpolation fractions of the
    evaluations after the sample's own, in order (substep 0's midpoint, substep
    1's start, its midpoint, ...).
    """
    q1, q2, w1, w2 = state
    tau1, tau2 = linear_torque_at(q1, q2, w1, w2, 0.0, now, mid, K, D)
    ev = _evaluate(q1, q2, w1, w2, t, tau1, tau2, arm, servo1, seg1, servo2, seg2)
    rec = _record(t, ev, arm, servo1, servo2)
    qdd1, qdd2 = ev[0], ev[1]
    n = len(lams) // 2 + 1
    for j in range(n):
        s = j * hs
        if j:
            tau1, tau2 = linear_torque_at(q1, q2, w1, w2, lams[2 * j - 1], now, mid, K, D)
            ev = _evaluate(q1, q2, w1, w2, t + s, tau1, tau2, arm, servo1, seg1, servo2, seg2)
            qdd1, qdd2 = ev[0], ev[1]
        e1, e2 = q1 + hh * w1, q2 + hh * w2
        ew1, ew2 = w1 + hh * qdd1, w2 + hh * qdd2
        tau1, tau2 = linear_torque_at(e1, e2, ew1, ew2, lams[2 * j], now, mid, K, D)
        ev = _evaluate(e1, e2, ew1, ew2, t + s + hh, tau1, tau2, arm, servo1, seg1, servo2, seg2)
        q1, q2 = q1 + hs * ew1, q2 + hs * ew2
        w1, w2 = w1 + hs * ev[0], w2 + hs * ev[1]
    return rec, (q1, q2, w1, w2)


@register_jitable
def _free_evaluate(x1, x2, v1, v2, t, arm, servo1, seg1, servo2, seg2):
    """The handle without an arm, ``m_tot xdd = u - D xd``: ``(a1, a2)``."""
    u1 = servo_force(servo1[0], servo1[1], servo1[2], seg1, t, x1)
    u2 = servo_force(servo2[0], servo2[1], servo2[2], seg2, t, x2)
    return (u1 - servo1[3] * v1) / arm[7], (u2 - servo2[3] * v2) / arm[8]


@register_jitable
def _free_record(t, x1, x2, v1, v2, a1, a2, arm, servo1, servo2):
    """The sample of the free handle: the sensor force is ``f_ext - M_handle xdd``."""
    fh = 0.0  # no hand (kept as a term: the same rounding and signed zeros)
    return (
        t,
        x1,
        x2,
        v1,
        v2,
        a1,
        a2,
        fh + servo1[2] - arm[9] * a1,
        fh + servo2[2] - arm[10] * a2,
    )


@njit(cache=True)
def free_handle_sample(state, t, arm, servo1, seg1, servo2, seg2):
    """The present sample of the handle without an arm: ``(a1, a2, record)``."""
    x1, x2, v1, v2 = state
    a1, a2 = _free_evaluate(x1, x2, v1, v2, t, arm, servo1, seg1, servo2, seg2)
    return a1, a2, _free_record(t, x1, x2, v1, v2, a1, a2, arm, servo1, servo2)


@njit(cache=True)
def free_handle_step(state, t, hs, hh, n, arm, servo1, seg1, servo2, seg2):
    """One physics sample of the handle without an arm, ``n`` midpoint steps of ``hs``:
    ``(record, next_state)``; ``arm`` holds only the handle's constants here."""
    x1, x2, v1, v2 = state
    a1, a2 = _free_evaluate(x1, x2, v1, v2, t, arm, servo1, seg1, servo2, seg2)
    rec = _free_record(t, x1, x2, v1, v2, a1, a2, arm, servo1, servo2)
    for j in range(n):
        s = j * hs
        if j:
            a1, a2 = _free_evaluate(x1, x2, v1, v2, t + s, arm, servo1, seg1, servo2, seg2)
        hx1, hx2 = x1 + hh * v1, x2 + hh * v2
        hv1, hv2 = v1 + hh * a1, v2 + hh * a2
        m1, m2 = _free_evaluate(hx1, hx2, hv1, hv2, t + s + hh, arm, servo1, seg1, servo2, seg2)
        x1, x2, v1, v2 = x1 + hs * hv1, x2 + hs * hv2, v1 + hs * m1, v2 + hs * m2
    return rec, (x1, x2, v1, v2)
