"""Benchmark: a headless session with the participant's screen, and its frame log.

Runs ``hapticlab run protocols/small.yaml --rig devices/simulated-screen.yaml
--participant S --yes`` with SDL's dummy video driver and disk audio driver
(the audio stream is written to a file, in which the beep's onset is found),
``--runs`` times, and prints for each run: the trials completed and the trips,
the loop's late cycles, and from the session file's ``/display`` the frame
interval against the refresh, the sample-to-flip latency, whether the cursor
was hidden on every frame that showed a time inside a perturbation, and each
beep's request, play call and onset against its scheduled time.

Usage:  python benchmarks/display_session.py [--runs 1] [--busy]

``--busy`` starts a busy process (``while 1: pass``) beside the session.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

import h5py
import hdf5plugin  # noqa: F401 - the session file's compression filter
import numpy as np
import yaml

from hapticlab.session.info import perturbation_intervals

ROOT = Path(__file__).resolve().parents[1]
RIG = ROOT / "devices" / "simulated-screen.yaml"
T_STATIC = 0.4
"""The small protocol's static perturbation, s."""


def report(path: Path, stdout: str) -> None:
    done = re.search(r"(\d+) trials completed", stdout)
    print(
        f"  trials completed: {done.group(1) if done else '?'} of 8, trips: "
        f"{stdout.count('SAFETY TRIP')}"
    )
    with h5py.File(path, "r") as f:
        lt = f["raw/segment_00/loop_timing"]
        gaps = np.concatenate([np.diff(lt[n]["cycle_starts"][()]) for n in lt])
        print(
            f"  loop: {gaps.size + len(lt)} cycles, late > 2 ms: {(gaps > 0.002).sum()}, "
            f"> 10 ms: {(gaps > 0.010).sum()}, longest {1e3 * gaps.max():.1f} ms"
        )
        d = f["display"]
        refresh = float(
            yaml.safe_load(RIG.read_text())["devices"]["screen"]["options"]["refresh_hz"]
        )
        ft, st, vis = d["flip_time"][()], d["sample_time"][()], d["cursor_visible"][()]
        di = np.diff(ft) * 1e3
        print(
            f"  frames {ft.size}: interval median {np.median(di):.3f} ms (refresh "
            f"{1e3 / refresh:.3f} ms: {100 * (np.median(di) * refresh / 1e3 - 1):+.2f} %), "
            f"p5 {np.percentile(di, 5):.2f}, p95 {np.percentile(di, 95):.2f} ms"
        )
        fresh = np.r_[False, np.diff(st) > 0]
        lat = 1e3 * (ft - st)[fresh]
        print(
            f"  sample-to-flip latency: p50 {np.median(lat):.2f}, p95 "
            f"{np.percentile(lat, 95):.2f}, p99 {np.percentile(lat, 99):.2f} ms"
        )
        pert = perturbation_intervals(f, T_STATIC)
        inside = np.zeros(ft.size, dtype=bool)
        for a, b in pert:
            inside |= (st >= a) & (st <= b)
        print(
            f"  perturbations {len(pert)}: {inside.sum()} frames showed a time inside one, "
            f"cursor shown on {int(vis[inside].sum())} of them"
        )
        ev = f["events/segment_00"]
        trig, detail = ev["trigger"].asstr()[()], ev["detail"].asstr()[()]
        times = ev["t"][()]
        asked = [(t, dd) for t, tr, dd in zip(times, trig, detail, strict=True) if tr == "beep"]
        played = [dd for tr, dd in zip(trig, detail, strict=True) if tr == "beep_played"]
        for (t_req, dd), p in zip(asked, played, strict=False):
            scheduled = float(dd.split()[1])
            onset = re.search(r"onset ([0-9.]+) s", p)
            call = re.search(r"play call \+([0-9.]+) ms", p)
            line = f"  beep: request {1e3 * (t_req - scheduled):+.2f} ms after the scheduled time"
            if call:
                line += f", play call +{call.group(1)} ms after the request"
            if onset:
                line += f", onset {1e3 * (float(onset.group(1)) - scheduled):+.2f} ms after it"
            print(line)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=1)
    p.add_argument("--busy", action="store_true", help="a busy process beside the session")
    a = p.parse_args()
    busy = subprocess.Popen([sys.executable, "-c", "while 1: pass"]) if a.busy else None
    try:
        for i in range(a.runs):
            with tempfile.TemporaryDirectory() as tmp:
                env = {
                    **os.environ,
                    "PYTHONPATH": str(ROOT),
                    "SDL_VIDEODRIVER": "dummy",
                    "SDL_AUDIODRIVER": "disk",
                    "SDL_DISKAUDIOFILE": str(Path(tmp) / "audio.raw"),
                }
                path = Path(tmp) / "s.h5"
                cmd = [
                    sys.executable,
                    "-m",
                    "hapticlab.cli",
                    "run",
                    str(ROOT / "protocols" / "small.yaml"),
                    "--rig",
                    str(RIG),
                    "--participant",
                    "S",
                    "--yes",
                    "--file",
                    str(path),
                ]
                proc = subprocess.run(cmd, cwd=tmp, env=env, capture_output=True, text=True)
                with open("/proc/loadavg") as fh:
                    load = fh.read().split()[0]
                print(f"run {i + 1}{' (busy process beside it)' if busy else ''}, load {load}:")
                report(path, proc.stdout)
    finally:
        if busy is not None:
            busy.kill()


if __name__ == "__main__":
    main()
