"""The link's impairment settings as one frozen, validated value."""

from __future__ import annotations

from dataclasses import dataclass, field

from teleop.errors import ConfigError
from teleop.link._checks import probability
from teleop.link.jitter import (
    Jitter,
    LognormalJitter,
    NoJitter,
    NormalJitter,
    ParetoJitter,
    UniformJitter,
)
from teleop.link.loss import BernoulliLoss, GilbertElliottLoss, LossModel, NoLoss
from teleop.link.profiles import (
    ConstantDelay,
    DelayProfile,
    RampDelay,
    SinusoidDelay,
    StepsDelay,
    TraceDelay,
)

PROFILE_TYPES = (ConstantDelay, StepsDelay, RampDelay, SinusoidDelay, TraceDelay)
JITTER_TYPES = (NoJitter, UniformJitter, NormalJitter, LognormalJitter, ParetoJitter)
LOSS_TYPES = (NoLoss, BernoulliLoss, GilbertElliottLoss)


@dataclass(frozen=True)
class LinkConfig:
    """Everything that shapes one direction of the link.

    Attributes:
        profile: Base delay d(t) (see :mod:`teleop.link.profiles`).
        jitter: Random delay added to d(t) (see :mod:`teleop.link.jitter`).
        loss: Loss model (see :mod:`teleop.link.loss`).
        dup_p: Probability in [0, 1] that a delivered message is duplicated once.
        reorder: False (default): FIFO, no message is released before one submitted earlier.
            True: each message is released at its send time plus its own realized delay, so
            later messages may overtake earlier ones.
    """

    profile: DelayProfile = field(default_factory=ConstantDelay)
    jitter: Jitter = field(default_factory=NoJitter)
    loss: LossModel = field(default_factory=NoLoss)
    dup_p: float = 0.0
    reorder: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.profile, PROFILE_TYPES):
            raise ConfigError("profile", self.profile, "must be a delay profile")
        if not isinstance(self.jitter, JITTER_TYPES):
            raise ConfigError("jitter", self.jitter, "must be a jitter distribution")
        if not isinstance(self.loss, LOSS_TYPES):
            raise ConfigError("loss", self.loss, "must be a loss model")
        object.__setattr__(self, "dup_p", probability("dup_p", self.dup_p))
        if not isinstance(self.reorder, bool):
            raise ConfigError("reorder", self.reorder, "must be a bool")
