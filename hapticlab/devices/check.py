"""``hapticlab devices check``: bring every device of a rig up, read it, bring it down.

Nothing moves: stages are enabled (they hold where they are) and disabled
again, but never commanded. Each device is checked on its own, and an error
is recorded in its row so that the other devices are still checked.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from hapticlab.devices.force_sensor import ForceSensor
from hapticlab.devices.lifecycle import Device, LifecycleState
from hapticlab.devices.motion_capture import MotionCapture
from hapticlab.devices.readings import MocapFrame, StageFeedback, WrenchSample
from hapticlab.devices.stage import ServoStage

if TYPE_CHECKING:
    from hapticlab.clock import Clock
    from hapticlab.rig import Rig

MIN_NEW_SAMPLES = 3
"""A sampled device (force sensor, motion capture) must deliver this many distinct samples."""

MAX_EXTRA_S = 1.0
"""Clock time a slow device is read beyond ``reads`` to see ``MIN_NEW_SAMPLES``, s."""


@dataclass(frozen=True)
class CheckRow:
    """The result of checking one device.

    Attributes
    ----------
    device, kind, backend : str
        Device name, kind and backend name.
    state : str
        ``"active→unconfigured ok"`` when the lifecycle went through, else
        the state the device was left in and the step that failed.
    reading : str
        The last reading in short (empty when none was made).
    rate : float
        Measured rate, Hz: new samples per second of clock time (force
        sensor, motion capture) or reads per second (stages); NaN if unknown.
    ok : bool
    error : str
        What went wrong ("" when ok).
    """

    device: str
    kind: str
    backend: str
    state: str
    reading: str
    rate: float
    ok: bool
    error: str = ""


def _reading_text(sample: Any) -> str:
    if isinstance(sample, StageFeedback):
        return f"x = {sample.position:.6f} m, v = {sample.velocity:.3f} m/s"
    if isinstance(sample, WrenchSample):
        fx, fy, fz = (float(v) for v in sample.wrench[:3])
        return f"f = [{fx:.2f}, {fy:.2f}, {fz:.2f}] N"
    if isinstance(sample, MocapFrame):
        return f"{len(sample.markers)} markers, {len(sample.missing)} missing, frame {sample.frame}"
    return repr(sample)[:40]


def _sample_id(sample: Any) -> int | None:
    """Counter of a sampled reading (None for stage feedback)."""
    if isinstance(sample, WrenchSample):
        return int(sample.counter)
    if isinstance(sample, MocapFrame):
        return int(sample.frame)
    return None


def _problem(sample: Any) -> str:
    """What is wrong with one reading ("" if nothing)."""
    if isinstance(sample, StageFeedback):
        if sample.fault is not None:
            return f"drive fault: {sample.fault}"
        if not (math.isfinite(sample.position) and math.isfinite(sample.velocity)):
            return "feedback is not finite"
    if isinstance(sample, WrenchSample):
        if sample.saturated:
            return "sensor saturated at rest"
        if not all(math.isfinite(float(v)) for v in sample.wrench):
            return "wrench is not finite"
    return ""


def _read(device: Any, clock: Clock, reads: int, dt: float) -> tuple[Any, float, str]:
    """Read ``device``; return the last sample, the measured rate and a problem text."""
    sampled = isinstance(device, (ForceSensor, MotionCapture))
    first_seen: dict[int, float] = {}
    times: list[float] = []
    sample = None
    deadline = None
    n = 0
    start = clock.now()
    while True:
        now = clock.now()
        sample = device.read()
        times.append(now)
        problem = _problem(sample)
        if problem:
            return sample, math.nan, problem
        sid = _sample_id(sample)
        if sid is not None:
            first_seen.setdefault(sid, now)
        n += 1
        if n >= reads:
            if not sampled or len(first_seen) >= MIN_NEW_SAMPLES:
                break
            deadline = now + MAX_EXTRA_S if deadline is None else deadline
            if now >= deadline:
                break
        clock.sleep_until(start + n * dt)  # a fixed schedule: no drift on a real clock
    if not sampled:
        span = times[-1] - times[0]
        return sample, (len(times) - 1) / span if span > 0 else math.nan, ""
    # the first sample was already there when reading began: time from the second arrival
    seen = sorted(first_seen.values())[1:]
    span = seen[-1] - seen[0] if len(seen) >= 2 else 0.0
    rate = (len(seen) - 1) / span if span > 0 else math.nan
    if not seen:
        what = "counter" if isinstance(device, ForceSensor) else "frame number"
        return sample, rate, f"stale: the {what} did not change in {times[-1] - times[0]:.3f} s"
    return sample, rate, ""


def _settle(device: Device) -> None:
    """Best effort back to UNCONFIGURED after a failure (a FAULT stays)."""
    try:
        if isinstance(device, ServoStage) and device.state is not LifecycleState.FINALIZED:
            device.disable()
    except Exception:  # noqa: BLE001, S110 - the failure is already recorded
        pass
    try:
        device.bring_down()
    except Exception:  # noqa: BLE001, S110
        pass


def check_device(device: Device, clock: Clock, rate_hz: float, reads: int = 50) -> CheckRow:
    """Check one device (see :func:`check_rig`)."""
    step = "bring up"
    sample = None
    rate = math.nan
    problem = ""
    try:
        device.bring_up()
        if isinstance(device, ServoStage):
            step = "enable"
            device.enable()
        step = "read"
        sample, rate, problem = _read(device, clock, max(1, reads), 1.0 / rate_hz)
        if isinstance(device, ServoStage):
            step = "disable"
            device.disable()
        step = "bring down"
        if not problem:
            device.bring_down()
    except Exception as exc:  # noqa: BLE001 - every failure goes into the row
        problem = str(exc)
    if problem:
        _settle(device)
        if device.state is LifecycleState.FAULT and device.fault_reason:
            reason = device.fault_reason
            problem = problem if reason in problem else f"{problem} ({reason})"
        state = f"{device.state.value} ({step} failed)"
    else:
        state = "active→unconfigured ok"
    return CheckRow(
        device=device.name,
        kind=device.kind,
        backend=device.backend_name,
        state=state,
        reading="" if sample is None else _reading_text(sample),
        rate=rate,
        ok=not problem,
        error=problem,
    )


def check_rig(rig: Rig, reads: int = 50) -> list[CheckRow]:
    """Bring every device up to ACTIVE, read it, bring it down; one row per device.

    Devices are checked one after the other in file order. Each is read
    ``reads`` times, ``1 / rate_hz`` of rig clock time apart (on a fixed
    schedule); a force sensor
    or motion capture that has not delivered ``MIN_NEW_SAMPLES`` distinct
    samples by then is read on for up to ``MAX_EXTRA_S`` more, so that slow
    devices (100 Hz motion capture) get a rate. Healthy devices end
    UNCONFIGURED; a failed device is left as it ended (often FAULT) for the
    caller's :meth:`Rig.shutdown`.

    Parameters
    ----------
    rig : Rig
        A loaded rig whose devices are UNCONFIGURED (or INACTIVE).
    reads : int
        Readings per device.

    Returns
    -------
    list of CheckRow
    """
    rate_hz = rig.spec.rate_hz
    return [check_device(d, rig.clock, rate_hz, reads) for d in rig.devices.values()]


def format_table(rows: list[CheckRow]) -> str:
    """Fixed-width table: device, kind, backend, state, reading, rate, status."""
    header = ("device", "kind", "backend", "state", "reading", "rate", "status")
    body = [
        (
            r.device,
            r.kind,
            r.backend,
            r.state,
            r.reading or "-",
            "-" if not math.isfinite(r.rate) else f"{r.rate:.0f} Hz",
            "ok" if r.ok else f"FAIL: {r.error}",
        )
        for r in rows
    ]
    widths = [max(len(row[i]) for row in [header, *body]) for i in range(len(header) - 1)]
    right = {5}  # the rate column

    def line(cells: tuple[str, ...]) -> str:
        out = [
            c.rjust(w) if i in right else c.ljust(w)
            for i, (c, w) in enumerate(zip(cells[:-1], widths, strict=True))
        ]
        return "  ".join([*out, cells[-1]]).rstrip()

    rule = "  ".join("-" * w for w in [*widths, len(header[-1])])
    return "\n".join([line(header), rule, *(line(row) for row in body)])
