"""One PNG per scenario of the TTC experiment: the paths, the occluders, and where each party became
aware in every trial of each condition (``arcas eval-ttc --plot DIR``).

matplotlib is an optional dependency (``pip install 'arcas[plot]'``; ``scripts/setup`` installs it).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from evaluation.ttc import CONDITIONS, TrialResult
from simulator.scene import Pole, Scene, StaticBox

CONDITION_STYLE = {
    "A": ("tab:gray", "A unaided eye"),
    "B": ("tab:blue", "B AR + LiDAR"),
    "C": ("tab:green", "C AR + multi-headset"),
}


class PlotUnavailable(RuntimeError):
    pass


def pyplot() -> Any:
    try:
        import matplotlib

        matplotlib.use("Agg")  # files only: no display needed
        import matplotlib.pyplot as plt
    except ImportError as exc:
        raise PlotUnavailable("--plot needs matplotlib: pip install 'arcas[plot]'") from exc
    return plt


def box_outline(box: StaticBox) -> np.ndarray:
    """The footprint's corners (5, 2), closed, in the site frame."""
    half = np.asarray(box.size_m[:2]) / 2
    corners = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1], [-1, -1]]) * half
    yaw = np.radians(box.yaw_deg)
    rot = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
    return np.asarray(corners @ rot.T + np.asarray(box.center_m[:2]))


def plot_scenario(
    scene: Scene, results: dict[str, list[TrialResult]], report: dict[str, dict[str, object]], path: Path
) -> Path:
    """Write ``path`` (PNG): ``results`` are the trials per condition, ``report`` the Table I rows."""
    plt = pyplot()
    ped_id, other_id = scene.conflicts[0]
    fig, ax = plt.subplots(figsize=(8, 7), dpi=110)
    for item in scene.static:
        if isinstance(item, StaticBox):
            corners = box_outline(item)
            ax.fill(corners[:, 0], corners[:, 1], color="0.75", zorder=1)
        elif isinstance(item, Pole):
            ax.add_patch(plt.Circle(item.position_m, max(item.radius_m, 0.15), color="0.4", zorder=1))
    for agent in scene.agents:
        path_m = np.asarray(agent.path_m)
        style = "-" if agent.id in (ped_id, other_id) else ":"
        ax.plot(path_m[:, 0], path_m[:, 1], style, color="k", lw=1.2, zorder=2)
        ax.annotate(
            f"{agent.id} ({agent.kind})", path_m[0], textcoords="offset points", xytext=(4, 4), fontsize=8
        )
        ax.plot(*path_m[0], "k>", ms=5, zorder=2)
    for sensor in scene.sensors:
        ax.plot(*sensor.position_m[:2], "r^", ms=9, zorder=4, label=f"LiDAR {sensor.id}")
    crossings = [r.crossing_m for rs in results.values() for r in rs]
    if crossings:
        ax.plot(*crossings[0], "rx", ms=12, mew=2, zorder=4, label="path crossing")
    for condition in CONDITIONS:
        color, name = CONDITION_STYLE[condition]
        rows = results.get(condition, [])
        ped = np.array([r.pedestrian_aware[1] for r in rows if r.pedestrian_aware is not None])
        other = np.array([r.other_aware[1] for r in rows if r.other_aware is not None])
        row = report.get(condition, {})
        ped_ttc = row.get("pedestrian_ttc_mean_s")
        label = f"{name}: {ped_id} aware" + (f" (TTC {ped_ttc:.2f} s)" if isinstance(ped_ttc, float) else "")
        if len(ped):
            ax.scatter(ped[:, 0], ped[:, 1], s=22, color=color, marker="o", zorder=5, label=label)
        if len(other):
            other_ttc = row.get("other_ttc_mean_s")
            other_label = f"{name}: {other_id} aware" + (
                f" (TTC {other_ttc:.2f} s)" if isinstance(other_ttc, float) else ""
            )
            ax.scatter(
                other[:, 0], other[:, 1], s=30, facecolors="none", edgecolors=color, marker="s",
                zorder=5, label=other_label,
            )  # fmt: skip
    ax.set_aspect("equal")
    ax.set_xlabel("x [m] (site frame)")
    ax.set_ylabel("y [m]")
    trials = max((len(rs) for rs in results.values()), default=0)
    ax.set_title(f"{scene.name}: where each party became aware, {trials} trials per condition", fontsize=10)
    ax.grid(True, lw=0.3)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)
    return path
