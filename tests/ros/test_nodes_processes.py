"""The nodes as separate processes, started through their installed executables.

Executables are looked up the way ``ros2 run delta_twin <exe>`` does (``<prefix>/lib/delta_twin/``
from the ament index, the interpreter's prefix on AMENT_PREFIX_PATH), falling back to the
console scripts in ``<sys.prefix>/bin`` (what an editable install provides). Every process gets
a loopback-only DDS environment and the test's own ROS_DOMAIN_ID (51-59 here) from
delta_twin.ros.env.node_env, and is ended by the fixture (SIGINT, then SIGTERM, then SIGKILL,
always waited for).
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from delta_twin.core import contract  # noqa: E402
from delta_twin.ros.env import confine_dds_to_loopback, node_env

confine_dds_to_loopback()


from ros_harness import stop_process  # noqa: E402
from test_nodes_inprocess import Collector, _counted, _summary  # noqa: E402

NODES = ("trajectory", "plant", "monitor", "recorder", "player")
PIPELINE_RATE_HZ = 5000.0  # 1001 ticks of the built-in 0.2 s motion: a burst of 5 x 1001 messages per plant
N_TICKS = 1001
OK = b"\x00"


def _with_prefix_on_ament_path(environ) -> None:
    paths = [p for p in environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    if sys.prefix not in paths:
        paths.append(sys.prefix)
    environ["AMENT_PREFIX_PATH"] = os.pathsep.join(paths)


def ros2_run_path(exe: str) -> Path | None:
    """Where ``ros2 run delta_twin <exe>`` would look, if the package is in the ament index."""
    from ament_index_python.packages import PackageNotFoundError, get_package_prefix

    try:
        prefix = get_package_prefix("delta_twin")
    except PackageNotFoundError:
        return None
    path = Path(prefix) / "lib" / "delta_twin" / exe
    return path if path.is_file() else None


def executable(exe: str) -> str:
    path = ros2_run_path(exe)
    if path is not None and os.access(path, os.X_OK):
        return str(path)
    found = shutil.which(exe, path=os.path.join(sys.prefix, "bin"))
    if found is None:
        pytest.fail(f"executable '{exe}' is not installed (neither <prefix>/lib/delta_twin/{exe} nor "
                    f"{sys.prefix}/bin/{exe}); run `pip install --no-deps -e .` first")
    return found


@pytest.fixture(autouse=True)
def _ament_path(monkeypatch):
    env = dict(os.environ)
    _with_prefix_on_ament_path(env)
    monkeypatch.setenv("AMENT_PREFIX_PATH", env["AMENT_PREFIX_PATH"])


class Processes:
    def __init__(self, log_dir: Path):
        self.log_dir = log_dir
        self.procs: list[tuple[str, subprocess.Popen]] = []

    def start(self, name: str, exe: str, domain_id: int, *ros_args: str) -> subprocess.Popen:
        log = open(self.log_dir / f"{name}.log", "wb")
        cmd = [executable(exe), "--ros-args", "-r", f"__node:={name}", *ros_args]
        proc = subprocess.Popen(cmd, env=node_env(domain_id), stdout=log, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL)
        log.close()
        self.procs.append((name, proc))
        return proc

    def log(self, name: str) -> str:
        return (self.log_dir / f"{name}.log").read_text(errors="replace")

    def stop(self, proc: subprocess.Popen, timeout: float = 10.0) -> int:
        return stop_process(proc, timeout)

    def stop_all(self):
        for _name, proc in reversed(self.procs):
            self.stop(proc)


@pytest.fixture
def procs(tmp_path):
    p = Processes(tmp_path)
    yield p
    p.stop_all()


def test_ros2_run_finds_the_executables():
    """Emulates `ros2 run delta_twin plant`: ament index -> <prefix>/lib/delta_twin/plant."""
    from ament_index_python.packages import PackageNotFoundError, get_package_prefix

    try:
        prefix = get_package_prefix("delta_twin")
    except PackageNotFoundError:
        pytest.fail("delta_twin is not in the ament index of AMENT_PREFIX_PATH "
                    f"({os.environ['AMENT_PREFIX_PATH']}): share/ament_index/resource_index/packages/"
                    "delta_twin was not installed. An editable install (pip install -e) skips "
                    "setup.py's data_files; install with `pip install --no-deps .` or colcon")
    for exe in NODES:
        path = Path(prefix) / "lib" / "delta_twin" / exe
        assert path.is_file(), f"{path} missing: `ros2 run delta_twin {exe}` would fail"
        assert os.access(path, os.X_OK), f"{path} is not executable"


def test_pipeline_as_processes_with_params_file_and_recorder(procs, harness_factory, tmp_path):
    domain = 51
    bag = tmp_path / "pipeline_bag"
    params = tmp_path / "params.yaml"
    params.write_text(f"""\
plant:
  ros__parameters:
    wait_for_subscribers: 3     # the monitor, the recorder, the test's collector
    settle_s: 0.5
plant_measured:
  ros__parameters:
    topic_prefix: /measured
    publish_clock: false
    wait_for_subscribers: 1     # the monitor
    settle_s: 0.5
monitor:
  ros__parameters:
    diagnostics_rate_hz: 10.0
    diagnose: false             # a whole-library diagnosis in the background would take a core from the pipeline
    quiet_flush_s: 5.0          # a loaded run (CI, 2026-12-24) published one row (t = 0.1666 s) with a_P unpaired
    match_window_s: 5.0         # (NaN): a stall of over a second mid-burst read as the input's end; the sim-time
                                # window covers the unpaced bursts as in the other pipeline tests
recorder:
  ros__parameters:
    bag_path: {bag}
trajectory:
  ros__parameters:
    sample_rate_hz: {PIPELINE_RATE_HZ}
""")
    h = harness_factory(domain)
    col = h.add(Collector([contract.JOINT_STATES, contract.EE_POSITION, contract.DEVIATION, contract.DIAGNOSTICS,
                           "/replay/joint_states"], **h.kw()))
    recorder = procs.start("recorder", "recorder", domain, "--params-file", str(params))
    monitor = procs.start("monitor", "monitor", domain, "--params-file", str(params))
    # nothing waits for the monitor's readers of /delta/deviation (volatile): the plants start once the
    # collector and the recorder are matched with it (a loaded run lost the first 53 rows to the collector)
    h.wait_for(lambda: col.matched(contract.DEVIATION) >= 1 and col.count_subscribers(contract.DEVIATION) >= 2,
               what="the collector and the recorder matched with the monitor's /delta/deviation",
               on_fail=lambda: f"\n--- monitor\n{procs.log('monitor')}\n--- recorder\n{procs.log('recorder')}")
    for name in ("plant", "plant_measured"):
        procs.start(name, "plant", domain, "--params-file", str(params))
    traj = procs.start("trajectory", "trajectory", domain, "--params-file", str(params))

    try:
        h.wait_for(lambda: col.count(contract.JOINT_STATES) >= N_TICKS and col.count(contract.DEVIATION) >= N_TICKS,
                   timeout=60, what="the pipeline's output")
        seen = col.count(contract.DIAGNOSTICS)
        h.wait_for(lambda: col.count(contract.DIAGNOSTICS) > seen + 1, what="fresh diagnostics")
        # the monitor's engine runs in its own thread: its result over every tick
        h.wait_for(lambda: _counted(col.last(contract.DIAGNOSTICS), N_TICKS), what="diagnostics over every tick")
    except AssertionError:
        logs = "\n".join(f"--- {n}\n{procs.log(n)[-3000:]}" for n, _p in procs.procs)
        rows = [m.data[0] for m in col.msgs[contract.DEVIATION]]
        span = f" (stamps {min(rows):.6f} to {max(rows):.6f} s)" if rows else ""
        raise AssertionError(f"pipeline incomplete: {col.count('/joint_states')} joint states, "
                             f"{col.count('/delta/deviation')} deviations{span}\n{logs}") from None
    time.sleep(0.2)
    assert col.count(contract.JOINT_STATES) == N_TICKS and col.count(contract.EE_POSITION) == N_TICKS
    assert col.count(contract.DEVIATION) == N_TICKS
    odd = [(i, list(m.data)) for i, m in enumerate(col.msgs[contract.DEVIATION]) if any(v != 0.0 for v in m.data[1:])]
    assert not odd, f"{len(odd)} deviation rows not zero (row, [t, residuals]): {odd[:5]}"
    summary = _summary(col.msgs[contract.DIAGNOSTICS][-1])
    assert summary.level == OK, summary.message
    for proc in (traj, monitor):
        assert proc.poll() is None, "a node died"

    # Ctrl-C ends the recorder cleanly and the bag is complete: first a writer's heartbeat period (Fast DDS:
    # 3 s) for the recorder to get what it may have missed in the bursts (one run's bag held 102 of 1001
    # deviation rows when it was stopped at once)
    time.sleep(4.0)
    assert procs.stop(recorder) == 0, procs.log("recorder")
    from delta_twin.io.bag import BagReader

    topics = BagReader(bag).topics()
    for topic in (contract.JOINT_STATES, contract.EE_POSITION, contract.EE_VELOCITY, contract.EE_ACCELERATION,
                  contract.DEVIATION):
        assert topics[topic][1] == N_TICKS, (topic, topics)
    assert topics[contract.JOINT_REFERENCE][1] == 1
    for name, proc in list(procs.procs):
        if name != "recorder":
            assert procs.stop(proc) == 0, procs.log(name)

    # the player executable replays the bag (as fast as acknowledged) and ends by itself
    player = procs.start("player", "player", domain, "-p", f"bag_path:={bag}", "-p", "rate:=0.0",
                         "-p", "topic_prefix:=/replay", "-p", "wait_for_subscribers:=1",
                         "-p", "settle_s:=0.3", "-p", "exit_when_done:=true")
    assert player.wait(60) == 0, procs.log("player")
    h.wait_for(lambda: col.count("/replay/joint_states") == N_TICKS, what="replayed joint states")
    replayed = [m.header.stamp for m in col.msgs["/replay/joint_states"]]
    original = [m.header.stamp for m in col.msgs[contract.JOINT_STATES]]
    assert replayed == original


def test_executable_started_by_ros2_run_path_publishes(procs, harness_factory):
    h = harness_factory(52)
    col = h.add(Collector([], reference=True, **h.kw()))
    procs.start("trajectory", "trajectory", 52, "-p", "sample_rate_hz:=100.0")
    h.wait_for(lambda: col.count(contract.JOINT_REFERENCE) == 1, timeout=30, what="the command")
    assert len(col.msgs[contract.JOINT_REFERENCE][0].points) == 21


def test_bad_config_file_fails_with_the_file_named(procs, tmp_path):
    missing = tmp_path / "no_such_overlay.yaml"
    proc = procs.start("plant", "plant", 53, "-p", f"config_files:=['{missing}']")
    assert proc.wait(30) == 1
    assert str(missing) in procs.log("plant")
