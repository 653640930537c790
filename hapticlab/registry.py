"""One registry mechanism for every choice hapticlab makes by name.

Device backends, emulators and isolation methods are all chosen by a name in
a file or on the command line. Each kind of choice is one :class:`Registry`:
built-in entries are a table of ``"module:attribute"`` targets (imported only
when chosen, so ``hapticlab --help`` and the configuration loader stay light),
a lab adds its own through an entry-point group without editing hapticlab,
and tests or notebooks add one at run time with :meth:`Registry.add`. Each
entry may carry metadata (``info``) that is known without importing it, for
example what an isolation method needs.

An unknown name is an :class:`UnknownChoiceError` that lists the known ones,
as MNE's ``_check_option`` does; :func:`check_option` is the same check for a
closed tuple of values.

This module imports nothing beyond the standard library.
"""

from __future__ import annotations

import functools
import importlib
import sys
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from importlib.metadata import EntryPoint, entry_points
from types import MappingProxyType
from typing import Any


class UnknownChoiceError(ValueError, LookupError):
    """A name that is not among the allowed ones; the message lists them."""


def _describe(what: str, value: object, allowed: Iterable[str], where: str) -> str:
    known = ", ".join(repr(a) for a in allowed) or "none"
    at = f"{where}: " if where else ""
    return f"{at}unknown {what} {value!r}; allowed: {known}"


def check_option(what: str, value: object, allowed: Iterable[str], where: str = "") -> str:
    """``value`` if it is one of ``allowed``, else :class:`UnknownChoiceError`.

    Parameters
    ----------
    what : str
        What is chosen (``"static_reference"``), for the message.
    value : object
        The choice as given.
    allowed : iterable of str
        The allowed values.
    where : str, optional
        Where the choice was made (a file and line, an option), prefixed to the message.
    """
    allowed = tuple(allowed)
    if not isinstance(value, str) or value not in allowed:
        raise UnknownChoiceError(_describe(what, value, allowed, where))
    return value


@functools.cache
def plugin_entry_points(group: str) -> tuple[EntryPoint, ...]:
    """The installed entry points of ``group``, read once per process.

    Reading the installed distributions' metadata takes tens of milliseconds, and
    registries are read in hot places (every bootstrap replicate looks its method
    up), so the scan is cached; :func:`refresh_plugins` reads them again (after
    installing a plug-in into a running process).
    """
    return tuple(entry_points(group=group))


def refresh_plugins() -> None:
    """Forget the cached entry points, so that the next look-up reads them again."""
    plugin_entry_points.cache_clear()


@dataclass(frozen=True)
class Entry:
    """One registered choice: its name, what it loads and its metadata.

    ``target`` is a ``"module:attribute"`` string (loaded on first use), an
    entry point, or the object itself.
    """

    name: str
    target: Any
    info: Mapping[str, Any] = field(default_factory=lambda: MappingProxyType({}))


class Registry:
    """Named choices of one kind (see the module docstring).

    Parameters
    ----------
    what : str
        What the entries are, for messages (``"stage backend"``).
    group : str, optional
        Entry-point group through which other packages add entries.
    """

    def __init__(self, what: str, group: str | None = None) -> None:
        self.what = what
        self.group = group
        self._entries: dict[str, Entry] = {}
        self._runtime: dict[str, Entry] = {}
        self._loaded: dict[str, Any] = {}

    # ------------------------------------------------------------------ building
    def add(self, name: str, target: Any, *, replace: bool = False, **info: Any) -> None:
        """Register ``target`` under ``name`` (built-in table or run time).

        Run-time entries win over built-in ones and entry points; ``replace``
        must be True to change a name that is already registered here.
        """
        if not isinstance(name, str) or not name:
            raise ValueError(f"a {self.what} needs a non-empty name, got {name!r}")
        if name in self._runtime and not replace:
            raise ValueError(f"{self.what} {name!r} is already registered")
        self._runtime[name] = Entry(name, target, MappingProxyType(dict(info)))
        self._loaded.pop(name, None)

    def builtin(self, name: str, target: str, **info: Any) -> None:
        """Declare a built-in entry (``"module:attribute"``, loaded when chosen)."""
        self._entries[name] = Entry(name, target, MappingProxyType(dict(info)))

    def remove(self, name: str) -> None:
        """Forget a run-time entry (tests)."""
        self._runtime.pop(name, None)
        self._loaded.pop(name, None)

    # ------------------------------------------------------------------ reading
    def _plugins(self) -> dict[str, Entry]:
        if self.group is None:
            return {}
        return {ep.name: Entry(ep.name, ep) for ep in plugin_entry_points(self.group)}

    def _all(self) -> dict[str, Entry]:
        out = self._plugins()
        out.update(self._entries)  # hapticlab's own table wins over a plug-in's name
        out.update(self._runtime)
        return out

    def names(self) -> tuple[str, ...]:
        """The registered names: built-in ones in table order, then the others sorted."""
        extra = sorted(n for n in self._all() if n not in self._entries)
        return (*self._entries, *extra)

    def __contains__(self, name: object) -> bool:
        return isinstance(name, str) and name in self._all()

    def __iter__(self) -> Iterator[str]:
        return iter(self.names())

    def entry(self, name: str, where: str = "") -> Entry:
        """The entry of ``name``; :class:`UnknownChoiceError` listing the known names."""
        entries = self._all()
        if not isinstance(name, str) or name not in entries:
            raise UnknownChoiceError(_describe(self.what, name, self.names(), where))
        return entries[name]

    def check(self, name: str, where: str = "") -> str:
        """``name`` if registered, else :class:`UnknownChoiceError` listing the known names."""
        self.entry(name, where)
        return name

    def info(self, name: str) -> Mapping[str, Any]:
        """The metadata of ``name`` (known without importing it)."""
        return self.entry(name).info

    def load(self, name: str, where: str = "") -> Any:
        """The object registered as ``name``, imported on first use."""
        if name in self._loaded and name not in self._runtime:
            return self._loaded[name]
        target = self.entry(name, where).target
        if isinstance(target, str):
            module, _, attr = target.partition(":")
            obj = importlib.import_module(module)
            for part in attr.split(".") if attr else ():
                obj = getattr(obj, part)
        elif isinstance(target, EntryPoint):
            obj = target.load()
        else:
            obj = target
        self._loaded[name] = obj
        return obj


def lazy_exports(
    package: str, exports: Mapping[str, str]
) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """``__getattr__`` and ``__dir__`` for a package that exports names of its modules
    lazily (PEP 562): ``exports`` maps each name to the submodule that defines it, which
    is imported on first use, so importing the package stays light.

    Use in the package's ``__init__``: ``__getattr__, __dir__ = lazy_exports(__name__,
    EXPORTS)`` with ``__all__ = sorted(EXPORTS)``.
    """

    def __getattr__(name: str) -> Any:
        module = exports.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(f"{package}.{module}"), name)
        setattr(sys.modules[package], name, value)
        return value

    def __dir__() -> list[str]:
        return sorted(set(vars(sys.modules[package])) | set(exports))

    return __getattr__, __dir__
