"""An independent test bed for the estimators: sessions of a two-link arm written from the paper.

This generator shares no code with the estimator (``hapticlab.model``,
``hapticlab.analysis``) nor with hapticlab's own simulator (the other modules
of ``hapticlab.sim``): its rigid-body dynamics, Jacobian, inverse kinematics,
perturbation profile, noise and integrator are written out here from the
paper's equations (Börner, Endo & Hirche 2020), so that an error shared by the
simulator and the estimator cannot cancel. It uses only NumPy, SciPy, numba,
h5py and the public session writer (``hapticlab.session``). ``tests/test_testbed.py``
checks the independence with ``ast``.

The participant (shoulder frame, x2 forward):

* two-link arm in the horizontal plane, ``M(q) q̈ + C(q, q̇) q̇ = τ_int − Jᵀ f_hand``
  (eq 1, 9-12), with constant joint impedance (eq 20)
  ``τ_int = τ_FF − K (q − q_d) − D (q̇ − q̇_d) + τ_v + τ_N``;
* a voluntary PD on the error delayed by ``δ_v`` (section 2.1.1):
  ``τ_v(t) = −K_v e(t − δ_v) − D_v ė(t − δ_v)``;
* low-pass filtered Gaussian ("Brownian", section 2.3.1) torque noise ``τ_N``;
* the feed-forward ``τ_FF`` that makes the desired path exact without noise
  and perturbation (the arm's and the load's inverse dynamics on ``q_d``).

The apparatus: in the dynamic task an ideal admittance (eq 26)
``M_adm ẍ + D_adm ẋ = f_sensor + u_pert`` with a handle of mass ``M_handle``
between hand and sensor (eq 25), so ``f_hand = (M_adm + M_handle) ẍ + D_adm ẋ −
u_pert``; in the static task a position-controlled handle that holds a posture
and applies the paper's position perturbation (eq 27-28, 8 mm, T_p1 = 160 ms).
The dynamic task's force perturbation (eq 27-29, A_pert = 40 N, T_p1 = 70 ms)
is triggered when the hand has covered a fraction of the reach along its
direction (0.4, as x2 = 0.40 m on the paper's 0.30 → 0.55 m reach).

Every perturbed trial is followed by its unperturbed twin (same noise, same
desired path, the format's ``twin`` attribute); the dynamic task also has
independent unperturbed null reaches. The truth is in the file: ``/truth``
``pi`` (eq 12) and ``truth/K_q``, ``truth/D_q`` per trial; the case's
parameters are a JSON root attribute ``testbed_case`` (readers ignore it).

The arm is integrated with fixed-step RK4 at ``k`` × the record rate
(``k = ceil(10 kHz / rate)``), compiled with numba (a dependency of the
project, not its code); the impedance acts on every stage's state, while the
delayed voluntary torque, the noise and the perturbation force are held over a
step.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import h5py
import numba
import numpy as np
from scipy import signal, special

from hapticlab.session import Apparatus, ArmGeometry, SessionWriter, Trial

# ----------------------------------------------------------------------------- participant


@dataclass(frozen=True)
class Segments:
    """Two-link arm segments (SI units); not hapticlab's arm, on purpose.

    Attributes
    ----------
    m1, m2 : float
        Upper-arm and forearm-plus-hand masses, kg.
    l1, l2 : float
        Segment lengths (shoulder to elbow, elbow to handle), m.
    r1, r2 : float
        Joint to centre of mass, m.
    j1, j2 : float
        Moments of inertia about the centres of mass, kg m^2.
    """

    m1: float = 2.1
    m2: float = 1.45
    l1: float = 0.31
    l2: float = 0.33
    r1: float = 0.17
    r2: float = 0.2
    j1: float = 0.016
    j2: float = 0.017

    @property
    def pi(self) -> np.ndarray:
        """Base inertial parameters (eq 12): the three constants of M(q), kg m^2."""
        a = self.j1 + self.m1 * self.r1**2 + self.m2 * self.l1**2
        b = self.j2 + self.m2 * self.r2**2
        c = self.m2 * self.l1 * self.r2
        return np.array([a, b, c])


K_BASE = np.array([[27.0, 12.5], [12.5, 18.5]])
"""Joint stiffness of the 1 × case, N m/rad (the order of the paper's simulation)."""
DAMPING_RATIO = 1.0 / 12.0
"""D = ratio × K element-wise (the paper's eq 41 uses 1/12)."""
NOISE_BASE = 0.1
"""Standard deviation of the joint torque noise of the 1 × case, N m."""


def mass_matrix(q2: np.ndarray, pi: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Elements m11, m12, m22 of the arm's mass matrix (eq 10 with eq 12)."""
    a, b, c = pi
    cos2 = np.cos(q2)
    return a + b + 2.0 * c * cos2, b + c * cos2, np.full_like(q2, b)


def coriolis_torque(q2: np.ndarray, qd: np.ndarray, pi: np.ndarray) -> np.ndarray:
    """Coriolis and centrifugal torque C(q, q̇) q̇ of the two-link arm (eq 10), (..., 2)."""
    h = pi[2] * np.sin(q2)
    w1, w2 = qd[..., 0], qd[..., 1]
    return np.stack([-h * (2.0 * w1 * w2 + w2**2), h * w1**2], axis=-1)


def hand_jacobian(q: np.ndarray, l1: float, l2: float) -> np.ndarray:
    """Hand Jacobian ∂x/∂q of the two-link arm, (..., 2, 2)."""
    s1, c1 = np.sin(q[..., 0]), np.cos(q[..., 0])
    s12, c12 = np.sin(q[..., 0] + q[..., 1]), np.cos(q[..., 0] + q[..., 1])
    row1 = np.stack([-l1 * s1 - l2 * s12, -l2 * s12], axis=-1)
    row2 = np.stack([l1 * c1 + l2 * c12, l2 * c12], axis=-1)
    return np.stack([row1, row2], axis=-2)


def jacobian_rate_times(q: np.ndarray, qd: np.ndarray, l1: float, l2: float) -> np.ndarray:
    """J̇(q, q̇) q̇, the velocity-product part of the hand acceleration, (..., 2)."""
    w1, w12 = qd[..., 0], qd[..., 0] + qd[..., 1]
    c1, s1 = np.cos(q[..., 0]), np.sin(q[..., 0])
    c12, s12 = np.cos(q[..., 0] + q[..., 1]), np.sin(q[..., 0] + q[..., 1])
    return np.stack(
        [-l1 * c1 * w1**2 - l2 * c12 * w12**2, -l1 * s1 * w1**2 - l2 * s12 * w12**2], axis=-1
    )


def forward_kinematics(q: np.ndarray, l1: float, l2: float) -> np.ndarray:
    """Hand position in the shoulder frame, (..., 2), m."""
    q12 = q[..., 0] + q[..., 1]
    return np.stack(
        [l1 * np.cos(q[..., 0]) + l2 * np.cos(q12), l1 * np.sin(q[..., 0]) + l2 * np.sin(q12)],
        axis=-1,
    )


def inverse_kinematics(x: np.ndarray, l1: float, l2: float) -> np.ndarray:
    """Joint angles of a hand position (elbow flexed, q2 > 0), (..., 2), rad."""
    r2 = np.sum(x**2, axis=-1)
    c2 = (r2 - l1**2 - l2**2) / (2.0 * l1 * l2)
    if np.any(np.abs(c2) >= 1.0):
        raise ValueError("a hand position of the test bed is out of the arm's reach")
    q2 = np.arccos(c2)
    q1 = np.arctan2(x[..., 1], x[..., 0]) - np.arctan2(l2 * np.sin(q2), l1 + l2 * np.cos(q2))
    return np.stack([q1, q2], axis=-1)


def joint_path(
    x: np.ndarray, xd: np.ndarray, xdd: np.ndarray, l1: float, l2: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """q, q̇, q̈ of a hand path (inverse kinematics, q̇ = J⁻¹ẋ, q̈ = J⁻¹(ẍ − J̇q̇))."""
    q = inverse_kinematics(x, l1, l2)
    J = hand_jacobian(q, l1, l2)
    qd = np.linalg.solve(J, xd[..., None])[..., 0]
    qdd = np.linalg.solve(J, (xdd - jacobian_rate_times(q, qd, l1, l2))[..., None])[..., 0]
    return q, qd, qdd


def _mv(A: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Batched matrix-vector product A v, A (..., 2, 2) or (2, 2), v (..., 2)."""
    return np.einsum("...ij,...j->...i", A, v)


def _mtv(A: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Batched Aᵀ v."""
    return np.einsum("...ji,...j->...i", A, v)


def arm_torque(q: np.ndarray, qd: np.ndarray, qdd: np.ndarray, pi: np.ndarray) -> np.ndarray:
    """Inverse dynamics of the free arm, M(q) q̈ + C(q, q̇) q̇ (eq 9-10), (..., 2), N m."""
    m11, m12, m22 = mass_matrix(q[..., 1], pi)
    inertial = np.stack(
        [m11 * qdd[..., 0] + m12 * qdd[..., 1], m12 * qdd[..., 0] + m22 * qdd[..., 1]], axis=-1
    )
    return inertial + coriolis_torque(q[..., 1], qd, pi)


def kinetic_energy(q: np.ndarray, qd: np.ndarray, pi: np.ndarray) -> np.ndarray:
    """Kinetic energy ½ q̇ᵀ M(q) q̇ of the arm, J."""
    m11, m12, m22 = mass_matrix(q[..., 1], pi)
    w1, w2 = qd[..., 0], qd[..., 1]
    return 0.5 * (m11 * w1**2 + 2.0 * m12 * w1 * w2 + m22 * w2**2)


# ----------------------------------------------------------------------------- movements

PROFILES = ("minjerk", "cosine", "bell")


def progress(profile: str, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Normalised progress p(s) in [0, 1] and its derivatives dp/ds, d²p/ds².

    ``minjerk``: 10s³ − 15s⁴ + 6s⁵ (5th order); ``cosine``: raised-cosine velocity
    (1 − cos 2πs); ``bell``: asymmetric bell, velocity ∝ s²(1 − s)⁴ (peak at s = 1/3,
    the regularised incomplete beta function I_s(3, 5)). Outside [0, 1] the
    progress is held at 0 or 1.
    """
    s = np.clip(s, 0.0, 1.0)
    if profile == "minjerk":
        return (
            10 * s**3 - 15 * s**4 + 6 * s**5,
            30 * s**2 * (1 - s) ** 2,
            60 * s * (1 - s) * (1 - 2 * s),
        )
    if profile == "cosine":
        w = 2.0 * np.pi
        return s - np.sin(w * s) / w, 1.0 - np.cos(w * s), w * np.sin(w * s)
    if profile == "bell":
        norm = 1.0 / special.beta(3.0, 5.0)
        dp = norm * s**2 * (1 - s) ** 4
        ddp = norm * (2 * s * (1 - s) ** 4 - 4 * s**2 * (1 - s) ** 3)
        return special.betainc(3.0, 5.0, s), dp, ddp
    raise ValueError(f"unknown velocity profile {profile!r}; known: {', '.join(PROFILES)}")


def reach_path(
    profile: str, start: np.ndarray, goal: np.ndarray, T_mov: float, t: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Desired hand path x, ẋ, ẍ (len(t), 2) of a straight reach that starts at t = 0."""
    s = t / T_mov
    inside = ((s >= 0.0) & (s <= 1.0)).astype(float)
    p, dp, ddp = progress(profile, s)
    delta = np.asarray(goal, dtype=float) - np.asarray(start, dtype=float)
    x = start + p[:, None] * delta
    xd = (inside * dp / T_mov)[:, None] * delta
    xdd = (inside * ddp / T_mov**2)[:, None] * delta
    return x, xd, xdd


DIRECTIONS = {
    "forward": (np.array([0.0, 0.30]), np.array([0.0, 0.55])),
    "lateral": (np.array([-0.125, 0.45]), np.array([0.125, 0.45])),
    "diagonal": (np.array([-0.09, 0.33]), np.array([0.09, 0.51])),
}
"""Reach start and goal in the shoulder frame, m: forward (the paper's), left to right, diagonal."""

POSTURES = np.array([[0.0, 0.35], [-0.10, 0.45], [0.0, 0.55], [0.10, 0.45], [0.0, 0.45]])
"""The five static postures, shoulder frame, m (section 2.3.2)."""


# ----------------------------------------------------------------------------- perturbations


def pulse_pair(t: np.ndarray, amplitude: float, duration: float) -> np.ndarray:
    """One part of eq 27-28: a raised-cosine pulse and its negative, zero outside [0, T]."""
    bump = 0.5 * amplitude * (1.0 - np.cos(4.0 * np.pi * t / duration))
    return np.where((t >= 0) & (t <= duration / 2), bump, 0.0) - np.where(
        (t > duration / 2) & (t <= duration), bump, 0.0
    )


def perturbation_acceleration(T_p1: float, t: np.ndarray) -> np.ndarray:
    """Acceleration of eq 27 (parts 1 and 2, T_p2 = 1.5 T_p1, A_p2 = −A_p1 (T_p1/T_p2)²)."""
    T_p2 = 1.5 * T_p1
    return pulse_pair(t, 1.0, T_p1) + pulse_pair(t - T_p1, -((T_p1 / T_p2) ** 2), T_p2)


def _integrate(y: np.ndarray, dt: float) -> np.ndarray:
    """Running trapezoidal integral from 0."""
    out = np.zeros_like(y)
    out[1:] = np.cumsum(0.5 * (y[1:] + y[:-1])) * dt
    return out


def force_perturbation(fs: float, m_adm: float, d_adm: float, T_p1: float = 0.070) -> np.ndarray:
    """Force profile of eq 29 along its direction, first peak 1: u = m a + d v of eq 27."""
    dt = 1.0 / fs
    t = np.arange(int(round(2.5 * T_p1 * fs)) + 1) * dt
    acc = perturbation_acceleration(T_p1, t)
    u = m_adm * acc + d_adm * _integrate(acc, dt)
    return u / u.max()


def position_perturbation(
    fs: float, amplitude: float = 0.008, T_p1: float = 0.160
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Position perturbation of the static task (eq 27-28), peak ``amplitude`` m: pos, vel, acc."""
    dt = 1.0 / fs
    t = np.arange(int(round(2.5 * T_p1 * fs)) + 1) * dt
    acc = perturbation_acceleration(T_p1, t)
    vel = _integrate(acc, dt)
    pos = _integrate(vel, dt)
    scale = amplitude / np.abs(pos).max()
    return pos * scale, vel * scale, acc * scale


def perturbation_angles() -> np.ndarray:
    """The 20 directions k π/12, k = 1..24 without the multiples of 6 (rad)."""
    return np.array([k for k in range(1, 25) if k % 6]) * np.pi / 12.0


def unit(angle: np.ndarray | float) -> np.ndarray:
    """[cos φ, sin φ]."""
    angle = np.asarray(angle, dtype=float)
    return np.stack([np.cos(angle), np.sin(angle)], axis=-1)


def torque_noise(
    rng: np.random.Generator, shape: tuple[int, ...], fs: float, sd: float, cutoff_hz: float = 2.0
) -> np.ndarray:
    """Low-pass filtered Gaussian noise along axis 1 (2nd-order Butterworth), SD ``sd``.

    The white noise's variance is set so that the filtered noise has standard
    deviation ``sd`` whatever the rate (the filter's noise bandwidth is computed
    from its impulse response).
    """
    sos = signal.butter(2, cutoff_hz, fs=fs, output="sos")
    impulse = signal.sosfilt(sos, np.r_[1.0, np.zeros(int(20 * fs / cutoff_hz))])
    gain = sd / math.sqrt(float(np.sum(impulse**2)))
    return signal.sosfilt(sos, gain * rng.standard_normal(shape), axis=1)


# ----------------------------------------------------------------------------- cases


@dataclass(frozen=True)
class Case:
    """One test-bed session (SI units; every draw from ``seed``).

    Attributes
    ----------
    name : str
    seed : int
    stiffness : float
        Scale of ``K_BASE``.
    anisotropy : float
        Extra scale of the elbow row and column of K (1: none): K22 × a, K12 × √a.
    damping_ratio : float
        D = ratio × K element-wise.
    noise : float
        Scale of ``NOISE_BASE``.
    T_mov : float
        Mean movement duration, s.
    profile : str
        Velocity profile (``PROFILES``).
    direction : str
        Reach (``DIRECTIONS``).
    n_perturbed : int
        Perturbed reaches (each with its twin).
    n_null : int
        Independent unperturbed reaches.
    sample_rate_hz : float
    T_mov_sd : float
        Trial-to-trial SD of the duration, as a fraction of ``T_mov``.
    path_sd : float
        Trial-to-trial SD of the goal across the reach direction, m.
    delay : float
        Voluntary delay δ_v, s.
    voluntary_gain : float
        K_v = gain × K, D_v = gain × D.
    static_angles : int
        Perturbation directions per static posture (each with its twin).
    force_noise : float
        White force-sensor noise, N per axis.
    force_hold : bool
        True: the perturbation force is held over each integration step, as
        the bed did before 2026-12-25. The kinematics then respond to a
        staircase whose recorded samples (each step's first value) lead it by
        half a step (50 µs at 1 kHz records), which biased even the exact
        ``twin`` isolation's D low by 1-2 % (docs/robustness.md, "Coverage").
        False (default): the force is evaluated at each RK4 stage's time.
    """

    name: str
    seed: int = 0
    stiffness: float = 1.0
    anisotropy: float = 1.0
    damping_ratio: float = DAMPING_RATIO
    noise: float = 1.0
    T_mov: float = 2.0
    profile: str = "minjerk"
    direction: str = "forward"
    n_perturbed: int = 40
    n_null: int = 20
    sample_rate_hz: float = 1000.0
    T_mov_sd: float = 0.0
    path_sd: float = 0.0
    delay: float = 0.12
    voluntary_gain: float = 0.4
    static_angles: int = 8
    force_noise: float = 0.05
    force_hold: bool = False

    @property
    def K(self) -> np.ndarray:
        """Joint stiffness, N m/rad."""
        a = self.anisotropy
        return self.stiffness * K_BASE * np.array([[1.0, math.sqrt(a)], [math.sqrt(a), a]])

    @property
    def D(self) -> np.ndarray:
        """Joint damping, N m s/rad."""
        return self.damping_ratio * self.K


M_ADM = np.diag([5.0, 5.0])
"""Admittance inertia, kg (section 2.3.2)."""
D_ADM = np.diag([20.0, 20.0])
"""Admittance damping, N s/m (section 2.3.2)."""
M_HANDLE = np.diag([0.3, 0.3])
"""Handle inertia above the force sensor, kg (eq 25)."""
SHOULDER = np.array([0.02, -0.44])
"""Shoulder in the apparatus frame, m."""
A_PERT = 40.0
"""First peak of the dynamic force perturbation, N."""
TRIGGER_FRACTION = 0.4
"""Fraction of the reach after which the force perturbation starts."""

_BASE = Case("base")
CASES: dict[str, Case] = {
    c.name: c
    for c in [
        _BASE,
        replace(_BASE, name="stiff-0.5x", stiffness=0.5, seed=1),
        replace(_BASE, name="stiff-2x", stiffness=2.0, seed=2),
        replace(_BASE, name="anisotropic", anisotropy=2.0, seed=3),
        replace(_BASE, name="damping-low", damping_ratio=1 / 20, seed=4),
        replace(_BASE, name="damping-high", damping_ratio=1 / 6, seed=5),
        replace(_BASE, name="noise-0.25x", noise=0.25, seed=6),
        replace(_BASE, name="noise-2x", noise=2.0, seed=7),
        replace(_BASE, name="tmov-0.6", T_mov=0.6, seed=8),
        replace(_BASE, name="tmov-3", T_mov=3.0, seed=9),
        replace(_BASE, name="cosine", profile="cosine", seed=10),
        replace(_BASE, name="bell", profile="bell", seed=11),
        replace(_BASE, name="variable", T_mov_sd=0.1, path_sd=0.01, seed=12),
        replace(_BASE, name="lateral", direction="lateral", seed=13),
        replace(_BASE, name="diagonal", direction="diagonal", seed=14),
        replace(_BASE, name="trials-20", n_perturbed=20, n_null=10, seed=15),
        replace(_BASE, name="trials-60", n_perturbed=60, seed=16),
        replace(_BASE, name="rate-4k", sample_rate_hz=4000.0, seed=17),
        replace(
            _BASE,
            name="cohort-mix",
            stiffness=0.7,
            anisotropy=1.5,
            profile="bell",
            direction="diagonal",
            T_mov=1.2,
            T_mov_sd=0.1,
            path_sd=0.01,
            noise=0.5,
            seed=18,
        ),
    ]
}
"""The named cases: each varies one thing of ``base`` (the last several)."""
QUICK = ("base", "noise-2x", "tmov-0.6", "lateral", "bell", "anisotropic")
"""A few cases for a quick run."""
SMALL = replace(_BASE, name="small", n_perturbed=20, n_null=2, static_angles=4, T_mov=1.0)
"""A small case for tests (20 perturbed reaches, 1 kHz)."""


# ----------------------------------------------------------------------------- simulation


def substeps(fs: float) -> int:
    return max(1, math.ceil(10_000.0 / fs))


def sensor_force_position_mode(
    seg: Segments,
    K: np.ndarray,
    D: np.ndarray,
    posture: np.ndarray,
    x: np.ndarray,
    xd: np.ndarray,
    xdd: np.ndarray,
    noise: np.ndarray,
) -> np.ndarray:
    """Sensor force when the handle imposes the hand path x, ẋ, ẍ (shoulder frame), N.

    ``u_ext = J⁻ᵀ (M q̈ + C q̇ − τ_int)``, ``τ_int = −K (q − q_d) − D q̇ + τ_N`` about
    the held ``posture``, and ``f_sensor = −u_ext − M_handle ẍ`` (eq 25).
    """
    q, qd, qdd = joint_path(x, xd, xdd, seg.l1, seg.l2)
    q_d = inverse_kinematics(posture, seg.l1, seg.l2)
    tau = -_mv(K, q - q_d) - _mv(D, qd) + noise
    J = hand_jacobian(q, seg.l1, seg.l2)
    u_ext = np.linalg.solve(
        np.swapaxes(J, -1, -2), (arm_torque(q, qd, qdd, seg.pi) - tau)[..., None]
    )[..., 0]
    return -u_ext - xdd @ M_HANDLE.T


def static_trials(case: Case, seg: Segments, rng: np.random.Generator) -> list[Trial]:
    """Static task: hold, then the position perturbation; each followed by its twin.

    The handle is position-controlled, so the arm's joint path is known and the
    force on it follows from the inverse dynamics: u_ext = J⁻ᵀ (M q̈ + C q̇ − τ_int)
    with τ_int = −K (q − q_d) − D q̇ + τ_N: no feed-forward at rest in the
    horizontal plane, and no voluntary feedback (the do-not-intervene instruction
    of section 2.3.1). The sensor reads f_sensor = −u_ext − M_handle ẍ (eq 25).
    """
    fs = case.sample_rate_hz
    pos, vel, acc = position_perturbation(fs)
    K, D = case.K, case.D
    angles = perturbation_angles()
    trials: list[Trial] = []
    for posture in POSTURES:
        for angle in rng.choice(angles, size=case.static_angles, replace=False):
            onset = int(round(rng.uniform(1.0, 2.0) * fs))
            n = onset + int(round(1.0 * fs))
            noise = torque_noise(rng, (1, n, 2), fs, NOISE_BASE * case.noise)[0]
            shape = np.zeros((3, n))
            m = min(pos.size, n - onset)
            shape[0, onset : onset + m], shape[1, onset : onset + m] = pos[:m], vel[:m]
            shape[2, onset : onset + m] = acc[:m]
            shape[0, onset + m :] = pos[m - 1]
            for perturbed in (True, False):
                s = shape if perturbed else np.zeros_like(shape)
                d = unit(angle)
                x, xd, xdd = (posture + s[0][:, None] * d, s[1][:, None] * d, s[2][:, None] * d)
                f = sensor_force_position_mode(seg, K, D, posture, x, xd, xdd, noise)
                index = len(trials)
                trials.append(
                    _trial(
                        case,
                        rng,
                        "static",
                        index,
                        x,
                        f,
                        np.zeros((n, 2)),
                        perturbed,
                        onset,
                        angle,
                        "position",
                        posture=posture + SHOULDER,
                        twin=index + 1 if perturbed else None,
                    )
                )
    return trials


def _trial(case, rng, task, index, x_sh, f, u_pert, perturbed, onset, angle, mode, **kw) -> Trial:
    """A format-v1 trial: apparatus-frame positions (1 µm encoders), noisy forces, truth."""
    n = x_sh.shape[0]
    x = np.round((x_sh + SHOULDER) / 1e-6) * 1e-6
    return Trial(
        task=task,
        index=index,
        x=x,
        f_sensor=f + case.force_noise * rng.standard_normal(f.shape),
        u_pert=u_pert,
        perturbed=perturbed,
        onset=onset if perturbed else -1,
        angle=float(angle) if perturbed else float("nan"),
        mode=mode,
        block=0,
        K_q_truth=np.broadcast_to(case.K, (n, 2, 2)),
        D_q_truth=np.broadcast_to(case.D, (n, 2, 2)),
        **kw,
    )


@dataclass
class Reaches:
    """What :func:`simulate_reaches` returns, sampled at the record rate (shoulder frame)."""

    x: np.ndarray
    xd: np.ndarray
    xdd: np.ndarray
    u_pert: np.ndarray
    onset: np.ndarray
    q: np.ndarray = field(repr=False)
    qd: np.ndarray = field(repr=False)


@numba.njit(cache=True)
def _accel(q1, q2, w1, w2, tau1, tau2, u1, u2, pi, l1, l2, M_a, D_adm):  # pragma: no cover
    """q̈ of the arm on the admittance, scalar form of the equation of :func:`simulate_reaches`."""
    a, b, c = pi[0], pi[1], pi[2]
    c2, s2 = math.cos(q2), math.sin(q2)
    m11, m12, m22 = a + b + 2.0 * c * c2, b + c * c2, b
    h = c * s2
    cor1, cor2 = -h * (2.0 * w1 * w2 + w2 * w2), h * w1 * w1
    s1, co1 = math.sin(q1), math.cos(q1)
    s12, c12 = math.sin(q1 + q2), math.cos(q1 + q2)
    j11, j12 = -l1 * s1 - l2 * s12, -l2 * s12
    j21, j22 = l1 * co1 + l2 * c12, l2 * c12
    w12 = w1 + w2
    jd1 = -l1 * co1 * w1 * w1 - l2 * c12 * w12 * w12
    jd2 = -l1 * s1 * w1 * w1 - l2 * s12 * w12 * w12
    v1, v2 = j11 * w1 + j12 * w2, j21 * w1 + j22 * w2
    f1 = M_a[0, 0] * jd1 + M_a[0, 1] * jd2 + D_adm[0, 0] * v1 + D_adm[0, 1] * v2 - u1
    f2 = M_a[1, 0] * jd1 + M_a[1, 1] * jd2 + D_adm[1, 0] * v1 + D_adm[1, 1] * v2 - u2
    r1 = tau1 - cor1 - (j11 * f1 + j21 * f2)
    r2 = tau2 - cor2 - (j12 * f1 + j22 * f2)
    # A = M + J^T M_a J
    mj11 = M_a[0, 0] * j11 + M_a[0, 1] * j21
    mj12 = M_a[0, 0] * j12 + M_a[0, 1] * j22
    mj21 = M_a[1, 0] * j11 + M_a[1, 1] * j21
    mj22 = M_a[1, 0] * j12 + M_a[1, 1] * j22
    A11 = m11 + j11 * mj11 + j21 * mj21
    A12 = m12 + j11 * mj12 + j21 * mj22
    A21 = m12 + j12 * mj11 + j22 * mj21
    A22 = m22 + j12 * mj12 + j22 * mj22
    det = A11 * A22 - A12 * A21
    return (A22 * r1 - A12 * r2) / det, (A11 * r2 - A21 * r1) / det


@numba.njit(cache=True)
def _intrinsic(q1, q2, w1, w2, frac, q_d, qd_d, tau_ff, i, K, D):  # pragma: no cover
    """Feed-forward and intrinsic impedance torque at step ``i + frac`` (desired interpolated)."""
    j = min(i + 1, q_d.shape[0] - 1)
    e1 = q1 - ((1.0 - frac) * q_d[i, 0] + frac * q_d[j, 0])
    e2 = q2 - ((1.0 - frac) * q_d[i, 1] + frac * q_d[j, 1])
    ed1 = w1 - ((1.0 - frac) * qd_d[i, 0] + frac * qd_d[j, 0])
    ed2 = w2 - ((1.0 - frac) * qd_d[i, 1] + frac * qd_d[j, 1])
    f1 = (1.0 - frac) * tau_ff[i, 0] + frac * tau_ff[j, 0]
    f2 = (1.0 - frac) * tau_ff[i, 1] + frac * tau_ff[j, 1]
    t1 = f1 - (K[0, 0] * e1 + K[0, 1] * e2) - (D[0, 0] * ed1 + D[0, 1] * ed2)
    t2 = f2 - (K[1, 0] * e1 + K[1, 1] * e2) - (D[1, 0] * ed1 + D[1, 1] * ed2)
    return t1, t2


@numba.njit(cache=True)
def _integrate_reaches(
    q_d,
    qd_d,
    tau_ff,
    noise,
    direction,
    profile,
    K,
    D,
    g,
    delay,
    start,
    axis,
    trigger,
    pi,
    l1,
    l2,
    M_a,
    D_adm,
    dt,
    k,
    hold,
):  # pragma: no cover
    """Fixed-step RK4 of every reach. See :func:`simulate_reaches`.

    The intrinsic impedance acts on each stage's state against the desired path
    (and feed-forward) interpolated to the stage's time; so does the
    perturbation force (the profile is given at the integration steps; the
    half-step stages take the mean of its neighbours), unless ``hold``, which
    holds it over the step; noise and the delayed voluntary torque are held
    over a step (the same in a perturbed reach and its twin).
    """
    n_trials, n_int = q_d.shape[0], q_d.shape[1]
    Q = np.empty((n_trials, n_int, 2))
    QD = np.empty((n_trials, n_int, 2))
    QDD = np.empty((n_trials, n_int, 2))
    U = np.zeros((n_trials, n_int, 2))
    onset = np.full(n_trials, -1)
    P = profile.size
    for r in range(n_trials):
        q1, q2 = q_d[r, 0, 0], q_d[r, 0, 1]
        w1, w2 = qd_d[r, 0, 0], qd_d[r, 0, 1]
        for i in range(n_int):
            Q[r, i, 0], Q[r, i, 1], QD[r, i, 0], QD[r, i, 1] = q1, q2, w1, w2
            if onset[r] < 0 and i % k == 0 and (direction[r, 0] != 0.0 or direction[r, 1] != 0.0):
                x1 = l1 * math.cos(q1) + l2 * math.cos(q1 + q2)
                x2 = l1 * math.sin(q1) + l2 * math.sin(q1 + q2)
                if (x1 - start[0]) * axis[0] + (x2 - start[1]) * axis[1] >= trigger:
                    onset[r] = i
            p0 = p1 = 0.0  # the profile at the step's start and end
            if onset[r] >= 0 and i - onset[r] < P:
                p0 = profile[i - onset[r]]
                p1 = p0 if hold or i - onset[r] + 1 >= P else profile[i - onset[r] + 1]
            u1, u2 = p0 * direction[r, 0], p0 * direction[r, 1]
            um1, um2 = 0.5 * (p0 + p1) * direction[r, 0], 0.5 * (p0 + p1) * direction[r, 1]
            ue1, ue2 = p1 * direction[r, 0], p1 * direction[r, 1]
            U[r, i, 0], U[r, i, 1] = u1, u2
            b1, b2 = noise[r, i, 0], noise[r, i, 1]
            if i >= delay:  # the voluntary PD on the delayed error, held over the step
                j = i - delay
                e1, e2 = Q[r, j, 0] - q_d[r, j, 0], Q[r, j, 1] - q_d[r, j, 1]
                ed1, ed2 = QD[r, j, 0] - qd_d[r, j, 0], QD[r, j, 1] - qd_d[r, j, 1]
                b1 -= g * (K[0, 0] * e1 + K[0, 1] * e2 + D[0, 0] * ed1 + D[0, 1] * ed2)
                b2 -= g * (K[1, 0] * e1 + K[1, 1] * e2 + D[1, 0] * ed1 + D[1, 1] * ed2)
            h = 0.5 * dt
            s1q1, s1q2, s1w1, s1w2 = q1, q2, w1, w2
            t1, t2 = _intrinsic(s1q1, s1q2, s1w1, s1w2, 0.0, q_d[r], qd_d[r], tau_ff[r], i, K, D)
            a11, a12 = _accel(
                s1q1, s1q2, s1w1, s1w2, t1 + b1, t2 + b2, u1, u2, pi, l1, l2, M_a, D_adm
            )
            QDD[r, i, 0], QDD[r, i, 1] = a11, a12
            s2q1, s2q2, s2w1, s2w2 = q1 + h * w1, q2 + h * w2, w1 + h * a11, w2 + h * a12
            t1, t2 = _intrinsic(s2q1, s2q2, s2w1, s2w2, 0.5, q_d[r], qd_d[r], tau_ff[r], i, K, D)
            a21, a22 = _accel(
                s2q1, s2q2, s2w1, s2w2, t1 + b1, t2 + b2, um1, um2, pi, l1, l2, M_a, D_adm
            )
            s3q1, s3q2, s3w1, s3w2 = q1 + h * s2w1, q2 + h * s2w2, w1 + h * a21, w2 + h * a22
            t1, t2 = _intrinsic(s3q1, s3q2, s3w1, s3w2, 0.5, q_d[r], qd_d[r], tau_ff[r], i, K, D)
            a31, a32 = _accel(
                s3q1, s3q2, s3w1, s3w2, t1 + b1, t2 + b2, um1, um2, pi, l1, l2, M_a, D_adm
            )
            s4q1, s4q2, s4w1, s4w2 = q1 + dt * s3w1, q2 + dt * s3w2, w1 + dt * a31, w2 + dt * a32
            t1, t2 = _intrinsic(s4q1, s4q2, s4w1, s4w2, 1.0, q_d[r], qd_d[r], tau_ff[r], i, K, D)
            a41, a42 = _accel(
                s4q1, s4q2, s4w1, s4w2, t1 + b1, t2 + b2, ue1, ue2, pi, l1, l2, M_a, D_adm
            )
            q1 += dt / 6.0 * (s1w1 + 2.0 * s2w1 + 2.0 * s3w1 + s4w1)
            q2 += dt / 6.0 * (s1w2 + 2.0 * s2w2 + 2.0 * s3w2 + s4w2)
            w1 += dt / 6.0 * (a11 + 2.0 * a21 + 2.0 * a31 + a41)
            w2 += dt / 6.0 * (a12 + 2.0 * a22 + 2.0 * a32 + a42)
    return Q, QD, QDD, U, onset


def simulate_reaches(
    case: Case,
    seg: Segments,
    desired: tuple[np.ndarray, np.ndarray, np.ndarray],
    angles: np.ndarray,
    noise: np.ndarray,
    start: np.ndarray,
    goal: np.ndarray,
    rows: np.ndarray | None = None,
) -> Reaches:
    """Integrate reaches of the arm on the admittance (RK4, all trials at once).

    ``(M + Jᵀ M_a J) q̈ = τ_int − C q̇ − Jᵀ (M_a J̇q̇ + D_adm J q̇ − u_pert)`` with
    ``M_a = M_adm + M_handle`` (eq 25-26); the force perturbation of direction
    ``angles[i]`` (NaN: none) starts at the first step where the hand has covered
    ``TRIGGER_FRACTION`` of the reach.

    Parameters
    ----------
    desired : x_d, ẋ_d, ẍ_d, each (trials, N_int, 2) at the integration rate
    angles : (trials,)
    noise : (trials, N_int, 2) joint torque noise, N m
    rows : (simulated,) int, optional
        Row of ``desired`` and ``noise`` each simulated reach uses (default: one each);
        ``angles`` has one entry per simulated reach.
    """
    fs = case.sample_rate_hz
    k = substeps(fs)
    dt = 1.0 / (fs * k)
    l1, l2, pi = seg.l1, seg.l2, seg.pi
    xd_, xdd_ = desired[1], desired[2]
    q_d, qd_d, qdd_d = joint_path(desired[0], xd_, xdd_, l1, l2)
    M_a = M_ADM + M_HANDLE
    J_d = hand_jacobian(q_d, l1, l2)
    load = _mv(M_a, xdd_) + _mv(D_ADM, xd_)
    tau_ff = arm_torque(q_d, qd_d, qdd_d, pi) + _mtv(J_d, load)
    if rows is not None:
        q_d, qd_d, tau_ff, noise = q_d[rows], qd_d[rows], tau_ff[rows], noise[rows]
    K, D, g = case.K, case.D, case.voluntary_gain
    delay = int(round(case.delay * fs * k))
    n_trials, n_int = q_d.shape[:2]
    profile = force_perturbation(fs * k, M_ADM[0, 0], D_ADM[0, 0])
    direction = np.where(np.isnan(angles)[:, None], 0.0, unit(np.nan_to_num(angles)))
    reach = goal - start
    length = float(np.linalg.norm(reach))
    axis = reach / length

    Q, QD, QDD, U, onset_int = _integrate_reaches(
        q_d,
        qd_d,
        tau_ff,
        noise,
        direction,
        profile * A_PERT,
        K,
        D,
        g,
        delay,
        np.asarray(start, float),
        axis,
        TRIGGER_FRACTION * length,
        pi,
        l1,
        l2,
        M_a,
        D_ADM,
        dt,
        k,
        case.force_hold,
    )
    if not np.all(np.isfinite(Q)):
        raise RuntimeError(f"case {case.name}: the simulated arm diverged")
    take = slice(0, n_int, k)
    q, qd, qdd = Q[:, take], QD[:, take], QDD[:, take]
    J = hand_jacobian(q, l1, l2)
    x = forward_kinematics(q, l1, l2)
    xd = _mv(J, qd)
    xdd = _mv(J, qdd) + jacobian_rate_times(q, qd, l1, l2)
    onset = np.where(onset_int >= 0, onset_int // k, -1)  # triggers fall on samples
    return Reaches(x=x, xd=xd, xdd=xdd, u_pert=U[:, take], onset=onset, q=q, qd=qd)


def dynamic_trials(case: Case, seg: Segments, rng: np.random.Generator) -> list[Trial]:
    """Dynamic task: perturbed reaches each followed by its twin, and null reaches, shuffled."""
    fs = case.sample_rate_hz
    k = substeps(fs)
    start, goal = DIRECTIONS[case.direction]
    n_pairs, n_null = case.n_perturbed, case.n_null
    angles = np.resize(rng.permutation(perturbation_angles()), n_pairs)
    angles = rng.permutation(angles)
    # execution plan: pairs (perturbed, twin) and null reaches in random order
    plan = rng.permutation(np.r_[np.zeros(n_pairs, int), np.ones(n_null, int)])
    n_reach = n_pairs + n_null
    durations = case.T_mov * np.clip(1 + case.T_mov_sd * rng.standard_normal(n_reach), 0.7, 1.3)
    across = np.array([-(goal - start)[1], (goal - start)[0]]) / np.linalg.norm(goal - start)
    goals = goal + case.path_sd * rng.standard_normal(n_reach)[:, None] * across
    rest_before, rest_after = 0.5, 1.0
    n = int(round((rest_before + durations.max() + rest_after) * fs))
    t = (np.arange(n * k) / (fs * k)) - rest_before
    desired = [reach_path(case.profile, start, goals[r], durations[r], t) for r in range(n_reach)]
    noise = torque_noise(rng, (n_reach, n * k, 2), fs * k, NOISE_BASE * case.noise)
    # simulated rows: each pair twice (perturbed, then its twin: same path, same noise)
    rows, row_angles, kinds = [], [], []
    pair_angle = iter(angles)
    for r, kind in enumerate(plan):
        if kind == 0:
            rows += [r, r]
            row_angles += [next(pair_angle), np.nan]
            kinds += ["perturbed", "twin"]
        else:
            rows.append(r)
            row_angles.append(np.nan)
            kinds.append("null")
    rows = np.array(rows)
    des = tuple(np.stack([d[j] for d in desired]) for j in range(3))
    rec = simulate_reaches(case, seg, des, np.array(row_angles), noise, start, goal, rows)
    if np.any(rec.onset[np.array(kinds) == "perturbed"] < 0):
        raise RuntimeError(f"case {case.name}: a reach never reached the trigger")
    trials = []
    for i, kind in enumerate(kinds):
        f = rec.xdd[i] @ M_ADM.T + rec.xd[i] @ D_ADM.T - rec.u_pert[i]
        perturbed = kind == "perturbed"
        trials.append(
            _trial(
                case,
                rng,
                "dynamic",
                i,
                rec.x[i],
                f,
                rec.u_pert[i],
                perturbed,
                int(rec.onset[i]),
                row_angles[i],
                "admittance",
                twin=i + 1 if perturbed else None,
            )
        )
    return trials


def write_case(
    case: Case | str, path: str | Path, *, overwrite: bool = False, segments: Segments | None = None
) -> Path:
    """Simulate ``case`` (a ``Case`` or a name of ``CASES``) and write it to ``path`` (format v1).

    Returns the path. The truth is in the file: ``/truth`` ``pi``, per trial
    ``truth/K_q`` and ``truth/D_q``; the case is the JSON root attribute
    ``testbed_case``.
    """
    case = CASES[case] if isinstance(case, str) else case
    seg = segments or Segments()
    rng = np.random.default_rng(case.seed)
    path = Path(path)
    static = static_trials(case, seg, rng)
    dynamic = dynamic_trials(case, seg, rng)
    with SessionWriter(
        path,
        sample_rate_hz=case.sample_rate_hz,
        participant_id=f"TB-{case.name}",
        apparatus=Apparatus(M_adm=M_ADM, D_adm=D_ADM, M_handle=M_HANDLE),
        arm=ArmGeometry(l1=seg.l1, l2=seg.l2, shoulder=SHOULDER),
        pi_truth=seg.pi,
        overwrite=overwrite,
    ) as writer:
        for trial in [*static, *dynamic]:
            writer.add_trial(trial)
    with h5py.File(path, "r+") as f:  # an extra root attribute: readers ignore it
        f.attrs["testbed_case"] = json.dumps(
            asdict(case) | {"K_q": case.K.tolist(), "D_q": case.D.tolist()}
        )
    return path
