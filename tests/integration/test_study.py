"""`delta-twin study` end to end on a subset (reference and S1): bags, plots, summary, report."""
import json

from delta_twin.cli.main import main
from delta_twin.io.bag import BagReader
from delta_twin.io.files import RUN_MARKER


def test_study_of_s1_writes_everything_and_the_paper_side_by_side(tmp_path, capsys):
    out = tmp_path / "results"
    assert main(["study", "--out", str(out), "--scenarios", "S1", "--quiet", "--jobs", "2"]) == 0
    printed = capsys.readouterr().out
    assert f"report at {out / 'report.md'}" in printed                 # the final path, not a temporary one
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["scenarios"]) == {"S1"}
    s1 = summary["scenarios"]["S1"]
    # the paper's S1 torque deviations (0.51 / 0.21 / 0.24 N m) beside ours, same order of magnitude
    for ch in ("TA", "TB", "TC"):
        assert 0.3 < s1["max_abs_deviation"][ch] / s1["paper_max_abs_deviation"][ch] < 3.0
    assert s1["max_abs_deviation"]["r_P"] < 1e-6                          # friction leaves the motion alone
    assert summary["verification"]["energy_balance_rel_error"] < 1e-6           # the ideal model: work = energy
    for name in ("reference", "S1"):
        assert BagReader(out / "bags" / name).message_count > 0
    assert (out / "plots" / "S1_deviation.png").stat().st_size > 10_000
    report = (out / "report.md").read_text()
    assert "S1" in report and "paper" in report
    assert (out / RUN_MARKER).is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results"]      # no temporary folder left
