"""Where many independent runs execute: all cores of this machine, or a cluster by address.

One interface, ``Engine.warm(fn)`` (fn() once on every worker: the imports) and ``Engine.run(fn, shared, tasks)``: ``fn(shared, *args)`` for every ``key: args`` of
``tasks``, yielding ``(key, result)`` in the order they finish; a task the engine could not finish (its
worker killed too often, the cluster gone) yields ``(key, exception)`` instead, so the caller keeps
everything that did finish. ``shared`` (the base model's reference run, the settings) is sent to
each worker once.

* ``open_engine(None, workers)``: a local Dask cluster of ``workers`` processes (default: every
  core), one thread each: the same code path as a remote cluster, only started here;
* ``open_engine("tcp://HOST:PORT")``: a running Dask distributed scheduler (``dask scheduler``,
  workers started with ``dask worker tcp://HOST:PORT``, each with delta_twin installed at the same
  version as here);
* ``open_engine("ray://HOST:PORT")``: a Ray cluster (needs the ``ray`` package, not a dependency:
  a clear error says so when it is missing).

Dask is the first engine (README, "Sweeps"): it is plain Python packages (no daemon to install), its
scheduler reschedules the tasks of a worker that dies, its local cluster and a remote scheduler are
the same API, and its futures give results as they complete.
"""
from __future__ import annotations

import logging
import os
import signal
import threading
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping

from delta_twin.core.errors import ConfigError, DeltaTwinError

#: CHOSEN: seconds to reach a scheduler before saying it is not there (a LAN connect takes milliseconds)
CONNECT_TIMEOUT_S = 20.0


def _worker_env() -> dict[str, str]:
    """What a local worker process needs: this delta_twin first on its path, one BLAS thread (one run per core)."""
    import delta_twin

    here = str(Path(delta_twin.__file__).resolve().parents[1])
    path = os.environ.get("PYTHONPATH", "")
    return {"PYTHONPATH": here + (os.pathsep + path if path else ""), "OMP_NUM_THREADS": "1",
            "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "MPLBACKEND": "Agg"}


class DaskEngine:
    """A Dask distributed client: to a local cluster it starts (address None) or to a scheduler's address."""

    name = "dask"

    def __init__(self, address: str | None = None, workers: int | None = None):
        try:
            from distributed import Client, LocalCluster
        except ImportError as exc:      # pragma: no cover - a pinned dependency
            raise DeltaTwinError(f"the Dask engine needs dask[distributed] ({exc})") from exc
        self.cluster = None
        self.address = address
        if address is None:
            n = workers or os.cpu_count() or 1
            # the workers ignore Ctrl-C (it reaches the whole terminal's process group): the driver stores what
            # finished and stops them itself, with no worker dying half-way and printing its traceback
            ignore = threading.current_thread() is threading.main_thread()
            previous = signal.signal(signal.SIGINT, signal.SIG_IGN) if ignore else None
            try:
                self.cluster = self._local_cluster(LocalCluster, n)
            finally:
                if ignore:
                    signal.signal(signal.SIGINT, previous)
            self.client = Client(self.cluster)
        else:
            try:
                self.client = Client(address, timeout=CONNECT_TIMEOUT_S)
            except (OSError, TimeoutError) as exc:
                raise DeltaTwinError(f"--cluster {address}: no Dask scheduler answers there ({exc})") from None
        # a scheduler that goes away is reported once, by run() (each unfinished task lost), not by the
        # client's reconnection tracebacks
        self._client_log = logging.getLogger("distributed.client")
        self._client_level = self._client_log.level
        self._client_log.setLevel(logging.CRITICAL)

    @staticmethod
    def _local_cluster(LocalCluster, n: int):  # noqa: N803 - the class, imported lazily
        # worker logs only when critical: a run's error comes back with its task (run()); on Ctrl-C a worker whose
        # heartbeat meets the scheduler already closing logged that at ERROR with a traceback (a loaded machine, CI)
        return LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None,
                            host="127.0.0.1", silence_logs=logging.CRITICAL, env=_worker_env(),
                            # no dashboard; its health endpoint on a free loopback port
                            scheduler_kwargs={"dashboard_address": "127.0.0.1:0"})

    @property
    def workers(self) -> int:
        """Worker threads now connected (runs that can go at once)."""
        info = self.client.scheduler_info()
        return sum(int(w.get("nthreads", 1)) for w in info.get("workers", {}).values())

    def describe(self) -> str:
        where = "local Dask cluster" if self.cluster is not None else f"Dask scheduler {self.address}"
        return f"{where}, {self.workers} worker thread(s)"

    def warm(self, fn: Callable) -> None:
        """Run fn() once on every worker now (imports), so that the first tasks do not pay for it."""
        self.client.run(fn)

    def run(self, fn: Callable, shared: Any, tasks: Mapping[Any, tuple]) -> Iterator[tuple[Any, Any]]:
        from distributed import as_completed

        if not tasks:
            return
        shared_future = self.client.scatter(shared, broadcast=True, hash=False)
        futures = {self.client.submit(fn, shared_future, *args, pure=False): key for key, args in tasks.items()}
        try:
            for future in as_completed(list(futures)):
                key = futures.pop(future)
                try:
                    result = future.result()
                except Exception as exc:        # noqa: BLE001 - the engine lost it (KilledWorker, cancelled, comm)
                    result = exc
                future.release()
                yield key, result
        finally:
            if futures:
                try:
                    self.client.cancel(list(futures))
                except Exception:               # noqa: BLE001 - the scheduler may be gone already
                    pass

    def close(self) -> None:
        try:
            self.client.close()
        finally:
            if self.cluster is not None:
                self.cluster.close()
            self._client_log.setLevel(self._client_level)


class RayEngine:
    """A Ray cluster by address (``ray://HOST:PORT``); needs the ``ray`` package."""

    name = "ray"

    def __init__(self, address: str, workers: int | None = None):  # noqa: ARG002 - Ray sizes itself
        try:
            import ray
        except ImportError:
            raise DeltaTwinError(f"--cluster {address}: the Ray engine needs the 'ray' package, which is not "
                                 "installed here (pip install 'ray[client]'); the Dask engine takes "
                                 "--cluster tcp://HOST:PORT") from None
        self.ray = ray
        ray.init(address=address)
        self.address = address

    @property
    def workers(self) -> int:
        return int(self.ray.cluster_resources().get("CPU", 1))

    def describe(self) -> str:
        return f"Ray cluster {self.address}, {self.workers} CPU(s)"

    def warm(self, fn: Callable) -> None:  # noqa: ARG002 - Ray's workers start on demand
        return None

    def run(self, fn: Callable, shared: Any, tasks: Mapping[Any, tuple]) -> Iterator[tuple[Any, Any]]:
        ray = self.ray
        remote = ray.remote(num_cpus=1)(fn)
        ref = ray.put(shared)
        pending = {remote.remote(ref, *args): key for key, args in tasks.items()}
        try:
            while pending:
                ready, _ = ray.wait(list(pending), num_returns=1)
                key = pending.pop(ready[0])
                try:
                    result = ray.get(ready[0])
                except Exception as exc:        # noqa: BLE001 - lost by the engine
                    result = exc
                yield key, result
        finally:
            for r in pending:
                ray.cancel(r)

    def close(self) -> None:
        self.ray.shutdown()


@contextmanager
def open_engine(cluster: str | None = None, workers: int | None = None):
    """The engine for ``--cluster`` (module docstring); closed (local cluster stopped) on the way out."""
    if cluster is None:
        engine = DaskEngine(None, workers)
    elif cluster.startswith(("tcp://", "tls://")):
        engine = DaskEngine(cluster)
    elif cluster.startswith("ray://"):
        engine = RayEngine(cluster)
    else:
        raise ConfigError(f"--cluster {cluster}: give a Dask scheduler as tcp://HOST:PORT or a Ray cluster as "
                          "ray://HOST:PORT")
    try:
        yield engine
    finally:
        engine.close()
