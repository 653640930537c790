"""``hapticlab devices check``: bring every device of a rig up, read it, bring it down.

Nothing moves: stages are enabled (they hold where they are) and disabled
again, but never commanded. Each device is checked on its own, and an error
is recorded in its row so that the other devices are still checked; a device
whose backend could not even be created (a CAN bus or a host missing) gets a
row too. Every failure gets a hint: which interface, channel or host, and how
to bring it up.
"""

from __future__ import annotations

import errno
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from hapticlab.devices.can.round_trip import transport_round_trip
from hapticlab.devices.force_sensor import ForceSensor
from hapticlab.devices.lifecycle import Device, DeviceStateError, LifecycleState
from hapticlab.devices.motion_capture import MotionCapture
from hapticlab.devices.readings import MocapFrame, StageFeedback, WrenchSample
from hapticlab.devices.screen import ParticipantScreen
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
    hint : str
        What to do about it ("" when ok or when nothing specific is known).
    """

    device: str
    kind: str
    backend: str
    state: str
    reading: str
    rate: float
    ok: bool
    error: str = ""
    hint: str = ""


SCREEN_INFO = ("video_driver", "vsync", "size_px")
"""What a display's row shows of :attr:`ParticipantScreen.info`."""


def _reading_text(sample: Any) -> str:
    if isinstance(sample, str):
        return sample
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


def _causes(exc: BaseException) -> list[BaseException]:
    """``exc`` and its causes (``__cause__`` / ``__context__``), outermost first."""
    chain: list[BaseException] = []
    seen: BaseException | None = exc
    while seen is not None and seen not in chain:
        chain.append(seen)
        seen = seen.__cause__ or seen.__context__
    return chain


def _errno(chain: list[BaseException]) -> int | None:
    """The first OS error number in the chain (python-can keeps it as ``error_code``)."""
    for exc in chain:
        for attr in ("errno", "error_code"):
            code = getattr(exc, attr, None)
            if isinstance(code, int):
                return code
    return None


def _bus_hint(bus_name: str, bus: Any, code: int | None, text: str) -> str:
    """What to do about a CAN bus that could not be opened."""
    interface, channel = bus.interface, bus.channel
    where = f"bus {bus_name!r} ({interface} channel {channel!r})"
    up = f"`sudo ip link set {channel} up type can bitrate {bus.bitrate}`"
    if interface != "socketcan":
        return (
            f"{where}: python-can could not open the adapter: is it plugged in and its "
            f"driver installed (python-can's {interface!r} interface)?"
        )
    if code == errno.EAFNOSUPPORT or "Address family not supported" in text:
        return (
            f"{where}: this kernel has no SocketCAN (or this is not Linux): "
            "`sudo modprobe can_raw` on the lab's Linux host; a container or VM needs "
            "the host's CAN support"
        )
    if code == errno.ENODEV or "No such device" in text:
        return (
            f"{where}: no interface {channel!r}: plug in the adapter, look for it with "
            f"`ip link show`, then {up} (`sudo modprobe can_raw` if the module is missing)"
        )
    if code == errno.ENETDOWN or "Network is down" in text:
        return f"{where}: the interface is down: {up}"
    if code in (errno.EPERM, errno.EACCES) or "ermission" in text:
        return (
            f"{where}: permission denied: run as a user with CAP_NET_RAW "
            "(or in the lab's `can` group)"
        )
    return f"{where} could not be opened: check `ip -details link show {channel}`, then {up}"


def failure_hint(rig: Rig, name: str, exc: BaseException) -> str:
    """A hint for the failure ``exc`` of device ``name``: the interface, channel or host
    concerned and how to bring it up ("" when nothing specific is known)."""
    chain = _causes(exc)
    text = " ".join(str(e) for e in chain)
    entry = rig.spec.devices[name]
    options = entry.options or {}
    for e in chain:
        if isinstance(e, FileNotFoundError) and "EDS" in str(e):
            return (
                f"{e}: give the drive's EDS file (options.eds) or null for the generic "
                "CiA 402 EDS shipped with hapticlab"
            )
    buses = (rig.context.sections or {}).get("buses") or {}
    bus_name = options.get("bus")
    if isinstance(bus_name, str) and bus_name in buses:
        bus = buses[bus_name]
        if bus.interface != "virtual" and not any(isinstance(e, DeviceStateError) for e in chain):
            opened = any(isinstance(e, (OSError, ImportError)) for e in chain) or any(
                type(e).__module__ == "can" or type(e).__module__.startswith("can.") for e in chain
            )
            if opened:
                return _bus_hint(bus_name, bus, _errno(chain), text)
    if entry.backend == "qtm_rt" and ("cannot connect" in text or "no answer" in text):
        host = options.get("host", "127.0.0.1")
        port = options.get("port", 22223)
        return (
            f"QTM at {host}:{port} does not answer: is QTM running there with the RT "
            "protocol enabled (Project options > Real-Time output), and is the host "
            "reachable from this computer?"
        )
    return ""


def failed_row(rig: Rig, name: str, exc: BaseException) -> CheckRow:
    """The row of a device whose backend could not be created."""
    entry = rig.spec.devices[name]
    message = str(exc)
    prefix = f"{name}: "
    return CheckRow(
        device=name,
        kind=entry.kind,
        backend=entry.backend,
        state="failed to create",
        reading="",
        rate=math.nan,
        ok=False,
        error=message[len(prefix) :] if message.startswith(prefix) else message,
        hint=failure_hint(rig, name, exc),
    )


def check_device(
    device: Device, clock: Clock, rate_hz: float, reads: int = 50, rig: Rig | None = None
) -> CheckRow:
    """Check one device (see :func:`check_rig`); ``rig`` gives the failure's hint."""
    step = "bring up"
    failure: BaseException | None = None
    sample = None
    rate = math.nan
    problem = ""
    try:
        device.bring_up()
        if isinstance(device, ServoStage):
            step = "enable"
            device.enable()
        step = "read"
        if isinstance(device, ParticipantScreen):  # nothing to read: what it opened
            info = device.info
            sample = ", ".join(f"{k} {v}" for k, v in info.items() if k in SCREEN_INFO) or "-"
        else:
            sample, rate, problem = _read(device, clock, max(1, reads), 1.0 / rate_hz)
        if isinstance(device, ServoStage):
            step = "disable"
            device.disable()
        step = "bring down"
        if not problem:
            device.bring_down()
    except Exception as exc:  # noqa: BLE001 - every failure goes into the row
        problem = str(exc)
        failure = exc
    hint = ""
    if problem:
        _settle(device)
        if device.state is LifecycleState.FAULT and device.fault_reason:
            reason = device.fault_reason
            problem = problem if reason in problem else f"{problem} ({reason})"
        state = f"{device.state.value} ({step} failed)"
        if failure is not None and rig is not None:
            hint = failure_hint(rig, device.name, failure)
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
        hint=hint,
    )


def check_rig(rig: Rig, reads: int = 50) -> list[CheckRow]:
    """Bring every device up to ACTIVE, read it, bring it down; one row per device.

    Devices are checked one after the other in file order; a device the rig
    could not create (``Rig.load(..., keep_going=True)``, :attr:`Rig.failed`)
    gets a row in its place, state ``"failed to create"``. Each is read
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
        In the file's order of devices.
    """
    rate_hz = rig.spec.rate_hz
    rows = []
    for name in rig.spec.devices:
        if name in rig.failed:
            rows.append(failed_row(rig, name, rig.failed[name]))
        elif name in rig.devices:
            rows.append(check_device(rig.devices[name], rig.clock, rate_hz, reads, rig))
    return rows


def transport_lines(rig: Rig) -> list[str]:
    """One line per bus of the rig: its transport and, where it has one, the measured
    round trip (``hapticlab.devices.can.round_trip``); call while the rig is open."""
    lines = []
    for name, section in ((rig.context.sections or {}).get("buses") or {}).items():
        trip = transport_round_trip(section)
        measured = "" if trip is None else f"; round trip {trip.describe()}"
        lines.append(f"bus {name!r}: {section.transport}{measured}")
    return lines


def format_hints(rows: list[CheckRow]) -> str:
    """One ``hint: DEVICE: ...`` line per failed row that has a hint."""
    return "\n".join(f"hint: {r.device}: {r.hint}" for r in rows if not r.ok and r.hint)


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
