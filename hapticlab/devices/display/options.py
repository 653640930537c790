"""Options of the window display (the rig file's ``options:``) and its calibration.

The calibration maps the apparatus frame (m) to screen pixels: a point
``x = (x1, x2)`` is drawn at::

    px = offset_px[0] + s1 * scale_px_per_m * x1
    py = offset_px[1] - s2 * scale_px_per_m * x2

with ``s1 = -1`` when ``mirror_x1`` (else 1) and likewise ``s2``: x2 points up
on the screen unless mirrored (screen rows grow downwards). ``offset_px``
defaults to the window's centre. Nothing here imports the graphics library.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from hapticlab.config.types import integer, real

Pixels = integer(ge=16, le=16384)
Colour = tuple[integer(ge=0, le=255), integer(ge=0, le=255), integer(ge=0, le=255)]


class WindowOptions(BaseModel):
    """The ``window`` display backend's options (``docs/devices-display.md``).

    Attributes
    ----------
    size_px : (int, int)
        Window size in pixels (in full screen: the mode asked for).
    scale_px_per_m : float
        Pixels per metre of the apparatus.
    offset_px : (float, float) or None
        Pixel of the apparatus origin; None: the window's centre.
    mirror_x1, mirror_x2 : bool
        Mirror an axis (a screen seen through a mirror, a rotated monitor).
    monitor : int
        Which monitor (SDL display index).
    fullscreen : bool
    refresh_hz : float
        The monitor's refresh rate; the frame pacing when there is no vsync.
    vsync : bool
        Wait for the monitor's vertical blank at each flip (no effect on the
        headless dummy driver, which is paced at ``refresh_hz``).
    operator_window : bool
        A second window with the same scene for the experimenter.
    operator_size_px : (int, int)
    sound : bool
        Play the beep (the ``beep_*`` fields) through the sound backend.
    beep_hz, beep_s, beep_volume : float
        The beep's pitch, length and volume (0..1).
    audio_buffer : int
        Samples per audio buffer (smaller: lower onset latency, more risk of dropouts).
    cursor_radius_m, target_radius_m : float
        Dot radii in the apparatus frame, m.
    niceness : int
        Niceness of every thread of the display process (0..19; SDL's audio
        thread included, which SDL would raise above the session's threads):
        higher yields the processor to the session on a busy machine, at the
        risk of late frames.
    screenshot_dir : str or None
        Save a PNG of the first frame after each change of scene (mode or cursor
        visibility), at most ``screenshot_max``; for documentation and checks.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    size_px: tuple[Pixels, Pixels] = (1280, 720)
    scale_px_per_m: real(gt=0.0, le=1e6) = 1500.0
    offset_px: tuple[real(ge=-1e5, le=1e5), real(ge=-1e5, le=1e5)] | None = None
    mirror_x1: bool = False
    mirror_x2: bool = False
    monitor: integer(ge=0, le=16) = 0
    fullscreen: bool = False
    refresh_hz: real(ge=20.0, le=500.0) = 60.0
    vsync: bool = True
    operator_window: bool = False
    operator_size_px: tuple[Pixels, Pixels] = (640, 360)
    sound: bool = True
    beep_hz: real(ge=50.0, le=10_000.0) = 1000.0
    beep_s: real(gt=0.0, le=2.0) = 0.1
    beep_volume: real(ge=0.0, le=1.0) = 0.5
    audio_buffer: integer(ge=32, le=8192) = 256
    cursor_radius_m: real(gt=0.0, le=0.1) = 0.004
    target_radius_m: real(gt=0.0, le=0.1) = 0.01
    background: Colour = (0, 0, 0)
    niceness: integer(ge=0, le=19) = 0
    screenshot_dir: str | None = Field(default=None, min_length=1)
    screenshot_max: integer(ge=1, le=1000) = 40


class Calibration:
    """Apparatus metres to screen pixels (the module docstring's equations).

    Parameters
    ----------
    options : WindowOptions
    size_px : (int, int), optional
        The drawing surface's size (default: ``options.size_px``).
    """

    def __init__(self, options: WindowOptions, size_px: tuple[int, int] | None = None) -> None:
        w, h = size_px if size_px is not None else options.size_px
        sx, sy = options.size_px
        # on another surface (the operator's mirror) the same picture, scaled
        self.zoom = min(w / sx, h / sy)
        off = options.offset_px if options.offset_px is not None else (sx / 2.0, sy / 2.0)
        self.offset = np.array([off[0] * self.zoom, off[1] * self.zoom], dtype=float)
        scale = options.scale_px_per_m * self.zoom
        self.gain = np.array(
            [
                scale * (-1.0 if options.mirror_x1 else 1.0),
                -scale * (-1.0 if options.mirror_x2 else 1.0),
            ]
        )
        self.size = (int(w), int(h))
        self.scale = scale

    def to_px(self, x: Any) -> tuple[int, int]:
        """The pixel of the apparatus point ``x`` (m)."""
        return (
            int(round(self.offset[0] + self.gain[0] * float(x[0]))),
            int(round(self.offset[1] + self.gain[1] * float(x[1]))),
        )

    def length_px(self, metres: float) -> int:
        return max(1, int(round(self.scale * metres)))

    def box_px(self, box: Any) -> tuple[int, int, int, int]:
        """``(left, top, width, height)`` of the box ``((x1_min, x1_max), (x2_min, x2_max))``."""
        a = self.to_px((box[0][0], box[1][0]))
        b = self.to_px((box[0][1], box[1][1]))
        left, right = sorted((a[0], b[0]))
        top, bottom = sorted((a[1], b[1]))
        return left, top, right - left, bottom - top


def check_workspace_on_screen(options: WindowOptions, workspace: Any) -> None:
    """ValueError when the rig's workspace box does not fit in the window.

    The participant must see the whole boundary: a calibration that puts part
    of it off screen is a wrong rig file, found when the file is loaded.
    """
    cal = Calibration(options)
    left, top, width, height = cal.box_px(workspace)
    w, h = cal.size
    if left < 0 or top < 0 or left + width > w or top + height > h:
        raise ValueError(
            f"the workspace box {list(map(list, workspace))} m is drawn at pixels "
            f"x {left}..{left + width}, y {top}..{top + height}, outside the "
            f"{w}x{h} window: lower scale_px_per_m or move offset_px"
        )
