"""Summary figures of one run: the keys of ``metrics.json``.

Definitions (the README repeats them):

- ``delay_settle_time_s``: the first tick time after which |D̂ − D| ≤ 0.01 s holds to the end of
  the run; ``null`` if it does not hold at the last tick.
- ``rms_error_last3s_rad``: RMS over all joints and all ticks with t ≥ t_end − 3 s of q − q_R.
- ``max_error_rad``: max over joints and ticks of |q − q_R|.
- ``max_abs_torque_nm``: per joint, max over ticks of the *commanded* torque |κ| (before the
  actuator's saturation), 7 values.
- ``saturated_fraction``: fraction of ticks at which some joint's commanded torque reached or
  exceeded its effort limit.
- ``delay_true_s``: the true delay at the last tick (the trace's ``delay_true_s``, which the
  link reports: command-path d(t) plus the state path's, that path's least so far for a
  controller that takes the states' measurement instants: :mod:`teleop.loop.recorder`).
- ``controller``: the ``--controller`` text: ``adaptive``, ``fixed``, ``none`` or the
  ``MODULE:CLASS`` of a user's class; ``adaptive`` / ``predictor``: whether it adapts D̂ /
  predicts, for a user's class its ``adapts`` / ``predicts`` class attributes (``null`` if unset).
- the delay-tracking metrics and the loop's counts of :mod:`teleop.experiment.delay_metrics`.
- ``diverged``: the plant stopped on a non-finite state, or |q − q_R| exceeded the scenario's
  ``divergence_threshold_rad`` (default 1.0 rad) on some joint at some tick.
- ``delay_at_bound``: an adapting controller's D̂ ended on a projection bound of (33), D_min or
  D_max (within 1 µs), more than 0.01 s from the true delay (or with no truth): the estimate
  was stopped there, so it measures nothing (a delay beyond the bounds, or an estimate that ran
  away); false for a controller that does not adapt, and for a true delay on the bound.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from teleop.control.controller import (
    ControllerChoice,
    choice_adapts,
    choice_label,
    choice_predicts,
    controller_choice,
)
from teleop.experiment.delay_metrics import delay_tracking, loop_counts
from teleop.experiment.scenario import Scenario
from teleop.trace import RunTrace

SETTLE_TOLERANCE_S = 0.01
BOUND_TOLERANCE_S = 1e-6
"""``delay_at_bound``: how close to a projection bound D̂ must end, in [s]."""


def settle_time(t_s: np.ndarray, estimate_s: np.ndarray, truth_s: np.ndarray) -> float | None:
    """First time after which |D̂ − D| ≤ 0.01 s holds to the end; None if never, in [s]."""
    ok = np.abs(estimate_s - truth_s) <= SETTLE_TOLERANCE_S
    if ok.size == 0 or not ok[-1]:
        return None
    bad = np.nonzero(~ok)[0]
    return float(t_s[0] if bad.size == 0 else t_s[bad[-1] + 1])


def compute_metrics(
    trace: RunTrace,
    *,
    delay_initial_s: float,
    mode: ControllerChoice | str,
    effort_limit_Nm: np.ndarray,
    divergence_threshold_rad: float,
    wall_time_s: float,
    rate_hz: float,
    gradient: str,
    delay_bounds_s: tuple[float, float],
    stopped_early: bool = False,
) -> dict[str, Any]:
    """The metrics of one run, as a JSON-ready dict (keys as listed in the module docstring).

    ``delay_bounds_s`` is (D_min, D_max) of the estimator's projection."""
    t = trace.t_s
    finite = np.all(np.isfinite(trace.q), axis=1) & np.all(np.isfinite(trace.qd), axis=1)
    n = int(np.argmin(finite)) if not finite.all() else len(t)
    err = np.abs(trace.err[:n])
    last3 = t[:n] >= t[n - 1] - 3.0 if n else np.zeros(0, bool)
    cmd = trace.tau_cmd[:n]
    sat = np.any(np.abs(cmd) >= effort_limit_Nm - 1e-9, axis=1) | ~np.all(np.isfinite(cmd), axis=1)
    max_err = float(np.max(err)) if n else float("nan")
    diverged = bool(stopped_early or n < len(t) or not (max_err <= divergence_threshold_rad))
    truth = trace.delay_true_s[:n][np.isfinite(trace.delay_true_s[:n])]
    mode = controller_choice(mode)
    final = float(trace.delay_estimate_s[n - 1]) if n else None
    d_min, d_max = delay_bounds_s
    truth_end = float(truth[-1]) if truth.size else None
    at_bound = bool(
        choice_adapts(mode) is True
        and final is not None
        and (final <= d_min + BOUND_TOLERANCE_S or final >= d_max - BOUND_TOLERANCE_S)
        and (truth_end is None or abs(final - truth_end) > SETTLE_TOLERANCE_S)
    )
    return {
        "delay_true_s": truth_end,
        "delay_initial_s": float(delay_initial_s),
        "controller": choice_label(mode),
        "adaptive": choice_adapts(mode),
        "predictor": choice_predicts(mode),
        "delay_final_s": final,
        "delay_settle_time_s": settle_time(
            t[:n], trace.delay_estimate_s[:n], trace.delay_true_s[:n]
        ),
        "rms_error_last3s_rad": float(np.sqrt(np.mean(err[last3] ** 2))) if n else None,
        "rms_error_rad": float(np.sqrt(np.mean(err**2))) if n else None,
        "max_error_rad": max_err,
        "max_abs_torque_nm": [float(v) for v in np.max(np.abs(cmd), axis=0)],
        "saturated_fraction": float(np.mean(sat)) if n else 1.0,
        "diverged": diverged,
        "delay_at_bound": at_bound,
        "sim_time_s": float(t[n - 1]) if n else 0.0,
        "wall_time_s": float(wall_time_s),
        "rate_hz": float(rate_hz),
        "gradient": gradient,
        **delay_tracking(
            t[:n], trace.delay_estimate_s[:n], trace.delay_true_s[:n], float(delay_initial_s)
        ),
    }


def scenario_metrics(
    trace: RunTrace,
    scenario: Scenario,
    effort_limit_Nm: np.ndarray,
    wall_time_s: float,
    stopped_early: bool = False,
    reports: dict[str, dict] | None = None,
) -> dict[str, Any]:
    """:func:`compute_metrics` with the settings taken from the scenario that produced ``trace``.

    Args:
        stopped_early: The plant ended the run before its duration (a non-finite state).
        reports: The plant's and the link's reports: their counts are added
            (:func:`teleop.experiment.delay_metrics.loop_counts`).
    """
    c = scenario.controller
    counts = loop_counts(reports) if reports is not None else {}
    metrics = compute_metrics(
        trace,
        delay_initial_s=c.initial_estimate_s,
        mode=c.mode,
        stopped_early=stopped_early,
        effort_limit_Nm=effort_limit_Nm,
        divergence_threshold_rad=scenario.divergence_threshold_rad,
        wall_time_s=wall_time_s,
        rate_hz=c.rate_hz,
        gradient=c.estimator.gradient,
        delay_bounds_s=(c.estimator.d_min_s, c.estimator.d_max_s),
    )
    return metrics | counts
