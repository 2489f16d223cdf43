"""delta-twin sweep for real: locally, on a Dask scheduler with two worker processes, a worker killed, Ctrl-C.

One small spec throughout: the rigid reference at 1 kHz with the payload and the platform mass on a
grid, one payload value invalid (negative), so 3 of the 12 runs fail and must be recorded, not stop
the sweep. Every sweep of it, wherever and however it ran, must give the same table. The runs use
the dynamic analysis (integrated, about 0.5 s each here, where the kinematic one takes milliseconds) so
that a sweep lasts long enough to be interrupted in the middle.
"""
import os
import signal
import subprocess
import sys
import time

import pyarrow.parquet as pq
import pytest

from dask_harness import DaskProcesses, ROOT, worker_env
from delta_twin.cli.main import main

SPEC = """\
name: tiny
model:
  scenario: reference
  overlay: {simulation: {output_rate_hz: 1000.0, analysis: dynamic}}
parameters:
  robot.payload.mass_kg: {distribution: list, values: [4.8, 5.0, -1.0, 5.2]}
  robot.platform.mass_kg: {distribution: grid, values: [1.9, 2.0, 2.1]}
design: grid
seed: 7
outputs: [max_abs_deviation.TA, rms_deviation, torque_max.TA]
"""
N = 12


@pytest.fixture(scope="module")
def spec(tmp_path_factory):
    path = tmp_path_factory.mktemp("spec") / "tiny.yaml"
    path.write_text(SPEC)
    return path


@pytest.fixture(scope="module")
def local_table(spec, tmp_path_factory):
    out = tmp_path_factory.mktemp("local") / "sweep"
    assert main(["sweep", str(spec), "--out", str(out), "--workers", "2", "--quiet"]) == 0
    return out, pq.read_table(out / "sweep.parquet")


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    c = DaskProcesses(2, log_dir=tmp_path_factory.mktemp("dask"))
    yield c
    c.close()


def test_local_sweep_table_and_report(local_table):
    out, table = local_table
    rows = table.to_pylist()
    assert [r["index"] for r in rows] == list(range(N))
    failed = [r for r in rows if r["status"] == "failed"]
    assert len(failed) == 3 and all(r["robot.payload.mass_kg"] == -1.0 for r in failed)
    assert all("must be positive" in r["error"] and "robot.payload.mass_kg" in r["error"] for r in failed)
    ok = [r for r in rows if r["status"] == "ok"]
    assert all(r["error"] is None and r["torque_max.TA"] > 0 for r in ok)
    # the run at the nominal values (payload 5.0, platform 2.0) is the reference itself: no deviation
    nominal = [r for r in ok if r["robot.payload.mass_kg"] == 5.0 and r["robot.platform.mass_kg"] == 2.0]
    assert len(nominal) == 1 and nominal[0]["max_abs_deviation.TA"] == 0.0
    # a heavier payload needs more torque
    by = {(r["robot.payload.mass_kg"], r["robot.platform.mass_kg"]): r["torque_max.TA"] for r in ok}
    assert by[(4.8, 2.0)] < by[(5.0, 2.0)] < by[(5.2, 2.0)]
    assert _stored_indices(out) == list(range(N))
    report = (out / "report.md").read_text()
    for part in ("## Sensitivity ranking", "SRC `robot.payload.mass_kg`", "## Distribution of each output",
                 "## Outputs against each parameter", "## Failed runs", "## The table"):
        assert part in report
    assert (out / "figures" / "histograms.png").stat().st_size > 5000
    assert (out / "figures" / "scatter_torque_max_TA.png").stat().st_size > 5000
    assert pq.read_table(out / "sweep.parquet").equals(table)
    csv_lines = (out / "sweep.csv").read_text().splitlines()
    assert len(csv_lines) == N + 1


def test_cluster_sweep_gives_the_local_table(spec, local_table, cluster, tmp_path):
    out = tmp_path / "cluster"
    assert main(["sweep", str(spec), "--out", str(out), "--cluster", cluster.address, "--quiet"]) == 0
    assert pq.read_table(out / "sweep.parquet").equals(local_table[1])


def _stored_indices(out):
    """Every run index stored in DIR/runs/, in file order, repeats kept (the run-*.parquet files only: no leftovers)."""
    names = [f.name for f in (out / "runs").iterdir()]
    assert all(n.startswith("run-") and n.endswith(".parquet") for n in names), names
    return sorted(i for n in names for i in pq.read_table(out / "runs" / n)["index"].to_pylist())


def _wait_for_runs(folder, k, proc=None, timeout=120.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if folder.is_dir() and len(list(folder.glob("run-*.parquet"))) >= k:
            return
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"the sweep ended (rc {proc.returncode}) before {k} runs were stored")
        time.sleep(0.05)
    raise AssertionError(f"fewer than {k} runs stored after {timeout} s")


def _sweep_process(args, log):
    """delta-twin sweep as its own process group (as a terminal starts it), SIGINT not inherited as ignored."""
    return subprocess.Popen([sys.executable, "-m", "delta_twin", "sweep", *args], cwd=ROOT, env=worker_env(),
                            stdout=log, stderr=subprocess.STDOUT, start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))


@pytest.mark.slow
def test_a_worker_killed_mid_sweep_every_run_stored_once(spec, local_table, tmp_path):
    cluster = DaskProcesses(2, log_dir=tmp_path)
    try:
        out = tmp_path / "killed"
        with open(tmp_path / "sweep.log", "w") as log:
            proc = _sweep_process([str(spec), "--out", str(out), "--cluster", cluster.address, "--quiet"], log)
            try:
                _wait_for_runs(out / "runs", 2, proc)
                cluster.kill_worker(0)
                assert len(_stored_indices(out)) < N - 1          # killed in the middle: runs still to go
                assert proc.wait(timeout=300) == 0, (tmp_path / "sweep.log").read_text()
            finally:
                if proc.poll() is None:
                    proc.kill()
                    proc.wait()
    finally:
        cluster.close()
    assert _stored_indices(out) == list(range(N))                       # each once, no leftovers
    assert pq.read_table(out / "sweep.parquet").equals(local_table[1])


@pytest.mark.slow
def test_interrupted_local_sweep_resumes_running_only_the_missing(spec, local_table, tmp_path, capsys):
    out = tmp_path / "interrupted"
    with open(tmp_path / "sweep.log", "w") as log:
        proc = _sweep_process([str(spec), "--out", str(out), "--workers", "2", "--quiet"], log)
        try:
            _wait_for_runs(out / "runs", 2, proc)
            os.killpg(proc.pid, signal.SIGINT)          # Ctrl-C: the driver and its local workers all get it
            assert proc.wait(timeout=120) == 130
        finally:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
    text = (tmp_path / "sweep.log").read_text()
    assert "sweep interrupted:" in text and "Traceback" not in text
    stored = sorted(f.name for f in (out / "runs").iterdir())
    k = len(_stored_indices(out))
    assert 2 <= k < N and not (out / "sweep.parquet").exists()
    before = {f: (out / "runs" / f).stat().st_mtime_ns for f in stored}
    assert main(["sweep", str(spec), "--out", str(out), "--workers", "2", "--quiet"]) == 0
    assert f"{k} stored already, {N - k} to run" in capsys.readouterr().out
    assert {f: (out / "runs" / f).stat().st_mtime_ns for f in stored} == before      # nothing redone
    assert _stored_indices(out) == list(range(N))
    assert pq.read_table(out / "sweep.parquet").equals(local_table[1])


@pytest.mark.slow
def test_the_scheduler_gone_the_sweep_says_so_and_a_new_cluster_finishes_it(spec, local_table, tmp_path):
    out = tmp_path / "gone"
    cluster = DaskProcesses(2, log_dir=tmp_path)
    try:
        with open(tmp_path / "sweep.log", "w") as log:
            proc = _sweep_process([str(spec), "--out", str(out), "--cluster", cluster.address, "--quiet"], log)
            try:
                _wait_for_runs(out / "runs", 2, proc)
                os.kill(cluster.scheduler.pid, signal.SIGKILL)
                assert proc.wait(timeout=120) == 1
            finally:
                if proc.poll() is None:
                    os.killpg(proc.pid, signal.SIGKILL)
                    proc.wait()
    finally:
        cluster.close()
    text = (tmp_path / "sweep.log").read_text()
    assert "ERROR:" in text and "lost by the engine" in text and "run the same command again" in text
    stored = len(_stored_indices(out))
    assert 2 <= stored < N
    cluster = DaskProcesses(2, log_dir=tmp_path)
    try:
        assert main(["sweep", str(spec), "--out", str(out), "--cluster", cluster.address, "--quiet"]) == 0
    finally:
        cluster.close()
    assert pq.read_table(out / "sweep.parquet").equals(local_table[1])


def test_another_spec_in_the_same_folder_is_refused(spec, local_table, tmp_path, capsys):
    out, _ = local_table
    other = tmp_path / "other.yaml"
    other.write_text(SPEC.replace("seed: 7", "seed: 8"))
    assert main(["sweep", str(other), "--out", str(out), "--quiet"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("ERROR:") and "holds another sweep" in err and str(other) in err


def test_a_folder_of_other_files_is_refused(spec, tmp_path, capsys):
    (tmp_path / "mine.txt").write_text("keep")
    assert main(["sweep", str(spec), "--out", str(tmp_path), "--quiet"]) == 1
    assert "not a sweep's" in capsys.readouterr().err
    assert (tmp_path / "mine.txt").read_text() == "keep"
