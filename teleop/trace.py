"""The time series one closed-loop run produces, sampled at the controller's ticks.

The CSV form (``timeseries.csv``) has one row per controller tick and these columns:

    t_s                      simulated time [s]
    q_<joint>                measured joint position [rad]           (7 columns)
    qd_<joint>               measured joint velocity [rad/s]         (7 columns)
    q_ref_<joint>            reference position q_R [rad]            (7 columns)
    err_<joint>              q − q_R [rad]                           (7 columns)
    tau_cmd_<joint>          torque the controller commanded [N·m]   (7 columns)
    tau_applied_<joint>      torque acting on the plant then [N·m]   (7 columns)
    delay_estimate_s         D̂(t) [s]
    delay_true_s             the true delay D acting then [s]
    compute_time_s           controller compute time for the tick [s] (wall clock; not
                             deterministic, excluded from determinism checks)

Floats are written with 17 significant digits, so a CSV round-trips bit-exactly.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from teleop.robot.arm import ARM_JOINTS

_VECTOR_FIELDS = ("q", "qd", "q_ref", "err", "tau_cmd", "tau_applied")
_SCALAR_FIELDS = ("delay_estimate_s", "delay_true_s", "compute_time_s")


@dataclass(frozen=True, eq=False)
class RunTrace:
    """Per-tick samples of one run; N rows.

    Attributes:
        t_s: Simulated time of each tick, shape (N,), in [s].
        q: Measured joint positions, shape (N, 7), in [rad].
        qd: Measured joint velocities, shape (N, 7), in [rad/s].
        q_ref: Reference positions q_R, shape (N, 7), in [rad].
        tau_cmd: Commanded torques, shape (N, 7), in [N·m].
        tau_applied: Torques acting on the plant at the tick, shape (N, 7), in [N·m].
        delay_estimate_s: D̂ at each tick, shape (N,), in [s].
        delay_true_s: True delay at each tick, shape (N,), in [s].
        compute_time_s: Controller wall-clock compute time per tick, shape (N,), in [s].
    """

    t_s: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    q_ref: np.ndarray
    tau_cmd: np.ndarray
    tau_applied: np.ndarray
    delay_estimate_s: np.ndarray
    delay_true_s: np.ndarray
    compute_time_s: np.ndarray

    def __post_init__(self) -> None:
        n = self.t_s.shape[0]
        for name in ("q", "qd", "q_ref", "tau_cmd", "tau_applied"):
            if getattr(self, name).shape != (n, len(ARM_JOINTS)):
                raise ValueError(f"{name} has shape {getattr(self, name).shape}, want ({n}, 7)")
        for name in _SCALAR_FIELDS:
            if getattr(self, name).shape != (n,):
                raise ValueError(f"{name} has shape {getattr(self, name).shape}, want ({n},)")

    @property
    def err(self) -> np.ndarray:
        """Tracking error q − q_R, shape (N, 7), in [rad]."""
        return self.q - self.q_ref

    def __len__(self) -> int:
        return int(self.t_s.shape[0])

    def header(self) -> list[str]:
        """The CSV column names, in order."""
        cols = ["t_s"]
        for f in _VECTOR_FIELDS:
            cols += [f"{f}_{j}" for j in ARM_JOINTS]
        return cols + list(_SCALAR_FIELDS)

    def as_table(self) -> np.ndarray:
        """All columns as one (N, 1 + 42 + 3) array, in :meth:`header` order."""
        parts = [self.t_s[:, None]] + [getattr(self, f) for f in _VECTOR_FIELDS]
        parts += [getattr(self, f)[:, None] for f in _SCALAR_FIELDS]
        return np.hstack(parts)

    def write_csv(self, path: Path) -> None:
        """Write the trace as CSV (see the module docstring for the columns)."""
        with open(path, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(self.header())
            for row in self.as_table():
                w.writerow([f"{x:.17g}" for x in row])

    @classmethod
    def read_csv(cls, path: Path) -> RunTrace:
        """Read a CSV written by :meth:`write_csv`."""
        with open(path, newline="") as fh:
            rows = list(csv.reader(fh))
        header, body = rows[0], np.array(rows[1:], dtype=float).reshape(-1, len(rows[0]))
        col = {name: i for i, name in enumerate(header)}

        def vec(f: str) -> np.ndarray:
            return body[:, [col[f"{f}_{j}"] for j in ARM_JOINTS]]

        return cls(
            t_s=body[:, col["t_s"]],
            q=vec("q"),
            qd=vec("qd"),
            q_ref=vec("q_ref"),
            tau_cmd=vec("tau_cmd"),
            tau_applied=vec("tau_applied"),
            delay_estimate_s=body[:, col["delay_estimate_s"]],
            delay_true_s=body[:, col["delay_true_s"]],
            compute_time_s=body[:, col["compute_time_s"]],
        )
