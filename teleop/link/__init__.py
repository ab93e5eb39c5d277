"""The link's latency/loss impairment model, pure and seeded.

The same :class:`LinkModel` serves the in-process simulator (simulated time) and the
``teleop link`` process (wall clock): times are arguments, randomness comes from its seed. It
takes typed :class:`LinkConfig` values only; the ``KEY=VALUE`` text form and trace files are
read at the edges, by :mod:`teleop.settings.link`.

Modules:
    profiles    base delay d(t): constant, steps, ramp, sinusoid, trace
    jitter      named jitter distributions added to d(t)
    loss        Bernoulli and Gilbert–Elliott loss
    config      LinkConfig, the frozen configuration, and KINDS, the registry of kinds
    records     Delivery, Drop, ChangeRecord, LinkCounters
    model       LinkModel: the queue (FIFO or reordering), duplication, runtime changes
    validate    NaN-safe checks of scalar parameters
"""

from teleop.link.config import KINDS, LinkConfig
from teleop.link.jitter import (
    Jitter,
    LognormalJitter,
    NoJitter,
    NormalJitter,
    ParetoJitter,
    UniformJitter,
)
from teleop.link.loss import BernoulliLoss, GilbertElliottLoss, LossModel, NoLoss
from teleop.link.model import LinkModel
from teleop.link.profiles import (
    ConstantDelay,
    DelayProfile,
    RampDelay,
    SinusoidDelay,
    StepsDelay,
    TraceDelay,
)
from teleop.link.records import ChangeRecord, Delivery, Drop, LinkCounters

__all__ = [
    "KINDS",
    "BernoulliLoss",
    "ChangeRecord",
    "ConstantDelay",
    "DelayProfile",
    "Delivery",
    "Drop",
    "GilbertElliottLoss",
    "Jitter",
    "LinkConfig",
    "LinkCounters",
    "LinkModel",
    "LognormalJitter",
    "LossModel",
    "NoJitter",
    "NoLoss",
    "NormalJitter",
    "ParetoJitter",
    "RampDelay",
    "SinusoidDelay",
    "StepsDelay",
    "TraceDelay",
    "UniformJitter",
]
