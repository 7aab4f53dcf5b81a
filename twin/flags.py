"""Command-line flags from the typed config dataclasses. A field declared with `option()`
carries its help text, and becomes the flag `--field-name` with the field's type and
default; `from_args` builds the config back from the parsed arguments. The configs own
their defaults and units, each layer's CLI only chooses which groups a command takes, and
a flag cannot drift from the setting it sets."""

from __future__ import annotations

import argparse
import dataclasses
import types
import typing


def option(default, help: str, **flag):
    """A config field that is also a flag: `help` its text, `flag` extra argparse keywords
    (choices, metavar, a `name` other than the field's)."""
    return dataclasses.field(default=default, metadata={"help": help, "flag": flag})


def _base_type(tp):
    """int for `int`, `int | None`, `Optional[int]`."""
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        return args[0] if len(args) == 1 else str
    return tp


def flag_fields(cls) -> list[dataclasses.Field]:
    return [f for f in dataclasses.fields(cls) if "help" in f.metadata]


def add_flags(parser: argparse.ArgumentParser, cls, *, only: tuple[str, ...] = (), skip: tuple[str, ...] = (),
              defaults: dict | None = None) -> None:
    """One flag per `option()` field of `cls` (those in `only`, if given, less `skip`);
    `defaults` overrides a field's default for this command."""
    hints = typing.get_type_hints(cls)
    for f in flag_fields(cls):
        if (only and f.name not in only) or f.name in skip:
            continue
        kw = dict(f.metadata["flag"])
        name = "--" + kw.pop("name", f.name.replace("_", "-"))
        default = (defaults or {}).get(f.name, f.default)
        tp = _base_type(hints[f.name])
        help_ = f.metadata["help"].replace("%", "%%")       # argparse formats help text
        if tp is bool:
            action = "store_true" if default is False else argparse.BooleanOptionalAction
            parser.add_argument(name, dest=f.name, action=action, default=default, help=help_, **kw)
            continue
        if "default" not in help_ and default is not None:
            help_ += " (default %(default)s)"
        parser.add_argument(name, dest=f.name, type=kw.pop("type", tp), default=default, help=help_, **kw)


def from_args(cls, args: argparse.Namespace, **values):
    """`cls` from the flags `add_flags` made (those the parser has), then `values`."""
    given = {f.name: getattr(args, f.name) for f in flag_fields(cls) if hasattr(args, f.name)}
    return cls(**{**given, **values})
