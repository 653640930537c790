"""The simulated world behind the simulated backends: apparatus physics and participant.

One :class:`SimulatedWorld` per rig, shared by the simulated stage, force
sensor and motion-capture backends (``BackendContext.get_shared``). It is
stepped lazily at the physics rate up to the clock's time whenever a backend
is used, and it is deterministic under the seed of the ``simulation:``
section. Equations and parameters: ``docs/simulated-devices.md``.

Frames and units: the apparatus frame is the shoulder frame shifted by
``simulation.shoulder`` (same axes); m, s, kg, N, rad.

Physics (per stage axis i, carriage and handle rigidly joined through the sensor):

    (m_stage,i + M_handle,i) xdd_i = F_i - b_i xd_i + f_hand,i + f_ext,i
    F_i = Kp_i (x_r,i(t) - x_i) + Kd_i (v_r,i - xd_i)     (enabled, healthy axis; else 0)
    x_r(t) = p_set + v_set (t - t_set)                    (CSP with velocity feed-forward)
    Kp = m_tot omega^2,  Kd = 2 zeta m_tot omega,  m_tot = m_stage + M_handle

With an arm (hand on the handle, ``x = shoulder + FK(q)``) the joint
accelerations follow from eq 1 with the handle as load
(:func:`hapticlab.analysis.rigid_body.admittance_coupled_acceleration` with
``M_a = diag(m_tot)``, ``D = diag(b + Kd enabled)``,
``u = Kp (x_r - x) + Kd v_r + f_ext``). The sensor measures the force of the
handle on it: ``f_sensor = f_hand + f_ext - M_handle xdd`` with
``f_hand = -u_ext`` the hand's force on the handle.
"""

from __future__ import annotations

import math
import threading
from typing import Literal, NamedTuple

import numpy as np
from pydantic import BaseModel, ConfigDict, model_validator

from hapticlab.analysis.kinematics import inverse_kinematics
from hapticlab.apparatus.config import ApparatusSection
from hapticlab.clock import Clock
from hapticlab.config.types import Position, Seed, integer, real
from hapticlab.devices.readings import RigidBodyPose
from hapticlab.devices.simulated.participant import ArmParticipant

Pair = tuple[float, float]
_StageMass = real(gt=0.0, le=100.0)
_Friction = real(ge=0.0, le=1000.0)

BUFFER_S = 0.5
"""Length of the ring buffer of physics samples, s (readings may lag up to this)."""


MAX_INTERPOLATION_S = 0.01
"""Longest interpolation between two setpoints (a slower sender is extrapolated after)."""

MAX_SERVO_STEP = 0.08
"""Largest servo phase ``omega h`` per midpoint step, rad (automatic substeps).

The explicit midpoint rule renders a stiff servo with a relative force error
of about ``(omega h)^2 / 7`` (measured 0.11-0.17 ``(omega h)^2``): the sampled
acceleration and sensor force (the ODE evaluated at the sample) then disagree
with the acceleration of the sampled positions by that fraction of the servo
force (6.6 % at 400 Hz, 1.3 % at 200 Hz with h = 250 us), which biases every
inertia estimated from the recorded data. At 0.08 rad the disagreement is
below 0.1 %.
"""


class SimulationSection(BaseModel):
    """The rig file's ``simulation:`` section: the world behind the simulated backends.

    Attributes
    ----------
    seed : int
        Seed of every random stream of the world and its backends.
    physics_rate_hz : float
        Integration rate of the physics, Hz.
    participant : "linear", "neuromechanical" or "none"
        The simulated arm holding the handle (none: a free handle).
    participant_noise : bool
        Neural noise of the arm on (False: noise-free arm).
    shoulder : (float, float)
        Shoulder position, apparatus frame, m.
    start_position : (float, float)
        Handle position at t = 0, apparatus frame, m (default: shoulder-frame
        [0, 0.30], the reach start).
    stage_mass : (float, float)
        Moving carriage mass per axis without the handle, kg.
    friction : (float, float)
        Viscous friction per axis, N s/m.
    servo_bandwidth_hz : float
        Bandwidth of the position servo (tuned for carriage + handle), Hz.
    servo_damping_ratio : float
        Damping ratio of the position servo.
    physics_substeps : int or None
        Midpoint steps per physics sample while a servo axis is on (None:
        the fewest that keep ``omega h <= MAX_SERVO_STEP``, 4 at 200 Hz and
        4 kHz). With the stages off the handle is slow and one step is exact
        enough (the direct simulation's rule).
    marker_height : float
        Height of the markers above the apparatus plane, m.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    seed: Seed = 0
    physics_rate_hz: real(ge=100.0, le=100_000.0) = 4000.0
    participant: Literal["linear", "neuromechanical", "none"] = "linear"
    participant_noise: bool = True
    shoulder: Position = (0.0, -0.45)
    start_position: Position = (0.0, -0.15)
    stage_mass: tuple[_StageMass, _StageMass] = (2.0, 2.0)
    friction: tuple[_Friction, _Friction] = (5.0, 5.0)
    servo_bandwidth_hz: real(ge=1.0, le=1000.0) = 200.0
    servo_damping_ratio: real(gt=0.0, le=10.0) = 1.0
    physics_substeps: integer(ge=1, le=1000) | None = None
    marker_height: real(ge=-2.0, le=2.0) = 0.0

    @model_validator(mode="after")
    def _check(self) -> SimulationSection:
        if min(self.stage_mass) <= 0:
            raise ValueError("stage_mass must be > 0")
        if min(self.friction) < 0:
            raise ValueError("friction must be >= 0")
        return self


class PhysicsSample(NamedTuple):
    """One physics sample of the handle (apparatus frame, SI units).

    Attributes
    ----------
    time : float
        s.
    position, velocity, acceleration : (2,) arrays
        Handle kinematics, m, m/s, m/s^2.
    force : (2,) array
        Horizontal force of the handle on the force sensor, N.
    """

    time: float
    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    force: np.ndarray


class SimulatedWorld:
    """Apparatus physics and simulated participant, stepped at the physics rate.

    At t = 0 the handle is at ``start_position``, the arm (if any) in the
    configuration ``IK(start_position - shoulder)`` at rest, the stages
    disabled, the participant following (:meth:`ArmParticipant.follow`).

    Integration: explicit midpoint rule (as :meth:`hapticlab.sim.linear_arm.LinearArm.advance`),
    the inputs evaluated at each sample and half a sample later; while a servo
    axis is on, ``substeps`` midpoint steps per sample (see ``MAX_SERVO_STEP``),
    the participant's inputs interpolated between the sample and its midpoint.
    The sample at the present instant is evaluated on demand with the inputs as they are
    when read; the step from it uses the inputs as they are when it is taken.

    Parameters
    ----------
    simulation : SimulationSection, optional
    apparatus : ApparatusSection, optional
        M_handle (and, for the participant's feedforward, M_adm and D_adm).
    clock : Clock, optional
        The session clock; :meth:`sync` advances to its time. Without a clock
        the world moves only by :meth:`advance_to`.
    """

    def __init__(
        self,
        simulation: SimulationSection | None = None,
        apparatus: ApparatusSection | None = None,
        clock: Clock | None = None,
    ) -> None:
        sim = simulation if simulation is not None else SimulationSection()
        app = apparatus if apparatus is not None else ApparatusSection()
        self.simulation = sim
        self.apparatus = app
        self.clock = clock
        self.rate_hz = float(sim.physics_rate_hz)
        self.dt = 1.0 / self.rate_hz
        self.shoulder = np.array(sim.shoulder, dtype=float)
        self._sh1, self._sh2 = float(self.shoulder[0]), float(self.shoulder[1])
        self.marker_height = float(sim.marker_height)
        M_h = np.asarray(app.M_handle, dtype=float)
        m_tot = np.asarray(sim.stage_mass, dtype=float) + M_h
        omega = 2.0 * math.pi * sim.servo_bandwidth_hz
        self.M_handle = M_h
        self.moving_mass = m_tot
        """Carriage + handle mass per axis, kg."""
        self.friction = np.asarray(sim.friction, dtype=float)
        self.Kp = m_tot * omega**2
        """Servo stiffness per axis, N/m."""
        self.Kd = 2.0 * sim.servo_damping_ratio * m_tot * omega
        """Servo damping per axis, N s/m."""
        self.substeps = (
            int(sim.physics_substeps)
            if sim.physics_substeps is not None
            else max(1, math.ceil(omega * self.dt / MAX_SERVO_STEP - 1e-9))
        )
        """Midpoint steps per physics sample while a servo axis is on."""
        self._substep_plan = self._plan_substeps(self.substeps, self.dt)
        self._Ma = (float(m_tot[0]), float(m_tot[1]))
        self._Mh = (float(M_h[0]), float(M_h[1]))
        self._kp = (float(self.Kp[0]), float(self.Kp[1]))
        self._kd = (float(self.Kd[0]), float(self.Kd[1]))
        self._fr = (float(self.friction[0]), float(self.friction[1]))
        self._enabled = [False, False]
        self._fault: list[str | None] = [None, None]
        self._segment = [(0.0,) * 11] * 2
        """Per axis (t0, T, p0, v0, a0/2, c3, c4, c5, p1, v1, a1): the reference is the
        quintic p0 + v0 s + a0/2 s^2 + c3 s^3 + c4 s^4 + c5 s^5 for s = t - t0 < T,
        then p1 + v1 (s - T)."""
        self._f_ext = [0.0, 0.0]
        self.lock = threading.RLock()
        """Held by code that uses the world from another thread (the emulators behind
        a CAN bus or a TCP server, :mod:`hapticlab.devices.emulators`); the world
        itself is not thread-safe."""
        self._k = 0
        self._t_adv = -math.inf  # largest time advanced to
        # evaluation of the present sample (accelerations..., record), None when stale
        self._present_val: tuple | None = None
        # its part independent of the servo inputs (arm kinematics, participant torque)
        self._present_arm: tuple | None = None
        self._servo: list[tuple] = [(), ()]
        self._ring_len = max(int(math.ceil(BUFFER_S * self.rate_hz)) + 1, 16)
        self._ring: list[tuple | None] = [None] * self._ring_len
        start = np.asarray(sim.start_position, dtype=float)
        if sim.participant == "none":
            self.participant: ArmParticipant | None = None
            self._state = (float(start[0]), float(start[1]), 0.0, 0.0)
        else:
            self.participant = ArmParticipant(
                sim.participant, self, noise=sim.participant_noise, seed=sim.seed
            )
            p = self.participant
            q0 = inverse_kinematics(start - self.shoulder, p.l1, p.l2)
            self._state = (float(q0[0]), float(q0[1]), 0.0, 0.0)
            self._pi = tuple(float(v) for v in p.segments.pi)
            self._l1, self._l2 = p.l1, p.l2
            pi0, pi1, pi2 = self._pi
            # constants of the written-out arm dynamics (_arm_part, _step_arm)
            self._arm_const = (p.l1, p.l2, pi0 + pi1, pi1, pi2, self._sh1, self._sh2, *self._Ma)
        self._inputs_changed()

    @classmethod
    def from_context(cls, context) -> SimulatedWorld:
        """The world of a rig: its ``simulation`` and ``apparatus`` sections and clock.

        ``context`` is a :class:`hapticlab.devices.registry.BackendContext`;
        missing sections take their defaults.
        """
        sections = context.sections or {}
        return cls(sections.get("simulation"), sections.get("apparatus"), context.clock)

    # ------------------------------------------------------------------ time
    @property
    def step_index(self) -> int:
        """Index of the present physics sample."""
        return self._k

    @property
    def time(self) -> float:
        """Time of the present physics sample, s."""
        return self._k * self.dt

    def sync(self) -> None:
        """Advance to the clock's time (no-op without a clock); holds :attr:`lock`."""
        if self.clock is not None:
            with self.lock:
                self.advance_to(self.clock.now())

    def latest_record(self) -> tuple[float, ...] | None:
        """The newest completed physics sample ``(time, x1, x2, v1, v2, a1, a2, f1, f2)``.

        Safe to call from any thread without :attr:`lock`: it reads one entry of
        the ring buffer (immutable tuples) and never steps or evaluates the
        world. None before the first step.
        """
        k = self._k
        if k == 0:
            return None
        return self._ring[(k - 1) % self._ring_len]

    def advance_to(self, t: float) -> None:
        """Step the physics up to time ``t`` (never backwards).

        Performs ``floor((t - time) / dt + 1e-9)`` steps, so afterwards
        ``time <= t < time + dt``.
        """
        if t <= self._t_adv:  # the target below is monotonic in t: nothing to do
            return
        self._t_adv = t
        target = math.floor(t * self.rate_hz + 1e-9)
        if target > self._k:
            self._advance(target)

    def _advance(self, target: int) -> None:
        if self.participant is not None:
            for _ in range(target - self._k):
                self._step_arm()
        else:
            for _ in range(target - self._k):
                self._step_free()

    # ------------------------------------------------------------------ samples
    def record_at(self, t: float) -> tuple[float, ...]:
        """The newest physics sample with time <= ``t`` as a flat tuple
        ``(time, x1, x2, v1, v2, a1, a2, f1, f2)`` (advances first if needed).

        The cheap form of :meth:`sample_at` for backends. Times before 0 give
        the first sample; times more than the buffer (0.5 s) in the past raise
        LookupError.
        """
        idx = math.floor(t * self.rate_hz + 1e-9)  # the step target of advance_to(t)
        k = self._k
        if idx >= k:
            if idx > k:
                self._advance(idx)
            v = self._present_val
            return (v if v is not None else self._present())[2]
        if idx < 0:
            idx = 0
            if k == 0:
                return self._present()[2]
        if idx < k - self._ring_len:
            raise LookupError(f"physics sample at t={t} s is older than the {BUFFER_S} s buffer")
        return self._ring[idx % self._ring_len]

    def sample_at(self, t: float) -> PhysicsSample:
        """The newest physics sample with time <= ``t`` (advances first if needed)."""
        r = self.record_at(t)
        return PhysicsSample(
            r[0], np.array(r[1:3]), np.array(r[3:5]), np.array(r[5:7]), np.array(r[7:9])
        )

    def present(self) -> PhysicsSample:
        """The sample at the present instant (after :meth:`sync`)."""
        self.sync()
        return self.sample_at(self.time)

    def joint_state(self) -> tuple[np.ndarray, np.ndarray]:
        """Joint angles (rad) and velocities (rad/s) of the arm, (2,) each, present sample
        (after :meth:`sync`)."""
        if self.participant is None:
            raise RuntimeError("the simulated world has no participant (participant: none)")
        self.sync()
        q1, q2, w1, w2 = self._state
        return np.array([q1, q2]), np.array([w1, w2])

    # ------------------------------------------------------------------ stages
    def enable_axis(self, axis: int) -> None:
        """Power the axis on; it holds its present position (zero velocity)."""
        self._check_axis(axis)
        if self._fault[axis] is not None:
            raise RuntimeError(f"axis {axis} is in fault: {self._fault[axis]}")
        rec = self._present()[2]
        x = rec[1 + axis]
        self._segment[axis] = (self.time, 0.0, x, 0.0, 0.0, 0.0, 0.0, 0.0, x, 0.0, 0.0)
        self._enabled[axis] = True
        self._servo_changed(axis)

    def disable_axis(self, axis: int) -> None:
        """Power the axis off: no motor force."""
        self._check_axis(axis)
        self._enabled[axis] = False
        self._servo_changed(axis)

    def set_setpoint(
        self,
        axis: int,
        position: float,
        velocity: float = 0.0,
        t: float | None = None,
        interpolation_s: float | None = None,
    ) -> None:
        """Position setpoint (m, apparatus frame) with velocity feed-forward (m/s), valid
        from time ``t`` (default: the present sample) and extrapolated linearly.

        The drive interpolates from its present reference to the setpoint over
        ``interpolation_s`` (CiA 402 0x60C2, the interpolation time period; on
        a real-time clock the control period, decision D32), or, when None,
        over the time since the previous setpoint (capped at
        :data:`MAX_INTERPOLATION_S`).
        """
        if axis != 0 and axis != 1:
            self._check_axis(axis)
        t0 = self._k * self.dt if t is None else float(t)
        p1, v1 = float(position), float(velocity)
        # the drive interpolates (quintic) from its present reference to the new
        # setpoint over one setpoint period, as CSP drives do: the reference stays
        # continuous in position, velocity and acceleration, so a stiff servo
        # sees no jumps
        seg = self._segment[axis]
        if interpolation_s is None:
            # min(max(t0 - seg[0], dt), MAX_INTERPOLATION_S) without the builtins' calls
            T = t0 - seg[0]
            if self.dt > T:
                T = self.dt
            if MAX_INTERPOLATION_S < T:
                T = MAX_INTERPOLATION_S
        else:
            T = max(float(interpolation_s), self.dt)
        x0, v0, a0 = self._reference_state(seg, t0)
        a1 = (v1 - seg[9]) / T  # the setpoints' own acceleration
        # quintic from (x0, v0, a0) to (p1, v1, a1): continuous acceleration too
        d = p1 - (x0 + v0 * T + 0.5 * a0 * T * T)
        dv = v1 - (v0 + a0 * T)
        da = a1 - a0
        T2 = T * T
        c3 = (20.0 * d - 8.0 * dv * T + da * T2) / (2.0 * T2 * T)
        c4 = (-30.0 * d + 14.0 * dv * T - 2.0 * da * T2) / (2.0 * T2 * T2)
        c5 = (12.0 * d - 6.0 * dv * T + da * T2) / (2.0 * T2 * T2 * T)
        self._segment[axis] = (t0, T, x0, v0, 0.5 * a0, c3, c4, c5, p1, v1, a1)
        self._servo_changed(axis)

    def axis_enabled(self, axis: int) -> bool:
        """Power stage of the axis on."""
        return self._enabled[axis]

    def stage_fault(self, axis: int) -> str | None:
        """The axis's fault, None when healthy."""
        return self._fault[axis]

    def inject_stage_fault(self, axis: int, reason: str = "injected drive fault") -> None:
        """Fault injection: the axis loses motor force and reports ``reason`` until cleared."""
        self._check_axis(axis)
        self.sync()
        self._fault[axis] = str(reason)
        self._enabled[axis] = False
        self._servo_changed(axis)

    def clear_stage_fault(self, axis: int) -> None:
        """Clear the axis's fault (it stays disabled)."""
        self._check_axis(axis)
        self._fault[axis] = None
        self._servo_changed(axis)

    def set_external_force(self, force) -> None:
        """External force on the handle (above the sensor), N, apparatus frame."""
        f = np.asarray(force, dtype=float).reshape(2)
        self.sync()
        self._f_ext = [float(f[0]), float(f[1])]
        self._servo_changed(0)
        self._servo_changed(1)

    @property
    def external_force(self) -> np.ndarray:
        """The external force on the handle, N."""
        return np.array(self._f_ext)

    # ------------------------------------------------------------------ markers
    def markers(self, t: float | None = None) -> dict[str, np.ndarray]:
        """Marker positions (3,) by label, apparatus frame, m, at time ``t`` (default present).

        ``"hand"`` (the handle), and with an arm ``"shoulder"`` and ``"elbow"``;
        z is ``marker_height``. The present is taken after :meth:`sync`.
        """
        if t is None:
            self.sync()
        return self.markers_of(self.record_at(self.time if t is None else t))

    def markers_of(self, record: tuple[float, ...]) -> dict[str, np.ndarray]:
        """Marker positions (3,) by label of a physics sample (see :meth:`markers`).

        Pure: with :meth:`latest_record` it serves a thread that must not step
        the world (a motion-capture server).
        """
        r = record
        z = self.marker_height
        out = {"hand": np.array([r[1], r[2], z])}
        p = self.participant
        if p is not None:
            sh = self.shoulder
            q = inverse_kinematics(np.array([r[1], r[2]]) - sh, p.l1, p.l2)
            out["shoulder"] = np.array([sh[0], sh[1], z])
            out["elbow"] = np.array(
                [sh[0] + p.l1 * math.cos(q[0]), sh[1] + p.l1 * math.sin(q[0]), z]
            )
        return out

    def bodies(self, t: float | None = None) -> dict[str, RigidBodyPose]:
        """Rigid bodies: ``"handle"`` at the handle position, identity rotation."""
        if t is None:
            self.sync()
        r = self.record_at(self.time if t is None else t)
        return {"handle": RigidBodyPose(np.array([r[1], r[2], self.marker_height]), np.eye(3))}

    def truth(self) -> dict | None:
        """The participant's true parameters (:meth:`ArmParticipant.truth`), None without."""
        return None if self.participant is None else self.participant.truth()

    # ------------------------------------------------------------------ internals
    @staticmethod
    def _check_axis(axis: int) -> None:
        if axis not in (0, 1):
            raise ValueError(f"axis must be 0 or 1, got {axis}")

    def _inputs_changed(self) -> None:
        """All inputs may have changed (servo, external force, the participant's
        intention): the present sample is evaluated again."""
        self._servo_changed(0)
        self._servo_changed(1)
        self._present_arm = None

    def _servo_changed(self, axis: int) -> None:
        """Recompute the servo constants of ``axis`` (setpoint, enable, fault, external
        force); the present sample is evaluated again (its arm part stays valid)."""
        on = self._enabled[axis] and self._fault[axis] is None
        kd = self._kd[axis] if on else 0.0
        self._servo[axis] = (
            self._kp[axis] if on else 0.0,
            kd,
            self._f_ext[axis],
            self._fr[axis] + kd,
            self._segment[axis],
        )
        self._present_val = None

    @staticmethod
    def _reference(segment: tuple, t: float) -> tuple[float, float]:
        """Servo reference position and velocity at ``t`` (see :meth:`set_setpoint`)."""
        t0, T, p0, v0, h, c3, c4, c5, p1, v1, _ = segment
        s = t - t0
        if s < T:
            if s < 0.0:  # a setpoint given between physics samples starts at its time
                s = 0.0
            x = p0 + s * (v0 + s * (h + s * (c3 + s * (c4 + s * c5))))
            v = v0 + s * (2.0 * h + s * (3.0 * c3 + s * (4.0 * c4 + s * 5.0 * c5)))
            return x, v
        return p1 + v1 * (s - T), v1

    @staticmethod
    def _reference_state(segment: tuple, t: float) -> tuple[float, float, float]:
        """Servo reference position, velocity and acceleration at ``t`` (the position
        and velocity are :meth:`_reference`'s)."""
        t0, T, p0, v0, h, c3, c4, c5, p1, v1, a1 = segment
        s = t - t0
        if s < T:
            if s < 0.0:
                s = 0.0
            x = p0 + s * (v0 + s * (h + s * (c3 + s * (c4 + s * c5))))
            v = v0 + s * (2.0 * h + s * (3.0 * c3 + s * (4.0 * c4 + s * 5.0 * c5)))
            return x, v, 2.0 * h + s * (6.0 * c3 + s * (12.0 * c4 + s * 20.0 * c5))
        return p1 + v1 * (s - T), v1, a1

    def _servo_force(self, servo: tuple, t: float, x: float) -> float:
        """u = Kp (x_r - x) + Kd v_r + f_ext of one axis."""
        kp, kd, fe, _, segment = servo
        if kp == 0.0 and kd == 0.0:
            return fe
        xr, vr = self._reference(segment, t)
        return kp * (xr - x) + kd * vr + fe

    def _present(self) -> tuple:
        """Evaluation of the present sample: (accelerations..., record), cached until
        the inputs change or the world steps."""
        v = self._present_val
        if v is not None:
            return v
        k = self._k
        t = k * self.dt
        Mh1, Mh2 = self._Mh
        fe1, fe2 = self._f_ext
        if self.participant is not None:
            arm = self._present_arm
            if arm is None:  # independent of the servo inputs: once per sample
                q1, q2, w1, w2 = self._state
                p = self.participant
                p.prepare(k, q1, q2, w1, w2)
                tau1, tau2 = p.torque(q1, q2, w1, w2, False)
                arm = self._present_arm = self._arm_part(q1, q2, w1, w2, tau1, tau2)
            # the rest of _arm_eval, the same operations in the same order
            (x1, x2, v1, v2, jq1, jq2, mj1, mj2, J11, J12, J21, J22,
             M11, M12, M21, M22, det, b1, b2) = arm  # fmt: skip
            s1_, s2_ = self._servo
            D1, D2 = s1_[3], s2_[3]
            u1 = self._servo_force(s1_, t, x1)
            u2 = self._servo_force(s2_, t, x2)
            f1 = u1 - mj1 - D1 * v1
            f2 = u2 - mj2 - D2 * v2
            r1 = b1 + J11 * f1 + J21 * f2
            r2 = b2 + J12 * f1 + J22 * f2
            qdd1 = (M22 * r1 - M12 * r2) / det
            qdd2 = (M11 * r2 - M21 * r1) / det
            a1 = J11 * qdd1 + J12 * qdd2 + jq1
            a2 = J21 * qdd1 + J22 * qdd2 + jq2
            Ma1, Ma2 = self._Ma
            fh1 = Ma1 * a1 - u1 + D1 * v1  # force of the hand on the handle
            fh2 = Ma2 * a2 - u2 + D2 * v2
            v = (
                qdd1,
                qdd2,
                (t, x1, x2, v1, v2, a1, a2, fh1 + fe1 - Mh1 * a1, fh2 + fe2 - Mh2 * a2),
            )
        else:
            x1, x2, v1, v2 = self._state
            a1, a2 = self._free_eval(x1, x2, v1, v2, t)
            fh = 0.0  # no hand (kept as a term: the same rounding and signed zeros)
            v = (a1, a2, (t, x1, x2, v1, v2, a1, a2, fh + fe1 - Mh1 * a1, fh + fe2 - Mh2 * a2))
        self._present_val = v
        return v

    def _free_eval(self, x1, x2, v1, v2, t) -> tuple[float, float]:
        """Handle accelerations without an arm: M_a xdd = u - D xd."""
        s1_, s2_ = self._servo
        Ma1, Ma2 = self._Ma
        u1 = self._servo_force(s1_, t, x1)
        u2 = self._servo_force(s2_, t, x2)
        return (u1 - s1_[3] * v1) / Ma1, (u2 - s2_[3] * v2) / Ma2

    def _arm_eval(self, q1, q2, w1, w2, t, tau1, tau2) -> tuple:
        """Coupled arm + handle at one instant (scalar form of admittance_coupled_acceleration).

        Returns (qdd1, qdd2, x1, x2, v1, v2, a1, a2, u1, u2): joint accelerations,
        handle position, velocity and acceleration (apparatus frame), and the
        force u = Kp (x_r - x) + Kd v_r + f_ext driving the handle.
        """
        l1, l2 = self._l1, self._l2
        pi0, pi1, pi2 = self._pi
        s1_, s2_ = self._servo
        D1, D2 = s1_[3], s2_[3]
        Ma1, Ma2 = self._Ma
        q12, w12 = q1 + q2, w1 + w2
        s1, co1, s12, co12 = math.sin(q1), math.cos(q1), math.sin(q12), math.cos(q12)
        J11, J12 = -l1 * s1 - l2 * s12, -l2 * s12  # J, eq 23
        J21, J22 = l1 * co1 + l2 * co12, l2 * co12
        x1 = self._sh1 + l1 * co1 + l2 * co12
        x2 = self._sh2 + l1 * s1 + l2 * s12
        v1, v2 = J11 * w1 + J12 * w2, J21 * w1 + J22 * w2
        w1s, w12s = w1 * w1, w12 * w12
        jq1 = -l1 * co1 * w1s - l2 * co12 * w12s  # Jd qd
        jq2 = -l1 * s1 * w1s - l2 * s12 * w12s
        u1 = self._servo_force(s1_, t, x1)
        u2 = self._servo_force(s2_, t, x2)
        f1 = u1 - Ma1 * jq1 - D1 * v1
        f2 = u2 - Ma2 * jq2 - D2 * v2
        A11, A12, A21, A22 = Ma1 * J11, Ma1 * J12, Ma2 * J21, Ma2 * J22  # M_a J
        p2c = pi2 * math.cos(q2)
        M11 = pi0 + pi1 + 2.0 * p2c + J11 * A11 + J21 * A21  # M_q + J^T M_a J
        M12 = pi1 + p2c + J11 * A12 + J21 * A22
        M21 = pi1 + p2c + J12 * A11 + J22 * A21
        M22 = pi1 + J12 * A12 + J22 * A22
        h = pi2 * math.sin(q2)  # C qd = h [-w2 (w1 + w12), w1^2]
        r1 = tau1 + h * w2 * (w1 + w12) + J11 * f1 + J21 * f2
        r2 = tau2 - h * w1s + J12 * f1 + J22 * f2
        det = M11 * M22 - M12 * M21
        qdd1 = (M22 * r1 - M12 * r2) / det
        qdd2 = (M11 * r2 - M21 * r1) / det
        a1 = J11 * qdd1 + J12 * qdd2 + jq1
        a2 = J21 * qdd1 + J22 * qdd2 + jq2
        return qdd1, qdd2, x1, x2, v1, v2, a1, a2, u1, u2

    # The hot paths below are _arm_eval written out: the same floating-point
    # operations in the same order (common products shared where that is exact:
    # -l1 * s1 == -(l1 * s1)), so the results are bit for bit those of _arm_eval.

    def _arm_part(self, q1, q2, w1, w2, tau1, tau2) -> tuple:
        """The part of :meth:`_arm_eval` that does not depend on the servo inputs.

        Returns (x1, x2, v1, v2, jq1, jq2, Ma1 jq1, Ma2 jq2, J11, J12, J21, J22,
        M11, M12, M21, M22, det, b1, b2) with ``b`` the right-hand side without
        the handle force.
        """
        l1, l2, pi01, pi1, pi2, sh1, sh2, Ma1, Ma2 = self._arm_const
        q12, w12 = q1 + q2, w1 + w2
        ls1, lc1 = l1 * math.sin(q1), l1 * math.cos(q1)
        ls12, lc12 = l2 * math.sin(q12), l2 * math.cos(q12)
        J11, J12, J21 = -ls1 - ls12, -ls12, lc1 + lc12
        w1s, w12s = w1 * w1, w12 * w12
        jq1 = -lc1 * w1s - lc12 * w12s
        jq2 = -ls1 * w1s - ls12 * w12s
        A11, A12, A21, A22 = Ma1 * J11, Ma1 * J12, Ma2 * J21, Ma2 * lc12
        p2c = pi2 * math.cos(q2)
        pp = pi1 + p2c
        M11 = pi01 + 2.0 * p2c + J11 * A11 + J21 * A21
        M12 = pp + J11 * A12 + J21 * A22
        M21 = pp + J12 * A11 + lc12 * A21
        M22 = pi1 + J12 * A12 + lc12 * A22
        h = pi2 * math.sin(q2)
        return (
            sh1 + lc1 + lc12,
            sh2 + ls1 + ls12,
            J11 * w1 + J12 * w2,
            J21 * w1 + lc12 * w2,
            jq1,
            jq2,
            Ma1 * jq1,
            Ma2 * jq2,
            J11,
            J12,
            J21,
            lc12,
            M11,
            M12,
            M21,
            M22,
            M11 * M22 - M12 * M21,
            tau1 + h * w2 * (w1 + w12),
            tau2 - h * w1s,
        )

    def _step_arm(self) -> None:
        """One midpoint step of the arm (from the present sample with the inputs as they are)."""
        qdd1, qdd2, rec = self._present_val or self._present()
        k = self._k
        self._ring[k % self._ring_len] = rec
        servo = self._servo
        if self.substeps > 1 and (servo[0][0] != 0.0 or servo[1][0] != 0.0):  # _servo_on()
            self._substeps_arm(qdd1, qdd2, rec[0])
            self._k = k + 1
            self._present_val = self._present_arm = None
            return
        dt = self.dt
        h = 0.5 * dt
        q1, q2, w1, w2 = self._state
        hq1, hq2 = q1 + h * w1, q2 + h * w2
        hw1, hw2 = w1 + h * qdd1, w2 + h * qdd2
        tau1, tau2 = self.participant.torque(hq1, hq2, hw1, hw2, True)
        # _arm_eval at the midpoint, for the joint accelerations only
        l1, l2, pi01, pi1, pi2, sh1, sh2, Ma1, Ma2 = self._arm_const
        s1_, s2_ = self._servo
        D1, D2 = s1_[3], s2_[3]
        tm = rec[0] + h
        q12, w12 = hq1 + hq2, hw1 + hw2
        ls1, lc1 = l1 * math.sin(hq1), l1 * math.cos(hq1)
        ls12, lc12 = l2 * math.sin(q12), l2 * math.cos(q12)
        J11, J12, J21 = -ls1 - ls12, -ls12, lc1 + lc12
        w1s, w12s = hw1 * hw1, w12 * w12
        u1 = self._servo_force(s1_, tm, sh1 + lc1 + lc12)
        u2 = self._servo_force(s2_, tm, sh2 + ls1 + ls12)
        f1 = u1 - Ma1 * (-lc1 * w1s - lc12 * w12s) - D1 * (J11 * hw1 + J12 * hw2)
        f2 = u2 - Ma2 * (-ls1 * w1s - ls12 * w12s) - D2 * (J21 * hw1 + lc12 * hw2)
        A11, A12, A21, A22 = Ma1 * J11, Ma1 * J12, Ma2 * J21, Ma2 * lc12
        p2c = pi2 * math.cos(hq2)
        pp = pi1 + p2c
        M11 = pi01 + 2.0 * p2c + J11 * A11 + J21 * A21
        M12 = pp + J11 * A12 + J21 * A22
        M21 = pp + J12 * A11 + lc12 * A21
        M22 = pi1 + J12 * A12 + lc12 * A22
        hs = pi2 * math.sin(hq2)
        r1 = tau1 + hs * hw2 * (hw1 + w12) + J11 * f1 + J21 * f2
        r2 = tau2 - hs * w1s + J12 * f1 + lc12 * f2
        det = M11 * M22 - M12 * M21
        self._state = (
            q1 + dt * hw1,
            q2 + dt * hw2,
            w1 + dt * ((M22 * r1 - M12 * r2) / det),
            w2 + dt * ((M11 * r2 - M21 * r1) / det),
        )
        self._k = k + 1
        self._present_val = self._present_arm = None

    def _servo_on(self) -> bool:
        """A servo axis is on (its stiffness acts): the step needs substeps."""
        return self._servo[0][0] != 0.0 or self._servo[1][0] != 0.0

    @staticmethod
    def _plan_substeps(n: int, dt: float) -> tuple[float, float, tuple]:
        """The evaluations of one physics sample as ``n`` midpoint steps of ``dt / n``.

        Returns ``(hs, hh, evaluations)``: the substep and its half, and per
        evaluation of the joint accelerations after the sample's own
        ``(mid, s, lam)``: whether it is a substep's midpoint (else the start
        of substep ``s / hs``), the substep's start after the sample (s) and
        the participant's interpolation fraction
        (:meth:`ArmParticipant.torque_at`). The sample's own evaluation (the
        start of substep 0) is the present sample's.
        """
        hs = dt / n
        hh = 0.5 * hs
        scale = 2.0 / dt  # time after the sample -> lam
        evaluations = []
        for j in range(n):
            s = j * hs
            if j:
                evaluations.append((False, s, s * scale))
            evaluations.append((True, s, (s + hh) * scale))
        return hs, hh, tuple(evaluations)

    @staticmethod
    def _servo_terms(servo: tuple, times: list[float]) -> list[tuple[float, float]] | None:
        """``(x_r, Kd v_r)`` of one axis at each of ``times``, for
        ``u = Kp (x_r - x) + Kd v_r + f_ext``; None when the axis exerts no servo
        force (``u = f_ext``). :meth:`_reference` at each time, written out."""
        kp, kd, _, _, segment = servo
        if kp == 0.0 and kd == 0.0:
            return None
        t0, T, p0, v0, h, c3, c4, c5, p1, v1, _ = segment
        h2, c33, c44 = 2.0 * h, 3.0 * c3, 4.0 * c4  # the same products at every time
        out = []
        for t in times:
            s = t - t0
            if s < T:
                if s < 0.0:
                    s = 0.0
                x = p0 + s * (v0 + s * (h + s * (c3 + s * (c4 + s * c5))))
                v = v0 + s * (h2 + s * (c33 + s * (c44 + s * 5.0 * c5)))
            else:
                x, v = p1 + v1 * (s - T), v1
            out.append((x, kd * v))
        return out

    def _substeps_arm(self, qdd1: float, qdd2: float, t: float) -> None:
        """One physics sample of the arm as ``substeps`` midpoint steps (servo on).

        The first stage is the present sample's evaluation (``qdd``); the
        participant's inputs between the sample and its midpoint follow
        :meth:`ArmParticipant.torque_at`. Each evaluation is :meth:`_arm_eval`
        written out for the joint accelerations (the same operations in the
        same order, as in :meth:`_step_arm`); the servo references of the
        sample's evaluation times are computed first (they do not depend on
        the state).
        """
        hs, hh, evaluations = self._substep_plan
        l1, l2, pi01, pi1, pi2, sh1, sh2, Ma1, Ma2 = self._arm_const
        s1_, s2_ = self._servo
        kp1, _, fe1, D1, _ = s1_
        kp2, _, fe2, D2, _ = s2_
        times = [t + s + hh if mid else t + s for mid, s, _ in evaluations]
        ref1 = self._servo_terms(s1_, times)
        ref2 = self._servo_terms(s2_, times)
        torque_at = self.participant.torque_at
        sin, cos = math.sin, math.cos
        q1, q2, w1, w2 = self._state
        for i, (mid, _, lam) in enumerate(evaluations):
            if mid:  # the midpoint of the substep from (q, w)
                e1, e2 = q1 + hh * w1, q2 + hh * w2
                ew1, ew2 = w1 + hh * qdd1, w2 + hh * qdd2
            else:  # the start of the next substep
                e1, e2, ew1, ew2 = q1, q2, w1, w2
            tau1, tau2 = torque_at(e1, e2, ew1, ew2, lam)
            # _arm_eval at (e, ew), for the joint accelerations only
            q12, w12 = e1 + e2, ew1 + ew2
            ls1, lc1 = l1 * sin(e1), l1 * cos(e1)
            ls12, lc12 = l2 * sin(q12), l2 * cos(q12)
            J11, J12, J21 = -ls1 - ls12, -ls12, lc1 + lc12
            w1s, w12s = ew1 * ew1, w12 * w12
            if ref1 is None:
                u1 = fe1
            else:
                xr, kv = ref1[i]
                u1 = kp1 * (xr - (sh1 + lc1 + lc12)) + kv + fe1
            if ref2 is None:
                u2 = fe2
            else:
                xr, kv = ref2[i]
                u2 = kp2 * (xr - (sh2 + ls1 + ls12)) + kv + fe2
            f1 = u1 - Ma1 * (-lc1 * w1s - lc12 * w12s) - D1 * (J11 * ew1 + J12 * ew2)
            f2 = u2 - Ma2 * (-ls1 * w1s - ls12 * w12s) - D2 * (J21 * ew1 + lc12 * ew2)
            A11, A12, A21, A22 = Ma1 * J11, Ma1 * J12, Ma2 * J21, Ma2 * lc12
            p2c = pi2 * cos(e2)
            pp = pi1 + p2c
            M11 = pi01 + 2.0 * p2c + J11 * A11 + J21 * A21
            M12 = pp + J11 * A12 + J21 * A22
            M21 = pp + J12 * A11 + lc12 * A21
            M22 = pi1 + J12 * A12 + lc12 * A22
            hc = pi2 * sin(e2)
            r1 = tau1 + hc * ew2 * (ew1 + w12) + J11 * f1 + J21 * f2
            r2 = tau2 - hc * w1s + J12 * f1 + lc12 * f2
            det = M11 * M22 - M12 * M21
            a1 = (M22 * r1 - M12 * r2) / det
            a2 = (M11 * r2 - M21 * r1) / det
            if mid:  # the substep
                q1, q2 = q1 + hs * ew1, q2 + hs * ew2
                w1, w2 = w1 + hs * a1, w2 + hs * a2
            else:
                qdd1, qdd2 = a1, a2
        self._state = (q1, q2, w1, w2)

    def _step_free(self) -> None:
        a1, a2, rec = self._present()
        k = self._k
        self._ring[k % self._ring_len] = rec
        if self.substeps > 1 and self._servo_on():
            n = self.substeps
            hs = self.dt / n
            hh = 0.5 * hs
            t = rec[0]
            x1, x2, v1, v2 = self._state
            for j in range(n):
                s = j * hs
                if j:
                    a1, a2 = self._free_eval(x1, x2, v1, v2, t + s)
                hx1, hx2 = x1 + hh * v1, x2 + hh * v2
                hv1, hv2 = v1 + hh * a1, v2 + hh * a2
                m1, m2 = self._free_eval(hx1, hx2, hv1, hv2, t + s + hh)
                x1, x2, v1, v2 = x1 + hs * hv1, x2 + hs * hv2, v1 + hs * m1, v2 + hs * m2
            self._state = (x1, x2, v1, v2)
            self._k = k + 1
            self._present_val = None
            return
        dt = self.dt
        h = 0.5 * dt
        x1, x2, v1, v2 = self._state
        hx1, hx2 = x1 + h * v1, x2 + h * v2
        hv1, hv2 = v1 + h * a1, v2 + h * a2
        m1, m2 = self._free_eval(hx1, hx2, hv1, hv2, rec[0] + h)
        self._state = (x1 + dt * hv1, x2 + dt * hv2, v1 + dt * m1, v2 + dt * m2)
        self._k = k + 1
        self._present_val = None
