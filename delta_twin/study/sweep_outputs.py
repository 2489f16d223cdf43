"""The outputs a sweep can collect per run (the module docstring of ``study.sweep`` lists them)."""
from __future__ import annotations

import numpy as np

from delta_twin.core.contract import JOINTS, PAPER_CHANNELS, UNITS, VECTOR_CHANNELS
from delta_twin.core.results import PlantResult

TORQUES = ("TA", "TB", "TC")
OUTPUT_GROUPS = {
    "max_abs_deviation": PAPER_CHANNELS,
    "rms_deviation": PAPER_CHANNELS,
    "max_abs_vector_deviation": VECTOR_CHANNELS,
    "torque_max": TORQUES,
    "joint_peaks.velocity_deg_s": JOINTS,
    "joint_peaks.acceleration_deg_s2": JOINTS,
}
SINGLE_OUTPUTS = {"v_P_max": "m/s", "t_v_P_max": "s", "a_P_max": "m/s^2", "t_a_P_peaks.1": "s",
                  "t_a_P_peaks.2": "s", "r_P_initial": "m", "r_P_final": "m", "energy_balance_rel_error": "-"}
ALL_OUTPUTS = tuple(f"{g}.{m}" for g, members in OUTPUT_GROUPS.items() for m in members) + tuple(SINGLE_OUTPUTS)
#: CHOSEN: what a tolerance study asks first (how far P and the torques stray, how high the torques go)
DEFAULT_OUTPUTS = ("max_abs_deviation", "rms_deviation", "max_abs_vector_deviation", "torque_max")


def output_unit(name: str) -> str:
    if name in SINGLE_OUTPUTS:
        return SINGLE_OUTPUTS[name]
    group, _, member = name.rpartition(".")
    if group.startswith("joint_peaks"):
        return "deg/s^2" if group.endswith("acceleration_deg_s2") else "deg/s"
    return UNITS[member]


def expand_outputs(outputs) -> list[str]:
    """SPEC's outputs (names and group names) as the list of output names; ValueError naming the bad one."""
    if outputs is None:
        outputs = list(DEFAULT_OUTPUTS)
    if not isinstance(outputs, list) or not outputs:
        raise ValueError(f"must list output names or groups, got {outputs!r}")
    names: list[str] = []
    for i, item in enumerate(outputs):
        if item in OUTPUT_GROUPS:
            new = [f"{item}.{m}" for m in OUTPUT_GROUPS[item]]
        elif item in ALL_OUTPUTS:
            new = [item]
        else:
            raise ValueError(f"[{i}] {item!r} is not an output (groups: {', '.join(OUTPUT_GROUPS)}; single: "
                             f"{', '.join(SINGLE_OUTPUTS)}; or GROUP.MEMBER, e.g. torque_max.TA)")
        names.extend(n for n in new if n not in names)
    return names


def run_outputs(result: PlantResult, reference: PlantResult) -> dict[str, float]:
    """Every output of ALL_OUTPUTS for one run against the reference (module docstring)."""
    from delta_twin.study.summary import reference_summary
    from delta_twin.twin.residuals import deviation_series

    series = deviation_series(result, reference)
    out = {}
    for ch, e in series.items():
        out[f"max_abs_deviation.{ch}"] = float(np.max(np.abs(e)))
        out[f"rms_deviation.{ch}"] = float(np.sqrt(np.mean(e * e)))
    for ch, a, b in (("r_P", result.p, reference.p), ("v_P", result.v, reference.v), ("a_P", result.a, reference.a)):
        out[f"max_abs_vector_deviation.{ch}"] = float(np.max(np.linalg.norm(a - b, axis=1)))
    s = reference_summary(result)
    for name in TORQUES:
        out[f"torque_max.{name}"] = s["torque_max"][name]
    for key in ("velocity_deg_s", "acceleration_deg_s2"):
        for j, v in zip(JOINTS, s["joint_peaks"][key]):
            out[f"joint_peaks.{key}.{j}"] = float(v)
    out["t_a_P_peaks.1"], out["t_a_P_peaks.2"] = map(float, s["t_a_P_peaks"])
    for key in ("v_P_max", "t_v_P_max", "a_P_max", "r_P_initial", "r_P_final", "energy_balance_rel_error"):
        out[key] = float(s[key])
    return out
