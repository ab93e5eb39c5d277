"""Text or typed values of the KEY=VALUE settings form turned into numbers, lists and bools.

Each parser takes the settings key, so its ``ConfigError`` names the key. Range checks are the
value types' job (:mod:`teleop.link.profiles` and friends); these only convert.
"""

from __future__ import annotations

from collections.abc import Iterable
from numbers import Real

from teleop.errors import ConfigError


def number(key: str, value: object) -> float:
    """A number from a typed value or a string; range checks are the value types' job."""
    if isinstance(value, str):
        try:
            return float(value)
        except ValueError:
            raise ConfigError(key, value, "must be a number") from None
    if isinstance(value, bool) or not isinstance(value, Real):
        raise ConfigError(key, value, "must be a number")
    return float(value)


def numbers(key: str, value: object) -> list[float]:
    """A list of numbers from ``"0,1.5,3"`` (or ``;``-separated) or a sequence."""
    if isinstance(value, str):
        value = [w for w in value.replace(";", ",").split(",") if w.strip()]
    if not isinstance(value, Iterable):
        raise ConfigError(key, value, "must be a list of numbers")
    return [number(key, v) for v in value]


def steps(key: str, value: object) -> list[tuple[float, float]]:
    """``"t:d,t:d"`` or ``[[t, d], ...]`` as (t_s, delay_s) pairs."""
    if isinstance(value, str):
        pairs: list[object] = [w.split(":") for w in value.split(",") if w.strip()]
    elif isinstance(value, Iterable):
        pairs = list(value)
    else:
        raise ConfigError(key, value, "must be t_s:delay_s,t_s:delay_s,...")
    out = []
    for pair in pairs:
        if isinstance(pair, str) or not isinstance(pair, Iterable):
            raise ConfigError(key, value, "must be t_s:delay_s,t_s:delay_s,...")
        items = list(pair)
        if len(items) != 2:
            raise ConfigError(key, value, "must be t_s:delay_s,t_s:delay_s,...")
        out.append((number(key, items[0]), number(key, items[1])))
    return out


def boolean(key: str, value: object) -> bool:
    """A bool from a bool or true/false, yes/no, on/off, 1/0 (any case)."""
    if isinstance(value, bool):
        return value
    text = str(value).strip().lower()
    if text in ("true", "1", "yes", "on"):
        return True
    if text in ("false", "0", "no", "off"):
        return False
    raise ConfigError(key, value, "must be true or false")
