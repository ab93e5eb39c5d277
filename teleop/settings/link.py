"""The KEY=VALUE text form of a :class:`~teleop.link.LinkConfig`, parsed at the edges.

``teleop link set delay_s=0.7 jitter=normal jitter_std_s=0.01`` and
``{"delay_s": 0.7, "jitter": "normal", "jitter_std_s": 0.01}`` name the same change. Values may
be strings (parsed here) or already typed. A change is merged onto the configuration in force:
keys not named keep their values. Every error is a ``ConfigError`` whose ``field`` is the
offending key.

The keys of a kind's parameters are derived from the registry :data:`teleop.link.KINDS`: the
class's ``KEY_PREFIX`` + the dataclass field's name (``RampDelay.start_s`` -> ``ramp_start_s``);
``ramp_duration_s`` is the one key that is no field.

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
                        turns ``trace_file=PATH`` into these with :func:`resolve_trace_file`)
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
import re
from collections.abc import Iterable, Mapping

import numpy as np

from teleop.errors import ConfigError
from teleop.link.config import KINDS, LinkConfig
from teleop.link.profiles import DelayProfile, RampDelay
from teleop.link.validate import finite
from teleop.settings import values
from teleop.settings.trace_file import load_trace_csv, resolve_trace_file

__all__ = [
    "KNOWN_KEYS",
    "apply_settings",
    "config_from_settings",
    "load_trace_csv",
    "parse_assignments",
    "resolve_trace_file",
    "settings_of",
    "wire_settings",
]


def _field_keys(cls: type) -> dict[str, str]:
    """Settings key -> dataclass field name of one kind."""
    return {cls.KEY_PREFIX + f.name: f.name for f in dataclasses.fields(cls)}


# family -> kind -> settings key -> dataclass field name ("" for a key that is no field).
_KEYS: dict[str, dict[str, dict[str, str]]] = {
    family: {kind: _field_keys(cls) for kind, cls in classes.items()}
    for family, classes in KINDS.items()
}
_KEYS["profile"]["ramp"]["ramp_duration_s"] = ""  # end_s = start_s + duration
# Whitespace followed by ``key=``: where one word's assignments are split.
_ASSIGNMENT_START = re.compile(r"\s+(?=[^\s=]+=)")
_ALIASES = {"ge": "gilbert_elliott", "gilbert-elliott": "gilbert_elliott"}
# The keys whose values are lists; every other parameter is one number.
_LIST_PARSERS = {
    "steps": values.steps,
    "trace_t_s": values.numbers,
    "trace_delay_s": values.numbers,
}

KNOWN_KEYS: frozenset[str] = frozenset(
    (*KINDS, "dup_p", "reorder")
    + tuple(key for kinds in _KEYS.values() for keys in kinds.values() for key in keys)
)
"""Every key the settings form accepts."""


def parse_assignments(items: str | Iterable[str]) -> dict[str, str]:
    """Split ``key=value`` words (as typed after ``teleop link set``) into a dict.

    A word may hold several assignments separated by whitespace (``"delay_s=0.7 jitter=normal"``):
    it is split before each whitespace-preceded ``key=``, so a value may itself hold spaces
    (``trace_file=/my traces/a.csv``).

    Args:
        items: Words such as ``["delay_s=0.7", "jitter=normal"]``, or one string.

    Returns:
        key -> value string (stripped), in the order given.

    Raises:
        ConfigError: a word has no ``=`` or an empty key, or a key is given twice.
    """
    words = [items] if isinstance(items, str) else [str(item) for item in items]
    out: dict[str, str] = {}
    for word in (w for item in words for w in _ASSIGNMENT_START.split(item.strip()) if w):
        key, sep, value = word.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ConfigError(key or word, word, "must be written key=value")
        if key in out:
            raise ConfigError(key, value.strip(), "is given twice")
        out[key] = value.strip()
    return out


def apply_settings(
    base: LinkConfig, changes: Mapping[str, object], at_s: float = 0.0
) -> LinkConfig:
    """Merge KEY=VALUE changes onto a configuration.

    Args:
        base: The configuration in force at ``at_s``.
        changes: Settings to change (see the module docstring for the keys).
        at_s: The change instant in [s]; relative ramps and new traces start here, and
            ``ramp_from_s`` defaults to ``base.profile.delay_at(ramp_start_s)``.

    Returns:
        The new configuration.

    Raises:
        ConfigError: an unknown key, a ``trace_file`` key (files are read at the edge, by
            :func:`resolve_trace_file`), a malformed or out-of-range value, a missing required
            key, or keys of two different kinds of one family; ``field`` names the key.
    """
    at_s = finite("at_s", at_s)
    for key, value in changes.items():
        if key == "trace_file":
            raise ConfigError(
                key, value, "files are read at the edge by teleop.settings.link.resolve_trace_file"
            )
        if key not in KNOWN_KEYS:
            raise ConfigError(str(key), value, f"unknown setting; known: {sorted(KNOWN_KEYS)}")
    profile = _profile(base.profile, changes, at_s)
    jitter = _merged("jitter", base.jitter, changes, {})
    loss = _merged("loss", base.loss, changes, {})
    dup_p = values.number("dup_p", changes["dup_p"]) if "dup_p" in changes else base.dup_p
    reorder = (
        values.boolean("reorder", changes["reorder"]) if "reorder" in changes else base.reorder
    )
    return LinkConfig(profile=profile, jitter=jitter, loss=loss, dup_p=dup_p, reorder=reorder)


def config_from_settings(settings: Mapping[str, object], at_s: float = 0.0) -> LinkConfig:
    """A configuration from settings alone, merged onto the defaults (no delay, no impairment).

    Raises:
        ConfigError: as :func:`apply_settings`.
    """
    return apply_settings(LinkConfig(), settings, at_s)


def settings_of(config: LinkConfig) -> dict[str, object]:
    """The configuration as plain key -> value (floats, strings, bools, lists), JSON-able.

    The result round-trips: ``config_from_settings(settings_of(c)) == c``. Ramps are given by
    absolute ``ramp_start_s``/``ramp_end_s``.
    """
    out: dict[str, object] = {}
    for family in KINDS:
        obj = getattr(config, family)
        out[family] = obj.kind
        keys = _KEYS[family][obj.kind]
        out.update({key: _plain(getattr(obj, name)) for key, name in keys.items() if name})
    out["dup_p"] = config.dup_p
    out["reorder"] = config.reorder
    return out


def wire_settings(settings: Mapping[str, object]) -> dict[str, object]:
    """Settings in the form LinkControl carries: steps as ``"t:d,t:d"`` (no nested arrays)."""
    out = dict(settings)
    if isinstance(out.get("steps"), list | tuple):
        out["steps"] = ",".join(f"{t!r}:{d!r}" for t, d in out["steps"])
    return out


def _plain(value: object) -> object:
    """Arrays and tuples (of tuples) as lists; scalars unchanged."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, tuple):
        return [_plain(v) for v in value]
    return value


def _kind_of(family: str, changes: Mapping[str, object]) -> str | None:
    """The kind a change selects (explicitly or through its parameter keys), or None."""
    table = _KEYS[family]
    given = [k for k in changes if any(k in keys for keys in table.values())]
    if family in changes:
        raw = changes[family]
        name = raw.strip().lower() if isinstance(raw, str) else ""
        name = _ALIASES.get(name, name)
        if name not in table:
            raise ConfigError(family, raw, f"must be one of {sorted(table)}")
        for k in given:
            if k not in table[name]:
                raise ConfigError(k, changes[k], f"does not apply to {family}={name}")
        return name
    kinds = [next(kind for kind, keys in table.items() if k in keys) for k in given]
    for k, kind in zip(given, kinds, strict=True):
        if kind != kinds[0]:
            raise ConfigError(
                k, changes[k], f"mixes {family} settings of {kinds[0]!r} and {kind!r}"
            )
    return kinds[0] if kinds else None


def _merged(
    family: str, base: object, changes: Mapping[str, object], new_kind: Mapping[str, object]
) -> object:
    """The kind the change selects, its parameters merged onto ``base`` if of that kind.

    Args:
        family: "profile", "jitter" or "loss".
        base: The value in force.
        changes: The settings to change.
        new_kind: Values of the keys not given when the kind differs from ``base``'s (the
            dataclass defaults fill the others).
    """
    kind = _kind_of(family, changes)
    if kind is None:
        return base
    keys = _KEYS[family][kind]
    if kind == getattr(base, "kind", None):
        merged: dict[str, object] = {k: getattr(base, name) for k, name in keys.items() if name}
    else:
        merged = dict(new_kind)
    for k in keys:
        if k in changes:
            merged[k] = _LIST_PARSERS.get(k, values.number)(k, changes[k])
    return _construct(KINDS[family][kind], keys, merged, f"{family}={kind}")


def _profile(base: DelayProfile, changes: Mapping[str, object], at_s: float) -> DelayProfile:
    kind = _kind_of("profile", changes)
    if kind == "ramp":
        given = {k: values.number(k, changes[k]) for k in _KEYS["profile"]["ramp"] if k in changes}
        if given or base.kind != "ramp":  # profile=ramp alone keeps the ramp in force
            return _ramp(base, given, at_s)
    new_kind = {
        "constant": {"delay_s": base.delay_at(at_s)},  # profile=constant alone: freeze it
        "trace": {"trace_start_s": at_s},  # a new trace plays from the change instant
    }
    return _merged("profile", base, changes, new_kind.get(kind or "", {}))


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
    keys = {
        "ramp_start_s": "start_s",
        end_key: "end_s",
        "ramp_from_s": "from_s",
        "ramp_to_s": "to_s",
    }
    merged = {"ramp_start_s": start_s, end_key: end_s, "ramp_from_s": from_s}
    merged["ramp_to_s"] = given["ramp_to_s"]
    return _construct(RampDelay, keys, merged, "profile=ramp")


def _construct(
    cls: type, keys: Mapping[str, str], given: Mapping[str, object], context: str
) -> object:
    """``cls(**fields)``, with missing keys and the class's errors reported by settings key."""
    for key, name in keys.items():
        if name and key not in given and _has_no_default(cls, name):
            raise ConfigError(key, None, f"is required for {context}")
    try:
        return cls(**{keys[k]: v for k, v in given.items() if keys.get(k)})
    except ConfigError as e:
        key = next((k for k, name in keys.items() if name == e.field), e.field)
        raise ConfigError(key, e.value, e.requirement) from None


def _has_no_default(cls: type, name: str) -> bool:
    f = next(f for f in dataclasses.fields(cls) if f.name == name)
    return f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
