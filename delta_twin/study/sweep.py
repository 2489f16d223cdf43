"""``delta-twin sweep SPEC.yaml --out DIR``: many runs of one model with parameters drawn from a SPEC.

Every run is the base model (``sweep_spec``) with its parameter values stacked last as an in-memory
overlay (``io.config.ConfigOverlay``, so the loader checks them as it checks a file), simulated
through the plant, and reduced to its outputs against the reference run (the base model, nothing
varied, unless SPEC names another): e_X = X_run - X_ref on the same stamps, as the study forms them.

Outputs (``OUTPUT_GROUPS``; a group name selects all its members; units in ``output_unit``):

* ``max_abs_deviation.X``, ``rms_deviation.X`` for X in r_P, v_P, a_P (magnitudes), TA, TB, TC;
* ``max_abs_vector_deviation.X`` for X in r_P, v_P, a_P: max |X_run - X_ref| of the vector (how far the
  tool point strays);
* what summary.json's ``reference`` section holds for the run: ``torque_max.TA`` .., ``v_P_max``,
  ``a_P_max``, ``t_v_P_max``, ``r_P_initial``, ``r_P_final``, ``joint_peaks.velocity_deg_s.a`` ..,
  ``joint_peaks.acceleration_deg_s2.a`` .., ``energy_balance_rel_error`` (not its wall time: the
  table does not depend on where or how fast it ran).

DIR holds (each written complete or not at all):

* ``runs/run-FIRST-COUNT.parquet``: one row per finished run, written as each engine task (a few runs,
  ``TASK_S``) completes, on the machine that drives the sweep (workers only compute); a failed run's
  row has status ``failed`` and its error;
* ``sweep.json``: the spec, its digest (a resumed sweep must have the same), counts and times;
* ``sweep.parquet`` and ``sweep.csv``: every run, by index (pandas and polars read both);
* ``report.md`` and ``figures/``: ``sweep_report``.

Started again on the same DIR, a sweep runs only the indices not stored. A failed run is stored
with its error (it is deterministic: it would fail again); runs the engine lost (a worker killed
too often, the scheduler gone) are not stored, and the command says to run it again.

Workers get the base model's files' contents (read here), not their paths: a remote worker needs
only delta_twin at the same version (and any effect plugin the config names, importable there).
"""
from __future__ import annotations

import json
import math
import sys
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

from delta_twin.core.errors import ConfigError, DeltaTwinError, OutputError
from delta_twin.core.results import PlantResult
from delta_twin.io.config import ConfigOverlay, load_config
from delta_twin.io.files import atomic_path, check_output_folder, write_json
from delta_twin.study.sweep_spec import overlay_of
from delta_twin.study.sweep_outputs import (ALL_OUTPUTS, DEFAULT_OUTPUTS, OUTPUT_GROUPS, expand_outputs, output_unit,
                                            run_outputs)

RUNS = "runs"
#: CHOSEN: seconds of work per engine task. A Dask task costs a few ms of scheduling and messages (about
#: 20 ms a run measured here on a loaded 2-core machine with one run a task); Dask's advice is tasks of
#: 100 ms or more. Runs are grouped so that a task takes about this long (the reference run's time tells
#: how long a run takes); a lost task loses only this much work.
TASK_S = 0.2
#: CHOSEN: tasks per worker at least, so that the last tasks (a worker slowed by something else) leave
#: little tail: with 8, the slowest task is at most an eighth of a worker's share
TASKS_PER_WORKER = 8


@dataclass(frozen=True)
class SweepContext:
    """What every run needs, sent to each worker once: the base model's overlays, the reference run, the outputs."""

    source: str
    overlays: tuple[ConfigOverlay, ...]
    reference: PlantResult
    outputs: tuple[str, ...]
    parameters: tuple[str, ...]


def run_one(ctx: SweepContext, index: int, values: dict) -> dict:
    """One run (on a worker): its table row. Whatever goes wrong is the row's error, not the sweep's."""
    from delta_twin.study.scenarios import simulate_scenario

    row = {"index": index, "status": "ok", "error": None, **{p: float(values[p]) for p in ctx.parameters}}
    try:
        overlay = ConfigOverlay(f"{ctx.source}: run {index} ("
                                + ", ".join(f"{k} = {values[k]:.6g}" for k in ctx.parameters) + ")",
                                overlay_of(values))
        cfg = load_config((*ctx.overlays, overlay))
        result, _ = simulate_scenario(cfg)
        out = run_outputs(result, ctx.reference)
        row.update({name: out[name] for name in ctx.outputs})
    except Exception as exc:        # noqa: BLE001 - a diverged run or an invalid sample is recorded, not raised
        row["status"] = "failed"
        row["error"] = f"{type(exc).__name__}: {exc}" if isinstance(exc, DeltaTwinError) else \
            "".join(traceback.format_exception_only(type(exc), exc)).strip()
        row.update({name: None for name in ctx.outputs})
    return row


def run_chunk(ctx: SweepContext, items: list) -> list[dict]:
    """Several runs in one task (``chunk_size``): their rows."""
    return [run_one(ctx, index, values) for index, values in items]


def chunk_size(todo: int, workers: int, run_s: float) -> int:
    """Runs per engine task: about TASK_S of work each, and at least TASKS_PER_WORKER tasks per worker."""
    by_time = int(TASK_S / run_s) if run_s > 0 else 1
    by_share = math.ceil(todo / (TASKS_PER_WORKER * max(workers, 1)))
    return max(1, min(by_time, by_share))


def warm_worker() -> None:
    """What every run imports (the plant, Pinocchio, the summary), once per worker before the first run."""
    import delta_twin.plant.loop  # noqa: F401
    import delta_twin.study.scenarios  # noqa: F401
    import delta_twin.study.summary  # noqa: F401
    import delta_twin.twin.residuals  # noqa: F401


# -- storage -------------------------------------------------------------------------------------------
def schema(parameters: Sequence[str], outputs: Sequence[str]):
    import pyarrow as pa

    return pa.schema([("index", pa.int64()), ("status", pa.string()), ("error", pa.string())]
                     + [(p, pa.float64()) for p in parameters] + [(o, pa.float64()) for o in outputs])


def runs_file(out: Path, rows: Sequence[dict]) -> Path:
    """DIR/runs/run-FIRST-COUNT.parquet: the first run's index and how many runs (an index is stored once)."""
    return Path(out) / RUNS / f"run-{rows[0]['index']:06d}-{len(rows)}.parquet"


def store_runs(out: Path, rows: Sequence[dict], table_schema) -> Path:
    """Finished runs (one engine task's), as one Parquet file, in one rename (an interruption leaves it whole
    or absent)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    path = runs_file(out, rows)
    with atomic_path(path) as tmp:
        pq.write_table(pa.Table.from_pylist(list(rows), schema=table_schema), tmp)
    return path


def stored_runs(out: Path) -> dict[int, str]:
    """index -> status of every run stored in DIR/runs/ (leftovers of a killed write are removed)."""
    import pyarrow.parquet as pq

    folder = Path(out) / RUNS
    if not folder.is_dir():
        return {}
    for stale in folder.glob(".run-*.partial"):
        stale.unlink()
    done = {}
    for f in sorted(folder.glob("run-*.parquet")):
        t = pq.read_table(f, columns=["index", "status"])
        for index, status in zip(t["index"].to_pylist(), t["status"].to_pylist()):
            if index in done:
                raise OutputError(f"{f}: run {index} is stored twice in {folder}; remove one of its files")
            done[int(index)] = status
    return done


def combined_table(out: Path, table_schema):
    """Every stored run, one row each, by index."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    files = sorted((Path(out) / RUNS).glob("run-*.parquet"))
    if not files:
        return table_schema.empty_table()
    table = pa.concat_tables([pq.read_table(f, schema=table_schema) for f in files])
    return table.sort_by("index")


def _prepare_folder(out: Path, spec) -> dict:
    """DIR new, or an earlier run of this same sweep (then resumed); anything else is refused before any run."""
    check_output_folder(out)
    state_file = out / "sweep.json"
    if out.is_dir() and any(out.iterdir()):
        if not state_file.is_file():
            raise OutputError(f"--out {out}: the folder holds files that are not a sweep's; name a new or empty "
                              "folder (or the folder of an earlier run of this sweep, to finish it)")
        try:
            state = json.loads(state_file.read_text())
        except (OSError, ValueError) as exc:
            raise OutputError(f"{state_file}: unreadable ({exc}); name a new folder") from None
        if state.get("digest") != spec.digest:
            raise ConfigError(f"{spec.source}: --out {out} holds another sweep ({state.get('spec_file')}, digest "
                              f"{state.get('digest')}; this spec and its model files give {spec.digest}): its runs "
                              "would not be this spec's; name a new folder")
        return state
    state = {"spec_file": spec.source, "digest": spec.digest, "name": spec.name, "n": spec.n, "design": spec.design,
             "seed": spec.seed, "parameters": spec.names, "outputs": list(spec.outputs), "spec": spec.document}
    out.mkdir(parents=True, exist_ok=True)
    write_json(state_file, state)
    return state


def reference_run(spec) -> PlantResult:
    """The reference every run is compared with (on this machine: the same for a local and a cluster sweep)."""
    from delta_twin.study.scenarios import simulate_scenario

    try:
        result, _ = simulate_scenario(load_config(spec.reference_overlays))
    except DeltaTwinError as exc:
        raise DeltaTwinError(f"{spec.source}: the reference run failed: {exc}") from exc
    return result


class _Bar:
    """tqdm on stderr: runs done (of n), failed, rate and time left."""

    def __init__(self, total: int, initial: int, failed: int, disable: bool):
        from tqdm import tqdm

        self.failed = failed
        self.bar = tqdm(total=total, initial=initial, desc="sweep", unit=" run", disable=disable, file=sys.stderr,
                        smoothing=0.1, bar_format="{desc}: {n_fmt}/{total_fmt} runs |{bar}| {postfix} "
                        "[{elapsed}<{remaining}, {rate_fmt}]")
        self.bar.set_postfix_str(f"{failed} failed")

    def update(self, failed: bool) -> None:
        self.failed += int(failed)
        if failed:
            self.bar.set_postfix_str(f"{self.failed} failed", refresh=False)
        self.bar.update(1)

    def close(self) -> None:
        self.bar.close()


def run_sweep(spec_path, out, *, cluster: str | None = None, workers: int | None = None, progress: bool = True,
              print_fn: Callable = print, report: bool = True) -> dict:
    """Run (or finish) the sweep of SPEC into DIR (module docstring); returns sweep.json's content."""
    from delta_twin.study.engines import open_engine
    from delta_twin.study.sweep_spec import load_spec

    t_start = time.perf_counter()
    spec = load_spec(spec_path)
    out = Path(out)
    state = _prepare_folder(out, spec)
    table_schema = schema(spec.names, spec.outputs)
    done = stored_runs(out)
    todo = [i for i in range(spec.n) if i not in done]
    lost: dict[int, str] = {}
    timing = {"engine": None, "engine_start_s": 0.0, "runs_s": 0.0, "runs_this_time": 0}
    if todo:
        print_fn(f"sweep {spec.name}: {spec.n} runs ({spec.design}, seed {spec.seed}), {len(done)} stored already, "
                 f"{len(todo)} to run")
        reference = reference_run(spec)
        ctx = SweepContext(spec.source, spec.overlays, reference, spec.outputs, tuple(spec.names))
        failed_before = sum(1 for s in done.values() if s != "ok")
        t0 = time.perf_counter()
        with open_engine(cluster, workers) as engine:
            engine.warm(warm_worker)
            timing["engine"] = engine.describe()
            timing["engine_start_s"] = time.perf_counter() - t0
            size = chunk_size(len(todo), engine.workers, float(reference.info.get("wall_time_s") or 0.0))
            chunks = [todo[k:k + size] for k in range(0, len(todo), size)]
            tasks = {tuple(c): ([(i, spec.values(i)) for i in c],) for c in chunks}
            timing["runs_per_task"] = size
            print_fn(f"  on {timing['engine']}, {size} run(s) a task")
            bar = _Bar(spec.n, len(done), failed_before, disable=not progress)
            t1 = time.perf_counter()
            try:
                for indices, rows in engine.run(run_chunk, ctx, tasks):
                    if isinstance(rows, BaseException):
                        lost.update({i: f"{type(rows).__name__}: {rows}" for i in indices})
                        continue
                    rows = [r for r in rows if r["index"] not in done]     # a result delivered twice is stored once
                    if rows:
                        store_runs(out, rows, table_schema)
                    for row in rows:
                        done[row["index"]] = row["status"]
                        timing["runs_this_time"] += 1
                        bar.update(row["status"] != "ok")
            except BaseException:        # Ctrl-C, SIGTERM: what finished is stored; say how to go on
                bar.close()
                stored = len(stored_runs(out))
                print(f"sweep interrupted: {stored} of {spec.n} runs stored in {out / RUNS}; run the same command "
                      f"again to run only the {spec.n - stored} missing", file=sys.stderr)
                raise
            finally:
                timing["runs_s"] = time.perf_counter() - t1
                bar.close()
    if lost:
        first = next(iter(lost.items()))
        raise DeltaTwinError(f"{len(lost)} of {spec.n} runs were lost by the engine (run {first[0]}: {first[1]}); "
                             f"the {len(done)} finished are stored in {out / RUNS}: run the same command again to "
                             "run only the missing")
    table = combined_table(out, table_schema)
    if table.num_rows != spec.n or sorted(table["index"].to_pylist()) != list(range(spec.n)):
        raise OutputError(f"{out / RUNS}: expected runs 0..{spec.n - 1} once each, found {table.num_rows} rows")
    _write_table(out, table)
    failed = int(sum(1 for s in table["status"].to_pylist() if s != "ok"))
    rate = timing["runs_this_time"] / timing["runs_s"] if timing["runs_s"] > 0 else None
    state.update({"runs": spec.n, "failed": failed, "engine": timing["engine"],
                  "runs_per_task": timing.get("runs_per_task"),
                  "engine_start_s": timing["engine_start_s"], "runs_this_time": timing["runs_this_time"],
                  "runs_wall_time_s": timing["runs_s"], "runs_per_s": rate})
    if report:
        from delta_twin.study.sweep_report import write_report

        write_report(out, spec, table, state)
    state["wall_time_s"] = time.perf_counter() - t_start
    write_json(out / "sweep.json", state)
    now = (f"{timing['runs_this_time']} run now in {timing['runs_s']:.1f} s"
           + (f", {rate:.2f} runs/s" if rate else "")) if timing["runs_this_time"] else "every run was stored already"
    print_fn(f"sweep {spec.name}: {spec.n} runs, {failed} failed; {now}; table {out / 'sweep.parquet'}"
             + (f", report {out / 'report.md'}" if report else ""))
    return state


def _write_table(out: Path, table) -> None:
    import pyarrow.csv as pacsv
    import pyarrow.parquet as pq

    with atomic_path(out / "sweep.parquet") as tmp:
        pq.write_table(table, tmp)
    with atomic_path(out / "sweep.csv") as tmp:
        pacsv.write_csv(table, tmp)


__all__ = ["ALL_OUTPUTS", "DEFAULT_OUTPUTS", "OUTPUT_GROUPS", "SweepContext", "combined_table", "expand_outputs",
           "output_unit", "run_chunk", "run_one", "run_outputs", "run_sweep", "stored_runs"]
