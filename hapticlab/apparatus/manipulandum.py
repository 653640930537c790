"""The 2-DoF manipulandum: two servo stages, the force sensor and the handle.

One call of :meth:`Manipulandum.step` is one control cycle: read the stages
and the sensor, let the safety supervisor check them, compute the stage
setpoints of the current mode, command them and record the sample. Modes:

- ``DISABLED``: power stages off;
- ``HOLD``: hold a fixed position;
- ``POSITION``: follow a position path sample by sample (moves to the start,
  the open-loop position perturbation of the static task);
- ``ADMITTANCE``: render eq 26 from the measured force plus the
  perturbation force (:class:`~hapticlab.apparatus.admittance.AdmittanceModel`);
- ``TRIPPED``: after a safety trip, hold where the handle was for
  ``safety.hold_s``, then disable (``STOPPED``). Recording goes on.

Everything is in the apparatus frame (the stages' axes), SI units. The force
sensor's x/y axes are taken to be the stages' axes. Devices know nothing of
this module; protocols drive it.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence

import numpy as np

from hapticlab.apparatus import control_cycle as cc
from hapticlab.apparatus.admittance import AdmittanceModel, BandSplitLead
from hapticlab.apparatus.capture import CapturesTrials, TrialCapture
from hapticlab.apparatus.config import ApparatusSection, SafetySection
from hapticlab.apparatus.safety import STORE_SIZE, TRIP_CODES, SafetySupervisor, SafetyTrip
from hapticlab.clock import Clock
from hapticlab.devices import DeviceError, ForceSensor, LifecycleState, ServoStage, fused_devices
from hapticlab.session.quantise import FORCE_STEP, TORQUE_STEP, VELOCITY_STEP
from hapticlab.session.recorder import Channel, SampleRecorder


class Mode(enum.IntEnum):
    """Control mode of the manipulandum (stored per sample as an int8)."""

    DISABLED = 0
    HOLD = 1
    POSITION = 2
    ADMITTANCE = 3
    TRIPPED = 4
    STOPPED = 5


RECORD_CHANNELS: tuple[Channel, ...] = (
    Channel("t", ()),
    Channel("x", (2,), np.float32),
    Channel("v", (2,), np.float32, step=VELOCITY_STEP),
    Channel("x_cmd", (2,), np.float32),
    Channel("v_cmd", (2,), np.float32, step=VELOCITY_STEP),
    Channel("wrench", (6,), np.float32, step=(FORCE_STEP,) * 3 + (TORQUE_STEP,) * 3),
    Channel("u_pert", (2,), np.float32),
    Channel("mode", (), np.int8),
    Channel("sensor_counter", (), np.int64),
)
"""What :meth:`Manipulandum.step` records every cycle: clock time (s, float64),
handle position (m) and velocity (m/s), stage setpoints, the sensor's wrench
(N, N m), the perturbation force (N), the mode and the sensor counter. The raw
stream is float32 (its resolution is far below that of the encoders and the
sensor noise, and float64 would double a long session's file); the trial records the
analysis reads are float64."""

_FIELDS: dict[str, slice] = {}
_at = 0
for _c in RECORD_CHANNELS:
    _FIELDS[_c.name] = slice(_at, _at + math.prod(_c.shape))
    _at += math.prod(_c.shape)
_T, _MODE, _COUNTER = _FIELDS["t"].start, _FIELDS["mode"].start, _FIELDS["sensor_counter"].start
_WIDTH = _at
del _at, _c
"""Where each channel of :data:`RECORD_CHANNELS` sits in the packed sample
(:meth:`hapticlab.session.recorder.SampleRecorder.write_packed`)."""
if (
    _FIELDS["t"].start,
    _FIELDS["x"].start,
    _FIELDS["v"].start,
    _FIELDS["x_cmd"].start,
    _FIELDS["v_cmd"].start,
    _FIELDS["wrench"].start,
    _FIELDS["u_pert"].start,
    _MODE,
    _COUNTER,
) != (
    cc.ROW_T,
    cc.ROW_X,
    cc.ROW_V,
    cc.ROW_X_CMD,
    cc.ROW_V_CMD,
    cc.ROW_WRENCH,
    cc.ROW_U_PERT,
    cc.ROW_MODE,
    cc.ROW_COUNTER,
):
    raise ImportError("RECORD_CHANNELS and the compiled cycle's row layout differ")

_NO_ROWS = np.zeros((0, 2))
"""The compiled cycle's perturbation when there is none."""
_NO_PATH = np.zeros((0, 4))
"""The compiled cycle's path when there is none."""

CAPTURE_CHANNELS = ("t", "x", "f_sensor", "u_pert")

BRAKE_DECELERATION = 1.0
"""Peak deceleration of the brake when admittance mode ends, m/s^2 (about)."""

STALL_FACTOR = 1.5
"""A cycle more than this many periods after the previous one is a stall."""

REJOIN_S = 0.1
"""After a stall in position mode, the time over which the setpoints rejoin the path, s."""

MAX_REJOIN_STALL_S = 0.5
"""Longer gaps are pauses between loop runs (the stages hold): no rejoin."""

RESTART_AFTER_STALL = True
"""After a stall the admittance restarts on the drives' extrapolated reference (False:
it goes on as if no time had passed, which the stiff servo turns into a force spike;
the counterfactual the tests compare with)."""


class Manipulandum(CapturesTrials):
    """The apparatus of paper section 2.4.1 behind one control-cycle method.

    Parameters
    ----------
    stages : (ServoStage, ServoStage)
        The x1 and x2 axes, both ACTIVE.
    force_sensor : ForceSensor
        ACTIVE.
    section : ApparatusSection
        Admittance, handle inertia and workspace.
    safety : SafetySection
        Limits of the supervisor.
    clock : Clock
    rate_hz : float
        Control-loop rate.
    recorder : SampleRecorder or None
        Receives every cycle's sample (:data:`RECORD_CHANNELS`).
    """

    def __init__(
        self,
        stages: Sequence[ServoStage],
        force_sensor: ForceSensor,
        section: ApparatusSection,
        safety: SafetySection,
        clock: Clock,
        rate_hz: float,
        recorder: SampleRecorder | None = None,
    ) -> None:
        if len(stages) != 2:
            raise ValueError("the manipulandum needs exactly two stages")
        self.stages = tuple(stages)
        self.force_sensor = force_sensor
        self.section = section
        self.safety = safety
        self.clock = clock
        self.rate_hz = float(rate_hz)
        self.period = 1.0 / self.rate_hz
        if recorder is not None and tuple(recorder.channels) != RECORD_CHANNELS:
            raise ValueError("the manipulandum's recorder must record RECORD_CHANNELS")
        self.recorder = recorder
        M_adm, D_adm, M_handle = section.matrices()
        self.M_adm, self.D_adm, self.M_handle = M_adm, D_adm, M_handle
        # the drives' setpoint delay is commanded ahead with the hold's half period
        self.setpoint_delay_s = max(float(stage.setpoint_delay_s) for stage in self.stages)
        self.admittance = AdmittanceModel(
            M_adm, D_adm, self.period, 0.5 * self.period + self.setpoint_delay_s
        )
        bands = section.lead_bands_hz
        if bands is not None and bands[0] >= 0.4 * self.rate_hz:
            raise ValueError(
                f"lead_bands_hz {bands[0]:g} Hz must be below 0.4 x the loop rate "
                f"{self.rate_hz:g} Hz"
            )
        # the loop's force sample is the sensor's own (delayed) sample unless the
        # sensor records its period mean beside the newest sample (D49)
        loop_force_delay = 0.0 if force_sensor.records_period_mean else force_sensor.group_delay_s
        self.lead_bands = (
            None if bands is None else BandSplitLead(self.admittance, bands, loop_force_delay)
        )
        """The band-split lead of the measured force (None: the plain lead)."""
        self._c = c = np.zeros(cc.C_SIZE)
        """The per-cycle state of :func:`~hapticlab.apparatus.control_cycle.control_cycle`
        (offsets ``C_...`` of :mod:`hapticlab.apparatus.control_cycle`)."""
        self.supervisor = SafetySupervisor(
            safety, section.workspace, c[cc.C_SAFETY : cc.C_SAFETY + STORE_SIZE]
        )
        c[cc.C_RATE], c[cc.C_PERIOD] = self.rate_hz, self.period
        c[cc.C_LEAD] = self.admittance.lead_s
        c[cc.C_RAMP] = self.setpoint_delay_s > 0.0
        c[cc.C_BANDS] = self.lead_bands is not None
        c[cc.C_REJOIN_S], c[cc.C_MAX_REJOIN] = REJOIN_S, MAX_REJOIN_STALL_S
        c[cc.C_RESTART] = RESTART_AFTER_STALL
        c[cc.C_TRIP_UNTIL] = math.inf
        c[cc.C_ONSET] = -1.0
        # the lead's matrices: with the perturbation's rate over a setpoint delay, else
        # the plain lead's (the third unused)
        self._lead = (
            self.admittance.ramp_matrices()
            if self.setpoint_delay_s > 0.0
            else (*self.admittance.lead_matrices(), self.admittance.B_d)
        )
        self._mats = cc.pack_matrices(self.admittance.A_d, self.admittance.B_d, *self._lead)
        """The matrices of the compiled cycle with the period's hold."""
        self._pert_rows = _NO_ROWS
        self.mode = Mode.DISABLED
        self.trip: SafetyTrip | None = None
        self.cycle = -1
        # measured state (apparatus frame) and commands, reused every cycle: views of
        # the recorded sample, one float64 row in the order of RECORD_CHANNELS
        self._sample = row = np.zeros(_WIDTH)
        self.x = row[_FIELDS["x"]]
        self.v = row[_FIELDS["v"]]
        self.f = c[cc.C_F : cc.C_F + 2]
        """The loop's force (N): the measured force of the handle on the sensor."""
        self.x_cmd = row[_FIELDS["x_cmd"]]
        self.v_cmd = row[_FIELDS["v_cmd"]]
        self._cmd = row[_FIELDS["x_cmd"].start : _FIELDS["v_cmd"].stop]
        """``[x_cmd, v_cmd]`` as one view (they are adjacent in the row)."""
        self.wrench = row[_FIELDS["wrench"]]
        """The recorded wrench: the newest sample, or the sensor's period mean."""
        self._f_recorded = self.wrench[:2]  # a view: the recorded force
        self._period_mean = force_sensor.period_mean if force_sensor.records_period_mean else None
        self._xv = row[_FIELDS["x"].start : _FIELDS["v"].stop]
        """``[x, v]`` as one view (adjacent in the row)."""
        self._fused = None if self._period_mean is not None else fused_devices(stages, force_sensor)
        """The devices read in one call and commanded in one call when their backends
        offer it (:class:`~hapticlab.devices.FusedDevices`: the simulated rig), else None."""
        self.u_pert = row[_FIELDS["u_pert"]]
        self.sensor_counter = -1
        self._saturated = False
        self._stamps = [0.0, 0.0]
        self._faults: list[str | None] = [None, None]
        self._hold = c[cc.C_HOLD : cc.C_HOLD + 2]
        self._path = _NO_PATH
        """The path's rows ``[x1, x2, xd1, xd2]`` (N, 4)."""
        self._path_x: np.ndarray | None = None
        self._path_v: np.ndarray | None = None
        self._capture = TrialCapture()
        self._t_prev: float | None = None
        self._dt = self.period
        self._stall = 0.0
        self._control(0.0, 0, False)  # numba compiles (or loads) the cycle now, not in cycle 0

    # ------------------------------------------------------------------ state
    @property
    def mode(self) -> Mode:
        """The control mode."""
        return self._mode

    @mode.setter
    def mode(self, mode: Mode) -> None:
        self._mode = mode
        self._mode_value = value = int(mode)
        self._c[cc.C_MODE] = value

    @property
    def perturbation_onset(self) -> int | None:
        """Cycle at which the last perturbation started (None before it fires)."""
        onset = self._c[cc.C_ONSET]
        return None if onset < 0 else int(onset)

    @property
    def _path_i(self) -> int:
        """Index of the path's row of the next cycle."""
        return int(self._c[cc.C_PATH_I])

    # ------------------------------------------------------------------ commands
    @property
    def stopped(self) -> bool:
        """True once a trip has disabled the stages (the safe stop is complete)."""
        return self.mode is Mode.STOPPED

    def tare(self) -> None:
        """Zero the force sensor (nobody touching the handle, stages at rest)."""
        self.force_sensor.tare()

    def enable(self) -> None:
        """Power both stages and hold the present position."""
        self._refuse_if_tripped("enable")
        for stage in self.stages:
            stage.enable()
        self._read()
        self._hold[:] = self.x
        self.x_cmd[:] = self.x
        self.v_cmd[:] = 0.0
        self.supervisor.reset(self.clock.now())
        self._t_prev = None
        self.mode = Mode.HOLD

    def disable(self) -> None:
        """Power both stages off (never refused)."""
        for stage in self.stages:
            if stage.state is not LifecycleState.FINALIZED:
                try:
                    stage.disable()
                except DeviceError:
                    pass  # a faulted stage is off already
        if self.mode not in (Mode.TRIPPED, Mode.STOPPED):
            self.mode = Mode.DISABLED
        elif self.mode is Mode.TRIPPED:
            self.mode = Mode.STOPPED

    def hold(self, position: np.ndarray | None = None) -> None:
        """Hold ``position`` (m; default: where the handle is)."""
        self._require_enabled("hold")
        self._hold[:] = self.x if position is None else position
        self.mode = Mode.HOLD

    def follow_path(self, x: np.ndarray, v: np.ndarray, *, speed_check_from: int = 0) -> None:
        """Follow the position path ``x`` (N, 2) m with velocities ``v`` (N, 2) m/s.

        One row per cycle from the next cycle on; the last row is held after.
        Rows from ``speed_check_from`` on must respect the position-mode speed limit.
        """
        self._require_enabled("follow a path")
        x = np.asarray(x, dtype=float)
        v = np.asarray(v, dtype=float)
        if x.ndim != 2 or x.shape[1] != 2 or v.shape != x.shape:
            raise ValueError("path x and v must both have shape (N, 2)")
        lo = np.array([w[0] for w in self.section.workspace])
        hi = np.array([w[1] for w in self.section.workspace])
        if np.any(x < lo) or np.any(x > hi):
            raise ValueError("the path leaves the workspace")
        w = v[speed_check_from:]
        if np.any(np.hypot(w[:, 0], w[:, 1]) > self.safety.speed_limit):
            raise ValueError(
                f"the path is faster than the speed limit {self.safety.speed_limit} m/s"
            )
        self._set_path(x, v)

    def _set_path(self, x: np.ndarray, v: np.ndarray) -> None:
        """Follow ``x``, ``v`` from the next cycle (no rejoin in progress), then hold."""
        path = np.empty((x.shape[0], 4))
        path[:, :2] = x
        path[:, 2:] = v
        self._path, self._path_x, self._path_v = path, path[:, :2], path[:, 2:]
        self._c[cc.C_PATH_I] = 0.0
        self._c[cc.C_REJOIN] = 0.0
        self._hold[:] = x[-1]
        self.mode = Mode.POSITION

    def move_to(self, target: np.ndarray, duration: float | None = None) -> float:
        """Minimum-jerk move to ``target`` (m) in position mode; returns its duration (s).

        Without ``duration`` the move peaks at 80 % of the position-mode speed
        limit (peak speed of a minimum-jerk move: 1.875 distance / duration).
        """
        target = np.asarray(target, dtype=float)
        if self.mode is Mode.POSITION:  # after the path in progress (e.g. a brake)
            rest_x = self._path_x[self._path_i :]
            rest_v = self._path_v[self._path_i :]
            start = rest_x[-1].copy()
        else:
            rest_x = rest_v = np.zeros((0, 2))
            start = self.x_cmd.copy() if self.mode is not Mode.DISABLED else self.x.copy()
        distance = float(np.hypot(*(target - start)))
        if duration is None:
            duration = max(0.2, 1.875 * distance / (0.8 * self.safety.speed_limit))
        n = max(1, int(math.ceil(duration * self.rate_hz)))
        s = np.arange(1, n + 1) / n
        shape = 10 * s**3 - 15 * s**4 + 6 * s**5
        dshape = (30 * s**2 - 60 * s**3 + 30 * s**4) / duration
        delta = target - start
        self.follow_path(
            np.concatenate([rest_x, start + shape[:, None] * delta]),
            np.concatenate([rest_v, dshape[:, None] * delta]),
            speed_check_from=rest_x.shape[0],  # a brake in progress only slows down
        )
        return (rest_x.shape[0] + n) / self.rate_hz

    def start_admittance(self) -> None:
        """Render eq 26 from the next cycle, starting at the measured position and velocity."""
        self._require_enabled("start admittance")
        self.admittance.reset(self.x, self.v)
        if self.lead_bands is not None:
            self.lead_bands.reset(self.f)
        self.mode = Mode.ADMITTANCE

    def stop_admittance(self) -> None:
        """Leave admittance mode: brake smoothly from the present velocity, then hold.

        Holding at once would stop a moving handle within a servo time constant,
        a force spike of the arm's mass times that deceleration (tens of N at
        0.05 m/s with a stiff servo). The brake is ``v(s) = v0 (1 - 3 s^2 + 2 s^3)``
        over ``T = max(0.1 s, 2 |v0| / 1 m/s^2)``, zero acceleration at both ends.
        """
        if self.mode is not Mode.ADMITTANCE:
            return
        if self.lead_bands is None:
            x0 = self.admittance.state[:2].copy()
            v0 = self.admittance.state[2:].copy()
        else:
            # the drives follow the band-split command, which differs from the state
            # by the lead: brake from the last setpoint
            x0 = self.x_cmd.copy()
            v0 = self.v_cmd.copy()
        speed = float(np.hypot(v0[0], v0[1]))
        T = max(0.1, 2.0 * speed / BRAKE_DECELERATION)
        n = max(1, int(math.ceil(T * self.rate_hz)))
        s = np.arange(1, n + 1) / n
        x = x0 + (T * (s - s**3 + 0.5 * s**4))[:, None] * v0
        v = (1.0 - 3.0 * s**2 + 2.0 * s**3)[:, None] * v0
        self._set_path(x, v)

    def arm_perturbation(self, force: np.ndarray, trigger: tuple[int, float] | None = None) -> None:
        """Add the force profile ``force`` (P, 2) N to u_pert, one row per cycle.

        ``trigger = (axis, threshold)`` fires it at the first cycle whose
        measured position on ``axis`` (0: x1, 1: x2) reaches ``threshold`` m
        (the dynamic task's onset at x2 = 0.40 m in the shoulder frame);
        None fires it at the next cycle. :attr:`perturbation_onset` is the cycle.
        """
        force = np.asarray(force, dtype=float)
        if force.ndim != 2 or force.shape[1] != 2:
            raise ValueError("the perturbation force must have shape (P, 2)")
        peak = float(np.max(np.hypot(force[:, 0], force[:, 1]), initial=0.0))
        if peak > self.safety.force_limit:
            raise ValueError(
                f"perturbation peak {peak:.1f} N above the force limit {self.safety.force_limit} N"
            )
        c = self._c
        self._pert_rows = np.ascontiguousarray(force)
        c[cc.C_PERT_ON], c[cc.C_PERT_I], c[cc.C_ONSET] = 1.0, -1.0, -1.0
        c[cc.C_TRIG_ON] = trigger is not None
        if trigger is not None:
            c[cc.C_TRIG_AXIS], c[cc.C_TRIG_X] = int(trigger[0]), float(trigger[1])

    def cancel_perturbation(self) -> None:
        """Drop an armed or running perturbation (u_pert is zero from the next cycle)."""
        self._c[cc.C_PERT_ON] = self._c[cc.C_TRIG_ON] = 0.0

    def raise_trip(self, code: str, message: str) -> None:
        """Trip the supervisor from outside the cycle's checks (e.g. motion capture lost).

        The safe stop is the same as for a limit: hold for ``hold_s``, then
        disable; recording goes on. A second trip before clearing is ignored.

        Parameters
        ----------
        code : str
            One of :data:`hapticlab.apparatus.safety.TRIP_CODES`.
        message : str
            Operator-facing explanation.
        """
        if code not in TRIP_CODES:
            raise ValueError(f"unknown trip code {code!r}; known: {', '.join(TRIP_CODES)}")
        self._trip_now(SafetyTrip(code, message, self.clock.now(), self.cycle))

    def emergency_stop(self, message: str = "stop requested by the operator") -> None:
        """Trip now (code ``operator``): hold, then disable."""
        self._trip_now(SafetyTrip("operator", message, self.clock.now(), self.cycle))

    # ------------------------------------------------------------------ the cycle
    def step(self, k: int, t: float) -> bool:
        """One control cycle at scheduled time ``t`` (s); always returns True.

        The loop goes on after a trip: the supervisor's hold and disable run
        in the following cycles and every sample is recorded. Between reading the
        devices and commanding them the cycle is compiled
        (:func:`~hapticlab.apparatus.control_cycle.control_cycle`).
        """
        self.cycle = k
        dt = t - self._t_prev if self._t_prev is not None else self.period
        # a stall (the loop woke more than half a period late, or a pause between
        # loop runs): the stages were not rendering the admittance meanwhile, they
        # followed their extrapolated reference; restart from there
        self._stall = dt - self.period if dt > STALL_FACTOR * self.period else 0.0
        self._dt = self.period if self._stall or dt <= 0.0 else dt
        self._t_prev = t
        self._read()
        check = self.trip is None
        if check and (self._faults[0] is not None or self._faults[1] is not None):
            self._check(t, k)  # a stage fault: the supervisor names it
            check = False
        code = self._control(t, k, check)
        if code < 0:  # a limit failed or a watchdog expired: the supervisor names it
            if code == cc.LIMIT_FAILED:
                self._check(t, k)
            else:
                self._trip_now(self.supervisor.stale_trip(-code - 1, t, k, self.sensor_counter))
            code = self._control(t, k, False)
        if code:
            code = self._flags(code, t)
        if not code & (cc.F_DISABLE | cc.F_NO_COMMAND):
            self._send(t)
        row = self._sample  # the compiled cycle wrote t, the mode and the counter
        if row[_MODE] != self._mode_value:  # a trip or a disable after it
            row[_MODE] = self._mode_value
        self._record(t)
        return True

    def _control(self, t: float, k: int, check: bool) -> int:
        """:func:`~hapticlab.apparatus.control_cycle.control_cycle` of this cycle."""
        adm = self.admittance
        A_d, B_d = adm.hold_matrices(self._dt)
        mats = self._mats if A_d is adm.A_d else cc.pack_matrices(A_d, B_d, *self._lead)
        s1, s2 = self._stamps
        return cc.control_cycle(
            self._c,
            t,
            k,
            check,
            self._stall,
            self.sensor_counter,
            self._saturated,
            s1,
            s2,
            self._sample,
            mats,
            self._path,
            self._pert_rows,
            adm.state,
        )

    def _check(self, t: float, k: int) -> None:
        """The supervisor's full check of this cycle (:meth:`SafetySupervisor.check`)."""
        trip = self.supervisor.check(
            t,
            k,
            self.x,
            self.v,
            self.f,
            self.mode is Mode.ADMITTANCE,
            self.sensor_counter,
            self._saturated,
            (self._stamps[0], self._stamps[1]),
            (self._faults[0], self._faults[1]),
        )
        if trip is not None:
            self._trip_now(trip)

    def _flags(self, code: int, t: float) -> int:
        """Act on the compiled cycle's flags (``F_...``); returns them, with
        ``F_WORKSPACE`` added when the band-split command leaves the workspace."""
        if code & cc.F_MODE_HOLD:
            self.mode = Mode.HOLD  # the path ended
        bands = self.lead_bands
        if code & cc.F_RESTARTED and bands is not None:
            bands.reset(self.f)
        if code & cc.F_BANDS:
            # the measured force's part of the lead through its bands; the
            # perturbation and the state keep the plain lead (BandSplitLead)
            self._cmd[:] = self._cmd + bands.step(self.f)
            if not self.supervisor.inside(self._cmd[0], self._cmd[1]):
                code |= cc.F_WORKSPACE
        if code & cc.F_WORKSPACE:
            # the admittance would take the handle out: trip before commanding it
            x1, x2 = self._cmd[0], self._cmd[1]
            self._trip_now(
                SafetyTrip(
                    "workspace",
                    f"admittance reference [{x1:+.4f}, {x2:+.4f}] m leaves the workspace",
                    t,
                    self.cycle,
                )
            )
            self.x_cmd[:] = self._hold
            self.v_cmd[:] = 0.0
        if code & cc.F_DISABLE:
            self.disable()
        return code

    # ------------------------------------------------------------------ internals
    def _require_enabled(self, action: str) -> None:
        self._refuse_if_tripped(action)
        if self.mode is Mode.DISABLED:
            raise RuntimeError(f"cannot {action}: the stages are disabled (call enable())")

    def _refuse_if_tripped(self, action: str) -> None:
        if self.trip is not None:
            raise RuntimeError(
                f"cannot {action}: safety trip ({self.trip.code}: {self.trip.message}); "
                "clear_trip() after fixing the cause"
            )

    def clear_trip(self) -> None:
        """Forget a completed trip (after the cause is fixed); the stages stay disabled."""
        if self.mode is Mode.TRIPPED:
            raise RuntimeError("the safe stop is still in progress")
        self.trip = None
        self.mode = Mode.DISABLED

    def _read(self) -> None:
        fused = self._fused
        if fused is not None and self._faults[0] is None and self._faults[1] is None:
            got = fused.read(self._xv, self.wrench)
            if got is not None:  # the same values as the reads below
                self.sensor_counter, self._saturated, stamp = got
                self._stamps[0] = self._stamps[1] = stamp
                self.f[:] = self.wrench[:2]
                return
        for axis, stage in enumerate(self.stages):
            if self._faults[axis] is not None:
                continue  # a faulted stage is not read again until reset
            try:
                fb = stage.read()
            except DeviceError as exc:
                self._faults[axis] = str(exc)
                continue
            self.x[axis] = fb.position
            self.v[axis] = fb.velocity
            # Python floats, ints and bools: the compiled cycle's argument types
            self._stamps[axis] = float(fb.timestamp)
            if fb.fault is not None:
                self._faults[axis] = fb.fault
        try:
            w = self.force_sensor.read()
        except DeviceError as exc:
            self._saturated = False
            if self.trip is None:
                self._trip_now(
                    SafetyTrip("device_fault", f"force sensor: {exc}", self.clock.now(), self.cycle)
                )
            return
        wrench = w.wrench
        # the newest sample drives the loop; a sensor that also averages its
        # period gives the recorded wrench (the loop cannot take a delayed sample)
        self.wrench[:] = wrench if self._period_mean is None else self._period_mean()
        self.f[:] = wrench[:2]
        self.sensor_counter = int(w.counter)
        self._saturated = bool(w.saturated)

    def _trip_now(self, trip: SafetyTrip) -> None:
        if self.trip is not None:
            return
        self.trip = trip
        c = self._c
        c[cc.C_PERT_ON] = c[cc.C_TRIG_ON] = 0.0
        self._hold[:] = self.x
        c[cc.C_TRIP_UNTIL] = trip.time + self.safety.hold_s
        self.mode = Mode.TRIPPED

    def _send(self, t: float) -> None:
        """Command the stages with this cycle's setpoints (x_cmd, v_cmd)."""
        # the setpoints as Python floats (ndarray.tolist: one call for all four)
        x1, x2, v1, v2 = c = self._cmd.tolist()
        fused = self._fused
        if (
            fused is not None
            and self._faults[0] is None
            and self._faults[1] is None
            and fused.command(x1, v1, x2, v2)
        ):
            return
        for axis, stage in enumerate(self.stages):
            if self._faults[axis] is not None:
                continue
            try:
                stage.command_position(c[axis], c[2 + axis])
            except DeviceError as exc:
                self._faults[axis] = str(exc)
                if self.trip is None:
                    self._trip_now(
                        SafetyTrip("device_fault", f"stage x{axis + 1}: {exc}", t, self.cycle)
                    )

    def _record(self, t: float) -> None:
        if self.recorder is not None:
            # x, v, x_cmd, v_cmd, wrench and u_pert are views of the row; step wrote t,
            # the mode and the counter
            self.recorder.write_packed(self._sample)
        self._capture.append(t, self.x, self._f_recorded, self.u_pert)


def manipulandum_from_rig(rig, recorder: SampleRecorder | None = None) -> Manipulandum:
    """The manipulandum of a loaded :class:`hapticlab.rig.Rig` (its devices brought up)."""
    spec = rig.spec
    return Manipulandum(
        rig.stages,
        rig.force_sensor,
        spec.apparatus,
        spec.safety,
        rig.clock,
        spec.rate_hz,
        recorder,
    )
