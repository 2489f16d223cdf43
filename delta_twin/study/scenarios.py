"""One scenario end to end: plant run, bag, summary, plot (what ``delta-twin run`` does)."""
from __future__ import annotations

from pathlib import Path
from typing import Callable, Sequence

from delta_twin.io.config import load_config, load_yaml, resolve_scenario
from delta_twin.core.settings import Config
from delta_twin.core.errors import ConfigError
from delta_twin.io.files import replaced_folder, write_json
from delta_twin.plant.loop import Plant
from delta_twin.io.progress import sim_time_bar
from delta_twin.io.records import write_run_bag
from delta_twin.core.results import PlantResult
from delta_twin.core.trajectory import QuinticTrajectory


def scenario_config(scenario: str | Path, models: Sequence[str | Path] = ()) -> Config:
    """Built-in robot, then the user's --model files, then the scenario file.

    A scenario other than the reference must switch on at least one effect (otherwise it is
    the reference under another name, and its deviations would be zero by construction).
    """
    path = resolve_scenario(scenario)
    cfg = load_config([*models, path])
    data = load_yaml(path)
    if cfg.scenario_name != "reference" and not data.get("effects"):
        raise ConfigError(f"{path}: scenario '{cfg.scenario_name}' combines no effect: "
                          "list at least one under 'effects' (or name it 'reference')")
    return cfg


def simulate_scenario(cfg: Config, progress: bool = False) -> tuple[PlantResult, QuinticTrajectory]:
    trajectory = QuinticTrajectory.from_config(cfg)
    plant = Plant.from_config(cfg)
    callback, close = sim_time_bar(plant.name, disable=not progress)
    try:
        result = plant.run(trajectory, progress=callback)
    finally:
        close()
    return result, trajectory


def run_scenario(scenario, models, out: Path, progress: bool = True, print_fn: Callable = print) -> dict:
    from delta_twin.study.plots import plot_reference
    from delta_twin.study.summary import format_table, reference_summary, reference_table

    out = Path(out)
    cfg = scenario_config(scenario, models)
    with replaced_folder(out, f"delta-twin run {scenario}") as work:     # one folder, one run: all or nothing
        result, trajectory = simulate_scenario(cfg, progress)
        name = result.scenario
        command = trajectory.sample(cfg.simulation.output_rate_hz)
        write_run_bag(work / "bags" / name, result, command, overwrite=True, robot=cfg.robot)
        summary = reference_summary(result, trajectory)
        plot_reference(result, work / f"{name}.png")
        doc = {"scenario": name, "config_sources": list(cfg.sources),
               "reference" if name == "reference" else name: summary,
               "effects": result.info["effects"], "plot": str(out / f"{name}.png")}
        write_json(work / "summary.json", doc)
    solved = (f"{result.info['analysis']} analysis" if result.info["analysis"] in ("kinematic", "linearised")
              else f"{result.info['n_steps']} steps")
    print_fn(f"{name}: {cfg.scenario_description}  (wall time {result.info['wall_time_s']:.2f} s, {solved})")
    print_fn(format_table(reference_table(summary)))
    return doc
