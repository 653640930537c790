"""The display process: renders the shared scene at the screen's refresh and logs each frame.

Started by :class:`~hapticlab.devices.display.backend.WindowDisplayBackend` with
the ``spawn`` method, so it shares nothing with the control loop but the
scene block (:mod:`hapticlab.devices.display.shared`) and a queue back. Per
frame it copies the scene, draws it (and the operator's mirror), flips, and
logs the flip's time on the session clock::

    flip_time = t_state + (wall_flip - wall_state)

where ``t_state`` is the session-clock time of the newest write the frame
showed and ``wall_state`` the wall time of that write (both from the shared
block) and ``wall_flip`` the wall time right after the flip: the sample's
time plus the measured sample-to-flip latency. On a real-time clock this is
the session clock at the flip; on a simulated clock, whose time is not wall
time, it is the sample's time plus the latency a real screen would add.

A sound thread polls the beep counter every millisecond and plays the beep.
With SDL's ``disk`` audio driver the output stream is a file; at the end the
process finds each beep's first non-silent sample in it and reports the
onset's wall time, so the onset latency (play call to sound) is measured.
"""

from __future__ import annotations

import math
import os
import threading
import time
from pathlib import Path

import numpy as np

from hapticlab.devices.display import shared as S
from hapticlab.devices.display.options import Calibration, WindowOptions
from hapticlab.devices.display.scene import cursor_shown, draw

CHUNK_FRAMES = 120
"""Frames per message to the session (two seconds at 60 Hz)."""
SILENCE = 64
"""Absolute 16-bit sample value under which the audio stream counts as silent."""


class _Frames:
    def __init__(self) -> None:
        self.rows: list[tuple] = []

    def add(self, flip_time, sample_time, cursor, visible, mode, wall) -> None:
        self.rows.append((flip_time, sample_time, cursor[0], cursor[1], visible, mode, wall))

    def take(self) -> dict[str, np.ndarray] | None:
        if not self.rows:
            return None
        a = np.array(self.rows, dtype=np.float64)
        self.rows = []
        return {
            "flip_time": a[:, 0],
            "sample_time": a[:, 1],
            "cursor": a[:, 2:4].copy(),
            "cursor_visible": a[:, 4] > 0.5,
            "mode": a[:, 5].astype(np.int8),
            "flip_wall": a[:, 6],
        }


class _Sound:
    """The beep through pygame's mixer, on a thread that polls the scene's beep counter.

    With the ``disk`` driver the thread also notes, each time the stream file
    grows, its size and the wall time: the file grows in blocks (the C
    library's buffer), and at each growth the driver has just written that
    many bytes, so interpolating between these points gives the wall time at
    which any sample of the stream was produced.
    """

    def __init__(self, reader: S.SceneReader, options: WindowOptions, pygame) -> None:
        self.options = options
        self.reader = reader
        self.played: list[tuple[float, float, float]] = []
        """(t_request on the session clock, wall at the request, wall after play())."""
        self.disk = os.environ.get("SDL_AUDIODRIVER") == "disk"
        self.path = Path(os.environ.get("SDL_DISKAUDIOFILE", "sdlaudio.raw"))
        self.growth: list[tuple[int, float]] = [(0, time.perf_counter())]
        pygame.mixer.init(frequency=44100, size=-16, channels=1, buffer=options.audio_buffer)
        self.rate, _, self.channels = pygame.mixer.get_init()
        n = int(round(options.beep_s * self.rate))
        tone = np.sin(2 * np.pi * options.beep_hz * np.arange(n) / self.rate)
        ramp = min(n // 2, int(0.002 * self.rate))  # 2 ms ramps: no click
        if ramp:
            env = np.ones(n)
            env[:ramp] = np.linspace(0, 1, ramp)
            env[-ramp:] = np.linspace(1, 0, ramp)
            tone *= env
        pcm = (options.beep_volume * 32767 * tone).astype(np.int16)
        if self.channels > 1:
            pcm = np.repeat(pcm[:, None], self.channels, axis=1)
        self.sound = pygame.sndarray.make_sound(np.ascontiguousarray(pcm))
        self.driver = "disk" if self.disk else os.environ.get("SDL_AUDIODRIVER", "default")
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="hapticlab-sound", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        a = self.reader.a
        seen = a[S.BEEPS]
        size = 0
        while not self._stop.is_set():
            beeps = a[S.BEEPS]
            if beeps != seen:
                seen = beeps
                t_req, wall_req = float(a[S.BEEP_T]), float(a[S.BEEP_WALL])
                self.sound.play()
                self.played.append((t_req, wall_req, time.perf_counter()))
            if self.disk:
                try:
                    now_size = self.path.stat().st_size
                except OSError:
                    now_size = size
                if now_size != size:
                    size = now_size
                    self.growth.append((size, time.perf_counter()))
            time.sleep(0.001)

    def close(self, pygame) -> list[float]:
        """Stop, close the mixer; the onset walls found in a disk-driver stream (else [])."""
        time.sleep(self.options.beep_s + 0.2)  # let the last beep reach the stream
        self._stop.set()
        self._thread.join()
        return self._onsets()

    def _onsets(self) -> list[float]:
        if not self.disk or not self.path.is_file() or len(self.growth) < 3:
            return []
        pcm = np.fromfile(self.path, dtype=np.int16)[:: self.channels]
        loud = np.flatnonzero(np.abs(pcm.astype(np.int32)) > SILENCE)
        if loud.size == 0:
            return []
        gap = int(0.5 * self.options.beep_s * self.rate)
        starts = loud[np.r_[True, np.diff(loud) > gap]]
        sizes = np.array([g[0] for g in self.growth], dtype=float)
        walls = np.array([g[1] for g in self.growth])
        frame_bytes = 2.0 * self.channels
        # the byte that holds the onset was written when the file first grew past it
        at = (starts + 1) * frame_bytes
        return [float(w) for w in np.interp(at, sizes, walls, right=np.nan)]


def main(shm_name: str, options: dict, out, driver_env: dict) -> None:
    """The display process (the ``spawn`` target)."""
    os.environ.update(driver_env)
    os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
    reader = None
    parent = os.getppid()
    try:
        opts = WindowOptions(**options)
        reader = S.SceneReader(shm_name)
        import pygame

        _run(pygame, reader, opts, out)
    except Exception as exc:  # noqa: BLE001 - reported to the session
        out.put(("error", f"{type(exc).__name__}: {exc}"))
    finally:
        out.put(("done", None))
        if os.getppid() != parent:
            out.cancel_join_thread()  # nobody reads the queue any more: do not wait at exit
        if reader is not None:
            reader.close()


def _window(pygame, opts: WindowOptions):
    flags = pygame.FULLSCREEN if opts.fullscreen else 0
    dummy = os.environ.get("SDL_VIDEODRIVER") == "dummy"
    vsync = bool(opts.vsync and not dummy)
    if vsync:
        try:
            screen = pygame.display.set_mode(
                opts.size_px, flags | pygame.SCALED, display=opts.monitor, vsync=1
            )
            return screen, True
        except pygame.error:
            vsync = False  # no vsync on this driver: paced by the clock instead
    return pygame.display.set_mode(opts.size_px, flags, display=opts.monitor), False


def _run(pygame, reader: S.SceneReader, opts: WindowOptions, out) -> None:
    pygame.display.init()
    pygame.font.init()
    pygame.display.set_caption("hapticlab: participant")
    screen, vsync = _window(pygame, opts)
    cal = Calibration(opts, screen.get_size())
    font = pygame.font.Font(None, max(16, screen.get_height() // 24))
    mirror = mirror_cal = mirror_font = None
    if opts.operator_window:
        mirror = pygame.Window("hapticlab: operator", opts.operator_size_px)
        mirror_cal = Calibration(opts, opts.operator_size_px)
        mirror_font = pygame.font.Font(None, max(12, opts.operator_size_px[1] // 24))
    sound = _Sound(reader, opts, pygame) if opts.sound else None
    _no_priority_above(opts.niceness)
    shots = _Screenshots(opts)
    frames = _Frames()
    period = 1.0 / opts.refresh_hz
    out.put(
        (
            "ready",
            {
                "video_driver": pygame.display.get_driver(),
                "vsync": vsync,
                "size_px": list(screen.get_size()),
                "audio": "" if sound is None else f"{sound.rate} Hz x{sound.channels}",
                "pygame": pygame.version.ver,
                "sdl": ".".join(map(str, pygame.get_sdl_version())),
            },
        )
    )
    deadline = time.perf_counter()
    parent = os.getppid()
    while not reader.stopped():
        for _ in pygame.event.get():
            pass  # keep the window responsive; input (and closing it) goes nowhere
        if os.getppid() != parent:
            break  # the session died: do not outlive it
        if not vsync:  # paced by the clock: wait first, so the frame shows the newest state
            deadline += period
            now = time.perf_counter()
            if deadline < now - period:  # fell behind by more than a frame: start again
                deadline = now
            _sleep_until(deadline)
        state = reader.read()
        draw(screen, state, cal, opts, font)
        pygame.display.flip()
        wall = time.perf_counter()
        shown = cursor_shown(state)
        flip_time = state[S.T_STATE] + (wall - state[S.WALL_STATE])
        frames.add(flip_time, state[S.T_STATE], state[S.CURSOR], shown, state[S.MODE], wall)
        if mirror is not None:
            draw(mirror.get_surface(), state, mirror_cal, opts, mirror_font)
            mirror.flip()
        shots.frame(pygame, screen, state, shown)
        if len(frames.rows) >= CHUNK_FRAMES:
            out.put(("frames", frames.take()))
    chunk = frames.take()
    if chunk is not None:
        out.put(("frames", chunk))
    if sound is not None:
        played = list(sound.played)
        onsets = sound.close(pygame)
        out.put(("sound", {"played": played, "onsets": onsets, "driver": sound.driver}))
        pygame.mixer.quit()
    pygame.quit()


def _no_priority_above(niceness: int) -> None:
    """Every thread of this process at ``niceness`` (Linux).

    SDL raises its audio thread to the highest priority it may (niceness -20
    when it runs as root): on a machine whose other core is busy, that thread
    would push aside the session's own threads, and the control loop waits for
    them (they hold the interpreter). The display must not outrank the session.
    """
    try:
        tids = [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        return
    for tid in tids:
        try:
            os.setpriority(os.PRIO_PROCESS, tid, niceness)
        except OSError:
            pass


def _sleep_until(deadline: float) -> None:
    """Sleep (no spinning: the display yields the processor to the control loop)."""
    remaining = deadline - time.perf_counter()
    if remaining > 0.0:
        time.sleep(remaining)


class _Screenshots:
    """PNGs of the first frame after each change of scene (``screenshot_dir``)."""

    def __init__(self, opts: WindowOptions) -> None:
        self.dir = None if opts.screenshot_dir is None else Path(opts.screenshot_dir)
        self.left = opts.screenshot_max
        self.last: tuple | None = None
        if self.dir is not None:
            self.dir.mkdir(parents=True, exist_ok=True)

    def frame(self, pygame, surface, state: np.ndarray, shown: bool) -> None:
        if self.dir is None or self.left <= 0:
            return
        key = (state[S.MODE], shown, math.isnan(state[S.TARGET][0]))
        if key == self.last:
            return
        self.last = key
        n = self.dir / (
            f"frame-t{state[S.T_STATE]:08.3f}-{S.MODES.get(state[S.MODE], 'mode')}"
            f"-{'cursor' if shown else 'hidden'}.png"
        )
        pygame.image.save(surface, str(n))
        self.left -= 1
