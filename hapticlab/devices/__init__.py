"""Device interfaces with swappable backends (servo stages, force sensor, motion capture).

Devices know nothing of protocols or analysis. See ``docs/devices.md``.
"""

from hapticlab.devices.force_sensor import ForceSensor
from hapticlab.devices.fused import FusedDevices, fused_devices
from hapticlab.devices.lifecycle import (
    Device,
    DeviceError,
    DeviceFault,
    DeviceStateError,
    LifecycleState,
)
from hapticlab.devices.motion_capture import MotionCapture
from hapticlab.devices.readings import MocapFrame, RigidBodyPose, StageFeedback, WrenchSample
from hapticlab.devices.stage import ServoStage, StageLimitError

__all__ = [
    "Device",
    "DeviceError",
    "DeviceFault",
    "DeviceStateError",
    "ForceSensor",
    "FusedDevices",
    "LifecycleState",
    "MocapFrame",
    "MotionCapture",
    "RigidBodyPose",
    "ServoStage",
    "StageFeedback",
    "StageLimitError",
    "WrenchSample",
    "fused_devices",
]
