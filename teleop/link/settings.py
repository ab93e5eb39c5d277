"""The key=value settings form of a :class:`LinkConfig`, for the CLI and for JSON-ish dicts.

``teleop link set delay_s=0.7 jitter=normal jitter_std_s=0.01`` and
``{"delay_s": 0.7, "jitter": "normal", "jitter_std_s": 0.01}`` name the same change. Values may
be strings (parsed here) or already typed. A change is merged onto the settings in force: keys
not named keep their values. Every error is a ``ConfigError`` whose ``field`` is the offending
key.

Keys:
    profile             constant | steps | ramp | sinusoid | trace (optional: implied by the
                        keys below; ``profile=constant`` alone freezes the delay in force then)
    delay_s             constant delay [s]
    steps               piecewise-constant delay, ``t_s:delay_s,t_s:delay_s,...`` or a list of
                        pairs; absolute link times [s]
    ramp_to_s           ramp target delay [s] (required for a new ramp)
    ramp_duration_s     ramp length [s] (or ramp_end_s, not both)
    ramp_end_s          ramp end time [s]
    ramp_start_s        ramp start time [s]; default: the change instant
    ramp_from_s         ramp start delay [s]; default: the delay in force at ramp_start_s
    sin_mean_s, sin_amplitude_s, sin_period_s, sin_phase_rad (default 0)
                        sinusoidal delay in absolute link time
    trace_t_s, trace_delay_s
                        a recorded trace: comma-separated numbers or lists (the process edge
                        turns ``trace_file=PATH`` into these, see :mod:`teleop.link.trace_file`)
    trace_start_s       link time [s] at which the trace's t = 0 plays; default: the change
                        instant for a new trace
    jitter              none | uniform | normal | lognormal | pareto (optional: implied by
                        its parameter keys)
    jitter_half_width_s uniform half-width w [s]
    jitter_std_s        normal standard deviation [s]
    jitter_median_s, jitter_sigma
                        lognormal median [s] and log-standard deviation
    jitter_scale_s, jitter_shape
                        pareto (Lomax) scale [s] and tail index
    loss                none | bernoulli | gilbert_elliott (alias ge) (optional: implied)
    loss_p              Bernoulli loss probability
    ge_p_good_to_bad, ge_p_bad_to_good (required for a new chain),
    ge_loss_in_good (default 0), ge_loss_in_bad (default 1)
                        Gilbert–Elliott parameters
    dup_p               duplication probability
    reorder             true | false
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Mapping

from teleop.errors import ConfigError
from teleop.link import _parse
from teleop.link._checks import finite
from teleop.link.config import LinkConfig
from teleop.link.jitter import (
    LognormalJitter,
    NoJitter,
    NormalJitter,
    ParetoJitter,
    UniformJitter,
)
from teleop.link.loss import BernoulliLoss, GilbertElliottLoss, NoLoss
from teleop.link.profiles import (
    ConstantDelay,
    DelayProfile,
    RampDelay,
    SinusoidDelay,
    StepsDelay,
    TraceDelay,
)

# Settings key -> dataclass field, per kind.
_PROFILE_FIELDS: dict[str, dict[str, str]] = {
    "constant": {"delay_s": "delay_s"},
    "steps": {"steps": "steps"},
    "ramp": {
        "ramp_start_s": "start_s",
        "ramp_end_s": "end_s",
        "ramp_duration_s": "",  # not a field: end_s = start_s + duration
        "ramp_from_s": "from_s",
        "ramp_to_s": "to_s",
    },
    "sinusoid": {
        "sin_mean_s": "mean_s",
        "sin_amplitude_s": "amplitude_s",
        "sin_period_s": "period_s",
        "sin_phase_rad": "phase_rad",
    },
    "trace": {"trace_t_s": "t_s", "trace_delay_s": "delay_s", "trace_start_s": "start_s"},
}
_JITTER_FIELDS: dict[str, dict[str, str]] = {
    "none": {},
    "uniform": {"jitter_half_width_s": "half_width_s"},
    "normal": {"jitter_std_s": "std_s"},
    "lognormal": {"jitter_median_s": "median_s", "jitter_sigma": "sigma"},
    "pareto": {"jitter_scale_s": "scale_s", "jitter_shape": "shape"},
}
_LOSS_FIELDS: dict[str, dict[str, str]] = {
    "none": {},
    "bernoulli": {"loss_p": "p"},
    "gilbert_elliott": {
        "ge_p_good_to_bad": "p_good_to_bad",
        "ge_p_bad_to_good": "p_bad_to_good",
        "ge_loss_in_good": "loss_in_good",
        "ge_loss_in_bad": "loss_in_bad",
    },
}
_JITTER_CLASSES = {
    "none": NoJitter,
    "uniform": UniformJitter,
    "normal": NormalJitter,
    "lognormal": LognormalJitter,
    "pareto": ParetoJitter,
}
_LOSS_CLASSES = {"none": NoLoss, "bernoulli": BernoulliLoss, "gilbert_elliott": GilbertElliottLoss}
_ALIASES = {"ge": "gilbert_elliott", "gilbert-elliott": "gilbert_elliott"}
_ARRAY_KEYS = ("steps", "trace_t_s", "trace_delay_s")


def _keys(table: Mapping[str, Mapping[str, str]]) -> tuple[str, ...]:
    return tuple(k for fields in table.values() for k in fields)


KNOWN_KEYS: frozenset[str] = frozenset(
    ("profile", "jitter", "loss", "dup_p", "reorder")
    + _keys(_PROFILE_FIELDS)
    + _keys(_JITTER_FIELDS)
    + _keys(_LOSS_FIELDS)
)
"""Every key the settings form accepts."""


def parse_assignments(items: str | Iterable[str]) -> dict[str, str]:
    """Split ``key=value`` words (as typed after ``teleop link set``) into a dict.

    Args:
        items: Words such as ``["delay_s=0.7", "jitter=normal"]``, or one string of
            whitespace-separated words.

    Returns:
        key -> value string, in the order given.

    Raises:
        ConfigError: a word has no ``=`` or an empty key, or a key is given twice.
    """
    words = items.split() if isinstance(items, str) else list(items)
    out: dict[str, str] = {}
    for word in words:
        key, sep, value = str(word).partition("=")
        key = key.strip()
        if not sep or not key:
            raise ConfigError(key or str(word), word, "must be written key=value")
        if key in out:
            raise ConfigError(key, value, "is given twice")
        out[key] = value.strip()
    return out


def apply_settings(
    base: LinkConfig, changes: Mapping[str, object], at_s: float = 0.0
) -> LinkConfig:
    """Merge key=value changes onto a configuration.

    Args:
        base: The configuration in force at ``at_s``.
        changes: Settings to change (see the module docstring for the keys).
        at_s: The change instant in [s]; relative ramps and new traces start here, and
            ``ramp_from_s`` defaults to ``base.profile.delay_at(ramp_start_s)``.

    Returns:
        The new configuration.

    Raises:
        ConfigError: an unknown key, a malformed or out-of-range value, a missing required
            key, or keys of two different profiles/distributions; ``field`` names the key.
    """
    at_s = finite("at_s", at_s)
    for key, value in changes.items():
        if key == "trace_file":
            raise ConfigError(
                key, value, "files are read at the process edge (teleop.link.trace_file)"
            )
        if key not in KNOWN_KEYS:
            raise ConfigError(str(key), value, f"unknown setting; known: {sorted(KNOWN_KEYS)}")
    profile = _profile(base.profile, changes, at_s)
    jitter = _simple("jitter", _JITTER_FIELDS, _JITTER_CLASSES, base.jitter, changes, {})
    loss = _simple(
        "loss",
        _LOSS_FIELDS,
        _LOSS_CLASSES,
        base.loss,
        changes,
        {"ge_loss_in_good": 0.0, "ge_loss_in_bad": 1.0},
    )
    dup_p = _parse.number("dup_p", changes["dup_p"]) if "dup_p" in changes else base.dup_p
    reorder = (
        _parse.boolean("reorder", changes["reorder"]) if "reorder" in changes else base.reorder
    )
    return LinkConfig(profile=profile, jitter=jitter, loss=loss, dup_p=dup_p, reorder=reorder)


def config_from_settings(settings: Mapping[str, object], at_s: float = 0.0) -> LinkConfig:
    """A configuration from settings alone, merged onto the defaults (no delay, no impairment).

    Raises:
        ConfigError: as :func:`apply_settings`.
    """
    return apply_settings(LinkConfig(), settings, at_s)


def settings_of(config: LinkConfig) -> dict[str, object]:
    """The configuration as plain key -> value (floats, strings, bools, lists).

    The result round-trips: ``config_from_settings(settings_of(c)) == c``. Ramps are given by
    absolute ``ramp_start_s``/``ramp_end_s``.
    """
    p = config.profile
    out: dict[str, object] = {"profile": p.kind}
    if isinstance(p, StepsDelay):
        out["steps"] = [list(s) for s in p.steps]
    elif isinstance(p, TraceDelay):
        out.update(trace_t_s=p.t_s.tolist(), trace_delay_s=p.delay_s.tolist())
        out["trace_start_s"] = p.start_s
    else:
        fields = _PROFILE_FIELDS[p.kind]
        out.update({k: getattr(p, f) for k, f in fields.items() if f})
    for selector, table, obj in (
        ("jitter", _JITTER_FIELDS, config.jitter),
        ("loss", _LOSS_FIELDS, config.loss),
    ):
        out[selector] = obj.kind
        out.update({k: getattr(obj, f) for k, f in table[obj.kind].items()})
    out["dup_p"] = config.dup_p
    out["reorder"] = config.reorder
    return out


def _kind_of(
    selector: str, table: Mapping[str, Mapping[str, str]], changes: Mapping[str, object]
) -> str | None:
    """The kind a change selects (explicitly or through its parameter keys), or None."""
    given = [k for k in changes if any(k in fields for fields in table.values())]
    if selector in changes:
        raw = changes[selector]
        name = raw.strip().lower() if isinstance(raw, str) else ""
        name = _ALIASES.get(name, name)
        if name not in table:
            raise ConfigError(selector, raw, f"must be one of {sorted(table)}")
        for k in given:
            if k not in table[name]:
                raise ConfigError(k, changes[k], f"does not apply to {selector}={name}")
        return name
    kinds = [next(kind for kind, fields in table.items() if k in fields) for k in given]
    for k, kind in zip(given, kinds, strict=True):
        if kind != kinds[0]:
            raise ConfigError(
                k, changes[k], f"mixes {selector} settings of {kinds[0]!r} and {kind!r}"
            )
    return kinds[0] if kinds else None


def _simple(
    selector: str,
    table: Mapping[str, Mapping[str, str]],
    classes: Mapping[str, type],
    base: object,
    changes: Mapping[str, object],
    defaults: Mapping[str, float],
) -> object:
    """A jitter or loss model: parameters merged onto ``base`` if the kind is unchanged."""
    kind = _kind_of(selector, table, changes)
    if kind is None:
        return base
    fields = table[kind]
    if kind == getattr(base, "kind", None):
        values: dict[str, object] = {k: getattr(base, f) for k, f in fields.items()}
    else:
        values = {k: v for k, v in defaults.items() if k in fields}
    values.update({k: _parse.number(k, changes[k]) for k in fields if k in changes})
    return _construct(classes[kind], fields, values, f"{selector}={kind}")


def _profile(base: DelayProfile, changes: Mapping[str, object], at_s: float) -> DelayProfile:
    kind = _kind_of("profile", _PROFILE_FIELDS, changes)
    if kind is None:
        return base
    fields = _PROFILE_FIELDS[kind]
    given = {k: changes[k] for k in fields if k in changes}
    if not given and base.kind == kind:
        return base  # e.g. profile=ramp alone: keep the ramp in force
    if kind == "constant":
        if "delay_s" not in given:
            return ConstantDelay(base.delay_at(at_s))  # freeze the delay in force now
        return _construct(
            ConstantDelay, fields, {"delay_s": _parse.number("delay_s", given["delay_s"])}
        )
    if kind == "steps":
        values = {"steps": _parse.steps("steps", given["steps"])} if "steps" in given else {}
        return _construct(StepsDelay, fields, values, "profile=steps")
    if kind == "ramp":
        return _ramp(base, {k: _parse.number(k, v) for k, v in given.items()}, at_s)
    if kind == "sinusoid":
        if isinstance(base, SinusoidDelay):
            values = {k: getattr(base, f) for k, f in fields.items()}
        else:
            values = {"sin_phase_rad": 0.0}
        values.update({k: _parse.number(k, v) for k, v in given.items()})
        return _construct(SinusoidDelay, fields, values, "profile=sinusoid")
    # trace
    if isinstance(base, TraceDelay):
        values = {k: getattr(base, f) for k, f in fields.items()}
    else:
        values = {"trace_start_s": at_s}
    for k, v in given.items():
        values[k] = _parse.number(k, v) if k == "trace_start_s" else _parse.numbers(k, v)
    return _construct(TraceDelay, fields, values, "profile=trace")


def _ramp(base: DelayProfile, given: Mapping[str, float], at_s: float) -> RampDelay:
    """A new ramp; start defaults to the change instant, from to the delay in force then."""
    if "ramp_to_s" not in given:
        raise ConfigError("ramp_to_s", None, "is required for a new ramp")
    start_s = given.get("ramp_start_s", at_s)
    if "ramp_end_s" in given and "ramp_duration_s" in given:
        raise ConfigError("ramp_duration_s", given["ramp_duration_s"], "give ramp_end_s or this")
    if "ramp_end_s" in given:
        end_key, end_s = "ramp_end_s", given["ramp_end_s"]
    elif "ramp_duration_s" in given:
        duration_s = given["ramp_duration_s"]
        if not duration_s > 0.0:
            raise ConfigError("ramp_duration_s", duration_s, "must be > 0")
        end_key, end_s = "ramp_duration_s", start_s + duration_s
    else:
        raise ConfigError("ramp_duration_s", None, "is required for a new ramp (or ramp_end_s)")
    from_s = given.get("ramp_from_s", base.delay_at(start_s))
    fields = {
        "ramp_start_s": "start_s",
        end_key: "end_s",
        "ramp_from_s": "from_s",
        "ramp_to_s": "to_s",
    }
    values = {"ramp_start_s": start_s, end_key: end_s, "ramp_from_s": from_s}
    values["ramp_to_s"] = given["ramp_to_s"]
    return _construct(RampDelay, fields, values, "profile=ramp")


def _construct(
    cls: type, fields: Mapping[str, str], values: Mapping[str, object], context: str = ""
) -> object:
    """``cls(**fields)``, with missing keys and the class's errors reported by settings key."""
    for key, field_name in fields.items():
        if field_name and key not in values and _has_no_default(cls, field_name):
            raise ConfigError(key, None, f"is required for {context}")
    kwargs = {fields[k]: v for k, v in values.items() if fields.get(k)}
    try:
        return cls(**kwargs)
    except ConfigError as e:
        key = next((k for k, f in fields.items() if f == e.field), e.field)
        raise ConfigError(key, e.value, e.requirement) from None


def _has_no_default(cls: type, field_name: str) -> bool:
    f = next(f for f in dataclasses.fields(cls) if f.name == field_name)
    return f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
