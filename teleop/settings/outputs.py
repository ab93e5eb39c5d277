"""Output files checked at start, so that a run does not fail at exit with its results unsaved."""

from __future__ import annotations

import tempfile
from pathlib import Path

from teleop.errors import ConfigError


def check_writable(path: Path | None, flag: str) -> None:
    """Fail now if ``path`` could not be written later: its folder cannot be made or written to
    (a probe file is created in it and removed), or it is a folder. None: nothing to check.

    Raises:
        ConfigError: naming ``flag``.
    """
    if path is None:
        return
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(flag, str(path), f"cannot create its folder: {exc.strerror}") from None
    if path.is_dir():
        raise ConfigError(flag, str(path), "is a folder, not a file")
    try:
        with tempfile.NamedTemporaryFile(dir=path.parent, prefix=".probe-"):
            pass
    except OSError as exc:
        raise ConfigError(flag, str(path), f"cannot write in its folder: {exc.strerror}") from None
