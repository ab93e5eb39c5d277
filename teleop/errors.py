"""The project's exceptions: one base class, subclasses that carry the offending values.

Every error that can reach a user derives from :class:`TeleopError`; process ``main()``s catch
it and print its message on one line (see :mod:`teleop.cli`).
"""

from __future__ import annotations


class TeleopError(Exception):
    """Base class of every error the project raises on purpose."""


class ConfigError(TeleopError, ValueError):
    """A configuration value is out of its valid range.

    Attributes:
        field: Name of the offending field.
        value: The offending value.
    """

    def __init__(self, field: str, value: object, requirement: str) -> None:
        self.field = field
        self.value = value
        self.requirement = requirement
        super().__init__(f"{field}={value!r}: {requirement}")


class TrajectoryError(TeleopError, ValueError):
    """A reference trajectory is malformed or infeasible for the arm."""


class DecodeError(TeleopError, ValueError):
    """A wire message failed validation; the message names the field."""
