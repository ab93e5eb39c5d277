"""Grid keys: the names a sweep varies, and how each one changes a :class:`Scenario`.

A key is one of:

- a flagged scenario field: its path (``controller.estimator.gamma``), its field name when only
  one field has it (``gamma``, ``beta_s``, ``initial_estimate_s``, ``rate_hz``, ``duration_s``)
  or its flag without dashes (``controller``, ``initial-estimate``, ``rate``);
- a link setting (the KEY=VALUE keys of ``teleop link set``) of the command path
  (``link.jitter_std_s``, or bare: ``delay_s``, ``jitter``) or of the state path
  (``state_link.delay_s``);
- ``replicate``: a replicate index, which changes only the run's seed;
- a case axis (spec files' ``[cases]``): any name, whose values are bundles of the above,
  ``"delay_s=0.9 initial_estimate_s=0.88"``, set together.

Values are text, parsed as the flags and the link settings parse them.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace

from teleop.errors import ConfigError
from teleop.experiment.scenario import Scenario
from teleop.settings.flags import field_path, flagged_fields, parse_field, with_values
from teleop.settings.link import KNOWN_KEYS, apply_settings, parse_assignments, resolve_trace_file

#: The key of the replicate index.
REPLICATE = "replicate"
#: The target of a case axis.
CASE = "case"
#: The two link paths, by their prefix in a key.
PATHS = ("link", "state_link")


@dataclass(frozen=True)
class Key:
    """A resolved grid key.

    Attributes:
        text: The key as written (the results table's column name).
        target: ``"field"``, ``"link"``, ``"state_link"`` or ``"replicate"``.
        name: The field path or the link setting's key.
    """

    text: str
    target: str
    name: str


def resolve(text: str) -> Key:
    """The key ``text`` names.

    Raises:
        ConfigError: the key names no field and no link setting, or is ambiguous.
    """
    key = text.strip()
    if key == REPLICATE:
        return Key(key, REPLICATE, key)
    path, dot, setting = key.partition(".")
    if dot and path in PATHS:
        if setting not in KNOWN_KEYS and setting != "trace_file":
            raise ConfigError("grid key", key, f"{setting!r} is no link setting")
        return Key(key, path, setting)
    field = field_path(Scenario, key)
    if field is not None:
        return Key(key, "field", field)
    if key in KNOWN_KEYS or key == "trace_file":
        return Key(key, "link", key)
    fields = sorted(p.rsplit(".", 1)[-1] for p in flagged_fields(Scenario))
    raise ConfigError(
        "grid key",
        key,
        f"unknown; use a scenario field ({', '.join(fields)}), a link setting "
        "(link.KEY or state_link.KEY, KEY as in `teleop link --help`) or replicate",
    )


def case_key(name: str) -> Key:
    """The key of a case axis named ``name`` (a name that is no other key, so no column clash).

    Raises:
        ConfigError: the name is a key of its own.
    """
    try:
        resolve(name)
    except ConfigError:
        return Key(name, CASE, name)
    raise ConfigError("case", name, "is a key itself; name a case axis otherwise")


def parse_case(text: str) -> dict[Key, str]:
    """A case's bundle: ``"KEY=VALUE KEY=VALUE ..."`` → key → value text.

    Raises:
        ConfigError: a word is not KEY=VALUE, a key is unknown or given twice, or a case
            inside a case.
    """
    out = {resolve(k): v for k, v in parse_assignments(text).items()}
    if not out:
        raise ConfigError("case", text, "needs one or more KEY=VALUE settings")
    check_distinct(list(out))
    if any(k.target == REPLICATE for k in out):
        raise ConfigError("case", text, "cannot set replicate")
    return out


def expand(values: Mapping[Key, str]) -> dict[Key, str]:
    """The values with every case replaced by its settings (a case's settings win).

    Raises:
        ConfigError: two cases or a case and an axis set the same key.
    """
    out = {k: v for k, v in values.items() if k.target != CASE}
    for key, text in values.items():
        if key.target == CASE:
            for k, v in parse_case(text).items():
                check_distinct([*out, k])
                out[k] = v
    return out


def check_distinct(keys: list[Key]) -> None:
    """Two keys must not set the same thing (``gamma`` and ``controller.estimator.gamma``).

    Raises:
        ConfigError: naming the second key.
    """
    seen: dict[tuple[str, str], str] = {}
    for k in keys:
        if (k.target, k.name) in seen:
            raise ConfigError("grid key", k.text, f"sets the same as {seen[(k.target, k.name)]!r}")
        seen[(k.target, k.name)] = k.text


def apply(base: Scenario, values: Mapping[Key, str]) -> Scenario:
    """``base`` with every key set to its value text (the replicate index aside).

    Raises:
        ConfigError: a value that does not parse or that a config rejects, naming the key.
    """
    values = expand(values)
    fields, links = {}, {p: {} for p in PATHS}
    for key, text in values.items():
        try:
            if key.target == "field":
                fields[key.name] = parse_field(Scenario, key.name, text)
            elif key.target in PATHS:
                links[key.target][key.name] = text
        except ConfigError as exc:
            raise ConfigError(key.text, text, exc.requirement) from None
    changed = {}
    for path, settings in links.items():
        if settings:
            try:
                resolved = resolve_trace_file(
                    parse_assignments([f"{k}={v}" for k, v in settings.items()])
                )
                changed[path] = apply_settings(getattr(base, path), resolved, at_s=0.0)
            except ConfigError as exc:
                raise ConfigError(f"{path}.{exc.field}", exc.value, exc.requirement) from None
    try:
        try:
            return with_values(Scenario, replace(base, **changed), fields)
        except ConfigError:  # e.g. a longer delay that needs the new max_age first
            return replace(with_values(Scenario, base, fields), **changed)
    except ConfigError as exc:
        raise ConfigError(_key_of(exc.field, values), exc.value, exc.requirement) from None


def _key_of(field: str, values: Mapping[Key, str]) -> str:
    """The key (as written) behind a flag or field name in an error, else the name."""
    flags = flagged_fields(Scenario)
    for key in values:
        if key.target == "field" and field in (key.name, flags[key.name]):
            return key.text
    return field
