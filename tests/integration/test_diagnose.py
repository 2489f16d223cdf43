"""diagnose on hidden effects: measurements made by the plant with an effect the model under test lacks.

Noise as issue 4 asks (synthetic.Noise): torques 0.2 N m RMS, tracker 10 um, encoders quantised
to 2^-19 rev. The fast tests try the four rigid-body candidates (their runs take about a second);
the tests marked ``slow`` try the whole library, clearance and flexibility included (they run by
default; `pytest -m "not slow"` skips them in a quick local loop).
"""
import argparse
import dataclasses
import json
import sys
import textwrap

import numpy as np
import pytest
import yaml

import delta_twin.effects
import delta_twin.twin.diagnose
from delta_twin.core.contract import AXES, CHANNELS, PAPER_CHANNELS, VECTOR_CHANNELS
from delta_twin.twin.compare import compare
from delta_twin.io.config import config_dir, load_config
from delta_twin.twin.diagnose import diagnose, overlay_document, write_outputs, write_overlay
from delta_twin.effects import Effect, FitSpec, Parameter, available_effects, builtin_effects, effect_class
from delta_twin.effects.base import EFFECTS, register
from delta_twin.core.errors import ConfigError, DeltaTwinError
from delta_twin.io.measurement import load_measurement
from delta_twin.testing.synthetic import config_with, make_measurement, write_bag
from delta_twin.cli.twin import add_diagnose_parser

pytestmark = pytest.mark.filterwarnings("ignore::delta_twin.io.measurement.MeasurementWarning")
RIGID = ["friction", "payload_mass", "motor_viscous_friction", "motor_coulomb_friction"]
TORQUES = tuple(c for c in PAPER_CHANNELS if c not in VECTOR_CHANNELS)      # TA, TB, TC: one per arm
POSITION = VECTOR_CHANNELS[0]                                                 # r_P
JSON_KEYS = {"noise_floor", "residual_rms_before", "residual_rms_final", "ranking", "selected", "verdict",
             "standing_out", "plant_runs", "noise_floor_final"}               # issue 9: added, none renamed
RUNS: dict = {}               # plant runs shared by the diagnoses (same command and stamps)


def measure(tmp_path, effects, seed=11, simulation=None):
    synth = make_measurement(config_with(effects=effects, simulation=simulation), seed=seed)
    return load_measurement(write_bag(tmp_path / "rec", synth)), synth


def fallen(d, channel):
    """Issue 4 item 7: the residual RMS fell by >= 80 % or to within 1.5 x the noise floor."""
    before, after, floor = d.residual_rms_before[channel], d.residual_rms_final[channel], d.noise_floor[channel]
    return after <= 0.2 * before or after <= 1.5 * floor


@pytest.mark.parametrize("effect, parameter, value", [
    ("friction", "ball_radius_m", 1.0e-3),                 # the paper's S1 (0.5 N m peak on T_A)
    ("friction", "ball_radius_m", 0.4e-3),                 # well below: peaks at the noise level
    ("payload_mass", "mass_error_kg", 0.05),               # 1 % of the 5 kg payload
    ("motor_viscous_friction", "viscous_N_m_s", 0.05),
    ("motor_coulomb_friction", "coulomb_N_m", 0.3),
])
def test_each_rigid_effect_alone_is_ranked_first_and_fitted(tmp_path, effect, parameter, value):
    m, _ = measure(tmp_path, {effect: {parameter: value}})
    d = diagnose(m, config_with(), candidates=RIGID, run_cache=RUNS)
    assert d.ranking[0].name == effect
    assert d.selected == [effect]
    assert d.verdict == "explained"
    fit = d.as_json()["ranking"][0]
    assert fit["parameters"][parameter] == pytest.approx(value, rel=0.2)
    assert 0 < fit["uncertainty"][parameter] < 0.15 * value
    assert abs(fit["parameters"][parameter] - value) < 3 * fit["uncertainty"][parameter]
    for ch in TORQUES:                         # where these effects act (the motion is prescribed)
        assert fallen(d, ch), ch


def test_a_pair_is_found_in_two_greedy_steps(tmp_path):
    m, _ = measure(tmp_path, {"payload_mass": {"mass_error_kg": 0.05}, "motor_coulomb_friction": {"coulomb_N_m": 0.3}})
    d = diagnose(m, config_with(), candidates=RIGID, run_cache=RUNS)
    assert d.selected == ["payload_mass", "motor_coulomb_friction"]
    assert [label for label, _ in d.ladder] == ["ideal model", "+ payload_mass", "+ motor_coulomb_friction"]
    assert d.selected_parameters["payload_mass"]["mass_error_kg"] == pytest.approx(0.05, rel=0.2)
    assert d.selected_parameters["motor_coulomb_friction"]["coulomb_N_m"] == pytest.approx(0.3, rel=0.2)
    assert d.verdict == "explained"
    for ch in TORQUES:
        assert fallen(d, ch)
        assert d.ladder[2][1][ch] < d.ladder[1][1][ch] < d.ladder[0][1][ch]


@pytest.fixture
def harness_outside_the_library():
    """An effect the library does not have (a spring on each motor), removed again before diagnose."""
    @register
    class HiddenHarness(Effect):
        name = "hidden_harness"
        parameters = (Parameter("k_N_m_rad", "N m/rad", 0.0),)

        def generalized_force(self, state):
            f = np.zeros(len(state.v))
            f[state.model.motor_v] = -self.params["k_N_m_rad"] * state.q[state.model.motor_v]
            return f
    yield "hidden_harness"
    EFFECTS.pop("hidden_harness", None)


def test_an_effect_outside_the_library_is_unexplained(tmp_path, harness_outside_the_library):
    synth = make_measurement(config_with(effects={harness_outside_the_library: {"k_N_m_rad": 3.0}}), seed=11)
    EFFECTS.pop(harness_outside_the_library)
    m = load_measurement(write_bag(tmp_path / "rec", synth))
    d = diagnose(m, config_with(), candidates=RIGID, run_cache=RUNS)
    assert d.verdict == "unexplained"
    assert "position" in d.correlations["summary"]
    corr = d.correlations["channels"]
    assert max(abs(corr[TORQUES[0]]["position"]), abs(corr[TORQUES[2]]["position"])) > 0.5


def test_outputs_json_overlay_and_the_error_falls(tmp_path):
    m, _ = measure(tmp_path, {"motor_viscous_friction": {"viscous_N_m_s": 0.05}})
    cfg = config_with()
    d = diagnose(m, cfg, candidates=RIGID, run_cache=RUNS)
    paths = write_outputs(d, m, cfg, tmp_path / "diag")
    doc = json.loads(paths["json"].read_text())
    assert set(doc) == JSON_KEYS
    assert set(doc["noise_floor"]) == set(doc["residual_rms_before"]) == set(doc["residual_rms_final"]) == set(CHANNELS)
    assert len(CHANNELS) == 9
    # the floors re-estimated from the final model's residual: a rigid effect's model error is smooth, so they are
    # the nominal model's to within the estimate's scatter
    for ch, floor in doc["noise_floor_final"].items():
        assert floor == pytest.approx(doc["noise_floor"][ch], rel=0.25), ch
    assert [r["effect"] for r in doc["ranking"]][0] == "motor_viscous_friction" and len(doc["ranking"]) == 4
    for r in doc["ranking"]:
        assert set(r) == {"effect", "parameters", "uncertainty", "criterion", "residual_rms_after", "plant_runs",
                          "verified"}
    # what each candidate cost (issue 9, item 7: runs made, not found in the run cache these tests share): they
    # add up to at most the diagnosis' (its nominal run besides), and the report's ranking says so
    assert all(isinstance(r["plant_runs"], int) and r["plant_runs"] >= 0 for r in doc["ranking"])
    assert sum(r["plant_runs"] for r in doc["ranking"]) <= doc["plant_runs"] == d.runs
    assert "| plant runs |" in paths["report"].read_text()
    crit = [r["criterion"] for r in doc["ranking"]]
    assert crit == sorted(crit)
    assert doc["selected"] == ["motor_viscous_friction"] and doc["verdict"] == "explained"
    assert (tmp_path / "diag" / "ladder.png").stat().st_size > 1000
    assert "## Ladder" in paths["report"].read_text() and "| noise floor, final residual |" in paths["report"].read_text()
    # --apply: an overlay that compare stacks; the error falls
    overlay = write_overlay(tmp_path / "fitted.yaml", d, "rec")
    data = yaml.safe_load(overlay.read_text())
    assert data["effects"]["motor_viscous_friction"]["viscous_N_m_s"] == pytest.approx(0.05, rel=0.2)
    assert "plugins" not in data
    # a built-in effect needs no plugins line, even when the model loaded some
    assert "plugins" not in yaml.safe_load(overlay_document(dataclasses.replace(d, plugins=["my.py"]), "rec"))
    before = compare(m, load_config())
    after = compare(m, load_config([overlay]))
    ta = TORQUES[0]
    assert after.channels[ta].rms < 0.8 * before.channels[ta].rms
    assert after.channels[ta].rms < 1.25 * after.channels[ta].noise_floor
    with pytest.raises(ConfigError, match="would overwrite"):
        write_overlay(config_dir() / "robot.yaml", d, "rec")


def test_cli(tmp_path, capsys):
    m, synth = measure(tmp_path, {"motor_coulomb_friction": {"coulomb_N_m": 0.3}})
    parser = argparse.ArgumentParser(prog="delta-twin")
    add_diagnose_parser(parser.add_subparsers(dest="command"))
    model = tmp_path / "model.yaml"
    model.write_text("simulation: {settle_s: 0.0}\n")
    args = parser.parse_args(["diagnose", str(tmp_path / "rec"), "--model", str(model), "--out", str(tmp_path / "d"),
                              "--apply", str(tmp_path / "fit.yaml"), "--effects", "motor_coulomb_friction,payload_mass",
                              "--quiet"])
    assert args.func(args) == 0
    out = capsys.readouterr().out
    assert "selected: motor_coulomb_friction; verdict: explained" in out
    assert yaml.safe_load((tmp_path / "fit.yaml").read_text())["effects"]["motor_coulomb_friction"]["coulomb_N_m"] \
        == pytest.approx(0.3, rel=0.2)
    assert model.read_text() == "simulation: {settle_s: 0.0}\n"       # the user's config untouched
    bad = parser.parse_args(["diagnose", str(tmp_path / "rec"), "--out", str(tmp_path / "d2"), "--effects", "nope"])
    with pytest.raises(DeltaTwinError, match="unknown candidate effect"):
        bad.func(bad)


# -- fit settings and registration: built-ins as a user's effect ------------------------------------
def test_every_builtin_effect_declares_its_fit_settings_on_its_class():
    """One mechanism: diagnose reads FitSpec.of(class); the built-ins declare fit_* like a user's effect."""
    builtins = builtin_effects()
    assert set(builtins) == {"clearance", "flexibility", "friction", "payload_mass", "motor_viscous_friction",
                             "motor_coulomb_friction", "encoder_offset", "encoder_gain"}
    assert not hasattr(delta_twin.twin.diagnose, "FIT_TABLE")          # no second table in diagnose
    for name, cls in builtins.items():
        assert "fit_parameters" in vars(cls), name
        spec = FitSpec.of(cls)
        numeric = {p.name for p in cls.parameters if p.choices is None}
        assert spec.parameters == tuple(cls.fit_parameters) and set(spec.parameters) <= numeric, name
        assert set(spec.null) <= set(spec.parameters) and set(spec.start) <= numeric, name
        assert spec.start == getattr(cls, "fit_start", {}) and spec.null == getattr(cls, "fit_null", {}), name
        assert spec.simulation == getattr(cls, "fit_simulation", {}), name
        assert spec.chaotic == getattr(cls, "fit_chaotic", False), name
        # issue 9: each built-in states the smallest size worth reporting
        assert "fit_significant" in vars(cls), name
        assert spec.significant == getattr(cls, "fit_significant") and set(spec.significant) <= set(spec.parameters)
        assert all(v > 0 for v in spec.significant.values()), name
        assert spec.significant, name
    assert FitSpec.of(builtins["clearance"]).chaotic and not FitSpec.of(builtins["friction"]).chaotic
    # what an effect's own model may leave, formatted with its parameters (the rods' discretisation)
    hint = FitSpec.of(builtins["flexibility"]).unexplained_hint
    assert hint.format(**config_with().effect_parameters("flexibility")).startswith(
        "the rods are 4 rigid elements each (flexibility.segments), whose modes above the second bending pair sit low")
    assert FitSpec.of(builtins["friction"]).unexplained_hint == ""

    class Undeclared(Effect):           # without fit_* attributes: every numeric parameter, from config
        name = "undeclared"
        parameters = (Parameter("k_N_m_rad", "N m/rad", 0.0), Parameter("law", "-", choices=("a", "b")))

        def generalized_force(self, state):
            return np.zeros(len(state.v))
    assert FitSpec.of(Undeclared) == FitSpec(("k_N_m_rad",))
    assert FitSpec.of(Undeclared).significant == {} and not FitSpec.of(Undeclared).negligible({"k_N_m_rad": 1e-30})
    assert not hasattr(delta_twin.effects.base, "BUILTIN_MODULES")


def test_an_effect_module_added_to_the_package_is_found_like_a_users(tmp_path, monkeypatch):
    """Adding a built-in effect is one file in delta_twin/effects/ (+ config): no list, no reinstall."""
    (tmp_path / "extra_spring.py").write_text(textwrap.dedent('''\
        import numpy as np

        from delta_twin.effects import Effect, Parameter, register


        @register
        class ExtraSpring(Effect):
            name = "extra_spring"
            parameters = (Parameter("k_N_m_rad", "N m/rad", 0.0),)
            fit_start = {"k_N_m_rad": 1.0}

            def generalized_force(self, state):
                return np.zeros(len(state.v))
        '''))
    try:
        with monkeypatch.context() as mp:
            mp.setattr(delta_twin.effects, "__path__", [*delta_twin.effects.__path__, str(tmp_path)])
            assert effect_class("extra_spring").__module__ == "delta_twin.effects.extra_spring"
            assert "extra_spring" in builtin_effects() and "extra_spring" in available_effects()
            assert FitSpec.of(effect_class("extra_spring")) == FitSpec(("k_N_m_rad",), start={"k_N_m_rad": 1.0})
    finally:
        EFFECTS.pop("extra_spring", None)
        sys.modules.pop("delta_twin.effects.extra_spring", None)
    assert "extra_spring" not in available_effects()


def test_softer_rods_are_found_with_their_stiffness_and_damping(tmp_path):
    """Issue 9 item 3: rods 30 % softer than stated (stiffness 0.7, compliance 1 / 0.7) and twice the damping;
    the model's rods are rigid. diagnose names flexibility and fits both, with their uncertainties."""
    stiffness, zeta = 0.7, 0.02
    m, _ = measure(tmp_path, {"flexibility": {"compliance_scale": 1 / stiffness, "damping_ratio": zeta}})
    d = diagnose(m, config_with(), candidates=["flexibility", *RIGID], run_cache=RUNS)
    assert d.ranking[0].name == "flexibility" and d.selected == ["flexibility"]
    assert d.verdict == "explained"
    fit = d.as_json()["ranking"][0]
    c, dc = fit["parameters"]["compliance_scale"], fit["uncertainty"]["compliance_scale"]
    assert 1 / c == pytest.approx(stiffness, rel=0.2)
    assert fit["parameters"]["damping_ratio"] == pytest.approx(zeta, rel=0.2)
    for name, value in fit["parameters"].items():
        sigma = fit["uncertainty"][name]
        assert 0 < sigma < 0.1 * value, name
    assert abs(c - 1 / stiffness) < 0.05 * c and dc < 0.05 * c
    for ch in TORQUES:
        assert fallen(d, ch), ch


# -- the whole library, clearance and flexibility included -------------------------------------------
@pytest.mark.slow
def test_flexibility_hidden_whole_library(tmp_path):
    m, _ = measure(tmp_path, {"flexibility": {"damping_ratio": 0.02}})
    d = diagnose(m, config_with(), run_cache=RUNS)
    assert d.ranking[0].name == "flexibility" and d.selected == ["flexibility"]
    assert d.as_json()["ranking"][0]["parameters"]["damping_ratio"] == pytest.approx(0.02, rel=0.2)
    assert d.verdict == "explained"
    for ch in TORQUES:
        assert fallen(d, ch)


@pytest.mark.slow
def test_clearance_hidden_whole_library(tmp_path):
    """Impacts are chaotic: what is compared is the low-passed residual (offset, levels). The recording is made
    by the reference path (Pinocchio, integrated in Python), the twin's candidates by the compiled one: data the
    twin did not make. (Made by the compiled path too, the same case's rattling differs after the first impacts,
    and a_P.y's low-passed level then lands outside the level rule's factor 1.5: "unexplained", with a spurious
    payload error; the verdict on rattling clearance depends on the realisation of the impacts, issue 9.)"""
    m, _ = measure(tmp_path, {"clearance": {"clearance_m": 0.15e-3}},
                   simulation={"rtol": 1e-5, "atol": 1e-8, "analysis": "dynamic"})
    d = diagnose(m, config_with(), run_cache=RUNS)
    assert d.ranking[0].name == "clearance" and d.selected[0] == "clearance"
    assert d.as_json()["ranking"][0]["parameters"]["clearance_m"] == pytest.approx(0.15e-3, rel=0.2)
    before, after = d.ladder_lowpass[0][1], d.ladder_lowpass[1][1]
    for axis in (f"{POSITION}.{a}" for a in AXES):    # the position offset is reproduced
        assert after[axis] <= 0.2 * before[axis] or after[axis] <= 1.5 * d.noise_lowpass[axis]
    # and believed: the motor angles (at their noise, an encoder's quantisation constant at rest) do not stand
    # out low-passed (they did, and the verdict was "unexplained" on the model's own clearance)
    assert d.verdict == "explained", d.as_json()["standing_out"]
    assert not any(k.startswith("q_") for k in d.standing_out)


@pytest.mark.slow
@pytest.mark.parametrize("realisation", [1, 2, 3])
def test_rattling_clearance_alone_is_selected_alone_over_realisations(tmp_path, realisation):
    """Issue 9: one verdict over the realisations of the robot's impacts (each recording's rtol changed by 1 %
    more, made by the compiled path). Measured 2026-12-21 (AMD EPYC; another CPU rounds to other realisations):
    without the realisation spread rule, realisations 2 and 3 selected a payload error too (-0.51 +- 3.0 kg,
    +0.37 +- 4.0 kg), fitted to the low-passed difference two realisations leave; with it, clearance alone in
    all five tried (0 to 4), "explained", its gap within 5 %. The gap's 1-sigma: 0.2-0.5 um until 2026-12-21 (the
    low-passed samples counted as independent), 10x below the realisations' scatter (3.2 um sd over five); counted
    by their autocorrelation time, 1.3-3.6 um. Measured over eight realisations (these three: 0.14809 +- 0.00218,
    0.14618 +- 0.00323, 0.15719 +- 0.00253 mm) the error's RMS is 1.6 sigma: still somewhat small, not 10x."""
    m, _ = measure(tmp_path, {"clearance": {"clearance_m": 0.15e-3}},
                   simulation={"rtol": 1e-5 * (1 + 0.01 * realisation), "atol": 1e-8, "analysis": "compiled"})
    d = diagnose(m, config_with(), run_cache=RUNS)
    assert d.selected == ["clearance"], d.notes
    gap = d.as_json()["ranking"][0]["parameters"]["clearance_m"]
    assert gap == pytest.approx(0.15e-3, rel=0.1)
    assert d.verdict == "explained", d.as_json()["standing_out"]
    # the gap's 1-sigma counts the low-passed samples by their correlation: the realisations' own scatter
    sigma = d.selected_uncertainty["clearance"]["clearance_m"]
    print(f"realisation {realisation}: {gap * 1e3:.5f} mm +- {sigma * 1e3:.5f} mm")
    assert abs(gap - 0.15e-3) < 4 * sigma


def diagnose_held(tmp_path, law):
    """A recording of clearance ``law`` (held balls: a preload) diagnosed over clearance, friction and payload:
    (the diagnosis, its first-ranked fit as diagnosis.json gives it)."""
    m, _ = measure(tmp_path, {"clearance": law}, simulation={"rtol": 1e-5, "atol": 1e-8})
    d = diagnose(m, config_with(), candidates=["clearance", "friction", "payload_mass"], run_cache=RUNS)
    return d, d.as_json()["ranking"][0]


@pytest.mark.slow
def test_preloaded_clearance_hidden_is_fitted_with_its_preload(tmp_path):
    """Issue 9: joints held closed by a preload (the balls stay on their walls, the platform rocks in its gaps):
    the candidate fits the preload with the gap, so it does not rattle where the robot does not. Off the
    preload grid (700 N between its 500 N and 1 kN) and off the gap's start (0.12 mm against 0.1 mm)."""
    d, fit = diagnose_held(tmp_path, {"clearance_m": 0.12e-3, "preload_N": 700.0})
    assert d.selected == ["clearance"] and d.verdict == "explained", d.as_json()["standing_out"]
    assert fit["parameters"]["clearance_m"] == pytest.approx(0.12e-3, rel=0.2)
    assert fit["parameters"]["preload_N"] == pytest.approx(700.0, rel=0.2)      # held: not the rattling 0
    assert any("(held)" in n for n in d.notes)            # and the fitted balls never leave their walls
    before, after = d.ladder_lowpass[0][1], d.ladder_lowpass[-1][1]
    for ch in TORQUES:
        # the torque residual falls (it rose with a rattling fit): low-passed by half at least; as measured by
        # 80 % at least (measured 2026-12-21: 0.1200 mm and 700.1 N found, TA 159 -> 0.38 N m RMS; before, with
        # the grid scored at 50 Hz: 0.116 mm and 755 N, TB 74 -> 51 N m, the rocking partly out of phase)
        assert after[ch] < 0.5 * before[ch], ch
        assert d.residual_rms_final[ch] < 0.2 * d.residual_rms_before[ch], ch


@pytest.mark.slow
def test_a_small_gap_with_a_stiff_preload_is_found_off_the_ridge(tmp_path):
    """Issue 9: gap and preload trade along a ridge (the balls' quasi-static place is nearly the same for a larger gap
    and a stiffer preload); only the rocking at 50 Hz tells them apart. 0.08 mm / 1.4 kN, far below the gap's start
    (0.1 mm): until 2026-12-21 the fit ended on the ridge at 0.120 mm and 2214 N, the torques 17-32 % down,
    "unexplained"; the fine grid from 0.6 x the coarse bottom finds 0.0797 mm and 1388 N, the torques 97 % down."""
    d, fit = diagnose_held(tmp_path, {"clearance_m": 0.08e-3, "preload_N": 1400.0})
    assert d.selected == ["clearance"] and d.verdict == "explained", d.as_json()["standing_out"]
    assert fit["parameters"]["clearance_m"] == pytest.approx(0.08e-3, rel=0.05)
    assert fit["parameters"]["preload_N"] == pytest.approx(1400.0, rel=0.05)
    for ch in TORQUES:
        assert d.residual_rms_final[ch] < 0.1 * d.residual_rms_before[ch], ch


@pytest.mark.slow
def test_preloaded_clearance_of_another_contact_law_is_found_with_its_gap_and_preload(tmp_path):
    """Issue 9 item 5, a contact law other than the candidate's: the robot's balls press on their walls by
    ADAMS' IMPACT law (exponent 2.2, a damping that ramps in over 0.1 mm; its stiffness CHOSEN to carry 1 kN
    at the same 3.5 um as the steel Hertz law, so that only the form differs), the candidate has Hertz with
    Hunt-Crossley damping (exponent 1.5). Measured 2026-12-21: 0.1186 mm and 694 N for 0.12 mm and 700 N (on
    2026-12-20, before the grid was scored at 10 Hz: 0.105 mm and 603 N), the low-passed tool point down 97-99 %;
    the torques' rocking (60-110 Hz) partly out of phase, their residual RMS TA 183 -> 95, TB 117 -> 93,
    TC 161 -> 44 N m. The fitted balls stay on their walls, so the verdict judges the torques as they are, not by
    the level of impacts (verdict.py): "unexplained", TB at 1.7 x its floor (until 2026-12-21 "explained" by
    that level). With exponent 2.0 instead (2026-12-20): 0.115 mm and 742 N, the torques down 21-61 %."""
    law = {"clearance_m": 0.12e-3, "preload_N": 700.0, "contact_law": "adams_impact",
           "impact_stiffness_N_m_e": 1.0e15, "impact_exponent": 2.2}
    d, fit = diagnose_held(tmp_path, law)
    assert d.selected == ["clearance"]
    assert fit["parameters"]["clearance_m"] == pytest.approx(0.12e-3, rel=0.2)
    assert fit["parameters"]["preload_N"] == pytest.approx(700.0, rel=0.2)
    assert any("(held)" in n for n in d.notes)            # the fitted balls never leave their walls
    before, after = d.ladder_lowpass[0][1], d.ladder_lowpass[-1][1]
    for axis in (f"{POSITION}.{a}" for a in AXES):
        assert after[axis] <= 0.2 * before[axis], axis
