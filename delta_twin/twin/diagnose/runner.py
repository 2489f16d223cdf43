"""Plant runs for diagnose: the nominal model plus some effects, cached, counted and timed.

Each run replays the measured command through the plant (``compare.evaluate_model``) and
outputs only at the measured stamps. An effect on the measurement (``Effect.acts_on_measurement``,
an encoder offset) does not change the motion: the run without it is reused (cached) and the
effect applied to its samples, so such a candidate costs no plant run (when the command was recorded;
rebuilt from the measured angles, the command carries the effect and the run is made on its true motion). The cache key holds a
fingerprint of the command, the stamps and the model config, so a cache shared between diagnoses (``run_cache``) only ever
returns a run of the same model on the same command and stamps.
"""
from __future__ import annotations

import dataclasses
import hashlib
import time
from typing import Callable, Mapping, Sequence

import numpy as np

from delta_twin.core.settings import Config
from delta_twin.effects import FitSpec, available_effects
from delta_twin.io.measurement import Measurement
from delta_twin.twin.compare import ModelSamples, as_measured, compared_stamps, evaluate_model


class Runner:
    """Plant runs of the nominal model plus some effects, cached, counted and timed."""

    def __init__(self, cfg: Config, measurement: Measurement, progress: Callable | None, cache: dict | None = None):
        """progress: called with the label of each run actually made; cache: a dict kept between calls."""
        self.cfg = cfg
        self.measurement = measurement
        self.cache: dict = {} if cache is None else cache
        c = measurement.command
        _, t_all = compared_stamps(measurement)
        h = hashlib.sha1()
        for arr in (c.t, c.q, c.dq, c.ddq, t_all):
            h.update(np.ascontiguousarray(arr).tobytes())
        h.update(repr(dataclasses.replace(cfg, sources=(), raw={})).encode())     # the typed model, not where it came from
        self.fingerprint = h.hexdigest()
        self.runs = 0
        self.wall = 0.0          # [s] spent in plant runs
        self.progress = progress
        self.library = available_effects()      # after diagnose's build_effects: the plugins are loaded

    def config(self, effects: Mapping[str, Mapping], simulation: Mapping) -> Config:
        """The model config plus ``effects`` (name -> parameters, over what config states) and the ``simulation`` overrides."""
        cfg = self.cfg.with_effects(effects) if effects else self.cfg
        if simulation:
            cfg = cfg.with_simulation(**simulation)
        return cfg

    def run(self, effects: Mapping[str, Mapping], simulation: Mapping | None = None,
            label: str = "") -> tuple[ModelSamples, float]:
        """(model samples, wall time [s] of the run) of the nominal model plus ``effects``; cached.

        Effects on the measurement are applied to the samples of the run without them (no plant run).
        """
        library = self.library
        sensing = {n: p for n, p in effects.items() if n in library and library[n].acts_on_measurement}
        # with a command rebuilt from the measured angles, an effect on them changes the motion too
        # (Effect.true_motion): then it takes a plant run like any other
        if sensing and self.measurement.command_source == "joint_reference":
            dynamic = {n: p for n, p in effects.items() if n not in sensing}
            model, dt = self.run(dynamic, simulation, label)
            built = [library[n]({**self.cfg.effect_parameters(n), **p}) for n, p in sensing.items()]
            return as_measured(model, sorted(built, key=lambda e: e.order)), dt
        key = (self.fingerprint, repr(sorted((n, sorted(p.items())) for n, p in effects.items()))
               + repr(sorted((simulation or {}).items())))
        if key in self.cache:
            return self.cache[key]
        if self.progress is not None:
            self.progress(label or ", ".join(effects) or "nominal model")
        t0 = time.perf_counter()
        model = evaluate_model(self.config(effects, simulation or {}), self.measurement)
        dt = time.perf_counter() - t0
        self.runs += 1
        self.wall += dt
        self.cache[key] = (model, dt)
        return model, dt


def merge_simulation(specs: Sequence[FitSpec]) -> dict:
    """The loosest tolerances any of the effects asks for (the slowest effect sets the pace); an analysis only
    where every effect of the group asks for the same one (one effect's fast path may not model another's)."""
    out: dict = {}
    for s in specs:
        for k, v in s.simulation.items():
            out[k] = max(out.get(k, v), v) if isinstance(v, (int, float)) else v
    if len({s.simulation.get("analysis") for s in specs}) != 1:
        out.pop("analysis", None)
    return out
