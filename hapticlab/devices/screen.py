"""``ParticipantScreen``: the participant's screen and sound, a device of kind ``display``.

It has the methods of the protocols' ``Display`` (the cues of the paper's
experiment, section 2.4.2) and forwards them to its backend, which must
return at once: they are called from the control loop. The backend keeps a
per-frame log (flip time on the session clock, cursor shown, visible) that
the session takes between loop runs (:meth:`take_frames`) and stores.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from hapticlab.devices.lifecycle import Device, DeviceFault, LifecycleState

_ACTIVE = LifecycleState.ACTIVE


class ParticipantScreen(Device):
    """What the participant sees and hears, behind the apparatus.

    The cue methods do nothing unless the device is ACTIVE (a screen that is
    not up shows nothing; the control loop must not stop for it).
    """

    kind = "display"

    def boundary(self, box: tuple) -> None:
        if self.state is _ACTIVE:
            self.backend.boundary(box)

    def target(self, position: np.ndarray) -> None:
        if self.state is _ACTIVE:
            self.backend.target(position)

    def go(self, target: np.ndarray, duration: float) -> None:
        if self.state is _ACTIVE:
            self.backend.go(target, duration)

    def hold_still(self, posture: np.ndarray) -> None:
        if self.state is _ACTIVE:
            self.backend.hold_still(posture)

    def release(self) -> None:
        if self.state is _ACTIVE:
            self.backend.release()

    def cursor(self, position: np.ndarray) -> None:
        if self.state is _ACTIVE:
            self.backend.cursor(position)

    def cursor_visible(self, visible: bool) -> None:
        if self.state is _ACTIVE:
            self.backend.cursor_visible(visible)

    def beep(self) -> None:
        if self.state is _ACTIVE:
            self.backend.beep()

    # ------------------------------------------------------------------ the log
    def take_frames(self) -> dict[str, np.ndarray]:
        """The frames shown since the last call (see ``docs/data-format.md``, ``/display``).

        Raises
        ------
        DeviceFault
            The display process failed (the device enters FAULT).
        """
        error = self.backend.error
        if error is not None and self.state is not LifecycleState.FAULT:
            self.set_fault(error)
            raise DeviceFault(self.name, error)
        return self.backend.take_frames()

    def finish(self) -> dict[str, Any] | None:
        """Stop showing, collect the rest of the frame log and the sound's measurements.

        Returns the sound record: ``played`` as (request time on the session
        clock, wall time of the request, wall time of the play call) per beep,
        ``onsets`` the measured wall times of the sound's onsets (the disk
        audio driver; else empty). None without sound.
        """
        self.backend.finish()
        return self.backend.take_sound()

    @property
    def info(self) -> dict[str, Any]:
        """What the backend reported at start (driver, vsync, size)."""
        return dict(getattr(self.backend, "info", {}) or {})
