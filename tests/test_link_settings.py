"""Tests of the link's KEY=VALUE text form (teleop.settings.link) and the registry of kinds.

The key lists below are written out by hand: they are the keys ``teleop link set`` has always
taken, so a renamed field or prefix fails here instead of silently renaming a user-facing key.
"""

from __future__ import annotations

import dataclasses
import json
import math

import pytest

from teleop.errors import ConfigError
from teleop.link import (
    KINDS,
    BernoulliLoss,
    ConstantDelay,
    GilbertElliottLoss,
    LinkConfig,
    LinkModel,
    LognormalJitter,
    NoJitter,
    NoLoss,
    NormalJitter,
    ParetoJitter,
    RampDelay,
    SinusoidDelay,
    StepsDelay,
    TraceDelay,
    UniformJitter,
)
from teleop.settings.link import (
    KNOWN_KEYS,
    apply_settings,
    config_from_settings,
    load_trace_csv,
    parse_assignments,
    resolve_trace_file,
    settings_of,
    wire_settings,
)

# family -> kind -> (class, its parameter keys in field order), as the text form has them.
EXPECTED_KINDS = {
    "profile": {
        "constant": (ConstantDelay, ["delay_s"]),
        "steps": (StepsDelay, ["steps"]),
        "ramp": (RampDelay, ["ramp_start_s", "ramp_end_s", "ramp_from_s", "ramp_to_s"]),
        "sinusoid": (
            SinusoidDelay,
            ["sin_mean_s", "sin_amplitude_s", "sin_period_s", "sin_phase_rad"],
        ),
        "trace": (TraceDelay, ["trace_t_s", "trace_delay_s", "trace_start_s"]),
    },
    "jitter": {
        "none": (NoJitter, []),
        "uniform": (UniformJitter, ["jitter_half_width_s"]),
        "normal": (NormalJitter, ["jitter_std_s"]),
        "lognormal": (LognormalJitter, ["jitter_median_s", "jitter_sigma"]),
        "pareto": (ParetoJitter, ["jitter_scale_s", "jitter_shape"]),
    },
    "loss": {
        "none": (NoLoss, []),
        "bernoulli": (BernoulliLoss, ["loss_p"]),
        "gilbert_elliott": (
            GilbertElliottLoss,
            ["ge_p_good_to_bad", "ge_p_bad_to_good", "ge_loss_in_good", "ge_loss_in_bad"],
        ),
    },
}
# Every key the settings form took before the registry existed.
EXPECTED_KEYS = {
    "profile", "delay_s", "steps", "ramp_to_s", "ramp_duration_s", "ramp_end_s", "ramp_start_s",
    "ramp_from_s", "sin_mean_s", "sin_amplitude_s", "sin_period_s", "sin_phase_rad", "trace_t_s",
    "trace_delay_s", "trace_start_s", "jitter", "jitter_half_width_s", "jitter_std_s",
    "jitter_median_s", "jitter_sigma", "jitter_scale_s", "jitter_shape", "loss", "loss_p",
    "ge_p_good_to_bad", "ge_p_bad_to_good", "ge_loss_in_good", "ge_loss_in_bad", "dup_p",
    "reorder",
}  # fmt: skip


def derived_keys(cls: type) -> list[str]:
    """The text keys of a kind, by the rule the text form promises: prefix + field name."""
    return [cls.KEY_PREFIX + f.name for f in dataclasses.fields(cls)]


# -- the registry ------------------------------------------------------------------------------


def test_registry_has_the_thirteen_kinds_each_once():
    assert {f: dict(kinds) for f, kinds in KINDS.items()} == {
        f: {kind: cls for kind, (cls, _) in kinds.items()} for f, kinds in EXPECTED_KINDS.items()
    }
    assert sum(len(kinds) for kinds in KINDS.values()) == 13
    for kinds in KINDS.values():
        for kind, cls in kinds.items():
            assert cls.kind == kind


def test_derived_keys_are_the_keys_of_old():
    for kinds in EXPECTED_KINDS.values():
        for cls, keys in kinds.values():
            assert derived_keys(cls) == keys, cls.__name__
    assert KNOWN_KEYS == EXPECTED_KEYS


def test_a_parameter_key_names_one_kind_only():
    for kinds in KINDS.values():
        keys = [k for cls in kinds.values() for k in derived_keys(cls)]
        assert len(keys) == len(set(keys))


# -- every key round-trips ---------------------------------------------------------------------

# key -> a change that sets it (to a value other than its default) and the value settings_of
# must then report for it.
PER_KEY = {
    "profile": ({"profile": "steps", "steps": "0:0.1"}, "steps"),
    "delay_s": ({"delay_s": "0.7"}, 0.7),
    "steps": ({"steps": "0:0.1,2:0.4"}, [[0.0, 0.1], [2.0, 0.4]]),
    "ramp_start_s": ({"ramp_to_s": 0.5, "ramp_start_s": 1, "ramp_end_s": 2}, 1.0),
    "ramp_end_s": ({"ramp_to_s": 0.5, "ramp_end_s": "3"}, 3.0),
    "ramp_from_s": ({"ramp_to_s": 0.5, "ramp_end_s": 3, "ramp_from_s": 0.2}, 0.2),
    "ramp_to_s": ({"ramp_to_s": "0.5", "ramp_end_s": 3}, 0.5),
    "sin_mean_s": ({"sin_mean_s": 0.4, "sin_amplitude_s": 0.1, "sin_period_s": 8}, 0.4),
    "sin_amplitude_s": ({"sin_mean_s": 0.4, "sin_amplitude_s": 0.1, "sin_period_s": 8}, 0.1),
    "sin_period_s": ({"sin_mean_s": 0.4, "sin_amplitude_s": 0.1, "sin_period_s": 8}, 8.0),
    "sin_phase_rad": (
        {"sin_mean_s": 0.4, "sin_amplitude_s": 0.1, "sin_period_s": 8, "sin_phase_rad": "1"},
        1.0,
    ),
    "trace_t_s": ({"trace_t_s": "0,1,2", "trace_delay_s": "0.1,0.3,0.2"}, [0.0, 1.0, 2.0]),
    "trace_delay_s": ({"trace_t_s": "0,1,2", "trace_delay_s": "0.1,0.3,0.2"}, [0.1, 0.3, 0.2]),
    "trace_start_s": ({"trace_t_s": "0", "trace_delay_s": "0.1", "trace_start_s": "5"}, 5.0),
    "jitter": ({"jitter": "normal", "jitter_std_s": 0.01}, "normal"),
    "jitter_half_width_s": ({"jitter_half_width_s": "0.1"}, 0.1),
    "jitter_std_s": ({"jitter_std_s": "0.01"}, 0.01),
    "jitter_median_s": ({"jitter_median_s": "0.01", "jitter_sigma": "0.3"}, 0.01),
    "jitter_sigma": ({"jitter_median_s": "0.01", "jitter_sigma": "0.3"}, 0.3),
    "jitter_scale_s": ({"jitter_scale_s": "0.01", "jitter_shape": "2.5"}, 0.01),
    "jitter_shape": ({"jitter_scale_s": "0.01", "jitter_shape": "2.5"}, 2.5),
    "loss": ({"loss": "bernoulli", "loss_p": 0.2}, "bernoulli"),
    "loss_p": ({"loss_p": "0.2"}, 0.2),
    "ge_p_good_to_bad": ({"ge_p_good_to_bad": "0.01", "ge_p_bad_to_good": "0.2"}, 0.01),
    "ge_p_bad_to_good": ({"ge_p_good_to_bad": "0.01", "ge_p_bad_to_good": "0.2"}, 0.2),
    "ge_loss_in_good": (
        {"ge_p_good_to_bad": 0.01, "ge_p_bad_to_good": 0.2, "ge_loss_in_good": "0.05"},
        0.05,
    ),
    "ge_loss_in_bad": (
        {"ge_p_good_to_bad": 0.01, "ge_p_bad_to_good": 0.2, "ge_loss_in_bad": "0.8"},
        0.8,
    ),
    "dup_p": ({"dup_p": "0.05"}, 0.05),
    "reorder": ({"reorder": "yes"}, True),
}


def test_per_key_table_covers_every_key():
    # ramp_duration_s is no field: it becomes ramp_end_s (test_ramp_duration_sets_the_end).
    assert set(PER_KEY) == KNOWN_KEYS - {"ramp_duration_s"}


@pytest.mark.parametrize("key", sorted(PER_KEY))
def test_every_key_round_trips(key):
    change, expected = PER_KEY[key]
    cfg = config_from_settings(change)
    settings = settings_of(cfg)
    assert settings[key] == expected
    assert config_from_settings(settings) == cfg
    plain = json.loads(json.dumps(settings))  # JSON-able as it is
    assert config_from_settings(plain) == cfg
    assert config_from_settings(wire_settings(settings)) == cfg  # and in the LinkControl form


def test_ramp_duration_sets_the_end():
    cfg = config_from_settings({"ramp_to_s": 0.5, "ramp_start_s": 2, "ramp_duration_s": "3"})
    assert cfg.profile == RampDelay(start_s=2.0, end_s=5.0, from_s=0.0, to_s=0.5)
    assert "ramp_duration_s" not in settings_of(cfg)


@pytest.mark.parametrize(
    "settings",
    [
        "delay_s=0.3 jitter=uniform jitter_half_width_s=0.1 dup_p=0.05",
        "steps=0:0.1,2:0.4 jitter=lognormal jitter_median_s=0.01 jitter_sigma=0.3",
        "ramp_start_s=1 ramp_end_s=4 ramp_from_s=0.1 ramp_to_s=0.6 jitter=pareto "
        "jitter_scale_s=0.01 jitter_shape=2.5 reorder=true",
        "sin_mean_s=0.4 sin_amplitude_s=0.1 sin_period_s=8 sin_phase_rad=1 loss_p=0.2",
        "trace_t_s=0,1,2 trace_delay_s=0.1,0.3,0.2 trace_start_s=5 loss=ge "
        "ge_p_good_to_bad=0.01 ge_p_bad_to_good=0.2 ge_loss_in_bad=0.8",
    ],
)
def test_settings_round_trip(settings):
    cfg = config_from_settings(parse_assignments(settings))
    assert config_from_settings(settings_of(cfg)) == cfg
    assert LinkModel(cfg, seed=0).config == cfg


def test_settings_of_is_plain_and_in_family_order():
    cfg = LinkConfig(
        profile=StepsDelay(((0.0, 0.1), (2.0, 0.4))),
        jitter=NormalJitter(0.01),
        loss=GilbertElliottLoss(0.1, 0.2),
        dup_p=0.1,
    )
    assert settings_of(cfg) == {
        "profile": "steps",
        "steps": [[0.0, 0.1], [2.0, 0.4]],
        "jitter": "normal",
        "jitter_std_s": 0.01,
        "loss": "gilbert_elliott",
        "ge_p_good_to_bad": 0.1,
        "ge_p_bad_to_good": 0.2,
        "ge_loss_in_good": 0.0,
        "ge_loss_in_bad": 1.0,
        "dup_p": 0.1,
        "reorder": False,
    }
    assert list(settings_of(cfg))[:3] == ["profile", "steps", "jitter"]
    assert wire_settings(settings_of(cfg))["steps"] == "0.0:0.1,2.0:0.4"


# -- merging rules -----------------------------------------------------------------------------


def test_settings_merge_partial_changes():
    cfg = config_from_settings(parse_assignments("delay_s=0.7 jitter=normal jitter_std_s=0.01"))
    assert cfg.profile == ConstantDelay(0.7) and cfg.jitter == NormalJitter(0.01)
    cfg2 = apply_settings(cfg, {"jitter_std_s": 0.03, "loss_p": "0.1"})
    assert cfg2.jitter == NormalJitter(0.03) and cfg2.loss == BernoulliLoss(0.1)
    assert cfg2.profile == cfg.profile
    cfg3 = apply_settings(cfg2, {"loss": "ge", "ge_p_good_to_bad": 0.1, "ge_p_bad_to_good": 0.5})
    assert cfg3.loss == GilbertElliottLoss(0.1, 0.5, 0.0, 1.0)
    cfg4 = apply_settings(
        cfg3, {"profile": "sinusoid", "sin_mean_s": 1, "sin_amplitude_s": 0.5, "sin_period_s": 10}
    )
    cfg5 = apply_settings(cfg4, {"sin_amplitude_s": 0.2})
    assert cfg5.profile == SinusoidDelay(1.0, 0.2, 10.0, 0.0)
    frozen = apply_settings(cfg5, {"profile": "constant"}, at_s=2.5)
    assert frozen.profile == ConstantDelay(cfg5.profile.delay_at(2.5))
    steps = apply_settings(cfg, {"steps": "0:0.1,5:0.5", "reorder": "yes"})
    assert steps.profile == StepsDelay(((0.0, 0.1), (5.0, 0.5))) and steps.reorder


def test_aliases_and_merge_onto_the_same_kind():
    base = config_from_settings({"loss": "gilbert-elliott", "ge_p_good_to_bad": 0.1,
                                 "ge_p_bad_to_good": 0.3})  # fmt: skip
    assert base.loss == GilbertElliottLoss(0.1, 0.3)
    assert apply_settings(base, {"ge_loss_in_good": 0.05}).loss == GilbertElliottLoss(
        0.1, 0.3, loss_in_good=0.05
    )
    assert apply_settings(base, {"loss": " GE "}).loss == base.loss  # selector alone: kept
    trace = config_from_settings({"trace_t_s": "0,1", "trace_delay_s": "0.1,0.2"}, at_s=4.0)
    moved = apply_settings(trace, {"trace_start_s": 9.0})
    assert moved.profile == TraceDelay([0.0, 1.0], [0.1, 0.2], start_s=9.0)
    ramp = config_from_settings({"ramp_to_s": 0.5, "ramp_end_s": 3})
    assert apply_settings(ramp, {"profile": "ramp"}) == ramp  # profile=ramp alone: kept


def test_runtime_ramp_starts_at_change_from_delay_in_force():
    m = LinkModel(LinkConfig(profile=ConstantDelay(0.2)), seed=0)
    m.submit(None, 9.0, 0)
    new = apply_settings(m.config, parse_assignments("ramp_to_s=0.7 ramp_duration_s=3"), 10.0)
    assert new.profile == RampDelay(start_s=10.0, end_s=13.0, from_s=0.2, to_s=0.7)
    rec = m.change(new, at_s=10.0)
    assert settings_of(rec.new)["profile"] == "ramp"
    got = {t: m.submit(None, t, 1)[0].base_delay_s for t in (10.0, 11.5, 13.0, 20.0)}
    assert got == pytest.approx({10.0: 0.2, 11.5: 0.45, 13.0: 0.7, 20.0: 0.7})


def test_runtime_ramp_from_a_time_varying_delay_is_continuous():
    sin = SinusoidDelay(0.5, 0.2, 4.0)
    cfg = apply_settings(LinkConfig(profile=sin), {"ramp_to_s": 0.1, "ramp_duration_s": 2}, 1.0)
    assert cfg.profile.delay_at(1.0) == pytest.approx(sin.delay_at(1.0))
    assert cfg.profile.delay_at(3.0) == pytest.approx(0.1)


# -- parse_assignments -------------------------------------------------------------------------


def test_parse_assignments_splits_words_holding_several():
    assert parse_assignments("delay_s=0.7  jitter=normal") == {
        "delay_s": "0.7",
        "jitter": "normal",
    }
    assert parse_assignments(["delay_s=0.7 jitter=normal", "jitter_std_s= 0.01"]) == {
        "delay_s": "0.7",
        "jitter": "normal",
        "jitter_std_s": "0.01",
    }
    # A value may hold spaces when no ``key=`` follows them (a path, a spaced list).
    assert parse_assignments(["trace_file=/my traces/a.csv"]) == {"trace_file": "/my traces/a.csv"}
    assert parse_assignments([]) == {} and parse_assignments("  ") == {}


@pytest.mark.parametrize(
    ("words", "key"),
    [
        (["delay_s"], "delay_s"),
        (["=1"], "=1"),
        (["a=1", "a=2"], "a"),
        (["a=1 b=2", "b=3"], "b"),  # given twice across words
        ("a=1 a=2", "a"),  # and within one
    ],
)
def test_parse_assignments_errors(words, key):
    with pytest.raises(ConfigError) as e:
        parse_assignments(words)
    assert e.value.field == key
    assert "\n" not in str(e.value)


# -- errors name their key ---------------------------------------------------------------------


@pytest.mark.parametrize(
    ("settings", "key"),
    [
        ({"delay_s": "-0.5"}, "delay_s"),
        ({"delay_s": "nan"}, "delay_s"),
        ({"delay_s": "fast"}, "delay_s"),
        ({"delay_s": None}, "delay_s"),
        ({"delay": "0.5"}, "delay"),  # unknown key
        ({"trace_file": "x.csv"}, "trace_file"),
        ({"jitter": "gamma"}, "jitter"),
        ({"jitter": ["normal"]}, "jitter"),
        ({"jitter": "normal"}, "jitter_std_s"),  # required parameter missing
        ({"jitter": "normal", "jitter_half_width_s": 0.1}, "jitter_half_width_s"),
        ({"jitter_std_s": 0.1, "jitter_half_width_s": 0.1}, "jitter_half_width_s"),
        ({"jitter_std_s": -0.1}, "jitter_std_s"),
        ({"jitter_median_s": 0.0, "jitter_sigma": 0.1}, "jitter_median_s"),
        ({"jitter_scale_s": 0.1, "jitter_shape": 0}, "jitter_shape"),
        ({"loss": "burst"}, "loss"),
        ({"loss_p": "1.01"}, "loss_p"),
        ({"loss_p": "-0.1"}, "loss_p"),
        ({"loss": "ge", "ge_p_bad_to_good": 0.5}, "ge_p_good_to_bad"),
        ({"ge_p_good_to_bad": 0.1, "ge_p_bad_to_good": 1.2}, "ge_p_bad_to_good"),
        ({"ge_p_good_to_bad": 0.1, "ge_p_bad_to_good": 0.2, "ge_loss_in_bad": 2}, "ge_loss_in_bad"),
        ({"dup_p": "2"}, "dup_p"),
        ({"reorder": "maybe"}, "reorder"),
        ({"profile": "square"}, "profile"),
        ({"profile": "constant", "sin_mean_s": 0.5}, "sin_mean_s"),
        ({"delay_s": 0.5, "ramp_to_s": 0.7}, "ramp_to_s"),  # two profiles at once
        ({"ramp_duration_s": 3}, "ramp_to_s"),
        ({"ramp_to_s": 0.7}, "ramp_duration_s"),
        ({"ramp_to_s": 0.7, "ramp_duration_s": 0}, "ramp_duration_s"),
        ({"ramp_to_s": -0.7, "ramp_duration_s": 1}, "ramp_to_s"),
        ({"ramp_to_s": 0.7, "ramp_duration_s": 1, "ramp_end_s": 3}, "ramp_duration_s"),
        ({"ramp_to_s": 0.7, "ramp_start_s": 5, "ramp_end_s": 4}, "ramp_end_s"),
        ({"ramp_to_s": 0.7, "ramp_end_s": 4, "ramp_from_s": "x"}, "ramp_from_s"),
        ({"sin_mean_s": 0.1, "sin_amplitude_s": 0.2, "sin_period_s": 1}, "sin_amplitude_s"),
        ({"sin_mean_s": 0.1}, "sin_amplitude_s"),
        ({"sin_mean_s": 0.5, "sin_amplitude_s": 0.2, "sin_period_s": 0}, "sin_period_s"),
        (
            {"sin_mean_s": 1, "sin_amplitude_s": 0, "sin_period_s": 1, "sin_phase_rad": "inf"},
            "sin_phase_rad",
        ),  # fmt: skip
        ({"steps": "0:0.1,0:0.2"}, "steps"),
        ({"steps": "0-0.1"}, "steps"),
        ({"profile": "steps"}, "steps"),
        ({"trace_t_s": "0,1,1", "trace_delay_s": "0.1,0.2,0.3"}, "trace_t_s"),
        ({"trace_t_s": "0,1"}, "trace_delay_s"),
        ({"trace_t_s": "0,x", "trace_delay_s": "0.1,0.2"}, "trace_t_s"),
        ({"trace_t_s": "0,1", "trace_delay_s": "0.1,-0.2"}, "trace_delay_s"),
        ({"trace_t_s": "0", "trace_delay_s": "0.1", "trace_start_s": "nan"}, "trace_start_s"),
    ],
)
def test_settings_errors_name_the_key(settings, key):
    with pytest.raises(ConfigError) as e:
        config_from_settings(settings)
    assert e.value.field == key
    assert "\n" not in str(e.value)


def test_one_line_errors_say_what_is_wrong():
    with pytest.raises(ConfigError, match="unknown setting") as e:
        config_from_settings({"delay": 0.5})
    assert e.value.field == "delay"
    with pytest.raises(ConfigError, match="mixes jitter settings of 'normal' and 'uniform'"):
        config_from_settings({"jitter_std_s": 0.1, "jitter_half_width_s": 0.1})
    with pytest.raises(ConfigError, match="resolve_trace_file"):
        config_from_settings({"trace_file": "x.csv"})
    with pytest.raises(ConfigError, match="given twice"):
        parse_assignments("delay_s=1 delay_s=2")
    with pytest.raises(ConfigError) as e:
        apply_settings(LinkConfig(), {"delay_s": 0.1}, at_s=math.nan)
    assert e.value.field == "at_s"


def test_failed_settings_leave_the_model_alone():
    m = LinkModel(LinkConfig(profile=ConstantDelay(0.2)), seed=0)
    with pytest.raises(ConfigError) as e:
        m.change(apply_settings(m.config, {"delay_s": 0.5, "loss_p": 3}, 0.0), at_s=0.0)
    assert e.value.field == "loss_p"
    assert m.config == LinkConfig(profile=ConstantDelay(0.2)) and m.pending_changes == ()


# -- trace files -------------------------------------------------------------------------------


def test_trace_csv_loader(tmp_path):
    path = tmp_path / "trace.csv"
    path.write_text("# recorded\nt_s,delay_s,note\n0,0.1,a\n2,0.5,b\n\n4,0.3,c\n")
    p = load_trace_csv(path)
    assert p.delay_at(1.0) == pytest.approx(0.3)
    assert p.delay_at(9.0) == pytest.approx(0.3)
    assert load_trace_csv(path, start_s=2.0).delay_at(3.0) == pytest.approx(0.3)
    changes = resolve_trace_file({"trace_file": str(path), "dup_p": "0.1"})
    assert changes == {
        "dup_p": "0.1",
        "trace_t_s": [0.0, 2.0, 4.0],
        "trace_delay_s": [0.1, 0.5, 0.3],
    }
    cfg = config_from_settings(changes, at_s=5.0)
    assert cfg.profile.delay_at(6.0) == pytest.approx(0.3)  # new trace starts at the change
    assert resolve_trace_file({"dup_p": 0.1}) == {"dup_p": 0.1}


def test_trace_csv_errors(tmp_path):
    bad_times = tmp_path / "bad.csv"
    bad_times.write_text("t_s,delay_s\n0,0.1\n1,0.2\n1,0.3\n")
    with pytest.raises(ConfigError) as e:
        load_trace_csv(bad_times)
    assert e.value.field == "t_s"
    no_col = tmp_path / "nocol.csv"
    no_col.write_text("time,delay_s\n0,0.1\n")
    with pytest.raises(ConfigError) as e:
        load_trace_csv(no_col)
    assert e.value.field == "trace_file"
    text = tmp_path / "text.csv"
    text.write_text("t_s,delay_s\n0,fast\n")
    with pytest.raises(ConfigError) as e:
        load_trace_csv(text)
    assert e.value.field == "trace_file"
    with pytest.raises(ConfigError) as e:
        load_trace_csv(tmp_path / "missing.csv")
    assert e.value.field == "trace_file"
