"""Zenoh's errors as the one line a process prints (its Rust core writes several, with paths).

Zenoh reports a bad configuration as, for example, six lines of a parser's caret diagram ending
in ``at /root/.cargo/git/checkouts/.../zenoh-config/src/lib.rs:1486.``, or as a Rust ``Debug``
dump (``JSON error: Message { msg: "...", location: Some(Location { line: 1, column: 70 }) }``).
:func:`zenoh_error_line` keeps what the user needs, the message and where in their file, on one
line; :func:`one_line_errors` applies it to every TeleopError raised inside a ``with`` block (the
processes wrap the opening of their session with it).
"""

from __future__ import annotations

import contextlib
import re
from collections.abc import Iterator

from teleop.errors import TeleopError

_RUST_SOURCE = re.compile(r"\s+at\s+\S+\.rs:\d+\.?")
_SERDE = re.compile(
    r"(?:JSON error: |Json5Err\()?Message \{ msg: \"(?P<msg>(?:[^\"\\]|\\.)*)\", location: "
    r"(?:Some\(Location \{ line: (?P<line>\d+), column: (?P<col>\d+) \}\)|None) \}\)?"
)
_PEST_AT = re.compile(r"-->\s*(?P<line>\d+):(?P<col>\d+)")
_PEST_MSG = re.compile(r"^\s*= (?P<msg>.+)$", re.M)
_STR = re.compile(r"Str\(\"(?P<msg>(?:[^\"\\]|\\.)*)\"\)")


def _position(line: str | None, col: str | None) -> str:
    return "" if line is None else f" (line {line}, column {col})"


def zenoh_error_line(text: str) -> str:
    """``text`` (a Zenoh error, or a message that quotes one) as one line.

    Rust source locations are dropped; a serde ``Message { msg, location }`` becomes its
    message and position; a pest parser diagram (``--> 1:17`` ... ``= expected ...``) becomes
    ``expected ... (line 1, column 17)``; the remaining line breaks become spaces.
    """
    text = _RUST_SOURCE.sub("", text)
    text = _SERDE.sub(lambda m: m["msg"] + _position(m["line"], m["col"]), text)
    at = _PEST_AT.search(text)
    msgs = _PEST_MSG.findall(text) if at is not None else []
    if at is not None and msgs:
        text = f"{text[: at.start()].rstrip()} {msgs[-1].strip()}"
        text += _position(at["line"], at["col"])
    text = _STR.sub(lambda m: m["msg"], text)
    return " ".join(text.split())


@contextlib.contextmanager
def one_line_errors() -> Iterator[None]:
    """Re-raise a TeleopError from the block whose text spans lines or quotes Rust sources as
    a TeleopError of one line (:func:`zenoh_error_line`); other errors pass unchanged."""
    try:
        yield
    except TeleopError as exc:
        text = str(exc)
        if "\n" not in text and ".rs:" not in text and "Message {" not in text:
            raise
        raise TeleopError(zenoh_error_line(text)) from None
