"""The 3D view of a recorded bag, drawn with matplotlib: what Foxglove's 3D panel shows of it.

Reads the MarkerArrays of /delta/robot_markers (and /measured/delta/robot_markers where the bag
has them) and draws them in frame `base` as Foxglove would: LINE_STRIP / LINE_LIST as lines,
SPHERE_LIST / SPHERE as points, CYLINDER as its outline, ARROW as an arrow, in each marker's
colour. Some frames of the motion are drawn faint (the path the robot took), the last solid; the twin
first, the measurement over it in thinner lines.

    python -m delta_twin.study.robot_view BAG OUT.png [--frames 4] [--title TEXT]
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from delta_twin.core import contract
from delta_twin.core.drawing import ARROW, CYLINDER, LINE_LIST, LINE_STRIP, SPHERE, SPHERE_LIST
from delta_twin.io.bag import BagReader

TOPICS = (contract.ROBOT_MARKERS, contract.MEASURED_PREFIX + contract.ROBOT_MARKERS)


def marker_frames(bag) -> dict[str, list[tuple[int, list]]]:
    """{topic: [(log time [ns], markers)]} of the bag's robot marker topics."""
    reader = BagReader(bag)
    topics = [t for t in TOPICS if t in reader.topics()]
    if not topics:
        raise ValueError(f"{bag}: no {' or '.join(TOPICS)} in the bag (write it with write_run_bag(robot=...), "
                         "delta-twin run/study, or the recorder)")
    out: dict = {t: [] for t in topics}
    for topic, t_ns, msg in reader.messages(topics):
        out[topic].append((t_ns, list(msg.markers)))
    return out


def _xyz(p) -> np.ndarray:
    return np.array([p.x, p.y, p.z])


def draw_markers(ax, markers, alpha: float = 1.0, width: float = 1.0) -> None:
    """Draw one MarkerArray's markers (decoded messages) on a 3D axis (line widths x ``width``)."""
    for m in markers:
        c = (m.color.r, m.color.g, m.color.b)
        a = alpha * (m.color.a if m.color.a > 0 else 1.0)
        pts = np.array([_xyz(p) for p in m.points]) if len(m.points) else np.zeros((0, 3))
        pos = _xyz(m.pose.position)
        if m.type == LINE_STRIP and len(pts):
            ax.plot(*pts.T, color=c, alpha=a, lw=width * max(1.0, 250 * m.scale.x))
        elif m.type == LINE_LIST and len(pts):
            for s in range(0, len(pts) - 1, 2):
                ax.plot(*pts[s:s + 2].T, color=c, alpha=a, lw=width * max(1.0, 250 * m.scale.x))
        elif m.type == SPHERE_LIST and len(pts):
            ax.scatter(*pts.T, color=c, alpha=a, s=12, depthshade=False)
        elif m.type == SPHERE:
            ax.scatter(*pos, color=c, alpha=a, s=30, depthshade=False)
        elif m.type == CYLINDER:
            r, h = m.scale.x / 2, m.scale.z
            phi = np.linspace(0, 2 * np.pi, 40)
            for dz in (-h / 2, h / 2):
                ax.plot(pos[0] + r * np.cos(phi), pos[1] + r * np.sin(phi), np.full_like(phi, pos[2] + dz),
                        color=c, alpha=a * 0.8, lw=1)
        elif m.type == ARROW and len(pts) == 2:
            d = pts[1] - pts[0]
            ax.quiver(*pts[0], *d, color=c, alpha=a, lw=2, arrow_length_ratio=0.25)


def render_robot_view(bag, out, frames: int = 4, title: str | None = None) -> Path:
    """The bag's robot markers as a PNG: ``frames`` instants of the motion faint, the last solid."""
    from delta_twin.io.figures import plt, save_figure

    found = marker_frames(bag)
    fig = plt.figure(figsize=(7.5, 7.0))
    ax = fig.add_subplot(projection="3d")
    # the twin first, the measurement over it in thinner lines: where they agree both show
    for topic, seq in found.items():
        width = 1.0 if topic == contract.ROBOT_MARKERS else 0.45
        pick = np.unique(np.linspace(0, len(seq) - 1, max(frames, 1)).round().astype(int))
        for k in pick:
            draw_markers(ax, seq[k][1], alpha=1.0 if k == pick[-1] else 0.15, width=width)
    everything = np.array([_xyz(p) for seq in found.values() for _t, ms in seq for m in ms for p in m.points]
                          + [_xyz(m.pose.position) for seq in found.values() for _t, ms in seq for m in ms
                             if m.type in (SPHERE, CYLINDER)])
    lo, hi = everything.min(axis=0), everything.max(axis=0)
    mid, half = (lo + hi) / 2, (hi - lo).max() / 2 * 1.05
    ax.set_xlim(mid[0] - half, mid[0] + half)
    ax.set_ylim(mid[1] - half, mid[1] + half)
    ax.set_zlim(mid[2] - half, mid[2] + half)
    ax.set_box_aspect((1, 1, 1))
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.view_init(elev=16, azim=-35)
    ax.set_title(title or f"{Path(bag).name}: {', '.join(found)} (frame {contract.FRAME})", fontsize=9)
    fig.tight_layout()
    save_figure(fig, out)
    plt.close(fig)
    return Path(out)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m delta_twin.study.robot_view", description=__doc__.split("\n")[0])
    p.add_argument("bag")
    p.add_argument("out")
    p.add_argument("--frames", type=int, default=4)
    p.add_argument("--title", default=None)
    args = p.parse_args(argv)
    print(render_robot_view(args.bag, args.out, args.frames, args.title))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
