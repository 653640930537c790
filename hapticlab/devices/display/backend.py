"""The ``window`` display backend: the scene in a process of its own (pygame-ce, SDL2).

The control loop only writes the scene block (:class:`SceneWriter`); a
``spawn`` process renders it at the refresh and sends the frame log back on
a queue, which this side reads between loop runs (:meth:`take_frames`), so
that neither side ever waits on the other. pygame-ce is imported only in the display
process; without it, :meth:`configure` fails naming the ``display`` extra.
"""

from __future__ import annotations

import contextlib
import importlib.util
import multiprocessing
import os
import queue
import sys
import threading
from collections.abc import Iterator
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict

from hapticlab.devices.display import process
from hapticlab.devices.display.options import WindowOptions, check_workspace_on_screen
from hapticlab.devices.display.shared import BLANK, HOLD, REACH, READY, SceneWriter

START_TIMEOUT_S = 30.0
STOP_TIMEOUT_S = 10.0
MISSING = (
    "the window display needs pygame-ce, which is not installed: "
    "pip install 'hapticlab[display]' (or use backend: none)"
)


@contextlib.contextmanager
def _main_not_imported() -> Iterator[None]:
    """Start a ``spawn`` child without it importing the parent's main script.

    The display process needs nothing of the script that started the session;
    importing it again (what ``spawn`` does by default) would run an unguarded
    script a second time.
    """
    main = sys.modules.get("__main__")
    saved = {k: getattr(main, k) for k in ("__file__", "__spec__") if hasattr(main, k)}
    try:
        for k in saved:
            setattr(main, k, None) if k == "__spec__" else delattr(main, k)
        yield
    finally:
        for k, v in saved.items():
            setattr(main, k, v)


def _empty_frames() -> dict[str, np.ndarray]:
    return {
        "flip_time": np.zeros(0),
        "sample_time": np.zeros(0),
        "cursor": np.zeros((0, 2)),
        "cursor_visible": np.zeros(0, dtype=bool),
        "mode": np.zeros(0, dtype=np.int8),
        "flip_wall": np.zeros(0),
    }


class WindowDisplayBackend:
    """Backend ``window``: the participant's screen (and the operator's mirror).

    Parameters
    ----------
    options : WindowOptions
    context : BackendContext
        Its clock stamps every write of the scene.
    """

    Options = WindowOptions

    def __init__(self, options: WindowOptions, context) -> None:
        self.options = options
        self.clock = context.clock
        self.writer: SceneWriter | None = None
        self._process = None
        self._queue = None
        self._chunks: list[dict[str, np.ndarray]] = []
        self._sound: dict[str, Any] | None = None
        self._error: str | None = None
        self._done = threading.Event()
        self.info: dict[str, Any] = {}

    @classmethod
    def check_in_rig(cls, options: WindowOptions, rate_hz: float, sections: dict) -> None:
        """The rig's workspace box must be on the screen with this calibration."""
        apparatus = sections.get("apparatus")
        if apparatus is not None:
            check_workspace_on_screen(options, apparatus.workspace)

    # ------------------------------------------------------------------ lifecycle
    def configure(self) -> dict[str, str]:
        if importlib.util.find_spec("pygame") is None:
            raise RuntimeError(MISSING)
        return {"backend": "window", "library": "pygame-ce"}

    def activate(self) -> None:
        self.writer = SceneWriter(self.clock)
        ctx = multiprocessing.get_context("spawn")
        self._queue = ctx.Queue()
        self._done.clear()
        env = {k: v for k, v in os.environ.items() if k.startswith("SDL_")}
        self._process = ctx.Process(
            target=process.main,
            args=(self.writer.name, self.options.model_dump(), self._queue, env),
            name="hapticlab-display",
            daemon=True,
        )
        with _main_not_imported():
            self._process.start()
        try:
            kind, payload = self._queue.get(timeout=START_TIMEOUT_S)
        except queue.Empty:
            self._kill()
            self.writer.close()
            self.writer = None
            raise RuntimeError(
                f"the display process did not start in {START_TIMEOUT_S} s"
            ) from None
        if kind != "ready":
            self._kill()
            self.writer.close()
            self.writer = None
            raise RuntimeError(f"the display process failed: {payload}")
        self.info = dict(payload)

    def _drain(self, until_done: bool = False) -> None:
        """Take the display process's messages off the queue (on the caller's thread).

        The queue is read only between loop runs and at the end, never while
        the loop runs: no thread of this process competes with the loop for
        the interpreter. The display process never waits for it (its queue
        buffers in its own memory).
        """
        q = self._queue
        if q is None:
            return
        while True:
            try:
                if until_done:
                    kind, payload = q.get(timeout=STOP_TIMEOUT_S)
                else:
                    kind, payload = q.get_nowait()
            except queue.Empty:
                if until_done:
                    self._error = self._error or "the display process did not finish"
                return
            except (EOFError, OSError):
                return
            if kind == "frames":
                self._chunks.append(payload)
            elif kind == "sound":
                self._sound = payload
            elif kind == "error":
                self._error = payload
            elif kind == "done":
                self._done.set()
                return

    def deactivate(self) -> None:
        self.finish()

    def finish(self) -> None:
        """Stop the display process and collect the rest of its log (idempotent)."""
        if self._process is None:
            return
        if self.writer is not None:
            self.writer.stop()
        if not self._done.is_set():
            self._drain(until_done=True)
        self._process.join(STOP_TIMEOUT_S)
        if self._process.is_alive():
            self._kill()
        self._process = None
        if self._queue is not None:
            self._queue.close()
            self._queue = None
        if self.writer is not None:
            self.writer.close()
            self.writer = None

    def _kill(self) -> None:
        if self._process is not None and self._process.is_alive():
            self._process.kill()
            self._process.join(STOP_TIMEOUT_S)

    def cleanup(self) -> None:
        self.finish()

    def reset_fault(self) -> None:
        self.finish()
        self._error = None

    # ------------------------------------------------------------------ the loop's calls
    def boundary(self, box) -> None:
        if self.writer is not None:
            self.writer.boundary(box)

    def target(self, position) -> None:
        w = self.writer
        if w is not None:
            start = w.a[7:9].copy()
            w.scene(READY, None if np.isnan(start).any() else start, position)

    def go(self, target, duration: float) -> None:
        w = self.writer
        if w is not None:
            start = w.a[7:9].copy()
            w.scene(REACH, None if np.isnan(start).any() else start, target, duration)

    def hold_still(self, posture) -> None:
        if self.writer is not None:
            self.writer.scene(HOLD, posture)

    def release(self) -> None:
        if self.writer is not None:
            self.writer.scene(BLANK)

    def cursor(self, position) -> None:
        if self.writer is not None:
            self.writer.cursor(position)

    def cursor_visible(self, visible: bool) -> None:
        if self.writer is not None:
            self.writer.visible(visible)

    def beep(self) -> None:
        if self.writer is not None:
            self.writer.beep()

    # ------------------------------------------------------------------ the log
    def take_frames(self) -> dict[str, np.ndarray]:
        """The frames logged since the last call, concatenated."""
        self._drain()
        if self._process is not None and not self._process.is_alive() and not self._done.is_set():
            self._error = self._error or "the display process ended unexpectedly"
        chunks, self._chunks = self._chunks, []
        if not chunks:
            return _empty_frames()
        return {k: np.concatenate([c[k] for c in chunks]) for k in chunks[0]}

    def take_sound(self) -> dict[str, Any] | None:
        """The beeps played (and their measured onsets) once the process has finished."""
        sound, self._sound = self._sound, None
        return sound

    @property
    def error(self) -> str | None:
        return self._error


class NoDisplayBackend:
    """Backend ``none``: shows nothing, logs no frames (the default)."""

    class Options(BaseModel):
        """No options."""

        model_config = ConfigDict(extra="forbid", frozen=True)

    def __init__(self, options, context) -> None:
        self.options = options

    def configure(self) -> dict[str, str]:
        return {"backend": "none"}

    def activate(self) -> None:
        pass

    def deactivate(self) -> None:
        pass

    def cleanup(self) -> None:
        pass

    def reset_fault(self) -> None:
        pass

    def finish(self) -> None:
        pass

    def boundary(self, box) -> None:
        pass

    def target(self, position) -> None:
        pass

    def go(self, target, duration: float) -> None:
        pass

    def hold_still(self, posture) -> None:
        pass

    def release(self) -> None:
        pass

    def cursor(self, position) -> None:
        pass

    def cursor_visible(self, visible: bool) -> None:
        pass

    def beep(self) -> None:
        pass

    def take_frames(self) -> dict[str, np.ndarray]:
        return _empty_frames()

    def take_sound(self) -> dict[str, Any] | None:
        return None

    error = None
