"""Benchmark: wall time and real-time factor of every study scenario on this machine.

Targets (issue 8, to work towards): reference >= 10x real time at its 10 kHz output and >= 50x
at 1 kHz (the row reference@1kHz), S1 >= 20x, S2/S4 >= 2x, preloaded clearance >= 1x, clearance
with impacts >= 0.2x, one core each; the whole study <= 60 s; a diagnosis over the whole library
<= 30 s. Prints a table and writes the figures to benchmark.json (or --out).

    python -m delta_twin.study.benchmark [--scenarios reference,S1,...] [--out FILE] [--diagnose]   (or: make benchmark)
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

from delta_twin.plant.loop import Plant
from delta_twin.study.scenarios import scenario_config
from delta_twin.study.reproduce import CASES
from delta_twin.core.trajectory import QuinticTrajectory


def time_scenario(name: str) -> dict:
    """One plant run of a scenario; ``NAME@RATEkHz`` (e.g. reference@1kHz) at another output rate."""
    scenario, _, rate = name.partition("@")
    cfg = scenario_config(scenario)
    if rate:
        try:
            hz = float(rate.lower().removesuffix("khz")) * 1000.0 if rate.lower().endswith("khz") else float(
                rate.lower().removesuffix("hz"))
        except ValueError:
            raise SystemExit(f"benchmark: '{name}': the output rate must read like 1kHz or 500Hz") from None
        cfg = cfg.with_simulation(output_rate_hz=hz)
    trajectory = QuinticTrajectory.from_config(cfg)
    t0 = time.perf_counter()
    plant = Plant.from_config(cfg)
    result = plant.run(trajectory)
    wall = time.perf_counter() - t0
    sim = trajectory.duration_s
    return {"scenario": name, "wall_time_s": wall, "simulated_s": sim, "real_time_factor": sim / wall,
            "steps": result.info["n_steps"], "evaluations": result.info["n_evaluations"]}


def benchmark_diagnosis(measured, out) -> str:
    """What the benchmark times: diagnose one measurement over the whole library; returns the verdict."""
    from delta_twin.twin.diagnose import run_diagnose

    return run_diagnose(measured, (), out, print_fn=lambda *_: None).verdict


def time_diagnosis() -> dict:
    """Wall time [s] and verdict of benchmark_diagnosis on the benchmark's measurement (S1 friction hidden)."""
    import tempfile

    from delta_twin.testing.synthetic import benchmark_measurement

    with tempfile.TemporaryDirectory() as tmp:
        path = benchmark_measurement(Path(tmp))
        t0 = time.perf_counter()
        verdict = benchmark_diagnosis(path, Path(tmp) / "out")
        return {"diagnosis_wall_time_s": time.perf_counter() - t0, "verdict": verdict}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenarios", help="comma-separated subset (default: reference and every study case)")
    parser.add_argument("--out", default="benchmark.json", help="where to write the figures (JSON)")
    parser.add_argument("--diagnose", action="store_true", help="also time one diagnosis over the whole library")
    args = parser.parse_args()
    names = args.scenarios.split(",") if args.scenarios else ["reference", "reference@1kHz"] + [c.name for c in CASES]
    rows = []
    print(f"{'scenario':<15} {'wall [s]':>9} {'real-time x':>12} {'steps':>7}")
    for name in names:
        row = time_scenario(name)
        rows.append(row)
        print(f"{name:<15} {row['wall_time_s']:9.2f} {row['real_time_factor']:12.3f} {row['steps']:7d}", flush=True)
    total = sum(r["wall_time_s"] for r in rows)
    print(f"{'total':<15} {total:9.2f}")
    out = {"machine": {"python": platform.python_version(), "processor": platform.processor() or platform.machine(),
                       "cpus": os.cpu_count()},
           "scenarios": rows, "total_wall_time_s": total,
           "targets": {"reference_real_time_factor": 10, "reference@1kHz_real_time_factor": 50,
                       "S1_real_time_factor": 20, "S2_real_time_factor": 2, "S7_preload_real_time_factor": 1,
                       "S7_real_time_factor": 0.2, "study_wall_time_s": 60, "diagnosis_wall_time_s": 30}}
    if args.diagnose:
        diag = time_diagnosis()
        print(f"diagnosis    {diag['diagnosis_wall_time_s']:9.2f} s  (verdict {diag['verdict']})")
        out["diagnosis"] = diag
    Path(args.out).write_text(json.dumps(out, indent=2) + "\n")
    print(f"figures written to {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
