"""The operator's live view: filled by the runner, drawn without a terminal, out of prompts."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from hapticlab.protocols.live import (
    LiveOperator,
    LiveSnapshot,
    LiveView,
    sparkline,
    workspace_plot,
)
from hapticlab.protocols.operator import AutoOperator
from hapticlab.protocols.session import run_session

SIMULATED = Path(__file__).resolve().parents[1] / "devices" / "simulated.yaml"
WORKSPACE = ((-0.2, 0.2), (-0.1, 0.2))


def test_a_run_with_the_view_fills_the_snapshot_and_draws_it(small, tmp_path):
    screen = io.StringIO()
    messages = io.StringIO()
    result = run_session(
        small, SIMULATED, "P01", tmp_path, yes=True, operator=AutoOperator(messages), live=screen
    )
    assert result.summary.status == "completed"
    drawn = screen.getvalue()
    assert "hapticlab run" in drawn and "ETA" in drawn and "safety ok" in drawn
    assert "dynamic block 2 (3/3)" in drawn and "p99 compute" in drawn
    assert "state \x1b[36mdynamic_" in drawn  # the state machine's state
    text = messages.getvalue()
    assert "Start dynamic block 2 (3 trials)? -> yes" in text  # prompts still answered
    assert "trial 1/8 done" in drawn  # the log lines go above the view


def test_the_snapshot_ring_buffers_give_the_latest_path_in_order():
    s = LiveSnapshot(4000.0, 10, 0, WORKSPACE, size=4)
    assert s.every == 80
    for i in range(6):
        s.path[s.n % s.size] = (0.01 * i, 0.0)
        s.n += 1
    view = LiveView(s, io.StringIO())
    order = np.arange(max(0, s.n - s.size), s.n) % s.size
    assert np.allclose(s.path[order][:, 0], [0.02, 0.03, 0.04, 0.05])
    plot = workspace_plot(s, s.path[order])
    assert plot.count("●") == 1 and plot.count("·") == 3
    assert view.render() is not None


def test_eta_is_remaining_trials_times_the_wall_time_per_trial():
    from hapticlab.protocols import live

    s = LiveSnapshot(1000.0, 10, 0, WORKSPACE)
    assert live._eta(s) == "estimating"
    s.wall_start = 0.0
    s.wall_done.extend([10.0, 20.0, 30.0])
    s.done = 3
    assert live._eta(s) == "1 min 10 s"  # 7 trials left at 10 s each


def test_sparkline_scales_to_the_top():
    assert sparkline(np.array([0.0, 5.0, 10.0]), 10.0) == "▁▅█"
    assert sparkline(np.array([20.0]), 10.0) == "█"  # clipped


class Asking:
    """An operator that records whether the view was drawn while it was asked."""

    def __init__(self, view: LiveView) -> None:
        self.view = view
        self.drawn_while_asked: list[bool] = []

    def confirm(self, question: str, default: bool = True) -> bool:
        self.drawn_while_asked.append(self.view.running)
        return default

    def choose(self, question, options, default):
        self.drawn_while_asked.append(self.view.running)
        return default

    def ask_number(self, question, default, low, high):
        self.drawn_while_asked.append(self.view.running)
        return default

    def info(self, message: str) -> None:
        raise AssertionError("messages go above the running view")

    def progress(self, text: str) -> None:
        raise AssertionError("progress lines go above the running view")


def test_prompts_stop_the_view_and_start_it_again():
    view = LiveView(LiveSnapshot(1000.0, 4, 0, WORKSPACE), io.StringIO())
    asking = Asking(view)
    op = LiveOperator(asking, view)
    view.start()
    try:
        assert op.confirm("Start?", True) is True
        assert op.choose("Paused.", ("resume", "abort"), "resume") == "resume"
        assert op.ask_number("n", 1.0, 0.0, 2.0) == 1.0
        assert view.running
        op.info("above the view")
        op.progress("trial 1/4 done")
    finally:
        view.stop()
    assert asking.drawn_while_asked == [False, False, False]
