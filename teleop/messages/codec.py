"""msgpack encoding of the wire messages, schema version 2.

A payload is one msgpack map with string keys: ``"v"`` (the schema version, the integer 2),
``"type"`` (the type tag, e.g. ``"torque_command"``), and one key per message field, named as
the field. Vectors are msgpack bin of 56 bytes: seven little-endian float64. Every float is a
msgpack float64. The full layout is in ``teleop/messages/SCHEMA.md``.

:func:`decode` is strict: unknown keys, missing keys, duplicate keys, trailing bytes, another
version, a bool where a number belongs, NaN or inf, a msgpack float32 (a Unix time in float32
has 128-s steps), an ext type, nesting deeper than the schema's, and payloads over the type's
size cap (``MAX_BYTES``: 256 bytes for a TorqueCommand) or 256 KiB are all rejected, with
:class:`~teleop.errors.DecodeError` and nothing else, whatever the bytes.

Its work is bounded: the size caps come first (a TorqueCommand expected is refused by its length
alone); the top-level map is read one entry at a time and each value's msgpack type tag is
checked before the value is unpacked (a list where a number belongs is refused unread, unknown
keys too); the only containers, in the fields ``settings``, ``release_s``, ``commands`` and
``states``, are walked without recursion, at most two levels deep, before they are unpacked; and
error messages describe values in at most ~80 characters (:func:`teleop.messages.fields.describe`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import fields
from types import MappingProxyType
from typing import TypeVar, overload

import msgpack
import numpy as np

from teleop.errors import DecodeError
from teleop.messages import fields as f
from teleop.messages.schema import MAX_BATCH, MESSAGE_TYPES, Message

SCHEMA_VERSION = 2
"""The ``"v"`` field of every payload this module writes and the only one it reads (version 1
had no ``plant_status.future`` and allowed float32)."""

ENCODING = "application/msgpack"
"""The Zenoh encoding string to ``put`` payloads with."""

MAX_PAYLOAD_BYTES = 262144
"""Longest payload :func:`decode` unpacks (bounds the work a hostile payload costs); every
message but a LinkControl with long list settings, a batch and a PlantModel (the URDF text) is
under 2 KiB (the types' ``MAX_BYTES``)."""

MAX_ENTRIES = 32
"""Most entries the top-level map may have (the largest type has 16)."""

MAX_NESTING = 2
"""How deep containers may nest inside a field: ``settings`` map → list of numbers."""

_BY_TAG = MappingProxyType({cls.TYPE: cls for cls in MESSAGE_TYPES})
_FIELDS = MappingProxyType({cls: tuple(x.name for x in fields(cls)) for cls in MESSAGE_TYPES})
_HEADER = ("v", "type")
_KNOWN = frozenset(_HEADER).union(*_FIELDS.values())
#: The fields whose value is a container, and which container.
_CONTAINERS = {"settings": "map", "release_s": "array", "commands": "array", "states": "array",
               "records": "array"}  # fmt: skip
_MAX_ITEMS = max(f.MAX_SETTING_ITEMS, MAX_BATCH)  # most array items in one field
#: What a field refused for holding a container must be instead.
_SHAPE = MappingProxyType(
    {
        name: f"must be msgpack bin of {f.NQ * 8} bytes"
        for cls in MESSAGE_TYPES
        for name in cls.VECTORS
    }
    | {name: f"must be a msgpack {kind}" for name, kind in _CONTAINERS.items()}
)
_BUG = "internal decoder error (please report)"  # the safety net below must never fire
_FLOAT32 = 0xCA
_FLOAT64 = 0xCB


def _kinds() -> tuple[str, ...]:
    """The msgpack type of each first byte (the msgpack spec's format table)."""
    kind = ["?"] * 256
    for t in (*range(0x00, 0x80), *range(0xE0, 0x100), *range(0xCC, 0xD4)):
        kind[t] = "int"
    for t in (*range(0xA0, 0xC0), 0xD9, 0xDA, 0xDB):
        kind[t] = "str"
    for t in (*range(0x90, 0xA0), 0xDC, 0xDD):
        kind[t] = "array"
    for t in (*range(0x80, 0x90), 0xDE, 0xDF):
        kind[t] = "map"
    for t in (0xC4, 0xC5, 0xC6):
        kind[t] = "bin"
    for t in (0xC7, 0xC8, 0xC9, *range(0xD4, 0xD9)):
        kind[t] = "ext"
    kind[0xC0], kind[0xC2], kind[0xC3] = "nil", "bool", "bool"
    kind[_FLOAT32], kind[_FLOAT64] = "float32", "float64"
    kind[0xC1] = "never-used tag 0xc1"
    return tuple(kind)


_KIND = _kinds()
#: First bytes a top-level key may have: a str or bin of at most 255 bytes.
_KEY_TAG = tuple(0xA0 <= t <= 0xBF or t in (0xD9, 0xC4) for t in range(256))
#: First bytes of a value that needs a look before it is unpacked: a container, an ext, the
#: unused tag, a float32.
_SPECIAL = tuple(_KIND[t] in ("array", "map", "ext", "float32") or t == 0xC1 for t in range(256))
#: Bytes of a fixed-size scalar, by first byte (0 for the others).
_FIXED = tuple(
    1 if t < 0x80 or t >= 0xE0 or t in (0xC0, 0xC2, 0xC3)
    else {0xCC: 2, 0xD0: 2, 0xCD: 3, 0xD1: 3, 0xCE: 5, 0xD2: 5, 0xCA: 5, 0xCF: 9, 0xD3: 9,
          0xCB: 9}.get(t, 0)
    for t in range(256)
)  # fmt: skip

M = TypeVar("M", bound=Message)
R = TypeVar("R")


def encode(msg: Message) -> bytes:
    """Serialize a message to its msgpack payload.

    Args:
        msg: Any message of :data:`~teleop.messages.schema.MESSAGE_TYPES`.

    Returns:
        The payload bytes; ``decode(encode(msg)) == msg``, vectors bit-exact.

    Raises:
        TypeError: if ``msg`` is not a message.
    """
    cls = type(msg)
    if cls not in _FIELDS:
        raise TypeError(f"not a teleop message: {cls.__name__}")
    body: dict[str, object] = {"v": SCHEMA_VERSION, "type": cls.TYPE}
    for name in _FIELDS[cls]:
        value = getattr(msg, name)
        if name in cls.VECTORS:
            value = np.asarray(value, "<f8").tobytes()
        elif isinstance(value, MappingProxyType):  # LinkControl.settings
            value = {k: list(v) if isinstance(v, tuple) else v for k, v in value.items()}
        body[name] = value
    return msgpack.packb(body, use_bin_type=True)


@overload
def decode(payload: bytes, expected: None = None) -> Message: ...
@overload
def decode(payload: bytes, expected: type[M]) -> M: ...
def decode(payload: bytes, expected: type[Message] | None = None) -> Message:
    """Parse and validate a payload.

    Args:
        payload: The msgpack bytes (``bytes``, ``bytearray`` or ``memoryview``), e.g.
            ``sample.payload.to_bytes()``.
        expected: If given, the message type the payload must hold.

    Returns:
        The validated message. Its vectors are read-only float64 copies that share no memory
        with ``payload``.

    Raises:
        DecodeError: for any payload that is not a valid message of SCHEMA_VERSION (of type
            ``expected``, if given). Nothing else is raised for any bytes whatsoever.
        TypeError: if ``expected`` is not a message type (a programming error).
    """
    return _checked(payload, expected, _from_body)


def decode_seq(payload: bytes, expected: type[Message]) -> int:
    """The ``seq`` of a payload that must hold a message of type ``expected``, for a forwarder
    that reads nothing else of it (the link): every check of :func:`decode` on the bytes, the
    map, the version, the type and the set of fields, and on ``seq``, but the message is not
    built, so its other fields' values are not checked. Whoever acts on the message decodes
    it.

    Raises:
        DecodeError: for any payload :func:`decode` refuses on those checks; nothing else.
        TypeError: if ``expected`` is not a message type (a programming error).
    """
    if expected not in _FIELDS:
        raise TypeError(f"expected must be a message type, not {expected!r}")
    return _checked(payload, expected, _seq_of_body)


def _checked(
    payload: bytes,
    expected: type[Message] | None,
    read: Callable[[dict[str, object], list[str], int, type[Message] | None], R],
) -> R:
    """``read(body, float32, size, expected)`` of the payload's map, after the size checks,
    with :func:`decode`'s contract: DecodeError and nothing else, whatever the bytes."""
    if expected is not None and expected not in _FIELDS:
        raise TypeError(f"expected must be a message type, not {expected!r}")
    if not isinstance(payload, bytes | bytearray | memoryview):
        raise f.fail("payload", payload, "must be bytes")
    try:
        size = memoryview(payload).nbytes
    except (TypeError, ValueError):  # a released memoryview
        raise f.fail("payload", payload, "must be readable bytes") from None
    cap = MAX_PAYLOAD_BYTES if expected is None else expected.MAX_BYTES
    if size > cap:
        what = "" if expected is None else f" for a {expected.TYPE}"
        raise DecodeError(f"payload of {size} bytes: must be at most {cap}{what}")
    data = payload if isinstance(payload, bytes) else bytes(payload)
    try:
        body, float32 = _read_map(data)
        return read(body, float32, size, expected)
    except DecodeError:
        raise
    except Exception as exc:  # keep the contract even if a check has a bug; tests assert never
        raise DecodeError(f"{_BUG}: {type(exc).__name__}: {f.describe(str(exc))}") from exc


def _unique_map(pairs: list[tuple[object, object]]) -> dict[object, object]:
    body = dict(pairs)
    if len(body) != len(pairs):  # different parsers keep different copies: refuse to pick
        raise ValueError("duplicate map key")
    return body


def _not_msgpack(why: str) -> DecodeError:
    return DecodeError(f"payload is not one msgpack map: {why}")


def _refuse(name: str, what: str, requirement: str) -> DecodeError:
    """The error for a value refused by its msgpack type, before it is unpacked."""
    return DecodeError(f"{name}=<msgpack {what}>: {requirement}")


def _read_map(data: bytes) -> tuple[dict[str, object], list[str]]:
    """The top-level map, checked entry by entry as it is read, and the keys whose value is a
    msgpack float32 (refused once the type is known, naming the field).

    Raises:
        DecodeError: not one map of at most MAX_ENTRIES string keys, known to the schema, with
            no duplicate, no container where the schema has none, nothing after it.
    """
    end = len(data)
    if not end:
        raise _not_msgpack("empty")
    if _KIND[data[0]] != "map":
        raise _refuse("payload", _KIND[data[0]], "must be a msgpack map")
    unpacker = msgpack.Unpacker(
        None,
        raw=False,
        max_buffer_size=end,
        max_array_len=_MAX_ITEMS,
        max_map_len=max(MAX_ENTRIES, f.MAX_SETTINGS),
        object_pairs_hook=_unique_map,
    )
    unpacker.feed(data)
    body: dict[str, object] = {}
    float32: list[str] = []
    key: object = None
    try:
        n = unpacker.read_map_header()
        if n > MAX_ENTRIES:
            raise _refuse("payload", f"map of {n} entries", f"must have <= {MAX_ENTRIES}")
        for _ in range(n):
            key, at = None, unpacker.tell()
            if at < end and not _KEY_TAG[data[at]]:
                raise _refuse("payload key", _KIND[data[at]], "must be a short string")
            key = unpacker.unpack()
            if key.__class__ is not str:
                raise f.fail("payload key", key, "must be a string")
            if key in body:
                raise _not_msgpack(f"duplicate key {f.describe(key)}")
            if key not in _KNOWN:
                raise f.fail("unknown field(s)", [key], f"not in schema version {SCHEMA_VERSION}")
            at = unpacker.tell()
            if at < end:
                tag = data[at]
                if _SPECIAL[tag]:
                    if tag == _FLOAT32:
                        float32.append(key)
                    else:
                        _check_container(data, at, key)
            body[key] = unpacker.unpack()
    except DecodeError:
        raise
    except Exception as exc:  # msgpack raises many types (ValueError, OutOfData, StackError...)
        where = "" if key is None else f"at {f.describe(key)}: "
        raise _not_msgpack(f"{where}{type(exc).__name__}: {f.describe(str(exc))}") from None
    if (at := unpacker.tell()) != end:
        raise _not_msgpack(f"{end - at} trailing bytes")
    return body, float32


def _check_container(data: bytes, at: int, key: str) -> None:
    """A field's value that is a container, an ext or the unused tag: walk it or refuse it."""
    kind = _KIND[data[at]]
    want = _CONTAINERS.get(key)
    if kind in ("array", "map") and kind != want:
        raise _refuse(key, kind, _SHAPE.get(key, "must be one value, not a container"))
    if kind == want:
        _walk(data, at, key)
    else:
        raise _refuse(key, kind, "must be a value of the schema")


def _length(data: bytes, at: int, size: int) -> int:
    if at + 1 + size > len(data):
        raise _not_msgpack("truncated")
    return int.from_bytes(data[at + 1 : at + 1 + size], "big")


def _walk(data: bytes, at: int, name: str) -> None:
    """Check the container value at ``data[at]`` before it is unpacked, without recursion: at
    most MAX_NESTING containers deep, at most _MAX_ITEMS array items in all, no float32 and no
    ext (so a hostile field costs at most a bounded walk, whatever it claims).

    An array whose items are all float64 (a list of times, a delay trace), or all one-byte ints,
    is checked at once.
    """
    stack: list[int] = []  # items left at each open level
    left = 1
    items = 0  # array items seen so far in this field
    end = len(data)
    while True:
        while left == 0:
            if not stack:
                return
            left = stack.pop()
        left -= 1
        if at >= end:
            raise _not_msgpack("truncated")
        tag = data[at]
        kind = _KIND[tag]
        if size := _FIXED[tag]:
            if tag == _FLOAT32:
                raise _refuse(name, "float32", "floats must be msgpack float64")
            at += size
        elif kind in ("str", "bin"):
            if tag >= 0xA0 and tag <= 0xBF:
                at += 1 + (tag & 0x1F)
            else:
                width = {0xD9: 1, 0xC4: 1, 0xDA: 2, 0xC5: 2, 0xDB: 4, 0xC6: 4}[tag]
                at += 1 + width + _length(data, at, width)
        elif kind in ("array", "map"):
            if tag in (0xDC, 0xDE):
                n, head = _length(data, at, 2), 3
            elif tag in (0xDD, 0xDF):
                n, head = _length(data, at, 4), 5
            else:
                n, head = tag & 0x0F, 1
            limit = _MAX_ITEMS if kind == "array" else f.MAX_SETTINGS
            if n > limit:
                raise _refuse(name, f"{kind} of {n} items", f"must have <= {limit}")
            if kind == "array" and (items := items + n) > _MAX_ITEMS:
                raise _refuse(
                    name, f"arrays of {items}+ items", f"must have <= {_MAX_ITEMS} in all"
                )
            if len(stack) >= MAX_NESTING:
                raise _refuse(name, kind, f"containers must nest <= {MAX_NESTING} deep")
            at += head
            if kind == "array" and data[at : at + 9 * n : 9] == b"\xcb" * n:
                at += 9 * n  # all float64: the common case, checked in one slice
                continue
            if kind == "array" and n and len(run := data[at : at + n]) == n and max(run) < 0x80:
                at += n  # all small non-negative ints (one byte each): checked at once
                continue
            stack.append(left)
            left = n if kind == "array" else 2 * n
        else:
            raise _refuse(name, kind, "must be a value of the schema")


def _message_type(
    body: dict[str, object], float32: list[str], size: int, expected: type[Message] | None
) -> type[Message]:
    """The message type of a map: its version, type tag, size cap, set of fields and the absence
    of float32 checked."""
    version = body.get("v")
    if not (type(version) is int and version == SCHEMA_VERSION):  # type(): True == 1
        raise f.fail("v", version, f"schema version must be {SCHEMA_VERSION}")
    tag = body.get("type")
    cls = _BY_TAG.get(tag) if isinstance(tag, str) else None
    if cls is None:
        raise f.fail("type", tag, f"must be one of {tuple(_BY_TAG)}")
    if expected is not None and cls is not expected:
        raise f.fail("type", tag, f"expected {expected.TYPE!r}")
    if size > cls.MAX_BYTES:
        raise DecodeError(f"{tag}: payload of {size} bytes: must be at most {cls.MAX_BYTES}")
    names = _FIELDS[cls]
    missing = [name for name in names if name not in body]
    if missing:
        raise DecodeError(f"{tag}: missing field(s) {missing}")
    unknown = [key for key in body if key not in names and key not in _HEADER]
    if unknown:
        raise f.fail(f"{tag}: unknown field(s)", unknown, f"not in schema version {SCHEMA_VERSION}")
    if float32:
        name = float32[0]
        raise f.fail(name, body[name], "must be a msgpack float64 or int, not float32 (a "
                     "float32 Unix time has 128-s steps)")  # fmt: skip
    return cls


def _seq_of_body(
    body: dict[str, object], float32: list[str], size: int, expected: type[Message] | None
) -> int:
    _message_type(body, float32, size, expected)
    return f.seq("seq", body["seq"])


def _from_body(
    body: dict[str, object], float32: list[str], size: int, expected: type[Message] | None
) -> Message:
    cls = _message_type(body, float32, size, expected)
    names = _FIELDS[cls]
    values = {}
    for name in names:
        value = body[name]
        if name in cls.VECTORS:
            value = f.vector_from_wire(name, value)
        values[name] = value
    return cls(**values)
