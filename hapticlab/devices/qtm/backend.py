"""Qualisys motion capture over the QTM real-time protocol (``qtm_rt`` backend).

Qualisys cameras have no CAN interface: Qualisys Track Manager (QTM) serves
their labelled markers and rigid bodies over TCP with its RT protocol
(:mod:`hapticlab.devices.qtm.rt_protocol`). This backend is its client, built
on the maintained ``qtm-rt`` package (its ``QTMProtocol`` and
``QRTConnection``), which runs on asyncio: the backend keeps one background
thread with its own event loop per device, from :meth:`configure` to
:meth:`cleanup`.

Lifecycle:

- ``configure``: connect, ``Version``, ``QTMVersion``, ``GetParameters
  General 3D [6D]``; every configured label must exist in QTM (the error lists
  QTM's labels). No control of QTM is taken: the client only reads.
- ``activate``: ``StreamFrames Frequency:N 3D [6D]`` (``AllFrames`` when
  ``rate_hz`` is None); the receive callback keeps the newest frame.
- ``read``: the newest frame, in m, apparatus frame; in INACTIVE, and in poll
  mode (``mode: poll``, a rig-file option), one ``GetCurrentFrame`` round trip
  instead.
- ``deactivate``: ``StreamFrames Stop``; ``cleanup``: disconnect, stop the
  thread.

Time: a frame's ``timestamp`` is the session clock (``context.clock.now()``)
when the frame was received, not QTM's camera time, so it is comparable with
every other reading of the rig (it includes the network latency, about a
millisecond on a lab network). Staleness is judged on the wall clock
(``time.perf_counter``), because it is about a TCP connection: no frame for
``stale_after_s`` makes :meth:`read` raise, and so does a connection QTM closed.
See ``docs/devices-qualisys.md``.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import threading
import time
from collections.abc import Callable, Coroutine
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator
from qtm_rt.packet import QRTComponentType, QRTPacket
from qtm_rt.protocol import QRTCommandException, QTMProtocol
from qtm_rt.qrt import QRTConnection

from hapticlab.config.types import Timeout, integer, real
from hapticlab.devices.qtm import rt_protocol
from hapticlab.devices.readings import MocapFrame, RigidBodyPose
from hapticlab.devices.registry import BackendContext

MM = 1e-3
"""m per mm: QTM reports positions in mm."""

MIN_MINOR_VERSION = 8
"""qtm-rt does not support RT protocol versions older than 1.8."""

_IDENTITY = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
_Entry = real()
"""An entry of a rotation matrix (the orthonormality check bounds it)."""
_Row = tuple[_Entry, _Entry, _Entry]
_Offset = real(ge=-100.0, le=100.0)
"""A translation coordinate, m (a motion-capture volume is metres across)."""


class FrameTransform(BaseModel):
    """A rigid transform ``p_to = rotation @ p_from + translation`` (m).

    Attributes
    ----------
    rotation : 3 x 3 floats
        Proper rotation matrix (orthonormal, determinant +1), rows first.
    translation : 3 floats
        m.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    rotation: tuple[_Row, _Row, _Row] = _IDENTITY
    translation: tuple[_Offset, _Offset, _Offset] = (0.0, 0.0, 0.0)

    @field_validator("rotation")
    @classmethod
    def _proper_rotation(cls, v):
        r = np.asarray(v, dtype=float)
        if not np.allclose(r @ r.T, np.eye(3), atol=1e-6) or not np.isclose(
            np.linalg.det(r), 1.0, atol=1e-6
        ):
            raise ValueError("rotation must be orthonormal with determinant +1")
        return v

    @property
    def matrix(self) -> np.ndarray:
        """The rotation, (3, 3) array."""
        return np.asarray(self.rotation, dtype=float)

    @property
    def offset(self) -> np.ndarray:
        """The translation, (3,) array, m."""
        return np.asarray(self.translation, dtype=float)

    def inverse(self) -> FrameTransform:
        """The transform back: ``p_from = R.T @ (p_to - t)``."""
        r = self.matrix.T
        return FrameTransform(
            rotation=tuple(map(tuple, r.tolist())), translation=tuple((-r @ self.offset).tolist())
        )


class _LoopThread:
    """An asyncio event loop running in its own daemon thread."""

    def __init__(self, name: str) -> None:
        self.loop = asyncio.new_event_loop()
        self.thread = threading.Thread(target=self._main, name=name, daemon=True)
        self.thread.start()

    def _main(self) -> None:
        asyncio.set_event_loop(self.loop)
        self.loop.run_forever()

    def run(self, coro: Coroutine[Any, Any, Any], timeout: float) -> Any:
        """Run ``coro`` on the loop and wait for its result (at most ``timeout`` s)."""
        future = asyncio.run_coroutine_threadsafe(coro, self.loop)
        try:
            return future.result(timeout)
        except concurrent.futures.TimeoutError:
            future.cancel()
            raise TimeoutError(f"no answer within {timeout:g} s") from None

    def stop(self) -> None:
        """Stop the loop (pending tasks cancelled), join the thread, close the loop."""
        if self.loop.is_closed():
            return

        async def _cancel_all() -> None:
            tasks = [t for t in asyncio.all_tasks() if t is not asyncio.current_task()]
            for task in tasks:
                task.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)

        if self.thread.is_alive():
            try:
                self.run(_cancel_all(), 1.0)
            except Exception:  # noqa: BLE001, S110 - stopping must go on
                pass
            self.loop.call_soon_threadsafe(self.loop.stop)
            self.thread.join(2.0)
        if not self.thread.is_alive():
            self.loop.close()


class QtmRtMotionCaptureBackend:
    """Markers and rigid bodies from Qualisys QTM over its RT protocol (TCP).

    Parameters
    ----------
    options : Options
    context : BackendContext
        ``context.clock`` stamps the received frames.

    Attributes
    ----------
    marker_names : tuple of str
        The apparatus names of the markers (the keys of ``options.markers``).
    qtm_labels : list of str
        The 3D labels QTM reported at :meth:`configure`.
    """

    model = "Qualisys QTM (RT protocol over TCP)"

    loop_runner: Callable[[str], _LoopThread] = _LoopThread
    """Makes the event-loop runner of :meth:`configure` from a thread name (an object
    with ``run(coro, timeout)`` and ``stop()``); a protocol test gives one that runs
    the loop on the test's own thread."""

    class Options(BaseModel):
        """Options of the Qualisys backend.

        Attributes
        ----------
        host : str
            Address of the computer running QTM.
        port : int
            QTM's little-endian RT port (22223 by default in QTM).
        version : str
            RT protocol version requested (``Version`` command), ``1.8`` or
            later (qtm-rt's minimum); the layouts used here are the same in
            all of them.
        rate_hz : float or None
            Stream rate requested, ``StreamFrames Frequency:N`` with N the
            rounded value; None: ``AllFrames`` (every frame QTM processes).
        markers : dict
            Apparatus name -> QTM 3D label (the labels of QTM's project, as
            listed in its 3D parameters). The arm measurement needs
            ``shoulder``, ``elbow`` and ``hand``.
        bodies : dict
            Apparatus name -> QTM 6DOF body name; empty: no 6D component.
        transform : FrameTransform
            From QTM's frame (after mm -> m) to the apparatus frame.
        connect_timeout_s : float
            Longest wait for the TCP connection, s.
        command_timeout_s : float
            Longest wait for a command's answer, s.
        stale_after_s : float
            :meth:`read` raises when no frame arrived for this long (wall
            clock), s.
        mode : {"stream", "poll"}
            ``stream`` (default): :meth:`activate` starts ``StreamFrames`` and
            :meth:`read` returns the newest streamed frame; ``poll``: every
            :meth:`read` is one ``GetCurrentFrame`` round trip (a QTM that
            answers with the camera frame of the moment asked, such as the
            emulated one of ``devices/emulated.yaml``, whose session time is
            simulated).
        """

        model_config = ConfigDict(extra="forbid", frozen=True)

        host: str = Field("127.0.0.1", min_length=1)
        port: integer(ge=1, le=65535) = rt_protocol.DEFAULT_PORT
        version: str = Field("1.22", pattern=r"^1\.\d+$")
        rate_hz: real(ge=1.0, le=10_000.0) | None = 100.0
        markers: dict[str, str] = Field(
            default_factory=lambda: {"shoulder": "shoulder", "elbow": "elbow", "hand": "hand"}
        )
        bodies: dict[str, str] = Field(default_factory=dict)
        transform: FrameTransform = FrameTransform()
        connect_timeout_s: Timeout = 2.0
        command_timeout_s: Timeout = 2.0
        stale_after_s: real(gt=0.0, le=60.0) = 0.5
        mode: Literal["stream", "poll"] = "stream"

        @field_validator("version")
        @classmethod
        def _supported(cls, v):
            if int(v.split(".")[1]) < MIN_MINOR_VERSION:
                raise ValueError(f"RT protocol {v} is older than 1.{MIN_MINOR_VERSION} (qtm-rt)")
            return v

        @model_validator(mode="after")
        def _names(self):
            if not self.markers:
                raise ValueError("markers must name at least one marker")
            for what, table in (("marker labels", self.markers), ("body names", self.bodies)):
                if len(set(table.values())) != len(table):
                    raise ValueError(f"QTM {what} must be distinct, got {list(table.values())}")
            return self

    def __init__(self, options: Options, context: BackendContext) -> None:
        self.options = options
        self.context = context
        self.clock = context.clock
        self.device = context.device or "qtm"
        self.marker_names: tuple[str, ...] = tuple(options.markers)
        self.body_names: tuple[str, ...] = tuple(options.bodies)
        self.qtm_labels: list[str] = []
        self.qtm_bodies: list[str] = []
        self._rotation = options.transform.matrix
        self._offset = options.transform.offset
        self._components = ["3d"] + (["6d"] if options.bodies else [])
        self.polled = options.mode == "poll"
        """Frames are polled (``GetCurrentFrame`` per read), not streamed."""
        self._port = int(options.port)
        self._runner: _LoopThread | None = None
        self._connection: QRTConnection | None = None
        self._marker_index = np.zeros(0, dtype=int)
        self._body_index: list[int] = []
        self._streaming = False
        self._closing = False
        self._lost: str | None = None
        self._error: Exception | None = None
        self._latest: tuple[MocapFrame, float] | None = None
        self._first = threading.Event()
        self._stream_start = 0.0
        self.frames_received = 0
        """Frames decoded since :meth:`activate`."""

    # ------------------------------------------------------------------ helpers
    @property
    def _where(self) -> str:
        return f"QTM at {self.options.host}:{self._port}"

    def _run(self, coro: Coroutine[Any, Any, Any], timeout: float | None = None) -> Any:
        if self._runner is None:
            coro.close()
            raise RuntimeError(f"Qualisys: not connected to {self._where} (configure first)")
        return self._runner.run(coro, timeout or self.options.command_timeout_s + 1.0)

    def _on_disconnect(self, exc: Exception | None) -> None:
        """qtm-rt's disconnect callback (loop thread)."""
        if not self._closing:
            self._lost = "closed by QTM" if exc is None else f"{type(exc).__name__}: {exc}"

    async def _connect(self) -> QRTConnection:
        """What ``qtm_rt.connect`` does, with timeouts and errors that say what failed."""
        o = self.options
        loop = asyncio.get_running_loop()

        def protocol() -> QTMProtocol:
            return QTMProtocol(loop=loop, on_disconnect=self._on_disconnect)

        try:
            transport, proto = await asyncio.wait_for(
                loop.create_connection(protocol, o.host, self._port), o.connect_timeout_s
            )
        except (OSError, asyncio.TimeoutError) as exc:
            reason = "timed out" if isinstance(exc, asyncio.TimeoutError) else str(exc)
            raise ConnectionError(f"Qualisys: cannot connect to {self._where}: {reason}") from None
        try:
            await asyncio.wait_for(proto.set_version(o.version), o.command_timeout_s)
        except (QRTCommandException, asyncio.TimeoutError) as exc:
            transport.close()
            reason = _reason(exc) if isinstance(exc, QRTCommandException) else "no answer"
            raise ConnectionError(
                f"Qualisys: {self._where} refused RT protocol version {o.version}: {reason}"
            ) from None
        return QRTConnection(proto, timeout=o.command_timeout_s)

    # ------------------------------------------------------------------ lifecycle
    def configure(self) -> dict[str, str]:
        """Connect, read QTM's version and parameters, check the labels.

        Raises
        ------
        ConnectionError
            QTM cannot be reached or refuses the protocol version.
        ValueError
            A configured marker label or body name does not exist in QTM (the
            message lists QTM's).
        """
        self._close()
        self._runner = self.loop_runner(f"qtm-rt-{self.device}")
        try:
            return self._configure()
        except BaseException:
            self._close()
            raise

    def _configure(self) -> dict[str, str]:
        o = self.options
        self._connection = self._run(self._connect(), o.connect_timeout_s + o.command_timeout_s + 1)
        conn = self._connection
        qtm_version = _text(self._run(conn.qtm_version()))
        sections = ["general", "3d"] + (["6d"] if o.bodies else [])
        xml = self._run(conn.get_parameters(parameters=sections))
        self.qtm_labels = rt_protocol.xml_labels(xml)
        self.qtm_bodies = rt_protocol.xml_bodies(xml) if o.bodies else []
        self._marker_index = np.array(
            _indices("3D marker label", o.markers, self.qtm_labels), dtype=int
        )
        self._body_index = _indices("6DOF body", o.bodies, self.qtm_bodies)
        cameras = rt_protocol.xml_camera_count(xml)
        frequency = rt_protocol.xml_frequency(xml)
        return {
            "vendor": "Qualisys",
            "model": self.model,
            "serial": f"{o.host}:{self._port}",
            "mode": "poll" if self.polled else "stream",
            "qtm_version": qtm_version.removeprefix("QTM Version is ").strip(),
            "rt_protocol": o.version,
            "cameras": "unknown" if cameras is None else str(cameras),
            "frequency_hz": "unknown" if frequency is None else f"{frequency:g}",
            "marker_labels": ", ".join(self.qtm_labels),
            "markers": ", ".join(f"{k}={v}" for k, v in o.markers.items()),
            "bodies": ", ".join(f"{k}={v}" for k, v in o.bodies.items()),
        }

    def activate(self) -> None:
        """Start streaming 3D (and 6D) frames; returns once the first frame arrived.

        In poll mode nothing is started: every :meth:`read` asks for the
        current frame.
        """
        self._check_connection()
        if self.polled:
            return
        rate = self.options.rate_hz
        frames = "allframes" if rate is None else f"frequency:{max(round(rate), 1)}"
        self._latest = None
        self._first.clear()
        self.frames_received = 0
        self._stream_start = time.perf_counter()
        self._streaming = True
        try:
            self._run(
                self._connection.stream_frames(
                    frames=frames, components=self._components, on_packet=self._on_packet
                )
            )
        except BaseException:
            self._streaming = False
            raise

    def deactivate(self) -> None:
        """Stop streaming (``StreamFrames Stop``); a lost connection is not an error here."""
        was = self._streaming
        self._streaming = False
        if was and self._connection is not None and self._lost is None:
            self._run(self._connection.stream_frames_stop())

    def cleanup(self) -> None:
        """Disconnect and stop the client thread."""
        self._close()

    def reset_fault(self) -> None:
        """Drop the connection and the fault; :meth:`configure` connects again."""
        self._close()

    def _close(self) -> None:
        self._closing = True
        runner, conn = self._runner, self._connection
        self._runner = self._connection = None
        self._streaming = False
        if runner is not None:
            if conn is not None and conn.has_transport():
                try:
                    runner.run(_disconnect(conn), 1.0)
                except Exception:  # noqa: BLE001, S110 - closing must go on
                    pass
            runner.stop()
        self._closing = False
        self._lost = None
        self._error = None
        self._latest = None

    # ------------------------------------------------------------------ frames
    def _on_packet(self, packet: QRTPacket) -> None:
        """qtm-rt's packet callback (loop thread): keep the newest frame."""
        t = self.clock.now()
        try:
            frame = self._decode(packet, t)
        except Exception as exc:  # noqa: BLE001 - kept for read() to raise
            self._error = exc
            return
        self._latest = (frame, time.perf_counter())
        self.frames_received += 1
        self._first.set()

    def _decode(self, packet: QRTPacket, timestamp: float) -> MocapFrame:
        """The frame of a data packet: m, apparatus frame, by apparatus name."""
        markers: dict[str, np.ndarray] = {}
        missing: set[str] = set()
        points = _points_mm(packet)
        idx = self._marker_index
        picked = np.full((len(idx), 3), np.nan)
        ok = idx < len(points)
        picked[ok] = points[idx[ok]]
        positions = (picked * MM) @ self._rotation.T + self._offset
        for name, p in zip(self.marker_names, positions, strict=True):
            if np.isfinite(p).all():
                markers[name] = p
            else:
                markers[name] = np.full(3, np.nan)
                missing.add(name)
        bodies = self._decode_bodies(packet) if self._body_index else {}
        return MocapFrame(int(packet.framenumber), timestamp, markers, frozenset(missing), bodies)

    def _decode_bodies(self, packet: QRTPacket) -> dict[str, RigidBodyPose]:
        """The rigid bodies of the packet; an untracked body has NaN position and rotation."""
        got = packet.get_6d() if QRTComponentType.Component6d in packet.components else None
        seen = got[1] if got is not None else []
        out = {}
        for name, i in zip(self.body_names, self._body_index, strict=True):
            if i < len(seen):
                position, rotation = seen[i]
                p = np.array(tuple(position), dtype=float) * MM
                r = rt_protocol.rotation_from_qtm(rotation.matrix)
            else:
                p, r = np.full(3, np.nan), np.full((3, 3), np.nan)
            if not (np.isfinite(p).all() and np.isfinite(r).all()):
                out[name] = RigidBodyPose(np.full(3, np.nan), np.full((3, 3), np.nan))
                continue
            out[name] = RigidBodyPose(self._rotation @ p + self._offset, self._rotation @ r)
        return out

    def _check_connection(self) -> None:
        if self._error is not None:
            raise RuntimeError(f"Qualisys: a frame from {self._where} could not be decoded") from (
                self._error
            )
        if self._lost is not None:
            raise ConnectionError(f"Qualisys: connection to {self._where} lost ({self._lost})")
        if self._connection is None:
            raise RuntimeError(f"Qualisys: not connected to {self._where} (configure first)")

    def read(self) -> MocapFrame:
        """The newest frame (m, apparatus frame).

        Raises
        ------
        ConnectionError
            QTM closed the connection.
        TimeoutError
            No frame for ``stale_after_s`` (message ``Qualisys: no frame for
            0.52 s (connection lost?)``).
        """
        self._check_connection()
        if not self._streaming:  # INACTIVE, or poll mode
            return self._current_frame()
        latest = self._latest
        if latest is None:  # between StreamFrames and the first frame
            self._first.wait(max(self._stream_start + self.options.stale_after_s - _now(), 0.0))
            self._check_connection()
            latest = self._latest
        since = latest[1] if latest is not None else self._stream_start
        age = _now() - since
        if latest is None or age > self.options.stale_after_s:
            raise TimeoutError(f"Qualisys: no frame for {age:.2f} s (connection lost?)")
        return latest[0]

    def _current_frame(self) -> MocapFrame:
        """One ``GetCurrentFrame`` round trip (INACTIVE: nothing is streaming)."""
        try:
            packet = self._run(self._connection.get_current_frame(components=self._components))
        except (TimeoutError, asyncio.TimeoutError):
            self._check_connection()
            raise TimeoutError(
                f"Qualisys: {self._where} sent no frame for GetCurrentFrame within "
                f"{self.options.command_timeout_s:g} s (is QTM measuring?)"
            ) from None
        if not isinstance(packet, QRTPacket):
            raise RuntimeError(f"Qualisys: unexpected answer to GetCurrentFrame: {packet!r}")
        return self._decode(packet, self.clock.now())


# ---------------------------------------------------------------------------- helpers
def _now() -> float:
    return time.perf_counter()


def _text(response: Any) -> str:
    return (
        response.decode("ascii", errors="replace") if isinstance(response, bytes) else str(response)
    )


def _reason(exc: QRTCommandException) -> str:
    return _text(exc.value)


async def _disconnect(conn: QRTConnection) -> None:
    conn.disconnect()
    await asyncio.sleep(0)  # let the transport close (connection_lost runs)


def _points_mm(packet: QRTPacket) -> np.ndarray:
    """The 3D markers of a packet, (n, 3) in mm (empty without a 3D component)."""
    if QRTComponentType.Component3d not in packet.components:
        return np.zeros((0, 3))
    _, points = packet.get_3d_markers()
    if not points:
        return np.zeros((0, 3))
    return np.array([tuple(p) for p in points], dtype=float).reshape(-1, 3)


def _indices(what: str, wanted: dict[str, str], available: list[str]) -> list[int]:
    """Index in QTM's list of each wanted name; ValueError lists QTM's names."""
    unknown = [f"{qtm!r} (for {name!r})" for name, qtm in wanted.items() if qtm not in available]
    if unknown:
        listed = ", ".join(available) if available else "none"
        raise ValueError(
            f"Qualisys: QTM has no {what} {', '.join(unknown)}; QTM's {what}s: {listed}"
        )
    return [available.index(qtm) for qtm in wanted.values()]


__all__ = ["MM", "FrameTransform", "QtmRtMotionCaptureBackend"]
