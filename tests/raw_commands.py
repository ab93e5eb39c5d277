"""Hand-built TorqueCommand payloads, valid and broken, for the plant's gate tests.

Built with msgpack directly (not :func:`teleop.messages.encode`), so that values the message
types refuse to construct (NaN, inf, |τ| > 1000, another version) can be put on the wire.
"""

from __future__ import annotations

import msgpack
import numpy as np

TAU_ZERO = np.zeros(7)


def command(
    seq: int,
    t_s: float,
    tau: np.ndarray | bytes = TAU_ZERO,
    wall_s: float = 0.0,
    *,
    float32: bool = False,
    **override: object,
) -> bytes:
    """A torque_command payload (``tau`` as 7 floats, or raw bytes); ``override`` replaces or
    adds top-level keys; ``float32`` packs every float (``t_s``, ``wall_s``) as msgpack float32,
    which the schema refuses."""
    body: dict[str, object] = {
        "v": 2,
        "type": "torque_command",
        "seq": seq,
        "t_s": t_s,
        "wall_s": wall_s,
        "tau": tau if isinstance(tau, bytes) else np.asarray(tau, "<f8").tobytes(),
        "state_seq": -1,
    }
    body.update(override)
    return msgpack.packb(body, use_bin_type=True, use_single_float=float32)


def tau_with(joint: int, value: float) -> np.ndarray:
    """A zero torque vector with one entry set (NaN and inf included), (7,), [N·m]."""
    tau = np.zeros(7)
    tau[joint] = value
    return tau


def broken(t_s: float, wall_s: float = 0.0) -> dict[str, bytes]:
    """One payload per way a command can be invalid, by name (all have seq 1000+)."""
    return {
        "garbage": b"\x00\xffnot msgpack\xc1",
        "empty": b"",
        "not_a_map": msgpack.packb([1, 2, 3]),
        "wrong_version": command(1000, t_s, wall_s=wall_s, v=1),  # the previous version
        "version_true": command(1001, t_s, wall_s=wall_s, v=True),
        "wrong_type": command(1002, t_s, wall_s=wall_s, type="joint_state"),
        "nan_tau": command(1003, t_s, tau_with(2, float("nan")), wall_s),
        "inf_tau": command(1004, t_s, tau_with(5, float("-inf")), wall_s),
        "tau_over_1000": command(1005, t_s, tau_with(0, 1000.5), wall_s),
        "short_tau": command(1006, t_s, wall_s=wall_s, tau=b"\x00" * 48),
        "unknown_key": command(1007, t_s, wall_s=wall_s, extra=1),
        "nan_time": command(1008, float("nan"), wall_s=wall_s),
        "negative_seq": command(-5, t_s, wall_s=wall_s),
        "float32_stamps": command(1009, t_s, wall_s=wall_s, float32=True),
        "oversized": command(1010, t_s, wall_s=wall_s, state_seq=-1, pad="x" * 200),
        "deep_nesting": command(1011, t_s, wall_s=wall_s, state_seq=_nested(100)),
    }


def _nested(depth: int) -> object:
    value: object = []
    for _ in range(depth - 1):
        value = [value]
    return value
