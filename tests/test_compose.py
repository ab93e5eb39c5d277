"""docker-compose.yml agrees with the code: same processes, flags that parse, endpoints, keys.

No Docker engine runs on the project's machines, so the containers are not started here; this
checks the file statically against the demo's own plan.
"""

import json
from dataclasses import replace
from pathlib import Path

from teleop.cli import build_parser
from teleop.commands.demo import compose_text
from teleop.demo.plan import COMPOSE_PORT, ROLES
from teleop.experiment.flags import scenarios_from_args
from teleop.experiment.scenario import preset
from teleop.messages import Keys
from teleop.transport.zenoh_io import ENV_CONNECT, ENV_LISTEN

REPO = Path(__file__).resolve().parents[1]


def load():
    return json.loads((REPO / "docker-compose.yml").read_text())


def test_file_is_what_the_code_generates():
    assert (REPO / "docker-compose.yml").read_text() == compose_text(), (
        "regenerate with: teleop demo --print-compose > docker-compose.yml"
    )


def test_every_service_command_exists_and_parses():
    doc = load()
    assert list(doc["services"]) == list(ROLES)
    parser = build_parser()
    for svc in doc["services"].values():
        cmd = svc["command"]
        assert cmd[0] == "teleop"
        args = parser.parse_args(cmd[1:])  # exits (fails the test) on an unknown flag
        assert callable(args.func)
        assert args.prefix == Keys().prefix


RUN = "/app/recordings/paper-under-compose"
#: What each service must be told, written out by hand from the paper-under preset (D = 0.9 s,
#: 100 Hz control, 1 kHz physics, link seed 0) and the demo's rules: realtime clocks, HOLD after
#: a 0.2 s command gap, commands older than --max-age (> D) are stale, every output under the
#: mounted folder (the operator's own trace is operator_timeseries.csv: the demo joins the link's
#: ground truth into timeseries.csv afterwards).
EXPECTED = {
    "plant": {"--clock": "realtime", "--rate": 100.0, "--physics-rate": 1000.0,
              "--max-gap": 0.2, "--max-age": 2.0,
              "--report": f"{RUN}/plant_report.json"},
    "link": {"--clock": "realtime", "--rate": 100.0, "--seed": "0", "--set": "delay_s=0.9",
             "--report": f"{RUN}/link_report.json"},
    "viewer": {"--clock": "realtime", "--save": f"{RUN}/recording.rrd"},
    "operator": {"--clock": "realtime", "--trace": f"{RUN}/operator_timeseries.csv",
                 "--stats": f"{RUN}/operator_stats.json"},
}  # fmt: skip


def flag_values(cmd: list[str], flag: str) -> list[str]:
    """The values of ``flag`` in ``cmd``, given as ``flag value`` or as ``flag=value``."""
    pairs = [v for f, v in zip(cmd, cmd[1:], strict=False) if f == flag]
    return pairs + [w.split("=", 1)[1] for w in cmd if w.startswith(flag + "=")]


def test_every_service_gets_the_paper_under_settings():
    services = load()["services"]
    for role, want in EXPECTED.items():
        cmd = services[role]["command"]
        assert cmd[1] == role, cmd
        for flag, value in want.items():
            got = flag_values(cmd, flag)
            if isinstance(value, float):
                got = [float(v) for v in got]
            assert got == [value], (role, flag, got)
        assert cmd[-2:] == ["--prefix", "teleop/baxter"], cmd
        for absent in ("--listen", "--connect", "--duration", "--wait-for"):
            assert absent not in cmd, (role, absent)  # endpoints by environment; realtime
    # the operator's flags rebuild the paper-under preset (all but its name)
    args = build_parser().parse_args(services["operator"]["command"][1:])
    (got,), (want,) = scenarios_from_args(args), preset("paper-under")
    assert replace(got, name=want.name) == want


def test_endpoints_form_the_demo_mesh():
    services = load()["services"]
    for i, svc in enumerate(services.values()):
        env = svc["environment"]
        assert env[ENV_LISTEN] == f"tcp/0.0.0.0:{COMPOSE_PORT}"
        connect = [c for c in env[ENV_CONNECT].split(",") if c]
        assert connect == [f"tcp/{r}:{COMPOSE_PORT}" for r in ROLES[:i]]
        assert set(svc["depends_on"]) == set(ROLES[:i]) <= set(services)


def test_outputs_land_in_the_mounted_folder():
    for svc in load()["services"].values():
        assert "./recordings:/app/recordings" in svc["volumes"]
        paths = [a for a in svc["command"] if a.startswith("/")]
        assert paths and all(p.startswith("/app/recordings/") for p in paths)


def test_dockerfile_installs_what_the_services_run():
    """Every folder that pyproject.toml finds packages in is copied into the image."""
    import tomllib

    text = (REPO / "Dockerfile").read_text()
    found = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]
    folders = [w for w in found["packages"]["find"]["where"] if w != "."]
    top = [p.rstrip("*") for p in found["packages"]["find"]["include"]]
    top = [t for t in top if (REPO / t).is_dir()]  # top-level packages (teleop, plant_server)
    assert "link" in folders and "viewer" in folders and "teleop" in top
    for needed in ("requirements.lock", *(f"COPY {f} ./{f}" for f in [*top, *folders])):
        assert needed in text, needed
