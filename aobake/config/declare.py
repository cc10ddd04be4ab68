"""How a setting is declared and checked: its kind, range, help and command-line form
(Spec, made by `setting()`), float ranges (Real), rules between settings (Rule), and the checks
they imply (`check_settings`). The declarations themselves are in aobake.config.bake and
aobake.config.terrain."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from ..errors import Field, SettingError
from ..paths import name_problem


@dataclass(frozen=True)
class Real:
    """The range of a float setting: lo < or <= value < or <= hi. An infinite value passes only
    at a closed infinite end ((0, inf] takes inf; (-inf, inf) is every finite number).

    noun : what the value is, for messages ('a number of degrees'); words: the whole range as
        people say it, where the generated phrase would read worse
    """

    lo: float = -math.inf
    hi: float = math.inf
    lo_open: bool = False
    hi_open: bool = False
    noun: str = "a number"
    words: str | None = None

    def __contains__(self, v: float) -> bool:
        return (v > self.lo if self.lo_open else v >= self.lo) and (v < self.hi if self.hi_open else v <= self.hi)

    def describe(self) -> str:
        """'a number in (0, 1)', 'a finite distance >= 0', 'a finite number'."""
        if self.words is not None:
            return self.words
        if math.isfinite(self.lo) and math.isfinite(self.hi):
            ends = ("(" if self.lo_open else "[", ")" if self.hi_open else "]")
            return f"{self.noun} in {ends[0]}{self.lo:g}, {self.hi:g}{ends[1]}"
        if math.isfinite(self.lo):
            return f"{self.noun} {'>' if self.lo_open else '>='} {self.lo:g}"
        if math.isfinite(self.hi):
            return f"{self.noun} {'<' if self.hi_open else '<='} {self.hi:g}"
        return self.noun


FINITE = Real(lo_open=True, hi_open=True, noun="a finite number")

# value kinds: int (lo..hi), real (a Real range), choice, flag (bool), text (an optional non-empty
# string), file / folder (text naming one), name (an output name prefix), rule (LOW:HIGH), and
# lists: texts (non-empty strings), paths (mesh paths)
KINDS = ("int", "real", "choice", "flag", "text", "file", "folder", "name", "rule", "texts", "paths")


@dataclass(frozen=True)
class Spec:
    """How a setting is declared: its kind, range or choices, help text, group and command-line form.

    kind : one of KINDS (setting() infers it from the default and the range where not given)
    lo, hi : inclusive range of an int setting; range: the Real range of a float setting
    choices : allowed strings (choices_by_command: fewer for some commands, whose --help then
        reads help_by_command's text: it must not offer a choice the command refuses)
    flag : the command-line flag when it is not --NAME ('--occluder' for occluders); short: its
        one-letter alias ('-r')
    invert : a bool shown as an off-switch ('--no-cache' sets use_cache = False)
    commands : the commands that take it (None: every command of its family)
    speed_only : never changes a result's bytes (left out of build keys)
    shown_default : the default as --help shows it, where the value itself is not meant for
        people; shown_by_command: the same for some commands
    multiple : a list setting (a tuple of strings), its flag repeatable; metavar: its value's name
    key : its TOML key when it is not the field's name ('from' for sources: a Python keyword)
    """

    help: str
    group: str
    kind: str = "text"
    lo: int | None = None
    hi: int | None = None
    range: Real | None = None
    choices: tuple[str, ...] | None = None
    short: str | None = None
    invert: str | None = None
    commands: tuple[str, ...] | None = None
    speed_only: bool = False
    shown_default: str | None = None
    shown_by_command: tuple[tuple[str, str], ...] = ()
    in_config: bool = True
    choices_by_command: tuple[tuple[str, tuple[str, ...]], ...] = ()
    help_by_command: tuple[tuple[str, str], ...] = ()
    flag: str | None = None
    multiple: bool = False
    metavar: str | None = None
    key: str | None = None

    def flags(self, name: str) -> list[str]:
        """The command-line spellings of setting `name`: ['--resolution', '-r'], ['--no-cache']."""
        if self.invert:
            return [self.invert]
        return [self.flag or f"--{name.replace('_', '-')}", *([self.short] if self.short else [])]


def setting(default, help: str, group: str, **spec):
    """A settings field: its default and its Spec, declared once (see `specs()`)."""
    if "kind" not in spec:
        spec["kind"] = ("flag" if isinstance(default, bool) else "choice" if "choices" in spec
                        else "int" if "lo" in spec else "real" if "range" in spec
                        else "texts" if spec.get("multiple") else "text")
    return field(default=default, metadata={"spec": Spec(help, group, **spec)})


@dataclass(frozen=True)
class Rule:
    """A rule between settings: where `broken(settings)` holds, `message(settings)` (text and
    Field parts) is the error."""

    broken: Callable[[Any], bool]
    message: Callable[[Any], tuple]


def declared(cls) -> dict[str, Spec]:
    """Every setting's declaration of the settings class `cls`, in field order: {field: Spec}."""
    return {f.name: f.metadata["spec"] for f in dataclasses.fields(cls)}


def check_settings(s, rules: tuple[Rule, ...] = (), before: tuple[Rule, ...] = ()) -> None:
    """Check a settings object: the rules `before` (on values not yet checked), each field
    against its declaration, then `rules` in order. Raises a SettingError naming the fields.
    Lists become tuples, reals floats."""
    owner = type(s)
    for rule in before:
        if rule.broken(s):
            raise SettingError(*rule.message(s), owner=owner)
    for f in dataclasses.fields(s):
        value = _checked(f.name, getattr(s, f.name), f.metadata["spec"], owner, f.default)
        object.__setattr__(s, f.name, value)
    for rule in rules:
        if rule.broken(s):
            raise SettingError(*rule.message(s), owner=owner)


def _checked(name: str, v, spec: Spec, owner, default):
    """`v` checked against the declaration of setting `name` (converted where its kind says);
    a setting whose default is None takes None."""
    def fail(*what):
        raise SettingError(Field(name), *what, owner=owner)

    kind = spec.kind
    if v is None and default is None:
        return None
    if kind == "int":
        lo, hi = spec.lo or 0, spec.hi or 0
        if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
            fail(f" must be an integer in [{lo}, {hi}], got {v!r}")
    if kind == "real":
        r = spec.range or Real()
        if isinstance(v, bool) or not isinstance(v, (int, float)) or v not in r:
            fail(f" must be {r.describe()}, got {v!r}")
        return float(v)
    if kind == "choice" and v not in (spec.choices or ()):
        fail(f" must be one of {', '.join(spec.choices or ())}; got {v!r}")
    if kind == "flag" and not isinstance(v, bool):
        fail(f" must be true or false, got {v!r}")
    if kind in ("text", "file", "folder", "name", "rule") and (not isinstance(v, str) or not v):
        fail(f" must be a non-empty string, got {v!r}")
    if kind == "name" and name_problem(v) is not None:
        fail(f" {name_problem(v)}")
    if kind == "rule":
        parts = v.split(":")
        if len(parts) != 2 or not all(parts) or parts[0] == parts[1]:
            fail(f" must be LOW:HIGH, two different name endings (e.g. _low:_high), got {v!r}")
    if kind in ("texts", "paths"):
        if isinstance(v, str) or not isinstance(v, (list, tuple)) or not all(isinstance(p, str) and p for p in v):
            label = f" ({spec.key})" if spec.key else ""
            fail(f"{label} must be a list of {'mesh paths' if kind == 'paths' else 'non-empty strings'}, got {v!r}")
        return tuple(v)
    return v
