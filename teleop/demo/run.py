"""Running the demo's plan: start the four processes, wait for the operator, stop, collect.

Plant, link and viewer start together; the operator, whose first tick starts the run, once the
three have declared their liveliness tokens.

The processes run over Zenoh on loopback (peer mode, fixed endpoints, multicast scouting off, a
full mesh of TCP links, each process connecting to those before it in the plan; mutual-TLS links
under ``--secure``) under one
:class:`~teleop.supervisor.Supervisor`; on any failure or Ctrl-C every child is stopped
(SIGINT, then SIGKILL after a timeout).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from teleop.clock import ClockMode
from teleop.demo.plan import ROLES, VIEWER_NICENESS, DemoSettings, endpoints, plan
from teleop.errors import TeleopError
from teleop.host import steal_times_s
from teleop.supervisor import Supervisor

#: Longest wait for each process's liveliness token at start, in [s].
STARTUP_TIMEOUT_S = 30.0
#: Poll period of the wait for the operator, in [s].
POLL_S = 0.05


def run(settings: DemoSettings, startup_timeout_s: float = STARTUP_TIMEOUT_S) -> dict[str, object]:
    """Start the processes, run the scenario, stop everything, return the reports.

    Raises:
        TeleopError: a process failed to start or exited with an error, the run overran, or a
            report is missing.
    """
    from teleop.messages import Keys
    from teleop.transport.zenoh_io import (
        Security,
        ZenohConfig,
        open_session,
        wait_for_liveliness,
    )

    run_dir = settings.run_dir
    specs = plan(settings)
    keys = Keys(settings.prefix)
    alive = {r: getattr(keys, f"{r}_alive") for r in ROLES}
    eps = endpoints(settings)
    # The demo's own session only watches the children's liveliness tokens; under --secure it
    # presents the admin certificate (the one that steers the testbed).
    secure = None if settings.secure is None else Security(settings.secure, "admin", keys.prefix)
    t_start = time.monotonic()
    with Supervisor(run_dir / "logs", new_session=True) as sup:
        watch = ZenohConfig(connect=tuple(eps[r] for r in ROLES[:3]), secure=secure)
        with open_session(watch) as session:
            # Plant, link and viewer start at once (each retries its connects until the others
            # listen); the operator starts once all three have declared their tokens.
            started = []
            for spec in specs[:-1]:
                nice = VIEWER_NICENESS if spec.role == "viewer" else 0
                started.append((spec.role, sup.start(spec.role, spec.args, niceness=nice)))
            deadline = time.monotonic() + startup_timeout_s
            for role, child in started:
                while True:
                    try:
                        wait_for_liveliness(session, [alive[role]], timeout_s=1.0)
                        break
                    except TeleopError:
                        if not child.alive():
                            raise TeleopError(
                                f"the {role} exited at start: {child.log_tail()}"
                            ) from None
                        if time.monotonic() > deadline:
                            raise TeleopError(
                                f"the {role} did not come up within {startup_timeout_s:g} s"
                            ) from None
        cpu0 = {r: c.sample_cpu() for r, c in sup.children.items()}  # plant, link, viewer
        steal0 = steal_times_s()
        operator = sup.start("operator", specs[-1].args)
        t_run = time.monotonic()
        realtime = settings.clock is ClockMode.REALTIME
        budget = startup_timeout_s + 20.0 + (3.0 * settings.duration_s if realtime else 600.0)
        deadline = time.monotonic() + budget
        while operator.alive():
            for role in ("plant", "link", "viewer"):
                code = sup.children[role].popen.poll()
                # In lockstep the plant ends by itself after its last tick (exit 0).
                if code is not None and (code != 0 or role != "plant"):
                    raise TeleopError(f"the {role} exited early: {sup.children[role].log_tail()}")
            if time.monotonic() > deadline:
                raise TeleopError(f"the operator did not finish within {budget:.0f} s")
            for child in sup.children.values():
                child.sample_cpu()
            time.sleep(POLL_S)
        run_wall_s = time.monotonic() - t_run
        steal1 = steal_times_s()
        if operator.popen.returncode != 0:
            raise TeleopError(
                f"the operator failed (exit {operator.popen.returncode}): {operator.log_tail()}"
            )
        sup.stop_all()
        codes = {r: c.popen.returncode for r, c in sup.children.items()}
    bad = {r: c for r, c in codes.items() if c not in (0, None)}
    if bad:
        raise TeleopError(f"processes exited with errors {bad}: see {run_dir / 'logs'}")
    return {
        "exit_codes": codes,
        "elapsed_s": time.monotonic() - t_start,
        # The CPU each process used while the operator ran (sampled every POLL_S: at most the
        # last POLL_S missed; the operator's own start-up included), and that wall time, in [s]
        "cpu_s": {r: c.cpu_s - cpu0.get(r, 0.0) for r, c in sup.children.items()},
        "run_wall_s": run_wall_s,
        # each CPU's steal time meanwhile (a hypervisor running something else), in [s]
        "steal_s": None
        if steal0 is None or steal1 is None
        else {n: steal1[n] - steal0[n] for n in steal1 if n in steal0},
        "plant": _read_json(run_dir / "plant_report.json"),
        "link": _read_json(run_dir / "link_report.json"),
        "operator": _read_json(run_dir / "operator_stats.json"),
    }


def _read_json(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise TeleopError(f"the report {path} cannot be read ({exc})") from None
