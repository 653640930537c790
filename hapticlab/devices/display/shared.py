"""The scene state the control loop shares with the display process.

One small float64 array on :class:`multiprocessing.shared_memory.SharedMemory`.
The loop side (:class:`SceneWriter`) changes it with a few assignments and
never waits; the display process (:class:`SceneReader`) copies it once per
frame. A sequence counter makes the copy consistent without a lock (a
seqlock): the writer makes it odd before it changes anything and even after,
and the reader retries a copy during which the counter was odd or changed.

Every write also stores the session-clock time it describes and the wall time
(:func:`time.perf_counter`, one system-wide monotonic clock for all processes)
at which it was made, so the display process can say how long after the
sample its frame reached the screen.
"""

from __future__ import annotations

import time
from multiprocessing import shared_memory

import numpy as np

# slots of the array
SEQ = 0
T_STATE = 1
"""Session-clock time of the newest write, s."""
WALL_STATE = 2
"""perf_counter() at the newest write, s."""
CURSOR = slice(3, 5)
VISIBLE = 5
MODE = 6
START = slice(7, 9)
TARGET = slice(9, 11)
GO_DURATION = 11
GO_TIME = 12
"""Session-clock time of the go cue, s (NaN before it)."""
BEEPS = 13
"""Number of beeps asked for so far."""
BEEP_T = 14
BEEP_WALL = 15
BOX = slice(16, 20)
STOP = 20
SIZE = 24

# scene modes
BLANK = 0.0
"""Nothing but the boundary (between trials)."""
HOLD = 1.0
"""Keep the hand at the start or the posture (static task: the instruction text)."""
READY = 2.0
"""At the start with the goal shown, waiting for the go cue."""
REACH = 3.0
"""After the go cue: reach to the goal."""
MODES = {BLANK: "blank", HOLD: "hold", READY: "ready", REACH: "reach"}


class SceneWriter:
    """The loop's side: creates the shared block and writes the scene into it.

    Parameters
    ----------
    clock : object
        The session clock (``now()``, s): each write is stamped with it.
    """

    def __init__(self, clock) -> None:
        self.clock = clock
        self.shm = shared_memory.SharedMemory(create=True, size=SIZE * 8)
        self.a = np.ndarray((SIZE,), dtype=np.float64, buffer=self.shm.buf)
        self.a[:] = 0.0
        self.a[CURSOR] = np.nan
        self.a[START] = np.nan
        self.a[TARGET] = np.nan
        self.a[BOX] = np.nan
        self.a[GO_TIME] = np.nan
        self.a[VISIBLE] = 1.0
        self.a[T_STATE] = clock.now()  # frames before the first cue show this empty scene
        self.a[WALL_STATE] = time.perf_counter()

    @property
    def name(self) -> str:
        """The shared block's name (for the display process)."""
        return self.shm.name

    def _begin(self) -> np.ndarray:
        a = self.a
        a[SEQ] += 1.0
        return a

    def _end(self, a: np.ndarray) -> None:
        a[T_STATE] = self.clock.now()
        a[WALL_STATE] = time.perf_counter()
        a[SEQ] += 1.0

    def cursor(self, position) -> None:
        """The handle's position, m (apparatus frame)."""
        a = self._begin()
        a[3] = position[0]
        a[4] = position[1]
        self._end(a)

    def visible(self, visible: bool) -> None:
        a = self._begin()
        a[VISIBLE] = 1.0 if visible else 0.0
        self._end(a)

    def scene(self, mode: float, start=None, target=None, go_duration: float = 0.0) -> None:
        """Change the scene: its mode and the dots it shows (None: hidden)."""
        a = self._begin()
        a[MODE] = mode
        a[START] = np.nan if start is None else start
        a[TARGET] = np.nan if target is None else target
        a[GO_DURATION] = go_duration
        a[GO_TIME] = self.clock.now() if mode == REACH else np.nan
        if mode != REACH:
            a[VISIBLE] = 1.0  # every trial starts with the cursor shown
        self._end(a)

    def boundary(self, box) -> None:
        """The workspace box ``((x1_min, x1_max), (x2_min, x2_max))``, m."""
        a = self._begin()
        a[BOX] = (box[0][0], box[0][1], box[1][0], box[1][1])
        self._end(a)

    def beep(self) -> None:
        a = self._begin()
        a[BEEP_T] = self.clock.now()
        a[BEEP_WALL] = time.perf_counter()
        a[BEEPS] += 1.0
        self._end(a)

    def stop(self) -> None:
        """Ask the display process to finish."""
        self.a[STOP] = 1.0

    def close(self) -> None:
        """Release the shared block (after the display process has ended)."""
        self.a = np.zeros(SIZE)
        self.shm.close()
        try:
            self.shm.unlink()
        except FileNotFoundError:
            pass


class SceneReader:
    """The display process's side: consistent copies of the shared block."""

    def __init__(self, name: str) -> None:
        self.shm = shared_memory.SharedMemory(name=name)
        self.a = np.ndarray((SIZE,), dtype=np.float64, buffer=self.shm.buf)
        self._copy = np.zeros(SIZE)

    def read(self) -> np.ndarray:
        """A copy written by no half-finished write (retries while one is under way)."""
        a, out = self.a, self._copy
        for _ in range(10_000):
            seq = a[SEQ]
            if seq % 2.0 == 0.0:
                out[:] = a
                if a[SEQ] == seq:
                    return out
            time.sleep(0)
        out[:] = a  # a writer that died mid-write: show what is there
        return out

    def stopped(self) -> bool:
        return bool(self.a[STOP])

    def close(self) -> None:
        self.a = np.zeros(SIZE)
        self.shm.close()
