"""``teleop review``: run folders compared (table, figures, compare.rrd), sweep folders summarized.

The run folders are synthetic (a trace written with ``RunTrace.write_csv`` and a hand-written
metrics.json, in the layout ``teleop experiment --out`` writes); the sweep folder is a table
written with pyarrow following the sweep schema.
"""

from __future__ import annotations

import contextlib
import io
import json
import math

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from rerun.chunk import RrdReader

from teleop.cli import OneLineParser, build_parser, run_reporting_errors
from teleop.commands import review
from teleop.recording import paths
from teleop.recording.readback import entity_paths, has_blueprint, scalar_series
from teleop.review.folders import unique_labels
from teleop.review.sweep import RANK_METRIC, load_sweep, summary
from teleop.review.table import flatten, format_value, metrics_table
from teleop.trace import RunTrace

RATE_HZ = 100.0
N = 150  # 1.5 s at the controller's 100 Hz: a few 3D frames, fast to log


def synthetic_trace(seed: int, delay_s: float) -> RunTrace:
    """Sinusoids with a seeded offset; D̂ rises from 0 onto ``delay_s``."""
    rng = np.random.default_rng(seed)
    t = np.arange(N) / RATE_HZ
    phase = np.arange(7) * 0.4 + seed
    q_ref = 0.3 * np.sin(2 * np.pi * 0.5 * t[:, None] + phase)
    q = q_ref + rng.normal(0, 0.01, (N, 7))
    tau = 10.0 * np.sin(2 * np.pi * 0.7 * t[:, None] + phase)
    return RunTrace(
        t_s=t,
        q=q,
        qd=np.gradient(q, 1 / RATE_HZ, axis=0),
        q_ref=q_ref,
        tau_cmd=tau,
        tau_applied=tau,
        delay_estimate_s=delay_s * (1 - np.exp(-3 * t)),
        delay_true_s=np.full(N, delay_s),
        compute_time_s=rng.uniform(1e-4, 3e-4, N),
    )


def metrics_of(trace: RunTrace, seed: int) -> dict:
    return {
        "delay_true_s": float(trace.delay_true_s[0]),
        "delay_settle_time_s": None if seed == 2 else 0.5 + seed,
        "rms_error_last3s_rad": float(np.sqrt(np.mean(trace.err**2))),
        "max_abs_torque_nm": np.abs(trace.tau_cmd).max(axis=0).tolist(),
        "diverged": False,
        "operator": {"ticks": N, "deadline_misses": seed},
        **({"only_in_run_1": 1} if seed == 1 else {}),
    }


@pytest.fixture(scope="module")
def run_dirs(tmp_path_factory):
    """Three run folders, two of the same name; the third has no recording.rrd."""
    root = tmp_path_factory.mktemp("runs")
    dirs = [root / "a" / "paper-under", root / "b" / "paper-under", root / "odd name"]
    for seed, d in enumerate(dirs):
        d.mkdir(parents=True)
        trace = synthetic_trace(seed, delay_s=0.4 + 0.25 * seed)
        trace.write_csv(d / "timeseries.csv")
        (d / "metrics.json").write_text(json.dumps(metrics_of(trace, seed)))
        if seed < 2:
            (d / "recording.rrd").write_bytes(b"")  # present; review builds from the trace
    return dirs


def run_cli(argv: list[str]) -> int:
    """``teleop review ARGV`` through the CLI's parser class and error handling."""
    parser = OneLineParser(prog="teleop")
    review.register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["review", *argv])
    return run_reporting_errors("teleop review", args.func, args)


@pytest.fixture(scope="module")
def reviewed(run_dirs, tmp_path_factory):
    """``teleop review`` of the three run folders, run once: (out dir, stdout, stderr)."""
    out = tmp_path_factory.mktemp("review")
    stdout, stderr = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
        status = run_cli([*map(str, run_dirs), "--out", str(out)])
    assert status == 0, stderr.getvalue()
    return out, stdout.getvalue(), stderr.getvalue()


LABELS = ["a-paper-under", "b-paper-under", "odd_name"]


def test_the_cli_registers_review():
    args = build_parser().parse_args(["review", "x"])
    assert args.func is review.run_command


def test_labels_are_folder_names_made_unique(run_dirs, tmp_path):
    assert unique_labels(run_dirs) == LABELS
    x, x2 = tmp_path / "x", tmp_path / "x-2"
    parent = tmp_path.name
    assert unique_labels([x, x, x2]) == [f"{parent}-x", f"{parent}-x-2", "x-2"]
    assert unique_labels([tmp_path / "é ü"]) == ["___"]


def test_run_prefixes():
    assert paths.under(paths.run_root("a-1.5_x"), paths.error("right_s0")) == (
        "/runs/a-1.5_x/errors/right_s0"
    )
    assert paths.under("", paths.DELAY_ESTIMATE) == paths.DELAY_ESTIMATE
    for bad in ("", "a b", "a/b", "é"):
        with pytest.raises(ValueError):
            paths.run_root(bad)


def test_values_are_compact():
    assert format_value(None) == "null"
    assert format_value(True) == "true"
    assert format_value(0.0032928892847669472) == "0.003293"
    assert format_value([8.19408, 33.8757, 0.2316]) == "[8.19 33.9 0.232]"
    assert format_value(list(range(20))) == "[0 1 2 … 17 18 19 (n=20)]"
    assert format_value(math.inf) == "inf"


def test_metrics_table_has_a_column_per_run_and_a_row_per_metric():
    runs = [{"a": 1.5, "nested": {"b": [1.0, 2.0]}}, {"a": None, "c": "x"}]
    lines = metrics_table(["r1", "r2"], runs).splitlines()
    assert lines[0].split() == ["metric", "r1", "r2"]
    rows = {line.split()[0]: line.split()[1:] for line in lines[2:]}
    assert rows == {"a": ["1.5", "null"], "nested.b": ["[1", "2]", "-"], "c": ["-", "x"]}
    assert list(flatten({"x": {"y": {"z": 1}}})) == ["x.y.z"]


def test_runs_table_printed_with_every_metric(reviewed, run_dirs):
    _, stdout, _ = reviewed
    lines = stdout.splitlines()
    assert lines[0].split() == ["metric", *LABELS]
    names = [line.split()[0] for line in lines[2:]]
    expected = list(dict.fromkeys(k for d in run_dirs for k in flatten(_metrics(d))))
    assert names == expected
    row = next(line for line in lines if line.startswith("only_in_run_1"))
    assert row.split()[1:] == ["-", "1", "-"]


def _metrics(d):
    return json.loads((d / "metrics.json").read_text())


def test_missing_recording_is_reported(reviewed):
    _, _, stderr = reviewed
    assert "odd_name: no recording.rrd" in stderr
    assert "a-paper-under: no recording.rrd" not in stderr


def test_comparison_figures_written(reviewed):
    out, _, _ = reviewed
    pngs = sorted(p.name for p in out.glob("*.png"))
    assert pngs == [
        "compare_delay.png",
        "compare_errors.png",
        "compare_joints.png",
        "compare_torques.png",
    ]
    assert all((out / p).stat().st_size > 10_000 for p in pngs)


def test_compare_rrd_holds_every_run_and_a_blueprint(reviewed, arm):
    out, _, _ = reviewed
    rrd = out / "compare.rrd"
    reader = RrdReader(str(rrd))
    assert len(reader.recordings()) == 1
    assert len(reader.blueprints()) == 1 and has_blueprint(rrd)
    present = set(entity_paths(rrd))
    for label in LABELS:
        root = paths.run_root(label)
        for entity in (
            paths.DELAY_ESTIMATE,
            paths.DELAY_TRUE,
            *(paths.error(j) for j in arm.joint_names),
            *(paths.torque_commanded(j) for j in arm.joint_names),
            paths.geometry("right_wrist_0"),
        ):
            assert paths.under(root, entity) in present, (label, entity)
    assert not any(p.startswith(("/errors", "/world", "/delay")) for p in present)


def test_compare_rrd_values_are_each_runs_trace(reviewed, run_dirs, arm):
    out, _, _ = reviewed
    for label, d in zip(LABELS, run_dirs, strict=True):
        trace = RunTrace.read_csv(d / "timeseries.csv")
        root = paths.run_root(label)
        t, err = scalar_series(out / "compare.rrd", paths.under(root, paths.error("right_e1")))
        np.testing.assert_allclose(t, trace.t_s, atol=1e-9)
        np.testing.assert_array_equal(err, trace.err[:, 3])
        _, d_hat = scalar_series(out / "compare.rrd", paths.under(root, paths.DELAY_ESTIMATE))
        np.testing.assert_array_equal(d_hat, trace.delay_estimate_s)


def one_error_line(capsys, argv: list[str]) -> str:
    status = run_cli(argv)
    captured = capsys.readouterr()
    assert status == 2
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("teleop review: error: "), captured.err
    assert "Traceback" not in captured.err
    return lines[0]


def test_bad_paths_are_one_line(tmp_path, capsys):
    assert "does not exist" in one_error_line(capsys, [str(tmp_path / "nope")])
    (tmp_path / "file.txt").write_text("x")
    assert "not a folder" in one_error_line(capsys, [str(tmp_path / "file.txt")])
    (tmp_path / "empty").mkdir()
    assert "neither a run folder" in one_error_line(capsys, [str(tmp_path / "empty")])


def test_bad_run_folders_are_one_line(tmp_path, capsys, run_dirs):
    bad_json = tmp_path / "bad_json"
    bad_json.mkdir()
    (bad_json / "metrics.json").write_text("{not json")
    (bad_json / "timeseries.csv").write_text((run_dirs[0] / "timeseries.csv").read_text())
    assert "metrics.json" in one_error_line(capsys, [str(bad_json)])
    no_csv = tmp_path / "no_csv"
    no_csv.mkdir()
    (no_csv / "metrics.json").write_text("{}")
    assert "no timeseries.csv" in one_error_line(capsys, [str(run_dirs[0]), str(no_csv)])
    bad_csv = tmp_path / "bad_csv"
    bad_csv.mkdir()
    (bad_csv / "metrics.json").write_text("{}")
    (bad_csv / "timeseries.csv").write_text("t_s,q\n0,1\n")
    assert "time series" in one_error_line(capsys, [str(bad_csv)])
    assert "--open" in one_error_line(capsys, [str(run_dirs[0]), "--no-recording", "--open"])


# ---------------------------------------------------------------------------------------------
# Sweep folders

GRID = {
    "delay_s": [0.4, 0.9],
    "initial_estimate_s": [0.0, 0.5, 0.9],
    "link.jitter_std_s": [0.0, 0.01],
}
ERROR_ROW = 7
DIVERGED_ROWS = (4, 10)


def sweep_table() -> pa.Table:
    """12 runs over GRID: one error (nulls for every metric), two diverged."""
    keys = list(GRID)
    points = [
        (d, e, j) for d in GRID["delay_s"] for e in GRID["initial_estimate_s"]
        for j in GRID["link.jitter_std_s"]
    ]  # fmt: skip
    rng = np.random.default_rng(3)
    rms = rng.uniform(0.002, 0.05, len(points))
    rms[list(DIVERGED_ROWS)] = [0.7, math.inf]
    cols: dict[str, list] = {
        "run_id": [f"r{i:03d}" for i in range(len(points))],
        "status": ["diverged" if i in DIVERGED_ROWS else "ok" for i in range(len(points))],
        "error": [None] * len(points),
        "wall_time_s": rng.uniform(1, 3, len(points)).tolist(),
        "host": ["worker-1"] * len(points),
    }
    for k, key in enumerate(keys):
        cols[key] = [p[k] for p in points]
    cols["rms_error_last3s_rad"] = rms.tolist()
    cols["delay_settle_time_s"] = [None if i % 3 == 0 else 0.1 * i for i in range(len(points))]
    cols["diverged"] = [i in DIVERGED_ROWS for i in range(len(points))]
    cols["max_abs_torque_nm"] = [[float(i), 2.0 * i, 1.0] for i in range(len(points))]
    cols["gradient"] = ["identity"] * len(points)
    cols["status"][ERROR_ROW] = "error"
    cols["error"][ERROR_ROW] = "TeleopError: the plant exited\nsecond line"
    for name in ("rms_error_last3s_rad", "delay_settle_time_s", "diverged",
                 "max_abs_torque_nm", "gradient"):  # fmt: skip
        cols[name][ERROR_ROW] = None
    schema = pa.schema(
        [("run_id", pa.string()), ("status", pa.string()), ("error", pa.string()),
         ("wall_time_s", pa.float64()), ("host", pa.string()),
         *((k, pa.float64()) for k in keys),
         ("rms_error_last3s_rad", pa.float64()), ("delay_settle_time_s", pa.float64()),
         ("diverged", pa.bool_()), ("max_abs_torque_nm", pa.list_(pa.float64())),
         ("gradient", pa.string())]
    )  # fmt: skip
    return pa.table(cols, schema=schema)


@pytest.fixture(params=["file", "dataset"])
def sweep_dir(tmp_path, request):
    """A sweep folder; results.parquet as one file or as a dataset folder of two parts."""
    d = tmp_path / "my sweep"
    d.mkdir()
    table = sweep_table()
    if request.param == "file":
        pq.write_table(table, d / "results.parquet")
    else:
        (d / "results.parquet").mkdir()
        pq.write_table(table.slice(0, 5), d / "results.parquet" / "part-0.parquet")
        pq.write_table(table.slice(5), d / "results.parquet" / "part-1.parquet")
    spec = {"name": "delay-grid", "grid": GRID, "argv": ["--duration", "6"]}
    (d / "sweep.json").write_text(json.dumps(spec))
    kept = d / "runs"
    best = sweep_order()[0]
    (kept / best).mkdir(parents=True)
    (kept / best / "recording.rrd").write_bytes(b"")
    (kept / "r011").mkdir()  # kept without a recording
    (d / "rms_map.png").write_bytes(b"png")
    (d / "report.md").write_text("# report\n")
    return d


def sweep_order() -> list[str]:
    """Run ids with a finite or infinite rms, best first, computed from the table directly."""
    t = sweep_table()
    ids, rms = t.column("run_id").to_pylist(), t.column("rms_error_last3s_rad").to_pylist()
    ranked = [(r, i) for i, r in zip(ids, rms, strict=True) if r is not None and not math.isnan(r)]
    return [i for _, i in sorted(ranked)]


def section(text: str, title: str) -> list[str]:
    """The lines of the block that starts with ``title`` (up to the next blank line)."""
    lines = text.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith(title))
    end = next((i for i in range(start, len(lines)) if not lines[i].strip()), len(lines))
    return lines[start + 1 : end]


def test_sweep_summary(sweep_dir):
    text = summary(load_sweep(sweep_dir))
    assert text.splitlines()[0] == f"sweep delay-grid in {sweep_dir}: 12 runs"
    assert "base flags: --duration 6" in text
    assert "status: ok 9, diverged 2, error 1" in text
    assert "  r007: TeleopError: the plant exited" in text
    assert "grid (3 keys, 12 points):" in text
    assert "  initial_estimate_s: 0, 0.5, 0.9" in text
    assert "  link.jitter_std_s: 0, 0.01" in text

    metrics = {line.split()[0]: line.split() for line in section(text, "metrics")}
    rms = sweep_table().column(RANK_METRIC).to_pylist()
    finite = np.array([r for r in rms if r is not None and math.isfinite(r)])
    assert metrics[RANK_METRIC][1] == str(len(finite))  # the error row's null is left out
    assert metrics[RANK_METRIC][4] == format_value(float(np.median(finite)))
    assert metrics[RANK_METRIC][-1] == "1"  # the inf of the diverged run
    assert metrics["max(max_abs_torque_nm)"][2] == "1"  # each list row by its max: 1 at r000
    assert "  diverged: true in 2 of 11 runs" in text
    assert "  gradient: identity 11" in text
    assert not any(k in metrics for k in ("run_id", "host", "delay_s", "wall_time_s"))

    order = sweep_order()
    best = [line.split()[0] for line in section(text, f"best 5 by {RANK_METRIC}")[2:]]
    worst = [line.split()[0] for line in section(text, f"worst 5 by {RANK_METRIC}")[2:]]
    assert best == order[:5]
    assert worst == order[::-1][:5]
    assert "r007" not in best + worst
    assert worst[0] == "r010"  # rms = inf

    hints = dict(line.strip().split(": ", 1) for line in section(text, "to look at them"))
    assert set(hints) == set(best + worst)
    assert hints[order[0]] == f"rerun '{sweep_dir}/runs/{order[0]}/recording.rrd'"
    rerun = "teleop sweep --rerun {} --out '" + str(sweep_dir) + "'"
    for run_id in set(best + worst) - {order[0]}:
        if run_id == "r011":
            want = f"kept without a recording: teleop review '{sweep_dir}/runs/r011', or "
            assert hints[run_id] == want + rerun.format(run_id)
        else:
            assert hints[run_id] == "not kept: " + rerun.format(run_id)
    assert f"figures in {sweep_dir}: rms_map.png" in text
    assert f"report: {sweep_dir}/report.md" in text


def test_sweep_through_the_cli(sweep_dir, capsys):
    assert run_cli([str(sweep_dir), "--top", "2"]) == 0
    out = capsys.readouterr().out
    assert f"best 2 by {RANK_METRIC}:" in out and "worst 2" in out


def test_sweep_is_reviewed_alone(sweep_dir, run_dirs, capsys):
    line = one_error_line(capsys, [str(run_dirs[0]), str(sweep_dir)])
    assert "reviewed alone" in line
    assert "--serve" in one_error_line(capsys, [str(sweep_dir), "--serve"])


def test_unreadable_sweep_table_is_one_line(tmp_path, capsys):
    (tmp_path / "results.parquet").write_text("not parquet")
    assert "results.parquet" in one_error_line(capsys, [str(tmp_path)])


@pytest.mark.slow
def test_review_of_the_paper_runs(paper_run, arm, tmp_path, capsys):
    """The issue's case: paper-under, paper-over and a fixed-estimate run, from real runs."""
    from teleop.experiment.metrics import scenario_metrics
    from teleop.experiment.outputs import write_run

    dirs = []
    for name, index in (("paper-under", 0), ("paper-over", 0), ("paper-fixed", 1)):
        result = paper_run(name, index)
        metrics = scenario_metrics(result.trace, result.scenario, arm.effort_limit_Nm,
                                   result.wall_time_s, reports=result.reports)  # fmt: skip
        d = tmp_path / "runs" / result.scenario.name
        write_run(d, result, metrics, arm, recording=False, figures=False)
        dirs.append(d)
    out = tmp_path / "review"
    assert run_cli([*map(str, dirs), "--out", str(out)]) == 0
    table = capsys.readouterr().out
    labels = ["paper-under", "paper-over", "paper-fixed-0.85"]
    header = next(line for line in table.splitlines() if "paper-under" in line)
    assert all(label in header for label in labels)
    assert "rms_error_last3s_rad" in table and "delay_settle_time_s" in table
    for name in ("joints", "torques", "errors", "delay"):
        assert (out / f"compare_{name}.png").stat().st_size > 10_000
    rrd = out / "compare.rrd"
    assert len(RrdReader(str(rrd)).blueprints()) == 1 and has_blueprint(rrd)
    present = set(entity_paths(rrd))
    for label in labels:
        root = paths.run_root(label)
        for entity in (paths.DELAY_ESTIMATE, paths.DELAY_TRUE, paths.geometry("right_wrist_0")):
            assert paths.under(root, entity) in present, (label, entity)
