"""A socketcand server on 127.0.0.1: the emulators' CAN buses for a master in another process.

socketcand (linux-can/socketcand, ``doc/protocol.md``) serves CAN buses over one
TCP connection per client in an ASCII protocol. python-can's ``socketcand``
interface is its client, so the real backends reach the emulators of
:mod:`hapticlab.devices.emulators.process` exactly as they reach a lab's
SocketCAN adapter, only through ``interface: socketcand`` in the rig file
(``docs/emulators.md``, "Out of process (socketcand)").

What this server speaks (the subset python-can's client uses):

- on connect it sends ``< hi >`` (mode NO_BUS);
- ``< open CHANNEL >`` -> ``< ok >`` (mode BCM) when CHANNEL is one it serves,
  else ``< error unknown bus CHANNEL >`` and the connection is closed;
- ``< rawmode >`` -> ``< ok >`` (mode RAW): from then on every frame on the bus
  goes to the client as ``< frame ID SEC.USEC DATA >`` (ID three hex digits,
  eight for an extended identifier; DATA the bytes as two hex digits each, no
  spaces, empty for no data: ``< frame 080 12.000500  >``), as socketcand's
  ``state_raw.c`` formats them;
- ``< send ID LEN B0 B1 ... >`` (BCM and RAW) puts a frame on the bus (ID with
  eight digits is extended; the bytes in hex, one or two digits each, as
  python-can writes them);
- ``< echo >`` is answered with ``< echo >`` (a round-trip probe);
- ``< bcmmode >`` -> ``< ok >`` (frames stop); any other command is answered
  with ``< error unknown command >``.

Each client gets its own python-can ``virtual`` bus instance on the channel's
virtual channel in this process. The virtual interface delivers a frame to
every other instance on the channel, in order and without loss, and not to its
sender, so, as on a raw CAN socket, the emulators see the client's frames, the
client sees the emulators' and the other clients' frames, and never its own.

Two threads per client: the reader (socket -> bus) and the writer (bus ->
socket, which sends every frame queued at once in one ``sendall``). Sockets
have ``TCP_NODELAY`` (no Nagle delay, which with the peer's delayed ACK adds up
to 40 ms) and ``TCP_QUICKACK`` after each receive, as socketcand sets.

python-can's client reads ``< ok >`` after ``< rawmode >`` with one
``recv(256)`` and compares the whole text, so a frame sent right behind the
``< ok >`` could arrive in the same read and fail its handshake. The writer
therefore holds a new client's frames (in its bus queue; none is lost) until
the client sends its first command after ``< rawmode >`` (its handshake is
then over) or :data:`HANDSHAKE_GRACE_S` has passed (a client that only
listens).
"""

from __future__ import annotations

import contextlib
import socket
import threading
from collections.abc import Mapping
from dataclasses import dataclass

import can

HOST = "127.0.0.1"
"""The only address the server listens on."""

DEFAULT_PORT = 29536
"""socketcand's default TCP port."""

HANDSHAKE_GRACE_S = 0.2
"""A listening client's frames start this long after ``< ok >`` to ``< rawmode >``, s."""

WRITER_POLL_S = 0.05
"""The writer's bus receive timeout, s (how soon it notices a closed client)."""

MAX_COMMAND = 256
"""A command longer than this without its closing ``>`` is garbage: the client is dropped."""

HI = "< hi >"
OK = "< ok >"
ECHO = "< echo >"
UNKNOWN_COMMAND = "< error unknown command >"


# ---------------------------------------------------------------------- the frame codec
def format_frame(msg: can.Message) -> str:
    """A received frame as socketcand's RAW mode sends it: ``< frame ID SEC.USEC DATA >``."""
    if msg.is_extended_id:
        ident = f"{msg.arbitration_id & 0x1FFFFFFF:08X}"
    else:
        ident = f"{msg.arbitration_id & 0x7FF:03X}"
    seconds = int(msg.timestamp)
    micros = int(round((msg.timestamp - seconds) * 1e6))
    if micros >= 1_000_000:
        seconds, micros = seconds + 1, micros - 1_000_000
    data = bytes(msg.data[: msg.dlc]).hex().upper()
    return f"< frame {ident} {seconds}.{micros:06d} {data} >"


class CommandError(ValueError):
    """A ``< send ... >`` the server cannot read."""


def parse_send(command: str) -> can.Message:
    """The frame of a ``< send ID LEN B0 ... >`` command (ID of 8 digits: extended).

    Raises
    ------
    CommandError
        Not a send, a bad number, a length above 8 or not matching the bytes.
    """
    parts = command[1:-1].split()
    if len(parts) < 3 or parts[0] != "send":
        raise CommandError(f"not a send command: {command!r}")
    try:
        can_id = int(parts[1], 16)
        length = int(parts[2], 16)
        data = bytes(int(b, 16) for b in parts[3:])
    except ValueError as exc:
        raise CommandError(f"bad number in {command!r}") from exc
    if length > 8 or len(data) != length:
        raise CommandError(f"length {length} does not match the {len(data)} bytes of {command!r}")
    extended = len(parts[1]) == 8
    if can_id > (0x1FFFFFFF if extended else 0x7FF):
        raise CommandError(f"identifier out of range in {command!r}")
    return can.Message(arbitration_id=can_id, data=data, is_extended_id=extended)


def split_commands(buffer: str) -> tuple[list[str], str]:
    """The complete ``< ... >`` commands at the start of ``buffer`` and the rest.

    Text outside ``<`` ... ``>`` is dropped (socketcand ignores it as well).

    Raises
    ------
    CommandError
        An unfinished command longer than :data:`MAX_COMMAND`.
    """
    commands: list[str] = []
    while True:
        start = buffer.find("<")
        if start < 0:
            return commands, ""
        end = buffer.find(">", start)
        if end < 0:
            rest = buffer[start:]
            if len(rest) > MAX_COMMAND:
                raise CommandError(f"unfinished command of {len(rest)} characters")
            return commands, rest
        commands.append(" ".join(buffer[start + 1 : end].split()).join(("< ", " >")))
        buffer = buffer[end + 1 :]


# ---------------------------------------------------------------------- one client
@dataclass
class ClientStats:
    """Frames one client sent to the bus and received from it."""

    sent: int = 0
    received: int = 0


class _Client:
    """One connection: the protocol's states, a virtual bus, a reader and a writer."""

    def __init__(self, server: SocketcandServer, sock: socket.socket, address) -> None:
        self.server = server
        self.sock = sock
        self.address = address
        self.state = "NO_BUS"
        self.channel: str | None = None
        self.bus: can.BusABC | None = None
        self.stats = ClientStats()
        self._raw = threading.Event()  # frames go to the client
        self._handshake_over = threading.Event()
        self._send_lock = threading.Lock()
        self._closed = threading.Event()
        self._reader = threading.Thread(
            target=self._read_loop, name=f"socketcand-read-{address[1]}", daemon=True
        )
        self._writer = threading.Thread(
            target=self._write_loop, name=f"socketcand-write-{address[1]}", daemon=True
        )

    def start(self) -> None:
        self._send(HI)
        self._reader.start()
        self._writer.start()

    # ---- output
    def _send(self, text: str) -> None:
        with self._send_lock:
            self.sock.sendall(text.encode("ascii"))

    # ---- socket -> bus
    def _read_loop(self) -> None:
        buffer = ""
        try:
            while not self._closed.is_set():
                chunk = self.sock.recv(4096)
                if not chunk:
                    break
                with contextlib.suppress(OSError):
                    self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_QUICKACK, 1)
                buffer += chunk.decode("ascii", "replace")
                commands, buffer = split_commands(buffer)
                for command in commands:
                    if not self._command(command):
                        return
        except (OSError, CommandError, can.CanError):
            pass
        finally:
            self.close()

    def _command(self, command: str) -> bool:
        """Act on one command; False ends the connection."""
        if self.state == "RAW":
            self._handshake_over.set()
        if command == ECHO:
            self._send(ECHO)
            return True
        if self.state == "NO_BUS":
            words = command[1:-1].split()
            if len(words) == 2 and words[0] == "open":
                return self._open(words[1])
            self._send(UNKNOWN_COMMAND)
            return True
        if command.startswith("< send "):
            try:
                msg = parse_send(command)
            except CommandError:
                self._send(UNKNOWN_COMMAND)  # socketcand logs a syntax error and goes on
                return True
            self.bus.send(msg)
            self.stats.sent += 1
            return True
        if command == "< rawmode >":
            # socketcand opens its raw socket now: frames from before are not the client's
            while self.bus.recv(0.0) is not None:
                pass
            self.state = "RAW"
            self._send(OK)
            self._raw.set()
            return True
        if command == "< bcmmode >":
            self.state = "BCM"
            self._raw.clear()
            self._send(OK)
            return True
        self._send(UNKNOWN_COMMAND)
        return True

    def _open(self, channel: str) -> bool:
        virtual = self.server.channels.get(channel)
        if virtual is None:
            self._send(f"< error unknown bus {channel} >")
            return False
        self.channel = channel
        self.bus = can.Bus(interface="virtual", channel=virtual, receive_own_messages=False)
        self.state = "BCM"
        self._send(OK)
        return True

    # ---- bus -> socket
    def _write_loop(self) -> None:
        try:
            while not self._closed.is_set():
                if not self._raw.wait(WRITER_POLL_S) or self._closed.is_set():
                    continue
                if not self._handshake_over.is_set():
                    self._handshake_over.wait(HANDSHAKE_GRACE_S)
                    self._handshake_over.set()
                msg = self.bus.recv(WRITER_POLL_S)
                if msg is None:
                    continue
                texts = [format_frame(msg)]
                while (more := self.bus.recv(0.0)) is not None:
                    texts.append(format_frame(more))
                if not self._raw.is_set():
                    continue  # bcmmode came while waiting: frames are not for the client
                self._send("".join(texts))
                self.stats.received += len(texts)
        except (OSError, can.CanError):
            pass
        finally:
            self.close()

    def close(self) -> None:
        """Close the connection and the bus (idempotent; from either thread)."""
        if self._closed.is_set():
            return
        self._closed.set()
        self._raw.set()  # wake the writer
        with contextlib.suppress(OSError):
            self.sock.shutdown(socket.SHUT_RDWR)
        with contextlib.suppress(OSError):
            self.sock.close()
        if self.bus is not None:  # leave the channel: a closed client's queue must not grow
            with contextlib.suppress(Exception):
                self.bus.shutdown()
        self.server.forget(self)

    def join(self, timeout: float) -> None:
        for thread in (self._reader, self._writer):
            if thread is not threading.current_thread() and thread.is_alive():
                thread.join(timeout)


# ---------------------------------------------------------------------- the server
class SocketcandServer:
    """socketcand's RAW mode on 127.0.0.1, each served channel a virtual bus of this process.

    Parameters
    ----------
    channels : mapping of str to str
        socketcand channel name (what clients ``open``, the rig file's
        ``channel:``) -> python-can ``virtual`` channel in this process (where
        the emulators' networks are).
    port : int
        TCP port; 0: a free one (:attr:`port` after :meth:`start`).
    host : str
        Must be a loopback address (``127.0.0.1``).

    Attributes
    ----------
    port : int
        The bound port (after :meth:`start`).
    """

    def __init__(self, channels: Mapping[str, str], port: int = DEFAULT_PORT, host: str = HOST):
        if not host.startswith("127."):
            raise ValueError(f"the socketcand server listens on loopback only, not {host!r}")
        self.channels = dict(channels)
        self.host = host
        self.port = int(port)
        self._listener: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._clients: set[_Client] = set()
        self._lock = threading.Lock()
        self._closed = threading.Event()

    def start(self) -> None:
        """Bind and listen (returns once connections are accepted)."""
        listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            listener.bind((self.host, self.port))
        except OSError:
            listener.close()
            raise
        listener.listen(8)
        self.port = int(listener.getsockname()[1])
        self._listener = listener
        self._thread = threading.Thread(target=self._accept_loop, name="socketcand", daemon=True)
        self._thread.start()

    def _accept_loop(self) -> None:
        listener = self._listener
        while not self._closed.is_set():
            try:
                sock, address = listener.accept()
            except OSError:
                return
            if self._closed.is_set():
                sock.close()
                return
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            client = _Client(self, sock, address)
            with self._lock:
                self._clients.add(client)
            try:
                client.start()
            except OSError:
                client.close()

    def forget(self, client: _Client) -> None:
        """Drop a closed client (called by the client)."""
        with self._lock:
            self._clients.discard(client)

    @property
    def clients(self) -> list[tuple[str | None, ClientStats]]:
        """(channel, frame counts) of the connected clients."""
        with self._lock:
            return [(c.channel, c.stats) for c in self._clients]

    def close(self, timeout: float = 1.0) -> None:
        """Stop accepting, close every connection (idempotent, never raises)."""
        if self._closed.is_set():
            return
        self._closed.set()
        if self._listener is not None:
            with contextlib.suppress(OSError):
                self._listener.shutdown(socket.SHUT_RDWR)
            with contextlib.suppress(OSError):
                self._listener.close()
        with self._lock:
            clients = list(self._clients)
        for client in clients:
            client.close()
            client.join(timeout)
        if self._thread is not None:
            self._thread.join(timeout)

    def __enter__(self) -> SocketcandServer:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.close()


__all__ = [
    "DEFAULT_PORT",
    "HANDSHAKE_GRACE_S",
    "HOST",
    "ClientStats",
    "CommandError",
    "SocketcandServer",
    "format_frame",
    "parse_send",
    "split_commands",
]
