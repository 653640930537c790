"""Inverse/forward kinematics (eq 21-22), Jacobian, joint kinematics, eq 23."""

import numpy as np
import pytest

from hapticlab.model.kinematics import (
    endpoint_impedance,
    external_torque,
    forward_kinematics,
    inverse_kinematics,
    jacobian,
    jacobian_dot,
    joint_kinematics,
)

L1, L2 = 0.29, 0.34


@pytest.fixture
def workspace_points():
    rng = np.random.default_rng(1)
    return np.stack([rng.uniform(-0.2, 0.2, 500), rng.uniform(0.25, 0.6, 500)], axis=1)


def test_ik_fk_round_trip(workspace_points):
    q = inverse_kinematics(workspace_points, L1, L2)
    np.testing.assert_allclose(forward_kinematics(q, L1, L2), workspace_points, atol=1e-12)
    assert np.all(q[:, 1] > 0)  # elbow flexed: right-arm configuration


def test_fk_ik_round_trip():
    rng = np.random.default_rng(2)
    q = np.stack([rng.uniform(0.2, 1.4, 200), rng.uniform(0.3, 2.5, 200)], axis=1)
    np.testing.assert_allclose(
        inverse_kinematics(forward_kinematics(q, L1, L2), L1, L2), q, atol=1e-10
    )


def test_out_of_reach():
    with pytest.raises(ValueError, match="out of reach"):
        inverse_kinematics(np.array([0.0, 0.7]), L1, L2)


def test_jacobian_and_its_derivative_by_finite_differences():
    q = np.array([0.6, 1.7])
    qd = np.array([0.4, -0.9])
    eps = 1e-6
    J = jacobian(q, L1, L2)
    for j in range(2):
        dq = np.zeros(2)
        dq[j] = eps
        col = (forward_kinematics(q + dq, L1, L2) - forward_kinematics(q - dq, L1, L2)) / (2 * eps)
        np.testing.assert_allclose(J[:, j], col, atol=1e-8)
    Jd_fd = (jacobian(q + eps * qd, L1, L2) - jacobian(q - eps * qd, L1, L2)) / (2 * eps)
    np.testing.assert_allclose(jacobian_dot(q, qd, L1, L2), Jd_fd, atol=1e-8)


def test_joint_kinematics_of_a_known_joint_trajectory():
    t = np.linspace(0, 1, 2001)
    q = np.stack([0.5 + 0.3 * np.sin(2 * t), 1.6 + 0.2 * np.cos(3 * t)], axis=1)
    qd = np.stack([0.6 * np.cos(2 * t), -0.6 * np.sin(3 * t)], axis=1)
    qdd = np.stack([-1.2 * np.sin(2 * t), -1.8 * np.cos(3 * t)], axis=1)
    x = forward_kinematics(q, L1, L2)
    J = jacobian(q, L1, L2)
    xd = np.einsum("nij,nj->ni", J, qd)
    xdd = np.einsum("nij,nj->ni", J, qdd) + np.einsum("nij,nj->ni", jacobian_dot(q, qd, L1, L2), qd)
    q2, qd2, qdd2 = joint_kinematics(x, xd, xdd, L1, L2)
    np.testing.assert_allclose(q2, q, atol=1e-10)
    np.testing.assert_allclose(qd2, qd, atol=1e-9)
    np.testing.assert_allclose(qdd2, qdd, atol=1e-8)


def test_external_torque_is_virtual_work():
    """tau = J^T u: the power u . xd equals tau . qd (eq 23)."""
    q = np.array([0.7, 1.5])
    qd = np.array([0.3, -0.2])
    u = np.array([3.0, -4.0])
    tau = external_torque(q, u, L1, L2)
    assert tau @ qd == pytest.approx(u @ (jacobian(q, L1, L2) @ qd))


def test_endpoint_impedance_maps_back():
    q = np.array([0.7, 1.5])
    K_q = np.array([[29.0, 14.0], [14.0, 17.0]])
    K_x = endpoint_impedance(K_q, q, L1, L2)
    J = jacobian(q, L1, L2)
    np.testing.assert_allclose(J.T @ K_x @ J, K_q, atol=1e-9)
