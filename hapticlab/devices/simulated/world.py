"""The simulated world behind the simulated backends: apparatus physics and participant.

One :class:`SimulatedWorld` per rig (``rig.world``, ``BackendContext.world``),
shared by the simulated stage, force sensor and motion-capture backends. It is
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
(:func:`hapticlab.model.coupling.coupled_acceleration` with
``M_a = diag(m_tot)``, ``D = diag(b + Kd enabled)``,
``u = Kp (x_r - x) + Kd v_r + f_ext``). The sensor measures the force of the
handle on it: ``f_sensor = f_hand + f_ext - M_handle xdd`` with
``f_hand = -u_ext`` the hand's force on the handle.

The per-sample physics is :mod:`hapticlab.model.kernel` (compiled): the
world's state, constants, servo and setpoints live in one float64 buffer and
its samples in a ring array, so stepping the linear arm or the free handle by
any number of samples, with the present sample's evaluation, is one kernel
call; the neuromechanical arm, whose muscle torques are Python, calls the
compiled evaluation per stage.
"""

from __future__ import annotations

import math
import threading
from typing import Literal, NamedTuple

import numpy as np
from pydantic import BaseModel, ConfigDict, model_validator

from hapticlab.apparatus.config import ApparatusSection
from hapticlab.clock import Clock
from hapticlab.config.types import Position, Seed, integer, real
from hapticlab.devices.readings import RigidBodyPose
from hapticlab.devices.simulated.participant import ArmParticipant
from hapticlab.model import kernel
from hapticlab.model.kinematics import inverse_kinematics
from hapticlab.model.setpoint import hold_segment

Pair = tuple[float, float]
_StageMass = real(gt=0.0, le=100.0)
_Friction = real(ge=0.0, le=1000.0)

BUFFER_S = 0.5
"""Length of the ring buffer of physics samples, s (readings may lag up to this)."""


IDENTITY = np.eye(3)
"""The rotation of the handle's pose (read-only, shared)."""
IDENTITY.flags.writeable = False

MAX_INTERPOLATION_S = 0.01
"""Longest interpolation between two setpoints (a slower sender is extrapolated after)."""

MAX_SERVO_STEP = 0.08
"""Largest servo phase ``omega h`` per midpoint step, rad (automatic substeps).

The explicit midpoint rule renders a stiff servo with a relative force error
of about ``(omega h)^2 / 7``: the sampled acceleration and sensor force (the
ODE evaluated at the sample) then disagree with the acceleration of the
sampled positions by that fraction of the servo force, which biases every
inertia estimated from the recorded data (docs/simulated-devices.md). At
0.08 rad the disagreement is negligible against the sensor noise.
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

    Options = SimulationSection
    """The rig's ``simulation:`` section (registered as world ``simulated``)."""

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
        self._plan_on = self._plan_substeps(self.substeps, self.dt)
        self._plan_off = self._plan_substeps(1, self.dt)
        # the plans as the kernel takes them, (hs, hh, lam...), in the buffer
        on = np.array([*self._plan_on[:2], *self._plan_on[2]])
        off = np.array([*self._plan_off[:2], *self._plan_off[2]])
        self._buf = np.zeros(kernel.buffer_size(len(on), len(off)))
        """State, constants, servo, setpoints, the present evaluation and the substep
        plans (layout: :mod:`hapticlab.model.kernel`)."""
        kernel.store_plans(self._buf, on, off)
        self._present_buf = self._buf[kernel.PRESENT_AT : kernel.PRESENT_AT + kernel.PRESENT]
        self._Ma = (float(m_tot[0]), float(m_tot[1]))
        self._Mh = (float(M_h[0]), float(M_h[1]))
        self._kp = (float(self.Kp[0]), float(self.Kp[1]))
        self._kd = (float(self.Kd[0]), float(self.Kd[1]))
        self._fr = (float(self.friction[0]), float(self.friction[1]))
        self._enabled = [False, False]
        self._fault: list[str | None] = [None, None]
        self._f_ext = [0.0, 0.0]
        self.lock = threading.RLock()
        """Held by code that uses the world from another thread (the emulators behind
        a CAN bus or a TCP server, :mod:`hapticlab.devices.emulators`); the world
        itself is not thread-safe."""
        self._k = 0
        self._t_adv = -math.inf  # largest time advanced to
        # evaluation of the present sample (accelerations..., record), None when stale
        self._present_val: tuple | None = None
        # the participant's inputs of the present sample are prepared
        self._prepared = False
        self._ring_len = max(int(math.ceil(BUFFER_S * self.rate_hz)) + 1, 16)
        self._ring = np.zeros((self._ring_len, kernel.RECORD))
        """Physics samples: row ``k % len`` is sample ``k``'s record."""
        start = np.asarray(sim.start_position, dtype=float)
        if sim.participant == "none":
            self.participant: ArmParticipant | None = None
            self._state = (float(start[0]), float(start[1]), 0.0, 0.0)
            # the kernel's constants: only the handle's
            arm = (0.0, 0.0, self._sh1, self._sh2, 0.0, 0.0, 0.0, *self._Ma, *self._Mh)
        else:
            self.participant = ArmParticipant(
                sim.participant, self, noise=sim.participant_noise, seed=sim.seed
            )
            p = self.participant
            q0 = inverse_kinematics(start - self.shoulder, p.l1, p.l2)
            self._state = (float(q0[0]), float(q0[1]), 0.0, 0.0)
            arm = (
                p.l1,
                p.l2,
                self._sh1,
                self._sh2,
                *(float(v) for v in p.segments.pi),
                *self._Ma,
                *self._Mh,
            )
        self._buf[kernel.ARM : kernel.ARM + 11] = arm
        self._inputs_changed()
        self._load_kernel()

    def _load_kernel(self) -> None:
        """Load the compiled kernel's functions now, for the types this world passes.

        numba compiles a function on its first call (then loads it from its cache,
        still a fraction of a second). Done here, when the rig is loaded, that cost
        does not fall on the first physics step, which often runs inside an
        emulator's answer to a bus request with a deadline. The calls work on
        copies: nothing of the world changes.
        """
        buf, ring = self._buf.copy(), self._ring[:2].copy()
        present = buf[kernel.PRESENT_AT : kernel.PRESENT_AT + kernel.PRESENT]
        kernel.set_segment(buf, 0, 0.0, -1.0, 0.0, 0.0, self.dt, MAX_INTERPOLATION_S)
        kernel.set_segments(buf, 0, -1.0, 0.0, 0.0, 1, -1.0, 0.0, 0.0, 0.0, self.dt, 0.01)
        p = self.participant
        if p is None:
            kernel.free_handle_advance(buf, 0, 0, self.dt, ring)
        elif p.compiled:
            P, noise, mv, hist = p.kernel_arrays(0, 0)
            kernel.linear_arm_advance(buf, 0, 0, self.dt, P.copy(), noise, mv, hist.copy(), ring)
        else:
            kernel.arm_evaluate(buf, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
            kernel.arm_present(buf, 0.0, 0.0, 0.0, present)

    @property
    def _state(self) -> tuple[float, float, float, float]:
        """``(q1, q2, w1, w2)`` of the arm (``(x1, x2, v1, v2)`` of the free handle) at the
        present sample."""
        return tuple(self._buf[:4].tolist())

    @_state.setter
    def _state(self, state) -> None:
        self._buf[:4] = state

    def segment(self, axis: int) -> tuple[float, ...]:
        """The setpoint segment of ``axis`` (:mod:`hapticlab.model.setpoint`)."""
        o = kernel.SEG1 if axis == 0 else kernel.SEG2
        return tuple(self._buf[o : o + 11].tolist())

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
        return tuple(self._ring[(k - 1) % self._ring_len].tolist())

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
        p = self.participant
        if p is not None and not p.compiled:
            for _ in range(target - self._k):
                self._step_arm()
            return
        self._run_kernel(target)

    def _run_kernel(self, target: int) -> None:
        """Step to sample ``target`` (>= the present) and evaluate it, in one kernel call
        (the linear arm or the free handle)."""
        k, p, out = self._k, self.participant, self._present_buf
        if p is None:
            kernel.free_handle_advance(self._buf, k, target - k, self.dt, self._ring)
        else:
            P, noise, mv, hist = p.kernel_arrays(k, target)
            kernel.linear_arm_advance(
                self._buf, k, target - k, self.dt, P, noise, mv, hist, self._ring
            )
        self._k = target
        v = out.tolist()
        self._present_val = (v[0], v[1], tuple(v[2:]))
        self._prepared = False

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
        return tuple(self._ring[idx % self._ring_len].tolist())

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
        b = self._buf
        return b[0:2].copy(), b[2:4].copy()

    # ------------------------------------------------------------------ stages
    def enable_axis(self, axis: int) -> None:
        """Power the axis on; it holds its present position (zero velocity)."""
        self._check_axis(axis)
        if self._fault[axis] is not None:
            raise RuntimeError(f"axis {axis} is in fault: {self._fault[axis]}")
        rec = self._present()[2]
        o = kernel.SEG1 if axis == 0 else kernel.SEG2
        self._buf[o : o + 11] = hold_segment(self.time, rec[1 + axis])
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
        a real-time clock the control period, so a late cycle does not stretch
        it), or, when None,
        over the time since the previous setpoint (capped at
        :data:`MAX_INTERPOLATION_S`).
        """
        if axis != 0 and axis != 1:
            self._check_axis(axis)
        t0 = self._k * self.dt if t is None else float(t)
        # the drive interpolates (quintic) from its present reference to the new
        # setpoint over one setpoint period, as CSP drives do: the reference stays
        # continuous in position, velocity and acceleration, so a stiff servo
        # sees no jumps
        kernel.set_segment(
            self._buf,
            axis,
            t0,
            -1.0 if interpolation_s is None else float(interpolation_s),
            float(position),
            float(velocity),
            self.dt,
            MAX_INTERPOLATION_S,
        )
        self._present_val = None

    def set_setpoints(
        self,
        first: tuple[int, float, float, float | None],
        second: tuple[int, float, float, float | None],
        t: float,
    ) -> None:
        """Two setpoints valid from time ``t``, each ``(axis, position, velocity,
        interpolation_s)`` as :meth:`set_setpoint` takes them, in one kernel call (the
        first, then the second)."""
        a1, p1, v1, i1 = first
        a2, p2, v2, i2 = second
        if a1 not in (0, 1) or a2 not in (0, 1):
            self._check_axis(a1)
            self._check_axis(a2)
        kernel.set_segments(
            self._buf,
            a1,
            -1.0 if i1 is None else float(i1),
            float(p1),
            float(v1),
            a2,
            -1.0 if i2 is None else float(i2),
            float(p2),
            float(v2),
            float(t),
            self.dt,
            MAX_INTERPOLATION_S,
        )
        self._present_val = None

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
        return self.bodies_of(self.record_at(self.time if t is None else t))

    def bodies_of(self, record: tuple[float, ...]) -> dict[str, RigidBodyPose]:
        """Rigid bodies of a physics sample (see :meth:`bodies`); the rotation is one
        read-only identity matrix shared by every pose."""
        r = record
        return {"handle": RigidBodyPose(np.array([r[1], r[2], self.marker_height]), IDENTITY)}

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
        self._prepared = False

    def _servo_changed(self, axis: int) -> None:
        """Recompute the servo constants of ``axis`` (setpoint, enable, fault, external
        force); the present sample is evaluated again (the participant's prepared inputs
        stay valid)."""
        on = self._enabled[axis] and self._fault[axis] is None
        kd = self._kd[axis] if on else 0.0
        o = kernel.SERVO1 if axis == 0 else kernel.SERVO2
        self._buf[o : o + 4] = (
            self._kp[axis] if on else 0.0,
            kd,
            self._f_ext[axis],
            self._fr[axis] + kd,
        )
        self._present_val = None

    def _prepare(self) -> None:
        """The participant's inputs of the present sample (once per sample)."""
        if not self._prepared:
            self.participant.prepare(self._k, *self._state)
            self._prepared = True

    def _present(self) -> tuple:
        """Evaluation of the present sample: (accelerations..., record), cached until
        the inputs change or the world steps."""
        v = self._present_val
        if v is not None:
            return v
        p = self.participant
        if p is None or p.compiled:
            self._run_kernel(self._k)  # no step: the evaluation only
            return self._present_val
        self._prepare()
        tau1, tau2 = p.torque(*self._state, False)
        out = self._present_buf
        kernel.arm_present(self._buf, self._k * self.dt, tau1, tau2, out)
        v = out.tolist()
        v = self._present_val = (v[0], v[1], tuple(v[2:]))
        return v

    def _servo_on(self) -> bool:
        """A servo axis is on (its stiffness acts): the step needs substeps."""
        b = self._buf
        return b[kernel.SERVO1] != 0.0 or b[kernel.SERVO2] != 0.0

    def _step_arm(self) -> None:
        """One physics sample of an arm whose torque is Python (the neuromechanical arm)
        from the present sample with the inputs as they are: ``substeps`` midpoint
        steps while a servo axis is on, else one (the stages of
        :func:`hapticlab.model.kernel.linear_arm_step`)."""
        k = self._k
        t = k * self.dt
        hs, hh, _, lam_list = self._plan_on if self._servo_on() else self._plan_off
        p = self.participant
        self._prepare()
        qdd1, qdd2, rec = self._present()
        buf, evaluate, torque_at = self._buf, kernel.arm_evaluate, p.torque_at
        q1, q2, w1, w2 = self._state
        for j in range(len(lam_list) // 2 + 1):
            s = j * hs
            if j:
                tau1, tau2 = torque_at(q1, q2, w1, w2, lam_list[2 * j - 1])
                ev = evaluate(buf, q1, q2, w1, w2, t + s, tau1, tau2)
                qdd1, qdd2 = ev[0], ev[1]
            e1, e2 = q1 + hh * w1, q2 + hh * w2
            ew1, ew2 = w1 + hh * qdd1, w2 + hh * qdd2
            tau1, tau2 = torque_at(e1, e2, ew1, ew2, lam_list[2 * j])
            ev = evaluate(buf, e1, e2, ew1, ew2, t + s + hh, tau1, tau2)
            q1, q2 = q1 + hs * ew1, q2 + hs * ew2
            w1, w2 = w1 + hs * ev[0], w2 + hs * ev[1]
        self._state = (q1, q2, w1, w2)
        self._ring[k % self._ring_len] = rec
        self._k = k + 1
        self._present_val = None
        self._prepared = False

    @staticmethod
    def _plan_substeps(n: int, dt: float) -> tuple[float, float, np.ndarray, tuple]:
        """One physics sample as ``n`` midpoint steps of ``dt / n``.

        Returns ``(hs, hh, lams, lams as a tuple)``: the substep and its half,
        and the participant's interpolation fraction
        (:meth:`ArmParticipant.torque_at`, time after the sample in half
        samples) of each evaluation after the sample's own: substep 0's
        midpoint, substep 1's start, its midpoint, ... One step evaluates its
        midpoint with the inputs of half a sample later (``lam = 1``).
        """
        hs = dt / n
        hh = 0.5 * hs
        scale = 2.0 / dt  # time after the sample -> lam
        lams = []
        for j in range(n):
            s = j * hs
            if j:
                lams.append(s * scale)
            lams.append((s + hh) * scale)
        if n == 1:
            lams = [1.0]
        return hs, hh, np.array(lams), tuple(lams)
