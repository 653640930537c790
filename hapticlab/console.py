"""Progress of long commands (``validate``, ``analyze``) on the terminal.

On a terminal, :func:`progress` shows a rich progress bar with the jobs done,
the elapsed wall time and a wall-clock ETA (rich's estimate from the measured
speed of the jobs finished so far); each message is printed above it. Without
a terminal (a log file, a pipe, the tests) the messages are printed as plain
lines, as before, and no bar is drawn.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import TextIO


def is_terminal(stream: TextIO | None = None) -> bool:
    """Whether ``stream`` (default stdout) is a terminal."""
    stream = sys.stdout if stream is None else stream
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):
        return False


@contextmanager
def progress(
    total: int, description: str, stream: TextIO | None = None, *, bar: bool | None = None
) -> Iterator[Callable[..., None]]:
    """A function ``advance(line=None, steps=1)`` to call per finished job.

    ``line`` is printed (above the bar), ``steps`` jobs are counted done (0 for
    a message that finishes no job).

    Parameters
    ----------
    total : int
        Jobs to do.
    description : str
        Shown before the bar.
    stream : file, optional
        Where to write (default stdout).
    bar : bool, optional
        Draw the bar; default: when ``stream`` is a terminal.
    """
    stream = sys.stdout if stream is None else stream
    if bar is None:
        bar = is_terminal(stream)
    if not bar or total <= 0:

        def advance(line: str | None = None, steps: int = 1) -> None:
            if line is not None:
                print(line, file=stream, flush=True)

        yield advance
        return
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    columns = (
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("elapsed"),
        TimeElapsedColumn(),
        TextColumn("ETA"),
        TimeRemainingColumn(),
    )
    with Progress(*columns, console=Console(file=stream), transient=False) as bar_view:
        task = bar_view.add_task(description, total=total)

        def advance(line: str | None = None, steps: int = 1) -> None:
            if line is not None:
                bar_view.console.print(line, markup=False, highlight=False)
            if steps:
                bar_view.advance(task, steps)

        yield advance
