"""The live monitor's core (delta_twin.twin.monitor): streaming pairing, rows, history, levels."""
from __future__ import annotations

import math

import numpy as np
import pytest

from delta_twin.core.contract import CHANNELS, VECTOR_CHANNELS
from delta_twin.core.trajectory import QuinticTrajectory
from delta_twin.twin import monitor as mn
from delta_twin.twin.residuals import channel_residual

MS = 1_000_000          # 1 ms in ns
TOL_S = 1e-6


def _all(values: dict) -> dict:
    """Every channel: scalars as given per name, vectors (x, 0, 0)."""
    return {n: (np.array([values[n], 0.0, 0.0]) if n in VECTOR_CHANNELS else values[n]) for n in CHANNELS}


def test_columns_follow_the_channels():
    assert mn.COLUMNS[:4] == ("q_a", "q_b", "q_c", "r_P.x") and mn.COLUMNS[-3:] == ("TA", "TB", "TC")
    assert len(mn.COLUMNS) == len(CHANNELS) + 2 * len(VECTOR_CHANNELS)
    v = mn.values_from_sample(q=[0.1, 0.2, 0.3], p=[1.0, 2.0, 3.0], tau=[4.0, 5.0, 6.0])
    assert v["q_b"] == 0.2 and v["TC"] == 6.0 and v["r_P"].tolist() == [1.0, 2.0, 3.0]
    assert set(v) == {"q_a", "q_b", "q_c", "r_P", "TA", "TB", "TC"}


def test_pairs_on_equal_stamps_within_tolerance_one_to_one():
    mon = mn.ResidualMonitor(tolerance_s=TOL_S, channels=["TA"])
    for k, t in enumerate([0, MS, 2 * MS, 3 * MS]):
        mon.add("model", t, {"TA": 10.0 + k})
    # measured stamps within 0.4 us of model ones pair, in any order; 1.5 ms pairs with nothing
    for t, x in [(3 * MS + 400, 13.5), (0, 10.25), (1500 * 1000, 99.0), (MS + 200, 11.0)]:
        mon.add("measured", t, {"TA": x})
    r = mon.residuals()["TA"]
    assert r.t.tolist() == [0.0, 0.001, 0.003]                       # the model's stamps
    assert r.residual.tolist() == [0.25, 0.0, 0.5]                    # measured - model
    assert mon.pending_samples("model", "TA") == 1 and mon.pending_samples("measured", "TA") == 1
    # 1.5 us apart is not the same sample
    mon.add("measured", 2 * MS + 1500, {"TA": 0.0})
    assert mon.paired("TA") == 3
    # one-to-one: a sample pairs once; of two waiting within the tolerance the nearer wins
    mon = mn.ResidualMonitor(tolerance_s=TOL_S, channels=["TA"])
    mon.add("model", 10**9 - 600, {"TA": 1.0})
    mon.add("model", 10**9 + 400, {"TA": 2.0})
    mon.add("measured", 10**9 + 300, {"TA": 2.5})
    assert mon.paired("TA") == 1 and mon.residuals()["TA"].residual.tolist() == [0.5]
    assert mon.pending_samples("model", "TA") == 1                   # the farther one still waits
    mon.add("measured", 10**9 - 500, {"TA": 1.0})
    assert mon.paired("TA") == 2 and mon.pending_samples("model", "TA") == 0
    assert mn.ResidualMonitor().residuals() == {}                     # nothing paired, nothing judged


def test_residuals_per_channel_sign_nan_and_missing():
    mon = mn.ResidualMonitor(tolerance_s=TOL_S)
    t_ns = [k * 10 * MS for k in range(5)]
    tb = [0.0, 1.0, -3.0, 1.0, 0.0]
    for k, t in enumerate(t_ns):
        p_model = np.array([0.0, 0.0, -1.0])
        p_meas = p_model + ([0.0, 0.0, -0.002] if k == 3 else 0.0)    # 2 mm lower at t = 0.03
        mon.add("model", t, mn.values_from_sample(p=p_model, tau=[0.0, 0.0, 0.0]))
        mon.add("measured", t + 200, mn.values_from_sample(
            p=p_meas, tau=[math.nan if k == 4 else 0.0, tb[k], 0.0]))  # TA not measured at the last sample
    res = mon.residuals()
    assert set(res) == {"r_P", "TA", "TB", "TC"}                      # v_P, a_P, q never measured
    r = res["r_P"]
    assert len(r.t) == 5 and r.max == pytest.approx(0.002) and r.t_max == pytest.approx(0.03)
    assert r.residual[3].tolist() == pytest.approx([0.0, 0.0, -0.002])   # measured - model, per axis
    b = res["TB"]
    assert b.max == 3.0 and b.t_max == pytest.approx(0.02) and b.rms == pytest.approx(math.sqrt(11 / 5))
    assert float(np.mean(b.residual)) == pytest.approx(-0.2)
    np.testing.assert_allclose(b.residual, tb)
    assert len(res["TA"].t) == 4 and res["TA"].max == 0.0
    # every channel is the engine's on the same arrays (t from the first paired stamp here)
    same = channel_residual("TB", np.array(t_ns) / 1e9, tb, np.zeros(5))
    assert b.noise_floor == same.noise_floor and b.rms == same.rms and b.windows == same.windows


def test_rows_pairing_and_flush():
    mon = mn.ResidualMonitor(tolerance_s=TOL_S, window_s=0.01)
    values = {n: float(k + 1) for k, n in enumerate(CHANNELS)}
    assert mon.add("model", 0, _all(values)) == []
    rows = mon.add("measured", 0, _all({k: v + 0.5 for k, v in values.items()}))
    expected = [0.5 if not c.endswith((".y", ".z")) else 0.0 for c in mn.COLUMNS]
    assert len(rows) == 1 and rows[0].t == 0.0 and rows[0].values == expected
    # channels from different topics, in any order, complete one row; a stamp within tolerance
    t1 = MS
    joints = {n: 4.0 for n in ("q_a", "q_b", "q_c", "TA", "TB", "TC")}
    mon.add("measured", t1, joints)
    mon.add("model", t1, {"r_P": [1.0, 0.0, 0.0]})
    assert mon.add("model", t1, {**joints, "TC": 5.0}) == []
    mon.add("measured", t1, {"r_P": [1.0, 0.0, 0.0], "v_P": [1.0, 0.0, 0.0]})
    assert mon.add("model", t1, {"v_P": [1.0, 0.0, 0.0], "a_P": [1.0, 1.0, 1.0]}) == []   # a_P not measured yet
    rows = mon.add("measured", t1 + 300, {"a_P": [1.5, 1.0, 1.0]})
    assert len(rows) == 1 and rows[0].t_ns == t1
    got = dict(zip(mn.COLUMNS, rows[0].values))
    assert got["a_P.x"] == 0.5 and got["TC"] == -1.0 and got["q_a"] == 0.0 and got["r_P.z"] == 0.0
    # a channel never measured: the row goes out with NaN once it is window_s behind
    for t in (2 * MS, 20 * MS):
        mon.add("model", t, {"TA": 1.0})
        mon.add("measured", t, {"TA": 1.0})
    flushed = mon.flush()
    assert [r.t_ns for r in flushed] == [2 * MS] and math.isnan(flushed[0].values[0])
    assert [r.t_ns for r in mon.flush(everything=True)] == [20 * MS]
    res = mon.residuals()
    assert res["TC"].max == 1.0 and res["TC"].t_max == 0.001 and len(res["TA"].t) == 4
    assert mon.rows_out == 4 and mon.pending() == 0
    # unpaired samples are forgotten window_s behind their channel's newest stamp
    mon.add("model", 30 * MS, {"TB": 1.0})
    mon.add("model", 50 * MS, {"TB": 1.0})
    mon.flush()
    assert mon.pending_samples("model", "TB") == 1


def test_history_keeps_the_last_pairs():
    mon = mn.ResidualMonitor(tolerance_s=TOL_S, channels=["TA"], history=8)
    for k in range(30):
        mon.add("model", k * MS, {"TA": 0.0})
        mon.add("measured", k * MS, {"TA": float(k)})
        assert mon.samples("TA") == min(k + 1, 8)
    r = mon.residuals()["TA"]
    assert r.residual.tolist() == [float(k) for k in range(22, 30)] and mon.paired("TA") == 30
    with pytest.raises(ValueError):
        mn.ResidualMonitor(history=0)
    with pytest.raises(KeyError):
        mn.ResidualMonitor(channels=["TX"])
    with pytest.raises(ValueError, match="expected 3"):
        mn.ResidualMonitor().add("model", 0, {"r_P": 1.0})


def test_arrival_order_does_not_matter_and_the_command_gives_phases():
    """Pairs arriving out of order give the engine's windows on the sorted series; the command
    (its stamp t = 0) labels them with the motion phase; without it they carry none."""
    cmd = QuinticTrajectory(np.zeros(3), np.radians([70, 41, -36]), 0.2).sample(1000.0, 0.22)
    rng = np.random.default_rng(1)
    t = cmd.t
    e = rng.normal(0.0, 0.1, t.size) + 1.0 * np.exp(-0.5 * ((t - 0.1) / 0.004) ** 2)
    t0_ns = 1_700_000_000 * 10**9
    stamps = t0_ns + np.round(t * 1e9).astype(np.int64)
    mon = mn.ResidualMonitor(tolerance_s=TOL_S, channels=["TA"])
    for k in rng.permutation(t.size):
        mon.add("measured", int(stamps[k]), {"TA": e[k]})
        mon.add("model", int(stamps[k]), {"TA": 0.0})
    no_phase = mon.residuals()["TA"]
    assert len(no_phase.windows) == 1 and no_phase.windows[0].phase == "" and no_phase.windows[0].phases == []
    assert mon.result_origin_ns == int(stamps.min())                 # the earliest pair, without a command
    mon.set_command(cmd, t0_ns + 5)
    assert mon.origin_ns == t0_ns + 5 and not mon.latest()[1]
    assert mon.result_origin_ns == int(stamps.min())                 # the last result's t = 0 until recomputed
    mon.set_command(cmd, t0_ns)
    r = mon.residuals()["TA"]
    assert mon.result_origin_ns == mon.origin_ns == t0_ns
    same = channel_residual("TA", (stamps - t0_ns) / 1e9, e, np.zeros(t.size), cmd)
    assert r.t.tolist() == same.t.tolist() and r.noise_floor == same.noise_floor
    assert r.windows == same.windows and r.windows[0].phase
    assert r.windows[0].t_start < 0.1 < r.windows[0].t_end


def _noise(ratio_offset: float, n: int = 400, seed: int = 0):
    """A residual of unit white noise plus an offset hump whose size sets RMS / noise floor."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 1e-3
    return channel_residual("TA", t, rng.normal(0.0, 1.0, n) + ratio_offset * np.sin(np.pi * t / t[-1]), np.zeros(n))


def test_levels_from_the_ratio_and_the_worst_channel():
    warn = mn.ratio_thresholds([1.25], "warn")
    error = mn.ratio_thresholds([3.0], "error")
    assert set(warn) == set(CHANNELS) and warn["TC"] == 1.25
    levels, worst, overall = mn.assess({}, warn, error)
    assert worst is None and overall == mn.STALE and set(levels.values()) == {mn.STALE}
    noise, offset, big = _noise(0.0), _noise(2.0), _noise(6.0)
    assert noise.ratio < 1.25 < offset.ratio < 3.0 < big.ratio
    assert mn.level(noise, 1.25, 3.0) == mn.OK and mn.level(offset, 1.25, 3.0) == mn.WARN
    assert mn.level(big, 1.25, 3.0) == mn.ERROR
    # few samples: noise alone reaches 1 + 4 / sqrt(n); fewer than MIN_SAMPLES: no floor, STALE
    assert mn.level(_noise(0.0, n=mn.MIN_SAMPLES - 1), 1.25, 3.0) == mn.STALE
    assert mn.level(offset, 1.0 + 4.0 / math.sqrt(400) + 1.0, 5.0) == mn.OK
    # a zero residual is OK; one above a zero floor is infinitely significant
    zero = channel_residual("TB", np.arange(10) * 1e-3, np.zeros(10), np.zeros(10))
    assert zero.ratio == 0.0 and mn.level(zero, 1.25, 3.0) == mn.OK
    t = np.arange(50) * 1e-3
    above_zero = channel_residual("TB", t, 1e-3 * (1.0 + 10.0 * t), np.zeros(50))     # a smooth offset, no noise
    assert above_zero.noise_floor < 1e-6 * above_zero.rms and mn.level(above_zero, 1.25, 3.0) == mn.ERROR
    # rounding between two noise-free runs of one motion (1e-16 on values of 1) is no model error
    rounding = channel_residual("TB", t, 1.0 + np.where(t > 0.02, 4.4e-16, 0.0), np.ones(50))
    assert rounding.ratio > 3.0 and mn.level(rounding, 1.25, 3.0) == mn.OK
    levels, worst, overall = mn.assess({"TA": offset, "TB": zero, "r_P": noise}, warn, error)
    assert levels["TA"] == mn.WARN and levels["TB"] == mn.OK and levels["TC"] == mn.STALE
    assert worst == "TA" and overall == mn.WARN
    # the worst: the highest level, then the largest ratio relative to its warning ratio
    levels, worst, overall = mn.assess({"TA": offset, "TC": big}, warn, error)
    assert worst == "TC" and overall == mn.ERROR
    warn_tc = {**warn, "TC": 10.0}
    levels, worst, _ = mn.assess({"TA": offset, "TC": big}, warn_tc, {**error, "TC": 20.0})
    assert levels["TC"] == mn.OK and worst == "TA"
    with pytest.raises(ValueError, match="1 or 9 values"):
        mn.ratio_thresholds([1.0, 2.0], "warn_thresholds")
    with pytest.raises(ValueError, match="positive"):
        mn.ratio_thresholds([0.0], "warn_thresholds")


def test_latest_and_residuals_from_another_thread():
    """The node runs the engine in a thread of its own: latest() never computes, residuals() takes a
    consistent snapshot while samples keep coming."""
    import threading

    mon = mn.ResidualMonitor(tolerance_s=TOL_S, channels=["TA", "r_P"])
    assert mon.latest() == ({}, True)
    mon.add("model", 0, {"TA": 0.0})
    mon.add("measured", 0, {"TA": 0.0})
    assert mon.latest() == ({}, False)
    first = mon.residuals()
    assert mon.latest() == (first, True) and mon.residuals() is first      # cached until something comes
    n = 5000

    def feed():
        for k in range(1, n):
            mon.add("model", k * MS, {"TA": 0.0, "r_P": [0.0, 0.0, 0.0]})
            mon.add("measured", k * MS, {"TA": float(k), "r_P": [float(k), 0.0, 0.0]})
    feeder = threading.Thread(target=feed)
    feeder.start()
    seen = 0
    while feeder.is_alive() or seen < n:
        res = mon.residuals()
        ta = res["TA"]
        assert len(ta.t) == len(ta.measured) == len(ta.model) and np.array_equal(ta.residual, np.round(ta.t * 1000.0))
        if "r_P" in res:
            assert res["r_P"].residual.shape == (len(res["r_P"].t), 3)
        seen = len(ta.t)
    feeder.join()
    assert mon.latest()[1] and len(mon.latest()[0]["r_P"].t) == n - 1
