"""Clearance on the independent engine (issue 9 items 5 and 6, the clearance case of its Done-when).

The engine (tests/engines/exudyn_delta.py) frees each of its 12 balls in its socket with a contact law of
its own form (Hertz with a *linear* damper ramped in, in an Exudyn Cartesian connector; ours: Hertz with
Hunt-Crossley damping in effects/clearance.py), starts the balls on their walls by letting them settle
(ours places them along the ideal joint forces), and presses the rod pairs together with *linear* coil
springs (ours: constant forces). What holds, and is asserted here:

* balls held on their walls (S3_preload's 0.1 mm, springs of 1.5 kN: between the diagnosis' grid values): no
  ball leaves its wall in the engine, and the two agree on the deviations from their own ideal runs: torques to
  a few per cent, P to about a micrometre (measured 2026-12-21 at 1 kN, S3_preload's own springs: torque
  deviation RMS 107.1 / 60.3 / 79.2 N m against our 106.8 / 60.1 / 78.9, their difference 0.9-1.4 N m RMS; P
  297-404 um RMS, the difference 0.7-0.8 um; the start offset of P -7.48 um against -7.47; at 1.5 kN, asserted
  since: 59.2 / 39.1 / 44.7 N m against 58.9 / 38.8 / 44.7);
* rattling balls (0.12 mm, no preload): the balls fly and hit (over a thousand contacts made), chaotic, so
  what agrees is what reproduces: the start offset of P (the platform dropped into its gaps) within 10 %,
  the torques' impact level within 1.5 x (measured 396 / 368 / 329 N m RMS against our 403 / 263 / 357);
* diagnose on the engine's rattling recording, from a bag and from a CSV (no command: rebuilt from the angles),
  names clearance, its gap within 20 % (measured 0.118 mm for 0.12 mm, both forms), finds that the balls rattle (preload 0), brings the low-passed tool point down by 80 % on every
  axis (measured 86-93 % from the bag, 88-95 % from the CSV), and reproduces the impact level within 1.5 x;
* rattling balls of 0.07 mm (a bag): clearance alone, its gap within 20 % (measured 0.0688 mm), "explained" (the
  impact level compared as the sensor reads it, since 2026-12-24);
* diagnose on the engine's held-ball recording (a bag) names clearance, its gap and preload within 20 % (measured
  0.1003 mm and 1509 N for 0.1 mm and 1.5 kN), the low-passed tool point down 80 % and the torques' residual RMS
  down 80 % (measured 97-98 %);
* held balls with an extra payload of 0.5 kg (a bag): both named, clearance first, each within 20 % (measured
  0.0995 mm, 1497 N, +0.499 kg), the torques down 80 % (measured 81-89 %), "explained".
* held balls of 0.15 mm by 800 N springs: gap and preload within 2 % (measured 0.1494 mm, 807 N: polished from the
  fit's 0.1485 mm, 821 N), the torques down 75 % (measured 80-93 %).

Noted, not asserted: the noise floors the residual engine estimates on these recordings are the impacts' own
high-frequency content aliased at 1 kHz, not the sensor's 0.2 N m: 230-260 N m rattling, 3.6-4.7 N m held.
"""
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))          # tests/: the engines package

from engines.exudyn_delta import Effects, Motion, record  # noqa: E402

from delta_twin.core.contract import AXES  # noqa: E402
from delta_twin.core.trajectory import JointCommand  # noqa: E402
from delta_twin.io.measurement import load_measurement  # noqa: E402
from delta_twin.plant.loop import Plant  # noqa: E402
from delta_twin.testing.synthetic import config_with, write_bag, write_csv  # noqa: E402
from delta_twin.twin.diagnose import diagnose  # noqa: E402

pytestmark = pytest.mark.filterwarnings("ignore::delta_twin.io.measurement.MeasurementWarning")
TORQUES = ("TA", "TB", "TC")
T_JOINT = np.arange(0, 221) * 1e-3                 # the 1 kHz joint stamps of the 0.22 s record [s]
HELD = Effects(clearance_m=1.0e-4, preload_N=1500.0)          # S3_preload's gap; springs between the fit's grid values
RATTLE = Effects(clearance_m=1.2e-4)                          # no springs: the balls fly and hit
#: our plant at its clearance scenarios' tolerance (config/scenarios/S3*.yaml use 1e-5 for the record)
OURS_SIMULATION = {"rtol": 1e-5, "atol": 1e-8}


@pytest.fixture(scope="module")
def ours():
    runs = {}

    def get(effects: Effects | None):
        if effects not in runs:
            over = {} if effects is None else {"clearance": {"clearance_m": effects.clearance_m,
                                                             "preload_N": effects.preload_N}}
            command = JointCommand(T_JOINT, *Motion().at(T_JOINT))
            runs[effects] = Plant.from_config(config_with(effects=over, simulation=OURS_SIMULATION)).run(
                command, t_out=T_JOINT)
        return runs[effects]
    return get


def _rms(x, axis=0):
    return np.sqrt(np.mean(np.asarray(x) ** 2, axis=axis))


def _deviations(engine, ours, effects):
    """(engine, ours) deviations from their own ideal runs at the joint stamps: torques (N, 3), P (N, 3)."""
    e, e0 = engine(effects), engine(Effects())
    ie, i0 = e.index_at(T_JOINT), e0.index_at(T_JOINT)
    o, o0 = ours(effects), ours(None)
    return (e.tau[ie] - e0.tau[i0], o.tau - o0.tau), (e.p[ie] - e0.p[i0], o.p - o0.p)


def test_held_balls_agree_with_our_plant(engine, ours):
    (tau_e, tau_o), (p_e, p_o) = _deviations(engine, ours, HELD)
    assert engine(HELD).info["contacts_made"] == 0           # no ball leaves its wall during the motion
    for k, ch in enumerate(TORQUES):
        size = _rms(tau_e[:, k])
        assert size > 10.0, ch                                  # a deviation far above the 0.2 N m noise
        assert _rms(tau_o[:, k]) == pytest.approx(size, rel=0.02), ch
        assert _rms(tau_e[:, k] - tau_o[:, k]) < 0.05 * size, ch
    for k, ax in enumerate(AXES):
        assert _rms(p_e[:, k]) > 50e-6, ax
        assert _rms(p_e[:, k] - p_o[:, k]) < 2e-6, ax
    assert abs(p_e[0, 2] - p_o[0, 2]) < 0.5e-6              # the start offset: balls on their walls alike
    assert np.abs(tau_e[0]).max() < 0.1                      # settled: the drives hold the robot as the ideal one


def test_rattling_balls_agree_in_offset_and_impact_level(engine, ours):
    (tau_e, tau_o), (p_e, p_o) = _deviations(engine, ours, RATTLE)
    assert engine(RATTLE).info["contacts_made"] > 100         # the balls fly and hit
    assert p_e[0, 2] < -RATTLE.clearance_m                      # dropped into the gaps at both rod ends
    assert p_e[0, 2] == pytest.approx(p_o[0, 2], rel=0.10)
    for k, ch in enumerate(TORQUES):
        assert 1 / 1.5 < _rms(tau_o[:, k]) / _rms(tau_e[:, k]) < 1.5, ch


#: a smaller gap (a bag): "unexplained" naming TB until 2026-12-24: the level rule took the noise floor off the
#: measured deviation, and that floor is the impacts' own aliased content (213 N m on TB), so the robot's impacts
#: read 1.13 floors against the model's 1.81; as the sensor reads both (the floor added to the model's level) 1.51
#: against 2.07. Measured (seed 601): 0.0688 mm, r_P low-passed 90-94 % down, the levels 0.84-1.20 x
RATTLE_SMALL = Effects(clearance_m=0.7e-4)


@pytest.mark.slow
@pytest.mark.parametrize("effects, seed, form", [(RATTLE, 201, "bag"), (RATTLE, 201, "csv"), (RATTLE_SMALL, 601, "bag")],
                         ids=["bag", "csv", "small_gap_bag"])
def test_diagnose_names_rattling_clearance_on_the_engine(tmp_path, cfg, engine, effects, seed, form):
    m = record(engine(effects), Motion(), effects, seed=seed)
    path = write_bag(tmp_path / "rattle", m) if form == "bag" else write_csv(tmp_path / "rattle.csv", m)
    measurement = load_measurement(path)
    d = diagnose(measurement, config_with(), candidates=["clearance", "friction", "payload_mass"])
    assert d.ranking[0].name == "clearance" and d.selected == ["clearance"]
    assert d.verdict == "explained", d.as_json()["standing_out"]
    fit = d.as_json()["ranking"][0]["parameters"]
    assert fit["clearance_m"] == pytest.approx(effects.clearance_m, rel=0.2)
    assert fit["preload_N"] < 1.0                              # the balls rattle: no springs found
    assert not any("(held)" in n for n in d.notes)             # judged by the level of its impacts
    before, after = d.ladder_lowpass[0][1], d.ladder_lowpass[-1][1]
    for axis in (f"r_P.{a}" for a in AXES):
        assert after[axis] <= 0.2 * before[axis], axis
    for ch in TORQUES:
        # the impact level, in N m: the model's deviation from the ideal run against the measured one
        # (deviation_levels gives both in units of the channel's floor, the measured one less that floor)
        measured, model = d.levels[ch]
        measured_n_m = np.hypot(measured, 1.0) * d.noise_floor[ch]
        assert 1 / 1.5 < model * d.noise_floor[ch] / measured_n_m < 1.5, ch


@pytest.mark.slow
def test_diagnose_finds_held_balls_with_their_preload_on_the_engine(tmp_path, cfg, engine):
    """Balls held by springs between the grid's preloads (1.5 kN between 1 and 2 kN): the fit finds the gap and
    the preload together (the rocking's valley is about +-1 % wide in the preload at the fit's 50 Hz low-pass; a
    stiff preload with a large gap fitted the quasi-static offset nearly as well: it ended at 0.37-0.5 mm and
    8 kN, nothing selected, until 2026-12-21). Measured: 0.1003 mm and 1509 N, the torque residual RMS
    59.0 / 38.8 / 44.7 -> 1.4 / 1.1 / 1.2 N m, "explained", in 23 runs."""
    m = record(engine(HELD), Motion(), HELD, seed=201)
    d = diagnose(load_measurement(write_bag(tmp_path / "held", m)), config_with(),
                 candidates=["clearance", "friction", "payload_mass"])
    assert d.ranking[0].name == "clearance" and d.selected == ["clearance"]
    assert d.verdict == "explained", d.as_json()["standing_out"]
    fit = d.as_json()["ranking"][0]["parameters"]
    assert fit["clearance_m"] == pytest.approx(HELD.clearance_m, rel=0.2)
    assert fit["preload_N"] == pytest.approx(HELD.preload_N, rel=0.2)
    assert any("(held)" in n for n in d.notes)            # judged as a smooth effect: no level rule
    before, after = d.ladder_lowpass[0][1], d.ladder_lowpass[-1][1]
    for axis in (f"r_P.{a}" for a in AXES):
        assert after[axis] <= 0.2 * before[axis], axis
    for ch in TORQUES:      # held: the torque deviation is smooth and repeatable, its residual falls as it is
        assert d.residual_rms_final[ch] < 0.2 * d.residual_rms_before[ch], ch      # measured: 59 -> 1.4 N m on TA


@pytest.mark.slow
def test_held_balls_beside_a_payload_error_are_both_found(tmp_path, cfg, engine):
    """Held balls (0.1 mm, 1.5 kN springs) and an extra payload of 0.5 kg in the same robot: the payload's smooth
    torques pulled the clearance fit to 0.067 mm / 808 N, its criterion behind the payload's alone, and nothing was
    selected ("unexplained") until 2026-12-22. The clearance's grid and linear step are now scored without what the
    smooth candidates' sensitivities fit (``fit.without_nuisance``), and the joint fit of held balls with another
    effect gets fit.JOINT_HELD_REFINE_RUNS runs: measured 0.0995 mm, 1497 N and +0.499 kg, "explained", the torque
    residual RMS 65.1 / 41.5 / 51.6 -> 7.3 / 7.7 / 7.3 N m (81-89 % down; 1.1-1.4 N m with the held balls alone: what
    is left is not traced)."""
    effects = Effects(clearance_m=1.0e-4, preload_N=1500.0, payload_error_kg=0.5)
    m = record(engine(effects), Motion(), effects, seed=302)
    d = diagnose(load_measurement(write_bag(tmp_path / "held_payload", m)), config_with(),
                 candidates=["clearance", "friction", "payload_mass"])
    assert d.ranking[0].name == "clearance"
    assert set(d.selected) == {"clearance", "payload_mass"}, d.notes
    assert d.verdict == "explained", d.as_json()["standing_out"]
    p = d.selected_parameters
    assert p["clearance"]["clearance_m"] == pytest.approx(effects.clearance_m, rel=0.2)
    assert p["clearance"]["preload_N"] == pytest.approx(effects.preload_N, rel=0.2)
    assert p["payload_mass"]["mass_error_kg"] == pytest.approx(effects.payload_error_kg, rel=0.2)
    for ch in TORQUES:
        assert d.residual_rms_final[ch] < 0.2 * d.residual_rms_before[ch], ch


@pytest.mark.slow
def test_held_balls_of_a_larger_gap_and_a_softer_preload_are_polished_into_their_valley(tmp_path, cfg, engine):
    """0.15 mm held by 800 N springs (a viscous friction of 0.2 N m s beside them: ~2 N m, below what the held balls'
    fit leaves, not asserted). The grid and its step ended at 0.1485 mm and 821 N (2.6 % off, outside the preload's
    +-1 % valley), the torque residual RMS 154 / 74 / 138 -> 29 / 31 / 21 N m; Gauss-Newton steps from the fit with
    fresh differences (``search.polish_held``) give 0.1494 mm and 807 N, 15 / 15 / 10 N m (measured 2026-12-22)."""
    effects = Effects(clearance_m=1.5e-4, preload_N=800.0, viscous_N_m_s=0.2)
    m = record(engine(effects), Motion(), effects, seed=401)
    d = diagnose(load_measurement(write_bag(tmp_path / "held_wide", m)), config_with(),
                 candidates=["clearance", "friction", "payload_mass", "motor_viscous_friction"])
    assert d.ranking[0].name == "clearance" and "clearance" in d.selected
    fit = d.selected_parameters["clearance"]
    assert fit["clearance_m"] == pytest.approx(effects.clearance_m, rel=0.02)
    assert fit["preload_N"] == pytest.approx(effects.preload_N, rel=0.02)
    for ch in TORQUES:
        assert d.residual_rms_final[ch] < 0.25 * d.residual_rms_before[ch], ch
