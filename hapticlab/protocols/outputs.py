"""What the participant sees and hears: small output interfaces.

The state machine calls a :class:`Display` at the moments the paper's
experiment shows or plays something (section 2.4.2): the target and the
go cue, the cursor (hidden during perturbations), the workspace boundary, the
beep 2 s after the go cue, and the instruction to hold still in the static
task. :class:`NullDisplay` does nothing; a lab plugs in its own (a PsychoPy
window, a projector) by implementing the same methods.

In simulation the participant is an output too: :class:`SimulatedParticipantDisplay`
turns the cues into the simulated arm's intentions, so the simulated
participant performs the movements it is asked for. All positions are in the
apparatus frame, m.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class Display(Protocol):
    """Cues to the participant; every method must return quickly (it runs in the loop)."""

    def boundary(self, box: tuple) -> None:
        """Show the workspace boundary ``((x1_min, x1_max), (x2_min, x2_max))``."""

    def target(self, position: np.ndarray) -> None:
        """Show the target of the next movement."""

    def go(self, target: np.ndarray, duration: float) -> None:
        """The go cue: move to ``target`` in about ``duration`` s."""

    def hold_still(self, posture: np.ndarray) -> None:
        """Keep the hand at ``posture`` without intervening (static task; waiting at the start)."""

    def release(self) -> None:
        """The trial is over; the apparatus will move the handle."""

    def cursor(self, position: np.ndarray) -> None:
        """The handle's position (called at the display rate, about 60 Hz)."""

    def cursor_visible(self, visible: bool) -> None:
        """Show or hide the cursor (hidden during perturbations)."""

    def beep(self) -> None:
        """The timing beep (2 s after the go cue)."""


class NullDisplay:
    """A display that shows nothing (unattended and simulated runs)."""

    def boundary(self, box: tuple) -> None:
        pass

    def target(self, position: np.ndarray) -> None:
        pass

    def go(self, target: np.ndarray, duration: float) -> None:
        pass

    def hold_still(self, posture: np.ndarray) -> None:
        pass

    def release(self) -> None:
        pass

    def cursor(self, position: np.ndarray) -> None:
        pass

    def cursor_visible(self, visible: bool) -> None:
        pass

    def beep(self) -> None:
        pass


class SimulatedParticipantDisplay(NullDisplay):
    """Cues to a simulated participant (``hapticlab.devices.simulated.participant``).

    Parameters
    ----------
    participant : object
        With ``reach(goal, duration)``, ``hold(posture)`` and ``follow()``.
    """

    def __init__(self, participant) -> None:
        self.participant = participant

    def go(self, target: np.ndarray, duration: float) -> None:
        self.participant.reach(np.asarray(target, dtype=float), float(duration))

    def hold_still(self, posture: np.ndarray) -> None:
        self.participant.hold(np.asarray(posture, dtype=float))

    def release(self) -> None:
        self.participant.follow()


class Displays(NullDisplay):
    """Several displays driven together (e.g. the lab's screen and the simulated participant)."""

    def __init__(self, displays: Sequence[Display]) -> None:
        self.displays = tuple(displays)

    def boundary(self, box: tuple) -> None:
        for d in self.displays:
            d.boundary(box)

    def target(self, position: np.ndarray) -> None:
        for d in self.displays:
            d.target(position)

    def go(self, target: np.ndarray, duration: float) -> None:
        for d in self.displays:
            d.go(target, duration)

    def hold_still(self, posture: np.ndarray) -> None:
        for d in self.displays:
            d.hold_still(posture)

    def release(self) -> None:
        for d in self.displays:
            d.release()

    def cursor(self, position: np.ndarray) -> None:
        for d in self.displays:
            d.cursor(position)

    def cursor_visible(self, visible: bool) -> None:
        for d in self.displays:
            d.cursor_visible(visible)

    def beep(self) -> None:
        for d in self.displays:
            d.beep()
