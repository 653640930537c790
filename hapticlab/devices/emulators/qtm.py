"""A fake Qualisys QTM real-time server on 127.0.0.1, seeing the simulated world.

:class:`QtmRtEmulator` speaks the subset of the QTM RT protocol (TCP,
little-endian) that the ``qtm_rt`` backend and the ``qtm-rt`` client use: the
welcome message, ``Version``, ``QTMVersion``, ``ByteOrder``, ``GetState``,
``GetParameters`` (General, 3D, 6D, All), ``GetCurrentFrame``,
``StreamFrames Frequency:n | FrequencyDivisor:n | AllFrames`` with the 3D and
6D components, ``StreamFrames Stop``, ``TakeControl``/``ReleaseControl`` and
the client closing the connection. Anything else gets an error packet.
Packets are built by :mod:`hapticlab.devices.qtm.rt_protocol`.

Behind the protocol it wraps a
:class:`~hapticlab.devices.simulated.backends.SimulatedMotionCaptureBackend`
(built with :func:`~hapticlab.devices.registry.grid_context`, so it sees
the rig's one simulated world on the emulators' grid clock), called under the
world's lock: the markers are the world's plus the simulated noise and
dropout, the frame number and camera timestamp are the simulated camera's.
Frames are streamed from the server's own thread at the requested rate in
wall time. On a simulated clock that stands still the camera frame does not
change: the server repeats it, with its frame number, as a frozen camera would.

Injection (tests, and the lead's fault drills): :meth:`~QtmRtEmulator.hide_marker`,
:meth:`~QtmRtEmulator.stop_streaming` / :meth:`~QtmRtEmulator.resume_streaming`,
:meth:`~QtmRtEmulator.drop_connection`; counters ``frames`` and ``commands``.
See ``docs/devices-qualisys.md``.
"""

from __future__ import annotations

import asyncio
import collections
import threading
import time
from typing import Any, NamedTuple

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from hapticlab.config.types import integer, real
from hapticlab.devices.qtm import rt_protocol as rt
from hapticlab.devices.qtm.backend import FrameTransform
from hapticlab.devices.registry import grid_context
from hapticlab.devices.simulated.backends import (
    MARKER_ROLES,
    SimulatedMotionCaptureBackend,
    shared_world,
)

SUPPORTED_VERSIONS = (8, 26)
"""Minor versions of RT protocol 1.x the emulator accepts (inclusive)."""

PARAMETER_SECTIONS = ("all", "general", "3d", "6d")
"""``GetParameters`` sections the emulator answers; other known ones give an empty XML."""

KNOWN_SECTIONS = (
    *PARAMETER_SECTIONS,
    "analog",
    "force",
    "gazevector",
    "eyetracker",
    "image",
    "skeleton",
    "skeleton:global",
    "calibration",
)

STREAM_COMPONENTS = ("3d", "6d")
"""Data components the emulator can send."""

HISTORY = 1024
"""Sent frames remembered in :attr:`QtmRtEmulator.history`."""


class SentFrame(NamedTuple):
    """A frame the server sent.

    Attributes
    ----------
    frame : int
        Frame number.
    camera_time : float
        The simulated camera's time of the frame, s (clock time).
    sent_at : float
        ``time.perf_counter()`` when it was written to the socket.
    markers_mm : (n, 3) float32 array
        The 3D component as sent (QTM frame, mm; NaN: missing), in label order.
    """

    frame: int
    camera_time: float
    sent_at: float
    markers_mm: np.ndarray


class _Session:
    """One client connection."""

    def __init__(self, writer: asyncio.StreamWriter) -> None:
        self.writer = writer
        self.version = "1.1"
        self.stream: asyncio.Task | None = None

    def stop_stream(self) -> None:
        if self.stream is not None:
            self.stream.cancel()
            self.stream = None


class QtmRtEmulator:
    """A fake QTM RT server streaming the simulated world's markers.

    Parameters
    ----------
    options : Options
    context : BackendContext
        The rig's context (the emulator's name as ``device``).
    bus : None
        Unused (the server is on TCP, not on a CAN bus).

    Attributes
    ----------
    port : int
        The bound TCP port (after :meth:`start`; ``options.port`` 0 picks a
        free one).
    frames : int
        Data packets sent (streamed and ``GetCurrentFrame``).
    commands : list of str
        Every command received, as sent by the client, in order.
    history : deque of SentFrame
        The last :data:`HISTORY` frames sent.
    labels : tuple of str
        QTM's 3D labels, in component order.
    body_names : tuple of str
        QTM's 6DOF bodies, in component order.
    """

    uses_world = True
    """It runs on the rig's simulated world (:class:`~hapticlab.devices.backends.WorldUser`)."""

    class Options(BaseModel):
        """Options of the emulated QTM.

        Attributes
        ----------
        host : str
            Address to listen on (keep 127.0.0.1).
        port : int
            TCP port; 0: a free one (see :attr:`QtmRtEmulator.port`).
        rate_hz : float
            Camera frequency of the simulated system, Hz.
        noise : float
            Marker noise per coordinate, m (the simulated backend's).
        dropout : float
            Probability that a marker is missing in a frame.
        labels : dict
            Simulated marker (shoulder, elbow, hand) -> QTM 3D label.
        extra_labels : list of str
            Further labels in QTM's project that the simulation does not
            show (always missing), after the simulated ones.
        bodies : dict
            Simulated rigid body (``handle``) -> QTM 6DOF body name.
        transform : FrameTransform
            From the apparatus frame to QTM's frame (before m -> mm).
        qtm_version : str
            Answer to ``QTMVersion`` after "QTM Version is ".
        cameras : int
            Cameras listed in the General parameters.
        """

        model_config = ConfigDict(extra="forbid", frozen=True)

        host: str = "127.0.0.1"
        port: integer(ge=0, le=65535) = rt.DEFAULT_PORT
        rate_hz: real(ge=1.0, le=10_000.0) = 100.0
        noise: real(ge=0.0, le=0.1) = 2e-4
        dropout: real(ge=0.0, le=1.0) = 0.0
        labels: dict[str, str] = Field(default_factory=lambda: {r: r for r in MARKER_ROLES})
        extra_labels: tuple[str, ...] = ()
        bodies: dict[str, str] = Field(default_factory=lambda: {"handle": "handle"})
        transform: FrameTransform = FrameTransform()
        qtm_version: str = "2024.2 (build 0, hapticlab emulator)"
        cameras: integer(ge=0, le=1000) = 8

        @model_validator(mode="after")
        def _names(self):
            unknown = set(self.bodies) - {"handle"}
            if unknown:
                raise ValueError(f"unknown simulated bodies {sorted(unknown)}; known: handle")
            names = list(self.labels.values()) + list(self.extra_labels)
            if len(set(names)) != len(names):
                raise ValueError(f"QTM labels must be distinct, got {names}")
            return self

    def __init__(self, options: Options, context: Any, bus: str | None = None) -> None:
        self.options = options
        self.context = context
        self.bus = bus
        ctx = grid_context(context)
        self.world = shared_world(ctx)
        sim_options = SimulatedMotionCaptureBackend.Options(
            rate_hz=options.rate_hz,
            noise=options.noise,
            labels=dict(options.labels),
            dropout=options.dropout,
        )
        self.camera = SimulatedMotionCaptureBackend(sim_options, ctx)
        self.labels: tuple[str, ...] = (*self.camera.marker_names, *options.extra_labels)
        self.body_names: tuple[str, ...] = tuple(options.bodies.values())
        self._roles = dict(options.labels)  # role -> label
        self._rotation = options.transform.matrix
        self._offset = options.transform.offset
        self.port = int(options.port)
        self.frames = 0
        self.commands: list[str] = []
        self.history: collections.deque[SentFrame] = collections.deque(maxlen=HISTORY)
        self._hidden: set[str] = set()
        self._paused = False
        self._sessions: set[_Session] = set()
        self._handlers: set[asyncio.Task] = set()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._server: asyncio.AbstractServer | None = None

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> None:
        """Listen on ``host:port`` (returns once the server accepts connections)."""
        if self._thread is not None:
            return
        self._loop = asyncio.new_event_loop()
        name = f"qtm-rt-emulator-{self.context.device or 'qtm'}"
        self._thread = threading.Thread(target=self._loop.run_forever, name=name, daemon=True)
        self._thread.start()
        try:
            self._call(self._listen(), 5.0)
        except BaseException:
            self.close()
            raise

    async def _listen(self) -> None:
        self._server = await asyncio.start_server(
            self._client, self.options.host, self.options.port
        )
        self.port = int(self._server.sockets[0].getsockname()[1])

    def endpoint(self) -> dict[str, Any]:
        """The address a client connects to, as ``qtm_rt`` backend options (``host``,
        ``port``): the rig puts it into the options of a device whose entry names this
        emulator (``emulator: NAME``), after :meth:`start` bound the port."""
        return {"host": self.options.host, "port": self.port}

    def close(self) -> None:
        """Close every connection and the server, stop the thread. Idempotent."""
        loop, thread = self._loop, self._thread
        if loop is None or loop.is_closed():
            return
        if thread is not None and thread.is_alive():
            try:
                self._call(self._shutdown(), 2.0)
            except Exception:  # noqa: BLE001, S110 - closing must go on
                pass
            loop.call_soon_threadsafe(loop.stop)
            thread.join(2.0)
        if thread is None or not thread.is_alive():
            loop.close()

    async def _shutdown(self) -> None:
        if self._server is not None:
            self._server.close()
        handlers = list(self._handlers)
        await self._drop_all()
        if handlers:  # closed sockets end them (cancelling them makes asyncio log an error)
            await asyncio.wait(handlers, timeout=1.0)
        tasks = [t for t in asyncio.all_tasks() if t is not asyncio.current_task()]
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)

    def _call(self, coro, timeout: float) -> Any:
        if self._loop is None or self._loop.is_closed():
            coro.close()
            raise RuntimeError("the QTM emulator is not running (start() first)")
        return asyncio.run_coroutine_threadsafe(coro, self._loop).result(timeout)

    # ------------------------------------------------------------------ injection
    def hide_marker(self, name: str, hidden: bool = True) -> None:
        """Marker ``name`` (simulated role or QTM label) is lost (NaN) until un-hidden."""
        label = self._roles.get(name, name)
        if label not in self.labels:
            known = ", ".join([*self._roles, *self.labels])
            raise ValueError(f"unknown marker {name!r}; known: {known}")
        if hidden:
            self._hidden.add(label)
        else:
            self._hidden.discard(label)

    def stop_streaming(self) -> None:
        """Stop sending frames; the connections stay open (a hung QTM)."""
        self._paused = True

    def resume_streaming(self) -> None:
        """Send frames again after :meth:`stop_streaming`."""
        self._paused = False

    def drop_connection(self) -> None:
        """Close every client connection from the server side (QTM gone).

        The server keeps listening, so a client can connect again.
        """
        self._call(self._drop_all(), 2.0)

    async def _drop_all(self) -> None:
        for session in list(self._sessions):
            session.stop_stream()
            session.writer.close()
        self._sessions.clear()

    # ------------------------------------------------------------------ connection
    async def _client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        session = _Session(writer)
        self._sessions.add(session)
        handler = asyncio.current_task()
        self._handlers.add(handler)
        writer.write(rt.command_packet(rt.WELCOME))
        try:
            while True:
                size, kind = rt.HEADER.unpack(await reader.readexactly(rt.HEADER.size))
                payload = await reader.readexactly(max(size - rt.HEADER.size, 0))
                if kind == rt.PacketType.PacketCommand:
                    text = rt.text_of(payload)
                    self.commands.append(text)
                    self._dispatch(session, text)
                elif kind == rt.PacketType.PacketXML:
                    writer.write(rt.error_packet("Setting parameters failed"))
                else:
                    writer.write(rt.error_packet(f"Unexpected packet type {kind}"))
        except (asyncio.IncompleteReadError, ConnectionError):
            pass
        finally:
            session.stop_stream()
            self._sessions.discard(session)
            self._handlers.discard(handler)
            writer.close()

    def _dispatch(self, session: _Session, text: str) -> None:
        """Answer one command (QTM's commands are case-insensitive)."""
        words = text.split()
        verb = words[0].lower() if words else ""
        args = [w.lower() for w in words[1:]]
        handler = {
            "version": self._version,
            "qtmversion": lambda s, a: rt.command_packet(
                f"QTM Version is {self.options.qtm_version}"
            ),
            "byteorder": lambda s, a: rt.command_packet("Byte order is little endian"),
            "getstate": lambda s, a: rt.event_packet(rt.Event.EventCaptureStarted),
            "getparameters": self._parameters,
            "getcurrentframe": self._current_frame,
            "streamframes": self._stream_frames,
            "takecontrol": lambda s, a: rt.command_packet("You are now master"),
            "releasecontrol": lambda s, a: rt.command_packet("You are now a regular client"),
        }.get(verb)
        if handler is None:
            reply = rt.error_packet(f"Command not supported by the hapticlab emulator: {text}")
        else:
            reply = handler(session, args)
        if reply:
            session.writer.write(reply)

    def _version(self, session: _Session, args: list[str]) -> bytes:
        if not args:
            return rt.command_packet(f"Version is {session.version}")
        major, _, minor = args[0].partition(".")
        low, high = SUPPORTED_VERSIONS
        if major == "1" and minor.isdigit() and low <= int(minor) <= high:
            session.version = args[0]
            return rt.command_packet(f"Version set to {args[0]}")
        return rt.error_packet("Version NOT supported")

    def _parameters(self, session: _Session, args: list[str]) -> bytes:
        unknown = [a for a in args if a not in KNOWN_SECTIONS]
        if not args or unknown:
            return rt.error_packet("Parse error")
        every = "all" in args
        general = every or "general" in args
        return rt.xml_packet(
            rt.parameters_xml(
                session.version,
                frequency_hz=self.options.rate_hz if general else None,
                cameras=self.options.cameras if general else None,
                labels=self.labels if every or "3d" in args else None,
                bodies=self.body_names if every or "6d" in args else None,
                camera_model="Emulated camera",
            )
        )

    def _components(self, args: list[str]) -> list[str] | None:
        """The requested data components, or None when one is not supported."""
        wanted = list(STREAM_COMPONENTS) if "all" in args else args
        if not wanted or any(c not in STREAM_COMPONENTS for c in wanted):
            return None
        return wanted

    def _current_frame(self, session: _Session, args: list[str]) -> bytes:
        components = self._components(args)
        if components is None:
            return rt.error_packet(
                f"Parse error (the emulator sends {', '.join(STREAM_COMPONENTS)})"
            )
        return self._frame_packet(components)

    def _stream_frames(self, session: _Session, args: list[str]) -> bytes:
        if args == ["stop"]:
            session.stop_stream()
            return b""
        period = self._period(args[0]) if args else None
        components = self._components(args[1:])
        if period is None or components is None:
            return rt.error_packet("Parse error")
        session.stop_stream()
        session.stream = asyncio.get_running_loop().create_task(
            self._stream(session, period, components)
        )
        return b""

    def _period(self, rate: str) -> float | None:
        """Seconds between frames for ``allframes``, ``frequency:n`` or ``frequencydivisor:n``."""
        camera = self.options.rate_hz
        kind, _, value = rate.partition(":")
        try:
            n = float(value) if value else None
        except ValueError:
            return None
        if kind == "allframes" and n is None:
            return 1.0 / camera
        if kind == "frequency" and n is not None and n > 0:
            return 1.0 / min(n, camera)
        if kind == "frequencydivisor" and n is not None and n >= 1:
            return round(n) / camera
        return None

    async def _stream(self, session: _Session, period: float, components: list[str]) -> None:
        """Send a frame every ``period`` s of wall time (no catching up after a stall)."""
        deadline = time.perf_counter()
        writer = session.writer
        while not writer.is_closing():
            if not self._paused:
                writer.write(self._frame_packet(components))
                if writer.transport.get_write_buffer_size() > 1 << 20:
                    await writer.drain()  # a client that does not read: do not buffer forever
            deadline += period
            delay = deadline - time.perf_counter()
            if delay < -period:
                deadline, delay = time.perf_counter(), 0.0
            await asyncio.sleep(max(delay, 0.0))

    # ------------------------------------------------------------------ frames
    def _frame_packet(self, components: list[str]) -> bytes:
        """The data packet of the simulated camera's present frame."""
        with self.world.lock:
            frame = self.camera.read()
        parts = []
        points = np.full((len(self.labels), 3), np.nan, dtype="<f4")
        if "3d" in components:
            for i, label in enumerate(self.labels):
                p = frame.markers.get(label)
                if p is not None and label not in self._hidden:
                    points[i] = (self._rotation @ p + self._offset) * 1000.0
            parts.append(rt.component_3d(points))
        if "6d" in components:
            bodies = []
            for sim_name in self.options.bodies:
                pose = frame.bodies[sim_name]
                bodies.append(
                    (
                        (self._rotation @ pose.position + self._offset) * 1000.0,
                        self._rotation @ pose.rotation,
                    )
                )
            parts.append(rt.component_6d(bodies))
        data = rt.data_packet(round(frame.timestamp * 1e6), frame.frame, parts)
        self.frames += 1
        self.history.append(SentFrame(frame.frame, frame.timestamp, time.perf_counter(), points))
        return data

    def __repr__(self) -> str:
        state = "running" if self._thread is not None else "not started"
        return f"QtmRtEmulator({self.options.host}:{self.port}, {state})"


__all__ = ["QtmRtEmulator", "SentFrame"]
