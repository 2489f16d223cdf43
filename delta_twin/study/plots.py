"""Figures in the spirit of the paper's (matplotlib, written as PNG without a display)."""
from __future__ import annotations

import numpy as np

from delta_twin.core.results import PlantResult
from delta_twin.io.figures import plt, save_figure

JOINT_LABELS = ("A", "B", "C")


def plot_reference(result: PlantResult, path) -> None:
    """Paper Figs. 3, 5 and 6: joint motion, |r_P|, |v_P|, |a_P| and the driving torques."""
    t = result.t
    fig, axes = plt.subplots(3, 3, figsize=(13, 9), sharex=True)
    for k, lab in enumerate(JOINT_LABELS):
        axes[0, 0].plot(t, np.degrees(result.q[:, k]), label=f"R_{lab}")
        axes[0, 1].plot(t, np.degrees(result.dq[:, k]), label=f"R_{lab}")
        axes[0, 2].plot(t, np.degrees(result.ddq[:, k]), label=f"R_{lab}")
        axes[2, k].plot(t, result.tau[:, k], color=f"C{k}")
        axes[2, k].set_title(f"driving torque T{lab}")
        axes[2, k].set_ylabel("N m")
    for ax, title, unit in zip(axes[0], ("motor angle", "motor angular velocity", "motor angular acceleration"),
                               ("deg", "deg/s", "deg/s$^2$")):
        ax.set_title(title)
        ax.set_ylabel(unit)
        ax.legend(fontsize=8)
    for ax, y, title, unit in zip(axes[1], (result.p, result.v, result.a), ("|r_P|", "|v_P|", "|a_P|"),
                                  ("m", "m/s", "m/s$^2$")):
        ax.plot(t, np.linalg.norm(y, axis=1), color="k")
        ax.set_title(f"end effector {title}")
        ax.set_ylabel(unit)
    for ax in axes[2]:
        ax.set_xlabel("t [s]")
    for ax in axes.ravel():
        ax.grid(alpha=0.3)
    fig.suptitle(f"{result.scenario}: ideal rigid Delta robot on the quintic reference motion")
    save_figure(fig, path)
    plt.close(fig)


def plot_deviations(t, deviations: dict, path, title: str, additive: dict | None = None,
                    channels=("r_P", "v_P", "a_P", "TA", "TB", "TC")) -> None:
    """Deviation curves e_X(t) per channel (paper Figs. 7-21); dashed: the additive prediction."""
    units = {"r_P": "m", "v_P": "m/s", "a_P": "m/s$^2$", "TA": "N m", "TB": "N m", "TC": "N m"}
    fig, axes = plt.subplots(2, 3, figsize=(13, 6.5), sharex=True)
    for ax, ch in zip(axes.ravel(), channels):
        ax.plot(t, deviations[ch], color="C3", lw=0.8, label="combined run" if additive else None)
        if additive is not None:
            ax.plot(t, additive[ch], "--", color="C0", lw=0.9, label="sum of single effects")
            ax.legend(fontsize=7)
        ax.set_title(f"e_{ch}")
        ax.set_ylabel(units[ch])
        ax.grid(alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("t [s]")
    fig.suptitle(title)
    save_figure(fig, path)
    plt.close(fig)
