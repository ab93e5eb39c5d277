"""The controller and the plant against their dynamics bound (issue 9); prints measured figures.

The bound of a piece of work is what its Pinocchio calls alone cost: each call is counted (a
counting stand-in for the ``pinocchio`` module, used only here) and priced at that function's
cost per call from Python, measured in the same run. Costs are expressed in aba-equivalents
(calls × cost ÷ the cost of one ``aba``). A ratio of 1 would mean no overhead at all beyond the
dynamics; ratios from one run are robust on a noisy machine, absolute times are not.

Figures: the aba cost; a 0.9-s prediction ÷ its bound; a controller tick ÷ its bound (the
paper-under run's ticks); a 1-kHz plant step ÷ its bound; ``paper-under`` in process: its
real-time factor and its wall time ÷ the bound of every Pinocchio call in the run; the exact
gradient's tick ÷ the identity's; then the realtime demo at 100 and 200 Hz, as
``bench_realtime.py`` prints it (ticks, deadlines and how many of them the control thread spent
off its CPU, each CPU's steal time, CPU per process, the added delay and its parts), unless
``--no-realtime``.

Usage: ``.venv/bin/python benchmarks/bench_bound.py [--repeat N] [--no-realtime]
[--isolate auto|on|off] [--priority auto|on|off] [--cpu-latency auto|off|US]
[--states auto|link|direct]`` (the realtime demos' flags; each defaults to the demo's own,
``auto``).
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import tempfile
import time
import timeit
from collections import Counter
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pinocchio as pin

from teleop.control import kernel
from teleop.control.controller import DelayAdaptiveController, gravity_hold
from teleop.control.history import HeldInputHistory
from teleop.control.integrate import workspace
from teleop.control.predictor import predict
from teleop.experiment.in_process import run
from teleop.experiment.scenario import preset, with_estimator
from teleop.robot import load_arm
from teleop.sim.plant import Plant
from teleop.trajectory import pick_and_place

#: The Pinocchio dynamics functions the code calls, priced and counted.
PRICED = (
    "aba",
    "crba",
    "nonLinearEffects",
    "computeGeneralizedGravity",
    "computeABADerivatives",
    "computeMinverse",
    "rnea",
)


class CountingPin:
    """Stands in for the ``pinocchio`` module: counts the calls of the PRICED functions."""

    def __init__(self, counts: Counter) -> None:
        self._counts = counts
        for name in PRICED:
            setattr(self, name, self._wrap(name, getattr(pin, name)))

    def _wrap(self, name, fn):
        counts = self._counts

        def counted(*args, **kwargs):
            counts[name] += 1
            return fn(*args, **kwargs)

        return counted

    def __getattr__(self, name):
        return getattr(pin, name)


@contextmanager
def counting(counts: Counter, arm):
    """Every loaded ``teleop`` module that calls ``pin.*`` calls the counting stand-in, and the
    arm's RK4 workspace runs its NumPy loop, whose ``aba`` calls can be counted (the compiled
    kernel makes the very same calls, in C++)."""
    proxy = CountingPin(counts)
    patched = [
        m
        for n, m in list(sys.modules.items())
        if n.startswith("teleop") and getattr(m, "pin", None) is pin
    ]
    ws = workspace(arm)
    compiled, ws.kernel = ws.kernel, None
    for m in patched:
        m.pin = proxy
    try:
        yield
    finally:
        ws.kernel = compiled
        for m in patched:
            m.pin = pin


def best_us(fn, number: int = 20000, repeat: int = 7) -> float:
    """Best of ``repeat`` timings of ``number`` calls, in [µs] per call."""
    return min(timeit.repeat(fn, number=number, repeat=repeat)) / number * 1e6


def call_costs_us(arm) -> dict[str, float]:
    """Cost per call from Python of each PRICED function at a generic state, in [µs]."""
    m, d = arm.model, arm.data
    rng = np.random.default_rng(0)
    q = 0.5 * (arm.lower_limit_rad + arm.upper_limit_rad) + 0.1 * rng.standard_normal(7)
    v, tau = rng.standard_normal(7), 5.0 * rng.standard_normal(7)
    calls = {
        "aba": lambda: pin.aba(m, d, q, v, tau),
        "crba": lambda: pin.crba(m, d, q),
        "nonLinearEffects": lambda: pin.nonLinearEffects(m, d, q, v),
        "computeGeneralizedGravity": lambda: pin.computeGeneralizedGravity(m, d, q),
        "computeABADerivatives": lambda: pin.computeABADerivatives(m, d, q, v, tau),
        "computeMinverse": lambda: pin.computeMinverse(m, d, q),
        "rnea": lambda: pin.rnea(m, d, q, v, tau),
    }
    return {
        k: best_us(f, 5000 if k == "computeABADerivatives" else 20000) for k, f in calls.items()
    }


def bound_us(counts: Counter, costs: dict[str, float]) -> float:
    return sum(n * costs[k] for k, n in counts.items())


def aba_now_us(arm) -> float:
    """The aba cost measured now (beside a timing, so both see the same machine load)."""
    m, d = arm.model, arm.data
    q = 0.5 * (arm.lower_limit_rad + arm.upper_limit_rad)
    v, tau = np.full(7, 0.3), np.full(7, 2.0)
    return best_us(lambda: pin.aba(m, d, q, v, tau), number=4000, repeat=3)


def paired(arm, work, calls: int, repeat: int) -> tuple[float, float]:
    """Time ``work`` and a block of ``calls`` aba calls in turn, ``repeat`` times each, so that
    both see the same machine: (best time of ``work``, best aba cost), in [µs]."""
    m, d = arm.model, arm.data
    q = 0.5 * (arm.lower_limit_rad + arm.upper_limit_rad)
    v, tau = np.full(7, 0.3), np.full(7, 2.0)
    aba, clock = pin.aba, time.perf_counter
    best_work = best_aba = np.inf
    for _ in range(repeat):
        t0 = clock()
        work()
        t1 = clock()
        for _ in range(calls):
            aba(m, d, q, v, tau)
        t2 = clock()
        best_work, best_aba = min(best_work, t1 - t0), min(best_aba, (t2 - t1) / calls)
    return best_work * 1e6, best_aba * 1e6


def aba_equivalents(counts: Counter, costs: dict[str, float]) -> float:
    """The cost of ``counts`` calls in aba calls."""
    return bound_us(counts, costs) / costs["aba"]


def synthetic_history(arm, q0: np.ndarray, t_end_s: float, period_s: float) -> HeldInputHistory:
    """Commands every ``period_s`` up to ``t_end_s``: gravity hold plus a small wobble."""
    g = gravity_hold(arm, q0)
    h = HeldInputHistory(g, keep_s=3.0)
    for k in range(round(t_end_s / period_s)):
        t = k * period_s
        h.append(t, g + 0.5 * np.sin(2 * np.pi * t + np.arange(7)))
    return h


def bench_prediction(arm, costs, horizon_s: float = 0.9, repeat: int = 300):
    """A 0.9-s prediction under 100-Hz held commands: (µs, counts, ratio to its bound)."""
    q0 = pick_and_place().derivative(0.0, 0)
    history = synthetic_history(arm, q0, 1.0, 0.01)
    x = np.concatenate((q0, 0.1 * np.ones(7)))
    counts: Counter = Counter()
    with counting(counts, arm):
        predict(arm, x, 1.0, horizon_s, history, 0.01)

    def work():
        predict(arm, x, 1.0, horizon_s, history, 0.01)

    eq = aba_equivalents(counts, costs)
    t, aba = paired(arm, work, round(eq), repeat)
    return t, counts, t / (eq * aba)


def bench_plant_step(arm, costs, steps: int = 10, repeat: int = 1000):
    """A 1-kHz physics step of the plant (INIT: the holding controller acts each step)."""
    q0 = pick_and_place().derivative(0.0, 0)
    counts: Counter = Counter()
    with counting(counts, arm):
        p = Plant(arm, q0)
        p.run_until(steps * p.dynamics.config.dt_s)
    step_counts = Counter({k: n / steps for k, n in counts.items()})
    p = Plant(arm, q0)
    p.run_until(0.5)  # away from the start

    def work():
        p.run_until(p.t_s + steps * p.dynamics.config.dt_s)

    eq = aba_equivalents(step_counts, costs)
    t, aba = paired(arm, work, round(eq * steps), repeat)
    t /= steps
    return t, step_counts, t / (eq * aba)


def paper_under(arm, gradient: str = "identity"):
    s = with_estimator(preset("paper-under")[0], gradient=gradient)
    return run(arm, s, pick_and_place())


def count_paper_under(arm):
    """The (deterministic) run once more, counting every call, and those of each tick."""
    counts: Counter = Counter()
    per_tick: list[Counter] = []
    original = DelayAdaptiveController.compute

    def compute(self, t_s, x):
        c0 = Counter(counts)
        out = original(self, t_s, x)
        per_tick.append(Counter({k: counts[k] - c0[k] for k in counts}))
        return out

    DelayAdaptiveController.compute = compute
    try:
        with counting(counts, arm):
            paper_under(arm)
    finally:
        DelayAdaptiveController.compute = original
    return counts, per_tick


def bench_paper_under(arm, costs, repeat: int):
    counts, per_tick = count_paper_under(arm)
    run_eq = aba_equivalents(counts, costs)
    tick_eq = np.array([aba_equivalents(c, costs) for c in per_tick])
    best = None
    for _ in range(repeat):
        a0 = aba_now_us(arm)
        r = paper_under(arm)
        aba = 0.5 * (a0 + aba_now_us(arm)) * 1e-6
        ratio = r.wall_time_s / (run_eq * aba)
        if best is None or ratio < best[0]:
            best = (ratio, r, aba)
    ratio, r, aba = best
    tick = r.trace.compute_time_s
    sim_s = float(r.trace.t_s[-1])
    return {
        "sim_s": sim_s,
        "wall_s": r.wall_time_s,
        "aba_us": aba * 1e6,
        "counts": counts,
        "run_eq": run_eq,
        "run_ratio": ratio,
        "tick_p50_ms": float(np.median(tick)) * 1e3,
        "tick_p99_ms": float(np.percentile(tick, 99)) * 1e3,
        "tick_ratio_p50": float(np.median(tick / (tick_eq * aba))),
        "tick_ratio_sum": float(tick.sum() / (tick_eq.sum() * aba)),
        "tick_eq_p50": float(np.median(tick_eq)),
        "ctrl_share": float(tick.sum() / r.wall_time_s),
    }


def fmt_counts(counts) -> str:
    return ", ".join(f"{n:,g} {k}" for k, n in sorted(counts.items(), key=lambda kv: -kv[1]) if n)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3, help="paper-under runs to time (best)")
    ap.add_argument("--no-exact", action="store_true", help="skip the exact-gradient comparison")
    ap.add_argument("--no-realtime", action="store_true", help="skip the realtime demos")
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import bench_realtime

    bench_realtime.add_demo_flags(ap)
    args = ap.parse_args()
    arm = load_arm()
    print(f"machine: {platform.machine()}, {os.cpu_count()} CPUs, {platform.platform()}, "
          f"Python {platform.python_version()}, numpy {np.__version__}, "
          f"pin {pin.__version__}")  # fmt: skip
    print(f"load average at start: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    costs = call_costs_us(arm)
    print("Pinocchio cost per call from Python [µs]: "
          + ", ".join(f"{k} {v:.3f}" for k, v in costs.items()))  # fmt: skip
    print(f"aba cost: {costs['aba']:.3f} µs/call (each ratio below uses aba timed beside it)")
    loop = "the compiled kernel" if workspace(arm).kernel is not None else "NumPy"
    print(f"RK4 loop: {loop} (TELEOP_KERNEL={kernel.mode()})")

    t, c, ratio = bench_prediction(arm, costs)
    print(f"prediction 0.9 s: {t:7.1f} µs for {fmt_counts(c)} "
          f"({aba_equivalents(c, costs):.0f} aba-eq) -> {ratio:.2f}x its bound")  # fmt: skip

    t, c, ratio = bench_plant_step(arm, costs)
    print(f"plant step (1 kHz): {t:6.1f} µs for {fmt_counts(c)} "
          f"({aba_equivalents(c, costs):.2f} aba-eq) -> {ratio:.2f}x its bound")  # fmt: skip

    r = bench_paper_under(arm, costs, args.repeat)
    print(f"controller tick (paper-under, identity): p50 {r['tick_p50_ms']:.3f} ms, "
          f"p99 {r['tick_p99_ms']:.3f} ms, p50 bound {r['tick_eq_p50']:.0f} aba-eq; "
          f"tick ÷ bound: p50 {r['tick_ratio_p50']:.2f}x, "
          f"whole run {r['tick_ratio_sum']:.2f}x")  # fmt: skip
    print(f"paper-under in process: {r['wall_s']:.3f} s wall for {r['sim_s']:.1f} s simulated = "
          f"{r['sim_s'] / r['wall_s']:.2f}x real time; bound {r['run_eq']:,.0f} aba-eq × "
          f"{r['aba_us']:.3f} µs = {r['run_eq'] * r['aba_us'] * 1e-6:.3f} s "
          f"({fmt_counts(r['counts'])}) -> {r['run_ratio']:.2f}x its bound; the controller's "
          f"compute is {100 * r['ctrl_share']:.0f} % of the wall time")  # fmt: skip

    if not args.no_exact:
        p50 = {}
        for mode in ("identity", "exact", "identity", "exact"):
            tick = paper_under(arm, mode).trace.compute_time_s
            p50[mode] = min(p50.get(mode, np.inf), float(np.median(tick)))
        print(f"exact-gradient tick p50 {p50['exact'] * 1e3:.3f} ms ÷ identity's "
              f"{p50['identity'] * 1e3:.3f} ms = "
              f"{p50['exact'] / p50['identity']:.2f}x")  # fmt: skip
    if not args.no_realtime:
        flags = bench_realtime.demo_flags(args)
        print(f"\nthe realtime demo, {bench_realtime.flags_text(flags)} "
              f"(load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}):")  # fmt: skip
        with tempfile.TemporaryDirectory(prefix="bench-bound-") as tmp:
            for i, rate in enumerate(bench_realtime.RATES_HZ):
                port = bench_realtime.BASE_PORT + 4 * i
                m = bench_realtime.run_demo(rate, bench_realtime.REPEAT, Path(tmp), port, flags)
                bench_realtime.report(rate, m)
    print(f"load average at end: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
