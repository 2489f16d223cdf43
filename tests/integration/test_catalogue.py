"""The catalogue of bad input: each kind, the message it must give, and the proof that nothing was lost.

Every case runs the ``delta-twin`` command (in process) the way a user would, on an output folder
that already holds an earlier complete result, and checks: exit code 1, one ``ERROR:`` line that
names what is wrong and where, no traceback, the earlier result byte-identical, no temporary
folder left, and (for inputs that cannot succeed) an answer within seconds, before any long work.
The README's table "What bad input gets" lists these classes. Interruptions at precise moments
are in test_interruptions.py; the generated cases in tests/unit/test_bad_input_properties.py.
"""
from __future__ import annotations

import shutil
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
import yaml

from delta_twin.cli.main import main
from delta_twin.core.contract import JOINT_REFERENCE
from delta_twin.io.bag import BagReader, BagWriter
from delta_twin.testing.synthetic import config_with, make_measurement, write_bag, write_csv
from outputs import digest  # noqa: E402  (tests/outputs.py)

pytestmark = pytest.mark.filterwarnings("ignore::delta_twin.io.measurement.MeasurementWarning")


@pytest.fixture(scope="module")
def earlier(tmp_path_factory):
    """An earlier complete result of `delta-twin run reference` (the folder every case points --out at)."""
    out = tmp_path_factory.mktemp("earlier") / "out"
    assert main(["run", "reference", "--out", str(out), "--quiet"]) == 0
    return out


@pytest.fixture(scope="module")
def measurement():
    """A short recording of the nominal robot (joints at 500 Hz, tracker at 250 Hz)."""
    return make_measurement(config_with(), joint_rate_hz=500.0, seed=3)


@pytest.fixture
def case(tmp_path, earlier, capsys):
    """Run one command on a copy of the earlier result; check what every bad input must give."""
    out = tmp_path / "out"
    shutil.copytree(earlier, out)
    before = digest(out)

    def run(args: list[str], match: str, within_s: float = 10.0) -> str:
        t0 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            code = main([*args, "--out", str(out), "--quiet"])
        wall = time.perf_counter() - t0
        err = capsys.readouterr().err
        assert code == 1, err
        lines = [line for line in err.splitlines() if line.startswith("ERROR: ")]
        assert len(lines) == 1 and match in lines[0], err
        assert "Traceback" not in err
        assert digest(out) == before                                   # the earlier result, byte-identical
        assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == []   # no temporary folder
        assert wall < within_s, f"took {wall:.1f} s"
        return lines[0]
    return run


def _overlay(tmp_path: Path, data: dict) -> Path:
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


# -- configuration -------------------------------------------------------------------------------
@pytest.mark.parametrize("data, match", [
    ({"trajectory": {"displacement_deg": [170.0, 41.0, -36.0]}},
     "leaves the reachable workspace at t = 0.1225 s: arm B reaches its serial singularity"),
    ({"robot": {"rod": {"mass_kg": False}}}, "key 'robot.rod.mass_kg' = False must be a number"),
    ({"robot": {"rod": {"mass_kg": True}}}, "key 'robot.rod.mass_kg' = True must be a number"),
    ({"robot": {"rod": {"length_m": "-1.106"}}}, "key 'robot.rod.length_m' = '-1.106' must be a number"),
    ({"robot": {"rod": {"mass_kg": "five"}}}, "key 'robot.rod.mass_kg' = 'five' must be a number"),
    ({"robot": {"rod": {"length_m": -1.106}}}, "key 'robot.rod.length_m' = -1.106 must be positive"),
    ({"robot": {"rod": {"mass": 1.0}}}, "unknown key 'robot.rod.mass'"),
    ({"robot": {"rod": {"mass_kg": None}}}, "key 'robot.rod.mass_kg' has no value"),
    ({"trajectory": {"start_deg": [0.0, 0.0]}}, "key 'trajectory.start_deg' must list 3 numbers"),
    ({"simulation": {"method": 45}}, "key 'simulation.method' = 45 must be a name"),
    ({"effects": {"friction": {"mu_static": 1.5}}}, "effects.friction: 'mu_static' = 1.5"),
    ({"effects": {"friction": {"mu_static": "0.1"}}}, "effects.friction: 'mu_static' must be a number"),
    ({"effects": {"magic": {}}}, "unknown effect 'magic'"),
])
def test_bad_config(case, tmp_path, data, match):
    path = _overlay(tmp_path, data)
    line = case(["run", "reference", "--model", str(path)], match)
    assert str(path) in line or "reachable workspace" in line       # names the file (or the time and arm)


# -- measurements ----------------------------------------------------------------------------------
def _csv_rows(path: Path) -> list[str]:
    return path.read_text().splitlines()


def test_csv_with_its_header_only(case, tmp_path, measurement):
    src = write_csv(tmp_path / "m.csv", measurement)
    src.write_text(_csv_rows(src)[0] + "\n")
    case(["compare", str(src)], f"{src}: the CSV has its header line only")


@pytest.mark.parametrize("shift_s", [3600.0, 1e6])
def test_csv_with_a_gap_in_its_stamps(case, tmp_path, measurement, shift_s):
    src = write_csv(tmp_path / "m.csv", measurement)
    rows = _csv_rows(src)
    half = len(rows) // 2
    shifted = [",".join([repr(float(r.split(",")[0]) + shift_s)] + r.split(",")[1:]) for r in rows[half:]]
    src.write_text("\n".join(rows[:half] + shifted) + "\n")
    line = case(["compare", str(src)], "a gap in the recording", within_s=5.0)
    assert f"line {half + 1}" in line and f"jump by {shift_s:.6g}" in line.replace("jump by ", "jump by ")


def test_csv_with_stamps_in_nanoseconds(case, tmp_path, measurement):
    src = write_csv(tmp_path / "m.csv", measurement)
    rows = _csv_rows(src)
    scaled = [",".join([repr(float(r.split(",")[0]) * 1e9)] + r.split(",")[1:]) for r in rows[1:]]
    src.write_text("\n".join(rows[:1] + scaled) + "\n")
    case(["compare", str(src)], "not a robot's recording in seconds", within_s=5.0)


def test_bag_with_only_the_command(case, tmp_path, measurement):
    full = write_bag(tmp_path / "full", measurement)
    only = tmp_path / "only_reference"
    reader = BagReader(full)
    with BagWriter(only) as bag:
        bag.add_topic(JOINT_REFERENCE, reader.topics()[JOINT_REFERENCE][0], "latched")
        for _topic, _type, t_ns, cdr in reader.raw_messages([JOINT_REFERENCE]):
            bag.write_raw(JOINT_REFERENCE, t_ns, cdr)
    case(["compare", str(only)], f"{only}: nothing measured to compare: the bag holds only {JOINT_REFERENCE}",
         within_s=5.0)


@pytest.mark.parametrize("where", [0.5, 0.97])
def test_bag_with_bytes_overwritten(case, tmp_path, measurement, where):
    bag = write_bag(tmp_path / "damaged", measurement)
    mcap = next(bag.glob("*.mcap"))
    data = bytearray(mcap.read_bytes())
    at = int(len(data) * where)
    data[at:at + 64] = b"\xff" * 64
    mcap.write_bytes(bytes(data))
    case(["compare", str(bag)], f"{bag}", within_s=5.0)


def test_short_csv_from_the_middle_of_the_motion_is_compared_with_a_warning(tmp_path, measurement, capsys):
    """Seven rows from mid-motion: a valid (if poor) result, but never without a word of warning."""
    src = write_csv(tmp_path / "m.csv", measurement)
    rows = _csv_rows(src)
    mid = len(rows) // 2
    src.write_text("\n".join([rows[0]] + rows[mid:mid + 7]) + "\n")
    with pytest.warns(Warning) as caught:
        code = main(["compare", str(src), "--out", str(tmp_path / "cmp"), "--quiet"])
    assert code == 0, capsys.readouterr().err
    text = " ".join(str(w.message) for w in caught)
    assert "few samples" in text
    report = (tmp_path / "cmp" / "report.md").read_text()
    assert "few samples" in report and "starts in motion" in report


# -- output locations --------------------------------------------------------------------------------
def test_out_naming_a_file_is_refused_before_the_work(tmp_path, capsys):
    target = tmp_path / "a_file"
    target.write_text("mine")
    t0 = time.perf_counter()
    assert main(["run", "S3", "--out", str(target), "--quiet"]) == 1
    assert "is a file, not a folder" in capsys.readouterr().err
    assert time.perf_counter() - t0 < 5.0 and target.read_text() == "mine"


def test_out_holding_someone_elses_files_is_refused_before_the_work(tmp_path, capsys):
    (tmp_path / "notes.txt").write_text("mine")
    t0 = time.perf_counter()
    assert main(["run", "S3", "--out", str(tmp_path), "--quiet"]) == 1
    assert "holds files delta_twin did not write" in capsys.readouterr().err
    assert time.perf_counter() - t0 < 5.0 and (tmp_path / "notes.txt").read_text() == "mine"


def test_the_measured_values_survive_the_catalogue_fixture(measurement):
    """The fixture is a real recording (guards the cases above against an empty measurement)."""
    assert len(measurement.t_joints) > 90 and np.all(np.isfinite(measurement.tau))
