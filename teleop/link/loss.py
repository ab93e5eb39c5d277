"""Message loss: none, Bernoulli, or the two-state Gilbert–Elliott Markov chain.

The loss state is explicit: :func:`loss_step` takes the current chain state and two uniform
variates and returns whether the message is lost and the next state. The state advances once
per submitted message: the message is lost with the loss probability of the current state, then
the chain moves (Good → Bad with p_good_to_bad, Bad → Good with p_bad_to_good).

For the Gilbert–Elliott chain the stationary probability of Bad is
p_good_to_bad / (p_good_to_bad + p_bad_to_good), and with loss_in_good = 0, loss_in_bad = 1 the
loss bursts are geometric with mean length 1 / p_bad_to_good messages.

Each class's ``kind`` names it and ``KEY_PREFIX`` + a field name is that field's key in the
text form (``ge_p_good_to_bad``), which :mod:`teleop.settings.link` derives from them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from teleop.link.validate import probability


@dataclass(frozen=True)
class NoLoss:
    """Every message gets through."""

    kind: ClassVar[str] = "none"
    KEY_PREFIX: ClassVar[str] = "loss_"


@dataclass(frozen=True)
class BernoulliLoss:
    """Each message is lost independently with probability ``p``.

    Attributes:
        p: Loss probability in [0, 1].
    """

    kind: ClassVar[str] = "bernoulli"
    KEY_PREFIX: ClassVar[str] = "loss_"
    p: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "p", probability("p", self.p))


@dataclass(frozen=True)
class GilbertElliottLoss:
    """Two-state Markov loss (bursty), the chain starting in Good.

    Attributes:
        p_good_to_bad: Per-message probability of moving Good → Bad, in [0, 1].
        p_bad_to_good: Per-message probability of moving Bad → Good, in [0, 1].
        loss_in_good: Loss probability while Good, in [0, 1].
        loss_in_bad: Loss probability while Bad, in [0, 1].
    """

    kind: ClassVar[str] = "gilbert_elliott"
    KEY_PREFIX: ClassVar[str] = "ge_"
    p_good_to_bad: float
    p_bad_to_good: float
    loss_in_good: float = 0.0
    loss_in_bad: float = 1.0

    def __post_init__(self) -> None:
        for name in ("p_good_to_bad", "p_bad_to_good", "loss_in_good", "loss_in_bad"):
            object.__setattr__(self, name, probability(name, getattr(self, name)))


LossModel = NoLoss | BernoulliLoss | GilbertElliottLoss
"""Any loss model."""


def loss_step(model: LossModel, bad: bool, u_loss: float, u_transition: float) -> tuple[bool, bool]:
    """Decide one message's loss and advance the chain.

    Args:
        model: The loss model in force for the message.
        bad: Whether the Gilbert–Elliott chain is in Bad before this message (ignored, and
            returned as False, by the other models: leaving Gilbert–Elliott resets the chain).
        u_loss: Uniform variate in [0, 1) deciding the loss.
        u_transition: Uniform variate in [0, 1) deciding the state transition.

    Returns:
        (lost, bad after this message).
    """
    if isinstance(model, BernoulliLoss):
        return u_loss < model.p, False
    if isinstance(model, GilbertElliottLoss):
        lost = u_loss < (model.loss_in_bad if bad else model.loss_in_good)
        if bad:
            return lost, not u_transition < model.p_bad_to_good
        return lost, u_transition < model.p_good_to_bad
    return False, False
