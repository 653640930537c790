"""A scripted CAN bus for protocol tests: exact frame pairs, as PyMeasure's ``expected_protocol``.

A :class:`ScriptedBus` is a python-can bus that expects an exact sequence of
exchanges, each a frame the backend must send and the frames the device
answers with (identifier and data bytes). Each answer is delivered at once,
on the sending thread, through the canopen network's ``notify`` (no receive
thread, no emulator, no world, no sleep), so a backend that waits for an
answer finds it already there. Any frame sent out of order or beyond the
script fails the test (raised at the send, and again at :meth:`ScriptedBus.done`,
in case the backend swallowed it); an exchange left over fails
:meth:`ScriptedBus.done`.

The frame builders below encode CiA 301 (CANopen application layer) by hand,
so a test's bytes come from the specification, not from the code under test.
"""

from __future__ import annotations

import struct
from collections import deque
from collections.abc import Iterable, Sequence

import can
import canopen

from hapticlab.clock import SimulatedClock
from hapticlab.devices.can.bus import BUS_KEY, CanBus, CanBusSection
from hapticlab.devices.can.sniffer import Frame
from hapticlab.devices.registry import BackendContext

Exchange = tuple[Frame, Sequence[Frame]]
"""A frame the backend sends and the frames answering it."""


class ScriptedBus(can.BusABC):
    """A python-can bus that plays a script of exchanges (see the module docstring).

    Parameters
    ----------
    script : iterable of (Frame, sequence of Frame)
        The exchanges expected first (more with :meth:`expect`).

    Attributes
    ----------
    network : canopen.Network
        A canopen network on this bus (never connected: no notifier thread);
        answers reach the backend through its subscribers.
    sent : list of Frame
        Every frame the backend sent, in order.
    """

    def __init__(self, script: Iterable[Exchange] = ()) -> None:
        super().__init__(channel="scripted")
        self.channel_info = "scripted bus"
        self.network = canopen.Network(self)
        self.sent: list[Frame] = []
        self._script: deque[Exchange] = deque()
        self._errors: list[str] = []
        self._time = 0.0
        self.expect(script)

    # ------------------------------------------------------------------ script
    def expect(self, script: Iterable[Exchange]) -> ScriptedBus:
        """Append exchanges to the script."""
        for sent, replies in script:
            self._script.append((Frame(sent.can_id, bytes(sent.data)), tuple(replies)))
        return self

    def deliver(self, *frames: Frame) -> None:
        """Frames the device sends on its own (a heartbeat, an EMCY), delivered now."""
        for frame in frames:
            self._time += 1e-6
            self.network.notify(frame.can_id, bytearray(frame.data), self._time)

    @property
    def pending(self) -> list[Exchange]:
        """The exchanges not played yet."""
        return list(self._script)

    def done(self) -> None:
        """Fail unless every exchange was played and no frame was unexpected."""
        problems = list(self._errors)
        if self._script:
            left = "\n  ".join(f"{s!r} -> {list(r)!r}" for s, r in self._script)
            problems.append(f"{len(self._script)} expected frame(s) never sent:\n  {left}")
        self._errors.clear()
        self._script.clear()
        assert not problems, "\n".join(problems)

    # ------------------------------------------------------------------ python-can
    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        frame = Frame(msg.arbitration_id, bytes(msg.data))
        self.sent.append(frame)
        if not self._script:
            self._fail(f"unexpected frame {frame!r}: the script is finished")
        expected, replies = self._script[0]
        if frame != expected:
            self._fail(f"frame {len(self.sent)}: sent {frame!r}, the script expects {expected!r}")
        self._script.popleft()
        self.deliver(*replies)

    def _fail(self, message: str) -> None:
        self._errors.append(message)
        raise AssertionError(message)

    def _recv_internal(self, timeout: float | None):
        return None, False

    # ------------------------------------------------------------------ context manager
    def __enter__(self) -> ScriptedBus:
        return self

    def __exit__(self, kind, value, traceback) -> None:
        self.shutdown()
        if kind is None:
            self.done()


def scripted_context(
    bus: ScriptedBus, device: str, rate_hz: float = 1000.0, name: str = "motion"
) -> BackendContext:
    """A backend context whose bus ``name`` is ``bus`` (a simulated clock at 0 s)."""
    clock = SimulatedClock()
    section = CanBusSection(channel=f"scripted-{name}")
    master = CanBus(name, section, clock, rate_hz, network=bus.network)
    return BackendContext(
        clock, device, rate_hz, {"buses": {name: section}}, {(BUS_KEY, name): master}
    )


# ---------------------------------------------------------------------- CiA 301 frames
SYNC = Frame(0x080, b"")
"""The SYNC object (CiA 301: COB-ID 0x080, no data)."""


def nmt(command: int, node: int) -> Frame:
    """An NMT node-control command (CiA 301: COB-ID 0, command specifier, node id)."""
    return Frame(0x000, bytes([command, node]))


def bootup(node: int) -> Frame:
    """The boot-up message (CiA 301: COB-ID 0x700 + node, one data byte 0)."""
    return Frame(0x700 + node, b"\x00")


def sdo_upload(node: int, index: int, sub: int, value: bytes) -> list[Exchange]:
    """An expedited SDO upload (CiA 301, initiate upload): request ``0x40`` and the response
    ``0x43 | n << 2`` (e = s = 1, n bytes not holding data) carrying ``value``."""
    head = struct.pack("<HB", index, sub)
    response = bytes([0x43 | (4 - len(value)) << 2]) + head + value.ljust(4, b"\0")
    return [(Frame(0x600 + node, b"\x40" + head + bytes(4)), [Frame(0x580 + node, response)])]


def sdo_download(node: int, index: int, sub: int, value: bytes) -> list[Exchange]:
    """An expedited SDO download (CiA 301, initiate download): request ``0x23 | n << 2`` carrying
    ``value`` and the response ``0x60``."""
    head = struct.pack("<HB", index, sub)
    request = bytes([0x23 | (4 - len(value)) << 2]) + head + value.ljust(4, b"\0")
    return [(Frame(0x600 + node, request), [Frame(0x580 + node, b"\x60" + head + bytes(4))])]


def sdo_abort(node: int, index: int, sub: int, code: int) -> Frame:
    """An SDO abort transfer (CiA 301): ``0x80``, multiplexer, abort code."""
    return Frame(0x580 + node, b"\x80" + struct.pack("<HBI", index, sub, code))


def pdo_mapping(
    node: int, comm: int, cob_id: int, entries: Sequence[int], rtr_off: bool
) -> list[Exchange]:
    """Writing one PDO's mapping by SDO, the procedure of CiA 301 for PDO mapping (communication
    record ``comm``, mapping ``comm + 0x200``): invalidate the COB-ID (bit 31),
    transmission type 1 (synchronous, every SYNC), mapping count 0, the entries
    (index << 16 | sub-index << 8 | bits), the count, and the COB-ID valid again
    (only for a PDO that maps something). ``rtr_off`` sets bit 30 (no RTR) of a TPDO."""
    rtr = 0x40000000 if rtr_off else 0
    u8, u32 = struct.Struct("<B").pack, struct.Struct("<I").pack
    out = sdo_download(node, comm, 1, u32(0x80000000 | rtr | cob_id))
    out += sdo_download(node, comm, 2, u8(1))
    out += sdo_download(node, comm + 0x200, 0, u8(0))
    for sub, entry in enumerate(entries, 1):
        out += sdo_download(node, comm + 0x200, sub, u32(entry))
    out += sdo_download(node, comm + 0x200, 0, u8(len(entries)))
    if entries:
        out += sdo_download(node, comm, 1, u32(rtr | cob_id))
    return out


__all__ = [
    "SYNC",
    "Exchange",
    "Frame",
    "ScriptedBus",
    "bootup",
    "nmt",
    "pdo_mapping",
    "scripted_context",
    "sdo_abort",
    "sdo_download",
    "sdo_upload",
]
