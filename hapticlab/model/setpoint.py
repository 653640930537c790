"""The drive's setpoint interpolation and position servo (cyclic synchronous position).

A CSP drive interpolates from its present reference to each new setpoint over
one interpolation period ``T`` with a quintic, so the reference stays
continuous in position, velocity and acceleration and a stiff servo sees no
jumps; after ``T`` it extrapolates with the velocity feed-forward. A segment
is the 11-tuple ``(t0, T, p0, v0, a0/2, c3, c4, c5, p1, v1, a1)``: for
``s = t - t0 < T`` the reference is ``p0 + v0 s + a0/2 s^2 + c3 s^3 + c4 s^4 +
c5 s^5``, then ``p1 + v1 (s - T)``. Units: s, m, m/s, m/s^2, N.

The functions are plain arithmetic on floats that compile inside numba kernels
(``register_jitable``), so the simulated world's Python code and its compiled
kernel (:mod:`hapticlab.model.kernel`) share them.
"""

from __future__ import annotations

from numba.extending import register_jitable


@register_jitable
def reference_state(segment, t):
    """Reference position, velocity and acceleration of ``segment`` at time ``t``.

    A time before the segment's start gives its start (a setpoint given between
    physics samples starts at its own time).
    """
    t0, T, p0, v0, h, c3, c4, c5, p1, v1, a1 = segment
    s = t - t0
    if s < T:
        if s < 0.0:
            s = 0.0
        x = p0 + s * (v0 + s * (h + s * (c3 + s * (c4 + s * c5))))
        v = v0 + s * (2.0 * h + s * (3.0 * c3 + s * (4.0 * c4 + s * 5.0 * c5)))
        return x, v, 2.0 * h + s * (6.0 * c3 + s * (12.0 * c4 + s * 20.0 * c5))
    return p1 + v1 * (s - T), v1, a1


@register_jitable
def quintic_segment(segment, t0: float, T: float, p1: float, v1: float) -> tuple:
    """The segment from the reference of ``segment`` at ``t0`` to the setpoint
    ``(p1, v1)`` over ``T`` seconds.

    The quintic joins the present reference's position, velocity and
    acceleration to ``p1``, ``v1`` and the setpoints' own acceleration
    ``(v1 - v1_previous) / T``.
    """
    x0, v0, a0 = reference_state(segment, t0)
    a1 = (v1 - segment[9]) / T
    d = p1 - (x0 + v0 * T + 0.5 * a0 * T * T)
    dv = v1 - (v0 + a0 * T)
    da = a1 - a0
    T2 = T * T
    c3 = (20.0 * d - 8.0 * dv * T + da * T2) / (2.0 * T2 * T)
    c4 = (-30.0 * d + 14.0 * dv * T - 2.0 * da * T2) / (2.0 * T2 * T2)
    c5 = (12.0 * d - 6.0 * dv * T + da * T2) / (2.0 * T2 * T2 * T)
    return (t0, T, x0, v0, 0.5 * a0, c3, c4, c5, p1, v1, a1)


def hold_segment(t0: float, x: float) -> tuple:
    """The segment that holds ``x`` from ``t0`` (an axis just enabled)."""
    return (t0, 0.0, x, 0.0, 0.0, 0.0, 0.0, 0.0, x, 0.0, 0.0)


@register_jitable
def servo_force(kp, kd, fe, segment, t, x):
    """Force on the handle of one axis: ``Kp (x_r - x) + Kd v_r + f_ext`` (``f_ext``
    alone when the servo is off, ``Kp = Kd = 0``)."""
    if kp == 0.0 and kd == 0.0:
        return fe
    xr, vr, _ = reference_state(segment, t)
    return kp * (xr - x) + kd * vr + fe
