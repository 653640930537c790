"""The experiment's state machine: states and transitions as data (``transitions`` HSM).

::

    boundary --begin_static--> static(move -> settle -> wait -> perturb -> record) --> boundary
    boundary --begin_dynamic--> dynamic(return -> ready -> reach -> goal) --> boundary
    static, dynamic --abort--> boundary          (moved early, too slow, safety trip, fault)
    boundary --pause--> paused --resume--> boundary
    boundary --end_block--> blockdone --next_block--> boundary
    boundary --finish--> done

Static task (paper 2.3.2/2.4.2): move to the posture in position mode, settle,
random wait, the open-loop position perturbation, record. Dynamic task: return
to the start in position mode, admittance on and a random wait at the start
(``ready``), the go cue and the reach with the perturbation fired when x2
crosses the trigger, the goal reached and held; then back to ``boundary``,
where the trial is stored and the next one chosen. Nothing here waits on a
timer thread: the runner checks each state's condition once per control cycle
on the session clock (``transitions``' ``Timeout`` states use threads and are
not used).
"""

from __future__ import annotations

STATES: list = [
    "boundary",
    {"name": "static", "children": ["move", "settle", "wait", "perturb", "record"]},
    {"name": "dynamic", "children": ["return", "ready", "reach", "goal"]},
    "paused",
    "blockdone",
    "done",
]

TRANSITIONS: list[dict] = [
    {"trigger": "begin_static", "source": "boundary", "dest": "static_move"},
    {"trigger": "arrived", "source": "static_move", "dest": "static_settle"},
    {"trigger": "settled", "source": "static_settle", "dest": "static_wait"},
    {"trigger": "waited", "source": "static_wait", "dest": "static_perturb"},
    {"trigger": "perturbed", "source": "static_perturb", "dest": "static_record"},
    {"trigger": "recorded", "source": "static_record", "dest": "boundary"},
    {"trigger": "begin_dynamic", "source": "boundary", "dest": "dynamic_return"},
    {"trigger": "arrived", "source": "dynamic_return", "dest": "dynamic_ready"},
    {"trigger": "go", "source": "dynamic_ready", "dest": "dynamic_reach"},
    {"trigger": "reached", "source": "dynamic_reach", "dest": "dynamic_goal"},
    {"trigger": "recorded", "source": "dynamic_goal", "dest": "boundary"},
    {"trigger": "abort", "source": ["static", "dynamic"], "dest": "boundary"},
    {"trigger": "pause", "source": "boundary", "dest": "paused"},
    {"trigger": "resume", "source": "paused", "dest": "boundary"},
    {"trigger": "end_block", "source": "boundary", "dest": "blockdone"},
    {"trigger": "next_block", "source": "blockdone", "dest": "boundary"},
    {"trigger": "finish", "source": ["boundary", "blockdone", "paused"], "dest": "done"},
]


def build_machine(model, after_state_change: str | None = None):
    """A ``HierarchicalMachine`` on ``model`` starting at ``boundary``.

    ``after_state_change`` names a method of the model called with the
    ``EventData`` after every transition (``send_event=True``).
    """
    from transitions.extensions import HierarchicalMachine

    return HierarchicalMachine(
        model=model,
        states=STATES,
        transitions=TRANSITIONS,
        initial="boundary",
        auto_transitions=False,
        send_event=True,
        after_state_change=after_state_change,
    )


def diagram(fmt: str = "mermaid") -> str:
    """The machine as a diagram source: ``mermaid`` (no graphviz needed) or ``dot``."""
    from transitions.extensions.diagrams import HierarchicalGraphMachine

    class _Model:
        pass

    if fmt not in ("mermaid", "dot"):
        raise ValueError(f"unknown diagram format {fmt!r}; known: mermaid, dot")
    if fmt == "dot":
        try:
            import graphviz  # noqa: F401
        except ImportError:
            raise RuntimeError("the dot format needs the graphviz package; use mermaid") from None
        engine = "graphviz"
    else:
        engine = "mermaid"
    machine = HierarchicalGraphMachine(
        model=_Model(),
        states=STATES,
        transitions=TRANSITIONS,
        initial="boundary",
        auto_transitions=False,
        graph_engine=engine,
        show_conditions=False,
    )
    return machine.get_graph().draw(None)
