"""The residual engine (delta_twin.twin.residuals): per-channel residual, windows, spectrum, e_X."""
from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from delta_twin.core.contract import AXES, PAPER_CHANNELS, UNITS
from delta_twin.core.results import PlantResult
from delta_twin.core.trajectory import QuinticTrajectory
from delta_twin.twin import residuals as rs


def test_channel_residual_scalar_and_vector():
    rng = np.random.default_rng(3)
    t = np.arange(300) * 1e-3
    model = np.sin(2 * np.pi * t)
    c = rs.channel_residual("TA", t, model + rng.normal(0, 0.2, t.size), model)
    assert c.unit == UNITS["TA"] and not c.is_vector and c.windows == []
    assert c.noise_floor == pytest.approx(0.2, rel=0.15) and c.ratio == pytest.approx(1.0, rel=0.2)
    assert c.rms == pytest.approx(float(np.sqrt(np.mean(c.residual ** 2))))
    assert c.t_max == t[int(np.argmax(np.abs(c.residual)))]
    p_model = np.zeros((t.size, 3))
    p = rs.channel_residual("r_P", t, p_model + rng.normal(0, 1e-5, (t.size, 3)), p_model)
    assert p.is_vector and set(p.axis_noise_floor) == set(AXES)
    assert p.noise_floor == pytest.approx(math.sqrt(sum(v * v for v in p.axis_noise_floor.values())))
    np.testing.assert_array_equal(p.series, np.linalg.norm(p.residual, axis=1))
    # a given noise floor replaces the estimate; the axis floors are scaled to it
    q = rs.channel_residual("r_P", t, p.measured, p_model, noise_floor=2 * p.noise_floor)
    assert q.noise_floor == 2 * p.noise_floor
    assert q.axis_noise_floor["x"] == pytest.approx(2 * p.axis_noise_floor["x"])
    empty = rs.channel_residual("TB", [], [], [])
    assert math.isnan(empty.rms) and math.isnan(empty.ratio) and empty.windows == []
    with pytest.raises(ValueError):
        rs.channel_residual("TB", t, model[:-1], model)             # measured and model differ in length
    with pytest.raises(KeyError):
        rs.channel_residual("TX", t, model, model)


def test_windows_of_a_smooth_hump_under_noise_with_and_without_the_command():
    """A hump under noise (as b dq/dt would leave): one window around it, labelled by the command."""
    cmd = QuinticTrajectory(np.zeros(3), np.radians([70, 41, -36]), 0.2).sample(1000.0, 0.22)
    t = cmd.t
    hump = 6.0 * np.sin(np.pi * t / 0.2) ** 2 * (t <= 0.2)      # 6 at t = 0.1
    r = hump + np.random.default_rng(1).normal(0.0, 0.2, t.size)
    c = rs.channel_residual("TB", t, r, np.zeros(t.size), cmd)
    assert len(c.windows) == 1
    w = c.windows[0]
    # the excess RMS is at least half its peak: the window holds the hump's upper half or more
    assert w.t_start < 0.2 / np.pi * np.arcsin(np.sqrt(0.5)) and w.t_end > 0.2 - 0.2 / np.pi * np.arcsin(np.sqrt(0.5))
    assert 0.0 <= w.t_start < w.t_peak < w.t_end <= 0.2 + 0.02 and abs(w.t_peak - 0.1) < 0.02
    assert w.phase and w.phases and rs.worst_window(c.windows) is w
    bare = rs.channel_residual("TB", t, r, np.zeros(t.size))
    assert [(x.t_start, x.t_end) for x in bare.windows] == [(w.t_start, w.t_end)]
    assert bare.windows[0].phase == "" and bare.windows[0].phases == []
    # nothing stands out: no window (noise, or a zero residual)
    noise = np.random.default_rng(4).normal(0.0, 0.2, t.size)
    assert rs.channel_residual("TB", t, noise, np.zeros(t.size), cmd).windows == []
    assert rs.channel_residual("TB", t, np.zeros(t.size), np.zeros(t.size), cmd).windows == []
    assert rs.worst_window([]) is None


def test_a_quantised_offset_within_half_a_step_is_no_window():
    t = np.arange(200) * 1e-3
    step = 2 * math.pi / 2**19
    model = 0.3 + 0.01 * t
    measured = np.round(model / step) * step
    c = rs.channel_residual("q_a", t, measured, model)
    assert rs.quantisation_step(measured) == pytest.approx(step, rel=1e-6) and c.windows == []


def _study_estimator(t, e):
    """The study's dominant frequency before it moved into the engine, kept here verbatim."""
    x = e - np.polyval(np.polyfit(t, e, 1), t)
    spectrum = np.abs(np.fft.rfft(x * np.hanning(len(x))))
    freqs = np.fft.rfftfreq(len(x), d=float(np.mean(np.diff(t))))
    return float(freqs[1 + int(np.argmax(spectrum[1:]))])


def test_dominant_frequency_is_the_studys_and_takes_irregular_stamps():
    t = np.linspace(0.0, 0.3, 601)
    e = 0.3 * t + np.sin(2 * np.pi * 35.0 * t) + 0.2 * np.sin(2 * np.pi * 90.0 * t)
    f = rs.dominant_frequency(t, e)
    assert f == _study_estimator(t, e)                        # the same numbers, exactly
    assert f == pytest.approx(35.0, abs=1 / 0.3)
    rng = np.random.default_rng(0)
    tj = np.sort(np.concatenate([[0.0, 0.3], rng.uniform(0.0, 0.3, 599)]))
    ej = 0.3 * tj + np.sin(2 * np.pi * 35.0 * tj) + 0.2 * np.sin(2 * np.pi * 90.0 * tj)
    assert rs.dominant_frequency(tj, ej) == pytest.approx(35.0, abs=1 / 0.3)
    assert math.isnan(rs.dominant_frequency(t[:3], e[:3]))


def _run(t, p, tau, scenario="run"):
    n = len(t)
    z = np.zeros((n, 3))
    return PlantResult(t=np.asarray(t, float), q=z, dq=z, ddq=z, tau=np.asarray(tau, float),
                       p=np.asarray(p, float), v=z, a=z, scenario=scenario)


def test_deviation_series_is_the_papers_e_x_of_magnitudes():
    t = np.arange(4) * 1e-3
    ref = _run(t, np.tile([0.0, 0.0, -1.0], (4, 1)), np.zeros((4, 3)), "reference")
    p = np.tile([0.0, 0.0, -1.0], (4, 1))
    p[2] = [0.003, 0.0, -1.0]                                  # sideways: |r_P| barely changes
    p[3] = [0.0, 0.0, -1.002]                                  # lower: |r_P| 2 mm larger
    tau = np.zeros((4, 3))
    tau[:, 1] = [0.0, 1.0, -3.0, 1.0]
    e = rs.deviation_series(_run(t, p, tau), ref)
    assert set(e) == set(PAPER_CHANNELS)
    assert e["r_P"][3] == pytest.approx(0.002) and e["r_P"][2] == pytest.approx(math.hypot(0.003, 1.0) - 1.0)
    np.testing.assert_array_equal(e["TB"], tau[:, 1])          # X_p - X: the sign of the scenario
    assert not np.any(e["v_P"]) and not np.any(e["TA"])
    with pytest.raises(ValueError, match="stamps differ"):
        rs.deviation_series(_run(t + 1e-6, p, tau), ref)
    assert rs.deviation_series(SimpleNamespace(t=t, scenario="x", channel=ref.channel), ref)["TC"].tolist() == [0.0] * 4
