"""A real Dask cluster for the tests: a scheduler and workers as processes on 127.0.0.1, every one cleaned up.

``DaskProcesses(n_workers)`` starts ``python -m distributed.cli.dask_scheduler`` (no dashboard) on a
free loopback port and ``n_workers`` ``dask worker`` processes (one thread each, no nanny, so that a
killed worker stays dead), each in its own session (a signal to the test process does not reach
them), with this checkout first on their path; ``close()`` terminates, then kills, each by its pid.
"""
from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
#: CHOSEN: a scheduler and its workers start in 2-5 s on a loaded 2-core machine; 60 s says something is wrong
START_TIMEOUT_S = 60.0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def worker_env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env.update(OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1", MPLBACKEND="Agg")
    return env


class DaskProcesses:
    def __init__(self, n_workers: int = 2, log_dir: Path | None = None):
        self.port = free_port()
        self.address = f"tcp://127.0.0.1:{self.port}"
        self.procs: list[subprocess.Popen] = []
        self.workers: list[subprocess.Popen] = []
        self._logs = []
        self.log_dir = log_dir
        try:
            self.scheduler = self._start("scheduler", [sys.executable, "-m", "distributed.cli.dask_scheduler",
                                                       "--host", "127.0.0.1", "--port", str(self.port),
                                                       "--no-dashboard", "--dashboard-address", "127.0.0.1:0"])
            self._wait_port()
            for i in range(n_workers):
                self.workers.append(self._start(f"worker{i}", [
                    sys.executable, "-m", "distributed.cli.dask_worker", self.address, "--host", "127.0.0.1",
                    "--nthreads", "1", "--nworkers", "1", "--no-nanny", "--no-dashboard", "--dashboard-address",
                    "127.0.0.1:0", "--name", f"w{i}"]))
            self.wait_for_workers(n_workers)
        except BaseException:
            self.close()
            raise

    def _start(self, name: str, cmd: list[str]) -> subprocess.Popen:
        log = open(self.log_dir / f"{name}.log", "w") if self.log_dir else subprocess.DEVNULL
        if self.log_dir:
            self._logs.append(log)
        proc = subprocess.Popen(cmd, cwd=ROOT, env=worker_env(), stdout=log, stderr=subprocess.STDOUT,
                                start_new_session=True)
        self.procs.append(proc)
        return proc

    def _wait_port(self) -> None:
        deadline = time.monotonic() + START_TIMEOUT_S
        while time.monotonic() < deadline:
            if self.scheduler.poll() is not None:
                raise RuntimeError(f"dask scheduler exited with {self.scheduler.returncode}")
            try:
                with socket.create_connection(("127.0.0.1", self.port), timeout=0.5):
                    return
            except OSError:
                time.sleep(0.1)
        raise RuntimeError(f"no dask scheduler on port {self.port} after {START_TIMEOUT_S} s")

    def wait_for_workers(self, n: int) -> None:
        from distributed import Client

        with Client(self.address, timeout=START_TIMEOUT_S) as client:
            client.wait_for_workers(n, timeout=START_TIMEOUT_S)

    def kill_worker(self, i: int) -> None:
        proc = self.workers[i]
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)

    def close(self) -> None:
        for proc in reversed(self.procs):
            if proc.poll() is None:
                proc.terminate()
        for proc in reversed(self.procs):
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=10)
        for log in self._logs:
            log.close()
