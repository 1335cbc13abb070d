"""Declared parameters: each user-facing parameter is declared once, and everything else comes from it.

A parameter is a field of a frozen dataclass whose metadata holds a :class:`Parameter`
(:func:`parameter` makes the field).  From that one declaration come

* its validation, once, at construction (:func:`validate`, called by the dataclass's
  ``__post_init__``), with a message that names the parameter and what is allowed;
* the command line's options (:func:`add_options`, :func:`from_options`) with their help and defaults;
* the configuration notebook's parameters cell (:func:`notebook_cell`) and the dictionary a notebook
  or a sweep builds the object from (:func:`from_parameters`, which refuses unknown names);
* the documentation's parameter table (:func:`markdown_table`);
* the run tables' columns (``column``) and the values that leave every number as it was before the
  parameter existed (``neutral``), which let a run set made before it resume (:func:`neutral_values`).

:class:`fastslam_lite.experiment.config.ExperimentConfig` is the declaration of the simulated studies.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from fastslam_lite.errors import ConfigError

_SAME = object()  # ``neutral`` not given: the neutral value is the default


@dataclass(frozen=True)
class Parameter:
    """What is declared about one parameter (its name and default are the field's).

    Attributes
    ----------
    help : str
        One sentence: what it is and what its values mean.
    group : str
        The group it is listed under in the documentation (``world``, ``filter``, ...).
    kind : type
        ``bool``, ``int``, ``float`` or ``str``; ``tuple`` for a list of names from ``choices``.
    choices : tuple, optional
        The allowed values (the allowed items of a list).
    low, high : float, optional
        Bounds of a number, closed unless ``low_open`` / ``high_open``.
    allow_inf : bool
        Whether a number may be infinite (NaN never is).
    optional : bool
        Whether None is allowed; ``help`` says what None means (a value derived from others).
    min_items : int
        The fewest items a list may have.
    unit : str
        The unit of a number (``m``, ``m^4``, ``per scan``), shown in help texts and the docs.
    neutral : object
        The value with which the code behaves as before the parameter existed (default: the
        default).  A run set recorded before it existed is the same set when the new value is neutral.
    column : bool
        Whether the run tables carry it as a column (the parameters a study varies); every
        parameter is in the run file's metadata.
    ignored_with : str, optional
        Another parameter that, when not None, makes this one ignored (and unchecked).
    flags : tuple of str
        Further command-line spellings besides ``--name-with-dashes``.
    """

    help: str
    group: str
    kind: type
    choices: tuple | None = None
    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False
    allow_inf: bool = False
    optional: bool = False
    min_items: int = 0
    unit: str = ""
    neutral: Any = _SAME
    column: bool = False
    ignored_with: str | None = None
    flags: tuple = ()


def parameter(default, help: str, group: str, kind: type | None = None, **declared) -> dataclasses.Field:
    """A dataclass field declaring a parameter: its default and a :class:`Parameter` in its metadata.

    ``kind`` defaults to the default's type (``tuple`` for a list); list defaults are stored as tuples.
    """
    if isinstance(default, list):
        default = tuple(default)
    if kind is None:
        if default is None:
            raise TypeError("parameter: give the kind of a parameter whose default is None")
        kind = type(default)
    return dataclasses.field(default=default, metadata={"parameter": Parameter(help, group, kind, **declared)})


def declared(cls) -> dict:
    """``{name: (field, Parameter)}`` of a declared dataclass (or instance), in declaration order."""
    return {f.name: (f, f.metadata["parameter"]) for f in dataclasses.fields(cls) if "parameter" in f.metadata}


def neutral_values(cls) -> dict:
    """``{name: neutral value}`` of every declared parameter."""
    return {name: f.default if p.neutral is _SAME else p.neutral for name, (f, p) in declared(cls).items()}


# --------------------------------------------------------------------------- validation


def _number(name: str, p: Parameter, value):
    integer = p.kind is int
    ok_type = isinstance(value, (int, np.integer)) if integer else isinstance(value, (int, float, np.integer, np.floating))
    if isinstance(value, bool) or not ok_type:
        raise ConfigError(f"{name}: must be {'an integer' if integer else 'a number'}, got {value!r}")
    if math.isnan(value) or (math.isinf(value) and not p.allow_inf):
        raise ConfigError(f"{name}: must be finite, got {value!r}")
    if p.low is not None and (value <= p.low if p.low_open else value < p.low):
        raise ConfigError(f"{name}: must be {'>' if p.low_open else '>='} {p.low}, got {value!r}")
    if p.high is not None and (value >= p.high if p.high_open else value > p.high):
        raise ConfigError(f"{name}: must be {'<' if p.high_open else '<='} {p.high}, got {value!r}")
    value = int(value) if integer else float(value)
    if p.choices is not None and value not in p.choices:
        raise ConfigError(f"{name}: {value!r} is not allowed; allowed: {', '.join(map(str, p.choices))}")
    return value


def check(name: str, p: Parameter, value):
    """``value`` checked against the declaration, normalised (a list to a tuple, an int to a float
    where a float is declared); :class:`~fastslam_lite.errors.ConfigError` naming ``name`` otherwise."""
    if value is None:
        if p.optional:
            return None
        raise ConfigError(f"{name}: must be given (None is not allowed)")
    if p.kind is bool:
        if not isinstance(value, (bool, np.bool_)):
            raise ConfigError(f"{name}: must be True or False, got {value!r}")
        return bool(value)
    if p.kind in (int, float):
        return _number(name, p, value)
    if p.kind is str:
        if isinstance(value, (int, np.integer)) and not isinstance(value, bool):
            value = str(value)  # a name typed as a number (environment 5)
        if not isinstance(value, str):
            raise ConfigError(f"{name}: must be text, got {value!r}")
        if p.choices is not None and value not in p.choices:
            raise ConfigError(f"{name}: unknown {value!r}; allowed: {', '.join(p.choices)}")
        return value
    if p.kind is tuple:
        if not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value):
            raise ConfigError(f"{name}: must be a list of names, got {value!r}")
        for v in value:
            if p.choices is not None and v not in p.choices:
                raise ConfigError(f"{name}: unknown {v!r}; allowed: {', '.join(p.choices)}")
        if len(set(value)) != len(value):
            raise ConfigError(f"{name}: must be distinct, got {tuple(value)!r}")
        if len(value) < p.min_items:
            raise ConfigError(f"{name}: at least {'one is' if p.min_items == 1 else f'{p.min_items} are'} needed, "
                              f"got {len(value)}")
        return tuple(value)
    raise TypeError(f"{name}: a parameter of kind {p.kind!r} cannot be declared")


def validate(obj) -> None:
    """Check and normalise every declared field of the frozen dataclass ``obj`` in place (its
    ``__post_init__`` calls this before its own checks across parameters)."""
    for name, (_, p) in declared(obj).items():
        if p.ignored_with is not None and getattr(obj, p.ignored_with) is not None:
            continue
        object.__setattr__(obj, name, check(name, p, getattr(obj, name)))


def from_parameters(cls, values: dict):
    """``cls(**values)`` for a notebook's or a sweep's parameters: unknown names are refused by name
    (a parameter not given takes its default, as in a notebook copied before it existed)."""
    known = declared(cls)
    unknown = [k for k in values if k not in known]
    if unknown:
        raise ConfigError(f"{unknown[0]}: not a parameter; the parameters are: {', '.join(known)}")
    return cls(**values)


# --------------------------------------------------------------------------- what is derived


def literal(value) -> str:
    """A value as a plain Python literal of a notebook's parameters cell (lists for tuples)."""
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, tuple):
        return "[" + ", ".join(literal(v) for v in value) + "]"
    return repr(value)


def describe_allowed(p: Parameter) -> str:
    """The allowed values in words: ``'0 <= x <= 1'``, ``'one of: a, b'``, ``'any of: ...'``."""
    if p.kind is tuple:
        text = f"any of: {', '.join(p.choices)}" if p.choices else "names"
        return text + (f" (at least {p.min_items})" if p.min_items else "")
    if p.choices is not None:
        return "one of: " + ", ".join(map(str, p.choices))
    if p.kind is bool:
        return "True or False"
    if p.kind in (int, float):
        parts = []
        if p.low is not None:
            parts.append(f"{p.low:g} {'<' if p.low_open else '<='} ")
        parts.append("x")
        if p.high is not None:
            parts.append(f" {'<' if p.high_open else '<='} {p.high:g}")
        text = "".join(parts) if len(parts) > 1 else ("any integer" if p.kind is int else "any number")
        return text + (" (integer)" if p.kind is int and len(parts) > 1 else "") + (", inf allowed" if p.allow_inf else "")
    return "text"


def notebook_cell(cls, extra: dict | None = None) -> str:
    """The source of a configuration notebook's parameters cell: one ``name = default  # help`` line
    per declared parameter, in declaration order, then the ``extra`` lines (``{name: (default, help)}``)."""
    lines = []
    for name, (f, p) in declared(cls).items():
        unit = f" [{p.unit}]" if p.unit else ""
        lines.append(f"{name} = {literal(f.default)}  # {p.help}{unit}")
    for name, (default, text) in (extra or {}).items():
        lines.append(f"{name} = {literal(default)}  # {text}")
    return "\n".join(lines)


def markdown_table(cls) -> str:
    """The documentation's table of the declared parameters, grouped, with defaults and allowed values."""
    out = []
    group = None
    for name, (f, p) in declared(cls).items():
        if p.group != group:
            group = p.group
            out += ["", f"### {group}", "", "| parameter | default | allowed | unit | meaning |", "| --- | --- | --- | --- | --- |"]
        allowed = describe_allowed(p) + (", or None" if p.optional else "")
        if p.ignored_with:
            allowed += f"; ignored when `{p.ignored_with}` is given"
        out.append(f"| `{name}` | `{literal(f.default)}` | {allowed} | {p.unit} | {p.help} |")
    return "\n".join(out).lstrip("\n") + "\n"


def _cli_type(name: str, p: Parameter):
    if p.kind is tuple:
        return lambda text: tuple(v.strip() for v in text.split(",") if v.strip())
    if p.kind is str:
        return str
    if p.kind is int:
        return int
    return float


def add_options(parser: argparse.ArgumentParser, cls, skip=()) -> None:
    """One ``--name-with-dashes`` option per declared parameter of ``cls`` (not those in ``skip``),
    with its help, unit and allowed values; a list is typed comma-separated."""
    for name, (f, p) in declared(cls).items():
        if name in skip:
            continue
        flags = ["--" + name.replace("_", "-"), *p.flags]
        unit = f" [{p.unit}]" if p.unit else ""
        text = f"{p.help}{unit}; {describe_allowed(p)}"
        if p.kind is bool:
            parser.add_argument(*flags, dest=name, action=argparse.BooleanOptionalAction, default=f.default, help=text)
            continue
        default = f.default
        if isinstance(default, tuple):
            default = ",".join(default)  # through ``type``, so that the help shows it as typed
        metavar = "NAMES" if p.kind is tuple else name.upper()
        parser.add_argument(*flags, dest=name, type=_cli_type(name, p), default=default, metavar=metavar, help=text)


def from_options(cls, args: argparse.Namespace, **given):
    """``cls`` from the options :func:`add_options` made (and ``given`` values for skipped ones)."""
    return cls(**{name: getattr(args, name) for name in declared(cls) if name not in given}, **given)
