"""Draw the participant's scene at four moments of a trial into docs/images/display-*.png.

The same drawing code as the display process (``hapticlab.devices.display.scene``),
with the calibration of ``devices/simulated-screen.yaml`` and the small protocol's
start and goal (shoulder at [0, -0.45] m). Headless:
``SDL_VIDEODRIVER=dummy python docs/images/make_display_images.py``.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import yaml

from hapticlab.clock import SimulatedClock
from hapticlab.devices.display import shared as S
from hapticlab.devices.display.options import Calibration, WindowOptions
from hapticlab.devices.display.scene import draw

ROOT = Path(__file__).resolve().parents[2]
OUT = Path(__file__).resolve().parent


def main() -> None:
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    import pygame

    pygame.display.init()
    pygame.font.init()
    rig = yaml.safe_load((ROOT / "devices" / "simulated-screen.yaml").read_text())
    opts = WindowOptions(**rig["devices"]["screen"]["options"])
    surface = pygame.Surface(opts.size_px)
    cal = Calibration(opts)
    font = pygame.font.Font(None, max(16, opts.size_px[1] // 24))
    clock = SimulatedClock()
    w = S.SceneWriter(clock)
    shoulder = np.array([0.0, -0.45])
    start, goal = shoulder + [0.0, 0.30], shoulder + [0.0, 0.55]
    posture = shoulder + [0.0, 0.45]
    try:
        w.boundary(rig["apparatus"]["workspace"])

        def shot(name: str) -> None:
            draw(surface, w.a.copy(), cal, opts, font)
            pygame.image.save(surface, str(OUT / f"display-{name}.png"))

        w.scene(S.HOLD, start)
        w.scene(S.READY, start, goal)
        w.cursor(start + [0.001, -0.002])
        shot("start")
        w.scene(S.REACH, start, goal, 0.6)
        clock.sleep(0.25)
        w.cursor(start + [0.004, 0.09])
        shot("reach")
        clock.sleep(0.05)
        w.cursor(start + [0.012, 0.11])
        w.visible(False)
        shot("perturbation")
        w.scene(S.HOLD, posture)
        w.cursor(posture + [0.0005, 0.0003])
        shot("static")
    finally:
        w.close()
        pygame.quit()


if __name__ == "__main__":
    main()
