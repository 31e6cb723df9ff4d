"""One typed parser for every ``KEY=VALUE`` imupose reads: ``-O``, ``--fuse-option``,
``train --set`` and the values of the training config (:mod:`imupose.training.config`).

Two steps, shared by all of them:

1. :func:`parse_value` reads the text as a YAML scalar with YAML 1.2 numbers: ``1e2``,
   ``5e-4`` and ``.5`` are floats (YAML 1.1, PyYAML's default, reads ``1e2`` as a
   string), ``true``/``false`` are booleans, ``null`` is None, ``[1, 2]`` a list.
2. :func:`coerce` checks the value against the type of the field it is for (a dataclass
   field's annotation, or a function parameter's annotation or default), so
   ``num_bins=2.5`` for an ``int`` field, ``ransac=maybe`` for a ``bool`` one or ``.nan``
   for a ``float`` one is an :class:`~imupose.errors.InputFileError` naming the option,
   what was expected and what was given. An ``int`` field takes any integral number
   (``1e3`` is 1000); floats must be finite.

:func:`parse_options` adds the key checks of command-line options (unknown keys are named
with the list of valid ones) and the range checks the callee does not do itself: counts
(``batch_*``, ``num_*``, ``*_frames``, ``*_bins``, ``*_size``, ``*_samples``,
``*_stride``) must be >= 1, and a ``device`` must exist on this machine
(:func:`check_device`).
"""

from __future__ import annotations

import dataclasses
import inspect
import math
import re
import types
import typing
from collections.abc import Callable, Iterable
from os import PathLike
from typing import Any, Literal

import yaml

from imupose.errors import InputFileError

# YAML 1.2 core-schema floats (PyYAML implements YAML 1.1, which needs a dot and a signed
# exponent: it reads "1e2" and "5e-4"... as strings). Plain scalars only: "'1e2'" stays a
# string.
_FLOAT_12 = re.compile(r"^[-+]?(?:\.[0-9]+|[0-9]+(?:\.[0-9]*)?)(?:[eE][-+]?[0-9]+)?$")

# Integer options that count things must be >= 1 (a zero batch loops forever or divides by
# zero); the callee's own checks (PSMConfig, FusionConfig) cover the rest.
_COUNT = re.compile(r"^(?:batch.*|num_.*|.*_(?:frames|bins|size|samples|stride))$")


class Loader(yaml.SafeLoader):
    """``yaml.SafeLoader`` (no Python objects, ever) with YAML 1.2 float literals."""


Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:\.[0-9]+|[0-9]+(?:\.[0-9]*)?)[eE][-+]?[0-9]+$"),
    list("-+.0123456789"),
)


def yaml_load(text: str):
    """``yaml.safe_load`` with YAML 1.2 numbers (see :class:`Loader`).

    Raises ``yaml.YAMLError`` on malformed text and ``RecursionError`` on very deep
    nesting (PyYAML composes recursively); callers turn both into an InputFileError.
    """
    return yaml.load(text, Loader=Loader)  # noqa: S506 - Loader is a SafeLoader


def parse_value(text: str, field: str = "value"):
    """One ``KEY=VALUE`` value: a YAML scalar (or flow list/mapping), YAML 1.2 numbers."""
    try:
        value = yaml_load(text)
    except (yaml.YAMLError, RecursionError, ValueError):  # ValueError: a 5000-digit int
        raise InputFileError(None, field, "a YAML value (number, true/false, text, [list])",
                             repr(text)[:80]) from None
    return value


def _got(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def coerce(tp: Any, value: Any, path: str | PathLike | None, where: str,
           label: str = "key {!r}") -> Any:
    """``value`` checked against (and converted to) type ``tp``.

    Args:
        tp: a dataclass, ``Literal``, ``X | None``, ``list[X]``, ``tuple[X, Y]``,
            ``dict``, ``bool``, ``int``, ``float``, ``str`` or ``Any``.
        path: the file the value came from (None for the command line).
        where: the key path, e.g. ``"optim.lr"`` or ``"num_bins"``.
        label: how the field is named in errors, ``label.format(where)``.
    Raises:
        InputFileError: ``path: <label>: expected ..., got ...``.
    """
    origin, args = typing.get_origin(tp), typing.get_args(tp)

    def fail(expected: str):
        raise InputFileError(path, label.format(where), expected, _got(value))

    if dataclasses.is_dataclass(tp):
        return from_mapping(tp, value, path, where + ".", label)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        expected = []
        for a in args:
            if a is type(None):
                expected.append("null")
                continue
            try:
                return coerce(a, value, path, where, label)
            except InputFileError as e:
                expected.append(e.expected)
        fail(" or ".join(expected))
    if origin is Literal:
        if isinstance(value, bool) or value not in args:
            fail(f"one of {list(args)}")
        return value
    if origin in (list, tuple):
        if not isinstance(value, (list, tuple)):
            fail(f"a list ({getattr(tp, '__name__', tp)})")
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(value) != len(args):
                fail(f"{len(args)} values")
            return tuple(coerce(a, v, path, f"{where}[{i}]", label)
                         for i, (a, v) in enumerate(zip(args, value)))
        item = args[0] if args else Any
        out = [coerce(item, v, path, f"{where}[{i}]", label) for i, v in enumerate(value)]
        return tuple(out) if origin is tuple else out
    if origin is dict or tp is dict:
        if not isinstance(value, dict):
            fail("a mapping")
        return dict(value)
    if tp is Any:
        return value
    if tp is bool:
        if not isinstance(value, bool):
            fail("true or false")
        return value
    if isinstance(value, str) and tp in (int, float) and _FLOAT_12.match(value.strip()):
        value = float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            fail("an integer")
        if isinstance(value, float):
            if not (math.isfinite(value) and value == int(value)):
                fail("an integer")
            value = int(value)
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            fail("a number")
        try:
            value = float(value)
        except OverflowError:  # an int beyond float range
            fail("a finite number")
        if not math.isfinite(value):
            fail("a finite number")
        return value
    if tp is str:
        if not isinstance(value, str):
            fail("a string")
        return value
    raise TypeError(f"unsupported option type {tp!r} at {where}")  # a bug in the caller


def from_mapping(cls: type, raw: Any, path: str | PathLike | None, where: str = "",
                 label: str = "key {!r}") -> Any:
    """Build dataclass ``cls`` from the mapping ``raw``: unknown keys and wrong types are
    an InputFileError naming the key (and, for unknown keys, the valid ones)."""
    if not isinstance(raw, dict):
        raise InputFileError(path, label.format(where.rstrip(".")) if where else "top level",
                             "a mapping", type(raw).__name__)
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    for key in raw:
        if key not in names:
            raise InputFileError(path, label.format(where + str(key)),
                                 f"one of {sorted(names)}", "an unknown key")
    return cls(**{k: coerce(hints[k], v, path, where + k, label) for k, v in raw.items()})


# --------------------------------------------------------------------- command-line options


def callable_schema(fn: Callable, skip: int = 0) -> dict[str, Any] | None:
    """The options ``fn`` takes by keyword and their types, or None when it takes any.

    A parameter's type is its annotation, else the type of its default (``False`` ->
    bool), else ``Any``. The first ``skip`` parameters (the data) and ``progress`` are not
    options. ``**kwargs`` adds the fields of the dataclass ``fn.options_dataclass`` when
    the function declares one (e.g. the PSM methods: every PSMConfig field; their
    ``config`` parameter, the dataclass itself, is then not an option), and makes the
    schema open (None) otherwise.
    """
    sig = inspect.signature(fn)
    # With an options dataclass, a ``config`` parameter takes that dataclass itself: its
    # fields are the options, the object cannot come from a command line.
    skip_names = {"progress"} | ({"config"} if getattr(fn, "options_dataclass", None) else set())
    try:
        hints = typing.get_type_hints(fn)
    except Exception:  # unresolvable annotations: fall back to the defaults' types
        hints = {}
    schema: dict[str, Any] = {}
    for i, (name, p) in enumerate(sig.parameters.items()):
        if i < skip or name in skip_names or p.kind is p.VAR_POSITIONAL:
            continue
        if p.kind is p.VAR_KEYWORD:
            extra = getattr(fn, "options_dataclass", None)
            if extra is None:
                return None
            schema.update(typing.get_type_hints(extra))
            continue
        if name in hints:
            schema[name] = hints[name]
        elif isinstance(p.default, (bool, int, float, str)):
            schema[name] = type(p.default)
        else:
            schema[name] = Any
    return schema


def check_device(value: Any, field: str, allow_auto: bool = False) -> str:
    """``value`` as a torch device string that exists here (``cpu``, ``cuda``, ``cuda:N``,
    ``mps``; ``auto`` when allowed), else an InputFileError saying what is available."""
    import torch

    names = ["auto"] if allow_auto else []
    names.append("cpu")
    if torch.cuda.is_available():
        n = torch.cuda.device_count()
        names += ["cuda"] + [f"cuda:{i}" for i in range(n)]
    mps = getattr(torch.backends, "mps", None)
    if mps is not None and mps.is_available():
        names.append("mps")
    if isinstance(value, torch.device):
        value = str(value)
    if not isinstance(value, str) or value not in names:
        why = "" if torch.cuda.is_available() else "; CUDA is not available here"
        raise InputFileError(None, field, f"a device of this machine: one of {names}{why}",
                             _got(value))
    return value


def check_range(name: str, value: Any, field: str) -> None:
    """Counts (see the module doc) must be >= 1."""
    if _COUNT.match(name) and isinstance(value, int) and not isinstance(value, bool):
        if value < 1:
            raise InputFileError(None, field, "an integer >= 1", _got(value))


def parse_options(items: Iterable[str], flag: str, schema: dict[str, Any] | None = None,
                  owner: str = "") -> dict[str, Any]:
    """``["num_bins=8", "ransac=true"]`` -> ``{"num_bins": 8, "ransac": True}``, typed.

    Args:
        items: the ``KEY=VALUE`` strings as given.
        flag: the flag they came with (``-O``), for the messages.
        schema: option name -> type (:func:`callable_schema`); None accepts any key.
        owner: what takes the options (``"method 'psm'"``), for the unknown-key message.
    Raises:
        InputFileError: ``-O num_bins: expected an integer, got 2.5`` and the like.
    """
    out: dict[str, Any] = {}
    for item in items:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or not key.isidentifier():
            raise InputFileError(None, f"{flag} {item!r}", "KEY=VALUE")
        field = f"{flag} {key}"
        if schema is not None and key not in schema:
            of = f" of {owner}" if owner else ""
            raise InputFileError(None, field, f"an option{of}: one of {sorted(schema)}",
                                 "an unknown option")
        value = parse_value(text, field)
        if schema is not None:
            value = coerce(schema[key], value, None, key, label=flag + " {}")
        check_range(key, value, field)
        if key == "device" and value is not None:
            value = check_device(value, field)
        out[key] = value
    return out


def arg_number(kind: type, low: float | None = None, high: float | None = None):
    """An argparse ``type=``: a finite ``kind`` (int or float) in ``[low, high]``.

    Numbers in any notation (``--min-confidence 5e-1``); a bad value is argparse's usual
    one-line usage error naming the flag.
    """
    import argparse

    def parse(text: str):
        try:
            value = coerce(kind, parse_value(text), None, "value")
        except InputFileError:
            value = None
        if value is None or (low is not None and value < low) or (high is not None and
                                                                 value > high):
            bounds = (f" in [{low}, {high}]" if low is not None and high is not None else
                      f" >= {low}" if low is not None else f" <= {high}" if high is not None
                      else "")
            what = "an integer" if kind is int else "a finite number"
            raise argparse.ArgumentTypeError(f"expected {what}{bounds}, got {text!r}")
        return value

    parse.__name__ = kind.__name__  # argparse names the type in its messages
    return parse

