"""``netft``: an emulator of the ATI Net F/T's CAN bus protocol in front of the simulated sensor.

It answers the requests of :mod:`hapticlab.devices.can.netft_frames` on its
end of a virtual bus as the manual's section 15 (document 9620-05-NET FT)
describes the box, and takes its measurements from a wrapped
:class:`~hapticlab.devices.simulated.backends.SimulatedForceSensorBackend`
(its options: noise, bias, full scale, rate...) reading the rig's simulated
world. See ``docs/devices-netft.md``.

Behaviour
---------
- request long (``0x01``) / request short (``0x02``) on the base address:
  one read of the simulated sensor at the clock's present time, sent as four
  replies (base+1 .. base+4, 32-bit counts) or two (base+5, base+6, 16-bit
  counts), in the emulated box's units and calibration (options). The status
  word is :attr:`NetFtEmulator.status` (0 unless a fault is injected); the
  sample number is the simulated sensor's sample counter (its ticks at its
  ``rate_hz``), wrapping at 32 or 16 bits as the format does.
- bias (``0x04``): the wrapped sensor's :meth:`tare`; no answer.
- clear threshold latch (``0x08``): recorded only (no monitor conditions are
  emulated); no answer.
- a saturated simulated sample is sent as the simulated sensor clips it, at
  its full scale (the protocol flags no saturation; the backend compares
  with its ``full_scale``).

Every call into the simulated sensor holds ``world.lock``: the callbacks run
on the bus's receive thread.
"""

from __future__ import annotations

import threading

from pydantic import BaseModel, ConfigDict, Field, model_validator

from hapticlab.config.types import integer, real
from hapticlab.devices.can import netft_frames as nf
from hapticlab.devices.emulators.virtual_bus import emulator_network
from hapticlab.devices.registry import grid_context
from hapticlab.devices.simulated.backends import SimulatedForceSensorBackend, shared_world

_Factor = real(gt=0.0, le=1e6)
"""A 16-bit scale factor of the short format."""


class NetFtEmulator:
    """A Net F/T box on a virtual CAN bus, measuring the simulated world.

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
    status : int
        The status word sent with every answer.
    commands : list of (str, bytes)
        Frames received on the base address (command name or "unknown", data).
    """

    uses_world = True
    """It runs on the rig's simulated world (:class:`~hapticlab.devices.backends.WorldUser`)."""

    class Options(BaseModel):
        """Options of the Net F/T emulator.

        Attributes
        ----------
        base_address : int
            The emulated DIP switches' base address, 0x000..0x7F9.
        counts_per_force, counts_per_torque : float
            The emulated calibration's counts per force / torque unit.
        force_units, torque_units : str
            The emulated box's units (as the backend's options).
        short_scale_factors : 6 floats
            The emulated calibration's 16-bit scale factors; every full scale
            of ``sensor`` must fit the int16 counts of the short format.
        sensor : SimulatedForceSensorBackend.Options
            The simulated sensor behind the box (noise, bias, full scale).
        """

        model_config = ConfigDict(extra="forbid", frozen=True)

        base_address: integer(ge=0, le=nf.MAX_ID - nf.HIGHEST_OFFSET)
        counts_per_force: real(ge=1e-6, le=1e12) = 1_000_000.0
        counts_per_torque: real(ge=1e-6, le=1e12) = 1_000_000.0
        force_units: nf.ForceUnit = "N"
        torque_units: nf.TorqueUnit = "N-m"
        short_scale_factors: tuple[_Factor, _Factor, _Factor, _Factor, _Factor, _Factor] = (
            6250.0,
            6250.0,
            12500.0,
            625.0,
            625.0,
            625.0,
        )
        sensor: SimulatedForceSensorBackend.Options = Field(
            default_factory=SimulatedForceSensorBackend.Options
        )

        @model_validator(mode="after")
        def _representable(self):
            for long in (True, False):
                per = nf.counts_per_si(
                    self.counts_per_force,
                    self.counts_per_torque,
                    self.force_units,
                    self.torque_units,
                    None if long else self.short_scale_factors,
                )
                limit = nf.INT32_MAX if long else nf.INT16_MAX
                for name, c in zip(
                    nf.CHANNELS, nf.full_scale_counts(self.sensor.full_scale, per), strict=True
                ):
                    if c > limit:
                        fmt, fix = (
                            ("long", "lower the counts per unit")
                            if long
                            else ("short", "raise short_scale_factors")
                        )
                        raise ValueError(
                            f"the {name} full scale is {c} counts in the {fmt} format, "
                            f"above {limit}: {fix}"
                        )
            return self

    def __init__(self, options: Options, context, bus: str | None) -> None:
        if bus is None:
            raise ValueError("the netft emulator sits on a CAN bus: give it `bus:`")
        self.options = options
        self.context = context
        self.bus_name = bus
        self.base = int(options.base_address)
        ctx = grid_context(context)
        self.sensor = SimulatedForceSensorBackend(options.sensor, ctx)
        self.world = shared_world(ctx)
        self._per = {
            long: nf.counts_per_si(
                options.counts_per_force,
                options.counts_per_torque,
                options.force_units,
                options.torque_units,
                None if long else options.short_scale_factors,
            )
            for long in (True, False)
        }
        self.network = None
        self.status = 0
        self.commands: list[tuple[str, bytes]] = []
        self._lock = threading.Lock()
        self._silent = False
        self._truncate: int | None = None
        self._forced: dict[int, int] = {}

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> None:
        """Open the bus end and listen on the base address."""
        self.network = emulator_network(self.context, self.bus_name)
        with self.world.lock:
            self.sensor.configure()
        self.network.subscribe(self.base, self._on_request)

    def close(self) -> None:
        """Unsubscribe (the bus end closes with the rig)."""
        if self.network is not None:
            try:
                self.network.unsubscribe(self.base, self._on_request)
            except (KeyError, ValueError):
                pass
            self.network = None

    # ------------------------------------------------------------------ injection
    def stop(self) -> None:
        """Go silent: requests are not answered (bias is still applied)."""
        self._silent = True

    def resume(self) -> None:
        """End :meth:`stop`."""
        self._silent = False

    def set_status(self, status: int) -> None:
        """Send ``status`` as the status word from now on (0: healthy)."""
        self.status = int(status)

    def truncate_next_reply(self, nbytes: int = 6) -> None:
        """The first reply of the next answer carries only ``nbytes`` data bytes."""
        with self._lock:
            self._truncate = int(nbytes)

    def saturate(self, channel: int | str, count: int | None = None) -> None:
        """Send ``channel`` (0..5 or "fx".."tz") at ``count`` (default: the format's
        positive integer limit)."""
        i = nf.CHANNELS.index(channel) if isinstance(channel, str) else int(channel)
        if not 0 <= i < 6:
            raise ValueError(f"channel must be 0..5 or one of {nf.CHANNELS}, got {channel!r}")
        with self._lock:
            self._forced[i] = count  # None: the limit of the requested format

    def clear_saturation(self) -> None:
        """End :meth:`saturate`."""
        with self._lock:
            self._forced.clear()

    # ------------------------------------------------------------------ bus side
    def _send(self, frame: nf.Frame) -> None:
        network = self.network
        if network is not None:
            network.send_message(frame.can_id, frame.data)

    def _on_request(self, can_id: int, data, timestamp: float) -> None:
        data = bytes(data)
        cmd = nf.parse_command(data)
        self.commands.append((nf.COMMAND_NAMES.get(cmd, "unknown"), data))
        if cmd is nf.Command.BIAS:
            with self.world.lock:
                self.sensor.tare()
        elif cmd is nf.Command.REQUEST_LONG or cmd is nf.Command.REQUEST_SHORT:
            if not self._silent:
                self._answer(cmd is nf.Command.REQUEST_LONG)

    def _answer(self, long: bool) -> None:
        """Read the simulated sensor and send the replies of one request."""
        with self.world.lock:
            sample = self.sensor.read()
        counts = nf.to_counts(sample.wrench, self._per[long], long)
        limit = nf.INT32_MAX if long else nf.INT16_MAX
        with self._lock:
            for i, c in self._forced.items():
                counts[i] = limit if c is None else c
            truncate, self._truncate = self._truncate, None
        build = nf.long_frames if long else nf.short_frames
        frames = list(build(self.base, counts, self.status, sample.counter))
        if truncate is not None:
            frames[0] = nf.Frame(frames[0].can_id, frames[0].data[:truncate])
        for frame in frames:
            self._send(frame)


__all__ = ["NetFtEmulator"]
