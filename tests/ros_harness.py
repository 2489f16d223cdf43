"""What the node tests share: one rclpy Context on its own domain, one executor in a thread.

DDS is confined to loopback before rclpy is imported. A callback's exception fails the test
that waits (instead of vanishing in the executor thread). Everything started is ended in close().
"""
from __future__ import annotations

import contextlib
import gc
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from delta_twin.ros.env import confine_dds_to_loopback

confine_dds_to_loopback()

import rclpy  # noqa: E402  (after the DDS environment is set)
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from delta_twin.ros.common import LATCHED_QOS, SUBSCRIBE_QOS, make_executor  # noqa: E402

TIMEOUT_S = 30.0


@contextlib.contextmanager
def no_gc_pauses():
    """While wall-clock arrivals are measured in this (pytest) process: a collection first, then none. After
    hundreds of tests a full collection of this process takes ~0.1-0.2 s, which a collector's callbacks
    would see as the nodes' lag (one CI run: a rigid plant's first sample "226 ms" late)."""
    gc.collect()
    gc.disable()
    try:
        yield
    finally:
        gc.enable()


def node_executable(exe: str) -> str:
    """Where `ros2 run delta_twin <exe>` finds it (<prefix>/lib/delta_twin), else <prefix>/bin."""
    path = Path(sys.prefix) / "lib" / "delta_twin" / exe
    if path.is_file() and os.access(path, os.X_OK):
        return str(path)
    found = shutil.which(exe, path=os.path.join(sys.prefix, "bin"))
    if found is None:
        pytest.fail(f"executable '{exe}' is not installed; run `pip install --no-deps .` first")
    return found


def stop_process(proc: subprocess.Popen, timeout: float = 10.0) -> int:
    """SIGINT (clean shutdown), then SIGTERM, then SIGKILL; always waited for. Returns the exit code."""
    for sig, wait_s in ((signal.SIGINT, timeout), (signal.SIGTERM, 3.0), (signal.SIGKILL, 5.0)):
        if proc.poll() is not None:
            break
        proc.send_signal(sig)
        try:
            proc.wait(wait_s)
        except subprocess.TimeoutExpired:
            continue
    return proc.wait()


class MessageCollector(Node):
    """Keeps every message of the given topics ({topic: type}; KEEP_ALL reliable, or latched).

    /diagnostics carries every node's status (the monitor's and the plant's): a DiagnosticArray is
    kept only when one of its statuses is named ``diagnostics_from`` (default: the monitor's), or
    every one with ``diagnostics_from=None``.
    """

    def __init__(self, name: str, reliable: dict, latched: dict | None = None,
                 diagnostics_from: str | None = "delta_twin/monitor", **kwargs):
        super().__init__(name, **kwargs)
        latched = latched or {}
        self.diagnostics_from = diagnostics_from
        self.msgs = {t: [] for t in [*reliable, *latched]}
        self._lock = threading.Lock()
        self.subscriptions_by_topic = {}
        for topic, msg_type in reliable.items():
            self.subscriptions_by_topic[topic] = self.create_subscription(msg_type, topic, self._keep(topic),
                                                                          SUBSCRIBE_QOS)
        for topic, msg_type in latched.items():
            self.subscriptions_by_topic[topic] = self.create_subscription(msg_type, topic, self._keep(topic),
                                                                          LATCHED_QOS)

    def matched(self, topic) -> int:
        """Publishers this collector's subscription of topic is matched with (a volatile sample
        published before the match is lost to it)."""
        return self.subscriptions_by_topic[topic].get_publisher_count()

    def _keep(self, topic):
        def cb(msg):
            if (self.diagnostics_from is not None and hasattr(msg, "status")
                    and not any(s.name == self.diagnostics_from for s in msg.status)):
                return
            with self._lock:
                self.msgs[topic].append(msg)
        return cb

    def count(self, topic) -> int:
        with self._lock:
            return len(self.msgs[topic])

    def last(self, topic):
        with self._lock:
            return self.msgs[topic][-1] if self.msgs[topic] else None


class RosHarness:
    """One Context on one domain, one executor spinning in a thread (the nodes' own kind: a collector of
    2 kHz of samples costs a core in the SingleThreadedExecutor); everything ended in close()."""

    def __init__(self, domain_id: int):
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.executor = make_executor(context=self.context)
        self.nodes = []
        self.error: BaseException | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self):
        # spun in short turns: the EventsExecutor holds its nodes while it spins, so a node is added
        # (``add``, from the test's thread) between two turns
        try:
            while not self._stop.is_set() and self.context.ok():
                self.executor.spin_once(timeout_sec=0.05)
        except Exception as exc:  # noqa: BLE001 - kept for the test thread (shutdown ends spin too)
            if self.context.ok():
                self.error = exc

    def add(self, node):
        self.nodes.append(node)
        self.executor.add_node(node)
        self.executor.wake()
        return node

    def kw(self, **params):
        """Constructor arguments for a node in this context with these parameters."""
        return {"context": self.context,
                "parameter_overrides": [Parameter(k, value=v) for k, v in params.items()]}

    def remove(self, node):
        self.executor.remove_node(node)
        self.nodes.remove(node)
        node.destroy_node()

    def wait_for(self, predicate, timeout=TIMEOUT_S, what="condition", on_fail=lambda: ""):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.error is not None:
                raise AssertionError(f"a callback failed while waiting for {what}: "
                                     f"{type(self.error).__name__}: {self.error}")
            if predicate():
                return
            time.sleep(0.01)
        raise AssertionError(f"timed out after {timeout} s waiting for {what}{on_fail()}")

    def close(self):
        self._stop.set()
        self._thread.join(10)
        self.executor.shutdown()
        for node in reversed(self.nodes):
            self.executor.remove_node(node)
            node.destroy_node()
        self.nodes.clear()
        rclpy.shutdown(context=self.context)


@pytest.fixture
def harness_factory():
    """make(domain_id) -> RosHarness; every harness made is closed after the test."""
    made = []

    def make(domain_id):
        h = RosHarness(domain_id)
        made.append(h)
        return h

    yield make
    for h in made:
        h.close()


class NodeProcesses:
    """Node executables started as processes, each logging to its own file; all ended by ``close``
    (SIGINT, SIGTERM, SIGKILL: ``stop_process``) and waited for."""

    def __init__(self, folder: Path):
        self.folder = Path(folder)
        self.started: list[tuple[str, subprocess.Popen]] = []

    def start(self, name: str, exe: str, domain_id: int, *ros_args: str) -> subprocess.Popen:
        """Run node executable ``exe`` (node name ``exe``) on ``domain_id``, its output in ``name``.log."""
        from delta_twin.ros.env import node_env

        with open(self.folder / f"{name}.log", "wb") as out:
            proc = subprocess.Popen([node_executable(exe), "--ros-args", "-r", f"__node:={exe}", *ros_args],
                                    env=node_env(domain_id), stdout=out, stderr=subprocess.STDOUT,
                                    stdin=subprocess.DEVNULL)
        self.started.append((name, proc))
        return proc

    stop = staticmethod(stop_process)

    def log(self, name: str) -> str:
        return (self.folder / f"{name}.log").read_text(errors="replace")

    def logs(self) -> str:
        """The last 2000 characters of every process's log (for a failure's message)."""
        return "\n".join(f"--- {name}\n{self.log(name)[-2000:]}" for name, _p in self.started)

    def close(self) -> None:
        for _name, proc in reversed(self.started):
            stop_process(proc)


@pytest.fixture
def processes(tmp_path):
    """A NodeProcesses for the test; every process it started is ended after the test."""
    procs = NodeProcesses(tmp_path)
    yield procs
    procs.close()

