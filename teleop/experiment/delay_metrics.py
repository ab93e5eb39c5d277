"""How well D̂ follows the true delay, and what the plant and the link did: extra metrics.

Definitions (the README repeats them), over the ticks before a non-finite state:

- ``delay_rms_error_s``: RMS over ticks of D̂ − D, D the true loop delay (``delay_true_s``).
- ``delay_max_error_s``: max over ticks of |D̂ − D|.
- ``delay_bias_s``: mean of D̂ − D over the last 3 s.
- ``delay_lag_s``: the shift L in [0, 2] s (10-ms steps) that minimizes the RMS of
  D̂(t) − D(t − L) over the ticks from 2 s on: how far D̂ trails D. 0 for a constant delay
  (no shift fits better); null for a run shorter than 2.1 s.
- ``delay_overshoot_s``: how far D̂ went past D on the far side from D̂0: the max over ticks of
  s·(D̂ − D), s = sign(D(0) − D̂0), at least 0 (0 when D̂0 = D(0)).
- ``rms_error_rad``: RMS over all joints and ticks of q − q_R.
- ``commands_applied``, ``commands_held``, ``commands_stale``, ``commands_out_of_order``: the
  plant's counts (held: dropped while in HOLD); ``hold``: the plant ended in HOLD.
- ``commands_dropped``: commands the link dropped (loss); ``commands_received``,
  ``commands_invalid``, ``commands_future`` (stamped too far ahead or a seq jump past the cap):
  the plant's other counts.
- ``hold_time_s``, ``hold_share``: the plant's time in HOLD between the first and the last
  command it received, and its share of that window (null before any command).
"""

from __future__ import annotations

from typing import Any

import numpy as np

#: The largest lag ``delay_lag_s`` looks for, and its step, in [s].
MAX_LAG_S, LAG_STEP_S = 2.0, 0.01


def delay_tracking(
    t_s: np.ndarray, estimate_s: np.ndarray, truth_s: np.ndarray, initial_s: float
) -> dict[str, float | None]:
    """The delay-tracking metrics of one run's (finite) ticks; None where undefined."""
    ok = np.isfinite(truth_s) & np.isfinite(estimate_s)
    t, est, truth = t_s[ok], estimate_s[ok], truth_s[ok]
    if t.size == 0:
        keys = ("delay_rms_error_s", "delay_max_error_s", "delay_bias_s", "delay_lag_s",
                "delay_overshoot_s")  # fmt: skip
        return dict.fromkeys(keys)
    err = est - truth
    last3 = t >= t[-1] - 3.0
    side = np.sign(truth[0] - initial_s)
    return {
        "delay_rms_error_s": float(np.sqrt(np.mean(err**2))),
        "delay_max_error_s": float(np.max(np.abs(err))),
        "delay_bias_s": float(np.mean(err[last3])),
        "delay_lag_s": best_lag(t, est, truth),
        "delay_overshoot_s": float(max(0.0, np.max(side * err))) if side else 0.0,
    }


def best_lag(t: np.ndarray, est: np.ndarray, truth: np.ndarray) -> float | None:
    """The shift L ∈ [0, MAX_LAG_S] minimizing RMS(D̂(t) − D(t − L)); ties go to the least L.

    Every shift is scored on the same ticks, those with t ≥ t0 + MAX_LAG_S; None if there are
    fewer than 10 of them.
    """
    window = t >= t[0] + MAX_LAG_S - 1e-9
    if window.sum() < 10:
        return None
    best, best_rms = 0.0, np.inf
    for lag in np.arange(0.0, MAX_LAG_S + LAG_STEP_S / 2, LAG_STEP_S):
        shifted = np.interp(t[window] - lag, t, truth)
        rms = float(np.sqrt(np.mean((est[window] - shifted) ** 2)))
        if rms < best_rms - 1e-12:
            best, best_rms = float(lag), rms
    return round(best, 6)


def loop_counts(reports: dict[str, dict]) -> dict[str, Any]:
    """The plant's and the link's counts of one run (see the module docstring)."""
    plant = reports.get("plant", {})
    command = reports.get("link", {}).get("channels", {}).get("command", {})
    return {
        "commands_applied": plant.get("applied"),
        "commands_held": plant.get("held"),
        "commands_stale": plant.get("stale"),
        "commands_out_of_order": plant.get("out_of_order"),
        "commands_dropped": command.get("dropped"),
        "commands_received": plant.get("received"),
        "commands_invalid": plant.get("invalid"),
        "commands_future": plant.get("future"),
        "hold_time_s": plant.get("hold_time_s"),
        "hold_share": plant.get("hold_share"),
        "hold": plant.get("mode") == "HOLD" if "mode" in plant else None,
    }
