"""``netft_can``: an ATI Net F/T force/torque sensor read over its polled CAN bus protocol.

The master side of the protocol of :mod:`hapticlab.devices.can.netft_frames`
(ATI manual 9620-05-NET FT §15 "CAN Bus Operation"; the frame layout also
as in Mike Hopkins' ``netft_node.cpp``). Every :meth:`read` sends one request
to the box's base address and waits for its answer. See
``docs/devices-netft.md``.
"""

from __future__ import annotations

import math
import threading
import time
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from hapticlab.config.types import AngleDeg, NonNegativeCount, integer, real
from hapticlab.devices.can import netft_frames as nf
from hapticlab.devices.can.bus import master_bus
from hapticlab.devices.can.jr3_frames import rotation_z
from hapticlab.devices.readings import WrenchSample
from hapticlab.devices.registry import BackendContext

_tuple_new = tuple.__new__

_CANOPEN_FUNCTIONS = {
    0x080: "EMCY",
    0x180: "TPDO1",
    0x200: "RPDO1",
    0x280: "TPDO2",
    0x300: "RPDO2",
    0x380: "TPDO3",
    0x400: "RPDO3",
    0x480: "TPDO4",
    0x500: "RPDO4",
    0x580: "SDO tx",
    0x600: "SDO rx",
    0x700: "heartbeat",
}
"""CANopen function codes (identifier = code + node id) a Net F/T identifier must avoid."""

_Scale = real(gt=0.0, le=1e5)
"""A full-scale value, N or N m."""
_Factor = real(gt=0.0, le=1e6)
"""A 16-bit scale factor of the short format."""


class NetFtError(RuntimeError):
    """The box failed: no answer, a malformed reply, a non-zero status word."""


class NetFtForceSensorBackend:
    """An ATI Net F/T box polled over CAN (request long or request short data).

    Lifecycle: :meth:`configure` checks that the box's identifiers
    (``base_address`` .. ``base_address + 6``) collide with no CANopen node of
    the bus, then polls the box once (a failed or faulty answer is an error);
    :meth:`activate` and :meth:`deactivate` send nothing (the box samples all
    the time and answers whenever asked); :meth:`tare` sends the bias command
    (no answer); :meth:`clear_threshold_latch` the clear-threshold-latch
    command.

    :meth:`read` sends request long (``format: long``: four replies of 32-bit
    counts) or request short (``format: short``: two replies of 16-bit counts)
    and waits for every reply, at most ``min(response_timeout_s, 0.5 / rate_hz)``
    (a missing answer must not stall the control loop). The wrench is the counts divided
    by the counts per SI unit (the calibration's counts per force / torque
    unit, the box's units, and in short format the 16-bit scale factors),
    rotated by ``mounting_angle_deg`` about z; the timestamp is the clock time
    of the request (the box copies its present sample when the request
    arrives); the counter is the box's sample number unwrapped to a monotonic
    integer, so an answer repeating the previous sample number repeats the
    counter and the safety supervisor's stale check sees it. ``saturated`` is
    set when a count is at the limit of its integer format or, with
    ``full_scale``, at or beyond a channel's rated full scale (the protocol
    itself flags no saturation).

    Faults, raised by :meth:`read` as :class:`NetFtError` (the device
    front-end turns them into ``DeviceFault``) and kept until
    :meth:`reset_fault`: a reply that is not 8 bytes long; a status word with
    a bit of ``status_mask`` set ("status word 0x...", the box's system status
    code, normally zero); more than ``max_missed_polls`` consecutive requests
    without a complete answer (the previous sample is returned for the
    tolerated ones).

    Parameters
    ----------
    options : Options
    context : BackendContext
    """

    model = "ATI Net F/T (CAN bus protocol)"

    class Options(BaseModel):
        """Options of the ``netft_can`` backend (SI units unless stated).

        Attributes
        ----------
        bus : str
            The ``buses:`` entry the box is on.
        base_address : int
            The box's CAN base address (its DIP switches): requests go to it,
            replies come on ``base_address + 1`` .. ``+ 6``; 0x000..0x7F9.
        format : {"long", "short"}
            ``long``: 32-bit counts in four replies (no further scaling);
            ``short``: 16-bit counts in two replies (needs ``short_scale_factors``).
        counts_per_force, counts_per_torque : float
            The calibration's counts per force unit and per torque unit
            (the box's Configuration page, e.g. 1000000).
        force_units, torque_units : str
            The units the box is configured for (its Configuration page):
            N, lbf, klbf, kN, kgf, gf; N-m, N-mm, lbf-in, lbf-ft, kgf-cm, kN-m.
        short_scale_factors : 6 floats or None
            The calibration's 16-bit scale factors of fx, fy, fz, tx, ty, tz
            (short format: ``count = value * counts_per_unit / factor``).
        full_scale : 6 floats or None
            Rated full scale of fx, fy, fz (N) and tx, ty, tz (N m), from the
            transducer's calibration; None: the range of the integer format.
        status_mask : int
            Bits of the status word that fault the device (all by default;
            the short format carries 16 bits of it).
        max_missed_polls : int
            Consecutive requests without a complete answer that are tolerated
            (the previous sample is returned); one more is a fault.
        response_timeout_s : float
            Wall time to wait for an answer, s (:meth:`read` waits at most
            ``min(response_timeout_s, 0.5 / rate_hz)``).
        mounting_angle_deg : float
            Rotation of the sensor frame about z relative to the apparatus
            frame, degrees: the reported wrench is ``R_z(angle) w_sensor``
            (besides the tool transform configured in the box).
        group_delay_s : float
            Delay of the box's samples behind the request that reads them, s
            (its low-pass filter and averaging, from its configuration or
            measured); the backend's :attr:`group_delay_s`.
        """

        model_config = ConfigDict(extra="forbid", frozen=True)

        bus: str = Field(min_length=1)
        base_address: integer(ge=0, le=nf.MAX_ID - nf.HIGHEST_OFFSET)
        format: Literal["long", "short"] = "long"
        counts_per_force: real(ge=1e-6, le=1e12)
        counts_per_torque: real(ge=1e-6, le=1e12)
        force_units: nf.ForceUnit = "N"
        torque_units: nf.TorqueUnit = "N-m"
        short_scale_factors: tuple[_Factor, _Factor, _Factor, _Factor, _Factor, _Factor] | None = (
            None
        )
        full_scale: tuple[_Scale, _Scale, _Scale, _Scale, _Scale, _Scale] | None = None
        status_mask: integer(ge=0, le=0xFFFFFFFF) = 0xFFFFFFFF
        max_missed_polls: NonNegativeCount = 2
        response_timeout_s: real(gt=0.0, le=10.0) = 0.1
        mounting_angle_deg: AngleDeg = 0.0
        group_delay_s: real(ge=0.0, le=0.1) = 0.0

        @field_validator("full_scale", "short_scale_factors")
        @classmethod
        def _positive(cls, v, info):
            if v is not None and not all(math.isfinite(x) and x > 0 for x in v):
                raise ValueError(f"{info.field_name} must be 6 finite values > 0")
            return v

        @model_validator(mode="after")
        def _short_needs_factors(self):
            if self.format == "short" and self.short_scale_factors is None:
                raise ValueError(
                    "format 'short' needs short_scale_factors (the calibration's 16-bit "
                    "scale factors of fx, fy, fz, tx, ty, tz); or use format 'long'"
                )
            return self

    def __init__(self, options: Options, context: BackendContext) -> None:
        self.options = options
        self.context = context
        self.device = context.device or "netft"
        self.clock = context.clock
        self.base = int(options.base_address)
        self.long = options.format == "long"
        self._command = nf.Command.REQUEST_LONG if self.long else nf.Command.REQUEST_SHORT
        self._request = nf.request(self.base, self.long)
        self._what = (
            f"{nf.COMMAND_NAMES[self._command]} (0x{self.base:03X} {self._request.data.hex()})"
        )
        self._reply_ids = nf.reply_ids(self.base, self.long)
        self._per_si = nf.counts_per_si(
            options.counts_per_force,
            options.counts_per_torque,
            options.force_units,
            options.torque_units,
            None if self.long else options.short_scale_factors,
        )
        limit = nf.INT32_MAX if self.long else nf.INT16_MAX
        if options.full_scale is not None:
            self.full_scale: tuple[float, ...] = tuple(float(v) for v in options.full_scale)
            self._fs_counts: tuple[int, ...] | None = nf.full_scale_counts(
                self.full_scale, self._per_si
            )
        else:
            self.full_scale = tuple(float(v) for v in limit / self._per_si)
            self._fs_counts = None
        self._status_mask = int(options.status_mask) & (0xFFFFFFFF if self.long else 0xFFFF)
        self._modulus = 1 << (32 if self.long else 16)
        self._angle = float(options.mounting_angle_deg)
        self.bus = master_bus(context, options.bus)
        # a read waits half a control period at most: a missing answer must not stall the loop
        self._wait_s = min(float(options.response_timeout_s), 0.5 / float(context.rate_hz))
        rate = float(context.rate_hz)
        self.bus.declare(self.device, "request", 1, rate)
        for can_id in self._reply_ids:
            self.bus.declare(self.device, f"reply 0x{can_id:03X}", 8, rate)
        self._cond = threading.Condition()
        self._poll_lock = threading.Lock()  # one request in flight (a new one ends the last)
        self._waiting = False
        self._replies: dict[int, bytes] = {}
        self._bad: str | None = None
        self._subscribed = False
        self._configured = False
        self.polls = 0
        """Requests sent."""
        self.missed_polls = 0
        """Requests without a complete answer in time (all, not only consecutive)."""
        self.repeated_samples = 0
        """Answers carrying the same sample number as the previous one."""
        self.unsolicited_frames = 0
        """Reply frames received while no request was pending (late answers)."""
        self._missed_run = 0
        self._fault: str | None = None
        self._prev_raw: int | None = None
        self._unwrapped = -1
        self._last = _tuple_new(WrenchSample, (np.zeros(6), -1, False, math.nan))

    # ------------------------------------------------------------------ receive side
    def _on_frame(self, can_id: int, data, timestamp: float) -> None:
        """Receive thread: a reply frame of the pending request."""
        with self._cond:
            if not self._waiting:
                self.unsolicited_frames += 1
                return
            data = bytes(data)
            if len(data) != 8 and self._bad is None:
                self._bad = (
                    f"Net F/T 0x{self.base:03X}: reply 0x{can_id:03X} to {self._what} "
                    f"carries {len(data)} bytes, 8 expected"
                )
            self._replies[can_id] = data
            self._cond.notify_all()

    def _complete(self) -> bool:
        return all(i in self._replies for i in self._reply_ids)

    def _subscribe(self) -> None:
        if not self._subscribed:
            for can_id in self._reply_ids:
                self.bus.subscribe(can_id, self._on_frame)
            self._subscribed = True

    def _unsubscribe(self) -> None:
        if self._subscribed:
            for can_id in self._reply_ids:
                try:
                    self.bus.unsubscribe(can_id, self._on_frame)
                except (KeyError, ValueError):
                    pass
            self._subscribed = False

    # ------------------------------------------------------------------ polling
    def _poll(self, wait_s: float) -> tuple[nf.Reading, float] | None:
        """Send the request and wait for its answer: ``(reading, request time)``, or
        None when it is incomplete after ``wait_s`` (wall time).

        Raises
        ------
        NetFtError
            A reply of the wrong length.
        """
        with self._poll_lock:
            with self._cond:
                self._replies = {}
                self._bad = None
                self._waiting = True
            t = self.clock.now()
            self.polls += 1
            self.bus.send(self._request.can_id, self._request.data)
            deadline = time.monotonic() + wait_s
            with self._cond:
                while self._bad is None and not self._complete():
                    remaining = deadline - time.monotonic()
                    if remaining <= 0:
                        break
                    self._cond.wait(remaining)
                self._waiting = False
                bad, replies, complete = self._bad, self._replies, self._complete()
        if bad is not None:
            raise NetFtError(bad)
        if not complete:
            return None
        return nf.decode(replies, self.base, self.long), t

    def _status_fault(self, reading: nf.Reading) -> str | None:
        if reading.status & self._status_mask:
            width = 8 if self.long else 4
            return (
                f"Net F/T 0x{self.base:03X}: status word 0x{reading.status:0{width}X} "
                f"(the box's system status code is not zero: see its web page or the "
                f"manual's system status code table)"
            )
        return None

    # ------------------------------------------------------------------ lifecycle
    def _check_identifiers(self) -> None:
        """Refuse identifiers shared with NMT, SYNC or a CANopen node of the bus."""
        ids = set(nf.box_ids(self.base))
        taken = {0x000: "NMT", 0x080: "SYNC"}
        network = getattr(self.bus, "network", None)
        try:
            nodes = list(network) if network is not None else []
        except TypeError:
            nodes = []
        for node in nodes:
            for code, name in _CANOPEN_FUNCTIONS.items():
                taken.setdefault(code + int(node), f"{name} of CANopen node {node}")
        clashes = sorted(i for i in ids if i in taken)
        if clashes:
            which = ", ".join(f"0x{i:03X} ({taken[i]})" for i in clashes)
            raise NetFtError(
                f"Net F/T base address 0x{self.base:03X} on bus {self.options.bus!r}: its "
                f"identifiers 0x{self.base:03X}..0x{self.base + nf.HIGHEST_OFFSET:03X} "
                f"collide with {which}; set another base address on the box's DIP switches"
            )

    def configure(self) -> dict[str, str]:
        """Check the identifiers, poll the box once and check its status.

        Returns
        -------
        dict
            Identity: vendor, model, serial (bus and base address), firmware
            (the protocol), format, counts per unit, full scale and its source.
        """
        self._check_identifiers()
        self._subscribe()
        got = self._poll(float(self.options.response_timeout_s))
        if got is None:
            raise NetFtError(
                f"Net F/T 0x{self.base:03X} on bus {self.options.bus!r}: no answer to "
                f"{self._what} within {self.options.response_timeout_s} s (is CAN Bus "
                "selected on the box's Communications page, are its base address and baud "
                "rate DIP switches set, is power on its Pwr/CAN connector?)"
            )
        fault = self._status_fault(got[0])
        if fault is not None:
            raise NetFtError(fault)
        self._configured = True
        o = self.options
        return {
            "vendor": "ATI Industrial Automation",
            "model": self.model,
            "serial": f"{o.bus}:0x{self.base:03X}",
            "firmware": "Net F/T CAN bus protocol (manual 9620-05-NET FT section 15)",
            "format": o.format,
            "counts_per_unit": f"{o.counts_per_force:g}/{o.force_units}, "
            f"{o.counts_per_torque:g}/{o.torque_units}",
            "full_scale": ", ".join(f"{v:g}" for v in self.full_scale),
            "full_scale_source": "options" if o.full_scale is not None else "format range",
        }

    def activate(self) -> None:
        """Nothing to send: the box answers every request."""
        self._missed_run = 0

    def deactivate(self) -> None:
        """Nothing to send (reads keep polling in INACTIVE)."""

    def cleanup(self) -> None:
        self._configured = False
        self._unsubscribe()

    def reset_fault(self) -> None:
        """Forget a fault (configure again afterwards)."""
        self._fault = None
        self._missed_run = 0
        self._configured = False

    def tare(self) -> None:
        """Bias: the box zeroes its readings at the present load (no answer)."""
        frame = nf.command(self.base, nf.Command.BIAS)
        with self._poll_lock:
            self.bus.send(frame.can_id, frame.data)

    def clear_threshold_latch(self) -> None:
        """Clear the box's threshold (monitor condition) latch (no answer)."""
        frame = nf.command(self.base, nf.Command.CLEAR_THRESHOLD_LATCH)
        with self._poll_lock:
            self.bus.send(frame.can_id, frame.data)

    @property
    def group_delay_s(self) -> float:
        """Delay of the samples behind the request that reads them, s (the option)."""
        return float(self.options.group_delay_s)

    # ------------------------------------------------------------------ reading
    def read(self) -> WrenchSample:
        """Poll the box: the answer as a sample (see the class docstring)."""
        if self._fault is not None:
            raise NetFtError(self._fault)
        if not self._configured:
            return self._last
        got = self._poll(self._wait_s)
        if got is None:
            self.missed_polls += 1
            self._missed_run += 1
            if self._missed_run > self.options.max_missed_polls:
                self._fault = (
                    f"Net F/T 0x{self.base:03X}: no answer to {self._what} in "
                    f"{self._missed_run} consecutive polls (waited {self._wait_s:g} s each)"
                )
                raise NetFtError(self._fault)
            return self._last
        self._missed_run = 0
        reading, t = got
        fault = self._status_fault(reading)
        if fault is not None:
            self._fault = fault
            raise NetFtError(fault)
        raw = reading.sample
        if self._prev_raw is None:
            self._unwrapped = raw
        else:
            step = (raw - self._prev_raw) % self._modulus
            if step == 0:
                self.repeated_samples += 1
            self._unwrapped += step
        self._prev_raw = raw
        counts = reading.counts
        wrench = nf.from_counts(counts, self._per_si)
        if self._angle:
            wrench = rotation_z(wrench, self._angle)
        saturated = nf.at_limit(counts, self.long) or (
            self._fs_counts is not None
            and any(abs(c) >= fs for c, fs in zip(counts, self._fs_counts, strict=True))
        )
        sample = _tuple_new(WrenchSample, (wrench, self._unwrapped, saturated, t))
        self._last = sample
        return sample


__all__ = ["NetFtError", "NetFtForceSensorBackend"]
