"""An emulated CiA 402 servo drive on a virtual CAN bus, moving the simulated world.

:class:`Cia402DriveEmulator` is a canopen ``LocalNode`` (the object
dictionary of ``hapticlab/devices/can/eds/hapticlab_cia402.eds``) on the
emulators' end of a ``virtual`` bus. canopen's ``LocalNode`` answers SDO and
produces heartbeat and EMCY; everything else a drive does is done here, in
callbacks on the bus thread:

- NMT: boot-up message at start and after NMT reset node / reset
  communication (CiA 301); PDOs only in OPERATIONAL; the heartbeat follows
  writes of 0x1017.
- The CiA 402 power state machine driven by the controlword 0x6040 (by SDO
  at once, by a synchronous RPDO at the next SYNC), shown in the statusword
  0x6041; modes 0x6060 -> 0x6061: cyclic synchronous position (8) and homing
  (6, methods 35 and 37: the current position is home).
- PDO mapping: writes of 0x1400-0x1401 / 0x1600-0x1601 (RPDO) and
  0x1800-0x1801 / 0x1A00-0x1A01 (TPDO) are followed; RPDO frames are decoded
  and TPDO frames encoded here per the current mapping.
- On SYNC (0x80): the latest target is applied to the wrapped simulated stage
  (CSP), the stage is read and every synchronous TPDO is sent.
- Faults: a fault of the world's axis, an injected drive fault or a following
  error beyond 0x6065 enter FAULT and send an EMCY.
- The master's silence (``sync_timeout_periods``, off by default): a drive in
  OPERATION ENABLED that has had a SYNC and then none for that many control
  periods of wall time performs a quick stop (QUICK STOP ACTIVE: the stage holds
  where it is, velocity zero; statusword bit 5 clear), so a master process that
  dies leaves the stages stopped, not extrapolating their last setpoint.

Behind it is a :class:`~hapticlab.devices.simulated.backends.SimulatedStageBackend`
built on the emulators' :class:`~hapticlab.devices.emulators.GridClock`, so
the physics, the encoder and the faults are the simulated world's. Every call
into it holds ``world.lock`` (callbacks run on the bus thread). See
``docs/devices-canopen.md``.
"""

from __future__ import annotations

import struct
import threading
import time
from typing import Annotated

from pydantic import BaseModel, BeforeValidator, ConfigDict

from hapticlab.config.types import Latency, NodeId, int_choice, integer, real
from hapticlab.devices.can import cia402_objects as co
from hapticlab.devices.emulators.virtual_bus import emulator_network
from hapticlab.devices.registry import grid_context
from hapticlab.devices.simulated.backends import SimulatedStageBackend

SYNC_ID = 0x80
NMT_ID = 0x000
NMT_RESET_NODE = 0x81
NMT_RESET_COMMUNICATION = 0x82
NMT_ENTER_PREOPERATIONAL = 0x80
OPERATIONAL = "OPERATIONAL"

POWERED = ("READY TO SWITCH ON", "SWITCHED ON", "OPERATION ENABLED", "QUICK STOP ACTIVE")
"""States in which the statusword shows voltage enabled (bit 4)."""

EMCY_GENERIC = 0x1000
EMCY_FOLLOWING_ERROR = 0x8611

ABORT_NOT_MAPPABLE = 0x06040041
ABORT_PDO_LENGTH = 0x06040042
ABORT_VALUE_RANGE = 0x06090030
ABORT_DEVICE_STATE = 0x08000022

SUPPORTED_MODES = (co.MODE_HOMING, co.MODE_CSP)
HOME_HERE = (35, 37)
"""Homing methods that take the current position as home (CiA 402)."""


def _int(value):
    """Accept ints and strings such as ``"0xAB"``."""
    return int(value, 0) if isinstance(value, str) else value


U32 = Annotated[integer(ge=0, le=0xFFFFFFFF), BeforeValidator(_int)]


class _Pdo:
    """One PDO as the drive sees it: COB-ID, transmission type, layout."""

    __slots__ = ("cob_id", "trans_type", "layout")

    def __init__(self, cob_id: int, trans_type: int, layout: co.PdoLayout) -> None:
        self.cob_id = cob_id
        self.trans_type = trans_type
        self.layout = layout

    @property
    def synchronous(self) -> bool:
        """Transmission types 0-240: acted on (RPDO) or sent (TPDO) at SYNC."""
        return self.trans_type <= 240


class Cia402DriveEmulator:
    """A CiA 402 servo drive (CSP, homing) behind which the simulated stage moves.

    Parameters
    ----------
    options : Cia402DriveEmulator.Options
    context : BackendContext
        The rig's context (``device`` is the emulator's name).
    bus : str
        The ``buses:`` entry (a ``virtual`` bus).
    """

    uses_world = True
    """It runs on the rig's simulated world (:class:`~hapticlab.devices.backends.WorldUser`)."""

    class Options(BaseModel):
        """Options of an emulated drive (``emulators: {kind: cia402_drive}``).

        Attributes
        ----------
        node_id : int
            CANopen node ID, 1-127.
        axis : 0 or 1
            Apparatus axis of the simulated world it moves (x1, x2).
        eds : str or None
            EDS file of its object dictionary; None: the packaged
            ``hapticlab_cia402.eds``; relative paths are relative to the
            current directory.
        counts_per_metre, direction, offset_m, velocity_units_per_count_s
            The drive's units, with the meaning of the backend's options of
            the same names (``position_m = direction * counts /
            counts_per_metre + offset_m``; velocity units per count/s).
        power_on_offset_m : float
            Error of the reported position until homing, m.
        vendor_id, product_code, revision, serial_number : int or str
            Identity object 0x1018 (``"0xAB"`` accepted); serial None: the
            node ID.
        device_name : str
            Manufacturer device name 0x1008.
        heartbeat_ms : int
            Producer heartbeat time 0x1017 at power-on and after a reset of
            communication, ms (0: none until the master writes 0x1017).
        latency_s : float
            Age of the wrapped simulated stage's reading, s.
        setpoint_delay_periods : int
            SYNCs from a synchronous RPDO to the drive applying its target: 1
            (CiA 402, the next SYNC) or more (a drive buffering its interpolation
            input); the master's ``setpoint_delay_periods`` must say the same.
        """

        model_config = ConfigDict(extra="forbid", frozen=True)

        node_id: NodeId
        axis: int_choice(0, 1)
        eds: str | None = None
        counts_per_metre: real(ge=1.0, le=1e12) = 1e6
        direction: int_choice(1, -1) = 1
        offset_m: real(ge=-2.0, le=2.0) = 0.0
        velocity_units_per_count_s: real(ge=1e-6, le=1e6) = 10.0
        power_on_offset_m: real(ge=-2.0, le=2.0) = 0.0
        vendor_id: U32 = 0x000000AB
        product_code: U32 = 0x00000402
        revision: U32 = 0x00000001
        serial_number: U32 | None = None
        device_name: str = "hapticlab emulated CiA 402 drive"
        heartbeat_ms: integer(ge=0, le=0xFFFF) = 0
        latency_s: Latency = 0.0
        setpoint_delay_periods: integer(ge=1, le=8) = 1
        sync_timeout_periods: integer(ge=0, le=1_000_000) = 0

    def __init__(self, options: Options, context, bus: str | None) -> None:
        import canopen

        if bus is None:
            raise ValueError("a cia402_drive emulator needs a bus (bus: NAME)")
        self.options = options
        self.name = context.device
        self.node_id = int(options.node_id)
        self.axis = int(options.axis)
        self.network = emulator_network(context, bus)
        self.scaling = co.Scaling(
            options.counts_per_metre,
            options.direction,
            options.offset_m,
            options.velocity_units_per_count_s,
        )
        stage_options = SimulatedStageBackend.Options(
            axis=options.axis,
            encoder_resolution=0.0,  # the conversion to counts quantises
            velocity_resolution=0.0,
            latency_s=options.latency_s,
            power_on_offset=options.power_on_offset_m,
        )
        self.simulated = SimulatedStageBackend(stage_options, grid_context(context))
        self.world = self.simulated.world
        self.eds_path = co.resolve_eds(options.eds)
        od = canopen.import_od(str(self.eds_path), self.node_id)
        self.node = canopen.LocalNode(self.node_id, od)
        self._lock = threading.RLock()
        self._identity = {
            1: options.vendor_id,
            2: options.product_code,
            3: options.revision,
            4: self.node_id if options.serial_number is None else options.serial_number,
        }
        self._rpdos: dict[int, _Pdo] = {}
        self._tpdos: list[_Pdo] = []
        self._pending: dict[int, int] = {}
        self._queued: list[dict[int, int]] = []  # RPDO targets on their way (delay > 1)
        self._sdo_muted = False
        self._drop = 0
        self._syncs = 0
        self._started = False
        self._closed = False
        self._sync_timeout_s = options.sync_timeout_periods / float(context.rate_hz)
        self._last_sync_wall: float | None = None  # armed: a SYNC came in OPERATION ENABLED
        self._watchdog: threading.Thread | None = None
        self._stop_watchdog = threading.Event()
        self.quick_stops = 0
        """Quick stops performed because the master went silent (``sync_timeout_periods``)."""
        self._reset_application()

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> None:
        """Join the bus and boot: boot-up message, PRE-OPERATIONAL, heartbeat."""
        node = self.node
        self.network.add_node(node)
        node.add_read_callback(self._on_read)
        node.add_write_callback(self._on_write)
        self.network.subscribe(NMT_ID, self._on_nmt)
        self.network.subscribe(SYNC_ID, self._on_sync)
        self._started = True
        self._boot(reset_application=False)
        if self._sync_timeout_s > 0.0:
            self._watchdog = threading.Thread(
                target=self._watch_master, name=f"{self.name}-sync-watchdog", daemon=True
            )
            self._watchdog.start()

    def close(self) -> None:
        """Leave the bus (idempotent, never raises)."""
        if self._closed or not self._started:
            self._closed = True
            return
        self._closed = True
        self._stop_watchdog.set()
        if self._watchdog is not None and self._watchdog is not threading.current_thread():
            self._watchdog.join(1.0)
        try:
            self.node.nmt.stop_heartbeat()
        except Exception:  # noqa: BLE001, S110 - closing must not raise
            pass
        for can_id, callback in self._subscriptions():
            try:
                self.network.unsubscribe(can_id, callback)
            except (KeyError, ValueError):
                pass
        if self._sdo_muted:
            self.network.subscribe(self.node.sdo.rx_cobid, self.node.sdo.on_request)
        try:
            del self.network[self.node_id]
        except Exception:  # noqa: BLE001, S110 - closing must not raise
            pass

    def _subscriptions(self):
        yield NMT_ID, self._on_nmt
        yield SYNC_ID, self._on_sync
        for cob_id in self._rpdos:
            yield cob_id, self._on_rpdo

    # ------------------------------------------------------------------ injection API
    def inject_drive_fault(self, code: int = 0x2310, text: str = "injected drive fault") -> None:
        """A drive fault: the world's axis faults, the drive enters FAULT and sends an
        EMCY with ``code`` (default 0x2310, continuous over-current)."""
        with self._lock, self.world.lock:
            self.world.inject_stage_fault(self.axis, text)
            self._enter_fault(int(code), text)

    def stop_heartbeat(self) -> None:
        """Stop producing heartbeats (the master should declare the drive lost)."""
        self.node.nmt.stop_heartbeat()

    def resume_heartbeat(self) -> None:
        """Produce heartbeats again at the period of 0x1017."""
        self.node.nmt.start_heartbeat(self._read_od(co.PRODUCER_HEARTBEAT))

    def mute_sdo(self, muted: bool = True) -> None:
        """Stop (True) or resume (False) answering SDO requests."""
        with self._lock:
            if muted == self._sdo_muted:
                return
            sdo = self.node.sdo
            if muted:
                self.network.unsubscribe(sdo.rx_cobid, sdo.on_request)
            else:
                self.network.subscribe(sdo.rx_cobid, sdo.on_request)
            self._sdo_muted = muted

    def drop_tpdo(self, n: int = 1) -> None:
        """Send no TPDOs for the next ``n`` SYNCs (the drive still acts on them)."""
        with self._lock:
            self._drop += int(n)

    # ------------------------------------------------------------------ inspection
    @property
    def state(self) -> str:
        """The CiA 402 power state."""
        return self._state

    @property
    def mode(self) -> int:
        """Modes of operation display (0x6061)."""
        return self._mode

    @property
    def statusword(self) -> int:
        """The statusword (0x6041) as it is now."""
        with self._lock:
            return self._statusword()

    @property
    def target_counts(self) -> int:
        """The target position (0x607A) in effect, counts."""
        return self._target

    @property
    def nmt_state(self) -> str:
        return self.node.nmt.state

    # ------------------------------------------------------------------ NMT
    def _boot(self, reset_application: bool) -> None:
        """Reset communication (and application), send boot-up, enter PRE-OPERATIONAL."""
        with self._lock:
            if reset_application:
                with self.world.lock:
                    self._reset_application()
            self._reset_communication()
        nmt = self.node.nmt
        nmt.send_command(0x81)  # INITIALISING: sends the boot-up message
        nmt.send_command(NMT_ENTER_PREOPERATIONAL)  # starts the heartbeat of 0x1017

    def _on_nmt(self, can_id, data, timestamp) -> None:
        """NMT reset node / reset communication (canopen's NmtSlave does the other
        commands, before this callback)."""
        if len(data) < 2 or data[1] not in (0, self.node_id):
            return
        if data[0] == NMT_RESET_NODE:
            self._boot(reset_application=True)
        elif data[0] == NMT_RESET_COMMUNICATION:
            self._boot(reset_application=False)

    def _reset_communication(self) -> None:
        """Communication objects (0x1000-0x1FFF) back to their power-on values."""
        store = self.node.data_store
        for index in [i for i in store if 0x1000 <= i < 0x2000]:
            del store[index]
        store[co.PRODUCER_HEARTBEAT] = {0: struct.pack("<H", self.options.heartbeat_ms)}
        self._pending = {}
        self._queued = []
        self._remap()

    def _reset_application(self) -> None:
        """The drive's application state at power-on (CiA 402 objects)."""
        fault = self.world.stage_fault(self.axis)
        self._state = "SWITCH ON DISABLED" if fault is None else "FAULT"
        self._controlword = 0
        self._mode = 0
        self._target = 0
        self._velocity_offset = 0
        self._written: tuple[int, int, int] | None = None  # the target the stage has
        self._actual = 0
        self._velocity = 0
        self._following = 0
        self._error_code = 0 if fault is None else EMCY_GENERIC
        self._home_counts = 0
        self._homing_attained = False
        self._homing_error = False
        store = self.node.data_store
        for index in [i for i in store if i >= 0x6000]:  # application parameters
            del store[index]
        self._window = self._read_od(co.FOLLOWING_ERROR_WINDOW)
        if self.world.axis_enabled(self.axis):
            self.simulated.disable()

    def _operational(self) -> bool:
        return self.node.nmt.state == OPERATIONAL

    # ------------------------------------------------------------------ object dictionary
    def _read_od(self, index: int, subindex: int = 0) -> int:
        """A value of the object dictionary (stored, else the EDS default)."""
        obj = self.node.object_dictionary[index]
        if not hasattr(obj, "decode_raw"):
            obj = obj[subindex]
        return obj.decode_raw(self.node.get_data(index, subindex))

    def _on_read(self, index: int, subindex: int, od):
        """Live values of the process objects and the identity (SDO upload)."""
        if index == co.IDENTITY and subindex in self._identity:
            return self._identity[subindex]
        if index == co.DEVICE_NAME:
            return self.options.device_name
        with self._lock:
            getter = self._live.get(index)
            return None if getter is None else getter(self)

    _live = {
        co.STATUSWORD: lambda self: self._statusword(),
        co.CONTROLWORD: lambda self: self._controlword,
        co.MODES_OF_OPERATION: lambda self: self._mode,
        co.MODES_DISPLAY: lambda self: self._mode,
        co.POSITION_ACTUAL: lambda self: self._actual,
        co.VELOCITY_ACTUAL: lambda self: self._velocity,
        co.FOLLOWING_ERROR: lambda self: self._following,
        co.TARGET_POSITION: lambda self: self._target,
        co.VELOCITY_OFFSET: lambda self: self._velocity_offset,
        co.ERROR_CODE: lambda self: self._error_code,
        co.ERROR_REGISTER: lambda self: co.error_register_of(self._error_code),
    }

    def _on_write(self, index: int, subindex: int, od, data: bytes) -> None:
        """SDO download: process objects act at once; PDO parameters are checked
        (raising SdoAbortedError makes canopen answer with an abort) and followed."""
        with self._lock:
            if 0x1400 <= index < 0x1C00:
                self._write_pdo_parameter(index, subindex, bytes(data))
                return
            value = od.decode_raw(bytes(data))
            if index == co.MODES_OF_OPERATION:
                self._set_mode(value)
            elif index == co.FOLLOWING_ERROR_WINDOW:
                self._window = value
            elif index in (co.CONTROLWORD, co.TARGET_POSITION, co.VELOCITY_OFFSET):
                self._apply({index: value})

    def _set_mode(self, mode: int) -> None:
        from canopen.sdo import SdoAbortedError

        if mode not in SUPPORTED_MODES:
            raise SdoAbortedError(ABORT_VALUE_RANGE)
        if mode != self._mode:
            self._homing_error = False
        self._mode = mode

    # ------------------------------------------------------------------ PDO mapping
    def _pdo_numbers(self, comm_base: int) -> range:
        od = self.node.object_dictionary
        count = 0
        while comm_base + count in od:
            count += 1
        return range(count)

    def _write_pdo_parameter(self, index: int, subindex: int, data: bytes) -> None:
        from canopen.sdo import SdoAbortedError

        is_map = 0x1600 <= index < 0x1800 or 0x1A00 <= index < 0x1C00
        if is_map:
            comm = index - 0x200
            valid = not self._read_od(comm, 1) & co.PDO_NOT_VALID
            if valid:  # CiA 301: a mapping is changed only while its PDO is invalid
                raise SdoAbortedError(ABORT_DEVICE_STATE)
            if subindex == 0:
                self._check_mapping(index, data[0])
            elif self._read_od(index, 0) != 0:
                raise SdoAbortedError(ABORT_DEVICE_STATE)
            else:
                self._check_entry(struct.unpack("<I", data)[0])
        # store now (canopen stores after the callbacks) and follow the new layout
        self.node.data_store.setdefault(index, {})[subindex] = data
        self._remap()

    def _check_entry(self, entry: int) -> None:
        from canopen.sdo import SdoAbortedError

        index, bits = entry >> 16, entry & 0xFF
        fmt = co.OBJECT_FORMATS.get(index)
        if fmt is None or struct.calcsize("<" + fmt) * 8 != bits:
            raise SdoAbortedError(ABORT_NOT_MAPPABLE)

    def _check_mapping(self, index: int, count: int) -> None:
        from canopen.sdo import SdoAbortedError

        if count > 8:
            raise SdoAbortedError(ABORT_VALUE_RANGE)
        bits = 0
        for sub in range(1, count + 1):
            entry = self._read_od(index, sub)
            self._check_entry(entry)
            bits += entry & 0xFF
        if bits > 64:
            raise SdoAbortedError(ABORT_PDO_LENGTH)

    def _layout(self, map_index: int) -> co.PdoLayout:
        count = self._read_od(map_index, 0)
        return co.PdoLayout(self._read_od(map_index, s) >> 16 for s in range(1, count + 1))

    def _pdos(self, comm_base: int, map_base: int) -> list[_Pdo]:
        """The valid PDOs of one direction per the object dictionary."""
        out = []
        for n in self._pdo_numbers(comm_base):
            cob_id = self._read_od(comm_base + n, 1)
            if cob_id & co.PDO_NOT_VALID:
                continue
            trans_type = self._read_od(comm_base + n, 2)
            out.append(_Pdo(cob_id & 0x7FF, trans_type, self._layout(map_base + n)))
        return out

    def _remap(self) -> None:
        """Follow the PDO parameters: layouts, and subscriptions of the RPDO COB-IDs."""
        rpdos = {p.cob_id: p for p in self._pdos(co.RPDO_COMM, co.RPDO_MAP)}
        if self._started:
            for cob_id in set(self._rpdos) - set(rpdos):
                self.network.unsubscribe(cob_id, self._on_rpdo)
            for cob_id in set(rpdos) - set(self._rpdos):
                self.network.subscribe(cob_id, self._on_rpdo)
        self._rpdos = rpdos
        self._tpdos = self._pdos(co.TPDO_COMM, co.TPDO_MAP)

    # ------------------------------------------------------------------ PDO traffic
    def _on_rpdo(self, can_id, data, timestamp) -> None:
        with self._lock:
            pdo = self._rpdos.get(can_id)
            if pdo is None or not self._operational() or len(data) < pdo.layout.size:
                return
            values = pdo.layout.unpack(data)
            if pdo.synchronous:
                self._pending.update(values)  # acted on at the next SYNC
            else:
                self._apply(values)
                if co.TARGET_POSITION in values or co.VELOCITY_OFFSET in values:
                    with self.world.lock:  # event-driven: acted on at once
                        self._write_target()

    def _on_sync(self, can_id, data, timestamp) -> None:
        with self._lock:
            if self._closed or not self._operational():
                return
            self._syncs += 1
            if self._state == "OPERATION ENABLED":
                self._last_sync_wall = time.monotonic()
            if self.options.setpoint_delay_periods > 1:
                # each SYNC's pending values wait setpoint_delay_periods - 1 more SYNCs
                self._queued.append(self._pending)
                self._pending = {}
                if len(self._queued) >= self.options.setpoint_delay_periods:
                    values = self._queued.pop(0)
                    if values:
                        self._apply(values)
            elif self._pending:
                values, self._pending = self._pending, {}
                self._apply(values)
            with self.world.lock:
                self._cycle()
            if self._drop > 0:
                self._drop -= 1
                return
            self._send_tpdos()

    def _send_tpdos(self) -> None:
        values = {
            co.STATUSWORD: self._statusword(),
            co.POSITION_ACTUAL: self._actual,
            co.VELOCITY_ACTUAL: self._velocity,
            co.FOLLOWING_ERROR: self._following,
            co.MODES_DISPLAY: self._mode,
            co.ERROR_CODE: self._error_code,
        }
        for pdo in self._tpdos:
            every = max(pdo.trans_type, 1)
            if pdo.synchronous and self._syncs % every == 0:
                self.network.send_message(pdo.cob_id, pdo.layout.pack(values))

    def _apply(self, values: dict[int, int]) -> None:
        """Received process data (RPDO or SDO): target, velocity offset, controlword."""
        if co.TARGET_POSITION in values:
            self._target = values[co.TARGET_POSITION]
        if co.VELOCITY_OFFSET in values:
            self._velocity_offset = values[co.VELOCITY_OFFSET]
        if co.MODES_OF_OPERATION in values:
            self._set_mode(values[co.MODES_OF_OPERATION])
        if co.CONTROLWORD in values:
            with self.world.lock:
                self._command(values[co.CONTROLWORD])

    # ------------------------------------------------------------------ the master's silence
    def _watch_master(self) -> None:
        """The watchdog thread: quick stop once no SYNC came for ``sync_timeout_periods``."""
        timeout = self._sync_timeout_s
        poll = min(timeout / 4.0, 0.01)
        while not self._stop_watchdog.wait(poll):
            last = self._last_sync_wall
            if last is not None and time.monotonic() - last > timeout:
                self.master_silent()

    def master_silent(self) -> bool:
        """Quick stop if the master's SYNCs stopped; True when the drive stopped now.

        Called by the watchdog; in OPERATION ENABLED only (CiA 402 transition 11):
        QUICK STOP ACTIVE, the stage holding its present position at zero
        velocity, targets received before dropped.
        """
        with self._lock:
            last = self._last_sync_wall
            if last is None or time.monotonic() - last <= self._sync_timeout_s:
                return False
            self._last_sync_wall = None
            if self._state != "OPERATION ENABLED":
                return False
            self._pending = {}
            self._queued = []
            with self.world.lock:
                self._enter("QUICK STOP ACTIVE")  # enable() again: hold here, v = 0
            self.quick_stops += 1
            return True

    # ------------------------------------------------------------------ the drive
    def _cycle(self) -> None:
        """One SYNC: apply the CSP target, sample the stage, check for faults."""
        sim = self.simulated
        csp = self._write_target()
        scaling = self.scaling
        feedback = sim.read()
        self._actual = scaling.to_counts(feedback.position) + self._home_counts
        self._velocity = scaling.to_velocity_units(feedback.velocity)
        self._following = self._target - self._actual if csp else 0
        if feedback.fault is not None:
            if self._state not in ("FAULT", "FAULT REACTION ACTIVE"):
                self._enter_fault(EMCY_GENERIC, feedback.fault)
            return
        window = self._window
        if csp and window != co.FOLLOWING_ERROR_OFF and abs(self._following) > window:
            text = f"following error {self._following} counts beyond the window {window}"
            self.world.inject_stage_fault(self.axis, text)
            self._enter_fault(EMCY_FOLLOWING_ERROR, text)

    def _write_target(self) -> bool:
        """In CSP, give a new target to the stage; True when in CSP (holds ``world.lock``).

        A target already given is not given again: between setpoints the stage
        extrapolates the last one at its velocity, as a CSP drive does (giving
        it again a period later would stop the reference at it).
        """
        csp = self._state == "OPERATION ENABLED" and self._mode == co.MODE_CSP
        if not csp:
            self._written = None
            return False
        target = (self._target, self._velocity_offset, self._home_counts)
        if target != self._written:
            self._written = target
            scaling = self.scaling
            position = scaling.to_metres(self._target - self._home_counts)
            self.simulated.write_setpoint(position, scaling.to_m_s(self._velocity_offset))
        return True

    def _statusword(self) -> int:
        state = self._state
        word = co.STATES[state][1] | co.SW_REMOTE
        if state in POWERED:
            word |= co.SW_VOLTAGE_ENABLED
        if state == "OPERATION ENABLED":
            if self._mode == co.MODE_CSP:
                word |= co.SW_BIT12  # the drive follows the target
            elif self._mode == co.MODE_HOMING:
                if self._homing_attained:
                    word |= co.SW_BIT12 | co.SW_TARGET_REACHED
                if self._homing_error:
                    word |= co.SW_BIT13
        return word

    def _command(self, cw: int) -> None:
        """The power state machine of CiA 402 on a controlword (transition numbers of
        CiA 402 in the comments); holds ``world.lock``."""
        previous, self._controlword = self._controlword, cw
        state = self._state
        if state in ("FAULT", "FAULT REACTION ACTIVE"):
            if cw & co.CW_FAULT_RESET and not previous & co.CW_FAULT_RESET:
                self._fault_reset()  # 15
            return
        if cw & co.CW_FAULT_RESET:
            return
        if not cw & 0x02:  # disable voltage: 7, 9, 10, 12
            new = "SWITCH ON DISABLED"
        elif not cw & 0x04:  # quick stop: 7, 10, 11
            new = "QUICK STOP ACTIVE" if state == "OPERATION ENABLED" else "SWITCH ON DISABLED"
            if state in ("SWITCH ON DISABLED", "QUICK STOP ACTIVE"):
                new = state
        elif not cw & 0x01:  # shutdown: 2, 6, 8
            new = "READY TO SWITCH ON" if state != "QUICK STOP ACTIVE" else state
        elif not cw & 0x08:  # switch on / disable operation: 3, 5
            new = {"READY TO SWITCH ON": "SWITCHED ON", "OPERATION ENABLED": "SWITCHED ON"}.get(
                state, state
            )
        else:  # enable operation: 3 + 4, 4, 16
            new = "OPERATION ENABLED" if state in POWERED else state
        self._enter(new)
        if self._state == "OPERATION ENABLED" and self._mode == co.MODE_HOMING:
            if cw & co.CW_HOMING_START and not previous & co.CW_HOMING_START:
                self._home()

    def _enter(self, new: str) -> None:
        old = self._state
        if new == old:
            return
        self._state = new
        if new in ("OPERATION ENABLED", "QUICK STOP ACTIVE"):
            try:
                self.simulated.enable()  # holds the present position
            except RuntimeError as exc:  # the world's axis is in fault
                self._enter_fault(EMCY_GENERIC, str(exc))
        elif old in ("OPERATION ENABLED", "QUICK STOP ACTIVE"):
            self.simulated.disable()

    def _home(self) -> None:
        """Homing (mode 6): methods 35/37 take the present position as home (0x607C)."""
        self._homing_attained = False
        method = self._read_od(co.HOMING_METHOD)
        if method not in HOME_HERE:
            self._homing_error = True
            return
        self.simulated.home()
        self._home_counts = self._read_od(co.HOME_OFFSET)
        self._homing_error = False
        self._homing_attained = True

    def _enter_fault(self, code: int, text: str) -> None:
        """FAULT: power stage off, error code 0x603F, EMCY (holds ``world.lock``)."""
        self._state = "FAULT"
        if self.world.axis_enabled(self.axis):
            self.simulated.disable()
        self._error_code = code & 0xFFFF
        register = co.error_register_of(code)
        try:
            self.node.emcy.send(code, register, text.encode("ascii", "replace")[:5])
        except Exception:  # noqa: BLE001, S110 - a closed bus cannot carry the EMCY
            pass

    def _fault_reset(self) -> None:
        self.simulated.reset_fault()  # clears the world's axis fault
        self._state = "SWITCH ON DISABLED"
        self._error_code = 0
        try:
            self.node.emcy.reset()  # EMCY 0x0000: error reset
        except Exception:  # noqa: BLE001, S110
            pass

    def __repr__(self) -> str:
        return (
            f"Cia402DriveEmulator({self.name!r}, node {self.node_id}, axis {self.axis}, "
            f"{self._state})"
        )
