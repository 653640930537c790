"""Base inertial parameters (eq 12) and base regressor (eq 13) against the textbook dynamics."""

import numpy as np
import pytest

from hapticlab.model.rigid_body import (
    base_parameters,
    base_regressor,
    coriolis_matrix,
    inertia_matrix,
    inverse_dynamics,
)

ARM = dict(m1=1.93, m2=1.52, l1=0.29, lc1=0.165, lc2=0.19, I1=0.0141, I2=0.0188)


def textbook_dynamics(q, qd, qdd, m1, m2, l1, lc1, lc2, I1, I2):
    """M(q) qdd + C(q, qd) qd of a planar two-link arm written from masses and lengths
    (e.g. Spong, Hutchinson & Vidyasagar, Robot Modeling and Control, section 7.4)."""
    c2, s2 = np.cos(q[1]), np.sin(q[1])
    M11 = m1 * lc1**2 + m2 * (l1**2 + lc2**2 + 2 * l1 * lc2 * c2) + I1 + I2
    M12 = m2 * (lc2**2 + l1 * lc2 * c2) + I2
    M22 = m2 * lc2**2 + I2
    h = -m2 * l1 * lc2 * s2
    tau1 = M11 * qdd[0] + M12 * qdd[1] + h * qd[1] * qd[0] + h * (qd[0] + qd[1]) * qd[1]
    tau2 = M12 * qdd[0] + M22 * qdd[1] - h * qd[0] ** 2
    return np.array([tau1, tau2])


def test_base_parameters_reproduce_the_paper():
    np.testing.assert_allclose(base_parameters(**ARM), [0.1945, 0.0737, 0.0838], atol=6e-5)


def test_regressor_identity_against_textbook():
    rng = np.random.default_rng(3)
    pi = base_parameters(**ARM)
    for _ in range(50):
        q = rng.uniform([-0.5, 0.1], [1.5, 2.8])
        qd, qdd = rng.normal(0, 2, 2), rng.normal(0, 10, 2)
        expected = textbook_dynamics(q, qd, qdd, **ARM)
        np.testing.assert_allclose(
            base_regressor(q, qd, qdd) @ pi, expected, rtol=1e-12, atol=1e-12
        )
        np.testing.assert_allclose(inverse_dynamics(q, qd, qdd, pi), expected, atol=1e-12)
        M, C = inertia_matrix(q, pi), coriolis_matrix(q, qd, pi)
        np.testing.assert_allclose(M @ qdd + C @ qd, expected, atol=1e-12)


def test_inertia_matrix_is_symmetric_positive_definite_and_skew_property():
    rng = np.random.default_rng(4)
    pi = base_parameters(**ARM)
    for _ in range(20):
        q = rng.uniform([-0.5, 0.1], [1.5, 2.8])
        qd = rng.normal(0, 2, 2)
        M = inertia_matrix(q, pi)
        assert np.allclose(M, M.T) and np.all(np.linalg.eigvalsh(M) > 0)
        # dM/dt - 2C is skew-symmetric (passivity of eq 1)
        eps = 1e-7
        Md = (inertia_matrix(q + eps * qd, pi) - inertia_matrix(q - eps * qd, pi)) / (2 * eps)
        N = Md - 2 * coriolis_matrix(q, qd, pi)
        assert N + N.T == pytest.approx(np.zeros((2, 2)), abs=1e-7)


def test_regressor_broadcasts_over_stacks():
    q = np.ones((3, 4, 2))
    assert base_regressor(q, q, q).shape == (3, 4, 2, 3)
