"""delta-twin diagnose of a fleet: a folder of two recordings, locally and on a real Dask cluster, the same result.

Two synthetic robots (delta_twin.testing.synthetic), each with a different hidden effect; the
candidates are limited to those two effects to keep the diagnoses short (~10 s each).
"""
import csv
import json

import pytest

from dask_harness import DaskProcesses
from delta_twin.cli.main import main
from delta_twin.study.fleet import fleet_measurements
from delta_twin.testing.synthetic import config_with, make_measurement, write_bag

pytestmark = pytest.mark.filterwarnings("ignore::delta_twin.io.measurement.MeasurementWarning")
HIDDEN = {"robot_a": ("payload_mass", "mass_error_kg", 0.05),           # 1 % of the 5 kg payload
          "robot_b": ("motor_coulomb_friction", "coulomb_N_m", 0.3)}
EFFECTS = "payload_mass,motor_coulomb_friction"


@pytest.fixture(scope="module")
def recordings(tmp_path_factory):
    folder = tmp_path_factory.mktemp("last_night")
    for seed, (name, (effect, parameter, value)) in enumerate(HIDDEN.items()):
        write_bag(folder / name, make_measurement(config_with(effects={effect: {parameter: value}}), seed=20 + seed))
    return folder


def test_what_makes_a_fleet(recordings, tmp_path):
    assert fleet_measurements([str(recordings / "robot_a")]) is None           # one bag: diagnosed as before
    assert fleet_measurements([str(tmp_path / "nothing.csv")]) is None
    assert [p.name for p in fleet_measurements([str(recordings)])] == ["robot_a", "robot_b"]
    assert len(fleet_measurements([str(recordings / "robot_a"), str(recordings / "robot_b")])) == 2


def _read(out):
    with open(out / "fleet.csv") as f:
        rows = list(csv.DictReader(f))
    diagnoses = {name: json.loads((out / name / "diagnosis.json").read_text()) for name in HIDDEN}
    return rows, diagnoses


@pytest.mark.slow
def test_fleet_locally_and_on_a_cluster(recordings, tmp_path, capsys):
    local = tmp_path / "local"
    assert main(["diagnose", str(recordings), "--out", str(local), "--effects", EFFECTS, "--workers", "2",
                 "--quiet"]) == 0
    rows, diagnoses = _read(local)
    assert [r["robot"] for r in rows] == ["robot_a", "robot_b"]
    for r in rows:
        effect, parameter, value = HIDDEN[r["robot"]]
        assert (r["effect"], r["parameter"], r["verdict"]) == (effect, parameter, "explained")
        assert float(r["value"]) == pytest.approx(value, rel=0.2)
        assert 0 < float(r["uncertainty"]) < 0.15 * value
        assert diagnoses[r["robot"]]["selected"] == [effect]
        assert (local / r["robot"] / "fitted.yaml").is_file() and (local / r["robot"] / "ladder.png").is_file()
    report = (local / "report.md").read_text()
    assert "## Fleet summary" in report and "| robot_a | payload_mass | mass_error_kg |" in report
    import pyarrow.parquet as pq

    assert pq.read_table(local / "fleet.parquet").column("robot").to_pylist() == ["robot_a", "robot_b"]
    capsys.readouterr()

    cluster = DaskProcesses(2, log_dir=tmp_path)
    try:
        remote = tmp_path / "cluster"
        assert main(["diagnose", str(recordings / "robot_a"), str(recordings / "robot_b"), "--out", str(remote),
                     "--effects", EFFECTS, "--cluster", cluster.address, "--quiet"]) == 0
    finally:
        cluster.close()
    assert _read(remote) == (rows, diagnoses)
    assert "Dask scheduler tcp://127.0.0.1" in capsys.readouterr().out


def test_an_unreadable_recording_is_a_failed_row_not_the_fleets_end(recordings, tmp_path):
    bad = tmp_path / "robot_c.csv"
    bad.write_text("t,q_a\n0,zero\n")
    out = tmp_path / "fleet"
    # only the bad one is diagnosed for real here: the good one's diagnosis is the slow test's
    assert main(["diagnose", str(bad), str(tmp_path / "robot_d.csv"), "--out", str(out), "--quiet"]) == 0
    with open(out / "fleet.csv") as f:
        rows = list(csv.DictReader(f))
    assert [(r["robot"], r["verdict"]) for r in rows] == [("robot_c", "failed"), ("robot_d", "failed")]
    assert "robot_c.csv" in rows[0]["error"] and "no such measurement" in rows[1]["error"]


def test_apply_is_refused_for_a_fleet(recordings, tmp_path, capsys):
    assert main(["diagnose", str(recordings), "--out", str(tmp_path / "f"), "--apply", str(tmp_path / "x.yaml"),
                 "--quiet"]) == 1
    assert "DIR/<robot>/fitted.yaml" in capsys.readouterr().err
