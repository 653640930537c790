"""The six-muscle neuromechanical arm (paper section 2.3.1, Franklin et al. 2008 family).

Rigid two-link arm (eq 1) driven by six muscles with constant moment arms
``J_m`` (6 x 2, rows: shoulder flexor, shoulder extensor, elbow flexor, elbow
extensor, biarticular flexor, biarticular extensor; flexor arms positive):

    lambda = lambda_0 - J_m q                       muscle lengths (flexing shortens flexors)
    e_m    = lambda - lambda_d = -J_m (q - q_d)     muscle-length error (stretch > 0)
    m      = a + K_m e_m + D_m de_m                 tension, eq 39-40
    K_m    = K_0 + K_1 a,   D_m = K_m / 12          eq 41, per muscle
    tau_int = J_m^T m                               eq 2

so the involuntary joint impedance is ``K_q(t) = J_m^T diag(K_m(t)) J_m`` and
``D_q(t) = J_m^T diag(D_m(t)) J_m`` (the truth written to the session).

Activations, eq 3, all in N of tension (m_a = a):

    a = a_FF + a_FB + a_N
    a_FF(t) = a_co + argmin ||a||^2  s.t.  J_m^T a = tau_FF(t) - J_m^T a_co,  a >= 0
    a_FB(t) = G_K e_m(t - delta_s) + G_D de_m(t - delta_s)          (PD, delay delta_s)
    u(t)    = max(a_FF + a_FB, 0)
    a_N(t)  = c_N u(t) n(t),  a = max(u + a_N, 0)                    (signal-dependent noise)

with ``tau_FF`` the inverse dynamics of the desired movement including the
apparatus load (:func:`hapticlab.sim.linear_arm.desired_movement`), ``a_co``
the calibrated co-activation baseline (:func:`calibrate_coactivation`) and
``n`` the paper's zero-mean Brownian motion per muscle
(:func:`hapticlab.sim.noise.brownian_noise`, alpha_N = 12.5, 2 Hz). The
default delay is delta_s = delta_v = 115 ms (the paper's variant that keeps
the estimation window free of feedback); 60 ms is the original model.

Because the activation within ``delta_s`` after the perturbation onset is the
same in a perturbed trial and its twin (same noise, same delayed errors), the
twins differ there exactly by ``D_q(t) Delta qd + K_q(t) Delta q`` with the
time-varying truth: the model is linear in the muscle-length errors at a
given activation.

The coupling to the apparatus is the linear arm's
(:class:`hapticlab.sim.linear_arm.LinearArm`): :class:`NeuromechanicalArm`
subclasses it and replaces only :meth:`~NeuromechanicalArm.internal_torque`,
so :func:`hapticlab.sim.linear_arm.simulate_admittance` (admittance mode,
explicit midpoint rule at the sample rate, vectorised over trials) and
:func:`hapticlab.sim.linear_arm.position_mode_force` (position mode) are
reused unchanged. SI units throughout. See ``docs/neuromechanical.md``.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.optimize import least_squares, nnls

from hapticlab import design as paper
from hapticlab.model.kinematics import inverse_kinematics, jacobian, solve2
from hapticlab.sim.arm import ApparatusParameters, ArmParameters
from hapticlab.sim.linear_arm import (
    K_Q_SIM,
    ArmInputs,
    ArmState,
    DesiredMovement,
    LinearArm,
    LinearArmParameters,
    desired_movement,
    minimum_jerk,
    position_mode_force,
    simulate_admittance,
)
from hapticlab.sim.models import DesiredPath, HoldRecord, ReachRecord, group_noise
from hapticlab.sim.noise import brownian_noise

MUSCLES = (
    "shoulder flexor",
    "shoulder extensor",
    "elbow flexor",
    "elbow extensor",
    "biarticular flexor",
    "biarticular extensor",
)
"""Order of the six muscles (rows of the moment-arm matrix)."""

SELEN_MOMENT_ARMS = np.array(
    [
        [0.0536, 0.0],
        [-0.0536, 0.0],
        [0.0, 0.0316],
        [0.0, -0.0267],
        [0.0386, 0.0427],
        [-0.0388, -0.0300],
    ]
)
"""Moment arms J_m in m (shoulder, elbow columns), Selen, Franklin & Wolpert 2009, Table 1."""

KATAYAMA_MOMENT_ARMS = np.array(
    [
        [0.040, 0.0],
        [-0.040, 0.0],
        [0.0, 0.025],
        [0.0, -0.025],
        [0.028, 0.035],
        [-0.028, -0.035],
    ]
)
"""Moment arms J_m in m of Katayama & Kawato 1993 (cannot reach K_q,sim, see
:func:`nonnegative_muscle_stiffness`)."""

DEFAULT_COACTIVATION = np.array([13.04, 13.04, 7.21, 7.21, 40.53, 40.53])
"""Co-activation baseline a_co in N (equal tension within each antagonist pair),
the result of :func:`calibrate_coactivation` for the default parameters."""

DEFAULT_NOISE_SCALE = 0.1
"""c_N: the noise tension is c_N u n(t); calibrated (docs/neuromechanical.md)."""


@dataclass
class NeuromechanicalParameters:
    """Parameters of the six-muscle arm (SI units; tensions and activations in N).

    Attributes
    ----------
    arm : ArmParameters
        Segment inertia (pi = pi_sim).
    moment_arms : (6, 2) array
        J_m in m, rows in the order of :data:`MUSCLES`.
    K0 : (6,) array
        Muscle stiffness at zero activation, N/m (eq 41).
    K1 : (6,) array
        Increase of muscle stiffness with activation, (N/m)/N = 1/m (eq 41).
    damping_ratio : float
        D_m / K_m in s (1/12, eq 41).
    coactivation : (6,) array
        Co-activation baseline a_co in N (calibrated, :func:`calibrate_coactivation`).
    feedback_delay : float
        delta_s in s: 0.115 (default, the paper's variant) or 0.060 (original).
    feedback_gain : float
        Feedback stiffness per muscle as a fraction of its stiffness at the
        co-activation baseline: G_K = feedback_gain (K0 + K1 a_co).
    feedback_damping_ratio : float
        G_D / G_K in s.
    noise_alpha, noise_cutoff_hz : float
        Gain and cut-off of the Brownian noise (12.5, 2 Hz; section 2.3.1).
    noise_scale : float
        c_N: noise tension per unit of noise and per N of command (calibrated).

    Notes
    -----
    Moment arms: Selen, Franklin & Wolpert 2009. K0, K1 and the feedback gains
    are assumptions; ``coactivation`` and ``noise_scale`` are calibrated to the
    paper's K_q,sim and to its baselines' trial-to-trial errors
    (docs/neuromechanical.md). Re-calibrate the co-activation after changing
    moment arms, K0 or K1 (:func:`with_calibrated_coactivation`).
    """

    arm: ArmParameters = field(default_factory=ArmParameters)
    moment_arms: np.ndarray = field(default_factory=lambda: SELEN_MOMENT_ARMS.copy())
    K0: np.ndarray = field(default_factory=lambda: np.zeros(6))
    K1: np.ndarray = field(default_factory=lambda: np.full(6, 100.0))
    damping_ratio: float = 1.0 / 12.0
    coactivation: np.ndarray = field(default_factory=lambda: DEFAULT_COACTIVATION.copy())
    feedback_delay: float = paper.DELTA_V
    feedback_gain: float = 0.5
    feedback_damping_ratio: float = 1.0 / 12.0
    noise_alpha: float = 12.5
    noise_cutoff_hz: float = 2.0
    noise_scale: float = DEFAULT_NOISE_SCALE

    def build(self, apparatus: ApparatusParameters, sample_rate_hz: float) -> NeuromechanicalArm:
        """The arm on ``apparatus`` at ``sample_rate_hz`` (:mod:`hapticlab.sim.models`)."""
        return NeuromechanicalArm(self, apparatus, sample_rate_hz)


def active_set_maps(moment_arms: np.ndarray) -> np.ndarray:
    """Minimum-norm maps from torque to tensions, one per free set of muscles of rank 2.

    Returns (C, 6, 2): for the free set F, rows F hold ``J_F (J_F^T J_F)^-1``
    (the minimum-norm tensions of the muscles in F producing a torque), the
    other rows zero. C = 55 for the six muscles (57 sets, two of rank 1).
    """
    n_m = moment_arms.shape[0]
    maps = []
    for r in range(2, n_m + 1):
        for free in itertools.combinations(range(n_m), r):
            J_F = moment_arms[list(free)]
            G = J_F.T @ J_F
            if np.linalg.cond(G) > 1e10:
                continue
            A = np.zeros((n_m, 2))
            A[list(free)] = J_F @ np.linalg.inv(G)
            maps.append(A)
    return np.stack(maps)


def min_effort_activation(
    tau: np.ndarray, moment_arms: np.ndarray, maps: np.ndarray | None = None
) -> np.ndarray:
    """Non-negative minimum-effort tensions: ``argmin ||a||^2 s.t. J_m^T a = tau, a >= 0``.

    The quadratic programme is solved exactly, vectorised over samples, by
    enumerating the free sets of muscles (:func:`active_set_maps`): on a free
    set F the minimum-norm solution is ``a_F = J_F (J_F^T J_F)^-1 tau``; the
    optimum is the cheapest candidate that is non-negative (the optimum's own
    free set yields it, any other non-negative candidate is feasible and so
    not cheaper). Every torque is reachable because each joint has a flexor
    and an extensor. A handful of numpy calls whatever the batch, so it is
    cheap enough to call inside the time-stepping loop.

    Parameters
    ----------
    tau : (..., 2) array
        Joint torques, N m.
    moment_arms : (6, 2) array
        J_m, m.
    maps : (C, 6, 2) array, optional
        :func:`active_set_maps` of ``moment_arms`` (computed if omitted).

    Returns
    -------
    (..., 6) array
        Tensions in N.
    """
    if maps is None:
        maps = active_set_maps(moment_arms)
    C, n_m = maps.shape[:2]
    tau = np.asarray(tau, dtype=float)
    if tau.ndim == 1:  # one torque (the loop's shared feedforward): plain indexing
        cand = maps @ tau
        cost = np.where(cand.min(axis=1) >= -1e-9, np.einsum("ij,ij->i", cand, cand), np.inf)
        return np.maximum(cand[cost.argmin()], 0.0)
    cand = (tau @ maps.reshape(C * n_m, 2).T).reshape(tau.shape[:-1] + (C, n_m))
    cost = np.where(cand.min(axis=-1) >= -1e-9, np.einsum("...ij,...ij->...i", cand, cand), np.inf)
    best = cost.argmin(axis=-1)[..., None, None]
    return np.maximum(np.take_along_axis(cand, best, axis=-2)[..., 0, :], 0.0)


def joint_impedance(
    K_m: np.ndarray, moment_arms: np.ndarray, damping_ratio: float
) -> tuple[np.ndarray, np.ndarray]:
    """Joint stiffness and damping of the muscles, ``J_m^T diag(K_m) J_m`` (eq 2, 40-41).

    Parameters
    ----------
    K_m : (..., 6) array
        Muscle stiffness, N/m.

    Returns
    -------
    K_q, D_q : (..., 2, 2) arrays
        N m/rad and N m s/rad (``D_q = damping_ratio K_q``).
    """
    outer = (moment_arms[:, :, None] * moment_arms[:, None, :]).reshape(-1, 4)
    K = (K_m @ outer).reshape(K_m.shape[:-1] + (2, 2))
    return K, damping_ratio * K


def nonnegative_muscle_stiffness(
    moment_arms: np.ndarray, K_q: np.ndarray
) -> tuple[np.ndarray, float]:
    """Non-negative muscle stiffnesses k closest to ``J_m^T diag(k) J_m = K_q``.

    The feasibility check behind the choice of moment arms: returns ``k``
    (6,) in N/m and the residual norm in N m/rad of the elements
    [K11, K12, K22] (zero when K_q is reachable).
    """
    A = np.stack(
        [moment_arms[:, 0] ** 2, moment_arms[:, 0] * moment_arms[:, 1], moment_arms[:, 1] ** 2]
    )
    b = np.array([K_q[0, 0], K_q[0, 1], K_q[1, 1]])
    k, residual = nnls(A, b)
    return k, float(residual)


class NeuromechanicalArm(LinearArm):
    """The six-muscle arm behind the :class:`hapticlab.sim.models.SimulatedArm` interface.

    It is a :class:`~hapticlab.sim.linear_arm.LinearArm` whose internal torque
    comes from the muscles, so the one-sample interface is the linear arm's:
    :meth:`internal_torque` (eq 2, 39-41 with eq 3) for the inputs of one
    instant (:class:`~hapticlab.sim.linear_arm.ArmInputs`, whose ``noise``
    holds the muscles' noise factors ``1 + c_N n``, (n, 6)),
    ``admittance_acceleration`` (eq 1 with eq 23, 25-26) and ``advance``
    (one sample of the explicit midpoint rule), all vectorised over trials
    (state (n, 2)). A simulated apparatus can drive it sample by sample.

    Parameters
    ----------
    params : NeuromechanicalParameters
    apparatus : ApparatusParameters
    sample_rate_hz : float
    """

    def __init__(
        self,
        params: NeuromechanicalParameters,
        apparatus: ApparatusParameters,
        sample_rate_hz: float,
    ) -> None:
        zero = np.zeros((2, 2))
        # the rigid body alone: what LinearArm's coupling and position_mode_force need
        self.rigid = LinearArmParameters(
            arm=params.arm,
            K_q=zero,
            D_q=zero,
            K_v=zero,
            D_v=zero,
            delta_v=params.feedback_delay,
            noise_torque=0.0,
        )
        super().__init__(self.rigid, apparatus, 1.0 / sample_rate_hz)
        self.params = params  # LinearArm reads only params.arm after construction
        self.sample_rate_hz = sample_rate_hz
        self.segments = params.arm
        J = np.asarray(params.moment_arms, dtype=float)
        self.moment_arms = J
        self.maps = active_set_maps(J)
        self._a_co = np.asarray(params.coactivation, dtype=float)
        self._tau_co = self._a_co @ J
        self._K0 = np.broadcast_to(np.asarray(params.K0, dtype=float), (6,)).copy()
        self._K1 = np.broadcast_to(np.asarray(params.K1, dtype=float), (6,)).copy()
        self._r = float(params.damping_ratio)
        self._r_fb = float(params.feedback_damping_ratio)
        self._to_muscle = -J.T  # e_m = (q - q_d) @ (-J_m^T), (2, 6)
        self.feedback_stiffness = params.feedback_gain * (self._K0 + self._K1 * self._a_co)
        """G_K per muscle, N of activation per m of stretch."""
        self._feedback = self._to_muscle * self.feedback_stiffness  # a_FB = (e + r ed) @ this
        self._ff_cache: dict[bytes, np.ndarray] = {}

    def cache_feedforward(self, movement: DesiredMovement | None) -> None:
        """Precompute a_FF for the feedforward torques the time-stepping loop will ask for.

        :meth:`internal_torque` looks a_FF up by the bytes of ``inputs.tau_ff``:
        the movement's samples and the midpoints ``0.5 (tau_k + tau_k+1)`` that
        :func:`~hapticlab.sim.linear_arm.simulate_admittance` forms (the same
        floating-point expression, so the keys match bit for bit). Any other
        torque is computed on the spot, so the cache only saves time (about
        10 us per call of :meth:`internal_torque`). ``None`` clears it.
        """
        self._ff_cache = {}
        if movement is None:
            return
        tau = np.ascontiguousarray(movement.tau_ff, dtype=float)
        nxt = np.minimum(np.arange(tau.shape[0]) + 1, tau.shape[0] - 1)
        both = np.concatenate([tau, 0.5 * (tau + tau[nxt])])
        a = self.feedforward(both)
        self._ff_cache = {t.tobytes(): v for t, v in zip(both, a, strict=True)}

    # ------------------------------------------------------------------ muscles
    def feedforward(self, tau_ff: np.ndarray) -> np.ndarray:
        """a_FF (eq 3) for feedforward torques ``tau_ff`` (..., 2): (..., 6) in N.

        ``a_FF = a_co + argmin ||a||^2 s.t. J_m^T a = tau_FF - J_m^T a_co, a >= 0``:
        the co-activation baseline plus the non-negative minimum-effort
        tensions that make the total torque ``tau_FF``.
        """
        rest = np.asarray(tau_ff) - self._tau_co
        return self._a_co + min_effort_activation(rest, self.moment_arms, self.maps)

    def muscle_stiffness(self, a: np.ndarray) -> np.ndarray:
        """K_m = K0 + K1 a (eq 41), N/m."""
        return self._K0 + self._K1 * a

    def impedance(self, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """True joint stiffness and damping (..., 2, 2) at activations ``a`` (..., 6)."""
        return joint_impedance(self.muscle_stiffness(a), self.moment_arms, self._r)

    def movement(self, desired: DesiredPath) -> DesiredMovement:
        """Desired joint movement and feedforward torque, with the admittance load."""
        return desired_movement(
            desired.x, desired.xd, desired.xdd, self.segments, self.apparatus, admittance=True
        )

    def noise(self, rng: np.random.Generator, noise_group: np.ndarray, n_samples: int):
        """Noise factors ``1 + c_N n(t)`` per trial and muscle, (n, N, 6); twins share them.

        ``n`` is :func:`hapticlab.sim.noise.brownian_noise` (alpha_N, f_c,N),
        independent per muscle, so the noise tension ``a_N = c_N u n`` has a
        standard deviation proportional to the command ``u``.
        """
        p = self.params

        def draw(r):
            n = brownian_noise(
                r, (6, n_samples), self.sample_rate_hz, p.noise_alpha, p.noise_cutoff_hz
            ).T
            return 1.0 + p.noise_scale * n

        return group_noise(rng, noise_group, draw)

    def internal_torque(self, state: ArmState, inputs: ArmInputs) -> np.ndarray:
        """``tau_int = J_m^T m`` (eq 2, 39-41 with eq 3) at one instant, (n, 2) N m.

        Parameters
        ----------
        state : ArmState
            (n, 2) joint angles and velocities.
        inputs : ArmInputs
            Desired ``q_d, qd_d``, feedforward torque ``tau_ff`` (distributed
            to a_FF by :meth:`feedforward`), the joint errors ``delta_s``
            earlier (None: no feedback yet) and ``noise``: the noise factors
            ``1 + c_N n`` (n, 6). ``u_pert`` is not used here.
        """
        u = self._ff_cache.get(inputs.tau_ff.tobytes())
        if u is None:
            u = self.feedforward(inputs.tau_ff)
        if inputs.delayed_error is not None:
            e, ed = inputs.delayed_error
            u = np.maximum(u + (e + self._r_fb * ed) @ self._feedback, 0.0)
        a = np.maximum(u * inputs.noise, 0.0)
        err = (state.q - inputs.q_d + self._r * (state.qd - inputs.qd_d)) @ self._to_muscle
        return (a + (self._K0 + self._K1 * a) * err) @ self.moment_arms

    def activations(
        self, q: np.ndarray, qd: np.ndarray, movement: DesiredMovement, noise: np.ndarray
    ) -> np.ndarray:
        """Activations a (eq 3) at the samples of recorded reaches, (n, N, 6) in N.

        The same function of the state as in :meth:`internal_torque`: the
        recorded joint angles and velocities (n, N, 2) fix the delayed
        feedback exactly.
        """
        d = self.delay_samples
        N = q.shape[1]
        ff = self.feedforward(movement.tau_ff)
        u = np.empty(q.shape[:-1] + (6,))
        u[:, : min(d, N)] = ff[: min(d, N)]
        if d < N:
            err = q[:, : N - d] - movement.q[: N - d]
            err += self._r_fb * (qd[:, : N - d] - movement.qd[: N - d])
            fb = u[:, d:]
            np.add(err @ self._feedback, ff[d:], out=fb)
            np.maximum(fb, 0.0, out=fb)
        u *= noise
        return np.maximum(u, 0.0, out=u)

    # ------------------------------------------------------------------ SimulatedArm
    def reach(
        self,
        desired: DesiredPath,
        perturbation: np.ndarray,
        noise_group: np.ndarray,
        rng: np.random.Generator,
        trigger_x2: float,
    ) -> ReachRecord:
        """Reaches in admittance mode (:func:`hapticlab.sim.linear_arm.simulate_admittance`).

        The truth K_q, D_q (n, N, 2, 2) is the muscles' joint impedance at
        each sample's activation.
        """
        movement = self.movement(desired)
        N = movement.q.shape[0]
        noise = self.noise(rng, noise_group, N)
        self.cache_feedforward(movement)
        try:
            rec = simulate_admittance(self, movement, noise, perturbation, trigger_x2)
        finally:
            self.cache_feedforward(None)
        l1, l2 = self.segments.l1, self.segments.l2
        q = inverse_kinematics(rec.x, l1, l2)  # the recorded states, to rounding
        qd = solve2(jacobian(q, l1, l2), rec.xd)
        K, D = self.impedance(self.activations(q, qd, movement, noise))
        return ReachRecord(rec.x, rec.xd, rec.xdd, rec.u_pert, rec.onset, K, D)

    def hold_activation(self) -> np.ndarray:
        """Noise-free activations holding a posture (no load, no feedback), (6,) N."""
        return self.feedforward(np.zeros(2))

    def hold(
        self,
        posture: np.ndarray,
        x: np.ndarray,
        xd: np.ndarray,
        xdd: np.ndarray,
        noise_group: np.ndarray,
        rng: np.random.Generator,
    ) -> HoldRecord:
        """Held posture in position mode, no feedback (do-not-intervene paradigm).

        The activation is the co-activation holding the posture, with the
        signal-dependent noise; the muscles' impedance acts about the posture;
        the force follows from :func:`hapticlab.sim.linear_arm.position_mode_force`
        with the muscle torque as its internal torque.
        """
        n, N = x.shape[:2]
        arm = self.segments
        q = inverse_kinematics(x, arm.l1, arm.l2)
        qd = solve2(jacobian(q, arm.l1, arm.l2), xd)
        posture = np.broadcast_to(posture, (n, 2))
        q_p = inverse_kinematics(posture, arm.l1, arm.l2)[:, None, :]
        a = np.maximum(self.hold_activation() * self.noise(rng, noise_group, N), 0.0)
        K_m = self.muscle_stiffness(a)
        err = (q - q_p + self._r * qd) @ self._to_muscle
        tau_int = (a + K_m * err) @ self.moment_arms
        u_ext = position_mode_force(self.rigid, x, xd, xdd, posture, tau_int)
        K, D = joint_impedance(K_m, self.moment_arms, self._r)
        return HoldRecord(u_ext, K, D)


# ---------------------------------------------------------------------- calibration
@dataclass
class CoactivationCalibration:
    """Result of :func:`calibrate_coactivation` (noise-free nominal reach).

    Attributes
    ----------
    coactivation : (6,) array
        a_co in N (equal within each antagonist pair).
    K_q, D_q : (2, 2) arrays
        Joint stiffness and damping averaged over the estimation window.
    K_q_min, K_q_max : (2, 2) arrays
        Element-wise range of K_q within the window.
    target : (2, 2) array
    onset : int
        Sample of the nominal onset (hand x2 reaches the trigger).
    """

    coactivation: np.ndarray
    K_q: np.ndarray
    D_q: np.ndarray
    K_q_min: np.ndarray
    K_q_max: np.ndarray
    target: np.ndarray
    onset: int


def calibrate_coactivation(
    params: NeuromechanicalParameters | None = None,
    apparatus: ApparatusParameters | None = None,
    sample_rate_hz: float = paper.SAMPLE_RATE_HZ,
    target: np.ndarray = K_Q_SIM,
    T_mov: float = paper.DYNAMIC_T_MOV,
    T_est: float = paper.DYNAMIC_T_EST,
    rest_before: float = 0.5,
) -> CoactivationCalibration:
    """Co-activation levels whose window-averaged joint stiffness is ``target``.

    Without noise the arm follows the desired reach exactly (the feedforward
    is its inverse dynamics, no error, no feedback), so the activation is
    ``a_FF(t)`` and the stiffness over the estimation window ``[t_0, t_0 +
    T_est]`` after the nominal onset (hand x2 = 0.40 m) is a function of the
    co-activation alone. The three pair levels (flexor and extensor of a pair
    at equal tension) are solved for the three elements K11, K12, K22 by
    bounded least squares (levels >= 0). Deterministic; fractions of a second.

    Returns
    -------
    CoactivationCalibration
    """
    params = params or NeuromechanicalParameters()
    apparatus = apparatus or ApparatusParameters()
    fs = sample_rate_hz
    N = int(round((rest_before + T_mov) * fs))
    t = np.arange(N) / fs - rest_before
    path = DesiredPath(*minimum_jerk(paper.DYNAMIC_START, paper.DYNAMIC_GOAL, T_mov, t))
    onset = int(np.argmax(path.x[:, 1] >= paper.DYNAMIC_TRIGGER_X2))
    window = slice(onset, onset + int(round(T_est * fs)) + 1)
    arm0 = params.build(apparatus, fs)
    tau = arm0.movement(DesiredPath(path.x[window], path.xd[window], path.xdd[window])).tau_ff
    J = arm0.moment_arms
    maps = arm0.maps

    def window_K(levels: np.ndarray) -> np.ndarray:
        a_co = np.repeat(levels, 2)
        a = a_co + min_effort_activation(tau - a_co @ J, J, maps)
        return arm0.impedance(a)[0]

    def residual(levels: np.ndarray) -> np.ndarray:
        K = window_K(levels).mean(axis=0)
        return np.array([K[0, 0], K[0, 1], K[1, 1]]) - target[[0, 0, 1], [0, 1, 1]]

    k, _ = nonnegative_muscle_stiffness(J, target)
    start = np.maximum(((k - arm0._K0) / arm0._K1).reshape(3, 2).mean(axis=1), 1.0)
    sol = least_squares(residual, start, bounds=(0.0, np.inf), xtol=1e-12, ftol=1e-12)
    K_w = window_K(sol.x)
    K = K_w.mean(axis=0)
    return CoactivationCalibration(
        coactivation=np.repeat(sol.x, 2),
        K_q=K,
        D_q=params.damping_ratio * K,
        K_q_min=K_w.min(axis=0),
        K_q_max=K_w.max(axis=0),
        target=np.asarray(target, dtype=float),
        onset=onset,
    )


def with_calibrated_coactivation(
    params: NeuromechanicalParameters, **kwargs
) -> NeuromechanicalParameters:
    """A copy of ``params`` with the co-activation of :func:`calibrate_coactivation`."""
    return replace(params, coactivation=calibrate_coactivation(params, **kwargs).coactivation)
