"""Running a sweep's jobs: in batches on Dask distributed, or in this process.

``workers=N`` starts an embedded :class:`distributed.LocalCluster` of N single-threaded worker
processes (one per core by default); ``scheduler="tcp://HOST:8786"`` uses a running cluster
(``dask scheduler`` + ``dask worker``, or dask-jobqueue); ``workers=0`` runs every job here, one
after another (no Dask). Jobs are grouped into batches, a few per worker, so that scheduling
costs little next to the runs and a lost worker loses little. A batch whose worker died (Dask
retries it on another worker first) gives error rows.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import signal
from collections.abc import Callable, Iterator, Sequence
from typing import Any

from teleop.errors import ConfigError, TeleopError
from teleop.sweep.worker import ERROR, Job, run_batch

Rows = list[dict[str, Any]]

#: Largest batch: at ~2 s a run, a lost batch costs at most this many runs.
MAX_BATCH = 8
#: Batches per worker when the size is chosen automatically (for load balance).
BATCHES_PER_WORKER = 6
#: How long to wait for an existing scheduler to answer, in [s].
CONNECT_TIMEOUT_S = 10.0


class SweepError(TeleopError):
    """The cluster could not be reached or started."""


def default_workers() -> int:
    """One worker per core."""
    return max(1, os.cpu_count() or 1)


def batch_size(n_jobs: int, n_workers: int) -> int:
    """Jobs per task: about :data:`BATCHES_PER_WORKER` tasks per worker, at most MAX_BATCH."""
    return max(1, min(MAX_BATCH, math.ceil(n_jobs / (max(n_workers, 1) * BATCHES_PER_WORKER))))


def batches(jobs: Sequence[Job], size: int) -> list[list[Job]]:
    """``jobs`` in consecutive groups of ``size``."""
    return [list(jobs[i : i + size]) for i in range(0, len(jobs), size)]


class Runner:
    """Where jobs run: a Dask client (local cluster or remote scheduler) or this process."""

    def __init__(self, client: Any = None) -> None:
        self.client = client

    @property
    def n_workers(self) -> int:
        """The cluster's worker count now (1 for this process)."""
        if self.client is None:
            return 1
        return max(1, len(self.client.scheduler_info().get("workers", {})))

    @property
    def where(self) -> str:
        """A short description for the summary."""
        if self.client is None:
            return "this process"
        n = self.n_workers
        return f"{n} Dask worker{'s' if n != 1 else ''} ({self.client.scheduler.address})"

    def run(self, jobs: Sequence[Job], size: int | None, on_rows: Callable[[Rows], None]) -> None:
        """Run ``jobs``, calling ``on_rows`` with each finished batch's rows."""
        size = size or batch_size(len(jobs), self.n_workers)
        groups = batches(jobs, size)
        if self.client is None:
            for group in groups:
                on_rows(run_batch(group))
            return
        from distributed import as_completed

        futures = {
            self.client.submit(
                run_batch, group, pure=False, key=f"teleop-batch-{i}-{os.getpid()}"
            ): group
            for i, group in enumerate(groups)
        }
        try:
            for future in as_completed(futures):
                group = futures[future]
                try:
                    rows = future.result()
                except Exception as exc:  # the batch's worker died (KilledWorker) and so on
                    text = f"{type(exc).__name__}: {exc}".splitlines()[0][:500]
                    rows = [_lost(job, text) for job in group]
                on_rows(rows)
        finally:
            for future in futures:
                future.cancel()


def _lost(job: Job, message: str) -> dict[str, Any]:
    return {"run_id": job.run_id, "status": ERROR, "error": f"lost: {message}"}


@contextlib.contextmanager
def runner(workers: int | None, scheduler: str | None,
           connect_timeout_s: float = CONNECT_TIMEOUT_S) -> Iterator[Runner]:  # fmt: skip
    """A :class:`Runner`, its cluster stopped on exit.

    Args:
        workers: Local worker processes (None: one per core; 0: no Dask, this process).
        scheduler: Address of an existing scheduler (then ``workers`` must be None).
        connect_timeout_s: How long to wait for ``scheduler`` to answer, in [s].

    Raises:
        ConfigError: both given, or a negative worker count.
        SweepError: the scheduler does not answer or the local cluster does not start.
    """
    if scheduler is not None and workers is not None:
        raise ConfigError("--workers", workers, "the cluster behind --scheduler has its own")
    if not 0 < connect_timeout_s < math.inf:
        raise ConfigError("--scheduler-timeout", connect_timeout_s, "must be finite and > 0 [s]")
    if workers is not None and workers < 0:
        raise ConfigError("--workers", workers, "must be >= 0")
    if workers == 0:
        yield Runner()
        return
    from distributed import Client, LocalCluster

    quiet = logging.ERROR
    for name in ("distributed", "tornado"):
        logging.getLogger(name).setLevel(quiet)
    if scheduler is not None:
        try:
            client = Client(scheduler, timeout=connect_timeout_s)
        except (OSError, TimeoutError, ValueError) as exc:
            raise SweepError(f"--scheduler {scheduler}: cannot connect: {exc}") from None
        with client:
            yield Runner(client)
        return
    # The worker processes start with SIGINT ignored (inherited): Ctrl-C reaches the whole
    # process group, and only this process should act on it (save the table, stop the cluster).
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        cluster = LocalCluster(
            n_workers=workers or default_workers(),
            threads_per_worker=1,
            processes=True,
            dashboard_address=":0",  # its HTTP server on a free port (8787 may be taken)
            silence_logs=quiet,
        )
    except Exception as exc:  # noqa: BLE001 (any failure to start is reported in one line)
        raise SweepError(f"the local Dask cluster did not start: {exc}") from None
    finally:
        signal.signal(signal.SIGINT, previous)
    with cluster, Client(cluster) as client:
        yield Runner(client)
