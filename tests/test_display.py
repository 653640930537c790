"""The participant's screen and sound: the ``display`` device kind (issue 19).

Headless: SDL's dummy video driver and disk audio driver (the audio stream is
written to a file, in which the beep's onset is found).
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
import yaml

from hapticlab.apparatus.manipulandum import Mode
from hapticlab.clock import RealTimeClock
from hapticlab.config import ConfigError
from hapticlab.devices.display import shared as S
from hapticlab.devices.display.backend import MISSING, WindowDisplayBackend
from hapticlab.devices.display.options import Calibration, WindowOptions
from hapticlab.devices.lifecycle import DeviceFault
from hapticlab.devices.registry import BackendContext, known_backends
from hapticlab.devices.screen import ParticipantScreen
from hapticlab.rig import Rig
from hapticlab.session.info import perturbation_intervals
from hapticlab.session.reader import read_session
from hapticlab.session.recover import recover_session

ROOT = Path(__file__).resolve().parents[1]
SCREEN_RIG = ROOT / "devices" / "simulated-screen.yaml"
REFRESH_HZ = 60.0


def headless_env(tmp_path: Path) -> dict[str, str]:
    return {
        "SDL_VIDEODRIVER": "dummy",
        "SDL_AUDIODRIVER": "disk",
        "SDL_DISKAUDIOFILE": str(tmp_path / "audio.raw"),
    }


def rig_text(**screen_options) -> str:
    spec = yaml.safe_load(SCREEN_RIG.read_text())
    spec["devices"]["screen"]["options"].update(screen_options)
    return yaml.safe_dump(spec, sort_keys=False)


# ---------------------------------------------------------------------------- calibration
def test_calibration_maps_metres_to_pixels_with_x2_up_and_mirrors():
    cal = Calibration(WindowOptions(size_px=(1000, 800), scale_px_per_m=1000.0))
    assert cal.to_px((0.0, 0.0)) == (500, 400)
    assert cal.to_px((0.1, 0.0)) == (600, 400)
    assert cal.to_px((0.0, 0.1)) == (500, 300)  # x2 points up the screen
    m = Calibration(
        WindowOptions(size_px=(1000, 800), scale_px_per_m=1000.0, mirror_x1=True, mirror_x2=True)
    )
    assert m.to_px((0.1, 0.1)) == (400, 500)
    off = Calibration(WindowOptions(size_px=(1000, 800), scale_px_per_m=500.0, offset_px=(10, 20)))
    assert off.to_px((0.2, -0.2)) == (110, 120)
    # the operator's mirror: the same picture on a smaller surface
    half = Calibration(WindowOptions(size_px=(1000, 800), scale_px_per_m=1000.0), (500, 400))
    assert half.to_px((0.1, 0.1)) == (300, 150)
    assert cal.box_px(((-0.1, 0.1), (-0.2, 0.2))) == (400, 200, 200, 400)


# ---------------------------------------------------------------------------- rig files
def test_display_is_a_device_kind_with_registered_backends(tmp_path):
    assert {"none", "window"} <= set(known_backends("display"))
    rig = Rig.load(SCREEN_RIG)
    try:
        assert isinstance(rig.display, ParticipantScreen)
        assert rig.display.kind == "display"
    finally:
        rig.shutdown()
    default = Rig.load(ROOT / "devices" / "simulated.yaml")
    try:
        assert default.display is None  # no display entry: nothing is shown
    finally:
        default.shutdown()


@pytest.mark.parametrize(
    ("options", "field", "message"),
    [
        ({"scale_px_per_m": -1.0}, "scale_px_per_m", "greater than 0"),
        ({"refresh_hz": "fast"}, "refresh_hz", "must be a number"),
        ({"mirror_x1": "yes please"}, "mirror_x1", "bool"),
        ({"frobnicate": 1}, "frobnicate", "unknown"),
        ({"scale_px_per_m": 3000.0}, "options", "outside the 1280x720 window"),
    ],
)
def test_bad_display_options_are_errors_with_file_line_and_field(tmp_path, options, field, message):
    path = tmp_path / "rig.yaml"
    path.write_text(rig_text(**options))
    with pytest.raises(ConfigError) as info:
        Rig.load(path)
    text = str(info.value)
    assert text.startswith(f"{path}:")
    assert field in text and message in text


def test_an_unknown_display_backend_lists_the_known_ones(tmp_path):
    spec = yaml.safe_load(SCREEN_RIG.read_text())
    spec["devices"]["screen"]["backend"] = "psychopy"
    path = tmp_path / "rig.yaml"
    path.write_text(yaml.safe_dump(spec))
    with pytest.raises(ConfigError, match=r"unknown display backend 'psychopy'.*none.*window"):
        Rig.load(path)


def test_a_rig_has_at_most_one_display(tmp_path):
    spec = yaml.safe_load(SCREEN_RIG.read_text())
    spec["devices"]["screen2"] = {"kind": "display", "backend": "none"}
    path = tmp_path / "rig.yaml"
    path.write_text(yaml.safe_dump(spec))
    with pytest.raises(ConfigError, match="at most one display"):
        Rig.load(path)


def test_without_pygame_the_window_backend_names_the_extra(monkeypatch):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda name, *a: None if name == "pygame" else real(name, *a)
    )
    screen = ParticipantScreen(
        "screen", WindowDisplayBackend(WindowOptions(), BackendContext(RealTimeClock())), "window"
    )
    with pytest.raises(DeviceFault, match=r"hapticlab\[display\]"):
        screen.bring_up()
    assert "pip install" in MISSING


# ---------------------------------------------------------------------------- shared scene
def test_the_scene_block_is_written_without_waiting_and_read_consistently():
    clock = RealTimeClock()
    w = S.SceneWriter(clock)
    r = S.SceneReader(w.name)
    try:
        w.boundary(((-0.2, 0.2), (-0.1, 0.1)))
        w.scene(S.READY, (0.0, -0.1), (0.0, 0.1))
        w.cursor((0.01, -0.09))
        w.visible(False)
        a = r.read()
        assert a[S.SEQ] % 2 == 0 and a[S.SEQ] == 8  # four writes, two steps each
        assert tuple(a[S.CURSOR]) == (0.01, -0.09) and a[S.VISIBLE] == 0.0
        assert tuple(a[S.TARGET]) == (0.0, 0.1) and a[S.MODE] == S.READY
        assert tuple(a[S.BOX]) == (-0.2, 0.2, -0.1, 0.1)
        assert abs(a[S.WALL_STATE] - time.perf_counter()) < 1.0
        w.a[S.SEQ] += 1  # a write under way: the reader does not return a torn copy ...
        before = time.perf_counter()
        r.read()
        assert time.perf_counter() - before > 0.0  # ... it retried (and gave up in the end)
        w.a[S.SEQ] += 1
        w.scene(S.BLANK)
        assert r.read()[S.VISIBLE] == 1.0  # a new scene shows the cursor again
    finally:
        r.close()
        w.close()


# ---------------------------------------------------------------------------- the window
@pytest.fixture
def headless(tmp_path, monkeypatch):
    pytest.importorskip("pygame")
    for key, value in headless_env(tmp_path).items():
        monkeypatch.setenv(key, value)
    return tmp_path


def test_the_window_logs_frames_at_the_refresh_and_measures_the_beep(headless):
    clock = RealTimeClock()
    options = WindowOptions(operator_window=True, screenshot_dir=str(headless / "png"))
    screen = ParticipantScreen(
        "screen", WindowDisplayBackend(options, BackendContext(clock)), "window"
    )
    try:
        screen.bring_up()
        assert screen.info["video_driver"] == "dummy"
        screen.boundary(((-0.2, 0.2), (-0.2, 0.2)))
        screen.hold_still(np.array([0.0, -0.1]))
        screen.target(np.array([0.0, 0.1]))
        hidden = []
        start = clock.now()
        for k in range(300):
            screen.cursor(np.array([0.0, -0.1 + 0.1 * (clock.now() - start)]))
            if k == 50:
                screen.go(np.array([0.0, 0.1]), 1.0)
            if k == 100:  # not at a change of scene, whose screenshot takes the process a while
                screen.beep()
            if k == 150:
                hidden.append(clock.now())
                screen.cursor_visible(False)
            if k == 250:
                hidden.append(clock.now())
                screen.cursor_visible(True)
            time.sleep(0.005)
        sound = screen.finish()
        frames = screen.take_frames()
    finally:
        screen.shutdown()
    ft, st, vis = frames["flip_time"], frames["sample_time"], frames["cursor_visible"]
    assert ft.size > 30
    interval = np.median(np.diff(ft))
    assert abs(interval * REFRESH_HZ - 1.0) < 0.05
    inside = (st >= hidden[0]) & (st < hidden[1])
    outside = ~inside & (st > start)
    assert inside.sum() > 5 and not vis[inside].any()
    assert vis[outside].all(), (st[outside & ~vis] - start, np.array(hidden) - start)
    latency = (ft - st)[st > start]
    assert (latency > 0).all() and np.median(latency) < 2.0 / REFRESH_HZ
    # the beep: played once; its onset found in the disk driver's stream
    assert len(sound["played"]) == 1 and len(sound["onsets"]) == 1
    _, wall_request, wall_play = sound["played"][0]
    onset_latency = sound["onsets"][0] - wall_play
    assert 0.0 <= wall_play - wall_request < 0.1
    assert -0.05 < onset_latency < 0.25  # the stream position is known at its 8 KB flushes
    shots = sorted(p.name for p in (headless / "png").glob("*.png"))
    assert any("ready-cursor" in s for s in shots) and any("reach-hidden" in s for s in shots)


# ---------------------------------------------------------------------------- a session
@pytest.fixture(scope="module")
def screen_session(tmp_path_factory):
    pytest.importorskip("pygame")
    tmp = tmp_path_factory.mktemp("screen")
    env = {**os.environ, **headless_env(tmp), "PYTHONPATH": str(ROOT)}
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "hapticlab.cli",
            "run",
            str(ROOT / "protocols" / "small.yaml"),
            "--rig",
            str(SCREEN_RIG),
            "--participant",
            "S",
            "--yes",
            "--file",
            str(tmp / "s.h5"),
        ],
        cwd=tmp,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert (tmp / "s.h5").exists(), proc.stdout + proc.stderr
    return tmp / "s.h5", proc


def test_a_session_with_the_screen_completes_every_trial_without_a_trip(screen_session):
    path, proc = screen_session
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out
    assert "Session completed: 8 trials completed" in proc.stdout, out
    assert "SAFETY TRIP" not in out
    with h5py.File(path, "r") as f:
        mode = f["raw/segment_00/samples/mode"][()]
    assert not np.isin(mode, (Mode.TRIPPED, Mode.STOPPED)).any()


def test_a_session_with_the_screen_writes_the_frame_log(screen_session):
    path, proc = screen_session
    with h5py.File(path, "r") as f:
        assert "display" in f, proc.stdout + proc.stderr
        d = f["display"]
        ft, st = d["flip_time"][()], d["sample_time"][()]
        vis, cursor = d["cursor_visible"][()], d["cursor"][()]
        assert cursor.shape == (ft.size, 2) and (d["segment"][()] == 0).all()
        assert d.attrs["video_driver"] == "dummy"
        # frames at the refresh: the median interval within 5 %
        assert abs(np.median(np.diff(ft)) * REFRESH_HZ - 1.0) < 0.05
        # the sample-to-flip latency of frames that showed a new sample
        fresh = np.r_[False, np.diff(st) > 0]
        latency = (ft - st)[fresh]
        assert latency.size > 100 and (latency >= 0).all()
        assert np.median(latency) < 1.0 / REFRESH_HZ
        # the cursor hidden on every frame that shows a time inside a perturbation
        pert = perturbation_intervals(f, 0.4)  # the static perturbation lasts 400 ms
        assert pert, "no perturbation ran"
        for a, b in pert:
            inside = (st >= a) & (st <= b)
            assert not vis[inside].any(), (a, b)
        # the beeps: scheduled, requested, played, onset measured
        ev = f["events/segment_00"]
        trig, detail = ev["trigger"].asstr()[()], ev["detail"].asstr()[()]
        asked = [d for tr, d in zip(trig, detail, strict=True) if tr == "beep"]
        played = [d for tr, d in zip(trig, detail, strict=True) if tr == "beep_played"]
        assert len(played) == len(asked)
        assert all("onset" in d and "disk audio" in d for d in played)


def test_the_session_file_with_a_frame_log_reads_and_recovers(screen_session, tmp_path):
    path, _ = screen_session
    session = read_session(path, with_truth=False)
    assert session.static or session.dynamic
    out = tmp_path / "recovered.h5"
    recover_session(path, out)
    with h5py.File(path, "r") as a, h5py.File(out, "r") as b:
        for key in a["display"]:
            np.testing.assert_array_equal(a["display"][key][()], b["display"][key][()])
