"""A sweep's SPEC (errors naming the file and key, values a function of seed and index), its estimators. No plant runs."""
import numpy as np
import pytest
import yaml

from delta_twin.core.errors import ConfigError
from delta_twin.io.config import ConfigOverlay, load_config
from delta_twin.study.sweep_outputs import ALL_OUTPUTS, expand_outputs, output_unit
from delta_twin.study.sweep_report import sobol_indices, src
from delta_twin.study.sweep_spec import load_spec, overlay_of

BASE = {"model": {"scenario": "S1", "overlay": {"simulation": {"output_rate_hz": 1000.0}}},
        "parameters": {"effects.friction.mu_dynamic": {"distribution": "uniform", "low": 0.05, "high": 0.12},
                       "robot.payload.mass_kg": {"distribution": "normal", "mean": 5.0, "std": 0.1}},
        "n": 40, "seed": 3}


@pytest.fixture
def write(tmp_path):
    def make(doc, name="spec.yaml"):
        path = tmp_path / name
        path.write_text(yaml.safe_dump(doc))
        return path
    return make


def with_(**changes):
    doc = yaml.safe_load(yaml.safe_dump(BASE))
    doc.update(changes)
    return doc


@pytest.mark.parametrize("change, key", [
    ({"nope": 1}, "nope"),
    ({"parameters": {"robot.payload.mas_kg": {"distribution": "uniform", "low": 1, "high": 2}}}, "robot.payload.mas_kg"),
    ({"parameters": {"effects.friction.mu_dynamc": {"distribution": "uniform", "low": 0.05, "high": 0.1}}},
     "effects.friction.mu_dynamc"),
    ({"parameters": {"robot.payload.mass_kg": {"distribution": "gauss", "mean": 5, "std": 1}}},
     "parameters.robot.payload.mass_kg.distribution"),
    ({"parameters": {"robot.payload.mass_kg": {"distribution": "uniform", "low": 5, "high": 4}}},
     "parameters.robot.payload.mass_kg"),
    ({"parameters": {"robot.payload.mass_kg": {"distribution": "normal", "mean": 5, "std": 0}}},
     "parameters.robot.payload.mass_kg.std"),
    ({"parameters": {"robot.payload.mass_kg": {"distribution": "uniform", "low": 4, "hi": 6}}},
     "parameters.robot.payload.mass_kg.hi"),
    ({"parameters": {"robot.name": {"distribution": "list", "values": [1, 2]}}}, "robot.name"),
    ({"design": "sobol", "n": 12}, "n"),
    ({"design": "sobol", "n": 41}, "n"),
    ({"design": "lhs"}, "design"),
    ({"outputs": ["torque_max.TD"]}, "outputs"),
    ({"n": 0}, "n"),
    ({"seed": -1}, "seed"),
    ({"model": {"scenario": "S99"}}, "model.scenario"),
    ({"model": {"scenario": "S1", "overlays": ["missing.yaml"]}}, "model.overlays"),
])
def test_bad_spec_names_the_file_and_the_key(write, change, key):
    path = write(with_(**change))
    with pytest.raises(ConfigError) as exc:
        load_spec(path)
    assert str(path) in str(exc.value) and key in str(exc.value)


def test_grid_needs_design_grid_and_counts_its_runs(write):
    params = {"robot.payload.mass_kg": {"distribution": "grid", "low": 4.0, "high": 6.0, "points": 3},
              "robot.platform.mass_kg": {"distribution": "list", "values": [1.9, 2.1]}}
    with pytest.raises(ConfigError, match="design: grid"):
        load_spec(write(with_(parameters=params)))
    doc = with_(parameters=params, design="grid")
    del doc["n"]
    spec = load_spec(write(doc))
    assert spec.n == 6
    runs = [spec.values(i) for i in range(spec.n)]
    assert {(r["robot.payload.mass_kg"], r["robot.platform.mass_kg"]) for r in runs} == \
        {(m, p) for m in (4.0, 5.0, 6.0) for p in (1.9, 2.1)}
    with pytest.raises(ConfigError, match="has 6 runs"):
        load_spec(write(with_(parameters=params, design="grid", n=5)))


def test_random_values_depend_on_seed_and_index_only(write):
    a = load_spec(write(with_(n=40), "a.yaml"))
    b = load_spec(write(with_(n=400), "b.yaml"))
    c = load_spec(write(with_(seed=4), "c.yaml"))
    assert [a.values(i) for i in range(40)] == [b.values(i) for i in range(40)]
    assert a.values(5) != c.values(5) and a.values(5) != a.values(6)
    mu = np.array([b.values(i)["effects.friction.mu_dynamic"] for i in range(400)])
    m = np.array([b.values(i)["robot.payload.mass_kg"] for i in range(400)])
    assert mu.min() >= 0.05 and mu.max() < 0.12
    assert abs(m.mean() - 5.0) < 4 * 0.1 / np.sqrt(400) and 0.085 < m.std() < 0.115


def test_latin_hypercube_fills_every_stratum(write):
    spec = load_spec(write(with_(design="latin_hypercube", n=20)))
    mu = np.array([spec.values(i)["effects.friction.mu_dynamic"] for i in range(20)])
    strata = np.floor((mu - 0.05) / 0.07 * 20).astype(int)
    assert sorted(strata) == list(range(20))
    again = load_spec(spec.source)
    assert [again.values(i) for i in range(20)] == [spec.values(i) for i in range(20)]


def test_sobol_design_is_saltellis_layout(write):
    spec = load_spec(write(with_(design="sobol", n=64)))          # d = 2: N = 16, blocks A, B, AB_1, AB_2
    assert spec.sobol_base == 16
    rows = np.array([[spec.values(i)[p] for p in spec.names] for i in range(64)])
    a, b, ab1, ab2 = rows[:16], rows[16:32], rows[32:48], rows[48:]
    assert np.array_equal(ab1[:, 0], b[:, 0]) and np.array_equal(ab1[:, 1], a[:, 1])
    assert np.array_equal(ab2[:, 1], b[:, 1]) and np.array_equal(ab2[:, 0], a[:, 0])


def test_an_effect_parameter_overlay_switches_the_effect_on_with_the_value(write):
    spec = load_spec(write(with_(model={"scenario": "reference"})))
    values = spec.values(0)
    cfg = load_config((*spec.overlays, ConfigOverlay("test", overlay_of(values))))
    assert [e.name for e in cfg.effects] == ["friction"]
    assert cfg.effect_parameters("friction")["mu_dynamic"] == values["effects.friction.mu_dynamic"]
    assert cfg.robot.payload_mass_kg == values["robot.payload.mass_kg"]


def test_an_invalid_sample_is_the_loaders_error_naming_the_run():
    with pytest.raises(ConfigError, match=r"spec.yaml: run 3.*robot.payload.mass_kg.*must be positive"):
        load_config([ConfigOverlay("spec.yaml: run 3", overlay_of({"robot.payload.mass_kg": -1.0}))])


def test_outputs_expand_groups_and_every_output_has_a_unit():
    assert expand_outputs(["torque_max", "torque_max.TA"]) == ["torque_max.TA", "torque_max.TB", "torque_max.TC"]
    assert len(expand_outputs(None)) == 18
    assert all(output_unit(o) for o in ALL_OUTPUTS)
    with pytest.raises(ValueError, match="'nope'"):
        expand_outputs(["nope"])


def test_src_of_a_linear_model():
    rng = np.random.default_rng(0)
    x = rng.uniform(0, 1, (500, 3))
    y = 3.0 * x[:, 0] - 1.0 * x[:, 1] + 0.0 * x[:, 2]
    coef, r2 = src(x, y)
    # for independent uniform inputs SRC_j = a_j sigma_j / sigma_y, here 3/sqrt(10), -1/sqrt(10), 0
    assert coef == pytest.approx([3 / np.sqrt(10), -1 / np.sqrt(10), 0.0], abs=0.03)
    assert r2 == pytest.approx(1.0)
    assert src(x[:3], y[:3]) is None


def test_sobol_indices_of_an_additive_and_an_interacting_model():
    from scipy.stats import qmc

    n, d = 2048, 2
    ab = qmc.Sobol(d=2 * d, scramble=True, seed=np.random.default_rng(1)).random(n)
    a, b = ab[:, :d], ab[:, d:]
    blocks = [a, b] + [np.where(np.arange(d) == j, b, a) for j in range(d)]
    x = np.vstack(blocks)
    # additive: y = 2 x1 + x2 on U(0,1): S = (4, 1) / 5, S_T = S
    first, total, used = sobol_indices(2 * x[:, 0] + x[:, 1], n, d)
    assert used == n
    assert first == pytest.approx([0.8, 0.2], abs=0.03) and total == pytest.approx([0.8, 0.2], abs=0.03)
    # product of centred inputs: no first-order effect, all in the interaction
    first, total, _ = sobol_indices((x[:, 0] - 0.5) * (x[:, 1] - 0.5), n, d)
    assert first == pytest.approx([0.0, 0.0], abs=0.05) and total == pytest.approx([1.0, 1.0], abs=0.05)
    # a failed run drops its base sample
    y = 2 * x[:, 0] + x[:, 1]
    y[3] = np.nan
    assert sobol_indices(y, n, d)[2] == n - 1


def test_engines_by_address():
    from delta_twin.core.errors import DeltaTwinError
    from delta_twin.study.engines import open_engine

    with pytest.raises(ConfigError, match="tcp://HOST:PORT"):
        with open_engine("http://127.0.0.1:8786"):
            pass
    try:
        import ray  # noqa: F401
    except ImportError:
        with pytest.raises(DeltaTwinError, match="needs the 'ray' package"):
            with open_engine("ray://127.0.0.1:10001"):
                pass


def test_report_of_a_sobol_sweep_ranks_the_parameter_that_matters(write, tmp_path):
    """write_report on a table made up from a known function (no plant): SRC, Sobol table, failed runs, figures."""
    import pyarrow as pa

    from delta_twin.study.sweep import schema
    from delta_twin.study.sweep_report import write_report

    spec = load_spec(write(with_(design="sobol", n=1024, outputs=["torque_max.TA", "max_abs_deviation.TA"])))
    rows = []
    for i in range(spec.n):
        v = spec.values(i)
        mu, m = v["effects.friction.mu_dynamic"], v["robot.payload.mass_kg"]
        row = {"index": i, "status": "ok", "error": None, **v,
               "torque_max.TA": 100.0 * m + 10.0 * mu, "max_abs_deviation.TA": 1000.0 * (mu - 0.085)}
        if i == 5:
            row.update({"status": "failed", "error": "SimulationError: diverged", "torque_max.TA": None,
                        "max_abs_deviation.TA": None})
        rows.append(row)
    table = pa.Table.from_pylist(rows, schema=schema(spec.names, spec.outputs))
    out = tmp_path / "sweep"
    out.mkdir()
    write_report(out, spec, table, {"engine": "test", "runs_this_time": 1024, "runs_wall_time_s": 1.0,
                                    "runs_per_s": 1024.0})
    report = (out / "report.md").read_text()
    torque = next(line for line in report.splitlines() if line.startswith("| torque_max.TA |"))
    assert torque.endswith("`robot.payload.mass_kg` > `effects.friction.mu_dynamic` (SRC^2) |")
    sobol = report.split("### Sobol indices")[1].split("##")[0]
    line = next(line for line in sobol.splitlines() if line.startswith("| torque_max.TA |"))
    first = [float(cell.split(" / ")[0]) for cell in line.split("|")[2:4]]
    assert line.endswith("| 255 |")                                     # base sample 5 (its A run) left out
    assert 0.9 < first[1] < 1.1 and abs(first[0]) < 0.1              # (10 x 0.02)^2 vs (100 x 0.1)^2 of the variance
    assert "## Failed runs" in report and "SimulationError: diverged" in report
    assert (out / "figures" / "histograms.png").is_file()
    assert (out / "figures" / "scatter_max_abs_deviation_TA.png").is_file()


def test_correlation_ratio_sees_a_v_shape_that_the_src_miss():
    from delta_twin.study.sweep_report import correlation_ratio

    rng = np.random.default_rng(2)
    x = rng.uniform(-1, 1, (400, 2))
    y = np.abs(x[:, 1]) + 0.01 * x[:, 0]          # V-shaped in x2: a maximum |deviation| around the nominal
    coef, r2 = src(x, y)
    eta = correlation_ratio(x, y)
    assert r2 < 0.1 and abs(coef[1]) < 0.15
    assert eta[1] > 0.95 and eta[0] < 0.1


def test_the_digest_is_the_sweeps_contents_not_where_it_was_started(write, tmp_path, monkeypatch):
    path = write(with_())
    monkeypatch.chdir(tmp_path)
    assert load_spec(path.name).digest == load_spec(path.resolve()).digest
    assert load_spec(write(with_(seed=4), "other.yaml")).digest != load_spec(path).digest
