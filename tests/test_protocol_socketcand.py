"""The socketcand server's exact strings (``hapticlab.devices.emulators.socketcand``).

The expected strings are written from socketcand's protocol document
(linux-can/socketcand ``doc/protocol.md``), its RAW mode's frame format
(``src/state_raw.c``: ``"< frame %03X %ld.%06ld "``, then ``"%02X"`` per data
byte, then ``" >"``) and what python-can 4's client
(``can/interfaces/socketcand/socketcand.py``) sends: ``< open CHANNEL >``,
``< rawmode >``, ``< send ID LEN B0 ... >`` with the length and bytes as
``f"{x:X}"`` / ``f"{x:x}"`` (no padding), and parses: one ``recv`` compared
whole against ``< hi >`` and ``< ok >``; a frame's data split off at the third
space and read with ``bytearray.fromhex``, so a frame without data must keep
the space before ``>``.

The codec tests are ``protocol`` tests (no thread, no socket); the dialogue
tests talk to a running server over a raw TCP socket on 127.0.0.1, and the
last ones run python-can's client against it.
"""

from __future__ import annotations

import socket
import time

import can
import pytest

from hapticlab.devices.emulators.socketcand import (
    HANDSHAKE_GRACE_S,
    CommandError,
    SocketcandServer,
    format_frame,
    parse_send,
    split_commands,
)

WAIT_S = 5.0
"""Generous wait for an answer on a busy machine (counts and strings are asserted, not times)."""


# ---------------------------------------------------------------------- the codec
@pytest.mark.protocol
def test_a_frame_is_sent_as_state_raw_formats_it():
    msg = can.Message(
        arbitration_id=0x123, data=b"\x11\x22\x33\x44", timestamp=23.424242, is_extended_id=False
    )
    assert format_frame(msg) == "< frame 123 23.424242 11223344 >"


@pytest.mark.protocol
def test_a_frame_without_data_keeps_the_space_before_the_end():
    msg = can.Message(arbitration_id=0x80, data=b"", timestamp=12.0005, is_extended_id=False)
    assert format_frame(msg) == "< frame 080 12.000500  >"


@pytest.mark.protocol
def test_an_extended_frame_has_eight_digits():
    msg = can.Message(
        arbitration_id=0x1AAAAAAA, data=b"\x01\xf1", is_extended_id=True, timestamp=1.5
    )
    assert format_frame(msg) == "< frame 1AAAAAAA 1.500000 01F1 >"


@pytest.mark.protocol
def test_python_cans_client_parses_the_frames():
    from can.interfaces.socketcand.socketcand import convert_ascii_message_to_can_message

    for text, ident, data in [
        ("< frame 181 3.000001 0102030405060708 >", 0x181, b"\x01\x02\x03\x04\x05\x06\x07\x08"),
        ("< frame 080 3.000001  >", 0x80, b""),
    ]:
        parsed = convert_ascii_message_to_can_message(text)
        assert (parsed.arbitration_id, bytes(parsed.data), parsed.is_extended_id) == (
            ident,
            data,
            False,
        )
        assert parsed.timestamp == pytest.approx(3.000001)


@pytest.mark.protocol
def test_send_commands_of_the_protocol_document_and_of_python_can():
    msg = parse_send("< send 123 0 >")
    assert (msg.arbitration_id, bytes(msg.data), msg.is_extended_id) == (0x123, b"", False)
    msg = parse_send("< send 1AAAAAAA 2 1 F1 >")
    assert (msg.arbitration_id, bytes(msg.data), msg.is_extended_id) == (
        0x1AAAAAAA,
        b"\x01\xf1",
        True,
    )
    # python-can: f"< send {id:03X} {len:X} {' '.join(f'{x:x}' for x in data)} >"
    msg = parse_send("< send 601 8 40 0 10 0 0 0 0 0 >")
    assert (msg.arbitration_id, bytes(msg.data)) == (0x601, b"\x40\x00\x10\x00\x00\x00\x00\x00")
    msg = parse_send("< send 080 0  >")  # python-can's SYNC: no bytes, two spaces
    assert (msg.arbitration_id, bytes(msg.data)) == (0x80, b"")


@pytest.mark.protocol
@pytest.mark.parametrize(
    "text",
    ["< send 123 2 11 >", "< send 123 9 1 2 3 4 5 6 7 8 9 >", "< send 12G 0 >", "< send 800 0 >"],
)
def test_bad_send_commands_are_refused(text):
    with pytest.raises(CommandError):
        parse_send(text)


@pytest.mark.protocol
def test_commands_are_split_at_their_brackets_and_a_partial_one_waits():
    commands, rest = split_commands("< open motion >< rawmode >< send 0")
    assert commands == ["< open motion >", "< rawmode >"]
    assert rest == "< send 0"
    commands, rest = split_commands(rest + "80 0  >")
    assert commands == ["< send 080 0 >"]  # whitespace normalised
    assert rest == ""


@pytest.mark.protocol
def test_an_endless_command_is_refused():
    with pytest.raises(CommandError):
        split_commands("<" + "x" * 300)


# ---------------------------------------------------------------------- the dialogue
@pytest.fixture
def server():
    with SocketcandServer(["motion"], port=0) as srv:
        yield srv


@pytest.fixture
def emulator_bus(server):
    """The emulators' end of the channel (no listener: read with recv)."""
    return server.hubs["motion"]


class Raw:
    """A raw TCP client that reads the server's text."""

    def __init__(self, port: int) -> None:
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=WAIT_S)
        self.buffer = ""

    def send(self, text: str) -> None:
        self.sock.sendall(text.encode("ascii"))

    def expect(self, text: str) -> None:
        """The next bytes from the server are exactly ``text``."""
        deadline = time.monotonic() + WAIT_S
        while len(self.buffer) < len(text) and time.monotonic() < deadline:
            chunk = self.sock.recv(4096)
            if not chunk:
                break
            self.buffer += chunk.decode("ascii")
        got, self.buffer = self.buffer[: len(text)], self.buffer[len(text) :]
        assert got == text

    def nothing_for(self, seconds: float) -> None:
        self.sock.settimeout(seconds)
        try:
            chunk = self.sock.recv(4096)
        except TimeoutError:
            chunk = None
        finally:
            self.sock.settimeout(WAIT_S)
        assert chunk is None and self.buffer == ""

    def closed(self) -> bool:
        return self.sock.recv(4096) == b""

    def close(self) -> None:
        self.sock.close()


def _raw_session(port: int) -> Raw:
    raw = Raw(port)
    raw.expect("< hi >")
    raw.send("< open motion >")
    raw.expect("< ok >")
    raw.send("< rawmode >")
    raw.expect("< ok >")
    return raw


def test_greeting_open_rawmode_and_frames_both_ways(server, emulator_bus):
    raw = _raw_session(server.port)
    raw.send("< send 601 8 40 0 10 0 0 0 0 0 >")  # also ends the handshake hold
    msg = emulator_bus.recv(WAIT_S)
    assert (msg.arbitration_id, bytes(msg.data)) == (0x601, bytes.fromhex("4000100000000000"))
    emulator_bus.send(
        can.Message(
            arbitration_id=0x581, data=b"\x43\x00\x10\x00\x92\x01\x02\x00", is_extended_id=False
        )
    )
    emulator_bus.send(can.Message(arbitration_id=0x080, data=b"", is_extended_id=False))
    deadline = time.monotonic() + WAIT_S
    while raw.buffer.count(">") < 2 and time.monotonic() < deadline:
        raw.buffer += raw.sock.recv(4096).decode("ascii")
    first, second = raw.buffer.split(">")[:2]
    assert first.startswith("< frame 581 ") and first.endswith(" 4300100092010200 ")
    assert second.startswith("< frame 080 ") and second.endswith("  ")
    raw.close()


def test_echo_in_every_mode(server):
    raw = Raw(server.port)
    raw.expect("< hi >")
    raw.send("< echo >")
    raw.expect("< echo >")
    raw.send("< open motion >")
    raw.expect("< ok >")
    raw.send("< echo >")
    raw.expect("< echo >")
    raw.send("< rawmode >")
    raw.expect("< ok >")
    raw.send("< echo >")
    raw.expect("< echo >")
    raw.close()


def test_an_unknown_bus_is_refused_and_the_connection_closed(server):
    raw = Raw(server.port)
    raw.expect("< hi >")
    raw.send("< open can7 >")
    raw.expect("< error unknown bus can7 >")
    assert raw.closed()
    raw.close()


def test_unsupported_commands_get_an_error_and_the_connection_stays(server):
    raw = Raw(server.port)
    raw.expect("< hi >")
    raw.send("< open motion >")
    raw.expect("< ok >")
    raw.send("< add 1 0 123 8 11 22 33 44 55 66 77 88 >")  # BCM cyclic jobs: not served
    raw.expect("< error unknown command >")
    raw.send("< send 123 2 11 >")  # a length that does not match its bytes
    raw.expect("< error unknown command >")
    raw.send("< echo >")
    raw.expect("< echo >")
    raw.close()


def test_no_frame_before_rawmode_and_none_after_bcmmode(server, emulator_bus):
    raw = Raw(server.port)
    raw.expect("< hi >")
    raw.send("< open motion >")
    raw.expect("< ok >")
    emulator_bus.send(can.Message(arbitration_id=0x701, data=b"\x7f", is_extended_id=False))
    raw.nothing_for(0.3)  # BCM mode without subscriptions: nothing
    raw.send("< rawmode >")
    raw.expect("< ok >")
    raw.send("< echo >")
    raw.expect("< echo >")
    emulator_bus.send(can.Message(arbitration_id=0x702, data=b"\x05", is_extended_id=False))
    deadline = time.monotonic() + WAIT_S
    while ">" not in raw.buffer and time.monotonic() < deadline:
        raw.buffer += raw.sock.recv(4096).decode("ascii")
    text, raw.buffer = raw.buffer, ""
    assert text.startswith("< frame 702 ") and text.endswith(" 05 >")
    raw.send("< bcmmode >")
    raw.expect("< ok >")
    raw.close()


def test_a_listening_client_gets_its_frames_after_the_grace(server, emulator_bus):
    raw = _raw_session(server.port)
    emulator_bus.send(can.Message(arbitration_id=0x181, data=b"\x01", is_extended_id=False))
    t0 = time.monotonic()
    deadline = t0 + WAIT_S
    while ">" not in raw.buffer and time.monotonic() < deadline:
        raw.buffer += raw.sock.recv(4096).decode("ascii")
    assert raw.buffer.startswith("< frame 181 ")
    assert time.monotonic() - t0 >= HANDSHAKE_GRACE_S * 0.5  # held, not lost
    raw.close()


def test_nodelay_on_the_servers_sockets(server):
    raw = Raw(server.port)
    raw.expect("< hi >")
    # the server's side: the client sees it only indirectly; ask the server's clients
    deadline = time.monotonic() + WAIT_S
    while not server.clients and time.monotonic() < deadline:
        time.sleep(0.01)
    (client,) = server._clients  # the server's side of the connection
    assert client.sock.getsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY) == 1
    raw.close()


# ---------------------------------------------------------------------- python-can's client
@pytest.mark.emulated
def test_python_can_client_in_order_without_loss_both_ways(server, emulator_bus):
    client = can.Bus(
        interface="socketcand", host="127.0.0.1", port=server.port, channel="motion", tcp_tune=True
    )
    try:
        n = 5000
        for i in range(n):
            client.send(can.Message(arbitration_id=0x200, data=i.to_bytes(4, "little")))
        got = [emulator_bus.recv(WAIT_S) for _ in range(n)]
        assert [int.from_bytes(m.data, "little") for m in got] == list(range(n))
        for i in range(n):
            emulator_bus.send(can.Message(arbitration_id=0x180, data=i.to_bytes(4, "little")))
        back = [client.recv(WAIT_S) for _ in range(n)]
        assert [int.from_bytes(m.data, "little") for m in back] == list(range(n))
        assert {m.arbitration_id for m in back} == {0x180}
    finally:
        client.shutdown()


@pytest.mark.emulated
def test_two_clients_see_each_other_and_not_themselves(server, emulator_bus):
    a, b = (
        can.Bus(
            interface="socketcand",
            host="127.0.0.1",
            port=server.port,
            channel="motion",
            tcp_tune=True,
        )
        for _ in range(2)
    )
    try:
        a.send(can.Message(arbitration_id=0x101, data=b"\x01", is_extended_id=False))
        assert emulator_bus.recv(WAIT_S).arbitration_id == 0x101
        assert b.recv(WAIT_S).arbitration_id == 0x101
        b.send(can.Message(arbitration_id=0x102, data=b"\x02", is_extended_id=False))
        assert a.recv(WAIT_S).arbitration_id == 0x102  # not its own 0x101
        assert b.recv(0.3) is None  # not its own 0x102
    finally:
        a.shutdown()
        b.shutdown()


@pytest.mark.emulated
def test_a_closed_client_leaves_the_channel(server, emulator_bus):
    client = can.Bus(
        interface="socketcand", host="127.0.0.1", port=server.port, channel="motion", tcp_tune=True
    )
    client.send(can.Message(arbitration_id=0x101, data=b"", is_extended_id=False))
    assert emulator_bus.recv(WAIT_S) is not None
    client.shutdown()
    deadline = time.monotonic() + WAIT_S
    while server.clients and time.monotonic() < deadline:
        time.sleep(0.01)
    assert server.clients == []
