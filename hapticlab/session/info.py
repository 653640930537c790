"""What a session file holds, at a glance (``hapticlab info``).

:func:`session_info` reads only metadata, attributes and dataset shapes (no
sample is decompressed), so it answers at once also for a paper-sized file (a
file a run is writing is locked by HDF5: the error names the process). It
works on any session file of a
supported format version; the groups of a recorded run (protocol, rig, trial
list, raw streams, loop timing, events, run status, ``docs/data-format.md``)
are reported when present.
"""

from __future__ import annotations

import os
from collections import Counter
from typing import Any

import h5py
import numpy as np

from .model import TASKS, SessionFormatError
from .reader import H5_ERRORS, SUPPORTED_VERSIONS, open_session_file
from .safety import lock_holder


def _text(value: object) -> str:
    if isinstance(value, bytes):
        return value.decode("utf-8", "replace")
    if isinstance(value, np.generic):
        return str(value.item())
    return "" if value is None else str(value)


def _plain(value: object) -> object:
    """An attribute value as a JSON-ready Python value."""
    if isinstance(value, bytes):
        return value.decode("utf-8", "replace")
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value


def _protocol_name(text: str) -> str:
    """The ``protocol:`` name of a protocol's YAML text ("" if it has none)."""
    import yaml

    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError:
        return ""
    return str(doc.get("protocol", "")) if isinstance(doc, dict) else ""


def _trials(f: h5py.File) -> dict[str, dict[str, dict[str, int]]]:
    """Completed and aborted trials per task and block: ``{task: {block: {...}}}``."""
    out: dict[str, dict[str, dict[str, int]]] = {}
    for task in TASKS:
        group = f.get(f"{task}/trials")
        if not isinstance(group, h5py.Group):
            continue
        counts: dict[str, Counter] = {}
        for key in sorted(group):
            attrs = group[key].attrs
            block = str(_plain(attrs.get("block", 0)))
            aborted = bool(_plain(attrs.get("aborted", False)))
            perturbed = bool(_plain(attrs.get("perturbed", False)))
            c = counts.setdefault(block, Counter())
            c["aborted" if aborted else "completed"] += 1
            if perturbed and not aborted:
                c["perturbed"] += 1
        out[task] = {
            block: {k: int(c[k]) for k in ("completed", "aborted", "perturbed")}
            for block, c in counts.items()
        }
    return out


def _segments(f: h5py.File) -> list[dict[str, Any]]:
    """Per segment (each open of a run): raw streams, loop-timing runs, events."""
    raw = f.get("raw")
    events = f.get("events")
    names = sorted(set(raw or ()) | set(events or ()))
    out = []
    for name in names:
        seg: dict[str, Any] = {"name": name, "streams": {}, "loop_runs": [], "events": 0}
        group = raw.get(name) if isinstance(raw, h5py.Group) else None
        if isinstance(group, h5py.Group):
            seg["status"] = _text(group.attrs.get("run_status", ""))
            seg["started"] = _text(group.attrs.get("started", ""))
            for key, obj in group.items():
                if key == "loop_timing" and isinstance(obj, h5py.Group):
                    for run, timing in obj.items():
                        attrs = {k: _plain(v) for k, v in timing.attrs.items()}
                        seg["loop_runs"].append({"name": run, **attrs})
                elif isinstance(obj, h5py.Group) and isinstance(obj.get("t"), h5py.Dataset):
                    seg["streams"][key] = int(obj["t"].shape[0])
        ev = events.get(name) if isinstance(events, h5py.Group) else None
        if isinstance(ev, h5py.Group) and isinstance(ev.get("t"), h5py.Dataset):
            seg["events"] = int(ev["t"].shape[0])
        out.append(seg)
    return out


def _loop_summary(segments: list[dict[str, Any]]) -> dict[str, Any] | None:
    """The loop's timing over every run: cycles, duration, worst p99s, overruns."""
    runs = [r for s in segments for r in s["loop_runs"]]
    if not runs:
        return None

    def worst(key: str) -> float:
        return max(float(r.get(key, 0.0)) for r in runs)

    cycles = sum(int(r.get("cycles", 0)) for r in runs)
    duration = sum(float(r.get("duration_s", 0.0)) for r in runs)
    return {
        "runs": len(runs),
        "rate_hz": float(runs[0].get("rate_hz", 0.0)),
        "clock": str(runs[0].get("clock", "")),
        "cycles": cycles,
        "duration_s": duration,
        "achieved_rate_hz": cycles / duration if duration > 0 else 0.0,
        "lateness_us_p99_worst": worst("lateness_us_p99"),
        "compute_us_p99_worst": worst("compute_us_p99"),
        "compute_us_max": worst("compute_us_max"),
        "overruns": sum(int(r.get("overruns", 0)) for r in runs),
        "skipped_deadlines": sum(int(r.get("skipped_deadlines", 0)) for r in runs),
    }


def session_info(path: str | os.PathLike) -> dict[str, Any]:
    """A summary of a session file as plain, JSON-ready values.

    Parameters
    ----------
    path : str or os.PathLike

    Returns
    -------
    dict
        ``path``, ``size_bytes``, ``format_version``, ``participant``,
        ``sample_rate_hz``, ``created``, ``software_version``, ``protocol``
        (name and file), ``rig`` (file), ``status`` (``running``, ``completed``,
        ...; with ``writer`` naming a run that holds the file now), ``trial_list``
        (entries, completed), ``trials`` (per task and block), ``events``,
        ``segments`` and ``loop`` (the timing summary; None without loop timing).

    Raises
    ------
    SessionFormatError
        The file is missing, not HDF5 or not a hapticlab session of a supported version.
    """
    path = os.fspath(path)
    with open_session_file(path) as f:
        try:
            return _info(f, path)
        except H5_ERRORS as exc:
            raise SessionFormatError(path, f"cannot be read ({exc})") from None


def _info(f: h5py.File, path: str) -> dict[str, Any]:
    attrs = f.attrs
    version = _plain(attrs.get("format_version"))
    if _text(attrs.get("format")) != "hapticlab.session" or version not in SUPPORTED_VERSIONS:
        raise SessionFormatError(path, f"not a hapticlab session file (format version {version})")
    protocol = f.get("protocol")
    rig = f.get("rig")
    protocol_text = _text(protocol.attrs.get("text", "")) if protocol is not None else ""
    trials = _trials(f)
    completed = {
        int(_plain(g.attrs["design_index"]))
        for task in TASKS
        for g in (f[f"{task}/trials"].values() if f"{task}/trials" in f else ())
        if "design_index" in g.attrs and not bool(_plain(g.attrs.get("aborted", False)))
    }
    table = f.get("design/trial_list/design_index")
    segments = _segments(f)
    status = _text(attrs.get("run_status", "")) or "finished"
    writer = lock_holder(path) if status == "running" else ""
    return {
        "path": path,
        "size_bytes": os.path.getsize(path),
        "format_version": int(version),
        "participant": _text(attrs.get("participant")),
        "sample_rate_hz": float(_plain(attrs.get("sample_rate_hz", 0.0))),
        "created": _text(attrs.get("created")),
        "software_version": _text(attrs.get("software_version")),
        "protocol": {
            "name": _protocol_name(protocol_text) if protocol_text else "",
            "file": _text(protocol.attrs.get("file", "")) if protocol is not None else "",
        },
        "rig": {"file": _text(rig.attrs.get("file", "")) if rig is not None else ""},
        "seed": _plain(attrs.get("seed")),
        "status": {
            "status": status,
            "detail": _text(attrs.get("run_detail", "")),
            "updated": _text(attrs.get("run_updated", "")),
            "writer": writer or "",
        },
        "trial_list": {
            "entries": int(table.shape[0]) if isinstance(table, h5py.Dataset) else None,
            "completed": len(completed),
        },
        "trials": trials,
        "events": sum(s["events"] for s in segments),
        "segments": segments,
        "loop": _loop_summary(segments),
    }


def _size(n: int) -> str:
    return f"{n / 1e6:.1f} MB" if n >= 1e5 else f"{n / 1e3:.1f} kB"


def format_info(info: dict[str, Any]) -> str:
    """The summary of :func:`session_info` as text, one fact per line."""
    status = info["status"]
    state = status["status"]
    if state == "running":
        state += (
            f" (a run is writing it: {status['writer']})"
            if status["writer"]
            else " (no run holds it: killed; continue with hapticlab run --resume)"
        )
    elif status["detail"]:
        state += f" ({status['detail']})"
    proto = info["protocol"]
    lines = [
        f"file         {info['path']} ({_size(info['size_bytes'])}, "
        f"format version {info['format_version']})",
        f"participant  {info['participant']}",
        f"protocol     {proto['name'] or '-'}" + (f" ({proto['file']})" if proto["file"] else ""),
        f"rig          {info['rig']['file'] or '-'}, {info['sample_rate_hz']:g} Hz",
        f"created      {info['created']}"
        + (f", {info['software_version']}" if info["software_version"] else ""),
        f"status       {state}",
    ]
    listed = info["trial_list"]
    if listed["entries"] is not None:
        lines.append(f"trial list   {listed['completed']} of {listed['entries']} entries completed")
    lines.append("trials       task     block  completed  aborted  perturbed")
    for task, blocks in info["trials"].items():
        for block, c in sorted(blocks.items(), key=lambda kv: int(kv[0])):
            lines.append(
                f"             {task:8} {block:>5}  {c['completed']:>9}  {c['aborted']:>7}"
                f"  {c['perturbed']:>9}"
            )
    segs = info["segments"]
    if segs:
        streams = Counter()
        for s in segs:
            streams.update(s["streams"])
        raw = ", ".join(f"{k} {v:,} samples" for k, v in streams.items())
        lines.append(f"segments     {len(segs)}; raw streams: {raw or '-'}")
    lines.append(f"events       {info['events']}")
    loop = info["loop"]
    if loop is not None:
        lines.append(
            f"loop         {loop['runs']} runs, {loop['cycles']:,} cycles in "
            f"{loop['duration_s']:.1f} s ({loop['clock']} clock, {loop['rate_hz']:g} Hz); "
            f"worst p99 lateness {loop['lateness_us_p99_worst']:.1f} µs, "
            f"compute {loop['compute_us_p99_worst']:.1f} µs; overruns {loop['overruns']}"
        )
    return "\n".join(lines)


def perturbation_intervals(f: h5py.File, T_static: float) -> list[tuple[float, float]]:
    """(start, end) session times of every perturbation that ran in segment 0.

    Dynamic: the raw stream's cycles with a perturbation force; static (position
    perturbations, no force): from entering ``static_perturb`` for ``T_static`` s or
    until the next event (an abort). Used to check the screen's frame log
    (``docs/devices-display.md``).
    """
    seg = f["raw/segment_00/samples"]
    t, u = seg["t"][()], np.abs(seg["u_pert"][()]).sum(axis=1) > 0
    edges = np.flatnonzero(np.diff(np.r_[0, u.astype(int), 0]))
    out = [(t[a], t[b - 1]) for a, b in zip(edges[::2], edges[1::2], strict=True)]
    ev = f["events/segment_00"]
    times, dests = ev["t"][()], ev["dest"].asstr()[()]
    for i, dest in enumerate(dests):
        if dest == "static_perturb" and (i == 0 or dests[i - 1] != "static_perturb"):
            later = [tt for tt, d in zip(times[i:], dests[i:], strict=True) if d != dest]
            out.append((times[i], min([times[i] + T_static, *later])))
    return out
