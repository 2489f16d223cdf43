"""``run_diagnose``: what ``delta-twin diagnose`` does, from files to files (the CLI adds its arguments and bar)."""
from __future__ import annotations

from contextlib import nullcontext
from pathlib import Path
from typing import Callable, Sequence

from delta_twin.effects import build_effects
from delta_twin.io.config import load_config
from delta_twin.io.files import check_output_file, replaced_folder
from delta_twin.io.measurement import load_measurement
from delta_twin.twin.diagnose.diagnosis import Diagnosis, diagnose
from delta_twin.twin.diagnose.report import format_summary, write_outputs, write_overlay


def run_diagnose(measured, models: Sequence = (), out=None, *, apply=None, candidates=None, max_effects: int = 3,
                 command_source: str = "auto", progress: Callable | None = None,
                 print_fn: Callable = print) -> Diagnosis:
    """Load, diagnose, write DIR/... (out) and the --apply overlay (apply); print the summary with print_fn."""
    cfg = load_config(list(models))
    build_effects(cfg)
    if apply is not None:
        check_output_file(apply, "--apply")
    # one folder, one diagnosis: DIR is checked now and replaced as a whole once complete
    folder = replaced_folder(out, f"delta-twin diagnose {measured}") if out is not None else nullcontext()
    with folder as work:
        measurement = load_measurement(measured, command_source=command_source, cfg=cfg)
        d = diagnose(measurement, cfg, candidates=candidates, max_effects=max_effects, progress=progress)
        print_fn(format_summary(d))
        if work is not None:
            paths = write_outputs(d, measurement, cfg, work)
    if out is not None:
        final = {k: Path(out) / Path(p).name for k, p in paths.items()}
        print_fn(f"wrote {final['json']}, {final['report']}, {final['ladder']}")
    if apply is not None:
        if d.selected:
            write_overlay(apply, d, str(measured), protected=models)
            print_fn(f"wrote overlay {apply} ({', '.join(d.selected)})")
        else:
            print_fn(f"no overlay written to {apply}: no effect was selected")
    return d
