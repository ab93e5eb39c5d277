"""msgpack encoding of the wire messages, schema version 1.

A payload is one msgpack map with string keys: ``"v"`` (the schema version, the integer 1),
``"type"`` (the type tag, e.g. ``"torque_command"``), and one key per message field, named as
the field. Vectors are msgpack bin of 56 bytes: seven little-endian float64. The full layout is
in ``teleop/messages/SCHEMA.md``.

:func:`decode` is strict: unknown keys, missing keys, duplicate keys, trailing bytes, another
version, a bool where a number belongs, NaN or inf, and payloads over 256 KiB are all rejected,
with :class:`~teleop.errors.DecodeError` and nothing else, whatever the bytes.
"""

from __future__ import annotations

from dataclasses import fields
from types import MappingProxyType
from typing import TypeVar, overload

import msgpack
import numpy as np

from teleop.errors import DecodeError
from teleop.messages import fields as f
from teleop.messages.schema import MESSAGE_TYPES, Message

SCHEMA_VERSION = 1
"""The ``"v"`` field of every payload this module writes and the only one it reads."""

ENCODING = "application/msgpack"
"""The Zenoh encoding string to ``put`` payloads with."""

MAX_PAYLOAD_BYTES = 262144
"""Longest payload :func:`decode` unpacks (bounds the work a hostile payload costs); every
message but a LinkControl with long list settings is under 400 bytes."""

_BY_TAG = MappingProxyType({cls.TYPE: cls for cls in MESSAGE_TYPES})
_FIELDS = MappingProxyType({cls: tuple(x.name for x in fields(cls)) for cls in MESSAGE_TYPES})
_HEADER = ("v", "type")
_BUG = "internal decoder error (please report)"  # the safety net below must never fire

M = TypeVar("M", bound=Message)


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
        DecodeError: for any payload that is not a valid version-1 message (of type
            ``expected``, if given). Nothing else is raised for any bytes whatsoever.
        TypeError: if ``expected`` is not a message type (a programming error).
    """
    if expected is not None and expected not in _FIELDS:
        raise TypeError(f"expected must be a message type, not {expected!r}")
    if not isinstance(payload, bytes | bytearray | memoryview):
        raise f.fail("payload", payload, "must be bytes")
    try:
        size = memoryview(payload).nbytes
    except (TypeError, ValueError):  # a released memoryview
        raise f.fail("payload", payload, "must be readable bytes") from None
    if size > MAX_PAYLOAD_BYTES:
        raise DecodeError(f"payload of {size} bytes: must be at most {MAX_PAYLOAD_BYTES}")
    try:
        body = msgpack.unpackb(payload, raw=False, object_pairs_hook=_unique_map)
    except Exception as exc:  # msgpack raises many types (ValueError, TypeError, StackError...)
        raise DecodeError(
            f"payload is not one msgpack value ({type(exc).__name__}: {exc})"
        ) from exc
    try:
        return _from_body(body, expected)
    except DecodeError:
        raise
    except Exception as exc:  # keep the contract even if a check has a bug; tests assert never
        raise DecodeError(f"{_BUG}: {type(exc).__name__}: {exc}") from exc


def _unique_map(pairs: list[tuple[object, object]]) -> dict[object, object]:
    body = dict(pairs)
    if len(body) != len(pairs):  # different parsers keep different copies: refuse to pick
        raise ValueError("duplicate map key")
    return body


def _from_body(body: object, expected: type[Message] | None) -> Message:
    if not isinstance(body, dict):
        raise f.fail("payload", body, "must be a msgpack map")
    version = body.get("v")
    if not (type(version) is int and version == SCHEMA_VERSION):  # type(): True == 1
        raise f.fail("v", version, f"schema version must be {SCHEMA_VERSION}")
    tag = body.get("type")
    cls = _BY_TAG.get(tag) if isinstance(tag, str) else None
    if cls is None:
        raise f.fail("type", tag, f"must be one of {tuple(_BY_TAG)}")
    if expected is not None and cls is not expected:
        raise f.fail("type", tag, f"expected {expected.TYPE!r}")
    names = _FIELDS[cls]
    missing = [name for name in names if name not in body]
    if missing:
        raise DecodeError(f"{tag}: missing field(s) {missing}")
    unknown = [key for key in body if key not in names and key not in _HEADER]
    if unknown:
        raise f.fail(f"{tag}: unknown field(s)", unknown, "not in schema version 1")
    values = {}
    for name in names:
        value = body[name]
        if name in cls.VECTORS:
            value = f.vector_from_wire(name, value)
        values[name] = value
    return cls(**values)
