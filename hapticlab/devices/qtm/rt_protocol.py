"""The part of the QTM real-time (RT) protocol hapticlab uses, as bytes and XML.

Qualisys Track Manager (QTM) serves its cameras' data over TCP (port 22223:
the little-endian port of RT protocol 1.1 and later). Every packet starts with
an 8-byte header ``<II``: the packet size (header included) and the packet
type (:class:`PacketType`). Commands, responses, errors and XML are ASCII
strings terminated by a NUL byte. A data packet holds::

    int64   timestamp, microseconds (camera time)
    uint32  frame number
    uint32  component count
    components, each: uint32 size (this 8-byte header included), uint32 type

3D component (type 1)::

    uint32 marker count, uint16 2D drop rate, uint16 out-of-sync rate,
    then per marker 3 float32 x y z in mm (NaN: not seen in this frame),
    in the order of the labels of ``GetParameters 3D``

6D component (type 5)::

    uint32 body count, uint16 2D drop rate, uint16 out-of-sync rate,
    then per body 3 float32 position (mm) and 9 float32 rotation matrix,
    stored column by column, in the order of the bodies of ``GetParameters 6D``

This module builds those packets (the emulator's server side,
:mod:`hapticlab.devices.emulators.qtm`) and reads what hapticlab needs from
the parameter XML. The client side of the wire is the ``qtm-rt`` package;
its parser (``qtm_rt.packet``) is the reference the layouts here follow.
"""

from __future__ import annotations

import enum
import struct
import xml.etree.ElementTree as ET
from collections.abc import Iterable, Sequence

import numpy as np
from qtm_rt.packet import (
    QRTComponentType,
    QRTEvent,
    QRTPacketType,
    RTComponentData,
    RTDataQRTPacket,
    RTheader,
)

HEADER = RTheader
"""Packet header: size (bytes, header included) and type."""

DATA_HEADER = RTDataQRTPacket
"""Data packet: timestamp (µs), frame number, component count."""

COMPONENT_HEADER = RTComponentData
"""Component: size (bytes, this header included) and type."""

COMPONENT_INFO = struct.Struct("<Ihh")
"""3D and 6D component: item count, 2D drop rate, out-of-sync rate."""

MARKER = struct.Struct("<3f")
"""A 3D marker: x, y, z in mm."""

BODY = struct.Struct("<12f")
"""A 6D body: position (mm) then the rotation matrix column by column."""

WELCOME = "QTM RT Interface connected"
"""The string QTM sends first on every new connection."""

DEFAULT_PORT = 22223
"""QTM's little-endian RT port (base port 22222 + 1)."""


# qtm-rt's tables as IntEnums (qtm-rt's are plain Enums), so that the integers read off
# the wire compare equal to them and pack as they are
PacketType = enum.IntEnum("PacketType", {m.name: m.value for m in QRTPacketType})
"""RT packet types (``qtm_rt.packet.QRTPacketType``)."""

ComponentType = enum.IntEnum("ComponentType", {m.name: m.value for m in QRTComponentType})
"""Data component types (``qtm_rt.packet.QRTComponentType``); the emulator sends
``Component3d`` and ``Component6d``."""

Event = enum.IntEnum("Event", {m.name: m.value for m in QRTEvent})
"""QTM events, one byte in an event packet (``qtm_rt.packet.QRTEvent``)."""


# ---------------------------------------------------------------------------- packets
def packet(kind: PacketType, payload: bytes) -> bytes:
    """A packet: the 8-byte header followed by ``payload``."""
    return HEADER.pack(HEADER.size + len(payload), int(kind)) + payload


def string_packet(kind: PacketType, text: str) -> bytes:
    """A command, error or XML packet: ``text`` as ASCII, NUL-terminated."""
    return packet(kind, text.encode("ascii") + b"\0")


def command_packet(text: str) -> bytes:
    """A command response (or the welcome message)."""
    return string_packet(PacketType.PacketCommand, text)


def error_packet(text: str) -> bytes:
    """An error response."""
    return string_packet(PacketType.PacketError, text)


def xml_packet(text: str) -> bytes:
    """An XML response (``GetParameters``)."""
    return string_packet(PacketType.PacketXML, text)


def event_packet(event: Event) -> bytes:
    """An event packet (one byte)."""
    return packet(PacketType.PacketEvent, bytes([int(event)]))


def no_more_data_packet() -> bytes:
    """The empty data packet QTM sends when no measurement is running."""
    return packet(PacketType.PacketNoMoreData, b"")


def text_of(payload: bytes) -> str:
    """The string of a command, error or XML packet payload (NUL removed)."""
    return payload.split(b"\0", 1)[0].decode("ascii", errors="replace")


def component(kind: ComponentType, body: bytes) -> bytes:
    """A data component: its 8-byte header followed by ``body``."""
    return COMPONENT_HEADER.pack(COMPONENT_HEADER.size + len(body), int(kind)) + body


def component_3d(points_mm: np.ndarray, drop_rate: int = 0, out_of_sync_rate: int = 0) -> bytes:
    """The 3D component of ``points_mm``, an (n, 3) array in mm (NaN rows: missing)."""
    points = np.ascontiguousarray(points_mm, dtype="<f4").reshape(-1, 3)
    info = COMPONENT_INFO.pack(len(points), drop_rate, out_of_sync_rate)
    return component(ComponentType.Component3d, info + points.tobytes())


def component_6d(
    bodies: Sequence[tuple[np.ndarray, np.ndarray]], drop_rate: int = 0, out_of_sync_rate: int = 0
) -> bytes:
    """The 6D component of ``(position_mm (3,), rotation (3, 3))`` pairs."""
    rows = [BODY.pack(*np.asarray(p, float).reshape(3), *rotation_to_qtm(r)) for p, r in bodies]
    info = COMPONENT_INFO.pack(len(rows), drop_rate, out_of_sync_rate)
    return component(ComponentType.Component6d, info + b"".join(rows))


def data_packet(timestamp_us: int, frame: int, components: Sequence[bytes]) -> bytes:
    """A data packet of already built ``components``."""
    head = DATA_HEADER.pack(int(timestamp_us), int(frame) & 0xFFFFFFFF, len(components))
    return packet(PacketType.PacketData, head + b"".join(components))


def rotation_to_qtm(rotation: np.ndarray) -> tuple[float, ...]:
    """The 9 floats of a rotation matrix as QTM sends them (column by column)."""
    return tuple(np.asarray(rotation, dtype=float).reshape(3, 3).ravel(order="F").tolist())


def rotation_from_qtm(matrix: Iterable[float]) -> np.ndarray:
    """The (3, 3) rotation matrix of QTM's 9 floats (column by column)."""
    return np.asarray(tuple(matrix), dtype=float).reshape(3, 3, order="F")


class PacketReader:
    """Splits a TCP byte stream into packets.

    Feed it the received bytes; it returns the complete packets as
    ``(PacketType or int, payload)`` and keeps the rest for the next call.
    """

    def __init__(self) -> None:
        self._buffer = b""

    def feed(self, data: bytes) -> list[tuple[int, bytes]]:
        buf = self._buffer + data
        out = []
        while len(buf) >= HEADER.size:
            size, kind = HEADER.unpack_from(buf, 0)
            if size < HEADER.size:
                raise ValueError(f"RT packet with impossible size {size}")
            if len(buf) < size:
                break
            out.append((kind, buf[HEADER.size : size]))
            buf = buf[size:]
        self._buffer = buf
        return out


# ---------------------------------------------------------------------------- XML
def parameters_xml(
    version: str,
    *,
    frequency_hz: float | None = None,
    cameras: int | None = None,
    labels: Sequence[str] | None = None,
    bodies: Sequence[str] | None = None,
    camera_model: str = "Qualisys camera",
) -> str:
    """The ``GetParameters`` XML QTM would send, with the sections given.

    Parameters
    ----------
    version : str
        RT protocol version of the connection (names the root element,
        ``QTM_Parameters_Ver_<version>``).
    frequency_hz, cameras : optional
        The General section: capture frequency and number of cameras
        (``None`` for both: no General section).
    labels : sequence of str, optional
        The 3D section: marker labels, in the order of the 3D component.
    bodies : sequence of str, optional
        The 6D section: rigid body names, in the order of the 6D component.
    camera_model : str
        The ``Model`` of every camera of the General section.
    """
    root = ET.Element(f"QTM_Parameters_Ver_{version}")
    if frequency_hz is not None or cameras is not None:
        general = ET.SubElement(root, "General")
        if frequency_hz is not None:
            ET.SubElement(general, "Frequency").text = f"{frequency_hz:g}"
        for i in range(int(cameras or 0)):
            cam = ET.SubElement(general, "Camera")
            ET.SubElement(cam, "ID").text = str(i + 1)
            ET.SubElement(cam, "Model").text = camera_model
            ET.SubElement(cam, "Mode").text = "Marker"
    if labels is not None:
        the_3d = ET.SubElement(root, "The_3D")
        ET.SubElement(the_3d, "AxisUpwards").text = "+Z"
        ET.SubElement(the_3d, "Labels").text = str(len(labels))
        for name in labels:
            label = ET.SubElement(the_3d, "Label")
            ET.SubElement(label, "Name").text = name
            ET.SubElement(label, "RGBColor").text = "65280"
    if bodies is not None:
        the_6d = ET.SubElement(root, "The_6D")
        for name in bodies:
            body = ET.SubElement(the_6d, "Body")
            ET.SubElement(body, "Name").text = name
            ET.SubElement(body, "Color", R="255", G="0", B="0")
    return ET.tostring(root, encoding="unicode")


def _root(xml: str | bytes) -> ET.Element:
    text = xml.decode("utf-8", errors="replace") if isinstance(xml, bytes) else xml
    try:
        return ET.fromstring(text)  # noqa: S314 - QTM on the lab network, not untrusted input
    except ET.ParseError as exc:
        raise ValueError(f"QTM sent parameters that are not XML ({exc}): {text[:80]!r}") from exc


def _names(root: ET.Element, path: str) -> list[str]:
    return [(e.text or "").strip() for e in root.findall(path)]


def xml_labels(xml: str | bytes) -> list[str]:
    """The 3D marker labels of a ``GetParameters`` reply, in component order."""
    return _names(_root(xml), "./The_3D/Label/Name")


def xml_bodies(xml: str | bytes) -> list[str]:
    """The 6D rigid body names of a ``GetParameters`` reply, in component order."""
    return _names(_root(xml), "./The_6D/Body/Name")


def xml_camera_count(xml: str | bytes) -> int | None:
    """The number of cameras in the General section (None without that section)."""
    root = _root(xml)
    if root.find("./General") is None:
        return None
    return len(root.findall("./General/Camera"))


def xml_frequency(xml: str | bytes) -> float | None:
    """The capture frequency of the General section, Hz (None when absent)."""
    element = _root(xml).find("./General/Frequency")
    if element is None or not (element.text or "").strip():
        return None
    return float(element.text)


__all__ = [
    "BODY",
    "COMPONENT_HEADER",
    "COMPONENT_INFO",
    "DATA_HEADER",
    "DEFAULT_PORT",
    "HEADER",
    "MARKER",
    "WELCOME",
    "ComponentType",
    "Event",
    "PacketReader",
    "PacketType",
    "command_packet",
    "component_3d",
    "component_6d",
    "data_packet",
    "error_packet",
    "event_packet",
    "no_more_data_packet",
    "parameters_xml",
    "rotation_from_qtm",
    "rotation_to_qtm",
    "text_of",
    "xml_bodies",
    "xml_camera_count",
    "xml_frequency",
    "xml_labels",
]
