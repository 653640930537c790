"""Benchmark: the control loop with the simulated rig, real-time and simulated clocks.

Runs the reaching exercise (``hapticlab.apparatus.exercise``: move to start,
admittance on, the simulated linear arm reaches 0.25 m in 2 s, every other
reach perturbed, back to start) on ``devices/simulated.yaml`` with

- the real-time clock at 1 kHz and 4 kHz for ``--duration`` s each: achieved
  rate, period jitter p50/p99/max, wake-up lateness, compute time per cycle,
  overruns and skipped deadlines, and whether real-time scheduling was granted;
- the simulated clock at the same rates: wall time and the speed-up
  (simulated time / wall time), median of ``--repeats`` runs.

Samples go through the recorder to an in-memory sink, as in a session.

Usage:  python benchmarks/loop.py [--duration 60] [--rates 1000 4000] [--repeats 3]
        [--participant linear|neuromechanical|none]
"""

from __future__ import annotations

import argparse
import contextlib
import socket
import statistics
import tempfile
import time
from pathlib import Path

import yaml

from hapticlab.apparatus.exercise import ReachingExercise
from hapticlab.apparatus.manipulandum import RECORD_CHANNELS, manipulandum_from_rig
from hapticlab.control.loop import ControlLoop
from hapticlab.rig import Rig
from hapticlab.session.recorder import MemorySink, SampleRecorder

ROOT = Path(__file__).resolve().parents[1]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _free_ports(spec: dict, process: dict) -> None:
    """Move an emulator process and the rig's connections to it to free ports, so two
    runs on one machine (or a served ``devices/emulated-rt.yaml``) do not collide."""
    port = _free_port()
    process["socketcand_port"] = port
    for bus in spec["buses"].values():
        if bus.get("interface") == "socketcand":
            bus["options"]["port"] = port
    for emulator in process["emulators"].values():
        old = emulator.get("options", {}).get("port")
        if old is None:
            continue
        emulator["options"]["port"] = new = _free_port()
        for device in spec["devices"].values():
            if device.get("options", {}).get("port") == old:
                device["options"]["port"] = new


def run(
    clock: str,
    rate: float,
    duration: float,
    participant: str,
    realtime: bool,
    rig_file: Path = ROOT / "devices" / "simulated.yaml",
    during=None,
):
    """One exercise run; ``during(rig)`` is a context manager around the loop (e.g. a
    bus sniffer), entered once the rig is up."""
    spec = yaml.safe_load(Path(rig_file).read_text())
    spec.update(clock=clock, rate_hz=rate)
    simulation = spec.get("simulation")
    if simulation is None:  # the world is in an emulator process (devices/emulated-rt.yaml)
        (process,) = (e["options"] for e in spec["emulators"].values() if e["kind"] == "process")
        simulation = process["simulation"]
        _free_ports(spec, process)
    simulation["participant"] = participant
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "rig.yaml"
        path.write_text(yaml.safe_dump(spec))
        with Rig.load(path) as rig, during(rig) if during else contextlib.nullcontext():
            rig.bring_up()
            recorder = SampleRecorder(MemorySink(), RECORD_CHANNELS)
            m = manipulandum_from_rig(rig, recorder)
            m.enable()
            exercise = ReachingExercise.on_rig(m, rig, duration)
            loop = ControlLoop(rig.clock, rate, realtime=realtime)
            wall = time.perf_counter()
            timing = loop.run(exercise)
            wall = time.perf_counter() - wall
            recorder.close(timing.as_attrs())
            if exercise.log.trip is not None:
                print(f"  note: safety trip {exercise.log.trip}")
            return timing, wall, len(exercise.log.reach_starts)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=60.0)
    p.add_argument("--rates", type=float, nargs="+", default=[1000.0, 4000.0])
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--participant", default="linear")
    a = p.parse_args()
    print(f"participant: {a.participant}; exercise of {a.duration:.0f} s per run\n")
    print("real-time clock")
    header = (
        f"{'rate':>6} {'achieved':>9} {'jit p50':>8} {'p99':>8} {'max':>9} "
        f"{'late p99':>9} {'comp p50':>9} {'p99':>8} {'overruns':>9} {'skipped':>8}  RT"
    )
    print(header)
    for rate in a.rates:
        tm, _, reaches = run("realtime", rate, a.duration, a.participant, realtime=True)
        print(
            f"{rate:6.0f} {tm.achieved_rate_hz:9.1f} {tm.period_jitter_us_p50:7.1f}u "
            f"{tm.period_jitter_us_p99:7.1f}u {tm.period_jitter_us_max:8.0f}u "
            f"{tm.lateness_us_p99:8.1f}u {tm.compute_us_p50:8.1f}u {tm.compute_us_p99:7.1f}u "
            f"{tm.overruns:9d} {tm.skipped_deadlines:8d}  "
            f"{'granted' if tm.realtime_granted else 'not granted'}"
        )
    print(f"  ({reaches} reaches per run; RT: {tm.realtime_message})\n")
    print("simulated clock")
    print(f"{'rate':>6} {'wall s (median)':>16} {'speed-up':>9}")
    for rate in a.rates:
        walls = [
            run("simulated", rate, a.duration, a.participant, False)[1] for _ in range(a.repeats)
        ]
        w = statistics.median(walls)
        print(f"{rate:6.0f} {w:16.2f} {a.duration / w:8.1f}x")


if __name__ == "__main__":
    main()
