"""The Dask cluster a fleet runs on: a LocalCluster of N worker processes, or a scheduler by address.

Two traps of ``dask.distributed`` on this kind of machine are handled here:

- the nanny sets ``MALLOC_TRIM_THRESHOLD_=65536`` in its workers, which made numpy-heavy tasks
  2-3x slower than in-process; the local cluster is started without it;
- starting a local cluster writes ``OMP_NUM_THREADS=1``, ``MALLOC_TRIM_THRESHOLD_`` and others
  into this process's ``os.environ`` (the nanny runs here), where later subprocesses would
  inherit them; the environment is restored once the workers are up and again at the end.

A worker lost mid-task (killed, out of memory) is not retried by the local scheduler
(``allowed-failures = 0``): the fleet runner resubmits the variant once itself, so "retried
once" means the same on any scheduler whose own ``allowed-failures`` is 0.
"""

from __future__ import annotations

import contextlib
import logging
import os
from collections.abc import Iterator

from casapeak.fleet.errors import ClusterError

__all__ = ["fleet_client", "DEFAULT_CONNECT_TIMEOUT_S", "LOCAL_CLUSTER_CONFIG"]

logger = logging.getLogger(__name__)

DEFAULT_CONNECT_TIMEOUT_S = 10.0

#: dask config of the local cluster (see the module docstring).
LOCAL_CLUSTER_CONFIG = {
    "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None,
    "distributed.scheduler.allowed-failures": 0,
    "distributed.admin.tick.limit": "60s",      # long FMU calls hold the GIL: no "event loop blocked" noise
    "distributed.worker.daemon": False,         # a worker may start its FMU worker process
}


@contextlib.contextmanager
def _restored_environment() -> Iterator[None]:
    saved = dict(os.environ)
    try:
        yield
    finally:
        for key in set(os.environ) - set(saved):
            del os.environ[key]
        os.environ.update(saved)


@contextlib.contextmanager
def fleet_client(workers: int | None = None, scheduler: str | None = None,
                 connect_timeout_s: float = DEFAULT_CONNECT_TIMEOUT_S) -> Iterator:
    """A ``distributed.Client`` for the fleet, closed (with its local cluster) on exit.

    Parameters
    ----------
    workers : int, optional
        Worker processes of the local cluster (one thread each; default: the CPU count).
    scheduler : str, optional
        Address of a running scheduler (``tcp://host:8786``, started with ``dask scheduler``);
        its workers (``dask worker tcp://host:8786``) need casapeak installed.
    connect_timeout_s : float
        Time limit to reach the scheduler, s.

    Raises
    ------
    ClusterError
        The scheduler cannot be reached, or has no worker, within ``connect_timeout_s``; or both
        ``workers`` and ``scheduler`` are given, or ``workers`` < 1.
    """
    import dask
    from distributed import Client, LocalCluster

    if workers is not None and scheduler is not None:
        raise ClusterError("give --workers N (a local cluster) or --scheduler ADDRESS (an existing one), not both")
    if scheduler is not None:
        try:
            client = Client(scheduler, timeout=f"{connect_timeout_s}s")
        except (OSError, TimeoutError) as err:
            raise ClusterError(f"cannot reach the Dask scheduler at {scheduler!r} within {connect_timeout_s:g} s "
                               f"({type(err).__name__}: {err}); start it with 'dask scheduler' and workers with "
                               f"'dask worker {scheduler}', or check the address") from err
        try:
            try:
                client.wait_for_workers(1, timeout=connect_timeout_s)
            except (OSError, TimeoutError) as err:
                raise ClusterError(f"the Dask scheduler at {scheduler!r} has no worker after {connect_timeout_s:g} s; "
                                   f"start workers with 'dask worker {scheduler}' (each with casapeak installed)") \
                    from err
            yield client
        finally:
            client.close()
        return
    n = (os.cpu_count() or 1) if workers is None else workers
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ClusterError(f"--workers: expected an integer >= 1, got {workers!r}")
    with _restored_environment(), dask.config.set(LOCAL_CLUSTER_CONFIG):
        # the scheduler's HTTP server on a free port (":0"): None means dask's default 8787, and where
        # another cluster holds it dask warns (an error under warnings-as-errors) and moves anyway
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=":0",
                               silence_logs=logging.ERROR)
        try:
            client = Client(cluster)
            try:
                logger.info("local Dask cluster: %d worker process(es)", n)
                yield client
            finally:
                client.close()
        finally:
            cluster.close()
