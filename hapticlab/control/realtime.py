"""Real-time scheduling for the control-loop thread (Linux ``SCHED_FIFO``).

:func:`request_realtime` moves the *calling thread* to the ``SCHED_FIFO``
policy so that ordinary processes cannot preempt it, and can lock the
process memory to avoid page faults in the loop. It never raises for a
refusal: it returns a :class:`RealtimeStatus` that says what was granted and,
if not, why and how to allow it. :func:`restore_scheduling` undoes it.

On Linux the scheduling policy belongs to a thread, and threads inherit it
from the thread that creates them; the session recorder's writer thread drops
back to ``SCHED_OTHER``
(:func:`hapticlab.session.recorder.normal_scheduling_for_this_thread`).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import threading
from dataclasses import dataclass

_MCL_CURRENT = 1
_MCL_FUTURE = 2

_HOW_TO_GRANT = (
    "To allow it, give this user a real-time priority limit (check with `ulimit -r`), e.g. "
    "'@realtime - rtprio 95' and '@realtime - memlock unlimited' in "
    "/etc/security/limits.conf (then log in again), or give the interpreter CAP_SYS_NICE "
    "(`sudo setcap cap_sys_nice,cap_ipc_lock+ep <python>`; in a container: --cap-add SYS_NICE)."
)


@dataclass(frozen=True)
class RealtimeStatus:
    """Outcome of :func:`request_realtime`.

    Attributes
    ----------
    granted : bool
        True when the calling thread now runs under ``SCHED_FIFO``.
    policy : str
        The calling thread's policy after the request (``"SCHED_FIFO"``,
        ``"SCHED_OTHER"``, ...; ``"unsupported"`` when the platform has no
        POSIX scheduling interface).
    message : str
        What happened, and how to grant real-time priority when refused.
    priority : int
        The requested ``SCHED_FIFO`` priority.
    memory_locked : bool
        True when ``mlockall`` succeeded.
    previous_policy : int or None
        The thread's policy before the request (None when unknown).
    previous_priority : int
        The thread's priority before the request.
    """

    granted: bool
    policy: str
    message: str
    priority: int = 0
    memory_locked: bool = False
    previous_policy: int | None = None
    previous_priority: int = 0


def _policy_name(policy: int) -> str:
    for name in ("SCHED_OTHER", "SCHED_FIFO", "SCHED_RR", "SCHED_BATCH", "SCHED_IDLE"):
        if getattr(os, name, None) == policy:
            return name
    return f"policy {policy}"


def _libc() -> ctypes.CDLL | None:
    name = ctypes.util.find_library("c")
    try:
        return ctypes.CDLL(name, use_errno=True)
    except OSError:
        return None


def _mlockall() -> str | None:
    """Lock current and future pages; None on success, else the reason."""
    libc = _libc()
    if libc is None or not hasattr(libc, "mlockall"):
        return "mlockall is not available"
    if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) != 0:
        return f"mlockall failed: {os.strerror(ctypes.get_errno())}"
    return None


def _munlockall() -> None:
    libc = _libc()
    if libc is not None and hasattr(libc, "munlockall"):
        libc.munlockall()


def request_realtime(priority: int = 80, *, lock_memory: bool = False) -> RealtimeStatus:
    """Ask for ``SCHED_FIFO`` at ``priority`` for the calling thread.

    Parameters
    ----------
    priority : int
        ``SCHED_FIFO`` priority (1-99 on Linux; higher preempts lower). 80 is
        above the kernel's threaded interrupt handlers (50 on PREEMPT_RT
        kernels) and below its per-CPU migration/watchdog threads (99); a loop
        that waits on a device whose interrupt thread it would starve should
        use less than 50.
    lock_memory : bool
        Also call ``mlockall(MCL_CURRENT | MCL_FUTURE)`` so the loop never
        waits for a page to be swapped in. Needs ``memlock`` limits or
        ``CAP_IPC_LOCK``; a failure is reported in the message but does not
        change ``granted``.

    Returns
    -------
    RealtimeStatus
        Never raises for a refused or unsupported request.
    """
    priority = int(priority)
    if not (hasattr(os, "sched_setscheduler") and hasattr(os, "SCHED_FIFO")):
        return RealtimeStatus(
            False,
            "unsupported",
            "SCHED_FIFO is not available on this platform; running at normal priority.",
            priority=priority,
        )
    try:
        previous_policy = os.sched_getscheduler(0)
        previous_priority = os.sched_getparam(0).sched_priority
    except (OSError, AttributeError):
        previous_policy, previous_priority = None, 0
    try:
        lo = os.sched_get_priority_min(os.SCHED_FIFO)
        hi = os.sched_get_priority_max(os.SCHED_FIFO)
        if not lo <= priority <= hi:
            return RealtimeStatus(
                False,
                _policy_name(previous_policy) if previous_policy is not None else "unknown",
                f"SCHED_FIFO priority must be in {lo}..{hi}, got {priority}; "
                "running at normal priority.",
                priority=priority,
                previous_policy=previous_policy,
                previous_priority=previous_priority,
            )
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (PermissionError, OSError, AttributeError) as exc:
        return RealtimeStatus(
            False,
            _policy_name(previous_policy) if previous_policy is not None else "unknown",
            f"SCHED_FIFO priority {priority} was refused ({exc.__class__.__name__}: {exc}); "
            f"running at normal priority. {_HOW_TO_GRANT}",
            priority=priority,
            previous_policy=previous_policy,
            previous_priority=previous_priority,
        )
    message = f"SCHED_FIFO priority {priority} granted"
    locked = False
    if lock_memory:
        reason = _mlockall()
        locked = reason is None
        message += "; memory locked" if locked else f"; memory not locked ({reason})"
    return RealtimeStatus(
        True,
        "SCHED_FIFO",
        message + ".",
        priority=priority,
        memory_locked=locked,
        previous_policy=previous_policy,
        previous_priority=previous_priority,
    )


def restore_scheduling(previous: RealtimeStatus) -> None:
    """Undo :func:`request_realtime` for the calling thread.

    Goes back to the policy the thread had before the request (normally
    ``SCHED_OTHER``) and unlocks memory if it was locked. Does nothing when
    the request was not granted. Never raises.

    Parameters
    ----------
    previous : RealtimeStatus
        What :func:`request_realtime` returned.
    """
    if previous.memory_locked:
        _munlockall()
    if not previous.granted:
        return
    policy = previous.previous_policy
    if policy is None:
        policy = getattr(os, "SCHED_OTHER", 0)
    try:
        os.sched_setscheduler(0, policy, os.sched_param(previous.previous_priority))
    except (OSError, AttributeError, ValueError):
        try:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        except (OSError, AttributeError):
            pass


def realtime_for_all_threads(priority: int) -> int:
    """Move every other thread of this process to ``SCHED_FIFO`` at ``priority``.

    The loop process's cycle waits for frames that its bus threads receive
    (python-can's and canopen's notifier threads, created when the devices
    were built, at normal priority). Left at normal priority, those threads
    queue behind every ordinary process on a busy machine while the real-time
    loop waits for them: a priority inversion of milliseconds. Linux only
    (``/proc/self/task``); a refusal leaves a thread as it was.

    Parameters
    ----------
    priority : int
        ``SCHED_FIFO`` priority for the threads (the loop's own, normally).

    Returns
    -------
    int
        Threads moved (the calling thread is not counted, nor changed).
    """
    if not hasattr(os, "sched_setscheduler"):
        return 0
    me = threading.get_native_id()
    try:
        tids = [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        return 0
    moved = 0
    for tid in tids:
        if tid == me:
            continue
        try:
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(int(priority)))
            moved += 1
        except (OSError, ValueError):
            pass
    return moved
