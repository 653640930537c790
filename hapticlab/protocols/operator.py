"""The operator's side of a session: prompts, messages, progress.

:class:`TerminalOperator` asks on the terminal and validates every answer
(asking again until it is valid); :class:`AutoOperator` (``hapticlab run
--yes``) answers every prompt with its default and only prints, for
unattended and simulated runs. Both write to a text stream (stdout by
default). End of input at a prompt is never taken as an answer: it raises
:class:`InputClosed` and the session stops safely.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Callable, Sequence
from typing import Protocol, TextIO


class InputClosed(Exception):
    """End of input (EOF) at a prompt: nobody is there to answer, the session stops."""


class NoTerminal(Exception):
    """Prompts were needed but stdin is not a terminal (and ``--yes`` was not given)."""


def require_terminal(stdin: TextIO | None = None) -> None:
    """Raise :class:`NoTerminal` unless ``stdin`` (default ``sys.stdin``) is a terminal."""
    stream = sys.stdin if stdin is None else stdin
    try:
        tty = stream is not None and stream.isatty()
    except (AttributeError, ValueError):
        tty = False
    if not tty:
        raise NoTerminal(
            "stdin is not a terminal, so nobody can confirm the prompts: "
            "pass --yes for unattended runs"
        )


class Operator(Protocol):
    """What the session asks of the person running it."""

    def ask_number(self, question: str, default: float, low: float, high: float) -> float:
        """A number in ``[low, high]``; empty input takes ``default``."""
        ...

    def confirm(self, question: str, default: bool = True) -> bool: ...

    def choose(self, question: str, options: Sequence[str], default: str) -> str:
        """One of ``options`` (a unique prefix is enough)."""
        ...

    def info(self, message: str) -> None: ...

    def progress(self, text: str) -> None:
        """A status line that replaces the previous one."""
        ...


class AutoOperator:
    """Answers every prompt with its default (``--yes``) and reports what it answered."""

    def __init__(self, out: TextIO | None = None) -> None:
        self.out = out or sys.stdout

    def ask_number(self, question: str, default: float, low: float, high: float) -> float:
        self.info(f"{question} [{default}] -> {default}")
        return float(default)

    def confirm(self, question: str, default: bool = True) -> bool:
        self.info(f"{question} -> {'yes' if default else 'no'}")
        return default

    def choose(self, question: str, options: Sequence[str], default: str) -> str:
        self.info(f"{question} ({'/'.join(options)}) -> {default}")
        return default

    def info(self, message: str) -> None:
        print(message, file=self.out, flush=True)

    def progress(self, text: str) -> None:
        print(text, file=self.out, flush=True)


class TerminalOperator(AutoOperator):
    """Prompts on the terminal; an invalid answer is refused and asked again.

    Parameters
    ----------
    read : callable
        Reads one answer given a prompt (default :func:`input`).
    out : text stream
    """

    def __init__(self, read: Callable[[str], str] = input, out: TextIO | None = None) -> None:
        super().__init__(out)
        self.read = read

    def _read(self, prompt: str) -> str:
        try:
            return self.read(prompt).strip()
        except EOFError:
            raise InputClosed(f"end of input at the prompt {prompt.strip()!r}") from None

    def ask_number(self, question: str, default: float, low: float, high: float) -> float:
        while True:
            answer = self._read(f"{question} [{default}]: ")
            if not answer:
                return float(default)
            try:
                value = float(answer)
            except ValueError:
                value = math.nan
            if math.isfinite(value) and low <= value <= high:
                return value
            self.info(f"please type a number between {low:g} and {high:g}")

    def confirm(self, question: str, default: bool = True) -> bool:
        hint = "Y/n" if default else "y/N"
        while True:
            answer = self._read(f"{question} [{hint}]: ").lower()
            if not answer:
                return default
            if answer in ("y", "yes", "n", "no"):
                return answer.startswith("y")
            self.info("please answer y or n")

    def choose(self, question: str, options: Sequence[str], default: str) -> str:
        while True:
            answer = self._read(f"{question} ({'/'.join(options)}) [{default}]: ").lower()
            if not answer:
                return default
            matches = [o for o in options if o.startswith(answer)]
            if len(matches) == 1:
                return matches[0]
            self.info(f"please answer one of {', '.join(options)}")
