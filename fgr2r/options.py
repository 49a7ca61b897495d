"""The vocabulary the option schema (:mod:`fgr2r.conf.schema`) is written in.

An option is a dataclass field made by :func:`option`: its default, one line of help (units in
brackets) and a :class:`Check`, the type and range it accepts in words ("an integer >= 1").
:func:`section` nests a dataclass under a key. :func:`options_of` walks a dataclass into one
:class:`Option` per dotted key, :func:`defaults_of` into the plain tree of its defaults, and
:func:`check_value` refuses a value outside its option's check as one :class:`DataError` naming
the key, the value and what is accepted. Plain functions and tuples only: the library's
dataclasses (``SubInstructionConfig``) declare their fields with it without importing more.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any, NamedTuple

from fgr2r.errors import DataError


class Check(NamedTuple):
    """What an option accepts: ``test(value)`` and the same in words (``expected``)."""

    test: Callable[[Any], bool]
    expected: str


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_real(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _is_list(v) -> bool:
    from omegaconf import ListConfig

    return isinstance(v, (list, tuple, ListConfig))


BOOL = Check(lambda v: isinstance(v, bool), "true or false")
COUNT = Check(lambda v: _is_int(v) and v >= 1, "an integer >= 1")
COUNT0 = Check(lambda v: _is_int(v) and v >= 0, "an integer >= 0")
POSITIVE = Check(lambda v: _is_real(v) and v > 0, "a finite number > 0")
NONNEG = Check(lambda v: _is_real(v) and v >= 0, "a finite number >= 0")
FRACTION = Check(lambda v: _is_real(v) and 0 <= v <= 1, "a number in [0, 1]")
DROPOUT = Check(lambda v: _is_real(v) and 0 <= v < 1, "a number in [0, 1)")
BELOW_ONE = Check(lambda v: _is_real(v) and v < 1, "a finite number below 1 (the progress target's top)")
TEXT = Check(lambda v: isinstance(v, str) and v != "", "a non-empty path")
NAME = Check(lambda v: isinstance(v, str) and v != "", "a non-empty name")
FRACTIONS = Check(lambda v: _is_list(v) and len(v) > 0 and all(_is_real(x) and 0 <= x <= 1 for x in v),
                  "a non-empty list of numbers in [0, 1]")
NAMES = Check(lambda v: _is_list(v) and len(v) > 0 and all(isinstance(x, str) and x for x in v),
              "a non-empty list of names")
RESUME = Check(lambda v: isinstance(v, bool) or (isinstance(v, str) and v.lower() == "auto"), "true, false or auto")


def nullable(check: Check) -> Check:
    return Check(lambda v: v is None or check.test(v), f"{check.expected}, or null")


def one_of(*choices: str) -> Check:
    return Check(lambda v: isinstance(v, str) and v in choices, "one of " + ", ".join(choices))


FROM_YAML = "<its YAML file's>"  # the default of an option whose value a YAML file gives (each agent's own)


def option(default: Any, help: str, check: Check) -> Any:
    """A dataclass field that is an option: ``default`` (a list is copied per instance;
    :data:`FROM_YAML`: set by a YAML file, each agent's), one line of ``help``, and its ``check``."""
    meta = {"help": help, "check": check}
    if isinstance(default, list):
        return dataclasses.field(default_factory=lambda: list(default), metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def section(cls: type, help: str = "") -> Any:
    """A dataclass field holding the options of dataclass ``cls`` under its own key."""
    return dataclasses.field(default_factory=cls, metadata={"help": help, "section": cls})


class Option(NamedTuple):
    """One option of the schema, by its dotted key."""

    key: str
    default: Any
    help: str
    check: Check


def options_of(cls: type, prefix: str = "") -> list[Option]:
    """Every option of dataclass ``cls`` and of its sections, keys dotted below ``prefix``, in
    declaration order. A field that is neither an option nor a section is an error: the schema
    declares each option with its help and check."""
    found: list[Option] = []
    for f in dataclasses.fields(cls):
        key = prefix + f.name
        if "section" in f.metadata:
            found += options_of(f.metadata["section"], key + ".")
            continue
        if "check" not in f.metadata:
            raise TypeError(f"{cls.__name__}.{f.name} is not declared with fgr2r.options.option")
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        found.append(Option(key, default, f.metadata["help"], f.metadata["check"]))
    return found


def defaults_of(cls: type) -> dict[str, Any]:
    """The nested plain tree of ``cls``'s defaults (what Hydra composes), options whose default is
    :data:`FROM_YAML` left out."""
    tree: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        if "section" in f.metadata:
            tree[f.name] = defaults_of(f.metadata["section"])
            continue
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        if default is not FROM_YAML:
            tree[f.name] = default
    return tree


def show(value) -> str:
    """A value as one writes it on the command line (``true``, ``null``, ``[a, b]``)."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return str(value).lower()
    if value == "":
        return "''"
    if _is_list(value):
        return "[" + ",".join(show(v) for v in value) + "]"
    return str(value)


def check_value(key: str, value, check: Check) -> None:
    """``value`` of option ``key`` passes ``check``, else one :class:`DataError`:
    ``field 'KEY': got VALUE; expected WHAT``."""
    if not check.test(value):
        raise DataError(f"got {show(value)}; expected {check.expected}", field=key)


def check_fields(obj, prefix: str = "") -> None:
    """Each option of the dataclass instance ``obj`` passes its check (keys dotted below ``prefix``);
    for a dataclass built in code, whose ``__post_init__`` calls this."""
    for f in dataclasses.fields(obj):
        if "check" in f.metadata:
            check_value(prefix + f.name, getattr(obj, f.name), f.metadata["check"])
