"""One declaration per setting: a dataclass field's default, help, choices and bounds, and
everything derived from them (torch-free, stdlib only).

:func:`setting` is a :func:`dataclasses.field` whose metadata holds a :class:`Spec`. The
readers work from a settings dataclass's fields alone, so a field added to a config class
reaches every entry point with no other edit: one value (:func:`check_value`, one message
format), an instance (:func:`check_fields`), the command line (:func:`cli_options`), a config
file's table (:func:`check_table`) and a sweep axis (:func:`check_axis`).

Example:
    >>> from dataclasses import dataclass
    >>> @dataclass(frozen=True)
    ... class Learn:
    ...     alpha: float = setting(0.1, help="learning rate", bounds="(0, 1]")
    ...     rule: str = setting("q", help="update rule", choices=("q", "sarsa"))
    ...     def __post_init__(self):
    ...         check_fields(self)
    >>> Learn(alpha=1.5)
    Traceback (most recent call last):
    ...
    iql_torch.core.schema.SettingError: alpha must be a number in (0, 1], got 1.5
    >>> check_value(Learn, "alpha", "0.5", text=True), check_axis(Learn, "rule", ["q", "sarsa"])
    (0.5, ('q', 'sarsa'))
    >>> [(o.flag, o.default, o.help) for o in cli_options(Learn)][1]
    ('--rule', 'q', 'update rule (choices: q, sarsa; default: q)')
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import re
from dataclasses import dataclass
from typing import Any, Callable, Mapping

from .numeric import float32_problem

__all__ = ["SettingError", "Spec", "Option", "setting", "specs", "spec_of", "key_of", "from_keys", "check_value", "check_fields",
           "cli_options", "check_table", "check_axis", "describe"]

INT64_MIN, INT64_MAX = -(2**63), 2**63 - 1
_KINDS = ("int", "float", "bool", "str", "any")
_BOUNDS = re.compile(r"^\s*([\[(])\s*([^,]*?)\s*,\s*([^,]*?)\s*([\])])\s*$")


class SettingError(ValueError):
    """A setting's value refused, in one line naming the setting.

    Example:
        >>> str(SettingError("gamma must be a number in [0, 1], got 2"))
        'gamma must be a number in [0, 1], got 2'
    """


def _bound(text: str):
    """A bound's text as a number: ``"1"`` -> 1, ``"0.5"`` -> 0.5, ``"2**62"`` -> 4611686018427387904."""
    base, _, power = text.partition("**")
    return int(base) ** int(power) if power else int(text) if text.lstrip("-").isdigit() else float(text)


def _parse_bounds(text: str | None) -> tuple:
    """``"(0, 1]"`` -> ``(0, 1, True, False)``: lo, hi (None: unbounded), lo_open, hi_open."""
    if text is None:
        return None, None, False, False
    m = _BOUNDS.match(text)
    try:
        if not m:
            raise ValueError
        lo = None if m.group(2) in ("", "-inf") else _bound(m.group(2))
        hi = None if m.group(3) in ("", "inf") else _bound(m.group(3))
    except ValueError:
        raise ValueError(f"bounds must look like '(0, 1]', '[0, inf)' or '[1, 2**62]', got {text!r}") from None
    return lo, hi, m.group(1) == "(", m.group(4) == ")"


@dataclass(frozen=True)
class Spec:
    """What a setting is: its help, kind, allowed values and command-line spelling.

    Attributes:
        help: one line for ``--help`` and the docs.
        kind: ``"int"``, ``"float"``, ``"bool"``, ``"str"`` or ``"any"`` (not checked here).
        choices: the allowed strings (of a ``"str"`` setting), or the names a number may
            also be given as (``q_init``: ``"octile"``).
        bounds: an interval such as ``"(0, 1]"`` or ``"[1, inf)"`` for a number.
        none: None is allowed (``none`` on the command line).
        aliases: other spellings and the values they stand for (``{"zero": 0.0}``).
        f32: a float that becomes a float32 tensor: no overflow to inf, no value flushed to 0.
        flag: the command-line flag (default ``--`` + the name with dashes).
        metavar: ``--help``'s placeholder.
        cli, sweep: whether the command line / a sweep file offers it.
        result: whether it changes a run's numbers (a time limit, a device or a backend
            does not), so a saved run records it to be trained again.

    Example:
        >>> Spec("learning rate", "float", bounds="(0, 1]").what()
        'a number in (0, 1]'
    """

    help: str
    kind: str = "any"
    choices: tuple | None = None
    bounds: str | None = None
    none: bool = False
    aliases: Mapping[str, Any] | None = None
    f32: bool = True
    flag: str | None = None
    metavar: str | None = None
    cli: bool = True
    sweep: bool = True
    result: bool = True

    def __post_init__(self):
        if self.kind not in _KINDS:
            raise ValueError(f"kind must be one of {', '.join(_KINDS)}, got {self.kind!r}")
        _parse_bounds(self.bounds)  # a malformed interval is the declaration's mistake

    def what(self) -> str:
        """The allowed values in words, as every message says them.

        Example:
            >>> Spec("", "int", bounds="[0, inf)").what(), Spec("", "str", choices=("a", "b"), none=True).what()
            ('an integer >= 0', 'None or one of a, b')
        """
        lo, hi, lo_open, hi_open = _parse_bounds(self.bounds)
        m = _BOUNDS.match(self.bounds or "")
        lo_t, hi_t = (m.group(2), m.group(3)) if m else (None, None)
        if self.kind == "bool":
            out = "true or false"
        elif self.kind in ("int", "float"):
            out = "an integer" if self.kind == "int" else "a number"
            if lo is not None and hi is not None:
                out += f" in {'(' if lo_open else '['}{lo_t}, {hi_t}{')' if hi_open else ']'}"
            elif lo is not None:
                out += f" {'>' if lo_open else '>='} {lo_t}"
            elif hi is not None:
                out += f" {'<' if hi_open else '<='} {hi_t}"
            names = (*(self.choices or ()), *(self.aliases or ()))
            if names:
                out += f" or one of {', '.join(map(str, names))}"
        elif self.choices:
            out = f"one of {', '.join(map(str, self.choices))}"
        else:
            out = "a non-empty string" if self.kind == "str" else "a value"
        return f"None or {out}" if self.none else out


def setting(default: Any = dataclasses.MISSING, *, help: str, kind: str | None = None, choices=None,
            bounds: str | None = None, none: bool = False, aliases: Mapping[str, Any] | None = None, f32: bool = True,
            flag: str | None = None, metavar: str | None = None, cli: bool = True, sweep: bool = True,
            result: bool = True, default_factory: Callable[[], Any] | Any = dataclasses.MISSING) -> Any:
    """A dataclass field carrying its :class:`Spec` (``kind`` read from the default's type when not given).

    Example:
        >>> f = setting(3, help="stop rule", bounds="[1, inf)")
        >>> f.default, f.metadata["schema"].kind, f.metadata["schema"].what()
        (3, 'int', 'an integer >= 1')
    """
    if kind is None:
        sample = default if default is not dataclasses.MISSING else None
        kind = next((k for t, k in ((bool, "bool"), (int, "int"), (float, "float"), (str, "str"))
                     if isinstance(sample, t)), "any")
    spec = Spec(help, kind, None if choices is None else tuple(choices), bounds, none or default is None and
                default is not dataclasses.MISSING, aliases, f32, flag, metavar, cli, sweep, result)
    return dataclasses.field(default=default, default_factory=default_factory, metadata={"schema": spec})


def specs(cls) -> dict[str, tuple[Spec, Any]]:
    """Every declared field of a dataclass (or instance): name -> (its :class:`Spec`, its default).

    Example:
        >>> from dataclasses import make_dataclass
        >>> C = make_dataclass("C", [("n", int, setting(2, help="n"))])
        >>> {k: (s.kind, d) for k, (s, d) in specs(C).items()}
        {'n': ('int', 2)}
    """
    out = {}
    for f in dataclasses.fields(cls):
        spec = f.metadata.get("schema")
        if spec is None:
            continue
        d = f.default if f.default is not dataclasses.MISSING else \
            f.default_factory() if f.default_factory is not dataclasses.MISSING else None
        out[f.name] = (spec, d)
    return out


def spec_of(cls, name: str) -> Spec:
    """The :class:`Spec` of field ``name`` (:class:`SettingError` naming the known ones if it has none).

    Example:
        >>> from dataclasses import make_dataclass
        >>> spec_of(make_dataclass("C", [("n", int, setting(2, help="n"))]), "m")
        Traceback (most recent call last):
        ...
        iql_torch.core.schema.SettingError: unknown setting 'm' (known: n)
    """
    s = specs(cls)
    if name not in s:
        raise SettingError(f"unknown setting {name!r} (known: {', '.join(sorted(s))})")
    return s[name][0]


def key_of(cls, name: str) -> str:
    """The key of field ``name`` on the command line (as a flag), in config files and sweep files.

    Example:
        >>> from dataclasses import make_dataclass
        >>> key_of(make_dataclass("C", [("max_episodes", int, setting(9, help="n", flag="--episodes"))]), "max_episodes")
        'episodes'
    """
    spec = spec_of(cls, name)
    return spec.flag[2:].replace("-", "_") if spec.flag else name


def from_keys(cls, values: Mapping[str, Any]):
    """An instance of ``cls`` from the command-line settings among ``values`` (by key: ``episodes``
    for ``max_episodes``); the fields not given, and those the command line does not offer, at
    their defaults.

    Example:
        >>> from dataclasses import make_dataclass
        >>> C = make_dataclass("C", [("max_episodes", int, setting(9, help="n", flag="--episodes")),
        ...                          ("p", float, setting(0.5, help="p"))])
        >>> from_keys(C, {"episodes": 3, "seed": 7})
        C(max_episodes=3, p=0.5)
    """
    given = {}
    for name, (spec, _) in specs(cls).items():
        key = key_of(cls, name)
        if spec.cli and key in values:
            given[name] = values[key]
    return cls(**given)


def _got(v, text: bool) -> str:
    r = repr(v) if len(repr(v)) <= 60 else repr(v)[:57] + "..."
    return f"the string {r}" if isinstance(v, str) and not text else r


def _from_text(spec: Spec, v: str):
    """A command-line word as the value it spells (a number where it reads as one)."""
    s = v.strip()
    if not s.isascii():
        return v
    if spec.kind == "bool" and s.lower() in ("true", "false"):
        return s.lower() == "true"
    if spec.kind in ("int", "float") and (spec.choices is None or s not in spec.choices):
        try:
            return int(s) if spec.kind == "int" else float(s)
        except ValueError:
            return v
    return s


def describe(name: str, spec: Spec, v: Any, text: bool = False) -> SettingError:
    """The one message for a refused value: ``"NAME must be WHAT, got VALUE"``.

    Example:
        >>> str(describe("gamma", Spec("", "float", bounds="[0, 1]"), 2.0))
        'gamma must be a number in [0, 1], got 2.0'
    """
    return SettingError(f"{name} must be {spec.what()}, got {_got(v, text)}")


def check_value(cls_or_spec, name: str, value: Any, *, text: bool = False) -> Any:
    """``value`` of setting ``name`` checked against its declaration and converted (an alias to its
    value, an int to a float for a number setting; ``text``: a command-line word, parsed first).

    Example:
        >>> s = Spec("initial Q", "float", choices=("octile", "exact"), aliases={"zero": 0.0})
        >>> check_value(s, "q_init", "zero"), check_value(s, "q_init", "-1", text=True), check_value(s, "q_init", 2)
        (0.0, -1.0, 2.0)
        >>> check_value(s, "q_init", "x")
        Traceback (most recent call last):
        ...
        iql_torch.core.schema.SettingError: q_init must be a number or one of octile, exact, zero, got the string 'x'
    """
    spec = cls_or_spec if isinstance(cls_or_spec, Spec) else spec_of(cls_or_spec, name)
    v = value
    if spec.none and isinstance(v, str) and v.strip().lower() == "none":
        return None  # TOML has no null: "none" is how a file (or a command line) says None
    if text and isinstance(v, str):
        v = _from_text(spec, v)
    if v is None and spec.none:
        return None
    if spec.aliases and isinstance(v, str) and v in spec.aliases:
        return spec.aliases[v]
    if spec.kind == "any":
        return v
    bad = describe(name, spec, value if text and isinstance(value, str) and isinstance(v, str) else v, text)
    if spec.choices and isinstance(v, str):
        if v not in spec.choices:
            raise bad
        return v
    if spec.kind == "bool":
        if not isinstance(v, bool):
            raise bad
        return v
    if spec.kind == "str":
        if not isinstance(v, str) or not v.strip():
            raise bad
        return v
    if isinstance(v, bool) or not isinstance(v, numbers.Integral if spec.kind == "int" else numbers.Real):
        raise bad
    v = int(v) if spec.kind == "int" else v if isinstance(v, (int, float)) else float(v)
    if spec.kind == "float" and not math.isfinite(v if isinstance(v, float) or abs(v) < 2**1023 else math.inf):
        raise bad
    lo, hi, lo_open, hi_open = _parse_bounds(spec.bounds)
    if (lo is not None and (v < lo or (lo_open and v == lo))) or (hi is not None and (v > hi or (hi_open and v == hi))):
        raise bad
    if spec.kind == "int":
        if not INT64_MIN <= v <= INT64_MAX:
            raise SettingError(f"{name} must be {spec.what()} in the int64 range, got {v!r}")
        return v
    if spec.f32 and float32_problem(v):
        raise SettingError(f"{name} = {v!r} is {float32_problem(v)}")
    return float(v)


def check_fields(obj) -> None:
    """Check every declared field of a dataclass instance, storing the converted values
    (frozen ones too): what a settings class's ``__post_init__`` calls.

    Example:
        >>> from dataclasses import make_dataclass
        >>> C = make_dataclass("C", [("p", float, setting(0.5, help="p", bounds="[0, 1]"))])
        >>> c = C(1); check_fields(c); c.p
        1.0
    """
    for name, (spec, _) in specs(obj).items():
        v = getattr(obj, name)
        out = check_value(spec, name, v)
        if out is not v:
            object.__setattr__(obj, name, out)


@dataclass(frozen=True)
class Option:
    """One command-line option derived from a setting (:func:`cli_options`).

    Attributes:
        flag, name: ``--trace-lambda`` and the field ``trace_lambda``; the option's key (in
            messages, config files and sweep files) is the flag's name, ``trace_lambda``.
        default: the field's default.
        help: the help text with the choices and the default.
        metavar: ``--help``'s placeholder (None: argparse's).
        parse: a word (or a config file's value) -> the checked value (:class:`SettingError`).
        spec: the :class:`Spec`.

    Example:
        >>> Option("--n", "n", 1, "n", None, int, Spec("n", "int")).flag
        '--n'
    """

    flag: str
    name: str
    default: Any
    help: str
    metavar: str | None
    parse: Callable[[Any], Any]
    spec: Spec


def _help(spec: Spec, default: Any) -> str:
    extra = [f"choices: {', '.join(map(str, spec.choices))}"] if spec.choices and not spec.metavar else []
    if default is not None and default is not False and spec.kind != "bool":
        extra.append(f"default: {','.join(map(str, default)) if isinstance(default, tuple) else default}")
    return f"{spec.help} ({'; '.join(extra)})" if extra else spec.help


def cli_options(cls, defaults: Mapping[str, Any] | None = None) -> list[Option]:
    """The command-line options of a settings dataclass, in field order (``defaults`` overrides
    some defaults, e.g. a named config's own values).

    Example:
        >>> from dataclasses import make_dataclass
        >>> C = make_dataclass("C", [("max_steps", int, setting(None, kind="int", help="cap", bounds="[1, inf)"))])
        >>> o = cli_options(C)[0]
        >>> o.flag, o.parse("none"), o.parse("7"), o.help
        ('--max-steps', None, 7, 'cap')
    """
    out = []
    for name, (spec, default) in specs(cls).items():
        if not spec.cli:
            continue
        default = (defaults or {}).get(name, default)

        flag = spec.flag or "--" + name.replace("_", "-")

        def parse(v, _key=flag[2:].replace("-", "_"), _spec=spec):  # messages name the key the user wrote
            return check_value(_spec, _key, v, text=isinstance(v, str))

        out.append(Option(flag, name, default, _help(spec, default), spec.metavar, parse, spec))
    return out


def check_table(cls, table: Mapping[str, Any], source: str = "<config>") -> dict:
    """A config file's table of settings for ``cls``: each key (dashes or underscores) a declared
    field, each value checked; :class:`SettingError` naming the file and the key.

    Example:
        >>> from dataclasses import make_dataclass
        >>> C = make_dataclass("C", [("alpha", float, setting(0.1, help="lr", bounds="(0, 1]"))])
        >>> check_table(C, {"alpha": 1})
        {'alpha': 1.0}
        >>> check_table(C, {"alpha": 0}, "c.toml")
        Traceback (most recent call last):
        ...
        iql_torch.core.schema.SettingError: c.toml: option alpha: alpha must be a number in (0, 1], got 0
    """
    known = specs(cls)
    out = {}
    for k, v in table.items():
        key = str(k).replace("-", "_")
        if key not in known:
            raise SettingError(f"{source}: unknown option {key!r} (known: {', '.join(sorted(known))})")
        try:
            out[key] = check_value(known[key][0], key, v)
        except SettingError as e:
            raise SettingError(f"{source}: option {key}: {e}") from None
    return out


def check_axis(cls, name: str, values: Any) -> tuple:
    """A sweep axis: one value or a non-empty list of distinct values of setting ``name``, each checked.

    Example:
        >>> from dataclasses import make_dataclass
        >>> C = make_dataclass("C", [("gamma", float, setting(0.99, help="discount", bounds="[0, 1]"))])
        >>> check_axis(C, "gamma", 1), check_axis(C, "gamma", [0.9, 0.99])
        ((1.0,), (0.9, 0.99))
        >>> check_axis(C, "gamma", [0.9, 0.9])
        Traceback (most recent call last):
        ...
        iql_torch.core.schema.SettingError: gamma: a value is listed twice: [0.9, 0.9]
    """
    spec = spec_of(cls, name)
    vals = values if isinstance(values, list) else [values]
    if not vals:
        raise SettingError(f"{name}: an empty list")
    out = tuple(check_value(spec, name, v) for v in vals)
    if len(set(map(repr, out))) != len(out):
        raise SettingError(f"{name}: a value is listed twice: {_got(values, True)}")
    return out
