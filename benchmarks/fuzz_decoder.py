"""A seeded fuzz of the wire decoder, with only DecodeError allowed out; prints decode times.

Item 7 of the issue "Safe under faults and attack".

Every input goes to :func:`teleop.messages.decode` twice: once with ``expected=None`` (what a
recorder or viewer does) and once with ``expected=`` the input's message type (what every
subscriber does; the plant's gate decodes ``expected=TorqueCommand``). An input made from a
message (a valid encoding or a mutation of one) is checked against that message's type; one made
from nothing (random bytes, deep nesting) against a type drawn at random, so every type's size
cap is reached. ``--expected none`` or ``--expected type`` keeps only one of the two calls.

Inputs, from a seeded ``numpy`` Generator, by category (the share of the inputs in brackets):

* ``valid`` (15 %): valid encodings of every type, built with the message classes and
  ``encode``, random values and edge values (-0.0, subnormals, ±1000 N·m, 2**63 - 1); one in 50
  is large (1024 commands, 8192-number settings lists, 64 settings, 256 four-byte characters,
  a URDF of ~250 KB).
* ``bitflip`` (12 %), ``insert`` (6 %), ``delete`` (6 %): 1-8 bit flips, 1-16 bytes inserted
  (random or msgpack tag bytes), 1-16 bytes deleted, in a valid encoding.
* ``truncate`` (8 %): a valid encoding cut to 0 or 1 byte, 2-8 bytes, anywhere, in its last 9
  bytes, or one byte short.
* ``extend`` (5 %): a valid encoding followed by junk, a nil, or a second message.
* ``confusion`` (15 %): one field's value replaced by another msgpack type, chosen by what the
  field is: floats for ints, float32 for float64 stamps, str/bin/ext/nil/bool, vectors of
  55/57 bytes or as arrays, enums in another case or as bin, invalid UTF-8, bad settings keys and
  values, list items of the wrong type; also the same value in a longer msgpack form, which must
  decode to the same message.
* ``keys`` (10 %): maps with extra, missing, duplicate, non-string or over-long keys, a wrong
  ``v`` or ``type``, a wrong entry count, more than 32 entries, a 2**32 - 1 entry header, a
  top-level array; also shuffled keys and a map16/map32 header (same message).
* ``arrays`` (5 %): wrong array lengths: headers claiming more or fewer items, or 2**32 - 1,
  more than 1024 items, ``release_s`` and ``commands`` of different lengths, vectors as arrays.
* ``nonfinite`` (5 %): NaN (quiet, signalling, negative), inf and -inf in every float field,
  vector element, settings value and release time.
* ``ints`` (5 %): negative ``seq``, -2, -2**63, 2**63, 2**64 - 1 in integer fields and settings;
  the same value in every msgpack integer width (same message).
* ``deep`` (2 %): arrays and maps nested 3, 64, 1,000 and 100,000 deep, built as raw bytes, as
  the whole payload, a field's value (a container field's too) or a settings value.
* ``long`` (2 %): strings, lists, maps and payloads at and one past each size cap (256-character
  ``hold_reason``, 4096-character and 8192-number settings, 64 settings, 64-character keys,
  1024 commands, a 258 048-byte URDF, each type's ``MAX_BYTES``, 262 144 bytes),
  str32/bin32/array32/map32 headers claiming 2**32 - 1, and settings lists of 8192 one-byte
  items, nil or ints, one or 31 of them (cheap to send, dear to read).
* ``random`` (4 %): random bytes up to 4 KiB, alone, after a map header or made of msgpack tags,
  and random msgpack maps with a valid header.

The contract checked for every call: the only exception that escapes is ``DecodeError``, and it
never carries the codec's safety-net text (``internal decoder error``: a check raised something
else). Inputs known to be valid must decode to their message; inputs known to be invalid (e.g.
a NaN, a truncated payload, an over-long list) must be refused; whatever decodes must decode
again, equal, from its own encoding (unless that encoding is over its type's ``MAX_BYTES``:
those are counted and printed). A failure prints the input (hex, truncated), its category
and the exception, and exits 1.

Each decode call is timed with ``time.perf_counter_ns`` (garbage collection left on, as in the
processes); the table gives the calls' outcomes and time percentiles per category and overall.
The p99 depends on the mix above (the large inputs cost far more than the small ones: decoding is
linear in the payload's items); the per-category rows and the slowest calls show where the time
goes. On a loaded machine the maxima are mostly the scheduler's (print the load averages).

Usage: ``.venv/bin/python benchmarks/fuzz_decoder.py [--inputs N] [--seed S]
[--expected both|none|type] [--repeat R]``; ``tests/test_decoder_fuzz.py`` runs the same
generator on 5,000 inputs.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import platform
import struct
import sys
import time
import traceback
from collections.abc import Callable, Iterator, Sequence
from typing import NamedTuple, TypeVar

import msgpack
import numpy as np

from teleop.errors import DecodeError
from teleop.messages import (
    CHANNELS,
    FATES,
    LINK_OPS,
    MAX_PAYLOAD_BYTES,
    MAX_TELEMETRY_RECORDS,
    MAX_URDF_BYTES,
    MESSAGE_TYPES,
    MODES,
    PLANT_OPS,
    TAU_SANITY_NM,
    CommandBatch,
    ControllerTelemetry,
    JointState,
    LinkControl,
    LinkTelemetry,
    LinkTelemetryBatch,
    Message,
    NoCommand,
    PlantControl,
    PlantModel,
    PlantStatus,
    StateBatch,
    TorqueCommand,
    decode,
    encode,
)
from teleop.messages import fields as fl
from teleop.messages.codec import MAX_ENTRIES
from teleop.messages.schema import MAX_BATCH

T = TypeVar("T")

BUG_MARKER = "internal decoder error"
"""The text of the codec's safety net: a DecodeError carrying it means a check had a bug."""

THRESHOLD_US = 50.0
"""The decode-time p99 the issue asks for, in [µs] (reported, not asserted)."""

#: Category -> share of the inputs (the docstring explains each).
WEIGHTS = {
    "valid": 15,
    "bitflip": 12,
    "insert": 6,
    "delete": 6,
    "truncate": 8,
    "extend": 5,
    "confusion": 15,
    "keys": 10,
    "arrays": 5,
    "nonfinite": 5,
    "ints": 5,
    "deep": 2,
    "long": 2,
    "random": 4,
}
CATEGORIES = tuple(WEIGHTS)
_P = np.array(list(WEIGHTS.values()), float) / sum(WEIGHTS.values())

EXPECTED_MODES = ("both", "none", "type")
"""``--expected``: both calls per input, only ``expected=None``, only ``expected=<its type>``."""


class Case(NamedTuple):
    """One fuzz input.

    Attributes:
        category: One of :data:`CATEGORIES`.
        payload: The bytes to decode.
        cls: The message type to pass as ``expected``.
        msg: The message it must decode to, if it is a valid encoding (else None).
        refuse: True if it must be refused (a DecodeError); False if not known.
    """

    category: str
    payload: bytes
    cls: type[Message]
    msg: Message | None = None
    refuse: bool = False


class FuzzError(AssertionError):
    """A decode call broke the contract; the message shows the input and what happened."""


# --- raw msgpack --------------------------------------------------------------------------


def _p(obj: object) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)


def _head(n: int, fix: int, fix_max: int, h8: int | None, h16: int, h32: int, width: int) -> bytes:
    """A msgpack header for ``n``: the smallest form (width -1) or 0 (fix), 8, 16, 32 bits."""
    if width < 0:
        width = 0 if n < fix_max else 8 if h8 is not None and n < 256 else 16 if n < 65536 else 32
    if width == 0:
        return bytes([fix | n])
    if width == 8:
        return bytes([h8, n])  # type: ignore[list-item]
    return bytes([h16 if width == 16 else h32]) + n.to_bytes(width // 8, "big")


def map_header(n: int, width: int = -1) -> bytes:
    return _head(n, 0x80, 16, None, 0xDE, 0xDF, width)


def array_header(n: int, width: int = -1) -> bytes:
    return _head(n, 0x90, 16, None, 0xDC, 0xDD, width)


def str_raw(data: bytes, width: int = -1) -> bytes:
    """A msgpack str holding ``data`` as is (which may be invalid UTF-8)."""
    return _head(len(data), 0xA0, 32, 0xD9, 0xDA, 0xDB, width) + data


def bin_raw(data: bytes, width: int = -1) -> bytes:
    if width < 0:
        width = 8 if len(data) < 256 else 16 if len(data) < 65536 else 32
    code = {8: 0xC4, 16: 0xC5, 32: 0xC6}[width]
    return bytes([code]) + len(data).to_bytes(width // 8, "big") + data


def f64_raw(x: float) -> bytes:
    return b"\xcb" + struct.pack(">d", x)


def f32_raw(x: float) -> bytes:
    return b"\xca" + struct.pack(">f", max(-3e38, min(3e38, x)))


def int_forms(v: int) -> list[bytes]:
    """Every msgpack integer encoding of ``v``: the same value, however wide."""
    forms = []
    for code, size, lo, hi in (
        (0xD0, 1, -(2**7), 2**7), (0xD1, 2, -(2**15), 2**15), (0xD2, 4, -(2**31), 2**31),
        (0xD3, 8, -(2**63), 2**63), (0xCC, 1, 0, 2**8), (0xCD, 2, 0, 2**16),
        (0xCE, 4, 0, 2**32), (0xCF, 8, 0, 2**64),
    ):  # fmt: skip
        if lo <= v < hi:
            forms.append(bytes([code]) + v.to_bytes(size, "big", signed=code >= 0xD0))
    return forms


def u64_raw(v: int) -> bytes:
    return b"\xcf" + v.to_bytes(8, "big")


#: NaNs and infinities as the 8 big-endian bytes of a float64.
NONFINITE = tuple(
    bytes.fromhex(h)
    for h in (
        "7ff8000000000000",  # quiet NaN
        "fff8000000000000",  # negative NaN
        "7ff0000000000001",  # signalling NaN
        "7ff4000000000abc",  # NaN with a payload
        "7ff0000000000000",  # inf
        "fff0000000000000",  # -inf
    )
)
EXT = (
    _p(msgpack.ExtType(1, b"\x00")), _p(msgpack.ExtType(5, b"\x00" * 8)),
    _p(msgpack.Timestamp(0, 1)),  # ext type -1
    _p(msgpack.ExtType(127, b"\x01" * 300)), b"\xd8\x02" + b"\x00" * 16,
    b"\xc9\x00\x00\x00\x02\x07ab",
)  # fmt: skip
#: Values no scalar field accepts (nil is handled apart: LinkTelemetry may carry one).
SCALAR_JUNK = (
    _p(True), _p(False), _p(""), _p(b""), _p([]), _p({}), b"\xc1", *EXT, _p([1.0] * 7),
    _p({"a": 1}), str_raw(b"\xff\xfe"),
)  # fmt: skip
TAGS = bytes([
    0xC0, 0xC1, 0xC2, 0xC3, 0xC4, 0xC5, 0xC6, 0xC7, 0xC8, 0xC9, 0xCA, 0xCB, 0xCC, 0xCF, 0xD3,
    0xD4, 0xD8, 0xD9, 0xDA, 0xDB, 0xDC, 0xDD, 0xDE, 0xDF, 0x80, 0x8F, 0x90, 0x9F, 0xA0, 0xBF,
    0x00, 0x7F, 0xE0, 0xFF,
])  # fmt: skip
"""msgpack first bytes worth inserting: every tag class and its edges."""


# --- field kinds --------------------------------------------------------------------------

_INT = frozenset(
    {"seq", "last_cmd_seq", "state_seq", "deadline_misses", "msg_seq", "last_applied_seq",
     *PlantStatus.COUNTERS}
)  # fmt: skip
_REF = frozenset({"last_cmd_seq", "state_seq", "last_applied_seq"})  # -1 allowed
_FLOAT = frozenset(
    {"t_s", "wall_s", "delay_estimate_s", "prediction_error", "compute_time_s",
     "chosen_delay_s", "realized_delay_s", "up_to_s", "physics_rate_hz", "state_rate_hz"}
)  # fmt: skip
_ENUM = frozenset({"mode", "channel", "fate", "op"})
_OTHER = {"hold_reason": "text", "urdf": "str", "joints": "str", "gravity_compensation": "bool",
          "settings": "settings", "release_s": "times", "commands": "payloads",
          "states": "payloads", "records": "payloads"}  # fmt: skip


def field_kind(cls: type[Message], name: str) -> str:
    """What a field is on the wire: int, float, vec, enum, text (<= 256 characters), str, bool,
    settings, times or payloads.

    Raises:
        KeyError: for a field this fuzz does not know (a schema change: teach it the field).
    """
    if name in cls.VECTORS:
        return "vec"
    if name in _INT:
        return "int"
    if name in _FLOAT:
        return "float"
    if name in _ENUM:
        return "enum"
    return _OTHER[name]


# --- valid messages -----------------------------------------------------------------------

_CODE_POINTS = np.array([(0x20, 0x7F), (0xA0, 0x800), (0x800, 0xD800), (0xE000, 0x10000),
                         (0x10000, 0x110000)])  # fmt: skip  # every UTF-8 length, no surrogate
_LETTERS = "abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ_"
_IDENT = _LETTERS + "0123456789"


def _pick(rng: np.random.Generator, seq: Sequence[T]) -> T:
    return seq[int(rng.integers(len(seq)))]


def _text(rng: np.random.Generator, n: int) -> str:
    """``n`` random characters: ASCII, or any code point of 1 to 4 UTF-8 bytes."""
    if rng.random() < 0.6:
        return rng.integers(0x20, 0x7F, n, dtype=np.uint8).tobytes().decode()
    ranges = _CODE_POINTS[rng.integers(0, len(_CODE_POINTS), n)]
    cps = ranges[:, 0] + (rng.random(n) * (ranges[:, 1] - ranges[:, 0])).astype(np.int64)
    return "".join(map(chr, cps.tolist()))


def _ident(rng: np.random.Generator, n: int | None = None) -> str:
    n = int(rng.integers(1, 17)) if n is None else n
    rest = "".join(_IDENT[i] for i in rng.integers(0, len(_IDENT), n - 1))
    return _pick(rng, _LETTERS) + rest


def _time(rng: np.random.Generator) -> float | int:
    r = rng.random()
    if r < 0.4:
        return float(rng.uniform(0, 1e4))
    if r < 0.7:
        return 1.7e9 + float(rng.uniform(0, 1e8))
    if r < 0.8:
        return int(rng.integers(0, 2**40))  # an int where a float belongs: allowed
    return _pick(rng, (0.0, -0.0, 5e-324, 2.2250738585072014e-308, 1e300))


def _seq(rng: np.random.Generator) -> int:
    r = rng.random()
    if r < 0.6:
        return int(rng.integers(0, 10**6))
    if r < 0.8:
        return int(rng.integers(0, 2**63))
    return _pick(rng, (0, 1, 2**31, 2**32, 2**63 - 1))


def _ref(rng: np.random.Generator) -> int:
    return -1 if rng.random() < 0.3 else _seq(rng)


def _vec(rng: np.random.Generator, bound: float | None = None) -> np.ndarray:
    v = rng.standard_normal(7) * 10.0 ** float(rng.integers(-3, 3))
    if bound is not None:
        v = np.clip(v * 100, -bound, bound)
    if rng.random() < 0.2:
        edge = bound if bound is not None else 1.7976931348623157e308
        v[int(rng.integers(7))] = _pick(rng, (-0.0, 5e-324, -5e-324, 2.2250738585072014e-308,
                                              edge, -edge))  # fmt: skip
    return v


def _setting(rng: np.random.Generator, long: bool) -> fl.SettingValue | list:
    kind = int(rng.integers(5))
    if kind == 0:
        return bool(rng.random() < 0.5)
    if kind == 1:
        return _pick(rng, (int(rng.integers(-(2**63), 2**63 - 1)), -(2**63), 2**63 - 1, 0))
    if kind == 2:
        return float(rng.standard_normal() * 10.0 ** float(rng.integers(-300, 300)))
    if kind == 3:
        n = int(rng.integers(0, fl.MAX_SETTING_TEXT_LEN + 1)) if long else int(rng.integers(20))
        return _text(rng, n)
    n = int(rng.integers(0, fl.MAX_SETTING_LIST_LEN + 1)) if long else int(rng.integers(16))
    values = rng.standard_normal(n) * 10.0 ** float(rng.integers(-3, 4))
    return values.tolist() if rng.random() < 0.8 else rng.integers(-9, 9, n).tolist()


class _Pools:
    """Payloads reused across inputs (encoding 1024 commands per input would be slow)."""

    def __init__(self, rng: np.random.Generator) -> None:
        self.commands = [encode(random_message(rng, TorqueCommand)) for _ in range(32)]
        self.states = [encode(random_message(rng, JointState)) for _ in range(32)]
        self.records = [encode(random_message(rng, LinkTelemetry)) for _ in range(32)]


def random_message(
    rng: np.random.Generator, cls: type[Message], big: bool = False, pools: _Pools | None = None
) -> Message:
    """A valid message of type ``cls`` with random and edge values; ``big``: near its caps."""
    head = {"seq": _seq(rng), "t_s": _time(rng), "wall_s": _time(rng)}
    if cls is JointState:
        return JointState(**head, q=_vec(rng), qd=_vec(rng), tau_applied=_vec(rng),
                          mode=_pick(rng, MODES), last_cmd_seq=_ref(rng))  # fmt: skip
    if cls is TorqueCommand:
        return TorqueCommand(**head, tau=_vec(rng, TAU_SANITY_NM), state_seq=_ref(rng))
    if cls is ControllerTelemetry:
        return ControllerTelemetry(
            **head, delay_estimate_s=_time(rng), prediction_error=_time(rng),
            compute_time_s=_time(rng), deadline_misses=_seq(rng), q_ref=_vec(rng),
            tau_cmd=_vec(rng), state_seq=_ref(rng),
        )  # fmt: skip
    if cls is LinkTelemetry:
        fate = _pick(rng, FATES)
        return LinkTelemetry(
            **head, channel=_pick(rng, CHANNELS), msg_seq=_seq(rng), fate=fate,
            chosen_delay_s=_time(rng), realized_delay_s=None if fate == "dropped" else _time(rng),
        )  # fmt: skip
    if cls is LinkControl:
        if big:
            n = int(rng.integers(1, 4)) if rng.random() < 0.5 else fl.MAX_SETTINGS
            long = n < fl.MAX_SETTINGS
        else:
            n, long = int(rng.integers(0, 9)), False
        keys = dict.fromkeys(  # not a set: its order would depend on the hash seed
            _ident(rng, fl.MAX_SETTING_KEY_LEN if big and rng.random() < 0.3 else None)
            for _ in range(n)
        )
        settings = {k: _setting(rng, long) for k in keys}
        return LinkControl(**head, op=_pick(rng, LINK_OPS), settings=settings)
    if cls is PlantControl:
        return PlantControl(**head, op=_pick(rng, PLANT_OPS))
    if cls is NoCommand:
        return NoCommand(**head)
    if cls is PlantStatus:
        if big:
            reason = _pick(rng, ("\U0001f600", "é", "a")) * fl.MAX_TEXT_LEN
        else:
            reason = _text(rng, int(rng.integers(0, 40))) if rng.random() < 0.5 else ""
        counters = {name: _seq(rng) for name in PlantStatus.COUNTERS}
        return PlantStatus(**head, mode=_pick(rng, MODES), hold_reason=reason, **counters,
                           last_applied_seq=_ref(rng))  # fmt: skip
    if cls is PlantModel:
        n = (
            int(rng.integers(MAX_URDF_BYTES // 4 - 4096, MAX_URDF_BYTES // 4))
            if big
            else int(rng.integers(1, 2000))
        )
        urdf = _text(rng, n)
        joints = " ".join(dict.fromkeys(_ident(rng) + str(j) for j in range(7)))
        limits = np.sort(np.stack((_vec(rng), _vec(rng))), axis=0)
        return PlantModel(
            **head, urdf=urdf, joints=joints, damping=np.abs(_vec(rng)), lower_limit=limits[0],
            upper_limit=limits[1], velocity_limit=np.abs(_vec(rng)) + 1e-3,
            effort_limit=np.abs(_vec(rng)) + 1e-3, q0=_vec(rng),
            physics_rate_hz=float(rng.uniform(1, 1e4)), state_rate_hz=float(rng.uniform(1, 1e3)),
            gravity_compensation=bool(rng.random() < 0.5),
        )  # fmt: skip
    pools = pools or _Pools(rng)
    if cls is CommandBatch:
        t = float(rng.uniform(0, 1e4)) if rng.random() < 0.9 else 0.0
        up_to = t + float(rng.uniform(1e-3, 1.0))
        n = MAX_BATCH if big else int(rng.integers(0, 9))
        release = np.minimum(t + rng.random(n) * (up_to - t), np.nextafter(up_to, 0))
        commands = [_pick(rng, pools.commands) if rng.random() < 0.9
                    else rng.bytes(int(rng.integers(0, 64))) for _ in range(n)]  # fmt: skip
        return CommandBatch(**{**head, "t_s": t}, up_to_s=up_to, release_s=release.tolist(),
                            commands=commands)  # fmt: skip
    if cls is StateBatch:
        n = int(rng.integers(64, 800)) if big else int(rng.integers(0, 9))
        return StateBatch(**head, states=[_pick(rng, pools.states) for _ in range(n)])
    if cls is LinkTelemetryBatch:
        n = MAX_TELEMETRY_RECORDS if big else int(rng.integers(1, 9))
        return LinkTelemetryBatch(**head, records=[_pick(rng, pools.records) for _ in range(n)])
    raise KeyError(cls)


def _pairs(msg: Message) -> list[list[bytes]]:
    """The encoding of ``msg`` as [key bytes, value bytes] pairs, in order."""
    return [[_p(k), _p(v)] for k, v in msgpack.unpackb(encode(msg)).items()]


def _join(pairs: list[list[bytes]], count: int | None = None, width: int = -1) -> bytes:
    n = len(pairs) if count is None else count
    return map_header(n, width) + b"".join(k + v for k, v in pairs)


def _index(pairs: list[list[bytes]], name: str) -> int:
    key = _p(name)
    return next(i for i, (k, _) in enumerate(pairs) if k == key)


# --- the generator ------------------------------------------------------------------------


class _Source:
    """The generator's state: the RNG and payloads built once (pools, deep nestings)."""

    def __init__(self, seed: int) -> None:
        self.rng = np.random.default_rng(seed)
        self.pools = _Pools(self.rng)
        self.deep: dict[tuple[str, int], bytes] = {}

    def message(self, cls: type[Message] | None = None, big_p: float = 0.003) -> Message:
        rng = self.rng
        cls = cls or _pick(rng, MESSAGE_TYPES)
        return random_message(rng, cls, big=rng.random() < big_p, pools=self.pools)

    def case(self, category: str) -> Case:
        return getattr(self, f"_{category}")()

    # each method returns one Case of its category

    def _valid(self) -> Case:
        msg = self.message(big_p=0.02)
        return Case("valid", encode(msg), type(msg), msg)

    def _bitflip(self) -> Case:
        msg = self.message()
        data = bytearray(encode(msg))
        for _ in range(int(self.rng.integers(1, 9))):
            data[int(self.rng.integers(len(data)))] ^= 1 << int(self.rng.integers(8))
        return Case("bitflip", bytes(data), type(msg))

    def _insert(self) -> Case:
        rng, msg = self.rng, self.message()
        data = encode(msg)
        at, n = int(rng.integers(len(data) + 1)), int(rng.integers(1, 17))
        junk = rng.bytes(n) if rng.random() < 0.5 else bytes(rng.choice(list(TAGS), n))
        return Case("insert", data[:at] + junk + data[at:], type(msg))

    def _delete(self) -> Case:
        rng, msg = self.rng, self.message()
        data = encode(msg)
        at = int(rng.integers(len(data)))
        return Case("delete", data[:at] + data[at + int(rng.integers(1, 17)) :], type(msg))

    def _truncate(self) -> Case:
        rng, msg = self.rng, self.message()
        data = encode(msg)
        size = len(data)
        cut = _pick(rng, (0, 1, int(rng.integers(2, 9)), int(rng.integers(size)),
                          size - int(rng.integers(1, 10)), size - 1))  # fmt: skip
        # msgpack is prefix-free: no proper prefix of one map is a whole map
        return Case("truncate", data[: max(0, cut)], type(msg), refuse=True)

    def _extend(self) -> Case:
        rng, msg = self.rng, self.message()
        data = encode(msg)
        tail = _pick(rng, (rng.bytes(int(rng.integers(1, 65))), b"\xc0", data,
                           encode(self.message())))  # fmt: skip
        return Case("extend", data + tail, type(msg), refuse=True)

    def _confusion(self) -> Case:
        rng, msg = self.rng, self.message()
        cls = type(msg)
        pairs = _pairs(msg)
        names = [name for name in msgpack.unpackb(encode(msg)) if name not in ("v", "type")]
        name = _pick(rng, names)
        i = _index(pairs, name)
        value = getattr(msg, name)
        options = _confusions(rng, cls, name, value, pairs[i][1])
        raw, outcome = _pick(rng, options)
        pairs[i][1] = raw
        return _outcome_case("confusion", _join(pairs), msg, outcome)

    def _keys(self) -> Case:
        rng, msg = self.rng, self.message()
        cls = type(msg)
        pairs = _pairs(msg)
        op = int(rng.integers(16))
        same = False  # True: the payload still decodes to msg; False: it must be refused
        if op == 0:  # a field (or "v", "type") missing
            del pairs[int(rng.integers(len(pairs)))]
        elif op == 1:  # an unknown key, or another type's field
            others = sorted({x for c in MESSAGE_TYPES for x in _field_names(c)}
                            - set(_field_names(cls)))  # fmt: skip
            key = _pick(rng, ("k", "extra", "", "V", "Type", "tau ", *others))
            pairs.insert(int(rng.integers(len(pairs) + 1)), [_p(key), _p(0)])
        elif op == 2:  # a key that is not a string
            k = int(rng.integers(len(pairs)))
            name = msgpack.unpackb(pairs[k][0])
            pairs[k][0] = _pick(rng, (bin_raw(name.encode()), _p(7), _p(None), _p(1.5), _p([]),
                                      _p({}), *EXT[:2]))  # fmt: skip
        elif op == 3:  # a key longer than 255 bytes, or invalid UTF-8
            key = _pick(rng, (str_raw(b"k" * 300), str_raw(b"\xff\xfe"), str_raw(b"se\xc3")))
            pairs.insert(0, [key, _p(0)])
        elif op == 4:  # a duplicate key: the same value or another
            k = int(rng.integers(len(pairs)))
            dup = [pairs[k][0], pairs[k][1] if rng.random() < 0.5 else _p(0)]
            pairs.insert(int(rng.integers(len(pairs) + 1)), dup)
        elif op == 5:  # a wrong version
            pairs[_index(pairs, "v")][1] = _pick(
                rng, (_p(1), _p(3), _p(True), _p(2.0), _p("2"), f32_raw(2.0), _p(None), _p(-2))
            )
        elif op == 6:  # the version in another integer width: the same message
            pairs[_index(pairs, "v")][1] = _pick(rng, int_forms(2))
            same = True
        elif op == 7:  # a wrong type tag
            tag = cls.TYPE
            other = _pick(rng, [c.TYPE for c in MESSAGE_TYPES if c is not cls])
            pairs[_index(pairs, "type")][1] = _pick(
                rng,
                (
                    _p(other),
                    _p(tag.upper()),
                    _p(tag + "x"),
                    _p(tag.encode()),
                    _p(None),
                    _p(""),
                    _p(3),
                    str_raw(tag.encode(), 16) + b"\x00",
                ),  # fmt: skip
            )
        elif op == 8:  # the entry count one too many, one too few, or none
            n = len(pairs) + _pick(rng, (1, -1, -len(pairs), 2))
            return Case("keys", _join(pairs, count=n), cls, refuse=True)
        elif op == 9:  # a map16 or map32 header: the same message
            return Case("keys", _join(pairs, width=_pick(rng, (16, 32))), cls, msg)
        elif op == 10:  # shuffled keys: the same message
            order = rng.permutation(len(pairs))
            return Case("keys", _join([pairs[j] for j in order]), cls, msg)
        elif op == 11:  # more than MAX_ENTRIES entries
            extra = MAX_ENTRIES + 1 - len(pairs) + int(rng.integers(0, 8))
            pairs += [[_p(f"k{j}"), _p(j)] for j in range(extra)]
        elif op == 12:  # a header claiming 2**32 - 1 (or 65535) entries
            n = _pick(rng, (2**32 - 1, 65535, 2**31))
            return Case("keys", _join(pairs, count=n, width=32 if n > 65535 else 16), cls,
                        refuse=True)  # fmt: skip
        elif op == 13:  # not a map: an array of the map, or of its pairs
            body = _join(pairs)
            payload = _pick(rng, (b"\x91" + body, array_header(2 * len(pairs))
                                  + b"".join(k + v for k, v in pairs)))  # fmt: skip
            return Case("keys", payload, cls, refuse=True)
        elif op == 14:  # the key in a longer str form (str8, str16): the same message
            k = int(rng.integers(len(pairs)))
            name = msgpack.unpackb(pairs[k][0]).encode()
            pairs[k][0] = str_raw(name, 8)
            same = True
        else:  # two maps: a valid one followed by another
            return Case("keys", _join(pairs) + _join(pairs), cls, refuse=True)
        if same:
            return Case("keys", _join(pairs), cls, msg)
        return Case("keys", _join(pairs), cls, refuse=True)

    def _arrays(self) -> Case:
        rng = self.rng
        batches = (CommandBatch, StateBatch, LinkTelemetryBatch, LinkControl)
        cls = _pick(rng, batches) if rng.random() < 0.7 else None
        msg = self.message(cls)
        cls = type(msg)
        pairs = _pairs(msg)
        containers = [x for x in ("release_s", "commands", "states", "records") if hasattr(msg, x)]
        op = int(rng.integers(7))
        if containers and op < 3:
            name = _pick(rng, containers)
            i = _index(pairs, name)
            items = list(getattr(msg, name))
            body = b"".join(map(_p, items))
            if op == 0:  # the header claims more or fewer items than follow
                n = max(0, len(items) + _pick(rng, (1, 2, -1, 100, 1000)))
                pairs[i][1] = array_header(n) + body
                return Case("arrays", _join(pairs), cls)
            if op == 1:  # a header claiming 2**32 - 1 or MAX_BATCH + 1 items
                n = _pick(rng, (2**32 - 1, 65535, MAX_BATCH + 1))
                pairs[i][1] = array_header(n, 32 if n > 65535 else 16) + body
                return Case("arrays", _join(pairs), cls, refuse=True)
            # MAX_BATCH + 1 items, or release_s and commands of different lengths
            if rng.random() < 0.5 or cls in (StateBatch, LinkTelemetryBatch):
                filler = _p(items[0]) if items else _p(b"") if name != "release_s" else _p(0.0)
                pairs[i][1] = array_header(MAX_BATCH + 1) + filler * (MAX_BATCH + 1)
            else:
                pairs[i][1] = array_header(len(items) + 1) + body + _p(b"\x00")
                if name == "release_s":
                    pairs[i][1] = array_header(len(items) + 1) + body + _p(msg.t_s)
            return Case("arrays", _join(pairs), cls, refuse=True)
        if op == 3 and cls is LinkControl and msg.settings:  # a settings list's header lies
            i = _index(pairs, "settings")
            entries = b"".join(_p(k) + _p(list(v) if isinstance(v, tuple) else v)
                               for k, v in msg.settings.items())  # fmt: skip
            n = len(msg.settings) + _pick(rng, (1, -1, 64))
            pairs[i][1] = map_header(max(0, n)) + entries
            return Case("arrays", _join(pairs), cls, refuse=n > fl.MAX_SETTINGS)
        # a scalar or vector field as an array (of the right length, or not)
        names = [x for x in _field_names(cls) if field_kind(cls, x) in ("int", "float", "vec")]
        name = _pick(rng, names)
        i = _index(pairs, name)
        value = getattr(msg, name)
        if isinstance(value, np.ndarray):
            items = value.tolist()[: int(rng.integers(5, 8))] + [0.0] * int(rng.integers(0, 3))
        else:
            items = [value] * int(rng.integers(0, 3))
        width = _pick(rng, (-1, 16, 32))
        pairs[i][1] = array_header(len(items), width) + b"".join(map(_p, items))
        return Case("arrays", _join(pairs), cls, refuse=True)

    def _nonfinite(self) -> Case:
        rng, msg = self.rng, self.message()
        cls = type(msg)
        pairs = _pairs(msg)
        bad = _pick(rng, NONFINITE)
        places = [x for x in _field_names(cls) if field_kind(cls, x) in ("float", "vec")]
        places += [x for x in ("settings", "release_s") if hasattr(msg, x)]
        name = _pick(rng, places)
        i = _index(pairs, name)
        kind = field_kind(cls, name)
        if kind == "float":
            pairs[i][1] = b"\xcb" + bad
        elif kind == "vec":
            v = bytearray(np.asarray(getattr(msg, name), "<f8").tobytes())
            j = int(rng.integers(7))
            v[8 * j : 8 * j + 8] = bad[::-1]  # the vector is little-endian
            pairs[i][1] = bin_raw(bytes(v))
        elif kind == "settings":
            entries = {k: list(v) if isinstance(v, tuple) else v for k, v in msg.settings.items()}
            n = len(entries)
            if n >= fl.MAX_SETTINGS:
                entries.popitem()
                n -= 1
            item = b"\xcb" + bad
            value = item if rng.random() < 0.5 else array_header(3) + _p(1.0) + item + _p(2)
            pairs[i][1] = map_header(n + 1) + b"".join(map(_p, _flat(entries))) + _p("x") + value
        else:  # release_s
            items = [_p(x) for x in msg.release_s] or [b""]  # none: one more, also refused
            items[int(rng.integers(len(items)))] = b"\xcb" + bad
            pairs[i][1] = array_header(len(items)) + b"".join(items)
        return Case("nonfinite", _join(pairs), cls, refuse=True)

    def _ints(self) -> Case:
        rng, msg = self.rng, self.message()
        cls = type(msg)
        pairs = _pairs(msg)
        if cls is LinkControl and rng.random() < 0.5:  # a settings int beyond int64
            entries = {k: list(v) if isinstance(v, tuple) else v for k, v in msg.settings.items()}
            if len(entries) >= fl.MAX_SETTINGS:
                entries.popitem()
            body = b"".join(map(_p, _flat(entries)))
            value = _pick(rng, (u64_raw(2**63), u64_raw(2**64 - 1)))
            pairs[_index(pairs, "settings")][1] = (
                map_header(len(entries) + 1) + body + _p("big") + value
            )
            return Case("ints", _join(pairs), cls, refuse=True)
        names = [x for x in _field_names(cls) if field_kind(cls, x) == "int"]
        name = _pick(rng, names)
        i = _index(pairs, name)
        value = getattr(msg, name)
        if rng.random() < 0.3:  # the same value in another width
            pairs[i][1] = _pick(rng, int_forms(value))
            return Case("ints", _join(pairs), cls, msg)
        bad = [-2, -(2**63), -(2**31), 2**63, 2**64 - 1] + ([] if name in _REF else [-1])
        v = _pick(rng, bad)
        forms = int_forms(v)
        pairs[i][1] = _pick(rng, forms)
        return Case("ints", _join(pairs), cls, refuse=True)

    def _nested(self, shape: str, depth: int) -> bytes:
        """``depth`` containers, each holding the next, around a nil; built once per shape."""
        key = (shape, depth)
        if key not in self.deep:
            unit = {"array": b"\x91", "map": b"\x81\xa0", "array32": b"\xdd\x00\x00\x00\x01",
                    "mixed": b"\x91\x81\xa1k"}[shape]  # fmt: skip
            reps = depth // 2 if shape == "mixed" else depth
            self.deep[key] = unit * reps + b"\xc0"
        return self.deep[key]

    def _deep(self) -> Case:
        rng = self.rng
        depth = _pick(rng, (3, 64, 1000, 1000, 100_000, 100_000))
        nest = self._nested(_pick(rng, ("array", "map", "array32", "mixed")), depth)
        where = int(rng.integers(5))
        if where == 0:  # the whole payload
            return Case("deep", nest, _pick(rng, MESSAGE_TYPES), refuse=True)
        if where == 1:  # after a valid-looking header, as the value of an extra key
            key = _pick(rng, ("tau", "seq", "deep"))
            head = _p("v") + _p(2) + _p("type") + _p(TorqueCommand.TYPE) + _p(key)
            return Case("deep", map_header(3) + head + nest, TorqueCommand, refuse=True)
        deep = (LinkControl, CommandBatch, StateBatch, LinkTelemetryBatch)
        cls = _pick(rng, deep) if where < 4 else None
        msg = self.message(cls)
        cls = type(msg)
        pairs = _pairs(msg)
        if where == 4:  # any field's value
            name = _pick(rng, _field_names(cls))
            pairs[_index(pairs, name)][1] = nest
        elif cls is LinkControl:  # a settings value
            pairs[_index(pairs, "settings")][1] = map_header(1) + _p("k") + nest
        else:  # a container field's item
            name = "release_s" if cls is CommandBatch and rng.random() < 0.5 else {
                CommandBatch: "commands", StateBatch: "states"}.get(cls, "records")  # fmt: skip
            pairs[_index(pairs, name)][1] = array_header(1) + nest
        return Case("deep", _join(pairs), cls, refuse=True)

    def _long(self) -> Case:
        rng = self.rng
        kinds = tuple(_LONG)
        kind = kinds[int(rng.choice(len(kinds), p=_LONG_P))]
        return _LONG[kind](self)

    def _random(self) -> Case:
        rng = self.rng
        n = int(np.exp(rng.uniform(0, np.log(4097)))) - 1  # log-uniform in [0, 4096]
        op = int(rng.integers(4))
        if op == 0:
            payload = rng.bytes(n)
        elif op == 1:  # after a map header, so the decoder reads on
            payload = _pick(rng, (b"\x8f", b"\x85", b"\xde\x00\x05", b"\x81")) + rng.bytes(n)
        elif op == 2:  # made of msgpack tags and small ints
            payload = b"\x87" + bytes(rng.choice(list(TAGS) + list(range(8)), n))
        else:  # a random map with a valid header: random keys of the schema, random values
            cls = _pick(rng, MESSAGE_TYPES)
            keys = [_pick(rng, _field_names(cls)) for _ in range(int(rng.integers(0, 8)))]
            pool = (*SCALAR_JUNK, _p(None), _p(1), _p(-1), _p(0.5), _p("ACTIVE"),
                    bin_raw(bytes(56)))  # fmt: skip
            pairs = [[_p("v"), _p(2)], [_p("type"), _p(cls.TYPE)]] + [
                [_p(k), _pick(rng, pool)] for k in dict.fromkeys(keys)
            ]
            return Case("random", _join(pairs), cls, refuse=True)
        return Case("random", payload, _pick(rng, MESSAGE_TYPES), refuse=True)


def _flat(entries: dict) -> list:
    return [x for kv in entries.items() for x in kv]


def _field_names(cls: type[Message]) -> tuple[str, ...]:
    return tuple(x.name for x in dataclasses.fields(cls))


def _outcome_case(category: str, payload: bytes, msg: Message, outcome: str | None) -> Case:
    """``outcome``: "same" (decodes to ``msg``), "refuse", or None (either may happen)."""
    return Case(category, payload, type(msg), msg if outcome == "same" else None,
                outcome == "refuse")  # fmt: skip


def _confusions(
    rng: np.random.Generator, cls: type[Message], name: str, value: object, raw: bytes
) -> list[tuple[bytes, str | None]]:
    """Replacements of a field's encoded value ``raw``, each with its outcome (see
    :func:`_outcome_case`)."""
    kind = field_kind(cls, name)
    nil = _p(None)
    if kind == "int":
        out = [(x, "refuse") for x in (_p(float(value)), f32_raw(float(value)), _p(str(value)),
                                        _p(str(value).encode()), nil, *SCALAR_JUNK)]  # fmt: skip
        return out + [(x, "same") for x in int_forms(value)]
    if kind == "float":
        if value is None:  # realized_delay_s of a dropped message: only nil is allowed
            return [(x, "refuse") for x in (_p(0.5), _p(0), f32_raw(0.5), *SCALAR_JUNK)]
        out = [(x, "refuse") for x in (f32_raw(value), _p(-1.0), _p(-1), _p(str(value)), nil,
                                        *SCALAR_JUNK)]  # fmt: skip
        if float(value).is_integer() and value < 2**63:
            out.append((_p(int(value)), "same"))
        out.append((u64_raw(2**64 - 1), None))
        return out
    if kind == "vec":
        data = msgpack.unpackb(raw)
        floats = np.frombuffer(data, "<f8").tolist()
        out = [(x, "refuse") for x in (bin_raw(data[:55]), bin_raw(data + b"\x00"), bin_raw(b""),
                                        _p(data.decode("latin-1")), _p(floats),
                                        _p(msgpack.ExtType(3, data)), nil, _p(0.0),
                                        *SCALAR_JUNK)]  # fmt: skip
        out += [(bin_raw(data, w), "same") for w in (16, 32)]
        out.append((bin_raw(rng.bytes(56)), None))
        if cls is TorqueCommand:
            v = np.frombuffer(data, "<f8").copy()
            v[int(rng.integers(7))] = np.nextafter(TAU_SANITY_NM, np.inf) * _pick(rng, (1, -1))
            out.append((bin_raw(v.tobytes()), "refuse"))
        return out
    if kind == "enum":
        text = value.encode()
        out = [(x, "refuse") for x in (_p(value.swapcase()), _p(value + " "), _p(""), _p(text),
                                        _p(3), nil, str_raw(b"\xff" + text), _p("A" * 300),
                                        *SCALAR_JUNK)]  # fmt: skip
        return out + [(str_raw(text, w), "same") for w in (8, 16, 32)]
    if kind == "text":  # hold_reason
        text = value.encode()
        out = [(x, "refuse") for x in (_p("r" * (fl.MAX_TEXT_LEN + 1)), _p(text), _p(0), nil,
                                        str_raw(text + b"\xc3"), *SCALAR_JUNK)
               if x != _p("")]  # fmt: skip  # "" is a valid hold_reason
        same = [(str_raw(text, w), "same") for w in (8, 16, 32) if len(text) < 2**w]
        return out + same + [(_p(""), None)]
    if kind == "str":  # urdf, joints
        text = value.encode()
        out = [(x, "refuse") for x in (_p(text), _p(0), nil, _p(""), str_raw(text + b"\xc3"),
                                        *SCALAR_JUNK)]  # fmt: skip
        if name == "joints":  # 7 different identifiers
            out += [(_p(x), "refuse") for x in ("a b", value + " ", " ".join(["j"] * 7))]
        return out + [(str_raw(text, w), "same") for w in (8, 16, 32) if len(text) < 2**w]
    if kind == "bool":
        out = [(x, "refuse") for x in (_p(0), _p(1), nil, _p("true"), _p(1.0), f32_raw(1.0),
                                        _p(b"\x01"), _p([]), _p({}), *EXT, b"\xc1")]  # fmt: skip
        return out + [(_p(not value), None)]
    if kind == "settings":
        entries = {k: list(v) if isinstance(v, tuple) else v for k, v in value.items()}
        if len(entries) >= fl.MAX_SETTINGS:
            entries.popitem()
        body = b"".join(map(_p, _flat(entries)))
        n = len(entries)

        def plus(k: bytes, v: bytes) -> bytes:
            return map_header(n + 1) + body + k + v

        bad_keys = ("1a", "", "a-b", "a b", "é", "k" * (fl.MAX_SETTING_KEY_LEN + 1))
        out = [(plus(_p(k), _p(1)), "refuse") for k in bad_keys]
        out += [(plus(k, _p(1)), "refuse") for k in (_p(1), nil, _p(b"k"), _p(1.5))]
        out += [(plus(_p("k"), v), "refuse") for v in (
            nil, _p({}), _p({"a": 1}), _p([[1.0]]), _p([1.0, "x"]), _p([None]), _p([True]),
            f32_raw(1.5), array_header(1) + f32_raw(1.5), *EXT, b"\xc1",
            u64_raw(2**63), _p([b"x"]), str_raw(b"\xff"),
        )]  # fmt: skip
        out += [(x, "refuse") for x in (_p([]), _p([1, 2]), nil, _p("a=1"), *EXT)]
        out.append(
            (
                map_header(len(value), 16)
                + b"".join(
                    map(
                        _p,
                        _flat(
                            {k: list(v) if isinstance(v, tuple) else v for k, v in value.items()}
                        ),
                    )
                ),
                "same",
            )
        )
        return out
    items = msgpack.unpackb(raw)
    body = b"".join(map(_p, items))
    n = len(items)
    if kind == "times":
        out = [(x, "refuse") for x in (_p({}), _p("x"), nil, _p(1.0), *EXT)]
        if n:

            def one(v: bytes) -> bytes:
                return array_header(n) + b"".join(map(_p, items[:-1])) + v

            out += [(one(v), "refuse") for v in (f32_raw(items[-1]), _p(str(items[-1])), nil,
                                                  _p(True), _p([items[-1]]), _p(-1.0),
                                                  *EXT)]  # fmt: skip
        out.append((array_header(n, 16) + body, "same"))
        return out
    # payloads: commands / states
    out = [(x, "refuse") for x in (_p({}), _p("x"), nil, _p(b"x"), *EXT)]
    if n:

        def last(v: bytes) -> bytes:
            return array_header(n) + b"".join(map(_p, items[:-1])) + v

        out += [(last(v), "refuse") for v in (_p("s"), _p(1), nil, _p([items[-1]]),
                                               _p(b"x" * 4097), *EXT)]  # fmt: skip
        out.append((array_header(n) + b"".join(bin_raw(x, 32) for x in items), "same"))
    out.append((array_header(n, 32) + body, "same"))
    return out


# --- the long inputs: at and one past each cap ----------------------------------------------


def _lc(src: _Source, settings: dict, head: dict | None = None) -> LinkControl:
    head = head or {"seq": _seq(src.rng), "t_s": _time(src.rng), "wall_s": _time(src.rng)}
    return LinkControl(**head, op="set", settings=settings)


def _lc_raw(src: _Source, settings_raw: bytes, n: int) -> bytes:
    pairs = _pairs(_lc(src, {}))
    pairs[_index(pairs, "settings")][1] = map_header(n) + settings_raw
    return _join(pairs)


def _long_reason(src: _Source, n: int, char: str | None = None) -> Case:
    msg = random_message(src.rng, PlantStatus)
    pairs = _pairs(msg)
    text = (char or "r") * n
    pairs[_index(pairs, "hold_reason")][1] = _p(text)
    ok = n <= fl.MAX_TEXT_LEN
    if ok:
        msg = PlantStatus(**{**_values(msg), "hold_reason": text})
    return Case("long", _join(pairs), PlantStatus, msg if ok else None, not ok)


def _urdf_of(src: _Source, size: int) -> Case:
    """A PlantModel whose URDF has ``size`` UTF-8 bytes (valid up to MAX_URDF_BYTES)."""
    msg = random_message(src.rng, PlantModel)
    text = "\u00e9" * (size // 2) + "u" * (size % 2)  # 2-byte characters
    pairs = _pairs(msg)
    pairs[_index(pairs, "urdf")][1] = _p(text)
    if size <= MAX_URDF_BYTES:
        msg = PlantModel(**{**_values(msg), "urdf": text})
        return Case("long", _join(pairs), PlantModel, msg)
    return Case("long", _join(pairs), PlantModel, refuse=True)


def _values(msg: Message) -> dict:
    return {name: getattr(msg, name) for name in _field_names(type(msg))}


def _setting_of(src: _Source, value: object, ok: bool) -> Case:
    if ok:
        msg = _lc(src, {"x": value})
        return Case("long", encode(msg), LinkControl, msg)
    raw = _p("x") + _p(value)
    return Case("long", _lc_raw(src, raw, 1), LinkControl, refuse=True)


def _many_settings(src: _Source, n: int) -> Case:
    settings = {f"k{j}": j for j in range(n)}
    if n <= fl.MAX_SETTINGS:
        msg = _lc(src, settings)
        return Case("long", encode(msg), LinkControl, msg)
    return Case("long", _lc_raw(src, b"".join(map(_p, _flat(settings))), n), LinkControl,
                refuse=True)  # fmt: skip


def _key_of(src: _Source, n: int) -> Case:
    key = _ident(src.rng, n)
    if n <= fl.MAX_SETTING_KEY_LEN:
        msg = _lc(src, {key: 1.5})
        return Case("long", encode(msg), LinkControl, msg)
    return Case("long", _lc_raw(src, _p(key) + _p(1.5), 1), LinkControl, refuse=True)


def _batch(src: _Source, cls: type[Message], n: int) -> Case:
    if n <= MAX_BATCH and cls is CommandBatch:
        msg = random_message(src.rng, CommandBatch, big=True, pools=src.pools)
        return Case("long", encode(msg), cls, msg)
    msg = random_message(src.rng, cls, pools=src.pools)
    pairs = _pairs(msg)
    name, pool = {
        CommandBatch: ("commands", src.pools.commands),
        StateBatch: ("states", src.pools.states),
        LinkTelemetryBatch: ("records", src.pools.records),
    }[cls]
    items = array_header(n) + b"".join(bin_raw(_pick(src.rng, pool)) for _ in range(n))
    if cls is CommandBatch:
        pairs[_index(pairs, "release_s")][1] = array_header(n) + _p(msg.t_s) * n
    pairs[_index(pairs, name)][1] = items
    return Case("long", _join(pairs), cls, refuse=True)


def _over_cap(src: _Source) -> Case:
    """A valid encoding padded with junk to one byte past its type's MAX_BYTES."""
    cls = _pick(src.rng, [c for c in MESSAGE_TYPES if c.MAX_BYTES < MAX_PAYLOAD_BYTES])
    data = encode(random_message(src.rng, cls, pools=src.pools))
    pad = cls.MAX_BYTES + 1 - len(data)
    return Case("long", data + src.rng.bytes(max(pad, 1)), cls, refuse=True)


def _payload_cap(src: _Source, extra: int) -> Case:
    """A LinkControl of exactly MAX_PAYLOAD_BYTES (valid) or ``extra`` bytes more (refused):
    63 strings of 4096 characters and one that fills the rest (a str16: its size is linear)."""
    head = {"seq": _seq(src.rng), "t_s": _time(src.rng), "wall_s": _time(src.rng)}
    full = fl.MAX_SETTING_TEXT_LEN
    settings = {f"s{j:02d}": "s" * full for j in range(fl.MAX_SETTINGS - 1)}
    settings["a"] = "a" * 256
    size = len(encode(_lc(src, settings, head)))
    settings["a"] = "a" * (256 + MAX_PAYLOAD_BYTES + extra - size)
    msg = _lc(src, settings, head)
    data = encode(msg)
    assert len(data) == MAX_PAYLOAD_BYTES + extra, len(data)
    ok = len(data) <= MAX_PAYLOAD_BYTES
    return Case("long", data, LinkControl, msg if ok else None, not ok)


def _huge_header(src: _Source) -> Case:
    """A str32/bin32/array32/map32 header claiming 2**32 - 1, with a few bytes after it."""
    rng = src.rng
    code = _pick(rng, (0xDB, 0xC6, 0xDD, 0xDF, 0xC9))
    raw = bytes([code]) + b"\xff\xff\xff\xff" + rng.bytes(int(rng.integers(0, 32)))
    msg = src.message()
    pairs = _pairs(msg)
    pairs[_index(pairs, _pick(rng, _field_names(type(msg))))][1] = raw
    return Case("long", _join(pairs), type(msg), refuse=True)


def _cheap_list(src: _Source, item: bytes, entries: int) -> Case:
    """Settings lists of MAX_SETTING_LIST_LEN one-byte items (nil: refused; ints: valid)."""
    n = fl.MAX_SETTING_LIST_LEN
    head = {"seq": _seq(src.rng), "t_s": _time(src.rng), "wall_s": _time(src.rng)}
    pairs = _pairs(_lc(src, {}, head))
    raw = b"".join(_p(f"k{j}") + array_header(n) + item * n for j in range(entries))
    pairs[_index(pairs, "settings")][1] = map_header(entries) + raw
    data = _join(pairs)
    too_many = entries * n > fl.MAX_SETTING_ITEMS
    if item == b"\xc0" or len(data) > MAX_PAYLOAD_BYTES or too_many:
        return Case("long", data, LinkControl, refuse=True)
    # the ints are read back as floats: the message built from them, not its encoding
    msg = _lc(src, {f"k{j}": list(item * n) for j in range(entries)}, head)
    return Case("long", data, LinkControl, msg)


_LIST = fl.MAX_SETTING_LIST_LEN
#: kind -> (weight, how to build it)
_LONG_KINDS: dict[str, tuple[float, Callable[[_Source], Case]]] = {
    "reason 256": (3, lambda s: _long_reason(s, fl.MAX_TEXT_LEN)),
    "reason 257": (3, lambda s: _long_reason(s, fl.MAX_TEXT_LEN + 1)),
    "reason 256 x 4 bytes": (2, lambda s: _long_reason(s, fl.MAX_TEXT_LEN, "\U0001f680")),
    "reason 200k": (1, lambda s: _long_reason(s, 200_000)),
    "urdf at its cap": (0.5, lambda s: _urdf_of(s, MAX_URDF_BYTES)),
    "urdf one past": (0.5, lambda s: _urdf_of(s, MAX_URDF_BYTES + 1)),
    "setting str 4096": (2, lambda s: _setting_of(s, "t" * fl.MAX_SETTING_TEXT_LEN, True)),
    "setting str 4097": (2, lambda s: _setting_of(s, "t" * (fl.MAX_SETTING_TEXT_LEN + 1), False)),
    "setting list 8192": (1, lambda s: _setting_of(s, s.rng.random(_LIST).tolist(), True)),
    "setting list 8193": (2, lambda s: _setting_of(s, [0.5] * (_LIST + 1), False)),
    "64 settings": (2, lambda s: _many_settings(s, fl.MAX_SETTINGS)),
    "65 settings": (2, lambda s: _many_settings(s, fl.MAX_SETTINGS + 1)),
    "key 64": (2, lambda s: _key_of(s, fl.MAX_SETTING_KEY_LEN)),
    "key 65": (2, lambda s: _key_of(s, fl.MAX_SETTING_KEY_LEN + 1)),
    "1024 commands": (1, lambda s: _batch(s, CommandBatch, MAX_BATCH)),
    "1025 commands": (2, lambda s: _batch(s, CommandBatch, MAX_BATCH + 1)),
    "1025 states": (1, lambda s: _batch(s, StateBatch, MAX_BATCH + 1)),
    "65 records": (1, lambda s: _batch(s, LinkTelemetryBatch, MAX_TELEMETRY_RECORDS + 1)),
    "MAX_BYTES + 1": (4, _over_cap),
    "262144 bytes": (0.5, lambda s: _payload_cap(s, 0)),
    "262145 bytes": (0.5, lambda s: _payload_cap(s, 1)),
    "2**32 - 1 header": (4, _huge_header),
    "8192 nils": (1, lambda s: _cheap_list(s, b"\xc0", 1)),
    "8192 ints": (1, lambda s: _cheap_list(s, b"\x07", 1)),
    "31 x 8192 ints": (0.2, lambda s: _cheap_list(s, b"\x07", 31)),
}
_LONG = {k: build for k, (_, build) in _LONG_KINDS.items()}
_LONG_P = np.array([w for w, _ in _LONG_KINDS.values()]) / sum(w for w, _ in _LONG_KINDS.values())


def cases(n: int, seed: int = 0) -> Iterator[Case]:
    """``n`` fuzz inputs from a Generator seeded with ``seed`` (the same ones for a seed)."""
    src = _Source(seed)
    picks = src.rng.choice(len(CATEGORIES), size=n, p=_P)
    for k in picks:
        yield src.case(CATEGORIES[int(k)])


# --- checking and timing ------------------------------------------------------------------


def show(case: Case, expected: type[Message] | None = None, limit: int = 160) -> str:
    """The case for a failure report: category, type, ``expected``, payload hex (truncated)."""
    head = case.payload[:limit].hex()
    more = f"... ({len(case.payload)} bytes)" if len(case.payload) > limit else ""
    return (f"category {case.category}, type {case.cls.__name__}, expected="
            f"{getattr(expected, '__name__', None)}, payload {head}{more}")  # fmt: skip


class Call(NamedTuple):
    """One timed decode call.

    Attributes:
        ok: True if it returned a message, False if it raised DecodeError.
        ns: Its duration, in [ns].
        oversize: True if the message it returned encodes to more than its type's MAX_BYTES
            (its own encoding would be refused), e.g. ints in a settings list, 1 byte each on
            the wire, re-encoded as 9-byte float64.
    """

    ok: bool
    ns: int
    oversize: bool = False


def _timed(
    payload: bytes, expected: type[Message] | None, clock: Callable[[], int]
) -> tuple[int, Message | None, DecodeError | None]:
    """One decode call: (duration in [ns], the message or None, the DecodeError or None); any
    other exception propagates."""
    t0 = clock()
    try:
        msg = decode(payload, expected)
    except DecodeError as err:
        return clock() - t0, None, err
    return clock() - t0, msg, None


def run_case(
    case: Case,
    expected_mode: str = "both",
    repeat: int = 1,
    clock: Callable[[], int] = time.perf_counter_ns,
) -> list[Call]:
    """Decode ``case`` as ``expected_mode`` says and check the contract.

    Args:
        case: The input.
        expected_mode: One of :data:`EXPECTED_MODES`.
        repeat: Times each call is made; its duration is the fastest (the outcome is the same).
        clock: The clock, in [ns].

    Returns:
        The calls, in order.

    Raises:
        FuzzError: an exception other than DecodeError escaped, the safety net fired, a valid
            encoding did not decode to its message, an input known to be invalid decoded, or a
            decoded message's own encoding (within its type's cap) decodes to another.
    """
    expectations = {"both": (None, case.cls), "none": (None,), "type": (case.cls,)}
    out = []
    for expected in expectations[expected_mode]:
        try:
            dt, msg, err = _timed(case.payload, expected, clock)
            for _ in range(repeat - 1):
                dt = min(dt, _timed(case.payload, expected, clock)[0])
        except Exception as exc:
            trace = "".join(traceback.format_exception(exc))
            raise FuzzError(f"{type(exc).__name__} escaped decode: {exc}\n"
                            f"{show(case, expected)}\n{trace}") from exc  # fmt: skip
        if err is not None:
            if BUG_MARKER in str(err):
                raise FuzzError(f"the safety net fired: {err}\n{show(case, expected)}") from err
            if case.msg is not None:
                raise FuzzError(f"a valid encoding was refused: {err}\n"
                                  f"{show(case, expected)}") from err  # fmt: skip
            out.append(Call(False, dt))
            continue
        if case.refuse:
            raise FuzzError(f"an invalid input decoded: {msg!r}\n{show(case, expected)}")
        if case.msg is not None and not (type(msg) is case.cls and msg == case.msg):
            raise FuzzError(f"decoded to another message: {msg!r}\n{show(case, expected)}")
        if expected is not None and type(msg) is not expected:
            raise FuzzError(f"decoded a {type(msg).__name__}\n{show(case, expected)}")
        again = encode(msg)
        if len(again) > type(msg).MAX_BYTES:
            out.append(Call(True, dt, oversize=True))
            continue
        try:
            same = decode(again) == msg
        except DecodeError as err:
            raise FuzzError(f"its own encoding is refused: {err}\n{show(case, expected)}") from err
        if not same:
            raise FuzzError(f"its own encoding decodes to another message\n"
                            f"{show(case, expected)}")  # fmt: skip
        out.append(Call(True, dt))
    return out


def _row(name: str, inputs: int, ok: int, err: int, ns: np.ndarray) -> str:
    us = ns / 1e3
    p50, p99, p999 = np.percentile(us, [50, 99, 99.9]) if us.size else (np.nan,) * 3
    mx = us.max() if us.size else np.nan
    return (f"{name:<10} {inputs:>7} {ok + err:>7} {ok:>7} {err:>11} {p50:>8.1f} {p99:>8.1f} "
            f"{p999:>8.1f} {mx:>9.1f}")  # fmt: skip


def _positive(text: str) -> int:
    n = int(text)
    if n < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, not {n}")
    return n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--inputs", type=_positive, default=100_000, help="inputs to generate")
    ap.add_argument("--seed", type=int, default=0, help="seed of the numpy Generator")
    ap.add_argument("--expected", choices=EXPECTED_MODES, default="both",
                    help="decode with expected=None, =<the input's type>, or both")  # fmt: skip
    ap.add_argument("--repeat", type=_positive, default=1,
                    help="make each call R times and keep the fastest time (on a loaded machine "
                         "one timing includes the scheduler's preemptions)")  # fmt: skip
    args = ap.parse_args()
    print(f"machine: {platform.machine()}, {os.cpu_count()} CPUs, {platform.platform()}, "
          f"Python {platform.python_version()}, numpy {np.__version__}, "
          f"msgpack {'.'.join(map(str, msgpack.version))}")  # fmt: skip
    print(f"load average at start: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print(f"inputs {args.inputs}, seed {args.seed}, expected {args.expected}, "
          f"repeat {args.repeat} (each call's time: the fastest of {args.repeat})")  # fmt: skip
    inputs = dict.fromkeys(CATEGORIES, 0)
    ok = dict.fromkeys(CATEGORIES, 0)
    err = dict.fromkeys(CATEGORIES, 0)
    times: dict[str, list[int]] = {c: [] for c in CATEGORIES}
    sized: list[tuple[int, int]] = []  # (payload size, ns) of every call
    slowest: list[tuple[int, str]] = []
    oversize = 0
    t_wall = time.perf_counter()
    for case in cases(args.inputs, args.seed):
        try:
            calls = run_case(case, args.expected, args.repeat)
        except FuzzError as failure:
            print(f"FAIL: {failure}", file=sys.stderr)
            sys.exit(1)
        c = case.category
        inputs[c] += 1
        for good, ns, over in calls:
            oversize += over
            ok[c] += good
            err[c] += not good
            times[c].append(ns)
            sized.append((len(case.payload), ns))
            if len(slowest) < 5 or ns > slowest[-1][0]:
                slowest.append((ns, f"{c}, {len(case.payload)} bytes, "
                                    f"{'ok' if good else 'DecodeError'}, "
                                    f"{case.payload[:24].hex()}"))  # fmt: skip
                slowest = sorted(slowest, reverse=True)[:5]
    wall = time.perf_counter() - t_wall
    print(f"{'category':<10} {'inputs':>7} {'calls':>7} {'ok':>7} {'DecodeError':>11} "
          f"{'p50 µs':>8} {'p99 µs':>8} {'p99.9 µs':>8} {'max µs':>9}")  # fmt: skip
    arrays = {c: np.array(times[c], dtype=np.int64) for c in CATEGORIES}
    for c in CATEGORIES:
        print(_row(c, inputs[c], ok[c], err[c], arrays[c]))
    every = np.concatenate(list(arrays.values()))
    print(_row("all", sum(inputs.values()), sum(ok.values()), sum(err.values()), every))
    # By payload size: every type but LinkControl, the lockstep batches and PlantModel is under
    # 2 KiB (their MAX_BYTES; the plant's command gate refuses more than 256 bytes unread).
    by_size, flat = np.array(sized, dtype=np.int64).reshape(-1, 2).T
    print(f"{'payload':<17} {'calls':>7} {'p50 µs':>8} {'p99 µs':>8} {'p99.9 µs':>8} {'max µs':>9}")
    for label, lo, hi in (("<= 256 B", 0, 256), ("257 B - 2 KiB", 257, 2048),
                          ("> 2 KiB", 2049, 1 << 40)):  # fmt: skip
        m = (by_size >= lo) & (by_size <= hi)
        if m.any():
            q = np.percentile(flat[m], [50, 99, 99.9]) / 1e3
            print(f"{label:<17} {int(m.sum()):>7} {q[0]:>8.1f} {q[1]:>8.1f} {q[2]:>8.1f} "
                  f"{flat[m].max() / 1e3:>9.1f}")  # fmt: skip
    over_ms = int((every > 1_000_000).sum())
    print(f"calls over 50 µs: {int((every > THRESHOLD_US * 1e3).sum())}, over 1 ms: {over_ms}")
    for ns, what in slowest:
        print(f"  slow: {ns / 1e3:9.1f} µs  {what}")
    print(f"decoded messages whose own encoding exceeds their type's MAX_BYTES: {oversize}")
    print(f"load average at end: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print(f"wall time: {wall:.1f} s (generating, checking and decoding)")
    p99 = float(np.percentile(every, 99)) / 1e3
    small = flat[by_size <= 2048]
    p99_small = float(np.percentile(small, 99)) / 1e3 if small.size else float("nan")
    print(f"p99 <= {THRESHOLD_US:g} µs: all inputs {'yes' if p99 <= THRESHOLD_US else 'no'} "
          f"({p99:.1f} µs); payloads <= 2 KiB {'yes' if p99_small <= THRESHOLD_US else 'no'} "
          f"({p99_small:.1f} µs)")  # fmt: skip


if __name__ == "__main__":
    main()
