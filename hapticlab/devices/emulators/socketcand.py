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

Each served channel is a :class:`ChannelHub`: a python-can bus for the
emulators' side (their canopen network sits on it, ``canopen.Network(hub)``).
A frame a client sends is delivered on the client's reader thread to the hub's
listener (the emulators' network: its callbacks run there, with no thread in
between) and to the other clients on the channel; a frame the emulators send
(``hub.send``) is written, on the sending thread, to every client in RAW mode.
So, as on a raw CAN socket, the emulators see the client's frames, the client
sees the emulators' and the other clients' frames, and never its own; and a
round trip crosses no thread of this process but the one that receives it.
A hub without a listener queues the clients' frames for :meth:`ChannelHub.recv`
(tests, benchmarks).

Sockets have ``TCP_NODELAY`` (no Nagle delay, which with the peer's delayed
ACK adds up to 40 ms) and ``TCP_QUICKACK`` after each receive, as socketcand
sets. A client that stops reading until its socket's buffer is full is
disconnected (``MSG_DONTWAIT``), never waited for: the emulators' threads
write to the sockets.

python-can's client reads ``< ok >`` after ``< rawmode >`` with one
``recv(256)`` and compares the whole text, so a frame sent right behind the
``< ok >`` could arrive in the same read and fail its handshake. A new
client's frames are therefore held (in order; none is lost) until the client
sends its first command after ``< rawmode >`` (its handshake is then over) or
:data:`HANDSHAKE_GRACE_S` has passed (a client that only listens).
"""

from __future__ import annotations

import contextlib
import queue
import socket
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import can

HOST = "127.0.0.1"
"""The only address the server listens on."""

DEFAULT_PORT = 29536
"""socketcand's default TCP port."""

HANDSHAKE_GRACE_S = 0.2
"""A listening client's frames start this long after ``< ok >`` to ``< rawmode >``, s."""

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


# ---------------------------------------------------------------------- a served channel
class ChannelHub(can.BusABC):
    """The emulators' end of one served channel: a python-can bus.

    ``send()`` writes the frame to every client of the channel in RAW mode (on
    the calling thread). The clients' frames go to the listener given to
    :meth:`attach` (on the client's reader thread), else to a queue read by
    ``recv()``.

    Parameters
    ----------
    channel : str
        The socketcand channel name (what clients ``open``).
    """

    def __init__(self, channel: str, **kwargs) -> None:
        self._clients: list[_Client] = []
        self._lock = threading.Lock()
        self._listener: Callable[[can.Message], None] | None = None
        self._queue: queue.Queue[can.Message] = queue.Queue()
        self.frames_in = 0
        self.frames_out = 0
        self.channel_name = channel
        super().__init__(channel=channel, **kwargs)
        self.channel_info = f"socketcand channel {channel!r} (hapticlab emulators)"

    def attach(self, listener: can.Listener | Callable[[can.Message], None]) -> None:
        """Deliver the clients' frames to ``listener`` (a ``can.Listener`` or a callable)."""
        self._listener = getattr(listener, "on_message_received", listener)

    # ---- the emulators' side
    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Put ``msg`` on the channel: to every client in RAW mode."""
        stamped = can.Message(
            timestamp=time.time(),
            arbitration_id=msg.arbitration_id,
            is_extended_id=msg.is_extended_id,
            data=msg.data,
        )
        self.frames_out += 1
        text = format_frame(stamped)
        for client in self.clients():
            client.deliver(text)

    def _recv_internal(self, timeout: float | None):
        try:
            return self._queue.get(timeout=timeout), False
        except queue.Empty:
            return None, False

    # ---- the clients' side
    def clients(self) -> list[_Client]:
        with self._lock:
            return list(self._clients)

    def join(self, client: _Client) -> None:
        with self._lock:
            self._clients.append(client)

    def leave(self, client: _Client) -> None:
        with self._lock:
            if client in self._clients:
                self._clients.remove(client)

    def from_client(self, msg: can.Message, sender: _Client) -> None:
        """A client's frame: to the emulators and to the channel's other clients."""
        msg.timestamp = time.time()
        self.frames_in += 1
        listener = self._listener
        if listener is None:
            self._queue.put(msg)
        else:
            listener(msg)
        others = [c for c in self.clients() if c is not sender]
        if others:
            text = format_frame(msg)
            for client in others:
                client.deliver(text)

    def shutdown(self) -> None:
        super().shutdown()


# ---------------------------------------------------------------------- one client
@dataclass
class ClientStats:
    """Frames one client sent to the channel and received from it."""

    sent: int = 0
    received: int = 0


class _Client:
    """One connection: the protocol's states and a reader thread."""

    def __init__(self, server: SocketcandServer, sock: socket.socket, address) -> None:
        self.server = server
        self.sock = sock
        self.address = address
        self.state = "NO_BUS"
        self.hub: ChannelHub | None = None
        self.stats = ClientStats()
        self._held: list[str] | None = None  # frames held until the handshake is over
        self._send_lock = threading.RLock()  # one writer at a time, held frames first
        self._grace: threading.Timer | None = None
        self._closed = False
        self._reader = threading.Thread(
            target=self._read_loop, name=f"socketcand-{address[1]}", daemon=True
        )

    @property
    def channel(self) -> str | None:
        return None if self.hub is None else self.hub.channel_name

    def start(self) -> None:
        self._write(HI)
        self._reader.start()

    # ---- output
    def _write(self, text: str) -> None:
        """Send ``text`` now; a full socket buffer (the client stopped reading) closes it."""
        try:
            with self._send_lock:
                self.sock.sendall(text.encode("ascii"), socket.MSG_DONTWAIT)
        except OSError:
            self.close()

    def deliver(self, text: str) -> None:
        """A frame for the client (RAW mode only; held during the handshake)."""
        if self.state != "RAW" or self._closed:
            return
        with self._send_lock:
            if self._held is not None:
                self._held.append(text)
                return
        self._write(text)
        self.stats.received += 1

    def _end_handshake(self) -> None:
        with self._send_lock:  # no frame overtakes the held ones
            held, self._held = self._held, None
            if held:
                self._write("".join(held))
                self.stats.received += len(held)

    # ---- input
    def _read_loop(self) -> None:
        buffer = ""
        try:
            while not self._closed:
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
        if self.state == "RAW" and self._held is not None:
            self._end_handshake()
        if command == ECHO:
            self._write(ECHO)
            return True
        if self.state == "NO_BUS":
            words = command[1:-1].split()
            if len(words) == 2 and words[0] == "open":
                return self._open(words[1])
            self._write(UNKNOWN_COMMAND)
            return True
        if command.startswith("< send "):
            try:
                msg = parse_send(command)
            except CommandError:
                self._write(UNKNOWN_COMMAND)  # socketcand logs a syntax error and goes on
                return True
            self.stats.sent += 1
            self.hub.from_client(msg, self)
            return True
        if command == "< rawmode >":
            with self._send_lock:
                self._held = []
            self.state = "RAW"
            self._write(OK)
            self._grace = threading.Timer(HANDSHAKE_GRACE_S, self._end_handshake)
            self._grace.daemon = True
            self._grace.start()
            return True
        if command == "< bcmmode >":
            self.state = "BCM"
            self._write(OK)
            return True
        self._write(UNKNOWN_COMMAND)
        return True

    def _open(self, channel: str) -> bool:
        hub = self.server.hubs.get(channel)
        if hub is None:
            self._write(f"< error unknown bus {channel} >")
            return False
        self.hub = hub
        self.state = "BCM"
        hub.join(self)
        self._write(OK)
        return True

    def close(self) -> None:
        """Close the connection and leave the channel (idempotent; from any thread)."""
        if self._closed:
            return
        self._closed = True
        if self._grace is not None:
            self._grace.cancel()
        if self.hub is not None:
            self.hub.leave(self)
        with contextlib.suppress(OSError):
            self.sock.shutdown(socket.SHUT_RDWR)
        with contextlib.suppress(OSError):
            self.sock.close()
        self.server.forget(self)

    def join(self, timeout: float) -> None:
        if self._reader is not threading.current_thread() and self._reader.is_alive():
            self._reader.join(timeout)


# ---------------------------------------------------------------------- the server
class SocketcandServer:
    """socketcand's RAW mode on 127.0.0.1; each served channel a :class:`ChannelHub`.

    Parameters
    ----------
    channels : iterable of str
        The socketcand channel names served (what clients ``open``; the rig
        file's ``channel:``).
    port : int
        TCP port; 0: a free one (:attr:`port` after :meth:`start`).
    host : str
        Must be a loopback address (``127.0.0.1``).

    Attributes
    ----------
    hubs : dict of str to ChannelHub
        The emulators' end of each channel.
    port : int
        The bound port (after :meth:`start`).
    """

    def __init__(self, channels: Iterable[str], port: int = DEFAULT_PORT, host: str = HOST):
        if not host.startswith("127."):
            raise ValueError(f"the socketcand server listens on loopback only, not {host!r}")
        self.hubs = {name: ChannelHub(name) for name in channels}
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
            client.start()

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
        """Stop accepting, close every connection and hub (idempotent, never raises)."""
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
        for hub in self.hubs.values():
            with contextlib.suppress(Exception):
                hub.shutdown()

    def __enter__(self) -> SocketcandServer:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.close()


__all__ = [
    "DEFAULT_PORT",
    "HANDSHAKE_GRACE_S",
    "HOST",
    "ChannelHub",
    "ClientStats",
    "CommandError",
    "SocketcandServer",
    "format_frame",
    "parse_send",
    "split_commands",
]
