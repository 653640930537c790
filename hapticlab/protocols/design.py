"""The randomised trial list of a protocol, drawn from one seed (``docs/protocols.md``).

:func:`draw_trial_list` draws the design of a whole session, every task in
the order of ``spec.tasks``, from one ``numpy.random.default_rng(seed)``;
the same protocol and seed give the same list. The rules are those of the
simulation (:mod:`hapticlab.sim.session`) and of the paper (sections 2.3.2,
2.4.1, 2.4.2):

- static task: for each posture in order, a random permutation of the angles
  (each repeated ``repeats`` times, permuted together), each perturbation
  with a uniform random wait from ``random_wait``;
- dynamic task: in each block ``perturbed_per_block`` of the
  ``trials_per_block`` slots, chosen at random, are perturbed. When
  ``perturbed_per_block`` equals the number of angles, each block uses every
  angle once in random order; otherwise one random permutation of the angles
  tiled to ``blocks * perturbed_per_block`` is split into the blocks in
  order. Every reach gets a uniform wait at the start from ``wait_at_start``,
  drawn after the slots and angles of all blocks.

With the paper's values, a protocol with only the dynamic task draws the
same slots and angles as the simulation's ``experiment`` design for the same
seed (the simulation also draws noise from its generator, so its static
order differs, although the rule is the same).

:func:`trial_list_table` turns the list into columns (for HDF5),
:func:`trial_list_from_table` back.
"""

from __future__ import annotations

import math
import secrets
from dataclasses import dataclass

import numpy as np

from hapticlab.protocols.schema import SEED_MAX, DynamicTask, ProtocolSpec, StaticTask, TaskName

TASK_DTYPE = "S8"
"""Fixed-width bytes dtype of the ``task`` column."""

TABLE_COLUMNS = ("design_index", "task", "block", "posture", "perturbed", "angle", "wait")
"""Columns of :func:`trial_list_table`, in order."""


@dataclass(frozen=True, eq=False)
class DesignEntry:
    """One planned trial of the drawn design.

    Equality treats two NaN angles as equal (so a list survives a round trip
    through :func:`trial_list_table` unchanged).

    Attributes
    ----------
    design_index : int
        Position in the drawn list, 0..N-1.
    task : {"static", "dynamic"}
    block : int
        Block of a dynamic trial, 0..blocks-1; 0 for static trials.
    posture : (float, float) or None
        Held posture of a static trial, m, shoulder frame; None for dynamic.
    perturbed : bool
        Whether the trial is perturbed (static trials always are).
    angle : float
        Perturbation angle, rad; NaN when unperturbed.
    wait : float
        Random wait, s: static: from the end of settling to the onset;
        dynamic: at the start, before the go cue.
    """

    design_index: int
    task: TaskName
    block: int
    posture: tuple[float, float] | None
    perturbed: bool
    angle: float
    wait: float

    def _key(self) -> tuple:
        angle = None if math.isnan(self.angle) else self.angle
        return (
            self.design_index,
            self.task,
            self.block,
            self.posture,
            self.perturbed,
            angle,
            self.wait,
        )

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, DesignEntry):
            return NotImplemented
        return self._key() == other._key()

    def __hash__(self) -> int:
        return hash(self._key())


def resolve_seed(spec: ProtocolSpec) -> int:
    """The protocol's seed, or a fresh one from OS entropy when it has none.

    A drawn seed is a non-negative 63-bit integer (fits an int64 in the
    session file); store it so the trial list can be drawn again.
    """
    if spec.seed is not None:
        return spec.seed
    return secrets.randbits(63)


def _static_entries(task: StaticTask, rng: np.random.Generator, start: int) -> list[DesignEntry]:
    angles = np.tile(task.angles_rad, task.repeats)
    lo, hi = task.random_wait
    entries: list[DesignEntry] = []
    for x, y in task.postures:
        for angle in rng.permutation(angles):
            wait = float(rng.uniform(lo, hi))
            entries.append(
                DesignEntry(
                    design_index=start + len(entries),
                    task="static",
                    block=0,
                    posture=(float(x), float(y)),
                    perturbed=True,
                    angle=float(angle),
                    wait=wait,
                )
            )
    return entries


def _block_angles(task: DynamicTask, rng: np.random.Generator) -> list[np.ndarray] | None:
    """Angles of each block drawn up front (tiled case), or None (each angle once per block)."""
    angles = task.angles_rad
    if task.perturbed_per_block == angles.size:
        return None
    tiled = rng.permutation(np.tile(angles, task.n_perturbed // angles.size))
    k = task.perturbed_per_block
    return [tiled[b * k : (b + 1) * k] for b in range(task.blocks)]


def _dynamic_entries(task: DynamicTask, rng: np.random.Generator, start: int) -> list[DesignEntry]:
    per_block = _block_angles(task, rng)
    plan: list[tuple[int, float]] = []
    for block in range(task.blocks):
        slots = np.full(task.trials_per_block, np.nan)
        where = rng.choice(task.trials_per_block, size=task.perturbed_per_block, replace=False)
        slots[where] = rng.permutation(task.angles_rad) if per_block is None else per_block[block]
        plan += [(block, float(a)) for a in slots]
    waits = rng.uniform(*task.wait_at_start, size=len(plan))
    return [
        DesignEntry(
            design_index=start + i,
            task="dynamic",
            block=block,
            posture=None,
            perturbed=not math.isnan(angle),
            angle=math.nan if math.isnan(angle) else angle,
            wait=float(wait),
        )
        for i, ((block, angle), wait) in enumerate(zip(plan, waits, strict=True))
    ]


def draw_trial_list(spec: ProtocolSpec, seed: int | None = None) -> list[DesignEntry]:
    """Draw the trial list of a protocol (see the module docstring for the rules).

    Parameters
    ----------
    spec : ProtocolSpec
        A validated protocol (its sections match its tasks).
    seed : int, optional
        Seed of ``numpy.random.default_rng``; default ``spec.seed``.

    Returns
    -------
    list of DesignEntry
        All tasks in ``spec.tasks`` order, ``design_index`` 0..N-1.

    Raises
    ------
    ValueError
        No seed given and the protocol has none (see :func:`resolve_seed`).
    """
    if seed is None:
        seed = spec.seed
    if seed is None:
        raise ValueError("no seed: give one or draw one with resolve_seed(spec) and store it")
    if not 0 <= seed <= SEED_MAX:
        raise ValueError(f"seed must be in [0, 2**63 - 1], got {seed}")
    rng = np.random.default_rng(seed)
    entries: list[DesignEntry] = []
    for name in spec.tasks:
        if name == "static":
            if spec.static is None:
                raise ValueError("the protocol lists the static task but has no static section")
            entries += _static_entries(spec.static, rng, len(entries))
        else:
            if spec.dynamic is None:
                raise ValueError("the protocol lists the dynamic task but has no dynamic section")
            entries += _dynamic_entries(spec.dynamic, rng, len(entries))
    return entries


def trial_list_table(entries: list[DesignEntry]) -> dict[str, np.ndarray]:
    """The trial list as columns (one array per field, e.g. HDF5 datasets).

    Returns
    -------
    dict of str to ndarray
        ``design_index`` (int64), ``task`` (``"S8"`` bytes), ``block``
        (int64), ``posture`` (float64, (N, 2), NaN for none), ``perturbed``
        (bool), ``angle`` (float64, rad, NaN unperturbed), ``wait`` (float64, s).
    """
    n = len(entries)
    posture = np.full((n, 2), np.nan)
    for i, e in enumerate(entries):
        if e.posture is not None:
            posture[i] = e.posture
    return {
        "design_index": np.array([e.design_index for e in entries], dtype=np.int64),
        "task": np.array([e.task.encode("ascii") for e in entries], dtype=TASK_DTYPE),
        "block": np.array([e.block for e in entries], dtype=np.int64),
        "posture": posture,
        "perturbed": np.array([e.perturbed for e in entries], dtype=bool),
        "angle": np.array([e.angle for e in entries], dtype=np.float64),
        "wait": np.array([e.wait for e in entries], dtype=np.float64),
    }


def _task_name(value: bytes | str) -> TaskName:
    text = value.decode("ascii") if isinstance(value, bytes) else str(value)
    if text not in ("static", "dynamic"):
        raise ValueError(f"unknown task {text!r} in the trial list table")
    return text  # type: ignore[return-value]


def trial_list_from_table(table: dict[str, np.ndarray]) -> list[DesignEntry]:
    """Rebuild the trial list from :func:`trial_list_table` columns.

    Accepts anything indexable by column name giving arrays (a dict, an
    HDF5 group read with ``[()]``); ``task`` may be bytes or str.

    Raises
    ------
    ValueError
        A column is missing, the columns differ in length, or a task is unknown.
    """
    missing = [c for c in TABLE_COLUMNS if c not in table]
    if missing:
        raise ValueError(f"trial list table lacks the columns {', '.join(missing)}")
    cols = {c: np.asarray(table[c]) for c in TABLE_COLUMNS}
    n = len(cols["design_index"])
    if any(len(v) != n for v in cols.values()) or cols["posture"].shape != (n, 2):
        raise ValueError("trial list table columns differ in length (posture must be (N, 2))")
    posture = cols["posture"]
    entries = []
    for i in range(n):
        p = posture[i]
        angle = float(cols["angle"][i])
        entries.append(
            DesignEntry(
                design_index=int(cols["design_index"][i]),
                task=_task_name(cols["task"][i]),
                block=int(cols["block"][i]),
                posture=None if np.isnan(p).all() else (float(p[0]), float(p[1])),
                perturbed=bool(cols["perturbed"][i]),
                angle=math.nan if math.isnan(angle) else angle,
                wait=float(cols["wait"][i]),
            )
        )
    return entries


__all__ = [
    "TABLE_COLUMNS",
    "TASK_DTYPE",
    "DesignEntry",
    "draw_trial_list",
    "resolve_seed",
    "trial_list_from_table",
    "trial_list_table",
]
