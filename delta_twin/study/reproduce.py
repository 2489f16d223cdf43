"""The paper's study: the reference and S1-S7, deviations, additivity, bags, report.

Every scenario runs through the same Plant as the plant node, is recorded as a rosbag2 bag
under ``DIR/bags/<name>/`` and compared with the reference on the same stamps:
e_X = X_p - X for X in r_P, v_P, a_P (magnitudes, as the paper) and TA, TB, TC. For the
combined scenarios the additive prediction is the sum of the single-effect deviations, and the
report says how far the combined run is from it. Clearance scenarios run twice: as the paper
states them (no preload) and with preloaded rod pairs (``*_preload``).
"""
from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from delta_twin.study import paper
from delta_twin.io.files import replaced_folder, write_json, write_text
from delta_twin.io.records import write_run_bag
from delta_twin.core.contract import PAPER_CHANNELS as CHANNELS
from delta_twin.core.contract import UNITS
from delta_twin.core.results import PlantResult
from delta_twin.study.scenarios import scenario_config, simulate_scenario
from delta_twin.study.summary import format_table, reference_summary, reference_table
from delta_twin.core.trajectory import QuinticTrajectory
# e_X and its dominant frequency: the residual engine's (importable from here as before)
from delta_twin.twin.residuals import deviation_series, dominant_frequency  # noqa: F401



@dataclass(frozen=True)
class StudyCase:
    name: str                       # scenario name = config/scenarios/<name>.yaml = summary.json key
    components: tuple[str, ...] = ()    # single-effect scenarios whose deviations sum to the additive prediction
    paper_key: str | None = None    # the paper's scenario this one reproduces


CASES = (
    StudyCase("S1", paper_key="S1"),
    StudyCase("S2", paper_key="S2"),
    StudyCase("S3", paper_key="S3"),
    StudyCase("S3_preload", paper_key="S3"),
    StudyCase("S4", ("S1", "S2"), "S4"),
    StudyCase("S5", ("S1", "S3"), "S5"),
    StudyCase("S5_preload", ("S1", "S3_preload"), "S5"),
    StudyCase("S6", ("S2", "S3"), "S6"),
    StudyCase("S6_preload", ("S2", "S3_preload"), "S6"),
    StudyCase("S7", ("S1", "S2", "S3"), "S7"),
    StudyCase("S7_preload", ("S1", "S2", "S3_preload"), "S7"),
)


def _stats(series: dict[str, np.ndarray]) -> tuple[dict, dict]:
    return ({ch: float(np.max(np.abs(e))) for ch, e in series.items()},
            {ch: float(np.sqrt(np.mean(e * e))) for ch, e in series.items()})


def select_cases(names: Sequence[str] | None) -> list[StudyCase]:
    """The requested cases plus the single-effect cases their additive predictions need, in study order."""
    if not names:
        return list(CASES)
    by_name = {c.name: c for c in CASES}
    unknown = [n for n in names if n not in by_name]
    if unknown:
        from delta_twin.core.errors import ConfigError

        raise ConfigError(f"--scenarios: unknown scenario '{unknown[0]}' (known: {', '.join(by_name)})")
    wanted = set(names)
    for n in names:
        wanted.update(by_name[n].components)
    return [c for c in CASES if c.name in wanted]


def _simulate_worker(cfg: dict) -> PlantResult:
    return simulate_scenario(cfg, progress=False)[0]


def _run_all(configs: dict, jobs: int, progress: bool, print_fn: Callable) -> dict[str, PlantResult]:
    """Run every scenario, in ``jobs`` worker processes (each run is deterministic: same result serially)."""
    from concurrent.futures import ProcessPoolExecutor, as_completed

    from tqdm import tqdm

    results: dict[str, PlantResult] = {}
    bar = tqdm(total=len(configs), desc="study", unit="run", disable=not progress)

    say = bar.write if progress else print_fn      # lines above the bar, not through it

    def done(name, result):
        results[name] = result
        bar.update(1)
        bar.set_postfix_str(f"last: {name}")
        say(f"  {name:<11} {configs[name].scenario_description}: "
            f"{result.info['wall_time_s']:.1f} s wall, {_solved_by(result.info)}")

    say(f"study: {len(configs)} runs in {max(jobs, 1)} worker process(es), the clearance runs first "
        "(each takes about a minute)")

    # the longest runs (clearance with flexibility) first, so that the workers finish together
    def weight(name):
        on = {e.name for e in configs[name].effects}
        return -(("clearance" in on) * 2 + ("flexibility" in on))
    order = sorted(configs, key=weight)
    try:
        if jobs <= 1:
            for name in order:
                done(name, _simulate_worker(configs[name]))
        else:
            with ProcessPoolExecutor(max_workers=jobs) as pool:
                futures = {pool.submit(_simulate_worker, configs[name]): name for name in order}
                for future in as_completed(futures):
                    done(futures[future], future.result())
    finally:
        bar.close()
    return results


def run_study(out: Path, models: Sequence[str] = (), progress: bool = True, print_fn: Callable = print,
              scenarios: Sequence[str] | None = None, jobs: int | None = None) -> dict:
    if jobs is None:
        jobs = min(2, os.cpu_count() or 1)

    final = Path(out)
    cases = select_cases(scenarios)
    wall0 = time.perf_counter()
    names = ["reference"] + [c.name for c in cases]
    configs = {name: scenario_config(name, models) for name in names}   # every config checked before any run
    with replaced_folder(final, "delta-twin study") as out:             # one folder, one study: all or nothing
        (out / "plots").mkdir()
        summary = _study(out, models, progress, cases, names, configs, jobs, wall0, print_fn)
    print_fn(f"\nstudy done in {summary['study_wall_time_s']:.0f} s: report at {final / 'report.md'}")
    return summary


def _study(out: Path, models, progress, cases, names, configs, jobs, wall0, print_fn) -> dict:
    """The study's runs and outputs, written into ``out`` (a new folder that replaces --out when complete)."""
    from delta_twin.study.plots import plot_deviations, plot_reference

    results = _run_all(configs, jobs, progress, print_fn)
    for name in names:
        cfg = configs[name]
        command = QuinticTrajectory.from_config(cfg).sample(cfg.simulation.output_rate_hz)
        write_run_bag(out / "bags" / name, results[name], command, overwrite=True, robot=cfg.robot)
    trajectory = QuinticTrajectory.from_config(configs["reference"])
    ref = results["reference"]
    summary = {"reference": reference_summary(ref, trajectory), "scenarios": {},
               "config_sources": list(scenario_config("reference", models).sources)}
    plot_reference(ref, out / "plots" / "reference.png")
    series = {}
    for case in cases:
        res = results[case.name]
        res.info["description"] = configs[case.name].scenario_description
        series[case.name] = deviation_series(res, ref)
        max_abs, rms = _stats(series[case.name])
        entry = {
            "description": res.info.get("description", ""),
            "max_abs_deviation": max_abs,
            "rms_deviation": rms,
            "max_abs_vector_deviation": {
                "r_P": float(np.max(np.linalg.norm(res.p - ref.p, axis=1))),
                "v_P": float(np.max(np.linalg.norm(res.v - ref.v, axis=1))),
                "a_P": float(np.max(np.linalg.norm(res.a - ref.a, axis=1))),
            },
            "start_offset_r_P_m": float(np.linalg.norm(res.p[0] - ref.p[0])),
            "dominant_frequency_Hz": {ch: dominant_frequency(ref.t, series[case.name][ch]) for ch in ("TA", "TB", "TC")},
            "wall_time_s": float(res.info["wall_time_s"]),
            "real_time_factor": float((ref.t[-1] - ref.t[0]) / res.info["wall_time_s"]),
            "n_steps": int(res.info["n_steps"]),
            "analysis": res.info["analysis"],
            "effects": res.info["effects"],
        }
        if case.paper_key:
            entry["paper_max_abs_deviation"] = paper.SCENARIOS[case.paper_key]
        if case.components:
            additive = {ch: sum(series[c][ch] for c in case.components) for ch in CHANNELS}
            add_max, add_rms = _stats(additive)
            diff_max, _ = _stats({ch: series[case.name][ch] - additive[ch] for ch in CHANNELS})
            entry["additive_max_abs_deviation"] = add_max
            entry["additive_rms_deviation"] = add_rms
            entry["combined_minus_additive_max_abs"] = diff_max
            entry["combined_over_additive_max"] = {ch: (max_abs[ch] / add_max[ch] if add_max[ch] > 0 else None)
                                                  for ch in CHANNELS}
            plot_deviations(ref.t, series[case.name], out / "plots" / f"{case.name}_deviation.png",
                            f"{case.name}: combined run vs. sum of {' + '.join(case.components)}", additive)
        else:
            plot_deviations(ref.t, series[case.name], out / "plots" / f"{case.name}_deviation.png",
                            f"{case.name}: deviation from the ideal model")
        summary["scenarios"][case.name] = entry
    summary["verification"] = verification(ref, configs["reference"], results, configs, progress)
    summary["study_wall_time_s"] = time.perf_counter() - wall0
    write_json(out / "summary.json", summary)
    write_text(out / "report.md", render_report(summary, cases))
    print_fn("")
    print_fn(format_table(reference_table(summary["reference"])))
    print_fn("")
    print_fn(scenario_table_text(summary, cases))
    return summary


def verification(ref: PlantResult, ref_cfg: dict, results: dict, configs: dict, progress: bool) -> dict:
    """Checks against analytic cases and under step refinement, recorded beside the results."""
    from delta_twin.effects.flexibility import euler_bernoulli_free_free, free_free_frequencies
    from delta_twin.core.kinematics import DeltaKinematics
    from delta_twin.plant.loop import energy_balance_rel_error

    robot = ref_cfg.robot
    kin = DeltaKinematics(robot)
    # the integrated plant (Pinocchio, loops closed by constraints): the reference solution, which the
    # closed form checks (the kinematic analysis is built on that closed form) and the faster analyses meet
    ref_dynamic = simulate_scenario(ref_cfg.with_simulation(analysis="dynamic"), progress)[0]
    P, V, A = kin.motion(ref_dynamic.q, ref_dynamic.dq, ref_dynamic.ddq)
    steel = dict(length_m=robot.rod_length_m, diameter_m=robot.rod_diameter_m,
                 mass_kg=robot.density_kg_m3 * np.pi * robot.rod_diameter_m**2 / 4 * robot.rod_length_m,
                 youngs_modulus_Pa=robot.youngs_modulus_Pa)
    segments = int(ref_cfg.effect_parameters("flexibility")["segments"])
    rfe = free_free_frequencies(segments=segments, n_modes=4, **steel)[::2]
    out = {
        "energy_balance_rel_error": energy_balance_rel_error(ref),
        "closed_form_max_error": {"r_P_m": float(np.abs(ref_dynamic.p - P).max()),
                                  "v_P_m_s": float(np.abs(ref_dynamic.v - V).max()),
                                  "a_P_m_s2": float(np.abs(ref_dynamic.a - A).max())},
        "free_free_rod_Hz": {"rfe": [float(f) for f in rfe],
                             "euler_bernoulli": [float(f) for f in euler_bernoulli_free_free(n_modes=2, **steel)],
                             "paper_adams": [78.68, 216.4], "segments": segments},
        "refinement": {},
    }
    # the faster analyses (kinematic: rigid robot, ideal joints, no integration; linearised: elastic rods)
    # against the integrated plant, the reference solution: the ideal robot and, where run, S1 and S2
    # (their deviations from the ideal robot too)
    out["fast_vs_dynamic"] = {"reference": {"analysis": ref.info["analysis"], **_agreement(ref, ref_dynamic)}}
    for name in ("S1", "S2"):
        if name in results and results[name].info["analysis"] != "dynamic":
            dynamic = simulate_scenario(configs[name].with_simulation(analysis="dynamic"), progress)[0]
            entry = {"analysis": results[name].info["analysis"], **_agreement(results[name], dynamic)}
            dev_fast, dev_dynamic = results[name].tau - ref.tau, dynamic.tau - ref_dynamic.tau
            entry["torque_deviation_max_rel"] = float(np.abs(dev_fast - dev_dynamic).max() / np.abs(dev_dynamic).max())
            out["fast_vs_dynamic"][name] = entry
    # the integrated scenarios once more with the tolerance tightened tenfold: how much every maximum moves
    # (the clearance runs' convergence is asserted by tests/test_clearance.py, S7_preload)
    for name in ("S1", "S2"):
        if name not in results or results[name].info["analysis"] != "dynamic":
            continue
        sim = configs[name].simulation
        cfg = configs[name].with_simulation(rtol=sim.rtol / 10, atol=sim.atol / 10)
        tight = simulate_scenario(cfg, progress)[0]
        base = _stats(deviation_series(results[name], ref))[0]
        fine = _stats(deviation_series(tight, ref))[0]
        # a deviation below 1e-6 of the channel's own size is at the integration error, numerically
        # zero (friction leaves the motion untouched): it has no maximum to converge
        significant = {ch: fine[ch] > 1e-6 * np.max(np.abs(ref.channel(ch))) for ch in CHANNELS}
        out["refinement"][name] = {ch: abs(base[ch] - fine[ch]) / fine[ch] for ch in CHANNELS if significant[ch]}
    return out


def _agreement(fast: PlantResult, reference: PlantResult) -> dict:
    """How far a run of a faster analysis is from the reference solution: torque maxima, P, v_P and a_P maxima."""
    peaks_f, peaks_r = np.abs(fast.tau).max(axis=0), np.abs(reference.tau).max(axis=0)
    return {"torque_max_rel": float(np.max(np.abs(peaks_f / peaks_r - 1))),
            "r_P_max_m": float(np.abs(fast.p - reference.p).max()),
            "v_P_max_rel": float(abs(fast.channel("v_P").max() / reference.channel("v_P").max() - 1)),
            "a_P_max_rel": float(abs(fast.channel("a_P").max() / reference.channel("a_P").max() - 1))}


def _fmt(x) -> str:
    if x is None:
        return "-"
    if isinstance(x, str):
        return x
    return f"{x:.3g}"


def scenario_rows(summary: dict, cases) -> list[list[str]]:
    rows = []
    for case in cases:
        entry = summary["scenarios"][case.name]
        ours, theirs = entry["max_abs_deviation"], entry.get("paper_max_abs_deviation", {})
        for ch in CHANNELS:
            p = theirs.get(ch)
            ratio = ours[ch] / p if p else None
            rows.append([case.name, f"e_{ch} [{UNITS[ch]}]", _fmt(ours[ch]), _fmt(entry["rms_deviation"][ch]),
                         _fmt(p), _fmt(ratio),
                         _fmt(entry.get("additive_max_abs_deviation", {}).get(ch))])
    return rows


SCENARIO_HEADERS = ["scenario", "channel", "ours max", "ours RMS", "paper max", "ratio", "additive max"]


def scenario_table_text(summary, cases) -> str:
    rows = [SCENARIO_HEADERS] + scenario_rows(summary, cases)
    widths = [max(len(r[i]) for r in rows) for i in range(len(SCENARIO_HEADERS))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths)) for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def verification_text(ver: dict | None) -> str:
    if not ver:
        return ""
    ff = ver["free_free_rod_Hz"]
    lines = ["## Verification", "",
             f"* Energy balance of the ideal model (work of the motors against the change of kinetic plus potential "
             f"energy): relative error {ver['energy_balance_rel_error']:.2g} (required < 1e-6).",
             f"* Integrated plant against the closed-form kinematics: max |error| {ver['closed_form_max_error']['r_P_m']:.2g} m, "
             f"{ver['closed_form_max_error']['v_P_m_s']:.2g} m/s, {ver['closed_form_max_error']['a_P_m_s2']:.2g} m/s^2.",
             f"* Free-free steel rod 20 mm x 1.106 m, first two bending pairs: ours ({ff['segments']} rigid-finite-element "
             f"springs) {ff['rfe'][0]:.1f} / {ff['rfe'][1]:.1f} Hz, Euler-Bernoulli {ff['euler_bernoulli'][0]:.1f} / "
             f"{ff['euler_bernoulli'][1]:.1f} Hz, the paper's ADAMS body {ff['paper_adams'][0]} / {ff['paper_adams'][1]} Hz "
             "(about 4.5 % above Euler-Bernoulli for the stated size)."]
    for name, agree in ver.get("fast_vs_dynamic", {}).items():
        dev = (f", its torque deviation from the ideal robot within {100 * agree['torque_deviation_max_rel']:.2g} %"
               if "torque_deviation_max_rel" in agree else "")
        lines.append(f"* {name}, {agree['analysis']} analysis against the integrated plant (the reference solution): torque maxima "
                     f"within {100 * agree['torque_max_rel']:.2g} % (required 0.5 %), r_P within {agree['r_P_max_m']:.2g} m "
                     f"(required 1e-6 m), v_P and a_P maxima within {100 * agree['v_P_max_rel']:.2g} % and "
                     f"{100 * agree['a_P_max_rel']:.2g} %{dev}.")
    for name, rel in ver.get("refinement", {}).items():
        worst = max(rel, key=rel.get)
        lines.append(f"* {name} with the tolerance tightened tenfold: every maximum moves by at most {100 * rel[worst]:.2g} % "
                     f"({worst}).")
    lines.append("* Clearance with preload (S7_preload): the test suite asserts that every maximum moves by less than 2 % "
                 "when the tolerance is tightened tenfold. Without preload the impacts are chaotic: their maxima change "
                 "with the step, which is why RMS values are reported too.")
    return "\n".join(lines)


def _solved_by(info: dict) -> str:
    """How a run was solved, for a progress line: 'kinematic analysis' or 'N steps'."""
    if info.get("analysis") in ("kinematic", "linearised"):
        return f"{info['analysis']} analysis"
    return f"{info['n_steps']} steps"


def _md_table(headers, rows) -> str:
    out = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(out)


def render_report(summary: dict, cases) -> str:
    from delta_twin.study.report_text import conclusions, differences, model_notes

    ref_rows = [[q, u, _fmt(o), _fmt(p), _fmt(r)] for q, u, o, p, r in reference_table(summary["reference"])]
    parts = [
        "# delta_twin: the Delta robot study, reproduced",
        "",
        "Reference: the MDPI 2023 Delta SIAX D3-1600 study (shared/reference). Numbers below are ours "
        "beside the paper's, with the ratio ours / paper. Deviations e_X = X_p - X from the ideal model; "
        "r_P, v_P, a_P are magnitudes as in the paper. Maxima of clearance runs are dominated by impact "
        "spikes of about 0.1 ms whose size depends on sampling, so RMS values are given as well.",
        "",
        model_notes(summary),
        "",
        "## Reference run (ideal rigid model)",
        "",
        _md_table(["quantity", "unit", "delta_twin", "paper", "ratio"], ref_rows),
        "",
        "![reference](plots/reference.png)",
        "",
        "## Scenarios: maximum absolute deviation from the ideal model",
        "",
        _md_table(SCENARIO_HEADERS, scenario_rows(summary, cases)),
        "",
        "## Combined versus additive",
        "",
        _md_table(["scenario", "channel", "combined max", "additive max", "combined / additive",
                   "max |combined - additive|"],
                  [[c.name, f"e_{ch}", _fmt(summary["scenarios"][c.name]["max_abs_deviation"][ch]),
                    _fmt(summary["scenarios"][c.name]["additive_max_abs_deviation"][ch]),
                    _fmt(summary["scenarios"][c.name]["combined_over_additive_max"][ch]),
                    _fmt(summary["scenarios"][c.name]["combined_minus_additive_max_abs"][ch])]
                   for c in cases if c.components for ch in CHANNELS]),
        "",
        conclusions(summary, cases),
        "",
        "## Where we differ from the paper, and why",
        "",
        differences(summary, cases),
        "",
        verification_text(summary.get("verification")),
        "",
        "## Deviation curves",
        "",
    ]
    for case in cases:
        parts += [f"### {case.name}", "", f"![{case.name}](plots/{case.name}_deviation.png)", ""]
    parts += ["## Run times", "",
              _md_table(["scenario", "wall time [s]", "real-time factor", "analysis", "steps"],
                        [[c.name, _fmt(summary["scenarios"][c.name]["wall_time_s"]),
                          _fmt(summary["scenarios"][c.name]["real_time_factor"]),
                          summary["scenarios"][c.name]["analysis"],
                          str(summary["scenarios"][c.name]["n_steps"])] for c in cases]),
              "", "Kinematic: the rigid robot with ideal joints, solved at every output stamp (no integration: "
              "plant/kinematic.py). Linearised: elastic rods as the rigid motion plus their bending linearised about "
              "it (plant/flexible.py; its assumption: the rods bend by less than 0.02 rad, checked in every run, "
              "the integrated model where it fails). Both are checked against the integrated plant (Verification). "
              "Dynamic: integrated (scipy, error-controlled).",
              "", f"Whole study: {summary['study_wall_time_s']:.0f} s on this machine.", ""]
    return "\n".join(parts)
