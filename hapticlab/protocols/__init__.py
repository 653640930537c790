"""Experiment protocols: what a session does, as YAML files checked against the rig.

A protocol file (``protocols/*.yaml``, schema in ``docs/protocols.md``) names
the tasks of a session (the static postural task and/or the dynamic reaching
task of Börner, Endo & Hirche 2020, sections 2.3.2, 2.4.1, 2.4.2) and their
parameters. :mod:`hapticlab.protocols.schema` validates it with
line-accurate errors, :mod:`hapticlab.protocols.design` draws the randomised
trial list from a seed, :mod:`hapticlab.protocols.limits` checks that the
protocol is possible on a rig.
"""

from hapticlab.protocols.design import draw_trial_list, resolve_seed
from hapticlab.protocols.limits import check_against_rig
from hapticlab.protocols.operator import AutoOperator, InputClosed, NoTerminal, Operator
from hapticlab.protocols.preflight import RigMismatch
from hapticlab.protocols.runner import ExperimentRunner, RunSummary
from hapticlab.protocols.schema import LoadedProtocol, ProtocolSpec, load_protocol
from hapticlab.protocols.session import RunResult, run_session

__all__ = [
    "AutoOperator",
    "ExperimentRunner",
    "InputClosed",
    "LoadedProtocol",
    "NoTerminal",
    "Operator",
    "ProtocolSpec",
    "RigMismatch",
    "RunResult",
    "RunSummary",
    "check_against_rig",
    "draw_trial_list",
    "load_protocol",
    "resolve_seed",
    "run_session",
]
