"""The emulators in their own process, reached over socketcand and QTM RT on 127.0.0.1.

In ``devices/emulated.yaml`` the emulators run inside the master's process,
on python-can ``virtual`` buses. Here they run in a process of their own, so
the master (the control loop) shares no interpreter, no GIL and no thread with
them: the real backends reach the drives and the force sensor through
python-can's ``socketcand`` interface (TCP, :mod:`.socketcand`) exactly as
they reach a lab's socketcand or SocketCAN host, and the motion capture
through the QTM RT protocol on TCP, as before (``docs/emulators.md``, "Out of
process (socketcand)").

Two sides:

- :class:`EmulatorProcess` is the emulator kind ``process`` of the master's
  rig file (``devices/emulated-rt.yaml``)::

      emulators:
        hardware:
          kind: process
          options:
            socketcand_port: 29536
            simulation: {seed: 0, physics_rate_hz: 4000, participant: linear}
            emulators:
              drive_x1: {kind: cia402_drive, bus: motion, options: {node_id: 1, axis: 0}}
              ...

  It starts the emulator process as a child (``launch: child``: ``python -m
  hapticlab.cli emulators serve --spec -``, the rig's sections as one JSON line on
  its stdin) and stops it with the rig; or it waits for one started by hand
  (``launch: external``: ``hapticlab emulators serve --rig FILE``). The
  child's stdin stays open: when the master dies, the child reads its end and
  shuts down. The same pipe carries the simulated participant's cues
  (:class:`ParticipantLink`), answered on the child's stdout.
- :class:`EmulatorHost` is the emulator process: a real-time clock of its own
  (the emulators' :class:`~hapticlab.clock.GridClock` reads it on the 4 kHz
  physics grid; a drive samples and applies its targets at the SYNC it
  receives), the simulated world, the emulators on ``virtual`` buses of that
  process, and a :class:`~.socketcand.SocketcandServer` serving them under
  the channel names of the rig's socketcand buses. The QTM emulator serves on
  its own port, as in-process.

The master's rig names the same ports (``buses:`` ``options: {host: 127.0.0.1,
port: P}``, the QTM backend's ``port``): fixed ports, so the rig file says
where the master connects; ``hapticlab emulators serve --port 0`` picks a free
socketcand port and prints it.
"""

from __future__ import annotations

import contextlib
import json
import os
import queue
import socket
import subprocess
import sys
import tempfile
import threading
import time
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from hapticlab.clock import RealTimeClock
from hapticlab.config.types import integer, real
from hapticlab.devices.can.bus import CanBusSection
from hapticlab.devices.emulators.socketcand import HOST, SocketcandServer
from hapticlab.devices.emulators.virtual_bus import EMULATOR_KEY, VirtualLink
from hapticlab.devices.registry import (
    DEFAULT_WORLD,
    EMULATOR_KINDS,
    WORLDS,
    BackendContext,
    grid_context,
)
from hapticlab.registry import UnknownChoiceError

READY = "hapticlab-emulators ready"
"""First word(s) of the line the emulator process prints when it serves, then its ports (JSON)."""

REPLY = "hapticlab-emulators reply"
"""First words of an answer line to a participant call, then the answer (JSON)."""

SWITCH_INTERVAL_S = 5e-4
"""The emulator process's GIL switch interval, s (``sys.setswitchinterval``; CPython's
default is 5 ms): a thread that must answer a frame (the JR3 board's timer, a socket's
reader) waits at most this long for the thread that holds the interpreter."""

WORLD_TICK_S = 1e-3
"""The emulator process's world advances to the present at least this often, s (its own
thread), so an emulator's read never computes a long stretch of physics inside a bus
callback (the world still advances lazily, to the exact time, on every read)."""

START_IDS = (0x000, 0x080)
"""COB-IDs of CANopen's NMT command and SYNC (CiA 301): the master's first NMT command (its
bring-up starts the nodes) or SYNC on a served bus starts the world's time."""

PARTICIPANT_CALLS = ("reach", "hold", "follow", "truth")
"""What the master may ask of the simulated participant (``SimulatedParticipantDisplay``,
the session's truth)."""


class EmulatorEntry(BaseModel):
    """One emulator of the process (the rig's ``emulators:`` entry, one level down)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    kind: str = Field(min_length=1)
    bus: str | None = None
    options: dict[str, Any] = Field(default_factory=dict)


def _emulator_class(kind: str) -> type:
    if kind == "process":
        raise ValueError("an emulator process cannot hold another one (kind: process)")
    try:
        return EMULATOR_KINDS.load(kind)
    except UnknownChoiceError:
        raise ValueError(
            f"unknown emulator kind {kind!r}; known: {', '.join(sorted(EMULATOR_KINDS))}"
        ) from None


def _world_options(simulation: dict[str, Any]) -> tuple[type, BaseModel]:
    name = simulation.get("world", DEFAULT_WORLD)
    try:
        cls = WORLDS.load(name)
    except UnknownChoiceError:
        raise ValueError(
            f"unknown simulated world {name!r}; known: {', '.join(WORLDS.names())}"
        ) from None
    raw = {k: v for k, v in simulation.items() if k != "world"}
    return cls, cls.Options.model_validate(raw)


class EmulatorProcess:
    """The emulators of a rig in a process of their own (emulator kind ``process``).

    Parameters
    ----------
    options : EmulatorProcess.Options
    context : BackendContext
        The master rig's context: its ``buses`` and ``apparatus`` sections and
        rate go to the emulator process.
    bus : None
        The process sits on no bus of its own.

    Attributes
    ----------
    ports : dict
        After :meth:`start` with ``launch: child``: ``{"socketcand": P, "tcp":
        {emulator: port}}`` as the process printed them.
    pid : int or None
        The child's process id (``launch: child``).
    participant : ParticipantLink or None
        The simulated participant behind the emulators (``launch: child``).
    """

    uses_world = False
    """The world is in the other process; the master's rig builds none."""

    class Options(BaseModel):
        """Options of ``emulators: {NAME: {kind: process}}``.

        Attributes
        ----------
        launch : {"child", "external"}
            ``child``: the rig starts the emulator process and stops it when
            it closes. ``external``: it is started by hand (``hapticlab
            emulators serve --rig FILE``); the rig waits for its ports.
        socketcand_port : int
            TCP port of the socketcand server on 127.0.0.1 (socketcand's
            29536 by default); the rig's socketcand buses connect to it.
        simulation : dict
            The world behind the emulators (the ``simulation:`` section of a
            rig file).
        emulators : dict
            The emulators by name, each ``{kind, bus, options}`` as in a rig
            file's ``emulators:``; ``bus`` names a socketcand bus of the rig.
        realtime : bool
            Ask for ``SCHED_FIFO`` for the emulator process.
        priority : int
            Its ``SCHED_FIFO`` priority: below the control loop's 80, so the
            emulators never starve the loop, above every ordinary process (a
            CPU hog).
        startup_timeout_s : float
            How long to wait for the process to serve (the world's kernel
            compiles on the first run after an install, about 8 s).
        world_start : {"first_sync", "serve"}
            When the world's time starts to run. ``first_sync`` (default): at
            the master's first NMT command or SYNC on a served bus (its
            bring-up starts the nodes, then its control cycles run), so the
            simulated participant does not drag the disabled, free handle
            while the master starts (seconds on a busy machine); until then
            the world stands at time 0. ``serve``: when the process
            serves.
        participant_start : {"hold", "follow"}
            The simulated participant until the master's first SYNC (its first
            enable: the bring-up sends none). ``hold`` (default): it holds the hand
            where it starts (intrinsic impedance, no voluntary pull), then follows
            (compliant), as the simulated world's participant from its time 0;
            so the free handle is at rest when the drives enable after the
            master's arm measurement and prompts (after 1.5 s of ``follow`` it
            moved at ~57 mm/s, and stopping it gave a 120-283 N spike at the
            first enable). ``follow``: compliant from the start.
        """

        model_config = ConfigDict(extra="forbid", frozen=True)

        launch: Literal["child", "external"] = "child"
        socketcand_port: integer(ge=1, le=65535) = 29536
        simulation: dict[str, Any] = Field(default_factory=dict)
        emulators: dict[str, EmulatorEntry] = Field(default_factory=dict)
        realtime: bool = True
        priority: integer(ge=1, le=99) = 70
        startup_timeout_s: real(gt=0.0, le=600.0) = 120.0
        world_start: Literal["first_sync", "serve"] = "first_sync"
        participant_start: Literal["hold", "follow"] = "hold"

        @model_validator(mode="after")
        def _check_emulators(self):
            _world_options(self.simulation)
            for name, entry in self.emulators.items():
                cls = _emulator_class(entry.kind)
                try:
                    cls.Options.model_validate(entry.options)
                except ValidationError as exc:
                    raise ValueError(f"emulator {name!r}: {exc}") from None
            return self

    def __init__(self, options: Options, context: BackendContext, bus: str | None = None) -> None:
        if bus is not None:
            raise ValueError("an emulator process sits on no bus (remove bus:)")
        self.options = options
        self.name = context.device
        self.rate_hz = float(context.rate_hz)
        sections = context.sections or {}
        self.buses: dict[str, CanBusSection] = dict(sections.get("buses") or {})
        self.apparatus = sections.get("apparatus")
        self.safety = sections.get("safety")
        for name, entry in options.emulators.items():
            if entry.bus is None:
                continue
            section = self.buses.get(entry.bus)
            if section is None:
                raise ValueError(f"emulator {name!r}: no bus {entry.bus!r} in the buses section")
            if section.interface != "socketcand":
                raise ValueError(
                    f"emulator {name!r}: bus {entry.bus!r} is {section.interface!r}; the "
                    "emulator process serves socketcand buses only"
                )
            if int(section.options["port"]) != options.socketcand_port:
                raise ValueError(
                    f"emulator {name!r}: bus {entry.bus!r} connects to port "
                    f"{section.options['port']}, the process serves socketcand_port "
                    f"{options.socketcand_port}"
                )
        self.ports: dict[str, Any] = {}
        self.pid: int | None = None
        self.participant: ParticipantLink | None = None
        self._child: subprocess.Popen | None = None
        self._log = None
        self._keep_log = False  # a failed start keeps the child's stderr for the operator
        self._closed = False

    # ------------------------------------------------------------------ spec
    def spec(self) -> dict[str, Any]:
        """What the emulator process is given (one JSON line on its stdin)."""
        return {
            "name": self.name,
            "rate_hz": self.rate_hz,
            "apparatus": None if self.apparatus is None else self.apparatus.model_dump(mode="json"),
            "safety": None if self.safety is None else self.safety.model_dump(mode="json"),
            "buses": {n: s.model_dump(mode="json") for n, s in self.buses.items()},
            "options": self.options.model_dump(mode="json"),
        }

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> None:
        """Start the child and wait until it serves (or wait for an external one)."""
        if self.options.launch == "external":
            wait_for_socketcand(HOST, self.options.socketcand_port, self.options.startup_timeout_s)
            self.ports = {"socketcand": self.options.socketcand_port}
            return
        self._log = tempfile.NamedTemporaryFile(  # noqa: SIM115 - open for the child's life
            "w+", prefix="hapticlab-emulators-", suffix=".log", delete=False
        )
        self._child = subprocess.Popen(  # noqa: S603 - our own interpreter and module
            [sys.executable, "-m", "hapticlab.cli", "emulators", "serve", "--spec", "-"],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=self._log,
            text=True,
            bufsize=1,
        )
        self.pid = self._child.pid
        self._lines = _LineReader(self._child.stdout)
        self._child.stdin.write(json.dumps(self.spec()) + "\n")
        self._child.stdin.flush()
        line = self._lines.next(self.options.startup_timeout_s)
        if line is None or not line.startswith(READY):
            self._keep_log = True
            self.close()
            raise RuntimeError(
                f"the emulator process did not start (its stderr, {self.log_path}): "
                f"{self.log_text().strip()[-2000:]}"
            )
        ready = json.loads(line[len(READY) :])
        self.ports = {k: ready[k] for k in ("socketcand", "tcp")}
        if ready.get("participant"):  # else the world has none (participant: none)
            self.participant = ParticipantLink(self._child.stdin, self._lines)

    @property
    def log_path(self) -> str | None:
        """The child's stderr (kept after it ends), None for an external process."""
        return None if self._log is None else self._log.name

    def log_text(self) -> str:
        if self._log is None:
            return ""
        with open(self._log.name) as f:
            return f.read()

    @property
    def running(self) -> bool:
        """The child is alive (True for an external process: not ours to watch)."""
        return self._child is None or self._child.poll() is None

    def close(self, timeout_s: float = 5.0) -> None:
        """Stop the child: close its stdin (it shuts down), then terminate, then kill."""
        if self._closed:
            return
        self._closed = True
        child = self._child
        if child is None:
            return
        with contextlib.suppress(OSError, ValueError):
            child.stdin.close()
        try:
            child.wait(timeout_s)
        except subprocess.TimeoutExpired:
            child.terminate()
            try:
                child.wait(timeout_s)
            except subprocess.TimeoutExpired:
                child.kill()
                child.wait(timeout_s)
        with contextlib.suppress(OSError, ValueError):
            child.stdout.close()
        if self._log is not None:
            self._log.close()
            if child.returncode == 0 and not self._keep_log:
                with contextlib.suppress(OSError):
                    os.unlink(self._log.name)

    def __repr__(self) -> str:
        return f"EmulatorProcess({self.name!r}, pid {self.pid}, ports {self.ports})"


class _LineReader:
    """The child's stdout lines, read on a thread (None once it ended)."""

    def __init__(self, stream) -> None:
        self._lines: queue.Queue[str | None] = queue.Queue()
        self._thread = threading.Thread(
            target=self._run, args=(stream,), name="emulator-process-stdout", daemon=True
        )
        self._thread.start()

    def _run(self, stream) -> None:
        try:
            for line in stream:
                self._lines.put(line.rstrip("\n"))
        except (OSError, ValueError):
            pass
        self._lines.put(None)

    def next(self, timeout_s: float) -> str | None:
        """The next line; None when the child ended or nothing came in ``timeout_s``."""
        try:
            line = self._lines.get(timeout=timeout_s)
        except queue.Empty:
            return None
        if line is None:
            self._lines.put(None)  # stays ended for the next caller
        return line


def wait_for_socketcand(host: str, port: int, timeout_s: float) -> None:
    """Wait until a socketcand server greets on ``host:port``.

    Raises
    ------
    TimeoutError
        Nothing greeted within ``timeout_s``.
    """
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            with socket.create_connection((host, port), timeout=1.0) as sock:
                if sock.recv(16).startswith(b"< hi >"):
                    return
        except OSError:
            pass
        if time.monotonic() >= deadline:
            raise TimeoutError(f"no socketcand server at {host}:{port} after {timeout_s:g} s")
        time.sleep(0.1)


class ParticipantLink:
    """The simulated participant in the emulator process, called from the master.

    The methods of :class:`~hapticlab.devices.simulated.participant` that the
    session uses (``reach``, ``hold``, ``follow``, ``truth``), each one JSON
    line on the child's stdin answered by one on its stdout; a call waits for
    its answer (a pipe's round trip, tens of microseconds).
    """

    def __init__(self, stdin, lines: _LineReader, timeout_s: float = 5.0) -> None:
        self._stdin = stdin
        self._lines = lines
        self._lock = threading.Lock()
        self.timeout_s = timeout_s

    def _call(self, name: str, *args) -> Any:
        with self._lock:
            try:
                self._stdin.write(json.dumps({"call": name, "args": list(args)}) + "\n")
                self._stdin.flush()
            except (OSError, ValueError) as exc:
                raise RuntimeError(f"the emulator process is gone ({exc})") from exc
            deadline = time.monotonic() + self.timeout_s
            line = self._lines.next(self.timeout_s)
            while line is not None and not line.startswith(REPLY):  # a stray print: not ours
                line = self._lines.next(max(0.0, deadline - time.monotonic()))
        if line is None:
            raise RuntimeError(f"the emulator process did not answer {name}()")
        answer = json.loads(line[len(REPLY) :])
        if "error" in answer:
            raise RuntimeError(f"the emulator process: {name}(): {answer['error']}")
        return answer.get("result")

    def reach(self, goal, duration: float) -> None:
        self._call("reach", [float(v) for v in goal], float(duration))

    def hold(self, posture) -> None:
        self._call("hold", [float(v) for v in posture])

    def follow(self) -> None:
        self._call("follow")

    def truth(self) -> dict:
        return {
            k: np.asarray(v) if isinstance(v, list) else v for k, v in self._call("truth").items()
        }


def free_ports(emulators: dict[str, EmulatorEntry]) -> dict[str, EmulatorEntry]:
    """The entries with ``port: 0`` (a free port) for every emulator that has a port
    option (the QTM server), for ``hapticlab emulators serve --free-ports``."""
    out = {}
    for name, entry in emulators.items():
        if "port" in _emulator_class(entry.kind).Options.model_fields:
            entry = entry.model_copy(update={"options": {**entry.options, "port": 0}})
        out[name] = entry
    return out


# ---------------------------------------------------------------------- the process
class _HubNetwork:
    """The emulators' canopen network on a served channel (``emulator_network`` finds it).

    ``canopen.Network(hub)`` without ``connect()``: no notifier thread; the
    clients' frames reach the network on the server's reader thread.
    """

    def __init__(self, hub) -> None:
        import canopen
        from canopen.network import MessageListener

        self.network = canopen.Network(hub)
        hub.attach(MessageListener(self.network))
        self.link = VirtualLink(False)  # emulator_link: nothing to settle off a virtual bus

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.network.disconnect()


class EmulatorHost:
    """The emulator process: clock, world, emulators and the servers.

    Parameters
    ----------
    rate_hz : float
        The master rig's control rate (the emulators' control period).
    sections : dict
        The master rig's validated ``apparatus`` and ``safety`` sections.
    buses : dict of str to CanBusSection
        The master rig's buses; each socketcand bus is served under its
        ``channel``.
    options : EmulatorProcess.Options
    socketcand_port : int, optional
        Overrides ``options.socketcand_port`` (0: a free port).
    """

    def __init__(
        self,
        rate_hz: float,
        sections: dict[str, Any],
        buses: dict[str, CanBusSection],
        options: EmulatorProcess.Options,
        socketcand_port: int | None = None,
    ) -> None:
        self.options = options
        self.clock = RealTimeClock()
        self.world_started = threading.Event()
        """Set when the world's time runs (``world_start``: the master's first NMT or SYNC)."""
        if options.world_start == "first_sync":
            # the emulators' GridClock reads a published cycle time: the world stands at 0
            self.clock.publish_cycle(0.0)
        else:
            self.world_started.set()
        world_cls, simulation = _world_options(options.simulation)
        served = {n: b for n, b in buses.items() if b.interface == "socketcand"}
        port = options.socketcand_port if socketcand_port is None else socketcand_port
        self.server = SocketcandServer({b.channel for b in served.values()}, port)
        own = {**sections, "simulation": simulation, "buses": dict(buses)}
        self.context = BackendContext(self.clock, "", float(rate_hz), own, {})
        for name, section in served.items():  # the emulators' networks sit on the hubs
            hub_network = _HubNetwork(self.server.hubs[section.channel])
            self.context.shared[(EMULATOR_KEY, name)] = hub_network
            for can_id in START_IDS:
                hub_network.network.subscribe(can_id, self._on_start)
        self.world = world_cls.from_context(grid_context(self.context))
        self.context.world = self.world
        self._holding = getattr(self.world, "participant", None) is not None and (
            options.participant_start == "hold"
        )
        if self._holding:
            with self.world.lock:  # until the first SYNC: hold the hand where it starts
                self.world.participant.hold(self.world.present().position)
        self.emulators: dict[str, Any] = self.context.emulators
        self._stop = threading.Event()
        self._world_thread = threading.Thread(target=self._run_world, name="world", daemon=True)
        try:
            for name, entry in options.emulators.items():
                cls = _emulator_class(entry.kind)
                emulator = cls(
                    cls.Options.model_validate(entry.options),
                    self.context.for_device(name),
                    entry.bus,
                )
                self.emulators[name] = emulator
                emulator.start()
            self._world_thread.start()
            self.server.start()
        except BaseException:
            self.close()
            raise

    def _on_start(self, can_id: int, data, timestamp: float) -> None:
        """An NMT command or SYNC from the master (reader thread): at the first, the world's
        time starts at 0; at the first SYNC a holding participant starts to follow."""
        sync = can_id == START_IDS[1]
        if self.world_started.is_set() and not (sync and self._holding):
            return
        with self.world.lock:
            if not self.world_started.is_set():
                self.clock.origin = time.perf_counter()  # read nowhere while a cycle is published
                self.clock.publish_cycle(None)
                self.world_started.set()
            if sync and self._holding:
                self._holding = False
                if self.world.participant.mode == "hold":  # no cue came first
                    self.world.participant.follow()

    def _run_world(self) -> None:
        """The world's own schedule: advance to the present every :data:`WORLD_TICK_S`."""
        world = self.world
        while not self._stop.wait(WORLD_TICK_S):
            world.sync()

    @property
    def ports(self) -> dict[str, Any]:
        """``{"socketcand": port, "tcp": {emulator: port}}`` (the QTM server's port)."""
        tcp = {n: int(e.port) for n, e in self.emulators.items() if hasattr(e, "port")}
        return {"socketcand": self.server.port, "tcp": tcp}

    @property
    def ready(self) -> dict[str, Any]:
        """What the ready line says: :attr:`ports` and whether the world has a participant."""
        return {**self.ports, "participant": getattr(self.world, "participant", None) is not None}

    def call_participant(self, name: str, args: list) -> Any:
        """A :class:`ParticipantLink` call, on the world's participant (under ``world.lock``)."""
        if name not in PARTICIPANT_CALLS:
            raise ValueError(f"unknown participant call {name!r}")
        participant = getattr(self.world, "participant", None)
        if participant is None:
            raise ValueError("the simulated world has no participant")
        with self.world.lock:
            if name == "reach":
                return participant.reach(np.asarray(args[0], dtype=float), float(args[1]))
            if name == "hold":
                return participant.hold(np.asarray(args[0], dtype=float))
            if name == "follow":
                return participant.follow()
            truth = participant.truth()
        return {k: v.tolist() if hasattr(v, "tolist") else v for k, v in truth.items()}

    def serve_pipe(self, stdin, stdout) -> None:
        """Answer participant calls from ``stdin`` until it ends (the master is gone)."""
        for line in stdin:
            try:
                request = json.loads(line)
                answer = {"result": self.call_participant(request["call"], request["args"])}
            except Exception as exc:  # noqa: BLE001 - the answer carries it to the master
                answer = {"error": f"{type(exc).__name__}: {exc}"}
            stdout.write(f"{REPLY} {json.dumps(answer)}\n")
            stdout.flush()

    def close(self) -> None:
        """Stop the server, the world's thread, the emulators (reverse order) and the shared
        buses. Never raises."""
        self.server.close()
        self._stop.set()
        if self._world_thread.is_alive():
            self._world_thread.join(1.0)
        resources = [*self.emulators.values(), *self.context.shared.values()]
        for resource in reversed(resources):
            close = getattr(resource, "close", None)
            if callable(close):
                with contextlib.suppress(Exception):
                    close()


__all__ = [
    "PARTICIPANT_CALLS",
    "SWITCH_INTERVAL_S",
    "START_IDS",
    "WORLD_TICK_S",
    "free_ports",
    "READY",
    "REPLY",
    "EmulatorEntry",
    "EmulatorHost",
    "EmulatorProcess",
    "ParticipantLink",
    "wait_for_socketcand",
]
