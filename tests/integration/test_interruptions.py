"""Interrupted at a precise moment, a run leaves the old complete result or the new one, and no temporary folder.

The moment is made reproducible by DELTA_TWIN_SIGNAL_AT=<moment>:<signal> (delta_twin.io.files.moment):
the process signals itself exactly there. ``delta-twin run reference`` takes about two seconds.
"""
import os
import subprocess
import sys
from pathlib import Path

import pytest
from outputs import digest  # noqa: E402  (tests/outputs.py)


def _run(out: Path, signal_at: str | None = None) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    env.pop("DELTA_TWIN_SIGNAL_AT", None)
    if signal_at:
        env["DELTA_TWIN_SIGNAL_AT"] = signal_at
    root = Path(__file__).resolve().parents[2]
    env["PYTHONPATH"] = os.pathsep.join([str(root)] + [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p])
    return subprocess.run([sys.executable, "-m", "delta_twin", "run", "reference", "--out", str(out), "--quiet"],
                          env=env, capture_output=True, text=True, timeout=300)


@pytest.fixture(scope="module")
def earlier(tmp_path_factory):
    out = tmp_path_factory.mktemp("earlier") / "out"
    proc = _run(out)
    assert proc.returncode == 0, proc.stderr
    return out


@pytest.mark.parametrize("moment, signal_name, code", [
    ("bag-complete", "SIGTERM", 143),         # right after the bag is renamed into place in the new folder
    ("folder-complete", "SIGTERM", 143),      # everything written, not yet in place: the old result stays
    ("folder-complete", "SIGINT", 130),
    ("folder-replaced", "SIGTERM", 143),      # just swapped in: the new result, complete
])
def test_interrupted_at_a_precise_moment(tmp_path, earlier, moment, signal_name, code):
    import shutil

    out = tmp_path / "out"
    shutil.copytree(earlier, out)
    (out / "summary.json").write_text((out / "summary.json").read_text().replace('"scenario"', '"scenario" ', 1))
    before = digest(out)                      # the earlier result, marked so that a new one tells apart
    proc = _run(out, f"{moment}:{signal_name}")
    assert proc.returncode == code, proc.stderr
    assert proc.stderr.strip().splitlines()[-1].startswith("ERROR: ")
    assert "Traceback" not in proc.stderr
    after = digest(out)
    if moment in ("bag-complete", "folder-complete"):
        assert after == before                 # byte-identical old result
    else:
        assert after != before and set(after) == set(before)   # the whole new result, nothing mixed
        assert (out / "summary.json").read_text().count('"scenario" ') == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]   # no temporary folder left
