"""The link's impairment settings as one frozen, validated value, and the registry of kinds.

:data:`KINDS` is the one registry of impairment kinds: family (``profile``, ``jitter``,
``loss``) -> ``kind`` -> value class. It is read off the type unions ``DelayProfile``,
``Jitter`` and ``LossModel``, so a new kind is added by writing its class and naming it in its
family's union; :class:`LinkConfig`'s type checks and the text form's keys derive from it.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import get_args

from teleop.errors import ConfigError
from teleop.link.jitter import Jitter, NoJitter
from teleop.link.loss import LossModel, NoLoss
from teleop.link.profiles import ConstantDelay, DelayProfile
from teleop.link.validate import probability


def _by_kind(union: object) -> Mapping[str, type]:
    return MappingProxyType({cls.kind: cls for cls in get_args(union)})


KINDS: Mapping[str, Mapping[str, type]] = MappingProxyType(
    {
        "profile": _by_kind(DelayProfile),
        "jitter": _by_kind(Jitter),
        "loss": _by_kind(LossModel),
    }
)
"""family -> kind -> value class, e.g. ``KINDS["jitter"]["normal"] is NormalJitter``."""


@dataclass(frozen=True)
class LinkConfig:
    """Everything that shapes one direction of the link.

    Attributes:
        profile: Base delay d(t) (see :mod:`teleop.link.profiles`).
        jitter: Random delay added to d(t) (see :mod:`teleop.link.jitter`).
        loss: Loss model (see :mod:`teleop.link.loss`).
        dup_p: Probability in [0, 1] that a delivered message is duplicated once.
        reorder: False (default): FIFO, no message is released before one submitted earlier.
            True: each message is released at its send time plus its own chosen delay, so
            later messages may overtake earlier ones.
    """

    profile: DelayProfile = field(default_factory=ConstantDelay)
    jitter: Jitter = field(default_factory=NoJitter)
    loss: LossModel = field(default_factory=NoLoss)
    dup_p: float = 0.0
    reorder: bool = False

    def __post_init__(self) -> None:
        for family, classes in KINDS.items():
            value = getattr(self, family)
            if not isinstance(value, tuple(classes.values())):
                raise ConfigError(
                    family, value, f"must be a {family} of a kind in {sorted(classes)}"
                )
        object.__setattr__(self, "dup_p", probability("dup_p", self.dup_p))
        if not isinstance(self.reorder, bool):
            raise ConfigError("reorder", self.reorder, "must be a bool")
