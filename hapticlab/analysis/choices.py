"""The analysis's named choices and defaults, importable without numpy or scipy.

The command line offers these before it imports the analysis (``hapticlab
--help`` stays fast); the analysis modules take them from here, so there is one
list of each.

Isolation methods
-----------------
:data:`ISOLATION_METHODS` is the :class:`hapticlab.registry.Registry` of the
isolation methods of the unperturbed movement (``docs/analysis.md``). Every
method is a function with one signature,
``method(ct: ConditionedTask, context: IsolationContext) -> Isolation``
(:mod:`hapticlab.analysis.isolation`). Its built-in entries are
``"module:function"`` strings, imported only when the method runs; what each
method needs is data beside it (:class:`MethodInfo`, read with
:func:`method_info`), so the command line, the pipeline and the validation
report ask the registry instead of naming methods. A lab adds a method
without editing hapticlab through the entry-point group
``hapticlab.isolation_methods`` (an entry point's method needs nothing
special: no cut-offs, one pass) or at run time with
``ISOLATION_METHODS.add(name, function, **info)``.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

from hapticlab.registry import Registry

ISOLATION_METHODS = Registry("isolation method", group="hapticlab.isolation_methods")
"""Isolation methods of the unperturbed movement of the dynamic task."""

ORIGINS = ("paper", "baseline", "hapticlab", "simulation", "lab")
"""Where a method comes from: the paper's own (FJI), the paper's baselines
(section 3.1.3), hapticlab's (issue 7), simulation only, or a lab's plug-in."""


@dataclass(frozen=True)
class MethodInfo:
    """What an isolation method needs and how it is shown, known without importing it.

    Attributes
    ----------
    label : str
        Name in tables and figures.
    origin : str
        One of :data:`ORIGINS`; the validation report compares the
        ``hapticlab`` methods with the better of the paper's FJI and GOM.
    help : str
        One phrase for the command line's help.
    needs_unperturbed : bool
        Uses the task's unperturbed trials (ESDs of eq 23-24, a mean jerk).
    needs_null_trials : bool
        Uses the session's null trials, so the context must carry the session
        and the estimation interval (:mod:`hapticlab.analysis.null_trials`).
    needs_twins : bool
        Uses the simulated unperturbed twins (simulation only).
    highpass : bool
        Isolates with a per-axis high-pass, so it has cut-offs; on null trials
        it runs with the perturbed trials' cut-offs.
    fixed_cutoffs : bool
        Accepts fixed cut-offs instead of choosing its own (``--cutoff``).
    refines_with_estimate : bool
        Iterates with the impedance estimate: the context carries ``pi`` and
        a function that estimates D, K from an isolation (eq 36-38).
    keep_after_s : float
        Record kept past the dynamic estimation interval, in s (a model's
        response beyond it).
    rerun_replicates : int or None
        Replicates of the re-isolating bootstrap unless told otherwise, for a
        method whose isolation is expensive (mfji: 40, about 2 s of CPU each
        on a paper-sized session); None: :data:`DEFAULT_N_BOOT_RERUN`.
    """

    label: str
    origin: str = "lab"
    help: str = ""
    needs_unperturbed: bool = False
    needs_null_trials: bool = False
    needs_twins: bool = False
    highpass: bool = False
    fixed_cutoffs: bool = False
    refines_with_estimate: bool = False
    keep_after_s: float = 0.0
    rerun_replicates: int | None = None


MODEL_HORIZON_S = 0.2
"""mfji: the estimated model's response simulated past the estimation interval, in s."""

_FJI = {"needs_unperturbed": True, "highpass": True}
ISOLATION_METHODS.builtin(
    "fji",
    "hapticlab.analysis.isolation:isolate_fji",
    label="FJI",
    origin="paper",
    help="feedback jerk isolation, the paper's",
    fixed_cutoffs=True,
    **_FJI,
)
ISOLATION_METHODS.builtin(
    "rfji",
    "hapticlab.analysis.residual_jerk:isolate_rfji",
    label="rFJI",
    origin="hapticlab",
    help="FJI on the jerk minus the mean unperturbed jerk",
    fixed_cutoffs=True,
    **_FJI,
)
ISOLATION_METHODS.builtin(
    "afji",
    "hapticlab.analysis.adaptive:isolate_afji",
    label="aFJI",
    origin="hapticlab",
    help="FJI, or rfji on the axes where null trials show FJI leaking the movement",
    needs_null_trials=True,
    **_FJI,
)
ISOLATION_METHODS.builtin(
    "mfji",
    "hapticlab.analysis.model_corrected:isolate_mfji",
    label="mFJI",
    origin="hapticlab",
    help="afji with the high-pass distortion of the estimated model's response removed, "
    "docs/residual-jerk-isolation.md",
    needs_null_trials=True,
    fixed_cutoffs=True,
    refines_with_estimate=True,
    keep_after_s=MODEL_HORIZON_S,
    rerun_replicates=40,
    **_FJI,
)
ISOLATION_METHODS.builtin(
    "gom",
    "hapticlab.analysis.isolation:isolate_gom",
    label="GOM",
    origin="baseline",
    help="Gomi & Kawato's averaged unbiased dynamics",
)
ISOLATION_METHODS.builtin(
    "erd",
    "hapticlab.analysis.isolation:isolate_erd",
    label="ERD",
    origin="baseline",
    help="Erden & Billard's constant state at onset",
)
ISOLATION_METHODS.builtin(
    "twin",
    "hapticlab.analysis.isolation:isolate_twin",
    label="twin (exact isolation)",
    origin="simulation",
    help="the simulated unperturbed twin, simulation only",
    needs_twins=True,
)

ISOLATION_METHODS.builtin(
    "jfit",
    "hapticlab.analysis.joint_fit:isolate_jfit",
    label="jfit",
    origin="hapticlab",
    help="mfji plus a per-trial ramp of the unperturbed torque fitted jointly with D, K, "
    "docs/analysis.md",
    needs_null_trials=True,
    fixed_cutoffs=True,
    refines_with_estimate=True,
    keep_after_s=MODEL_HORIZON_S,
    **_FJI,
)

_INFO_KEYS = frozenset(f.name for f in fields(MethodInfo))


def method_info(name: str, where: str = "") -> MethodInfo:
    """What method ``name`` needs (:class:`MethodInfo`), without importing it.

    Raises
    ------
    hapticlab.registry.UnknownChoiceError
        If no method of that name is registered; the message lists the known ones.
    ValueError
        If the method was registered with metadata :class:`MethodInfo` does not know.
    """
    info = dict(ISOLATION_METHODS.entry(name, where).info)
    unknown = sorted(set(info) - _INFO_KEYS)
    if unknown:
        raise ValueError(
            f"isolation method {name!r} is registered with unknown metadata {unknown}; "
            f"known: {', '.join(sorted(_INFO_KEYS))}"
        )
    info.setdefault("label", name)
    return MethodInfo(**info)


def check_fixed_cutoffs(method: str) -> None:
    """ValueError if ``method`` has a high-pass that chooses its own cut-offs (afji).

    Methods without a high-pass ignore fixed cut-offs.
    """
    info = method_info(method)
    if info.highpass and not info.fixed_cutoffs:
        fixed = [m for m in ISOLATION_METHODS.names() if method_info(m).fixed_cutoffs]
        raise ValueError(
            f"{method} chooses its cut-offs; fixed cut-offs need one of {', '.join(fixed)}"
        )


def methods_help() -> str:
    """One line describing every registered method, for the command line's help."""
    helps = {name: method_info(name).help for name in ISOLATION_METHODS.names()}
    return "; ".join(f"{name}: {text}" if text else name for name, text in helps.items())


DEFAULT_METHOD = "fji"
"""Isolation method unless told otherwise (the paper's)."""

STATIC_REFERENCES = ("onset", "twin")
"""Unperturbed reference of the static task: the state at onset (the stages
hold the posture) or, in simulation, the unperturbed twin."""

SOLVERS = ("nlls", "closed_form")
"""Solutions of eq 38: the reported one (the other is the cross-check)."""
DEFAULT_SOLVER = "nlls"

FORCE_SOURCES = ("admittance", "sensor")
"""Where the measured external force of admittance-mode trials comes from:
``sensor`` the force sensor, ``-(f_sensor + M_handle xdd)`` (the default);
``admittance`` eq 25-26 on the measured kinematics (the paper's), exact only if
the apparatus renders the admittance exactly."""
DEFAULT_FORCE_SOURCE = "sensor"

DEFAULT_N_BOOT = 1000
"""Bootstrap replicates unless told otherwise."""
DEFAULT_LEVEL = 0.95
"""Confidence level of the percentile intervals."""
DEFAULT_SEED = 0
"""Seed of the replicate draws (reproducible intervals)."""

BOOTSTRAP_ISOLATIONS = ("rerun", "fixed")
"""What the bootstrap does with the isolation of the unperturbed movement:
``rerun`` re-runs it in every replicate (its error is in the intervals;
:mod:`hapticlab.analysis.reisolation`), ``fixed`` holds it fixed (fast, but
the intervals leave the isolation's error out; :mod:`hapticlab.analysis.bootstrap`)."""
DEFAULT_BOOTSTRAP_ISOLATION = "rerun"
DEFAULT_N_BOOT_RERUN = 200
"""Replicates of the re-isolating bootstrap unless told otherwise (each one
isolates again; 200 percentile replicates place the 2.5 % bounds within
about a fifth of a standard error)."""


def default_n_boot(isolation: str = DEFAULT_BOOTSTRAP_ISOLATION, method: str | None = None) -> int:
    """Bootstrap replicates unless told otherwise.

    1000 with the isolation fixed; re-isolating, the method's
    ``MethodInfo.rerun_replicates`` or 200 (:data:`DEFAULT_N_BOOT_RERUN`).
    """
    if isolation != "rerun":
        return DEFAULT_N_BOOT
    own = method_info(method).rerun_replicates if method is not None else None
    return DEFAULT_N_BOOT_RERUN if own is None else int(own)
