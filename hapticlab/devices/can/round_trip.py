"""The round trip of a rig's CAN transport, measured (``hapticlab devices check``).

A bus on python-can's ``socketcand`` interface crosses TCP to a socketcand
server (the emulators' process on 127.0.0.1, or a lab's socketcand host):
:func:`socketcand_echo` opens a second connection to that server, opens the
bus's channel and times ``< echo >`` commands, which socketcand answers at
once in every mode (``doc/protocol.md``, "Echo command"). That is the
transport alone, TCP and the server's loop, without the master's bus or a
device. A ``virtual`` bus is in-process: it has no transport to time.
``benchmarks/transport.py`` measures frames through python-can itself.
"""

from __future__ import annotations

import math
import socket
import time
from dataclasses import dataclass

from hapticlab.devices.can.bus import CanBusSection

ECHO_COUNT = 50
"""Echoes per measurement."""

ECHO_TIMEOUT_S = 2.0
"""Longest wait for the server's greeting or an answer, s."""


@dataclass(frozen=True)
class RoundTrip:
    """Round-trip times of one transport.

    Attributes
    ----------
    what : str
        What was timed.
    count : int
        Round trips timed.
    p50_s, p99_s, max_s : float
        Median, 99th percentile and longest, s (NaN when none was timed).
    error : str
        Why it could not be measured ("" when measured).
    """

    what: str
    count: int
    p50_s: float = math.nan
    p99_s: float = math.nan
    max_s: float = math.nan
    error: str = ""

    def describe(self) -> str:
        if self.error:
            return f"{self.what}: not measured ({self.error})"
        return (
            f"{self.what}: p50 {1e6 * self.p50_s:.0f} us, p99 {1e6 * self.p99_s:.0f} us, "
            f"max {1e6 * self.max_s:.0f} us ({self.count})"
        )


def _quantile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))]


def _expect(sock: socket.socket, text: bytes, buffer: bytearray) -> None:
    deadline = time.monotonic() + ECHO_TIMEOUT_S
    while text not in buffer:
        if time.monotonic() > deadline:
            raise TimeoutError(f"no {text.decode()!r} from the server")
        chunk = sock.recv(4096)
        if not chunk:
            raise ConnectionError("the server closed the connection")
        buffer += chunk
    del buffer[: buffer.index(text) + len(text)]


def socketcand_echo(host: str, port: int, channel: str, count: int = ECHO_COUNT) -> RoundTrip:
    """Time ``count`` ``< echo >`` round trips to the socketcand server on ``channel``.

    Never raises: a server that cannot be reached gives a :class:`RoundTrip`
    with ``error`` set.
    """
    what = f"socketcand echo {host}:{port}"
    times: list[float] = []
    try:
        with socket.create_connection((host, port), timeout=ECHO_TIMEOUT_S) as sock:
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            buffer = bytearray()
            _expect(sock, b"< hi >", buffer)
            sock.sendall(f"< open {channel} >".encode("ascii"))
            _expect(sock, b"< ok >", buffer)
            for _ in range(count):
                t0 = time.perf_counter()
                sock.sendall(b"< echo >")
                _expect(sock, b"< echo >", buffer)
                times.append(time.perf_counter() - t0)
    except (OSError, TimeoutError, ConnectionError) as exc:
        return RoundTrip(what, len(times), error=str(exc) or type(exc).__name__)
    return RoundTrip(what, len(times), _quantile(times, 0.5), _quantile(times, 0.99), max(times))


def transport_round_trip(section: CanBusSection, count: int = ECHO_COUNT) -> RoundTrip | None:
    """The measured round trip of a bus's transport; None when it has none to time
    (``virtual``: in-process; adapters: the frames go straight to the wire)."""
    if section.interface != "socketcand":
        return None
    options = section.options
    return socketcand_echo(str(options["host"]), int(options["port"]), section.channel, count)


__all__ = ["ECHO_COUNT", "RoundTrip", "socketcand_echo", "transport_round_trip"]
