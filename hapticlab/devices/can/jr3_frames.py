"""The CAN protocol of the JR3 Mbed firmware: the one codec of the backend and the emulator.

The JR3 force/torque sensor of the original apparatus is read by an Mbed
LPC1768 board running the public firmware of roboticslab-uc3m (Łukawski et
al. 2024). Its CAN interface is CANopen-like: every frame identifier is an
operation code plus the board's node id (``can_id = op + node_id``,
``op = can_id & 0x780``, ``node_id = can_id & 0x07F``), and the board acts on
the broadcast SYNC (``0x080``). Both :mod:`hapticlab.devices.can.jr3` (master)
and :mod:`hapticlab.devices.emulators.jr3` (firmware) encode and decode frames
only through this module, so the two ends cannot drift apart.

Sources read (the protocol as implemented here):

- ``roboticslab-uc3m/jr3-mbed-firmware-can``, ``main.cpp`` at commit
  ``06ff3ecf7feb5fc6a2a32a187286d8d638de5568`` (``enum can_ops``,
  ``sendData``, ``sendFullScales``, ``sendAcknowledge``, the command switch)
  and its ``README.md`` ("CAN protocol" table, commit ``05dbb6ac``);
- ``roboticslab-uc3m/jr3-mbed-firmware``, ``README.md`` at commit
  ``e6d6e431`` (scaling: "multiplied by the corresponding full scale and
  divided by 16384 (=2^14) for forces and 16384*10 for moments"; zeroing is
  not done by default) and ``Jr3Controller.cpp`` at ``765f7841``
  (``startSensorThread`` zeroes the offsets; first-order IIR filter);
- the host side ``roboticslab-uc3m/yarp-devices``,
  ``libraries/YarpPlugins/Jr3Mbed`` (``ICanBusSharerImpl.cpp`` at
  ``c491fe5a``: a force/moment pair is accepted only when both frames carry
  the same counter; ``Jr3Mbed.cpp``: filter ``uint16 = Hz * 100``, period
  ``uint32 = s * 1e6``; ``queryFullScales``: full scale / 16384 for forces,
  / (16384 * 10) for moments).

Frames (all little-endian, 11-bit identifiers)
----------------------------------------------
===================  ======  ===  ====  =====================================
frame                op      dir  dlc   payload
===================  ======  ===  ====  =====================================
SYNC                 0x080   in   0     (identifier 0x080 exactly, no node id)
acknowledge          0x100   out  1/7   state (0 ready, 1 not initialized);
                                        after a full-scale query + 3 x uint16
start sync           0x180   in   2     uint16 cut-off, 0.01 Hz (0: unfiltered)
start async          0x200   in   6     uint16 cut-off, uint32 period, us
stop                 0x280   in   0
zero offsets         0x300   in   0
set filter           0x380   in   2     uint16 cut-off, 0.01 Hz
get state            0x400   in   0     (a ping: answered by an acknowledge)
get full scales (F)  0x480   in   0     ack: fx, fy, fz full scale, uint16 N
get full scales (M)  0x500   in   0     ack: mx, my, mz full scale, uint16 N dm
reset                0x580   in   0     re-reads the sensor's calibration
force data           0x600   out  8     int16 fx, fy, fz; uint16 frame counter
moment data          0x680   out  8     int16 mx, my, mz; uint16 frame counter
bootup               0x700   out  0     sent once the sensor is initialized
===================  ======  ===  ====  =====================================

Every command (the "in" rows but SYNC) is answered by one acknowledge; the
acknowledge does not say which command it answers, so a master sends one
command at a time. Data values are counts of ``full scale / 16384``: with the
full scales in SI (N, N m), ``value = count * full_scale / 16384`` for all six
channels (the firmware reports moment full scales in N dm = 0.1 N m, hence
the README's ``/ 163840`` for raw moment full scales).

Because the identifiers share the CANopen function-code space (``0x180 + n``
is TPDO1 of node n, ``0x580 + n``/``0x600 + n`` its SDOs, ``0x700 + n`` its
heartbeat), the JR3 node id must differ from every CANopen node id on the bus.
"""

from __future__ import annotations

import math
import struct
from enum import IntEnum
from typing import NamedTuple

import numpy as np

SYNC_ID = 0x080
"""The SYNC identifier (CANopen's); the firmware compares the whole identifier."""

OP_MASK = 0x780
"""Bits of an identifier that hold the operation code."""

NODE_MASK = 0x07F
"""Bits of an identifier that hold the node id."""

FULL_SCALE_COUNTS = 16384
"""Counts of one full scale (2**14)."""

INT16_MIN, INT16_MAX = -32768, 32767
"""Range of a data count."""

MOMENT_FULL_SCALE_UNIT = 0.1
"""N m per unit of a moment full scale on the wire (N dm)."""

FORCE_FULL_SCALE_UNIT = 1.0
"""N per unit of a force full scale on the wire."""

CUTOFF_UNIT_HZ = 0.01
"""Hz per unit of a filter cut-off on the wire."""

STATE_READY = 0x00
"""Acknowledge state: sensor initialized."""

STATE_NOT_INITIALIZED = 0x01
"""Acknowledge state: the board could not read the sensor (not connected)."""


class Op(IntEnum):
    """Operation codes of ``main.cpp`` (``enum can_ops``); identifier = op + node id."""

    ACK = 0x100
    START_SYNC = 0x180
    START_ASYNC = 0x200
    STOP = 0x280
    ZERO_OFFS = 0x300
    SET_FILTER = 0x380
    GET_STATE = 0x400
    GET_FS_FORCES = 0x480
    GET_FS_MOMENTS = 0x500
    RESET = 0x580
    FORCES = 0x600
    MOMENTS = 0x680
    BOOTUP = 0x700


COMMANDS = (
    Op.START_SYNC,
    Op.START_ASYNC,
    Op.STOP,
    Op.ZERO_OFFS,
    Op.SET_FILTER,
    Op.GET_STATE,
    Op.GET_FS_FORCES,
    Op.GET_FS_MOMENTS,
    Op.RESET,
)
"""Master-to-board commands; each is answered by one acknowledge."""


class Frame(NamedTuple):
    """One frame: identifier and data (compares equal to the sniffer's frames)."""

    can_id: int
    data: bytes

    def __repr__(self) -> str:
        return f"Frame(0x{self.can_id:03X}, {self.data.hex(' ') or '-'})"


class Jr3ProtocolError(ValueError):
    """A frame or a value does not fit the firmware's protocol."""


# ---------------------------------------------------------------------- identifiers
def check_node_id(node_id: int) -> int:
    """``node_id`` if it is a valid board id (1..127; 0 would make 0x080 + 0 the SYNC)."""
    if not isinstance(node_id, int) or not 1 <= node_id <= NODE_MASK:
        raise Jr3ProtocolError(f"JR3 node id must be an integer in 1..127, got {node_id!r}")
    return node_id


def cob_id(op: int, node_id: int) -> int:
    """The identifier of operation ``op`` for board ``node_id``."""
    return int(op) + check_node_id(node_id)


def split_id(can_id: int) -> tuple[int, int]:
    """``(op, node_id)`` of an identifier (as the firmware's ``id & 0x780``, ``id & 0x7F``)."""
    return can_id & OP_MASK, can_id & NODE_MASK


# ---------------------------------------------------------------------- command payloads
def encode_cutoff(cutoff_hz: float) -> int:
    """The filter cut-off on the wire: ``round(cutoff_hz / 0.01)`` as uint16 (0: unfiltered).

    Raises
    ------
    Jr3ProtocolError
        Negative, not finite, or above 655.35 Hz.
    """
    value = float(cutoff_hz)
    if not math.isfinite(value) or value < 0:
        raise Jr3ProtocolError(f"filter cut-off must be >= 0 Hz, got {cutoff_hz!r}")
    raw = round(value / CUTOFF_UNIT_HZ)
    if raw > 0xFFFF:
        raise Jr3ProtocolError(
            f"filter cut-off {value} Hz exceeds the firmware's uint16 of 0.01 Hz (655.35 Hz)"
        )
    return raw


def decode_cutoff(raw: int) -> float:
    """Cut-off in Hz from its wire value."""
    return raw * CUTOFF_UNIT_HZ


def encode_period_us(period_s: float) -> int:
    """The async period on the wire: ``round(period_s * 1e6)`` µs as uint32 (>= 1)."""
    value = float(period_s)
    raw = round(value * 1e6) if math.isfinite(value) else -1
    if not 1 <= raw <= 0xFFFFFFFF:
        raise Jr3ProtocolError(
            f"async period must be 1 us .. 4294.97 s (uint32 of us), got {period_s!r} s"
        )
    return raw


def command(op: Op, node_id: int, payload: bytes = b"") -> Frame:
    """A command frame (``op`` one of :data:`COMMANDS`)."""
    if op not in COMMANDS:
        raise Jr3ProtocolError(f"{Op(op).name} is not a command")
    return Frame(cob_id(op, node_id), bytes(payload))


def start_sync(node_id: int, cutoff_hz: float) -> Frame:
    """Start command, synchronous mode (the board answers every SYNC)."""
    return command(Op.START_SYNC, node_id, struct.pack("<H", encode_cutoff(cutoff_hz)))


def start_async(node_id: int, cutoff_hz: float, period_s: float) -> Frame:
    """Start command, asynchronous mode (the board streams every ``period_s``)."""
    payload = struct.pack("<HI", encode_cutoff(cutoff_hz), encode_period_us(period_s))
    return command(Op.START_ASYNC, node_id, payload)


def set_filter(node_id: int, cutoff_hz: float) -> Frame:
    """Set-filter command."""
    return command(Op.SET_FILTER, node_id, struct.pack("<H", encode_cutoff(cutoff_hz)))


def parse_cutoff(data: bytes, offset: int = 0) -> float:
    """Cut-off in Hz from a command payload (0 when too short, as the firmware does)."""
    if len(data) < offset + 2:
        return 0.0
    return decode_cutoff(struct.unpack_from("<H", data, offset)[0])


def parse_period(data: bytes, offset: int = 2) -> float:
    """Async period in s from a start-async payload (0 when too short, as the firmware)."""
    if len(data) < offset + 4:
        return 0.0
    return struct.unpack_from("<I", data, offset)[0] * 1e-6


# ---------------------------------------------------------------------- acknowledge
def ack(node_id: int, state: int, full_scales: tuple[int, int, int] | None = None) -> Frame:
    """An acknowledge: the state byte, and three uint16 full scales after a query."""
    data = bytes([state & 0xFF])
    if full_scales is not None:
        data += struct.pack("<HHH", *full_scales)
    return Frame(cob_id(Op.ACK, node_id), data)


def parse_ack(data: bytes) -> tuple[int, tuple[int, int, int] | None]:
    """``(state, full_scales or None)`` of an acknowledge's data."""
    if len(data) < 1:
        raise Jr3ProtocolError("empty JR3 acknowledge")
    if len(data) >= 7:
        return data[0], struct.unpack_from("<HHH", data, 1)
    return data[0], None


def full_scales_to_wire(full_scale) -> tuple[tuple[int, int, int], tuple[int, int, int]]:
    """Full scales (6,) in N and N m as the firmware reports them: (N x3, N dm x3).

    Raises
    ------
    Jr3ProtocolError
        A value that is not a whole number of the wire unit or outside uint16.
    """
    fs = [float(v) for v in full_scale]
    if len(fs) != 6:
        raise Jr3ProtocolError(f"6 full scales expected, got {len(fs)}")
    out = []
    for i, v in enumerate(fs):
        unit = FORCE_FULL_SCALE_UNIT if i < 3 else MOMENT_FULL_SCALE_UNIT
        raw = round(v / unit)
        if not 1 <= raw <= 0xFFFF or abs(raw * unit - v) > 1e-9 * max(1.0, abs(v)):
            what = "whole N" if i < 3 else "multiples of 0.1 N m"
            raise Jr3ProtocolError(
                f"JR3 full scale {CHANNELS[i]} = {v} is not representable: the firmware "
                f"reports force full scales in whole N and moment full scales in N dm "
                f"(uint16), so they must be {what} in 1..65535 units"
            )
        out.append(raw)
    return (out[0], out[1], out[2]), (out[3], out[4], out[5])


def full_scales_from_wire(forces, moments) -> tuple[float, ...]:
    """Full scales (6,) in N and N m from the two queries' uint16 values."""
    return tuple(float(v) * FORCE_FULL_SCALE_UNIT for v in forces) + tuple(
        float(v) * MOMENT_FULL_SCALE_UNIT for v in moments
    )


CHANNELS = ("fx", "fy", "fz", "mx", "my", "mz")


# ---------------------------------------------------------------------- data frames
_DATA = struct.Struct("<hhhH")


def to_counts(values, full_scale) -> list[int]:
    """Counts of SI values: ``round(value / full_scale * 16384)``, clipped to int16.

    The quantisation error of an unclipped value is at most half a count,
    ``full_scale / 32768``.
    """
    out = []
    for v, fs in zip(values, full_scale, strict=True):
        c = round(float(v) * FULL_SCALE_COUNTS / float(fs))
        out.append(INT16_MIN if c < INT16_MIN else (INT16_MAX if c > INT16_MAX else c))
    return out


def from_counts(counts, full_scale) -> np.ndarray:
    """SI values of counts: ``count * full_scale / 16384``."""
    return np.asarray(counts, dtype=float) * (np.asarray(full_scale, dtype=float) / 16384.0)


def data_frame(op: Op, node_id: int, counts, counter: int) -> Frame:
    """A force (``Op.FORCES``) or moment (``Op.MOMENTS``) frame: 3 x int16 + uint16 counter."""
    if op not in (Op.FORCES, Op.MOMENTS):
        raise Jr3ProtocolError(f"{Op(op).name} is not a data frame")
    c0, c1, c2 = counts
    return Frame(cob_id(op, node_id), _DATA.pack(c0, c1, c2, counter & 0xFFFF))


def wrench_frames(node_id: int, wrench, full_scale, counter: int) -> tuple[Frame, Frame]:
    """The force and moment frames of a wrench (6,) in N and N m."""
    counts = to_counts(wrench, full_scale)
    return (
        data_frame(Op.FORCES, node_id, counts[:3], counter),
        data_frame(Op.MOMENTS, node_id, counts[3:], counter),
    )


def parse_data(data: bytes) -> tuple[tuple[int, int, int], int]:
    """``((c0, c1, c2), counter)`` of a force or moment frame's 8 data bytes."""
    if len(data) != 8:
        raise Jr3ProtocolError(f"JR3 data frame must carry 8 bytes, got {len(data)}")
    c0, c1, c2, counter = _DATA.unpack(bytes(data))
    return (c0, c1, c2), counter


def saturated_counts(counts) -> bool:
    """True when a count is at or beyond full scale: |count| >= 16384 (the int16 limits too)."""
    return any(c >= FULL_SCALE_COUNTS or c <= -FULL_SCALE_COUNTS for c in counts)


def rotation_z(wrench, angle_deg: float) -> np.ndarray:
    """``wrench`` (6,) rotated by ``angle_deg`` about z (forces and moments alike)."""
    w = np.array(wrench, dtype=float)
    if angle_deg:
        a = math.radians(angle_deg)
        c, s = math.cos(a), math.sin(a)
        for i in (0, 3):
            x, y = w[i], w[i + 1]
            w[i], w[i + 1] = c * x - s * y, s * x + c * y
    return w


__all__ = [
    "CHANNELS",
    "COMMANDS",
    "FULL_SCALE_COUNTS",
    "Frame",
    "Jr3ProtocolError",
    "NODE_MASK",
    "OP_MASK",
    "Op",
    "STATE_NOT_INITIALIZED",
    "STATE_READY",
    "SYNC_ID",
    "ack",
    "check_node_id",
    "cob_id",
    "command",
    "data_frame",
    "encode_cutoff",
    "encode_period_us",
    "from_counts",
    "full_scales_from_wire",
    "full_scales_to_wire",
    "parse_ack",
    "parse_cutoff",
    "parse_data",
    "parse_period",
    "rotation_z",
    "saturated_counts",
    "set_filter",
    "split_id",
    "start_async",
    "start_sync",
    "to_counts",
    "wrench_frames",
]
