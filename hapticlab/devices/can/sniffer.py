"""A listener on a virtual CAN bus that keeps every frame: the "expected frames" tests.

In the spirit of PyMeasure's ``expected_protocol``: a test opens a
:class:`BusSniffer` on the channel, exercises a backend against its emulator
and compares :meth:`BusSniffer.frames` with the exact frames the protocol
prescribes.
"""

from __future__ import annotations

import threading
import time
from typing import NamedTuple


class Frame(NamedTuple):
    """One CAN frame: 11-bit identifier and data bytes."""

    can_id: int
    data: bytes

    def __repr__(self) -> str:
        return f"Frame(0x{self.can_id:03X}, {self.data.hex(' ') or '-'})"


class BusSniffer:
    """Every frame on the virtual bus ``channel``, in order, from a receive thread.

    Use as a context manager; :meth:`frames` returns what was seen so far.
    Another python-can ``interface`` (with its keyword arguments) listens
    there instead: on ``socketcand`` the sniffer is one more client of the
    server and sees every other client's frames and the emulators'.
    """

    def __init__(self, channel: str, interface: str = "virtual", **kwargs) -> None:
        import can

        self._bus = can.Bus(interface=interface, channel=channel, **kwargs)
        self._frames: list[Frame] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"sniffer-{channel}", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            msg = self._bus.recv(0.01)
            if msg is not None:
                with self._lock:
                    self._frames.append(Frame(msg.arbitration_id, bytes(msg.data)))

    def frames(self, ids=None, settle_s: float = 0.02) -> list[Frame]:
        """The frames seen (only identifiers in ``ids`` when given), after waiting
        ``settle_s`` for frames still in flight."""
        time.sleep(settle_s)
        with self._lock:
            out = list(self._frames)
        if ids is not None:
            wanted = set(ids)
            out = [f for f in out if f.can_id in wanted]
        return out

    def clear(self) -> None:
        """Forget the frames seen so far."""
        time.sleep(0.02)
        with self._lock:
            self._frames.clear()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1.0)
        self._bus.shutdown()

    def __enter__(self) -> BusSniffer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
