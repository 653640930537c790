"""``jr3_can``: the JR3 force/torque sensor read over CAN through the JR3 Mbed firmware.

The master side of the protocol of :mod:`hapticlab.devices.can.jr3_frames`
(roboticslab-uc3m/jr3-mbed-firmware-can, ``main.cpp`` at ``06ff3ecf``).
The sensor either answers the bus SYNC of the control cycle (``mode: sync``,
:meth:`CanBus.cycle_sync`) or streams on its own period (``mode: async``).
See ``docs/devices-jr3.md``.
"""

from __future__ import annotations

import math
import threading
import time
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from hapticlab.config.types import AngleDeg, NodeId, NonNegativeCount, real
from hapticlab.devices.can import jr3_frames as jf
from hapticlab.devices.can.bus import master_bus
from hapticlab.devices.readings import WrenchSample
from hapticlab.devices.registry import BackendContext

_tuple_new = tuple.__new__

_Scale = real(gt=0.0, le=1e5)
"""A full-scale value, N or N m."""


class Jr3Error(RuntimeError):
    """The sensor failed: no acknowledge, not initialized, frames lost."""


class Jr3ForceSensorBackend:
    """A JR3 6-axis force/torque sensor behind the JR3 Mbed CAN firmware.

    Lifecycle: :meth:`configure` pings the board (get state), stops it and,
    without ``full_scale`` in the options, queries the full scales;
    :meth:`activate` sends start sync or start async with the filter cut-off
    (the firmware zeroes its offsets on start); :meth:`tare` sends zero
    offsets; :meth:`deactivate` sends stop. Every command waits for its
    acknowledge (``response_timeout_s``) and fails unless the board reports
    "ready".

    :meth:`read` returns the newest complete force/moment pair (both frames
    with the same frame counter): in sync mode the pair answering the SYNC of
    this control cycle, waited for up to ``sync_wait_s``; in async mode the
    newest pair received. With ``period_mean`` (async mode) the backend also
    keeps the mean of the newest ``n`` pairs, one control period's
    (:meth:`period_mean`, what a session records). The backend talks to the
    board and nothing else: it never asks which clock runs (an emulated
    board on a simulated clock streams as simulated time advances,
    ``docs/devices-jr3.md``). The wrench is ``count * full_scale / 16384`` in N
    and N m, rotated by ``mounting_angle_deg`` about z into the apparatus
    frame; the counter is the firmware's uint16 frame counter unwrapped to a
    monotonic integer; ``saturated`` is set when a channel is at or beyond
    full scale (|count| >= 16384, which includes the int16 limits). When no
    new pair arrived the previous sample is returned unchanged (same counter
    and timestamp), so the safety supervisor's stale check trips. A frame
    counter jump larger than ``max_counter_gap`` lost frames raises
    :class:`Jr3Error` ("JR3 counter gap: ...") at the next read.

    Parameters
    ----------
    options : Options
    context : BackendContext
    """

    model = "JR3 6-axis force/torque sensor (JR3 Mbed CAN firmware)"

    class Options(BaseModel):
        """Options of the ``jr3_can`` backend (SI units).

        Attributes
        ----------
        bus : str
            The ``buses:`` entry the board is on.
        node_id : int
            The firmware's CAN id (``MBED_CONF_APP_CAN_ID``, 1 in the firmware's
            LPC1768 configuration ``mbed_app.json5``), 1..127; frame
            identifiers are operation + node id. Must differ from every CANopen
            node id on the same bus (the identifiers overlap PDO/SDO ids).
        mode : {"sync", "async"}
            ``sync``: the board answers each SYNC of the control cycle (on the
            bus's SYNC, one pair per cycle); ``async``: it streams every
            ``async_period_s`` on its own timer.
        async_period_s : float
            Streaming period in async mode, s (sent as whole µs).
        filter_cutoff_hz : float
            Cut-off of the firmware's first-order low-pass filter, Hz
            (0: unfiltered; sent in 0.01 Hz, at most 655.35 Hz).
        full_scale : 6 floats or None
            Full scales of fx, fy, fz (N) and mx, my, mz (N m); None: query
            them from the board at configure (get full scales).
        max_counter_gap : int
            Lost frames tolerated between two pairs (counter jumps); a larger
            gap is a fault.
        response_timeout_s : float
            Wall time to wait for each acknowledge, s.
        sync_wait_s : float
            Wall time :meth:`read` waits (sync mode) for the pair answering
            this cycle's SYNC, s, at most half the control period
            (``min(sync_wait_s, 0.5 / rate_hz)``), as for the CiA 402 stages:
            a missing pair must not stall the loop.
        mounting_angle_deg : float
            Rotation of the sensor frame about z relative to the apparatus
            frame, degrees: the reported wrench is ``R_z(angle) w_sensor``.
        group_delay_s : float
            Delay of the board's samples behind the SYNC that reads them, s,
            without the firmware filter's (the board's own averaging and
            latency, from its documentation or measured). The backend's
            :attr:`~Jr3ForceSensorBackend.group_delay_s` adds the first-order
            filter's low-frequency delay ``1 / (2 pi filter_cutoff_hz)``.
        period_mean : bool
            Async mode only: also keep the mean of the ``n = 1 / (rate_hz
            async_period_s)`` pairs of each control period (``n`` must be a
            whole number), the sample a session records; the control loop
            keeps the newest pair. The recorded mean lags the read by a
            further ``(n - 1) / 2`` async periods (in
            :attr:`~Jr3ForceSensorBackend.group_delay_s`). A mean over the period
            removes the control-rate force ripple that a single sample per
            period aliases into a damping bias.
        """

        model_config = ConfigDict(extra="forbid", frozen=True)

        bus: str = Field(min_length=1)
        node_id: NodeId = 1
        mode: Literal["sync", "async"] = "sync"
        async_period_s: real(gt=0.0, le=4294.0) = 0.001
        filter_cutoff_hz: real(ge=0.0, le=655.35) = 0.0
        full_scale: tuple[_Scale, _Scale, _Scale, _Scale, _Scale, _Scale] | None = None
        max_counter_gap: NonNegativeCount = 0
        response_timeout_s: real(gt=0.0, le=10.0) = 0.1
        sync_wait_s: real(gt=0.0, le=10.0) = 0.2
        mounting_angle_deg: AngleDeg = 0.0
        group_delay_s: real(ge=0.0, le=0.1) = 0.0
        period_mean: bool = False

        @field_validator("full_scale")
        @classmethod
        def _positive(cls, v):
            if v is not None and not all(math.isfinite(x) and x > 0 for x in v):
                raise ValueError("full_scale must be 6 finite values > 0 (N, N m)")
            return v

        @model_validator(mode="after")
        def _period(self):
            if self.mode == "async":
                jf.encode_period_us(self.async_period_s)  # 1 µs .. uint32
                us = self.async_period_s * 1e6
                if abs(us - round(us)) > 1e-6:
                    raise ValueError(f"async_period_s must be whole µs, got {us} µs")
            elif self.period_mean:
                raise ValueError("period_mean needs mode: async (a sync board sends one pair)")
            return self

    @staticmethod
    def _periods_per_cycle(options: Options, rate_hz: float) -> int:
        """Async periods per control cycle averaged by ``period_mean`` (1 without it)."""
        if not options.period_mean:
            return 1
        ratio = 1.0 / float(options.async_period_s) / rate_hz
        n = round(ratio)
        if n < 1 or abs(ratio - n) > 1e-6 * ratio:
            raise ValueError(
                f"period_mean: the control period 1/{rate_hz:g} s must be a "
                f"whole number of async periods ({options.async_period_s:g} s)"
            )
        return n

    @classmethod
    def check_in_rig(cls, options: Options, rate_hz: float, sections: dict) -> None:
        """Checks of the options against the rest of the rig, run when the rig file is loaded."""
        cls._periods_per_cycle(options, rate_hz)

    def __init__(self, options: Options, context: BackendContext) -> None:
        self.options = options
        self.context = context
        self.device = context.device or "jr3"
        self.clock = context.clock
        self.node_id = int(options.node_id)
        self._cutoff_hz = jf.decode_cutoff(jf.encode_cutoff(options.filter_cutoff_hz))
        self.bus = master_bus(context, options.bus)
        self._wait_s = min(float(options.sync_wait_s), 0.5 / float(context.rate_hz))
        if options.mode == "sync":
            self.bus.use_sync(self.device)
            rate = float(context.rate_hz)
        else:
            rate = 1.0 / float(options.async_period_s)
        self._async_rate = rate
        self.records_period_mean = bool(options.period_mean)
        """True with the ``period_mean`` option (see :meth:`period_mean`)."""
        self._n_period = self._periods_per_cycle(options, float(context.rate_hz))
        self.bus.declare(self.device, "force frame", 8, rate)
        self.bus.declare(self.device, "moment frame", 8, rate)
        self.full_scale: tuple[float, ...] = (
            tuple(float(v) for v in options.full_scale)
            if options.full_scale is not None
            else (math.nan,) * 6
        )
        self._scale = np.array(self.full_scale) / jf.FULL_SCALE_COUNTS
        self._angle = float(options.mounting_angle_deg)
        self._ids = {
            op: jf.cob_id(op, self.node_id)
            for op in (jf.Op.ACK, jf.Op.FORCES, jf.Op.MOMENTS, jf.Op.BOOTUP)
        }
        self._cond = threading.Condition()
        self._command_lock = threading.Lock()  # one command in flight (acks are anonymous)
        self._acks: list[bytes] = []
        self._subscribed = False
        self._running = False
        self.bootups = 0
        """Bootup frames received (the board restarted)."""
        self.rejected_frames = 0
        """Data frames dropped: wrong length, or a moment frame whose counter does not
        match the pending force frame."""
        self._reset_stream()
        self._unwrapped = -1  # monotonic counter of the last pair (-1: none yet)
        self._last = _tuple_new(WrenchSample, (np.zeros(6), -1, False, math.nan))

    # ------------------------------------------------------------------ receive side
    def _reset_stream(self) -> None:
        self._force: tuple[tuple[int, int, int], int] | None = None
        self._prev_raw: int | None = None
        self._pair_tag = 0  # bus SYNC count when the newest pair completed
        self._pair_sample: WrenchSample | None = None
        self._fault: str | None = None
        self._ring = np.zeros((self._n_period, 6))  # the newest n wrenches
        self._n_ring = 0  # pairs in the ring
        self._fresh = False  # a pair came since the last read
        self._mean = np.zeros(6)

    def _on_frame(self, can_id: int, data, timestamp: float) -> None:
        """Receive thread: acknowledges, bootups and data frames of this board."""
        op = can_id - self.node_id
        if op == jf.Op.FORCES or op == jf.Op.MOMENTS:
            try:
                counts, counter = jf.parse_data(data)
            except jf.Jr3ProtocolError:
                with self._cond:
                    self.rejected_frames += 1
                return
            with self._cond:
                if op == jf.Op.FORCES:
                    if self._force is not None:
                        self.rejected_frames += 1  # its moment frame never came
                    self._force = (counts, counter)
                    return
                force = self._force
                self._force = None
                if force is None or force[1] != counter:
                    self.rejected_frames += 1
                    return
                self._complete(force[0], counts, counter)
                self._cond.notify_all()
        elif op == jf.Op.ACK:
            with self._cond:
                self._acks.append(bytes(data))
                self._cond.notify_all()
        elif op == jf.Op.BOOTUP:
            with self._cond:
                self.bootups += 1

    def _complete(self, forces, moments, counter: int) -> None:
        """A complete pair (holding ``_cond``): counter check, then the new sample."""
        prev = self._prev_raw
        if prev is None:
            step = 1
        else:
            step = (counter - prev) & 0xFFFF
            if step == 0:  # a repeated pair
                return
        self._prev_raw = counter
        expected = self._unwrapped + 1
        self._unwrapped += step
        lost = step - 1
        if lost > self.options.max_counter_gap and self._fault is None:
            self._fault = (
                f"JR3 counter gap: expected {expected}, got {self._unwrapped} ({lost} frames lost)"
            )
        counts = (*forces, *moments)
        wrench = np.array(counts, dtype=float) * self._scale
        if self._angle:
            wrench = jf.rotation_z(wrench, self._angle)
        if self.options.mode == "sync":
            tag = self.bus.sync_count
            t = self.bus.sync_time
        else:
            tag = 0
            t = self.clock.now()
        self._pair_tag = tag
        if self.records_period_mean:
            self._ring[self._n_ring % self._n_period] = wrench
            self._n_ring += 1
            self._fresh = True
        self._pair_sample = _tuple_new(
            WrenchSample, (wrench, self._unwrapped, jf.saturated_counts(counts), t)
        )

    def _subscribe(self) -> None:
        if not self._subscribed:
            for can_id in self._ids.values():
                self.bus.subscribe(can_id, self._on_frame)
            self._subscribed = True

    def _unsubscribe(self) -> None:
        if self._subscribed:
            for can_id in self._ids.values():
                try:
                    self.bus.unsubscribe(can_id, self._on_frame)
                except (KeyError, ValueError):
                    pass
            self._subscribed = False

    # ------------------------------------------------------------------ commands
    def _request(self, frame: jf.Frame, what: str, long: bool = False) -> bytes:
        """Send a command and wait for its acknowledge; the ack's data."""
        with self._command_lock:
            with self._cond:
                self._acks.clear()
            self.bus.send(frame.can_id, frame.data)
            deadline = time.monotonic() + self.options.response_timeout_s
            with self._cond:
                while not self._acks:
                    remaining = deadline - time.monotonic()
                    if remaining <= 0:
                        raise Jr3Error(
                            f"JR3 node {self.node_id}: no acknowledge to {what} "
                            f"(0x{frame.can_id:03X}) within {self.options.response_timeout_s} s"
                        )
                    self._cond.wait(remaining)
                data = self._acks.pop(0)
        state, full_scales = jf.parse_ack(data)
        if state != jf.STATE_READY:
            raise Jr3Error(
                f"JR3 node {self.node_id}: {what} acknowledged with state 0x{state:02X} "
                "(not initialized: is the sensor connected to the Mbed board?)"
            )
        if long and full_scales is None:
            raise Jr3Error(
                f"JR3 node {self.node_id}: {what} acknowledge carries no full scales "
                f"({len(data)} bytes, 7 expected)"
            )
        return data

    def _command(self, op: jf.Op, what: str, long: bool = False) -> bytes:
        return self._request(jf.command(op, self.node_id), what, long)

    # ------------------------------------------------------------------ lifecycle
    def configure(self) -> dict[str, str]:
        """Ping, stop and (without ``full_scale`` option) query the full scales.

        Returns
        -------
        dict
            Identity: vendor, model, serial (bus and node id), firmware
            (the protocol), full_scale and its source.
        """
        network = getattr(self.bus, "network", None)
        try:
            clash = network is not None and self.node_id in network
        except TypeError:
            clash = False
        if clash:
            raise Jr3Error(
                f"JR3 node id {self.node_id} is also a CANopen node on bus "
                f"{self.options.bus!r}: their frame identifiers collide (0x180+n ... 0x700+n)"
            )
        self._subscribe()
        self._command(jf.Op.GET_STATE, "get state")
        self._command(jf.Op.STOP, "stop")
        self._running = False
        source = "options"
        if self.options.full_scale is None:
            _, forces = jf.parse_ack(self._command(jf.Op.GET_FS_FORCES, "get full scales", True))
            _, moments = jf.parse_ack(
                self._command(jf.Op.GET_FS_MOMENTS, "get full scales (moments)", True)
            )
            fs = jf.full_scales_from_wire(forces, moments)
            if min(fs) <= 0:
                raise Jr3Error(f"JR3 node {self.node_id} reported a zero full scale: {fs}")
            self.full_scale = fs
            self._scale = np.array(fs) / jf.FULL_SCALE_COUNTS
            source = "sensor"
        return {
            "vendor": "JR3 / roboticslab-uc3m",
            "model": self.model,
            "serial": f"{self.options.bus}:{self.node_id}",
            "firmware": "jr3-mbed-firmware-can protocol (ops 0x080..0x700 + node id)",
            "mode": self.options.mode,
            "full_scale": ", ".join(f"{v:g}" for v in self.full_scale),
            "full_scale_source": source,
        }

    def activate(self) -> None:
        """Start the board (sync or async) with the filter cut-off."""
        o = self.options
        with self._cond:
            self._reset_stream()
        if o.mode == "sync":
            frame = jf.start_sync(self.node_id, o.filter_cutoff_hz)
        else:
            frame = jf.start_async(self.node_id, o.filter_cutoff_hz, o.async_period_s)
        self._request(frame, f"start {o.mode}")
        self.bus.forget(self.device)  # SYNCs sent before the start were not answered
        self._running = True

    def deactivate(self) -> None:
        """Stop the board."""
        self._running = False
        self._command(jf.Op.STOP, "stop")

    def cleanup(self) -> None:
        self._running = False
        self._unsubscribe()

    def reset_fault(self) -> None:
        """Forget a counter-gap fault (configure again afterwards)."""
        with self._cond:
            self._reset_stream()
        self._running = False

    def tare(self) -> None:
        """Zero offsets: the board subtracts its present reading from later samples."""
        self._command(jf.Op.ZERO_OFFS, "zero offsets")

    def set_filter(self, cutoff_hz: float) -> None:
        """Change the firmware's low-pass cut-off, Hz (0: unfiltered)."""
        self._request(jf.set_filter(self.node_id, cutoff_hz), "set filter")
        self._cutoff_hz = jf.decode_cutoff(jf.encode_cutoff(cutoff_hz))

    @property
    def group_delay_s(self) -> float:
        """Delay of the samples behind the SYNC that reads them, s: the option
        ``group_delay_s`` plus ``1 / (2 pi f_c)`` of the firmware's first-order
        low-pass at cut-off ``f_c`` (its delay at frequencies well below f_c;
        none when unfiltered)."""
        fc = self._cutoff_hz
        mean = 0.5 * (self._n_period - 1) / self._async_rate if self.records_period_mean else 0.0
        return (
            float(self.options.group_delay_s)
            + (1.0 / (2.0 * math.pi * fc) if fc > 0 else 0.0)
            + mean
        )

    def period_mean(self) -> np.ndarray:
        """Mean wrench (N, N m) of the newest ``n`` pairs at the last :meth:`read`
        (with ``period_mean``; fewer right after the start; unchanged when no
        pair came, when the stale check trips anyway)."""
        return self._mean

    # ------------------------------------------------------------------ reading
    def read(self) -> WrenchSample:
        """The newest complete pair (see the class docstring)."""
        if not self._running or self.options.mode == "async":
            with self._cond:
                return self._take()
        n = self.bus.cycle_sync(self.device)
        with self._cond:
            self._cond.wait_for(
                lambda: self._pair_tag >= n or self._fault is not None, self._wait_s
            )
            return self._take()

    def _take(self) -> WrenchSample:
        if self._fault is not None:
            raise Jr3Error(self._fault)
        sample = self._pair_sample
        if sample is not None:
            self._last = sample
        if self._fresh:
            self._mean = self._ring[: min(self._n_ring, self._n_period)].mean(axis=0)
            self._fresh = False
        return self._last


__all__ = ["Jr3Error", "Jr3ForceSensorBackend"]
