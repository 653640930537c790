"""Draws the paper's scene (section 2.4.2) on a pygame surface.

The workspace's safety boundary as a box, the start (or the static task's
posture) and the goal as dots, the cursor (the handle) as a dot unless
hidden, the static task's instruction text, and the go cue as a colour
change of the goal with a bar that runs out over the movement's duration.
"""

from __future__ import annotations

import math

import numpy as np

from hapticlab.devices.display import shared as S
from hapticlab.devices.display.options import Calibration, WindowOptions

BOUNDARY = (90, 90, 90)
START = (70, 110, 220)
GOAL_READY = (200, 170, 40)
GOAL_GO = (40, 200, 70)
CURSOR = (240, 240, 240)
TEXT = (220, 220, 220)
INSTRUCTION = "Hold still and relax: let the handle move your arm"


def cursor_shown(state: np.ndarray) -> bool:
    """Whether a frame of ``state`` draws the cursor."""
    return bool(state[S.VISIBLE]) and not math.isnan(state[3])


def draw(surface, state: np.ndarray, cal: Calibration, options: WindowOptions, font) -> None:
    """Draw the scene of ``state`` (a :class:`~hapticlab.devices.display.shared.SceneReader`
    copy) onto ``surface`` with the calibration ``cal``."""
    import pygame

    surface.fill(options.background)
    box = state[S.BOX]
    if not np.isnan(box).any():
        rect = cal.box_px(((box[0], box[1]), (box[2], box[3])))
        pygame.draw.rect(surface, BOUNDARY, rect, width=max(1, cal.length_px(0.002)))
    mode = state[S.MODE]
    r_target = cal.length_px(options.target_radius_m)
    start = state[S.START]
    if not np.isnan(start).any():
        pygame.draw.circle(surface, START, cal.to_px(start), r_target)
    target = state[S.TARGET]
    if not np.isnan(target).any():
        colour = GOAL_GO if mode == S.REACH else GOAL_READY
        pygame.draw.circle(surface, colour, cal.to_px(target), r_target)
    if mode == S.REACH and state[S.GO_DURATION] > 0.0:
        now = state[S.T_STATE]  # the session time the frame shows
        left = 1.0 - (now - state[S.GO_TIME]) / state[S.GO_DURATION]
        if left > 0.0:
            w, h = cal.size
            bar = (int(0.1 * w), int(0.95 * h), int(0.8 * w * min(left, 1.0)), max(2, h // 100))
            pygame.draw.rect(surface, GOAL_GO, bar)
    if mode == S.HOLD and np.isnan(target).any():
        text = font.render(INSTRUCTION, True, TEXT)
        w, h = cal.size
        surface.blit(text, ((w - text.get_width()) // 2, int(0.015 * h)))
    if cursor_shown(state):
        pygame.draw.circle(
            surface, CURSOR, cal.to_px(state[S.CURSOR]), cal.length_px(options.cursor_radius_m)
        )
