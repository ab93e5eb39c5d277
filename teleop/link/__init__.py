"""The link's latency/loss impairment model, pure and seeded.

The same :class:`LinkModel` serves the in-process simulator (simulated time) and the
``teleop link`` process (wall clock): times are arguments, randomness comes from its seed.

Modules:
    profiles    base delay d(t): constant, steps, ramp, sinusoid, trace
    jitter      named jitter distributions added to d(t)
    loss        Bernoulli and Gilbert–Elliott loss
    config      LinkConfig, the frozen settings
    settings    the key=value settings form (CLI and dicts)
    records     Delivery, Drop, ChangeRecord, LinkCounters
    model       LinkModel: the queue (FIFO or reordering), duplication, runtime changes
    trace_file  the CSV trace loader (the package's only I/O, for the process edge)
"""

from teleop.link.config import LinkConfig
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
from teleop.link.settings import (
    KNOWN_KEYS,
    apply_settings,
    config_from_settings,
    parse_assignments,
    settings_of,
)
from teleop.link.trace_file import load_trace_csv, resolve_trace_file

__all__ = [
    "KNOWN_KEYS",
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
    "apply_settings",
    "config_from_settings",
    "load_trace_csv",
    "parse_assignments",
    "resolve_trace_file",
    "settings_of",
]
