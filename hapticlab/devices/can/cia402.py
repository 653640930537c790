"""``Cia402StageBackend``: a linear stage driven by a CiA 402 servo drive over CANopen.

The drive runs in cyclic synchronous position mode (CSP, 0x6060 = 8). Each
control cycle, :meth:`~Cia402StageBackend.read` sends (or shares) the bus's
SYNC and waits for the synchronous TPDOs that answer it;
:meth:`~Cia402StageBackend.write_setpoint` puts the target position (0x607A)
and, when mapped, the velocity offset (0x60B1) into the synchronous RPDOs,
which the drive applies at the next SYNC. Configuration (identity, heartbeat,
cycle period, PDO mapping, modes) goes by SDO, never from a bus callback.

canopen's ``BaseNode402`` is the node object (object dictionary, SDO client,
PDO maps, NMT, EMCY), but its power-state walk is not used: with
SYNC-driven PDOs it neither sends the controlword RPDO (it takes a
transmission type 1 RPDO to be sent periodically by someone else) nor gets a
statusword TPDO (nobody sends SYNC while it waits), so it times out. The walk
here sends the controlword, one SYNC per step, and reads the answer.
See ``docs/devices-canopen.md``.
"""

from __future__ import annotations

import contextlib
import struct
import threading
import time

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from hapticlab.config.types import NodeId, Timeout, int_choice, integer, real
from hapticlab.devices.can import cia402_objects as co
from hapticlab.devices.can.bus import master_bus
from hapticlab.devices.readings import StageFeedback
from hapticlab.devices.registry import BackendContext

NMT_OPERATIONAL = 0x01
NMT_STOP = 0x02
NMT_PRE_OPERATIONAL = 0x80
NMT_RESET_COMMUNICATION = 0x82

OFF_STATES = ("SWITCH ON DISABLED", "NOT READY TO SWITCH ON", "FAULT", "FAULT REACTION ACTIVE")
"""States in which the power stage is off: the goal of :meth:`Cia402StageBackend.disable`."""

MAX_PDOS = 4
"""PDOs per direction of the predefined connection set (CiA 301)."""

NODES_KEY = "cia402_nodes"
"""``BackendContext.shared`` key prefix: node IDs in use per bus."""


class Cia402Error(RuntimeError):
    """The drive did not do what was asked; the message says what and where."""


# ---------------------------------------------------------------------- options
def _check_pdos(pdos: list[list[str]], direction: str) -> list[list[str]]:
    label = "RPDO" if direction == "rx" else "TPDO"
    if not 1 <= len(pdos) <= MAX_PDOS:
        raise ValueError(f"give 1 to {MAX_PDOS} {label}s, got {len(pdos)}")
    seen: set[str] = set()
    for number, names in enumerate(pdos, 1):
        if not names:
            raise ValueError(f"{label}{number} maps no object")
        for name in names:
            obj = co.PDO_OBJECTS.get(name)
            if obj is None:
                known = ", ".join(o for o, v in co.PDO_OBJECTS.items() if v.direction == direction)
                raise ValueError(f"{label}{number}: unknown object {name!r}; known: {known}")
            if obj.direction != direction:
                other = "drive" if direction == "rx" else "master"
                raise ValueError(
                    f"{label}{number}: {name} (0x{obj.index:04X}) is sent by the {other}, "
                    f"it cannot be in an {label}"
                )
            if name in seen:
                raise ValueError(f"{label}{number}: {name} is mapped twice")
            seen.add(name)
        size = sum(co.PDO_OBJECTS[n].bits for n in names) // 8
        if size > 8:
            raise ValueError(
                f"{label}{number} {names} needs {size} bytes; a CAN frame carries at most 8"
            )
    return pdos


class Cia402StageBackend:
    """One axis of the manipulandum on a CiA 402 drive (Copley or the emulator).

    Parameters
    ----------
    options : Cia402StageBackend.Options
    context : BackendContext
        Clock, device name, ``rate_hz`` (one SYNC per control cycle) and the
        rig's ``buses`` section.

    Notes
    -----
    Construction only gets the shared :class:`~hapticlab.devices.can.bus.CanBus`
    and declares the PDO, SYNC and heartbeat traffic for the bus-load budget;
    nothing is sent before :meth:`configure`.
    """

    model = "CiA 402 servo drive"

    class Options(BaseModel):
        """Options of a CiA 402 stage (``backend: canopen_cia402``).

        Attributes
        ----------
        bus : str
            The rig's ``buses:`` entry the drive is on.
        node_id : int
            CANopen node ID, 1-127.
        eds : str or None
            EDS of the drive; None: the packaged ``hapticlab_cia402.eds``. A
            relative path is relative to the current directory.
        counts_per_metre : float
            Encoder counts per metre (1 µm encoder: 1e6).
        direction : {1, -1}
            ``position_m = direction * counts / counts_per_metre + offset_m``.
        offset_m : float
            Apparatus position of count 0, m.
        velocity_units_per_count_s : float
            Drive velocity units per count/s (Copley: 10, i.e. 0.1 counts/s).
        rpdo, tpdo : list of lists of str
            The objects of each RPDO (master to drive) and TPDO (drive to
            master), in order: ``controlword``, ``target_position``,
            ``velocity_offset`` / ``statusword``, ``position_actual``,
            ``velocity_actual``, ``following_error``. At most 8 bytes per PDO.
        heartbeat_ms : int
            Producer heartbeat time written to the drive's 0x1017, ms.
        heartbeat_timeout_factor : float
            The drive is lost after this many heartbeat periods without one
            (wall time).
        sdo_timeout_s : float
            SDO response timeout, s.
        sync_wait_s : float
            Longest wait (wall time) for the TPDOs answering a SYNC, s: of
            the enable walk's steps, and the cap of :meth:`read`'s wait,
            ``min(sync_wait_s, realtime_wait_fraction / rate_hz)``.
        realtime_wait_fraction : float
            Fraction of the control period that :meth:`read` may wait for
            its TPDOs: a missing answer must not stall the control loop (the
            supervisor's staleness check then trips). The name is the
            control loop's real-time deadline; the backend never asks which
            clock runs (an emulated rig on a simulated clock delivers the
            answers before the SYNC's send returns, ``docs/emulators.md``).
        boot_timeout_s : float
            Wait for the boot-up message after NMT reset communication, s.
        state_timeout_s : float
            Limit of a power-state walk or a mode change (wall time), s.
        homing_method : int
            CiA 402 homing method 0x6098 (35: the current position).
        homing_timeout_s : float
            Limit of :meth:`home`, s.
        following_error_window_m : float or None
            Following error window 0x6065, m (None: monitoring off).
        setpoint_delay_periods : int
            SYNCs from an RPDO to the drive applying its target (1: a synchronous
            RPDO acts at the next SYNC; a drive that buffers its interpolation
            input takes more). The admittance leads by this many periods (D36).
        """

        model_config = ConfigDict(extra="forbid", frozen=True)

        bus: str = Field(min_length=1)
        node_id: NodeId
        eds: str | None = None
        counts_per_metre: real(ge=1.0, le=1e12) = 1e6
        direction: int_choice(1, -1) = 1
        offset_m: real(ge=-2.0, le=2.0) = 0.0
        velocity_units_per_count_s: real(ge=1e-6, le=1e6) = 10.0
        rpdo: list[list[str]] = Field(default_factory=lambda: [["controlword", "target_position"]])
        tpdo: list[list[str]] = Field(default_factory=lambda: [["statusword", "position_actual"]])
        heartbeat_ms: integer(ge=1, le=0xFFFF) = 100
        heartbeat_timeout_factor: real(gt=1.0, le=100.0) = 3.0
        sdo_timeout_s: Timeout = 0.3
        sync_wait_s: Timeout = 0.2
        realtime_wait_fraction: real(gt=0.0, le=1.0) = 0.5
        boot_timeout_s: Timeout = 2.0
        state_timeout_s: Timeout = 1.0
        homing_method: integer(ge=-128, le=127) = 35
        homing_timeout_s: Timeout = 10.0
        following_error_window_m: real(gt=0.0, le=1.0) | None = 0.005
        setpoint_delay_periods: integer(ge=1, le=8) = 1

        @field_validator("rpdo")
        @classmethod
        def _rpdo(cls, v):
            return _check_pdos(v, "rx")

        @field_validator("tpdo")
        @classmethod
        def _tpdo(cls, v):
            return _check_pdos(v, "tx")

        @model_validator(mode="after")
        def _required(self):
            mapped_rx = {n for names in self.rpdo for n in names}
            mapped_tx = {n for names in self.tpdo for n in names}
            if "target_position" not in mapped_rx:
                raise ValueError("target_position must be in an RPDO (CSP sets it every cycle)")
            for name in ("statusword", "position_actual"):
                if name not in mapped_tx:
                    raise ValueError(f"{name} must be in a TPDO (read() reports it every cycle)")
            return self

    def __init__(self, options: Options, context: BackendContext) -> None:
        self.options = options
        self.context = context
        self.clock = context.clock
        self.device = context.device
        self.node_id = int(options.node_id)
        self.label = f"drive {self.device} (node {self.node_id})"
        self.scaling = co.Scaling(
            options.counts_per_metre,
            options.direction,
            options.offset_m,
            options.velocity_units_per_count_s,
        )
        self.eds_path = co.resolve_eds(options.eds)
        self._rx = [co.PdoLayout(co.PDO_OBJECTS[n].index for n in names) for names in options.rpdo]
        self._tx = [co.PdoLayout(co.PDO_OBJECTS[n].index for n in names) for names in options.tpdo]
        self._pos_tpdo = next(i for i, p in enumerate(self._tx) if co.POSITION_ACTUAL in p.indices)
        self._velocity_mapped = any(co.VELOCITY_ACTUAL in p.indices for p in self._tx)
        self._offset_mapped = any(co.VELOCITY_OFFSET in p.indices for p in self._rx)
        self._controlword_mapped = any(co.CONTROLWORD in p.indices for p in self._rx)
        self.bus = master_bus(context, options.bus)
        self.setpoint_delay_s = int(options.setpoint_delay_periods) / float(context.rate_hz)
        """A synchronous RPDO (transmission type 1) is applied at the next SYNC: one
        control period after :meth:`write_setpoint`, or ``setpoint_delay_periods``
        (the admittance leads by it)."""
        self._claim_node_id()
        self._declare_traffic()
        self.node = None
        self._cond = threading.Condition()
        self._booted = threading.Event()
        self._operational = False
        self._monitoring = False
        self._answered = False
        self._rpdo_out: list[tuple[int, co.PdoLayout]] = []
        self._tpdo_by_cob: dict[int, int] = {}
        self.heartbeat_clock = time.monotonic
        """The wall clock of the heartbeat monitor, s (a protocol test gives a scripted
        one)."""
        self._reset_cyclic()
        self._clear_latches()

    # ------------------------------------------------------------------ construction
    def _claim_node_id(self) -> None:
        used = self.context.get_shared((NODES_KEY, self.options.bus), dict)
        other = used.get(self.node_id)
        if other is not None and other != self.device:
            raise ValueError(
                f"node {self.node_id} on bus {self.options.bus!r} is already used by {other}"
            )
        used[self.node_id] = self.device

    def _declare_traffic(self) -> None:
        """PDOs at the loop rate, the SYNC, the heartbeat (for the bus-load budget)."""
        rate = float(self.context.rate_hz)
        for number, layout in enumerate(self._rx, 1):
            self.bus.declare(self.device, f"RPDO{number}", layout.size, rate)
        for number, layout in enumerate(self._tx, 1):
            self.bus.declare(self.device, f"TPDO{number}", layout.size, rate)
        self.bus.declare(self.device, "heartbeat", 1, 1000.0 / self.options.heartbeat_ms)
        self.bus.use_sync(self.device)

    def _reset_cyclic(self) -> None:
        """Process data as known before the first TPDO."""
        self._rx_values = {co.CONTROLWORD: 0, co.TARGET_POSITION: 0, co.VELOCITY_OFFSET: 0}
        self._tx_values = {co.STATUSWORD: 0, co.POSITION_ACTUAL: 0, co.VELOCITY_ACTUAL: 0}
        self._tx_tag = [0] * len(self._tx)
        self._tx_time = [0.0] * len(self._tx)
        self._seen = (0, 0, 0.0)  # (tag, counts, SYNC time) of the last sample read() used
        self._velocity = 0.0

    def _clear_latches(self) -> None:
        self._emcy_text: str | None = None
        self._lost_text: str | None = None
        self._last_heartbeat = self.heartbeat_clock()
        self._hb_checked = self._last_heartbeat  # the previous heartbeat check
        self._hb_silence = 0.0  # silence observed up to it, s

    # ------------------------------------------------------------------ SDO helpers
    @contextlib.contextmanager
    def _talk(self, what: str):
        """Turn canopen's SDO errors inside into :class:`Cia402Error` naming ``what``."""
        from canopen.sdo import SdoAbortedError, SdoCommunicationError

        try:
            yield
        except SdoCommunicationError as exc:
            timeout = self.options.sdo_timeout_s
            raise Cia402Error(f"{what} timed out after {timeout:g} s ({exc})") from exc
        except SdoAbortedError as exc:
            raise Cia402Error(f"{what} was refused by the drive: {exc}") from exc

    def _variable(self, index: int, subindex: int):
        from canopen.objectdictionary import ODVariable

        obj = self.node.sdo[index]
        whole = isinstance(self.node.object_dictionary[index], ODVariable)
        return obj if whole else obj[subindex]

    @staticmethod
    def _where(index: int, subindex: int) -> str:
        return f"0x{index:04X}" + (f":{subindex:02X}" if subindex else "")

    def _sdo_read(self, index: int, what: str, subindex: int = 0):
        where = self._where(index, subindex)
        with self._talk(f"SDO read {where} ({what}) from node {self.node_id}"):
            return self._variable(index, subindex).raw

    def _sdo_write(self, index: int, value, what: str, subindex: int = 0) -> None:
        where = self._where(index, subindex)
        with self._talk(f"SDO write {where} ({what}) to node {self.node_id}"):
            self._variable(index, subindex).raw = value

    # ------------------------------------------------------------------ bus callbacks
    def _on_tpdo(self, can_id: int, data, timestamp: float) -> None:
        """A TPDO (bus thread): decode, tag with the SYNC it answers, wake read()."""
        number = self._tpdo_by_cob.get(can_id)
        if number is None:
            return
        try:
            values = self._tx[number].unpack(data)
        except struct.error:
            return
        bus = self.bus
        tag, sync_time = bus.sync_count, bus.sync_time
        with self._cond:
            self._tx_values.update(values)
            self._tx_tag[number] = tag
            self._tx_time[number] = sync_time
            self._cond.notify_all()

    def _on_heartbeat(self, state: int) -> None:
        self._last_heartbeat = self.heartbeat_clock()
        if state == 0:  # boot-up message
            if self._monitoring and self._lost_text is None:
                self._lost_text = f"{self.label}: the drive rebooted (boot-up message)"
            self._booted.set()

    def _on_emcy(self, entry) -> None:
        if entry.code & 0xFF00 == 0:  # error reset: the latch stays until reset_fault()
            return
        text = (
            f"{self.label}: EMCY 0x{entry.code:04X} ({co.emcy_description(entry.code)}), "
            f"error register 0x{entry.register:02X}"
        )
        with self._cond:
            if self._emcy_text is None:
                self._emcy_text = text

    # ------------------------------------------------------------------ node
    def _add_node(self) -> None:
        import canopen

        node = canopen.BaseNode402(self.node_id, str(self.eds_path))
        node.sdo.RESPONSE_TIMEOUT = self.options.sdo_timeout_s
        self.bus.network.add_node(node)
        node.nmt.add_heartbeat_callback(self._on_heartbeat)
        node.emcy.add_callback(self._on_emcy)
        self.node = node

    def _remove_node(self) -> None:
        node, self.node = self.node, None
        self._operational = self._monitoring = False
        if node is None:
            return
        network = self.bus.network
        for cob_id in list(self._tpdo_by_cob):
            with contextlib.suppress(KeyError, ValueError):
                network.unsubscribe(cob_id, self._on_tpdo)
        for pdo_map in [*node.rpdo.map.values(), *node.tpdo.map.values()]:
            if pdo_map.enabled and pdo_map.cob_id is not None:
                with contextlib.suppress(KeyError, ValueError):
                    network.unsubscribe(pdo_map.cob_id, pdo_map.on_message)
        self._tpdo_by_cob = {}
        self._rpdo_out = []
        with contextlib.suppress(Exception):
            del network[self.node_id]

    def _nmt(self, code: int) -> None:
        self.node.nmt.send_command(code)

    # ------------------------------------------------------------------ configure
    def configure(self) -> dict[str, str]:
        """Boot the node, read its identity, set heartbeat, cycle period and PDOs,
        enter NMT OPERATIONAL.

        Returns
        -------
        dict
            vendor, model, vendor_id, product_code, revision, serial, node_id, eds.
        """
        if self.node is not None:
            self._remove_node()
        self._add_node()
        try:
            self._boot()
            identity = self._identify()
            self._write_parameters()
            self._map_pdos()
            self._nmt(NMT_OPERATIONAL)
        except BaseException:
            self._remove_node()
            raise
        self.bus.forget(self.device)  # SYNCs sent so far did not reach it
        self._operational = True
        self._reset_cyclic()
        self._clear_latches()
        self._monitoring = True
        return identity

    def _boot(self) -> None:
        """NMT reset communication, then wait for the boot-up message (CiA 301)."""
        self._booted.clear()
        self._nmt(NMT_RESET_COMMUNICATION)
        if not self._booted.wait(self.options.boot_timeout_s):
            raise Cia402Error(
                f"{self.label}: no boot-up message within {self.options.boot_timeout_s:g} s "
                f"after NMT reset communication (is it powered and on bus {self.options.bus!r}?)"
            )

    def _identify(self) -> dict[str, str]:
        device_type = self._sdo_read(co.DEVICE_TYPE, "device type")
        if device_type & 0xFFFF != 402:
            raise Cia402Error(
                f"{self.label} is not a CiA 402 drive (device type 0x1000 = 0x{device_type:08X})"
            )
        fields = ("vendor-ID", "product code", "revision number", "serial number")
        ids = [self._sdo_read(co.IDENTITY, what, sub) for sub, what in enumerate(fields, 1)]
        modes = self._sdo_read(co.SUPPORTED_MODES, "supported drive modes")
        if not modes & co.SUPPORTS_CSP:
            raise Cia402Error(
                f"{self.label} does not support cyclic synchronous position mode "
                f"(0x6502 = 0x{modes:08X}, bit 7 clear)"
            )
        name = self._device_name()
        return {
            "vendor": f"0x{ids[0]:08X}",
            "model": name or f"product 0x{ids[1]:08X}",
            "vendor_id": f"0x{ids[0]:08X}",
            "product_code": f"0x{ids[1]:08X}",
            "revision": f"0x{ids[2]:08X}",
            "serial": str(ids[3]),
            "node_id": str(self.node_id),
            "eds": str(self.eds_path),
        }

    def _device_name(self) -> str:
        """Manufacturer device name 0x1008 ('' when the drive has none)."""
        from canopen.sdo import SdoAbortedError

        if co.DEVICE_NAME not in self.node.object_dictionary:
            return ""
        try:
            return str(self._sdo_read(co.DEVICE_NAME, "manufacturer device name"))
        except Cia402Error as exc:
            if isinstance(exc.__cause__, SdoAbortedError):
                return ""
            raise

    def _write_parameters(self) -> None:
        o = self.options
        self._sdo_write(co.PRODUCER_HEARTBEAT, o.heartbeat_ms, "producer heartbeat time")
        period_us = round(1e6 / float(self.context.rate_hz))
        self._sdo_write(co.CYCLE_PERIOD, period_us, "communication cycle period")
        window = o.following_error_window_m
        counts = co.FOLLOWING_ERROR_OFF
        if window is not None:
            counts = min(round(window * o.counts_per_metre), co.FOLLOWING_ERROR_OFF - 1)
        self._sdo_write(co.FOLLOWING_ERROR_WINDOW, counts, "following error window")

    def _map_pdos(self) -> None:
        """Write the RPDO and TPDO mappings of the options; unused PDOs are disabled."""
        node = self.node
        for maps, pdos, label in (
            (node.rpdo.map, self.options.rpdo, "RPDO"),
            (node.tpdo.map, self.options.tpdo, "TPDO"),
        ):
            if len(pdos) > len(maps):
                raise Cia402Error(
                    f"{self.label}: {len(pdos)} {label}s asked, the EDS {self.eds_path.name} "
                    f"describes {len(maps)}"
                )
            for number, pdo_map in maps.items():
                names = pdos[number - 1] if number <= len(pdos) else []
                self._save_map(pdo_map, names, f"{label}{number}", label == "TPDO")
        self._rpdo_out = [
            (node.rpdo.map[n].cob_id & 0x7FF, layout) for n, layout in enumerate(self._rx, 1)
        ]
        self._tpdo_by_cob = {
            node.tpdo.map[n].cob_id & 0x7FF: n - 1 for n in range(1, len(self._tx) + 1)
        }
        for cob_id in self._tpdo_by_cob:
            self.bus.subscribe(cob_id, self._on_tpdo)

    def _save_map(self, pdo_map, names: list[str], label: str, transmit: bool) -> None:
        """Disable the PDO, write its mapping and transmission type 1, enable it
        (canopen ``PdoMap.save``: 0x14xx/0x18xx sub-indices 1 and 2, 0x16xx/0x1Axx)."""
        pdo_map.clear()
        for name in names:
            obj = co.PDO_OBJECTS[name]
            if pdo_map.add_variable(obj.index) is None:
                raise Cia402Error(
                    f"{self.label}: {name} (0x{obj.index:04X}) is not in the EDS {self.eds_path}"
                )
        pdo_map.cob_id = pdo_map.predefined_cob_id
        pdo_map.trans_type = 1  # synchronous: acted on / sent at every SYNC
        pdo_map.enabled = bool(names)
        pdo_map.rtr_allowed = not transmit
        comm = pdo_map.com_record.od.index
        mapping = pdo_map.map_array.od.index
        what = f"writing {label} (0x{comm:04X}/0x{mapping:04X}) to node {self.node_id}"
        with self._talk(what):
            pdo_map.save()

    # ------------------------------------------------------------------ activate
    def activate(self) -> None:
        """Cyclic synchronous position mode (0x6060 = 8, confirmed in 0x6061) by SDO."""
        self._require_node("activate")
        self._set_mode(co.MODE_CSP, "cyclic synchronous position")

    def _set_mode(self, mode: int, name: str) -> None:
        self._sdo_write(co.MODES_OF_OPERATION, mode, f"modes of operation = {mode} ({name})")
        deadline = time.monotonic() + self.options.state_timeout_s
        while True:
            shown = self._sdo_read(co.MODES_DISPLAY, "modes of operation display")
            if shown == mode:
                return
            if time.monotonic() > deadline:
                raise Cia402Error(
                    f"{self.label} did not confirm mode {mode} ({name}): 0x6061 = {shown} "
                    f"after {self.options.state_timeout_s:g} s"
                )
            time.sleep(0.001)

    def deactivate(self) -> None:
        """Disable, then NMT PRE-OPERATIONAL (no PDOs)."""
        if self.node is None:
            return
        try:
            self.disable()
        finally:
            with contextlib.suppress(Exception):
                self._nmt(NMT_PRE_OPERATIONAL)
            self._operational = False

    def cleanup(self) -> None:
        """Disable (best effort), NMT STOPPED, remove the node from the network."""
        if self.node is None:
            return
        with contextlib.suppress(Exception):
            self.disable()
        with contextlib.suppress(Exception):
            self._nmt(NMT_STOP)
        self._remove_node()

    def _require_node(self, action: str) -> None:
        if self.node is None:
            raise Cia402Error(f"{self.label}: cannot {action} before configure")

    # ------------------------------------------------------------------ cyclic
    def _cycle(self, wait_s: float) -> bool:
        """This cycle's SYNC (:meth:`CanBus.cycle_sync`) and the wait for the TPDOs
        answering it; False when they did not all arrive within ``wait_s``."""
        n = self.bus.cycle_sync(self.device)
        tags = self._tx_tag
        with self._cond:
            return self._cond.wait_for(lambda: min(tags) >= n, wait_s)

    def _read_wait(self) -> float:
        """Wall time :meth:`read` waits for its TPDOs: a fraction of the control period."""
        o = self.options
        return min(o.sync_wait_s, o.realtime_wait_fraction / float(self.context.rate_hz))

    def _transmit(self, only: int | None = None) -> None:
        """Send the RPDOs (only those mapping object ``only`` when given)."""
        rx = self._rx_values
        for cob_id, layout in self._rpdo_out:
            if only is None or only in layout.indices:
                self.bus.send(cob_id, layout.pack(rx))

    def write_setpoint(self, position_m: float, velocity_m_s: float) -> None:
        """Target position 0x607A (and velocity offset 0x60B1 when mapped) by RPDO;
        the drive applies it at the next SYNC."""
        if not self._operational:
            raise Cia402Error(f"{self.label}: not operational (configure first)")
        self._rx_values[co.TARGET_POSITION] = self.scaling.to_counts(position_m)
        if self._offset_mapped:
            self._rx_values[co.VELOCITY_OFFSET] = self.scaling.to_velocity_units(velocity_m_s)
        self._transmit()

    def read(self) -> StageFeedback:
        """Send or share this cycle's SYNC, wait for its TPDOs, report them in SI units.

        A TPDO that does not come within the wait leaves the previous values
        and their (older) timestamp: the staleness check of the safety
        supervisor then trips.
        """
        if not self._operational:
            raise Cia402Error(f"{self.label}: not operational (configure first)")
        self._cycle(self._read_wait())
        with self._cond:
            values = self._tx_values
            statusword = values[co.STATUSWORD]
            counts = values[co.POSITION_ACTUAL]
            raw_velocity = values[co.VELOCITY_ACTUAL]
            tag = self._tx_tag[self._pos_tpdo]
            stamp = self._tx_time[self._pos_tpdo]
        position = self.scaling.to_metres(counts)
        if self._velocity_mapped:
            velocity = self.scaling.to_m_s(raw_velocity)
        else:
            velocity = self._differentiate(tag, counts, stamp)
        return StageFeedback(
            position, velocity, co.is_enabled(statusword), self._fault(statusword), stamp
        )

    def _differentiate(self, tag: int, counts: int, stamp: float) -> float:
        """Velocity from the positions of two SYNCs: difference over the SYNC times."""
        last_tag, last_counts, last_stamp = self._seen
        if tag != last_tag:
            if stamp > last_stamp and last_tag:
                step = self.scaling.to_metres(counts) - self.scaling.to_metres(last_counts)
                self._velocity = step / (stamp - last_stamp)
            self._seen = (tag, counts, stamp)
        return self._velocity

    def _fault(self, statusword: int) -> str | None:
        """The fault text of this reading: EMCY, statusword fault bit, heartbeat loss."""
        parts = []
        if self._emcy_text is not None:
            parts.append(self._emcy_text)
        elif co.is_faulted(statusword):
            parts.append(
                f"{self.label}: drive in {co.state_of(statusword)} (statusword 0x{statusword:04X})"
            )
        lost = self._heartbeat_lost()
        if lost is not None:
            parts.append(lost)
        return "; ".join(parts) if parts else None

    def _heartbeat_lost(self) -> str | None:
        """The heartbeat-loss text once the drive was silent too long, as observed.

        The silence is counted between this method's calls (every read), each
        interval at most one heartbeat period: a longer interval is a gap in which
        this process did not run (a busy host, a paused loop), and a heartbeat the
        drive sent then may not have been received yet. A drive that stops while
        it is read every control cycle is declared lost as soon as the silence
        exceeds ``heartbeat_timeout_factor`` periods, as before.
        """
        if self._lost_text is None and self._monitoring:
            now = self.heartbeat_clock()
            period = self.options.heartbeat_ms / 1000.0
            last = self._last_heartbeat
            interval = min(now - self._hb_checked, period)
            if last >= self._hb_checked:  # a heartbeat since the previous check
                silent = min(now - last, interval)
            else:
                silent = min(self._hb_silence + interval, now - last)
            self._hb_silence = silent
            self._hb_checked = now
            if silent > self.options.heartbeat_timeout_factor * period:
                self._lost_text = f"{self.label}: heartbeat lost for {1e3 * silent:.0f} ms"
        return self._lost_text

    # ------------------------------------------------------------------ power state machine
    def _statusword(self) -> int:
        """The statusword after one SYNC (operational) or by SDO; ``_answered`` tells
        whether the TPDOs answered that SYNC."""
        if self._operational:
            self._answered = self._cycle(self.options.sync_wait_s)
            return self._tx_values[co.STATUSWORD]
        self._answered = True
        return self._sdo_read(co.STATUSWORD, "statusword")

    def _controlword(self, value: int) -> None:
        """Command the drive: by RPDO (applied at the next SYNC) when operational and the
        controlword is mapped, else by SDO (applied at once)."""
        self._rx_values[co.CONTROLWORD] = value
        if self._operational and self._controlword_mapped:
            self._transmit(only=co.CONTROLWORD)
        else:
            self._sdo_write(co.CONTROLWORD, value, f"controlword 0x{value:04X}")

    @staticmethod
    def _command_towards(state: str, target: str) -> int | None:
        """Controlword of the next transition from ``state`` towards ``target``
        (canopen's CiA 402 transition table); None: wait (automatic transitions)."""
        from canopen.profiles.p402 import State402

        table = State402.TRANSITIONTABLE
        if (state, target) in table:
            return table[(state, target)]
        step = State402.next_state_indirect(state)
        if step is None or (state, step) not in table:
            return None
        return table[(state, step)]

    def _walk(self, target: str) -> None:
        """Controlword, SYNC, statusword, until ``target`` (or a clear error)."""
        deadline = time.monotonic() + self.options.state_timeout_s
        statusword = self._statusword()
        while (state := co.state_of(statusword)) != target:
            if state in ("FAULT", "FAULT REACTION ACTIVE"):
                raise Cia402Error(
                    f"{self.label}: cannot reach {target}: drive in {state} "
                    f"({self._fault(statusword)}); reset the fault first"
                )
            if time.monotonic() > deadline:
                silent = "" if self._answered else "; no TPDO answered the last SYNC"
                raise Cia402Error(
                    f"{self.label}: stuck in {state} (statusword 0x{statusword:04X}, last "
                    f"controlword 0x{self._rx_values[co.CONTROLWORD]:04X}) after "
                    f"{self.options.state_timeout_s:g} s on the way to {target}{silent}"
                )
            command = self._command_towards(state, target)
            if command is not None:
                self._controlword(command)
            statusword = self._statusword()

    def _hold_here(self) -> int:
        """Target position := actual position (counts), so enabling does not jump."""
        statusword = self._statusword()
        self._rx_values[co.TARGET_POSITION] = self._tx_values[co.POSITION_ACTUAL]
        self._rx_values[co.VELOCITY_OFFSET] = 0
        return statusword

    def enable(self) -> None:
        """Walk to OPERATION ENABLED, the target set to the actual position first."""
        self._require_node("enable")
        if not self._operational:
            raise Cia402Error(f"{self.label}: not operational (configure first)")
        self._hold_here()
        self._transmit()
        self._walk("OPERATION ENABLED")

    def disable(self) -> None:
        """Power stage off (SWITCH ON DISABLED); works in every state.

        By RPDO (confirmed by the TPDO) when operational; if that is not
        confirmed, by SDO. Raises only when neither path is confirmed.
        """
        if self.node is None:
            return
        if self._operational and self._disable_by_pdo():
            return
        self._rx_values[co.CONTROLWORD] = co.CW_DISABLE_VOLTAGE
        self._sdo_write(co.CONTROLWORD, co.CW_DISABLE_VOLTAGE, "controlword 0x0000 (disable)")
        statusword = self._sdo_read(co.STATUSWORD, "statusword")
        if co.state_of(statusword) not in OFF_STATES:
            raise Cia402Error(
                f"{self.label}: disable not confirmed, drive in {co.state_of(statusword)} "
                f"(statusword 0x{statusword:04X})"
            )

    def _disable_by_pdo(self) -> bool:
        """Disable voltage, confirmed by the statusword TPDO; False if not confirmed."""
        deadline = time.monotonic() + self.options.state_timeout_s
        try:
            self._controlword(co.CW_DISABLE_VOLTAGE)
        except Cia402Error:  # controlword by SDO, which failed: the SDO path tells
            return False
        while time.monotonic() <= deadline:
            if self._cycle(self.options.sync_wait_s):
                if co.state_of(self._tx_values[co.STATUSWORD]) in OFF_STATES:
                    return True
                self._transmit(only=co.CONTROLWORD)
        return False

    def reset_fault(self) -> None:
        """Clear the EMCY and heartbeat latches; fault-reset edge (controlword bit 7)."""
        self._clear_latches()
        if self.node is None:
            return
        statusword = self._statusword()
        if not co.is_faulted(statusword):
            return
        if self._rx_values[co.CONTROLWORD] & co.CW_FAULT_RESET:
            self._controlword(co.CW_DISABLE_VOLTAGE)  # the reset needs a rising edge
            self._statusword()
        self._controlword(co.CW_FAULT_RESET)
        deadline = time.monotonic() + self.options.state_timeout_s
        while co.is_faulted(statusword := self._statusword()):
            if time.monotonic() > deadline:
                raise Cia402Error(
                    f"{self.label}: fault reset not accepted, drive still in "
                    f"{co.state_of(statusword)} (statusword 0x{statusword:04X})"
                )
        self._controlword(co.CW_DISABLE_VOLTAGE)
        self._clear_latches()

    # ------------------------------------------------------------------ homing
    def home(self) -> None:
        """Homing mode (6) with ``homing_method`` (0x6098), wait for homing attained
        (statusword bit 12), then back to CSP holding the new actual position."""
        self._require_node("home")
        o = self.options
        self._sdo_write(co.HOMING_METHOD, o.homing_method, "homing method")
        self._set_mode(co.MODE_HOMING, "homing")
        if not co.is_enabled(self._hold_here()):
            self._transmit()
            self._walk("OPERATION ENABLED")
        self._controlword(co.CW_ENABLE_OPERATION | co.CW_HOMING_START)
        self._statusword()  # the answer to this SYNC may predate the command
        deadline = time.monotonic() + o.homing_timeout_s
        while True:
            statusword = self._statusword()
            if statusword & co.SW_BIT13:
                raise Cia402Error(
                    f"{self.label}: homing error (method {o.homing_method}, "
                    f"statusword 0x{statusword:04X})"
                )
            if statusword & co.SW_BIT12:
                break
            if not co.is_enabled(statusword) or time.monotonic() > deadline:
                raise Cia402Error(
                    f"{self.label}: homing not attained (state {co.state_of(statusword)}, "
                    f"statusword 0x{statusword:04X}, limit {o.homing_timeout_s:g} s)"
                )
        self._controlword(co.CW_ENABLE_OPERATION)
        self._hold_here()
        self._transmit()
        self._set_mode(co.MODE_CSP, "cyclic synchronous position")
        self._reset_velocity()

    def _reset_velocity(self) -> None:
        """Forget the last sample (the position frame changed with homing)."""
        self._seen = (0, 0, 0.0)
        self._velocity = 0.0

    def __repr__(self) -> str:
        return f"Cia402StageBackend({self.label}, bus {self.options.bus!r})"
