"""The CAN buses of a rig: one python-can bus and canopen network per ``buses:`` entry.

A rig file names its buses once::

    buses:
      motion: {interface: virtual, channel: hapticlab-motion, bitrate: 1000000}
      ft:     {interface: socketcan, channel: can1, bitrate: 1000000}

and each CAN backend's options name the bus it sits on (``bus: motion``).
All backends on one bus share one :class:`CanBus` (``BackendContext.shared``),
which owns the python-can bus, a :class:`canopen.Network` on it (used for raw
frames too, through :meth:`CanBus.subscribe`), the SYNC producer of the
control cycle and the bus-load budget (:func:`bus_load`, with worst-case bit stuffing,
because the budget guards a deadline).

The master's end is a python-can bus like any other: ``virtual`` (python-can's
in-process interface, which connects bus instances of one process on the same
channel, in order and without loss), ``socketcand`` (a socketcand server on
127.0.0.1, e.g. the emulators in their own process, ``devices/emulated-rt.yaml``),
``socketcan`` or any other interface::

    motion: {interface: socketcand, channel: motion,
             options: {host: 127.0.0.1, port: 29536}}

(``tcp_tune`` on by default there: TCP_NODELAY, else Nagle's algorithm and the
peer's delayed ACK hold a frame up to 40 ms). What is at the other end is not
this module's business: a test's scripted bus, an emulated device, or the lab's
hardware (``docs/emulators.md``).
"""

from __future__ import annotations

import threading
import warnings
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from pydantic import BaseModel, ConfigDict, Field, model_validator

from hapticlab.config.types import integer

if TYPE_CHECKING:
    import canopen

BUS_KEY = "can_bus"
"""``BackendContext.shared`` key prefix of a master-side bus: ``("can_bus", name)``."""

WARN_LOAD = 0.70
"""Bus load above which the rig warns (fraction of the bitrate)."""

REFUSE_LOAD = 0.90
"""Bus load above which the rig refuses to start."""

NOTIFIER_CYCLE_S = 0.05
"""Receive timeout of canopen's notifier thread, s (canopen's default, 1 s, makes
every ``disconnect()`` wait up to a second)."""


class CanBusSection(BaseModel):
    """One entry of the rig's ``buses:`` section.

    Attributes
    ----------
    interface : str
        python-can interface: ``virtual`` (in-process: tests, emulated devices),
        ``socketcand`` (a socketcand server: ``options`` give ``host`` and
        ``port``; the emulators' process), ``socketcan``, ``pcan``, ``kvaser``,
        ``ixxat``, ...
    channel : str
        The interface's channel (``can0``, ``PCAN_USBBUS1``, or any name for
        ``virtual``).
    bitrate : int
        Bit/s (classic CAN: at most 1 Mbit/s).
    options : dict
        Further keyword arguments for ``can.Bus`` (e.g. ``{fd: false}``).
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    interface: str = Field("virtual", min_length=1)
    channel: str = Field(min_length=1)
    bitrate: integer(ge=10_000, le=1_000_000) = 1_000_000
    options: dict[str, Any] = Field(default_factory=dict)

    @model_validator(mode="after")
    def _socketcand_address(self):
        if self.interface == "socketcand":
            missing = [k for k in ("host", "port") if k not in self.options]
            if missing:
                raise ValueError(
                    f"a socketcand bus needs options {' and '.join(missing)} "
                    "(e.g. options: {host: 127.0.0.1, port: 29536})"
                )
        return self

    def bus_kwargs(self) -> dict[str, Any]:
        """Keyword arguments for ``can.Bus`` / ``canopen.Network.connect``."""
        kw: dict[str, Any] = {"interface": self.interface, "channel": self.channel}
        if self.interface not in ("virtual", "socketcand"):  # socketcand: the server's bus
            kw["bitrate"] = self.bitrate
        if self.interface == "socketcand":
            kw["tcp_tune"] = True  # TCP_NODELAY: no Nagle delay on each frame
        kw.update(self.options)
        return kw

    @property
    def transport(self) -> str:
        """How frames travel, in one line (``hapticlab devices check``)."""
        if self.interface == "virtual":
            return f"python-can virtual channel {self.channel!r} (in-process)"
        if self.interface == "socketcand":
            host, port = self.options.get("host"), self.options.get("port")
            return f"socketcand {self.channel!r} at {host}:{port} (TCP)"
        return f"python-can {self.interface} channel {self.channel!r}"


# ---------------------------------------------------------------------- frame budget
def frame_bits(dlc: int, extended: bool = False) -> int:
    """Bits on the wire of one classic CAN data frame, worst-case bit stuffing included.

    ``8 dlc + 47`` bits (11-bit identifier; ``8 dlc + 67`` extended), plus the
    stuff bits of the stuffed region in the worst case, ``floor((g + 8 dlc - 1) / 4)``
    with ``g = 34`` (``54`` extended) (Davis et al. 2007, "Controller Area
    Network (CAN) schedulability analysis", eq 3). An 8-byte standard frame is
    135 bits: 7407 frames/s at 1 Mbit/s.
    """
    if not 0 <= dlc <= 8:
        raise ValueError(f"classic CAN carries 0..8 data bytes, got {dlc}")
    g, overhead = (54, 67) if extended else (34, 47)
    return 8 * dlc + overhead + (g + 8 * dlc - 1) // 4


@dataclass(frozen=True)
class Traffic:
    """Frames one device puts on a bus.

    Attributes
    ----------
    device : str
    label : str
        What the frames are (``"RPDO1"``, ``"force frame"``, ``"SYNC"``).
    dlc : int
        Data bytes per frame.
    per_second : float
        Frames per second.
    """

    device: str
    label: str
    dlc: int
    per_second: float

    @property
    def bits_per_second(self) -> float:
        return frame_bits(self.dlc) * self.per_second


@dataclass
class BusLoad:
    """The computed load of one bus (:func:`bus_load`)."""

    bus: str
    bitrate: int
    traffic: list[Traffic] = field(default_factory=list)

    @property
    def bits_per_second(self) -> float:
        return sum(t.bits_per_second for t in self.traffic)

    @property
    def frames_per_second(self) -> float:
        return sum(t.per_second for t in self.traffic)

    @property
    def fraction(self) -> float:
        """Load as a fraction of the bitrate."""
        return self.bits_per_second / self.bitrate

    def by_device(self) -> dict[str, float]:
        """Bits per second per device, largest first."""
        out: dict[str, float] = {}
        for t in self.traffic:
            out[t.device] = out.get(t.device, 0.0) + t.bits_per_second
        return dict(sorted(out.items(), key=lambda kv: -kv[1]))

    def describe(self) -> str:
        """One line: load, frames/s and the devices that fill the bus."""
        parts = ", ".join(
            f"{dev} {100.0 * bits / self.bitrate:.1f} %" for dev, bits in self.by_device().items()
        )
        return (
            f"bus {self.bus!r}: {100.0 * self.fraction:.1f} % of {self.bitrate / 1e6:g} Mbit/s "
            f"({self.frames_per_second:.0f} frames/s; {parts})"
        )


class BusOverloadError(ValueError):
    """A bus would carry more than :data:`REFUSE_LOAD` of its bitrate."""


def check_load(load: BusLoad) -> str | None:
    """Refuse above 90 %, warn above 70 % (the issue's figures).

    Returns
    -------
    str or None
        The warning text when the load is above :data:`WARN_LOAD`.

    Raises
    ------
    BusOverloadError
        Above :data:`REFUSE_LOAD`, naming the devices that fill the bus.
    """
    if load.fraction > REFUSE_LOAD:
        raise BusOverloadError(
            f"{load.describe()} exceeds {100 * REFUSE_LOAD:.0f} %: lower rate_hz, "
            "decimate a device or move it to its own bus"
        )
    if load.fraction > WARN_LOAD:
        return f"{load.describe()} is above {100 * WARN_LOAD:.0f} %"
    return None


# ---------------------------------------------------------------------- master side
def bus_section(context, name: str) -> CanBusSection:
    """The ``buses:`` entry ``name`` of the rig (``context.sections["buses"]``).

    Raises
    ------
    ValueError
        No such bus; the message lists the buses the rig defines.
    """
    buses = (context.sections or {}).get("buses") or {}
    if name not in buses:
        known = ", ".join(buses) or "none (add a buses: section)"
        raise ValueError(f"unknown bus {name!r}; the rig defines: {known}")
    return buses[name]


class CanBus:
    """The master side of one bus, shared by every backend on it.

    Parameters
    ----------
    name : str
        The bus's name in the rig file.
    section : CanBusSection
    clock : Clock
        The session clock (SYNC times).
    rate_hz : float
        The control-loop rate: one SYNC per control cycle.
    network : canopen.Network, optional
        A network already on a bus, used as it is instead of connecting one to
        ``section``: a test's scripted bus, which delivers the frames it answers
        through ``network.notify`` (no receive thread).

    Attributes
    ----------
    network : canopen.Network
        Connected on construction; CANopen nodes are added to it.
    sync_count : int
        SYNCs sent so far.
    sync_time : float
        Clock time of the last SYNC, s.
    """

    def __init__(
        self,
        name: str,
        section: CanBusSection,
        clock,
        rate_hz: float,
        network: canopen.Network | None = None,
    ) -> None:
        import canopen

        self.name = name
        self.section = section
        self.clock = clock
        self.rate_hz = float(rate_hz)
        if network is None:
            network = canopen.Network()
            network.NOTIFIER_CYCLE = NOTIFIER_CYCLE_S
            network.connect(**section.bus_kwargs())
        self.network = network
        self._lock = threading.Lock()
        self._traffic: dict[tuple[str, str], Traffic] = {}
        self._sync_users: set[str] = set()
        self._consumed: dict[str, int] = {}
        self.sync_count = 0
        self.sync_time = float("nan")
        self._closed = False

    @property
    def bus(self):
        """The python-can bus."""
        return self.network.bus

    # ---- traffic
    def declare(self, device: str, label: str, dlc: int, per_second: float) -> None:
        """Declare frames ``device`` puts on this bus (for :meth:`load`); replaces a
        declaration of the same device and label."""
        self._traffic[(device, label)] = Traffic(device, label, int(dlc), float(per_second))

    def withdraw(self, device: str) -> None:
        """Forget the traffic of ``device`` (its backend is gone)."""
        for key in [k for k in self._traffic if k[0] == device]:
            del self._traffic[key]
        self._sync_users.discard(device)

    def use_sync(self, device: str) -> None:
        """``device`` is driven by this bus's SYNC (counted once per bus in the load)."""
        self._sync_users.add(device)
        self._traffic[("(bus)", "SYNC")] = Traffic("SYNC", "SYNC", 0, self.rate_hz)

    def load(self) -> BusLoad:
        """The bus's load from the declared traffic."""
        traffic = list(self._traffic.values())
        if not self._sync_users:
            traffic = [t for t in traffic if t.label != "SYNC"]
        return BusLoad(self.name, self.section.bitrate, traffic)

    # ---- frames
    def send(self, can_id: int, data: bytes | bytearray) -> None:
        """Send one 11-bit data frame."""
        self.network.send_message(can_id, bytes(data))

    def subscribe(self, can_id: int, callback) -> None:
        """Call ``callback(can_id, data, timestamp)`` on the bus's receive thread for
        every frame with this identifier (never block or send SDOs in it)."""
        self.network.subscribe(can_id, callback)

    def unsubscribe(self, can_id: int, callback=None) -> None:
        self.network.unsubscribe(can_id, callback)

    # ---- SYNC of the control cycle
    def cycle_sync(self, consumer: str) -> int:
        """The SYNC of the present control cycle for ``consumer``.

        The first device on the bus read in a cycle starts the cycle with a new
        SYNC; the others share it. A SYNC is shared with ``consumer`` only if it
        was sent after ``consumer``'s previous call and less than half a
        control period ago; otherwise (its first call, or the latest SYNC
        belongs to an earlier cycle, e.g. one another drive's state walk sent)
        a new SYNC is sent, so a device is never given last cycle's data.
        Returns the SYNC's number (1, 2, ...); the frames a device sends in
        answer to it belong to that number. See :meth:`forget`.
        """
        with self._lock:
            now = self.clock.now()
            previous = self._consumed.get(consumer)
            if (
                previous is None
                or previous >= self.sync_count
                or not now - self.sync_time < 0.5 / self.rate_hz  # also true for NaN
            ):
                self.sync_count += 1
                self.sync_time = now
                self.network.send_message(0x80, b"")
            self._consumed[consumer] = self.sync_count
            return self.sync_count

    def forget(self, consumer: str) -> None:
        """Treat ``consumer``'s next :meth:`cycle_sync` as its first (a new SYNC).

        A backend calls it when its device starts answering SYNC (NMT
        operational, a sensor started): SYNCs sent before did not reach it.
        """
        with self._lock:
            self._consumed.pop(consumer, None)

    def close(self) -> None:
        """Disconnect (idempotent)."""
        if self._closed:
            return
        self._closed = True
        try:
            self.network.disconnect()
        except Exception:  # noqa: BLE001, S110 - closing must not raise
            pass


def master_bus(context, name: str) -> CanBus:
    """The rig's shared :class:`CanBus` ``name``, connected on first use."""
    section = bus_section(context, name)
    return context.get_shared(
        (BUS_KEY, name), lambda: CanBus(name, section, context.clock, context.rate_hz)
    )


def rig_bus_loads(context) -> list[BusLoad]:
    """The load of every bus the rig's backends opened."""
    return [
        bus.load()
        for key, bus in (context.shared or {}).items()
        if isinstance(key, tuple) and key[0] == BUS_KEY
    ]


def check_rig_buses(context) -> list[str]:
    """Check every opened bus against the budget; return the warnings (also issued
    with :func:`warnings.warn`). Raises :class:`BusOverloadError` above 90 %."""
    found: list[str] = []
    for load in rig_bus_loads(context):
        message = check_load(load)
        if message is not None:
            warnings.warn(message, stacklevel=2)
            found.append(message)
    return found


__all__ = [
    "BusLoad",
    "BusOverloadError",
    "CanBus",
    "CanBusSection",
    "REFUSE_LOAD",
    "Traffic",
    "WARN_LOAD",
    "bus_section",
    "check_load",
    "check_rig_buses",
    "frame_bits",
    "master_bus",
    "rig_bus_loads",
]
