"""``jr3``: an emulator of the JR3 Mbed CAN firmware in front of the simulated sensor.

It answers the commands of :mod:`hapticlab.devices.can.jr3_frames` on its end
of a virtual bus as ``roboticslab-uc3m/jr3-mbed-firmware-can`` ``main.cpp``
(commit ``06ff3ecf``) does, and takes its measurements from a wrapped
:class:`~hapticlab.devices.simulated.backends.SimulatedForceSensorBackend`
(its options: noise, bias, full scale, rate...) reading the rig's simulated
world. See ``docs/devices-jr3.md``.

Behaviour
---------
- sync mode: on every SYNC (``0x080``) while started, one force frame and one
  moment frame with the same frame counter, from a read of the simulated
  sensor at that clock time. On a simulated clock this is deterministic: the
  master waits for the pair while the clock stands still.
- async mode: on a real-time clock a thread sends a pair every period of
  wall time (reading the simulated sensor at the clock's present time). On a
  simulated clock the board's timer runs on simulated time: a listener of the
  clock (:meth:`~hapticlab.clock.SimulatedClock.add_listener`) sends, at every
  advance of the clock, the pairs due at ``t0 + j period`` up to the new
  time, each read from the simulated sensor at its own time, and waits until
  the master has received them (``VirtualLink.settle`` of
  :mod:`~hapticlab.devices.emulators.virtual_bus`),
  so a read after the advance finds the pair of that instant (``t0``: the
  first advance after start async, or an advance of more than
  :data:`ASYNC_RESTART_S` at once, which would otherwise send the backlog of
  a pause; the counter runs on). The master receives the same frames, in the
  same order, as from a board streaming on its timer, and sends nothing for
  them; deterministic.
- start zeroes the offsets (``Jr3Controller::startSensorThread`` calls
  ``calibrate()``; option ``zero_on_start``); zero offsets is the wrapped
  sensor's :meth:`tare`; the full-scale queries answer the wrapped sensor's
  full scales (which must be whole N and multiples of 0.1 N m).
- the frame counter (uint16) advances by one per pair sent.
- a channel of a saturated simulated sample is sent at exactly full scale
  (16384 counts), the channels chosen as those within 10 % of their full
  scale (else the one nearest to it); the backend flags |count| >= 16384.
- the filter cut-off is recorded (:attr:`Jr3Emulator.cutoff_hz`) but not
  applied: the simulated sensor's own noise stands for the filtered signal.

Every call into the simulated sensor holds ``world.lock``: the callbacks run
on the bus's receive thread (and the async thread). In a fully emulated rig
every access to the world goes through an emulator and that lock.
"""

from __future__ import annotations

import threading
import time

from pydantic import BaseModel, ConfigDict, Field, model_validator

from hapticlab.config.types import NodeId
from hapticlab.devices.can import jr3_frames as jf
from hapticlab.devices.emulators.virtual_bus import emulator_link, emulator_network
from hapticlab.devices.registry import grid_context
from hapticlab.devices.simulated.backends import SimulatedForceSensorBackend, shared_world

SATURATION_BAND = 0.9
"""A saturated sample's channels at or above this fraction of full scale are sent at full scale."""

ASYNC_RESTART_S = 0.05
"""Simulated clock, async mode: an advance of the clock longer than this (s) restarts
the board's timer at the new time instead of sending the whole backlog of the
jump (a pause of the control loop; its pairs would only be counted). The counter
continues without a gap."""


class Jr3Emulator:
    """The JR3 Mbed firmware on a virtual CAN bus, measuring the simulated world.

    Parameters
    ----------
    options : Options
    context : BackendContext
        The rig's context (``context.device`` is the emulator's name, which
        also keys the wrapped sensor's noise stream).
    bus : str
        The ``buses:`` entry (a ``virtual`` bus).

    Attributes
    ----------
    sensor : SimulatedForceSensorBackend
        The wrapped simulated sensor.
    world : SimulatedWorld
    counter : int
        The next frame counter (uint16).
    mode : {"stopped", "sync", "async"}
    cutoff_hz, period_s : float
        Last filter cut-off (Hz) and async period (s) received.
    commands : list of (str, bytes)
        Commands received (operation name, payload), in order.
    """

    uses_world = True
    """It runs on the rig's simulated world (:class:`~hapticlab.devices.backends.WorldUser`)."""

    class Options(BaseModel):
        """Options of the JR3 firmware emulator.

        Attributes
        ----------
        node_id : int
            The firmware's CAN id, 1..127 (default 1, the firmware's ``mbed_app.json5``).
        sensor : SimulatedForceSensorBackend.Options
            The simulated sensor behind the firmware (noise, bias, full scale).
        zero_on_start : bool
            Zero the offsets on start sync / start async, as the firmware does.
        ready : bool
            False: the board reports "not initialized" (state 0x01) in every
            acknowledge and sends no data (sensor not connected).
        """

        model_config = ConfigDict(extra="forbid", frozen=True)

        node_id: NodeId = 1
        sensor: SimulatedForceSensorBackend.Options = Field(
            default_factory=SimulatedForceSensorBackend.Options
        )
        zero_on_start: bool = True
        ready: bool = True

        @model_validator(mode="after")
        def _wire_full_scales(self):
            jf.full_scales_to_wire(self.sensor.full_scale)  # whole N, 0.1 N m
            return self

    def __init__(self, options: Options, context, bus: str | None) -> None:
        if bus is None:
            raise ValueError("the jr3 emulator sits on a CAN bus: give it `bus:`")
        self.options = options
        self.context = context
        self.bus_name = bus
        self.node_id = int(options.node_id)
        ctx = grid_context(context)
        self.sensor = SimulatedForceSensorBackend(options.sensor, ctx)
        self.world = shared_world(ctx)
        self.full_scale = tuple(float(v) for v in options.sensor.full_scale)
        self._wire_fs = jf.full_scales_to_wire(self.full_scale)
        self.network = None
        self.counter = 0
        self.mode = "stopped"
        self.cutoff_hz = 0.0
        self.period_s = 0.0
        self.commands: list[tuple[str, bytes]] = []
        self._send_lock = threading.Lock()
        self._silent = False
        self._skip = 0
        self._corrupt = False
        self._forced: dict[int, int] = {}
        self._async_stop = threading.Event()
        self._async_thread: threading.Thread | None = None
        self._async_t0: float | None = None  # simulated clock: start of the stream, s
        self._async_next = 0  # and the index of its next pair
        self._async_seen = 0.0  # and the clock's previous time, s
        self._async_lock = threading.Lock()  # the clock's thread and the bus thread
        self._clock = context.clock
        self._simulated = bool(getattr(context.clock, "simulated", False))
        self._link = None
        self._handlers = {
            jf.Op.START_SYNC: self._start_sync,
            jf.Op.START_ASYNC: self._start_async,
            jf.Op.STOP: self._stop,
            jf.Op.ZERO_OFFS: self._zero,
            jf.Op.SET_FILTER: self._set_filter,
            jf.Op.GET_STATE: self._ack,
            jf.Op.GET_FS_FORCES: lambda data: self._ack(data, self._wire_fs[0]),
            jf.Op.GET_FS_MOMENTS: lambda data: self._ack(data, self._wire_fs[1]),
            jf.Op.RESET: self._ack,
        }

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> None:
        """Open the bus end, subscribe to SYNC and the commands, send bootup."""
        self.network = emulator_network(self.context, self.bus_name)
        self._link = emulator_link(self.context, self.bus_name)
        with self.world.lock:
            self.sensor.configure()
        if self._simulated:
            self._clock.add_listener(self._on_advance)
        self.network.subscribe(jf.SYNC_ID, self._on_sync)
        for op in jf.COMMANDS:
            self.network.subscribe(jf.cob_id(op, self.node_id), self._on_command)
        if self.options.ready:
            self._send(jf.Frame(jf.cob_id(jf.Op.BOOTUP, self.node_id), b""))

    def close(self) -> None:
        """Stop streaming and unsubscribe (the bus end closes with the rig)."""
        self._stop_async()
        self.mode = "stopped"
        if self._simulated:
            self._clock.remove_listener(self._on_advance)
        if self.network is not None:
            for can_id in [jf.SYNC_ID] + [jf.cob_id(op, self.node_id) for op in jf.COMMANDS]:
                try:
                    self.network.unsubscribe(
                        can_id, self._on_sync if can_id == jf.SYNC_ID else self._on_command
                    )
                except (KeyError, ValueError):
                    pass
            self.network = None

    # ------------------------------------------------------------------ injection
    def skip_frames(self, n: int) -> None:
        """The next ``n`` pairs are lost: the counter jumps by ``n`` before the next pair."""
        with self._send_lock:
            self._skip += int(n)

    def saturate(self, channel: int | str, count: int = jf.INT16_MAX) -> None:
        """Send ``channel`` (0..5 or "fx".."mz") at ``count`` (default the int16 limit)."""
        i = jf.CHANNELS.index(channel) if isinstance(channel, str) else int(channel)
        if not 0 <= i < 6:
            raise ValueError(f"channel must be 0..5 or one of {jf.CHANNELS}, got {channel!r}")
        with self._send_lock:
            self._forced[i] = int(count)

    def clear_saturation(self) -> None:
        """End :meth:`saturate`."""
        with self._send_lock:
            self._forced.clear()

    def stop(self) -> None:
        """Go silent: no more data frames (commands are still acknowledged)."""
        self._silent = True

    def resume(self) -> None:
        """End :meth:`stop`."""
        self._silent = False

    def corrupt_next_frame(self) -> None:
        """The next moment frame carries a counter that does not match its force frame
        (the one check the protocol allows besides CAN's own CRC)."""
        with self._send_lock:
            self._corrupt = True

    # ------------------------------------------------------------------ bus side
    def _send(self, frame: jf.Frame) -> None:
        network = self.network
        if network is not None:
            network.send_message(frame.can_id, frame.data)

    def _ack(self, data: bytes = b"", full_scales=None) -> None:
        state = jf.STATE_READY if self.options.ready else jf.STATE_NOT_INITIALIZED
        self._send(jf.ack(self.node_id, state, full_scales))

    def _on_command(self, can_id: int, data, timestamp: float) -> None:
        op, node = jf.split_id(can_id)
        if node != self.node_id:
            return
        try:
            op = jf.Op(op)
        except ValueError:
            return
        self.commands.append((op.name, bytes(data)))
        handler = self._handlers.get(op)
        if handler is not None:
            handler(bytes(data))

    def _tare(self) -> None:
        with self.world.lock:
            self.sensor.tare()

    def _start_sync(self, data: bytes) -> None:
        self._stop_async()
        self.cutoff_hz = jf.parse_cutoff(data)
        if self.options.ready:
            if self.options.zero_on_start:
                self._tare()
            self.mode = "sync"
        self._ack()

    def _start_async(self, data: bytes) -> None:
        self._stop_async()
        self.cutoff_hz = jf.parse_cutoff(data)
        self.period_s = jf.parse_period(data)
        if self.options.ready and self.period_s > 0:
            if self.options.zero_on_start:
                self._tare()
            if self._simulated:
                with self._async_lock:
                    self._async_t0 = None  # the timer runs on the clock, from its next advance
                    self._async_next = 0
                    self.mode = "async"
                self._ack()
                return
            self.mode = "async"
            self._async_stop.clear()
            self._async_thread = threading.Thread(
                target=self._async_run, name=f"jr3-emulator-{self.node_id}", daemon=True
            )
            self._async_thread.start()
        self._ack()

    def _stop(self, data: bytes) -> None:
        self._stop_async()
        self.mode = "stopped"
        self._ack()

    def _zero(self, data: bytes) -> None:
        if self.options.ready:
            self._tare()
        self._ack()

    def _set_filter(self, data: bytes) -> None:
        self.cutoff_hz = jf.parse_cutoff(data)
        self._ack()

    def _stop_async(self) -> None:
        thread = self._async_thread
        if thread is not None:
            self._async_stop.set()
            if thread is not threading.current_thread():
                thread.join(1.0)
            self._async_thread = None

    def _async_run(self) -> None:
        period = self.period_s
        next_t = time.monotonic()
        while not self._async_stop.is_set():
            self._send_pair()
            next_t += period
            delay = next_t - time.monotonic()
            if delay < 0:  # late: do not try to catch up
                next_t = time.monotonic()
                delay = 0.0
            if self._async_stop.wait(delay):
                break

    def _on_sync(self, can_id: int, data, timestamp: float) -> None:
        if self.mode == "sync":
            self._send_pair()

    def _on_advance(self, now: float) -> None:
        """Simulated clock (its listener): in async mode, the pairs due by ``now``,
        received by the master before the clock's sleep returns."""
        if self.mode != "async":
            self._async_seen = now
            return
        self._send_due_pairs(now)
        self._link.settle()

    def _send_due_pairs(self, now: float) -> None:
        """Simulated clock, async mode: the pairs of the ticks ``t0 + j period`` up to
        ``now`` (a tick within 1e-6 period of now counts as due)."""
        with self._async_lock:
            if self.mode != "async":
                return
            if self._async_t0 is None or not now - self._async_seen <= ASYNC_RESTART_S:
                self._async_t0 = now  # the first advance after start, or a jump
                self._async_next = 0
            self._async_seen = now
            period = self.period_s
            while True:
                t = self._async_t0 + self._async_next * period
                if t > now + 1e-6 * period:
                    return
                self._async_next += 1
                self._send_pair(t)

    def _send_pair(self, at: float | None = None) -> None:
        """Read the simulated sensor (now, or at the past clock time ``at``) and send
        the force and moment frames."""
        if self._silent or not self.options.ready:
            return
        with self.world.lock:
            sample = self.sensor.read() if at is None else self.sensor.read_at(at)
        counts = jf.to_counts(sample.wrench, self.full_scale)
        if sample.saturated:
            ratios = [abs(w) / fs for w, fs in zip(sample.wrench, self.full_scale, strict=True)]
            railed = [i for i, r in enumerate(ratios) if r >= SATURATION_BAND] or [
                max(range(6), key=ratios.__getitem__)
            ]
            for i in railed:
                counts[i] = jf.FULL_SCALE_COUNTS if sample.wrench[i] >= 0 else -jf.FULL_SCALE_COUNTS
        with self._send_lock:
            for i, c in self._forced.items():
                counts[i] = c
            self.counter = (self.counter + self._skip) & 0xFFFF
            self._skip = 0
            counter = self.counter
            self.counter = (counter + 1) & 0xFFFF
            corrupt, self._corrupt = self._corrupt, False
        self._send(jf.data_frame(jf.Op.FORCES, self.node_id, counts[:3], counter))
        moment_counter = counter + 1 if corrupt else counter
        self._send(jf.data_frame(jf.Op.MOMENTS, self.node_id, counts[3:], moment_counter))


__all__ = ["Jr3Emulator"]
