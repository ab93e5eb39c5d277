"""docker-compose.yml agrees with the code: same processes, flags that parse, endpoints, keys.

No Docker engine runs on the project's machines, so the containers are not started here; this
checks the file statically against the demo's own plan.
"""

import json
from pathlib import Path

from teleop.cli import build_parser
from teleop.commands.demo import compose_text
from teleop.messages import Keys
from teleop.orchestrate import COMPOSE_PORT, ROLES, compose_settings, plan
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
    specs = {s.role: s for s in plan(compose_settings())}
    for role, svc in doc["services"].items():
        cmd = svc["command"]
        assert cmd[0] == "teleop"
        args = parser.parse_args(cmd[1:])  # exits (fails the test) on an unknown flag
        assert callable(args.func)
        assert tuple(cmd[1:-2]) == specs[role].role_args  # the demo's own command line
        assert args.prefix == Keys().prefix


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
    text = (REPO / "Dockerfile").read_text()
    for needed in ("requirements.lock", "COPY teleop", "COPY plant_server", "COPY operator"):
        assert needed in text
