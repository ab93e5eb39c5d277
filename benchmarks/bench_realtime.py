"""The realtime loop at 100 and 200 Hz: ticks, deadlines, CPU per process, the added delay.

Runs ``teleop demo paper-under --rate R --repeat N`` (realtime, all four processes, the viewer
on) for each rate, with the demo's own defaults unless told: ``--isolate auto`` (the operator's
control loop busy-waiting on a CPU of its own, the other threads on the rest: with 3 CPUs or
more, or with 2 where the plant and the link can run at real-time priority), ``--priority
auto`` (the plant and the link under SCHED_FIFO whenever the loop is isolated and the demo may
set it) and ``--cpu-latency auto`` (idle CPUs kept from halting where the demo may ask; all
three in docs/performance.md), and prints, from the run's own reports
(operator_stats, the link's report, metrics.json with each process's CPU sampled from /proc by
the demo):

* ticks run of those the scenario has, tick compute time p50 / p99 / max, missed deadlines, the
  ticks on which D̂ froze because the loop was not keeping its period;
* the control thread's own CPU time per tick, how many of the missed deadlines it spent off its
  CPU (and of those, switched out: preempted or blocked), and each CPU's steal time over the
  run;
* the CPU each process used while the operator ran, as a share of one core, and the link's
  and the viewer's as a ratio to the plant's (which tracks the VM's spell);
* the loop's added delay: D̂ at the end − the link's realized mean delay, and the parts
  measured: the plant's send delay (a state's sampled instant → its put: the physics left to
  integrate, encoding, the put) and the state's age as a tick starts (its put → plant → link →
  operator, the wait for the tick); the rest is
  what no process measures: the command's two trips (operator → link, link → the plant's
  callback thread). The link's release error (how late its spin-wait releases) is printed
  beside them but is not a part: the realized delay already holds it. (A command acts from the
  instant the plant's transport received it, the physics step split there: neither the plant's
  wake-up nor a physics quantization enters; the compute time does not either, since the input
  history holds each command's true send time.)

Usage::

    python benchmarks/bench_realtime.py [--rates 100,200] [--repeat 5] [--isolate auto|on|off]
        [--priority auto|on|off] [--cpu-latency auto|off|US] [--states auto|link|direct]

The machine is named in the output; its timings are noisy (other work on the same cores).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

PROCESSES = ("plant", "link", "viewer", "operator")
RATES_HZ = (100.0, 200.0)
REPEAT = 5  # motions per run (6 s each)
BASE_PORT = 27447  # first of 4 ports per run
LAST_S = 3.0  # D̂'s median over the run's last seconds, beside its last value


#: The demo's flags a run passes on: name -> its choices (None: any value); each defaults to
#: the demo's own ``auto``.
DEMO_FLAGS = {
    "isolate": ("auto", "on", "off"),
    "priority": ("auto", "on", "off"),
    "cpu_latency": None,
    "states": ("auto", "link", "direct"),
}


def add_demo_flags(ap: argparse.ArgumentParser) -> None:
    """``--isolate``, ``--priority``, ``--cpu-latency`` and ``--states``, passed to the demo."""
    for name, choices in DEMO_FLAGS.items():
        flag = "--" + name.replace("_", "-")
        ap.add_argument(flag, default="auto", choices=choices,
                        metavar=None if choices else "auto|off|US",
                        help=f"the demo's {flag} (default: auto, the demo's own)")  # fmt: skip


def demo_flags(args: argparse.Namespace) -> dict[str, str]:
    """The values of :func:`add_demo_flags`' flags, for :func:`run_demo`."""
    return {name: getattr(args, name) for name in DEMO_FLAGS}


def flags_text(flags: dict[str, str]) -> str:
    """The demo's flags as given, for the output."""
    return ", ".join(f"--{k.replace('_', '-')} {v}" for k, v in flags.items())


def run_demo(rate: float, repeat: int, out: Path, port: int, flags: dict[str, str]) -> dict:
    cmd = [sys.executable, "-m", "teleop.cli", "demo", "paper-under", "--rate", repr(rate),
           "--repeat", str(repeat), "--no-figures", "--out", str(out), "--name", f"r{rate:g}",
           "--base-port", str(port), "--allow-hold",
           *(w for k, v in flags.items() for w in (f"--{k.replace('_', '-')}", v))]  # fmt: skip
    t0 = time.monotonic()
    r = subprocess.run(cmd, capture_output=True, text=True, stdin=subprocess.DEVNULL)
    if r.returncode not in (0, 3):
        sys.exit(f"bench_realtime: the demo at {rate:g} Hz failed: {r.stderr.strip()[-500:]}")
    run_dir = out / f"r{rate:g}"
    metrics = json.loads((run_dir / "metrics.json").read_text())
    metrics["bench_wall_s"] = time.monotonic() - t0
    metrics["d_hat_last_median_s"] = last_median(run_dir / "timeseries.csv", LAST_S)
    return metrics


def last_median(trace: Path, span_s: float) -> float:
    """The median of D̂ over the trace's last ``span_s`` [s]: the end value, less one tick's
    noise (the issue's figure takes D̂'s very last value)."""
    with trace.open(newline="") as f:
        rows = [(float(r["t_s"]), float(r["delay_estimate_s"])) for r in csv.DictReader(f)]
    end = rows[-1][0]
    return statistics.median(d for t, d in rows if t >= end - span_s)


def ms(x: float | None) -> str:
    return "n/a" if x is None else f"{x * 1e3:.2f}"


def report(rate: float, m: dict) -> None:
    op, link = m["operator"], m["link"]
    expected = int(round(m["sim_time_s"] * rate)) + 1
    ticks, misses = op["ticks"], op["deadline_misses"]
    limit, prio, cpu = m.get("wakeup_limit_us"), m.get("rt_priority"), m.get("control_cpu")
    print(f"\n--- {rate:g} Hz: period {1e3 / rate:.2f} ms, {m['sim_time_s']:.1f} s of scenario, "
          f"wall {m['run_wall_s']:.1f} s; control loop "
          f"{'placed by the system' if cpu is None else f'alone on CPU {cpu}'}; real-time "
          f"priority {'none' if not prio else ', '.join(f'{r} {p}' for r, p in prio.items())}; "
          f"idle CPUs' wake-up limit {'none' if limit is None else f'{limit} µs'}; states "
          f"{op.get('states', 'link')} ---")  # fmt: skip
    print(f"ticks run {ticks} of {expected} ({ticks / expected:.1%}); compute p50 "
          f"{op['compute_time_p50_ms']:.2f} ms, p99 {op['compute_time_p99_ms']:.2f} ms, max "
          f"{op['compute_time_max_ms']:.2f} ms; deadlines missed {misses} "
          f"({misses / max(ticks, 1):.2%}); states skipped {op['skipped_states']}; D̂ frozen "
          f"on {op.get('overload_ticks', 0)} overloaded ticks")  # fmt: skip
    print(
        f"the control thread's own CPU time per tick p50 {op['cpu_time_p50_ms']:.2f} ms, p99 "
        f"{op['cpu_time_p99_ms']:.2f} ms; of the missed deadlines "
        f"{op['deadline_misses_off_cpu']} were off the CPU (their own CPU time within the "
        f"period), {op['deadline_misses_switched']} of those switched out (preempted or "
        "blocked); "
        "steal (the host running something else) "
        + ", ".join(f"CPU {n} {v:.2%}" for n, v in (m.get("steal_share") or {}).items())
    )
    shares = m.get("cpu_share", {})
    plant = shares.get("plant")
    # The plant's share follows the VM's spell; the others' ratio to it much less.
    ratios = ", ".join(f"{p} {shares[p] / plant:.2f}" for p in ("link", "viewer")
                       if plant and shares.get(p) is not None)  # fmt: skip
    print("CPU while the operator ran, share of one core: "
          + ", ".join(f"{p} {shares.get(p, float('nan')):.1%}" for p in PROCESSES)
          + (f" (÷ the plant's: {ratios})" if ratios else ""))  # fmt: skip
    d_hat, realized = m["delay_final_s"], m["delay_realized_mean_s"]
    added = None if realized is None else d_hat - realized
    age = op.get("state_age_p50_ms")
    age_s = None if age is None else age / 1e3
    release = link["channels"]["command"]["release_error_s"]["median"]
    send_s = m["plant"].get("state_send_delay_s", {}).get("median")
    rest = None if None in (added, age_s, send_s) else added - age_s - send_s
    print(f"added delay D̂ − realized {ms(added)} ms = plant send delay p50 {ms(send_s)} + state "
          f"age p50 {ms(age_s)} + rest (the command's two trips) {ms(rest)}; link release error "
          f"p50 {ms(release)} (in the realized delay) "
          f"(D̂ {d_hat:.4f} s, realized {realized:.5f} s); D̂'s median over the last "
          f"{LAST_S:g} s − realized {ms(m['d_hat_last_median_s'] - realized)} ms (settle "
          f"{m['delay_settle_time_s']} s; hold {m.get('hold_share', 0):.1%})")  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rates", default=",".join(f"{r:g}" for r in RATES_HZ),
                    help="control rates [Hz], comma-separated")  # fmt: skip
    ap.add_argument("--repeat", type=int, default=REPEAT, help="motions per run (6 s each)")
    ap.add_argument("--base-port", type=int, default=BASE_PORT, help="first of 4 ports per run")
    add_demo_flags(ap)
    args = ap.parse_args()
    flags = demo_flags(args)
    print(f"machine: {platform.machine()}, {os.cpu_count()} CPUs, {platform.platform()}, "
          f"Python {platform.python_version()}; load average "
          f"{' '.join(f'{x:.2f}' for x in os.getloadavg())}; {flags_text(flags)}")  # fmt: skip
    with tempfile.TemporaryDirectory(prefix="bench-rt-") as tmp:
        for i, rate in enumerate(float(r) for r in args.rates.split(",")):
            port = args.base_port + 4 * i
            report(rate, run_demo(rate, args.repeat, Path(tmp), port, flags))
    print(f"\nload average at the end: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
