"""The ROS-free deviation core (delta_twin.twin.deviations) and the DDS environment (delta_twin.ros.env)."""
from __future__ import annotations

import math
import os
import sys
from types import SimpleNamespace

import numpy as np
import pytest

from delta_twin.twin import deviations as dv
from delta_twin.core.contract import PAPER_CHANNELS as CHANNELS
from delta_twin.ros.env import (BOOTSTRAP_FLAG, DISCOVERY_RANGE, LAN_OPT_IN, PROFILES_FILE,
                                confine_dds_to_loopback, node_env, profile_path)


def _result(t, p=None, v=None, a=None, tau=None):
    return SimpleNamespace(t=np.asarray(t, float), p=p, v=v, a=a, tau=tau)


def test_match_stamps_pairs_within_tolerance_one_to_one():
    ta = [0.0, 0.001, 0.002, 0.003]
    tb = [0.0030000004, 0.0, 0.0015, 0.0010000002]
    ia, jb = dv.match_stamps(ta, tb, 1e-6)
    assert ia.tolist() == [0, 1, 3] and jb.tolist() == [1, 3, 0]
    # two model stamps close to one measured stamp: the nearer one wins
    ia, jb = dv.match_stamps([1.0, 1.0 + 4e-7], [1.0 + 3e-7], 1e-6)
    assert ia.tolist() == [1] and jb.tolist() == [0]
    assert dv.match_stamps([], [1.0])[0].size == 0


def test_compute_deviations_channels_stats_and_missing():
    t = np.arange(5) * 0.01
    p_model = np.tile([0.0, 0.0, -1.0], (5, 1))
    p_meas = p_model.copy()
    p_meas[3, 2] = -1.002                            # |r_P| larger by 2 mm at t = 0.03
    tau_model = np.zeros((5, 3))
    tau_meas = np.zeros((5, 3))
    tau_meas[:, 1] = [0.0, 1.0, -3.0, 1.0, 0.0]       # TB
    tau_meas[4, 0] = np.nan                           # TA not measured at the last sample
    model = _result(t, p=p_model, tau=tau_model)
    meas = _result(t + 2e-7, p=p_meas, tau=tau_meas)  # same samples, stamps within tolerance
    out = dv.compute_deviations(model, meas)
    assert set(out.missing) == {"v_P", "a_P"}
    r = out.stats["r_P"]
    assert r.n == 5 and r.max_abs == pytest.approx(0.002) and r.t_max_s == pytest.approx(0.03)
    tb = out.stats["TB"]
    assert tb.max_abs == 3.0 and tb.t_max_s == pytest.approx(0.02)
    assert tb.rms == pytest.approx(math.sqrt(11 / 5)) and tb.mean == pytest.approx(-0.2)
    assert out.stats["TA"].n == 4 and out.stats["TA"].max_abs == 0.0
    np.testing.assert_allclose(out.series["TB"][1], [0, 1, -3, 1, 0])
    # e = measured - model (sign)
    assert out.series["r_P"][1][3] == pytest.approx(0.002)


def test_assess_levels_and_worst_channel():
    stats = {name: dv.ChannelStats(name, dv.UNITS[name]) for name in CHANNELS}
    warn = dict(zip(CHANNELS, [1e-3, 1e-2, 1.0, 2.0, 2.0, 2.0]))
    error = dict(zip(CHANNELS, [5e-3, 5e-2, 5.0, 10.0, 10.0, 10.0]))
    levels, worst, overall = dv.assess(stats, warn, error)
    assert worst is None and overall == dv.STALE
    stats["r_P"] = dv.channel_stats("r_P", [0.0, 0.1], [0.0, 2e-3])     # 2 x warn -> WARN
    stats["TC"] = dv.channel_stats("TC", [0.0, 0.1], [-3.0, 1.0])       # 1.5 x warn -> WARN
    levels, worst, overall = dv.assess(stats, warn, error)
    assert levels["r_P"] == dv.WARN and levels["TC"] == dv.WARN and levels["TA"] == dv.STALE
    assert worst == "r_P" and overall == dv.WARN
    stats["TA"] = dv.channel_stats("TA", [0.05], [12.0])
    levels, worst, overall = dv.assess(stats, warn, error)
    assert worst == "TA" and overall == dv.ERROR
    with pytest.raises(ValueError, match="6 values"):
        dv.thresholds([1.0, 2.0], "warn_thresholds")


def test_streaming_monitor_rows_pairing_and_flush():
    mon = dv.DeviationMonitor(tolerance_s=1e-6, window_s=0.01)
    all_channels = {"r_P": 1.0, "v_P": 2.0, "a_P": 3.0, "TA": 4.0, "TB": 5.0, "TC": 6.0}
    assert mon.add("model", 0.0, all_channels) == []
    rows = mon.add("measured", 0.0, {k: v + 0.5 for k, v in all_channels.items()})
    assert len(rows) == 1 and rows[0].t == 0.0 and rows[0].values == [0.5] * 6
    # channels arriving from different topics, in any order, complete one row
    mon.add("measured", 0.001, {"TA": 4.0, "TB": 5.0, "TC": 6.0})
    mon.add("model", 0.001, {"r_P": 1.0})
    assert mon.add("model", 0.001, {"TA": 4.0, "TB": 5.0, "TC": 7.0}) == []
    mon.add("measured", 0.001, {"r_P": 1.0, "v_P": 1.0})
    rows = mon.add("model", 0.001, {"v_P": 1.0, "a_P": 1.0})
    assert rows == []  # a_P not measured yet
    rows = mon.add("measured", 0.0010000003, {"a_P": 1.5})
    assert len(rows) == 1 and rows[0].values == [0.0, 0.0, 0.5, 0.0, 0.0, -1.0]
    # a channel never measured: the row goes out with NaN once it is window_s behind
    mon.add("model", 0.002, {"TA": 1.0})
    mon.add("measured", 0.002, {"TA": 1.0})
    mon.add("model", 0.02, {"TA": 1.0})
    mon.add("measured", 0.02, {"TA": 1.0})
    flushed = mon.flush()
    assert [r.t for r in flushed] == [0.002] and math.isnan(flushed[0].values[0])
    assert [r.t for r in mon.flush(everything=True)] == [0.02]
    stats = mon.stats()
    assert stats["TC"].max_abs == 1.0 and stats["TC"].t_max_s == 0.001 and stats["TA"].n == 4
    assert mon.rows_out == 4


def test_confine_dds_sets_both_variables_unless_opted_out():
    env = {}
    changes = confine_dds_to_loopback(env)
    assert env[DISCOVERY_RANGE] == "LOCALHOST" and env[PROFILES_FILE] == str(profile_path())
    assert profile_path().name == "fastdds_localhost.xml" and profile_path().is_file()
    assert set(changes) == {DISCOVERY_RANGE, PROFILES_FILE}
    assert confine_dds_to_loopback(env) == {}  # idempotent
    env = {DISCOVERY_RANGE: "OFF", PROFILES_FILE: "/elsewhere/lan.xml"}
    confine_dds_to_loopback(env)
    assert env[DISCOVERY_RANGE] == "OFF" and env[PROFILES_FILE] == str(profile_path())
    env = {DISCOVERY_RANGE: "SUBNET"}
    confine_dds_to_loopback(env)
    assert env[DISCOVERY_RANGE] == "LOCALHOST"
    env = {LAN_OPT_IN: "1", DISCOVERY_RANGE: "SUBNET"}
    assert confine_dds_to_loopback(env) == {} and env == {LAN_OPT_IN: "1", DISCOVERY_RANGE: "SUBNET"}


def test_node_env_for_children():
    lib = os.path.join(sys.prefix, "lib")
    base = {"PATH": "/usr/bin", BOOTSTRAP_FLAG: "1", "LD_LIBRARY_PATH": f"/x:{lib}"}
    env = node_env(47, base)
    assert env["ROS_DOMAIN_ID"] == "47" and env[DISCOVERY_RANGE] == "LOCALHOST"
    assert env[PROFILES_FILE] == str(profile_path())
    assert env["PATH"].split(os.pathsep)[0] == os.path.join(sys.prefix, "bin")
    assert sys.prefix in env["AMENT_PREFIX_PATH"].split(os.pathsep)
    assert env[BOOTSTRAP_FLAG] == "1" and env["LD_LIBRARY_PATH"] == f"/x:{lib}"
    # the mark without the library path would break `import rclpy` in the child: dropped
    env = node_env(47, {BOOTSTRAP_FLAG: "1"})
    assert BOOTSTRAP_FLAG not in env
    assert base[BOOTSTRAP_FLAG] == "1" and "ROS_DOMAIN_ID" not in base  # base untouched


def test_stand_out_window_at_the_warn_threshold_or_half_the_max():
    t = np.arange(12) * 0.01
    e = np.array([0.0, 1.0, 3.0, 1.5, 3.0, -5.0, 3.0, 0.5, 0.2, 4.0, 0.0, 0.0])
    # max |e| 5 reaches warn 2: the run around the peak at or above 2 (a dip ends it)
    w = dv.stand_out_window("TA", t, e, 2.0)
    assert (w.t_start_s, w.t_end_s) == (pytest.approx(0.04), pytest.approx(0.06))
    assert w.basis == dv.WARN_THRESHOLD == "warn" and w.level == 2.0 and w.samples == 3
    assert w.peak_abs == 5.0 and w.peak_t_s == pytest.approx(0.05)
    # a one-sample dip between samples 0.02 s apart is bridged with gap_s 0.025, the
    # 0.04 s gap before t = 0.09 is not
    w = dv.stand_out_window("TA", t, e, 2.0, gap_s=0.025)
    assert (w.t_start_s, w.t_end_s, w.samples) == (pytest.approx(0.02), pytest.approx(0.06), 4)
    assert dv.stand_out_window("TA", t, e, 2.0, gap_s=0.05).t_end_s == pytest.approx(0.09)
    # below the warn threshold: half the max, 2.5
    w = dv.stand_out_window("TA", t, e, 20.0)
    assert w.basis == dv.HALF_MAX and w.level == 2.5 and (w.t_start_s, w.t_end_s) == (
        pytest.approx(0.04), pytest.approx(0.06))
    assert dv.window_level(5.0, 2.0) == (2.0, "warn") and dv.window_level(1.0, 2.0) == (0.5, "half_max")
    # order of the samples does not matter; NaN is no sample: without the dip sample at 0.03
    # (not compared) nothing below the level lies between 0.02 and 0.04
    perm = np.random.default_rng(0).permutation(t.size)
    e_nan = e.copy()
    e_nan[3] = np.nan
    assert dv.stand_out_window("TA", t[perm], e[perm], 2.0) == dv.stand_out_window("TA", t, e, 2.0)
    assert dv.stand_out_window("TA", t, e_nan, 2.0).t_start_s == pytest.approx(0.02)
    # nothing stands out
    assert dv.stand_out_window("TA", t, np.zeros(t.size), 2.0) is None
    assert dv.stand_out_window("TA", [], [], 2.0) is None
    assert dv.stand_out_window("TA", [0.0], [np.nan], 2.0) is None
    with pytest.raises(ValueError, match="differ in length"):
        dv.stand_out_window("TA", t, e[:-1], 2.0)
    with pytest.raises(KeyError):
        dv.stand_out_window("TX", t, e, 2.0)


def test_stand_out_window_of_a_smooth_hump_with_noise():
    """A hump b*dq-like under noise: the window is where the hump is above the threshold."""
    t = np.arange(201) * 1e-3
    hump = 6.0 * np.sin(np.pi * t / 0.2) ** 2          # 6 at t = 0.1; >= 2 for |t - 0.1| <= 0.0608
    e = hump + np.random.default_rng(1).normal(0.0, 0.2, t.size)
    w = dv.stand_out_window("TB", t, e, 2.0, gap_s=0.01)
    edge = 0.2 / np.pi * np.arcsin(np.sqrt(2.0 / 6.0))
    assert w.t_start_s == pytest.approx(edge, abs=0.006) and w.t_end_s == pytest.approx(0.2 - edge, abs=0.006)


def test_series_history_keeps_the_last_pairs_and_the_monitor_gives_windows():
    h = dv.SeriesHistory(["TA"], limit=8)
    for k in range(30):
        h.add("TA", k * 0.1, float(k))
        t, e = h.series("TA")
        assert t.size == min(k + 1, 8) and e[-1] == float(k) and t[-1] == pytest.approx(k * 0.1)
    assert h.series("TA")[1].tolist() == [float(k) for k in range(22, 30)]
    with pytest.raises(ValueError):
        dv.SeriesHistory(["TA"], limit=0)

    assert dv.DeviationMonitor().window("TA", 2.0) is None          # no history kept by default
    mon = dv.DeviationMonitor(tolerance_s=1e-6, window_s=1.0, history=100)
    e = [0.0, 1.0, 3.0, 4.0, 2.5, 0.5]
    for k, x in enumerate(e):
        mon.add("model", k * 0.01, {"TA": 10.0, "TB": 0.0})
    for k, x in enumerate(e):
        mon.add("measured", k * 0.01, {"TA": 10.0 + x, "TB": 0.1 * x})
    w = mon.window("TA", 2.0)
    assert (w.t_start_s, w.t_end_s, w.basis) == (pytest.approx(0.02), pytest.approx(0.04), "warn")
    np.testing.assert_allclose(mon.history.series("TA")[1], e)
    wb = mon.window("TB", 2.0)                                      # 0.4 max: half of it, 0.2
    assert wb.basis == "half_max" and (wb.t_start_s, wb.t_end_s) == (pytest.approx(0.02), pytest.approx(0.04))
    assert mon.window("r_P", 1e-3) is None                          # never paired
