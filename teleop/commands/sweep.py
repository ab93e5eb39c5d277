"""``teleop sweep``: a grid of in-process runs on Dask, into one Parquet table."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from teleop.experiment.flags import add_scenario_flags
from teleop.sweep.execute import CONNECT_TIMEOUT_S

EPILOG = """\
keys: a scenario field (delay_s is the command path's delay; initial_estimate_s, controller,
gamma, beta_s, rate_hz, duration_s, max_age_s, link_seed, ...), link.KEY or state_link.KEY for
a link setting of the command or state path (KEY as in `teleop link --help`: jitter_std_s,
loss_p, ramp_to_s, ...), or replicate. Values: V1,V2,... or START:STOP:STEP (STOP included).

examples:
  teleop sweep --grid delay_s=0.3,0.6 --grid initial_estimate_s=0,0.5 \\
      --grid controller=adaptive,fixed --duration 3 --out sweeps/small
  teleop sweep stability-map --workers 2
  teleop sweep my_spec.toml --scheduler tcp://head:8786
  teleop sweep --rerun 47cd8f492dcad998 --out sweeps/small
"""


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``teleop sweep`` to the root parser."""
    from teleop.sweep.studies import STUDIES

    p = sub.add_parser(
        "sweep",
        help="run a grid of in-process runs on Dask into one Parquet table",
        description="Runs every point of a grid of settings in process (simulated time, "
        "deterministic), on an embedded Dask cluster or an existing one, into "
        "OUT/results.parquet; run again to finish an interrupted sweep.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "target",
        nargs="?",
        help=f"a study ({', '.join(STUDIES)}), a spec file (.toml) or a preset; default: custom",
    )
    p.add_argument(
        "--grid",
        action="append",
        default=[],
        metavar="KEY=VALUES",
        help="a swept key and its values (repeatable; the last varies fastest)",
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        dest="fixed",
        help="a fixed setting for every run, in the grid's keys (repeatable)",
    )
    p.add_argument(
        "--replicates",
        type=int,
        help="runs per grid point, each its own seed (default: the spec's, else 1)",
    )
    p.add_argument("--out", type=Path, help="output folder (default: sweeps/NAME)")
    p.add_argument(
        "--workers",
        type=int,
        help="local Dask worker processes (default: one per core; 0: no Dask)",
    )
    p.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="use a running Dask scheduler, e.g. tcp://HOST:8786 (default: none, an embedded "
        "cluster of --workers)",
    )
    p.add_argument(
        "--scheduler-timeout",
        type=float,
        default=CONNECT_TIMEOUT_S,
        metavar="S",
        help=f"wait this long for --scheduler to answer [s] (default: {CONNECT_TIMEOUT_S:g})",
    )
    p.add_argument("--batch", type=int, help="runs per Dask task (default: automatic)")
    p.add_argument(
        "--keep-runs",
        default="none",
        metavar="WHICH",
        help="keep run folders: none, all, diverged, worst:N, best:N (by RMS error of "
        "the last 3 s) or run_ids (default: none)",
    )
    p.add_argument("--retry-errors", action="store_true", help="run error rows again")
    p.add_argument(
        "--rerun",
        metavar="RUN_ID",
        help="run one run of the sweep in --out again, with its recording and "
        "figures, into OUT/runs/RUN_ID (default: none, run the sweep)",
    )
    p.add_argument("--no-report", action="store_true", help="a study: skip figures and report")
    add_scenario_flags(
        p.add_argument_group("base scenario (before the study's and --set)"), positional=False
    )
    p.set_defaults(func=run_command)


def run_command(args: argparse.Namespace) -> int:
    """Plan the sweep, run what is missing, print the summary (and a study's report)."""
    from teleop.errors import ConfigError
    from teleop.experiment.flags import scenario_argv
    from teleop.experiment.progress import ProgressBar
    from teleop.sweep import studies
    from teleop.sweep.execute import runner
    from teleop.sweep.grid import parse_assignment
    from teleop.sweep.plan import plan
    from teleop.sweep.session import check_same_sweep, parse_keep, pending, run_sweep, spec_doc
    from teleop.transport.signals import install_termination_handlers

    if args.rerun is not None:
        return _rerun(args)
    if args.batch is not None and args.batch < 1:
        raise ConfigError("--batch", args.batch, "must be >= 1")
    study = studies.STUDIES.get(args.target or "")
    sweep = _target(args, study)
    axes = dict(parse_assignment(w, "--grid") for w in args.grid)
    fixed = dict(parse_assignment(w, "--set") for w in args.fixed)
    keep = parse_keep(args.keep_runs)
    base = _base(args)
    sweep = sweep.overridden(axes, fixed, args.replicates)
    runs = plan(base, sweep)
    out = args.out or Path("sweeps") / sweep.name
    doc = spec_doc(sweep, scenario_argv(base), runs)
    bar = ProgressBar(f"{sweep.name:>14}")
    started = time.monotonic()

    def progress(done: int, total: int) -> None:
        if total:
            elapsed = time.monotonic() - started
            eta = elapsed / done * (total - done) if done else float("nan")
            bar(done / total, f"{done}/{total} runs  ETA {_duration(eta)}")

    check_same_sweep(out, doc)
    install_termination_handlers()  # Ctrl-C and SIGTERM save the table and end with 130
    todo = pending(out, runs, args.retry_errors)
    # Nothing to run (and nothing to keep): no cluster to start.
    idle = todo == 0 and keep.rule == "none"
    try:
        scheduler = None if idle else args.scheduler
        with runner(0 if idle else args.workers, scheduler, args.scheduler_timeout) as where:
            if todo:
                print(
                    f"{sweep.name}: {todo} of {len(runs)} runs to do on {where.where} -> {out}/",
                    file=sys.stderr,
                )
            outcome = run_sweep(
                runs,
                doc,
                out,
                where,
                keep=keep,
                retry_errors=args.retry_errors,
                batch=args.batch,
                progress=progress,
            )
    except KeyboardInterrupt:
        left = pending(out, runs, args.retry_errors)
        print(
            f"\n{sweep.name}: interrupted; {len(runs) - left} of {len(runs)} runs are in "
            f"{out / 'results.parquet'}; the same command runs the other {left}",
            file=sys.stderr,
        )
        return 130
    c = outcome.counts
    print(
        f"{sweep.name}: {outcome.total} runs: {c['ok']} ok, {c['diverged']} diverged, "
        f"{c['error']} errors; {outcome.total - outcome.skipped} run now, {outcome.skipped} "
        f"skipped (already in the table); {_duration(outcome.wall_s)}; "
        f"table: {out / 'results.parquet'}"
    )
    if outcome.first_error is not None:
        print(f"  {c['error']} run(s) raised; the first: {outcome.first_error} (column `error`)")
    if outcome.kept:
        print(f"  kept {len(outcome.kept)} run folder(s) under {out / 'runs'}/")
    if study is not None and not args.no_report:
        written = study.report(out)
        print(f"  report: {written}")
    return 0


def _target(args: argparse.Namespace, study):  # noqa: ANN001, ANN202 (lazily imported types)
    """The sweep the positional argument names: a study, a spec file or a preset's one run.

    Sets ``args.preset`` for :func:`_base` (None unless the target is a preset).
    """
    from teleop.errors import ConfigError
    from teleop.experiment.scenario import PRESETS
    from teleop.sweep.grid import Grid, Sweep, load_spec
    from teleop.sweep.studies import STUDIES

    target, args.preset = args.target, None
    if study is not None:
        return study.sweep()
    if target is None:
        return Sweep("sweep", (Grid(),))
    if target.endswith(".toml") or Path(target).is_file():
        return load_spec(Path(target))
    if target in PRESETS:
        args.preset = target
        return Sweep(target, (Grid(name=target),))
    raise ConfigError(
        "target",
        target,
        f"is no study ({', '.join(STUDIES)}), spec file or preset ({', '.join(PRESETS)})",
    )


def _base(args: argparse.Namespace):  # noqa: ANN202 (a Scenario; imported lazily)
    from teleop.errors import ConfigError
    from teleop.experiment.flags import scenarios_from_args

    found = scenarios_from_args(args)
    if len(found) != 1:
        raise ConfigError("target", args.preset, f"describes {len(found)} runs; sweep one")
    return found[0]


def _duration(s: float) -> str:
    if s != s:  # nan
        return "?"
    s = int(round(s))
    return f"{s // 60}m{s % 60:02d}s" if s >= 60 else f"{s}s"


def _rerun(args: argparse.Namespace) -> int:
    """Re-run one run of a finished sweep with its recording and figures."""
    from teleop.errors import ConfigError
    from teleop.sweep.session import RESULTS, RUNS
    from teleop.sweep.table import read_rows
    from teleop.sweep.worker import Job, run_job

    if args.out is None:
        raise ConfigError("--rerun", args.rerun, "needs --out, the sweep's folder")
    rows = [r for r in read_rows(args.out / RESULTS) if r["run_id"] == args.rerun]
    if not rows:
        raise ConfigError("--rerun", args.rerun, f"is no run of {args.out / RESULTS}")
    row = rows[0]
    folder = args.out / RUNS / args.rerun
    new = run_job(Job(args.rerun, tuple(row["argv"]), str(folder)))
    if new["status"] == "error":
        raise ConfigError("--rerun", args.rerun, f"raised: {new['error']}")
    same = all(
        new.get(k) == row.get(k)
        for k in new
        if k in row and k not in ("wall_time_s", "host") and not isinstance(new[k], list)
    )
    note = "same metrics as its row" if same else "its metrics DIFFER from its row"
    print(
        f"run {args.rerun}: {new['status']}, {note}; folder: {folder}/ "
        f"(recording: rerun {folder / 'recording.rrd'})"
    )
    return 0
