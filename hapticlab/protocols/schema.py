"""Schema of protocol files and :func:`load_protocol` (``docs/protocols.md``).

A protocol file is YAML with the fields of :class:`ProtocolSpec`. Every
default is the paper's value (Börner, Endo & Hirche 2020, sections 2.3.2,
2.4.1, 2.4.2; constants in :mod:`hapticlab.design`). Positions are in the
shoulder frame (origin at the shoulder joint, x2 pointing forward), in m;
angles are given in degrees in the file and available in rad from the models
(``angles_rad``); all other values are SI (s, N).

Validation has two stages, both raising
:class:`~hapticlab.config.ConfigError` with ``FILE:LINE: field.path: problem``:
pydantic checks each field (types, ranges, unknown fields, allowed values),
then :func:`check_protocol` checks the relations between fields (tasks and
sections, the trigger inside the movement, the recording covering the
perturbation, how the angles divide into the blocks).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator

from hapticlab.config import ConfigError, FieldPath, YamlSource, load_yaml, parse_yaml, validate
from hapticlab.config.types import AngleDeg, Duration, Seed, integer, real
from hapticlab.design import (
    DYNAMIC_A_PERT,
    DYNAMIC_GOAL,
    DYNAMIC_START,
    DYNAMIC_T_MOV,
    DYNAMIC_T_P1,
    DYNAMIC_TRIGGER_X2,
    STATIC_AMPLITUDE,
    STATIC_POSTURES,
    STATIC_T_P1,
    STATIC_T_RANDOM,
    perturbation_angles,
)
from hapticlab.perturbation import T_P2_RATIO

TaskName = Literal["static", "dynamic"]
"""The tasks a protocol can run."""

MAX_TRIALS = 10_000
"""Largest count of blocks, trials per block or repeats."""

ProtocolCoordinate = real(ge=-2.0, le=2.0)
"""A coordinate of a protocol point, m, shoulder frame (an arm reaches under 1 m)."""
Position = tuple[ProtocolCoordinate, ProtocolCoordinate]
"""``(x1, x2)`` in m, shoulder frame."""
Interval = tuple[Duration, Duration]
"""``(min, max)`` of a uniformly drawn duration in s."""
PulseTime = real(gt=0.0, le=10.0)
"""Duration of part 1 of a perturbation pulse, s."""
Count = integer(ge=1, le=MAX_TRIALS)
"""A number of repeats, blocks or trials."""

SEED_MAX = 2**63 - 1
"""Largest seed (seeds are stored as int64 in session files)."""


def paper_angles_deg() -> list[float]:
    """The 20 perturbation angles of the paper in degrees: 15 k, k = 1..24 without 6, 12, 18, 24."""
    return [float(round(a, 9)) for a in np.degrees(perturbation_angles())]


def deg_to_rad(angles_deg: list[float]) -> np.ndarray:
    """Degrees to rad as ``(deg / 15) (pi / 12)``.

    The paper's angles (multiples of 15 deg) then come out bit-identical to
    :func:`hapticlab.design.perturbation_angles`.
    """
    return (np.asarray(angles_deg, dtype=float) / 15.0) * (np.pi / 12.0)


def _paper_postures() -> list[tuple[float, float]]:
    return [(float(x), float(y)) for x, y in STATIC_POSTURES]


def _check_interval(value: tuple[float, float]) -> tuple[float, float]:
    lo, hi = value
    if not 0.0 <= lo <= hi:
        raise ValueError(f"must be [min, max] with 0 <= min <= max, got {list(value)}")
    return value


def _check_angles(value: list[float]) -> list[float]:
    seen: dict[float, float] = {}
    for a in value:
        key = round(a % 360.0, 9) % 360.0
        if key in seen:
            raise ValueError(
                f"angle {a:g} deg is given twice (as {seen[key]:g} and {a:g}); "
                "give each angle once (repetitions come from repeats or the blocks)"
            )
        seen[key] = a
    return value


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


# ---------------------------------------------------------------------------- static task
class _PulsePair(_Model):
    """The two raised-cosine parts of eq 27-28: part 2 lasts 1.5 times part 1."""

    T_p1: float

    @property
    def T_p2(self) -> float:
        """Duration of part 2, ``1.5 T_p1``, s."""
        return T_P2_RATIO * self.T_p1

    @property
    def T_pert(self) -> float:
        """Total duration ``T_p1 + T_p2``, s (paper: 400 ms static, 175 ms dynamic)."""
        return self.T_p1 + self.T_p2


class StaticPerturbation(_PulsePair):
    """Open-loop position perturbation of the static task (section 2.3.2, eq 27-28).

    Attributes
    ----------
    amplitude : float
        Peak displacement, m (paper: 8 mm).
    T_p1 : float
        Duration of part 1 of the profile, s (paper: 160 ms).
    """

    amplitude: real(gt=0.0, le=0.1) = STATIC_AMPLITUDE
    T_p1: PulseTime = STATIC_T_P1


class StaticTask(_Model):
    """The static postural task (sections 2.3.2, 2.4.1, 2.4.2).

    At each posture (in order) the apparatus holds the hand for ``settle``,
    waits a random time drawn from ``random_wait``, then applies the position
    perturbation at one angle; ``record_after`` is recorded after the onset.

    Attributes
    ----------
    postures : list of (float, float)
        Hand positions, m, shoulder frame (paper: P1..P5).
    angles_deg : list of float
        Perturbation angles, degrees (paper: 15 k, k = 1..24 without
        multiples of 90 -> 20 angles).
    perturbation : StaticPerturbation
    random_wait : (float, float)
        Range of the uniform random wait from the end of settling to the
        onset, s (paper: T_random in [1, 3] s).
    settle : float
        Time the posture is held before the random wait starts, s.
    record_after : float
        Time recorded after the onset, s (>= T_pert).
    repeats : int
        Each angle is applied this many times at each posture.
    """

    postures: list[Position] = Field(default_factory=_paper_postures, min_length=1, max_length=1000)
    angles_deg: list[AngleDeg] = Field(
        default_factory=paper_angles_deg, min_length=1, max_length=3600
    )
    perturbation: StaticPerturbation = StaticPerturbation()
    random_wait: Interval = STATIC_T_RANDOM
    settle: Duration = 0.5
    record_after: real(gt=0.0, le=60.0) = 1.0
    repeats: Count = 1

    @field_validator("random_wait")
    @classmethod
    def _random_wait(cls, value: tuple[float, float]) -> tuple[float, float]:
        return _check_interval(value)

    @field_validator("angles_deg")
    @classmethod
    def _angles(cls, value: list[float]) -> list[float]:
        return _check_angles(value)

    @property
    def angles_rad(self) -> np.ndarray:
        """The perturbation angles in rad, shape (n_angles,) (see :func:`deg_to_rad`)."""
        return deg_to_rad(self.angles_deg)

    @property
    def posture_array(self) -> np.ndarray:
        """The postures as an array, m, shoulder frame, shape (n_postures, 2)."""
        return np.asarray(self.postures, dtype=float).reshape(-1, 2)

    @property
    def n_trials(self) -> int:
        """Number of perturbations: postures x angles x repeats (paper: 100)."""
        return len(self.postures) * len(self.angles_deg) * self.repeats


# ---------------------------------------------------------------------------- dynamic task
class DynamicPerturbation(_PulsePair):
    """Force perturbation of the dynamic task (section 2.2.2, eq 29).

    Attributes
    ----------
    amplitude : float
        First peak of the perturbation force ``A_pert``, N (paper: 40 N).
    T_p1 : float
        Duration of part 1 of the profile, s (paper: 70 ms).
    """

    amplitude: real(gt=0.0, le=500.0) = DYNAMIC_A_PERT
    T_p1: PulseTime = DYNAMIC_T_P1


class DynamicTask(_Model):
    """The dynamic reaching task (sections 2.3.2, 2.4.1, 2.4.2).

    Attributes
    ----------
    start, goal : (float, float)
        Start and goal of the reach, m, shoulder frame.
    trigger_x2 : float
        The perturbation starts when the hand reaches this x2, m (strictly
        between start and goal).
    perturbation : DynamicPerturbation
    blocks : int
        Number of blocks.
    trials_per_block : int
        Reaches per block.
    perturbed_per_block : int
        Perturbed reaches per block, placed at random (<= trials_per_block;
        ``blocks * perturbed_per_block`` a multiple of the number of angles).
    angles_deg : list of float
        Perturbation angles, degrees.
    wait_at_start : (float, float)
        Range of the uniform random wait at the start, admittance on, before
        the go cue, s (not in the paper: our choice against anticipation).
    movement_duration : float
        Instructed movement duration, s.
    beep_at : float
        The beep sounds this long after the go cue, s.
    max_duration : float
        Longest time from the go cue to reaching the goal, s; a slower reach
        is aborted as "too slow" (> movement_duration).
    goal_radius : float
        The hand is at the goal within this distance, m.
    goal_hold : float
        Time inside ``goal_radius`` that counts as reaching the goal, s.
    start_tolerance : float
        Moving farther than this from the start before the go cue aborts the
        trial ("moved before the go cue"), m.
    record_after_goal : float
        Time recorded after the goal is reached (admittance still on), s.
    hide_cursor_during_perturbation : bool
        Hide the cursor while the perturbation lasts (paper: yes).
    pause_between_blocks : bool
        The operator confirms the start of each block.
    """

    start: Position = (float(DYNAMIC_START[0]), float(DYNAMIC_START[1]))
    goal: Position = (float(DYNAMIC_GOAL[0]), float(DYNAMIC_GOAL[1]))
    trigger_x2: ProtocolCoordinate = DYNAMIC_TRIGGER_X2
    perturbation: DynamicPerturbation = DynamicPerturbation()
    blocks: Count = 3
    trials_per_block: Count = 60
    perturbed_per_block: integer(ge=0, le=MAX_TRIALS) = 20
    angles_deg: list[AngleDeg] = Field(
        default_factory=paper_angles_deg, min_length=1, max_length=3600
    )
    wait_at_start: Interval = (0.5, 1.5)
    movement_duration: real(gt=0.0, le=60.0) = DYNAMIC_T_MOV
    beep_at: real(ge=0.0, le=60.0) = 2.0
    max_duration: real(gt=0.0, le=600.0) = 4.0
    goal_radius: real(gt=0.0, le=1.0) = 0.01
    goal_hold: real(ge=0.0, le=60.0) = 0.2
    start_tolerance: real(gt=0.0, le=1.0) = 0.01
    record_after_goal: real(ge=0.0, le=60.0) = 0.5
    hide_cursor_during_perturbation: bool = True
    pause_between_blocks: bool = True

    @field_validator("wait_at_start")
    @classmethod
    def _wait_at_start(cls, value: tuple[float, float]) -> tuple[float, float]:
        return _check_interval(value)

    @field_validator("angles_deg")
    @classmethod
    def _angles(cls, value: list[float]) -> list[float]:
        return _check_angles(value)

    @property
    def angles_rad(self) -> np.ndarray:
        """The perturbation angles in rad, shape (n_angles,) (see :func:`deg_to_rad`)."""
        return deg_to_rad(self.angles_deg)

    @property
    def n_trials(self) -> int:
        """Number of reaches: blocks x trials_per_block (paper: 180)."""
        return self.blocks * self.trials_per_block

    @property
    def n_perturbed(self) -> int:
        """Number of perturbed reaches: blocks x perturbed_per_block (paper: 60)."""
        return self.blocks * self.perturbed_per_block


# ---------------------------------------------------------------------------- top level
class ProtocolSpec(_Model):
    """Schema of a protocol file (top level). Unknown fields are errors.

    Attributes
    ----------
    protocol : str
        Name of the protocol (stored in session files).
    description : str
        Free text.
    seed : int or None
        Seed of the trial list; None: the runner draws one from OS entropy
        and stores it in the session file.
    tasks : list of {"static", "dynamic"}
        The tasks in the order they run; each needs its section.
    static : StaticTask or None
    dynamic : DynamicTask or None
    """

    protocol: str = Field(min_length=1)
    description: str = ""
    seed: Seed | None = None
    tasks: list[TaskName] = Field(min_length=1)
    static: StaticTask | None = None
    dynamic: DynamicTask | None = None


@dataclass(frozen=True)
class LoadedProtocol:
    """A validated protocol file.

    Attributes
    ----------
    path : Path or None
        The file (None when parsed from text, e.g. the copy in a session file).
    text : str
        The YAML source as read (stored in session files).
    spec : ProtocolSpec
        The validated protocol.
    source : YamlSource
        The parsed file with the positions of its fields (for error messages
        of later checks, e.g. :func:`hapticlab.protocols.limits.check_against_rig`).
    """

    path: Path | None
    text: str
    spec: ProtocolSpec
    source: YamlSource

    @property
    def name(self) -> str:
        """The protocol's name (``protocol:``)."""
        return self.spec.protocol


# ---------------------------------------------------------------------------- checks
def first_present(source: YamlSource, *paths: FieldPath) -> FieldPath:
    """The first of ``paths`` given in the file (for the line of an error), else the first."""
    for path in paths:
        if tuple(path) in source.marks:
            return tuple(path)
    return tuple(paths[0])


def _error(source: YamlSource, path: FieldPath, problem: str, *also: FieldPath) -> ConfigError:
    """Error at ``path``; the line is that of the first of ``path, *also`` in the file."""
    return source.error(path, problem, at=first_present(source, path, *also))


def _check_tasks(spec: ProtocolSpec, source: YamlSource) -> None:
    first: dict[str, int] = {}
    for i, task in enumerate(spec.tasks):
        if task in first:
            problem = f"task {task!r} is listed twice (first as tasks.{first[task]})"
            raise source.error(("tasks", i), problem)
        first[task] = i
        if getattr(spec, task) is None:
            raise source.error(("tasks", i), f"task {task!r} needs a '{task}:' section")
    for task in ("static", "dynamic"):
        if getattr(spec, task) is not None and task not in spec.tasks:
            problem = f"there is a '{task}:' section but {task!r} is not in tasks"
            raise source.error((task,), problem, ("static", "dynamic"), at=(task,))


def _check_static(task: StaticTask, source: YamlSource) -> None:
    p = ("static",)
    T_pert = task.perturbation.T_pert
    if task.record_after < T_pert:
        problem = (
            f"must be >= T_pert = 2.5 T_p1 = {T_pert:g} s (the whole perturbation), "
            f"got {task.record_after:g}"
        )
        raise _error(source, (*p, "record_after"), problem, (*p, "perturbation", "T_p1"))


def _check_dynamic(task: DynamicTask, source: YamlSource) -> None:
    p = ("dynamic",)
    lo, hi = sorted((task.start[1], task.goal[1]))
    if not lo < task.trigger_x2 < hi:
        problem = (
            f"must lie strictly between the x2 of start ({task.start[1]:g} m) and goal "
            f"({task.goal[1]:g} m), got {task.trigger_x2:g}"
        )
        raise _error(source, (*p, "trigger_x2"), problem, (*p, "start"), (*p, "goal"))
    distance = float(np.hypot(task.goal[0] - task.start[0], task.goal[1] - task.start[1]))
    if task.goal_radius >= distance:
        problem = (
            f"must be smaller than the start-goal distance {distance:g} m, got {task.goal_radius:g}"
        )
        raise _error(source, (*p, "goal_radius"), problem)
    if task.max_duration <= task.movement_duration:
        problem = (
            f"must be longer than movement_duration ({task.movement_duration:g} s), "
            f"got {task.max_duration:g}"
        )
        raise _error(source, (*p, "max_duration"), problem, (*p, "movement_duration"))
    if task.perturbed_per_block > task.trials_per_block:
        problem = (
            f"must be <= trials_per_block ({task.trials_per_block}), got {task.perturbed_per_block}"
        )
        raise _error(source, (*p, "perturbed_per_block"), problem, (*p, "trials_per_block"))
    n_angles = len(task.angles_deg)
    if task.n_perturbed % n_angles:
        problem = (
            f"blocks x perturbed_per_block = {task.blocks} x {task.perturbed_per_block} = "
            f"{task.n_perturbed} must be a multiple of the number of angles ({n_angles}), "
            "so that every angle is used equally often"
        )
        raise _error(
            source, (*p, "perturbed_per_block"), problem, (*p, "blocks"), (*p, "angles_deg")
        )


def check_protocol(spec: ProtocolSpec, source: YamlSource) -> None:
    """Check the relations between the fields of a validated protocol.

    Raises
    ------
    ConfigError
        At the offending field (its line; when it is not in the file, the
        line of a related field or of its section): a task without its
        section or listed twice, a section without its task,
        ``static.record_after < T_pert``, ``dynamic.trigger_x2`` not strictly
        between start and goal, ``goal_radius`` not smaller than the
        start-goal distance, ``max_duration <= movement_duration``,
        ``perturbed_per_block > trials_per_block``, ``blocks x
        perturbed_per_block`` not a multiple of the number of angles.
    """
    _check_tasks(spec, source)
    if spec.static is not None:
        _check_static(spec.static, source)
    if spec.dynamic is not None:
        _check_dynamic(spec.dynamic, source)


# ---------------------------------------------------------------------------- loading
def protocol_from_source(source: YamlSource, path: Path | None = None) -> LoadedProtocol:
    """Validate a parsed protocol file (schema, then :func:`check_protocol`).

    Raises
    ------
    ConfigError
    """
    spec = validate(ProtocolSpec, source.data, source)
    check_protocol(spec, source)
    return LoadedProtocol(path=path, text=source.text, spec=spec, source=source)


def load_protocol(path: str | Path) -> LoadedProtocol:
    """Read and validate the protocol file ``path``.

    Raises
    ------
    ConfigError
        The file cannot be read, is not valid YAML or is wrong; the message
        is ``FILE:LINE: field.path: problem (allowed: ...)``.
    """
    return protocol_from_source(load_yaml(path), Path(path))


def parse_protocol(text: str, file: str = "<protocol>") -> LoadedProtocol:
    """Validate protocol YAML ``text`` (e.g. the copy stored in a session file).

    Raises
    ------
    ConfigError
    """
    return protocol_from_source(parse_yaml(text, file), None)


__all__ = [
    "SEED_MAX",
    "DynamicPerturbation",
    "DynamicTask",
    "Interval",
    "LoadedProtocol",
    "Position",
    "ProtocolSpec",
    "StaticPerturbation",
    "StaticTask",
    "TaskName",
    "check_protocol",
    "deg_to_rad",
    "first_present",
    "load_protocol",
    "paper_angles_deg",
    "parse_protocol",
    "protocol_from_source",
]
