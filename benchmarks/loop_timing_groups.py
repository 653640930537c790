"""Print every loop timing group of session files and check issue 17's criteria.

For each ``raw/segment_*/loop_timing/*`` group: clock, cycles, achieved rate (and its
share of the nominal), late starts (and their share of the cycles), compute p50/p99/max,
period jitter p99, lateness p99/max, whether SCHED_FIFO was granted. The file passes
when every group has ``clock = realtime``, achieved rate >= 99.5 % of nominal and
late_starts <= 0.1 % of its cycles (``docs/control-loop.md``, "The loop process").

Usage:  python benchmarks/loop_timing_groups.py SESSION.h5 [...]
Exit status 1 when a file fails.
"""

from __future__ import annotations

import argparse
import sys

import h5py
import hdf5plugin  # noqa: F401 - the session files' compression filter

MIN_RATE_SHARE = 0.995
MAX_LATE_SHARE = 0.001


def groups(path: str):
    """(name, attrs) of every loop timing group of the file."""
    with h5py.File(path, "r") as f:
        raw = f["raw"]
        for seg in sorted(raw):
            timing = raw[seg].get("loop_timing")
            if timing is None:
                continue
            for name in sorted(timing):
                yield f"{seg}/{name}", dict(timing[name].attrs)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("files", nargs="+")
    a = p.parse_args()
    failed = False
    for path in a.files:
        print(path)
        print(
            f"  {'group':34} {'clock':>8} {'cycles':>7} {'rate %':>7} {'late':>5} {'late %':>7}"
            f" {'comp p50':>9} {'p99':>7} {'max':>8} {'jit p99':>8} {'late p99':>9}"
            f" {'max':>8}  RT"
        )
        ok = True
        for name, at in groups(path):
            cycles = int(at["cycles"])
            share = float(at["achieved_rate_hz"]) / float(at["rate_hz"])
            late = int(at["late_starts"])
            late_share = late / max(cycles, 1)
            good = (
                at["clock"] == "realtime"
                and share >= MIN_RATE_SHARE
                and late_share <= MAX_LATE_SHARE
            )
            ok &= good
            print(
                f"  {name:34} {at['clock']:>8} {cycles:7d} {100 * share:7.2f} {late:5d}"
                f" {100 * late_share:7.3f} {at['compute_us_p50']:8.1f}u"
                f" {at['compute_us_p99']:6.1f}u {at['compute_us_max']:7.0f}u"
                f" {at['period_jitter_us_p99']:7.1f}u {at['lateness_us_p99']:8.1f}u"
                f" {at['lateness_us_max']:7.0f}u"
                f"  {'granted' if at['realtime_granted'] else 'no'}{'' if good else '  FAIL'}"
            )
        print(f"  {'passes' if ok else 'FAILS'}: clock realtime, rate >= 99.5 %, late <= 0.1 %")
        failed |= not ok
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
