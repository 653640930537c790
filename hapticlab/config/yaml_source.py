"""YAML configuration files with line numbers, and pydantic errors that point at them.

:func:`load_yaml` reads a file into plain Python objects and records where
every field is: a map from the field's path (a tuple of mapping keys and list
indices) to its ``(line, column)``, both 1-based. :func:`validate` runs a
pydantic model on (part of) the data and turns its errors into a
:class:`ConfigError` whose message is ``FILE:LINE: FIELD.PATH: problem
(allowed: ...)``, the line being that of the offending field (for a missing
field: its parent; for an unknown field: its key).

The loader is PyYAML's safe loader with two changes: floats in exponent form
without a dot (``1e-6``) are floats, as in YAML 1.2, not strings; and a key
given twice in one mapping is an error instead of silently keeping the last.
"""

from __future__ import annotations

import math
import re
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml
from pydantic import BaseModel, ValidationError

FieldPath = tuple[Any, ...]
"""Path of a field: mapping keys and list indices from the top of the file."""


def format_path(path: FieldPath) -> str:
    """``("devices", "force", "options")`` -> ``"devices.force.options"``."""
    return ".".join(str(p) for p in path)


class ConfigError(ValueError):
    """A configuration file is wrong; the message says where and why.

    The message is ``FILE:LINE: FIELD.PATH: problem (allowed: a, b)``; the
    line is left out when unknown, the field when the problem concerns the
    whole file, the allowed part when there is no closed set of values. When
    validation finds several problems, one such line per problem follows;
    the attributes describe the first.

    Attributes
    ----------
    file : str
        The file (as given to the loader).
    line : int or None
        1-based line of the field.
    field : str
        Dotted path of the field, ``""`` for the whole file.
    problem : str
        What is wrong.
    allowed : tuple of str
        The allowed values or field names, when known.
    path : tuple
        The field path as keys and indices.
    column : int or None
        1-based column of the field.
    """

    def __init__(
        self,
        file: str,
        line: int | None,
        field: FieldPath | str,
        problem: str,
        allowed: typing.Iterable[str] = (),
        column: int | None = None,
        more: typing.Sequence[ConfigError] = (),
    ) -> None:
        self.file = str(file)
        self.line = line
        self.path: FieldPath = (
            tuple(field.split(".")) if isinstance(field, str) and field else tuple(field or ())
        )
        self.field = format_path(self.path)
        self.problem = problem
        self.allowed = tuple(str(a) for a in allowed)
        self.column = column
        self.more = tuple(more)
        super().__init__("\n".join([self.line_text(), *(e.line_text() for e in self.more)]))

    def line_text(self) -> str:
        """This error alone, on one line."""
        where = self.file if self.line is None else f"{self.file}:{self.line}"
        text = (
            f"{where}: {self.field}: {self.problem}" if self.field else f"{where}: {self.problem}"
        )
        if self.allowed:
            text += f" (allowed: {', '.join(self.allowed)})"
        return text


# ---------------------------------------------------------------------------- loading
class _Loader(yaml.SafeLoader):
    """Safe loader reading ``1e-6`` as a float (YAML 1.2).

    A value its constructor cannot build (a date such as ``2001-13-45``) is a
    YAML error at that value's line instead of a bare ``ValueError``.
    """

    def construct_object(self, node: yaml.Node, deep: bool = False) -> Any:
        try:
            return super().construct_object(node, deep)
        except (ValueError, TypeError, OverflowError) as exc:
            raise yaml.constructor.ConstructorError(
                None, None, f"cannot read this value: {exc}", node.start_mark
            ) from exc


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(
        r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
        |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
        |\.[0-9][0-9_]*(?:[eE][-+][0-9]+)?
        |[-+]?\.(?:inf|Inf|INF)
        |\.(?:nan|NaN|NAN))$""",
        re.VERBOSE,
    ),
    list("-+0123456789."),
)


@dataclass(frozen=True)
class YamlSource:
    """A parsed YAML file: its data and where each field is.

    Attributes
    ----------
    file : str
        File name used in messages.
    text : str
        The YAML text.
    data : object
        The parsed document (plain dicts, lists and scalars).
    marks : dict
        Field path -> ``(line, column)``, 1-based. For a mapping entry this
        is the position of its key, for a list item that of the item; the
        empty path is the document.
    """

    file: str
    text: str
    data: Any
    marks: dict[FieldPath, tuple[int, int]] = field(default_factory=dict)

    def locate(self, path: FieldPath) -> tuple[int, int] | None:
        """Position of the deepest element of ``path`` present in the file."""
        path = tuple(path)
        for n in range(len(path), -1, -1):
            if path[:n] in self.marks:
                return self.marks[path[:n]]
        return None

    def line(self, path: FieldPath) -> int | None:
        """Line of the deepest element of ``path`` present in the file."""
        mark = self.locate(path)
        return None if mark is None else mark[0]

    def get(self, path: FieldPath, default: Any = None) -> Any:
        """The value at ``path``, ``default`` when absent."""
        value = self.data
        for key in path:
            try:
                value = value[key]
            except (KeyError, IndexError, TypeError):
                return default
        return value

    def error(
        self,
        path: FieldPath,
        problem: str,
        allowed: typing.Iterable[str] = (),
        at: FieldPath | None = None,
    ) -> ConfigError:
        """A :class:`ConfigError` for the field at ``path`` (to be raised by the caller).

        The line is that of ``path`` (or of ``at`` when given), see :meth:`locate`.
        """
        mark = self.locate(path if at is None else at)
        line, column = (None, None) if mark is None else mark
        return ConfigError(self.file, line, tuple(path), problem, allowed, column)


def _pos(node: yaml.Node) -> tuple[int, int]:
    return node.start_mark.line + 1, node.start_mark.column + 1


def _record(
    loader: _Loader, node: yaml.Node, path: FieldPath, marks: dict, file: str, depth: int = 0
) -> None:
    """Record the positions below ``node`` (``path`` itself is recorded by the caller)."""
    if depth > 100:  # aliases cannot recurse in safe YAML, but stay bounded
        return
    if isinstance(node, yaml.MappingNode):
        seen: dict[Any, int] = {}
        start, end = node.start_mark.index, node.end_mark.index
        for key_node, value_node in node.value:
            key = loader.construct_object(key_node, deep=True)
            sub = (*path, key)
            line, column = _pos(key_node)
            # keys brought in by a merge key (<<: *anchor) lie outside and may be overridden
            if start <= key_node.start_mark.index <= end:
                if key in seen:
                    problem = f"duplicate key (first given at line {seen[key]})"
                    raise ConfigError(file, line, sub, problem, (), column)
                seen[key] = line
            marks[sub] = (line, column)
            _record(loader, value_node, sub, marks, file, depth + 1)
    elif isinstance(node, yaml.SequenceNode):
        for i, item in enumerate(node.value):
            sub = (*path, i)
            marks[sub] = _pos(item)
            _record(loader, item, sub, marks, file, depth + 1)


MAX_FILE_BYTES = 1 << 20
"""Largest configuration file, bytes (the shipped files are a few kB)."""

MAX_DEPTH = 32
"""Deepest nesting of mappings and lists (the shipped files nest 4 deep)."""

MAX_NODES = 20_000
"""Most values a document may have once its aliases are expanded: aliases stay (merge keys
use them) but an alias bomb is refused."""

MAX_DIGITS = 30
"""Most digits of an integer written in a file (an int64 has 19)."""

INT_LIMIT = 2**63 - 1
"""Largest magnitude of an integer value (session files store int64)."""

_NON_PRINTABLE = re.compile(
    "[^\x09\x0a\x0d\x20-\x7e\x85\xa0-\ud7ff\ue000-\ufffd\U00010000-\U0010ffff]"
)
_PLAIN_INT = re.compile(r"^[-+]?(?:0[box])?[0-9a-fA-F_]+$")


def _line_of(text: str, index: int) -> tuple[int, int]:
    """1-based line and column of character ``index`` of ``text``."""
    line = text.count("\n", 0, index) + 1
    return line, index - (text.rfind("\n", 0, index) + 1) + 1


def _check_text(text: str, file: str) -> None:
    """Refuse oversized text and characters YAML does not allow (NUL, control bytes)."""
    if len(text.encode("utf-8", "surrogatepass")) > MAX_FILE_BYTES:
        raise ConfigError(file, None, (), f"the file is larger than {MAX_FILE_BYTES} bytes")
    bad = _NON_PRINTABLE.search(text)
    if bad is not None:
        line, column = _line_of(text, bad.start())
        code = f"U+{ord(bad.group()):04X}"
        problem = f"control character {code} is not allowed in a YAML file"
        raise ConfigError(file, line, (), problem, (), column)


def _prescan(text: str, file: str) -> None:
    """Bound nesting depth, alias expansion and integer length before composing the document.

    PyYAML's parser is iterative, its composer and constructor recursive: a
    deep document would overflow the stack there, and aliases expanded by a
    validator would grow exponentially ("billion laughs").
    """
    sizes: dict[str, int] = {}
    stack: list[list[Any]] = []  # [anchor, expanded size] of the open collections
    total = 0

    def fail(event: yaml.Event, problem: str) -> ConfigError:
        line, column = event.start_mark.line + 1, event.start_mark.column + 1
        return ConfigError(file, line, (), problem, (), column)

    def add(event: yaml.Event, n: int) -> None:
        nonlocal total
        total += n
        if total > MAX_NODES:
            raise fail(
                event,
                f"the document expands to more than {MAX_NODES} values "
                "(too many or too deeply repeated YAML aliases)",
            )
        if stack:
            stack[-1][1] += n

    for event in yaml.parse(text, Loader=_Loader):
        if isinstance(event, (yaml.MappingStartEvent, yaml.SequenceStartEvent)):
            if len(stack) >= MAX_DEPTH:
                raise fail(event, f"nested more than {MAX_DEPTH} levels deep")
            add(event, 1)
            stack.append([event.anchor, 0])
        elif isinstance(event, (yaml.MappingEndEvent, yaml.SequenceEndEvent)):
            anchor, n = stack.pop()
            if anchor is not None:
                sizes[anchor] = n + 1
            if stack:
                stack[-1][1] += n
        elif isinstance(event, yaml.ScalarEvent):
            if event.anchor is not None:
                sizes[event.anchor] = 1
            if event.style is None and len(event.value) > MAX_DIGITS:
                if _PLAIN_INT.match(event.value):
                    raise fail(event, f"integer with more than {MAX_DIGITS} digits")
            add(event, 1)
        elif isinstance(event, yaml.AliasEvent):
            if any(anchor == event.anchor for anchor, _ in stack):
                raise fail(event, f"alias *{event.anchor} refers to a value that contains it")
            add(event, sizes.get(event.anchor, 1))


def _check_numbers(data: Any, marks: dict, file: str, path: FieldPath = ()) -> None:
    """Every number of the document finite and within int64 (the line of the first that is not)."""
    problem = None
    if isinstance(data, float) and not math.isfinite(data):
        problem = f"must be a finite number, got {data!r}"
    elif isinstance(data, int) and not isinstance(data, bool) and abs(data) > INT_LIMIT:
        problem = f"integer out of range (magnitude above {INT_LIMIT})"
    if problem is not None:
        mark = YamlSource(file, "", None, marks).locate(path)
        line, column = (None, None) if mark is None else mark
        raise ConfigError(file, line, path, problem, (), column)
    if isinstance(data, dict):
        for key, value in data.items():
            _check_numbers(value, marks, file, (*path, key))
    elif isinstance(data, list):
        for i, value in enumerate(data):
            _check_numbers(value, marks, file, (*path, i))


def parse_yaml(text: str, file: str = "<string>", require_mapping: bool = True) -> YamlSource:
    """Parse YAML ``text``; see :func:`load_yaml`."""
    _check_text(text, file)
    marks: dict[FieldPath, tuple[int, int]] = {}
    loader: _Loader | None = None
    try:
        _prescan(text, file)
        loader = _Loader(text)
        node = loader.get_single_node()
        data = None if node is None else loader.construct_document(node)
        if node is not None:
            marks[()] = _pos(node)
            _record(loader, node, (), marks, file)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        line = None if mark is None else mark.line + 1
        column = None if mark is None else mark.column + 1
        what = ": ".join(p for p in (exc.context, exc.problem) if p) or "invalid YAML"
        raise ConfigError(file, line, (), f"YAML syntax error: {what}", (), column) from exc
    except yaml.YAMLError as exc:
        raise ConfigError(file, None, (), f"YAML syntax error: {exc}") from exc
    except (ValueError, TypeError, OverflowError, RecursionError) as exc:
        if isinstance(exc, ConfigError):
            raise
        raise ConfigError(file, None, (), f"cannot read the YAML: {exc}") from exc
    finally:
        if loader is not None:
            loader.dispose()
    _check_numbers(data, marks, file)
    if require_mapping:
        if data is None:
            raise ConfigError(
                file, 1, (), "the file is empty (expected a mapping of keys to values)"
            )
        if not isinstance(data, dict):
            raise ConfigError(
                file,
                marks[()][0],
                (),
                f"the top level must be a mapping of keys to values, not a {_yaml_type(data)}",
            )
    return YamlSource(file, text, data, marks)


def load_yaml(path: str | Path, require_mapping: bool = True) -> YamlSource:
    """Read a YAML file into plain objects and the positions of its fields.

    Parameters
    ----------
    path : str or Path
        The file.
    require_mapping : bool
        The top level must be a mapping (the file must not be empty).

    Raises
    ------
    ConfigError
        The file cannot be read, is larger than :data:`MAX_FILE_BYTES`, is
        not UTF-8 or has control characters (line of the first), is not
        valid YAML (line of the error), nests deeper than :data:`MAX_DEPTH`,
        expands past :data:`MAX_NODES` values through aliases, has a number
        that is not finite or an integer beyond int64, is empty or has
        another top level than a mapping, or repeats a key.
    """
    file = str(path)
    try:
        with Path(path).open("rb") as handle:
            raw = handle.read(MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise ConfigError(file, None, (), f"cannot read the file: {exc}") from exc
    if len(raw) > MAX_FILE_BYTES:
        raise ConfigError(file, None, (), f"the file is larger than {MAX_FILE_BYTES} bytes")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw.count(b"\n", 0, exc.start) + 1
        problem = f"not UTF-8 text (byte 0x{raw[exc.start]:02x} at offset {exc.start})"
        raise ConfigError(file, line, (), problem) from exc
    return parse_yaml(text, file, require_mapping)


def _yaml_type(value: Any) -> str:
    if isinstance(value, list):
        return "list"
    if isinstance(value, dict):
        return "mapping"
    return f"scalar ({value!r})"


# ---------------------------------------------------------------------------- validation
def _resolve_loc(data: Any, loc: tuple) -> tuple:
    """Map a pydantic ``loc`` onto the data, dropping the labels pydantic adds for unions."""
    out: list = []
    node = data
    i = 0
    while i < len(loc):
        key = loc[i]
        if isinstance(node, dict) and key in node:
            node = node[key]
        elif isinstance(node, list) and isinstance(key, int) and 0 <= key < len(node):
            node = node[key]
        elif (
            i + 1 < len(loc)
            and isinstance(key, str)
            and isinstance(node, (dict, list))
            and _contains(node, loc[i + 1])
        ):
            i += 1  # a union member's label such as 'tuple[float, float]'
            continue
        else:
            out.extend(loc[i:])
            break
        out.append(key)
        i += 1
    return tuple(out)


def _contains(node: Any, key: Any) -> bool:
    if isinstance(node, dict):
        return key in node
    return isinstance(key, int) and 0 <= key < len(node)


def _unwrap(tp: Any) -> list[Any]:
    """Candidate types inside an annotation (the members of a union, the item of a container)."""
    origin = typing.get_origin(tp)
    if origin is typing.Union or type(tp).__name__ == "UnionType":
        return [a for a in typing.get_args(tp) if a is not type(None)]
    if origin is typing.Annotated:
        return [typing.get_args(tp)[0]]
    return [tp]


def _fields_at(model: type[BaseModel], loc: tuple) -> list[str]:
    """Field names of the model found at ``loc`` inside ``model`` ([] if not a model)."""
    candidates: list[Any] = [model]
    for key in loc:
        nxt: list[Any] = []
        for tp in (c for t in candidates for c in _unwrap(t)):
            origin = typing.get_origin(tp)
            if isinstance(tp, type) and issubclass(tp, BaseModel):
                info = tp.model_fields.get(key)
                if info is not None:
                    nxt.append(info.annotation)
            elif origin is dict:
                nxt.append(typing.get_args(tp)[1])
            elif origin in (list, tuple) and isinstance(key, int):
                args = [a for a in typing.get_args(tp) if a is not Ellipsis]
                if origin is tuple and len(args) > 1 and key < len(args):
                    nxt.append(args[key])
                elif args:
                    nxt.append(args[0])
        candidates = nxt
    for tp in (c for t in candidates for c in _unwrap(t)):
        if isinstance(tp, type) and issubclass(tp, BaseModel):
            return list(tp.model_fields)
    return []


def _allowed_from_expected(expected: str) -> list[str]:
    """``"'a', 'b' or 'c'"`` -> ``["'a'", "'b'", "'c'"]``."""
    head, _, last = expected.rpartition(" or ")
    parts = [p.strip() for p in head.split(",") if p.strip()] if head else []
    return [*parts, last.strip()]


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _convert(
    err: dict, model: type[BaseModel], data: Any, source: YamlSource, prefix: FieldPath
) -> ConfigError:
    loc = _resolve_loc(data, tuple(err.get("loc", ())))
    kind = err.get("type", "")
    ctx = err.get("ctx") or {}
    msg = str(err.get("msg", "invalid value"))
    allowed: list[str] = []
    if kind == "missing":
        problem = "required field is missing"
        mark_path = (*prefix, *loc[:-1])
    elif kind == "extra_forbidden":
        problem = "unknown field"
        allowed = _fields_at(model, loc[:-1])
        mark_path = (*prefix, *loc)
    else:
        mark_path = (*prefix, *loc)
        if kind in ("literal_error", "enum") and "expected" in ctx:
            allowed = _allowed_from_expected(str(ctx["expected"]))
            problem = f"invalid value {_short(err.get('input'))}"
        else:
            problem = msg.removeprefix("Value error, ").removeprefix("Assertion failed, ")
            value = err.get("input")
            if loc and not isinstance(value, (dict, list, tuple)):
                problem += f", got {_short(value)}"
    mark = source.locate(mark_path)
    line, column = (None, None) if mark is None else mark
    return ConfigError(source.file, line, (*prefix, *loc), problem, allowed, column)


def validate(
    model_cls: type[BaseModel], data: Any, source: YamlSource, prefix: FieldPath = ()
) -> Any:
    """Validate ``data`` with ``model_cls``; errors become a :class:`ConfigError`.

    Parameters
    ----------
    model_cls : pydantic model class
    data : object
        The data to validate, normally ``source.get(prefix)``.
    source : YamlSource
        Where ``data`` came from (for file name and line numbers).
    prefix : tuple
        Path of ``data`` inside the file, prepended to every error's field.

    Returns
    -------
    model_cls instance

    Raises
    ------
    ConfigError
        For the first error; the message has one line for every error.
    """
    try:
        return model_cls.model_validate(data)
    except ValidationError as exc:
        errors = [_convert(e, model_cls, data, source, tuple(prefix)) for e in exc.errors()]
    first = errors[0]
    raise ConfigError(
        first.file, first.line, first.path, first.problem, first.allowed, first.column, errors[1:]
    )
