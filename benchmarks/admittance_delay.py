"""Benchmark: the admittance loop with the delays of real hardware (issue 18).

For force-sensor delays 0, 0.25, 0.5, 1 ms and drive setpoint delays of 1 and 2
periods, on the simulated rig at 1 kHz (the sensor's period mean, D47) and on the
emulated rig (the JR3 board's point samples, D49), with the plain lead and with the
band-split lead (``apparatus.lead_bands_hz``):

- ``--margins``: the worst gain margin, the smallest phase margin and stability over
  the cohort's arm (``hapticlab.apparatus.margins.COHORT``), and the rendered
  admittance's largest magnitude error at 0.2-5 Hz, from the loop model;
- ``--rendered``: the admittance rendered on the rig itself: a multisine force
  (0.2-5 Hz) on the free handle (no arm), ``M`` and ``D`` fitted to the handle's
  motion per frequency (``1/H = -w^2 M + j w D``, ``M`` less the handle's mass) and
  their largest error against ``M_adm``, ``D_adm``;
- ``--small``: ``hapticlab run protocols/small.yaml`` on each rig, linear and
  neuromechanical arm: completed or the trip.

Usage:  python benchmarks/admittance_delay.py --margins --rendered --small
        [--rigs simulated emulated] [--delays-ms 0 0.25 0.5 1] [--setpoint 1 2]
        [--arms linear neuromechanical] [--plain | --plain-only]
        [--figure docs/images/admittance-margins.png] [--experiment experiment.yaml]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

import numpy as np
import yaml

from hapticlab.apparatus import margins as mg
from hapticlab.apparatus.admittance import AdmittanceModel, BandSplitLead
from hapticlab.apparatus.manipulandum import manipulandum_from_rig
from hapticlab.control.loop import ControlLoop
from hapticlab.rig import Rig

ROOT = Path(__file__).resolve().parents[1]
BANDS = [250.0, 12.0]
"""The band-split lead's cut-offs, Hz (devices/emulated.yaml)."""
MULTISINE_HZ = np.array([0.2, 0.4, 0.6, 1.0, 1.4, 2.0, 3.0, 4.0, 5.0])
"""Frequencies of the rendered-admittance test (whole cycles in 5 s)."""


def rig_spec(rig: str, delay_s: float, setpoint: int, participant: str, bands) -> dict:
    """The rig file as a dict: ``devices/simulated.yaml`` at 1 kHz with the sensor's
    period mean ``delay_s`` old and the stages ``setpoint`` periods late, or
    ``devices/emulated.yaml`` with the board's samples ``delay_s`` old and the drives
    ``setpoint`` periods late (bus channels of its own)."""
    if rig == "simulated":
        spec = yaml.safe_load((ROOT / "devices" / "simulated.yaml").read_text())
        spec["rate_hz"] = 1000
        spec["devices"]["force"]["options"].update(rate_hz=1000, latency_s=delay_s)
        for name in ("stage_x1", "stage_x2"):
            spec["devices"][name]["options"]["setpoint_delay_periods"] = setpoint
    else:
        text = (ROOT / "devices" / "emulated.yaml").read_text()
        tag = uuid.uuid4().hex[:8]
        for channel in ("hapticlab-motion", "hapticlab-ft"):
            text = text.replace(f"channel: {channel}", f"channel: {channel}-{tag}")
        spec = yaml.safe_load(text)
        spec["emulators"]["jr3"]["options"]["sensor"]["latency_s"] = delay_s
        for drive in ("drive_x1", "drive_x2"):
            spec["emulators"][drive]["options"]["setpoint_delay_periods"] = setpoint
        for name in ("stage_x1", "stage_x2"):
            spec["devices"][name]["options"]["setpoint_delay_periods"] = setpoint
    spec["simulation"]["participant"] = participant
    spec["apparatus"]["lead_bands_hz"] = bands
    return spec


def model_row(rig: str, delay_s: float, setpoint: int, bands) -> dict:
    """Margins over the cohort and the rendered admittance's error, from the model."""
    T = 1e-3
    n = setpoint
    adm = AdmittanceModel(np.diag([5.0, 5.0]), np.diag([20.0, 20.0]), T, 0.5 * T + n * T)
    if rig == "simulated":  # the mean of the period's 4 physics samples
        samples = mg.force_samples(delay_s, 4, 2.5e-4)
        # the manipulandum leads by the sensor's group_delay_s (latency + the mean's)
        led = sum(w * age for w, age in samples)
    else:  # the newest 2 kHz point sample; the board records its period mean (D49)
        samples = mg.force_samples(delay_s)
        led = 0.0
    ctrl = mg.axis_controller(adm, None if bands is None else BandSplitLead(adm, bands, led))
    plant = mg.AxisPlant.servo()
    ms = [mg.loop_margins(mg.loop_model(plant, arm, ctrl, T, n, samples)) for arm in mg.COHORT]
    free = mg.loop_model(plant, mg.ArmEndpoint(0.0, 0.0, 0.0), ctrl, T, n, samples)
    ratio = mg.rendered_admittance(free, MULTISINE_HZ) / mg.admittance_response(
        5.25, 20.0, MULTISINE_HZ
    )
    worst = min(ms, key=lambda m: m.gain_margin)
    return {
        "GM_dB": worst.gain_margin_db,
        "GM_Hz": worst.gain_margin_hz,
        "PM_deg": min(m.phase_margin_deg for m in ms),
        "stable": all(m.stable for m in ms),
        "model_err_%": 100 * float(np.max(np.abs(np.abs(ratio) - 1.0))),
    }


def rendered(spec: dict, settle_s: float = 1.5, window_s: float = 5.0) -> dict:
    """The admittance rendered on the rig: multisine ``f_ext`` on the free handle."""
    spec = dict(spec)
    spec["simulation"] = dict(spec["simulation"], participant="none", start_position=[0.0, 0.0])
    rng = np.random.default_rng(0)
    phases = rng.uniform(0, 2 * np.pi, MULTISINE_HZ.size)
    amp = np.full(MULTISINE_HZ.size, 0.4)  # N: 1.5 cm at 0.2 Hz, 80 um at 5 Hz
    with Rig.from_text(yaml.safe_dump(spec), "rig.yaml") as rig:
        rig.bring_up()
        m = manipulandum_from_rig(rig)
        m.tare()
        m.enable()
        loop = ControlLoop(rig.clock, rig.spec.rate_hz)
        loop.run(m.step, duration_s=0.05)
        m.start_admittance()
        fs = rig.spec.rate_hz
        n = int(round((settle_s + window_s) * fs))
        xs = np.zeros((n, 2))
        fe = np.zeros((n, 2))
        world = rig.world

        def step(k: int, t: float) -> bool:
            f = float(np.sum(amp * np.sin(2 * np.pi * MULTISINE_HZ * k / fs + phases)))
            fe[k] = (f, -f)
            with world.lock:
                world.set_external_force(fe[k])
            m.step(k, t)
            xs[k] = m.x
            return m.trip is None and k + 1 < n

        loop.run(step)
        trip = m.trip
        M_h = float(rig.spec.apparatus.M_handle[0])
    if trip is not None:
        return {"trip": f"{trip.code}: {trip.message}"}
    k0 = int(round(settle_s * fs))
    X = mg.sine_amplitudes(xs[k0:], fs, MULTISINE_HZ)
    hold = np.exp(-0.5j * 2 * np.pi * MULTISINE_HZ / fs)[:, None]  # held over a period
    F = mg.sine_amplitudes(fe[k0:], fs, MULTISINE_HZ) * hold
    w = 2 * np.pi * MULTISINE_HZ
    out = {"trip": None}
    for axis in (0, 1):
        inv = F[:, axis] / X[:, axis]  # -w^2 M + j w D
        M = -inv.real / w**2 - M_h
        D = inv.imag / w
        out[f"M{axis + 1}"] = M
        out[f"D{axis + 1}"] = D
    M_err = max(np.max(np.abs(out[k] / 5.0 - 1)) for k in ("M1", "M2"))
    D_err = max(np.max(np.abs(out[k] / 20.0 - 1)) for k in ("D1", "D2"))
    ideal = mg.admittance_response(5.25, 20.0, MULTISINE_HZ)
    mag = max(np.max(np.abs(np.abs(X[:, a] / F[:, a]) / np.abs(ideal) - 1)) for a in (0, 1))
    out.update({"M_err_%": 100 * M_err, "D_err_%": 100 * D_err, "mag_err_%": 100 * mag})
    return out


def small(spec: dict) -> str:
    """``hapticlab run protocols/small.yaml`` on the rig: "ok" or the trip."""
    with tempfile.TemporaryDirectory() as tmp:
        rig_file = Path(tmp) / "rig.yaml"
        rig_file.write_text(yaml.safe_dump(spec))
        cmd = [
            sys.executable, "-m", "hapticlab.cli", "run", str(ROOT / "protocols" / "small.yaml"),
            "--rig", str(rig_file), "--participant", "SIM", "--file", str(Path(tmp) / "s.h5"),
            "--yes", "--seed", "1",
        ]  # fmt: skip
        p = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
        trips = [line for line in p.stdout.splitlines() if "SAFETY TRIP" in line]
        if p.returncode == 0 and not trips:
            return "ok"
        return (trips[0] if trips else p.stderr.strip().splitlines()[-1])[:80]


def figure(path: Path) -> None:
    """The worst gain margin over the cohort against the force delay (model)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    delays = [0.0, 0.25, 0.5, 0.75, 1.0]
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.5), sharey=True)
    titles = {
        "simulated": "simulated rig 1 kHz (period mean)",
        "emulated": "emulated rig 1 kHz (point sample)",
    }
    for ax, rig in zip(axes, titles, strict=True):
        for sp, ls in ((1, "-"), (2, "--")):
            for name, bands, c in (
                ("plain lead", None, "tab:red"),
                ("band-split", BANDS, "tab:blue"),
            ):
                gm = [model_row(rig, d * 1e-3, sp, bands)["GM_dB"] for d in delays]
                ax.plot(delays, gm, ls, color=c, marker="o", label=f"{name}, setpoint delay {sp}")
        ax.axhline(0, color="k", lw=0.8)
        ax.set_title(titles[rig])
        ax.set_xlabel("force-sensor delay (ms)")
    axes[0].set_ylabel("worst gain margin over the cohort (dB)")
    axes[1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def experiment(spec: dict, protocol: str, methods=("fji", "mfji")) -> str:
    """``hapticlab run`` of ``protocol`` on the rig, then ``hapticlab analyze`` of its
    file: D's error against the simulated truth (%, D11 / D12 / D21 / D22) per method.
    The files of ``hapticlab run`` hold the true pi only, so D's truth is the simulated
    participant's joint damping (``world.participant.truth()["D_q"]``: the linear arm's
    constant; for the neuromechanical arm only its value at rest, so use the linear arm)."""
    import json

    with tempfile.TemporaryDirectory() as tmp:
        rig_file = Path(tmp) / "rig.yaml"
        rig_file.write_text(yaml.safe_dump(spec))
        session = Path(tmp) / "s.h5"
        cli = [sys.executable, "-m", "hapticlab.cli"]
        run = cli + ["run", str(ROOT / "protocols" / protocol), "--rig", str(rig_file)]
        run += ["--participant", "SIM", "--file", str(session), "--yes", "--seed", "1"]
        t0 = time.time()
        p = subprocess.run(run, capture_output=True, text=True, cwd=ROOT)
        wall = time.time() - t0
        if p.returncode != 0:
            return f"run failed ({wall:.0f} s): {p.stdout.strip().splitlines()[-1][:80]}"
        with Rig.from_text(yaml.safe_dump(spec), "rig.yaml") as rig:
            truth = rig.world.participant.truth()
        out = [f"run {wall:.0f} s wall"]
        for method in methods:
            js = Path(tmp) / f"{method}.json"
            cmd = cli + ["analyze", str(session), "--method", method, "--json", str(js)]
            cmd += ["--bootstrap", "0"]
            subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, check=True)
            result = json.loads(js.read_text())
            if isinstance(result, list):
                result = result[0]
            D = np.asarray(result["D_q"], dtype=float)
            D_true = np.asarray(truth["D_q"], dtype=float)
            err = 100 * (D.ravel() / D_true.ravel() - 1)
            out.append(f"{method} D err {' / '.join(f'{e:+.1f}' for e in err)} %")
        return ", ".join(out)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--margins", action="store_true")
    p.add_argument("--rendered", action="store_true")
    p.add_argument("--small", action="store_true")
    p.add_argument("--rigs", nargs="+", default=["simulated", "emulated"])
    p.add_argument("--delays-ms", type=float, nargs="+", default=[0.0, 0.25, 0.5, 1.0])
    p.add_argument("--setpoint", type=int, nargs="+", default=[1, 2])
    p.add_argument("--arms", nargs="+", default=["linear", "neuromechanical"])
    p.add_argument("--plain", action="store_true", help="also the plain lead (no bands)")
    p.add_argument("--plain-only", action="store_true", help="only the plain lead")
    p.add_argument("--figure", type=Path, help="write the margins figure (PNG) here")
    p.add_argument(
        "--experiment",
        metavar="PROTOCOL",
        help="also run PROTOCOL (e.g. experiment.yaml) on each rig and analyse its D",
    )
    args = p.parse_args()
    if args.figure:
        figure(args.figure)
    designs = [("bands", BANDS)] + ([("plain", None)] if args.plain else [])
    if args.plain_only:
        designs = [("plain", None)]
    for rig in args.rigs:
        for setpoint in args.setpoint:
            for delay_ms in args.delays_ms:
                for name, bands in designs:
                    row = f"{rig:9s} sp {setpoint} force {delay_ms:4.2f} ms {name:5s}"
                    if args.margins:
                        r = model_row(rig, delay_ms * 1e-3, setpoint, bands)
                        row += (
                            f" | GM {r['GM_dB']:5.1f} dB at {r['GM_Hz']:4.0f} Hz,"
                            f" PM {r['PM_deg']:4.1f} deg,"
                            f" {'stable' if r['stable'] else 'UNSTABLE'},"
                            f" model |Y| err {r['model_err_%']:.1f} %"
                        )
                    spec = rig_spec(rig, delay_ms * 1e-3, setpoint, "linear", bands)
                    if args.rendered:
                        t0 = time.time()
                        r = rendered(spec)
                        if r["trip"]:
                            row += f" | rendered: trip {r['trip']}"
                        else:
                            row += (
                                f" | rendered M err {r['M_err_%']:.1f} %,"
                                f" D err {r['D_err_%']:.1f} %,"
                                f" |Y| err {r['mag_err_%']:.1f} % ({time.time() - t0:.0f} s)"
                            )
                    if args.experiment:
                        for arm in args.arms:
                            spec = rig_spec(rig, delay_ms * 1e-3, setpoint, arm, bands)
                            row += (
                                f" | {args.experiment} {arm}: {experiment(spec, args.experiment)}"
                            )
                    if args.small:
                        for arm in args.arms:
                            spec = rig_spec(rig, delay_ms * 1e-3, setpoint, arm, bands)
                            row += f" | small {arm}: {small(spec)}"
                    print(row, flush=True)


if __name__ == "__main__":
    main()
