"""Benchmark: the control loop over the emulated CAN buses (``devices/emulated.yaml``).

The reaching exercise of ``benchmarks/loop.py`` (admittance reaches of the
simulated arm, every other one perturbed) with the real backends — CANopen
CiA 402 stages, the JR3 CAN force sensor, Qualisys RT motion capture —
against their in-process emulators, on the real-time clock at each rate:
achieved rate, period jitter p50/p99/max, wake-up lateness, compute time per
cycle (it includes the bus round trips: SYNC, the drives' TPDOs, the sensor's
frames), overruns, and per bus the frames per second and the load measured
from the frames seen (bits per frame with worst-case stuffing, as the budget
counts them) next to the budget declared at configure time.

With ``--rig devices/emulated-rt.yaml`` the emulators run in their own process
(socketcand and QTM RT on 127.0.0.1; ``docs/emulators.md``, "Out of process").

Usage:  python benchmarks/can_loop.py [--duration 30] [--rates 500 1000] [--rig RIG.yaml]
        [--fifo-first PRIORITY] [--no-sniff]
"""

from __future__ import annotations

import argparse
import contextlib
from pathlib import Path

from loop import ROOT, run

from hapticlab.control.realtime import request_realtime
from hapticlab.devices.can.bus import frame_bits, rig_bus_loads
from hapticlab.devices.can.sniffer import BusSniffer

RIG = ROOT / "devices" / "emulated.yaml"


class Sniffers:
    """A :class:`BusSniffer` on every bus of the rig while the loop runs."""

    def __init__(self) -> None:
        self.results: dict[str, tuple[float, float, float]] = {}
        self.declared: dict[str, float] = {}

    @contextlib.contextmanager
    def __call__(self, rig):
        sections = rig.context.sections.get("buses", {})
        sniffers = {}
        for name, sec in sections.items():
            kw = sec.bus_kwargs()  # socketcand: one more client of the emulators' server
            kw.pop("bitrate", None)
            sniffers[name] = BusSniffer(kw.pop("channel"), **kw)
        clock = rig.clock
        t0 = clock.now()
        try:
            yield
        finally:
            span = clock.now() - t0
            for name, sniffer in sniffers.items():
                frames = sniffer.frames()
                sniffer.close()
                bits = sum(frame_bits(len(f.data)) for f in frames)
                bitrate = sections[name].bitrate
                self.results[name] = (len(frames) / span, bits / span / bitrate, span)
            for load in rig_bus_loads(rig.context):
                self.declared[load.bus] = load.fraction


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=30.0)
    p.add_argument("--rates", type=float, nargs="+", default=[500.0, 1000.0])
    p.add_argument("--participant", default="linear")
    p.add_argument("--rig", type=Path, default=RIG)
    p.add_argument(
        "--fifo-first",
        type=int,
        metavar="PRIORITY",
        help="SCHED_FIFO for this thread before the rig is built, so the buses' receive "
        "threads inherit it (the loop itself takes 80 when it starts)",
    )
    p.add_argument(
        "--no-sniff",
        action="store_true",
        help="no bus sniffers (on socketcand each is one more client the emulators serve)",
    )
    a = p.parse_args()
    if a.fifo_first:
        print(f"before the rig: {request_realtime(a.fifo_first).message}")
    print(f"rig {a.rig}; participant {a.participant}; {a.duration:.0f} s per rate, real-time\n")
    header = (
        f"{'rate':>6} {'achieved':>9} {'jit p50':>8} {'p99':>8} {'max':>9} "
        f"{'late p99':>9} {'comp p50':>9} {'p99':>8} {'overruns':>9}  RT"
    )
    print(header)
    buses = []
    for rate in a.rates:
        sniff = Sniffers()
        during = None if a.no_sniff else sniff
        tm, _, reaches = run("realtime", rate, a.duration, a.participant, True, a.rig, during)
        print(
            f"{rate:6.0f} {tm.achieved_rate_hz:9.1f} {tm.period_jitter_us_p50:7.1f}u "
            f"{tm.period_jitter_us_p99:7.1f}u {tm.period_jitter_us_max:8.0f}u "
            f"{tm.lateness_us_p99:8.1f}u {tm.compute_us_p50:8.1f}u {tm.compute_us_p99:7.1f}u "
            f"{tm.overruns:9d}  {'granted' if tm.realtime_granted else 'not granted'}"
            f"  ({reaches} reaches)"
        )
        for name, (fps, load, _) in sniff.results.items():
            declared = sniff.declared.get(name, float("nan"))
            buses.append((rate, name, fps, load, declared))
    print(f"\n{'rate':>6} {'bus':>8} {'frames/s':>9} {'load':>7} {'budget':>7}")
    for rate, name, fps, load, declared in buses:
        print(f"{rate:6.0f} {name:>8} {fps:9.0f} {100 * load:6.1f}% {100 * declared:6.1f}%")
    print("\nload: measured from the frames seen; budget: declared at configure (at the rate).")


if __name__ == "__main__":
    main()
