"""Field checks shared by the wire messages: each returns the normalized value or raises.

Every check takes the field's name and the value and raises :class:`~teleop.errors.DecodeError`
with the message ``"<field>=<value>: <requirement>"``. ``bool`` is rejected wherever a number is
expected (it subclasses ``int`` in Python), and every float check tests ``isfinite`` before
comparing, so a NaN never slips through a range test. The value in a message is
:func:`describe`'s: bounded in length and in work whatever the value (a hostile 250-KB list
costs what its first few items cost), and never recursive.
"""

from __future__ import annotations

import itertools
import math
import re
from collections.abc import Mapping
from types import MappingProxyType

import numpy as np

from teleop.errors import DecodeError

NQ = 7
"""Joint count of every vector field; equals :data:`teleop.robot.arm.NQ` (checked by a test)."""

SEQ_LIMIT = 2**63
"""Sequence numbers and counters are < 2**63, so they fit a signed 64-bit integer."""

MAX_TEXT_LEN = 256
"""Longest free-text field (``hold_reason``), in characters."""

MAX_SETTING_TEXT_LEN = 4096
"""Longest string setting value, in characters (room for a ``t:d,t:d,...`` step list)."""

MAX_SETTINGS = 64
"""Most entries in :attr:`LinkControl.settings`."""

MAX_SETTING_KEY_LEN = 64
"""Longest settings key, in characters."""

MAX_SETTING_LIST_LEN = 8192
"""Longest list-of-floats setting value (room for a recorded delay trace)."""

MAX_SETTING_ITEMS = 2 * MAX_SETTING_LIST_LEN
"""Most list items in all of a message's settings together (a trace's times and delays), so
that a message re-encoded with every item as float64 (9 bytes) stays under the payload cap."""

_IDENTIFIER = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
_REPR_LEN = 80  # error messages quote at most this much of a (possibly huge, hostile) value
_ITEMS = 4  # ... and at most this many items of a list or map
_INT_BITS = 256  # ints wider than this are described by their width (repr is quadratic)


def _atom(value: object) -> str | None:
    """A short text for a scalar (its repr, cut before it is made), or None for a container."""
    if value is None or isinstance(value, bool | float | np.bool_ | np.floating):
        return repr(value)
    if isinstance(value, int | np.integer):
        bits = int(value).bit_length()
        return repr(value) if bits <= _INT_BITS else f"<int of {bits} bits>"
    if isinstance(value, str | bytes | bytearray):
        text = repr(value[:_REPR_LEN])
        return text if len(value) <= _REPR_LEN else f"{text}...<{len(value)} long>"
    if isinstance(value, memoryview):
        return f"<memoryview of {value.nbytes} bytes>"
    if isinstance(value, np.ndarray):
        if value.size <= 2 * NQ and value.dtype.kind in "biufc":
            return "array(" + repr(value.tolist()) + ")"  # numpy's repr costs ~50 µs
        return f"<array of shape {value.shape}, dtype {value.dtype}>"
    if isinstance(value, list | tuple | Mapping):
        return None
    return f"<{type(value).__name__}>"


def describe(value: object) -> str:
    """``value`` for an error message: at most ~80 characters, made without ``repr`` of the
    whole value and without recursion (items of a nested container are ``[...]``/``{...}``)."""
    text = _atom(value)
    if text is None:  # a list, tuple or mapping: its first items, one level deep
        n = len(value)  # type: ignore[arg-type]
        if isinstance(value, Mapping):
            items = [f"{_atom(k) or '...'}: {_atom(v) or '{...}'}" for k, v in
                     itertools.islice(value.items(), _ITEMS)]  # fmt: skip
            opening, closing = "{", "}"
        else:
            items = [_atom(x) or "[...]" for x in itertools.islice(value, _ITEMS)]  # type: ignore[call-overload]
            opening, closing = ("[", "]") if isinstance(value, list) else ("(", ")")
        more = f", ...<{n} items>" if n > _ITEMS else ""
        text = opening + ", ".join(items) + more + closing
    return text if len(text) <= _REPR_LEN else text[: _REPR_LEN - 3] + "..."


def fail(name: str, value: object, requirement: str) -> DecodeError:
    """Build the error for field ``name`` holding ``value``; the caller raises it."""
    return DecodeError(f"{name}={describe(value)}: {requirement}")


_INTEGERS = (int, np.integer)
_REALS = (int, float, np.integer, np.floating)
_BOOLS = (bool, np.bool_)


def _is_integer(value: object) -> bool:
    return isinstance(value, _INTEGERS) and not isinstance(value, _BOOLS)


def _is_real(value: object) -> bool:
    return isinstance(value, _REALS) and not isinstance(value, _BOOLS)


def integer(name: str, value: object, lo: int, hi: int = SEQ_LIMIT) -> int:
    """An integer with lo <= value < hi, returned as a Python ``int``."""
    if type(value) is int and lo <= value < hi:
        return value  # the common case, decoded from msgpack
    if not _is_integer(value):
        raise fail(name, value, "must be an integer")
    result = int(value)  # type: ignore[arg-type]
    if not (lo <= result < hi):
        upper = "2**63" if hi == SEQ_LIMIT else str(hi)
        raise fail(name, value, f"must be an integer in [{lo}, {upper})")
    return result


def seq(name: str, value: object) -> int:
    """A sequence number in [0, 2**63)."""
    return integer(name, value, 0)


def seq_ref(name: str, value: object) -> int:
    """A reference to a sequence number, in [-1, 2**63); -1 means none yet."""
    return integer(name, value, -1)


def real(name: str, value: object, lo: float = -math.inf, hi: float = math.inf) -> float:
    """A finite number with lo <= value <= hi, returned as a Python ``float``."""
    if type(value) is float and math.isfinite(value) and lo <= value <= hi:
        return value  # the common case, decoded from msgpack
    if not _is_real(value):
        raise fail(name, value, "must be a number")
    try:
        result = float(value)  # type: ignore[arg-type]
    except OverflowError:
        raise fail(name, value, "must be a finite number") from None
    if not math.isfinite(result):
        raise fail(name, value, "must be finite")
    if not (lo <= result <= hi):
        raise fail(
            name, value, f"must be >= {lo}" if hi == math.inf else f"must be in [{lo}, {hi}]"
        )
    return result


def nonneg(name: str, value: object) -> float:
    """A finite number >= 0, such as a time [s] or a norm."""
    return real(name, value, lo=0.0)


def choice(name: str, value: object, options: tuple[str, ...]) -> str:
    """One of the strings in ``options``."""
    if not (isinstance(value, str) and value in options):
        raise fail(name, value, f"must be one of {options}")
    return value


def text(name: str, value: object, max_len: int = MAX_TEXT_LEN) -> str:
    """A string of at most ``max_len`` characters."""
    if not isinstance(value, str):
        raise fail(name, value, "must be a string")
    if len(value) > max_len:
        raise fail(name, value, f"must have at most {max_len} characters")
    return value


def vector(name: str, value: object, bound: float = math.inf) -> np.ndarray:
    """A finite vector of shape (7,) with |x| <= bound, as a read-only float64 copy.

    Accepts a real-valued ``np.ndarray`` or a list/tuple of numbers (not bools, not strings).
    """
    if isinstance(value, np.ndarray):
        if value.dtype.kind not in "fiu":
            raise fail(name, value, "must hold real numbers")
    elif isinstance(value, list | tuple):
        if not all(_is_real(x) for x in value):
            raise fail(name, value, "must hold real numbers")
    else:
        raise fail(name, value, "must be an array of shape (7,)")
    try:
        result = np.array(value, dtype=np.float64)  # always a copy: never alias the caller
    except (OverflowError, ValueError):  # an int beyond float range, a ragged list
        raise fail(name, value, "must be an array of shape (7,)") from None
    if result.shape != (NQ,):
        raise fail(name, value, f"must have shape ({NQ},), not {result.shape}")
    values = result.tolist()  # 7 Python floats: ~5x faster to check than numpy ufuncs
    if not all(map(math.isfinite, values)):
        raise fail(name, value, "must be finite")
    if not (max(map(abs, values)) <= bound):
        raise fail(name, value, f"must have every |x| <= {bound}")
    result.flags.writeable = False
    return result


def vector_from_wire(name: str, value: object) -> np.ndarray:
    """The raw little-endian float64 bytes of a vector field, exactly 7 * 8 = 56 of them.

    Returns:
        A read-only view of the (immutable) ``bytes``; :func:`vector` then copies it.
    """
    if not isinstance(value, bytes):
        raise fail(name, value, f"must be msgpack bin of {NQ * 8} bytes")
    if len(value) != NQ * 8:
        raise fail(name, value, f"must be exactly {NQ * 8} bytes, not {len(value)}")
    return np.frombuffer(value, dtype="<f8")


SettingValue = bool | int | float | str | tuple[float, ...]
"""The type of a :attr:`LinkControl.settings` value once validated."""


def _setting_value(name: str, value: object) -> SettingValue:
    if isinstance(value, bool | np.bool_):
        return bool(value)
    if _is_integer(value):
        return integer(name, value, -SEQ_LIMIT)
    if isinstance(value, float | np.floating):
        return real(name, value)
    if isinstance(value, str):
        return text(name, value, MAX_SETTING_TEXT_LEN)
    if isinstance(value, list | tuple):
        if len(value) > MAX_SETTING_LIST_LEN:
            raise fail(name, value, f"must have at most {MAX_SETTING_LIST_LEN} elements")
        if all(type(x) is float or type(x) is int for x in value):  # one pass for the usual
            floats = tuple(map(float, value))  # msgpack ints fit 64 bits: no OverflowError
            if all(map(math.isfinite, floats)):
                return floats
        return tuple(real(f"{name}[{i}]", x) for i, x in enumerate(value))  # names the bad one
    raise fail(name, value, "must be a bool, int, float, str or list of floats")


def settings(name: str, value: object) -> Mapping[str, SettingValue]:
    """A str -> bool|int|float|str|list[float] mapping, returned as a read-only copy.

    Keys are identifiers (``[A-Za-z_][A-Za-z0-9_]*``) of at most 64 characters; at most 64
    entries; ints fit a signed 64-bit integer; floats are finite; strings have <= 4096
    characters; lists have <= 8192 numbers and become tuples of floats, <= 16384 in all.
    """
    if not isinstance(value, Mapping):
        raise fail(name, value, "must be a map")
    if len(value) > MAX_SETTINGS:
        raise fail(name, value, f"must have at most {MAX_SETTINGS} entries")
    result = {}
    for key, item in value.items():
        if not (
            isinstance(key, str)
            and len(key) <= MAX_SETTING_KEY_LEN
            and _IDENTIFIER.fullmatch(key) is not None
        ):
            requirement = f"must be an identifier of <= {MAX_SETTING_KEY_LEN} characters"
            raise fail(f"{name} key", key, requirement)
        kind = type(item)  # the common cases, decoded from msgpack, without a call each
        if (kind is float and math.isfinite(item)) or (
            kind is int and -SEQ_LIMIT <= item < SEQ_LIMIT
        ):
            result[key] = item
        else:
            result[key] = _setting_value(f"{name}[{key!r}]", item)
    items = sum(len(v) for v in result.values() if isinstance(v, tuple))
    if items > MAX_SETTING_ITEMS:
        raise fail(name, value, f"must have at most {MAX_SETTING_ITEMS} list items in all")
    return MappingProxyType(result)
