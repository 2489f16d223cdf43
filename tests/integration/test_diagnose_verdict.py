"""Issue 9 (items 1-2): a consistent verdict, effects that matter physically, motor angles judged.

Measurements from our plant (synthetic.make_measurement) with the noise of synthetic.Noise; the
candidates are the rigid-body effects and the encoder offset (their runs take about a second;
the encoder offset's cost none).
"""
import json

import numpy as np
import pytest

from delta_twin.core.contract import CHANNELS, PAPER_CHANNELS, VECTOR_CHANNELS
from delta_twin.effects import FitSpec, effect_class
from delta_twin.effects.encoder_offset import OFFSET_PARAMETERS
from delta_twin.io.measurement import load_measurement
from delta_twin.testing.synthetic import Noise, config_with, make_measurement, write_bag, write_csv
from delta_twin.twin.compare import evaluate_model
from delta_twin.twin.diagnose import (EXPENSIVE_RUN_EVALUATIONS, diagnose, format_summary, report_markdown,
                                      write_outputs)
from delta_twin.twin.diagnose.objective import ANGLE_CHANNELS, fitted_channels
from delta_twin.twin.residuals import NOISE_STOP, noise_limit

pytestmark = pytest.mark.filterwarnings("ignore::delta_twin.io.measurement.MeasurementWarning")
RIGID = ["friction", "payload_mass", "motor_viscous_friction", "motor_coulomb_friction"]
LIBRARY = RIGID + ["encoder_offset"]
TORQUES = tuple(c for c in PAPER_CHANNELS if c not in VECTOR_CHANNELS)
Q_B = ANGLE_CHANNELS[1]                                     # motor B's measured angle
OFFSET_B = OFFSET_PARAMETERS[Q_B]
RUNS: dict = {}


def measure(tmp_path, effects=None, seed=11, noise=Noise()):
    synth = make_measurement(config_with(effects=effects), seed=seed, noise=noise)
    return load_measurement(write_bag(tmp_path / f"rec{seed}", synth)), synth


def test_the_angle_channels_are_the_contracts():
    assert ANGLE_CHANNELS == tuple(c for c in CHANNELS if c not in PAPER_CHANNELS) and len(ANGLE_CHANNELS) == 3
    assert set(OFFSET_PARAMETERS) == set(ANGLE_CHANNELS)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_the_nominal_robot_with_noise_selects_nothing_and_is_nominal(tmp_path, seed):
    m, _ = measure(tmp_path, seed=seed)
    d = diagnose(m, config_with(), candidates=LIBRARY, run_cache=RUNS)
    assert d.selected == []
    assert d.verdict == "nominal"
    assert d.standing_out == {}
    assert set(fitted_channels(m)) == set(CHANNELS)           # the command is recorded: angles judged too
    for ch in CHANNELS:                                      # within the noise on every judged channel
        n = len(m.channels[ch].t)
        assert d.residual_rms_final[ch] <= noise_limit(NOISE_STOP, n) * d.noise_floor[ch] * 1.01, ch
    summary = format_summary(d)
    assert "verdict: nominal" in summary and "standing out" not in summary


def test_a_statistically_strong_but_physically_negligible_effect_is_not_selected(tmp_path):
    """5 g of payload error under a 100x quieter torque sensor: strong statistics, physically nothing."""
    quiet = Noise(torque_N_m=0.002)
    m, _ = measure(tmp_path, {"payload_mass": {"mass_error_kg": 0.005}}, noise=quiet)
    d = diagnose(m, config_with(), candidates=RIGID, run_cache={})
    best = d.ranking[0]
    assert best.name == "payload_mass"
    assert best.values[0] == pytest.approx(0.005, rel=0.2)
    assert best.values[0] < FitSpec.of(effect_class("payload_mass")).significant["mass_error_kg"]
    assert d.selected == []
    assert d.verdict != "explained"                           # nothing selected: never "explained"
    assert any(n.startswith("payload_mass: not selected, found negligible") for n in d.notes)
    assert "negligible" in d.details()["ranking_notes"]["payload_mass"]["note"]
    # the cost that decides a refinement's runs is counted, not timed (the same on any machine): a rigid-joint
    # run evaluates its kinematic analysis once per stamp
    evaluations = d.details()["ranking_notes"]["payload_mass"]["run_evaluations"]
    assert 0 < evaluations < EXPENSIVE_RUN_EVALUATIONS and evaluations == len(m.command.t)


def test_an_encoder_offset_is_recorded_as_the_model_applies_it(tmp_path):
    """make_measurement applies the effects' measured() to what it records, as evaluate_model does."""
    offset = {"encoder_offset": {OFFSET_B: 2e-3}}
    synth = make_measurement(config_with(effects=offset), seed=5)
    step = synth.noise.encoder_step_rad
    shift = synth.q - synth.truth["q"]
    assert np.all(np.abs(shift[:, 1] - 2e-3) <= 0.5 * step + 1e-15)
    assert np.all(np.abs(shift[:, [0, 2]]) <= 0.5 * step + 1e-15)
    nominal = make_measurement(config_with(), seed=5)
    np.testing.assert_array_equal(synth.tau, nominal.tau)    # the dynamics are untouched
    for name in synth.ee:
        np.testing.assert_array_equal(synth.ee[name][1], nominal.ee[name][1])
    m = load_measurement(write_bag(tmp_path / "rec", synth))
    plain, shifted = evaluate_model(config_with(), m), evaluate_model(config_with(effects=offset), m)
    for ch in CHANNELS:
        expected = plain.values[ch] + (2e-3 if ch == Q_B else 0.0)
        np.testing.assert_allclose(shifted.values[ch], expected, rtol=0, atol=1e-12, err_msg=ch)


def test_an_encoder_offset_is_found_from_a_bag(tmp_path):
    m, _ = measure(tmp_path, {"encoder_offset": {OFFSET_B: 2e-3}})
    d = diagnose(m, config_with(), candidates=LIBRARY, run_cache=RUNS)
    assert d.ranking[0].name == "encoder_offset" and d.selected == ["encoder_offset"]
    assert d.verdict == "explained"
    assert d.selected_parameters["encoder_offset"][OFFSET_B] == pytest.approx(2e-3, rel=0.2)
    assert d.details()["ranking_notes"]["encoder_offset"]["runs"] == 0     # no plant run: the motion is unchanged
    assert d.standing_out[Q_B]["explained"] and d.standing_out[Q_B]["ratio_before"] > 100
    after, floor = d.residual_rms_final[Q_B], d.noise_floor[Q_B]
    assert after <= 0.2 * d.residual_rms_before[Q_B] or after <= 1.5 * floor
    paths = write_outputs(d, m, config_with(), tmp_path / "diag")
    doc = json.loads(paths["json"].read_text())
    assert doc["verdict"] == "explained" and doc["selected"] == ["encoder_offset"]
    assert doc["standing_out"][Q_B]["explained"] is True


def test_without_the_encoder_offset_candidate_it_is_unexplained_naming_the_angle(tmp_path):
    m, _ = measure(tmp_path, {"encoder_offset": {OFFSET_B: 2e-3}})
    d = diagnose(m, config_with(), candidates=RIGID, run_cache=RUNS)
    assert d.selected == []
    assert d.verdict == "unexplained"
    assert list(d.standing_out) == [Q_B]                     # the one channel that shows the fault
    b = d.standing_out[Q_B]
    assert not b["explained"] and b["shape"] == "offset"
    assert b["offset"] == pytest.approx(2e-3, rel=0.05)
    assert b["text"].startswith(f"{Q_B}: an offset of 0.002 rad")
    assert f"standing out: {Q_B}: an offset" in format_summary(d)
    assert f"- {Q_B}: an offset" in report_markdown(d, m, [])


def test_angles_are_not_judged_when_the_command_is_rebuilt_from_them(tmp_path):
    synth = make_measurement(config_with(effects={"encoder_offset": {OFFSET_B: 2e-3}}), seed=11)
    m = load_measurement(write_csv(tmp_path / "rec.csv", synth))
    assert m.command_source == "motor_angles"
    assert not set(fitted_channels(m)) & set(ANGLE_CHANNELS)
    assert set(fitted_channels(m)) == set(PAPER_CHANNELS)


@pytest.mark.slow
def test_the_nominal_robot_is_nominal_over_the_whole_library(tmp_path):
    """Clearance and flexibility included (flexibility declares no smallest size: statistics alone)."""
    m, _ = measure(tmp_path, seed=4)
    d = diagnose(m, config_with(), run_cache=RUNS)
    assert {c.name for c in d.ranking} >= set(LIBRARY) | {"clearance", "flexibility"}
    assert d.selected == [] and d.verdict == "nominal" and d.standing_out == {}


@pytest.mark.parametrize("seed, drive, gain", [(21, 0, 0.992), (23, 2, 0.99)])
def test_an_effect_fitted_to_a_cause_in_no_library_is_not_selected(tmp_path, seed, drive, gain):
    """One drive's torque constant off (its measured torque gain x the true one): in no library. The best
    candidate, a payload error, would lower that drive's residual by raising the others' from their noise
    floor to 5-11 x it (measured on these seeds): a cause the robot has leaves the channels it does not act
    on as they were (verdict.HARM_RATIO), so it is not selected; nothing is, and the verdict is
    "unexplained", naming that drive's torque alone."""
    synth = make_measurement(config_with(), seed=seed)
    synth.tau[:, drive] *= gain
    m = load_measurement(write_bag(tmp_path / "gain", synth))
    d = diagnose(m, config_with(), candidates=LIBRARY, run_cache=RUNS)
    assert d.selected == [] and d.verdict == "unexplained"
    assert [k for k, b in d.standing_out.items() if not b["explained"]] == [TORQUES[drive]]
    rejected = [c for c in d.ranking if "not selected: its fit takes" in c.note]
    assert rejected and rejected[0].name == "payload_mass"
    assert any(n.startswith("payload_mass: not selected: with it") for n in d.notes)


def test_clearance_is_ruled_out_without_a_run_where_the_tool_point_shows_nothing(tmp_path):
    """Friction hidden, the tool point within its noise (the motion is prescribed): clearance, which shows first
    as an offset of P of the order of its gap, is ruled out before any run (its start run alone costs ~45 000
    evaluations of the equations of motion); friction is found as before. Where the tool point is not measured
    the screen cannot judge, and the candidate would be tried (stands_out: None)."""
    from delta_twin.twin.compare import residuals
    from delta_twin.twin.diagnose.fit import stands_out
    from delta_twin.twin.diagnose.objective import Objective
    from delta_twin.twin.diagnose.runner import Runner

    m, _ = measure(tmp_path, {"friction": {}}, seed=31)
    d = diagnose(m, config_with(), candidates=["friction", "clearance"], run_cache=RUNS)
    assert d.selected == ["friction"] and d.verdict == "explained"
    clearance = next(c for c in d.ranking if c.name == "clearance")
    assert clearance.runs == 0 and clearance.screened and clearance.note.startswith("ruled out before any run")
    assert clearance.values[clearance.fitted.index("clearance_m")] == 0.0     # reported at its null, not selected
    synth = make_measurement(config_with(), seed=32, tracker_rate_hz=None)
    joints_only = load_measurement(write_bag(tmp_path / "joints_only", synth))
    runner = Runner(config_with(), joints_only, None, None)
    base, _ = runner.run({}, None, "nominal model")
    res0 = residuals(joints_only, base, windows=False)
    noise = {n: ({ax: c.axis_noise_floor[ax] for ax in "xyz"} if c.is_vector else {"value": c.noise_floor})
             for n, c in res0.items()}
    obj = Objective(joints_only, base, noise)
    assert stands_out(("r_P",), obj, obj.data - obj.vector(base)) is None
    assert stands_out(("TA",), obj, obj.data - obj.vector(base), lowpassed=False) is False


@pytest.mark.parametrize("form", ["bag", "csv"])
def test_an_encoder_gain_is_told_from_an_offset(tmp_path, form):
    """Motor B's encoder reads 1.002 x its angle (effects/encoder_gain.py), motor A's sits 1.5 mrad off: each
    named with its size (within 2 %), the other not selected, from a bag (the angles against the command)
    and from a CSV (the command rebuilt from the readings: the tool point and the torques)."""
    write = write_bag if form == "bag" else write_csv
    for hidden, name, parameter, value in (({"encoder_gain": {"gain_b": 2e-3}}, "encoder_gain", "gain_b", 2e-3),
                                           ({"encoder_offset": {"offset_a_rad": 1.5e-3}}, "encoder_offset",
                                            "offset_a_rad", 1.5e-3)):
        synth = make_measurement(config_with(effects=hidden), seed=41)
        m = load_measurement(write(tmp_path / f"{name}_{form}" if form == "bag" else tmp_path / f"{name}.csv", synth))
        d = diagnose(m, config_with(), candidates=LIBRARY + ["encoder_gain"], run_cache=RUNS)
        assert d.selected == [name] and d.verdict == "explained", (name, d.selected, d.verdict)
        assert d.selected_parameters[name][parameter] == pytest.approx(value, rel=0.02)


def test_an_encoder_gain_outside_the_candidates_is_described_as_a_scale(tmp_path):
    """Without the encoder_gain candidate, motor B's reading 1.002 x its angle is "unexplained", naming q_b, and
    described as what it is: a scale of the motor angle (an offset would be constant, a drift linear in time)."""
    m, _ = measure(tmp_path, {"encoder_gain": {"gain_b": 2e-3}}, seed=42)
    d = diagnose(m, config_with(), candidates=LIBRARY, run_cache=RUNS)
    assert d.verdict == "unexplained"
    block = d.standing_out[Q_B]
    assert not block["explained"] and block["shape"] == "scale", block
    assert block["scale"] == pytest.approx(2e-3, rel=0.05)
    assert "a scale of" in block["text"]


def test_an_impact_effect_whose_balls_are_held_is_not_explained_by_its_level(tmp_path):
    """Issue 9 item 2: the level rule for impacts (a chaotic effect's deviation level reproduced: "explained")
    holds only where the model has impacts. A smooth torque deviation (5 Hz, 20 x its floor) that the final model
    halves, at the measured level: explained by the level with impacts, not where every ball stays on its wall
    (a preloaded clearance fitted on the wrong ridge: our 0.08 mm / 1.4 kN as 0.12 mm / 2.2 kN, until 2026-12-21
    "explained" with its torques 17-32 % down)."""
    from delta_twin.twin.compare import residuals
    from delta_twin.twin.diagnose.diagnosis import objective_noise
    from delta_twin.twin.diagnose.objective import Objective
    from delta_twin.twin.diagnose.verdict import deviation_levels, judged_blocks

    m, _ = measure(tmp_path)
    base = evaluate_model(config_with(), m)
    obj = Objective(m, base, objective_noise(residuals(m, base, windows=False)))
    y0 = obj.vector(base)
    (sl, t), = [(sl, t) for (name, _k, sl), t in zip(obj.blocks, obj.times) if name == TORQUES[0]]
    deviation = np.zeros_like(y0)
    deviation[sl] = 20.0 * np.sin(2 * np.pi * 5.0 * (t - t[0]))
    obj.data = y0 + deviation                                  # measured: the nominal model plus the deviation
    r_before, r_after = deviation, 0.5 * deviation             # the final model: half of it, in phase
    levels = deviation_levels(obj, y0, y0 + 1.0 * np.roll(deviation, 7))   # the measured level, out of phase
    lp_noise = obj.lowpass_noise()
    for held, explained in [(False, True), (True, False)]:
        blocks = judged_blocks(obj, r_before, r_after, ["clearance"], True, lp_noise, levels, held=held)
        assert blocks[TORQUES[0]]["explained"] is explained, held
        assert blocks[TORQUES[0]]["ratio_after"] == pytest.approx(0.5 * blocks[TORQUES[0]]["ratio_before"], rel=0.05)


def test_a_floor_that_held_the_effects_own_vibration_is_re_estimated_from_the_final_residual(tmp_path):
    """Issue 9: the nominal model's noise floor can hold the effect's own high-frequency content (held clearance's
    contact vibration, aliased at 1 kHz: 32-50 N m on the torques against the sensor's 0.2 N m), which hides a
    failure. Measured: the nominal model plus a 230 Hz vibration of 30 x the sensor's noise and a smooth
    deviation of 4 x it; the final model reproduces the vibration and makes the smooth part three times larger (a
    preloaded clearance fitted on the wrong ridge: the rocking right, the balls' quasi-static place wrong). Against
    the nominal floor (the vibration's) the channel never stood out and is not judged; against the floor from the
    final residual (the sensor's) it stood out at ~30 x, is left at ~12 x, down 60 %: not explained."""
    from delta_twin.twin.compare import residuals
    from delta_twin.twin.diagnose.diagnosis import final_floors, objective_noise
    from delta_twin.twin.diagnose.objective import Objective
    from delta_twin.twin.diagnose.verdict import FLOOR_DROP, floor_scales, judged_blocks

    m, _ = measure(tmp_path)
    base = evaluate_model(config_with(), m)
    rng = np.random.default_rng(5)
    noise = objective_noise(residuals(m, base, windows=False))
    obj0 = Objective(m, base, noise)
    (sl, t), = [(sl, t) for (name, _k, sl), t in zip(obj0.blocks, obj0.times) if name == TORQUES[0]]
    sensor = float(obj0.sigma[sl.start])                      # the sensor's floor [N m], from the nominal residual
    vibration = 30.0 * sensor * np.sin(2 * np.pi * 230.0 * (t - t[0]))
    smooth = 4.0 * sensor * np.sin(np.pi * (t - t[0]) / (t[-1] - t[0])) ** 2 * np.sqrt(8 / 3)   # RMS 4 x sensor
    white = rng.normal(0.0, sensor, len(t))
    measured_with = base.values[TORQUES[0]] + vibration + smooth + white
    obj = Objective(m, base, {**noise, TORQUES[0]: {"value": float(np.std(vibration))}})   # the inflated floor
    sigma = obj.sigma[sl]
    y0 = obj.vector(base)
    obj.data = y0.copy()
    obj.data[sl] = measured_with / sigma
    r_before = obj.data - y0
    r_after = r_before.copy()                                  # elsewhere: the nominal residual (noise)
    r_after[sl] = (3.0 * smooth + white) / sigma               # the vibration reproduced, the smooth part 3x worse
    scales = floor_scales(obj.block_floors(r_after))
    assert scales[TORQUES[0]] < FLOOR_DROP
    assert scales[TORQUES[0]] * float(sigma[0]) == pytest.approx(sensor, rel=0.2)     # the sensor's floor again
    assert final_floors(obj, obj.block_floors(r_after))[TORQUES[0]] == pytest.approx(sensor, rel=0.2)
    assert all(s == 1.0 for k, s in scales.items() if k != TORQUES[0])   # elsewhere nothing changed
    lp_noise = obj.lowpass_noise()
    as_before = judged_blocks(obj, r_before, r_after, ["payload_mass"], False, lp_noise, {})
    now = judged_blocks(obj, r_before, r_after, ["payload_mass"], False, lp_noise, {}, scales=scales)
    assert TORQUES[0] not in as_before                        # within the vibration's floor: never stood out
    assert now[TORQUES[0]]["explained"] is False
    assert now[TORQUES[0]]["ratio_after"] == pytest.approx(np.sqrt(9 * 16 + 1), rel=0.2)


def test_a_fit_the_model_refuses_is_not_selected_and_the_diagnosis_goes_on(tmp_path, monkeypatch):
    """A drive whose torque reading is 1e10 N m off (a CSV without its command; a broken sensor, a unit gone wrong):
    the payload's linear step went to its bound, -100 kg, which leaves no payload, and the diagnosis ended in a
    ConfigError traceback until 2026-12-22. Such a candidate (here the payload without its robot-aware limits, as a
    user's effect that declares none) is marked as not runnable, never selected, and the verdict names the channel.
    With the payload's own limits (``fit_limits``, since 2026-12-24: above minus the nominal payload) its fit stays
    runnable, inside them, and is not selected either."""
    from delta_twin.effects.payload_mass import PayloadMassError

    synth = make_measurement(config_with(), seed=11)
    synth.tau[:, 2] += 1e10 + 10.0 * synth.t_joints
    path = write_csv(tmp_path / "runaway.csv", synth)
    d = diagnose(load_measurement(path), config_with(), candidates=RIGID)
    assert d.verdict == "unexplained" and d.selected == []
    assert [k for k, v in d.standing_out.items() if not v["explained"]] == ["TC"]
    payload = next(c for c in d.ranking if c.name == "payload_mass")
    assert not payload.unrunnable and payload.values[0] > -config_with().robot.payload_mass_kg
    with monkeypatch.context() as mp:
        mp.setattr(PayloadMassError, "fit_limits", classmethod(lambda cls, robot: {}))
        d = diagnose(load_measurement(path), config_with(), candidates=RIGID)
    assert d.verdict == "unexplained" and d.selected == []
    assert [k for k, v in d.standing_out.items() if not v["explained"]] == ["TC"]
    refused = [c for c in d.ranking if c.unrunnable]
    assert refused and all(c.name not in d.selected for c in refused)
    assert any("could not be run" in n for n in d.notes), d.notes
