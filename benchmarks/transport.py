"""Benchmark: CAN transports between the master and emulators in another process (issue 17).

For each transport, a responder stands where the emulators are: it answers a
probe frame (0x601 -> 0x581, the round trip of an SDO) and, like the two
drives on the motion bus, a SYNC (0x080) with two TPDOs (0x181, 0x182). The
master (this process, a python-can bus read directly, no canopen) measures

- the round trip, send -> responder -> reply, back to back: p50 / p99;
- the motion-bus cycle at 1 kHz: two RPDOs (0x201, 0x202) and a SYNC sent,
  both TPDOs received; wall time from the first send to the last TPDO, p50 /
  p99 and the cycles longer than the period.

Transports (only 127.0.0.1):

- ``virtual``: python-can's virtual interface, responder on a thread of this
  process (the in-process emulators of ``devices/emulated.yaml``; not cross-process);
- ``socketcand``: the responder in a child process behind
  :class:`hapticlab.devices.emulators.socketcand.SocketcandServer`, the master
  on python-can's ``socketcand`` interface with ``tcp_tune`` (TCP_NODELAY,
  what ``devices/emulated-rt.yaml`` uses) and without it (Nagle);
- ``serial``: python-can's ``serial`` interface on pyserial's ``socket://``
  URL to a child that speaks its binary framing (needs ``pyserial``; skipped
  without it).

Runs alternate (``--rounds``); the figures are the medians over the rounds of
each round's percentile. The master asks for SCHED_FIFO 80, the child 70 (as
the rig and its emulator process), unless ``--no-rt``.

Usage:  python benchmarks/transport.py [--n 2000] [--cycles 2000] [--rounds 3] [--no-rt]
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path
from statistics import median

import can

from hapticlab.control.realtime import request_realtime
from hapticlab.devices.emulators.socketcand import SocketcandServer

PROBE, PROBE_REPLY, SYNC = 0x601, 0x581, 0x080
RPDOS = (0x201, 0x202)
TPDOS = (0x181, 0x182)
ROOT = Path(__file__).resolve().parents[1]


def msg(can_id: int, data: bytes) -> can.Message:
    return can.Message(arbitration_id=can_id, data=data, is_extended_id=False)


# ---------------------------------------------------------------------- the emulators' side
def answer(bus: can.BusABC, m: can.Message) -> None:
    """The drives' answer to one frame: a probe's reply, a SYNC's two TPDOs."""
    if m.arbitration_id == PROBE:
        bus.send(msg(PROBE_REPLY, bytes(m.data)))
    elif m.arbitration_id == SYNC:
        for can_id in TPDOS:
            bus.send(msg(can_id, bytes(6)))


def respond(bus: can.BusABC, stop: threading.Event) -> None:
    """Answer on ``bus`` from a thread of its own until ``stop`` (as canopen's notifier)."""
    while not stop.is_set():
        m = bus.recv(0.05)
        if m is not None:
            answer(bus, m)


def serve_socketcand() -> None:
    """The emulator process's server; the answer runs on its reader thread, as the
    emulators' canopen callbacks do (``hapticlab.devices.emulators.process``)."""
    server = SocketcandServer(["motion"], port=0)
    hub = server.hubs["motion"]
    hub.attach(lambda m: answer(hub, m))
    server.start()
    print(json.dumps({"port": server.port}), flush=True)
    sys.stdin.read()  # until the master closes the pipe
    server.close()


def serve_serial() -> None:
    """python-can's serial framing over TCP: 0xAA, u32 ms, dlc, u32 id, data, 0xBB."""
    listener = socket.socket()
    listener.bind(("127.0.0.1", 0))
    listener.listen(1)
    print(json.dumps({"port": listener.getsockname()[1]}), flush=True)
    sock, _ = listener.accept()
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

    def frame(can_id: int, data: bytes) -> bytes:
        return b"\xaa" + struct.pack("<IBI", 0, len(data), can_id) + data + b"\xbb"

    buffer = b""
    while True:
        chunk = sock.recv(4096)
        if not chunk:
            return
        buffer += chunk
        while len(buffer) >= 11:
            dlc = buffer[5]
            end = 10 + dlc + 1
            if len(buffer) < end:
                break
            can_id = struct.unpack("<I", buffer[6:10])[0] & 0x7FF
            data, buffer = buffer[10 : 10 + dlc], buffer[end:]
            if can_id == PROBE:
                sock.sendall(frame(PROBE_REPLY, data))
            elif can_id == SYNC:
                sock.sendall(b"".join(frame(i, bytes(6)) for i in TPDOS))


# ---------------------------------------------------------------------- the master's side
class Transport:
    """A master bus and whatever stands behind it (a thread or a child)."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.child: subprocess.Popen | None = None
        self.stop = threading.Event()
        self.bus: can.BusABC | None = None

    def _child(self, kind: str, rt: bool) -> int:
        args = [sys.executable, __file__, "--serve", kind] + ([] if rt else ["--no-rt"])
        self.child = subprocess.Popen(  # noqa: S603
            args, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
        )
        return int(json.loads(self.child.stdout.readline())["port"])

    def open(self, rt: bool) -> None:
        if self.name == "virtual":
            channel = f"transport-bench-{os.getpid()}"
            self.bus = can.Bus(interface="virtual", channel=channel)
            emulator = can.Bus(interface="virtual", channel=channel)
            threading.Thread(target=respond, args=(emulator, self.stop), daemon=True).start()
        elif self.name.startswith("socketcand"):
            port = self._child("socketcand", rt)
            tune = "no tcp_tune" not in self.name
            self.bus = can.Bus(
                interface="socketcand", host="127.0.0.1", port=port, channel="motion", tcp_tune=tune
            )
        elif self.name == "serial":
            port = self._child("serial", rt)
            self.bus = can.Bus(interface="serial", channel=f"socket://127.0.0.1:{port}")
        time.sleep(0.3)  # past the socketcand server's handshake hold

    def close(self) -> None:
        self.stop.set()
        if self.bus is not None:
            self.bus.shutdown()
        if self.child is not None:
            self.child.stdin.close()
            try:
                self.child.wait(5)
            except subprocess.TimeoutExpired:
                self.child.kill()


def wait_for(bus: can.BusABC, wanted: set[int], timeout: float = 1.0) -> bool:
    deadline = time.perf_counter() + timeout
    while wanted:
        m = bus.recv(max(0.0, deadline - time.perf_counter()))
        if m is None:
            return False
        wanted.discard(m.arbitration_id)
    return True


def round_trips(bus: can.BusABC, n: int) -> list[float]:
    out = []
    for i in range(n):
        t0 = time.perf_counter()
        bus.send(msg(PROBE, i.to_bytes(4, "little") + bytes(4)))
        if not wait_for(bus, {PROBE_REPLY}):
            out.append(float("inf"))
            continue
        out.append(time.perf_counter() - t0)
    return out


def sleep_until(t: float) -> None:
    while (left := t - time.perf_counter()) > 2e-4:
        time.sleep(left - 2e-4)
    while time.perf_counter() < t:
        pass


def motion_cycles(bus: can.BusABC, n: int, rate_hz: float = 1000.0) -> list[float]:
    period = 1.0 / rate_hz
    out = []
    rpdo = bytes(8)
    start = time.perf_counter() + 0.01
    for k in range(n):
        sleep_until(start + k * period)
        t0 = time.perf_counter()
        for can_id in RPDOS:
            bus.send(msg(can_id, rpdo))
        bus.send(msg(SYNC, b""))
        ok = wait_for(bus, set(TPDOS))
        out.append(time.perf_counter() - t0 if ok else float("inf"))
    return out


def pct(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, int(q * len(s)))]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, default=2000, help="round trips per run")
    p.add_argument("--cycles", type=int, default=2000, help="motion cycles per run (1 kHz)")
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--no-rt", action="store_true", help="do not ask for SCHED_FIFO")
    p.add_argument("--serve", choices=("socketcand", "serial"), help=argparse.SUPPRESS)
    a = p.parse_args()
    if a.serve:
        if not a.no_rt:
            request_realtime(70)
        {"socketcand": serve_socketcand, "serial": serve_serial}[a.serve]()
        return
    status = None if a.no_rt else request_realtime(80)
    names = ["virtual", "socketcand", "socketcand (no tcp_tune)"]
    try:
        import serial  # noqa: F401

        names.append("serial")
    except ImportError:
        print("serial: skipped (pyserial not installed)")
    print(f"load average at start: {open('/proc/loadavg').read().split()[:3]}")
    print(f"master: {status.policy if status else 'SCHED_OTHER (--no-rt)'}")
    results: dict[str, list[tuple[float, ...]]] = {n: [] for n in names}
    for _ in range(a.rounds):
        for name in names:
            transport = Transport(name)
            try:
                transport.open(not a.no_rt)
                rtt = round_trips(transport.bus, a.n)
                cyc = motion_cycles(transport.bus, a.cycles)
            finally:
                transport.close()
            late = sum(c > 1e-3 for c in cyc) / len(cyc)
            results[name].append(
                (pct(rtt, 0.5), pct(rtt, 0.99), pct(cyc, 0.5), pct(cyc, 0.99), max(cyc), late)
            )
    print(f"load average at end: {open('/proc/loadavg').read().split()[:3]}\n")
    print(
        f"{'transport':<26} {'RTT p50':>9} {'p99':>9} {'cycle p50':>10} {'p99':>9} "
        f"{'max':>9} {'> 1 ms':>7}"
    )
    for name, rows in results.items():
        r50, r99, c50, c99, cmax, late = (median(col) for col in zip(*rows, strict=True))
        print(
            f"{name:<26} {1e6 * r50:8.0f}u {1e6 * r99:8.0f}u {1e6 * c50:9.0f}u "
            f"{1e6 * c99:8.0f}u {1e6 * cmax:8.0f}u {100 * late:6.2f}%"
        )
    print(
        f"\nmedians over {a.rounds} alternating rounds; RTT: {a.n} probes back to back; "
        f"cycle: 2 RPDO + SYNC -> 2 TPDO, {a.cycles} cycles paced at 1 kHz"
    )


if __name__ == "__main__":
    main()
