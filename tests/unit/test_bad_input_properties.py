"""Generated bad input (Hypothesis): malformed CSVs, bag metadata and config overlays.

Property: every input either loads (a valid Measurement, bag or Config) or fails with a
delta_twin error (which the CLI prints as ``ERROR: ...`` with exit code 1, see
tests/integration/test_catalogue.py) naming the file, within a couple of seconds. Never another
exception type (a traceback), never a hang. Seeds are fixed (derandomize) so runs are repeatable.
"""
from __future__ import annotations

import shutil
import string
import time
import warnings
from pathlib import Path

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from delta_twin.core.contract import CSV_COLUMNS
from delta_twin.core.errors import DeltaTwinError

ROOT = Path(__file__).resolve().parents[2]
LEGACY_BAG = Path(__file__).resolve().parent / "data" / "legacy_measurement_bag"
SETTINGS = settings(max_examples=60, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
LIMIT_S = 3.0

cells = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=64).map(repr),
    st.floats(-4.0, 4.0).map(lambda x: f"{x:.6f}"),
    st.just(""),
    st.text(alphabet=string.ascii_letters + string.digits + ".-+e ", max_size=8),
)
headers = st.lists(st.one_of(st.sampled_from(CSV_COLUMNS), st.text(alphabet=string.ascii_lowercase + "_", min_size=1,
                                                                   max_size=6)),
                   min_size=1, max_size=9)


@st.composite
def csv_texts(draw):
    header = draw(headers)
    n = draw(st.integers(0, 40))
    stamps = draw(st.lists(st.floats(-10.0, 1e7, allow_nan=False), min_size=n, max_size=n))
    if draw(st.booleans()):
        stamps = sorted(stamps)
    rows = []
    for i in range(n):
        width = len(header) + draw(st.sampled_from([0, 0, 0, -1, 1]))
        row = [draw(cells) for _ in range(max(width, 0))]
        if "t" in header and row and header.index("t") < len(row) and draw(st.booleans()):
            row[header.index("t")] = repr(stamps[i])
        rows.append(",".join(row))
    return "\n".join([",".join(header)] + rows) + draw(st.sampled_from(["\n", "", "\n\n", "\r\n"]))


def _loads_or_refuses(fn, *args, **kwargs):
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            fn(*args, **kwargs)
        except DeltaTwinError as exc:
            assert str(exc), "an error must say what is wrong"
    assert time.perf_counter() - t0 < LIMIT_S


@SETTINGS
@given(text=csv_texts())
def test_generated_csvs_load_or_are_refused(tmp_path, text):
    from delta_twin.io.measurement import load_measurement

    path = tmp_path / "m.csv"
    path.write_text(text)
    _loads_or_refuses(load_measurement, path)


yaml_values = st.recursive(
    st.one_of(st.none(), st.booleans(), st.integers(-10, 10**12), st.floats(allow_nan=True), st.text(max_size=12)),
    lambda children: st.one_of(st.lists(children, max_size=4),
                               st.dictionaries(st.text(max_size=10), children, max_size=4)),
    max_leaves=12)


@SETTINGS
@given(doc=st.one_of(yaml_values, st.text(max_size=200)), keep=st.booleans())
def test_generated_bag_metadata_loads_or_is_refused(tmp_path, doc, keep):
    """metadata.yaml replaced by generated YAML (or text), the MCAP file kept or not."""
    from delta_twin.io.measurement import load_measurement

    bag = tmp_path / "bag"
    shutil.rmtree(bag, ignore_errors=True)
    shutil.copytree(LEGACY_BAG, bag)
    if not keep:
        for f in bag.glob("*.mcap"):
            f.unlink()
    meta = bag / "metadata.yaml"
    if isinstance(doc, str) and doc and not keep:
        meta.write_text(doc)
    else:
        original = yaml.safe_load(meta.read_text())
        info = original["rosbag2_bagfile_information"]
        key = sorted(info)[len(str(doc)) % len(info)]        # a field of the real metadata, replaced
        info[key] = doc
        meta.write_text(yaml.safe_dump(original))
    _loads_or_refuses(load_measurement, bag)


def _config_keys():
    base = yaml.safe_load((ROOT / "config" / "robot.yaml").read_text())
    paths = []

    def walk(node, prefix):
        for k, v in node.items():
            if isinstance(v, dict):
                walk(v, prefix + [k])
            else:
                paths.append(prefix + [k])
    walk(base, [])
    effects = yaml.safe_load((ROOT / "config" / "effects.yaml").read_text())["effects"]
    paths += [["effects", name, p] for name, params in effects.items() for p in params]
    paths += [["effects", "friction", "enabled"], ["scenario", "name"], ["robot", "rod", "unknown_key"]]
    return paths


@SETTINGS
@given(entries=st.lists(st.tuples(st.sampled_from(_config_keys()), yaml_values), min_size=1, max_size=4))
def test_generated_config_overlays_load_or_are_refused(tmp_path, entries):
    from delta_twin.io.config import load_config

    overlay: dict = {}
    for keys, value in entries:
        node = overlay
        for k in keys[:-1]:
            node = node.setdefault(k, {}) if isinstance(node.get(k, {}), dict) else node
        node[keys[-1]] = value
    path = tmp_path / "overlay.yaml"
    path.write_text(yaml.safe_dump(overlay))
    _loads_or_refuses(load_config, [path])


def test_the_properties_can_fail():
    """The check itself: an exception that is not a delta_twin error is caught as a failure."""
    def raises_index_error():
        raise IndexError("index 0 is out of bounds")
    with pytest.raises(IndexError):
        _loads_or_refuses(raises_index_error)
