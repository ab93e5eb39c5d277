"""The plant server: the simulated Baxter right arm as a Zenoh process (``teleop plant``).

It runs :class:`teleop.loop.plant.PlantNode` around :class:`teleop.sim.plant.Plant`, the very
loop ``teleop experiment`` runs in process, so a lockstep run reproduces it bit for bit. The
package is the process's shell: ``config.py`` (its settings) and ``main.py`` (flags, session).

Keys (under ``--prefix``, default ``teleop/baxter``; teleop/messages/SCHEMA.md):
    ``cmd``           TorqueCommand in (realtime), a FIFO channel drained every physics step;
    ``cmd/lockstep``  CommandBatch in (lockstep), one per tick;
    ``state/raw``     JointState out, every ``1/rate_hz`` of plant time (lockstep: once per tick);
    ``status/plant``  PlantStatus out, at ``status_rate_hz`` and at once on every mode change;
    ``plant/control`` queryable: PlantControl ``rearm`` | ``hold`` | ``status`` → the encoded
                      PlantStatus after the operation, or an error reply of one line;
    ``plant/model``   queryable: → PlantModel (URDF text, joints, damping, limits, initial
                      pose, rates, gravity compensation), for third-party operators;
    ``alive/plant``   liveliness token while the process runs.

Modes (the gate's, :mod:`teleop.sim.gate`):
    INIT     holds the initial pose (``--initial-pose``, or waypoint 0 of ``--waypoints`` or of
             the default pick-and-place) until the first valid command;
    ACTIVE   applies each accepted command from its arrival until the next (zero-order hold),
             clamped to the effort limits (50 N·m s0–e1, 15 N·m w0–w2);
    HOLD     latched by the watchdog (no valid command for ``max_gap_s``: the last command stays
             applied during that gap) or by a ``hold`` request; holds the pose q_l latched at
             that instant with τ = G(q_l) + K_p (q_l − q) − K_d q̇ (clamped; gains in
             :mod:`teleop.sim.plant`), which stops the arm within 0.05 rad of q_l from the
             default trajectory's speeds (tests/test_plant_core.py). Late or new commands are
             counted as ``held``; only a ``rearm`` query leaves HOLD, to INIT, and resets the
             sequence tracking so that a restarted operator (``seq`` from 0) is accepted;
             commands stamped before the re-arm, or before the plant started (made for an
             earlier plant, released late by a link), are ``stale``;
    STOPPED  the final status: the process holds the arm and exits.

Joint position limits are physical: past a limit the joint meets a stiff damped spring
(:mod:`teleop.sim.dynamics`); nothing else stops the arm there. Every command's fate is counted:
``received = applied + stale + out_of_order + invalid + held + future``; the gate's rules
(``--max-age``, ``--max-future``, ``--max-seq-jump``, float64 stamps, the 256-byte cap) are in
teleop/messages/SCHEMA.md, "The plant's command gate".

Clocks:
    realtime  plant time follows a wall clock from the start of the loop; commands are aged by
              their ``wall_s`` against ``time.time()`` (``GateConfig(stamp="wall_s")``), the
              watchdog runs on plant time; a state or status sent more than 1 ms after it was due
              (woken late, or busy with commands, physics or queries) is counted as an overrun
              (``physics_overruns``, ``max_lag_s``) and the loop catches up without sleeping.
              A ``--physics-rate`` this machine cannot run (one step is timed at start: more
              than half its time) is refused, as is any rate above 100 kHz;
    lockstep  tick k: publish ``JointState(seq=k, t_s=k/rate_hz)``, wait for ``CommandBatch``
              seq k (others and invalid ones are counted and ignored; none within
              ``lockstep_timeout_s`` is a one-line error, exit 2), integrate to t_{k+1} with each
              command applied at its release time (``GateConfig(stamp="t_s")``).

Exit (end of ``--duration``, SIGINT, SIGTERM): hold, publish the final PlantStatus (mode
STOPPED), write ``--report`` (JSON: the status fields, plant time ``t_s``, ``hold_time_s`` and
``hold_share`` (HOLD between the first and the last command received), the states published in
each mode, physics overruns and lag, exit reason, CPU time), close the session, exit 0. On an
error (a lockstep timeout, missing ``--wait-for`` peers) the same happens, then one line on
stderr, exit 2; an unexpected exception is reported the same way before it propagates.
Bad settings (a report folder that cannot be written included) fail at start: one line, exit 2.
"""
