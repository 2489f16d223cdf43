"""The twin loop on data it was not built from (issue 9): recordings of an independent engine.

tests/engines/exudyn_delta.py models the robot in Exudyn (its own formulation and solver) with
the hidden effects in other forms than ours (friction law, where the extra payload sits, how the
viscous torque enters), adds the sensors' noise and writes bags and CSV files. Here: the
engine agrees with our plant on the nominal robot, and ``diagnose`` over the rigid library (and
the encoder offset and gain) names what is hidden, alone and in pairs, from a bag and from a CSV alike,
with parameters within 20 % where they mean the same thing, and nothing on the nominal robot.
"""
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))          # tests/: the engines package

from engines.exudyn_delta import Effects, Motion, record  # noqa: E402

from delta_twin.io.measurement import load_measurement  # noqa: E402
from delta_twin.plant.loop import Plant  # noqa: E402
from delta_twin.testing.synthetic import write_bag, write_csv  # noqa: E402
from delta_twin.core.trajectory import JointCommand  # noqa: E402
from delta_twin.twin.diagnose import diagnose  # noqa: E402

pytestmark = pytest.mark.filterwarnings("ignore::delta_twin.io.measurement.MeasurementWarning")
CANDIDATES = ["friction", "payload_mass", "motor_viscous_friction", "motor_coulomb_friction", "encoder_offset",
              "encoder_gain"]
TORQUES = ("TA", "TB", "TC")
MU_DYNAMIC = 0.084            # config/effects.yaml friction.mu_dynamic: diagnose fits the lever r at this mu
RUNS: dict = {}               # the twin's plant runs, shared by the diagnoses (same command and stamps)
OTHER_MOTION = Motion(start_rad=tuple(np.radians([5.0, -3.0, 2.0])),
                      displacement_rad=tuple(np.radians([50.0, -25.0, 30.0])),
                      duration_s=0.25, t_start_s=0.015, t_end_s=0.285)

# name: (hidden effects, motion, seed, jitter, expected selection); magnitudes and pairs varied on purpose
CASES = {
    "nominal": (Effects(), Motion(), 101, 0.0, set()),
    "friction": (Effects(friction_r_m=3.0e-3), Motion(), 102, 0.0, {"friction"}),
    "payload_heavy": (Effects(payload_error_kg=0.35), OTHER_MOTION, 103, 0.0, {"payload_mass"}),
    "payload_light": (Effects(payload_error_kg=-0.12), Motion(), 104, 0.3, {"payload_mass"}),
    "viscous": (Effects(viscous_N_m_s=0.15), Motion(), 105, 0.0, {"motor_viscous_friction"}),
    "encoder": (Effects(encoder_offset_rad=(0.0, 0.0, -1.5e-3)), Motion(), 106, 0.0, {"encoder_offset"}),
    "friction+payload": (Effects(friction_r_m=1.5e-3, payload_error_kg=-0.2), Motion(), 107, 0.0,
                         {"friction", "payload_mass"}),
    "viscous+payload": (Effects(viscous_N_m_s=0.3, payload_error_kg=0.08), OTHER_MOTION, 108, 0.3,
                        {"motor_viscous_friction", "payload_mass"}),
    "encoder+viscous": (Effects(encoder_offset_rad=(1e-3, 0.0, 0.0), viscous_N_m_s=0.1), Motion(), 109, 0.0,
                        {"encoder_offset", "motor_viscous_friction"}),
    # issue 9 item 5, the form of the friction law: the engine's Lorentzian Stribeck curve made wide and high
    # (mu_s / mu_k = 1.9 up to 0.5 rad/s, against our Gaussian's 1.3 to 0.1 rad/s) or sharp (0.01 rad/s, with a
    # regularisation five times narrower than ours): the lever mu_k r still comes out within 20 % (measured:
    # 1.06 and 1.00 of the truth)
    "friction_wide_stribeck": (Effects(friction_r_m=2.5e-3, mu_static=0.16, stribeck_rad_s=0.5,
                                       regularisation_rad_s=0.05), Motion(), 111, 0.0, {"friction"}),
    "friction_sharp_stribeck": (Effects(friction_r_m=2.0e-3, mu_static=0.09, stribeck_rad_s=0.01,
                                        regularisation_rad_s=0.002), Motion(), 112, 0.3, {"friction"}),
    # smaller and other sizes and pairs than the above (a probe of unseen cases on 2026-12-20 found all of them
    # named, parameters within 1 %)
    "friction_light": (Effects(friction_r_m=1.0e-3), Motion(), 113, 0.0, {"friction"}),
    "payload_small": (Effects(payload_error_kg=0.05), Motion(), 114, 0.3, {"payload_mass"}),
    "encoder_B": (Effects(encoder_offset_rad=(0.0, 6e-4, 0.0)), OTHER_MOTION, 115, 0.0, {"encoder_offset"}),
    "friction+viscous": (Effects(friction_r_m=2.5e-3, viscous_N_m_s=0.2), Motion(), 116, 0.0,
                         {"friction", "motor_viscous_friction"}),
    "encoder_gain_C": (Effects(encoder_gain=(0.0, 0.0, 1.5e-3)), Motion(), 118, 0.0, {"encoder_gain"}),
    "encoder_gain_A+viscous": (Effects(encoder_gain=(-8e-4, 0.0, 0.0), viscous_N_m_s=0.15), OTHER_MOTION, 119, 0.0,
                               {"encoder_gain", "motor_viscous_friction"}),
    # an offset on one encoder and a gain on another: from the CSV (the command rebuilt from the angles) the offset
    # fitted alone makes up for C's gain on TC (1.3 -> 2.2 x its floor); fitted jointly with the gain it harms nothing
    "encoder_offset_A+gain_C": (Effects(encoder_offset_rad=(1e-3, 0.0, 0.0), encoder_gain=(0.0, 0.0, -1e-3)), Motion(),
                                211, 0.0, {"encoder_offset", "encoder_gain"}),
    # in no library of ours: drive B reports 0.4 % more torque than it gives (its torque constant is off)
    "torque_gain_B": (Effects(torque_gain=(1.0, 1.004, 1.0)), Motion(), 110, 0.0, None),
    "torque_gain_A": (Effects(torque_gain=(0.992, 1.0, 1.0)), OTHER_MOTION, 117, 0.0, None),
    # in no library either: every drive reports its torque 1 ms late (a viscous friction of 0.38 N m s took part of
    # it, every torque left at 7-20 x its floor, until 2026-12-22: a selection that explains no channel is dropped)
    "torque_delay": (Effects(torque_delay_s=1e-3), Motion(), 120, 0.0, None),
}


@pytest.fixture(scope="module")
def recordings(engine, tmp_path_factory):
    """name -> {"bag": path, "csv": path}: the engine's run of a case as a robot's sensors record it."""
    folder = tmp_path_factory.mktemp("independent")
    made = {}

    def get(name):
        if name not in made:
            effects, motion, seed, jitter, _ = CASES[name]
            m = record(engine(effects, motion), motion, effects, seed=seed, jitter=jitter)
            made[name] = {"bag": write_bag(folder / name, m), "csv": write_csv(folder / f"{name}.csv", m)}
        return made[name]
    return get


def _our_plant(cfg, effects, t):
    motion = Motion()
    command = JointCommand(t, *motion.at(t))
    return Plant.from_config(cfg.with_effects(effects) if effects else cfg).run(command, t_out=t)


def test_the_engine_agrees_with_our_plant_on_the_nominal_robot(cfg, engine):
    """Two formulations of one robot: torques and tool point at the 1 kHz joint stamps."""
    run = engine(Effects(), Motion())
    t = np.arange(0, 221) * 1e-3
    ours = _our_plant(cfg, {}, t)
    i = np.clip(np.searchsorted(run.t, t - 5e-5), 0, len(run.t) - 1)
    assert np.max(np.abs(run.q[i] - ours.q)) < 1e-9
    assert np.max(np.abs(run.tau[i] - ours.tau)) < 0.05          # a quarter of the drives' 0.2 N m noise; peak ~1 kN m
    assert np.max(np.abs(run.p[i] - ours.p)) < 1e-8              # a thousandth of the tracker's 10 um
    assert np.max(np.abs(run.v[i] - ours.v)) < 1e-4              # a fifth of 5e-4 m/s
    assert np.max(np.abs(run.a[i] - ours.a)) < 0.01              # a fifth of 0.05 m/s^2
    assert run.tau[0] == pytest.approx(ours.tau[0], abs=1e-3)    # holding still at q = 0: negative torques
    assert np.all(run.tau[0] < 0)


@pytest.mark.slow
def test_the_engines_effects_agree_with_ours_in_size_not_in_form(cfg, engine):
    """The same effects in the two engines: close (the parameters mean the same), not equal (their forms differ)."""
    t = np.arange(0, 221) * 1e-3
    nominal = engine(Effects(), Motion())
    i = np.clip(np.searchsorted(nominal.t, t - 5e-5), 0, len(nominal.t) - 1)
    for effects, ours in ((Effects(viscous_N_m_s=0.15), {"motor_viscous_friction": {"viscous_N_m_s": 0.15}}),
                          (Effects(friction_r_m=3.0e-3), {"friction": {"ball_radius_m": 3.0e-3}})):
        theirs = engine(effects, Motion()).tau[i] - nominal.tau[i]
        mine = _our_plant(cfg, ours, t).tau - _our_plant(cfg, {}, t).tau
        peak = np.max(np.abs(mine))
        assert np.max(np.abs(theirs - mine)) < 0.15 * peak, effects
        assert np.sqrt(np.mean((theirs - mine) ** 2)) < 0.05 * peak, effects


def _fallen(d, channel):
    before, after, floor = d.residual_rms_before[channel], d.residual_rms_final[channel], d.noise_floor[channel]
    return after <= 0.2 * before or after <= 1.5 * floor


def _check_parameters(d, effects: Effects):
    p = d.selected_parameters
    if "friction" in p:
        assert MU_DYNAMIC * p["friction"]["ball_radius_m"] == pytest.approx(effects.mu_r_m, rel=0.2)
    if "payload_mass" in p:
        assert p["payload_mass"]["mass_error_kg"] == pytest.approx(effects.payload_error_kg, rel=0.2)
    if "motor_viscous_friction" in p:
        assert p["motor_viscous_friction"]["viscous_N_m_s"] == pytest.approx(effects.viscous_N_m_s, rel=0.2)
    if "encoder_gain" in p:
        for k, motor in enumerate("abc"):
            truth, got = effects.encoder_gain[k], p["encoder_gain"][f"gain_{motor}"]
            assert got == pytest.approx(truth, rel=0.2, abs=1e-4), motor     # 1e-4: its smallest size reported
    if "encoder_offset" in p:
        for k, motor in enumerate("abc"):
            truth, got = effects.encoder_offset_rad[k], p["encoder_offset"][f"offset_{motor}_rad"]
            assert got == pytest.approx(truth, rel=0.2, abs=1e-4), motor     # 1e-4 rad: its smallest size reported


def _diagnose_case(cfg, recordings, name, form):
    effects, _motion, _seed, _jitter, expected = CASES[name]
    m = load_measurement(recordings(name)[form])
    assert m.command_source == ("joint_reference" if form == "bag" else "motor_angles")
    d = diagnose(m, cfg, candidates=CANDIDATES, run_cache=RUNS)
    assert set(d.selected) == expected, (name, form, d.selected)
    if not expected:
        assert d.verdict == "nominal"
        return d
    assert d.ranking[0].name in expected                     # the right effect named first
    assert d.verdict == "explained", (name, form, d.as_json()["standing_out"])
    _check_parameters(d, effects)
    for channel in d.as_json()["standing_out"]:
        base = channel.split(".")[0]
        assert _fallen(d, base), (name, form, channel)
    return d


def test_nominal_robot_from_a_bag_gives_nominal_with_nothing_selected(cfg, recordings):
    _diagnose_case(cfg, recordings, "nominal", "bag")


@pytest.mark.slow
@pytest.mark.parametrize("form", ["bag", "csv"])
@pytest.mark.parametrize("name", [n for n in CASES if n != "nominal" and CASES[n][4] is not None] + ["nominal"])
def test_diagnose_names_the_hidden_effects_of_the_independent_engine(cfg, recordings, name, form):
    if name == "nominal" and form == "bag":
        pytest.skip("the fast test above")
    d = _diagnose_case(cfg, recordings, name, form)
    if CASES[name][4] and CASES[name][4] <= {"friction", "payload_mass", "motor_viscous_friction"}:
        for ch in TORQUES:                       # where these effects act (the motion is prescribed)
            assert _fallen(d, ch), (name, form, ch)


@pytest.mark.slow
@pytest.mark.parametrize("form", ["bag", "csv"])
@pytest.mark.parametrize("name, channel", [("torque_gain_B", "TB"), ("torque_gain_A", "TA"),
                                           ("torque_delay", ("TA", "TB", "TC"))])
def test_an_effect_in_no_library_is_unexplained_naming_its_channel(cfg, recordings, form, name, channel):
    """A torque-constant error on one drive (B 0.4 % high; A 0.8 % low, on the other motion), or every drive's torque
    reported 1 ms late: nothing of the library explains it; nothing is selected and the verdict names those torques.
    (On A a payload error of -56 g halved TA's residual by raising TB's from its floor to 4.2 x it: not selected,
    verdict.HARM_RATIO. The delay took a viscous friction of 0.38 N m s that explained no channel: dropped.)"""
    d = diagnose(load_measurement(recordings(name)[form]), cfg, candidates=CANDIDATES, run_cache=RUNS)
    assert d.verdict == "unexplained"
    assert d.selected == [], (d.selected, d.notes)
    unexplained = [k for k, v in d.standing_out.items() if not v["explained"]]
    channels = [channel] if isinstance(channel, str) else list(channel)
    assert unexplained == channels, d.standing_out
    assert all(d.standing_out[ch]["ratio_before"] > 3 for ch in channels)


@pytest.mark.slow
def test_a_csv_is_as_good_as_a_bag(cfg, recordings):
    """Issue 9 item 4: with the command rebuilt as the quintic it is, known effects bring every channel to its
    noise floor from the CSV as from the bag (the same recording in both forms)."""
    m_bag = load_measurement(recordings("friction+payload")["bag"])
    m_csv = load_measurement(recordings("friction+payload")["csv"])
    assert any("rest-to-rest quintic" in n for n in m_csv.notes)
    for k in range(3):
        np.testing.assert_allclose(np.interp(m_csv.command.t, m_bag.command.t, m_bag.command.ddq[:, k]),
                                   m_csv.command.ddq[:, k], atol=2e-3 * np.abs(m_bag.command.ddq).max())
    effects = CASES["friction+payload"][0]
    model = cfg.with_effects({"friction": {"ball_radius_m": effects.friction_r_m},
                              "payload_mass": {"mass_error_kg": effects.payload_error_kg}})
    from delta_twin.twin.compare import compare

    for m in (m_bag, m_csv):
        comp = compare(m, model)
        for name in ("r_P", *TORQUES):
            c = comp.channels[name]
            assert c.rms <= 1.25 * c.noise_floor, (m.form, name, c.rms / c.noise_floor)
