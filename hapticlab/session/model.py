"""In-memory model of a hapticlab session file (format version 1).

Everything is in SI units: metres, newtons, seconds, radians, kilograms.
The on-disk layout is documented in ``docs/data-format.md``; this module only
holds the decoded values. Readers build these objects, writers consume them.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

FORMAT_NAME = "hapticlab.session"
FORMAT_VERSION = 1

BLOSC_FILTER_ID = 32001
"""HDF5's registered id of the Blosc filter (hdf5plugin provides it)."""

COMPRESSION: dict = {"compression": BLOSC_FILTER_ID, "compression_opts": (0, 0, 0, 0, 5, 1, 5)}
"""HDF5 filters of the numeric datasets that grow with the session (trial samples, raw
streams, loop timing): Blosc with zstd at level 5 and the byte shuffle (the options are
``hdf5plugin.Blosc(cname="zstd", clevel=5, shuffle=SHUFFLE)``'s), before the Fletcher32
checksum, which HDF5 applies last (it covers the compressed bytes on disk). Chosen for
its cost: cheaper to write and faster to read than the uncompressed file, see
``docs/data-format.md``. Readers must have the filter registered (``import hdf5plugin``,
done by :mod:`hapticlab.session.reader`); HDF5 records the filters per dataset, so
uncompressed files of the same format version read as before."""
TASKS = ("static", "dynamic")
MODES = ("admittance", "position")


@dataclass
class Apparatus:
    """Admittance and handle parameters of the manipulandum (eq 25-26).

    Attributes
    ----------
    M_adm : (2, 2) array
        Admittance inertia in kg.
    D_adm : (2, 2) array
        Admittance damping in N s/m.
    M_handle : (2, 2) array
        Inertia of the handle above the force sensor in kg.
    force_delay_s : float
        How far ``f_sensor`` lags ``x``, s: the force sensor's group delay
        (its filter or averaging and latency). The analysis advances the
        force by it; 0 for files that do not store it.
    """

    M_adm: np.ndarray
    D_adm: np.ndarray
    M_handle: np.ndarray
    force_delay_s: float = 0.0


@dataclass
class ArmGeometry:
    """Participant's arm geometry.

    Attributes
    ----------
    l1, l2 : float
        Upper-arm and forearm lengths in m.
    shoulder : (2,) array
        Shoulder position in the apparatus frame in m. The analysis works in the
        shoulder frame (origin in the shoulder joint, eq 21-22):
        ``x_shoulder = x_apparatus - shoulder``.
    """

    l1: float
    l2: float
    shoulder: np.ndarray


@dataclass
class Trial:
    """One trial record.

    Attributes
    ----------
    task : str
        ``"static"`` or ``"dynamic"``.
    index : int
        Execution order within the task (the ``NNNN`` of the group name).
    x : (N, 2) array
        Handle position in the apparatus frame in m.
    f_sensor : (N, 2) array
        Horizontal force of the handle on the sensor in N.
    u_pert : (N, 2) array
        Commanded perturbation force in N (zeros where none).
    perturbed : bool
    onset : int
        Sample index of the perturbation start, -1 if none.
    angle : float
        Perturbation angle in rad, NaN if none.
    mode : str
        ``"admittance"`` or ``"position"``.
    block : int
    posture : (2,) array or None
        Static trials: the posture in the apparatus frame in m.
    twin : int or None
        Simulation only: index of the unperturbed twin trial in the same task.
    aborted : bool
        Aborted attempt (kept in the file, skipped by the analysis).
    abort_reason : str
    design_index : int or None
        Place of the trial in the drawn trial list, when the writer knew it.
    K_q_truth, D_q_truth : (N, 2, 2) arrays or None
        Simulation only: joint stiffness (N m/rad) and damping (N m s/rad)
        along the trial.
    """

    task: str
    index: int
    x: np.ndarray
    f_sensor: np.ndarray
    u_pert: np.ndarray
    perturbed: bool
    onset: int
    angle: float
    mode: str
    block: int = 0
    posture: np.ndarray | None = None
    twin: int | None = None
    aborted: bool = False
    abort_reason: str = ""
    design_index: int | None = None
    K_q_truth: np.ndarray | None = None
    D_q_truth: np.ndarray | None = None

    @property
    def name(self) -> str:
        """HDF5 group path of the trial, e.g. ``/dynamic/trials/0007``."""
        return f"/{self.task}/trials/{self.index:04d}"

    @property
    def n_samples(self) -> int:
        return int(self.x.shape[0])


@dataclass
class Session:
    """A whole session: metadata and the trials of both tasks.

    Attributes
    ----------
    sample_rate_hz : float
    participant_id : str
    created : str
        ISO 8601 creation time.
    apparatus : Apparatus
    arm : ArmGeometry
    static, dynamic : list of Trial
        In execution order; aborted attempts included (see ``Trial.aborted``).
    pi_truth : (3,) array or None
        Simulation only: base inertial parameters (eq 12) in kg m^2.
    path : str
        File the session was read from ('' for an in-memory session).
    warnings : list of str
        One line each the caller should show, e.g. that the file's run is
        still marked ``running`` (its writer may be going or was killed).
    """

    sample_rate_hz: float
    participant_id: str
    created: str
    apparatus: Apparatus
    arm: ArmGeometry
    static: list[Trial] = field(default_factory=list)
    dynamic: list[Trial] = field(default_factory=list)
    pi_truth: np.ndarray | None = None
    path: str = ""
    warnings: list[str] = field(default_factory=list)

    @property
    def dt(self) -> float:
        """Sample period in s."""
        return 1.0 / self.sample_rate_hz

    def trials(self, task: str, *, include_aborted: bool = False) -> list[Trial]:
        """Trials of ``task`` in execution order, aborted ones left out by default."""
        trials = self.static if task == "static" else self.dynamic
        return [t for t in trials if include_aborted or not t.aborted]

    def trial(self, task: str, index: int) -> Trial:
        """The trial with execution index ``index`` in ``task``."""
        for t in self.static if task == "static" else self.dynamic:
            if t.index == index:
                return t
        raise KeyError(f"no trial {index} in task {task!r}")


class SessionFormatError(ValueError):
    """A session file that does not follow the format.

    The message names the file, and where known the trial group and dataset.
    """

    def __init__(self, path: str, message: str, *, trial: str = "", dataset: str = ""):
        self.path = str(path)
        self.trial = trial
        self.dataset = dataset
        where = self.path
        if trial:
            where += f": trial {trial}"
        if dataset:
            where += f", dataset '{dataset}'"
        super().__init__(f"{where}: {message}")
