"""The independent test bed (hapticlab.sim.testbed): its physics against known truth.

The checks use only the test bed's own functions and first principles (energy,
finite differences, the Cartesian stiffness of a held arm), never the
estimator's model, so that the test bed stays an independent reference.
"""

from __future__ import annotations

import ast
import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from hapticlab.cli import main
from hapticlab.session import read_session
from hapticlab.sim import testbed as tb

SOURCE = Path(tb.__file__)


def test_the_test_bed_imports_nothing_of_the_estimator_or_the_other_simulator():
    tree = ast.parse(SOURCE.read_text())
    imported = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            imported |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            assert node.level == 0, "relative import in the test bed"
            imported.add(node.module or "")
    hapticlab = {m for m in imported if m.split(".")[0] == "hapticlab"}
    assert hapticlab == {"hapticlab.session"}
    third_party = {m.split(".")[0] for m in imported} - {"hapticlab", "__future__"}
    assert third_party <= {
        "numpy",
        "scipy",
        "numba",
        "h5py",
        "json",
        "math",
        "dataclasses",
        "pathlib",
    }


def test_mass_matrix_and_coriolis_conserve_energy_of_the_free_arm():
    """With Ṁ − 2C skew-symmetric, a free arm (τ = 0) keeps its kinetic energy ½ q̇ᵀ M q̇."""
    seg = tb.Segments()
    pi = seg.pi
    dt = 2.5e-4
    q, qd = np.array([0.4, 1.2]), np.array([1.5, -2.0])
    e0 = tb.kinetic_energy(q, qd, pi)

    def acc(q, qd):
        m11, m12, m22 = tb.mass_matrix(q[1], pi)
        M = np.array([[m11, m12], [m12, m22]])
        return np.linalg.solve(M, -tb.coriolis_torque(q[1], qd, pi))

    for _ in range(2000):  # 0.5 s of RK4
        k1q, k1v = qd, acc(q, qd)
        k2q, k2v = qd + 0.5 * dt * k1v, acc(q + 0.5 * dt * k1q, qd + 0.5 * dt * k1v)
        k3q, k3v = qd + 0.5 * dt * k2v, acc(q + 0.5 * dt * k2q, qd + 0.5 * dt * k2v)
        k4q, k4v = qd + dt * k3v, acc(q + dt * k3q, qd + dt * k3v)
        q = q + dt / 6 * (k1q + 2 * k2q + 2 * k3q + k4q)
        qd = qd + dt / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)
    assert tb.kinetic_energy(q, qd, pi) == pytest.approx(e0, rel=1e-9)
    assert not np.allclose(q, [0.4, 1.2])


def test_jacobian_and_its_rate_against_finite_differences_of_the_forward_kinematics():
    seg = tb.Segments()
    q, qd = np.array([0.3, 1.4]), np.array([0.7, -1.1])
    h = 1e-6
    J_fd = np.stack(
        [
            (
                tb.forward_kinematics(q + h * e, seg.l1, seg.l2)
                - tb.forward_kinematics(q - h * e, seg.l1, seg.l2)
            )
            / (2 * h)
            for e in np.eye(2)
        ],
        axis=-1,
    )
    np.testing.assert_allclose(tb.hand_jacobian(q, seg.l1, seg.l2), J_fd, atol=1e-8)
    # J̇ q̇ = d/dt (J(q(t)) q̇) along q(t) = q + t q̇
    Jp = tb.hand_jacobian(q + h * qd, seg.l1, seg.l2)
    Jm = tb.hand_jacobian(q - h * qd, seg.l1, seg.l2)
    np.testing.assert_allclose(
        tb.jacobian_rate_times(q, qd, seg.l1, seg.l2), (Jp - Jm) @ qd / (2 * h), atol=1e-7
    )
    x = tb.forward_kinematics(q, seg.l1, seg.l2)
    np.testing.assert_allclose(tb.inverse_kinematics(x, seg.l1, seg.l2), q, atol=1e-12)


def test_a_held_displacement_gives_the_cartesian_stiffness_force():
    """Static hold: f_sensor = −J⁻ᵀ K J⁻¹ Δx for a small displacement (no motion, no noise)."""
    seg = tb.Segments()
    case = tb.CASES["anisotropic"]
    posture = np.array([0.05, 0.42])
    q0 = tb.inverse_kinematics(posture, seg.l1, seg.l2)
    h = 1e-6  # finite-difference Jacobian: not the test bed's hand_jacobian
    J = np.stack(
        [
            (
                tb.forward_kinematics(q0 + h * e, seg.l1, seg.l2)
                - tb.forward_kinematics(q0 - h * e, seg.l1, seg.l2)
            )
            / (2 * h)
            for e in np.eye(2)
        ],
        axis=-1,
    )
    K_x = np.linalg.inv(J).T @ case.K @ np.linalg.inv(J)
    for dx in (np.array([1e-4, 0.0]), np.array([0.0, -1e-4]), np.array([7e-5, 7e-5])):
        x = (posture + dx)[None]
        zero = np.zeros((1, 2))
        f = tb.sensor_force_position_mode(seg, case.K, case.D, posture, x, zero, zero, zero)
        np.testing.assert_allclose(f[0], -K_x @ dx, rtol=2e-3, atol=1e-9)


def test_a_clean_reach_follows_its_path_and_the_arm_on_the_admittance_balances_energy():
    """Without noise the feed-forward makes the desired path exact; a perturbed arm without
    impedance gains the work of the feed-forward and of u_pert, less what D_adm takes."""
    seg = tb.Segments()
    case = replace(tb.SMALL, stiffness=0.0, noise=0.0, sample_rate_hz=4000.0, T_mov=0.8)
    fs = case.sample_rate_hz
    k = tb.substeps(fs)
    start, goal = tb.DIRECTIONS["diagonal"]
    t = np.arange(int(2.0 * fs * k)) / (fs * k) - 0.3
    desired = tuple(a[None] for a in tb.reach_path("bell", start, goal, case.T_mov, t))
    noise = np.zeros((1, t.size, 2))
    rec = tb.simulate_reaches(
        case, seg, desired, np.array([np.nan, 1.0]), noise, start, goal, rows=np.array([0, 0])
    )
    x_d = desired[0][0, ::k]
    assert np.abs(rec.x[0] - x_d).max() < 1e-7  # unperturbed: exact
    assert rec.onset[0] == -1 and rec.onset[1] > 0
    assert np.abs(rec.x[1] - x_d).max() > 1e-3  # perturbed: off the path
    # energy of arm + handle + admittance mass against the work done on them
    i = 1
    q, qd = rec.q[i], rec.qd[i]
    M_a = tb.M_ADM + tb.M_HANDLE
    energy = tb.kinetic_energy(q, qd, seg.pi) + 0.5 * np.einsum(
        "ni,ij,nj->n", rec.xd[i], M_a, rec.xd[i]
    )
    qd_d = tb.joint_path(*(a[0, ::k] for a in desired), seg.l1, seg.l2)
    q_dd, qd_dd, qdd_dd = qd_d
    J_d = tb.hand_jacobian(q_dd, seg.l1, seg.l2)
    load = desired[2][0, ::k] @ M_a.T + desired[1][0, ::k] @ tb.D_ADM.T
    tau_ff = tb.arm_torque(q_dd, qd_dd, qdd_dd, seg.pi) + np.einsum("nji,nj->ni", J_d, load)
    power = (
        np.einsum("ni,ni->n", qd, tau_ff)
        - np.einsum("ni,ij,nj->n", rec.xd[i], tb.D_ADM, rec.xd[i])
        + np.einsum("ni,ni->n", rec.xd[i], rec.u_pert[i])
    )
    work = np.r_[0.0, np.cumsum(0.5 * (power[1:] + power[:-1])) / fs]
    gained = energy - energy[0]
    assert np.abs(gained).max() > 0.1  # joules: the check is not trivial
    np.testing.assert_allclose(gained, work, atol=2e-3 * np.abs(gained).max())


@pytest.fixture(scope="module")
def small_session(tmp_path_factory) -> Path:
    return tb.write_case(tb.SMALL, tmp_path_factory.mktemp("testbed") / "small.h5")


def test_the_file_passes_the_reader_and_holds_the_truth(small_session):
    s = read_session(small_session)
    case = tb.SMALL
    np.testing.assert_allclose(s.pi_truth, tb.Segments().pi)
    assert s.sample_rate_hz == case.sample_rate_hz
    perturbed = [t for t in s.dynamic if t.perturbed]
    assert len(perturbed) == case.n_perturbed
    assert len(s.dynamic) == 2 * case.n_perturbed + case.n_null
    assert len([t for t in s.static if t.perturbed]) == 5 * case.static_angles
    start, goal = tb.DIRECTIONS[case.direction]
    for t in perturbed:
        twin = s.trial("dynamic", t.twin)
        assert not twin.perturbed
        np.testing.assert_array_equal(t.x[: t.onset], twin.x[: t.onset])  # same noise, path
        assert np.all(t.u_pert[: t.onset] == 0) and np.any(t.u_pert[t.onset + 1] != 0)
        travelled = (
            (t.x[t.onset] - tb.SHOULDER - start) @ (goal - start) / np.linalg.norm(goal - start)
        )
        assert travelled == pytest.approx(
            tb.TRIGGER_FRACTION * np.linalg.norm(goal - start), abs=2e-3
        )
        np.testing.assert_allclose(t.K_q_truth[t.onset], case.K, rtol=1e-6)
        np.testing.assert_allclose(t.D_q_truth[t.onset], case.D, rtol=1e-6)
    with __import__("h5py").File(small_session) as f:
        stored = json.loads(f.attrs["testbed_case"])
    assert stored["name"] == "small" and stored["K_q"] == case.K.tolist()


def test_twin_isolation_recovers_the_stiffness(small_session, tmp_path):
    out = tmp_path / "twin.json"
    assert (
        main(
            [
                "analyze",
                str(small_session),
                "--method",
                "twin",
                "--bootstrap",
                "0",
                "--json",
                str(out),
            ]
        )
        == 0
    )
    s = json.loads(out.read_text())
    K_nae = np.asarray(s["nae"]["K_q"])
    assert K_nae.max() < 5.0, K_nae
    assert np.mean(s["nae"]["pi"]) < 5.0


def test_cases_are_named_seeded_and_cover_the_cohort():
    cases = tb.CASES.values()
    assert len({c.seed for c in cases}) == len(tb.CASES)
    assert {c.direction for c in cases} == set(tb.DIRECTIONS)
    assert {c.profile for c in cases} == set(tb.PROFILES)
    assert {c.sample_rate_hz for c in cases} == {1000.0, 4000.0}
    assert min(c.stiffness for c in cases) == 0.5 and max(c.stiffness for c in cases) == 2.0
    assert min(c.noise for c in cases) == 0.25 and max(c.noise for c in cases) == 2.0
    assert min(c.T_mov for c in cases) == 0.6 and max(c.T_mov for c in cases) == 3.0
    assert {c.n_perturbed for c in cases} >= {20, 60}
    assert set(tb.QUICK) <= set(tb.CASES)
    for profile in tb.PROFILES:  # progress runs 0 -> 1, its derivative integrates to it
        s = np.linspace(0, 1, 20001)
        p, dp, ddp = tb.progress(profile, s)
        assert p[0] == pytest.approx(0) and p[-1] == pytest.approx(1)
        assert dp[0] == pytest.approx(0) and dp[-1] == pytest.approx(0, abs=1e-12)
        np.testing.assert_allclose(np.gradient(p, s)[1:-1], dp[1:-1], atol=1e-6)
        np.testing.assert_allclose(np.gradient(dp, s)[1:-1], ddp[1:-1], atol=1e-3)


def test_a_perturbed_reach_and_its_twin_differ_by_the_joint_impedance_alone():
    """Within δ_v of the onset the torque difference is −K Δq − D Δq̇ (eq 20), exactly."""
    seg = tb.Segments()
    case = replace(tb.SMALL, noise=0.0, stiffness=1.5, anisotropy=1.7)
    fs = case.sample_rate_hz
    k = tb.substeps(fs)
    start, goal = tb.DIRECTIONS["lateral"]
    t = np.arange(int(2.0 * fs * k)) / (fs * k) - 0.3
    desired = tuple(a[None] for a in tb.reach_path("cosine", start, goal, 1.0, t))
    noise = np.zeros((1, t.size, 2))
    rec = tb.simulate_reaches(
        case, seg, desired, np.array([2.0, np.nan]), noise, start, goal, rows=np.array([0, 0])
    )
    joint = []
    for i in (0, 1):  # the arm's inverse dynamics on its own states: τ_int = M q̈ + C q̇ − Jᵀ u_ext
        q, qd = rec.q[i], rec.qd[i]
        J = tb.hand_jacobian(q, seg.l1, seg.l2)
        acc = rec.xdd[i] - tb.jacobian_rate_times(q, qd, seg.l1, seg.l2)
        qdd = np.linalg.solve(J, acc[..., None])[..., 0]
        u_ext = rec.u_pert[i] - rec.xdd[i] @ (tb.M_ADM + tb.M_HANDLE).T - rec.xd[i] @ tb.D_ADM.T
        tau = tb.arm_torque(q, qd, qdd, seg.pi) - np.einsum("nji,nj->ni", J, u_ext)
        joint.append((q, qd, tau))
    window = slice(rec.onset[0], rec.onset[0] + int(case.delay * fs))
    dq, dqd, dtau = (a[window] - b[window] for a, b in zip(joint[0], joint[1], strict=True))
    assert np.abs(dtau).max() > 0.1
    np.testing.assert_allclose(dtau, -dq @ case.K.T - dqd @ case.D.T, atol=1e-9)
    late = slice(rec.onset[0] + int(case.delay * fs) + 20, rec.onset[0] + int(0.3 * fs))
    dq, dqd, dtau = (a[late] - b[late] for a, b in zip(joint[0], joint[1], strict=True))
    assert np.abs(dtau + dq @ case.K.T + dqd @ case.D.T).max() > 1e-3  # the voluntary loop
