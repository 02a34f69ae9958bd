"""The simulated TTC experiment: its geometry against closed forms, and the CLI's layout."""

from __future__ import annotations

import json

import numpy as np
import pytest

from simulator.experiment import ExperimentSettings, _segment_hits_box, run_trial, ttc_pair
from simulator.scene import StaticBox, load_scene
from tests.conftest import Processes


def test_a_line_of_sight_is_blocked_only_by_a_box_in_its_way() -> None:
    box = StaticBox(center_m=(0.0, 0.0, 2.0), size_m=(2.0, 2.0, 4.0))
    assert _segment_hits_box(np.array([-5.0, 0.0]), np.array([5.0, 0.0]), box)
    assert not _segment_hits_box(np.array([-5.0, 1.5]), np.array([5.0, 1.5]), box)
    rotated = StaticBox(center_m=(0.0, 0.0, 2.0), size_m=(6.0, 0.2, 4.0), yaw_deg=90.0)  # a wall along y
    assert _segment_hits_box(np.array([-5.0, 2.5]), np.array([5.0, 2.5]), rotated)
    assert not _segment_hits_box(np.array([-5.0, 3.5]), np.array([5.0, 3.5]), rotated)


def test_ttc_is_the_distance_to_the_crossing_over_each_speed() -> None:
    # Pedestrian 6 m west of the crossing at 1.2 m/s, scooter 10 m north at 4 m/s.
    ped, scooter = ttc_pair(
        np.array([-6.0, 0.0]), np.array([1.2, 0.0]), np.array([0.0, 10.0]), np.array([0.0, -4.0]), np.zeros(2)
    )
    assert ped == pytest.approx(5.0) and scooter == pytest.approx(2.5)
    standing, moving = ttc_pair(
        np.array([-6.0, 0.0]), np.zeros(2), np.array([0.0, 10.0]), np.array([0.0, -4.0]), np.zeros(2)
    )
    assert standing is None and moving == pytest.approx(2.5)


def test_trials_are_deterministic_per_seed_and_ar_warns_the_pedestrian_earlier_at_the_corner() -> None:
    scene = load_scene("ped_scooter")
    settings = ExperimentSettings()
    first = [run_trial(scene, seed, "A", settings) for seed in (1, 4)]
    assert first == [run_trial(scene, seed, "A", settings) for seed in (1, 4)]
    lidar = [run_trial(scene, seed, "B", settings) for seed in (1, 4)]
    for (ped_a, _), (ped_b, _) in zip(first, lidar, strict=True):
        assert ped_a is not None and ped_b is not None and ped_b > ped_a


def test_eval_ttc_prints_the_table_layout(processes: Processes) -> None:
    proc = processes.python("-m", "arcas", "eval-ttc", "--trials", "2", "--seed", "1", "--json")
    out, _ = proc.communicate(timeout=300)
    assert proc.returncode == 0, out
    report = json.loads(out.strip().splitlines()[-1])
    assert set(report) == {"ped_scooter", "ped_vehicle"}
    for rows in report.values():
        assert set(rows) == {"A", "B", "C"}
        for row in rows.values():
            assert {
                "pedestrian_ttc_mean_s",
                "pedestrian_ttc_sd_s",
                "other_ttc_mean_s",
                "other_ttc_sd_s",
            } <= set(row)
