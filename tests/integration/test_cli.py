"""The delta-twin command line: --help, run, errors as exit codes, nothing overwritten on failure."""
import json
import subprocess
import sys

import pytest

from delta_twin.cli.main import main


def test_help_lists_commands(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    for word in ("run", "study", "--model"):
        assert word in out


def test_module_entry_point_runs():
    proc = subprocess.run([sys.executable, "-m", "delta_twin", "run", "--help"], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 0 and "scenario" in proc.stdout


def test_run_reference_writes_bag_summary_and_plot(tmp_path, capsys):
    out = tmp_path / "ref"
    assert main(["run", "reference", "--out", str(out), "--quiet"]) == 0
    summary = json.loads((out / "summary.json").read_text())["reference"]
    for key in ("v_P_max", "t_v_P_max", "a_P_max", "r_P_final", "energy_balance_rel_error"):
        assert isinstance(summary[key], float)
    assert set(summary["torque_max"]) == {"TA", "TB", "TC"}
    assert len(summary["joint_peaks"]["velocity_deg_s"]) == 3
    assert len(summary["joint_peaks"]["acceleration_deg_s2"]) == 3
    assert summary["joint_peaks"]["velocity_deg_s"][0] == pytest.approx(656.25, abs=0.01)
    assert (out / "bags" / "reference" / "metadata.yaml").is_file()
    assert (out / "reference.png").stat().st_size > 10_000
    printed = capsys.readouterr().out
    assert "paper" in printed and "v_P max" in printed


def test_bad_input_is_an_error_and_keeps_earlier_output(tmp_path, overlay, capsys):
    out = tmp_path / "ref"
    assert main(["run", "reference", "--out", str(out), "--quiet"]) == 0
    before = (out / "summary.json").read_bytes()
    bad = overlay({"robot": {"rod": {"length_m": -1.0}}})
    assert main(["run", "reference", "--model", str(bad), "--out", str(out), "--quiet"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("ERROR:") and "robot.rod.length_m" in err
    assert (out / "summary.json").read_bytes() == before
    assert not list(out.glob("*.partial"))


def test_installed_command_finds_its_config_outside_the_source_tree(tmp_path):
    """The installed delta-twin (no PYTHONPATH, another folder) reads the config it was installed with."""
    import os
    import shutil
    from pathlib import Path

    exe = Path(sys.prefix) / "bin" / "delta-twin"
    if not exe.is_file():
        exe = shutil.which("delta-twin")
    assert exe, "delta-twin is not installed in this environment (make test installs it)"
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    proc = subprocess.run([str(exe), "run", "reference", "--out", str(tmp_path / "out"), "--quiet"], cwd=tmp_path,
                          env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    installed = Path(sys.prefix) / "share" / "delta_twin" / "config" / "robot.yaml"
    assert Path(summary["config_sources"][0]) == installed


@pytest.mark.parametrize("kind", ["file", "under_a_file", "unwritable"])
def test_an_output_location_that_cannot_be_written_is_refused_before_the_work(tmp_path, capsys, kind):
    import os

    if kind == "file":
        out = tmp_path / "taken"
        out.write_text("not a folder")
        match = "is a file, not a folder"
    elif kind == "under_a_file":
        (tmp_path / "taken").write_text("not a folder")
        out = tmp_path / "taken" / "out"
        match = "is a file, so the folder cannot be made"
    else:
        if os.geteuid() == 0:
            pytest.skip("root writes anywhere")
        locked = tmp_path / "locked"
        locked.mkdir(mode=0o500)
        out = locked / "out"
        match = "no permission to write"
    t0 = __import__("time").perf_counter()
    assert main(["run", "S3", "--out", str(out), "--quiet"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("ERROR: --out ") and match in err
    assert __import__("time").perf_counter() - t0 < 5.0          # S3 takes half a minute: nothing was run
