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

The world keeps all of these in one float64 array, the *buffer* (layout:
:data:`STATE`, :data:`ARM`, :data:`SERVO1`, ...): a compiled function called
from Python with arrays is dispatched in a fraction of a microsecond, with
tuples in several. :func:`linear_arm_advance` and :func:`free_handle_advance`
step any number of physics samples in one call, forming the linear arm's
inputs of each sample (:func:`linear_inputs`) and writing each sample into the
world's ring of records, then evaluate the present sample.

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
from hapticlab.model.setpoint import quintic_segment, servo_force

# ---------------------------------------------------------------------- buffer layout
STATE = 0
"""Offset of the state in the world's buffer: ``(q1, q2, w1, w2)`` with an arm,
``(x1, x2, v1, v2)`` for the free handle."""
ARM = 4
"""Offset of the 11 constants ``arm`` (see above)."""
SERVO1 = 15
"""Offset of ``servo1`` (4 values); ``servo2`` follows at :data:`SERVO2`."""
SERVO2 = 19
SEG1 = 23
"""Offset of ``seg1`` (11 values, :mod:`hapticlab.model.setpoint`); ``seg2`` at :data:`SEG2`."""
SEG2 = 34
INPUTS = 45
"""Offset of the linear arm's inputs of the present sample: ``now`` (6), ``mid``
(6), ``K`` (4), ``D`` (4)."""

RECORD = 9
"""Values of a record ``(t, x1, x2, v1, v2, a1, a2, f1, f2)``."""
PRESENT = 2 + RECORD
"""Values of a present evaluation: ``(qdd1, qdd2)`` (or ``(a1, a2)``) and the record."""
PRESENT_AT = 65
"""Offset of the present evaluation (:data:`PRESENT` values), which the advancing
kernels write."""
PLANS = PRESENT_AT + PRESENT
"""Offset of the substep plans: their lengths ``(n_on, n_off)``, then the plan with a
servo axis on (``n_on`` values ``(hs, hh, lam...)``), then the plan without."""


def buffer_size(n_on: int, n_off: int) -> int:
    """Length of a world's buffer whose plans have ``n_on`` and ``n_off`` values."""
    return PLANS + 2 + n_on + n_off


def store_plans(buf: np.ndarray, on: np.ndarray, off: np.ndarray) -> None:
    """Write the substep plans ``on`` and ``off`` (``(hs, hh, lam...)``) into ``buf``."""
    n_on, n_off = len(on), len(off)
    buf[PLANS], buf[PLANS + 1] = n_on, n_off
    buf[PLANS + 2 : PLANS + 2 + n_on] = on
    buf[PLANS + 2 + n_on : PLANS + 2 + n_on + n_off] = off


@register_jitable
def _plan(buf):
    """The substep plan of the buffer's servo: ``on`` while a servo axis is on, else
    ``off`` (views of the buffer)."""
    n_on, n_off = int(buf[PLANS]), int(buf[PLANS + 1])
    a = PLANS + 2
    if buf[SERVO1] != 0.0 or buf[SERVO2] != 0.0:
        return buf[a : a + n_on]
    return buf[a + n_on : a + n_on + n_off]


# ---------------------------------------------------------------------- participant layout
P_MODE = 0
"""Index of the linear participant's intention in its parameter vector:
:data:`FOLLOW`, :data:`HOLD` or :data:`REACH`."""
FOLLOW, HOLD, REACH = 0.0, 1.0, 2.0
P_K0 = 1
"""Physics sample at which the present reach started."""
P_N_MV = 2
"""Samples of the reach's desired movement."""
P_DELAY = 3
"""Delay of the voluntary feedback, samples."""
P_HIST = 4
"""Length of the ring of reach errors."""
P_NOISE_BASE = 5
"""Physics sample of row 0 of the noise rows."""
P_NOISE_ON = 6
"""1: the noise rows are a stream; 0: two constant rows."""
P_HOLD = 7
"""The held posture (2 values)."""
P_K = 9
"""Joint stiffness K_q (4, row-major), then D_q at :data:`P_D`, the voluntary
feedback's K_v at :data:`P_KV` and D_v at :data:`P_DV`."""
P_D = 13
P_KV = 17
P_DV = 21
P_SIZE = 25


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


# ---------------------------------------------------------------------- the buffer's functions
@njit(cache=True)
def set_segment(buf, axis, t0, interpolation, p1, v1, dt, max_interpolation):
    """Start the setpoint segment of ``axis`` toward ``(p1, v1)`` at ``t0``
    (:func:`hapticlab.model.setpoint.quintic_segment`).

    The interpolation time is ``interpolation`` (at least ``dt``) or, when it is
    negative, the time since the previous setpoint, between ``dt`` and
    ``max_interpolation``.
    """
    start_segment(buf, axis, t0, interpolation, p1, v1, dt, max_interpolation)


@njit(cache=True)
def set_segments(buf, axis1, i1, p1, v1, axis2, i2, p2, v2, t0, dt, max_interpolation):
    """:func:`set_segment` of ``axis1`` toward ``(p1, v1)`` with the interpolation
    ``i1``, then of ``axis2``, both at ``t0``: a control cycle's two setpoints in one
    call."""
    start_segment(buf, axis1, t0, i1, p1, v1, dt, max_interpolation)
    start_segment(buf, axis2, t0, i2, p2, v2, dt, max_interpolation)


@register_jitable
def start_segment(buf, axis, t0, interpolation, p1, v1, dt, max_interpolation):
    """The body of :func:`set_segment` (compiled into its callers)."""
    o = SEG1 if axis == 0 else SEG2
    seg = buf[o : o + 11]
    if interpolation < 0.0:
        T = t0 - seg[0]
        if dt > T:
            T = dt
        if max_interpolation < T:
            T = max_interpolation
    else:
        T = max(interpolation, dt)
    new = quintic_segment(seg, t0, T, p1, v1)
    for i in range(11):
        buf[o + i] = new[i]


@register_jitable
def linear_inputs(k, q1, q2, w1, w2, P, noise, mv, hist, inp):
    """The linear arm's inputs of physics sample ``k`` in state ``q``, ``qd``, written
    to ``inp`` (``now``, ``mid``, ``K``, ``D``, 20 values); a reach also records the
    sample's error in ``hist`` for the delayed voluntary feedback.

    ``P`` is the participant's parameter vector (:data:`P_MODE`, ...),
    ``noise`` its torque-noise rows (row ``k - P[P_NOISE_BASE]``, N m, two
    channels), ``mv`` the reach's desired movement, one row per sample:
    ``q_d (2), qd_d (2), tau_ff (2)`` and the same half a sample later.
    ``now`` and ``mid`` are ``(q_d1, q_d2, qd_d1, qd_d2, b1, b2)`` at the sample
    and half a sample later: the desired state and the torque ``b`` the
    impedance (eq 5-6) adds to: feedforward, noise (the mean of two rows
    half a sample later) and the delayed voluntary feedback
    ``K_v e(t - delta_v) + D_v ed(t - delta_v)``.
    """
    if P[P_NOISE_ON] != 0.0:
        r = k - int(P[P_NOISE_BASE])
    else:
        r = 0
    n00, n01 = noise[r, 0], noise[r, 1]
    n10, n11 = noise[r + 1, 0], noise[r + 1, 1]
    nm0, nm1 = 0.5 * (n00 + n10), 0.5 * (n01 + n11)
    mode = P[P_MODE]
    if mode == FOLLOW:  # no impedance: only the noise
        for i in range(20):
            inp[i] = 0.0
        inp[4], inp[5] = n00, n01
        inp[10], inp[11] = nm0, nm1
        return
    for i in range(4):
        inp[12 + i] = P[P_K + i]
        inp[16 + i] = P[P_D + i]
    if mode == HOLD:
        h1, h2 = P[P_HOLD], P[P_HOLD + 1]
        inp[0], inp[1], inp[2], inp[3], inp[4], inp[5] = h1, h2, 0.0, 0.0, n00, n01
        inp[6], inp[7], inp[8], inp[9], inp[10], inp[11] = h1, h2, 0.0, 0.0, nm0, nm1
        return
    j = k - int(P[P_K0])
    i = min(j, int(P[P_N_MV]) - 1)
    qd1, qd2, wd1, wd2 = mv[i, 0], mv[i, 1], mv[i, 2], mv[i, 3]
    L = int(P[P_HIST])
    h = j % L
    hist[h, 0], hist[h, 1] = q1 - qd1, q2 - qd2
    hist[h, 2], hist[h, 3] = w1 - wd1, w2 - wd2
    b0, b1 = mv[i, 4] + n00, mv[i, 5] + n01
    bm0, bm1 = mv[i, 10] + nm0, mv[i, 11] + nm1
    d = int(P[P_DELAY])
    if j >= d:  # the delayed voluntary feedback, the same law with K_v, D_v
        Kv = P[P_KV : P_KV + 4]
        Dv = P[P_DV : P_DV + 4]
        a = (j - d) % L
        e1, e2, ed1, ed2 = hist[a, 0], hist[a, 1], hist[a, 2], hist[a, 3]
        b0, b1 = impedance_torque(e1, e2, ed1, ed2, b0, b1, Kv, Dv)
        if d >= 1:
            c = (j + 1 - d) % L
            e1 = 0.5 * (e1 + hist[c, 0])
            e2 = 0.5 * (e2 + hist[c, 1])
            ed1 = 0.5 * (ed1 + hist[c, 2])
            ed2 = 0.5 * (ed2 + hist[c, 3])
            bm0, bm1 = impedance_torque(e1, e2, ed1, ed2, bm0, bm1, Kv, Dv)
    inp[0], inp[1], inp[2], inp[3], inp[4], inp[5] = qd1, qd2, wd1, wd2, b0, b1
    inp[6], inp[7], inp[8], inp[9] = mv[i, 6], mv[i, 7], mv[i, 8], mv[i, 9]
    inp[10], inp[11] = bm0, bm1


@njit(cache=True)
def linear_inputs_of(k, q1, q2, w1, w2, P, noise, mv, hist, inp):
    """:func:`linear_inputs` for a caller in Python."""
    linear_inputs(k, q1, q2, w1, w2, P, noise, mv, hist, inp)


@register_jitable
def _store_present(present, a1, a2, rec):
    present[0], present[1] = a1, a2
    for i in range(RECORD):
        present[2 + i] = rec[i]


@njit(cache=True)
def linear_arm_advance(buf, k, n, dt, P, noise, mv, hist, ring):
    """Step the linear arm from physics sample ``k`` by ``n`` samples, then evaluate the
    present sample ``k + n`` into the buffer (:data:`PRESENT_AT`).

    Each sample forms the arm's inputs (:func:`linear_inputs`), is taken as
    :func:`linear_arm_step` with the buffer's substep plan (:data:`PLANS`: one
    while a servo axis is on, another without), and is stored in
    ``ring[sample % len(ring)]``. The servo and setpoints are those of the
    buffer throughout (they change only between calls). Five arrays: each array
    argument costs its unboxing at every call from Python, so the world's own
    arrays (plans, present) live in its buffer.
    """
    arm = buf[ARM : ARM + 11]
    servo1 = buf[SERVO1 : SERVO1 + 4]
    servo2 = buf[SERVO2 : SERVO2 + 4]
    seg1 = buf[SEG1 : SEG1 + 11]
    seg2 = buf[SEG2 : SEG2 + 11]
    inp = buf[INPUTS : INPUTS + 20]
    now, mid, K, D = inp[0:6], inp[6:12], inp[12:16], inp[16:20]
    present = buf[PRESENT_AT : PRESENT_AT + PRESENT]
    plan = _plan(buf)
    hs, hh, lams = plan[0], plan[1], plan[2:]
    L = ring.shape[0]
    state = (buf[0], buf[1], buf[2], buf[3])
    for j in range(n):
        kk = k + j
        linear_inputs(kk, state[0], state[1], state[2], state[3], P, noise, mv, hist, inp)
        rec, state = linear_arm_step(
            state, kk * dt, hs, hh, lams, arm, servo1, seg1, servo2, seg2, now, mid, K, D
        )
        r = ring[kk % L]
        for i in range(RECORD):
            r[i] = rec[i]
    buf[0], buf[1], buf[2], buf[3] = state
    kk = k + n
    linear_inputs(kk, state[0], state[1], state[2], state[3], P, noise, mv, hist, inp)
    qdd1, qdd2, rec = linear_arm_sample(
        state, kk * dt, arm, servo1, seg1, servo2, seg2, now, mid, K, D
    )
    _store_present(present, qdd1, qdd2, rec)


@njit(cache=True)
def free_handle_advance(buf, k, n, dt, ring):
    """Step the handle without an arm from sample ``k`` by ``n`` samples (as
    :func:`linear_arm_advance`), then evaluate the present sample into the buffer."""
    arm = buf[ARM : ARM + 11]
    servo1 = buf[SERVO1 : SERVO1 + 4]
    servo2 = buf[SERVO2 : SERVO2 + 4]
    seg1 = buf[SEG1 : SEG1 + 11]
    seg2 = buf[SEG2 : SEG2 + 11]
    present = buf[PRESENT_AT : PRESENT_AT + PRESENT]
    plan = _plan(buf)
    hs, hh, steps = plan[0], plan[1], (len(plan) - 2) // 2 + 1
    L = ring.shape[0]
    state = (buf[0], buf[1], buf[2], buf[3])
    for j in range(n):
        kk = k + j
        rec, state = free_handle_step(
            state, kk * dt, hs, hh, steps, arm, servo1, seg1, servo2, seg2
        )
        r = ring[kk % L]
        for i in range(RECORD):
            r[i] = rec[i]
    buf[0], buf[1], buf[2], buf[3] = state
    a1, a2, rec = free_handle_sample(state, (k + n) * dt, arm, servo1, seg1, servo2, seg2)
    _store_present(present, a1, a2, rec)


@register_jitable
def _buffer_evaluate(buf, q1, q2, w1, w2, t, tau1, tau2):
    """:func:`_evaluate` with the buffer's constants, servo and setpoints."""
    seg1, seg2 = buf[SEG1 : SEG1 + 11], buf[SEG2 : SEG2 + 11]
    servo1, servo2 = buf[SERVO1 : SERVO1 + 4], buf[SERVO2 : SERVO2 + 4]
    arm = buf[ARM : ARM + 11]
    return _evaluate(q1, q2, w1, w2, t, tau1, tau2, arm, servo1, seg1, servo2, seg2)


@njit(cache=True)
def arm_present(buf, t, tau1, tau2, present):
    """The present sample of an arm whose torque ``tau`` comes from Python, into
    ``present``."""
    ev = _buffer_evaluate(buf, buf[0], buf[1], buf[2], buf[3], t, tau1, tau2)
    rec = _record(t, ev, buf[ARM : ARM + 11], buf[SERVO1 : SERVO1 + 4], buf[SERVO2 : SERVO2 + 4])
    _store_present(present, ev[0], ev[1], rec)


@njit(cache=True)
def arm_evaluate(buf, q1, q2, w1, w2, t, tau1, tau2):
    """:func:`_evaluate` with the buffer's constants, servo and setpoints (an arm whose
    torque is not compiled)."""
    return _buffer_evaluate(buf, q1, q2, w1, w2, t, tau1, tau2)
