"""CiA 402 objects, statusword and controlword codes, PDO layouts and units.

Shared by the master backend (:mod:`hapticlab.devices.can.cia402`) and the
drive emulator (:mod:`hapticlab.devices.emulators.cia402`), so both sides
encode the same bytes. Object numbers are those of CiA 301 (communication)
and CiA 402 (drive profile); ``docs/devices-canopen.md`` lists them.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from canopen.emcy import EmcyError
from canopen.profiles.p402 import State402

# ---------------------------------------------------------------------- object indices
DEVICE_TYPE = 0x1000
ERROR_REGISTER = 0x1001
COB_ID_SYNC = 0x1005
CYCLE_PERIOD = 0x1006
DEVICE_NAME = 0x1008
PRODUCER_HEARTBEAT = 0x1017
IDENTITY = 0x1018
RPDO_COMM, RPDO_MAP = 0x1400, 0x1600
TPDO_COMM, TPDO_MAP = 0x1800, 0x1A00

ERROR_CODE = 0x603F
CONTROLWORD = 0x6040
STATUSWORD = 0x6041
MODES_OF_OPERATION = 0x6060
MODES_DISPLAY = 0x6061
POSITION_ACTUAL = 0x6064
FOLLOWING_ERROR_WINDOW = 0x6065
VELOCITY_ACTUAL = 0x606C
TARGET_POSITION = 0x607A
HOME_OFFSET = 0x607C
HOMING_METHOD = 0x6098
VELOCITY_OFFSET = 0x60B1
FOLLOWING_ERROR = 0x60F4
SUPPORTED_MODES = 0x6502

PDO_NOT_VALID = 1 << 31
"""Bit 31 of a PDO COB-ID (sub-index 1 of 0x14xx/0x18xx): the PDO is disabled."""

FOLLOWING_ERROR_OFF = 0xFFFFFFFF
"""0x6065 value that switches following-error monitoring off (CiA 402)."""

# ---------------------------------------------------------------------- modes
MODE_HOMING = 6
MODE_CSP = 8
SUPPORTS_HOMING = 1 << 5
"""Bit of 0x6502: homing mode."""
SUPPORTS_CSP = 1 << 7
"""Bit of 0x6502: cyclic synchronous position mode."""


@dataclass(frozen=True)
class PdoObject:
    """An object that may be mapped into a PDO.

    Attributes
    ----------
    name : str
        Name in the rig file.
    index : int
        Object index (sub-index 0).
    fmt : str
        :mod:`struct` code of its value (little-endian, as CANopen).
    direction : {"rx", "tx"}
        ``rx``: master to drive (RPDO); ``tx``: drive to master (TPDO).
    """

    name: str
    index: int
    fmt: str
    direction: str

    @property
    def bits(self) -> int:
        return 8 * struct.calcsize("<" + self.fmt)

    @property
    def mapping_entry(self) -> int:
        """The 32-bit entry of a mapping object (0x16xx/0x1Axx): index, sub-index, bits."""
        return self.index << 16 | self.bits


PDO_OBJECTS: dict[str, PdoObject] = {
    o.name: o
    for o in (
        PdoObject("controlword", CONTROLWORD, "H", "rx"),
        PdoObject("target_position", TARGET_POSITION, "i", "rx"),
        PdoObject("velocity_offset", VELOCITY_OFFSET, "i", "rx"),
        PdoObject("statusword", STATUSWORD, "H", "tx"),
        PdoObject("position_actual", POSITION_ACTUAL, "i", "tx"),
        PdoObject("velocity_actual", VELOCITY_ACTUAL, "i", "tx"),
        PdoObject("following_error", FOLLOWING_ERROR, "i", "tx"),
    )
}
"""The objects the backend can map, by rig-file name."""

OBJECT_FORMATS: dict[int, str] = {
    0x1001: "B",
    ERROR_CODE: "H",
    MODES_OF_OPERATION: "b",
    MODES_DISPLAY: "b",
    **{o.index: o.fmt for o in PDO_OBJECTS.values()},
}
"""struct codes of the mappable objects by index (the emulator decodes any of them)."""


class PdoLayout:
    """The byte layout of one PDO: its mapped objects packed little-endian.

    Parameters
    ----------
    indices : sequence of int
        Object indices in mapping order (sub-index 0, whole objects).
    """

    def __init__(self, indices) -> None:
        self.indices = tuple(int(i) for i in indices)
        unknown = [f"0x{i:04X}" for i in self.indices if i not in OBJECT_FORMATS]
        if unknown:
            raise KeyError(f"objects {', '.join(unknown)} cannot be mapped")
        self._struct = struct.Struct("<" + "".join(OBJECT_FORMATS[i] for i in self.indices))

    @property
    def size(self) -> int:
        """Data bytes (DLC)."""
        return self._struct.size

    def pack(self, values: dict[int, int]) -> bytes:
        """The PDO data from ``values`` (index -> raw value; a missing object is 0)."""
        return self._struct.pack(*(int(values.get(i, 0)) for i in self.indices))

    def unpack(self, data) -> dict[int, int]:
        """Index -> raw value of the PDO data (a short frame raises struct.error)."""
        return dict(zip(self.indices, self._struct.unpack_from(data), strict=True))

    def __repr__(self) -> str:
        return f"PdoLayout({', '.join(f'0x{i:04X}' for i in self.indices)}; {self.size} bytes)"


# ---------------------------------------------------------------------- power state machine
# The controlword commands and the statusword table are canopen's (CiA 402), so the
# master, the emulator and canopen's own BaseNode402 read the same codes.
CW_DISABLE_VOLTAGE = State402.CW_DISABLE_VOLTAGE
CW_SHUTDOWN = State402.CW_SHUTDOWN
CW_SWITCH_ON = State402.CW_SWITCH_ON
CW_ENABLE_OPERATION = State402.CW_OPERATION_ENABLED
CW_QUICK_STOP = State402.CW_QUICK_STOP
CW_FAULT_RESET = State402.CW_SWITCH_ON_DISABLED
"""Controlword bit 7, fault reset (canopen names the command by the state it leads to)."""
CW_HOMING_START = 0x0010
"""Controlword bit 4 in homing mode: start homing (rising edge)."""

SW_FAULT = 1 << 3
SW_VOLTAGE_ENABLED = 1 << 4
SW_WARNING = 1 << 7
SW_REMOTE = 1 << 9
SW_TARGET_REACHED = 1 << 10
SW_BIT12 = 1 << 12
"""CSP: the drive follows the target; homing: homing attained."""
SW_BIT13 = 1 << 13
"""CSP: following error; homing: homing error."""

STATES: dict[str, tuple[int, int]] = State402.SW_MASK
"""CiA 402 state -> (statusword mask, value) (statusword 0x6041 bits 0-3, 5, 6; canopen's
``State402.SW_MASK``). The masks of the states are disjoint, so at most one matches."""


def state_of(statusword: int) -> str:
    """The CiA 402 power state a statusword (0x6041) shows ('UNKNOWN' if none)."""
    for name, (mask, value) in STATES.items():
        if statusword & mask == value:
            return name
    return "UNKNOWN"


def is_enabled(statusword: int) -> bool:
    """Statusword shows OPERATION ENABLED (the power stage drives the motor)."""
    mask, value = STATES["OPERATION ENABLED"]
    return statusword & mask == value


def is_faulted(statusword: int) -> bool:
    """Statusword shows FAULT or FAULT REACTION ACTIVE (bit 3)."""
    return bool(statusword & SW_FAULT)


# ---------------------------------------------------------------------- EMCY
def emcy_description(code: int) -> str:
    """Meaning of an EMCY error code (CiA 301 table, via canopen's ``EmcyError``)."""
    known = {0x8611: "following error", 0x2310: "continuous over-current", 0x8130: "heartbeat"}
    text = EmcyError(code, 0, b"", 0.0).get_desc()
    extra = known.get(code)
    if text and extra:
        return f"{text}: {extra}"
    return text or extra or "unknown error code"


def error_register_of(code: int) -> int:
    """The error register 0x1001 for an EMCY error code (bit 0 generic, 1 current,
    2 voltage, 3 temperature, 4 communication, 7 manufacturer)."""
    if code & 0xFF00 == 0:  # no error / error reset
        return 0
    group = code & 0xF000
    bits = 0x01
    bits |= {0x2000: 0x02, 0x3000: 0x04, 0x4000: 0x08, 0x8000: 0x10, 0xF000: 0x80}.get(group, 0)
    return bits


# ---------------------------------------------------------------------- units
@dataclass(frozen=True)
class Scaling:
    """Drive units <-> SI units of one axis.

    ``position_m = direction * counts / counts_per_metre + offset_m``;
    velocity in drive units is ``velocity_units_per_count_s`` per count/s
    (Copley: 10, i.e. 0.1 counts/s).

    Attributes
    ----------
    counts_per_metre : float
        Encoder counts per metre (1 µm encoder: 1e6).
    direction : {+1, -1}
        Sign between the drive's count direction and the apparatus axis.
    offset_m : float
        Apparatus position of count 0, m.
    velocity_units_per_count_s : float
        Drive velocity units per count/s.
    """

    counts_per_metre: float = 1e6
    direction: int = 1
    offset_m: float = 0.0
    velocity_units_per_count_s: float = 10.0

    def to_counts(self, position_m: float) -> int:
        """Encoder counts of an apparatus position in m (rounded to the nearest count)."""
        counts = round((position_m - self.offset_m) * self.counts_per_metre * self.direction)
        return check_int32(counts, "position")

    def to_metres(self, counts: int) -> float:
        """Apparatus position in m of a count value."""
        return self.direction * counts / self.counts_per_metre + self.offset_m

    def to_velocity_units(self, velocity_m_s: float) -> int:
        """Drive velocity units of a velocity in m/s."""
        scale = self.counts_per_metre * self.velocity_units_per_count_s * self.direction
        return check_int32(round(velocity_m_s * scale), "velocity")

    def to_m_s(self, units: int) -> float:
        """Velocity in m/s of drive velocity units."""
        scale = self.counts_per_metre * self.velocity_units_per_count_s * self.direction
        return units / scale


def check_int32(value: int, what: str) -> int:
    """``value`` if it fits INTEGER32, else ValueError naming ``what``."""
    if not -(2**31) <= value < 2**31:
        raise ValueError(f"{what} {value} does not fit the drive's INTEGER32")
    return value


# ---------------------------------------------------------------------- EDS
def packaged_eds() -> Path:
    """The EDS of hapticlab's emulated drive (package data ``eds/hapticlab_cia402.eds``)."""
    return Path(str(resources.files("hapticlab.devices.can") / "eds" / "hapticlab_cia402.eds"))


def resolve_eds(eds: str | None) -> Path:
    """The EDS path of an option: None is the packaged file; a relative path is relative
    to the current directory. FileNotFoundError when it does not exist."""
    path = packaged_eds() if eds is None else Path(eds).expanduser().resolve()
    if not path.is_file():
        raise FileNotFoundError(f"EDS file {str(path)!r} not found")
    return path
