"""``MotionCapture``: labelled markers and rigid bodies (apparatus frame, m)."""

from __future__ import annotations

from hapticlab.devices.backends import MotionCaptureBackend
from hapticlab.devices.lifecycle import Device, LifecycleState
from hapticlab.devices.readings import MocapFrame

_READABLE = (LifecycleState.INACTIVE, LifecycleState.ACTIVE)


class MotionCapture(Device):
    """A motion-capture system; frames carry a frame number and the missing markers."""

    kind = "motion_capture"

    def __init__(self, name: str, backend: MotionCaptureBackend, backend_name: str = "") -> None:
        super().__init__(name, backend, backend_name)

    @property
    def marker_names(self) -> tuple[str, ...]:
        return tuple(self.backend.marker_names)

    def read(self) -> MocapFrame:
        """The newest frame."""
        self._require("read", *_READABLE)
        return self._call("read", self.backend.read)
