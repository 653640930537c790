"""The simulated participant: a model arm holding the handle of the simulated world.

:class:`ArmParticipant` wraps one of the arm models of :mod:`hapticlab.sim`
(the linear arm or the six-muscle neuromechanical arm) and turns *intentions*
(follow the handle, hold a posture, reach to a goal) into the arm's inputs at
each physics sample: desired joint state, feedforward torque, delayed
voluntary feedback and neural noise (:class:`hapticlab.sim.linear_arm.ArmInputs`).
The world (:class:`hapticlab.devices.simulated.world.SimulatedWorld`) asks
for the internal torque ``tau_int`` at the sample and half a sample later
(explicit midpoint rule) and couples it to the apparatus.

Positions given to the intentions are in the apparatus frame (m); the arm
works in the shoulder frame (apparatus frame shifted by the shoulder
position). Times are the world's physics samples.
"""

from __future__ import annotations

import functools
import math
import zlib
from typing import TYPE_CHECKING

import numpy as np
from scipy import signal

from hapticlab.model import kernel
from hapticlab.model.kernel import linear_torque_at
from hapticlab.model.kinematics import forward_kinematics, inverse_kinematics
from hapticlab.sim.arm import ApparatusParameters
from hapticlab.sim.linear_arm import (
    ArmInputs,
    ArmState,
    DesiredMovement,
    LinearArm,
    LinearArmParameters,
    desired_movement,
    minimum_jerk,
)
from hapticlab.sim.neuromechanical import (
    NeuromechanicalArm,
    NeuromechanicalParameters,
    with_calibrated_coactivation,
)
from hapticlab.sim.noise import REFERENCE_RATE_HZ

if TYPE_CHECKING:
    from hapticlab.devices.simulated.world import SimulatedWorld

Pair = tuple[float, float]

PARTICIPANT_KINDS = ("linear", "neuromechanical")
"""Arm models a participant can be."""


@functools.lru_cache(maxsize=8)
def calibrated_neuromechanical_parameters(
    M_adm: Pair, D_adm: Pair, M_handle: Pair, sample_rate_hz: float
) -> NeuromechanicalParameters:
    """Default neuromechanical parameters with the co-activation calibrated for this apparatus.

    Cached per process (the calibration takes a fraction of a second). The
    result is shared: do not modify its arrays.
    """
    apparatus = ApparatusParameters(
        M_adm=np.diag(M_adm), D_adm=np.diag(D_adm), M_handle=np.diag(M_handle)
    )
    return with_calibrated_coactivation(
        NeuromechanicalParameters(), apparatus=apparatus, sample_rate_hz=sample_rate_hz
    )


class NoiseStream:
    """Continuous neural noise: white noise through the Butterworth low-pass of
    :func:`hapticlab.sim.noise.brownian_noise`, generated in chunks with the
    filter state carried across, so the stream has no seams.

    Row ``k`` is ``offset + scale * n[k]`` with ``n`` the filtered noise of
    ``channels`` independent channels at physics sample ``k``.

    Parameters
    ----------
    rng : numpy Generator
    channels : int
    sample_rate_hz : float
    alpha, cutoff_hz : float
        Gain and low-pass cut-off (order 5), as :func:`brownian_noise`.
    scale, offset : float
        Affine map of the noise (N m per unit for the linear arm's torque;
        ``1 + c_N n`` for the muscles' noise factors).
    enabled : bool
        False: every row is ``offset``.
    chunk_s : float
        Length of the chunks generated at once, s.
    """

    def __init__(
        self,
        rng: np.random.Generator,
        channels: int,
        sample_rate_hz: float,
        alpha: float,
        cutoff_hz: float,
        scale: float,
        offset: float,
        enabled: bool = True,
        chunk_s: float = 1.0,
        order: int = 5,
    ) -> None:
        self.channels = channels
        self.enabled = enabled
        self._rng = rng
        self._scale = float(scale)
        self._offset = float(offset)
        self._white_gain = float(alpha) * math.sqrt(sample_rate_hz / REFERENCE_RATE_HZ)
        self._sos = signal.butter(
            order, cutoff_hz, btype="lowpass", fs=sample_rate_hz, output="sos"
        )
        self._zi = np.zeros((self._sos.shape[0], channels, 2))
        self._chunk = max(int(round(chunk_s * sample_rate_hz)), 2)
        self._base = 0
        self._rows = np.full((0 if enabled else 2, channels), self._offset)

    def _extend(self, i: int) -> None:
        white = self._rng.standard_normal((self.channels, self._chunk))
        y, self._zi = signal.sosfilt(self._sos, self._white_gain * white, axis=-1, zi=self._zi)
        new = self._offset + self._scale * y.T
        self._rows = np.concatenate([self._rows[i:], new])
        self._base += i

    def _index(self, k: int) -> int:
        if not self.enabled:
            return 0
        i = k - self._base
        if i < 0:
            raise ValueError(f"noise sample {k} was already dropped (samples go forward)")
        if i + 1 >= self._rows.shape[0]:
            self._extend(i)
            i = 0
        return i

    def rows(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Row ``k`` and the mean of rows ``k`` and ``k + 1`` (half a sample later), (1, C)."""
        i = self._index(k)
        now = self._rows[i : i + 1]
        return now, 0.5 * (now + self._rows[i + 1 : i + 2])

    def cover(self, first: int, last: int) -> tuple[np.ndarray, int]:
        """The rows and the sample of row 0, extended so that rows ``first`` to
        ``last + 1`` are there (the rows before ``first`` may be dropped)."""
        if self.enabled:
            while last + 1 - self._base >= self._rows.shape[0]:
                i = first - self._base
                if i < 0:
                    raise ValueError(
                        f"noise sample {first} was already dropped (samples go forward)"
                    )
                self._extend(i)
        return self._rows, self._base


class ArmParticipant:
    """A simulated participant: an arm model and its current intention.

    Built by :class:`~hapticlab.devices.simulated.world.SimulatedWorld`
    (``world.participant``). The linear arm is
    ``LinearArm(LinearArmParameters(), apparatus_params, dt)``; the
    neuromechanical arm is ``NeuromechanicalParameters()`` with the
    co-activation calibrated for this apparatus
    (:func:`calibrated_neuromechanical_parameters`). ``apparatus_params``
    carries the rendered admittance (M_adm, D_adm, M_handle of the rig's
    ``apparatus`` section), so a reach's feedforward includes its load.

    Intentions (times are the world's present physics sample):

    - :meth:`follow` -- compliant: the desired state is the actual state, no
      feedforward, no voluntary feedback; only the neural noise acts. The
      intention at t = 0 and while the stages move the handle.
    - :meth:`hold` -- hold a posture (do-not-intervene paradigm): intrinsic
      impedance about it, no feedforward, no voluntary feedback.
    - :meth:`reach` -- minimum-jerk reach from the hand's present position
      with the admittance-mode feedforward and the delayed voluntary
      feedback; afterwards the desired stays at the goal, feedback on.

    Parameters
    ----------
    kind : "linear" or "neuromechanical"
    world : SimulatedWorld
    noise : bool
        False: no neural noise (torque 0, muscle noise factors 1).
    seed : int
        Seed of the noise stream (``default_rng([seed, crc32(b"participant")])``).
    """

    def __init__(self, kind: str, world: SimulatedWorld, noise: bool = True, seed: int = 0) -> None:
        if kind not in PARTICIPANT_KINDS:
            raise ValueError(f"unknown participant {kind!r}; known: {', '.join(PARTICIPANT_KINDS)}")
        self.kind = kind
        self._world = world
        sim, app = world.simulation, world.apparatus
        fs = float(sim.physics_rate_hz)
        self.dt = 1.0 / fs
        self.shoulder = np.array(sim.shoulder, dtype=float)
        self.apparatus_params = ApparatusParameters(
            M_adm=np.diag(app.M_adm),
            D_adm=np.diag(app.D_adm),
            M_handle=np.diag(app.M_handle),
            shoulder=self.shoulder.copy(),
        )
        rng = np.random.default_rng([int(seed), zlib.crc32(b"participant")])
        if kind == "linear":
            self.arm: LinearArm = LinearArm(LinearArmParameters(), self.apparatus_params, self.dt)
            p = self.arm.params
            self._noise = NoiseStream(
                rng, 2, fs, p.noise_alpha, p.noise_cutoff_hz, p.noise_torque, 0.0, noise
            )
        else:
            params = calibrated_neuromechanical_parameters(
                tuple(app.M_adm), tuple(app.D_adm), tuple(app.M_handle), fs
            )
            self.arm = params.build(self.apparatus_params, fs)
            self._noise = NoiseStream(
                rng,
                6,
                fs,
                params.noise_alpha,
                params.noise_cutoff_hz,
                params.noise_scale,
                1.0,
                noise,
            )
        self.segments = self.arm.params.arm
        self.l1, self.l2 = float(self.segments.l1), float(self.segments.l2)
        self.delay_samples = int(self.arm.delay_samples)
        self._zero = np.zeros((1, 2))
        self._hist_len = self.delay_samples + 2
        # reach errors (e1, e2, ed1, ed2) of the last samples, a ring indexed by j % L
        # (one array: the compiled kernel writes to it too)
        self._hist = np.zeros((self._hist_len, 4))
        self.compiled = kind == "linear"
        """The arm's torque is the impedance law of the compiled kernel
        (:func:`hapticlab.model.kernel.linear_torque_at`); the world steps it with
        :func:`hapticlab.model.kernel.linear_arm_advance` and :meth:`kernel_arrays`."""
        if self.compiled:
            p = self.arm.params
            P = self._P = np.zeros(kernel.P_SIZE)
            P[kernel.P_DELAY] = self.delay_samples
            P[kernel.P_HIST] = self._hist_len
            P[kernel.P_NOISE_ON] = 1.0 if self._noise.enabled else 0.0
            for at, M in ((kernel.P_K, p.K_q), (kernel.P_D, p.D_q)):
                P[at : at + 4] = np.asarray(M, dtype=float).ravel()
            for at, M in ((kernel.P_KV, p.K_v), (kernel.P_DV, p.D_v)):
                P[at : at + 4] = np.asarray(M, dtype=float).ravel()
            self._mv_a = np.zeros((1, 12))
            self._inputs = np.zeros(20)
            self.kernel_inputs: tuple = tuple(
                self._inputs[a:b] for a, b in ((0, 6), (6, 12), (12, 16), (16, 20))
            )
            """``(now, mid, K, D)`` of the sample :meth:`prepare` formed (views of one
            array; see :mod:`hapticlab.model.kernel`)."""
        self._mode = "follow"
        self._q_hold = self._zero
        self._movement: DesiredMovement | None = None
        self._k0 = 0
        self._n_mv = 0
        self._duration = 0.0
        self._goal = np.zeros(2)
        self._prepared = -1
        self._cache_zero_feedforward()

    # ------------------------------------------------------------------ intentions
    @property
    def mode(self) -> str:
        """The present intention: ``"follow"``, ``"hold"`` or ``"reach"``."""
        return self._mode

    def follow(self) -> None:
        """Be compliant: desired = actual state, no feedforward or voluntary feedback."""
        self._world.sync()
        self._mode = "follow"
        self._movement = None
        self._cache_zero_feedforward()
        if self.compiled:
            self._P[kernel.P_MODE] = kernel.FOLLOW
        self._world._inputs_changed()

    def hold(self, posture) -> None:
        """Hold ``posture`` (apparatus frame, m): intrinsic impedance only, no feedforward."""
        self._world.sync()
        x = np.asarray(posture, dtype=float) - self.shoulder
        self._q_hold = inverse_kinematics(x, self.l1, self.l2).reshape(1, 2)
        self._mode = "hold"
        self._movement = None
        self._cache_zero_feedforward()
        if self.compiled:
            self._P[kernel.P_HOLD : kernel.P_HOLD + 2] = self._q_hold[0]
            self._P[kernel.P_MODE] = kernel.HOLD
        self._world._inputs_changed()

    def reach(self, goal, duration: float) -> None:
        """Reach from the hand's present position to ``goal`` (apparatus frame, m) in
        ``duration`` s, starting at the world's present sample.

        Minimum-jerk path, admittance-mode feedforward
        (:func:`~hapticlab.sim.linear_arm.desired_movement` with
        ``admittance=True``), delayed voluntary feedback once ``delta_v`` of
        the reach has passed. After ``duration`` the desired holds the goal.
        """
        if not duration > 0:
            raise ValueError(f"reach duration must be > 0, got {duration}")
        w = self._world
        w.sync()
        q, _ = w.joint_state()
        start = forward_kinematics(q, self.l1, self.l2)
        goal_sh = np.asarray(goal, dtype=float) - self.shoulder
        inverse_kinematics(goal_sh, self.l1, self.l2)  # raises if out of reach
        fs = 1.0 / self.dt
        n = int(math.ceil(duration * fs - 1e-9)) + 1
        t = np.arange(n) * self.dt
        x, xd, xdd = minimum_jerk(start, goal_sh, duration, t)
        mv = desired_movement(x, xd, xdd, self.segments, self.apparatus_params, admittance=True)
        nxt = np.minimum(np.arange(n) + 1, n - 1)
        # the inputs half a sample later, formed as simulate_admittance does
        self._q_mid = 0.5 * (mv.q + mv.q[nxt])
        self._qd_mid = 0.5 * (mv.qd + mv.qd[nxt])
        self._tau_mid = 0.5 * (mv.tau_ff + mv.tau_ff[nxt])
        # the movement as the compiled kernel's rows (linear_inputs)
        self._mv_a = np.ascontiguousarray(
            np.hstack([mv.q, mv.qd, mv.tau_ff, self._q_mid, self._qd_mid, self._tau_mid]),
            dtype=float,
        )
        if isinstance(self.arm, NeuromechanicalArm):
            self.arm.cache_feedforward(mv)
        self._movement = mv
        self._n_mv = n
        self._k0 = w.step_index
        self._duration = float(duration)
        self._goal = np.asarray(goal, dtype=float).copy()
        self._mode = "reach"
        if self.compiled:
            self._P[kernel.P_K0] = self._k0
            self._P[kernel.P_N_MV] = n
            self._P[kernel.P_MODE] = kernel.REACH
        w._inputs_changed()

    @property
    def reaching(self) -> bool:
        """True while a reach's movement time has not yet elapsed."""
        return self._mode == "reach" and not self.reach_done

    @property
    def reach_done(self) -> bool:
        """True once the reach's movement time has elapsed (the desired is at the goal).

        Says nothing about where the hand is; False when not reaching.
        """
        if self._mode != "reach":
            return False
        self._world.sync()
        return self._world.step_index - self._k0 >= self._n_mv - 1

    @property
    def goal(self) -> np.ndarray | None:
        """Goal of the present reach (apparatus frame, m), None when not reaching."""
        return self._goal.copy() if self._mode == "reach" else None

    def truth(self) -> dict:
        """The arm's true parameters at the present sample.

        Returns ``pi`` (3,) kg m^2, ``l1``, ``l2`` m, ``shoulder`` (2,) m
        (apparatus frame), ``K_q`` (2, 2) N m/rad and ``D_q`` (2, 2) N m s/rad.
        Linear arm: its constant impedance. Neuromechanical arm: the muscles'
        joint impedance at the activation of the present physics sample
        (feedforward, delayed feedback and noise included).
        """
        self._world.sync()
        out = {
            "pi": np.asarray(self.segments.pi, dtype=float).copy(),
            "l1": self.l1,
            "l2": self.l2,
            "shoulder": self.shoulder.copy(),
        }
        if isinstance(self.arm, NeuromechanicalArm):
            self._world._present()  # the inputs of the present sample are prepared
            K, D = self.arm.impedance(self._activation())
            out["K_q"], out["D_q"] = K[0].copy(), D[0].copy()
        else:
            out["K_q"] = np.array(self.arm.params.K_q, dtype=float)
            out["D_q"] = np.array(self.arm.params.D_q, dtype=float)
        return out

    # ------------------------------------------------------------------ world interface
    def prepare(self, k: int, q1: float, q2: float, w1: float, w2: float) -> None:
        """Form the inputs of physics sample ``k`` (state ``q``, ``qd``) and half a sample
        later; records the reach error of sample ``k`` for the delayed feedback."""
        self._prepared = k
        mode = self._mode
        if self.compiled:  # the kernel's inputs (linear_inputs)
            P, noise, mv, hist = self.kernel_arrays(k, k)
            kernel.linear_inputs_of(k, q1, q2, w1, w2, P, noise, mv, hist, self._inputs)
            return
        n_now, n_mid = self._noise.rows(k)
        self._n_now, self._n_mid = n_now, n_mid
        if mode == "follow":
            self._now = self._mid = None
            return
        z = self._zero
        if mode == "hold":
            self._now = ArmInputs(self._q_hold, z, z, None, n_now, z)
            self._mid = ArmInputs(self._q_hold, z, z, None, n_mid, z)
            return
        mv = self._movement
        j = k - self._k0
        i = min(j, self._n_mv - 1)
        q_d, qd_d = mv.q[i : i + 1], mv.qd[i : i + 1]
        L = self._hist_len
        r = j % L
        hist = self._hist
        hist[r] = (
            float(q1 - q_d[0, 0]),
            float(q2 - q_d[0, 1]),
            float(w1 - qd_d[0, 0]),
            float(w2 - qd_d[0, 1]),
        )
        d = self.delay_samples
        early = late = None
        if j >= d:
            ea = hist[(j - d) % L]
            early = (np.array([ea[:2]]), np.array([ea[2:]]))
            if d >= 1:
                eb = hist[(j + 1 - d) % L]
                late = (
                    0.5 * (early[0] + np.array([eb[:2]])),
                    0.5 * (early[1] + np.array([eb[2:]])),
                )
        self._now = ArmInputs(q_d, qd_d, mv.tau_ff[i : i + 1], early, n_now, z)
        self._mid = ArmInputs(
            self._q_mid[i : i + 1],
            self._qd_mid[i : i + 1],
            self._tau_mid[i : i + 1],
            late,
            n_mid,
            z,
        )

    def kernel_arrays(
        self, first: int, last: int
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(P, noise, mv, hist)`` of the compiled kernel for physics samples ``first``
        to ``last`` (:func:`hapticlab.model.kernel.linear_inputs`): the parameter
        vector, the torque-noise rows covering them, the reach's rows and the ring
        of reach errors (the kernel writes to it)."""
        noise, base = self._noise.cover(first, last)
        P = self._P
        P[kernel.P_NOISE_BASE] = base
        return P, noise, self._mv_a, self._hist

    def torque(self, q1: float, q2: float, w1: float, w2: float, mid: bool) -> tuple[float, float]:
        """``tau_int`` (N m) for the state ``q``, ``qd`` with the prepared inputs of the
        sample (``mid=False``) or of half a sample later (``mid=True``)."""
        if self.compiled:
            return linear_torque_at(q1, q2, w1, w2, 1.0 if mid else 0.0, *self.kernel_inputs)
        q = np.array([[q1, q2]])
        qd = np.array([[w1, w2]])
        inputs = self._mid if mid else self._now
        if inputs is None:  # follow: the desired is the actual state
            z = self._zero
            inputs = ArmInputs(q, qd, z, None, self._n_mid if mid else self._n_now, z)
        tau = self.arm.internal_torque(ArmState(q, qd), inputs)
        return float(tau[0, 0]), float(tau[0, 1])

    def torque_at(
        self, q1: float, q2: float, w1: float, w2: float, lam: float
    ) -> tuple[float, float]:
        """``tau_int`` (N m) at a fraction ``lam`` of half a sample after the prepared
        sample: the torques with the inputs of the sample (``lam = 0``) and of its
        midpoint (``lam = 1``), interpolated linearly in time (extrapolated for
        ``lam > 1``), for the world's substeps.

        Parameters
        ----------
        q1, q2, w1, w2 : float
            Joint angles (rad) and velocities (rad/s).
        lam : float
            Time after the sample in units of half a sample.
        """
        if self.compiled:
            return linear_torque_at(q1, q2, w1, w2, lam, *self.kernel_inputs)
        if lam == 1.0:
            return self.torque(q1, q2, w1, w2, True)
        t01, t02 = self.torque(q1, q2, w1, w2, False)
        if lam == 0.0:
            return t01, t02
        t11, t12 = self.torque(q1, q2, w1, w2, True)
        return t01 + lam * (t11 - t01), t02 + lam * (t12 - t02)

    # ------------------------------------------------------------------ internals
    def _cache_zero_feedforward(self) -> None:
        if isinstance(self.arm, NeuromechanicalArm):
            z = np.zeros((1, 2))
            self.arm.cache_feedforward(DesiredMovement(q=z, qd=z, qdd=z, tau_ff=z, x=z))

    def _activation(self) -> np.ndarray:
        """Muscle activations a (1, 6) of the present sample (as internal_torque forms them)."""
        arm = self.arm
        inputs = self._now
        tau_ff = self._zero if inputs is None else inputs.tau_ff
        u = arm.feedforward(tau_ff)
        if inputs is not None and inputs.delayed_error is not None:
            e, ed = inputs.delayed_error
            r = float(arm.params.feedback_damping_ratio)
            fb = ((e + r * ed) @ (-arm.moment_arms.T)) * arm.feedback_stiffness
            u = np.maximum(u + fb, 0.0)
        return np.maximum(u * self._n_now, 0.0)
