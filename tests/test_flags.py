"""Flags derived from config dataclasses: help shows defaults, build applies, to_argv inverts."""

from __future__ import annotations

import argparse
import dataclasses
import enum
import math
import random
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from teleop.cli import OneLineParser
from teleop.errors import ConfigError
from teleop.settings.flags import add_flags, build, flag, given, to_argv


class Mode(enum.Enum):
    FAST = "fast"
    SAFE = "safe"


@dataclass(frozen=True)
class Inner:
    gain: float = flag(2.0, help="inner gain [1/s]")
    lo_s: float = flag(0.0, name="--lo", help="lower bound [s]")
    hi_s: float = flag(1.0, name="--hi", help="upper bound [s]")
    step_s: float | None = flag(None, name="--step", help="step [s]; none: the period")
    note: str = "x"  # no flag

    def __post_init__(self) -> None:
        if not (math.isfinite(self.gain) and self.gain > 0):
            raise ConfigError("gain", self.gain, "must be finite and > 0")
        if not (0 <= self.lo_s < self.hi_s):
            raise ConfigError("hi_s", self.hi_s, f"must exceed lo_s={self.lo_s} >= 0")


@dataclass(frozen=True)
class Outer:
    rate_hz: float = flag(100.0, name="--rate", help="command rate [Hz]")
    count: int = flag(3, help="repetitions")
    adapt: bool = flag(True, help="adapt the estimate")
    mode: Mode = flag(Mode.SAFE, help="how to run")
    pose_rad: tuple[float, ...] = flag((0.0, 0.5), name="--pose", help="pose [rad]")
    out: Path | None = flag(None, help="report path")
    stamp: str = flag("t_s", choices=("t_s", "wall_s"), help="stamp to age by")
    start_s: float = flag(0.5, name="--start", help="initial estimate [s]")
    window_s: float = flag(0.2, name="--window", help="window [s]", show_default="20 periods")
    inner: Inner = field(default_factory=Inner)
    tag: str = dataclasses.field(default="plain")  # a plain field: no flag

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise ConfigError("rate_hz", self.rate_hz, "must be finite and > 0")
        if not (self.inner.lo_s <= self.start_s <= self.inner.hi_s):
            raise ConfigError("start_s", self.start_s, "must lie in [lo_s, hi_s]")
        if self.stamp == "wall_s" and self.tag == "plain":
            raise ConfigError("tag", self.tag, "must name the clock when stamp is wall_s")


def parser_for(cls: type = Outer, **kwargs: object) -> argparse.ArgumentParser:
    parser = OneLineParser(prog="t")
    add_flags(parser, cls, **kwargs)
    return parser


def parse(argv: list[str], base: Outer | None = None) -> Outer:
    return build(Outer, parser_for().parse_args(argv), base)


def help_text(parser: argparse.ArgumentParser) -> str:
    return " ".join(parser.format_help().split())  # line wrapping depends on the terminal


def test_help_shows_each_default_from_the_dataclass() -> None:
    text = help_text(parser_for())
    for entry in (
        "--rate RATE command rate [Hz] (default: 100.0)",
        "--count COUNT repetitions (default: 3)",
        "--adapt, --no-adapt adapt the estimate (default: --adapt)",
        "--mode {fast,safe} how to run (default: safe)",
        "--pose POSE pose [rad] (default: 0.0,0.5)",
        "--out OUT report path (default: none)",
        "--stamp {t_s,wall_s} stamp to age by (default: t_s)",
        "--window WINDOW window [s] (default: 20 periods)",
        "--gain GAIN inner gain [1/s] (default: 2.0)",
        "--step STEP step [s]; none: the period (default: none)",
    ):
        assert entry in text
    assert "--tag" not in text and "--note" not in text  # fields without flag() have none


def test_help_default_of_a_nested_config_comes_from_its_parent() -> None:
    @dataclass(frozen=True)
    class Parent:
        inner: Inner = field(default_factory=lambda: Inner(gain=7.5))

    assert "--gain GAIN inner gain [1/s] (default: 7.5)" in help_text(parser_for(Parent))


def test_flags_not_given_leave_the_base() -> None:
    args = parser_for().parse_args([])
    assert given(Outer, args) == {}
    assert build(Outer, args) == Outer()
    base = Outer(count=7, tag="lab", inner=Inner(note="y", step_s=0.5))
    assert build(Outer, args, base) == base


def test_given_flags_override_the_base() -> None:
    argv = ["--rate", "50", "--no-adapt", "--mode", "fast", "--pose", "0.1,-0.2,0.3",
            "--out", "r.json", "--gain", "3", "--step", "0.01"]  # fmt: skip
    base = Outer(count=7, inner=Inner(note="y"))
    assert given(Outer, parser_for().parse_args(argv)) == {
        "rate_hz": 50.0, "adapt": False, "mode": Mode.FAST, "pose_rad": (0.1, -0.2, 0.3),
        "out": Path("r.json"), "inner.gain": 3.0, "inner.step_s": 0.01,
    }  # fmt: skip
    assert parse(argv, base) == Outer(
        rate_hz=50.0, count=7, adapt=False, mode=Mode.FAST, pose_rad=(0.1, -0.2, 0.3),
        out=Path("r.json"), inner=Inner(gain=3.0, step_s=0.01, note="y"),
    )  # fmt: skip
    assert parse(["--step", "none"], Outer(inner=Inner(step_s=0.5))).inner.step_s is None
    assert parse(["--pose", ""]).pose_rad == ()


def test_a_nested_change_revalidates_the_parent() -> None:
    # --hi 0.4 is valid for Inner alone, but leaves the parent's start_s=0.5 outside [lo, hi].
    with pytest.raises(ConfigError) as err:
        parse(["--hi", "0.4"])
    assert (err.value.field, err.value.value) == ("--start", 0.5)
    assert parse(["--hi", "0.4", "--start", "0.3"]) == Outer(start_s=0.3, inner=Inner(hi_s=0.4))


@pytest.mark.parametrize(
    ("argv", "flag_name", "value"),
    [
        (["--gain", "-1"], "--gain", -1.0),
        (["--rate", "nan"], "--rate", None),
        (["--lo", "2"], "--hi", 1.0),  # Inner names hi_s; its flag is --hi
        (["--start", "3"], "--start", 3.0),
    ],
)
def test_a_rejected_value_names_the_flag(argv: list[str], flag_name: str, value: object) -> None:
    with pytest.raises(ConfigError) as err:
        parse(argv)
    assert err.value.field == flag_name
    assert str(err.value).startswith(flag_name + "=")
    if value is not None:
        assert err.value.value == value


def test_an_error_on_a_field_without_flag_is_unchanged() -> None:
    with pytest.raises(ConfigError) as err:
        parse(["--stamp", "wall_s"])
    assert err.value.field == "tag"
    assert parse(["--stamp", "wall_s"], Outer(tag="ptp")).stamp == "wall_s"


@pytest.mark.parametrize(
    ("argv", "words"),
    [
        (["--rate", "abc"], ("--rate", "'abc'")),
        (["--count", "1.5"], ("--count", "'1.5'")),
        (["--mode", "turbo"], ("--mode", "'turbo'", "fast, safe")),
        (["--pose", "1,x"], ("--pose", "'1,x'")),
        (["--step", "soon"], ("--step", "'soon'")),
        (["--stamp", "gps"], ("--stamp", "'gps'")),
    ],
)
def test_unparsable_text_is_one_line_and_exit_2(
    argv: list[str], words: tuple[str, ...], capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as exit_:
        parser_for().parse_args(argv)
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("t: error: argument ")
    assert all(w in err for w in words)


def random_outer(rng: random.Random) -> Outer:
    lo = rng.choice([0.0, rng.uniform(0, 0.5)])
    hi = lo + rng.choice([0.1 + 0.2, rng.uniform(1e-9, 3)])
    inner = Inner(gain=rng.uniform(1e-6, 1e3), lo_s=lo, hi_s=hi,
                  step_s=rng.choice([None, 0.1 + 0.2, rng.expovariate(100)]))  # fmt: skip
    return Outer(
        rate_hz=rng.choice([0.1 + 0.2, 1 / 3, rng.uniform(1, 1e4)]),
        count=rng.randint(-5, 10**12),
        adapt=rng.random() < 0.5,
        mode=rng.choice(list(Mode)),
        pose_rad=tuple(rng.uniform(-3, 3) for _ in range(rng.randint(0, 4))),
        out=rng.choice([None, Path(f"out dir/r-{rng.randint(0, 99)}.json")]),
        stamp="t_s",
        start_s=rng.uniform(lo, hi),
        window_s=rng.choice([5e-324, 1e300, -0.0, rng.gauss(0, 1)]),
        inner=inner,
    )


@pytest.mark.parametrize("seed", range(8))
def test_to_argv_round_trips_exactly(seed: int) -> None:
    rng = random.Random(seed)
    config, base = random_outer(rng), random_outer(rng)
    parser = parser_for()
    assert build(Outer, parser.parse_args(to_argv(Outer, config))) == config
    assert build(Outer, parser.parse_args(to_argv(Outer, config, base)), base) == config
    assert to_argv(Outer, config, config) == []


def test_to_argv_writes_only_what_differs_exactly() -> None:
    assert to_argv(Outer, Outer()) == []
    config = Outer(rate_hz=0.1 + 0.2, adapt=False, pose_rad=(-1.5, 2.0), inner=Inner(step_s=0.25))
    assert to_argv(Outer, config) == [
        "--rate=0.30000000000000004", "--no-adapt", "--pose=-1.5,2.0", "--step=0.25",
    ]  # fmt: skip
    assert to_argv(Outer, Outer(), config) == [
        "--rate=100.0", "--adapt", "--pose=0.0,0.5", "--step=none",
    ]  # fmt: skip
    assert to_argv(Outer, Outer(mode=Mode.FAST, pose_rad=())) == ["--mode=fast", "--pose="]


def test_to_argv_refuses_a_difference_it_cannot_write() -> None:
    with pytest.raises(ValueError, match="tag"):
        to_argv(Outer, Outer(tag="lab"))
    with pytest.raises(ValueError, match="inner.note"):
        to_argv(Outer, Outer(inner=Inner(note="y")))


def test_duplicate_flag_names_raise_type_error() -> None:
    @dataclass(frozen=True)
    class Clash:
        gain: float = flag(1.0, help="outer gain")
        inner: Inner = field(default_factory=Inner)

    @dataclass(frozen=True)
    class Renamed:
        low: float = flag(0.0, name="--lo", help="also --lo")
        inner: Inner = field(default_factory=Inner)

    for cls, name in ((Clash, "--gain"), (Renamed, "--lo")):
        with pytest.raises(TypeError, match=name):
            parser_for(cls)
        with pytest.raises(TypeError, match=name):
            to_argv(cls, cls())
        with pytest.raises(TypeError, match=name):
            build(cls, argparse.Namespace())


def test_exclude_by_path_flag_or_nested_config() -> None:
    text = help_text(parser_for(exclude=("inner.gain", "--rate")))
    assert "--gain" not in text and "--rate" not in text and "--lo LO" in text
    text = help_text(parser_for(exclude=("inner",)))
    assert not any(f in text for f in ("--gain", "--lo", "--hi", "--step"))
    assert "--count" in text
    with pytest.raises(TypeError, match="inner.gian"):
        parser_for(exclude=("inner.gian",))


def test_an_excluded_flag_can_be_replaced_by_hand() -> None:
    parser = parser_for(exclude=("--rate",))
    parser.add_argument("--rate", type=float, default=7.0)  # not the config's field
    args = parser.parse_args(["--gain", "3"])
    assert args.rate == 7.0
    assert build(Outer, args) == Outer(inner=Inner(gain=3.0))


def test_flags_go_into_an_argument_group() -> None:
    parser = OneLineParser(prog="t")
    add_flags(parser.add_argument_group("gate"), Outer)
    assert "gate:" in parser.format_help()
    assert build(Outer, parser.parse_args(["--count", "4"])) == Outer(count=4)


def test_custom_parse_and_unsupported_annotations() -> None:
    @dataclass(frozen=True)
    class Custom:
        ids: list[int] = flag(default_factory=list, help="ids",
                              parse=lambda s: [int(v) for v in s.split(",")])  # fmt: skip

    @dataclass(frozen=True)
    class Unsupported:
        ids: list[int] = flag(default_factory=list, help="ids")

    parser = parser_for(Custom)
    assert build(Custom, parser.parse_args(["--ids", "3,1"])) == Custom(ids=[3, 1])
    assert build(Custom, parser.parse_args(to_argv(Custom, Custom(ids=[4])))) == Custom(ids=[4])
    with pytest.raises(TypeError, match="ids"):
        parser_for(Unsupported)
    with pytest.raises(ValueError, match="--"):
        flag(1.0, name="-x", help="short")
