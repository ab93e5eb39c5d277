"""The Zenoh key expressions of one teleoperated arm, all under a common prefix.

With the default prefix ``teleop/baxter`` (property: key expression, what it carries):

    state_raw             teleop/baxter/state/raw             JointState, as the plant puts it
    state                 teleop/baxter/state                 JointState, after the link
    state_lockstep        teleop/baxter/state/lockstep        StateBatch, lockstep only
    command_raw           teleop/baxter/cmd/raw               TorqueCommand, as the operator puts it
    command               teleop/baxter/cmd                   TorqueCommand, the plant subscribes
    command_lockstep      teleop/baxter/cmd/lockstep          CommandBatch, lockstep only
    controller_telemetry  teleop/baxter/telemetry/controller  ControllerTelemetry
    link_telemetry        teleop/baxter/telemetry/link        LinkTelemetry
    plant_status          teleop/baxter/status/plant          PlantStatus
    link_control          teleop/baxter/link/control          queryable; query payload LinkControl
    plant_control         teleop/baxter/plant/control         queryable; query payload PlantControl
    plant_model           teleop/baxter/plant/model           queryable; replies PlantModel
    plant_alive           teleop/baxter/alive/plant           liveliness token
    link_alive            teleop/baxter/alive/link            liveliness token
    operator_alive        teleop/baxter/alive/operator        liveliness token
    all                   teleop/baxter/**                    everything (recorders, monitors)

Note that ``<prefix>/state/**`` matches both ``state`` and ``state/raw`` (``**`` matches zero or
more chunks); subscribe to the exact key to get one of them.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

from teleop.errors import ConfigError

_RESERVED = frozenset("*$?#")  # Zenoh wildcards and selector syntax


#: The key-expression prefix every process and client uses unless told otherwise.
DEFAULT_PREFIX = "teleop/baxter"


class StateRoute(enum.StrEnum):
    """Which way the plant's states reach a realtime operator."""

    LINK = "link"
    """Through the link's state path: ``state/raw`` → link → ``state``."""
    DIRECT = "direct"
    """As the plant puts them, on ``state/raw``: the link does not carry them. For a state path
    with no impairment, whose copy through the link only costs a hop (the link's CPU, the
    viewer's duplicates, a state's age)."""


#: The route of the operator's and the link's ``--states`` flag unless told otherwise.
DEFAULT_STATE_ROUTE = StateRoute.LINK


@dataclass(frozen=True)
class Keys:
    """Key expressions under ``prefix``.

    Attributes:
        prefix: One or more '/'-separated non-empty chunks, without wildcards (``* $ ? #``),
            whitespace or control characters, and without a leading or trailing '/'.

    Raises:
        ConfigError: if ``prefix`` is not such a string.
    """

    prefix: str = DEFAULT_PREFIX

    def __post_init__(self) -> None:
        p = self.prefix
        if not isinstance(p, str) or not p:
            raise ConfigError("prefix", p, "must be a non-empty string")
        if any(chunk == "" for chunk in p.split("/")):
            raise ConfigError("prefix", p, "must have no empty chunk, leading or trailing '/'")
        if any(c in _RESERVED or c.isspace() or not c.isprintable() for c in p):
            raise ConfigError("prefix", p, "must not contain * $ ? #, whitespace or controls")

    def _key(self, suffix: str) -> str:
        return f"{self.prefix}/{suffix}"

    @property
    def state_raw(self) -> str:
        """JointState as the plant publishes it, before the link."""
        return self._key("state/raw")

    @property
    def state(self) -> str:
        """JointState after the link's state path (the operator subscribes)."""
        return self._key("state")

    def operator_states(self, route: StateRoute) -> str:
        """The key a realtime operator takes its states from, by ``route``."""
        return self.state_raw if StateRoute(route) is StateRoute.DIRECT else self.state

    @property
    def state_lockstep(self) -> str:
        """StateBatch, one per plant tick, in lockstep mode (the operator subscribes)."""
        return self._key("state/lockstep")

    @property
    def command_raw(self) -> str:
        """TorqueCommand as the operator publishes it, before the link."""
        return self._key("cmd/raw")

    @property
    def command(self) -> str:
        """TorqueCommand after the link (the plant subscribes)."""
        return self._key("cmd")

    @property
    def command_lockstep(self) -> str:
        """CommandBatch, one per plant tick, in lockstep mode (the plant subscribes)."""
        return self._key("cmd/lockstep")

    @property
    def controller_telemetry(self) -> str:
        """ControllerTelemetry from the operator."""
        return self._key("telemetry/controller")

    @property
    def link_telemetry(self) -> str:
        """LinkTelemetry from the link, one per message handled."""
        return self._key("telemetry/link")

    @property
    def plant_status(self) -> str:
        """PlantStatus from the plant."""
        return self._key("status/plant")

    @property
    def link_control(self) -> str:
        """The link's queryable; the query payload is a LinkControl."""
        return self._key("link/control")

    @property
    def link_changes(self) -> str:
        """LinkControl (op "set") published by the link for every change it applies."""
        return self._key("link/changes")

    @property
    def plant_control(self) -> str:
        """The plant's queryable; the query payload is a PlantControl."""
        return self._key("plant/control")

    @property
    def plant_model(self) -> str:
        """The plant's model queryable: a bare get, or a PlantControl with op "model" as the
        query payload; the reply is a PlantModel. Changes nothing; every role may ask."""
        return self._key("plant/model")

    @property
    def plant_alive(self) -> str:
        """The plant's liveliness token."""
        return self._key("alive/plant")

    @property
    def link_alive(self) -> str:
        """The link's liveliness token."""
        return self._key("alive/link")

    @property
    def operator_alive(self) -> str:
        """The operator's liveliness token."""
        return self._key("alive/operator")

    @property
    def viewer_alive(self) -> str:
        """Liveliness token of the viewer."""
        return self._key("alive/viewer")

    @property
    def all(self) -> str:
        """Every key of this arm, for recorders and monitors."""
        return self._key("**")
