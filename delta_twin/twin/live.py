"""The live twin's diagnosis: what the monitor saw of one motion, diagnosed as ``delta-twin diagnose`` does.

``motion_measurement`` builds a :class:`Measurement` from the monitor's measured samples (the
latest pair per stamp, inside the command's span) and the command; ``diagnose_motion`` runs the
diagnosis (delta_twin.twin.diagnose) on it against the model of some config files and returns
plain data (picklable: the ``monitor`` node runs it in a process of its own, so the live path
never waits on it): the diagnosis.json document, the overlay a plant can take (``overlay_files``)
and the selected effects' full parameters and uncertainties.
"""
from __future__ import annotations

from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from delta_twin.core.contract import CHANNELS, UNITS
from delta_twin.core.errors import DeltaTwinError
from delta_twin.core.trajectory import JointCommand
from delta_twin.io.config import load_config
from delta_twin.io.measurement import Channel, Measurement
from delta_twin.twin.diagnose.diagnosis import diagnose
from delta_twin.twin.diagnose.report import format_summary, overlay_document

NS = 1_000_000_000


def motion_measurement(samples: Mapping[str, tuple[np.ndarray, np.ndarray]], command: JointCommand, t0_ns: int,
                       command_source: str = "joint_reference", source: str = "live") -> Measurement:
    """A Measurement of one motion: ``samples`` {channel: (stamps [ns], measured values)}, kept inside
    the command's span [t0, t0 + t_end] (times from t0_ns, the command's stamp, as load_measurement's)."""
    channels = {}
    t_end_ns = int(t0_ns) + int(round(float(command.t[-1]) * NS))
    t_begin_ns = int(t0_ns) + int(round(float(command.t[0]) * NS))
    for name in CHANNELS:
        if name not in samples:
            continue
        t_ns, values = samples[name]
        t_ns = np.asarray(t_ns, dtype=np.int64)
        keep = (t_ns >= t_begin_ns - 1) & (t_ns <= t_end_ns + 1)
        if np.count_nonzero(keep) < 6:
            continue
        channels[name] = Channel(name, (t_ns[keep] - np.int64(t0_ns)) / NS, np.asarray(values, dtype=float)[keep],
                                 UNITS[name], f"{source} {name}")
    if not channels:
        raise DeltaTwinError(f"{source}: no measured samples inside the command's span to diagnose")
    return Measurement(Path(source), "bag", channels, command, command_source, int(t0_ns) / NS)


def diagnose_motion(measurement: Measurement, config_files: Sequence[str] = (),
                    candidates: Sequence[str] | None = None, max_effects: int = 3) -> dict:
    """Diagnose one motion against the model of ``config_files``; plain data (module docstring):
    ``json`` (diagnosis.json's document), ``overlay`` (YAML text, '' when nothing was selected),
    ``selected_parameters``, ``selected_uncertainty``, ``verdict``, ``summary``, ``wall_time_s``."""
    cfg = load_config(list(config_files))
    d = diagnose(measurement, cfg, candidates=list(candidates) if candidates else None, max_effects=max_effects)
    return {
        "json": d.as_json(),
        "overlay": overlay_document(d, str(measurement.source)) if d.selected else "",
        "selected_parameters": d.selected_parameters,
        "selected_uncertainty": d.selected_uncertainty,
        "verdict": d.verdict,
        "correlations": d.correlations.get("summary", "") if isinstance(d.correlations, dict) else "",
        "summary": format_summary(d),
        "wall_time_s": d.wall_time_s,
    }
