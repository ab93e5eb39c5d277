"""``--controller MODULE:CLASS``: a user's class runs wherever the built-in controllers do.

The loader's failures are one-line ConfigErrors (and one stderr line, exit 2, from the CLI);
the choice round-trips through its flag text; the worked example of docs/controllers.md gives
the same metrics from the CLI as from the in-process runner, and the same time series from a
lockstep demo over real Zenoh; a class that reproduces the built-in reproduces it bit for bit.
"""

from __future__ import annotations

import argparse
import json
import pickle
import re
import subprocess
import sys
import textwrap
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from teleop.control.controller import (
    ControllerConfig,
    ControllerMode,
    DelayAdaptiveController,
    controller_class,
    parse_controller,
)
from teleop.control.interface import ControllerOutputError, ControllerSpec, load_controller
from teleop.errors import ConfigError
from teleop.experiment.flags import add_scenario_flags, scenario_argv, scenarios_from_args
from teleop.experiment.in_process import run
from teleop.experiment.metrics import scenario_metrics
from teleop.experiment.reference import reference_for
from teleop.experiment.scenario import Scenario, preset, with_controller
from teleop.settings.flags import flag_text, to_argv
from teleop.trace import RunTrace

REPO = Path(__file__).resolve().parents[1]
EXAMPLE = "docs/examples/compass_search.py:CompassSearch"  # relative to REPO, as documented

#: Controller classes for the tests, one file each: name -> source.
PLUGINS = {
    "same.py": """
        from teleop.control.controller import DelayAdaptiveController

        class Same(DelayAdaptiveController):
            '''The paper's controller, overriding nothing.'''

        class Fixed(DelayAdaptiveController):
            adapts = False

        class Outer:
            class Inner(DelayAdaptiveController):
                pass
        """,
    "shapes.py": """
        import numpy as np

        from teleop.control.interface import ControlOutput

        class Hold:
            '''Sends the initial torque forever: says nothing of adapting or predicting.'''

            def __init__(self, arm, trajectory, config, initial_u):
                self.u = np.array(initial_u, float)
                self.delay_estimate_s = 0.0

            def compute(self, t_s, x):
                return ControlOutput(self.u, self.u, 0.0, 0.0, np.asarray(x))

            def commit(self, sent_at_s, tau_sent):
                pass

        class Short(Hold):
            def compute(self, t_s, x):
                return ControlOutput(self.u[:3], self.u[:3], 0.0, 0.0, np.asarray(x))

        class Nan(Hold):
            def compute(self, t_s, x):
                return ControlOutput(self.u, self.u * np.nan, 0.0, 0.0, np.asarray(x))

        class NoCommit:
            def __init__(self, arm, trajectory, config, initial_u): ...
            def compute(self, t_s, x): ...

        class TwoArgs(Hold):
            def __init__(self, arm, trajectory): ...

        class Yes(Hold):
            adapts = "yes"

        def function(): ...

        NUMBER = 3
        """,
    "broken.py": """
        raise RuntimeError("this module does not import\\nat all")
        """,
    "notes.txt": "",
}


@pytest.fixture
def plugins(tmp_path) -> Path:
    """The folder holding the PLUGINS files."""
    for name, src in PLUGINS.items():
        (tmp_path / name).write_text(textwrap.dedent(src))
    return tmp_path


def teleop(*args: str, cwd: Path = REPO) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "teleop.cli", *args], capture_output=True,
                          text=True, timeout=300, cwd=cwd, stdin=subprocess.DEVNULL)  # fmt: skip


# -- the loader ------------------------------------------------------------------------------

BAD_SPECS = [
    ("smart", "invalid choice"),
    ("adaptive:", "both a module and a class"),
    (":Same", "both a module and a class"),
    ("no_such_module_xyz:Cls", "no module named 'no_such_module_xyz'"),
    ("teleop.no_such_module:Cls", "no module named 'teleop.no_such_module'"),
    ("not a module:Cls", "neither a dotted module nor a .py path"),
    ("{dir}/missing.py:Cls", "no such file"),
    ("{dir}/notes.txt:Cls", "is not a .py file"),
    ("{dir}/broken.py:Cls", "importing {dir}/broken.py failed: RuntimeError: this module"),
    ("{dir}/shapes.py:Missing", "has no attribute 'Missing'"),
    ("{dir}/shapes.py:function", "is not a class (it is a function)"),
    ("{dir}/shapes.py:NUMBER", "is not a class (it is a int)"),
    ("{dir}/shapes.py:NoCommit", "class NoCommit has no commit method"),
    ("{dir}/shapes.py:TwoArgs", "TwoArgs() must take (arm, trajectory, config, initial_u)"),
    ("{dir}/shapes.py:Yes", "Yes.adapts must be True, False or unset"),
    ("teleop.control.controller:ControllerConfig", "has no compute or commit method"),
]


@pytest.mark.parametrize(("spec", "fragment"), BAD_SPECS)
def test_every_loader_failure_is_one_config_error_line(plugins, spec, fragment):
    text = spec.format(dir=plugins)
    with pytest.raises(ConfigError) as info:
        ControllerConfig(mode=text)
    msg = str(info.value)
    assert "\n" not in msg
    assert msg.startswith(f"mode={text!r}: ")
    assert fragment.format(dir=plugins) in msg


def test_the_loader_resolves_modules_files_and_dotted_names(plugins):
    assert load_controller("teleop.control.controller:DelayAdaptiveController") is (
        DelayAdaptiveController
    )
    same = load_controller(f"{plugins}/same.py:Same")
    assert issubclass(same, DelayAdaptiveController)
    assert load_controller(f"{plugins}/same.py:Same") is same  # the file is executed once
    assert load_controller(f"{plugins}/same.py:Outer.Inner").__qualname__ == "Outer.Inner"
    config = ControllerConfig(mode=f"{plugins}/same.py:Same")
    assert controller_class(config) is same
    assert controller_class(ControllerConfig()) is DelayAdaptiveController


@pytest.mark.parametrize(
    ("spec", "fragment"),
    [BAD_SPECS[3], BAD_SPECS[6], BAD_SPECS[10]],
)
def test_the_cli_exits_2_with_one_stderr_line(plugins, spec, fragment):
    text = spec.format(dir=plugins)
    out = teleop("experiment", "--controller", text, "--duration", "0.2", "--no-recording",
                 "--no-figures")  # fmt: skip
    assert out.returncode == 2, out
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1, out.stderr
    assert lines[0].startswith(f"teleop experiment: error: --controller={text!r}: ")
    assert fragment.format(dir=plugins) in lines[0]
    assert out.stdout == ""  # it failed at once: no run started


# -- flag text -------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "text",
    ["adaptive", "fixed", "none", "teleop.control.controller:DelayAdaptiveController", EXAMPLE],
)
def test_the_choice_round_trips_through_its_flag_text(text, monkeypatch):
    monkeypatch.chdir(REPO)
    choice = parse_controller(text)
    assert isinstance(choice, ControllerMode if ":" not in text else ControllerSpec)
    assert flag_text(choice) == text
    config = ControllerConfig(mode=text)  # text is accepted, and parsed
    assert config.mode == choice and config.label == text
    assert to_argv(ControllerConfig, config) == ([] if text == "adaptive" else
                                                 [f"--controller={text}"])  # fmt: skip
    assert pickle.loads(pickle.dumps(config)) == config  # e.g. to a Dask worker
    # What `teleop demo` hands `teleop operator` rebuilds the same scenario.
    s = with_controller(preset("paper-over")[0], mode=choice)
    p = argparse.ArgumentParser()
    add_scenario_flags(p)
    (back,) = scenarios_from_args(p.parse_args(scenario_argv(s)))
    assert back.controller == s.controller


def test_the_flags_of_a_user_class():
    text = "teleop.control.controller:DelayAdaptiveController"
    c = ControllerConfig(mode=ControllerSpec(text))
    assert (c.adapts, c.predicts) == (True, True)  # the class attributes
    assert ControllerConfig(mode=ControllerSpec("none")).mode is ControllerMode.NONE
    with pytest.raises(ConfigError, match="invalid choice"):
        ControllerConfig(mode=3)


# -- runs ------------------------------------------------------------------------------------


def short(mode: object, duration_s: float = 2.0, name: str = "paper-under") -> Scenario:
    return replace(with_controller(preset(name)[0], mode=mode), duration_s=duration_s)


def run_of(arm, s: Scenario):
    return run(arm, s, reference_for(s))


def assert_same_trace(a: RunTrace, b: RunTrace) -> None:
    """Every column but the compute time identical, bit for bit (NaN where NaN)."""
    assert len(a) == len(b) > 0
    np.testing.assert_array_equal(a.as_table()[:, :-1], b.as_table()[:, :-1])


@pytest.mark.parametrize(("cls", "builtin"), [("Same", "adaptive"), ("Fixed", "fixed")])
def test_a_subclass_that_overrides_nothing_is_the_builtin_bit_for_bit(arm, plugins, cls, builtin):
    spec = f"{plugins}/same.py:{cls}"
    name = "paper-under" if builtin == "adaptive" else "paper-fixed"
    mine, ref = run_of(arm, short(spec, 1.5, name)), run_of(arm, short(builtin, 1.5, name))
    assert_same_trace(mine.trace, ref.trace)
    assert (np.ptp(ref.trace.delay_estimate_s) > 0.1) == (builtin == "adaptive")
    m = scenario_metrics(mine.trace, mine.scenario, arm.effort_limit_Nm, 0.0)
    want = scenario_metrics(ref.trace, ref.scenario, arm.effort_limit_Nm, 0.0)
    assert m == want | {"controller": spec}


def test_a_class_without_flags_reports_null_and_a_bad_output_is_one_error(arm, plugins):
    from teleop.experiment.outputs import _title

    hold = run_of(arm, short(f"{plugins}/shapes.py:Hold", 0.3))
    m = scenario_metrics(hold.trace, hold.scenario, arm.effort_limit_Nm, 0.0)
    assert (m["controller"], m["adaptive"], m["predictor"]) == (f"{plugins}/shapes.py:Hold",
                                                                None, None)  # fmt: skip
    np.testing.assert_array_equal(
        hold.trace.tau_cmd, np.broadcast_to(hold.trace.tau_cmd[0], hold.trace.tau_cmd.shape)
    )
    assert f"{plugins}/shapes.py:Hold" in _title(hold)
    assert "adaptive" in _title(run_of(arm, short("adaptive", 0.05)))
    for cls, fragment in [("Short", "tau_cmd must be an array of shape (7,), got (3,)"),
                          ("Nan", "tau_sent is not finite")]:  # fmt: skip
        with pytest.raises(ControllerOutputError, match=re.escape(fragment)):
            run_of(arm, short(f"{plugins}/shapes.py:{cls}", 0.3))


def test_the_cli_runs_the_example_as_the_in_process_runner_does(arm, monkeypatch):
    monkeypatch.chdir(REPO)  # the path in EXAMPLE is relative to the repository, as documented
    out = teleop("experiment", "--controller", EXAMPLE, "--duration", "2", "--json",
                 "--no-recording", "--no-figures")  # fmt: skip
    assert out.returncode == 0, out.stderr
    got = json.loads(out.stdout.strip().splitlines()[-1])
    s = replace(Scenario(duration_s=2.0), controller=ControllerConfig(mode=EXAMPLE))
    r = run_of(arm, s)
    want = scenario_metrics(r.trace, s, arm.effort_limit_Nm, r.wall_time_s, reports=r.reports)
    assert got.pop("name") == "custom"
    got.pop("wall_time_s"), want.pop("wall_time_s")
    assert got == want and got["controller"] == EXAMPLE
    assert want["adaptive"] is True and want["delay_final_s"] > 0.5  # it searched D̂ upward


@pytest.mark.integration
@pytest.mark.slow
def test_a_lockstep_demo_with_the_example_is_teleop_experiment(tmp_path):
    from ports import free_block

    args = ("--controller", EXAMPLE, "--duration", "1.5")
    exp = teleop("experiment", *args, "--out", str(tmp_path / "exp"), "--no-recording",
                 "--no-figures")  # fmt: skip
    assert exp.returncode == 0, exp.stderr
    demo = teleop("demo", *args, "--clock", "lockstep", "--no-figures", "--name", "run",
                  "--out", str(tmp_path / "demo"), "--base-port", str(free_block(4)))  # fmt: skip
    assert demo.returncode == 0, demo.stderr + demo.stdout
    got = RunTrace.read_csv(tmp_path / "demo" / "run" / "timeseries.csv")
    want = RunTrace.read_csv(tmp_path / "exp" / "custom" / "timeseries.csv")
    assert_same_trace(got, want)
    metrics = json.loads((tmp_path / "demo" / "run" / "metrics.json").read_text())
    assert metrics["controller"] == EXAMPLE and metrics["operator"]["ticks"] == len(want)
