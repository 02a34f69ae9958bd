"""The simulated TTC experiment: its geometry against closed forms, and the CLI's layout."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from evaluation.ttc import ExperimentSettings, _segment_hits_box, run_trial, ttc_pair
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


@pytest.mark.parametrize("seed", [7, 10, 11])
def test_ar_warns_the_pedestrian_earlier_than_the_eye_against_the_shaped_turning_car(seed: int) -> None:
    # trials in which a windowless car, seen at its corner as a low L, once took its track's heading,
    # so its track held its old course into the turn and the alert came after the unaided eye's
    scene = load_scene("ped_vehicle")
    assert scene.shapes == "articulated"
    settings = ExperimentSettings()
    (ped_a, _), (ped_b, _) = (run_trial(scene, seed, condition, settings) for condition in "AB")
    assert ped_a is not None and ped_b is not None and ped_b > ped_a


def test_eval_ttc_prints_the_table_layout_and_plots_each_scenario(
    processes: Processes, tmp_path: Path
) -> None:
    proc = processes.python(
        "-m", "arcas", "eval-ttc", "--trials", "2", "--seed", "1", "--json",
        "--plot", str(tmp_path / "plots"), "--train-trials", "3", "--no-conflict-trials", "1",
    )  # fmt: skip
    out, _ = proc.communicate(timeout=600)
    assert proc.returncode == 0, out
    for name in ("ped_scooter", "ped_vehicle"):
        png = tmp_path / "plots" / f"{name}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        import matplotlib.image

        image = matplotlib.image.imread(png)
        assert image.shape[0] > 400 and image.shape[1] > 400
        assert (image[..., :3] < 0.9).any()  # something is drawn
    report = json.loads(out.strip().splitlines()[-1])
    assert set(report) == {"ped_scooter", "ped_vehicle", "no_conflict", "paths_learned"}
    for name in ("ped_scooter", "ped_vehicle"):
        rows = report[name]
        assert set(rows) == {"A", "B", "C"}
        for row in rows.values():
            assert {
                "pedestrian_ttc_mean_s",
                "pedestrian_ttc_sd_s",
                "other_ttc_mean_s",
                "other_ttc_sd_s",
                "missed_conflicts",
                "pet_mean_s",
                "drac_mean_mps2",
            } <= set(row)
            assert 0 <= row["missed_conflicts"] <= 2
    quiet = report["no_conflict"]
    assert quiet["A"]["false_alerts_per_hour"] is None  # the unaided eye raises no alerts
    for condition in "BC":
        assert quiet[condition]["false_alerts_per_hour"] >= 0 and quiet[condition]["hours"] == pytest.approx(
            1 / 60, abs=1e-3
        )
    assert "without_paths" in quiet["B"]
    # three trials of the turning vehicle are enough for its path (three tracks make one)
    assert report["paths_learned"]["ped_vehicle"]["paths"] >= 1


def test_the_plot_says_how_to_get_matplotlib_when_it_is_missing(monkeypatch: pytest.MonkeyPatch) -> None:
    import sys

    from evaluation.ttc_plot import PlotUnavailable, pyplot

    monkeypatch.setitem(sys.modules, "matplotlib", None)  # an import of it now fails
    with pytest.raises(PlotUnavailable, match="arcas\\[plot\\]"):
        pyplot()


def test_awareness_points_lie_on_the_parties_paths() -> None:
    from evaluation.ttc import trial_result

    scene = load_scene("ped_scooter")
    result = trial_result(scene, 1, "B", ExperimentSettings())
    assert result.pedestrian_aware is not None
    t, where = result.pedestrian_aware
    ped = next(a for a in scene.agents if a.id == scene.conflicts[0][0])
    (x0, y0), (x1, y1) = ped.path_m[0], ped.path_m[-1]
    # on the straight path of the pedestrian, before the crossing
    cross = float((x1 - x0) * (where[1] - y0) - (y1 - y0) * (where[0] - x0))
    assert abs(cross) < 1e-6 * np.hypot(x1 - x0, y1 - y0) and 0 < t < 22
    assert float(np.hypot(*(where - result.crossing_m))) > 1.0


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_realtime_trial_through_the_processes_agrees_with_simulated_time(processes: Processes) -> None:
    """Condition B via router, the services, UDP and a calibrated headset on the gateway, against the
    simulated-time path on the same seed, both with the paths learned from three trials."""
    proc = processes.python(
        "-m", "arcas", "eval-ttc", "--realtime", "1", "--scenes", "ped_scooter", "--seed", "2", "--json",
        "--train-trials", "3",
    )  # fmt: skip
    out, _ = proc.communicate(timeout=220)
    assert proc.returncode == 0, out
    result = json.loads(out.strip().splitlines()[-1])["ped_scooter"]
    (row,) = result["trials"]
    assert row["seed"] == 2 and result["compared"] == 1, out
    assert abs(row["delta_s"]) < 0.6, row
    assert abs(row["realtime_pedestrian_ttc_s"] - row["simulated_pedestrian_ttc_s"]) < 0.6, row
    assert result["calibration_rmse_m"] is not None and result["calibration_rmse_m"] < 0.15
    assert result["paths"] >= 1  # the live paths service started from the tracks the simulated side learned
    assert result["within_0_2_s"] == (abs(row["delta_s"]) <= 0.2)
