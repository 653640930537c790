"""Qualisys over the QTM RT protocol: the ``qtm_rt`` backend against the emulated QTM server.

Everything runs on 127.0.0.1 with ephemeral ports; the backend's client side
is the ``qtm-rt`` package, the server is :class:`QtmRtEmulator`.
"""

from __future__ import annotations

import math
import re
import socket
import threading
import time

import numpy as np
import pytest
from qtm_rt.packet import QRTPacket

from hapticlab.apparatus.arm_geometry import measure_arm
from hapticlab.clock import RealTimeClock, SimulatedClock
from hapticlab.config import ConfigError
from hapticlab.devices.emulators.qtm import QtmRtEmulator, SentFrame
from hapticlab.devices.lifecycle import DeviceFault, LifecycleState
from hapticlab.devices.motion_capture import MotionCapture
from hapticlab.devices.qtm import rt_protocol as rt
from hapticlab.devices.qtm.backend import FrameTransform, QtmRtMotionCaptureBackend
from hapticlab.devices.registry import BackendContext
from hapticlab.devices.simulated.world import SimulationSection
from hapticlab.rig import Rig

pytestmark = pytest.mark.emulated

NOISE = 2e-4  # the emulator's default marker noise, m


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def client_threads() -> list[threading.Thread]:
    """The backends' event-loop threads still alive (not the emulators')."""
    return [
        t
        for t in threading.enumerate()
        if t.name.startswith("qtm-rt-") and not t.name.startswith("qtm-rt-emulator")
    ]


def rot_z(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def transform(rotation: np.ndarray, translation) -> FrameTransform:
    return FrameTransform(rotation=tuple(map(tuple, rotation.tolist())), translation=translation)


@pytest.fixture
def context():
    sections = {"simulation": SimulationSection(seed=3)}
    return BackendContext(RealTimeClock(), "", 1000.0, sections, {})


@pytest.fixture
def qtm(context):
    """Start an emulator: ``qtm(**options)``; all are closed after the test."""
    started = []

    def make(**options) -> QtmRtEmulator:
        emulator = QtmRtEmulator(
            QtmRtEmulator.Options(port=0, **options), context.for_device("qtm")
        )
        emulator.start()
        started.append(emulator)
        return emulator

    yield make
    for emulator in started:
        emulator.close()


@pytest.fixture
def mocap(context):
    """Build a MotionCapture on the qtm_rt backend: ``mocap(port, **options)``."""
    built = []

    def make(port: int, **options) -> MotionCapture:
        backend = QtmRtMotionCaptureBackend(
            QtmRtMotionCaptureBackend.Options(port=port, **options), context.for_device("mocap")
        )
        device = MotionCapture("mocap", backend, "qtm_rt")
        built.append(device)
        return device

    yield make
    for device in built:
        device.shutdown()
    assert client_threads() == []


def wait_for(predicate, device: MotionCapture, timeout: float = 1.0):
    """The first frame satisfying ``predicate`` within ``timeout`` s of wall time."""
    end = time.perf_counter() + timeout
    while time.perf_counter() < end:
        frame = device.read()
        if predicate(frame):
            return frame
        time.sleep(0.005)
    raise AssertionError("no such frame")


def logged(emulator: QtmRtEmulator, count: int, timeout: float = 1.0) -> list[str]:
    """The server's command log once it holds ``count`` commands."""
    end = time.perf_counter() + timeout
    while len(emulator.commands) < count and time.perf_counter() < end:
        time.sleep(0.002)
    return list(emulator.commands)


def sent(emulator: QtmRtEmulator, frame: int) -> SentFrame:
    """What the emulator sent for ``frame``."""
    for entry in reversed(emulator.history):
        if entry.frame == frame:
            return entry
    raise AssertionError(f"frame {frame} was not sent")


# ---------------------------------------------------------------------------- protocol
def test_expected_protocol_commands_and_identity(qtm, mocap):
    server = qtm()
    device = mocap(server.port)
    device.configure()
    assert server.commands == ["version 1.22", "qtmversion", "getparameters general 3d"]
    assert device.identity["vendor"] == "Qualisys"
    assert device.identity["rt_protocol"] == "1.22"
    assert device.identity["qtm_version"] == server.options.qtm_version
    assert device.identity["cameras"] == "8"
    assert device.identity["marker_labels"] == "shoulder, elbow, hand"
    device.activate()
    assert server.commands[3:] == ["streamframes frequency:100 3d"]
    device.deactivate()  # StreamFrames Stop has no answer: the server logs it a little later
    assert logged(server, 5)[4:] == ["streamframes stop"]
    device.read()  # INACTIVE: one GetCurrentFrame round trip
    assert server.commands[5:] == ["getcurrentframe 3d"]
    device.cleanup()
    assert device.state is LifecycleState.UNCONFIGURED
    assert client_threads() == []


def test_expected_protocol_with_bodies_and_all_frames(qtm, mocap):
    server = qtm()
    device = mocap(server.port, bodies={"handle": "handle"}, rate_hz=None, version="1.25")
    device.bring_up()
    assert server.commands == [
        "version 1.25",
        "qtmversion",
        "getparameters general 3d 6d",
        "streamframes allframes 3d 6d",
    ]
    assert set(device.read().bodies) == {"handle"}


def test_packet_codec_as_qtm_rt_parses_it():
    rotation = rot_z(0.3) @ np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])
    points = np.array([[123.5, -45.25, 1000.0], [np.nan, np.nan, np.nan]])
    data = rt.data_packet(
        1_234_567,
        42,
        [rt.component_3d(points), rt.component_6d([(np.array([1.0, 2.0, 3.0]), rotation)])],
    )
    size, kind = rt.HEADER.unpack_from(data)
    assert (size, kind) == (len(data), rt.PacketType.PacketData)
    packet = QRTPacket(data[rt.HEADER.size :])
    assert (packet.timestamp, packet.framenumber) == (1_234_567, 42)
    info, markers = packet.get_3d_markers()
    assert info.marker_count == 2
    assert tuple(markers[0]) == (123.5, -45.25, 1000.0)
    assert all(math.isnan(v) for v in markers[1])
    _, bodies = packet.get_6d()
    position, matrix = bodies[0]
    assert tuple(position) == (1.0, 2.0, 3.0)
    np.testing.assert_allclose(rt.rotation_from_qtm(matrix.matrix), rotation, atol=1e-7)
    # column by column on the wire: the second float is R[1, 0]
    assert matrix.matrix[1] == pytest.approx(rotation[1, 0], abs=1e-7)


def test_packet_round_trip_mm_on_the_wire_to_metres(qtm, mocap):
    server = qtm()
    device = mocap(server.port)
    device.bring_up()
    frame = device.read()
    entry = sent(server, frame.frame)
    for i, name in enumerate(("shoulder", "elbow", "hand")):
        np.testing.assert_array_equal(frame.markers[name], entry.markers_mm[i].astype(float) * 1e-3)
    assert frame.missing == frozenset()


# ---------------------------------------------------------------------------- through the rig
RIG = """
rig: qtm-emulated
clock: realtime
rate_hz: 1000
apparatus:
  stages: [stage_x1, stage_x2]
  force_sensor: force
  motion_capture: mocap
simulation: {{seed: 0, participant: linear}}
emulators:
  qtm: {{kind: qtm_rt, options: {{port: {port}, rate_hz: 100}}}}
devices:
  stage_x1: {{kind: stage, backend: simulated, options: {{axis: 0}}}}
  stage_x2: {{kind: stage, backend: simulated, options: {{axis: 1}}}}
  force: {{kind: force_sensor, backend: simulated, options: {{rate_hz: 1000}}}}
  mocap: {{kind: motion_capture, backend: qtm_rt, options: {{port: {port}, rate_hz: 100}}}}
"""


def test_rig_brings_up_the_emulated_qtm_and_measures_the_arm():
    port = free_port()
    with Rig.from_text(RIG.format(port=port)) as rig:
        server = rig.emulators["qtm"]
        assert server.port == port
        rig.bring_up()
        mocap = rig.motion_capture
        world = server.world
        frames = {}
        # The server streams at 100 Hz of wall time, which a busy machine slows (measured
        # with two CPU hogs on two cores: 19 distinct frames in 0.3 s instead of 30). What
        # is asserted is the frames' content against the world; the deadline is liveness.
        end = time.perf_counter() + 10.0
        while len(frames) < 20 and time.perf_counter() < end:
            frame = mocap.read()
            if frame.frame not in frames:
                with world.lock:  # the world behind the emulator's camera, at the frame's time
                    truth = world.markers(sent(server, frame.frame).camera_time)
                frames[frame.frame] = (frame, truth)
            time.sleep(0.002)
        assert len(frames) >= 20
        for frame, truth in frames.values():
            assert frame.missing == frozenset()
            np.testing.assert_allclose(frame.markers["hand"], truth["hand"], atol=5 * NOISE)
        # 0.5 s of a 100 Hz stream; measure_arm itself refuses fewer than 10 frames,
        # which leaves room for the 63 % of the rate measured under load (above)
        arm = measure_arm(mocap, rig.clock, duration_s=0.5)
        p = world.participant
        assert arm.n_frames >= 10
        assert arm.l1 == pytest.approx(p.l1, abs=1e-3)
        assert arm.l2 == pytest.approx(p.l2, abs=1e-3)
        np.testing.assert_allclose(arm.shoulder, world.shoulder, atol=1e-3)
        rig.bring_down()
    assert [t for t in threading.enumerate() if t.name.startswith("qtm-rt")] == []


RIG_SIMULATED = """
rig: qtm-emulated-simulated-clock
clock: simulated
rate_hz: 1000
apparatus:
  stages: [stage_x1, stage_x2]
  force_sensor: force
  motion_capture: mocap
simulation: {seed: 0, participant: linear}
emulators:
  qtm: {kind: qtm_rt, options: {port: 0}}
devices:
  stage_x1: {kind: stage, backend: simulated, options: {axis: 0}}
  stage_x2: {kind: stage, backend: simulated, options: {axis: 1}}
  force: {kind: force_sensor, backend: simulated, options: {rate_hz: 1000}}
  mocap: {kind: motion_capture, backend: qtm_rt, emulator: qtm, options: {mode: poll}}
"""


def test_rig_on_a_simulated_clock_polls_the_camera_at_session_time():
    with Rig.from_text(RIG_SIMULATED) as rig:
        server = rig.emulators["qtm"]
        rig.bring_up()
        mocap = rig.motion_capture
        assert mocap.identity["mode"] == "poll"
        assert mocap.identity["serial"] == f"127.0.0.1:{server.port}"
        rig.clock.sleep(0.05)
        first = mocap.read()
        assert first.frame == 5  # the camera frame of simulated time 0.05 s at 100 Hz
        rig.clock.sleep(0.1)
        assert mocap.read().frame == 15
        arm = measure_arm(mocap, rig.clock, duration_s=0.5)
        assert arm.n_frames == 50
        assert arm.l1 == pytest.approx(server.world.participant.l1, abs=1e-3)
        assert not any(c.startswith("streamframes") for c in server.commands)
        assert server.commands.count("getcurrentframe 3d") > 100


# ---------------------------------------------------------------------------- faults
def test_lost_marker_is_missing_and_nan(qtm, mocap):
    server = qtm()
    device = mocap(server.port)
    device.bring_up()
    server.hide_marker("elbow")
    frame = wait_for(lambda f: f.missing, device)
    assert frame.missing == frozenset({"elbow"})
    assert np.isnan(frame.markers["elbow"]).all()
    assert np.isfinite(frame.markers["hand"]).all()
    server.hide_marker("elbow", False)
    wait_for(lambda f: not f.missing, device)


def test_label_qtm_has_but_never_sees_is_missing(qtm, mocap):
    server = qtm(extra_labels=("wrist",))
    device = mocap(server.port, markers={"hand": "hand", "wrist": "wrist"})
    device.bring_up()
    frame = device.read()
    assert device.marker_names == ("hand", "wrist")
    assert frame.missing == frozenset({"wrist"})


def test_server_gone_read_raises_and_reset_reconnects(qtm, mocap):
    server = qtm()
    device = mocap(server.port)
    device.bring_up()
    device.read()
    server.drop_connection()
    with pytest.raises(DeviceFault, match=r"connection to QTM at 127\.0\.0\.1:\d+ lost"):
        wait_for(lambda f: False, device, timeout=1.0)
    assert device.state is LifecycleState.FAULT
    device.reset()  # the server still listens: configure connects again
    device.bring_up()
    assert np.isfinite(device.read().markers["hand"]).all()


def test_stream_stops_read_raises_after_stale_time(qtm, mocap):
    server = qtm()
    device = mocap(server.port, stale_after_s=0.15)
    device.bring_up()
    device.read()
    server.stop_streaming()
    t0 = time.perf_counter()
    reads = [t0]
    with pytest.raises(DeviceFault) as err:
        while time.perf_counter() < t0 + 10.0:  # liveness only
            device.read()
            reads.append(time.perf_counter())
            time.sleep(0.005)
    raised = time.perf_counter()
    found = re.search(r"Qualisys: no frame for (\d+\.\d\d) s \(connection lost\?\)", str(err.value))
    assert found is not None, str(err.value)
    age = float(found.group(1))  # the age of the last frame
    # the first read past the stale time raised: the previous read saw an age of at most
    # 0.15 s, so this one at most 0.15 s plus the gap between the two (+0.01: rounding and
    # the time inside read). A busy machine stretches the gap, not the rule.
    assert 0.15 <= age <= 0.15 + (raised - reads[-1]) + 0.01
    assert device.state is LifecycleState.FAULT


def test_unknown_label_at_configure_lists_qtm_labels(qtm, mocap):
    server = qtm()
    device = mocap(server.port, markers={"shoulder": "shoulder", "hand": "RHand"})
    with pytest.raises(DeviceFault) as err:
        device.configure()
    message = str(err.value)
    assert "no 3D marker label 'RHand' (for 'hand')" in message
    assert "shoulder, elbow, hand" in message
    assert client_threads() == []  # nothing leaked


def test_unknown_body_at_configure_lists_qtm_bodies(qtm, mocap):
    server = qtm()
    device = mocap(server.port, bodies={"handle": "Handle_RB"})
    with pytest.raises(DeviceFault, match=r"no 6DOF body 'Handle_RB'.*6DOF bodys?: handle"):
        device.configure()


def test_no_server_is_a_clear_connection_error(mocap):
    device = mocap(free_port(), connect_timeout_s=0.5)
    with pytest.raises(DeviceFault, match=r"cannot connect to QTM at 127\.0\.0\.1:\d+"):
        device.configure()
    assert client_threads() == []


def test_refused_protocol_version(qtm, mocap):
    server = qtm()
    device = mocap(server.port, version="1.99")
    with pytest.raises(
        DeviceFault, match=r"refused RT protocol version 1\.99: Version NOT supported"
    ):
        device.configure()


# ---------------------------------------------------------------------------- units and frames
def test_units_and_transform_back_to_the_apparatus_frame(qtm, mocap):
    to_qtm = transform(rot_z(math.pi / 2), (0.5, 0.2, 0.9))  # QTM's origin on the lab floor
    server = qtm(noise=0.0, transform=to_qtm)
    device = mocap(server.port, transform=to_qtm.inverse(), bodies={"handle": "handle"})
    device.bring_up()
    frame = device.read()
    entry = sent(server, frame.frame)
    with server.world.lock:
        truth = server.world.markers(entry.camera_time)
        body = server.world.bodies(entry.camera_time)["handle"]
    # on the wire: QTM's frame in mm
    hand_mm = entry.markers_mm[2].astype(float)
    expected_mm = (rot_z(math.pi / 2) @ truth["hand"] + [0.5, 0.2, 0.9]) * 1000.0
    np.testing.assert_allclose(hand_mm, expected_mm, atol=1e-3)
    # in the backend: the apparatus frame in m (float32 mm: better than 1 µm)
    for name in ("shoulder", "elbow", "hand"):
        np.testing.assert_allclose(frame.markers[name], truth[name], atol=1e-6)
    pose = frame.bodies["handle"]
    np.testing.assert_allclose(pose.position, body.position, atol=1e-6)
    np.testing.assert_allclose(pose.rotation, np.eye(3), atol=1e-6)


def test_frame_timestamp_is_the_session_clock_at_reception(qtm, mocap, context):
    server = qtm()
    device = mocap(server.port)
    device.bring_up()
    before = context.clock.now()
    frame = wait_for(lambda f: f.timestamp > before, device)
    assert before < frame.timestamp <= context.clock.now()


def test_emulator_reference_must_exist():
    """A device's ``emulator:`` names an entry of the emulators: section, checked when
    the file is read (the backend itself knows only a host and a port)."""
    text = RIG_SIMULATED.replace("emulator: qtm,", "emulator: nope,")
    with pytest.raises(ConfigError, match=r"devices\.mocap\.emulator: no emulator 'nope'"):
        Rig.from_text(text)
    assert client_threads() == []


def test_the_rig_puts_the_emulators_port_into_the_options():
    with Rig.from_text(RIG_SIMULATED) as rig:
        backend = rig.motion_capture.backend
        assert backend.options.port == rig.emulators["qtm"].port != 0
        assert backend.options.host == "127.0.0.1"


def test_poll_mode_on_a_simulated_clock(qtm, mocap, context):
    context.clock = SimulatedClock()
    server = qtm()
    device = mocap(server.port, mode="poll")
    assert device.backend.polled
    device.bring_up()
    assert device.read().frame == 0
    context.clock.sleep(0.031)
    assert device.read().frame == 3
    assert server.commands[3:] == ["getcurrentframe 3d", "getcurrentframe 3d"]
