"""The three-trial static protocol of the run tests (a session of a few seconds).

Used by ``test_protocol_run.py``, ``test_resume_rig.py`` and ``test_prompts_pty.py``;
the prompt tests settle longer, so that a key can arrive during a trial.
"""

from __future__ import annotations


def tiny_protocol(settle_s: float = 0.1) -> str:
    """Three static trials at one posture, ``settle_s`` of settling before each."""
    return f"""\
protocol: tiny
seed: 3
tasks: [static]
static:
  postures: [[0.0, 0.45]]
  angles_deg: [15, 105, 195]
  random_wait: [0.2, 0.3]
  settle: {settle_s}
  record_after: 0.5
"""
