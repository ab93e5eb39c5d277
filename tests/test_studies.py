"""The study reports: synthetic tables shaped like a sweep's (the studies' own grids, error
rows, nulls) give figures and a report.md whose numbers are the table's."""

from __future__ import annotations

import functools
import json
import math
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from teleop.control.estimator import EstimatorConfig
from teleop.experiment.scenario import Scenario
from teleop.sweep.plan import PlannedRun, plan
from teleop.sweep.session import RESULTS, SPEC, spec_doc
from teleop.sweep.studies import STUDIES, common, gains, impairments, stability_map, tracking
from teleop.sweep.table import build_table, write_table
from teleop.sweep.worker import DIVERGED, ERROR, OK

# --- synthetic sweeps --------------------------------------------------------------------


@functools.cache
def planned(name: str) -> list[PlannedRun]:
    """The study's runs as the sweep plans them (on the default scenario)."""
    return plan(Scenario(), STUDIES[name].sweep())


def metrics(**values) -> dict:
    """A full metrics row (every metric named), the given ones set."""
    row = dict.fromkeys(
        ["delay_true_s", "delay_initial_s", "controller", "adaptive", "predictor",
         "delay_final_s", "delay_settle_time_s", "rms_error_last3s_rad", "rms_error_rad",
         "max_error_rad", "saturated_fraction", "sim_time_s", "rate_hz", "gradient",
         "delay_rms_error_s", "delay_max_error_s", "delay_bias_s", "delay_lag_s",
         "delay_overshoot_s", "commands_applied", "commands_held", "commands_stale",
         "commands_out_of_order", "commands_dropped", "hold"]
    )  # fmt: skip
    row.update(max_abs_torque_nm=[1.0] * 7, rate_hz=100.0, gradient="identity", predictor=True,
               commands_applied=600, commands_held=0, commands_stale=0, commands_out_of_order=0,
               commands_dropped=0, hold=False, sim_time_s=9.0)  # fmt: skip
    row.update(values)
    return row


def write_sweep(out: Path, name: str, model) -> list[dict]:
    """Write ``out``'s table and sweep.json; ``model(params)`` gives a run's metrics dict
    (with ``diverged``) or None for an error row. Returns the rows."""
    runs = planned(name)
    rows = []
    for r in runs:
        params = dict(r.params)
        m = model(params)
        row = {"run_id": r.run_id, "host": "test", "wall_time_s": 1.0}
        if m is None:
            row.update(status=ERROR, error="RuntimeError: synthetic failure")
        else:
            row.update(status=DIVERGED if m["diverged"] else OK, error=None, **m)
        rows.append(row)
    table = build_table(
        rows,
        {r.run_id: dict(r.params) for r in runs},
        {r.run_id: r.argv for r in runs},
        [r.run_id for r in runs],
        list(dict.fromkeys(k for r in runs for k, _ in r.params)),
    )
    out.mkdir(parents=True, exist_ok=True)
    write_table(out / RESULTS, table)
    doc = spec_doc(STUDIES[name].sweep(), ["--link-set=delay_s=0.9"], runs)
    (out / SPEC).write_text(json.dumps(doc))
    return rows


def md_rows(text: str, header_start: str) -> list[dict[str, str]]:
    """The rows of the Markdown table whose header line starts with ``header_start``."""
    lines = text.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith(header_start))
    header = [c.strip() for c in lines[start].strip("|").split("|")]
    rows = []
    for line in lines[start + 2 :]:
        if not line.startswith("|"):
            break
        rows.append(dict(zip(header, [c.strip() for c in line.strip("|").split(" | ")],
                             strict=True)))  # fmt: skip
    return rows


def counts_line(rows: list[dict]) -> str:
    n = {s: sum(r["status"] == s for r in rows) for s in (OK, DIVERGED, ERROR)}
    return (f"{len(rows)} runs in the table of the {len(rows)} planned: {n[OK]} ok, "
            f"{n[DIVERGED]} diverged, {n[ERROR]} error.")  # fmt: skip


def pngs_ok(out: Path, names: list[str]) -> None:
    for name in names:
        data = (out / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000, name


# --- stability map -----------------------------------------------------------------------


def stability_model(p: dict) -> dict | None:
    d, e = float(p["delay_s"]), float(p["initial_estimate_s"])
    c = p["controller"]
    if (c, d, e) in (("fixed", 0.9, 0.3), ("adaptive", 0.5, 0.6)):
        return None
    if c == "adaptive":
        div = e - d > 0.72
        return metrics(delay_settle_time_s=None if e - d > 0.92 else 0.5 + abs(e - d),
                       rms_error_last3s_rad=1.0 if div else 0.0033, diverged=div,
                       delay_final_s=d, adaptive=True, controller=c)  # fmt: skip
    off = abs(e - d)
    return metrics(delay_settle_time_s=0.0 if off < 1e-9 else None,
                   rms_error_last3s_rad=0.003 + 0.4 * off, diverged=off > 0.07,
                   delay_final_s=e, adaptive=False, controller=c)  # fmt: skip


def test_the_stability_report_states_the_table_s_margins_and_the_paper_s_point(tmp_path):
    rows = write_sweep(tmp_path, "stability-map", stability_model)
    path = stability_map.report(tmp_path)
    text = path.read_text()
    assert path == tmp_path / "report.md"
    pngs_ok(tmp_path, ["rms_map.png", "settle_map.png", "margin.png"])
    assert counts_line(rows) in text
    assert "RuntimeError: synthetic failure" in text  # the error rows are listed
    # Margins at D = 0.9: the model diverges beyond 0.07 s and crosses 0.02 rad at 0.0425 s;
    # the offsets tested there are 0.02, 0.03, 0.05, 0.1, 0.15, ... on both sides.
    margin = {r["side"]: r for r in md_rows(text, "| D [s] | side |") if r["D [s]"] == "0.9"}
    for side in ("below", "above"):
        assert margin[side]["not diverged: holds up to [s]"] == "0.05"
        assert margin[side]["not diverged: fails from [s]"] == "0.1"
        assert margin[side]["RMS: holds up to [s]"] == "0.03"
        assert margin[side]["RMS: fails from [s]"] == "0.05"
    assert margin["below"]["error rows"] == "1"  # D̂0 = 0.3
    focus = md_rows(text, "| controller | D [s] | D̂0 [s] |")
    adaptive = [r for r in focus if r["controller"] == "adaptive"]
    assert adaptive == [{**adaptive[0], "D̂0 [s]": "0", "status": "ok", "diverged?": "no",
                         "RMS last 3 s [rad]": "0.0033", "settled?": "yes",
                         "settle time [s]": common.fmt(0.5 + 0.9)}]  # fmt: skip
    fixed = [r for r in focus if r["controller"] == "fixed"]
    assert [r["D̂0 [s]"] for r in fixed] == ["0", "0.15", "0.3", "0.45", "0.6"]
    assert [r["diverged?"] for r in fixed] == ["yes", "yes", "?", "yes", "yes"]
    assert "4 of 4 runs diverged (1 error rows)." in text
    conv = {r["D [s]"]: r for r in md_rows(text, "| D [s] | runs | converged |")}
    assert conv["0.1"]["converged"] == "6"
    assert conv["0.1"]["D̂0 diverged [s]"] == "0.9, 1.05, 1.2"
    assert conv["0.1"]["D̂0 not settled [s]"] == "1.05, 1.2"
    assert conv["0.5"]["runs"] == "8" and conv["0.5"]["D̂0 error rows [s]"] == "0.6"


def test_margins_count_only_offsets_every_smaller_one_of_which_holds(tmp_path):
    # A fixed run that holds beyond a failing one does not widen the margin.
    def model(p):
        m = stability_model(p)
        if m is not None and p["controller"] == "fixed":
            d, e = float(p["delay_s"]), float(p["initial_estimate_s"])
            if math.isclose(d, 0.6) and math.isclose(e, 0.57):  # 0.03 below fails
                m.update(diverged=True)
        return m

    write_sweep(tmp_path, "stability-map", model)
    res = common.load(tmp_path)
    found = {(m["delay_s"], m["side"]): m for m in
             stability_map.margins(res, res.text("controller"))}  # fmt: skip
    assert found[(0.6, "below")]["not diverged"] == (0.02, 0.03)
    assert found[(0.6, "above")]["not diverged"] == (0.05, 0.1)


# --- tracking ----------------------------------------------------------------------------


def tracking_severity(p: dict) -> tuple[str, float]:
    """(path, the model's severity) from the params' settings, written independently."""
    for prefix, path in (("link.", "command"), ("state_link.", "state")):
        if p.get(prefix + "ramp_from_s"):
            rate = abs(float(p[prefix + "ramp_to_s"]) - float(p[prefix + "ramp_from_s"]))
            return path, rate / float(p[prefix + "ramp_duration_s"])
        if p.get(prefix + "sin_amplitude_s"):
            a, per = float(p[prefix + "sin_amplitude_s"]), float(p[prefix + "sin_period_s"])
            return path, 2 * math.pi * a / per
        if p.get(prefix + "steps"):
            (_, d0), (_, d1) = [map(float, s.split(":")) for s in p[prefix + "steps"].split(",")]
            return path, abs(d1 - d0)
    raise AssertionError(p)


def tracking_model(p: dict) -> dict | None:
    path, severity = tracking_severity(p)
    if "state_link.sin_period_s" in p and p["state_link.sin_period_s"] == "5":
        return None
    step_up = (p.get("link.steps") or "").endswith(":0.9")
    return metrics(delay_rms_error_s=0.3 * severity if path == "command" else 0.01,
                   delay_lag_s=0.9 if path == "command" else 0.05, delay_bias_s=0.0,
                   rms_error_rad=0.01, rms_error_last3s_rad=0.004, hold=step_up,
                   commands_held=400 if step_up else 0, delay_true_s=0.9,
                   diverged=False)  # fmt: skip


def test_the_tracking_report_finds_where_d_hat_stops_keeping_up(tmp_path):
    rows = write_sweep(tmp_path, "tracking", tracking_model)
    text = tracking.report(tmp_path).read_text()
    pngs_ok(tmp_path, ["tracking_cases.png", "tracking_severity.png"])
    assert counts_line(rows) in text
    cases = md_rows(text, "| # | path | d(t) |")
    assert len(cases) == len(rows)
    ramps_up = [r for r in cases if r["path"] == "command" and r["d(t)"] == "ramp 0.6→0.9 s"]
    assert [r["peak rate [s/s]"] for r in ramps_up] == ["0.6", "0.2", "0.1", "0.05"]
    assert [r["keeps up?"] for r in ramps_up] == ["no", "no", "yes", "yes"]  # 0.3·rate ≤ 0.05
    assert (
        "command path, ramp up (peak rates tested: 0.05, 0.1, 0.2, 0.6 s/s): keeps up up "
        "to 0.1 s/s; not from 0.2 s/s on (ok, D̂ lag 0.9 s, D̂ RMS error 0.06 s)"
    ) in text
    # The step up past the watchdog gap ends in HOLD, which alone fails it.
    assert "command path, steps up (jumps tested: 0.1, 0.3 s): keeps up up to 0.1 s; not from " \
           "0.3 s on" in text  # fmt: skip
    held = [r["#"] for r in cases if r["HOLD at end"] == "yes"]
    assert len(held) == 1 and f"Runs that ended in HOLD (watchdog gap 0.2 s): #{held[0]}." in text
    errors = [r for r in cases if r["status"] == "error"]
    assert len(errors) == 1 and errors[0]["keeps up?"] == "?"
    assert "state path, sinusoid ± (peak rates tested: 0.157 s/s)" in text  # one is an error


# --- impairments -------------------------------------------------------------------------


def impairment_model(p: dict) -> dict | None:
    spec = STUDIES["impairments"].sweep().parts[0]
    axes = {k.text: list(v) for k, v in spec.axes}
    j = axes["jitter_model"].index(p["jitter_model"])
    loss = axes["loss_model"].index(p["loss_model"])
    reorder = p["link.reorder"] == "true"
    if (j, loss, reorder) == (7, 3, True):
        return None
    return metrics(delay_bias_s=0.004 * j - (0.005 if reorder else 0.0),
                   rms_error_last3s_rad=0.003 + 0.01 * loss, commands_held=10 * loss,
                   hold=loss == 3 and reorder, commands_dropped=5 * loss,
                   diverged=False)  # fmt: skip


def test_the_impairments_report_counts_bias_and_holds_from_the_table(tmp_path):
    rows = write_sweep(tmp_path, "impairments", impairment_model)
    text = impairments.report(tmp_path).read_text()
    pngs_ok(tmp_path, ["impairments_bias.png", "impairments_rms.png", "impairments_held.png"])
    assert counts_line(rows) in text
    t = pq.read_table(tmp_path / RESULTS).to_pydict()
    bias = np.array([np.nan if b is None else b for b in t["delay_bias_s"]])
    done = np.array([s != ERROR for s in t["status"]])
    hold = np.array([h is True for h in t["hold"]])
    unbiased = int(np.sum(done & (np.abs(bias) <= impairments.MAX_BIAS_S)))
    assert (f"D̂ unbiased (|bias| ≤ 0.01 s) in {unbiased} of {int(done.sum())} runs") in text
    assert f"{int(np.sum(done & hold))} ended in HOLD." in text
    k = int(np.nanargmax(np.abs(bias)))
    assert f"The largest |bias| is {common.fmt(abs(bias[k]))} s" in text
    factors = {(r["factor"], r["value"]): r for r in md_rows(text, "| factor | value |")}
    mine = done & np.array([r is True for r in t["link.reorder"]])
    assert factors[("reorder", "yes")]["mean D̂ bias [s]"] == common.fmt(float(np.mean(bias[mine])))
    assert factors[("jitter", "lognormal median_s=0.005 sigma=0.5")]["runs"] == "8"
    assert (
        factors[("loss", "gilbert_elliott p_good_to_bad=0.02 p_bad_to_good=0.25")]["runs"] == "15"
    )
    every = md_rows(text, "| jitter | loss | reorder |")
    assert len(every) == len(rows) and sum(r["status"] == "error" for r in every) == 1


# --- gains -------------------------------------------------------------------------------


def gains_model(p: dict) -> dict | None:
    g, b, d0 = float(p["gamma"]), float(p["beta_s"]), float(p["initial_estimate_s"])
    if (d0, g, b) == (1.2, 20.0, 0.4):
        return None
    return metrics(delay_settle_time_s=1 + 10 / g + b * (1 if d0 == 0 else 2),
                   delay_overshoot_s=0.02 if (g, b) == (160.0, 0.05) else 0.001 * b,
                   rms_error_rad=0.01 * (1 + b), diverged=g == 10 and b >= 0.2 and d0 == 0,
                   delay_final_s=0.9)  # fmt: skip


def test_the_gains_report_names_the_fastest_clean_setting_and_ranks_the_default(tmp_path):
    rows = write_sweep(tmp_path, "gains", gains_model)
    text = gains.report(tmp_path).read_text()
    pngs_ok(tmp_path, ["gains_settle.png", "gains_overshoot.png", "gains_rms.png"])
    assert counts_line(rows) in text
    res = common.load(tmp_path)
    assert not res.has("delay_s")  # the spec's [set], shared by every run: no column
    # D̂0 = 0: (160, 0.05) settles first but overshoots 0.02 s > 0.01 s; (160, 0.1) is next.
    assert "Fastest clean: γ = 160 1/s, β = 0.1 s, settling at 1.16 s" in text
    d = EstimatorConfig()
    settle0 = sorted(1 + 10 / g + b for g in (10, 20, 40, 80, 160) for b in (0.05, 0.1, 0.2, 0.4)
                     if not (g == 10 and b >= 0.2))  # fmt: skip
    rank = settle0.index(1 + 10 / d.gamma + d.beta_s) + 1
    assert f"(rank {rank} of 18 converging by settle time)" in text
    assert "- D̂0 = 1.2 s: 19 of 19 settings converge, 18 cleanly" in text
    every = md_rows(text, "| D̂0 [s] | γ [1/s] |")
    assert len(every) == 40 and [r["clean?"] for r in every if r["status"] == "error"] == ["?"]


# --- what every report survives ----------------------------------------------------------


@pytest.mark.parametrize("name", sorted(STUDIES))
def test_a_table_of_error_rows_gives_a_report(tmp_path, name):
    rows = write_sweep(tmp_path, name, lambda p: None)
    text = STUDIES[name].report(tmp_path).read_text()
    assert f"{len(rows)} runs in the table of the {len(rows)} planned: 0 ok, 0 diverged, " \
           f"{len(rows)} error." in text  # fmt: skip


def test_load_reads_each_rows_part_and_the_parts_own_settings(tmp_path):
    write_sweep(tmp_path, "stability-map", stability_model)
    res = common.load(tmp_path)
    part2 = res.part == 1
    assert part2.sum() == 32 and set(res.text("controller")[part2]) == {"fixed"}
    assert not res.known("margin")[~part2].any()


def test_cells_are_formatted_once():
    assert [common.fmt(v) for v in (None, math.nan, True, 3, 0.000123456, -0.0)] == [
        "—", "—", "yes", "3", "0.000123", "0",
    ]  # fmt: skip
    assert common.md_table(["a", "b"], [[1.5, "x|y"]]) == "| a | b |\n|---|---|\n| 1.5 | x\\|y |"
