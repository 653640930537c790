"""The whole paper experiment on the simulated rig, unattended, then analysed.

``hapticlab run protocols/experiment.yaml --rig devices/simulated.yaml --yes``
(100 static trials, then 3 dynamic blocks of 60 reaches, 60 of them perturbed)
with the simulated linear arm as participant, then ``hapticlab analyze`` on the
file it wrote. The estimates must recover the participant's true pi, D and K.
Measured on this device path (seed 1, FJI, u_ext from the force sensor, D39):
pi 0.1 / 0.5 / 0.0 %, D 2.9 / 1.7 / 2.9 / 4.1 %, K11 15 %, K12 16 %, K22 45 %.
Tolerances: pi 2 % and D 6 %, the validation study's; K11 and K12 25 %, K22 50 %
(FJI's stiffness bias, as in the direct simulation: K 15 / 4 / 32 %); model-
corrected FJI (mfji, D44) removes most of that bias, to D 2 % and K 15 %. With
u_ext from eq 25-26 instead (``external_force="admittance"``) D is 6.6 / 5.2 /
6.4 / 7.5 %: the sampled admittance renders eq 25-26 with a damping-like error
of -0.3 N s/m that eq 25-26 cannot see (docs/decisions.md D30, D34, D39). This
is the slowest test (about 14 minutes on one worker: 23 min of experiment at 4 kHz).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hapticlab.sim.arm import ArmParameters
from hapticlab.sim.linear_arm import D_Q_SIM, K_Q_SIM

pytestmark = pytest.mark.slow  # its module fixture records the whole experiment

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("e2e")
    command = "run protocols/experiment.yaml --rig devices/simulated.yaml --yes --seed 1"
    cmd = [sys.executable, "-m", "hapticlab.cli", *command.split()]
    cmd += ["--participant", "SIM", "--out", str(out)]
    run = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    assert "Session completed: 280 trials completed" in run.stdout
    (path,) = out.glob("SIM_experiment_*.h5")
    return path


def _analysed(recorded: Path, out: Path, method: str) -> dict:
    """``hapticlab analyze`` on the recorded file; NAE (%) of pi, D, K against the truth."""
    cmd = [sys.executable, "-m", "hapticlab.cli", "analyze", str(recorded), "--json", str(out)]
    cmd += ["--bootstrap-isolation", "fixed"]  # the intervals are not what this test checks
    run = subprocess.run([*cmd, "--method", method], cwd=ROOT, capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    summary = json.loads(out.read_text())
    if isinstance(summary, list):
        (summary,) = summary
    assert summary["n_windows"] == 41  # 60 perturbed reaches, windows of 20
    return {
        "pi": np.abs(np.asarray(summary["pi"]) / ArmParameters().pi - 1) * 100,
        "D": np.abs(np.asarray(summary["D_q"]) / D_Q_SIM - 1) * 100,
        "K": np.abs(np.asarray(summary["K_q"]) / K_Q_SIM - 1) * 100,
    }


def test_the_recorded_experiment_analyses_to_the_truth(recorded, tmp_path):
    nae = _analysed(recorded, tmp_path / "fji.json", "fji")
    assert nae["pi"].max() < 2.0, nae
    assert nae["D"].max() < 6.0, nae
    K = nae["K"]
    assert K[0, 0] < 25.0 and K[0, 1] < 25.0 and K[1, 1] < 50.0, nae


def test_model_corrected_fji_removes_most_of_the_stiffness_bias(recorded, tmp_path):
    """mFJI on the same file (measured: D 0.4 / 0.5 / 0.4 / 0.4 %, K 9.1 / 2.8 / 0.2 %)."""
    nae = _analysed(recorded, tmp_path / "mfji.json", "mfji")
    assert nae["D"].max() < 2.0, nae
    assert nae["K"].max() < 15.0, nae
