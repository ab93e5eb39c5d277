"""teleop sweep without a cluster: keys, values, plans, run_ids, tables, keep rules, errors."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pyarrow.parquet as pq
import pytest
from inproc import teleop as here

from teleop.control.controller import ControllerMode
from teleop.errors import ConfigError
from teleop.experiment.flags import scenario_from_argv
from teleop.experiment.scenario import Scenario, preset
from teleop.link import ConstantDelay, LinkConfig
from teleop.sweep import keys
from teleop.sweep.grid import Grid, Sweep, load_spec, parse_range, parse_values
from teleop.sweep.plan import plan, run_id_of, seed_of
from teleop.sweep.session import Keep, chosen, parse_keep
from teleop.sweep.studies import STUDIES
from teleop.sweep.table import TIMING_COLUMNS


def one(grid: Grid) -> Sweep:
    return Sweep(grid.name, (grid,))


SMALL = ["--grid", "delay_s=0.2,0.4", "--grid", "controller=adaptive,fixed", "--duration", "1"]


def teleop(*args: str, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "teleop.cli", *args], capture_output=True,
                          text=True, timeout=300, cwd=cwd)  # fmt: skip


# --- keys and values -------------------------------------------------------------------


@pytest.mark.parametrize(
    ("text", "target", "name"),
    [
        ("delay_s", "link", "delay_s"),
        ("link.jitter_std_s", "link", "jitter_std_s"),
        ("state_link.delay_s", "state_link", "delay_s"),
        ("gamma", "field", "controller.estimator.gamma"),
        ("controller.estimator.gamma", "field", "controller.estimator.gamma"),
        ("controller", "field", "controller.mode"),
        ("initial-estimate", "field", "controller.initial_estimate_s"),
        ("rate_hz", "field", "controller.rate_hz"),
        ("max_age_s", "field", "gate.max_age_s"),
        ("replicate", "replicate", "replicate"),
    ],
)
def test_a_key_names_a_field_or_a_link_setting(text, target, name):
    assert keys.resolve(text) == keys.Key(text, target, name)


@pytest.mark.parametrize("text", ["nope", "link.nope", "state_link.gamma", ""])
def test_an_unknown_key_is_one_config_error(text):
    with pytest.raises(ConfigError, match="grid key"):
        keys.resolve(text)


def test_two_spellings_of_one_key_are_refused():
    with pytest.raises(ConfigError, match="sets the same"):
        Grid().overridden({"gamma": "1,2", "controller.estimator.gamma": "3,4"}, {})


def test_keys_change_the_scenario_as_the_flags_do():
    k = {t: keys.resolve(t) for t in ("delay_s", "controller", "gamma", "state_link.delay_s")}
    s = keys.apply(
        Scenario(),
        {k["delay_s"]: "0.3", k["controller"]: "fixed", k["gamma"]: "0.5",
         k["state_link.delay_s"]: "0.05"},
    )  # fmt: skip
    flags = scenario_from_argv(
        ["--delay", "0.3", "--controller", "fixed", "--gamma", "0.5",
         "--state-link-set", "delay_s=0.05"]
    )  # fmt: skip
    assert s == flags
    assert s.link == LinkConfig(ConstantDelay(0.3)) and s.controller.mode is ControllerMode.FIXED


def test_a_bad_value_names_its_key():
    with pytest.raises(ConfigError, match="link.delay_s"):
        keys.apply(Scenario(), {keys.resolve("delay_s"): "-1"})
    with pytest.raises(ConfigError, match="^gamma="):
        keys.apply(Scenario(), {keys.resolve("gamma"): "x"})


def test_a_range_includes_its_stop_and_has_no_float_noise():
    assert parse_range("d", "0.1:1.2:0.1") == [f"{x / 10!r}" for x in range(1, 13)]
    assert parse_range("n", "1:5:2") == ["1", "3", "5"]
    assert parse_values("c", "adaptive, fixed") == ["adaptive", "fixed"]
    assert parse_values("x", [0, 0.5, True]) == ["0", "0.5", "true"]


@pytest.mark.parametrize("text", ["1:0:0.1", "0:1:0", "0:1:x", "0:1:1e-9", "a,,b", "a,a"])
def test_bad_values_are_refused(text):
    with pytest.raises(ConfigError):
        parse_values("k", text)


def test_the_grid_runs_every_point_once_the_last_axis_fastest():
    g = Grid().overridden({"delay_s": "0.3,0.6", "controller": "adaptive,fixed"}, {}, 2)
    points = [({k.text: v for k, v in p.items()}, r) for p, r in g.points()]
    assert g.size == len(points) == 8
    assert points[:3] == [
        ({"delay_s": "0.3", "controller": "adaptive"}, 0),
        ({"delay_s": "0.3", "controller": "adaptive"}, 1),
        ({"delay_s": "0.3", "controller": "fixed"}, 0),
    ]


def test_a_spec_file_gives_the_same_grid_as_the_flags(tmp_path):
    spec = tmp_path / "s.toml"
    spec.write_text(
        'name = "x"\nreplicates = 2\n[set]\nduration_s = 1\n'
        '[grid]\ndelay_s = "0.2:0.4:0.2"\ncontroller = ["adaptive", "fixed"]\n'
    )
    flags = Grid(name="x").overridden(
        {"delay_s": "0.2,0.4", "controller": "adaptive,fixed"}, {"duration_s": "1"}, 2
    )
    assert load_spec(spec).parts == (replace(flags, part="1"),)


@pytest.mark.parametrize(
    "text",
    ["[grid]\nnope = [1]\n", "bogus = 1\n", "[grid\n", "[set]\ndelay_s = [1, 2]\n", "grid = 3\n"],
)
def test_a_bad_spec_names_its_file(tmp_path, text):
    spec = tmp_path / "bad.toml"
    spec.write_text(text)
    with pytest.raises(ConfigError, match="bad.toml"):
        load_spec(spec)


def test_cases_set_several_keys_and_parts_concatenate(tmp_path):
    spec = tmp_path / "c.toml"
    spec.write_text(
        "[set]\nduration_s = 1\n"
        "[[part]]\n[part.grid]\ndelay_s = [0.2, 0.4]\n"
        '[[part]]\n[part.cases]\npair = ["delay_s=0.3 initial_estimate_s=0.25", '
        '"state_link.delay_s=0.05 gamma=0.5"]\n'
    )
    runs = plan(Scenario(), load_spec(spec))
    assert [{k: v for k, v in r.params if v is not None} for r in runs] == [
        {"part": "1", "delay_s": "0.2"},
        {"part": "1", "delay_s": "0.4"},
        {"part": "2", "pair": "delay_s=0.3 initial_estimate_s=0.25", "delay_s": "0.3",
         "initial_estimate_s": "0.25"},
        {"part": "2", "pair": "state_link.delay_s=0.05 gamma=0.5", "state_link.delay_s": "0.05",
         "gamma": "0.5"},
    ]  # fmt: skip
    columns = ["part", "delay_s", "pair", "initial_estimate_s", "state_link.delay_s", "gamma"]
    assert all([k for k, _ in r.params] == columns for r in runs)  # one set of columns
    third = scenario_from_argv(runs[2].argv)
    assert third.link.profile == ConstantDelay(0.3)
    assert third.controller.initial_estimate_s == 0.25 and third.duration_s == 1.0
    fourth = scenario_from_argv(runs[3].argv)
    assert fourth.state_link.profile == ConstantDelay(0.05)
    assert fourth.controller.estimator.gamma == 0.5
    for bad in ('[cases]\ndelay_s = ["gamma=1"]\n', '[cases]\nc = ["nope=1"]\n',
                '[cases]\nc = "gamma=1"\n', '[cases]\nc = ["gamma"]\n'):  # fmt: skip
        spec.write_text(bad)
        with pytest.raises(ConfigError, match="c.toml"):
            load_spec(spec)


def test_a_parts_own_fixed_settings_are_columns_the_shared_ones_not():
    sweep = Sweep("x", (
        Grid().overridden({"delay_s": "0.2,0.4"}, {"controller": "adaptive", "duration_s": "1"}),
        Grid().overridden({"delay_s": "0.3"}, {"controller": "fixed", "duration_s": "1"}),
    ))  # fmt: skip
    runs = plan(Scenario(), sweep)
    assert [r.params for r in runs] == [
        (("part", "1"), ("delay_s", "0.2"), ("controller", "adaptive")),
        (("part", "1"), ("delay_s", "0.4"), ("controller", "adaptive")),
        (("part", "2"), ("delay_s", "0.3"), ("controller", "fixed")),
    ]


def test_every_study_spec_loads_and_is_large_enough():
    assert {"stability-map", "tracking", "impairments", "gains"} <= set(STUDIES)
    assert STUDIES["stability-map"].sweep().size >= 200
    for study in STUDIES.values():
        assert plan(Scenario(), study.sweep())  # every point is a valid scenario


# --- plans and run_ids -------------------------------------------------------------------


def test_the_run_id_is_a_function_of_the_resolved_configuration():
    a = preset("paper-under")[0]
    assert run_id_of(a, 0) == run_id_of(replace(a, name="other"), 0)  # the name is no setting
    assert run_id_of(a, 0) != run_id_of(a, 1)
    b = keys.apply(a, {keys.resolve("gamma"): "0.5"})
    assert run_id_of(a, 0) != run_id_of(b, 0)
    same = keys.apply(a, {keys.resolve("delay_s"): "0.90"})  # typed differently, same value
    assert run_id_of(a, 0) == run_id_of(same, 0)


def test_the_seed_derives_from_the_run_id_unless_the_sweep_sets_it():
    runs = plan(Scenario(), one(Grid().overridden({"delay_s": "0.2,0.4"}, {}, 2)))
    assert len({r.run_id for r in runs}) == 4
    for r in runs:
        assert scenario_from_argv(r.argv).link_seed == seed_of(r.run_id)
    fixed = plan(Scenario(), one(Grid().overridden({"delay_s": "0.2,0.4"}, {"link_seed": "7"})))
    assert {scenario_from_argv(r.argv).link_seed for r in fixed} == {7}


def test_identical_configurations_run_once():
    runs = plan(Scenario(), one(Grid().overridden({"delay_s": "0.2,0.20,0.4"}, {})))
    assert [dict(r.params)["delay_s"] for r in runs] == ["0.2", "0.4"]


def test_a_grid_point_the_scenario_rejects_fails_the_plan_naming_it():
    g = Grid().overridden({"delay_s": "0.5,2.5"}, {})  # 2.5 s > the gate's max_age 2 s
    with pytest.raises(ConfigError, match="delay_s=2.5"):
        plan(Scenario(), one(g))


def test_keep_rules():
    assert parse_keep("worst:3") == Keep("worst", 3)
    rows = [
        {"run_id": "a", "status": "ok", "rms_error_last3s_rad": 0.1},
        {"run_id": "b", "status": "diverged", "rms_error_last3s_rad": 0.05},
        {"run_id": "c", "status": "ok", "rms_error_last3s_rad": 0.3},
        {"run_id": "d", "status": "error", "rms_error_last3s_rad": None},
    ]
    assert chosen(parse_keep("worst:2"), rows) == ["b", "c"]
    assert chosen(parse_keep("best:1"), rows) == ["a"]
    assert chosen(parse_keep("diverged"), rows) == ["b"]
    assert chosen(parse_keep("all"), rows) == ["a", "b", "c"]
    for bad in ("worst:0", "worst:x", "sometimes"):
        with pytest.raises(ConfigError, match="--keep-runs"):
            parse_keep(bad)


# --- the command, in this process (--workers 0) -------------------------------------------


def test_a_sweep_writes_one_row_per_run_with_its_keys_and_metrics(tmp_path):
    out = tmp_path / "s"
    r = teleop("sweep", *SMALL, "--workers", "0", "--out", str(out))
    assert r.returncode == 0, r.stderr
    assert "4 runs:" in r.stdout and "4 run now, 0 skipped" in r.stdout
    t = pq.read_table(out / "results.parquet")
    assert t.num_rows == 4
    cols = t.column_names
    assert cols[:5] == ["run_id", "status", "error", "delay_s", "controller"]
    for name in ("rms_error_last3s_rad", "delay_settle_time_s", "diverged", *TIMING_COLUMNS):
        assert name in cols
    rows = t.to_pylist()
    assert [(x["delay_s"], x["controller"]) for x in rows] == [
        (0.2, "adaptive"), (0.2, "fixed"), (0.4, "adaptive"), (0.4, "fixed")
    ]  # fmt: skip
    assert all(x["status"] == ("diverged" if x["diverged"] else "ok") for x in rows)
    # each row's metrics are those of `teleop experiment` with the row's flags
    one = rows[2]
    exp = teleop("experiment", *one["argv"], "--json")
    metrics = json.loads(exp.stdout)
    for k, v in metrics.items():
        if k not in ("wall_time_s", "name"):
            assert one[k] == v, k
    doc = json.loads((out / "sweep.json").read_text())
    assert doc["grid"] == {"delay_s": ["0.2", "0.4"], "controller": ["adaptive", "fixed"]}

    again = teleop("sweep", *SMALL, "--workers", "0", "--out", str(out))
    assert again.returncode == 0 and "0 run now, 4 skipped" in again.stdout
    other = teleop("sweep", "--grid", "delay_s=0.3", "--workers", "0", "--out", str(out))
    assert other.returncode == 2 and "holds another sweep" in other.stderr
    assert len(other.stderr.strip().splitlines()) == 1


def test_a_run_that_raises_is_an_error_row_and_the_sweep_finishes(tmp_path):
    good, bad = tmp_path / "good.toml", tmp_path / "bad.toml"
    pose = "[0.00, 0.35, 0.00, 1.20, 0.00, 0.40, 0.00]"
    good.write_text(f"waypoints = [{pose}, {pose.replace('0.35', '0.45')}]\ndurations_s = 1\n")
    bad.write_text(f"waypoints = [{pose}, {pose.replace('1.20', '99.0')}]\ndurations_s = 1\n")
    out = tmp_path / "s"
    r = teleop("sweep", "--grid", f"waypoints_file={good},{bad}", "--delay", "0.2",
               "--workers", "0", "--out", str(out))  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert "1 ok" in r.stdout and "1 errors" in r.stdout and "raised" in r.stdout
    rows = pq.read_table(out / "results.parquet").to_pylist()
    assert [x["status"] for x in rows] == ["ok", "error"]
    assert rows[0]["error"] is None and "TrajectoryError" in rows[1]["error"]
    assert rows[1]["rms_error_last3s_rad"] is None


def test_keep_and_rerun_write_the_run_folder_with_the_same_metrics(tmp_path):
    out = tmp_path / "s"
    r = teleop("sweep", *SMALL, "--workers", "0", "--out", str(out), "--keep-runs", "worst:1")
    assert r.returncode == 0, r.stderr
    rows = pq.read_table(out / "results.parquet").to_pylist()
    worst = chosen(Keep("worst", 1), rows)[0]
    kept = json.loads((out / "runs" / worst / "metrics.json").read_text())
    row = next(x for x in rows if x["run_id"] == worst)
    assert kept["rms_error_last3s_rad"] == row["rms_error_last3s_rad"]
    assert [p.name for p in (out / "runs").iterdir()] == [worst]
    other = next(x["run_id"] for x in rows if x["run_id"] != worst)
    rr = teleop("sweep", "--rerun", other, "--out", str(out))
    assert rr.returncode == 0, rr.stderr
    assert "same metrics as its row" in rr.stdout
    assert (out / "runs" / other / "recording.rrd").is_file()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--grid", "nope=1"], "grid key"),
        (["--grid", "delay_s"], "KEY=VALUES"),
        (["--grid", "delay_s=0:1:0"], "STEP"),
        (["--grid", "delay_s=-1"], "delay_s"),
        (["--set", "gamma=1,2"], "gamma"),
        (["--workers", "-1"], "--workers"),
        (["--scheduler", "tcp://127.0.0.1:1", "--scheduler-timeout", "0"], "--scheduler-timeout"),
        (["--workers", "1", "--scheduler", "tcp://127.0.0.1:1"], "--scheduler"),
        (["--rerun", "0123456789abcdef"], "is no run of"),
        (["missing-spec.toml"], "cannot be read"),
        (["paper-fixed"], "4 runs"),
        (["nonsense"], "is no study"),
        (["--keep-runs", "sometimes"], "--keep-runs"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(tmp_path, monkeypatch, args, message):
    monkeypatch.chdir(tmp_path)
    r = here("sweep", *args, "--out", str(tmp_path / "s"))
    assert r.returncode == 2, (r.stdout, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0] and "Traceback" not in r.stderr


def test_a_users_controller_is_a_grid_value(tmp_path):
    repo = Path(__file__).resolve().parents[1]
    example = "docs/examples/compass_search.py:CompassSearch"
    out = str(tmp_path / "s")
    r = teleop("sweep", "--grid", f"controller=adaptive,{example}", "--delay", "0.3",
               "--duration", "1", "--workers", "0", "--out", out, cwd=repo)  # fmt: skip
    assert r.returncode == 0, r.stderr
    rows = pq.read_table(tmp_path / "s" / "results.parquet").to_pylist()
    assert [x["controller"] for x in rows] == ["adaptive", example]
    assert all(x["status"] == "ok" for x in rows)
    assert rows[0]["delay_final_s"] != rows[1]["delay_final_s"]  # two different laws ran
