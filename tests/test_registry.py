"""The one registry mechanism (hapticlab.registry)."""

from importlib.metadata import EntryPoint

import pytest

import hapticlab.registry as registry
from hapticlab.registry import Registry, UnknownChoiceError, check_option


def test_builtin_entries_load_lazily_and_keep_their_order():
    reg = Registry("thing")
    reg.builtin("b", "math:sqrt", fast=True)
    reg.builtin("a", "os.path:join")
    assert reg.names() == ("b", "a")
    assert reg.info("b")["fast"] is True
    import math

    assert reg.load("b") is math.sqrt
    assert "a" in reg and "c" not in reg


def test_unknown_name_lists_the_allowed_ones():
    reg = Registry("isolation method")
    reg.builtin("fji", "math:sqrt")
    with pytest.raises(UnknownChoiceError, match=r"unknown isolation method 'fjj'; allowed: 'fji'"):
        reg.load("fjj")
    with pytest.raises(ValueError, match="cli: unknown"):
        reg.check("x", where="cli")


def test_runtime_entries_win_and_refuse_silent_replacement():
    reg = Registry("backend")
    reg.builtin("sim", "math:sqrt")
    reg.add("sim", len)
    assert reg.load("sim") is len
    with pytest.raises(ValueError, match="already registered"):
        reg.add("sim", abs)
    reg.add("sim", abs, replace=True)
    assert reg.load("sim") is abs
    reg.remove("sim")
    import math

    assert reg.load("sim") is math.sqrt


def test_check_option_names_the_value_and_place():
    assert check_option("solver", "lm", ("lm", "trf")) == "lm"
    msg = r"a.yaml:3: unknown solver 'x'; allowed: 'lm', 'trf'"
    with pytest.raises(UnknownChoiceError, match=msg):
        check_option("solver", "x", ("lm", "trf"), where="a.yaml:3")
    with pytest.raises(UnknownChoiceError):
        check_option("solver", 3, ("lm",))


def test_installed_plugins_are_read_once_until_refreshed(monkeypatch):
    calls = []
    plugins = [EntryPoint("lab", "math:sqrt", "hapticlab.test_group")]

    def fake_entry_points(group):
        calls.append(group)
        return list(plugins)

    monkeypatch.setattr(registry, "entry_points", fake_entry_points)
    registry.refresh_plugins()
    try:
        reg = Registry("thing", group="hapticlab.test_group")
        assert reg.names() == ("lab",) and "lab" in reg and reg.names() == ("lab",)
        assert calls == ["hapticlab.test_group"]
        plugins.append(EntryPoint("new", "math:cos", "hapticlab.test_group"))
        assert reg.names() == ("lab",)  # cached
        registry.refresh_plugins()
        assert reg.names() == ("lab", "new") and len(calls) == 2
    finally:
        registry.refresh_plugins()
