"""``teleop plant hold | rearm | status`` over real Zenoh against a real ``teleop plant`` process.

The plant listens on a free loopback port (``tests/ports.py``) and each client command connects
to it, as an operator at a terminal would.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from dataclasses import fields

import pytest
from ports import free_port
from procs import Procs

from teleop.cli import build_parser
from teleop.messages import PlantStatus
from teleop.transport.zenoh_io import identity_of

PREFIX = "test/plantctl"
WAIT_S = 30.0  # the first query waits for the plant to come up on a loaded machine


def client(port: int, action: str, *extra: str, timeout_s: float = 5.0):
    """Run ``teleop plant <action>`` against the plant on ``port``; the finished process."""
    argv = [sys.executable, "-m", "teleop.cli", "plant", action, "--timeout", str(timeout_s)]
    argv += ["--connect", f"tcp/127.0.0.1:{port}", "--prefix", PREFIX, *extra]
    return subprocess.run(argv, capture_output=True, text=True, timeout=timeout_s + 30.0)


def reply(out: subprocess.CompletedProcess) -> dict[str, object]:
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


@pytest.mark.integration
def test_status_hold_and_rearm_against_a_running_plant():
    port = free_port()
    with Procs() as procs:
        plant = procs.start("plant", "--listen", f"tcp/127.0.0.1:{port}", "--prefix", PREFIX)
        first = reply(client(port, "status", timeout_s=WAIT_S))
        assert list(first) == [f.name for f in fields(PlantStatus)]  # the whole PlantStatus
        assert first["mode"] == "INIT" and first["hold_reason"] == ""
        assert first["received"] == 0 and first["last_applied_seq"] == -1

        held = reply(client(port, "hold"))
        assert held["mode"] == "HOLD" and "hold requested" in held["hold_reason"]
        still = reply(client(port, "status"))
        assert still["mode"] == "HOLD" and still["hold_reason"] == held["hold_reason"]  # latched
        assert still["t_s"] >= held["t_s"]

        rearmed = reply(client(port, "rearm"))
        assert rearmed["mode"] == "INIT" and rearmed["hold_reason"] == ""
        assert reply(client(port, "status"))["mode"] == "INIT"
        assert plant.alive()
        assert procs.stop(plant) == 0
    assert "Traceback" not in plant.log_text()


@pytest.mark.integration
def test_no_plant_is_one_line_and_exit_2_within_the_timeout():
    t0 = time.monotonic()
    out = client(free_port(), "rearm", timeout_s=1.0)
    assert time.monotonic() - t0 < 8.0  # 1 s of waiting plus the interpreter's start
    assert out.returncode == 2 and out.stdout == ""
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1, out.stderr
    assert "no plant answered" in lines[0] and f"{PREFIX}/plant/control" in lines[0]


@pytest.mark.parametrize("timeout", ["0", "-1", "nan", "inf"])
def test_bad_timeout_is_one_line_and_exit_2(timeout):
    argv = [sys.executable, "-m", "teleop.cli", "plant", "status", "--timeout", timeout]
    out = subprocess.run(argv, capture_output=True, text=True, timeout=30.0)
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "--timeout" in lines[0], out.stderr


@pytest.mark.parametrize("action", ["hold", "rearm", "status"])
def test_actions_present_admin_and_the_server_presents_plant(action, tmp_path):
    parser = build_parser()
    client_args = parser.parse_args(["plant", "--secure", str(tmp_path), action])
    assert client_args.action == action and identity_of(client_args) == "admin"
    server_args = parser.parse_args(["plant", "--secure", str(tmp_path)])
    assert server_args.action is None and identity_of(server_args) == "plant"
    # a zenoh flag before the action survives the action's parser
    before = parser.parse_args(["plant", "--connect", "tcp/127.0.0.1:1", action])
    assert before.connect == ["tcp/127.0.0.1:1"]
