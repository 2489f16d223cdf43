"""docs/new-effect.md, run as written: a user's effect (a cable-harness spring) that diagnose finds.

The code blocks of the tutorial that start with a file-name comment (``# cable_spring.py``)
are written to a temporary folder as those files and used from there, so the test runs the
tutorial's code itself.
"""
import importlib.util
import re
from pathlib import Path

import pytest
import yaml

from delta_twin.core.contract import PAPER_CHANNELS, VECTOR_CHANNELS
from delta_twin.io.config import load_config
from delta_twin.effects.base import EFFECTS
from delta_twin.testing.synthetic import make_measurement, write_bag

TUTORIAL = Path(__file__).resolve().parents[2] / "docs" / "new-effect.md"
pytestmark = pytest.mark.filterwarnings("ignore::delta_twin.io.measurement.MeasurementWarning")


def tutorial_files() -> dict:
    """{file name: content} of every fenced block whose first line is '# <file name>'."""
    files = {}
    for body in re.findall(r"```[a-z]*\n(.*?)```", TUTORIAL.read_text(), flags=re.S):
        first = body.splitlines()[0]
        m = re.fullmatch(r"# ([\w.]+\.(?:py|yaml))", first.strip())
        if m:
            files[m.group(1)] = body
    return files


@pytest.fixture
def tutorial_dir(tmp_path, monkeypatch):
    files = tutorial_files()
    assert set(files) == {"cable_spring.py", "my_plugins.yaml", "tutorial_steps.py"}
    for name, text in files.items():
        (tmp_path / name).write_text(text)
    monkeypatch.chdir(tmp_path)              # the plugins entry is a path relative to where one runs
    yield tmp_path
    EFFECTS.pop("cable_spring", None)


def test_the_tutorial_effect_is_found_and_the_error_falls(tutorial_dir):
    assert yaml.safe_load((tutorial_dir / "my_plugins.yaml").read_text()) == {"plugins": ["cable_spring.py"]}
    # the robot "as built": the harness is there (k = 1.5 N m/rad, slack at the start pose)
    truth = load_config(["my_plugins.yaml"])
    truth = truth.with_effects({"cable_spring": {"stiffness_N_m_rad": 1.5, "rest_angle_rad": 0.0}})
    write_bag(tutorial_dir / "recording", make_measurement(truth, seed=4))
    spec = importlib.util.spec_from_file_location("tutorial_steps", tutorial_dir / "tutorial_steps.py")
    steps = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(steps)

    diagnosis, before, after = steps.tutorial(
        "recording", "my_plugins.yaml", "fitted.yaml",
        candidates=["cable_spring", "friction", "payload_mass", "motor_viscous_friction", "motor_coulomb_friction"])

    assert diagnosis.ranking[0].name == "cable_spring"
    assert diagnosis.selected == ["cable_spring"] and diagnosis.verdict == "explained"
    overlay = yaml.safe_load((tutorial_dir / "fitted.yaml").read_text())
    assert overlay["plugins"] == ["cable_spring.py"]          # a user's effect: the overlay loads its module
    fitted = overlay["effects"]["cable_spring"]
    assert fitted["stiffness_N_m_rad"] == pytest.approx(1.5, rel=0.2)
    for ch in (c for c in PAPER_CHANNELS if c not in VECTOR_CHANNELS):      # the torques TA, TB, TC
        assert after.channels[ch].rms < 0.5 * before.channels[ch].rms
        assert after.channels[ch].rms < 1.5 * after.channels[ch].noise_floor
