"""The linear arm: rigid two-link dynamics with constant joint impedance.

Internal torques (eq 5 with eq 6):

    tau_int = tau_FF + tau_FB,i + tau_FB,v + tau_N
    tau_FB,i = -K_q (q - q_d) - D_q (qd - qd_d)                      (intrinsic)
    tau_FB,v(t) = -K_v e(t - delta_v) - D_v ed(t - delta_v)          (voluntary)

with ``e = q - q_d`` the error to the desired movement and the feedforward
``tau_FF`` the inverse dynamics of the desired movement including the
admittance load (eq 1 and 23, 25-26). The neural noise ``tau_N`` is the
low-passed Gaussian noise of section 2.3.1 scaled to N m.

Because the feedback is linear and the voluntary part only sees errors older
than delta_v = 115 ms, a perturbed trial and its unperturbed twin (same noise)
differ within ``[0, delta_v]`` after onset exactly by the involuntary impedance
model, eq 20, with ``D_q``, ``K_q`` and the arm's base inertial parameters:
it is the ground truth for tests of the estimator.

The arm is coupled to the apparatus:

- admittance mode (dynamic task): ``(M_adm + M_handle) xdd + D_adm xd = f_hand + u_pert``,
  the hand force being the reaction of ``u_ext`` on the arm (eq 25-26);
- position mode (static task): the stages impose the handle position; the arm's
  force on the handle follows from its dynamics.

Everything is vectorised over trials: the state has shape (n_trials, 2). The
simulation steps one sample at a time by the explicit midpoint rule
(:meth:`LinearArm.advance`), so the same arm can also be driven sample by
sample by a simulated apparatus.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hapticlab.design import DELTA_V
from hapticlab.model.coupling import admittance_coupled_acceleration
from hapticlab.model.impedance import impedance_torque
from hapticlab.model.kinematics import (
    forward_kinematics,
    inverse_kinematics,
    jacobian,
    jacobian_dot,
    joint_kinematics,
    solve2,
)
from hapticlab.model.rigid_body import coriolis_matrix, inertia_matrix
from hapticlab.sim.arm import ApparatusParameters, ArmParameters
from hapticlab.sim.models import DesiredPath, HoldRecord, ReachRecord, group_noise
from hapticlab.sim.noise import brownian_noise

K_Q_SIM = np.array([[29.05, 14.37], [14.37, 17.08]])
"""Averaged joint stiffness of the paper's simulation, N m/rad (section 3.3.2)."""
D_Q_SIM = K_Q_SIM / 12.0
"""Joint damping, N m s/rad: D = K/12 element-wise (eq 41), [2.42, 1.20, 1.20, 1.42]."""


@dataclass
class LinearArmParameters:
    """Parameters of the linear arm (SI units).

    Attributes
    ----------
    arm : ArmParameters
    K_q, D_q : (2, 2) arrays
        Constant involuntary joint stiffness (N m/rad) and damping (N m s/rad).
    K_v, D_v : (2, 2) arrays
        Gains of the delayed voluntary feedback.
    delta_v : float
        Voluntary delay in s (115 ms).
    noise_alpha, noise_cutoff_hz : float
        Gain and low-pass cut-off of the neural noise (12.5, 2 Hz).
    noise_torque : float
        N m per unit of the noise of :func:`hapticlab.sim.noise.brownian_noise`.
    """

    arm: ArmParameters = field(default_factory=ArmParameters)
    K_q: np.ndarray = field(default_factory=lambda: K_Q_SIM.copy())
    D_q: np.ndarray = field(default_factory=lambda: D_Q_SIM.copy())
    K_v: np.ndarray = field(default_factory=lambda: 0.5 * K_Q_SIM)
    D_v: np.ndarray = field(default_factory=lambda: 0.5 * D_Q_SIM)
    delta_v: float = DELTA_V
    noise_alpha: float = 12.5
    noise_cutoff_hz: float = 2.0
    noise_torque: float = 0.25

    def build(self, apparatus: ApparatusParameters, sample_rate_hz: float) -> LinearArmModel:
        """The linear arm on ``apparatus`` at ``sample_rate_hz`` (:mod:`hapticlab.sim.models`)."""
        return LinearArmModel(self, apparatus, sample_rate_hz)


@dataclass
class DesiredMovement:
    """Desired joint trajectory and feedforward torque, sampled at dt.

    Attributes
    ----------
    q, qd, qdd : (N, 2) arrays
    tau_ff : (N, 2) array
        Feedforward torque, N m.
    x : (N, 2) array
        Desired hand position in the shoulder frame, m.
    """

    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    tau_ff: np.ndarray
    x: np.ndarray


def minimum_jerk(
    start: np.ndarray, goal: np.ndarray, duration: float, t: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Minimum-jerk point-to-point movement (Flash & Hogan 1985).

    Returns position, velocity and acceleration, each (len(t), 2), holding
    ``start`` before ``t = 0`` and ``goal`` after ``duration``.
    """
    s = np.clip(t / duration, 0.0, 1.0)
    inside = ((t >= 0.0) & (t <= duration)).astype(float)
    shape = 10 * s**3 - 15 * s**4 + 6 * s**5
    dshape = (30 * s**2 - 60 * s**3 + 30 * s**4) / duration * inside
    ddshape = (60 * s - 180 * s**2 + 120 * s**3) / duration**2 * inside
    delta = np.asarray(goal) - np.asarray(start)
    return (
        start + shape[:, None] * delta,
        dshape[:, None] * delta,
        ddshape[:, None] * delta,
    )


def desired_movement(
    x: np.ndarray,
    xd: np.ndarray,
    xdd: np.ndarray,
    arm: ArmParameters,
    apparatus: ApparatusParameters,
    admittance: bool,
) -> DesiredMovement:
    """Joint trajectory and feedforward torque for a desired hand path.

    ``tau_FF = M_q(q_d) qdd_d + C(q_d, qd_d) qd_d - J^T u_ext,d`` with the
    admittance load ``u_ext,d = -(M_adm + M_handle) xdd_d - D_adm xd_d``
    (eq 25-26) when ``admittance``; without load otherwise.
    """
    q, qd, qdd = joint_kinematics(x, xd, xdd, arm.l1, arm.l2)
    pi = arm.pi
    tau = np.einsum("nij,nj->ni", inertia_matrix(q, pi), qdd) + np.einsum(
        "nij,nj->ni", coriolis_matrix(q, qd, pi), qd
    )
    if admittance:
        M_a = apparatus.M_adm + apparatus.M_handle
        load = xdd @ M_a.T + xd @ apparatus.D_adm.T
        tau = tau + np.einsum("nji,nj->ni", jacobian(q, arm.l1, arm.l2), load)
    return DesiredMovement(q=q, qd=qd, qdd=qdd, tau_ff=tau, x=x)


@dataclass
class ArmInputs:
    """Inputs of the arm at one instant (SI units, (n, 2) or broadcastable).

    Attributes
    ----------
    q_d, qd_d : arrays
        Desired joint angles and velocities.
    tau_ff : array
        Feedforward torque, N m.
    delayed_error : tuple of arrays or None
        Joint error and its rate ``delta_v`` earlier (None before that).
    noise : array
        Neural noise: a torque in N m for the linear arm; per-muscle noise
        factors, (n, 6), for the neuromechanical arm, which overrides
        :meth:`LinearArm.internal_torque`.
    u_pert : array
        Perturbation force on the handle, N.
    """

    q_d: np.ndarray
    qd_d: np.ndarray
    tau_ff: np.ndarray
    delayed_error: tuple[np.ndarray, np.ndarray] | None
    noise: np.ndarray
    u_pert: np.ndarray


@dataclass
class ArmState:
    """State of a batch of arms: joint angles and velocities, (n, 2) each."""

    q: np.ndarray
    qd: np.ndarray


class LinearArm:
    """Linear-feedback two-link arm coupled to the admittance-controlled apparatus.

    Parameters
    ----------
    params : LinearArmParameters
    apparatus : ApparatusParameters
    dt : float
        Integration and sample period in s.
    """

    def __init__(
        self, params: LinearArmParameters, apparatus: ApparatusParameters, dt: float
    ) -> None:
        self.params = params
        self.apparatus = apparatus
        self.dt = dt
        self.delay_samples = int(round(params.delta_v / dt))
        self._M_a = apparatus.M_adm + apparatus.M_handle

    def internal_torque(self, state: ArmState, inputs: ArmInputs) -> np.ndarray:
        """``tau_int`` (eq 5) for ``state`` and the inputs at the same instant, (n, 2) N m."""
        p = self.params
        e = state.q - inputs.q_d
        ed = state.qd - inputs.qd_d
        b = np.asarray(inputs.tau_ff + inputs.noise, dtype=float)
        b1, b2 = b[..., 0], b[..., 1]
        if inputs.delayed_error is not None:  # the same law with the voluntary gains
            ev, edv = inputs.delayed_error
            b1, b2 = impedance_torque(
                ev[..., 0],
                ev[..., 1],
                edv[..., 0],
                edv[..., 1],
                b1,
                b2,
                _gains(p.K_v),
                _gains(p.D_v),
            )
        tau1, tau2 = impedance_torque(
            e[..., 0], e[..., 1], ed[..., 0], ed[..., 1], b1, b2, _gains(p.K_q), _gains(p.D_q)
        )
        return np.stack(np.broadcast_arrays(tau1, tau2), axis=-1)

    def admittance_acceleration(
        self, state: ArmState, tau_int: np.ndarray, u_pert: np.ndarray
    ) -> np.ndarray:
        """Joint accelerations of arm + admittance (eq 1 with eq 23, 25-26), (n, 2).

        ``(M_q + J^T M_a J) qdd = tau_int - C qd + J^T (u_pert - M_a Jd qd - D_adm J qd)``
        with ``M_a = M_adm + M_handle``.
        """
        arm = self.params.arm
        return admittance_coupled_acceleration(
            state.q,
            state.qd,
            tau_int,
            u_pert,
            arm.pi,
            arm.l1,
            arm.l2,
            self._M_a,
            self.apparatus.D_adm,
        )

    def advance(
        self, state: ArmState, now: ArmInputs, mid: ArmInputs
    ) -> tuple[np.ndarray, ArmState]:
        """Accelerations at this sample and the state one sample later (explicit midpoint).

        Second-order Runge-Kutta (midpoint rule) with the inputs evaluated at
        the sample (``now``) and half a sample later (``mid``), so recorded
        positions, velocities, accelerations and forces agree to O(dt^2) and
        refer to the same instants. (Semi-implicit Euler lags velocity behind
        position by half a sample, and inputs held over a sample lag the
        force by as much; at the 30 Hz content of the perturbation either
        biases the estimated stiffness or damping by several percent.)

        Returns
        -------
        qdd : (n, 2) array
            Joint accelerations at this sample (the sampled dynamics hold
            exactly for ``state``, ``qdd`` and ``now``).
        next_state : ArmState
        """
        qdd = self.admittance_acceleration(state, self.internal_torque(state, now), now.u_pert)
        h = 0.5 * self.dt
        half = ArmState(q=state.q + h * state.qd, qd=state.qd + h * qdd)
        qdd_half = self.admittance_acceleration(half, self.internal_torque(half, mid), mid.u_pert)
        return qdd, ArmState(q=state.q + self.dt * half.qd, qd=state.qd + self.dt * qdd_half)


def _gains(M: np.ndarray) -> tuple[float, float, float, float]:
    """A (2, 2) gain matrix as the 4-tuple of :func:`hapticlab.model.impedance.impedance_torque`."""
    M = np.asarray(M, dtype=float)
    return float(M[0, 0]), float(M[0, 1]), float(M[1, 0]), float(M[1, 1])


@dataclass
class AdmittanceRecord:
    """Output of :func:`simulate_admittance` (shoulder frame, SI units).

    Attributes
    ----------
    x, xd, xdd : (n, N, 2) arrays
        Hand kinematics.
    u_pert : (n, N, 2) array
        Applied perturbation force.
    onset : (n,) int array
        Sample at which each trial's hand first reached the trigger (the
        perturbation onset for perturbed trials).
    """

    x: np.ndarray
    xd: np.ndarray
    xdd: np.ndarray
    u_pert: np.ndarray
    onset: np.ndarray


def simulate_admittance(
    arm: LinearArm,
    desired: DesiredMovement,
    noise: np.ndarray,
    perturbation: np.ndarray,
    trigger_x2: float,
) -> AdmittanceRecord:
    """Simulate reaching trials in admittance mode, vectorised over trials.

    Parameters
    ----------
    arm : LinearArm
    desired : DesiredMovement
        Common desired movement, N samples.
    noise : (n, N, 2) array
        Noise torque per trial, N m.
    perturbation : (n, P, 2) array
        Perturbation force of each trial from its onset (zeros for an
        unperturbed trial), N.
    trigger_x2 : float
        Onset when the hand's x2 (shoulder frame) first reaches this, m.
    """
    n, N = noise.shape[0], desired.q.shape[0]
    P = perturbation.shape[1]
    l1, l2 = arm.params.arm.l1, arm.params.arm.l2
    state = ArmState(q=np.repeat(desired.q[:1], n, axis=0), qd=np.repeat(desired.qd[:1], n, 0))
    d = arm.delay_samples
    e_hist = np.zeros((N, n, 2))
    ed_hist = np.zeros((N, n, 2))
    q_rec = np.empty((N, n, 2))
    qd_rec = np.empty((N, n, 2))
    qdd_rec = np.empty((N, n, 2))
    u_rec = np.zeros((N + 1, n, 2))  # each trial's force, written ahead at its onset
    onset = np.full(n, -1)
    # inputs half a sample later, formed once for the whole movement
    nxt = np.minimum(np.arange(N) + 1, N - 1)
    q_mid = 0.5 * (desired.q + desired.q[nxt])
    qd_mid = 0.5 * (desired.qd + desired.qd[nxt])
    tau_mid = 0.5 * (desired.tau_ff + desired.tau_ff[nxt])
    noise_t = np.ascontiguousarray(np.moveaxis(noise, 1, 0))  # (N, n, ...): one row per sample

    for k in range(N):
        q = state.q
        x2 = l1 * np.sin(q[:, 0]) + l2 * np.sin(q[:, 0] + q[:, 1])
        newly = (onset < 0) & (x2 >= trigger_x2)
        if newly.any():
            onset[newly] = k
            stop = min(N + 1, k + P)
            u_rec[k:stop, newly] = np.swapaxes(perturbation[newly, : stop - k], 0, 1)
        e_hist[k] = q - desired.q[k]
        ed_hist[k] = state.qd - desired.qd[k]
        u, u_next = u_rec[k], u_rec[k + 1]
        early = (e_hist[k - d], ed_hist[k - d]) if k >= d else None
        late = (e_hist[k + 1 - d], ed_hist[k + 1 - d]) if k >= d and d >= 1 else None
        now = ArmInputs(desired.q[k], desired.qd[k], desired.tau_ff[k], early, noise_t[k], u)
        mid = ArmInputs(
            q_mid[k],
            qd_mid[k],
            tau_mid[k],
            None if late is None else (0.5 * (early[0] + late[0]), 0.5 * (early[1] + late[1])),
            0.5 * (noise_t[k] + noise_t[nxt[k]]),
            0.5 * (u + u_next),
        )
        qdd, next_state = arm.advance(state, now, mid)
        q_rec[k], qd_rec[k], qdd_rec[k] = q, state.qd, qdd
        state = next_state
    q, qd, qdd = (np.swapaxes(a, 0, 1) for a in (q_rec, qd_rec, qdd_rec))
    J = jacobian(q, l1, l2)
    xd = np.einsum("...ij,...j->...i", J, qd)
    xdd = np.einsum("...ij,...j->...i", J, qdd) + np.einsum(
        "...ij,...j->...i", jacobian_dot(q, qd, l1, l2), qd
    )
    return AdmittanceRecord(
        x=forward_kinematics(q, l1, l2),
        xd=xd,
        xdd=xdd,
        u_pert=np.swapaxes(u_rec[:N], 0, 1),
        onset=onset,
    )


def position_mode_force(
    params: LinearArmParameters,
    x: np.ndarray,
    xd: np.ndarray,
    xdd: np.ndarray,
    posture: np.ndarray,
    noise: np.ndarray,
) -> np.ndarray:
    """External force on the arm when the stages impose the hand path (static task).

    ``u_ext = J^-T (M_q qdd + C qd - tau_int)`` with ``tau_int`` the intrinsic
    feedback about the held posture plus noise (no feedforward, no voluntary
    feedback: do-not-intervene paradigm, section 2.3.1).

    Parameters
    ----------
    x, xd, xdd : (n, N, 2) arrays
        Imposed hand kinematics, shoulder frame.
    posture : (n, 2) array
        Held posture, shoulder frame.
    noise : (n, N, 2) array
        Noise torque, N m.
    """
    arm = params.arm
    q, qd, qdd = joint_kinematics(x, xd, xdd, arm.l1, arm.l2)
    q_d = inverse_kinematics(posture, arm.l1, arm.l2)[:, None, :]
    tau_int = -(q - q_d) @ params.K_q.T - qd @ params.D_q.T + noise
    pi = arm.pi
    tau = (
        np.einsum("...ij,...j->...i", inertia_matrix(q, pi), qdd)
        + np.einsum("...ij,...j->...i", coriolis_matrix(q, qd, pi), qd)
        - tau_int
    )
    J = jacobian(q, arm.l1, arm.l2)
    return solve2(np.swapaxes(J, -1, -2), tau)


class LinearArmModel:
    """The linear arm behind the :class:`hapticlab.sim.models.SimulatedArm` interface.

    Parameters
    ----------
    params : LinearArmParameters
    apparatus : ApparatusParameters
    sample_rate_hz : float
    """

    def __init__(
        self, params: LinearArmParameters, apparatus: ApparatusParameters, sample_rate_hz: float
    ) -> None:
        self.params = params
        self.apparatus = apparatus
        self.sample_rate_hz = sample_rate_hz
        self.segments = params.arm

    def _noise(self, rng: np.random.Generator, noise_group: np.ndarray, n_samples: int):
        p = self.params

        def draw(r):
            return (
                p.noise_torque
                * brownian_noise(
                    r, (2, n_samples), self.sample_rate_hz, p.noise_alpha, p.noise_cutoff_hz
                ).T
            )

        return group_noise(rng, noise_group, draw)

    def _truth(self, n: int, N: int) -> tuple[np.ndarray, np.ndarray]:
        shape = (n, N, 2, 2)
        return (
            np.broadcast_to(self.params.K_q, shape).copy(),
            np.broadcast_to(self.params.D_q, shape).copy(),
        )

    def reach(
        self,
        desired: DesiredPath,
        perturbation: np.ndarray,
        noise_group: np.ndarray,
        rng: np.random.Generator,
        trigger_x2: float,
    ) -> ReachRecord:
        """Reaches in admittance mode (see :func:`simulate_admittance`)."""
        N = desired.x.shape[0]
        movement = desired_movement(
            desired.x, desired.xd, desired.xdd, self.segments, self.apparatus, admittance=True
        )
        noise = self._noise(rng, noise_group, N)
        arm = LinearArm(self.params, self.apparatus, 1.0 / self.sample_rate_hz)
        rec = simulate_admittance(arm, movement, noise, perturbation, trigger_x2)
        K, D = self._truth(noise.shape[0], N)
        return ReachRecord(rec.x, rec.xd, rec.xdd, rec.u_pert, rec.onset, K, D)

    def hold(
        self,
        posture: np.ndarray,
        x: np.ndarray,
        xd: np.ndarray,
        xdd: np.ndarray,
        noise_group: np.ndarray,
        rng: np.random.Generator,
    ) -> HoldRecord:
        """Held posture in position mode (see :func:`position_mode_force`)."""
        n, N = x.shape[:2]
        noise = self._noise(rng, noise_group, N)
        u_ext = position_mode_force(
            self.params, x, xd, xdd, np.broadcast_to(posture, (n, 2)), noise
        )
        K, D = self._truth(n, N)
        return HoldRecord(u_ext, K, D)
