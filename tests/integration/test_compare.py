"""compare: residuals at each channel's stamps, noise floor, windows with phases (the residual engine), outputs, CLI."""
import argparse
import json
import math

import numpy as np
import pytest

from delta_twin.core.contract import AXES, CHANNELS, VECTOR_CHANNELS
from delta_twin.twin import compare as compare_module
from delta_twin.twin import residuals as engine
from delta_twin.twin.compare import compare, format_table, run_compare, write_outputs
from delta_twin.twin.residuals import find_windows, label_phase
from delta_twin.core.errors import DeltaTwinError
from delta_twin.io.measurement import load_measurement
from delta_twin.testing.synthetic import config_with, drop, make_measurement, write_bag
from delta_twin.core.trajectory import QuinticTrajectory
from delta_twin.cli.twin import add_compare_parser

pytestmark = pytest.mark.filterwarnings("ignore::delta_twin.io.measurement.MeasurementWarning")


@pytest.fixture(scope="module")
def friction_bag(tmp_path_factory):
    """A measurement of the robot with spherical-joint friction (the paper's S1), tracker at 250 Hz, jittered."""
    synth = make_measurement(config_with(effects={"friction": {}}), jitter=0.2, seed=5)
    return write_bag(tmp_path_factory.mktemp("cmp") / "friction", synth), synth


@pytest.fixture(scope="module")
def against_ideal(friction_bag):
    return compare(load_measurement(friction_bag[0]), config_with())


def test_friction_shows_in_the_torques_only(against_ideal, friction_bag):
    c = against_ideal.channels
    noise = friction_bag[1].noise.std()
    # the motion is prescribed: motor angles and P match to the noise; the torques do not
    for name in CHANNELS[:6]:                       # q_a, q_b, q_c, r_P, v_P, a_P
        assert c[name].rms < 1.3 * c[name].noise_floor, name
    assert c["TA"].rms > 1.3 * c["TA"].noise_floor
    # noise floors: torque 0.2 N m, tracker 10 um per axis (vector floor sqrt(3) x); the MAD of N
    # samples scatters by about 1.6 / sqrt(N): 11 % for the joints' 221, 22 % for the tracker's 56
    for name in ("TA", "TB", "TC"):
        assert c[name].noise_floor == pytest.approx(noise[name], rel=0.25)
    assert c["r_P"].noise_floor == pytest.approx(math.sqrt(3) * noise["r_P"], rel=0.3)
    for name in VECTOR_CHANNELS:
        for ax in AXES:
            assert c[name].axis_noise_floor[ax] == pytest.approx(noise[name], rel=0.5)
    assert len(c["TA"].t) == len(friction_bag[1].t_joints) and len(c["r_P"].t) == len(friction_bag[1].ee["r_P"][0])


def test_compare_computes_with_the_engine(against_ideal):
    """compare's residuals are the engine's on the measured stamps (the names diagnose imports stay)."""
    for name in ("residuals", "ModelSamples", "evaluate_model", "compared_stamps"):
        assert hasattr(compare_module, name)
    assert compare_module.find_windows is engine.find_windows and compare_module.Window is engine.Window
    m = against_ideal.measurement
    for name, c in against_ideal.channels.items():
        same = engine.channel_residual(name, c.t, c.measured, c.model, m.command)
        assert (same.rms, same.noise_floor, same.windows) == (c.rms, c.noise_floor, c.windows), name


def test_windows_carry_motion_phases(against_ideal):
    windows = against_ideal.channels["TA"].windows
    assert windows
    known = ("accelerating", "braking", "at rest", "velocity reversal", "acceleration peak")
    for w in windows:
        assert w.t_start <= w.t_peak <= w.t_end
        assert w.phase.startswith(known) and all(p.startswith(known) for p in w.phases)
    # friction raises the torque while accelerating and lowers it while braking: both phases show
    phases = {p for w in windows for p in w.phases}
    assert "accelerating" in phases and "braking" in phases


def test_the_true_model_leaves_noise(friction_bag):
    comp = compare(load_measurement(friction_bag[0]), config_with(effects={"friction": {}}))
    for name, c in comp.channels.items():
        assert c.rms < 1.25 * c.noise_floor, name
        assert not c.windows or name.startswith("q"), name


def test_phase_labels_on_the_quintic():
    traj = QuinticTrajectory(np.zeros(3), np.radians([70, 41, -36]), 0.2)
    cmd = traj.sample(1000.0, 0.25)
    t_acc, t_brake = traj.peaks()["t_acceleration"]
    assert label_phase(cmd, t_acc - 0.003, t_acc + 0.003, t_acc)[0] == "acceleration peak (joint A, B, C)"
    assert label_phase(cmd, 0.070, 0.075, 0.072)[0] == "accelerating"
    assert label_phase(cmd, 0.120, 0.125, 0.122)[0] == "braking"
    assert label_phase(cmd, 0.215, 0.24, 0.23)[0] == "at rest"
    # a joint that turns back
    t = np.linspace(0, 0.2, 201)
    q = np.stack([0.3 * np.sin(2 * np.pi * 5 * t), 0 * t, 0 * t], axis=1)
    from delta_twin.core.trajectory import JointCommand

    dq = np.gradient(q, t, axis=0)
    osc = JointCommand(t, q, dq, np.gradient(dq, t, axis=0))
    phase, phases = label_phase(osc, 0.045, 0.055, 0.05)
    assert phase == "velocity reversal (joint A)" and "velocity reversal (joint A)" in phases


def test_windows_find_a_burst():
    rng = np.random.default_rng(2)
    t = np.sort(rng.uniform(0, 0.2, 400))
    r = rng.normal(0, 0.1, t.size) + 1.0 * np.exp(-0.5 * ((t - 0.1) / 0.004) ** 2)
    cmd = QuinticTrajectory(np.zeros(3), np.radians([70, 41, -36]), 0.2).sample(1000.0)
    windows = find_windows(t, r, 0.1, cmd)
    assert len(windows) == 1
    assert windows[0].t_start < 0.1 < windows[0].t_end and abs(windows[0].t_peak - 0.1) < 0.005
    assert find_windows(t, rng.normal(0, 0.1, t.size), 0.1, cmd) == []


def test_missing_channels_are_not_compared(tmp_path, friction_bag):
    path = write_bag(tmp_path / "no_tracker", drop(friction_bag[1], "r_P", "v_P", "a_P"))
    comp = compare(load_measurement(path), config_with())
    assert comp.not_compared == ["r_P", "v_P", "a_P"]
    assert "r_P      m      not measured" in format_table(comp)
    paths = write_outputs(comp, tmp_path / "out")
    text = paths["report"].read_text()
    assert "Not compared (not measured): r_P, v_P, a_P" in text
    doc = json.loads(paths["json"].read_text())
    assert doc["not_compared"] == ["r_P", "v_P", "a_P"] and set(doc["channels"]) == {
        "q_a", "q_b", "q_c", "TA", "TB", "TC"}


def _cli(argv):
    """The compare sub-command in a parser of its own, errors handled as cli.main does."""
    parser = argparse.ArgumentParser(prog="delta-twin")
    add_compare_parser(parser.add_subparsers(dest="command"))
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except DeltaTwinError as exc:
        print(f"ERROR: {exc}")
        return 1


def test_cli_writes_report_and_keeps_good_results_on_bad_input(tmp_path, friction_bag, capsys, overlay):
    out = tmp_path / "cmp"
    model = overlay({"effects": {"friction": {}}})
    assert _cli(["compare", str(friction_bag[0]), "--model", str(model), "--out", str(out), "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert "TA" in printed and "noise floor" in printed
    report = (out / "report.md").read_text()
    assert "| TA | N m |" in report and (out / "residuals.png").stat().st_size > 1000
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    bad = tmp_path / "bad.csv"
    bad.write_text("t,q_a,q_b,q_c\n0,0,0,0\n0.001,nan,0,0\n")
    assert _cli(["compare", str(bad), "--out", str(out), "--quiet"]) == 1
    assert "ERROR:" in capsys.readouterr().out
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before      # nothing replaced, nothing half-written


def test_run_compare_with_motor_angle_command(tmp_path, friction_bag):
    comp = run_compare(friction_bag[0], (), None, command_source="motor_angles", print_fn=lambda *_: None)
    assert comp.measurement.command_source == "motor_angles"
    assert comp.channels["r_P"].rms < 2 * comp.channels["r_P"].noise_floor
