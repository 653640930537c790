"""Simulated backends: a servo stage, a force/torque sensor and a motion-capture system.

All three read the rig's one :class:`~hapticlab.devices.simulated.world.SimulatedWorld`
(``context.world``, :func:`shared_world`), which every backend call
first advances to the clock's time. Each backend draws its noise from its own
generator ``default_rng([seed, crc32(device name)])``, so results do not
depend on the order in which devices are built or read. SI units; the sensor
frame and the motion-capture frame are the apparatus frame. See
``docs/simulated-devices.md``.
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Callable

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator
from scipy.special import ndtri

from hapticlab.clock import Clock, GridClock
from hapticlab.config.types import Latency, RateHz, int_choice, integer, real
from hapticlab.devices.readings import MocapFrame, RigidBodyPose, StageFeedback, WrenchSample
from hapticlab.devices.registry import BackendContext, grid_context
from hapticlab.devices.simulated.world import SimulatedWorld, SimulationSection

GRAVITY = 9.81
"""m/s^2."""


class _WorldKey:
    """``BackendContext.shared`` key of the world of a context built without a rig."""


MARKER_ROLES = ("shoulder", "elbow", "hand")
"""Markers the simulated world can show."""

NOISE_BLOCK = 4096
"""Rows of noise a backend draws from its generator at once (see :class:`NoiseRows`)."""

_tuple_new = tuple.__new__  # builds the readings' NamedTuples without the keyword handling


_Scale = real(gt=0.0, le=1e5)
"""A full-scale value, N or N m."""
_Bias = real(ge=-1e4, le=1e4)
"""A channel offset, N or N m."""


class _Options(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


def shared_world(context: BackendContext) -> SimulatedWorld:
    """The rig's simulated world: ``context.world``, which the rig builds.

    A context built by hand (tests, notebooks) has no world; its backends
    then share one created from the context on first use. The world's clock
    is the rig's :class:`~hapticlab.clock.GridClock`: on a real-time clock the
    world advances by whole control cycles, as a SYNC-locked drive samples on
    its SYNC and not on the scheduler's jitter.
    """
    if context.world is not None:
        return context.world
    return context.get_shared(_WorldKey, lambda: SimulatedWorld.from_context(grid_context(context)))


def time_source(clock: Clock) -> Callable[[], float]:
    """The function giving ``clock``'s time: its ``now``, or, for a
    :class:`~hapticlab.clock.GridClock` over a simulated clock (which passes the time
    through), that clock's own ``now`` (the same value, one call less per reading)."""
    if isinstance(clock, GridClock) and clock.simulated:
        return clock.clock.now
    return clock.now


def _rng(world: SimulatedWorld, device: str) -> np.random.Generator:
    return np.random.default_rng([int(world.simulation.seed), zlib.crc32(device.encode())])


TARE_SAMPLES = 400
"""Samples a simulated tare averages (0.1 s at 4 kHz)."""


class NoiseRows:
    """Rows of ``width`` standard normals from ``rng``, consumed in order.

    The rows are drawn ``block`` at a time (``rng.standard_normal((block, width))``),
    which gives the same numbers as drawing them one by one: the stream of a
    backend does not depend on how it is read.

    Parameters
    ----------
    rng : numpy Generator
    width : int
    scale : (width,) array, optional
        Rows are returned multiplied by ``scale`` (elementwise, as numpy would).
    as_list : bool
        Rows as lists of floats (else as (width,) array views). The block is
        kept as one flat list: a list per row would make the garbage collector
        run (up to tens of ms) whenever a block is drawn.
    block : int
    """

    def __init__(
        self,
        rng: np.random.Generator,
        width: int,
        scale: np.ndarray | None = None,
        as_list: bool = False,
        block: int = NOISE_BLOCK,
    ) -> None:
        self._rng = rng
        self._width = int(width)
        self._scale = scale
        self._as_list = as_list
        self._block = int(block)
        self._rows: list | np.ndarray = []
        self._pos = 0  # rows of the present block consumed
        self._len = 0

    def skip_to_last(self, count: int):
        """Consume ``count`` (>= 1) rows and return the last of them."""
        pos = self._pos + count
        while pos > self._len:
            pos -= self._len
            if pos > self._block:  # the whole next block is skipped
                self._rng.standard_normal((self._block, self._width))
                self._len = self._block
                continue
            rows = self._rng.standard_normal((self._block, self._width))
            if self._scale is not None:
                rows = self._scale * rows
            self._rows = rows.ravel().tolist() if self._as_list else rows
            self._len = self._block
        self._pos = pos
        if self._as_list:
            w = self._width
            return self._rows[(pos - 1) * w : pos * w]
        return self._rows[pos - 1]


class _SimulatedBackend:
    model = "simulated device"
    uses_world = True
    """It runs on the rig's simulated world (:class:`~hapticlab.devices.backends.WorldUser`)."""

    def __init__(self, context: BackendContext) -> None:
        self.context = context
        self.device = context.device
        self.world = shared_world(context)
        self.clock = self.world.clock  # the grid clock: see shared_world
        self._clock_now = time_source(self.clock)
        self.rng = _rng(self.world, self.device)

    def _now(self) -> float:
        t = self._clock_now()
        self.world.advance_to(t)
        return t

    def fused_cycle(self, stages: tuple, sensor) -> SimulatedFusedIO | None:
        """The :class:`SimulatedFusedIO` of two simulated stages and a simulated force
        sensor on this backend's world (:class:`~hapticlab.devices.backends.FusedCycle`),
        else None."""
        s1, s2 = stages
        if not (
            isinstance(s1, SimulatedStageBackend)
            and isinstance(s2, SimulatedStageBackend)
            and isinstance(sensor, SimulatedForceSensorBackend)
            and s1.world is self.world
            and s2.world is self.world
            and sensor.world is self.world
        ):
            return None
        return SimulatedFusedIO(s1, s2, sensor)

    def _identity(self, **extra: str) -> dict[str, str]:
        return {"vendor": "hapticlab", "model": self.model, "serial": self.device, **extra}

    def activate(self) -> None:
        self._now()

    def deactivate(self) -> None:
        self._now()

    def cleanup(self) -> None:
        pass

    def reset_fault(self) -> None:
        pass


# ---------------------------------------------------------------------- stage
class SimulatedStageBackend(_SimulatedBackend):
    """One axis of the simulated apparatus (position servo with velocity feed-forward).

    The reported position is the handle position along ``axis`` plus
    ``power_on_offset`` until :meth:`home`, quantised to the encoder
    resolution; setpoints are in the same (reported) coordinates.
    """

    model = "simulated servo stage"

    class Options(_Options):
        """Options of a simulated stage.

        Attributes
        ----------
        axis : 0 or 1
            Apparatus axis x1 or x2.
        encoder_resolution : float
            Position quantisation, m (0: none).
        velocity_resolution : float
            Velocity quantisation, m/s (0: none).
        latency_s : float
            Age of the reported position and velocity, s.
        home_position : float
            Position of the homing reference, m. Simulated homing needs no
            motion; the value is reported in the identity.
        power_on_offset : float
            Error of the reported position before homing, m.
        setpoint_delay_periods : int
            Control periods from :meth:`write_setpoint` to the drive applying the
            setpoint (0: at once; a CiA 402 drive: 1). The admittance leads by it.
        """

        axis: int_choice(0, 1)
        encoder_resolution: real(ge=0.0, le=1e-3) = 1e-6
        velocity_resolution: real(ge=0.0, le=1e-2) = 1e-7
        latency_s: Latency = 0.0
        home_position: real(ge=-2.0, le=2.0) = 0.0
        power_on_offset: real(ge=-2.0, le=2.0) = 0.0
        setpoint_delay_periods: integer(ge=0, le=8) = 0

    def __init__(self, options: Options, context: BackendContext) -> None:
        super().__init__(context)
        self.options = options
        self.axis = int(options.axis)
        self.setpoint_delay_s = int(options.setpoint_delay_periods) / float(context.rate_hz)
        """Time from :meth:`write_setpoint` until the setpoint acts, s (the admittance
        leads by it, :class:`~hapticlab.devices.backends.SetpointDelay`)."""
        self._queue: list[tuple[float, float, float]] = []  # (due, position, velocity)
        self.offset = float(options.power_on_offset)
        self.homed = False
        self._latency = float(options.latency_s)
        self._res_x = float(options.encoder_resolution)
        self._res_v = float(options.velocity_resolution)
        # on a real-time clock setpoints arrive with jitter: interpolate over the
        # control period, as a CSP drive does; on a simulated clock they are
        # exactly one period apart and the time between them is that period
        self._interpolation = None if self.clock.simulated else 1.0 / context.rate_hz

    def configure(self) -> dict[str, str]:
        self._now()
        return self._identity(axis=str(self.axis), home_position=str(self.options.home_position))

    def deactivate(self) -> None:
        self._now()
        self.world.disable_axis(self.axis)

    def reset_fault(self) -> None:
        self._now()
        self.world.clear_stage_fault(self.axis)

    def enable(self) -> None:
        self._now()
        self._queue.clear()
        self.world.enable_axis(self.axis)

    def disable(self) -> None:
        self._now()
        self._queue.clear()
        self.world.disable_axis(self.axis)

    def write_setpoint(self, position_m: float, velocity_m_s: float) -> None:
        t = self._clock_now()
        world = self.world
        world.advance_to(t)
        if self.setpoint_delay_s:
            self._apply_due(t)
            self._queue.append((t + self.setpoint_delay_s, float(position_m), velocity_m_s))
            return
        world.set_setpoint(
            self.axis, float(position_m) - self.offset, velocity_m_s, t, self._interpolation
        )

    def _apply_due(self, t: float) -> None:
        """Give the world the delayed setpoints due by ``t`` (each at its due time, or
        now if that has passed), as a drive applies a buffered target on its SYNC."""
        queue = self._queue
        while queue and queue[0][0] <= t + 1e-9:
            due, position, velocity = queue.pop(0)
            self.world.set_setpoint(
                self.axis, position - self.offset, velocity, min(due, t), self._interpolation
            )

    def read(self) -> StageFeedback:
        t = self._clock_now()
        world = self.world
        if self._queue:
            world.advance_to(t)
            self._apply_due(t)
        latency = self._latency
        if latency:
            world.advance_to(t)
            r = world.record_at(t - latency)
        else:
            r = world.record_at(t)  # advances to t
        axis = self.axis
        position, velocity = self.measured(r)
        return _tuple_new(
            StageFeedback, (position, velocity, world._enabled[axis], world._fault[axis], t)
        )

    def measured(self, r: tuple[float, ...]) -> tuple[float, float]:
        """The reported position and velocity (m, m/s) of the physics record ``r``: the
        power-on offset added, quantised to the resolutions (0: none), Python floats."""
        axis = self.axis
        position = r[1 + axis] + self.offset
        res = self._res_x
        if res > 0:
            position = round(position / res) * res
        velocity = r[3 + axis]
        res = self._res_v
        if res > 0:
            velocity = round(velocity / res) * res
        return position, velocity

    def home(self) -> None:
        """Clear the power-on offset; the stage is enabled holding its position."""
        self._now()
        self.offset = 0.0
        self.homed = True
        self.world.enable_axis(self.axis)


# ---------------------------------------------------------------------- force sensor
class SimulatedForceSensorBackend(_SimulatedBackend):
    """The 6-axis force/torque sensor under the handle.

    Raw sample of tick ``n`` (time ``n / rate_hz``): ``[fx, fy] = f_sensor``
    of the world, ``fz = 9.81 M_handle[0]`` (the handle's weight),
    ``mx = -h fy``, ``my = h fx``, ``mz = 0`` (h = grip height), plus the bias
    and white noise; channels at or beyond full scale are clipped and flag
    saturation. :meth:`tare` subtracts the raw reading at that moment. The
    timestamp is the tick's time (the end of the sample's period).

    With ``average`` (the default) ``f_sensor`` is the mean of the world's
    physics samples of the tick's period, ``n = physics_rate / rate_hz`` of
    them ending at the tick, as an oversampling ADC's decimation filter
    forms it: a point sample would alias the servo force's ripple at the
    control rate into the force (a damping-like error).
    The mean lags the tick by ``(n - 1) / 2`` physics periods; with the
    latency that is :attr:`group_delay_s`, which the session file stores and
    the analysis removes. With n = 1 (the sensor at the physics rate, the
    4 kHz rig) a sample is the physics sample at the tick.
    """

    model = "simulated 6-axis force/torque sensor"

    class Options(_Options):
        """Options of the simulated force/torque sensor.

        Attributes
        ----------
        rate_hz : float
            Sample rate, Hz.
        noise_force, noise_moment : float
            Standard deviation of the white noise, N and N m.
        latency_s : float
            Age of the newest sample, s: a read returns the newest tick at or
            before ``now - latency_s`` (so on the control grid the age is the
            latency rounded up to whole sample periods; ``group_delay_s`` says it).
        average : bool
            Each sample is the mean of the physics samples of its period
            (``rate_hz`` must then divide the physics rate); False: the
            physics sample at the tick.
        full_scale : 6 floats
            Full scale of fx, fy, fz (N), mx, my, mz (N m).
        bias : 6 floats
            Offset of the channels until tared, N and N m.
        grip_height : float
            Height of the grip point above the sensor origin, m.
        """

        rate_hz: RateHz = 4000.0
        noise_force: real(ge=0.0, le=100.0) = 0.05
        noise_moment: real(ge=0.0, le=10.0) = 0.005
        latency_s: Latency = 0.0
        average: bool = True
        full_scale: tuple[_Scale, _Scale, _Scale, _Scale, _Scale, _Scale] = (
            200.0,
            200.0,
            400.0,
            20.0,
            20.0,
            20.0,
        )
        bias: tuple[_Bias, _Bias, _Bias, _Bias, _Bias, _Bias] = (
            0.6,
            -0.4,
            2.5,
            0.02,
            -0.01,
            0.005,
        )
        grip_height: real(ge=-1.0, le=1.0) = 0.05

        @field_validator("full_scale")
        @classmethod
        def _positive(cls, v):
            if min(v) <= 0:
                raise ValueError("full_scale must be > 0")
            return v

    def __init__(self, options: Options, context: BackendContext) -> None:
        super().__init__(context)
        self.options = options
        self.full_scale = tuple(float(v) for v in options.full_scale)
        self._fs = np.array(self.full_scale)
        self._bias = np.array(options.bias, dtype=float)
        self._noise_std = np.array([options.noise_force] * 3 + [options.noise_moment] * 3)
        self._bias_t = tuple(float(v) for v in self._bias)
        self._weight = GRAVITY * float(world_handle_mass(self.world))
        self._rate = float(options.rate_hz)
        self._latency = float(options.latency_s)
        self._n_mean = self._samples_per_period(options, self.world.rate_hz)
        self._dt_world = self.world.dt
        self._h = float(options.grip_height)
        self._tare = np.zeros(6)
        self._tare_t = (0.0,) * 6
        self._tick = -1
        # the noise of a tick: noise_std times a row of 6 normals (as lists of floats)
        self._noise = NoiseRows(self.rng, 6, scale=self._noise_std, as_list=True)
        self._raw: list[float] | None = None
        self._noise_now: list[float] = [0.0] * 6
        self._tare_rng = _rng(self.world, self.device + ":tare")
        self._last: WrenchSample | None = None
        self._stale = False

    @classmethod
    def check_in_rig(cls, options: Options, rate_hz: float, sections: dict) -> None:
        """Checks of the options against the rest of the rig, run when the rig file is loaded."""
        simulation = sections.get("simulation") or SimulationSection()
        cls._samples_per_period(options, float(simulation.physics_rate_hz))

    @staticmethod
    def _samples_per_period(options: Options, physics_rate_hz: float) -> int:
        """Physics samples averaged per sample (1 without ``average``)."""
        if not options.average:
            return 1
        ratio = physics_rate_hz / float(options.rate_hz)
        n = round(ratio)
        if n < 1 or abs(ratio - n) > 1e-9 * ratio:
            raise ValueError(
                f"force sensor rate_hz {options.rate_hz:g} must divide the physics rate "
                f"{physics_rate_hz:g} Hz to average its samples (or set average: false)"
            )
        return n

    @property
    def group_delay_s(self) -> float:
        """Delay of a sample's content behind the cycle that reads it, s: the mean's
        ``(n - 1) / 2`` physics periods plus the age of the newest tick at or before
        ``now - latency_s`` for a read on a tick, ``ceil(latency_s rate_hz) / rate_hz``
        (a latency is resolved to the sample period: 0.5 ms at 1 kHz is 1 ms)."""
        ticks = math.ceil(self._latency * self._rate - 1e-9)
        return 0.5 * (self._n_mean - 1) * self._dt_world + ticks / self._rate

    def configure(self) -> dict[str, str]:
        self._now()
        return self._identity(
            rate_hz=str(self.options.rate_hz), group_delay_s=f"{self.group_delay_s:.6g}"
        )

    def _mean_force(self, r: tuple[float, ...]) -> tuple[float, float]:
        """``f_sensor`` averaged over the ``n`` physics samples ending at record ``r``."""
        world = self.world
        n = self._n_mean
        fx, fy = r[7], r[8]
        t_last = r[0]
        dt = self._dt_world
        for j in range(1, n):
            rj = world.record_at(t_last - (j - 0.5) * dt)  # the j-th sample before
            fx += rj[7]
            fy += rj[8]
        return fx / n, fy / n

    def inject_stale(self) -> None:
        """Fault injection: the sensor repeats its last sample (counter frozen)."""
        self._stale = True

    def clear_stale(self) -> None:
        """End the stale-sample injection."""
        self._stale = False

    def _sample(self, now: float) -> WrenchSample:
        n = math.floor((now - self._latency) * self._rate + 1e-9)
        if n < 0:
            n = 0
        if n != self._tick or self._last is None:
            sn = self._noise.skip_to_last(n - self._tick)  # noise_std * normals
            self._tick = n
            t_n = n / self._rate
            r = self.world.record_at(t_n)
            # the 4 kHz rig (n = 1) stays on the per-sample path without a call
            fx, fy = (r[7], r[8]) if self._n_mean == 1 else self._mean_force(r)
            h = self._h
            b = self._bias_t
            # clean + bias + noise_std * noise, channel by channel (as numpy would)
            self._raw = raw = [
                fx + b[0] + sn[0],
                fy + b[1] + sn[1],
                self._weight + b[2] + sn[2],
                -h * fy + b[3] + sn[3],
                h * fx + b[4] + sn[4],
                0.0 + b[5] + sn[5],
            ]
            self._noise_now = sn
            self._t_n = t_n
            r0, r1, r2, r3, r4, r5 = raw
            f0, f1, f2, f3, f4, f5 = self.full_scale
            if (
                -f0 < r0 < f0
                and -f1 < r1 < f1
                and -f2 < r2 < f2
                and -f3 < r3 < f3
                and -f4 < r4 < f4
                and -f5 < r5 < f5
            ):  # within full scale: _make without clipping
                t0, t1, t2, t3, t4, t5 = self._tare_t
                wrench = np.array([r0 - t0, r1 - t1, r2 - t2, r3 - t3, r4 - t4, r5 - t5])
                self._last = _tuple_new(WrenchSample, (wrench, n, False, t_n))
            else:
                self._last = self._make()
        return self._last

    def _make(self) -> WrenchSample:
        """The sample from the raw reading: clipped to full scale, tare removed."""
        raw = np.array(self._raw)
        saturated = bool(np.any(np.abs(raw) >= self._fs))
        clipped = np.clip(raw, -self._fs, self._fs)
        return _tuple_new(WrenchSample, (clipped - self._tare, self._tick, saturated, self._t_n))

    def read(self) -> WrenchSample:
        now = self._clock_now()
        self.world.advance_to(now)
        if self._stale and self._last is not None:
            return self._last
        return self._sample(now)

    def read_at(self, t: float) -> WrenchSample:
        """The sample a read at the past clock time ``t`` (s) gave: the sample of
        the newest tick at or before ``t``. Calls must come in time order and
        within the world's buffer (``world.BUFFER_S``); an emulator streaming
        on its own timer reads the ticks of a period this way."""
        self.world.advance_to(self._clock_now())
        if self._stale and self._last is not None:
            return self._last
        return self._sample(t)

    def tare(self) -> None:
        """Zero the sensor at the present raw reading (bias and handle weight removed)."""
        now = self._now()
        if not (self._stale and self._last is not None):
            self._sample(now)
        # like a sensor's zeroing, the offset is the average of TARE_SAMPLES
        # samples: the present load plus the noise of that average
        clean = np.array(self._raw) - np.array(self._noise_now)
        averaged = self._noise_std * self._tare_rng.standard_normal(6) / math.sqrt(TARE_SAMPLES)
        self._tare = np.clip(clean + averaged, -self._fs, self._fs)
        self._tare_t = tuple(self._tare.tolist())
        self._last = self._make()


class SimulatedFusedIO:
    """Two simulated stages and the simulated force sensor read and commanded together
    (:class:`~hapticlab.devices.backends.FusedIO`): one look-up of the world's present
    sample for both stages' readings, the sensor's sample as its own read takes it, and
    both setpoints in one kernel call. It serves the plain case, the one of every
    cycle of the simulated rig: no stage latency, no setpoint delay, no fault, no
    injected stale sensor; otherwise it declines and the backends are used one by one.

    Parameters
    ----------
    stage1, stage2 : SimulatedStageBackend
        The manipulandum's x1 and x2 stages (their ``axis`` options say the world's).
    sensor : SimulatedForceSensorBackend
    """

    def __init__(
        self,
        stage1: SimulatedStageBackend,
        stage2: SimulatedStageBackend,
        sensor: SimulatedForceSensorBackend,
    ) -> None:
        self.stages = (stage1, stage2)
        self.sensor = sensor
        self.world = sensor.world
        self._clock_now = sensor._clock_now

    def read(self, xv: np.ndarray, wrench: np.ndarray) -> tuple[int, bool, float] | None:
        """As ``stage1.read(); stage2.read(); sensor.read()``: ``[x1, x2, xd1, xd2]`` into
        ``xv``, the wrench into ``wrench``; ``(counter, saturated, time)``, or None."""
        s1, s2 = self.stages
        sensor = self.sensor
        world = self.world
        fault = world._fault
        if (
            s1._queue
            or s2._queue
            or s1._latency
            or s2._latency
            or sensor._stale
            or fault[0] is not None
            or fault[1] is not None
        ):
            return None
        t = self._clock_now()
        r = world.record_at(t)  # advances to t; both stages read this sample
        p1, v1 = s1.measured(r)
        p2, v2 = s2.measured(r)
        xv[:] = (p1, p2, v1, v2)
        world.advance_to(t)
        w = sensor._sample(t)
        wrench[:] = w.wrench
        return w.counter, w.saturated, t

    def command(self, x1: float, v1: float, x2: float, v2: float) -> bool:
        """As ``stage1.write_setpoint(x1, v1); stage2.write_setpoint(x2, v2)``; False
        (nothing written) with a setpoint delay."""
        s1, s2 = self.stages
        if s1.setpoint_delay_s or s2.setpoint_delay_s:
            return False
        t = self._clock_now()
        world = self.world
        world.advance_to(t)
        world.set_setpoints(
            (s1.axis, float(x1) - s1.offset, v1, s1._interpolation),
            (s2.axis, float(x2) - s2.offset, v2, s2._interpolation),
            t,
        )
        return True


def world_handle_mass(world: SimulatedWorld) -> float:
    """The handle mass whose weight loads the sensor's z channel, kg (``M_handle[0]``)."""
    return float(world.apparatus.M_handle[0])


# ---------------------------------------------------------------------- motion capture
class SimulatedMotionCaptureBackend(_SimulatedBackend):
    """A motion-capture system seeing the shoulder, elbow and hand markers and the handle.

    Frame ``f`` (time ``f / rate_hz``) holds the world's markers at that
    time plus white noise; a marker is missing with probability ``dropout``
    per frame, or while injected missing. Roles the world does not have (the
    arm's markers when the participant is "none") are always missing.
    """

    model = "simulated motion capture"

    class Options(_Options):
        """Options of the simulated motion capture.

        Attributes
        ----------
        rate_hz : float
            Frame rate, Hz.
        noise : float
            Standard deviation of the marker noise per coordinate, m.
        labels : dict
            Role (shoulder, elbow, hand) to the label reported.
        dropout : float
            Probability that a marker is missing in a frame.
        """

        rate_hz: RateHz = 100.0
        noise: real(ge=0.0, le=0.1) = 2e-4
        labels: dict[str, str] = Field(
            default_factory=lambda: {"shoulder": "shoulder", "elbow": "elbow", "hand": "hand"}
        )
        dropout: real(ge=0.0, le=1.0) = 0.0

        @field_validator("labels")
        @classmethod
        def _roles(cls, v):
            unknown = set(v) - set(MARKER_ROLES)
            if unknown:
                raise ValueError(
                    f"unknown marker roles {sorted(unknown)}; known: {', '.join(MARKER_ROLES)}"
                )
            if len(set(v.values())) != len(v):
                raise ValueError("marker labels must be distinct")
            return v

    def __init__(self, options: Options, context: BackendContext) -> None:
        super().__init__(context)
        self.options = options
        self._roles = tuple(options.labels)
        self.marker_names = tuple(options.labels[r] for r in self._roles)
        self._missing: set[str] = set()
        self._frame = -1
        self._last: MocapFrame | None = None
        m = len(self._roles)
        self._width = 3 * m + 3 + m  # marker noise, body noise, dropout draws
        self._noise = NoiseRows(self.rng, self._width)
        d = options.dropout
        self._threshold = -math.inf if d <= 0 else (math.inf if d >= 1 else float(ndtri(d)))

    def configure(self) -> dict[str, str]:
        self._now()
        return self._identity(rate_hz=str(self.options.rate_hz))

    def inject_missing(self, label: str) -> None:
        """Fault injection: ``label`` is missing from every frame until cleared."""
        if label not in self.marker_names:
            raise ValueError(f"unknown marker {label!r}; known: {', '.join(self.marker_names)}")
        self._missing.add(label)
        self._last = None if self._last is None else self._build(self._last_draw)

    def clear_missing(self, label: str) -> None:
        """End the injection for ``label``."""
        self._missing.discard(label)
        self._last = None if self._last is None else self._build(self._last_draw)

    def read(self) -> MocapFrame:
        now = self._now()
        o = self.options
        f = max(math.floor(now * o.rate_hz + 1e-9), 0)
        if f != self._frame or self._last is None:
            self._last_draw = self._noise.skip_to_last(f - self._frame)
            self._frame = f
            self._last = self._build(self._last_draw)
        return self._last

    def _build(self, draw: np.ndarray) -> MocapFrame:
        o = self.options
        m = len(self._roles)
        t_f = self._frame / o.rate_hz
        world = self.world
        record = world.record_at(t_f)  # one look-up for the markers and the body
        truth = world.markers_of(record)
        body = world.bodies_of(record)["handle"]
        noise = o.noise * draw[: 3 * m].reshape(m, 3)
        gone = draw[3 * m + 3 :] < self._threshold
        markers: dict[str, np.ndarray] = {}
        missing = set()
        for i, role in enumerate(self._roles):
            label = o.labels[role]
            if role not in truth or gone[i] or label in self._missing:
                markers[label] = np.full(3, np.nan)
                missing.add(label)
            else:
                markers[label] = truth[role] + noise[i]
        pose = RigidBodyPose(body.position + o.noise * draw[3 * m : 3 * m + 3], body.rotation)
        return MocapFrame(self._frame, t_f, markers, frozenset(missing), {"handle": pose})
