"""Default endpoints: where each process listens and connects without flags, what it logs, what
``--help`` shows, and the SCHEMA.md client run verbatim against a plant started as the README says.

The processes here never bind the default ports (7447-7450: a demo may be running on this
machine); they get free ports through the flag or variable the README documents.
"""

from __future__ import annotations

import argparse
import ast
import functools
import json
import os
import re
import socket
import subprocess
import sys
from pathlib import Path

import pytest
from ports import free_port
from procs import Procs, wait_until

from teleop.cli import build_parser
from teleop.cli import main as teleop_main
from teleop.demo.plan import DemoSettings, endpoints
from teleop.errors import TeleopError
from teleop.experiment.scenario import Scenario
from teleop.transport.zenoh_io import (
    ENV_CONFIG,
    ENV_CONNECT,
    ENV_LISTEN,
    ENV_SECURE,
    PROCESS_ROLES,
    ROLE_ENDPOINTS,
    Security,
    ZenohConfig,
    open_session,
    start_line,
    zenoh_config_from_args,
)

REPO = Path(__file__).resolve().parents[1]
README = REPO / "README.md"
SCHEMA = REPO / "teleop" / "messages" / "SCHEMA.md"
WAIT_S = 30.0  # a plant's start on a loaded machine

#: The table docs/transport.md and the README give.
TABLE = {
    "plant": "tcp/127.0.0.1:7447",
    "link": "tcp/127.0.0.1:7448",
    "viewer": "tcp/127.0.0.1:7449",
    "operator": "tcp/127.0.0.1:7450",
}


@pytest.fixture(autouse=True)
def _no_endpoint_environment(monkeypatch):
    for name in (ENV_LISTEN, ENV_CONNECT, ENV_CONFIG, ENV_SECURE):
        monkeypatch.delenv(name, raising=False)


@functools.cache
def parser() -> argparse.ArgumentParser:
    return build_parser()


def parse(*argv: str) -> argparse.Namespace:
    return parser().parse_args(argv)


# --- the defaults (pure) -------------------------------------------------------------------------


def test_the_default_endpoints_are_the_documented_table_and_the_demos_layout(tmp_path):
    assert ROLE_ENDPOINTS == TABLE
    demo = DemoSettings(name="x", out_dir=tmp_path, clock="realtime", scenario=Scenario(),
                        duration_s=1.0)  # fmt: skip
    assert endpoints(demo) == TABLE
    secure = DemoSettings(**{**demo.__dict__, "secure": tmp_path})
    assert endpoints(secure) == {r: e.replace("tcp/", "tls/") for r, e in TABLE.items()}
    text = (REPO / "docs" / "transport.md").read_text() + README.read_text()
    for role, ep in TABLE.items():
        assert f"`{ep}`" in text or f"`:{ep.rpartition(':')[2]}`" in text, role


def test_without_flags_every_process_listens_on_its_own_and_connects_to_the_others():
    for role in PROCESS_ROLES:
        z = zenoh_config_from_args(parse(role))
        assert z.listen == (TABLE[role],), role
        assert z.connect == tuple(TABLE[r] for r in PROCESS_ROLES if r != role), role
    # a full mesh: started in any order, each pair is linked (Zenoh retries the connects)
    for a in PROCESS_ROLES:
        for b in PROCESS_ROLES:
            if a != b:
                assert TABLE[b] in zenoh_config_from_args(parse(a)).connect
    for role in PROCESS_ROLES:  # loopback only
        assert all("/127.0.0.1:" in ep for ep in zenoh_config_from_args(parse(role)).listen)


def test_under_secure_the_defaults_are_tls(tmp_path):
    z = zenoh_config_from_args(parse("plant", "--secure", str(tmp_path)))
    assert z.listen == ("tls/127.0.0.1:7447",)
    assert z.connect == ("tls/127.0.0.1:7448", "tls/127.0.0.1:7449", "tls/127.0.0.1:7450")
    client = zenoh_config_from_args(parse("link", "get", "--secure", str(tmp_path)))
    assert (client.listen, client.connect) == ((), ("tls/127.0.0.1:7448",))


@pytest.mark.parametrize(
    "argv, server",
    [
        (["plant", "status"], "plant"),
        (["plant", "hold"], "plant"),
        (["plant", "rearm"], "plant"),
        (["plant", "model"], "plant"),
        (["link", "get"], "link"),
        (["link", "set", "delay_s=1"], "link"),
    ],
)
def test_a_control_client_connects_to_its_servers_default_and_listens_on_nothing(argv, server):
    z = zenoh_config_from_args(parse(*argv))
    assert (z.listen, z.connect) == ((), (TABLE[server],))
    given = zenoh_config_from_args(parse(argv[0], "--connect", "tcp/10.0.0.2:9", *argv[1:]))
    assert given.connect == ("tcp/10.0.0.2:9",)  # given before the action, it survives
    after = zenoh_config_from_args(parse(*argv, "--connect", "tcp/10.0.0.2:8"))
    assert after.connect == ("tcp/10.0.0.2:8",)


def test_flags_then_environment_then_a_config_file_replace_the_defaults(monkeypatch, tmp_path):
    z = zenoh_config_from_args(parse("link", "--connect", "tcp/10.0.0.2:7447"))
    assert (z.listen, z.connect) == ((TABLE["link"],), ("tcp/10.0.0.2:7447",))
    # placed with --listen, a process is off the default layout: no default connects
    z = zenoh_config_from_args(parse("plant", "--listen", "tcp/0.0.0.0:9000"))
    assert (z.listen, z.connect) == (("tcp/0.0.0.0:9000",), ())
    monkeypatch.setenv(ENV_LISTEN, "tcp/127.0.0.1:9001, tcp/127.0.0.1:9002")
    z = zenoh_config_from_args(parse("plant"))
    assert (z.listen, z.connect) == (("tcp/127.0.0.1:9001", "tcp/127.0.0.1:9002"), ())
    z = zenoh_config_from_args(parse("plant", "--listen", "tcp/127.0.0.1:9003"))
    assert z.listen == ("tcp/127.0.0.1:9003",)  # the flag wins over the variable
    monkeypatch.setenv(ENV_LISTEN, "")  # set but empty: listen on nothing
    monkeypatch.setenv(ENV_CONNECT, "tcp/127.0.0.1:9005")
    z = zenoh_config_from_args(parse("viewer"))
    assert (z.listen, z.connect) == ((), ("tcp/127.0.0.1:9005",))
    monkeypatch.delenv(ENV_LISTEN)
    monkeypatch.setenv(ENV_CONNECT, "")  # set but empty: connect to none
    assert zenoh_config_from_args(parse("viewer")).connect == ()
    monkeypatch.delenv(ENV_CONNECT)
    conf = tmp_path / "z.json5"
    conf.write_text('{ mode: "peer", listen: { endpoints: ["tcp/127.0.0.1:9004"] } }\n')
    z = zenoh_config_from_args(parse("plant", "--config", str(conf)))
    assert (z.listen, z.connect) == (None, ())  # the file's own
    assert start_line("teleop plant", z, "p") == (
        "teleop plant: listening on tcp/127.0.0.1:9004; connecting to nothing; prefix p"
    )


def test_the_start_line_names_every_endpoint_and_the_prefix():
    args = parse("plant", "--prefix", "lab/arm2")
    assert start_line("teleop plant", zenoh_config_from_args(args), args.prefix) == (
        "teleop plant: listening on tcp/127.0.0.1:7447; connecting to tcp/127.0.0.1:7448, "
        "tcp/127.0.0.1:7449, tcp/127.0.0.1:7450; prefix lab/arm2"
    )
    client = zenoh_config_from_args(parse("plant", "status"))
    assert start_line("x", client, "p") == (
        "x: listening on nothing; connecting to tcp/127.0.0.1:7447; prefix p"
    )


# --- --help shows every default ------------------------------------------------------------------

#: Options that take a value and show no default, and why.
NO_DEFAULT = {
    "--cfg": "repeatable overrides of single Zenoh keys: none unless given",
    "--host": "repeatable extra names; localhost and 127.0.0.1 are always in (said in the help)",
    "--grid": "repeatable swept keys: the grid is what the user asks for",
    "--set": "teleop sweep's repeatable fixed settings (teleop link --set shows its default)",
}


def _parsers(parser: argparse.ArgumentParser, path: tuple[str, ...]):
    yield path, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _parsers(sub, (*path, name))


def test_every_option_that_takes_a_value_shows_its_default_in_help():
    missing, seen = [], set()
    for path, parser in _parsers(build_parser(), ("teleop",)):
        seen.add(path)
        for action in parser._actions:
            if not action.option_strings or action.nargs == 0 or action.help is None:
                continue  # positionals, switches, --help
            option = action.option_strings[-1]
            exempt = option in NO_DEFAULT and (option != "--set" or path[1] == "sweep")
            if "(default: " not in action.help and not exempt:
                missing.append(f"{' '.join(path)} {option}: {action.help[:60]}")
    assert not missing, "\n".join(missing)
    for actions in (("plant", "status"), ("plant", "model"), ("link", "set"), ("certs", "init")):
        assert ("teleop", *actions) in seen  # the walk reached the actions
    assert {("teleop", r) for r in PROCESS_ROLES} <= seen


# --- a port in use -------------------------------------------------------------------------------


def test_a_taken_listen_port_is_one_line_naming_it_and_how_to_choose_another(tmp_path):
    assert teleop_main(["certs", "init", str(tmp_path / "certs")]) == 0
    with socket.socket() as held:
        held.bind(("127.0.0.1", 0))
        held.listen()
        ep = f"tcp/127.0.0.1:{held.getsockname()[1]}"
        with pytest.raises(TeleopError) as err:
            open_session(ZenohConfig(listen=(ep,)))
        assert str(err.value) == (
            f"cannot listen on {ep}: address already in use; choose another endpoint with "
            f"--listen ENDPOINT (or {ENV_LISTEN})"
        )
        tls = ZenohConfig(listen=(ep,), secure=Security(tmp_path / "certs", "plant"))
        with pytest.raises(TeleopError, match="^cannot listen on tls/127.0.0.1:.*--listen"):
            open_session(tls)  # Zenoh words it otherwise for TLS
        out = subprocess.run(
            [sys.executable, "-m", "teleop.cli", "link", "--listen", ep, "--connect", ep],
            capture_output=True, text=True, timeout=60, stdin=subprocess.DEVNULL,
        )  # fmt: skip
    assert out.returncode == 2
    assert out.stderr == f"teleop link: error: {err.value}\n"


# --- the SCHEMA.md client, verbatim, against a plant started as the README says ------------------


def code_block(path: Path, language: str, marker: str) -> str:
    """The one fenced block of ``language`` in ``path`` that contains ``marker``."""
    blocks = re.findall(rf"```{language}\n(.*?)```", path.read_text(), flags=re.S)
    found = [b for b in blocks if marker in b]
    assert len(found) == 1, f"{path.name}: {len(found)} {language} blocks with {marker!r}"
    return found[0]


def readme_plant_argv() -> list[str]:
    """The README's command that starts a plant for a client of one's own (its sh block beside
    ``python client.py``), as ``teleop`` arguments."""
    block = code_block(README, "sh", "python client.py")
    line = next(x for x in block.splitlines() if x.startswith("teleop plant"))
    command, _, comment = line.partition("#")
    assert ENV_LISTEN in comment and TABLE["plant"] in comment  # how to choose another port
    return command.split()[1:]


def test_the_schema_example_is_a_program_of_zenoh_msgpack_and_numpy_alone():
    code = code_block(SCHEMA, "python", "# example: client")
    modules = set()
    for node in ast.walk(ast.parse(code)):
        if isinstance(node, ast.Import):
            modules |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            modules.add(node.module.split(".")[0])
    assert modules - set(sys.stdlib_module_names) == {"zenoh", "msgpack", "numpy"}
    assert f'"TELEOP_PLANT_ENDPOINT", "{TABLE["plant"]}"' in code  # the README's default
    assert readme_plant_argv() == ["plant"]


@pytest.mark.integration
def test_the_schema_example_verbatim_drives_a_plant_started_as_the_readme_says(tmp_path):
    client = tmp_path / "client.py"
    client.write_text(code_block(SCHEMA, "python", "# example: client"))
    ep = f"tcp/127.0.0.1:{free_port()}"
    with Procs(env={ENV_LISTEN: ep}) as procs:  # the port: the README's variable, nothing else
        plant = procs.start(*readme_plant_argv(), name="plant")
        wait_until(lambda: "listening on" in plant.log_text() or not plant.alive(), WAIT_S,
                   what="the plant's start line")  # fmt: skip
        assert plant.log_text().splitlines()[0] == (
            f"teleop plant: listening on {ep}; connecting to nothing; prefix teleop/baxter"
        )  # placed on another port, it does not connect to the default endpoints
        env = {**os.environ, "TELEOP_PLANT_ENDPOINT": ep}
        out = subprocess.run([sys.executable, str(client)], capture_output=True, text=True,
                             timeout=60, env=env, stdin=subprocess.DEVNULL)  # fmt: skip
        assert out.returncode == 0, out.stderr
        lines = out.stdout.splitlines()
        assert len(lines) == 3, out.stdout
        assert lines[0].startswith("first state: seq ") and "mode INIT" in lines[0]
        assert lines[1].startswith("sent 20 commands; last state: mode ")
        assert "received 20, applied " in lines[2] and "stale 0, out_of_order 0" in lines[2]
        status = subprocess.run(
            [sys.executable, "-m", "teleop.cli", "plant", "status", "--connect", ep,
             "--timeout", "10"],
            capture_output=True, text=True, timeout=60, stdin=subprocess.DEVNULL,
        )  # fmt: skip
        assert status.returncode == 0, status.stderr
        s = json.loads(status.stdout)
        assert s["received"] == 20 and s["applied"] >= 1  # the gate took them
        assert s["applied"] + s["held"] == 20  # none refused (HOLD only by the watchdog)
        assert s["stale"] == s["out_of_order"] == s["invalid"] == s["future"] == 0
        assert procs.stop(plant) == 0
    assert "Traceback" not in plant.log_text()
