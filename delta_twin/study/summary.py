"""Figures of merit of one run, and the reference run's summary beside the paper's numbers."""
from __future__ import annotations

import numpy as np

from delta_twin.study import paper
from delta_twin.plant.loop import energy_balance_rel_error
from delta_twin.core.results import PlantResult
from delta_twin.core.trajectory import QuinticTrajectory


def reference_summary(result: PlantResult, trajectory: QuinticTrajectory | None = None) -> dict:
    """The keys of summary.json's ``reference`` section (SI units, angles in degrees where named)."""
    speed = np.linalg.norm(result.v, axis=1)
    accel = np.linalg.norm(result.a, axis=1)
    i_v = int(np.argmax(speed))
    # the two acceleration peaks: one in each half of the motion
    half = len(result.t) // 2
    i_a1 = int(np.argmax(accel[:half]))
    i_a2 = half + int(np.argmax(accel[half:]))
    out = {
        "v_P_max": float(speed[i_v]),
        "t_v_P_max": float(result.t[i_v]),
        "a_P_max": float(accel.max()),
        "t_a_P_peaks": [float(result.t[i_a1]), float(result.t[i_a2])],
        "r_P_initial": float(np.linalg.norm(result.p[0])),
        "r_P_final": float(np.linalg.norm(result.p[-1])),
        "torque_max": {name: float(np.max(np.abs(result.tau[:, k]))) for k, name in enumerate(("TA", "TB", "TC"))},
        "joint_peaks": {
            "velocity_deg_s": np.degrees(np.max(np.abs(result.dq), axis=0)).tolist(),
            "acceleration_deg_s2": np.degrees(np.max(np.abs(result.ddq), axis=0)).tolist(),
        },
        "energy_balance_rel_error": energy_balance_rel_error(result),
        "wall_time_s": float(result.info.get("wall_time_s", float("nan"))),
    }
    if trajectory is not None:
        peaks = trajectory.peaks()
        out["joint_peaks"]["closed_form_velocity_deg_s"] = np.degrees(peaks["velocity"]).tolist()
        out["joint_peaks"]["closed_form_acceleration_deg_s2"] = np.degrees(peaks["acceleration"]).tolist()
    return out


def _ratio(ours, theirs):
    if theirs in (None, 0) or ours is None:
        return None
    return ours / theirs


def reference_table(summary: dict) -> list[tuple[str, str, float | None, float | None, float | None]]:
    """Rows (quantity, unit, ours, paper, ours/paper) for the terminal and the report."""
    ref = paper.REFERENCE
    rows = [
        ("v_P max", "m/s", summary["v_P_max"], ref["v_P_max"]),
        ("t at v_P max", "s", summary["t_v_P_max"], ref["t_v_P_max"]),
        ("a_P max", "m/s^2", summary["a_P_max"], ref["a_P_max"]),
        ("|r_P| at the end", "m", summary["r_P_final"], ref["r_P_final"]),
    ]
    for k, name in enumerate(("TA", "TB", "TC")):
        rows.append((f"|{name}| max", "N m", summary["torque_max"][name], ref["torque_max"][name]))
    for k, joint in enumerate("ABC"):
        rows.append((f"dq_{joint} peak", "deg/s", summary["joint_peaks"]["velocity_deg_s"][k],
                     ref["joint_peaks"]["velocity_deg_s"][k]))
    for k, joint in enumerate("ABC"):
        rows.append((f"ddq_{joint} peak", "deg/s^2", summary["joint_peaks"]["acceleration_deg_s2"][k],
                     ref["joint_peaks"]["acceleration_deg_s2"][k]))
    rows.append(("energy balance error", "-", summary["energy_balance_rel_error"], None))
    return [(q, u, o, p, _ratio(o, p)) for q, u, o, p in rows]


def format_table(rows, headers=("quantity", "unit", "delta_twin", "paper", "ratio")) -> str:
    def fmt(x):
        if x is None:
            return "-"
        if isinstance(x, str):
            return x
        return f"{x:.4g}"

    cells = [headers] + [tuple(fmt(c) for c in row) for row in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(headers))]
    lines = ["  ".join(c.ljust(w) if i < 2 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths))) for r in cells]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)
