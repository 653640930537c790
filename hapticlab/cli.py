"""Command line: ``hapticlab analyze``, ``simulate``, ``demo``, ``run``, ``devices``, ...

Exit status: 0 on success, 2 on bad input (a session file that does not follow
the format, an impossible analysis setting, a bad protocol or rig file), with
a one-line message on stderr and no traceback.

The analysis, HDF5 and plotting libraries are imported by the commands that
need them, not by this module, so that ``hapticlab --help`` and
``--version`` answer at once.
"""

from __future__ import annotations

import argparse
import importlib
import json
import math
import sys
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from hapticlab import design
from hapticlab.analysis.choices import (
    BOOTSTRAP_ISOLATIONS,
    DEFAULT_BOOTSTRAP_ISOLATION,
    DEFAULT_FORCE_SOURCE,
    DEFAULT_LEVEL,
    DEFAULT_METHOD,
    DEFAULT_N_BOOT,
    DEFAULT_N_BOOT_RERUN,
    DEFAULT_SEED,
    DEFAULT_SOLVER,
    FORCE_SOURCES,
    ISOLATION_METHODS,
    SOLVERS,
    default_n_boot,
    method_info,
    methods_help,
)
from hapticlab.registry import UnknownChoiceError


def _lazy(module: str, name: str) -> Callable:
    """``module.name`` as a function that imports ``module`` on its first call."""

    def call(*args, **kwargs):
        return getattr(importlib.import_module(module), name)(*args, **kwargs)

    call.__name__ = call.__qualname__ = name
    return call


AnalysisConfig = _lazy("hapticlab.analysis.pipeline", "AnalysisConfig")
analyze_session = _lazy("hapticlab.analysis.pipeline", "analyze_session")
session_intervals = _lazy("hapticlab.analysis.reisolation", "session_intervals")
mean_sd = _lazy("hapticlab.analysis.metrics", "mean_sd")
bootstrap_note = _lazy("hapticlab.analysis.summary", "bootstrap_note")
json_safe = _lazy("hapticlab.analysis.summary", "json_safe")
result_summary = _lazy("hapticlab.analysis.summary", "result_summary")
read_session = _lazy("hapticlab.session", "read_session")


EXIT_BAD_INPUT = 2

PARAMETERS = ("pi1", "pi2", "pi3", "D11", "D12", "D21", "D22", "K11", "K12", "K21", "K22")
UNITS = {"pi": "kg m^2", "D": "N m s/rad", "K": "N m/rad"}


class InputError(Exception):
    """Bad input the user can fix; reported without a traceback."""


def _flat(summary: dict, key: str) -> np.ndarray:
    """The 10 parameters (pi, D, K) of a summary entry as one vector."""
    if key == "sd":
        return np.concatenate(
            [np.asarray(summary["pi_se"]), np.ravel(summary["D_q_sd"]), np.ravel(summary["K_q_sd"])]
        )
    src = summary if key == "est" else summary[key]
    parts = [src["pi"], src["D_q"], src["K_q"]]
    sizes = (3, 4, 4)
    return np.concatenate(
        [
            np.full(n, np.nan) if p is None else np.ravel(np.asarray(p, dtype=float))
            for p, n in zip(parts, sizes, strict=True)
        ]
    )


def _flat_ci(summary: dict) -> np.ndarray | None:
    """The bootstrap intervals of the 11 parameters as (11, 2) [lower, upper]; None without."""
    if "pi_ci" not in summary:
        return None
    return np.concatenate(
        [
            np.asarray(summary["pi_ci"], dtype=float),
            np.asarray(summary["D_ci"], dtype=float).reshape(4, 2),
            np.asarray(summary["K_ci"], dtype=float).reshape(4, 2),
        ]
    )


def _fmt(value: float, digits: int = 4) -> str:
    if value is None or not math.isfinite(value):
        return "-"
    return f"{value:.{digits}g}"


def _fmt_nae(value: float, digits: int = 2) -> str:
    return "-" if value is None or not math.isfinite(value) else f"{value:.{digits}f}"


def _fmt_spread(value: float) -> str:
    """A spread; "n/a" where it is zero or undefined (one window, one trial)."""
    if value is None or not math.isfinite(value) or value <= 0.0:
        return "n/a"
    return _fmt(value, 2)


def _warning_lines(summary: dict, prefix: str = "") -> list[str]:
    """The ``warnings:`` block of a summary (nothing without warnings)."""
    warnings = summary.get("warnings") or []
    if not warnings:
        return []
    return ["", f"{prefix}warnings:"] + [f"  - {w['message']} [{w['code']}]" for w in warnings]


def format_single(summary: dict) -> str:
    """Text table of one analysis: estimate, spread, bootstrap interval, truth, NAE if known."""
    lines = [
        f"session      {summary['session']}",
        f"participant  {summary['participant']}",
        f"method       {summary['method']} (solver {summary['solver']}, "
        f"cross-check {summary['solver_cross_check']:.1e})",
        f"static task  {summary['n_static_trials']} perturbed trials, "
        f"T_est = {summary['T_est_static_s'] * 1e3:.0f} ms",
        f"dynamic task {summary['n_dynamic_perturbed']} perturbed trials, "
        f"{summary['n_windows']} windows of {summary['window_trials']}, "
        f"T_est = {summary['T_est_dynamic_s'] * 1e3:.0f} ms",
    ]
    cut = summary["cutoff_hz"]
    if cut[0] is not None:
        lines.append(f"cut-offs     f_c,HP = [{cut[0]:.2f}, {cut[1]:.2f}] Hz")
    has_truth = "truth" in summary
    est, sd = _flat(summary, "est"), _flat(summary, "sd")
    ci = _flat_ci(summary)
    header = f"{'':6}{'estimate':>11}{'SD':>10}"
    if ci is not None:
        header += f"  {summary['bootstrap']['level'] * 100:g} % interval".ljust(24)
    if has_truth:
        truth, nae = _flat(summary, "truth"), _flat(summary, "nae")
        header += f"{'truth':>11}{'NAE %':>8}"
    lines += ["", header + "   unit"]
    for i, name in enumerate(PARAMETERS):
        row = f"{name:6}{_fmt(est[i]):>11}{_fmt_spread(sd[i]):>10}"
        if ci is not None:
            row += f"  [{_fmt(ci[i, 0])}, {_fmt(ci[i, 1])}]".ljust(24)
        if has_truth:
            row += f"{_fmt(truth[i]):>11}{_fmt_nae(nae[i]):>8}"
        lines.append(row + f"   {UNITS[name.rstrip('0123456789')]}")
    lines.append("(SD: standard error for pi; SD over sliding windows for D and K)")
    if has_truth and summary["truth"]["D_q"] is None:
        lines.append("(truth: the file holds the arm's true pi only, no true D, K: '-')")
    note = bootstrap_note(summary)
    if note is not None:
        lines.append(f"({note})")
    if "nrmse" in summary:
        n = summary["nrmse"]
        lines += [
            "",
            "NRMSE of the variational dynamics (eq 42), % mean (SD) over trials:",
            "  "
            + "  ".join(f"{k} {n[k][0]:.2f} ({n[k][1]:.2f})" for k in ("x", "xd", "xdd", "u_ext")),
        ]
    lines += _warning_lines(summary)
    return "\n".join(lines)


def format_group(summaries: Sequence[dict]) -> str:
    """One row per participant and the cross-participant mean (SD), as Table 3."""
    head = f"{'participant':14}" + "".join(f"{p:>17}" for p in PARAMETERS)
    lines = [head]
    means = np.array([_flat(s, "est") for s in summaries])
    sds = np.array([_flat(s, "sd") for s in summaries])
    for s, m, d in zip(summaries, means, sds, strict=True):
        lines.append(
            f"{s['participant'][:14]:14}"
            + "".join(f"{_fmt(a):>9} ({_fmt_spread(b):>5})" for a, b in zip(m, d, strict=True))
        )
    lines.append(
        f"{'Mean':14}"
        + "".join(
            f"{_fmt(a):>9} ({_fmt(b, 2):>5})"
            for a, b in zip(means.mean(0), sds.mean(0), strict=True)
        )
    )
    between = mean_sd(means)[1]
    lines.append(f"{'between SD':14}" + "".join(f"{_fmt(b):>17}" for b in between))
    lines.append(
        "(within-participant SD: standard error for pi, SD over windows for D, K; "
        "Mean: mean of means (mean of SDs), as the paper's Table 3)"
    )
    for s in summaries:
        lines += _warning_lines(s, f"{s['participant']} ({s['session']}) ")
    return "\n".join(lines)


def _config(args: argparse.Namespace) -> AnalysisConfig:
    cutoff = None if args.cutoff is None else np.asarray(args.cutoff, dtype=float)
    # a report sweeps T_est (Figure 12): keep 400 ms after every onset
    keep = max(0.4, args.t_est_static, args.t_est_dynamic) if args.report else None
    try:
        return AnalysisConfig(
            method=args.method,
            T_est_static=args.t_est_static,
            T_est_dynamic=args.t_est_dynamic,
            window_trials=args.window_trials,
            solver=args.solver,
            cutoff_hz=cutoff,
            keep_s=keep,
            external_force=args.external_force,
        )
    except ValueError as exc:  # UnknownChoiceError too: it lists the allowed values
        raise InputError(str(exc)) from exc


def _analyze_file(
    path: str,
    config: AnalysisConfig,
    report: Path | None,
    n_boot: int = DEFAULT_N_BOOT,
    ci_level: float = DEFAULT_LEVEL,
    boot_seed: int = DEFAULT_SEED,
    boot_isolation: str = DEFAULT_BOOTSTRAP_ISOLATION,
    boot_workers: int = 1,
) -> dict:
    from hapticlab.session import SessionFormatError

    try:
        if str(path).lower().endswith(".nwb"):
            session = _read_nwb(path)
        else:
            session = read_session(path, with_truth=False)
        for warning in session.warnings:
            print(warning, file=sys.stderr)
        result = analyze_session(session, config)
        boot = session_intervals(
            result, n_boot, ci_level, boot_seed, boot_isolation, workers=boot_workers
        )
    except SessionFormatError as exc:
        raise InputError(str(exc)) from exc
    except ValueError as exc:
        raise InputError(f"{path}: {exc}") from exc
    summary = result_summary(result, n_boot=n_boot, bootstrap=boot)
    if report is not None:
        from hapticlab.analysis.report import write_report

        # intervals computed once; n_boot only records a bootstrap skipped for too few trials
        write_report(result, report, n_boot=n_boot, bootstrap=boot)
    return summary


def _read_nwb(path: str):
    """The session of an NWB export (``hapticlab export``); InputError without pynwb."""
    from hapticlab.session.nwb import NWBUnavailableError, read_nwb

    try:
        return read_nwb(path)  # with the truth: the summary cannot read it by path from NWB
    except NWBUnavailableError as exc:
        raise InputError(f"{path}: {exc}") from exc


def cmd_export(args: argparse.Namespace) -> int:
    """Export a session file to NWB (``docs/nwb.md``)."""
    import time

    from hapticlab.session import SessionFormatError
    from hapticlab.session.nwb import NWBUnavailableError, export_nwb

    t0 = time.perf_counter()
    try:
        out = export_nwb(
            args.session,
            args.nwb,
            age=args.age,
            sex=args.sex,
            experimenter=args.experimenter,
            institution=args.institution,
            overwrite=args.overwrite,
        )
    except NWBUnavailableError as exc:
        raise InputError(str(exc)) from exc
    except FileExistsError as exc:
        raise InputError(f"{args.nwb} exists (use --overwrite)") from exc
    except SessionFormatError as exc:
        raise InputError(str(exc)) from exc
    except ValueError as exc:
        raise InputError(f"{args.session}: {exc}") from exc
    print(f"NWB file written to {out} ({time.perf_counter() - t0:.1f} s)")
    if args.age is None:
        print("note: no --age; NWB's inspector counts a subject without age as critical")
    return 0


def cmd_info(args: argparse.Namespace) -> int:
    """What a session file holds (``hapticlab.session.info``)."""
    from hapticlab.session.info import format_info, session_info
    from hapticlab.session.model import SessionFormatError

    try:
        info = session_info(args.session)
    except SessionFormatError as exc:
        raise InputError(str(exc)) from exc
    print(json.dumps(info, indent=2) if args.json else format_info(info))
    return 0


def _add_info_parser(sub) -> None:
    p = sub.add_parser(
        "info", help="what a session file holds: participant, protocol, trials, timing, status"
    )
    p.add_argument("session", metavar="SESSION.h5")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=cmd_info)


def _add_export_parser(sub) -> None:
    p = sub.add_parser("export", help="export a session file to NWB (docs/nwb.md)")
    p.add_argument("session", metavar="SESSION.h5")
    p.add_argument("--nwb", required=True, metavar="OUT.nwb", help="NWB file to write")
    p.add_argument(
        "--age",
        metavar="ISO8601",
        help="participant's age, e.g. P27Y or a range P18Y/P30Y (the session file has none)",
    )
    p.add_argument("--sex", choices=("M", "F", "U", "O"), default="U", help="default U")
    p.add_argument("--experimenter", action="append", metavar="NAME", help="repeatable")
    p.add_argument("--institution")
    p.add_argument("--overwrite", action="store_true")
    p.set_defaults(func=cmd_export)


def _own_replicates() -> str:
    """ ", 40 for mfji": the methods whose re-isolating bootstrap has its own default."""
    own = {m: method_info(m).rerun_replicates for m in ISOLATION_METHODS.names()}
    return "".join(f", {n} for {m}" for m, n in own.items() if n is not None)


def _check_bootstrap(args: argparse.Namespace) -> None:
    if args.bootstrap is None:
        args.bootstrap = default_n_boot(args.bootstrap_isolation, args.method)
    if args.bootstrap < 0 or args.bootstrap == 1:
        raise InputError(f"--bootstrap must be 0 (off) or at least 2, got {args.bootstrap}")
    if not 0.0 < args.ci_level < 1.0:
        raise InputError(f"--ci-level must be between 0 and 1, got {args.ci_level}")


STUDY_SESSIONS = ("sub-*/ses-*/*.h5", "sub-*/*.h5")
"""Where a study folder keeps its session files (a BIDS-like layout, docs/analysis.md)."""


def study_sessions(folder: Path) -> list[tuple[str, Path]]:
    """The session files of a study folder as ``(label, path)``, in participant order.

    The layout is ``sub-XX/ses-YY/*.h5`` (or ``sub-XX/*.h5``) with a
    ``participants.tsv`` whose ``participant_id`` column lists the ``sub-XX``
    folders: its order is the order of the rows; a folder it does not list is
    an error, as is a listed participant without a session file. The label is
    ``sub-XX``, or ``sub-XX/ses-YY`` for a participant with several sessions.
    """
    files = sorted({p for pattern in STUDY_SESSIONS for p in folder.glob(pattern)})
    if not files:
        raise InputError(f"{folder}: no session files (sub-XX/ses-YY/*.h5) in the study folder")
    by_sub: dict[str, list[Path]] = {}
    for path in files:
        sub = path.relative_to(folder).parts[0]
        by_sub.setdefault(sub, []).append(path)
    order = sorted(by_sub)
    table = folder / "participants.tsv"
    if table.exists():
        rows = [line.split("\t") for line in table.read_text().splitlines() if line.strip()]
        header = [h.strip() for h in rows[0]] if rows else []
        if "participant_id" not in header:
            raise InputError(f"{table}: no participant_id column")
        col = header.index("participant_id")
        listed = [r[col].strip() for r in rows[1:] if len(r) > col]
        unlisted = sorted(set(by_sub) - set(listed))
        if unlisted:
            raise InputError(f"{table} does not list {', '.join(unlisted)}")
        missing = [p for p in listed if p not in by_sub]
        if missing:
            raise InputError(f"{folder}: no session file of {', '.join(missing)}")
        order = listed
    out = []
    for sub in order:
        for path in by_sub[sub]:
            several = len(by_sub[sub]) > 1 and len(path.relative_to(folder).parts) > 2
            label = f"{sub}/{path.parent.name}" if several else sub
            out.append((label, path))
    return out


def _session_list(names: Sequence[str]) -> list[tuple[str | None, str]]:
    """Session files of the command line, a study folder expanded to its sessions."""
    out: list[tuple[str | None, str]] = []
    for name in names:
        if Path(name).is_dir():
            out += [(label, str(path)) for label, path in study_sessions(Path(name))]
        else:
            out.append((None, name))
    return out


def cmd_analyze(args: argparse.Namespace) -> int:
    from hapticlab.console import progress
    from hapticlab.parallel import SchedulerUnavailable, map_unordered, open_executor

    _check_bootstrap(args)
    if args.workers < 1:
        raise InputError(f"--workers must be at least 1, got {args.workers}")
    config = _config(args)
    sessions = _session_list(args.sessions)
    jobs = []
    for i, (_, path) in enumerate(sessions):
        report = None
        if args.report is not None:
            report = Path(args.report)
            if len(sessions) > 1:
                report = report / f"{i:02d}_{Path(path).stem}"
        jobs.append(
            (
                path,
                config,
                report,
                args.bootstrap,
                args.ci_level,
                args.bootstrap_seed,
                args.bootstrap_isolation,
                args.workers if len(sessions) == 1 else 1,  # one file: workers for replicates
            )
        )
    results: list = [None] * len(jobs)
    try:
        with (
            open_executor(args.scheduler) as executor,
            progress(
                len(jobs), "analysing", sys.stderr, bar=None if len(jobs) > 1 else False
            ) as advance,
        ):
            file_workers = args.workers if len(jobs) > 1 else 1
            done = map_unordered(_analyze_file, jobs, workers=file_workers, executor=executor)
            for i, result in done:
                if isinstance(result, InputError):
                    raise result
                if isinstance(result, BaseException):
                    raise InputError(f"{jobs[i][0]}: {type(result).__name__}: {result}")
                results[i] = result
                advance()
    except SchedulerUnavailable as exc:
        raise InputError(str(exc)) from exc
    summaries = results
    for (label, _), summary in zip(sessions, summaries, strict=True):
        if label is not None:  # the study's name of the participant, the file's kept beside
            summary["participant_in_file"] = summary["participant"]
            summary["participant"] = label
    if len(summaries) == 1:
        print(format_single(summaries[0]))
        payload: dict = summaries[0]
    else:
        print(format_group(summaries))
        means = np.array([_flat(s, "est") for s in summaries])
        payload = {
            "participants": summaries,
            "mean": dict(zip(PARAMETERS, means.mean(0).tolist(), strict=True)),
            "between_sd": dict(zip(PARAMETERS, mean_sd(means)[1].tolist(), strict=True)),
        }
    if args.json is not None:
        Path(args.json).write_text(json.dumps(json_safe(payload), indent=2) + "\n")
    if args.report is not None:
        print(f"\nreport written to {args.report}")
    return 0


def _simulation_config(args: argparse.Namespace):
    import dataclasses

    from hapticlab.sim.session import SimulationConfig
    from hapticlab.validation.study import arm_parameters

    arm = arm_parameters(args.arm)
    if args.noise is not None:
        field = "noise_torque" if args.arm == "linear" else "noise_scale"
        arm = dataclasses.replace(arm, **{field: args.noise})
    return SimulationConfig(
        seed=args.seed,
        design=args.design,
        T_mov=args.t_mov,
        arm=arm,
        participant_id=args.participant,
    )


def cmd_simulate(args: argparse.Namespace) -> int:
    from hapticlab.session.errors import SessionWriteError
    from hapticlab.sim.session import simulate_session

    try:
        path = simulate_session(args.out, _simulation_config(args), overwrite=args.overwrite)
    except FileExistsError as exc:
        raise InputError(f"{args.out} exists (use --overwrite)") from exc
    except SessionWriteError as exc:
        raise InputError(str(exc)) from exc
    print(f"simulated session written to {path}")
    return 0


def cmd_recover(args: argparse.Namespace) -> int:
    """Copy every complete, checksum-valid trial of a damaged file into a new file."""
    from hapticlab.session.errors import SessionWriteError
    from hapticlab.session.model import SessionFormatError
    from hapticlab.session.recover import recover_session

    try:
        report = recover_session(args.file, args.out)
    except (SessionFormatError, SessionWriteError, FileExistsError) as exc:
        raise InputError(str(exc)) from exc
    print("\n".join(report.lines()))
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    from hapticlab.sim.session import simulate_session

    try:
        for method in args.methods.split(","):
            ISOLATION_METHODS.check(method, where="--methods")
    except UnknownChoiceError as exc:
        raise InputError(str(exc)) from exc
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="hapticlab-demo-"))
    out.mkdir(parents=True, exist_ok=True)
    path = out / "demo_session.h5"
    print(f"simulating a {args.arm}-arm session (seed {args.seed}) -> {path}")
    simulate_session(path, _simulation_config(args), overwrite=True)
    session = read_session(path, with_truth=False)
    rows = []
    for method in args.methods.split(","):
        result = analyze_session(session, AnalysisConfig(method=method, keep_s=0.4))
        summary = result_summary(result)
        rows.append(summary)
        if method == "fji":
            from hapticlab.analysis.report import write_report

            # a quick look: the fast intervals (the re-isolating ones: `hapticlab analyze`)
            write_report(result, out / "report_fji", boot_isolation="fixed")
    print(format_demo(rows))
    (out / "demo.json").write_text(json.dumps(json_safe(rows), indent=2) + "\n")
    print(f"\nsession, report (report_fji/) and demo.json in {out}")
    return 0


def _cutoff_text(summary: dict) -> str:
    cut = summary["cutoff_hz"]
    return "-" if cut[0] is None else f"{cut[0]:.2f}/{cut[1]:.2f} Hz"


def format_demo(summaries: Sequence[dict]) -> str:
    """Estimates of several methods beside the truth, with spread, NAE and NRMSE."""
    truth = _flat(summaries[0], "truth")
    head = f"{'':6}{'truth':>10}" + "".join(f"{s['method']:>26}" for s in summaries)
    lines = [
        "",
        "Estimate (SD) and NAE % against the simulated truth; D, K: mean (SD) and mean NAE",
        "over the sliding windows; pi: estimate (standard error)",
        head,
    ]
    for i, name in enumerate(PARAMETERS):
        row = f"{name:6}{_fmt(truth[i]):>10}"
        for s in summaries:
            nae = _flat(s, "nae")
            est = f"{_fmt(_flat(s, 'est')[i])} ({_fmt_spread(_flat(s, 'sd')[i])})"
            row += f"{est:>19}{_fmt_nae(nae[i], 1):>6}%"
        lines.append(row)
    lines.append(f"{'cut-off':6}{'':>10}" + "".join(f"{_cutoff_text(s):>26}" for s in summaries))
    lines += [
        "",
        "NRMSE of the variational dynamics (eq 42), % mean (SD) over trials",
        f"{'':8}" + "".join(f"{k:>16}" for k in ("dx", "dxd", "dxdd", "du_ext")),
    ]
    for s in summaries:
        n = s["nrmse"]
        lines.append(
            f"{s['method']:8}"
            + "".join(f"{n[k][0]:>9.2f} ({n[k][1]:4.2f})" for k in ("x", "xd", "xdd", "u_ext"))
        )
    lines.append(
        "(pi comes from the static task and is shared by all methods; twin = the simulated "
        "unperturbed\n twin as the unperturbed movement of the dynamic task: what the "
        "estimator costs by itself)"
    )
    for s in summaries:
        lines += _warning_lines(s, f"{s['method']} ")
    return "\n".join(lines)


def cmd_validate(args: argparse.Namespace) -> int:
    from hapticlab.console import progress
    from hapticlab.validation.configurations import select
    from hapticlab.validation.report import format_table_1a, write_study_report
    from hapticlab.validation.study import (
        StudyError,
        arm_parameters,
        plan,
        result_path,
        run_study,
    )
    from hapticlab.validation.tables import summarise

    try:
        configurations = select(args.config)
        arm_parameters(args.arm)
    except (ValueError, ImportError) as exc:
        raise InputError(str(exc)) from exc
    if args.runs < 1:
        raise InputError("--runs must be at least 1")
    jobs = plan([c.name for c in configurations], args.runs, args.seed, args.arm)
    print(
        f"validation study: {len(configurations)} configuration(s) x {args.runs} run(s), "
        f"arm {args.arm}, {args.workers} worker(s) -> {args.report}"
    )
    done = sum(result_path(Path(args.report), job).exists() for job in jobs)
    try:
        with progress(len(jobs) - done, "validation runs") as advance:

            def line(text: str) -> None:
                advance(text, 1 if text.startswith("[") else 0)  # "[k/n] ..." ends a run

            results = run_study(jobs, args.report, workers=args.workers, progress=line)
    except StudyError as exc:
        print(f"hapticlab: error: {exc}", file=sys.stderr)
        return 1
    summary = summarise(results)
    path = write_study_report(summary, args.report)
    if "original" in summary.runs:
        print("\nTable 1A, NRMSE % mean (SD):\n" + format_table_1a(summary))
    print(f"\nreport written to {path}")
    return 0


def cmd_devices_check(args: argparse.Namespace) -> int:
    """Bring every device of the rig up, read it, bring it down; exit 1 if any failed.

    A device whose backend cannot be created (its bus or host missing) is
    reported in the table with the others, and every failure gets a hint line.
    """
    from hapticlab.config import ConfigError
    from hapticlab.devices.can.bus import rig_bus_loads
    from hapticlab.devices.check import check_rig, format_hints, format_table, transport_lines
    from hapticlab.devices.lifecycle import DeviceError
    from hapticlab.rig import Rig, default_rig_path

    if args.reads < 1:
        raise InputError("--reads must be at least 1")
    try:
        path = args.rig if args.rig is not None else default_rig_path()
        rig = Rig.load(path, keep_going=True)
    except (ConfigError, FileNotFoundError) as exc:
        raise InputError(str(exc)) from exc
    except DeviceError as exc:  # an emulator that could not be started
        print(f"hapticlab: error: {exc}", file=sys.stderr)
        return 1
    with rig:
        rows = check_rig(rig, reads=args.reads)
        transports = transport_lines(rig)
    print(f"rig {rig.name} ({path}), clock {rig.spec.clock}, {rig.spec.rate_hz:g} Hz")
    print(format_table(rows))
    hints = format_hints(rows)
    if hints:
        print(f"\n{hints}")
    if transports:
        print("\ntransport:")
        for line in transports:
            print(f"  {line}")
    loads = rig_bus_loads(rig.context)
    if loads:
        print("\nbus load (worst-case bit stuffing; warn above 70 %, refuse above 90 %):")
        for load in loads:
            print(f"  {load.describe()}")
    for warning in rig.warnings:
        print(f"warning: {warning}")
    failed = [r.device for r in rows if not r.ok]
    if failed:
        print(f"\n{len(failed)} of {len(rows)} device(s) failed: {', '.join(failed)}")
        return 1
    print(f"\nall {len(rows)} devices ok")
    return 0


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return f"hapticlab {version('hapticlab')}"
    except PackageNotFoundError:
        return "hapticlab (not installed)"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="hapticlab",
        description="Human-arm involuntary impedance by feedback jerk isolation "
        "(Boerner, Endo & Hirche 2020).",
    )
    parser.add_argument(
        "--version", action="version", version=_version(), help="print the version and exit"
    )
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("analyze", help="estimate pi, D, K from session files")
    p.add_argument(
        "sessions",
        nargs="+",
        metavar="SESSION.h5",
        help="session files (.h5, or .nwb exports), or a study folder: sub-XX/ses-YY/*.h5 "
        "with a participants.tsv (one Table 3 row per participant)",
    )
    p.add_argument(
        "--workers",
        type=int,
        default=1,
        metavar="N",
        help="analyse N files at once in worker processes (default 1: one after another); "
        "with one file, run its bootstrap replicates in N processes",
    )
    p.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="run on a Dask cluster, e.g. tcp://host:8786 (needs the extra 'dask')",
    )
    p.add_argument(
        "--method",
        choices=ISOLATION_METHODS.names(),
        default=DEFAULT_METHOD,
        help=f"isolation of the unperturbed movement (default {DEFAULT_METHOD}; {methods_help()})",
    )
    p.add_argument(
        "--external-force",
        choices=FORCE_SOURCES,
        default=DEFAULT_FORCE_SOURCE,
        help="measured external force of admittance-mode trials: the force sensor (default) "
        "or eq 25-26 on the measured kinematics (the paper's; exact only for an exactly "
        "rendered admittance; docs/decisions.md D39)",
    )
    p.add_argument("--json", metavar="OUT.json", help="write the results as JSON")
    p.add_argument("--report", metavar="DIR", help="write figures and a markdown summary")
    p.add_argument(
        "--solver",
        choices=SOLVERS,
        default=DEFAULT_SOLVER,
        help="reported solution of eq 38 (the other is the cross-check)",
    )
    p.add_argument(
        "--t-est-static",
        type=float,
        default=design.STATIC_T_EST,
        metavar="S",
        help=f"static estimation interval in s (default {design.STATIC_T_EST})",
    )
    p.add_argument(
        "--t-est-dynamic",
        type=float,
        default=design.DYNAMIC_T_EST,
        metavar="S",
        help=f"dynamic estimation interval in s (default {design.DYNAMIC_T_EST})",
    )
    p.add_argument(
        "--window-trials",
        type=int,
        default=design.WINDOW_TRIALS,
        metavar="N",
        help=f"perturbed trials per sliding window (default {design.WINDOW_TRIALS})",
    )
    p.add_argument(
        "--cutoff",
        type=float,
        nargs=2,
        metavar=("F1", "F2"),
        help="fixed FJI high-pass cut-offs in Hz instead of the ESD rule",
    )
    p.add_argument(
        "--bootstrap",
        type=int,
        default=None,
        metavar="N",
        help="replicates of the bootstrap over trials for the confidence intervals "
        f"(default {DEFAULT_N_BOOT_RERUN} with the isolation re-run{_own_replicates()}, "
        f"{DEFAULT_N_BOOT} with it fixed; 0 = off)",
    )
    p.add_argument(
        "--bootstrap-isolation",
        choices=BOOTSTRAP_ISOLATIONS,
        default=DEFAULT_BOOTSTRAP_ISOLATION,
        help="rerun (default): re-run the isolation (and mFJI's correction) on every "
        "resample, so the intervals hold the isolation's error over trials; fixed: hold it "
        "fixed (fast; the intervals leave that error out)",
    )
    p.add_argument(
        "--ci-level",
        type=float,
        default=DEFAULT_LEVEL,
        metavar="P",
        help=f"level of the percentile intervals (default {DEFAULT_LEVEL})",
    )
    p.add_argument(
        "--bootstrap-seed",
        type=int,
        default=DEFAULT_SEED,
        metavar="S",
        help="seed of the bootstrap replicates (default 0: reproducible)",
    )
    p.set_defaults(func=cmd_analyze)

    def add_sim_options(q: argparse.ArgumentParser) -> None:
        q.add_argument(
            "--seed", type=int, default=0, help="seed of the simulation (default 0: reproducible)"
        )
        q.add_argument(
            "--design",
            choices=("twins", "experiment"),
            default="twins",
            help="twins (default): every perturbed reach with its unperturbed twin, which "
            "the twin method needs; experiment: the paper's trial list",
        )
        q.add_argument(
            "--arm",
            choices=("linear", "neuromechanical"),
            default="linear",
            help="simulated participant (default linear: constant, exactly known impedance)",
        )
        q.add_argument(
            "--noise",
            type=float,
            default=None,
            metavar="SCALE",
            help="neural-noise scale: N m per unit for the linear arm (default 0.25), "
            "relative to the command for the neuromechanical arm (default 0.1)",
        )
        q.add_argument(
            "--t-mov",
            type=float,
            default=2.0,
            metavar="S",
            help="movement duration in s (default 2)",
        )
        q.add_argument(
            "--participant",
            default="SIM01",
            metavar="ID",
            help="participant identifier stored in the file (default SIM01)",
        )

    p = sub.add_parser("simulate", help="simulate a session file")
    p.add_argument("out", metavar="OUT.h5")
    p.add_argument(
        "--overwrite", action="store_true", help="replace OUT.h5 if it exists (default: refuse)"
    )
    add_sim_options(p)
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("recover", help="copy every readable trial of a damaged session file")
    p.add_argument("file", metavar="FILE.h5", help="the damaged session file (only read)")
    p.add_argument(
        "--out", metavar="NEW.h5", help="the new file (default: FILE_recovered.h5 beside FILE)"
    )
    p.set_defaults(func=cmd_recover)

    p = sub.add_parser("validate", help="reproduce the paper's validation study (Tables 1-2)")
    p.add_argument("--runs", type=int, default=10, help="simulations per configuration (10)")
    p.add_argument(
        "--config",
        default="original",
        metavar="NAME",
        help="original, tmov1, tmov3, fcn1, fcn3, alpha5, alpha20, a comma list, "
        "or all (default original)",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of run 0; run r uses seed + r")
    p.add_argument("--workers", type=int, default=1, help="parallel processes (default 1)")
    p.add_argument(
        "--arm",
        default="neuromechanical",
        choices=("neuromechanical", "linear"),
        help="simulated arm (default neuromechanical)",
    )
    p.add_argument(
        "--report",
        required=True,
        metavar="DIR",
        help="study folder: finished runs (runs/), tables, figures, report.md; "
        "running again continues an interrupted study",
    )
    p.set_defaults(func=cmd_validate)

    p = sub.add_parser("demo", help="simulate, analyse and compare with the truth")
    p.add_argument("--out", metavar="DIR", help="folder for the session and report (default: temp)")
    p.add_argument(
        "--methods",
        default="fji,mfji,gom,erd,twin",
        metavar="LIST",
        help="comma-separated isolation methods to compare "
        f"({', '.join(ISOLATION_METHODS.names())}; "
        "default fji,mfji,gom,erd,twin)",
    )
    add_sim_options(p)
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("devices", help="the devices of a rig file")
    devices = p.add_subparsers(dest="devices_command", required=True)
    q = devices.add_parser("check", help="bring every device up, read it, bring it down")
    q.add_argument(
        "--rig",
        metavar="RIG.yaml",
        help="rig file (default: the packaged simulated rig, a copy of devices/simulated.yaml)",
    )
    q.add_argument("--reads", type=int, default=50, metavar="N", help="readings per device (50)")
    q.set_defaults(func=cmd_devices_check)

    p = sub.add_parser("emulators", help="the emulators in their own process (docs/emulators.md)")
    emulators = p.add_subparsers(dest="emulators_command", required=True)
    q = emulators.add_parser(
        "serve",
        help="run a rig's emulator process: socketcand and QTM RT on 127.0.0.1",
        description="Build the simulated world and the emulators of the rig's `kind: process` "
        "emulator and serve them (socketcand on 127.0.0.1, QTM RT on its port) until Ctrl-C "
        "or SIGTERM. Prints one line `hapticlab-emulators ready {ports}` when serving.",
    )
    q.add_argument("--rig", metavar="RIG.yaml", help="the master's rig file (with a kind: process)")
    q.add_argument("--name", metavar="NAME", help="the process emulator's name (if several)")
    q.add_argument(
        "--port",
        type=int,
        metavar="P",
        help="socketcand port instead of the file's (0: a free one)",
    )
    q.add_argument(
        "--free-ports",
        action="store_true",
        help="every server on a free port (socketcand and each emulator with a port option); "
        "the ready line names them",
    )
    q.add_argument("--spec", metavar="-", help=argparse.SUPPRESS)  # a rig's child: JSON on stdin
    q.set_defaults(func=cmd_emulators_serve)

    p = sub.add_parser(
        "run",
        help="run a protocol on a rig and record the session",
        usage="%(prog)s PROTOCOL.yaml --participant ID [options]\n"
        "       %(prog)s --resume FILE.h5 [--rig RIG.yaml] [--yes]",
        description="Run a protocol on a rig (docs/running-sessions.md). Without a terminal "
        "on stdin, --yes is required. Ctrl-C once pauses at the next trial boundary; twice "
        "stops motion and ends the session (resumable).",
    )
    p.add_argument(
        "protocol",
        nargs="?",
        metavar="PROTOCOL.yaml",
        help="required for a new session, e.g. protocols/experiment.yaml",
    )
    p.add_argument(
        "--rig",
        metavar="RIG.yaml",
        help="rig file (default: the packaged simulated rig; on --resume the file's stored rig)",
    )
    p.add_argument(
        "--participant", metavar="ID", help="participant identifier (required for a new session)"
    )
    p.add_argument("--handedness", choices=("right", "left"), help="skip the handedness prompt")
    p.add_argument(
        "--seed", type=int, help="seed of the trial list (default: the protocol's, else drawn)"
    )
    p.add_argument(
        "--out",
        default=".",
        metavar="DIR",
        help="folder for the session file, named PARTICIPANT_PROTOCOL_STAMP.h5 "
        "(default: the current folder)",
    )
    p.add_argument(
        "--file",
        metavar="FILE.h5",
        help="the new session file's exact path, instead of a name in --out (must not exist)",
    )
    p.add_argument(
        "--yes",
        action="store_true",
        help="answer every prompt with its default (unattended; required without a terminal)",
    )
    p.add_argument(
        "--resume", metavar="FILE.h5", help="continue this session file at its next trial"
    )
    p.add_argument(
        "--plain",
        action="store_true",
        help="one line per trial instead of the live view (the default without a terminal)",
    )
    p.set_defaults(func=cmd_run)

    _add_export_parser(sub)
    _add_info_parser(sub)

    p = sub.add_parser("protocol", help="about the protocol state machine")
    proto = p.add_subparsers(dest="protocol_command", required=True)
    q = proto.add_parser("diagram", help="the state machine as a diagram")
    q.add_argument("--format", choices=("mermaid", "dot"), default="mermaid")
    q.add_argument("--out", metavar="FILE", help="write to FILE instead of printing")
    q.set_defaults(func=cmd_protocol_diagram)
    return parser


def _emulator_process_from_rig(path: str, name: str | None):
    """(rate, sections, buses, options) of the ``kind: process`` emulator of a rig file."""
    from hapticlab.config import ConfigError, load_yaml
    from hapticlab.devices.emulators.process import EmulatorProcess
    from hapticlab.rig import parse_rig

    try:
        spec, sections, _, emulators = parse_rig(load_yaml(path))
    except (ConfigError, FileNotFoundError) as exc:
        raise InputError(str(exc)) from exc
    found = {n: opts for n, (cls, opts, _) in emulators.items() if cls is EmulatorProcess}
    if name is not None:
        if name not in found:
            raise InputError(
                f"{path}: no emulator {name!r} of kind process; there are {list(found)}"
            )
        found = {name: found[name]}
    if len(found) != 1:
        raise InputError(f"{path}: {len(found)} emulators of kind process; name one with --name")
    (options,) = found.values()
    return float(spec.rate_hz), sections, dict(sections.get("buses") or {}), options


def _emulator_process_from_spec(line: str):
    """(rate, sections, buses, options) from the JSON line a master rig sends its child."""
    from hapticlab.apparatus.config import ApparatusSection, SafetySection
    from hapticlab.devices.can.bus import CanBusSection
    from hapticlab.devices.emulators.process import EmulatorProcess

    spec = json.loads(line)
    sections = {}
    if spec.get("apparatus") is not None:
        sections["apparatus"] = ApparatusSection.model_validate(spec["apparatus"])
    if spec.get("safety") is not None:
        sections["safety"] = SafetySection.model_validate(spec["safety"])
    buses = {n: CanBusSection.model_validate(b) for n, b in spec["buses"].items()}
    options = EmulatorProcess.Options.model_validate(spec["options"])
    return float(spec["rate_hz"]), sections, buses, options


def cmd_emulators_serve(args: argparse.Namespace) -> int:
    """Serve a rig's emulators in this process until stdin ends (a rig's child) or a signal."""
    import gc
    import signal
    import threading

    from hapticlab.control.realtime import request_realtime
    from hapticlab.devices.emulators.process import (
        READY,
        SWITCH_INTERVAL_S,
        EmulatorHost,
        free_ports,
    )

    if args.spec is not None:
        rate, sections, buses, options = _emulator_process_from_spec(sys.stdin.readline())
    elif args.rig is not None:
        rate, sections, buses, options = _emulator_process_from_rig(args.rig, args.name)
    else:
        raise InputError("give the rig file: --rig RIG.yaml")
    port = args.port
    if args.free_ports:
        port = 0
        options = options.model_copy(update={"emulators": free_ports(options.emulators)})
    status = request_realtime(options.priority) if options.realtime else None  # threads inherit
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    stop = threading.Event()

    def on_signal(signum, frame):
        stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    host = EmulatorHost(rate, sections, buses, options, socketcand_port=port)
    # the heap of the imports (scipy, numba: ~180 000 objects) out of the collector's
    # reach: a full collection of it holds the GIL 130-175 ms, no drive answers a SYNC
    gc.collect()
    gc.freeze()
    try:
        print(f"{READY} {json.dumps(host.ready)}", flush=True)
        if status is not None:
            print(f"emulators: {status.policy}: {status.message}", file=sys.stderr, flush=True)
        if args.spec is not None:  # a rig's child: its stdin ends when the master goes
            reader = threading.Thread(
                target=lambda: (host.serve_pipe(sys.stdin, sys.stdout), stop.set()), daemon=True
            )
            reader.start()
        else:
            print(
                f"serving {', '.join(host.emulators)}: socketcand on 127.0.0.1:"
                f"{host.ports['socketcand']}; Ctrl-C stops",
                file=sys.stderr,
                flush=True,
            )
        while not stop.wait(0.5):
            pass
    finally:
        host.close()
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    """Run a protocol on a rig (or continue a session file); exit 0 when completed.

    Every failure is one line on stderr: bad input (a protocol, rig or session
    file, an unwritable ``--out``, a rig that does not match on resume, no
    terminal without ``--yes``) exits 2; a session that stopped early (the
    operator, a write failure, Ctrl-C during start-up) exits 1.
    """
    from hapticlab.config import ConfigError
    from hapticlab.devices.lifecycle import DeviceError
    from hapticlab.protocols.operator import InputClosed, NoTerminal
    from hapticlab.protocols.preflight import RigMismatch
    from hapticlab.protocols.session import describe_write_error, run_session
    from hapticlab.session.errors import SessionLocked, SessionOutputError, SessionWriteError
    from hapticlab.session.model import SessionFormatError

    if args.resume is None and (args.protocol is None or args.participant is None):
        raise InputError("a new session needs PROTOCOL.yaml and --participant ID")
    try:
        result = run_session(
            args.protocol,
            args.rig,
            args.participant,
            args.out,
            yes=args.yes,
            resume=args.resume,
            handedness=args.handedness,
            seed=args.seed,
            file=args.file,
            live=_live_view(args),
        )
    except (
        ConfigError,
        SessionFormatError,
        SessionLocked,
        FileNotFoundError,
        RigMismatch,
        NoTerminal,
    ) as exc:
        raise InputError(str(exc)) from exc
    except SessionOutputError as exc:
        raise InputError(f"output: {exc}") from exc
    except SessionWriteError as exc:
        return _run_stopped(
            f"{describe_write_error(exc)}; the session stopped safely (stages disabled); "
            f"continue with: hapticlab run --resume {exc.path}"
        )
    except InputClosed as exc:
        return _run_stopped(f"{exc}: the session stopped before anything moved")
    except KeyboardInterrupt:
        return _run_stopped("Ctrl-C during start-up: the session stopped before anything moved")
    except DeviceError as exc:
        return _run_stopped(f"device: {exc}")
    return 0 if result.summary.status == "completed" else 1


def _live_view(args: argparse.Namespace) -> bool:
    """Draw the live view: stdout is a terminal and ``--plain`` was not given."""
    from hapticlab.console import is_terminal

    return not args.plain and is_terminal()


def _run_stopped(message: str) -> int:
    print(f"hapticlab: {message}", file=sys.stderr)
    return 1


def cmd_protocol_diagram(args: argparse.Namespace) -> int:
    """Print (or write) the state machine as a Mermaid or dot diagram."""
    from hapticlab.protocols.machine import diagram

    try:
        text = diagram(args.format)
    except RuntimeError as exc:
        raise InputError(str(exc)) from exc
    if args.out:
        Path(args.out).write_text(text)
        print(f"wrote {args.out}")
    else:
        print(text)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except KeyboardInterrupt:
        print("hapticlab: interrupted (Ctrl-C)", file=sys.stderr)
        return 130
    except InputError as exc:
        print(f"hapticlab: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT


if __name__ == "__main__":
    sys.exit(main())
