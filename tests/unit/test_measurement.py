"""Measurements in: bag and CSV, irregular and different rates, missing channels, absolute start, bad input."""
import math
import warnings

import numpy as np
import pytest

from rosbags.highlevel import AnyReader

from delta_twin.core.contract import AXES, EE_POSITION, FRAME, JOINT_REFERENCE, JOINT_STATES, MOTOR_NAMES
from delta_twin.core.errors import MeasurementError
from delta_twin.io.bag import BagWriter, ros_time
from delta_twin.io.measurement import (MeasurementWarning, command_from_angles, difference_weights, load_measurement,
                                    noise_std)
from delta_twin.io.records import TOPICS
from delta_twin.testing.synthetic import config_with, drop, make_measurement, write_bag, write_csv

T0 = 1_700_000_123.25          # an absolute start, as a real recording has
pytestmark = pytest.mark.filterwarnings("ignore::delta_twin.io.measurement.MeasurementWarning")


@pytest.fixture(scope="module")
def synth():
    """The ideal plant, joints at 1 kHz and a tracker at 250 Hz, both jittered (irregular)."""
    return make_measurement(config_with(), jitter=0.3, seed=3, t0_abs_s=T0)


@pytest.fixture
def quiet():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MeasurementWarning)
        yield


def test_bag_irregular_rates_and_absolute_start(tmp_path, synth):
    path = write_bag(tmp_path / "rec", synth)
    m = load_measurement(path)
    assert m.form == "bag" and m.command_source == "joint_reference"
    assert m.t0_abs_s == pytest.approx(T0, abs=1e-6)
    assert m.present == ["q_a", "q_b", "q_c", "r_P", "v_P", "a_P", "TA", "TB", "TC"] and m.missing == []
    assert m.command.t[0] == 0.0
    np.testing.assert_allclose(m.channels["TA"].t, synth.t_joints, atol=1e-9)
    np.testing.assert_allclose(m.channels["r_P"].t, synth.ee["r_P"][0], atol=1e-9)
    assert len(m.channels["r_P"]) < len(m.channels["TA"]) / 3          # different rates per channel
    assert np.std(np.diff(m.channels["TA"].t)) > 1e-4                  # irregular
    np.testing.assert_allclose(m.channels["TB"].values, synth.tau[:, 1])
    np.testing.assert_allclose(m.channels["r_P"].values, synth.ee["r_P"][1])
    np.testing.assert_allclose(m.command.ddq, synth.command.ddq)
    assert "r_P (56 samples" in m.describe()
    # the independent reader (rosbags, definitions from the bag) sees the same stamps and values
    with AnyReader([path]) as reader:
        conns = [c for c in reader.connections if c.topic in (JOINT_STATES, EE_POSITION)]
        got = {JOINT_STATES: [], EE_POSITION: []}
        for conn, t_ns, raw in reader.messages(connections=conns):
            got[conn.topic].append((t_ns, reader.deserialize(raw, conn.msgtype)))
    t0_ns = round(T0 * 1e9)
    js = got[JOINT_STATES]
    assert [t for t, _ in js] == [t0_ns + round(t * 1e9) for t in synth.t_joints]
    assert all(list(msg.name) == list(MOTOR_NAMES) for _, msg in js)
    np.testing.assert_array_equal([msg.effort for _, msg in js], synth.tau)
    np.testing.assert_array_equal([[getattr(msg.point, a) for a in AXES] for _, msg in got[EE_POSITION]],
                                  synth.ee["r_P"][1])


def test_csv_takes_the_command_from_the_motor_angles(tmp_path, synth, quiet):
    m = load_measurement(write_csv(tmp_path / "rec.csv", synth, t0_abs_s=1234.5))
    assert m.form == "csv" and m.command_source == "motor_angles"
    assert m.t0_abs_s == pytest.approx(1234.5)
    assert m.missing == ["v_P", "a_P"]                                 # the CSV form has no such columns
    np.testing.assert_allclose(m.channels["q_c"].t, synth.t_joints, atol=1e-9)
    # the command rebuilt as the rest-to-rest quintic it is (issue 9): rates and accelerations within
    # 0.1 % of their peaks (the smoothing spline it replaces is off by a few % where the motion starts)
    from delta_twin.core.trajectory import QuinticTrajectory

    _, dq, ddq = QuinticTrajectory.from_config(config_with()).evaluate(m.command.t)    # the truth at its stamps
    assert np.max(np.abs(m.command.ddq - ddq)) < 1e-3 * np.max(np.abs(ddq))
    assert np.max(np.abs(m.command.dq - dq)) < 1e-3 * np.max(np.abs(dq))
    assert abs(m.command.dq[0]).max() < 1e-3                            # starts at rest
    assert any("rest-to-rest quintic" in n for n in m.notes)


def test_csv_without_the_tracker_has_joint_columns_only(tmp_path, synth):
    """The contract allows a recording without a tracker: its CSV has joint columns only (writing it raised a
    KeyError on the absent r_P until 2026-12-24)."""
    path = write_csv(tmp_path / "joints_only.csv", drop(synth, "r_P", "v_P", "a_P"), t0_abs_s=1234.5)
    assert path.read_text().splitlines()[0].split(",") == ["t", "q_a", "q_b", "q_c", "dq_a", "dq_b", "dq_c",
                                                             "tau_a", "tau_b", "tau_c"]
    with pytest.warns(MeasurementWarning, match="not compared: r_P, v_P, a_P"):
        m = load_measurement(path)
    assert m.missing == ["r_P", "v_P", "a_P"]
    np.testing.assert_allclose(m.channels["TA"].t, synth.t_joints, atol=1e-9)


def test_missing_channels_are_reported_and_warned(tmp_path, synth):
    path = write_bag(tmp_path / "rec", drop(synth, "tau", "v_P", "a_P"))
    with pytest.warns(MeasurementWarning, match="not compared: v_P, a_P, TA, TB, TC"):
        m = load_measurement(path)
    assert m.missing == ["v_P", "a_P", "TA", "TB", "TC"]
    assert "not measured: v_P, a_P, TA, TB, TC" in m.describe()


def test_bag_without_reference_uses_the_motor_angles(tmp_path, synth):
    m = load_measurement(write_bag(tmp_path / "rec", synth, with_reference=False))
    assert m.command_source == "motor_angles"
    assert m.command.t[0] <= 0.0 <= m.channels["q_a"].t[0] + 1e-12  # aligned on the first joint state
    with pytest.raises(MeasurementError, match=f"no {JOINT_REFERENCE}"):
        load_measurement(tmp_path / "rec", command_source="joint_reference")


def test_missing_csv_column_and_empty_cells(tmp_path, quiet):
    path = tmp_path / "m.csv"
    t = np.arange(50) * 1e-3
    rows = ["t,q_a,q_b,q_c,tau_a"] + [f"{ti},0.0,0.0,0.0," + ("" if i % 2 else "1.5") for i, ti in enumerate(t)]
    path.write_text("\n".join(rows) + "\n")
    m = load_measurement(path)
    assert len(m.channels["TA"]) == 25 and "TB" not in m.channels and "r_P" not in m.channels


# -- the helpers ---------------------------------------------------------------------------------
def test_noise_estimate_on_irregular_stamps():
    rng = np.random.default_rng(0)
    t = np.sort(rng.uniform(0, 1, 2000))
    y = 3.0 * np.sin(2 * np.pi * 2 * t) + 5 * t**2 + rng.normal(0, 0.01, t.size)
    assert noise_std(y, t) == pytest.approx(0.01, rel=0.1)
    w = difference_weights(np.arange(10.0))
    np.testing.assert_allclose(w[0], np.array([1, -4, 6, -4, 1]) / math.sqrt(70))


def test_command_from_angles_needs_three_motors(tmp_path):
    path = tmp_path / "m.csv"
    path.write_text("t,q_a,tau_a\n0,0,1\n0.001,0,1\n")
    with pytest.raises(MeasurementError, match="no command.*q_b, q_c"):
        load_measurement(path)
    assert callable(command_from_angles)


def _angles(t, q):
    """The three motor-angle Channels of samples q (N, 3) at stamps t, quantised to 2^-19 rev."""
    from delta_twin.io.measurement import Channel

    step = 2 * math.pi / 2**19
    return [Channel(f"q_{j}", t, np.round(q[:, k] / step) * step, "rad", f"q_{j}") for k, j in enumerate("abc")]


def _quintic(t, q0, d, ts, T):
    s = np.clip((t[:, None] - ts) / T, 0, 1)
    return q0 + d * s**3 * (10 - 15 * s + 6 * s * s)


@pytest.mark.parametrize("ts, T, jitter", [(0.0, 0.2, 0.0), (0.0137, 0.31, 0.3), (-0.004, 0.15, 0.0)])
def test_command_from_angles_fits_the_rest_to_rest_quintic(ts, T, jitter):
    """Issue 9 item 4: the command rebuilt as the quintic it is (start, stroke, start time, duration by least
    squares), derivatives its exact ones; a recording that starts in motion says so."""
    from delta_twin.io.measurement import quintic_from_angles

    rng = np.random.default_rng(5)
    t = np.arange(0, ts + T + 0.03, 1e-3)
    t = np.unique(t + rng.uniform(-jitter, jitter, len(t)) * 1e-3)
    q0, d = np.array([0.1, -0.2, 0.05]), np.radians([55.0, -30.0, 12.0])
    cmd, info = command_from_angles(_angles(t, _quintic(t, q0, d, ts, T)))
    import re

    assert "rest-to-rest quintic" in info
    assert float(re.search(r"duration ([0-9.]+) s", info).group(1)) == pytest.approx(T, rel=1e-4)
    assert float(re.search(r"start (-?[0-9.]+) s", info).group(1)) == pytest.approx(ts, abs=2e-5)
    assert ("starts in motion" in info) == (ts < 0)
    s = np.clip((cmd.t[:, None] - ts) / T, 0, 1)
    ddq = d * 60 * s * (1 - s) * (1 - 2 * s) / T**2
    np.testing.assert_allclose(cmd.q, _quintic(cmd.t, q0, d, ts, T), atol=1e-5)
    np.testing.assert_allclose(cmd.ddq, ddq, atol=1e-4 * np.abs(ddq).max())
    np.testing.assert_allclose(cmd.dq[1:-1, 0], np.gradient(cmd.q[:, 0], cmd.t)[1:-1], atol=2e-3 * np.abs(cmd.dq).max())
    # each motor its own timing: fitted per motor once the shared one does not fit
    q = np.column_stack([_quintic(t, q0, d, ts, T)[:, :2], _quintic(t, q0, d, ts + 0.01, 0.8 * T)[:, 2]])
    cmd2, info2 = quintic_from_angles(_angles(t, q))
    assert cmd2 is not None and "motor_c start" in info2
    np.testing.assert_allclose(cmd2.q, q, atol=2e-5)


def test_command_from_angles_falls_back_to_the_spline_when_the_motion_is_no_quintic():
    t = np.arange(0, 0.3, 1e-3)
    s = np.clip(t / 0.25, 0, 1)
    q = np.column_stack([0.8 * (s - np.sin(2 * np.pi * s) / (2 * np.pi))] * 3)   # a cycloid: rest to rest, not quintic
    cmd, info = command_from_angles(_angles(t, q))
    assert "smoothing spline" in info and "not a rest-to-rest quintic" in info
    assert np.max(np.abs(np.interp(t, cmd.t, cmd.q[:, 0]) - q[:, 0])) < 1e-4       # the spline follows it


# -- bad input: CSV --------------------------------------------------------------------------------
def _csv(tmp_path, header, rows):
    path = tmp_path / "bad.csv"
    path.write_text("\n".join([header] + rows) + "\n")
    return path


GOOD = [f"{i * 1e-3},{0.001 * i},0.0,0.0,1.0" for i in range(20)]


@pytest.mark.parametrize("row, match", [
    ("0.005,nan,0,0,1", r"line 7 \(sample 5\), column q_a: nan \(NaN or infinite"),
    ("0.005,0.1,inf,0,1", r"line 7 \(sample 5\), column q_b: inf"),
    ("0.005,abc,0,0,1", r"line 7 \(sample 5\), column q_a: 'abc' is not a number"),
    ("0.001,0.1,0,0,1", r"line 7 \(sample 5\).*stamp out of order"),
    ("0.004,0.1,0,0,1", r"line 7 \(sample 5\).*duplicated stamp"),
])
def test_bad_csv_samples_name_file_column_and_sample(tmp_path, row, match):
    rows = GOOD[:5] + [row] + GOOD[6:]
    path = _csv(tmp_path, "t,q_a,q_b,q_c,tau_a", rows)
    with pytest.raises(MeasurementError, match=match) as info:
        load_measurement(path)
    assert str(path) in str(info.value)


def test_unknown_csv_column(tmp_path):
    path = _csv(tmp_path, "t,q_a,q_b,q_c,torque_a", GOOD)
    with pytest.raises(MeasurementError, match=r"unknown column\(s\) 'torque_a'.*t,q_a,q_b,q_c"):
        load_measurement(path)


def test_csv_angles_in_degrees(tmp_path):
    rows = [f"{i * 1e-3},{3.5 * i},0.0,0.0,1.0" for i in range(20)]
    match = r"column q_a line 3, sample 1 \(t = 0.001000 s\): motor angle 3.5 looks like degrees"
    with pytest.raises(MeasurementError, match=match):
        load_measurement(_csv(tmp_path, "t,q_a,q_b,q_c,tau_a", rows))


def test_csv_partial_position(tmp_path):
    rows = [f"{i * 1e-3},0,0,0,0.1,0.2," + ("" if i == 4 else "-1.0") for i in range(20)]
    with pytest.raises(MeasurementError, match=r"line 6 \(sample 4\), columns x,y,z: only some axes"):
        load_measurement(_csv(tmp_path, "t,q_a,q_b,q_c,x,y,z", rows))


def test_csv_unreachable_command(tmp_path):
    rows = [f"{i * 1e-3},{3.1 * min(i, 10) / 10},0.0,0.0" for i in range(30)]
    with pytest.raises(MeasurementError, match=r"cannot reach this command"):
        load_measurement(_csv(tmp_path, "t,q_a,q_b,q_c", rows))


# -- bad input: bags -------------------------------------------------------------------------------
def _bag(path, joint_rows, names=MOTOR_NAMES, reference=None, ee=None):
    """A bag from (t [s], position, velocity, effort) rows; reference: (t, q) rows; ee: (t, xyz) rows."""
    base = int(T0 * 1e9)
    with BagWriter(path) as bag:
        bag.add_topic(JOINT_STATES, *TOPICS[JOINT_STATES])
        if reference is not None:
            bag.add_topic(JOINT_REFERENCE, *TOPICS[JOINT_REFERENCE])
            bag.write(JOINT_REFERENCE, base, {"header": {"stamp": ros_time(base), "frame_id": ""},
                                              "joint_names": list(names),
                                              "points": [{"positions": q, "time_from_start": ros_time(int(t * 1e9))}
                                                         for t, q in reference]})
        if ee is not None:
            bag.add_topic(EE_POSITION, *TOPICS[EE_POSITION])
            for t, p in ee:
                ns = base + int(round(t * 1e9))
                bag.write(EE_POSITION, ns, {"header": {"stamp": ros_time(ns), "frame_id": FRAME},
                                            "point": dict(zip(AXES, map(float, p)))})
        for i, (t, pos, vel, eff) in enumerate(joint_rows):
            ns = base + int(round(t * 1e9))
            bag.write(JOINT_STATES, base + i * 1000, {"header": {"stamp": ros_time(ns), "frame_id": ""},
                                                     "name": list(names), "position": pos, "velocity": vel,
                                                     "effort": eff})
    return path


def _rows(n=30):
    return [(i * 1e-3, [0.01 * i, 0.0, 0.0], [], [1.0, 2.0, 3.0]) for i in range(n)]


def test_bag_wrong_joint_names(tmp_path):
    path = _bag(tmp_path / "b", _rows(), names=("joint1", "joint2", "joint3"))
    with pytest.raises(MeasurementError, match=rf"{JOINT_STATES} sample 0 .*joint names \['joint1'.*lack {MOTOR_NAMES[0]}"):
        load_measurement(path)


def test_bag_nan_effort(tmp_path):
    rows = _rows()
    rows[7] = (rows[7][0], rows[7][1], [], [1.0, float("nan"), 3.0])
    with pytest.raises(MeasurementError, match=rf"{JOINT_STATES} sample 7 \(t = 0.007000 s\): effort\[{MOTOR_NAMES[1]}\] = nan"):
        load_measurement(_bag(tmp_path / "b", rows))


@pytest.mark.parametrize("stamp, match", [(0.009, "duplicated stamp"), (0.002, "stamp out of order")])
def test_bag_stamps_out_of_order_or_duplicated(tmp_path, stamp, match):
    rows = _rows()
    rows[10] = (stamp,) + rows[10][1:]
    with pytest.raises(MeasurementError, match=rf"{JOINT_STATES} sample 10 .*{match}"):
        load_measurement(_bag(tmp_path / "b", rows))


def test_bag_unreachable_reference(tmp_path):
    ref = [(i * 1e-3, [3.1 * min(i, 10) / 10, 0.0, 0.0]) for i in range(20)]
    with pytest.raises(MeasurementError, match=rf"{JOINT_REFERENCE} sample 1\d .*cannot reach"):
        load_measurement(_bag(tmp_path / "b", _rows(), reference=ref))


def test_bag_degrees_caught_by_the_tracker(tmp_path):
    """Small angles in degrees pass the +-pi test; the tracker shows they are degrees."""
    from delta_twin.io.config import load_config
    from delta_twin.core.kinematics import DeltaKinematics

    kin = DeltaKinematics(load_config().robot)
    q_deg = [np.array([2.0, 1.0, -1.5]) * i / 29 for i in range(30)]
    rows = [(i * 1e-3, q, [], []) for i, q in enumerate(q_deg)]
    ee = [(i * 1e-3, kin.forward(np.radians(q))) for i, q in enumerate(q_deg)]
    with pytest.raises(MeasurementError, match="look like degrees"):
        load_measurement(_bag(tmp_path / "b", rows, ee=ee))
    rows_rad = [(t, np.radians(q), v, e) for t, q, v, e in rows]
    load_measurement(_bag(tmp_path / "ok", rows_rad, ee=ee))            # the same in rad is fine


def test_not_a_measurement(tmp_path):
    with pytest.raises(MeasurementError, match="no such measurement"):
        load_measurement(tmp_path / "nothing")
    (tmp_path / "x.txt").write_text("t\n")
    with pytest.raises(MeasurementError, match="expected a rosbag2 bag directory or a .csv"):
        load_measurement(tmp_path / "x.txt")
    (tmp_path / "empty").mkdir()
    with pytest.raises(MeasurementError, match="not a rosbag2 bag"):
        load_measurement(tmp_path / "empty")
