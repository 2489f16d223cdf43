"""A fleet: ``delta-twin diagnose`` of several measurements (or a folder of them), one diagnosis each.

Each measurement is read here (so a cluster's workers need no access to the files), diagnosed on an
engine's worker (``study.engines``: every core locally, or ``--cluster``) exactly as ``delta-twin
diagnose`` diagnoses one, and its outputs are written here into DIR/<name>/ (the files one diagnosis
writes, plus ``fitted.yaml``, the overlay of its selected effects, where it selected any). Then
DIR/fleet.csv and DIR/fleet.parquet (one row per robot and fitted parameter: robot, measurement,
effect, parameter, value, uncertainty, verdict, error) and DIR/report.md.

A measurement that cannot be read or diagnosed is a row with verdict ``failed`` and its error; the
others go on. DIR is replaced as a whole once every diagnosis is written (as for one diagnosis).
"""
from __future__ import annotations

import csv
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

from delta_twin.core.errors import ConfigError, DeltaTwinError
from delta_twin.io.bag import METADATA_FILE
from delta_twin.io.files import atomic_path, replaced_folder, write_text

FLEET_COLUMNS = ("robot", "measurement", "effect", "parameter", "value", "uncertainty", "verdict", "error")


def _is_measurement(path: Path) -> bool:
    return (path.is_dir() and (path / METADATA_FILE).is_file()) or (path.is_file() and path.suffix.lower() == ".csv")


def fleet_measurements(measured: Sequence[str]) -> list[Path] | None:
    """The measurements of a fleet, or None for one measurement (diagnosed exactly as before).

    Several arguments make a fleet; one folder that is not a bag but holds bags or CSV files makes
    a fleet of those (in name order).
    """
    paths = [Path(m) for m in measured]
    if len(paths) == 1:
        only = paths[0]
        if not only.is_dir() or (only / METADATA_FILE).is_file():
            return None
        inside = sorted(p for p in only.iterdir() if not p.name.startswith(".") and _is_measurement(p))
        return inside or None
    return paths


def robot_name(path: Path) -> str:
    return path.stem if path.suffix.lower() == ".csv" else path.name


@dataclass(frozen=True)
class FleetSettings:
    """What every diagnosis of the fleet shares (sent to each worker once)."""

    cfg: object
    candidates: tuple[str, ...] | None
    max_effects: int


def diagnose_one(settings: FleetSettings, name: str, measurement) -> tuple[str, object]:
    """One robot's diagnosis (on a worker): ("ok", Diagnosis) or ("failed", its error)."""
    from delta_twin.twin.diagnose import diagnose

    try:
        return "ok", diagnose(measurement, settings.cfg, candidates=list(settings.candidates) if settings.candidates
                              else None, max_effects=settings.max_effects)
    except DeltaTwinError as exc:
        return "failed", f"{type(exc).__name__}: {exc}"
    except Exception as exc:          # noqa: BLE001 - one robot's failure is its row, not the fleet's end
        return "failed", f"{type(exc).__name__}: {exc}"


def warm_worker() -> None:
    """What a diagnosis imports, once per worker before the first."""
    import delta_twin.twin.diagnose  # noqa: F401


def fleet_rows(name: str, source: str, status: str, value) -> list[dict]:
    """The fleet table's rows of one robot (module docstring)."""
    if status != "ok":
        return [dict(robot=name, measurement=source, effect=None, parameter=None, value=None, uncertainty=None,
                     verdict="failed", error=str(value))]
    d = value
    rows = []
    for effect in d.selected:
        fitted = d.selected_uncertainty.get(effect) or {}
        names = list(fitted) or [k for k, v in d.selected_parameters[effect].items()
                                 if isinstance(v, (int, float)) and not isinstance(v, bool)]
        for p in names:
            rows.append(dict(robot=name, measurement=source, effect=effect, parameter=p,
                             value=float(d.selected_parameters[effect][p]),
                             uncertainty=float(fitted[p]) if p in fitted else None, verdict=d.verdict, error=None))
    if not rows:
        rows.append(dict(robot=name, measurement=source, effect=None, parameter=None, value=None, uncertainty=None,
                         verdict=d.verdict, error=None))
    return rows


def write_fleet_table(folder: Path, rows: list[dict]) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    with atomic_path(folder / "fleet.csv") as tmp:
        with open(tmp, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=FLEET_COLUMNS)
            w.writeheader()
            for r in rows:
                w.writerow({k: ("" if r[k] is None else (repr(r[k]) if isinstance(r[k], float) else r[k]))
                            for k in FLEET_COLUMNS})
    schema = pa.schema([(c, pa.float64() if c in ("value", "uncertainty") else pa.string()) for c in FLEET_COLUMNS])
    with atomic_path(folder / "fleet.parquet") as tmp:
        pq.write_table(pa.Table.from_pylist(rows, schema=schema), tmp)


def fleet_report(rows: list[dict], robots: dict, engine: str) -> str:
    """DIR/report.md of a fleet: one line per robot, then the fleet table."""
    lines = ["# Fleet diagnosis", "", f"{len(robots)} measurements, diagnosed on {engine}; each robot's diagnosis "
             "is in `<robot>/report.md` (with `diagnosis.json`); the table is `fleet.csv` / `fleet.parquet`.", "",
             "| robot | measurement | verdict | selected effects | plant runs |", "|---|---|---|---|---|"]
    for name, (source, status, value) in robots.items():
        if status == "ok":
            lines.append(f"| [{name}]({name}/report.md) | `{source}` | {value.verdict} | "
                         f"{', '.join(value.selected) or '-'} | {value.runs} |")
        else:
            lines.append(f"| {name} | `{source}` | failed | {str(value).replace('|', '/')} | - |")
    lines += ["", "## Fleet summary", "", "| robot | effect | parameter | value | uncertainty (1 sigma) | verdict |",
              "|---|---|---|---|---|---|"]
    for r in rows:
        val = "-" if r["value"] is None else f"{r['value']:.6g}"
        unc = "-" if r["uncertainty"] is None else f"{r['uncertainty']:.2g}"
        lines.append(f"| {r['robot']} | {r['effect'] or '-'} | {r['parameter'] or '-'} | {val} | {unc} | "
                     f"{r['verdict']} |")
    return "\n".join(lines) + "\n"


def run_fleet(measured: Sequence[Path], models: Sequence = (), out: Path | None = None, *, apply=None,
              candidates=None, max_effects: int = 3, command_source: str = "auto", cluster: str | None = None,
              workers: int | None = None, progress: bool = True, print_fn: Callable = print) -> list[dict]:
    """Diagnose every measurement, write DIR/<name>/, the fleet table and report.md; returns the table's rows."""
    from tqdm import tqdm

    from delta_twin.effects import build_effects
    from delta_twin.io.config import load_config
    from delta_twin.io.measurement import load_measurement
    from delta_twin.study.engines import open_engine
    from delta_twin.twin.diagnose.report import format_summary, write_outputs, write_overlay

    if apply is not None:
        raise ConfigError(f"--apply {apply}: takes one measurement; a fleet writes each robot's overlay to "
                          "DIR/<robot>/fitted.yaml")
    if out is None:
        raise ConfigError("a fleet diagnosis needs --out DIR")
    cfg = load_config(list(models))
    build_effects(cfg)
    names = [robot_name(Path(m)) for m in measured]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise ConfigError(f"two measurements of the fleet are named '{twice[0]}' (the folder of each diagnosis is "
                          "DIR/<name>); rename one")
    robots: dict[str, tuple] = {}
    loaded = {}
    for name, path in zip(names, measured):
        try:
            loaded[name] = load_measurement(path, command_source=command_source, cfg=cfg)
        except DeltaTwinError as exc:
            robots[name] = (str(path), "failed", f"{type(exc).__name__}: {exc}")
    settings = FleetSettings(cfg, tuple(candidates) if candidates else None, max_effects)
    engine_text = "no engine (no measurement could be read)"
    with replaced_folder(out, "delta-twin diagnose (fleet) " + " ".join(map(str, measured))) as work:
        if loaded:
            with open_engine(cluster, workers) as engine:
                engine.warm(warm_worker)
                engine_text = engine.describe()
                print_fn(f"fleet: {len(measured)} measurements on {engine_text}")
                bar = tqdm(total=len(loaded), desc="fleet", unit=" robot", disable=not progress, file=sys.stderr)
                try:
                    tasks = {name: (name, m) for name, m in loaded.items()}
                    for name, result in engine.run(diagnose_one, settings, tasks):
                        path = str(measured[names.index(name)])
                        if isinstance(result, BaseException):
                            robots[name] = (path, "failed", f"lost by the engine: {type(result).__name__}: {result}")
                        else:
                            status, value = result
                            robots[name] = (path, status, value)
                            if status == "ok":
                                write_outputs(value, loaded[name], cfg, work / name)
                                if value.selected:
                                    write_overlay(work / name / "fitted.yaml", value, path, protected=models)
                        bar.update(1)
                        bar.write(f"  {name}: " + (robots[name][2].verdict if robots[name][1] == "ok"
                                                   else f"failed ({robots[name][2]})"))
                finally:
                    bar.close()
        robots = {n: robots[n] for n in names}               # in the order given
        rows = [r for n, (src, status, value) in robots.items() for r in fleet_rows(n, src, status, value)]
        write_fleet_table(work, rows)
        write_text(work / "report.md", fleet_report(rows, robots, engine_text))
    for name, (src, status, value) in robots.items():
        if status == "ok":
            print_fn(f"\n== {name} ({src})")
            print_fn(format_summary(value))
    print_fn(f"\nwrote {Path(out) / 'fleet.csv'}, {Path(out) / 'report.md'} and a folder per robot diagnosed")
    return rows
