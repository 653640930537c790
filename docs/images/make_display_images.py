"""Screenshots of the participant's scene taken during a run: docs/images/display-*.png.

Runs ``hapticlab run protocols/small.yaml`` headless on ``devices/simulated-screen.yaml``
with the display's ``screenshot_dir`` set (the display process saves the first
frame after each change of scene, named by the scene state it showed:
``frame-t<session time>-<mode>-<cursor|hidden>.png``), then copies four of
them:

- ``start``: the first frame of a dynamic trial's ready phase (start, goal, cursor);
- ``reach``: the cursor shown again in a reach after a perturbation (goal green,
  the bar partly run out), or the first frame of a reach when none was perturbed;
- ``perturbation``: the first reach frame with the cursor hidden;
- ``static``: the first frame of the static task's posture (posture, instruction).

Headless: ``SDL_VIDEODRIVER=dummy SDL_AUDIODRIVER=dummy python docs/images/make_display_images.py``
(the run takes about a minute on the real-time clock).
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[2]
OUT = Path(__file__).resolve().parent
NAME = re.compile(r"frame-t(?P<t>[0-9.]+)-(?P<mode>[a-z]+)-(?P<cursor>cursor|hidden)\.png")


def run_session(tmp: Path) -> list[tuple[float, str, bool, Path]]:
    """Run the small protocol with screenshots; the frames as (t, mode, cursor shown, path)."""
    spec = yaml.safe_load((ROOT / "devices" / "simulated-screen.yaml").read_text())
    options = spec["devices"]["screen"]["options"]
    options.update(screenshot_dir=str(tmp / "png"), screenshot_max=400, sound=False)
    rig = tmp / "rig.yaml"
    rig.write_text(yaml.safe_dump(spec, sort_keys=False))
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    env.setdefault("SDL_VIDEODRIVER", "dummy")
    env.setdefault("SDL_AUDIODRIVER", "dummy")
    cmd = [sys.executable, "-m", "hapticlab.cli", "run", str(ROOT / "protocols" / "small.yaml")]
    cmd += ["--rig", str(rig), "--participant", "S", "--yes", "--file", str(tmp / "s.h5")]
    proc = subprocess.run(cmd, cwd=tmp, env=env, capture_output=True, text=True)
    print(proc.stdout.strip().splitlines()[-3] if proc.stdout.strip() else proc.stderr)
    frames = []
    for p in (tmp / "png").glob("*.png"):
        m = NAME.fullmatch(p.name)
        if m:
            frames.append((float(m["t"]), m["mode"], m["cursor"] == "cursor", p))
    return sorted(frames)


def pick(frames: list[tuple[float, str, bool, Path]]) -> dict[str, Path]:
    """The four frames of the docs, chosen by the scene state they showed."""
    ready = [f for f in frames if f[1] == "ready" and f[2]]
    hidden = [f for f in frames if f[1] == "reach" and not f[2]]
    reach = [f for f in frames if f[1] == "reach" and f[2]]
    static = [f for f in frames if f[1] == "hold" and ready and f[0] < ready[0][0]]
    if not (ready and hidden and reach and static):
        raise SystemExit(f"the run did not show every scene: {[f[3].name for f in frames]}")
    after = [f for f in reach if f[0] > hidden[0][0]]
    return {
        "start": ready[0][3],
        "reach": (after or reach)[0][3],
        "perturbation": hidden[0][3],
        "static": static[0][3],
    }


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        chosen = pick(run_session(Path(tmp)))
        for name, path in chosen.items():
            shutil.copyfile(path, OUT / f"display-{name}.png")
            print(f"display-{name}.png <- {path.name}")


if __name__ == "__main__":
    main()
