"""Per-tick cost of the operator's controller for each gradient mode (prints measured figures).

Runs paper-under in process for each mode and reports the controller's compute time per tick
(predictor + estimator + κ), and its ratio to the identity mode's, which is what the noisy
2-core machines here can compare fairly. Usage: ``.venv/bin/python benchmarks/bench_controller.py``.
"""

from __future__ import annotations

import platform

import numpy as np

from teleop.experiment.in_process import run
from teleop.experiment.reference import reference_for
from teleop.experiment.scenario import preset, with_estimator
from teleop.robot import load_arm


def main() -> None:
    arm = load_arm()
    base = preset("paper-under")[0]
    print(f"machine: {platform.processor() or platform.machine()}, {platform.platform()}")
    print(f"{'gradient':>18} {'p50 [ms]':>9} {'p99 [ms]':>9} {'max [ms]':>9} {'p50 ratio':>9}")
    ref = None
    for mode in ("identity", "finite-difference", "exact"):
        s = with_estimator(base, gradient=mode)
        times = np.concatenate([run(arm, s, reference_for(s)).trace.compute_time_s
                                for _ in range(2)])  # fmt: skip
        p50, p99, mx = (float(np.percentile(times, q)) * 1e3 for q in (50, 99, 100))
        ref = ref or p50
        print(f"{mode:>18} {p50:9.3f} {p99:9.3f} {mx:9.3f} {p50 / ref:9.2f}")


if __name__ == "__main__":
    main()
