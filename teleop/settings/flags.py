"""Command-line flags derived from frozen config dataclasses, so that each default is written once.

:func:`flag` declares a field's flag; :func:`add_flags` adds the options (nested configs
flattened, the default shown in ``--help``); :func:`build` applies the given ones with
:func:`dataclasses.replace`, so every changed config validates again and a ConfigError names the
flag; :func:`to_argv` writes a config back as flags. Value text: floats as ``repr`` (exact),
tuples comma-separated (``--pose=`` is the empty one), enums by value, ``none`` for None, bools
as ``--x`` / ``--no-x``.
"""

from __future__ import annotations

import argparse
import dataclasses
import enum
import functools
import types
import typing
from collections.abc import Callable, Collection, Iterator
from operator import attrgetter
from pathlib import Path
from typing import Any, NamedTuple, TypeVar

import numpy as np

from teleop.errors import ConfigError

T = TypeVar("T")
_KEY = "teleop.settings.flags"
_MISSING: Any = dataclasses.MISSING


class _Spec(NamedTuple):
    help: str
    name: str | None = None  # default: "--" + the field name, dashes for underscores
    metavar: str | None = None
    choices: tuple | None = None  # compared after parsing
    parse: Callable[[str], object] | None = None  # default: from the annotation
    show_default: str | None = None  # the default as --help shows it


def flag(default: Any = _MISSING, *, default_factory: Any = _MISSING, **spec: Any) -> Any:
    """A dataclass field with a flag; ``spec``: :class:`_Spec`'s fields (``help`` required). A
    bool without ``parse`` is a ``--x/--no-x`` switch. ValueError: a name without ``--``."""
    s = _Spec(**spec)
    if s.name is not None and not s.name.startswith("--"):
        raise ValueError(f"flag name {s.name!r} must start with '--'")
    s = s._replace(choices=None if s.choices is None else tuple(s.choices))
    return dataclasses.field(default=default, default_factory=default_factory, metadata={_KEY: s})


class _Leaf(NamedTuple):
    path: str  # "estimator.gamma"
    name: str | None  # "--gamma"; None for a field without a flag
    spec: _Spec | None
    hint: Any  # the resolved annotation
    default: object  # the value in the default config, or MISSING

    @property
    def switch(self) -> bool:
        return self.hint is bool and self.spec is not None and self.spec.parse is None

    def parse(self, text: str) -> object:
        return (typing.cast(_Spec, self.spec).parse or _parser(self.hint, self.path))(text)


def _is_config(hint: Any) -> bool:
    return isinstance(hint, type) and dataclasses.is_dataclass(hint)


def _name(f: dataclasses.Field) -> str | None:
    spec = f.metadata.get(_KEY)
    return None if spec is None else spec.name or "--" + f.name.replace("_", "-")


def _walk(cls: type, obj: object = None, prefix: str = "") -> Iterator[_Leaf]:
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if obj is not None:
            value = getattr(obj, f.name)
        else:
            value = f.default if f.default_factory is _MISSING else f.default_factory()
        if _is_config(hints[f.name]):
            yield from _walk(
                hints[f.name], None if value is _MISSING else value, f"{prefix}{f.name}."
            )
        else:
            yield _Leaf(prefix + f.name, _name(f), f.metadata.get(_KEY), hints[f.name], value)


@functools.cache
def _leaves(cls: type, flagged: bool = True) -> tuple[_Leaf, ...]:
    """The leaf fields of ``cls`` (nested configs flattened); TypeError: a flag named twice.
    Cached: a class's fields and defaults do not change, and the walk resolves type hints."""
    leaves, seen = list(_walk(cls)), {}
    for leaf in leaves:
        if leaf.name is not None and seen.setdefault(leaf.name, leaf.path) != leaf.path:
            raise TypeError(f"{cls.__name__}: flag {leaf.name} is both {seen[leaf.name]} and "
                            f"{leaf.path}")  # fmt: skip
    return tuple(leaf for leaf in leaves if leaf.name is not None or not flagged)


def flag_text(value: object) -> str:
    """A value as the flag text that parses back to it."""
    if value is None:
        return "none"
    if isinstance(value, enum.Enum):
        return flag_text(value.value)
    if isinstance(value, float):
        return repr(float(value))  # exact; float() so that numpy scalars print bare
    if isinstance(value, tuple | list):
        return ",".join(flag_text(v) for v in value)
    return str(value)


def _named(fn: Callable, name: str) -> Callable:
    fn.__name__ = name  # argparse's "invalid <name> value" message
    return fn


def _parser(hint: Any, path: str) -> Callable[[str], object]:
    """Text → value for an annotation; argparse reports its ValueError as an invalid value."""
    if hint in (float, int, str, Path):
        return hint
    if isinstance(hint, type) and issubclass(hint, enum.Enum):
        members = {str(m.value): m for m in hint}

        def parse_enum(text: str) -> object:
            if text not in members:
                raise argparse.ArgumentTypeError(f"invalid choice: {text!r} (choose from "
                                                 f"{', '.join(members)})")  # fmt: skip
            return members[text]

        return parse_enum
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (types.UnionType, typing.Union) and len(args) == 2 and type(None) in args:
        some = _parser(next(a for a in args if a is not type(None)), path)
        return _named(lambda t: None if t == "none" else some(t), f"{some.__name__} or none")
    if origin is tuple and len(args) == 2 and args[1] is Ellipsis:
        item = _parser(args[0], path)
        return _named(lambda t: tuple(item(x.strip()) for x in t.split(",") if x.strip()),
                      f"comma-separated {item.__name__}")  # fmt: skip
    raise TypeError(f"{path}: no flag parser for {hint!r}; give flag(parse=...)")


def _argument(leaf: _Leaf) -> dict[str, Any]:
    """The keyword arguments of ``add_argument`` for one flagged field."""
    spec, name = typing.cast(_Spec, leaf.spec), str(leaf.name)
    shown = spec.show_default
    if shown is None and leaf.default is not _MISSING:
        switch = name if leaf.default else f"--no-{name[2:]}"
        shown = switch if leaf.switch else flag_text(leaf.default) or "empty"
    text = spec.help if shown is None else f"{spec.help} (default: {shown})"
    out: dict[str, Any] = {
        "help": text.replace("%", "%%"),
        "dest": name,
        "default": argparse.SUPPRESS,
    }
    if leaf.switch:
        return {**out, "action": argparse.BooleanOptionalAction}
    metavar = spec.metavar
    if metavar is None and spec.choices is None:
        is_enum = isinstance(leaf.hint, type) and issubclass(leaf.hint, enum.Enum)
        values = [str(m.value) for m in leaf.hint] if is_enum else []
        metavar = "{" + ",".join(values) + "}" if values else name[2:].upper().replace("-", "_")
    return {**out, "type": spec.parse or _parser(leaf.hint, leaf.path), "choices": spec.choices,
            "metavar": metavar}  # fmt: skip


def add_flags(parser: argparse.ArgumentParser | argparse._ArgumentGroup, cls: type, *,
              exclude: Collection[str] = ()) -> None:  # fmt: skip
    """One option per flagged field of ``cls`` but those ``exclude`` names (field paths, a
    nested config's path, or flags); a given one is stored under its flag name, one not given
    leaves no attribute. TypeError: a flag twice, no parser, an ``exclude`` that names nothing."""
    flags = _leaves(cls)
    hit = {x: {f.path for f in flags if x in (f.path, f.name) or f.path.startswith(x + ".")}
           for x in exclude}  # fmt: skip
    if unknown := [x for x, paths in hit.items() if not paths]:
        raise TypeError(f"{cls.__name__}: exclude={unknown} names no flagged field")
    for leaf in flags:
        if not any(leaf.path in paths for paths in hit.values()):
            parser.add_argument(str(leaf.name), **_argument(leaf))


def given(cls: type, args: argparse.Namespace) -> dict[str, object]:
    """The flagged field paths (``"estimator.gamma"``) → values given on the command line."""
    ns = vars(args)
    return {leaf.path: ns[leaf.name] for leaf in _leaves(cls) if leaf.name in ns}


def with_values(cls: type[T], config: T, values: dict[str, object], _prefix: str = "") -> T:
    """``config`` with field paths set to values, each changed config validated again (a
    ConfigError names the flag of the field a config rejected, if it has one)."""
    hints, changes, names = typing.get_type_hints(cls), {}, {}
    for f in dataclasses.fields(cls):  # type: ignore[arg-type]
        path, names[f.name] = _prefix + f.name, _name(f)
        if path in values:
            changes[f.name] = values[path]
        elif _is_config(hints[f.name]) and any(p.startswith(path + ".") for p in values):
            changes[f.name] = with_values(
                hints[f.name], getattr(config, f.name), values, path + "."
            )
    if not changes:
        return config
    try:
        return dataclasses.replace(config, **changes)  # type: ignore[type-var]
    except ConfigError as exc:
        if names.get(exc.field):
            raise ConfigError(names[exc.field], exc.value, exc.requirement) from None
        raise


def build(cls: type[T], args: argparse.Namespace, base: T | None = None) -> T:
    """``base`` (default: ``cls()``) with every flag given applied (:func:`with_values`)."""
    return with_values(cls, cls() if base is None else base, given(cls, args))


def field_path(cls: type, key: str) -> str | None:
    """The flagged field a key names (its path, its flag with or without dashes, or its field
    name if no other field shares it), or None."""
    leaves = _leaves(cls)
    for leaf in leaves:
        if key in (leaf.path, leaf.name, str(leaf.name)[2:]):
            return leaf.path
    named = [leaf.path for leaf in leaves if leaf.path.rsplit(".", 1)[-1] == key]
    return named[0] if len(named) == 1 else None


def flagged_fields(cls: type) -> dict[str, str]:
    """Field path → flag name of every flagged field of ``cls``."""
    return {leaf.path: str(leaf.name) for leaf in _leaves(cls)}


def parse_field(cls: type, path: str, text: str) -> object:
    """A flagged field's value from its flag text, as the flag parses it (ConfigError if not)."""
    leaf = next(leaf for leaf in _leaves(cls) if leaf.path == path)
    choices = typing.cast(_Spec, leaf.spec).choices
    try:
        if leaf.switch and text.lower() not in ("true", "false"):
            raise ValueError("must be true or false")
        value = text.lower() == "true" if leaf.switch else leaf.parse(text)
    except (ValueError, TypeError, argparse.ArgumentTypeError) as exc:
        raise ConfigError(str(leaf.name), text, str(exc) or "does not parse") from None
    if choices is not None and value not in choices:
        raise ConfigError(str(leaf.name), text, f"must be one of {', '.join(choices)}")
    return value


def to_argv(cls: type, config: object, base: object = None, *, skip: Collection[str] = (),
            every: bool = False) -> list[str]:  # fmt: skip
    """The flags that rebuild ``config`` from ``base`` (default: ``cls()``): one ``--name=value``
    word per field that differs (``every``: also per flagged field that does not), but those
    ``skip`` names. Exact but for text that does not parse back (a str ``"none"``, a comma in a
    tuple's str). ValueError: a field without a flag differs."""
    base = cls() if base is None else base
    argv = []
    for leaf in _leaves(cls, flagged=False):
        new = attrgetter(leaf.path)(config)
        if any(leaf.path == p or leaf.path.startswith(p + ".") for p in skip):
            continue
        if not (every and leaf.name) and bool(np.all(new == attrgetter(leaf.path)(base))):
            continue
        if leaf.name is None:
            raise ValueError(f"{cls.__name__}.{leaf.path}={new!r} differs but has no flag")
        if leaf.switch:
            argv.append(leaf.name if new else f"--no-{leaf.name[2:]}")
        else:
            argv.append(f"{leaf.name}={flag_text(new)}")
    return argv
