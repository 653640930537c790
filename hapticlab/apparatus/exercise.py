"""A scripted reaching exercise on the manipulandum (loop tests and benchmarks).

It repeats the dynamic task's cycle without the protocol machinery: move to
the start in position mode, wait, admittance on, reach to the goal (the
simulated participant is told to reach; a person would be asked to), every
other reach with a perturbation fired at the trigger, admittance off, back to
the start. Positions are in the apparatus frame (m).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from hapticlab.apparatus.manipulandum import Manipulandum, Mode
from hapticlab.design import DYNAMIC_A_PERT, DYNAMIC_T_P1
from hapticlab.perturbation import direction, force_profile


class Participant(Protocol):
    """What the exercise tells a (simulated) participant."""

    def reach(self, goal: np.ndarray, duration: float) -> None: ...
    def follow(self) -> None: ...


@dataclass
class ExerciseLog:
    """What happened: reach start times (s), perturbation onsets (cycles), the trip."""

    reach_starts: list[float] = field(default_factory=list)
    onsets: list[int] = field(default_factory=list)
    trip: object | None = None


class ReachingExercise:
    """Step function for :class:`hapticlab.control.loop.ControlLoop`.

    Parameters
    ----------
    manipulandum : Manipulandum
        Enabled (holding).
    start, goal : (2,) arrays
        Reach start and goal, m, apparatus frame.
    trigger_x2 : float
        Perturbation onset threshold on x2, m, apparatus frame.
    participant : Participant or None
        Told when to reach and when to let the handle be moved.
    duration_s : float
        The exercise ends (step returns False) after this clock time.
    T_mov, dwell_s : float
        Reach duration and waits, s.
    perturb_every : int
        Every n-th reach is perturbed (0: never), at angles cycling through 8 directions.
    """

    def __init__(
        self,
        manipulandum: Manipulandum,
        start: np.ndarray,
        goal: np.ndarray,
        trigger_x2: float,
        participant: Participant | None,
        duration_s: float,
        T_mov: float = 2.0,
        dwell_s: float = 0.5,
        perturb_every: int = 2,
    ) -> None:
        self.m = manipulandum
        self.start = np.asarray(start, dtype=float)
        self.goal = np.asarray(goal, dtype=float)
        self.trigger_x2 = float(trigger_x2)
        self.participant = participant
        self.duration_s = float(duration_s)
        self.T_mov = float(T_mov)
        self.dwell_s = float(dwell_s)
        self.perturb_every = int(perturb_every)
        self.log = ExerciseLog()
        u, _ = force_profile(
            DYNAMIC_T_P1, manipulandum.rate_hz, manipulandum.M_adm[0, 0], manipulandum.D_adm[0, 0]
        )
        self._profile = DYNAMIC_A_PERT * u
        self._phase = "to_start"
        self._phase_end = 0.0
        self._reaches = 0
        self._t_end: float | None = None

    @classmethod
    def on_rig(cls, manipulandum: Manipulandum, rig, duration_s: float) -> ReachingExercise:
        """The standard exercise of a rig: from 0.30 m to 0.55 m in front of the rig's
        shoulder (``apparatus.shoulder_fallback``), trigger at 0.40 m, with the rig's
        simulated participant (None when the rig has no simulated world)."""
        shoulder = np.asarray(rig.spec.apparatus.shoulder_fallback, dtype=float)
        return cls(
            manipulandum,
            start=shoulder + [0.0, 0.30],
            goal=shoulder + [0.0, 0.55],
            trigger_x2=shoulder[1] + 0.40,
            participant=rig.simulated_participant,
            duration_s=duration_s,
        )

    def __call__(self, k: int, t: float) -> bool:
        m = self.m
        if self._t_end is None:
            self._t_end = t + self.duration_s
            m.move_to(self.start)
        m.step(k, t)
        if m.trip is not None:
            self.log.trip = m.trip
            return t < self._t_end
        phase = self._phase
        if phase == "to_start" and m.mode is Mode.HOLD:
            self._phase, self._phase_end = "wait", t + self.dwell_s
        elif phase == "wait" and t >= self._phase_end:
            m.start_admittance()
            self._reaches += 1
            if self.perturb_every and self._reaches % self.perturb_every == 0:
                angle = (np.pi / 4) * (self._reaches // self.perturb_every % 8) + np.pi / 12
                m.arm_perturbation(self._profile[:, None] * direction(angle), (1, self.trigger_x2))
            if self.participant is not None:
                self.participant.reach(self.goal, self.T_mov)
            self.log.reach_starts.append(t)
            self._phase, self._phase_end = "reach", t + self.T_mov + self.dwell_s
        elif phase == "reach" and t >= self._phase_end:
            if m.perturbation_onset is not None:
                self.log.onsets.append(m.perturbation_onset)
            m.stop_admittance()
            if self.participant is not None:
                self.participant.follow()
            m.move_to(self.start)
            self._phase = "to_start"
        return t < self._t_end
