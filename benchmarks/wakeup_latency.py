"""Benchmark: how late a SCHED_FIFO thread that only sleeps wakes up (the platform's floor).

A cyclictest in Python: the loop process's clock (:class:`hapticlab.clock.RealTimeClock`,
sleep then spin ``--spin`` s) and nothing else, under ``SCHED_FIFO`` with the memory
locked, at 1 kHz. The late starts it counts (more than one period late) are the
machine's own: no control cycle can have fewer. ``docs/control-loop.md``,
"The loop process".

Usage:  python benchmarks/wakeup_latency.py [--cycles 15000] [--spin 2e-4] [--cpu N]
"""

from __future__ import annotations

import argparse
import os

import numpy as np

from hapticlab.clock import RealTimeClock
from hapticlab.control.realtime import request_realtime


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cycles", type=int, default=15000)
    p.add_argument("--rate", type=float, default=1000.0)
    p.add_argument("--spin", type=float, default=2e-4)
    p.add_argument("--cpu", type=int, default=None)
    a = p.parse_args()
    if a.cpu is not None:
        os.sched_setaffinity(0, {a.cpu})
    status = request_realtime(80, lock_memory=True)
    clock = RealTimeClock(spin_s=a.spin)
    period = 1.0 / a.rate
    late = np.empty(a.cycles)
    t0 = clock.now()
    for k in range(a.cycles):
        deadline = t0 + k * period
        clock.sleep_until(deadline)
        late[k] = clock.now() - deadline
    big = late > period
    p50, p99 = np.percentile(late, [50, 99]) * 1e6
    print(f"{status.message} load {open('/proc/loadavg').read().split()[:3]}")
    print(
        f"{a.cycles} cycles at {a.rate:g} Hz, spin {a.spin * 1e6:.0f} us:"
        f" lateness p50 {p50:.1f} us,"
        f" p99 {p99:.1f} us, max {late.max() * 1e6:.0f} us; late starts (> 1 period)"
        f" {int(big.sum())} = {100 * big.mean():.3f} %"
    )


if __name__ == "__main__":
    main()
