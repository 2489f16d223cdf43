"""The live twin loop (issue 4, item 6), launchless: player + plant + monitor through ROS.

A measurement is made with delta_twin.testing.synthetic: the nominal robot plus a hidden effect the
model under test lacks (motor viscous friction, b = 0.5 N m s/rad: the driving torques rise by
b dq/dt, the motion is unchanged), sampled at 1 kHz on every topic with the synthetic noise
(torque 0.2 N m RMS, tracker 10 um, encoder quantisation), written as a bag. Then:

- the ``player`` plays the bag under ``/measured`` (its clock on /measured/clock, so that the
  plant is the one source of /clock),
- the ``plant`` (the nominal model) takes its command from the played reference,
  /measured/delta/joint_reference, and publishes the twin's streams stamped in the recording's
  time base (the reference's header.stamp + time_from_start),
- the ``monitor`` compares twin and measurement on equal stamps and publishes /delta/deviation
  and /diagnostics.

The test asserts the pairing (counts), that the live deviations are the offline ones
(delta_twin.twin.deviations.compute_deviations of the same measurement against
delta_twin.plant.simulate of the nominal model), and that /diagnostics names the torque channel
the effect affects most as the worst, at WARN, with a window inside the motion.

The first test runs the three nodes in this process (own Context, one SingleThreadedExecutor,
ROS_DOMAIN_ID 61); the second runs them as separate processes through their installed
executables (domain 62), with a collector in this process. DDS stays on loopback
(tests/conftest.py and delta_twin.ros.env).
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from delta_twin.ros.env import confine_dds_to_loopback, node_env

confine_dds_to_loopback()

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402

from delta_twin.twin import deviations as dv
from delta_twin.ros.monitor_node import DEFAULT_ERROR, DEFAULT_WARN, MonitorNode  # noqa: E402
from delta_twin.ros.msgconv import stamp_ns  # noqa: E402
from delta_twin.ros.plant_node import PlantNode  # noqa: E402
from delta_twin.ros.player_node import PlayerNode  # noqa: E402
from delta_twin.plant.loop import simulate  # noqa: E402
from delta_twin.core.contract import PAPER_CHANNELS as CHANNELS  # noqa: E402
from delta_twin.testing.synthetic import config_with, make_measurement, write_bag  # noqa: E402
from ros_harness import MessageCollector, stop_process  # noqa: E402


RATE_HZ = 1000.0
VISCOUS_N_M_S = 0.5          # the hidden effect: motor viscous friction
MOTION_S = 0.2               # the reference motion (the command then rests 0.02 s)
GAP_S = 0.01                 # the monitor's window_gap_s (its default)
TIMEOUT_S = 20.0
WARN = b"\x01"
PREFIX = "/measured"
NS = 1_000_000_000


# -- the measurement and the offline comparison -------------------------------------------------
@pytest.fixture(scope="module")
def live_case(tmp_path_factory):
    """The bag, the measurement and what the offline comparison says about it."""
    m = make_measurement(config_with(effects={"motor_viscous_friction": {"viscous_N_m_s": VISCOUS_N_M_S}}),
                         joint_rate_hz=RATE_HZ, tracker_rate_hz=RATE_HZ, seed=7)
    bag = write_bag(tmp_path_factory.mktemp("live") / "measured_bag", m)
    # every topic on the same 1 kHz stamps: one PlantResult-like view of the measurement
    for name, (t, _v) in m.ee.items():
        assert np.array_equal(t, m.t_joints), name
    measured = SimpleNamespace(t=m.t_joints, tau=m.tau, p=m.ee["r_P"][1], v=m.ee["v_P"][1],
                               a=m.ee["a_P"][1])
    nominal = simulate(config_with(), m.command)
    offline = dv.compute_deviations(nominal, measured)
    assert not offline.missing
    warn = dv.thresholds(DEFAULT_WARN, "warn")
    _levels, worst, _overall = dv.assess(offline.stats, warn, dv.thresholds(DEFAULT_ERROR, "error"))
    windows = {c: dv.stand_out_window(c, *offline.series[c], warn[c], GAP_S) for c in CHANNELS}
    t0_ns = int(round(m.t0_abs_s * NS))
    return SimpleNamespace(m=m, bag=bag, nominal=nominal, offline=offline, worst=worst,
                           windows=windows, warn=warn, t0_ns=t0_ns, n=len(m.t_joints))


def test_offline_case_is_what_the_live_test_expects(live_case):
    """The premises: the effect shows on the torques only, most on motor A (the fastest motor)."""
    c = live_case
    assert c.n == int(round((MOTION_S + 0.02) * RATE_HZ)) + 1
    assert c.worst == "TA"
    peak_rate = np.max(np.abs(c.m.command.dq), axis=0)
    assert np.argmax(peak_rate) == 0
    for name in ("r_P", "v_P", "a_P"):                # the motion is prescribed: noise only
        assert c.offline.stats[name].max_abs < c.warn[name] / 2, name
    for name in ("TA", "TB", "TC"):
        assert c.warn[name] <= c.offline.stats[name].max_abs < 10.0, name
    w = c.windows["TA"]
    assert w.basis == dv.WARN_THRESHOLD and 0.0 < w.t_start_s < w.peak_t_s < w.t_end_s < MOTION_S


# -- in-process harness -------------------------------------------------------------------------
class Collector(MessageCollector):
    """Keeps every message of some topics (KEEP_ALL, reliable)."""

    TYPES = {"/delta/deviation": Float64MultiArray, "/diagnostics": DiagnosticArray,
             "/clock": Clock, PREFIX + "/clock": Clock}

    def __init__(self, topics, **kwargs):
        super().__init__("live_collector", {t: self.TYPES[t] for t in topics}, **kwargs)


def _summary(diag: DiagnosticArray):
    return next(s for s in diag.status if s.name == "delta_twin/monitor")


def _values(status) -> dict:
    return {kv.key: kv.value for kv in status.values}


def _fully_counted(diag, n: int) -> bool:
    """A /diagnostics message made once every channel had all n samples compared."""
    if diag is None:
        return False
    per_channel = [s for s in diag.status if s.name != "delta_twin/monitor"]
    return len(per_channel) == len(CHANNELS) and all(_values(s)["samples"] == str(n) for s in per_channel)


def check_live_output(case, rows, diag) -> None:
    """/delta/deviation rows and the last /diagnostics against the offline comparison."""
    n = case.n
    data = np.array([r.data for r in rows])
    assert data.shape == (n, 1 + len(CHANNELS))
    assert np.all(np.isfinite(data)), "a row went out incomplete (NaN)"
    # the twin's stamps are the recording's: t0 + k / rate, one row per sample
    k = np.round((data[:, 0] - case.t0_ns / NS) * RATE_HZ).astype(int)
    assert sorted(k.tolist()) == list(range(n))
    order = np.argsort(k)
    data = data[order]
    noise = case.m.noise.std()
    for j, name in enumerate(CHANNELS, start=1):
        t_off, e_off = case.offline.series[name]
        assert np.array_equal(np.round(t_off * RATE_HZ).astype(int), np.arange(n)), name
        # the same plant on the same command and the same measured samples: the same
        # deviations, far inside the noise (a thousandth of its standard deviation)
        np.testing.assert_allclose(data[:, j], e_off, rtol=0, atol=1e-3 * noise[name], err_msg=name)

    summary = _summary(diag)
    values = _values(summary)
    assert summary.level == WARN, summary.message
    assert values["worst_channel"] == case.worst == "TA"
    assert "worst channel TA" in summary.message
    assert values["not_compared"] == ""
    # the window: where |e_TA| stays above its warn threshold, inside the motion, around the peak
    w_off = case.windows["TA"]
    t0 = case.t0_ns / NS
    start = float(values["worst_window_start_s"]) - t0
    end = float(values["worst_window_end_s"]) - t0
    assert values["worst_window_basis"] == "warn" and float(values["worst_window_level"]) == case.warn["TA"]
    assert start == pytest.approx(w_off.t_start_s, abs=1e-6) and end == pytest.approx(w_off.t_end_s, abs=1e-6)
    assert 0.0 < start < w_off.peak_t_s < end < MOTION_S
    stats = case.offline.stats["TA"]
    assert f"max |e| = {stats.max_abs:.4g} N m" in summary.message
    assert (f"|e| >= warn threshold 2 N m from t = {float(values['worst_window_start_s']):.6f} to "
            f"{float(values['worst_window_end_s']):.6f} s") in summary.message
    per_channel = {s.name.rsplit("/", 1)[1]: s for s in diag.status if s.name != "delta_twin/monitor"}
    for name in ("TA", "TB", "TC"):
        assert per_channel[name].level == WARN, per_channel[name].message
        v = _values(per_channel[name])
        assert float(v["max_abs"]) == pytest.approx(case.offline.stats[name].max_abs, abs=1e-3 * noise[name])
        assert float(v["window_start_s"]) - t0 == pytest.approx(case.windows[name].t_start_s, abs=1e-6)
    for name in ("r_P", "v_P", "a_P"):
        assert per_channel[name].level == b"\x00", per_channel[name].message


# -- the loop in one process ---------------------------------------------------------------------
def test_live_twin_in_process(live_case, harness_factory):
    c = live_case
    n = c.n
    h = harness_factory(61)
    col = h.add(Collector(["/delta/deviation", "/diagnostics", "/clock", PREFIX + "/clock"], **h.kw()))
    # match_window_s: the twin comes only after the plant has simulated the whole command, so
    # the measured samples must be kept at least as long as the bag lasts in sim time
    monitor = h.add(MonitorNode(**h.kw(diagnostics_rate_hz=20.0, match_window_s=5.0,
                                       measured_prefix=PREFIX)))
    plant = h.add(PlantNode(**h.kw(reference_topic=PREFIX + "/delta/joint_reference",
                                   wait_for_subscribers=1, settle_s=0.3)))
    t_start = time.monotonic()
    player = h.add(PlayerNode(**h.kw(bag_path=str(c.bag), topic_prefix=PREFIX, rate=1.0,
                                     clock_topic=PREFIX + "/clock", wait_for_subscribers=1,
                                     settle_s=0.3)))

    def state():
        return (f"; played {player.played}, plant received {plant.received} runs {plant.runs_published} "
                f"({plant.last_error!r}), monitor got {monitor.received}, rows {monitor.deviations_published}")

    h.wait_for(lambda: player.done, what="the player", on_fail=state)
    assert player.played == {"/joint_states": n, "/delta/ee_position": n, "/delta/ee_velocity": n,
                             "/delta/ee_acceleration": n, "/delta/joint_reference": 1}
    h.wait_for(lambda: col.count("/delta/deviation") == n, what="all deviation rows", on_fail=state)
    h.wait_for(lambda: _fully_counted(col.last("/diagnostics"), n), what="diagnostics of every sample",
               on_fail=state)
    wall = time.monotonic() - t_start
    time.sleep(0.1)

    # counts: every measured and twin sample arrived, every channel paired on every stamp
    assert plant.received == 1 and plant.runs_published == 1 and plant.rejected == 0
    assert monitor.received == {"model": 4 * n, "measured": 4 * n}
    assert monitor.rejected == {}
    assert monitor.deviations_published == n and col.count("/delta/deviation") == n
    assert all(s.n == n for s in monitor.core.stats().values())
    # the node's plant: the nominal model on the command as it came through the bag (its times
    # via integer nanoseconds, so the same to rounding)
    np.testing.assert_allclose(plant.last_result.tau, c.nominal.tau, rtol=1e-8, atol=1e-8)

    # one clock each: the plant's on /clock, the player's (the recording's) on /measured/clock
    assert col.count_publishers("/clock") == 1 and col.count_publishers(PREFIX + "/clock") == 1
    expected_ns = [c.t0_ns + int(round(k * NS / RATE_HZ)) for k in range(n)]
    assert [stamp_ns(m.clock) for m in col.msgs["/clock"]] == expected_ns
    assert [stamp_ns(m.clock) for m in col.msgs[PREFIX + "/clock"]] == expected_ns

    check_live_output(c, col.msgs["/delta/deviation"], col.last("/diagnostics"))
    print(f"in-process live loop: {wall:.2f} s from the player's start to the last diagnostics; "
          f"{_summary(col.last('/diagnostics')).message}")


# -- the loop as separate processes ------------------------------------------------------------------
def _executable(exe: str) -> str:
    """Where `ros2 run delta_twin <exe>` finds it (<prefix>/lib/delta_twin), else <prefix>/bin."""
    path = Path(sys.prefix) / "lib" / "delta_twin" / exe
    if path.is_file() and os.access(path, os.X_OK):
        return str(path)
    found = shutil.which(exe, path=os.path.join(sys.prefix, "bin"))
    if found is None:
        pytest.fail(f"executable '{exe}' is not installed; run `pip install --no-deps .` first")
    return found


@pytest.fixture
def processes(tmp_path):
    """Start node executables; every one is ended at the end (SIGINT, SIGTERM, SIGKILL), and waited for."""
    started: list[tuple[str, subprocess.Popen]] = []

    def log(name):
        return (tmp_path / f"{name}.log").read_text(errors="replace")

    def start(name, exe, domain_id, *ros_args):
        with open(tmp_path / f"{name}.log", "wb") as out:
            proc = subprocess.Popen([_executable(exe), "--ros-args", "-r", f"__node:={name}", *ros_args],
                                    env=node_env(domain_id), stdout=out, stderr=subprocess.STDOUT,
                                    stdin=subprocess.DEVNULL)
        started.append((name, proc))
        return proc

    stop = stop_process

    def logs():
        return "\n".join(f"--- {name}\n{log(name)[-2000:]}" for name, _p in started)

    yield SimpleNamespace(start=start, stop=stop, log=log, logs=logs, started=started)
    for _name, proc in reversed(started):
        stop(proc)


def test_live_twin_as_processes(live_case, harness_factory, processes):
    c = live_case
    n = c.n
    domain = 62
    h = harness_factory(domain)
    col = h.add(Collector(["/delta/deviation", "/diagnostics"], **h.kw()))
    t_start = time.monotonic()
    monitor = processes.start("monitor", "monitor", domain, "-p", "diagnostics_rate_hz:=20.0",
                              "-p", "match_window_s:=5.0", "-p", f"measured_prefix:={PREFIX}")
    plant = processes.start("plant", "plant", domain, "-p", f"reference_topic:={PREFIX}/delta/joint_reference",
                            "-p", "wait_for_subscribers:=1", "-p", "settle_s:=0.3")
    # the monitor's output reaches this collector (diagnostics arrive) before anything is played
    h.wait_for(lambda: col.count("/diagnostics") >= 2, what="the monitor's first diagnostics",
               on_fail=processes.logs)
    player = processes.start("player", "player", domain, "-p", f"bag_path:={c.bag}", "-p", "rate:=1.0",
                             "-p", f"topic_prefix:={PREFIX}", "-p", f"clock_topic:={PREFIX}/clock",
                             "-p", "wait_for_subscribers:=1", "-p", "settle_s:=0.3",
                             "-p", "exit_when_done:=true")
    h.wait_for(lambda: col.count("/delta/deviation") >= n and _fully_counted(col.last("/diagnostics"), n),
               what="all deviation rows and their diagnostics",
               on_fail=lambda: f" ({col.count('/delta/deviation')} rows)\n{processes.logs()}")
    wall = time.monotonic() - t_start
    assert player.wait(10) == 0, processes.log("player")
    time.sleep(0.1)
    assert col.count("/delta/deviation") == n
    values = _values(_summary(col.last("/diagnostics")))
    assert values["deviation_rows"] == str(n) and values["rejected_messages"] == "0"
    assert values["model_messages"] == values["measured_messages"] == str(4 * n)
    check_live_output(c, col.msgs["/delta/deviation"], col.last("/diagnostics"))
    assert "played 885 messages" in processes.log("player")
    for name, proc in (("plant", plant), ("monitor", monitor)):
        assert proc.poll() is None, f"{name} died:\n{processes.log(name)}"
        assert processes.stop(proc) == 0, processes.log(name)
    print(f"live loop as processes: {wall:.2f} s from starting the nodes to the last diagnostics")
