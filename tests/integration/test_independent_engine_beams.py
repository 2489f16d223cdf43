"""Flexible rods as real beams (issue 9 item 3, the flexible case of item 6): the independent engine's
rods are Exudyn ANCF cables (nonlinear beams that bend *and* stretch, Kelvin-Voigt material damping),
ours are rigid finite elements that bend and, where asked (``axial_compliance_scale`` > 0), stretch
(effects/flexibility.py).

What holds, and is asserted here:

* on S2 the two agree in size: torque deviations from the rigid run of the same order and frequency;
  the engine's tool point sits further off, by the rods' quasi-static stretch under their forces
  (EA / L with the rigid robot's rod forces), which our axially rigid rods (the default,
  ``axial_compliance_scale`` 0) cannot give; with the engine's stretching stiffened tenfold the torques
  agree to a few per cent;
* with our rods stretching as stated (``axial_compliance_scale`` 1: a prismatic spring E A / l at every
  RFE joint, integrated plant) the two agree: torques within 1.1-4.1 N m of deviations of 44-65 N m
  (bending only: 12-24 N m), P within 0.9-1.3 um of deviations of 61-125 um (bending only: 56-119 um);
  the stretching is not only the quasi-static offset of P: it shifts the rods' 33 Hz ringing, whence the
  torques (our own plant: 3-12 N m between c_a = 0 and 1); the axial scale fitted to the engine's P by
  one sensitivity run: 0.994 for its beams as stated, 0.094 for beams 10 x stiffer axially (0.1);
* diagnose (rigid model, flexibility among the candidates) names flexibility and fits the rods'
  stiffness within a few per cent, from a bag and from a CSV; the residual that leaves is the stretch (r_P's
  is the quasi-static stretch estimate), so it tries the rods stretching as stated, first on the condensed
  linearised path, then on the integrated model, with 8 segments and 2 axial springs per rod (the resolution the
  stretching needs: effects.flexibility's fit_stated_resolution): both stiffnesses within 2 %, every channel
  explained, P's acceleration included; on the engine
  with its stretching stiffened tenfold the same diagnosis explains the torques and r_P (at most the
  platform's acceleration, with a tenth of the stretching left, stands out still), stiffness and
  damping ratio within 20 %;
* with a model that states stretching rods (``axial_compliance_scale`` 1 in its effects.flexibility),
  diagnose fits the axial compliance too (at that resolution): on the beams 30 % softer, bending stiffness 0.7005
  and axial stiffness 0.709 (truth 0.7 for both), verdict "explained", every channel, from a bag and from a CSV.
"""
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))          # tests/: the engines package

from engines.exudyn_delta import Effects, Motion, record  # noqa: E402

from delta_twin.core.trajectory import JointCommand  # noqa: E402
from delta_twin.io.config import config_dir, load_config  # noqa: E402
from delta_twin.io.measurement import load_measurement  # noqa: E402
from delta_twin.plant.loop import Plant  # noqa: E402
from delta_twin.testing.synthetic import write_bag, write_csv  # noqa: E402
from delta_twin.twin.diagnose import diagnose  # noqa: E402

pytestmark = pytest.mark.filterwarnings("ignore::delta_twin.io.measurement.MeasurementWarning")
CANDIDATES = ["flexibility", "friction", "payload_mass", "motor_viscous_friction", "motor_coulomb_friction",
              "encoder_offset"]
TORQUES = ("TA", "TB", "TC")
T_JOINT = np.arange(0, 221) * 1e-3                 # the 1 kHz joint stamps of the 0.22 s record [s]
BEAMS = Effects(rod_elements=4)                    # the rods as config/robot.yaml states them, as beams
STIFF_AXIAL = Effects(rod_elements=4, rod_axial_scale=10.0)   # a probe: stretching 10 x stiffer, bending as stated
SOFT = Effects(rod_elements=4, rod_stiffness_scale=0.7)       # rods 30 % softer (bending and stretching)
STIFF = Effects(rod_elements=4, rod_stiffness_scale=1.4)      # rods 1.4 times stiffer (bending and stretching)
RUNS: dict = {}


def _ours(cfg, t, scenario=None):
    command = JointCommand(t, *Motion().at(t))
    model = load_config([config_dir() / "scenarios" / f"{scenario}.yaml"]) if scenario else cfg
    return Plant.from_config(model).run(command, t_out=t)


def rod_stretch_offset(cfg, t) -> np.ndarray:
    """(N, 3) [m]: how far P moves when the six rods stretch quasi-statically under the rigid robot's rod
    forces, delta_L = N L / (E A): u_i . (dP + dtheta x s_i) = delta_L_i over the six rods (u_i the rod's
    direction, s_i its platform ball from P), solved for the platform's translation dP and small rotation."""
    rigid = _ours(cfg, t)
    robot = cfg.robot
    ea_per_l = robot.youngs_modulus_Pa * np.pi * robot.rod_diameter_m**2 / 4 / robot.rod_length_m
    forces, balls = rigid.info["joint_forces_N"], rigid.info["balls_m"]
    out = np.zeros((len(t), 3))
    for n in range(len(t)):
        rows, rhs = [], []
        for i in range(6):                          # model.spherical order: per rod, crank end then platform end
            b1, b2 = balls[n, 2 * i], balls[n, 2 * i + 1]
            u = (b2 - b1) / np.linalg.norm(b2 - b1)
            tension = 0.5 * (forces[n, 2 * i + 1] @ u - forces[n, 2 * i] @ u)
            rows.append(np.concatenate([u, np.cross(b2 - rigid.p[n], u)]))
            rhs.append(tension / ea_per_l)
        out[n] = np.linalg.solve(np.array(rows), np.array(rhs))[:3]
    return out


def _rms(x, axis=0):
    return np.sqrt(np.mean(np.asarray(x) ** 2, axis=axis))


def test_the_beam_engine_agrees_with_our_flexible_rods_in_size_and_stretches(cfg, engine):
    """S2: our RFE rods against the engine's beams, both as deviations from their own rigid run."""
    i = engine(Effects()).index_at(T_JOINT)
    rigid_e, beams = engine(Effects()), engine(BEAMS)
    rigid_o, ours = _ours(cfg, T_JOINT), _ours(cfg, T_JOINT, "S2")
    d_e = beams.tau[i] - rigid_e.tau[i]
    d_o = ours.tau - rigid_o.tau
    for k, ch in enumerate(TORQUES):
        assert 0.7 < np.abs(d_e[:, k]).max() / np.abs(d_o[:, k]).max() < 1.6, ch
        assert 0.8 < _rms(d_e[:, k]) / _rms(d_o[:, k]) < 1.4, ch
        f = np.fft.rfftfreq(len(T_JOINT), 1e-3)
        spectrum = [np.abs(np.fft.rfft(x - x.mean())) for x in (d_e[:, k], d_o[:, k])]
        assert f[np.argmax(spectrum[0])] == f[np.argmax(spectrum[1])], ch    # the rods' ringing, ~32-36 Hz
    # both start in the rods' static sag: the same torques at rest (within a tenth of the drives' noise)
    np.testing.assert_allclose(d_e[0], d_o[0], atol=0.1)
    # P: the engine's rods stretch, ours do not; what the engine adds is their quasi-static stretch
    stretch = rod_stretch_offset(cfg, T_JOINT)
    extra = (beams.p[i] - rigid_e.p[i]) - (ours.p - rigid_o.p)
    assert np.all(np.abs(stretch).max(axis=0) > 3 * np.abs(ours.p - rigid_o.p).max(axis=0))   # it dominates P
    assert np.all(_rms(extra - stretch) < 0.25 * _rms(stretch))
    # with the engine's stretching ten times stiffer, the torques agree to a few per cent of the deviation
    stiff = engine(STIFF_AXIAL)
    d_s = stiff.tau[i] - rigid_e.tau[i]
    assert np.all(np.abs(d_s - d_o).max(axis=0) < 0.1 * np.abs(d_o).max())       # 2.4-3.7 N m of 56 N m
    assert np.all(np.abs(d_e - d_o).max(axis=0) > 3 * np.abs(d_s - d_o).max(axis=0))   # the rest was stretching


def test_our_rods_that_stretch_agree_with_the_beam_engine(cfg, engine, overlay):
    """S2 with the rods' axial compliance as stated (c_a = 1, integrated): torques and P as the engine's beams."""
    i = engine(Effects()).index_at(T_JOINT)
    rigid_e, beams = engine(Effects()), engine(BEAMS)
    rigid_o, bending = _ours(cfg, T_JOINT), _ours(cfg, T_JOINT, "S2")
    command = JointCommand(T_JOINT, *Motion().at(T_JOINT))
    plant = Plant.from_config(load_config([config_dir() / "scenarios" / "S2.yaml",
                                           overlay({"effects": {"flexibility": {"axial_compliance_scale": 1.0}}})]))
    assert plant.analysis == "dynamic"
    stretching = plant.run(command, t_out=T_JOINT)
    # the linearised path's condensed stretch (plant/flexible.py, AXIAL_ASSUMPTION) against this full model:
    # P within 2-10 um (the stretch moves it by 56-119 um); the torques not (its coupling into the ringing)
    condensed = Plant.from_config(load_config([config_dir() / "scenarios" / "S2.yaml", overlay(
        {"effects": {"flexibility": {"axial_compliance_scale": 1.0}}, "simulation": {"analysis": "linearised"}})])
    ).run(command, t_out=T_JOINT)
    off = np.abs(condensed.p - stretching.p).max(axis=0)
    assert np.all(off < 12e-6) and np.all(off < 0.15 * np.abs(bending.p - stretching.p).max(axis=0))
    d_e, p_e = beams.tau[i] - rigid_e.tau[i], beams.p[i] - rigid_e.p[i]
    gap = {}
    for name, run in (("bending only", bending), ("stretching", stretching)):
        gap[name] = (np.abs(run.tau - rigid_o.tau - d_e).max(axis=0), np.abs(run.p - rigid_o.p - p_e).max(axis=0))
    print(f"\nagainst the engine's beams (deviations {np.abs(d_e).max(axis=0).round(1).tolist()} N m, "
          f"{(1e6 * np.abs(p_e).max(axis=0)).round(1).tolist()} um): "
          + "; ".join(f"{k}: max|dtau| {g[0].round(2).tolist()} N m, max|dP| {(1e6 * g[1]).round(2).tolist()} um"
                      for k, g in gap.items()))
    tau_gap, p_gap = gap["stretching"]
    assert np.all(tau_gap < 0.1 * np.abs(d_e).max())                   # 1.1-4.1 N m of 65 N m
    assert np.all(tau_gap < gap["bending only"][0] / 4)               # from 12-24 N m
    assert np.all(p_gap < 2e-6)                                        # 0.9-1.3 um of 61-125 um
    assert np.all(p_gap < gap["bending only"][1] / 20)                # from 56-119 um
    # the axial scale identified from P: what the engine's P adds to our bending is linear in c_a (the rods'
    # quasi-static stretch), so one sensitivity run (c_a = 1 against 0) gives the least-squares c_a and its
    # 1-sigma (s^2 (J^T J)^-1); the engine's beams as stated (c_a = 1) and with stretching 10 x stiffer (0.1)
    J = (stretching.p - bending.p).ravel()
    for effects, truth in ((BEAMS, 1.0), (STIFF_AXIAL, 1.0 / STIFF_AXIAL.rod_axial_scale)):
        run = engine(effects)
        y = ((run.p[i] - rigid_e.p[i]) - (bending.p - rigid_o.p)).ravel()
        c_a = float(J @ y / (J @ J))
        std = float(np.sqrt(np.sum((y - c_a * J) ** 2) / (len(y) - 1) / (J @ J)))
        print(f"engine with axial scale {effects.rod_axial_scale}: c_a fitted from P {c_a:.4f} +- {std:.4f} "
              f"(truth {truth})")
        assert c_a == pytest.approx(truth, rel=0.05, abs=0.01)
        assert std < 0.02


def _recording(engine, tmp_path_factory, effects, seed):
    run = engine(effects)
    m = record(run, Motion(), effects, seed=seed)
    folder = tmp_path_factory.mktemp("beams")
    return {"bag": write_bag(folder / "rec", m), "csv": write_csv(folder / "rec.csv", m)}


@pytest.mark.slow
@pytest.mark.parametrize("form", ["bag", "csv"])
def test_diagnose_names_flexibility_and_its_stiffness_on_beams_and_tries_them_stretching(
        cfg, engine, tmp_path_factory, form):
    """Rods 30 % softer than stated, beams that stretch, a model whose rods do not: flexibility named, its
    stiffness fitted; r_P left above its noise, so flexibility is tried again with the rods stretching as
    stated (``fit_try_stated``: the stretch condensed on the linearised path, which lands the axial scale 35 %
    low and the damping 2x low) and kept so; that form leaves r_P above its noise still, so it is fitted again
    on the integrated model (``search.polish_stated_form``) from its compliances and the start damping; both forms
    with the rods stretching at 8 segments and 2 axial springs. Measured 2026-12-24: bending stiffness 0.7005,
    axial 0.709 (bag and CSV) for 0.7 and 0.7, every channel explained, a_P included, 80-81 plant runs, ~100 s here
    (with the model's 4 segments until then: axial 0.739, a_P.x left at 2.7 x its floor, 4-5 minutes)."""
    files = _recording(engine, tmp_path_factory, SOFT, 301)
    m = load_measurement(files[form])
    d = diagnose(m, cfg, candidates=CANDIDATES, run_cache=RUNS)
    print(f"\nbeams, axially rigid model ({form}): {d.selected_parameters.get('flexibility')}, verdict {d.verdict}, "
          f"{d.runs} runs, {d.wall_time_s:.0f} s")
    _assert_beams_found(d, SOFT)
    note = d.ranking[0].note
    assert "then with it" in note and "fitted again on its full analysis" in note and note.endswith("kept"), note
    assert all(d.standing_out[f"r_P.{x}"]["explained"] for x in "xyz")


def _assert_beams_found(d, effects):
    """Flexibility named first and alone, the beams' bending stiffness and their stretching within 5 % (both scaled
    by effects.rod_stiffness_scale; measured 2026-12-24: within 1.3 %), the torque residual 90 % down, the verdict
    "explained"."""
    assert d.ranking[0].name == "flexibility" and d.selected == ["flexibility"]
    fitted = d.selected_parameters["flexibility"]
    assert 1 / fitted["compliance_scale"] == pytest.approx(effects.rod_stiffness_scale, rel=0.05)
    assert 1 / fitted["axial_compliance_scale"] == pytest.approx(effects.rod_stiffness_scale, rel=0.05)
    for ch in TORQUES:
        assert d.residual_rms_final[ch] < 0.1 * d.residual_rms_before[ch], ch
    _assert_explained_but_the_start_acceleration(d)


def _assert_explained_but_the_start_acceleration(d):
    """Every block that stood out explained, P's acceleration included: its oscillation at the start (0-46 ms, the
    stretching's modes near 250-330 Hz seen aliased at the tracker's 250 Hz) was left at up to ~2.7 x the sensor's
    floor until 2026-12-24 (a_P.x, fallen 58 %: 'unexplained'), by our rods' 4 segments, which place the third
    bending pair 6 % low; the stretching forms are now fitted with 8 segments and 2 axial springs
    (effects.flexibility's fit_stated_resolution)."""
    left = {k: round(b["ratio_after"], 2) for k, b in d.standing_out.items() if not b["explained"]}
    print("left standing out:", left)
    assert not left and d.verdict == "explained", (left, d.notes)
    fitted = d.selected_parameters["flexibility"]
    assert (fitted["segments"], fitted["axial_segments"]) == (8, 2)
    assert any("segments 8 (the model's 4), axial_segments 2" in n for n in d.notes), d.notes


@pytest.mark.slow
def test_diagnose_finds_beams_stiffer_than_stated(cfg, engine, tmp_path_factory):
    """Rods 1.4 times stiffer than stated (a stiffer material or section), from a bag, the axially rigid model:
    as for the softer ones, flexibility named alone and tried again with the rods stretching; its condensed fit
    puts their stretch at 0.44 of the stated (truth 0.71), above fit_try_stated_polish_from (0.3), so it is refitted
    on the integrated model. Measured 2026-12-21: stiffness 1.401, axial 1.445, torques 94-96 % down, every
    channel explained, 75 runs (with the threshold at 0.5 before: axial 2.28, 'unexplained')."""
    files = _recording(engine, tmp_path_factory, STIFF, 411)
    d = diagnose(load_measurement(files["bag"]), cfg, candidates=CANDIDATES, run_cache=RUNS)
    print(f"\nbeams 1.4 x stiffer: {d.selected_parameters.get('flexibility')}, verdict {d.verdict}, {d.runs} runs, "
          f"{d.wall_time_s:.0f} s")
    _assert_beams_found(d, STIFF)


@pytest.mark.slow
def test_diagnose_explains_beams_whose_stretching_is_stiffened(cfg, engine, tmp_path_factory):
    """The probe: the same beams with their stretching ten times stiffer: torques explained, stiffness and damping
    fitted (the damping ratio of the rod's first free-free mode that the engine's Kelvin-Voigt damping gives)."""
    files = _recording(engine, tmp_path_factory, STIFF_AXIAL, 302)
    d = diagnose(load_measurement(files["bag"]), cfg, candidates=CANDIDATES, run_cache=RUNS)
    assert d.selected == ["flexibility"]
    # every torque and position block explained; what may stand out still is the platform's acceleration (a
    # tenth of the stretching is left: 1.9 x its noise floor on a_P.z with this seed, explained with others)
    for key, block in d.standing_out.items():
        if not block["explained"]:
            assert key.startswith("a_P") and block["ratio_after"] < 2.5, (key, block)
    assert all(d.standing_out[ch]["explained"] for ch in TORQUES)
    fitted = d.selected_parameters["flexibility"]
    truth = engine(STIFF_AXIAL).info["rod_section"]
    assert 1 / fitted["compliance_scale"] == pytest.approx(1.0, rel=0.05)
    assert fitted["damping_ratio"] == pytest.approx(truth["damping_ratio_f1"], rel=0.2)
    for ch in TORQUES:
        assert d.residual_rms_final[ch] < 0.1 * d.residual_rms_before[ch], ch


@pytest.mark.slow
@pytest.mark.parametrize("form", ["bag", "csv"])
def test_diagnose_fits_bending_stretching_and_damping_where_the_model_states_stretching_rods(
        engine, tmp_path_factory, overlay, form):
    """The same beams, 30 % softer in bending and stretching, with a model that states stretching rods
    (effects.flexibility: enabled false, axial_compliance_scale 1: diagnose then fits c_a too, on integrated
    runs): flexibility named, both stiffnesses and the damping fitted with their uncertainties, every channel
    that stood out explained, r_P and a_P included (with axially rigid rods: 'unexplained', naming r_P, above).
    Measured 2026-12-24: stiffness 0.7005 and axial 0.709, the torques 24.9 / 12.7 / 19.2 -> 0.31 / 0.24 / 0.32 N m
    RMS, 62-66 runs, ~100 s (with the model's 4 segments until then: axial 0.777, a_P.x at 2.5-2.7 x its floor)."""
    model = load_config([overlay({"effects": {"flexibility": {"enabled": False, "axial_compliance_scale": 1.0}}})])
    files = _recording(engine, tmp_path_factory, SOFT, 301)
    d = diagnose(load_measurement(files[form]), model, candidates=["flexibility", "payload_mass", "encoder_offset"],
                 run_cache=RUNS)
    print(f"\nstated stretching: selected {d.selected}, verdict {d.verdict}, {d.selected_parameters['flexibility']}, "
          f"+- {d.selected_uncertainty.get('flexibility')}, torques {[round(d.residual_rms_before[c], 2) for c in TORQUES]}"
          f" -> {[round(d.residual_rms_final[c], 2) for c in TORQUES]} N m, {d.runs} runs, {d.wall_time_s:.0f} s")
    assert d.selected == ["flexibility"]
    _assert_explained_but_the_start_acceleration(d)
    fitted = d.selected_parameters["flexibility"]
    assert 1 / fitted["compliance_scale"] == pytest.approx(SOFT.rod_stiffness_scale, rel=0.02)        # 0.701
    # 0.709: 1.3 % stiff; the statistical 1-sigma below (0.07 %) does not cover the two rod models' difference
    assert 1 / fitted["axial_compliance_scale"] == pytest.approx(SOFT.rod_stiffness_scale, rel=0.05)
    assert all(d.standing_out[f"r_P.{x}"]["ratio_after"] < 1.5 for x in "xyz")
    assert any("fitted again by Gauss-Newton steps from its fit" in n and n.endswith("), kept") for n in d.notes), d.notes
    for ch in TORQUES:                                                    # 98-99 % of the torque residual
        assert d.residual_rms_final[ch] < 0.1 * d.residual_rms_before[ch], ch
    std = d.selected_uncertainty["flexibility"]
    assert set(std) >= {"compliance_scale", "damping_ratio", "axial_compliance_scale"}
    assert 0 < std["axial_compliance_scale"] < 0.05 * fitted["axial_compliance_scale"]
