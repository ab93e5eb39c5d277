"""The versioned msgpack wire schema and the Zenoh key expressions.

Usage::

    from teleop.messages import Keys, TorqueCommand, decode, encode

    payload = encode(TorqueCommand(seq=0, t_s=0.0, wall_s=time.time(), tau=tau, state_seq=-1))
    cmd = decode(payload, expected=TorqueCommand)  # raises DecodeError, and only that

``teleop/messages/SCHEMA.md`` documents every field, type, unit and key for clients that do not
use this package.
"""

from teleop.messages.codec import (
    ENCODING,
    MAX_PAYLOAD_BYTES,
    SCHEMA_VERSION,
    decode,
    decode_seq,
    encode,
)
from teleop.messages.fields import NQ
from teleop.messages.keys import DEFAULT_STATE_ROUTE, Keys, StateRoute
from teleop.messages.schema import (
    CHANNELS,
    FATES,
    LINK_OPS,
    MAX_TELEMETRY_RECORDS,
    MAX_URDF_BYTES,
    MESSAGE_TYPES,
    MODES,
    PLANT_OPS,
    TAU_SANITY_NM,
    CommandBatch,
    ControllerTelemetry,
    JointState,
    LinkControl,
    LinkTelemetry,
    LinkTelemetryBatch,
    Message,
    NoCommand,
    PlantControl,
    PlantModel,
    PlantStatus,
    StateBatch,
    TorqueCommand,
)

__all__ = [
    "CHANNELS",
    "DEFAULT_STATE_ROUTE",
    "ENCODING",
    "FATES",
    "LINK_OPS",
    "MAX_PAYLOAD_BYTES",
    "MAX_TELEMETRY_RECORDS",
    "MAX_URDF_BYTES",
    "MESSAGE_TYPES",
    "MODES",
    "NQ",
    "PLANT_OPS",
    "SCHEMA_VERSION",
    "TAU_SANITY_NM",
    "CommandBatch",
    "ControllerTelemetry",
    "JointState",
    "Keys",
    "LinkControl",
    "LinkTelemetry",
    "LinkTelemetryBatch",
    "Message",
    "PlantControl",
    "PlantModel",
    "PlantStatus",
    "StateBatch",
    "StateRoute",
    "NoCommand",
    "TorqueCommand",
    "decode",
    "decode_seq",
    "encode",
]
