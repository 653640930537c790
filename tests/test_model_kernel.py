"""The compiled world kernel agrees with the vectorised model functions."""

import numpy as np
import pytest

from hapticlab.model import kernel
from hapticlab.model.coupling import admittance_coupled_acceleration
from hapticlab.model.impedance import impedance_torque
from hapticlab.model.kinematics import (
    arm_trig,
    forward_kinematics,
    jacobian,
    jacobian_dot,
    jacobian_dot_qd_of_trig,
)
from hapticlab.model.setpoint import hold_segment, quintic_segment, reference_state, servo_force

L1, L2 = 0.29, 0.34
PI = (0.1945, 0.0737, 0.0838)
SHOULDER = (0.01, -0.45)
M_TOT = (2.25, 2.4)
M_HANDLE = (0.25, 0.3)
ARM = (L1, L2, *SHOULDER, *PI, *M_TOT, *M_HANDLE)


def _random_case(rng):
    """A random joint state, torque, time and two servo axes with random segments."""
    q = np.array([0.9, 1.6]) + rng.normal(0.0, 0.3, 2)
    qd = rng.normal(0.0, 1.5, 2)
    tau = rng.normal(0.0, 3.0, 2)
    t = rng.uniform(0.0, 0.02)
    servos, segs = [], []
    for axis in range(2):
        seg = hold_segment(0.0, rng.normal(0.0, 0.1))
        seg = quintic_segment(seg, rng.uniform(0.0, 0.01), 0.005, rng.normal(0.0, 0.1), 0.2)
        on = axis == 0 or rng.uniform() < 0.5
        kp, kd = (3.5e6 * rng.uniform(0.5, 1.5), 5.6e3) if on else (0.0, 0.0)
        servos.append((kp, kd, rng.normal(0.0, 2.0), 5.0 + kd))
        segs.append(seg)
    return q, qd, tau, t, servos, segs


def _vectorised(q, qd, tau, t, servos, segs):
    """The same instant from the vectorised model functions (NumPy, uncompiled)."""
    x = forward_kinematics(q, L1, L2) + np.array(SHOULDER)
    u = np.array(
        [servo_force(s[0], s[1], s[2], g, t, xi) for s, g, xi in zip(servos, segs, x, strict=True)]
    )
    M_a = np.diag(M_TOT)
    D = np.diag([servos[0][3], servos[1][3]])
    qdd = admittance_coupled_acceleration(q, qd, tau, u, np.array(PI), L1, L2, M_a, D)
    J = jacobian(q, L1, L2)
    xd = J @ qd
    xdd = J @ qdd + jacobian_dot(q, qd, L1, L2) @ qd
    return qdd, x, xd, xdd, u


def test_compiled_evaluation_equals_vectorised_model():
    rng = np.random.default_rng(11)
    for _ in range(200):
        q, qd, tau, t, servos, segs = _random_case(rng)
        ev = kernel.evaluate(*q, *qd, t, *tau, ARM, servos[0], segs[0], servos[1], segs[1])
        qdd, x, xd, xdd, u = _vectorised(q, qd, tau, t, servos, segs)
        np.testing.assert_allclose(ev[0:2], qdd, rtol=1e-12, atol=1e-10)
        np.testing.assert_allclose(ev[2:4], x, rtol=0, atol=1e-15)
        np.testing.assert_allclose(ev[4:6], xd, rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(ev[6:8], xdd, rtol=1e-12, atol=1e-10)
        np.testing.assert_allclose(ev[8:10], u, rtol=1e-13, atol=1e-12)


def test_vectorised_coupling_over_stacks_equals_each_sample():
    """admittance_coupled_acceleration on a (n, 2) stack is the compiled evaluation row by
    row (the servo off, u the perturbation force)."""
    rng = np.random.default_rng(3)
    n = 50
    q = np.array([0.9, 1.6]) + rng.normal(0.0, 0.3, (n, 2))
    qd, tau, u = rng.normal(0.0, 1.5, (n, 2)), rng.normal(0.0, 3.0, (n, 2)), rng.normal(size=(n, 2))
    D = (5.0, 7.0)
    qdd = admittance_coupled_acceleration(
        q, qd, tau, u, np.array(PI), L1, L2, np.diag(M_TOT), np.diag(D)
    )
    seg = hold_segment(0.0, 0.0)
    for i in range(n):
        servos = [(0.0, 0.0, u[i, 0], D[0]), (0.0, 0.0, u[i, 1], D[1])]
        ev = kernel.evaluate(*q[i], *qd[i], 0.0, *tau[i], ARM, servos[0], seg, servos[1], seg)
        np.testing.assert_allclose(ev[:2], qdd[i], rtol=1e-12, atol=1e-10)


@pytest.mark.parametrize("n", [1, 4])
def test_compiled_step_equals_interpreted_step(n):
    """linear_arm_step compiled and run as plain Python over the same model functions
    give the same sample and next state, with n midpoint substeps."""
    from hapticlab.devices.simulated.world import SimulatedWorld

    hs, hh, lams, _ = SimulatedWorld._plan_substeps(n, 2.5e-4)
    rng = np.random.default_rng(7 + n)
    K = (29.05, 14.37, 14.37, 17.08)
    D = tuple(v / 12.0 for v in K)
    for _ in range(50):
        q, qd, tau, t, servos, segs = _random_case(rng)
        now = (*(q + rng.normal(0, 0.01, 2)), *rng.normal(0, 0.1, 2), *rng.normal(0, 1.0, 2))
        mid = tuple(v + rng.normal(0, 0.01) for v in now)
        args = ((*q, *qd), t, hs, hh, lams, ARM, servos[0], segs[0], servos[1], segs[1])
        compiled = kernel.linear_arm_step(*args, now, mid, K, D)
        python = kernel.linear_arm_step.py_func(*args, now, mid, K, D)
        np.testing.assert_allclose(compiled[0], python[0], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(compiled[1], python[1], rtol=1e-13, atol=1e-14)
        assert compiled[1] != (*q, *qd)  # it stepped
        sample = kernel.linear_arm_sample((*q, *qd), t, ARM, *args[6:10], now, mid, K, D)
        assert sample[2] == compiled[0]  # the sample is the step's first stage


def test_reference_is_continuous_at_a_new_setpoint():
    """The quintic starts at the previous reference's position, velocity and acceleration
    and ends at the setpoint with its velocity."""
    seg = quintic_segment(hold_segment(0.0, 0.1), 0.0, 0.004, 0.102, 0.5)
    before = reference_state(seg, 0.003)
    new = quintic_segment(seg, 0.003, 0.004, 0.104, 0.5)
    np.testing.assert_allclose(reference_state(new, 0.003), before, rtol=1e-12, atol=1e-12)
    x, v, _ = reference_state(new, 0.007)
    np.testing.assert_allclose((x, v), (0.104, 0.5), rtol=1e-12)
    assert reference_state(new, 0.009)[:2] == (0.104 + 0.5 * (0.009 - 0.003 - 0.004), 0.5)


def test_scalar_kinematics_and_impedance_law_equal_the_matrix_forms():
    rng = np.random.default_rng(5)
    q, qd = rng.normal(1.0, 0.4, (20, 2)), rng.normal(0.0, 2.0, (20, 2))
    jq = np.stack(jacobian_dot_qd_of_trig(*arm_trig(q[:, 0], q[:, 1]), *qd.T, L1, L2), -1)
    np.testing.assert_allclose(jq, np.einsum("nij,nj->ni", jacobian_dot(q, qd, L1, L2), qd))
    K, D = rng.normal(size=(2, 2)), rng.normal(size=(2, 2))
    e, ed, b = rng.normal(size=(3, 20, 2))
    tau = np.stack(impedance_torque(*e.T, *ed.T, *b.T, tuple(K.ravel()), tuple(D.ravel())), -1)
    np.testing.assert_allclose(tau, b - e @ K.T - ed @ D.T, rtol=1e-12, atol=1e-12)
