"""Command-line flags derived from frozen config dataclasses, so that each default is written once.

:func:`flag` declares a field's flag; :func:`add_flags` adds the options (nested configs
flattened, the dataclass default shown in ``--help``); :func:`build` applies the given ones with
:func:`dataclasses.replace`, so ``__post_init__`` validates again and a ConfigError names the
flag; :func:`to_argv` writes a config back as flags for a child process. Example::

    @dataclass(frozen=True)
    class GateConfig:
        max_age_s: float = flag(2.0, name="--max-age", help="drop older commands [s]")

    add_flags(parser, GateConfig)
    config = build(GateConfig, parser.parse_args())

Value text: floats as ``repr`` (exact), tuples comma-separated (``--pose=`` is the empty one),
enums by value, ``none`` for None in an optional field, bools as ``--x`` / ``--no-x``.
"""

from __future__ import annotations

import argparse
import dataclasses
import enum
import tempfile
import types
import typing
from collections.abc import Callable, Collection, Sequence
from operator import attrgetter
from pathlib import Path
from typing import Any, NamedTuple, TypeVar

from teleop.errors import ConfigError

T = TypeVar("T")
_KEY = "teleop.settings.flags"
_MISSING: Any = dataclasses.MISSING


class _Spec(NamedTuple):
    help: str
    name: str | None
    metavar: str | None
    choices: tuple[str, ...] | None
    parse: Callable[[str], object] | None
    show_default: str | None


class _Leaf(NamedTuple):
    path: str  # "estimator.gamma"
    name: str | None  # "--gamma"; None for a field without a flag
    spec: _Spec | None
    hint: Any  # the resolved annotation
    default: object  # the value in the default config, or MISSING

    @property
    def switch(self) -> bool:
        return self.hint is bool and self.spec is not None and self.spec.parse is None


def flag(default: Any = _MISSING, *, help: str, name: str | None = None,
         metavar: str | None = None, choices: Sequence[str] | None = None,
         parse: Callable[[str], object] | None = None, default_factory: Any = _MISSING,
         show_default: str | None = None) -> Any:  # fmt: skip
    """A dataclass field (as :func:`dataclasses.field`) that has a command-line flag.

    Args:
        default: The field's default.
        help: The flag's help text; ``(default: ...)`` is appended to it.
        name: The flag (default: ``--`` + the field name, dashes for underscores).
        metavar: The value's name in ``--help`` (default: the flag name in capitals).
        choices: The allowed values, compared after parsing.
        parse: Text → value (default: from the annotation: float, int, str, Path, an Enum,
            ``X | None``, ``tuple[X, ...]``; a bool is a ``--x/--no-x`` switch).
        default_factory: The field's default factory.
        show_default: The default as ``--help`` shows it, instead of the value's text.

    Raises:
        ValueError: If ``name`` does not start with ``--``.
    """
    if name is not None and not name.startswith("--"):
        raise ValueError(f"flag name {name!r} must start with '--'")
    spec = _Spec(help, name, metavar, None if choices is None else tuple(choices), parse,
                 show_default)  # fmt: skip
    return dataclasses.field(default=default, default_factory=default_factory,
                             metadata={_KEY: spec})  # fmt: skip


def _is_config(hint: Any) -> bool:
    return isinstance(hint, type) and dataclasses.is_dataclass(hint)


def _name(f: dataclasses.Field) -> str | None:
    spec = f.metadata.get(_KEY)
    return None if spec is None else spec.name or "--" + f.name.replace("_", "-")


def _walk(cls: type, obj: object = None, prefix: str = "") -> list[_Leaf]:
    hints, out = typing.get_type_hints(cls), []
    for f in dataclasses.fields(cls):
        if obj is not None:
            value = getattr(obj, f.name)
        else:
            value = f.default if f.default_factory is _MISSING else f.default_factory()
        if _is_config(hints[f.name]):
            out += _walk(hints[f.name], None if value is _MISSING else value, f"{prefix}{f.name}.")
        else:
            out.append(_Leaf(prefix + f.name, _name(f), f.metadata.get(_KEY), hints[f.name], value))
    return out


def _leaves(cls: type, flagged: bool = True) -> list[_Leaf]:
    """The leaf fields of ``cls`` (nested configs flattened), their flag names checked unique."""
    leaves, seen = _walk(cls), {}
    for leaf in leaves:
        if leaf.name is not None and leaf.name in seen:
            raise TypeError(f"{cls.__name__}: flag {leaf.name} is both {seen[leaf.name]} and "
                            f"{leaf.path}")  # fmt: skip
        seen[leaf.name] = leaf.path
    return [leaf for leaf in leaves if leaf.name is not None or not flagged]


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

        def parse_optional(text: str) -> object:
            return None if text == "none" else some(text)

        parse_optional.__name__ = f"{getattr(some, '__name__', 'value')} or none"  # for errors
        return parse_optional
    if origin is tuple and len(args) == 2 and args[1] is Ellipsis:
        item = _parser(args[0], path)

        def parse_tuple(text: str) -> tuple:
            return tuple(item(t.strip()) for t in text.split(",") if t.strip())

        parse_tuple.__name__ = f"comma-separated {getattr(item, '__name__', 'value')}"
        return parse_tuple
    raise TypeError(f"{path}: no flag parser for {hint!r}; give flag(parse=...)")


def _argument(leaf: _Leaf) -> dict[str, Any]:
    """The keyword arguments of ``add_argument`` for one flagged field."""
    spec, name = typing.cast(_Spec, leaf.spec), str(leaf.name)
    shown = spec.show_default
    if shown is None and leaf.default is not _MISSING:
        switch = name if leaf.default else f"--no-{name[2:]}"
        shown = switch if leaf.switch else flag_text(leaf.default) or "empty"
    text = spec.help if shown is None else f"{spec.help} (default: {shown})"
    kwargs: dict[str, Any] = {"help": text.replace("%", "%%")}
    if leaf.switch:
        return {**kwargs, "action": argparse.BooleanOptionalAction}
    metavar = spec.metavar
    if metavar is None and spec.choices is None:
        enum_type = isinstance(leaf.hint, type) and issubclass(leaf.hint, enum.Enum)
        values = [str(m.value) for m in leaf.hint] if enum_type else []
        metavar = "{" + ",".join(values) + "}" if values else name[2:].upper().replace("-", "_")
    return {**kwargs, "type": spec.parse or _parser(leaf.hint, leaf.path),
            "choices": spec.choices, "metavar": metavar}  # fmt: skip


def add_flags(parser: argparse.ArgumentParser | argparse._ArgumentGroup, cls: type, *,
              exclude: Collection[str] = ()) -> None:  # fmt: skip
    """Add one option per flagged field of ``cls`` (nested config dataclasses flattened).

    An option not given leaves no attribute (its default is ``argparse.SUPPRESS``); a given
    one is stored under the flag name itself, so options added by hand never collide with it.

    Args:
        parser: The parser or argument group to add the options to.
        cls: The config dataclass.
        exclude: Field paths (``"estimator.gamma"``, or ``"estimator"`` for a whole nested
            config) or flag names (``"--gamma"``) to leave out.

    Raises:
        TypeError: If two fields have the same flag, an annotation has no parser, or an
            ``exclude`` entry names no flagged field.
    """
    flags = _leaves(cls)
    hit = {x: {f.path for f in flags if x in (f.path, f.name) or f.path.startswith(x + ".")}
           for x in exclude}  # fmt: skip
    if unknown := [x for x, paths in hit.items() if not paths]:
        raise TypeError(f"{cls.__name__}: exclude={unknown} names no flagged field")
    for leaf in flags:
        if not any(leaf.path in paths for paths in hit.values()):
            parser.add_argument(str(leaf.name), dest=leaf.name, default=argparse.SUPPRESS,
                                **_argument(leaf))  # fmt: skip


def given(cls: type, args: argparse.Namespace) -> dict[str, object]:
    """The flagged field paths (``"estimator.gamma"``) → values given on the command line."""
    ns = vars(args)
    return {leaf.path: ns[leaf.name] for leaf in _leaves(cls) if leaf.name in ns}


def _apply(cls: type, obj: Any, values: dict[str, object], prefix: str = "") -> Any:
    hints, changes, names = typing.get_type_hints(cls), {}, {}
    for f in dataclasses.fields(cls):
        path, names[f.name] = prefix + f.name, _name(f)
        if path in values:
            changes[f.name] = values[path]
        elif _is_config(hints[f.name]) and any(p.startswith(path + ".") for p in values):
            changes[f.name] = _apply(hints[f.name], getattr(obj, f.name), values, path + ".")
    if not changes:
        return obj
    try:
        return dataclasses.replace(obj, **changes)
    except ConfigError as exc:
        if names.get(exc.field):
            raise ConfigError(names[exc.field], exc.value, exc.requirement) from None
        raise


def field_path(cls: type, key: str) -> str | None:
    """The flagged field a key names: its path, its unique field name or its flag; else None.

    ``"controller.estimator.gamma"``, ``"gamma"``, ``"--gamma"`` and ``"gamma"`` (the flag
    without dashes) all name the same field; a field name two fields share names neither.
    """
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
    """A flagged field's value from its flag text, as the flag parses it.

    Raises:
        ConfigError: naming the flag, if the text does not parse or is not among the choices.
    """
    leaf = next(leaf for leaf in _leaves(cls) if leaf.path == path)
    spec = typing.cast(_Spec, leaf.spec)
    try:
        if leaf.switch:
            if text.lower() not in ("true", "false"):
                raise ValueError("must be true or false")
            value: object = text.lower() == "true"
        else:
            value = (spec.parse or _parser(leaf.hint, leaf.path))(text)
    except (ValueError, TypeError, argparse.ArgumentTypeError) as exc:
        raise ConfigError(str(leaf.name), text, str(exc) or "does not parse") from None
    if spec.choices is not None and value not in spec.choices:
        raise ConfigError(str(leaf.name), text, f"must be one of {', '.join(spec.choices)}")
    return value


def with_values(cls: type[T], config: T, values: dict[str, object]) -> T:
    """``config`` with field paths set to values, each changed config validated again.

    Raises:
        ConfigError: A config rejected a value; ``field`` is the flag of the field it named.
    """
    return _apply(cls, config, values)


def check_output(path: Path | None, flag: str) -> None:
    """Fail at start, not at exit, when an output file could not be written: its folder cannot
    be made or written to (a probe file is created in it and removed), or it is a folder.

    Raises:
        ConfigError: naming ``flag``.
    """
    if path is None:
        return
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        msg = f"cannot create its folder: {exc.strerror}"
        raise ConfigError(flag, str(path), msg) from None
    if path.is_dir():
        raise ConfigError(flag, str(path), "is a folder, not a file")
    try:
        with tempfile.NamedTemporaryFile(dir=path.parent, prefix=".probe-"):
            pass
    except OSError as exc:
        raise ConfigError(flag, str(path), f"cannot write in its folder: {exc.strerror}") from None


def build(cls: type[T], args: argparse.Namespace, base: T | None = None) -> T:
    """``base`` (default: ``cls()``) with every flag that was given applied.

    A nested config that changes is rebuilt with :func:`dataclasses.replace`, and so is each
    config that holds it: every ``__post_init__`` on the way validates again.

    Raises:
        ConfigError: A config rejected a value; ``field`` is the flag of the field it named
            (unchanged if that field has no flag).
        TypeError: If two fields have the same flag.
    """
    return with_values(cls, cls() if base is None else base, given(cls, args))


def _same(a: object, b: object) -> bool:
    try:
        return bool(a == b)
    except ValueError:  # an array: == is elementwise
        return bool((a == b).all())  # type: ignore[union-attr]


def to_argv(
    cls: type, config: object, base: object = None, *, skip: Collection[str] = ()
) -> list[str]:
    """The flags that rebuild ``config`` from ``base`` (default: ``cls()``) with :func:`build`.

    Only fields that differ are written, each as one ``--name=value`` word (so a value starting
    with ``-`` is not taken for an option). The round trip is exact except for text that does
    not parse back: a str ``"none"`` in an optional field, a comma inside a tuple's str item.

    Args:
        skip: Field paths without a flag that the caller passes another way (not compared).

    Raises:
        ValueError: If a field without a flag (and not in ``skip``) differs between ``config``
            and ``base``.
        TypeError: If two fields have the same flag.
    """
    base = cls() if base is None else base
    argv = []
    for leaf in _leaves(cls, flagged=False):
        if any(leaf.path == p or leaf.path.startswith(p + ".") for p in skip):
            continue
        new = attrgetter(leaf.path)(config)
        if _same(new, attrgetter(leaf.path)(base)):
            continue
        if leaf.name is None:
            raise ValueError(f"{cls.__name__}.{leaf.path}={new!r} differs but has no flag")
        if leaf.switch:
            argv.append(leaf.name if new else f"--no-{leaf.name[2:]}")
        else:
            argv.append(f"{leaf.name}={flag_text(new)}")
    return argv
