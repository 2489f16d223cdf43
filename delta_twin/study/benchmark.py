"""Benchmark: wall time and real-time factor of every study scenario on this machine.

Each row beside the figure measured before the kinematic analysis (PREVIOUS, 2026-12-15, the
README's table) and issue 8's target (TARGETS): reference >= 10x real time at its 10 kHz output
and >= 50x at 1 kHz (the row reference@1kHz), S1 and the payload and motor-friction models >= 20x,
S2/S4 >= 2x, preloaded clearance >= 1x, clearance with impacts >= 0.2x, one core each; the whole
study <= 60 s; a diagnosis over the whole library <= 30 s (a rigid-joint effect hidden) and
<= 120 s (clearance hidden). Prints a table and writes the figures to benchmark.json (or --out).

    python -m delta_twin.study.benchmark [--scenarios reference,S1,...] [--out FILE] [--diagnose] [--study]
    (make benchmark runs every row, --diagnose, --study and --sweep)

A row is a scenario name, NAME@RATE (another output rate: reference@1kHz) or reference+EFFECT (the
ideal robot with one effect at its config/effects.yaml values, e.g. reference+payload_mass).

Sweeps (issue 12, --sweep): throughput [runs/s] of a rigid-joint sweep (S1 at 1 kHz, friction and payload
varied) on 1 and on 2 local workers and their ratio (target >= 1.8), and a --sweep-runs (default 1000)
run sweep's wall time on every core (target <= 60 s), with the per-run overhead (config and outputs).

    python -m delta_twin.study.benchmark --sweep [--sweep-runs N] [--throughput-runs N] [--only-sweep]
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

from delta_twin.plant.loop import Plant
from delta_twin.study.scenarios import scenario_config
from delta_twin.study.reproduce import CASES
from delta_twin.core.trajectory import QuinticTrajectory


#: the figures before the kinematic analysis (2026-12-15, this machine, README): wall time [s], real-time factor
PREVIOUS = {
    "reference": (0.913, 0.219), "reference@1kHz": (0.37, 0.54), "S1": (2.15, 0.0932), "S2": (2.94, 0.068),
    "S3": (25.0, 0.00799), "S3_preload": (18.3, 0.0109), "S4": (7.34, 0.0273), "S5": (28.2, 0.00708),
    "S5_preload": (20.5, 0.00977), "S6": (38.1, 0.00526), "S6_preload": (58.9, 0.0034), "S7": (42.1, 0.00475),
    "S7_preload": (65.7, 0.00304),
}
PREVIOUS_STUDY_S, PREVIOUS_DIAGNOSIS_S = 180.0, 19.2
#: CHOSEN: a row whose run takes under QUICK_RUN_S is timed as the median of REPEATS further runs (a
#: millisecond run's first call pays for cold caches and imports; one run is noise)
QUICK_RUN_S, REPEATS = 1.0, 5
#: the payload and motor-friction models, beside S1 (issue 8: >= 20x like S1)
RIGID_EFFECT_ROWS = ("reference+payload_mass", "reference+motor_viscous_friction", "reference+motor_coulomb_friction")


def target(name: str) -> float:
    """Issue 8's real-time factor for a row."""
    if name == "reference":
        return 10.0
    if name == "reference@1kHz":
        return 50.0
    if name == "S1" or name.startswith("reference+"):
        return 20.0
    if name in ("S2", "S4"):
        return 2.0
    return 1.0 if name.endswith("_preload") else 0.2


def time_scenario(name: str) -> dict:
    """One plant run of a scenario; ``NAME@RATEkHz`` (e.g. reference@1kHz) at another output rate;
    ``reference+EFFECT``: the ideal robot with that effect."""
    scenario, _, rate = name.partition("@")
    scenario, _, effect = scenario.partition("+")
    cfg = scenario_config(scenario)
    if effect:
        cfg = cfg.with_effects({effect: {}})
    if rate:
        try:
            hz = float(rate.lower().removesuffix("khz")) * 1000.0 if rate.lower().endswith("khz") else float(
                rate.lower().removesuffix("hz"))
        except ValueError:
            raise SystemExit(f"benchmark: '{name}': the output rate must read like 1kHz or 500Hz") from None
        cfg = cfg.with_simulation(output_rate_hz=hz)
    trajectory = QuinticTrajectory.from_config(cfg)

    def once():
        t0 = time.perf_counter()
        result = Plant.from_config(cfg).run(trajectory)
        return time.perf_counter() - t0, result

    wall, result = once()
    if wall < QUICK_RUN_S:       # a quick run: a warm one, the median of REPEATS (the first pays for caches)
        walls = [once()[0] for _ in range(REPEATS)]
        wall = float(np.median(walls))
    sim = trajectory.duration_s
    previous = PREVIOUS.get(name)
    return {"scenario": name, "wall_time_s": wall, "simulated_s": sim, "real_time_factor": sim / wall,
            "analysis": result.info["analysis"], "steps": result.info["n_steps"],
            "evaluations": result.info["n_evaluations"], "target_real_time_factor": target(name),
            "met": sim / wall >= target(name),
            "previous_wall_time_s": previous[0] if previous else None,
            "previous_real_time_factor": previous[1] if previous else None}


def time_study() -> dict:
    """Wall time [s] of the whole study (both cores, bags and report included), into a temporary folder."""
    import tempfile

    from delta_twin.study.reproduce import run_study

    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        run_study(Path(tmp) / "study", progress=False, print_fn=lambda *_: None)
        return {"study_wall_time_s": time.perf_counter() - t0, "previous_s": PREVIOUS_STUDY_S, "target_s": 60.0}


def benchmark_diagnosis(measured, out) -> str:
    """What the benchmark times: diagnose one measurement over the whole library; returns the verdict."""
    from delta_twin.twin.diagnose import run_diagnose

    return run_diagnose(measured, (), out, print_fn=lambda *_: None).verdict


def time_diagnosis(hidden: str = "friction") -> dict:
    """Wall time [s] and verdict of benchmark_diagnosis on a measurement with ``hidden`` (friction: S1, the
    benchmark's measurement; clearance: S3_preload's clearance)."""
    import tempfile

    from delta_twin.testing.synthetic import benchmark_measurement, config_with, make_measurement, write_bag

    with tempfile.TemporaryDirectory() as tmp:
        if hidden == "friction":
            path = benchmark_measurement(Path(tmp))
        else:
            cfg = config_with(effects={"clearance": {"preload_N": 1000.0}})
            path = write_bag(Path(tmp) / "benchmark_clearance", make_measurement(cfg, seed=2025), overwrite=True)
        t0 = time.perf_counter()
        verdict = benchmark_diagnosis(path, Path(tmp) / "out")
        return {"diagnosis_wall_time_s": time.perf_counter() - t0, "verdict": verdict, "hidden": hidden,
                "target_s": 30.0 if hidden == "friction" else 120.0}


def _row_text(row: dict) -> str:
    prev = (f"{row['previous_wall_time_s']:8.2f} {row['previous_real_time_factor']:9.3g}"
            if row["previous_wall_time_s"] is not None else f"{'-':>8} {'-':>9}")
    return (f"{row['scenario']:<33} {prev}   {row['wall_time_s']:8.3f} {row['real_time_factor']:9.3g}   "
            f"{row['target_real_time_factor']:>6g}  {'yes' if row['met'] else 'NO':<4} {row['analysis']}")


#: CHOSEN: the issue's rigid-joint sweep: S1 (spherical-joint friction) at 1 kHz, mu_dynamic over the issue's
#: 0.05-0.12 up to S1's mu_static 0.11 (above it the friction effect refuses the sample: a failed run costs
#: nothing and would flatter the throughput) and the payload +- 10 %, a Latin hypercube (any design costs the same)
SWEEP_SPEC = """\
name: benchmark_rigid
model:
  scenario: S1
  overlay: {{simulation: {{output_rate_hz: 1000.0}}}}
parameters:
  effects.friction.mu_dynamic: {{distribution: uniform, low: 0.05, high: 0.11}}
  robot.payload.mass_kg: {{distribution: uniform, low: 4.5, high: 5.5}}
design: latin_hypercube
n: {n}
seed: 12
outputs: [max_abs_deviation, max_abs_vector_deviation, torque_max]
"""


def time_sweep(n: int, workers: int | None, folder: Path) -> dict:
    """One sweep of SWEEP_SPEC with n runs on a local cluster of ``workers`` processes (None: every core)."""
    from delta_twin.study.sweep import run_sweep

    folder.mkdir(parents=True, exist_ok=True)
    spec = folder / f"spec_{n}_{workers}.yaml"
    spec.write_text(SWEEP_SPEC.format(n=n))
    t0, cpu0 = time.perf_counter(), time.process_time()
    state = run_sweep(spec, folder / f"out_{n}_{workers}", workers=workers, progress=False, print_fn=lambda *_: None,
                      report=False)
    wall = time.perf_counter() - t0
    # the driver's own CPU (with the local scheduler in its event loop): what it takes from the workers' cores
    return {"runs": n, "workers": workers or os.cpu_count(), "wall_time_s": wall,
            "driver_cpu_s": time.process_time() - cpu0, "load_average_1min": os.getloadavg()[0],
            "engine_start_s": state["engine_start_s"], "runs_wall_time_s": state["runs_wall_time_s"],
            "runs_per_s": state["runs_per_s"], "failed": state["failed"]}


def per_run_overhead() -> dict:
    """What a sweep adds to one plant run [s]: building its config from the overlays, reducing it to its outputs."""
    from delta_twin.io.config import ConfigOverlay, load_config
    from delta_twin.study.scenarios import simulate_scenario
    from delta_twin.study.sweep import run_outputs
    from delta_twin.study.sweep_spec import overlay_of

    base = (scenario_config("S1").sources[-1],)
    tail = ConfigOverlay("benchmark", {"simulation": {"output_rate_hz": 1000.0}})
    ref, _ = simulate_scenario(load_config((*base, tail)))
    t0 = time.perf_counter()
    k = 20
    for i in range(k):
        cfg = load_config((*base, tail, ConfigOverlay("benchmark", overlay_of({"robot.payload.mass_kg": 5.0 + i / k}))))
    t_cfg = (time.perf_counter() - t0) / k
    t0 = time.perf_counter()
    for _ in range(k):
        run_outputs(ref, ref)
    t_out = (time.perf_counter() - t0) / k
    t0 = time.perf_counter()
    simulate_scenario(cfg)
    return {"config_s": t_cfg, "outputs_s": t_out, "plant_run_s": time.perf_counter() - t0}


def benchmark_sweeps(throughput_runs: int, sweep_runs: int) -> dict:
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        one = time_sweep(throughput_runs, 1, Path(tmp) / "one")
        print(f"sweep, 1 worker    {one['runs_per_s']:9.2f} runs/s  ({throughput_runs} runs; driver CPU "
              f"{one['driver_cpu_s']:.1f} s, load average {one['load_average_1min']:.1f} on {os.cpu_count()} CPUs)",
              flush=True)
        two = time_sweep(throughput_runs, 2, Path(tmp) / "two")
        ratio = two["runs_per_s"] / one["runs_per_s"]
        print(f"sweep, 2 workers   {two['runs_per_s']:9.2f} runs/s  ratio {ratio:.2f} (target >= 1.8; driver CPU "
              f"{two['driver_cpu_s']:.1f} s, load average {two['load_average_1min']:.1f})", flush=True)
        big = time_sweep(sweep_runs, None, Path(tmp) / "big")
        print(f"sweep, {sweep_runs} runs {big['wall_time_s']:9.2f} s on {big['workers']} workers "
              f"({big['runs_per_s']:.2f} runs/s; target: 1000 runs <= 60 s)", flush=True)
    overhead = per_run_overhead()
    print(f"per run: config {1e3 * overhead['config_s']:.1f} ms, outputs {1e3 * overhead['outputs_s']:.1f} ms, "
          f"plant {1e3 * overhead['plant_run_s']:.0f} ms", flush=True)
    return {"one_worker": one, "two_workers": two, "ratio_two_over_one": ratio, "large_sweep": big,
            "per_run_overhead": overhead,
            "targets": {"ratio_two_over_one": 1.8, "sweep_1000_runs_wall_time_s": 60}}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenarios", help="comma-separated subset (default: reference, reference@1kHz, the "
                                            "payload and motor-friction models and every study case)")
    parser.add_argument("--out", default="benchmark.json", help="where to write the figures (JSON)")
    parser.add_argument("--diagnose", action="store_true",
                        help="also time one diagnosis over the whole library: friction hidden, and clearance hidden")
    parser.add_argument("--study", action="store_true", help="also time the whole study (both cores, bags, report)")
    parser.add_argument("--sweep", action="store_true", help="also time sweeps: throughput on 1 and 2 workers, and a "
                        "--sweep-runs run sweep")
    parser.add_argument("--sweep-runs", type=int, default=1000, metavar="N", help="runs of the large sweep (default 1000)")
    parser.add_argument("--throughput-runs", type=int, default=1000, metavar="N",
                        help="runs of each throughput sweep (default 1000)")
    parser.add_argument("--only-sweep", action="store_true", help="time the sweeps only (no scenario table)")
    args = parser.parse_args()
    names = (args.scenarios.split(",") if args.scenarios else
             ["reference", "reference@1kHz", *RIGID_EFFECT_ROWS] + [c.name for c in CASES])
    rows = []
    if args.only_sweep:
        names, args.sweep = [], True
    from delta_twin.study.compile_kernels import warm_up

    warm_s = warm_up() if names else 0.0
    if names:
        print(f"compiled analysis: kernels loaded in {warm_s:.1f} s (compiled on an install's first run: about a minute)")
    print(f"{'row':<33} {'before: wall [s]  x':>19}   {'now: wall [s]  x':>18}   {'target':>6}  met  analysis")
    for name in names:
        row = time_scenario(name)
        rows.append(row)
        print(_row_text(row), flush=True)
    total = sum(r["wall_time_s"] for r in rows)
    print(f"{'total (one after the other)':<33} {sum(PREVIOUS.get(r['scenario'], (0, 0))[0] for r in rows):8.1f}"
          f" {'':9}   {total:8.2f}")
    out = {"machine": {"python": platform.python_version(), "processor": platform.processor() or platform.machine(),
                       "cpus": os.cpu_count()},
           "scenarios": rows, "total_wall_time_s": total, "compiled_kernels_load_s": warm_s,
           "targets": {r["scenario"] + "_real_time_factor": r["target_real_time_factor"] for r in rows}
           | {"study_wall_time_s": 60, "diagnosis_wall_time_s": 30, "diagnosis_clearance_wall_time_s": 120}}
    if args.diagnose:
        for hidden, key in (("friction", "diagnosis"), ("clearance", "diagnosis_clearance")):
            diag = time_diagnosis(hidden)
            before = f"{PREVIOUS_DIAGNOSIS_S:.1f} s before, " if hidden == "friction" else ""
            print(f"diagnosis, {hidden} hidden: {diag['diagnosis_wall_time_s']:.1f} s ({before}target "
                  f"{diag['target_s']:.0f} s; verdict {diag['verdict']})", flush=True)
            out[key] = diag
    if args.study:
        study = time_study()
        print(f"whole study: {study['study_wall_time_s']:.1f} s (before {PREVIOUS_STUDY_S:.0f} s, target 60 s)")
        out["study"] = study
    if args.sweep:
        out["sweep"] = benchmark_sweeps(args.throughput_runs, args.sweep_runs)
    Path(args.out).write_text(json.dumps(out, indent=2) + "\n")
    print(f"figures written to {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
