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
- the ``monitor`` compares twin and measurement on equal stamps (the residual engine, with the
  played command for the phases) and publishes /delta/deviation and /diagnostics.

The offline twin is ``delta-twin compare`` (delta_twin.twin.compare.run_compare) of the same bag
against the nominal model. The tests assert the pairing (counts), that the live residuals are
compare's sample by sample, that /diagnostics names the torque channel the effect affects most as
the worst, with compare's worst window and its phase, and (the agreement test) that every
channel's residual RMS, noise floor and windows in /diagnostics are compare's: the live and the
offline twin give the same answer on the same data.

The in-process tests share one run of the three nodes in this process (own Context, one
SingleThreadedExecutor, ROS_DOMAIN_ID 61); the last test runs them as separate processes through
their installed executables (domain 62), with a collector in this process. DDS stays on loopback
(tests/conftest.py and delta_twin.ros.env).
"""
from __future__ import annotations

import time
from types import SimpleNamespace

import numpy as np
import pytest

from delta_twin.ros.env import confine_dds_to_loopback

confine_dds_to_loopback()

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402

from delta_twin.core.contract import (CHANNELS, CLOCK, DEVIATION, DIAGNOSTICS, EE_ACCELERATION,  # noqa: E402
                                      EE_POSITION, EE_VELOCITY, JOINT_REFERENCE, JOINT_STATES, MEASURED_PREFIX,
                                      UNITS, VECTOR_CHANNELS)
from delta_twin.plant.loop import simulate  # noqa: E402
from delta_twin.ros.monitor_node import MonitorNode  # noqa: E402
from delta_twin.ros.msgconv import stamp_ns  # noqa: E402
from delta_twin.ros.plant_node import PlantNode  # noqa: E402
from delta_twin.ros.player_node import PlayerNode  # noqa: E402
from delta_twin.testing.synthetic import config_with, make_measurement, write_bag  # noqa: E402
from delta_twin.twin import monitor as mn  # noqa: E402
from delta_twin.twin.compare import run_compare  # noqa: E402
from delta_twin.twin.residuals import worst_window  # noqa: E402
from ros_harness import MessageCollector, RosHarness  # noqa: E402


RATE_HZ = 1000.0
VISCOUS_N_M_S = 0.5          # the hidden effect: motor viscous friction
MOTION_S = 0.2               # the reference motion (the command then rests 0.02 s)
TIMEOUT_S = 20.0
OK, ERROR = bytes([mn.OK]), bytes([mn.ERROR])
PREFIX = MEASURED_PREFIX
NS = 1_000_000_000
SUMMARY = "delta_twin/monitor"
TORQUES = ("TA", "TB", "TC")
#: the live and the offline twin agree to this, relative (the brief's bar; both run the same engine)
AGREE_REL = 1e-9


# -- the measurement and the offline comparison -------------------------------------------------
@pytest.fixture(scope="module")
def live_case(tmp_path_factory):
    """The bag, the measurement and what ``delta-twin compare`` says about it."""
    m = make_measurement(config_with(effects={"motor_viscous_friction": {"viscous_N_m_s": VISCOUS_N_M_S}}),
                         joint_rate_hz=RATE_HZ, tracker_rate_hz=RATE_HZ, seed=7)
    bag = write_bag(tmp_path_factory.mktemp("live") / "measured_bag", m)
    # every topic on the same 1 kHz stamps
    for name, (t, _v) in m.ee.items():
        assert np.array_equal(t, m.t_joints), name
    comparison = run_compare(bag, print_fn=lambda *_a: None)       # the built-in (nominal) robot
    assert not comparison.not_compared
    warn = mn.ratio_thresholds([mn.DEFAULT_WARN_RATIO], "warn")
    error = mn.ratio_thresholds([mn.DEFAULT_ERROR_RATIO], "error")
    levels, worst, _overall = mn.assess(comparison.channels, warn, error)
    nominal = simulate(config_with(), m.command)
    t0_ns = int(round(m.t0_abs_s * NS))
    return SimpleNamespace(m=m, bag=bag, comparison=comparison, nominal=nominal, levels=levels, worst=worst,
                           warn=warn, t0_ns=t0_ns, n=len(m.t_joints))


def test_offline_case_is_what_the_live_test_expects(live_case):
    """The premises: the effect shows on the torques only, most on motor A (the fastest motor)."""
    c = live_case
    ch = c.comparison.channels
    assert c.n == int(round((MOTION_S + 0.02) * RATE_HZ)) + 1
    assert c.comparison.measurement.t0_abs_s * NS == pytest.approx(c.t0_ns, abs=1e3)
    assert c.worst == "TA"
    peak_rate = np.max(np.abs(c.m.command.dq), axis=0)
    assert np.argmax(peak_rate) == 0
    for name in CHANNELS:
        assert len(ch[name].t) == c.n, name
        if name not in TORQUES:            # the motion is prescribed: noise only
            assert c.levels[name] == mn.OK and ch[name].ratio < c.warn[name], name
            assert ch[name].windows == [], name
    for name in TORQUES:
        assert c.levels[name] == mn.ERROR and ch[name].ratio > mn.DEFAULT_ERROR_RATIO, name
        assert ch[name].max < 10.0, name
    w = worst_window(ch["TA"].windows)
    assert w is not None and w.phase and 0.0 < w.t_start < w.t_peak < w.t_end < MOTION_S


# -- in-process harness -------------------------------------------------------------------------
class Collector(MessageCollector):
    """Keeps every message of some topics (KEEP_ALL, reliable)."""

    TYPES = {DEVIATION: Float64MultiArray, DIAGNOSTICS: DiagnosticArray, CLOCK: Clock, PREFIX + CLOCK: Clock}

    def __init__(self, topics, **kwargs):
        super().__init__("live_collector", {t: self.TYPES[t] for t in topics}, **kwargs)


def _summary(diag: DiagnosticArray):
    return next(s for s in diag.status if s.name == SUMMARY)


def _per_channel(diag: DiagnosticArray) -> dict:
    return {s.name.rsplit("/", 1)[1]: s for s in diag.status if s.name != SUMMARY}


def _values(status) -> dict:
    return {kv.key: kv.value for kv in status.values}


def _fully_counted(diag, n: int) -> bool:
    """A /diagnostics message made once every channel had all n samples compared."""
    if diag is None:
        return False
    per_channel = _per_channel(diag)
    return len(per_channel) == len(CHANNELS) and all(_values(s)["samples"] == str(n) for s in per_channel.values())


def _column_block(name: str) -> list[int]:
    """Indices into a /delta/deviation message's data of one channel's columns (data[0] is t)."""
    return [1 + mn.COLUMNS.index(col) for col in mn.channel_columns(name)]


def check_live_output(case, rows, diag) -> None:
    """/delta/deviation rows and the last /diagnostics against compare's residuals of the same bag."""
    n = case.n
    data = np.array([r.data for r in rows])
    assert rows[0].layout.dim[0].label == ",".join(mn.COLUMNS) and rows[0].layout.data_offset == 1
    assert data.shape == (n, 1 + len(mn.COLUMNS))
    assert np.all(np.isfinite(data)), "a row went out incomplete (NaN)"
    # the twin's stamps are the recording's: t0 + k / rate, one row per sample
    k = np.round((data[:, 0] - case.t0_ns / NS) * RATE_HZ).astype(int)
    assert sorted(k.tolist()) == list(range(n))
    data = data[np.argsort(k)]
    noise = case.m.noise.std()
    for name in CHANNELS:
        off = case.comparison.channels[name]
        assert np.array_equal(np.round(off.t * RATE_HZ).astype(int), np.arange(n)), name
        live = data[:, _column_block(name)]
        expected = off.residual if name in VECTOR_CHANNELS else off.residual[:, None]
        # the same plant on the same command and the same measured samples: the same residuals,
        # far inside the noise (a millionth of its standard deviation)
        np.testing.assert_allclose(live, expected, rtol=0, atol=1e-6 * noise[name], err_msg=name)

    summary = _summary(diag)
    values = _values(summary)
    assert summary.level == ERROR, summary.message
    assert values["worst_channel"] == case.worst == "TA"
    assert "worst channel TA" in summary.message
    assert values["not_compared"] == "" and values["command_topic"] == PREFIX + JOINT_REFERENCE
    assert values["t0_ns"] == str(case.t0_ns)
    # the worst window: compare's worst window of TA, inside the motion, with its phase
    w_off = worst_window(case.comparison.channels["TA"].windows)
    t0 = case.t0_ns / NS
    start = float(values["worst_window_start_s"]) - t0
    end = float(values["worst_window_end_s"]) - t0
    assert start == pytest.approx(w_off.t_start, abs=1e-6) and end == pytest.approx(w_off.t_end, abs=1e-6)
    assert values["worst_window_phase"] == w_off.phase and w_off.phase
    assert 0.0 < start < w_off.t_peak < end < MOTION_S
    assert (f"worst window {float(values['worst_window_start_s']):.6f} to "
            f"{float(values['worst_window_end_s']):.6f} s ({w_off.phase})") in summary.message
    ta = case.comparison.channels["TA"]
    assert f"max |e| = {ta.max:.4g} {UNITS['TA']}" in summary.message
    assert f"at t = {t0 + ta.t_max:.6f} s" in summary.message
    per_channel = _per_channel(diag)
    for name in CHANNELS:
        v = _values(per_channel[name])
        off = case.comparison.channels[name]
        assert per_channel[name].level == bytes([case.levels[name]]), per_channel[name].message
        assert v["samples"] == str(n) and v["unit"] == UNITS[name]
        assert float(v["max_abs"]) == pytest.approx(off.max, abs=1e-6 * noise[name])
        assert int(v["windows"]) == len(off.windows), name
        for j, w in enumerate(off.windows, start=1):
            assert float(v[f"window_{j}_start_s"]) - t0 == pytest.approx(w.t_start, abs=1e-6)
            assert float(v[f"window_{j}_end_s"]) - t0 == pytest.approx(w.t_end, abs=1e-6)
            assert v[f"window_{j}_phase"] == w.phase
    for name in TORQUES:
        assert per_channel[name].level == ERROR, per_channel[name].message
    for name in CHANNELS:
        if name not in TORQUES:
            assert per_channel[name].level == OK, per_channel[name].message


# -- the loop in one process (one run, two tests) ----------------------------------------------------
@pytest.fixture(scope="module")
def live_run(live_case):
    """Player + plant + monitor in this process; what they did and what was collected."""
    c = live_case
    n = c.n
    h = RosHarness(61)
    try:
        col = h.add(Collector([DEVIATION, DIAGNOSTICS, CLOCK, PREFIX + CLOCK], **h.kw()))
        # match_window_s: the twin comes only after the plant has simulated the whole command, so
        # the measured samples must be kept at least as long as the bag lasts in sim time
        monitor = h.add(MonitorNode(**h.kw(diagnostics_rate_hz=20.0, match_window_s=5.0, diagnose=False,
                                           measured_prefix=PREFIX)))
        plant = h.add(PlantNode(**h.kw(reference_topic=PREFIX + JOINT_REFERENCE,
                                       wait_for_subscribers=1, settle_s=0.3)))
        t_start = time.monotonic()
        player = h.add(PlayerNode(**h.kw(bag_path=str(c.bag), topic_prefix=PREFIX, rate=1.0,
                                         clock_topic=PREFIX + CLOCK, wait_for_subscribers=1,
                                         settle_s=0.3)))

        def state():
            return (f"; played {player.played}, plant received {plant.received} runs {plant.runs_published} "
                    f"({plant.last_error!r}), monitor got {monitor.received}, rows {monitor.deviations_published}")

        h.wait_for(lambda: player.done, what="the player", on_fail=state)
        h.wait_for(lambda: col.count(DEVIATION) == n, what="all deviation rows", on_fail=state)
        h.wait_for(lambda: _fully_counted(col.last(DIAGNOSTICS), n), what="diagnostics of every sample",
                   on_fail=state)
        wall = time.monotonic() - t_start
        time.sleep(0.1)
        yield SimpleNamespace(col=col, monitor=monitor, plant=plant, player=player, wall=wall,
                              diag=col.last(DIAGNOSTICS))
    finally:
        h.close()


def test_live_twin_in_process(live_case, live_run):
    c, r = live_case, live_run
    n = c.n
    col, monitor, plant, player = r.col, r.monitor, r.plant, r.player
    assert player.played == {JOINT_STATES: n, EE_POSITION: n, EE_VELOCITY: n, EE_ACCELERATION: n,
                             JOINT_REFERENCE: 1}
    # counts: every measured and twin sample arrived, every channel paired on every stamp
    assert plant.received == 1 and plant.runs_published == 1 and plant.rejected == 0
    assert monitor.received == {"model": 4 * n, "measured": 4 * n}
    assert monitor.rejected == {}
    assert monitor.deviations_published == n and col.count(DEVIATION) == n
    assert all(monitor.core.paired(name) == n for name in CHANNELS)
    # the node's plant: the nominal model on the command as it came through the bag (its times
    # via integer nanoseconds, so the same to rounding)
    np.testing.assert_allclose(plant.last_result.tau, c.nominal.tau, rtol=1e-8, atol=1e-8)

    # one clock each: the plant's on /clock, the player's (the recording's) on /measured/clock
    assert col.count_publishers(CLOCK) == 1 and col.count_publishers(PREFIX + CLOCK) == 1
    expected_ns = [c.t0_ns + int(round(k * NS / RATE_HZ)) for k in range(n)]
    assert [stamp_ns(m.clock) for m in col.msgs[CLOCK]] == expected_ns
    assert [stamp_ns(m.clock) for m in col.msgs[PREFIX + CLOCK]] == expected_ns

    check_live_output(c, col.msgs[DEVIATION], r.diag)
    print(f"in-process live loop: {r.wall:.2f} s from the player's start to the last diagnostics; "
          f"{_summary(r.diag).message}")


def test_live_monitor_agrees_with_compare(live_case, live_run):
    """One measurement, two twins: the live monitor's /diagnostics and ``delta-twin compare`` of the
    same bag give every channel the same residual RMS (to 1e-9 relative), noise floor and windows."""
    per_channel = _per_channel(live_run.diag)
    comparison = live_case.comparison
    assert set(comparison.channels) == set(CHANNELS)                  # every channel, on both sides
    t0 = live_case.t0_ns / NS
    for name in CHANNELS:
        live, off = _values(per_channel[name]), comparison.channels[name]
        assert int(live["samples"]) == len(off.t) == live_case.n, name
        assert float(live["rms"]) == pytest.approx(off.rms, rel=AGREE_REL, abs=0), name
        assert float(live["noise_floor"]) == pytest.approx(off.noise_floor, rel=AGREE_REL, abs=0), name
        assert float(live["ratio"]) == pytest.approx(off.ratio, rel=AGREE_REL, abs=0), name
        for ax, st in off.axis_stats().items():
            assert float(live[f"rms_{ax}"]) == pytest.approx(st["rms"], rel=AGREE_REL, abs=0), (name, ax)
            assert float(live[f"noise_floor_{ax}"]) == pytest.approx(st["noise_floor"], rel=AGREE_REL, abs=0)
        live_windows = [(float(live[f"window_{j}_start_s"]) - t0, float(live[f"window_{j}_end_s"]) - t0,
                         live[f"window_{j}_phase"]) for j in range(1, int(live["windows"]) + 1)]
        assert len(live_windows) == len(off.windows), name
        for (a, b, phase), w in zip(live_windows, off.windows):
            assert (a, b, phase) == (pytest.approx(w.t_start, abs=1e-6), pytest.approx(w.t_end, abs=1e-6), w.phase)
    rel = max(abs(float(_values(per_channel[n])["rms"]) / comparison.channels[n].rms - 1.0) for n in CHANNELS)
    print(f"live monitor vs compare: largest relative RMS difference {rel:.2g} over {len(CHANNELS)} channels")
    # and the engine inside the node holds compare's very numbers (its time from the same t = 0)
    res = live_run.monitor.core.residuals()
    for name in CHANNELS:
        off = comparison.channels[name]
        assert res[name].t.tolist() == off.t.tolist(), name
        assert res[name].rms == pytest.approx(off.rms, rel=AGREE_REL, abs=0), name
        assert [(w.t_start, w.t_end, w.phase) for w in res[name].windows] == [
            (pytest.approx(w.t_start, rel=AGREE_REL), pytest.approx(w.t_end, rel=AGREE_REL), w.phase)
            for w in off.windows], name


# -- the loop as separate processes ------------------------------------------------------------------
def test_live_twin_as_processes(live_case, harness_factory, processes):
    c = live_case
    n = c.n
    domain = 62
    h = harness_factory(domain)
    col = h.add(Collector([DEVIATION, DIAGNOSTICS], **h.kw()))
    t_start = time.monotonic()
    monitor = processes.start("monitor", "monitor", domain, "-p", "diagnostics_rate_hz:=20.0", "-p", "diagnose:=false",
                              "-p", "match_window_s:=5.0", "-p", f"measured_prefix:={PREFIX}")
    plant = processes.start("plant", "plant", domain, "-p", f"reference_topic:={PREFIX}{JOINT_REFERENCE}",
                            "-p", "wait_for_subscribers:=1", "-p", "settle_s:=0.3")
    # the monitor's output reaches this collector (diagnostics arrive) before anything is played
    h.wait_for(lambda: col.count(DIAGNOSTICS) >= 2, what="the monitor's first diagnostics",
               on_fail=processes.logs)
    player = processes.start("player", "player", domain, "-p", f"bag_path:={c.bag}", "-p", "rate:=1.0",
                             "-p", f"topic_prefix:={PREFIX}", "-p", f"clock_topic:={PREFIX}{CLOCK}",
                             # the latched command must reach the plant and the monitor before the player
                             # exits with it: wait for both on it (matching /joint_states is no proof)
                             "-p", f"wait_topic:={JOINT_REFERENCE}", "-p", "wait_for_subscribers:=2",
                             "-p", "settle_s:=0.3", "-p", "exit_when_done:=true")
    h.wait_for(lambda: col.count(DEVIATION) >= n and _fully_counted(col.last(DIAGNOSTICS), n),
               what="all deviation rows and their diagnostics",
               on_fail=lambda: f" ({col.count(DEVIATION)} rows)\n{processes.logs()}")
    wall = time.monotonic() - t_start
    assert player.wait(10) == 0, processes.log("player")
    time.sleep(0.1)
    assert col.count(DEVIATION) == n
    values = _values(_summary(col.last(DIAGNOSTICS)))
    assert values["deviation_rows"] == str(n) and values["rejected_messages"] == "0"
    assert values["model_messages"] == values["measured_messages"] == str(4 * n)
    check_live_output(c, col.msgs[DEVIATION], col.last(DIAGNOSTICS))
    assert "played 885 messages" in processes.log("player")
    for name, proc in (("plant", plant), ("monitor", monitor)):
        assert proc.poll() is None, f"{name} died:\n{processes.log(name)}"
        assert processes.stop(proc) == 0, processes.log(name)
    print(f"live loop as processes: {wall:.2f} s from starting the nodes to the last diagnostics")
