"""Plausibility checks: estimates no arm can have are flagged, plausible ones are not."""

import numpy as np

from hapticlab.analysis.plausibility import impedance_warnings, inertia_warnings
from hapticlab.model.rigid_body import base_parameters

D_OK = np.array([[2.4, 1.2], [1.2, 1.4]])
K_OK = np.array([[29.0, 14.4], [14.4, 17.1]])


def codes(warnings):
    return [w.code for w in warnings]


def test_a_physical_arm_gives_no_warning():
    pi = base_parameters(1.9, 1.6, 0.3, 0.15, 0.2, 0.02, 0.015)
    assert inertia_warnings(pi, np.linspace(0.2, 2.5, 20)) == []
    assert impedance_warnings(D_OK, K_OK, np.full((2, 2), 1.0)) == []


def test_negative_inertia_is_flagged():
    """All-zero static forces give pi of -0.02 kg m^2 (issue 23)."""
    w = inertia_warnings(np.array([-0.021, -0.029, -0.025]), np.array([1.5]))
    assert codes(w) == ["pi_sign", "inertia_not_pd"]
    assert "pi1 = -0.021" in w[0].message and "static task" in w[0].message


def test_pi_that_no_masses_give_is_flagged_and_where_the_inertia_is_singular():
    pi = np.array([0.05, 0.05, 0.08])  # pi1 pi2 = 0.0025 < pi3^2 = 0.0064
    assert codes(inertia_warnings(pi)) == ["pi_inconsistent"]
    # det M = pi1 pi2 - pi3^2 cos^2 q2 > 0 near q2 = 90 deg, < 0 near a stretched arm
    assert codes(inertia_warnings(pi, np.array([1.5]))) == ["pi_inconsistent"]
    assert "inertia_not_pd" in codes(inertia_warnings(pi, np.array([0.3])))


def test_non_positive_damping_and_collapsed_stiffness_are_flagged():
    D = D_OK.copy()
    D[1, 1] = -1.2  # FJI at T_mov = 0.6 s
    assert codes(impedance_warnings(D, K_OK)) == ["damping_not_pd"]
    w = impedance_warnings(D_OK, np.full((2, 2), 1e-12))  # K collapsed to ~0
    assert codes(w) == ["stiffness_not_pd"]
    rank_one = np.outer([1.0, 0.5], [1.0, 0.5]) * 20.0
    assert codes(impedance_warnings(D_OK, rank_one)) == ["stiffness_not_pd"]


def test_stiffness_smaller_than_its_spread_is_flagged():
    K = np.array([[3.0, 1.0], [1.0, 0.76]])
    sd = np.array([[3.5, 1.0], [1.0, 0.86]])
    w = impedance_warnings(D_OK, K, sd)
    assert codes(w) == ["stiffness_below_spread"]
    assert "K11 = 3" in w[0].message and "K22 = 0.76" in w[0].message
    # an undefined spread (one window) is no evidence either way
    assert impedance_warnings(D_OK, K_OK, np.full((2, 2), np.nan)) == []


def test_non_finite_values_are_flagged():
    assert codes(inertia_warnings(np.array([np.nan, 0.07, 0.08]))) == ["non_finite"]
    assert codes(impedance_warnings(np.full((2, 2), np.inf), K_OK)) == ["non_finite"]
