"""Benchmark: the control loop's timing with the participant's screen on and off.

Runs the reaching exercise (``hapticlab.apparatus.exercise``) on
``devices/simulated-screen.yaml`` (the simulated rig, real-time clock, 1 kHz)
once with its ``window`` display (its own process, the scene written to
shared memory every few cycles as in a session) and once with the display
entry removed, alternating, ``--repeats`` times each. Prints the compute time
per cycle and the period jitter, p50 and p99, of each run, the medians over
the repeats, and the p99 ratio on/off (the screen must not slow the loop: the
ratio should be within 10 %). With the screen on it also prints the frame
interval and the sample-to-flip latency of the frames.

Headless: ``SDL_VIDEODRIVER=dummy SDL_AUDIODRIVER=dummy python benchmarks/display_loop.py``.

Usage:  python benchmarks/display_loop.py [--duration 15] [--repeats 2] [--rate 1000]
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
from pathlib import Path

import numpy as np
import yaml

from hapticlab.apparatus.exercise import ReachingExercise
from hapticlab.apparatus.manipulandum import RECORD_CHANNELS, manipulandum_from_rig
from hapticlab.control.loop import ControlLoop
from hapticlab.rig import Rig
from hapticlab.session.recorder import MemorySink, SampleRecorder

ROOT = Path(__file__).resolve().parents[1]
RIG = ROOT / "devices" / "simulated-screen.yaml"
CURSOR_RATE_HZ = 240.0
"""As hapticlab.protocols.runner.DISPLAY_RATE_HZ."""


def run(screen_on: bool, rate: float, duration: float):
    """One exercise run; returns (LoopTiming, frames or None)."""
    spec = yaml.safe_load(RIG.read_text())
    spec["rate_hz"] = rate
    if not screen_on:
        del spec["devices"]["screen"]
    else:
        spec["devices"]["screen"]["options"]["sound"] = False
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "rig.yaml"
        path.write_text(yaml.safe_dump(spec))
        with Rig.load(path) as rig:
            rig.bring_up()
            screen = rig.display
            recorder = SampleRecorder(MemorySink(), RECORD_CHANNELS)
            m = manipulandum_from_rig(rig, recorder)
            m.enable()
            exercise = ReachingExercise.on_rig(m, rig, duration)
            every = max(1, int(round(rate / CURSOR_RATE_HZ)))
            if screen is not None:
                screen.boundary(rig.spec.apparatus.workspace)

            def step(k: int, t: float) -> bool:
                go_on = exercise(k, t)
                if k % every == 0:
                    screen.cursor(m.x)
                return go_on

            loop = ControlLoop(rig.clock, rate, realtime=True)
            timing = loop.run(step if screen is not None else exercise)
            recorder.close(timing.as_attrs())
            frames = None
            if screen is not None:
                screen.finish()
                frames = screen.take_frames()
            if exercise.log.trip is not None:
                print(f"  note: safety trip {exercise.log.trip}")
            return timing, frames


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=15.0)
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--rate", type=float, default=1000.0)
    a = p.parse_args()
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
    print(f"{a.rate:.0f} Hz, real-time clock, {a.duration:.0f} s per run, {a.repeats} runs each")
    print(f"{'screen':>7} {'comp p50':>9} {'comp p99':>9} {'jit p50':>8} {'jit p99':>8} {'RT':>4}")
    p99: dict[bool, list[float]] = {True: [], False: []}
    jit: dict[bool, list[float]] = {True: [], False: []}
    frames_all = []
    for _ in range(a.repeats):
        for on in (False, True):
            tm, frames = run(on, a.rate, a.duration)
            p99[on].append(tm.compute_us_p99)
            jit[on].append(tm.period_jitter_us_p99)
            if frames is not None:
                frames_all.append(frames)
            print(
                f"{'on' if on else 'off':>7} {tm.compute_us_p50:8.1f}u {tm.compute_us_p99:8.1f}u "
                f"{tm.period_jitter_us_p50:7.1f}u {tm.period_jitter_us_p99:7.1f}u "
                f"{'yes' if tm.realtime_granted else 'no':>4}"
            )
    off, on = statistics.median(p99[False]), statistics.median(p99[True])
    print(
        f"\ncompute p99 (median of runs): off {off:.1f} us, on {on:.1f} us, on/off {on / off:.3f}"
    )
    joff, jon = statistics.median(jit[False]), statistics.median(jit[True])
    print(
        f"period jitter p99 (median): off {joff:.1f} us, on {jon:.1f} us, on/off {jon / joff:.3f}"
    )
    for frames in frames_all[-1:]:
        ft = frames["flip_time"]
        fresh = np.r_[False, np.diff(frames["sample_time"]) > 0]
        lat = 1e3 * (ft - frames["sample_time"])[fresh]
        print(
            f"frames: {ft.size}, interval median {1e3 * np.median(np.diff(ft)):.3f} ms, "
            f"sample-to-flip latency p50 {np.median(lat):.2f} ms, "
            f"p99 {np.percentile(lat, 99):.2f} ms"
        )


if __name__ == "__main__":
    main()
