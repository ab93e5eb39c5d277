"""The held input signal: commands U_k issued at t_k, each held until the next (zero-order hold).

The predictor (18) and the replay (21) both integrate the arm under this signal shifted by the
delay estimate, U(s − D̂); the actuator holds each command the same way, so predictor, replay and
plant agree exactly when D̂ = D (docs/numerics.md). Before the first command the signal is the
initial input (the gravity-holding torque at the initial pose; docs/numerics.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Breakpoints closer than this are merged: it keeps float round-off in k/rate + D̂ from creating
# zero-length integration steps without moving any breakpoint by a physically meaningful amount.
BREAKPOINT_TOL_S = 1e-12
# A held interval of k·max_step (to float rounding) takes k RK4 steps, not k + 1: n = max(1,
# ⌈length / max_step − STEP_COUNT_SLACK⌉), here and in teleop.control.integrate.substeps.
STEP_COUNT_SLACK = 1e-9
_BUFFER_START = 256  # rows of the history's first array buffers


@dataclass(frozen=True)
class Segment:
    """A piece of the shifted held signal: ``u`` acts on [start_s, end_s).

    Attributes:
        start_s: Start of the piece, in [s].
        end_s: End of the piece, in [s].
        u: The held input on the piece, shape (7,), in [N·m].
    """

    start_s: float
    end_s: float
    u: np.ndarray


class HeldInputHistory:
    """A growing record of held commands, pruned to a bounded look-back.

    Args:
        initial_u: The input in force before the first command, shape (7,), in [N·m].
        keep_s: How far back from the newest command the record must reach, in [s]; older
            commands are pruned (one command before the window is always kept).
    """

    def __init__(self, initial_u: np.ndarray, keep_s: float) -> None:
        self._initial = np.array(initial_u, dtype=float)
        self._keep_s = float(keep_s)
        # The record: rows [lo, lo + n) of the buffers, copied into a new, larger pair when
        # full (a row, once written, never changes: value() hands out rows).
        self._t_buf = np.empty(_BUFFER_START)
        self._v_buf = np.empty((_BUFFER_START, len(self._initial)))
        self._lo = 0
        self._n = 0

    @property
    def initial_u(self) -> np.ndarray:
        """The input before the first command, (7,), in [N·m]."""
        return self._initial.copy()

    def __len__(self) -> int:
        return self._n

    def _times(self) -> np.ndarray:
        """The command times held, in order (a view)."""
        return self._t_buf[self._lo : self._lo + self._n]

    def _row(self, i: int) -> np.ndarray:
        """The i-th command held (a view), or the initial input for i < 0."""
        return self._initial if i < 0 else self._v_buf[self._lo + i]

    def _index(self, r_s: float) -> int:
        """The index of the command in force at ``r_s`` (−1: none yet)."""
        return int(np.searchsorted(self._times(), r_s + BREAKPOINT_TOL_S, side="right")) - 1

    def append(self, t_s: float, u: np.ndarray) -> None:
        """Record that ``u`` is held from ``t_s`` on; times must increase strictly."""
        lo, n = self._lo, self._n
        if n and not t_s > self._t_buf[lo + n - 1]:
            raise ValueError(f"command time {t_s} does not follow {self._t_buf[lo + n - 1]}")
        if lo + n == len(self._t_buf):  # full: the live rows into new, larger buffers
            size = max(_BUFFER_START, 2 * (n + 1))
            t_buf, v_buf = np.empty(size), np.empty((size, self._v_buf.shape[1]))
            t_buf[:n] = self._t_buf[lo : lo + n]
            v_buf[:n] = self._v_buf[lo : lo + n]
            self._t_buf, self._v_buf, self._lo = t_buf, v_buf, 0
        self._t_buf[self._lo + n] = t_s
        self._v_buf[self._lo + n] = u
        self._n = n + 1
        times = self._times()
        if self._n > 64 and times[-1] - times[32] > self._keep_s:
            # Drop in blocks so pruning costs O(1) amortized.
            cut = int(np.searchsorted(times, times[-1] - self._keep_s, side="right")) - 1
            if cut > 0:
                self._lo += cut
                self._n -= cut

    def value(self, r_s: float) -> np.ndarray:
        """U(r): the command in force at time ``r_s``, (7,), in [N·m] (not to be written to)."""
        return self._row(self._index(r_s))

    def jump_at(self, r_s: float) -> np.ndarray | None:
        """ΔU = U_j − U_{j−1} if a command was issued at ``r_s`` (within the tolerance)."""
        i = self._index(r_s)
        if i < 0 or abs(self._times()[i] - r_s) > BREAKPOINT_TOL_S:
            return None
        return self._row(i) - self._row(i - 1)

    def segments(self, a_s: float, b_s: float, shift_s: float) -> list[Segment]:
        """Split [a, b] into pieces on which s ↦ U(s − shift) is constant.

        Args:
            a_s: Start of the window, in [s].
            b_s: End of the window (b ≥ a), in [s].
            shift_s: The shift D̂ ≥ 0, in [s].

        Returns:
            Consecutive segments covering [a, b]; empty if b − a is below the tolerance.
        """
        out: list[Segment] = []
        if b_s - a_s <= BREAKPOINT_TOL_S:
            return out
        times = self._times().tolist()
        r0, r1 = a_s - shift_s, b_s - shift_s
        i = self._index(r0)
        start, u = a_s, self._row(i)
        j = i + 1
        while j < len(times) and times[j] < r1 - BREAKPOINT_TOL_S:
            s = times[j] + shift_s
            out.append(Segment(start, s, u))
            start, u = s, self._row(j)
            j += 1
        out.append(Segment(start, b_s, u))
        return out

    def plan(
        self, a_s: float, b_s: float, shift_s: float, max_step_s: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The RK4 plan of :meth:`segments` (``a_s``, ``b_s``, ``shift_s``), computed on arrays:
        for each segment its input, and ``n`` = max(1, ⌈length / ``max_step_s`` − slack⌉) equal
        steps of ``h`` = length / n, without a Python step per segment.

        Returns:
            ``us`` (m, 7), ``hs`` (m,) [s], ``ns`` (m,) int64; m = 0 if b − a is below the
            tolerance.
        """
        nq = len(self._initial)
        if b_s - a_s <= BREAKPOINT_TOL_S:
            return np.empty((0, nq)), np.empty(0), np.empty(0, dtype=np.int64)
        times = self._times()
        r0, r1 = a_s - shift_s, b_s - shift_s
        i = self._index(r0)
        j = max(i + 1, int(np.searchsorted(times, r1 - BREAKPOINT_TOL_S, side="left")))
        m = j - i  # the segments: the one from a, and one per command switching inside
        edges = np.empty(m + 1)
        edges[0], edges[m] = a_s, b_s
        np.add(times[i + 1 : j], shift_s, out=edges[1:m])
        us = np.empty((m, nq))
        us[0] = self._row(i)
        us[1:] = self._v_buf[self._lo + i + 1 : self._lo + j]
        lengths = edges[1:] - edges[:-1]
        ns = np.maximum(np.ceil(lengths / max_step_s - STEP_COUNT_SLACK), 1.0).astype(np.int64)
        return us, lengths / ns, ns
