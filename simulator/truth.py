"""Ground truth: every agent's pose, velocity and box per revolution, and TTC / EIP for each pair.

The paper's definition: the expected intersection point (EIP) is where the two agents' straight-line
extrapolations (position + velocity) cross; each agent's TTC = d_EIP / v, its distance to the EIP
over its speed. A pair has no EIP when the paths are parallel or the crossing lies behind either agent.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class Conflict:
    eip: tuple[float, float]
    ttc_a_s: float
    ttc_b_s: float
    distance_a_m: float
    distance_b_m: float


def expected_intersection(
    p_a: np.ndarray, v_a: np.ndarray, p_b: np.ndarray, v_b: np.ndarray
) -> Conflict | None:
    """EIP and TTCs of two agents from 2D positions and velocities (None if the paths do not meet ahead)."""
    p_a, v_a, p_b, v_b = (np.asarray(x, np.float64)[:2] for x in (p_a, v_a, p_b, v_b))
    speed_a, speed_b = float(np.linalg.norm(v_a)), float(np.linalg.norm(v_b))
    if speed_a < 1e-6 or speed_b < 1e-6:
        return None
    # p_a + v_a t_a = p_b + v_b t_b  ->  [v_a, -v_b] [t_a, t_b]^T = p_b - p_a
    matrix = np.column_stack([v_a, -v_b])
    det = float(np.linalg.det(matrix))
    if abs(det) < 1e-9 * speed_a * speed_b:
        return None
    t_a, t_b = np.linalg.solve(matrix, p_b - p_a)
    if t_a < 0 or t_b < 0:
        return None
    eip = p_a + v_a * t_a
    return Conflict(
        (float(eip[0]), float(eip[1])), float(t_a), float(t_b), float(speed_a * t_a), float(speed_b * t_b)
    )


AGENT_FIELDS = [
    "time_s",
    "revolution",
    "agent",
    "kind",
    "x",
    "y",
    "z",
    "vx",
    "vy",
    "vz",
    "yaw_rad",
    "length_m",
    "width_m",
    "height_m",
    "visible_points",
]
PAIR_FIELDS = [
    "time_s",
    "revolution",
    "agent_a",
    "agent_b",
    "eip_x",
    "eip_y",
    "ttc_a_s",
    "ttc_b_s",
    "d_eip_a_m",
    "d_eip_b_m",
]


class TruthWriter:
    """Writes ``truth.csv`` (one row per agent per revolution) and ``truth_pairs.csv`` beside it."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.pairs_path = path.with_name(f"{path.stem}_pairs{path.suffix or '.csv'}")
        self._agents = path.open("w", newline="")
        self._pairs = self.pairs_path.open("w", newline="")
        self._agent_rows = csv.DictWriter(self._agents, AGENT_FIELDS)
        self._pair_rows = csv.DictWriter(self._pairs, PAIR_FIELDS)
        self._agent_rows.writeheader()
        self._pair_rows.writeheader()

    def write(self, rows: list[dict[str, object]], pairs: list[dict[str, object]]) -> None:
        self._agent_rows.writerows(rows)
        self._pair_rows.writerows(pairs)

    def close(self) -> None:
        self._agents.close()
        self._pairs.close()
