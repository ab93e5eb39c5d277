"""teleop: a networked teleoperation testbed for delay-adaptive predictor control.

Layout:
    teleop.robot       the Baxter right arm (Pinocchio model, dynamics, limits)
    teleop.control     the paper's controller: feedback linearization (92), predictor (18),
                       delay estimator (21)-(34), the held-input history they share
    teleop.sim         plant integration and the exact transport delay (simulated time)
    teleop.experiment  scenarios, the in-process closed loop, metrics, figures, recordings
    teleop.messages    the versioned msgpack wire schema
    teleop.link        the latency/loss impairment model
    teleop.recording         Rerun logging (traces, blueprint, 3D arm)
"""

__version__ = "0.1.0"
