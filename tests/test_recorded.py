"""Agents replaying recorded road users: the readers, the smoothing, the placement, the schedule, and
the evaluation on the shared trajectories (``../shared/testdata/trajectories``)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from shared.errors import DataFileError
from simulator.lidar import SimulatedLidar
from simulator.motion import agents_of
from simulator.recorded import (
    ABSENT_AT,
    BODY_CUTOFF_HZ,
    KEEP_OUT_M,
    LEAD_S,
    Recording,
    SmoothPath,
    clearance_m,
    load_folder,
    place,
    schedule,
)
from simulator.scene import DEFAULT_TRAJECTORIES, Ground, Pole, RecordedAgents, StaticBox, load_scene
from tests.conftest import REPO

SHARED = DEFAULT_TRAJECTORIES


def _vru(folder: Path, kind: str, subset: str, name: str, t: np.ndarray, xy: np.ndarray) -> Path:
    path = folder / kind / subset / name
    path.parent.mkdir(parents=True, exist_ok=True)
    rows = [",timestamp,x,y"] + [
        f"{i},{ti},{x},{y}" for i, (ti, (x, y)) in enumerate(zip(t, xy, strict=True))
    ]
    path.write_text("\n".join(rows) + "\n")
    return path


def test_both_layouts_are_read_and_a_malformed_file_is_skipped_by_name(tmp_path: Path) -> None:
    t = np.arange(0, 4, 0.08)
    _vru(tmp_path, "cyclists", "starting", "7.csv", t + 100.0, np.column_stack([t, 2 * t]))
    bad = _vru(tmp_path, "pedestrians", "waiting", "3.csv", np.zeros(10), np.zeros((10, 2)))
    obsmat = tmp_path / "ETH" / "seq_x" / "obsmat.txt"
    obsmat.parent.mkdir(parents=True)
    frames = np.arange(6) * 6 + 780  # ETH's frames step by 6 at 2.5 Hz
    obsmat.write_text(
        "\n".join(f"{f} 4 {k * 0.5} 0 {k * 0.1} 1.25 0 0.25" for k, f in enumerate(frames)) + "\n"
    )
    folder = load_folder(tmp_path)
    by_source = {r.source: r for r in folder.recordings}
    cyclist = by_source["cyclists/starting/7.csv"]
    assert cyclist.kind == "cyclist" and cyclist.subset == "starting"
    assert cyclist.t[0] == 0.0 and cyclist.t[-1] == pytest.approx(t[-1])  # times from the first sample
    eth = by_source["seq_x#4"]
    assert eth.kind == "pedestrian" and eth.subset == "seq_x"
    assert np.allclose(np.diff(eth.t), 0.4) and np.allclose(eth.xy[:, 0], np.arange(6) * 0.5)
    assert len(folder.skipped) == 1 and str(bad) in folder.skipped[0]
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataFileError, match="no trajectories"):
        load_folder(tmp_path / "empty")


def test_the_spline_keeps_the_walk_and_cuts_the_head_sway_as_its_transfer_function_says() -> None:
    """A walk at 1.3 m/s with a 3 cm sideways sway at 1 Hz (a stride), sampled at 50 Hz: the spline's
    gain at f is 1 / (1 + (f / f_c)⁴), so the sway comes out 1/17 of its size and the walk whole."""
    t = np.arange(0.0, 12.0, 0.02)
    sway = 0.03 * np.sin(2 * np.pi * 1.0 * t)
    path = SmoothPath(Recording("walk", "pedestrian", "moving", t, np.column_stack([1.3 * t, sway])))
    inner = np.arange(3.0, 9.0, 0.01)  # away from the ends, where a spline has no neighbours
    p, v = path.at(inner)
    assert np.allclose(v[:, 0], 1.3, atol=0.01) and np.allclose(p[:, 0], 1.3 * inner, atol=0.005)
    gain = 1.0 / (1.0 + (1.0 / BODY_CUTOFF_HZ) ** 4)
    amplitude = (p[:, 1].max() - p[:, 1].min()) / 2
    assert amplitude == pytest.approx(0.03 * gain, rel=0.25)
    slow = SmoothPath(
        Recording("slow", "pedestrian", "moving", t, np.column_stack([np.sin(2 * np.pi * 0.05 * t), 0 * t]))
    )
    assert np.allclose(slow.at(inner)[0][:, 0], np.sin(2 * np.pi * 0.05 * inner), atol=0.01)


def test_a_placed_recording_is_turned_and_moved_and_present_only_round_its_recording() -> None:
    t = np.arange(0.0, 6.0, 0.08)
    xy = np.column_stack([2.0 * t + 100.0, np.full_like(t, 50.0)])  # east at 2 m/s, far from 0
    placed = place(
        Recording("r", "cyclist", "moving", t, xy), "rec-1", 10.0, np.array([5.0, -3.0]), np.pi / 2
    )
    ground = Ground()
    centre, velocity, heading = placed.state(np.array([10.0 + t[-1] / 2]), ground)  # mid-recording
    assert np.allclose(centre[0, :2], [5.0, -3.0], atol=0.05)  # its midpoint on the anchor
    assert np.allclose(velocity[0, :2], [0.0, 2.0], atol=0.05)  # turned by 90°: north
    assert heading[0] == pytest.approx(np.pi / 2, abs=0.03)
    assert centre[0, 2] == pytest.approx(placed.agent.size[2] / 2)
    # the lead-in moves at the first velocity; before it and after the lead-out, nobody is there
    lead, _, _ = placed.state(np.array([10.0 - LEAD_S / 2]), ground)
    start, _, _ = placed.state(np.array([10.0]), ground)
    assert np.allclose(lead[0, :2], start[0, :2] - [0.0, 2.0 * LEAD_S / 2], atol=0.05)
    assert placed.present(np.array([10.0 - LEAD_S - 0.1, 10.0 + t[-1] + LEAD_S + 0.1])).tolist() == [
        False,
        False,
    ]
    absent, v_absent, _ = placed.state(np.array([5.0]), ground)
    assert np.allclose(absent[0], ABSENT_AT) and not v_absent.any()
    assert placed.scored(np.array([9.5, 10.5, 10.0 + t[-1] + 0.5])).tolist() == [False, True, False]


def test_a_standing_recording_keeps_its_heading_instead_of_spinning_with_the_noise() -> None:
    rng = np.random.default_rng(3)
    t = np.arange(0.0, 8.0, 0.02)
    x = np.where(t < 4.0, 0.0, 1.2 * (t - 4.0))  # waits, then walks east
    xy = np.column_stack([x, np.zeros_like(t)]) + rng.normal(0, 0.005, (len(t), 2))
    placed = place(Recording("r", "pedestrian", "starting", t, xy), "p", 0.0, np.zeros(2), 0.0)
    _, _, heading = placed.state(np.arange(0.5, 3.0, 0.1), Ground())
    assert np.ptp(heading) == 0.0 and abs(heading[0]) < 0.3  # held: the first heading it walks with


def test_the_schedule_is_deterministic_and_keeps_its_slots_full() -> None:
    spec = RecordedAgents(folder=str(SHARED), concurrent=12, horizon_s=40.0)
    a, b = schedule(spec, 5, np.zeros(2)), schedule(spec, 5, np.zeros(2))
    assert [x.recording.source for x in a] == [x.recording.source for x in b]
    assert [x.recording.source for x in schedule(spec, 6, np.zeros(2))] != [x.recording.source for x in a]
    for t in (10.0, 20.5, 33.3):
        here = sum(bool(x.present(np.array([t]))[0]) for x in a)
        assert 12 <= here <= 13  # one per slot (two for an instant at a hand-over)
    radii = [np.hypot(*x.anchor) for x in a]
    assert min(radii) >= spec.ring_m[0] and max(radii) <= spec.ring_m[1]
    halves = {x.recording.source for x in schedule(spec.model_copy(update={"split": "a"}), 5, np.zeros(2))}
    others = {x.recording.source for x in schedule(spec.model_copy(update={"split": "b"}), 5, np.zeros(2))}
    assert halves and others and not halves & others


def test_clearance_to_a_turned_box_and_a_pole_is_the_distance_to_their_footprints() -> None:
    car = StaticBox(center_m=(10.0, 0.0, 0.75), size_m=(4.0, 2.0, 1.5), yaw_deg=90.0)  # x 9..11, y -2..2
    pole = Pole(position_m=(-5.0, 0.0), radius_m=0.2)
    points = np.array([[10.0, 1.9], [11.0, 3.0], [13.0, 6.0], [-5.0, 3.0], [0.0, 0.0]])
    # inside; 1 m past the end (11, 2); (2, 4) off that corner; 3 m from the pole's axis; nearer the pole
    expected = [0.0, 1.0, np.hypot(2.0, 4.0), 2.8, 4.8]
    assert np.allclose(clearance_m(points, [car, pole]), expected)


def test_recorded_road_users_are_placed_clear_of_parked_cars_and_poles() -> None:
    """A recording dropped at random once put a waiting cyclist inside the parked car of ``real_motion``
    (seed 1: 43 revolutions "missed" that no detector could find). Every placed path, lead-in and lead-out
    included, now keeps its distance from every static object."""
    scene = load_scene("real_motion")
    for seed in (1, 2, 3):
        placed = [m for m in agents_of(scene, seed) if hasattr(m, "recording")]
        assert len(placed) >= scene.recorded.concurrent  # type: ignore[union-attr]
        for m in placed:
            t = np.arange(m.start_s - LEAD_S, m.start_s + m.path.duration_s + LEAD_S, 0.1)
            assert clearance_m(m._planar(t)[0], scene.static).min() >= KEEP_OUT_M - 0.05


def test_only_agents_in_the_scene_return_points_and_hits_keep_the_scenes_numbers() -> None:
    scene = load_scene("real_motion").model_copy(
        update={"recorded": RecordedAgents(folder=str(SHARED), concurrent=6, horizon_s=12.0)}
    )
    agents = agents_of(scene, 2)
    lidar = SimulatedLidar(scene, scene.sensors[0], agents, seed=2)
    seen: set[int] = set()
    for chunk in lidar.stream(8.0, 0.5):
        times = chunk.times_s
        for k in np.unique(chunk.hit[chunk.hit >= 0]):
            assert agents[k].present(times).any()  # a hit is an agent that was there
            seen.add(int(k))
    assert seen  # and some of them were seen


def _eval_tracking(trajectories: Path, duration: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "arcas", "eval-tracking", "--scene", "real_motion",
         "--trajectories", str(trajectories), "--seeds", "1", "--duration", duration, "--json"],
        cwd=REPO, capture_output=True, text=True, timeout=300,
    )  # fmt: skip


def test_eval_tracking_on_real_motion_reports_every_subset(tmp_path: Path) -> None:
    done = _eval_tracking(SHARED, "10")
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout)
    assert {"mota", "id_switches", "gt_tracks", "vel_rmse_mps", "pos_rmse_m"} <= set(result)
    assert 0.0 < result["mota"] <= 1.0
    subsets = result["subsets"]
    assert {"moving", "starting", "stopping", "waiting"} <= set(subsets)
    assert all("vel_rmse_mps" in s and "mota" in s for s in subsets.values())
    missing = _eval_tracking(tmp_path / "none", "5")
    assert missing.returncode == 2 and "no such trajectory folder" in missing.stderr


def test_the_unmatched_records_are_a_subset_of_the_misses_and_false_positives() -> None:
    from evaluation.tracking import evaluate

    scene = load_scene("real_motion")
    unmatched: list[dict[str, object]] = []
    result = evaluate(scene, [3], 8.0, unmatched=unmatched)
    misses = [r for r in unmatched if r["what"] == "miss"]
    false_positives = [r for r in unmatched if r["what"] == "false_positive"]
    assert len(misses) <= int(result["misses"])  # type: ignore[call-overload]
    assert len(false_positives) <= int(result["false_positives"])  # type: ignore[call-overload]
    assert all(r["kind"] in ("pedestrian", "cyclist") for r in misses)


def test_a_run_with_nobody_in_view_prints_valid_json_with_null_figures() -> None:
    # the scene is empty for its first 3 s: MOTA over no truth is undefined, and JSON has no NaN
    done = _eval_tracking(SHARED, "2")
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout, parse_constant=lambda name: pytest.fail(f"{name} in the JSON"))
    assert result["gt_tracks"] == 0 and result["mota"] is None
