"""The scenario's flags, shared by ``teleop experiment``, ``teleop demo`` and ``teleop operator``.

Every flag but four comes from the config dataclasses (:mod:`teleop.settings.flags`): their
defaults and help are written once, in the dataclass. The four are the preset, ``--delay``
(shorthand for ``--link-set delay_s=D``), ``--link-set`` and ``--state-link-set`` (the link's
KEY=VALUE settings of :mod:`teleop.settings.link`, for the command and the state path).
"""

from __future__ import annotations

import argparse
import typing
from dataclasses import replace

from teleop.errors import ConfigError
from teleop.experiment.scenario import PRESETS, Scenario, preset
from teleop.link import ConstantDelay, LinkConfig
from teleop.settings.flags import add_flags, build, flag_text, to_argv
from teleop.settings.link import (
    apply_settings,
    parse_assignments,
    resolve_trace_file,
    settings_of,
    wire_settings,
)

SET_HELP = (
    "{path} impairment as the link's KEY=VALUE settings (`teleop link --help` lists the keys), "
    "e.g. jitter=normal jitter_std_s=0.005 or ramp_to_s=0.6 ramp_duration_s=2; repeatable"
)


def add_scenario_flags(p: argparse.ArgumentParser, positional: bool = True) -> None:
    """The preset (unless not ``positional``), the link flags, every flagged field of Scenario."""
    if positional:
        p.add_argument("preset", nargs="?", help=f"one of {', '.join(PRESETS)} (default: custom)")
    p.add_argument(
        "--delay",
        type=float,
        help="true constant delay D of the command path [s] (default 0.9); a profile given with "
        "--link-set replaces it",
    )
    p.add_argument("--link-set", action="append", default=[], metavar="KEY=VALUE",
                   help=SET_HELP.format(path="command-path"))  # fmt: skip
    p.add_argument("--state-link-set", action="append", default=[], metavar="KEY=VALUE",
                   help=SET_HELP.format(path="state-path (measurement)"))  # fmt: skip
    add_flags(p, Scenario)


def _link(base: LinkConfig, delay: float | None, words: list[str], flag: str) -> LinkConfig:
    try:
        if delay is not None:
            base = replace(base, profile=ConstantDelay(delay))
    except ConfigError as exc:
        raise ConfigError("--delay", exc.value, exc.requirement) from None
    if not words:
        return base
    try:
        return apply_settings(base, resolve_trace_file(parse_assignments(words)), at_s=0.0)
    except ConfigError as exc:
        raise ConfigError(f"{flag} {exc.field}", exc.value, exc.requirement) from None


def scenarios_from_args(args: argparse.Namespace) -> list[Scenario]:
    """The scenarios the flags describe: the preset's (or one custom run), flags applied.

    Raises:
        ConfigError: naming the flag (not the internal field) that holds a bad value.
    """
    out = []
    for s in preset(args.preset) if args.preset else [Scenario()]:
        link = _link(s.link, args.delay, args.link_set, "--link-set")
        state = _link(s.state_link, None, args.state_link_set, "--state-link-set")
        try:
            base = replace(s, link=link, state_link=state)
        except ConfigError:  # the new link needs the new --max-age first
            base = None
        try:
            if base is not None:
                out.append(build(Scenario, args, base))
            else:
                out.append(replace(build(Scenario, args, s), link=link, state_link=state))
        except ConfigError as exc:
            field = "--max-age" if exc.field == "max_age_s" else exc.field
            raise ConfigError(field, exc.value, exc.requirement) from None
    return out


def scenario_argv(s: Scenario, links: bool = True) -> list[str]:
    """Flags that rebuild ``s`` in another process; without the links' if not ``links``."""
    argv = to_argv(Scenario, s, skip=("name", "link", "state_link"))
    if links:
        argv += [f"{f}={w}" for f, w in _pairs(link_set_words("--link-set", s.link))]
        argv += [f"{f}={w}" for f, w in _pairs(link_set_words("--state-link-set", s.state_link))]
    return argv


def _pairs(words: list[str]) -> list[tuple[str, str]]:
    return list(zip(words[::2], words[1::2], strict=True))


def link_set_words(flag: str, config: LinkConfig) -> list[str]:
    """``flag KEY=VALUE`` pairs for every setting of ``config`` that differs from no impairment."""
    plain = wire_settings(settings_of(LinkConfig()))
    out: list[str] = []
    for key, value in wire_settings(settings_of(config)).items():
        if plain.get(key, object()) != value:
            out += [flag, f"{key}={flag_text(value)}"]
    return out


def scenario_parser() -> argparse.ArgumentParser:
    """A parser of the scenario flags alone; its errors raise ConfigError instead of exiting."""
    p = _RaisingParser(prog="scenario", add_help=False)
    add_scenario_flags(p)
    return p


class _RaisingParser(argparse.ArgumentParser):
    def error(self, message: str) -> typing.NoReturn:  # type: ignore[override]
        raise ConfigError("flags", " ".join(self._argv), message)

    def parse_args(self, args=None, namespace=None):  # type: ignore[no-untyped-def]
        self._argv = list(args or [])
        return super().parse_args(args, namespace)


def scenario_from_argv(argv: list[str] | tuple[str, ...], name: str = "custom") -> Scenario:
    """The one scenario that ``argv`` (as :func:`scenario_argv` writes it) describes.

    Raises:
        ConfigError: a flag does not parse, or the flags describe several scenarios (a preset
            of several runs).
    """
    found = scenarios_from_args(scenario_parser().parse_args(list(argv)))
    if len(found) != 1:
        raise ConfigError("preset", " ".join(argv), f"describes {len(found)} runs, not one")
    return replace(found[0], name=name)
