"""The transport of a rig's CAN bus: the socketcand section, its round trip (devices check)."""

from __future__ import annotations

import socket

import pytest
from pydantic import ValidationError

from hapticlab.devices.can.bus import CanBusSection
from hapticlab.devices.can.round_trip import socketcand_echo, transport_round_trip
from hapticlab.devices.emulators.socketcand import SocketcandServer


def test_a_socketcand_bus_needs_host_and_port():
    with pytest.raises(ValidationError, match="host and port"):
        CanBusSection(interface="socketcand", channel="motion")
    with pytest.raises(ValidationError, match="port"):
        CanBusSection(interface="socketcand", channel="motion", options={"host": "127.0.0.1"})


def test_socketcand_keyword_arguments_tune_tcp_and_give_no_bitrate():
    section = CanBusSection(
        interface="socketcand", channel="motion", options={"host": "127.0.0.1", "port": 29536}
    )
    assert section.bus_kwargs() == {
        "interface": "socketcand",
        "channel": "motion",
        "tcp_tune": True,
        "host": "127.0.0.1",
        "port": 29536,
    }
    untuned = CanBusSection(
        interface="socketcand",
        channel="motion",
        options={"host": "127.0.0.1", "port": 1, "tcp_tune": False},
    )
    assert untuned.bus_kwargs()["tcp_tune"] is False  # the file's word wins
    assert section.transport == "socketcand 'motion' at 127.0.0.1:29536 (TCP)"
    assert "in-process" in CanBusSection(channel="x").transport
    assert transport_round_trip(CanBusSection(channel="x")) is None


def test_the_echo_round_trip_of_a_server():
    with SocketcandServer(["motion"], port=0) as server:
        section = CanBusSection(
            interface="socketcand",
            channel="motion",
            options={"host": "127.0.0.1", "port": server.port},
        )
        trip = transport_round_trip(section, count=20)
    assert trip.error == "" and trip.count == 20
    assert 0 < trip.p50_s <= trip.p99_s <= trip.max_s
    assert trip.describe().startswith(f"socketcand echo 127.0.0.1:{server.port}: p50 ")


def test_an_absent_server_is_reported_not_raised():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # closed again: nobody listens there
    trip = socketcand_echo("127.0.0.1", port, "motion", count=5)
    assert trip.count == 0 and trip.error
    assert "not measured" in trip.describe()


def test_an_unknown_channel_is_reported():
    with SocketcandServer(["motion"], port=0) as server:
        trip = socketcand_echo("127.0.0.1", server.port, "can9", count=5)
    assert trip.count == 0 and trip.error
