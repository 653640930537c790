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

``--loop-process``: the rig's control cycle in its own process (``loop: {process:
true}``, ``devices/emulated-rt.yaml`` by default: the real backends against the
emulators in their own process over socketcand). The main process only takes the
samples, as a session's does; the loop renders the admittance while the emulator
process's simulated participant reaches back and forth (a cue every 2 s). It
prints, per rate, the loop process's timing: achieved rate, jitter, lateness, the
master's compute per cycle p50/p99/max, late starts and their share of the
cycles, and the samples the main process received (all of them, or the run
fails). Bus loads are not sniffed there (the buses are in the other processes).

Usage:  python benchmarks/can_loop.py [--duration 30] [--rates 500 1000] [--rig RIG.yaml]
        [--fifo-first PRIORITY] [--no-sniff]
        python benchmarks/can_loop.py --loop-process [--rig devices/emulated-rt.yaml]
                                      [--duration 30] [--rates 1000 2000]
"""

from __future__ import annotations

import argparse
import contextlib
import re
from pathlib import Path

import numpy as np
from loop import ROOT, run

from hapticlab.apparatus.loop_process import LoopProcessDied
from hapticlab.apparatus.manipulandum import RECORD_CHANNELS, Mode
from hapticlab.control.realtime import request_realtime
from hapticlab.devices.can.bus import frame_bits, rig_bus_loads
from hapticlab.devices.can.sniffer import BusSniffer
from hapticlab.protocols.loop_host import start_loop_process
from hapticlab.rig import Rig

RIG = ROOT / "devices" / "emulated.yaml"
RT_RIG = ROOT / "devices" / "emulated-rt.yaml"
REACH_EVERY_S = 2.0
REACH_S = 1.0
REACH_M = 0.08
"""The reaches go between x2 = -0.04 and +0.04 m at x1 = 0 (apparatus frame)."""


class Counter:
    """The main process's recorder here: counts the samples received."""

    channels = RECORD_CHANNELS

    def __init__(self) -> None:
        self.n = 0

    def write_packed(self, row) -> None:
        self.n += 1


def run_loop_process(rig_path: Path, rate: float, duration: float):
    """The admittance for ``duration`` s in the loop process of ``rig_path`` at ``rate``.

    Returns (timing, samples the main process received, cycles run, trip or None).
    """
    text = re.sub(r"(?m)^rate_hz:.*$", f"rate_hz: {rate:g}", rig_path.read_text())
    rig = Rig.from_text(text, str(rig_path), part="host")
    host = start_loop_process(rig)
    received = Counter()
    try:
        rig.bring_up()
        m = host.proxy
        m.recorder = received
        cues = host.participant_display()
        m.enable()
        goals = [np.array([0.0, -REACH_M / 2]), np.array([0.0, REACH_M / 2])]
        m.move_to(goals[1])  # between runs: the loop process moves the handle there first
        m.run(lambda k, cycle, t: m.mode is not Mode.HOLD)
        m.start_admittance()
        received.n = 0  # the admittance run's samples only
        every = int(REACH_EVERY_S * rate)
        n = int(duration * rate)

        def step(k: int, cycle: int, t: float) -> bool:
            if cues is not None and k % every == 0:
                cues.go(goals[(k // every) % 2], REACH_S)
            return k + 1 < n and m.mode is not Mode.STOPPED

        timing, starts, _ = m.run(step)
        return timing, received.n, starts.size, m.trip
    finally:
        host.shutdown()
        rig.shutdown()


def main_loop_process(a) -> None:
    rig = a.rig if a.rig != RIG else RT_RIG
    print(f"rig {rig}; the loop in its own process; {a.duration:.0f} s per rate, real-time\n")
    print(
        f"{'rate':>6} {'achieved':>9} {'jit p50':>8} {'p99':>8} {'late p99':>9} {'max':>8}"
        f" {'comp p50':>9} {'p99':>8} {'max':>8} {'late':>6} {'late %':>7} {'samples':>9}  RT"
    )
    for rate in a.rates:
        try:
            tm, received, cycles, trip = run_loop_process(rig, rate, a.duration)
        except LoopProcessDied as exc:  # e.g. the bus budget refuses the rate
            print(f"{rate:6.0f} not run: {exc}")
            continue
        share = tm.late_starts / max(tm.cycles, 1)
        print(
            f"{rate:6.0f} {tm.achieved_rate_hz:9.1f} {tm.period_jitter_us_p50:7.1f}u "
            f"{tm.period_jitter_us_p99:7.1f}u {tm.lateness_us_p99:8.1f}u "
            f"{tm.lateness_us_max:7.0f}u {tm.compute_us_p50:8.1f}u {tm.compute_us_p99:7.1f}u "
            f"{tm.compute_us_max:7.0f}u {tm.late_starts:6d} {100 * share:6.3f}% "
            f"{received:>4d}/{cycles:<4d}  {'granted' if tm.realtime_granted else 'no'}"
            + (f"  TRIP {trip.code}: {trip.message}" if trip is not None else "")
        )
    print(
        "\ncompute: the loop process's step (commands, the master's bus cycle, supervisor, "
        "admittance, the sample pushed);\nsamples: received by the main process / cycles run."
    )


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
    p.add_argument("--loop-process", action="store_true", help="the loop in its own process")
    a = p.parse_args()
    if a.loop_process:
        main_loop_process(a)
        return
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
