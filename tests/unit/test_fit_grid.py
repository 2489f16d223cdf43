"""diagnose's grid start (twin.diagnose.fit): the line search between a grid's neighbours and
the per-parameter settings an effect declares (FitSpec)."""
import math

import numpy as np

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from delta_twin.effects import FitSpec, effect_class
from delta_twin.twin.diagnose.fit import _line_search


@settings(max_examples=60, deadline=None)
@given(truth=st.floats(min_value=260.0, max_value=3900.0), width=st.floats(min_value=0.05, max_value=2.0))
def test_the_line_search_narrows_a_grid_valley_to_a_few_percent(truth, width):
    """A valley in log scale (any width) between the best grid value's neighbours: 5 runs besides the bracket's
    (cached in a diagnosis) get within 6 % of its bottom, within 1 % where the valley is smooth on the bracket's
    scale (+-30 % wide or more; measured over 3000 cases: 5.7 % and 0.98 % at worst; golden-section's 4 runs
    gave 13 %), and never move off a better point."""
    grid = (250.0, 500.0, 1000.0, 2000.0, 4000.0)
    f = lambda x: 1.0 - math.exp(-((math.log(x) - math.log(truth)) / width) ** 2)   # noqa: E731
    best = min(grid, key=f)
    i = grid.index(best)
    if i in (0, len(grid) - 1):
        return                                      # at the grid's end: not refined (fit.grid_start)
    lo, hi = grid[i - 1], grid[i + 1]
    calls = []
    x = _line_search(lambda v: calls.append(v) or f(v), lo, hi, best, f(best), 5)
    new = [v for v in calls if v not in (lo, best, hi)]
    assert len(new) <= 5 and all(lo < v < hi for v in new)
    assert f(x) <= f(best)
    assert abs(math.log(x / truth)) <= math.log(1.06 if width < 0.3 else 1.01)


def test_the_line_search_runs_nothing_without_a_valley():
    """Where the best point is not below both ends (no bracket: an end not on the grid, such as half the best,
    came out better), nothing new is run and the best end is taken."""
    calls = []
    assert _line_search(lambda v: calls.append(v) or -v, 1.0, 4.0, 2.0, -2.0, 5) == 4.0
    assert set(calls) <= {1.0, 2.0, 4.0}


def test_the_clearance_fits_its_preload_from_a_grid_that_includes_rattling():
    spec = FitSpec.of(effect_class("clearance"))
    assert spec.parameters == ("clearance_m", "preload_N")
    assert spec.grid["preload_N"][0] == 0.0 and spec.grid_refine["preload_N"] > 0
    assert spec.grid_channels == ("r_P",)
    assert spec.step_of("preload_N") == 0.005 and spec.step_of("clearance_m") == 0.005   # inside the rocking's valley
    assert FitSpec.of(effect_class("flexibility")).step_of("compliance_scale") == pytest.approx(0.02)


def test_flexibility_declares_its_stated_form_and_groups_keep_an_analysis_only_when_all_ask_for_it():
    """The second form (twin.diagnose.search.try_stated_forms): flexibility tries its rods stretching as stated,
    on the linearised path; a group's runs take an analysis only where every effect of it asks for the same."""
    from delta_twin.twin.diagnose.runner import merge_simulation

    flex = FitSpec.of(effect_class("flexibility"))
    assert flex.try_stated == {"axial_compliance_scale": 1.0}
    assert set(flex.try_stated) <= set(flex.when_stated)
    assert flex.try_stated_simulation == {"analysis": "linearised"}
    second = FitSpec(flex.parameters, simulation={**flex.simulation, **flex.try_stated_simulation})
    clearance = FitSpec.of(effect_class("clearance"))
    assert merge_simulation([second])["analysis"] == "linearised"
    assert "analysis" not in merge_simulation([second, clearance])        # the linearised path has no clearance
    assert merge_simulation([second, second])["analysis"] == "linearised"
    assert merge_simulation([second, clearance])["rtol"] == max(flex.simulation["rtol"],
                                                                clearance.simulation.get("rtol", 0.0))


def test_a_second_form_starts_from_the_first_fit_with_the_stated_part_scaled_by_its_own_start(reference_cfg):
    """search.candidate_at serves both forms: the first from config's start values (the stretch left off, not
    fitted), the second from the first form's fitted values plus the stated part, each scaled by its start."""
    from delta_twin.twin.diagnose.search import candidate_at, make_candidate

    cls = effect_class("flexibility")
    notes = []
    first = make_candidate("flexibility", cls, reference_cfg, notes)
    assert first is not None and "axial_compliance_scale" not in first.fitted
    assert first.theta0 == pytest.approx(1.0)                 # every start value is its own scale
    first.theta = first.theta0 * 1.3                          # as if fitted 30 % above the start values
    extra = FitSpec.of(cls).try_stated
    second = candidate_at("flexibility", cls, first.spec, {**first.parameters(), **extra},
                          first.fitted + tuple(extra))
    assert second.fitted[-1] == "axial_compliance_scale"
    assert second.theta0 == pytest.approx(1.0)
    assert second.scale[:-1] == pytest.approx(first.scale * 1.3)
    assert second.scale[-1] == extra["axial_compliance_scale"]
    assert first.params["axial_compliance_scale"] == 0.0      # the first form's own parameters untouched


def test_a_second_form_fitted_again_on_its_full_analysis_restarts_what_the_fast_fit_bends(reference_cfg):
    """search.restart_values: the fast (condensed) fit's compliances are kept, the damping it bent to make up for
    what it leaves out restarts from the first form's start value."""
    from delta_twin.twin.diagnose.search import candidate_at, make_candidate, restart_values

    cls = effect_class("flexibility")
    first = make_candidate("flexibility", cls, reference_cfg, [])
    first.theta = first.theta0.copy()                         # the first form's fit, at its start
    spec = FitSpec.of(cls)
    assert spec.try_stated_keep == ("compliance_scale", "axial_compliance_scale")
    second = candidate_at("flexibility", cls, first.spec, {**first.parameters(), **spec.try_stated},
                          first.fitted + tuple(spec.try_stated))
    second.theta = second.theta0 * np.array([1.4 if n != "damping_ratio" else 0.4 for n in second.fitted])
    values = restart_values(first, second)
    fitted = second.parameters()
    assert values["compliance_scale"] == fitted["compliance_scale"] == pytest.approx(1.4 * first.params["compliance_scale"])
    assert values["axial_compliance_scale"] == pytest.approx(1.4 * spec.try_stated["axial_compliance_scale"])
    assert values["damping_ratio"] == first.params["damping_ratio"] != fitted["damping_ratio"]


def test_stretching_forms_take_the_resolution_their_stretch_needs(reference_cfg):
    """FitSpec.at_stated_resolution (flexibility's fit_stated_resolution): a form whose rods stretch, stated by the
    model or tried by diagnose, is fitted with 8 segments and 2 axial springs where the model's rods are coarser; the
    axially rigid form, and a model with 8 segments or more, keep the model's; the notes say where it changed."""
    from delta_twin.twin.diagnose.search import candidate_at, make_candidate

    cls = effect_class("flexibility")
    spec = FitSpec.of(cls)
    assert spec.stated_resolution == {"segments": 8.0, "axial_segments": 2.0}
    rigid = {"segments": 4, "axial_segments": 0, "axial_compliance_scale": 0.0}
    assert spec.at_stated_resolution(rigid) == rigid
    assert spec.at_stated_resolution({**rigid, "axial_compliance_scale": 1.0}) == {
        "segments": 8.0, "axial_segments": 2.0, "axial_compliance_scale": 1.0}
    fine = {"segments": 12, "axial_segments": 0, "axial_compliance_scale": 1.0}
    assert spec.at_stated_resolution(fine) == fine
    assert FitSpec.of(effect_class("friction")).at_stated_resolution({"ball_radius_m": 1e-3}) == {"ball_radius_m": 1e-3}

    notes = []
    first = make_candidate("flexibility", cls, reference_cfg, notes)              # the default: axially rigid rods
    assert first.params["segments"] == 4 and notes == []
    stated = reference_cfg.with_effects({"flexibility": {"axial_compliance_scale": 1.0}})
    model_stated = make_candidate("flexibility", cls, stated, notes)
    assert (model_stated.params["segments"], model_stated.params["axial_segments"]) == (8, 2)
    assert "axial_compliance_scale" in model_stated.fitted and "segments" not in model_stated.fitted
    assert notes == ["flexibility: fitted at segments 8 (the model's 4), axial_segments 2 (the model's 0) "
                     "(the resolution its stated part needs)"]
    cls(model_stated.params)                                                      # a valid effect as built
    finer = make_candidate("flexibility", cls, reference_cfg.with_effects(
        {"flexibility": {"axial_compliance_scale": 1.0, "segments": 10}}), notes)
    assert finer.params["segments"] == 10 and len(notes) == 1
    first.theta = first.theta0.copy()                         # the first form's fit, at its start
    second = candidate_at("flexibility", cls, first.spec, spec.at_stated_resolution(
        {**first.parameters(), **spec.try_stated}), first.fitted + tuple(spec.try_stated))
    assert second.params["segments"] == 8 and first.params["segments"] == 4


def test_a_payload_fit_is_bounded_by_the_robots_payload(reference_cfg):
    """fit_limits: the payload's error may not leave the robot without a payload (its config refuses that), so its fit's
    lower bound is minus the nominal payload, not the Parameter's -100 kg; other effects keep their Parameter ranges."""
    from delta_twin.effects.base import ModelSpec
    from delta_twin.twin.diagnose.fit import bounds, linear_step
    from delta_twin.twin.diagnose.search import make_candidate

    payload = make_candidate("payload_mass", effect_class("payload_mass"), reference_cfg, [])
    lo, hi = payload.bounds
    assert lo[0] * payload.scale[0] == pytest.approx(-reference_cfg.robot.payload_mass_kg + 1e-6, abs=1e-12)
    assert hi[0] * payload.scale[0] == pytest.approx(100.0)
    # a step that would take it to -40 kg stops there
    J = np.ones((3, 1))
    u = linear_step(np.full(3, -40.0 / payload.scale[0]), J, payload.theta0 * 0, payload.bounds)
    assert u[0] * payload.scale[0] == pytest.approx(-reference_cfg.robot.payload_mass_kg + 1e-6)
    effect_class("payload_mass")({"mass_error_kg": u[0] * payload.scale[0]}).configure(ModelSpec(reference_cfg.robot))
    friction = make_candidate("friction", effect_class("friction"), reference_cfg, [])
    assert friction.spec.limits == {}
    np.testing.assert_array_equal(friction.bounds[0], bounds(effect_class("friction"), friction.fitted, friction.scale)[0])
