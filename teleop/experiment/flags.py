"""The scenario's flags, shared by ``teleop experiment``, ``teleop demo`` and ``teleop operator``:
Scenario's fields (:mod:`teleop.settings.flags`), the preset, ``--delay`` (shorthand for
``--link-set delay_s=D``), and ``--link-set`` / ``--state-link-set`` (the link's KEY=VALUE
settings, :mod:`teleop.settings.link`, for the command and the state path).
"""

from __future__ import annotations

import argparse
from dataclasses import replace

from teleop.errors import ConfigError
from teleop.experiment.scenario import PRESETS, Scenario, preset
from teleop.link import ConstantDelay, LinkConfig
from teleop.settings.flags import add_flags, flag_text, given, to_argv, with_values
from teleop.settings.link import (
    apply_settings,
    parse_assignments,
    resolve_trace_file,
    settings_of,
    wire_settings,
)

SET_HELP = (
    "{path} impairment as the link's KEY=VALUE settings (`teleop link --help` lists the keys), "
    "e.g. jitter=normal jitter_std_s=0.005 or ramp_to_s=0.6 ramp_duration_s=2; repeatable "
    "(default: none, the preset's link)"
)


def add_scenario_flags(p: argparse.ArgumentParser, positional: bool = True) -> None:
    """The preset (unless not ``positional``), the link flags, every flagged field of Scenario."""
    if positional:
        p.add_argument("preset", nargs="?", help=f"one of {', '.join(PRESETS)} (default: custom)")
    p.add_argument(
        "--delay",
        type=float,
        help="true constant delay D of the command path [s] (default: "
        f"{flag_text(settings_of(Scenario().link)['delay_s'])}); a profile given with --link-set "
        "replaces it",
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

    Links and flags are applied in one step, so a new link may need a new ``--max-age``.

    Raises:
        ConfigError: naming the flag (not the internal field) that holds a bad value.
    """
    out = []
    for s in preset(args.preset) if args.preset else [Scenario()]:
        values = {
            **given(Scenario, args),
            "link": _link(s.link, args.delay, args.link_set, "--link-set"),
            "state_link": _link(s.state_link, None, args.state_link_set, "--state-link-set"),
        }
        try:
            out.append(with_values(Scenario, s, values))
        except ConfigError as exc:
            field = "--max-age" if exc.field == "max_age_s" else exc.field
            raise ConfigError(field, exc.value, exc.requirement) from None
    return out


def scenario_argv(s: Scenario, links: bool = True) -> list[str]:
    """Flags that rebuild ``s`` in another process; without the links' if not ``links``."""
    argv = to_argv(Scenario, s, skip=("name", "link", "state_link"))
    if links:
        argv += link_set_words("--link-set=", s.link) + link_set_words(
            "--state-link-set=", s.state_link
        )
    return argv


def link_set_words(flag: str, config: LinkConfig) -> list[str]:
    """``flag KEY=VALUE`` for every setting of ``config`` that differs from no impairment (one
    word ``flagKEY=VALUE`` if ``flag`` ends with ``=``)."""
    plain = wire_settings(settings_of(LinkConfig()))
    out: list[str] = []
    for key, value in wire_settings(settings_of(config)).items():
        if plain.get(key, object()) != value:
            word = f"{key}={flag_text(value)}"
            out += [flag + word] if flag.endswith("=") else [flag, word]
    return out


def scenario_from_argv(argv: list[str] | tuple[str, ...], name: str = "custom") -> Scenario:
    """The one scenario that ``argv`` (as :func:`scenario_argv` writes it) describes.

    Raises:
        ConfigError: a flag does not parse, or the flags describe several scenarios.
    """
    p = argparse.ArgumentParser(prog="scenario", add_help=False, exit_on_error=False)
    add_scenario_flags(p)
    try:
        args, extra = p.parse_known_args(list(argv))
    except argparse.ArgumentError as exc:
        raise ConfigError("flags", " ".join(argv), str(exc)) from None
    found = [] if extra else scenarios_from_args(args)
    if len(found) != 1:
        why = f"unrecognized {' '.join(extra)}" if extra else f"describes {len(found)} runs"
        raise ConfigError("flags", " ".join(argv), why)
    return replace(found[0], name=name)
