"""The Qualisys backend against a scripted QTM on a loopback socket: exact bytes, milliseconds.

The bytes are written from the QTM RT protocol documentation (as cited in
``docs/devices-qualisys.md``; ``qtm_rt.packet`` is the client's parser of
the same layouts): on the little-endian port every packet is ``uint32 size``
(header included), ``uint32 type`` (0 error, 1 command, 2 XML, 3 data), then
the payload; commands, responses and XML are NUL-terminated ASCII; QTM sends
"QTM RT Interface connected" on connect. A data packet is ``int64 timestamp
(µs), uint32 frame number, uint32 component count``, then each component
``uint32 size, uint32 type``; the 3D component (type 1) is ``uint32 marker
count, uint16 2D drop rate, uint16 out-of-sync rate`` and ``float32 x, y, z``
per marker in mm (NaN: not seen).

The scripted server runs on the backend's own event loop, which the test runs on
its own thread (:attr:`QtmRtMotionCaptureBackend.loop_runner`): no thread, no sleep.
"""

from __future__ import annotations

import asyncio
import math
import struct

import numpy as np
import pytest
from pydantic import ValidationError

from hapticlab.clock import SimulatedClock
from hapticlab.devices.qtm.backend import QtmRtMotionCaptureBackend
from hapticlab.devices.registry import BackendContext

pytestmark = pytest.mark.protocol


def packet(kind: int, payload: bytes) -> bytes:
    """Header (size including the 8 header bytes, type) and payload, little-endian."""
    return struct.pack("<II", 8 + len(payload), kind) + payload


def command(text: str) -> bytes:
    """A command packet (type 1): the ASCII text and its NUL."""
    return packet(1, text.encode() + b"\0")


def error(text: str) -> bytes:
    return packet(0, text.encode() + b"\0")


def xml(text: str) -> bytes:
    return packet(2, text.encode() + b"\0")


def frame_3d(timestamp_us: int, frame: int, markers_mm) -> bytes:
    """A data packet (type 3) with one 3D component."""
    body = struct.pack("<Ihh", len(markers_mm), 0, 0)
    body += b"".join(struct.pack("<3f", *m) for m in markers_mm)
    component = struct.pack("<II", 8 + len(body), 1) + body
    return packet(3, struct.pack("<qII", timestamp_us, frame, 1) + component)


PARAMETERS = (
    "<QTM_Parameters_Ver_1.22><General><Frequency>100</Frequency>"
    "<Camera><ID>1</ID></Camera><Camera><ID>2</ID></Camera></General>"
    "<The_3D><AxisUpwards>+Z</AxisUpwards><Labels>3</Labels>"
    "<Label><Name>S</Name></Label><Label><Name>E</Name></Label>"
    "<Label><Name>H</Name></Label></The_3D></QTM_Parameters_Ver_1.22>"
)

CONNECT = [
    (command("version 1.22"), [command("Version set to 1.22")]),
    (command("qtmversion"), [command("QTM Version is 2024.2 (build 1234)")]),
    (command("getparameters general 3d"), [xml(PARAMETERS)]),
]

MARKERS = {"shoulder": "S", "elbow": "E", "hand": "H"}


class ScriptedQtm(asyncio.Protocol):
    """The server end: the welcome, then for each expected request its replies."""

    def __init__(self, script: list[tuple[bytes, list[bytes]]]) -> None:
        self.script = list(script)
        self.errors: list[str] = []
        self._buffer = b""
        self.transport: asyncio.Transport | None = None

    def connection_made(self, transport) -> None:
        self.transport = transport
        transport.write(command("QTM RT Interface connected"))

    def data_received(self, data: bytes) -> None:
        self._buffer += data
        while self._buffer and not self.errors:
            if not self.script:
                self.errors.append(f"unexpected bytes {self._buffer!r}: the script is finished")
                return
            expected, replies = self.script[0]
            if len(self._buffer) < len(expected):
                if not expected.startswith(self._buffer):
                    self.errors.append(f"sent {self._buffer!r}, the script expects {expected!r}")
                return
            head, self._buffer = self._buffer[: len(expected)], self._buffer[len(expected) :]
            if head != expected:
                self.errors.append(f"sent {head!r}, the script expects {expected!r}")
                return
            self.script.pop(0)
            for reply in replies:
                self.transport.write(reply)

    def done(self) -> None:
        left = [expected for expected, _ in self.script]
        assert not self.errors and not left, (self.errors, left)


class InlineLoop:
    """An event loop run on the caller's thread, one coroutine at a time (the
    backend's ``loop_runner``), with the scripted server listening on it."""

    def __init__(self, server: ScriptedQtm) -> None:
        self.loop = asyncio.new_event_loop()
        self.server = self.loop.run_until_complete(
            self.loop.create_server(lambda: server, "127.0.0.1", 0)
        )
        self.port = self.server.sockets[0].getsockname()[1]

    def run(self, coro, timeout: float):
        return self.loop.run_until_complete(asyncio.wait_for(coro, timeout))

    def stop(self) -> None:
        if not self.loop.is_closed():
            self.server.close()
            self.loop.run_until_complete(self.server.wait_closed())
            self.loop.close()


@pytest.fixture
def qtm():
    """``qtm(script, **options) -> (backend, server)``: the backend connects to a scripted
    QTM; the script must be played to its end."""
    made = []

    def make(script, **options):
        server = ScriptedQtm(script)
        runner = InlineLoop(server)
        o = QtmRtMotionCaptureBackend.Options(port=runner.port, **{"markers": MARKERS, **options})
        backend = QtmRtMotionCaptureBackend(o, BackendContext(SimulatedClock(), "mocap"))
        backend.loop_runner = lambda name: runner
        made.append((backend, server, runner))
        return backend, server

    yield make
    for backend, server, runner in made:
        backend.cleanup()
        runner.stop()
        server.done()


def test_connect_and_a_polled_frame_in_metres(qtm):
    markers = [(300.0, -150.5, 20.0), (550.25, 0.0, 20.0), (math.nan, math.nan, math.nan)]
    current = [(command("getcurrentframe 3d"), [frame_3d(1_000_000, 77, markers)])]
    backend, _ = qtm(CONNECT + current, mode="poll")
    identity = backend.configure()
    assert backend.polled  # mode: poll, a GetCurrentFrame per read
    assert identity["cameras"] == "2" and identity["frequency_hz"] == "100"
    assert identity["qtm_version"] == "2024.2 (build 1234)"
    assert backend.qtm_labels == ["S", "E", "H"]
    backend.clock.sleep(0.25)
    frame = backend.read()
    assert frame.frame == 77 and frame.timestamp == 0.25  # the session clock at reception
    np.testing.assert_allclose(frame.markers["shoulder"], [0.3, -0.1505, 0.02], atol=1e-7)
    np.testing.assert_allclose(frame.markers["elbow"], [0.55025, 0.0, 0.02], atol=1e-7)
    assert frame.missing == {"hand"} and np.isnan(frame.markers["hand"]).all()


def test_stream_frames_at_the_rate_then_stop(qtm):
    markers = [(1.0, 2.0, 3.0), (4.0, 5.0, 6.0), (7.0, 8.0, 9.0)]
    # StreamFrames has no command answer: the first data packet acknowledges it
    stream = [(command("streamframes frequency:200 3d"), [frame_3d(5, 3, markers)])]
    stop = [(command("streamframes stop"), [])]
    backend, _ = qtm(CONNECT + stream + stop, mode="stream", rate_hz=200.0)
    backend.configure()
    backend.activate()
    frame = backend.read()
    assert frame.frame == 3
    np.testing.assert_allclose(frame.markers["hand"], [0.007, 0.008, 0.009], atol=1e-9)
    backend.deactivate()


def test_a_refused_protocol_version_is_a_connection_error(qtm):
    script = [(command("version 1.22"), [error("Version NOT supported")])]
    backend, _ = qtm(script)
    with pytest.raises(ConnectionError, match="refused RT protocol version 1.22: .*NOT supported"):
        backend.configure()


def test_an_unknown_label_lists_the_labels_of_qtm(qtm):
    backend, _ = qtm(CONNECT, markers={"hand": "Hand"})
    with pytest.raises(ValueError, match="no 3D marker label 'Hand'.*labels: S, E, H"):
        backend.configure()


def test_options_are_checked():
    Options = QtmRtMotionCaptureBackend.Options
    with pytest.raises(ValidationError, match="older than 1.8"):
        Options(version="1.5")
    with pytest.raises(ValidationError, match="orthonormal"):
        Options(transform={"rotation": [[2, 0, 0], [0, 1, 0], [0, 0, 1]]})
    with pytest.raises(ValidationError, match="distinct"):
        Options(markers={"hand": "m1", "elbow": "m1"})
    with pytest.raises(ValidationError):
        Options(colour="red")
    assert Options().markers == {"shoulder": "shoulder", "elbow": "elbow", "hand": "hand"}
