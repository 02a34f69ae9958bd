"""The ADVIO harness (``evaluation.advio``): the files' conventions checked on the real data, and the
metrics on hand-made sequences whose errors are known in closed form."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from evaluation import advio
from evaluation.calibration import random_walk
from shared.alignment import RigidTransform

ADVIO = Path(__file__).resolve().parents[2] / "shared" / "testdata" / "advio"
needs_advio = pytest.mark.skipif(not ADVIO.is_dir(), reason="../shared/testdata/advio is not here")
_TO_Y_UP = advio._Y_UP_TO_Z_UP.T


def _rms_of_4dof(a: np.ndarray, b: np.ndarray) -> float:
    fit = advio.fit_4dof(a, b)
    return float(np.sqrt(np.mean(np.sum((fit.apply(a) - b) ** 2, axis=1))))


@needs_advio
def test_the_ground_truth_is_a_mirror_image_of_arkit() -> None:
    """Over 8 s after ARKit starts tracking, a rigid 4-DoF fit of ARKit onto the truth is far better
    with the truth's x negated (a left-handed frame made right-handed) than as stored."""
    seq = ADVIO / "advio-02"
    phone = advio.read_poses(seq / "iphone" / "arkit.csv")
    started = phone.t[np.any(phone.p != 0, axis=1)][0]
    window = np.arange(started + 1.0, started + 9.0, 0.1)
    mirrored = advio.read_poses(seq / "ground-truth" / "pose.csv", mirrored=True)
    as_stored = advio.read_poses(seq / "ground-truth" / "pose.csv", mirrored=False)
    good = _rms_of_4dof(phone.position(window), mirrored.position(window))
    bad = _rms_of_4dof(phone.position(window), as_stored.position(window))
    assert good < 0.35 < bad
    # z is up: a walk on one floor moves far more across than up
    walk = mirrored.position(np.arange(mirrored.t[0], mirrored.t[-1], 1.0))
    assert np.std(walk[:, 2]) < 0.2 * np.std(walk[:, :2], axis=0).max()
    # ARKit's first seconds are exactly the origin, before tracking starts
    assert np.all(phone.p[phone.t < started] == 0) and started > 1.0


def _write(path: Path, t: np.ndarray, p_zup: np.ndarray, mirrored: bool) -> None:
    """A pose file as ADVIO stores it: y up, quaternion w first (identity), x negated if mirrored."""
    p = p_zup @ _TO_Y_UP.T
    if mirrored:
        p = p * np.array([-1.0, 1.0, 1.0])
    rows = np.c_[t, p, np.ones(len(t)), np.zeros((len(t), 3))]
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savetxt(path, rows, delimiter=",", fmt="%.6f")


def _sequence(tmp_path: Path, truth_xy: np.ndarray, times: np.ndarray, drift: np.ndarray | None) -> Path:
    """advio-99: the truth at 100 Hz; ARKit at 60 Hz = the truth in a known frame (+ ``drift(t)``)."""
    seq = tmp_path / "advio-99"
    t_truth = np.arange(0.0, times[-1], 0.01)
    xy = np.c_[np.interp(t_truth, times, truth_xy[:, 0]), np.interp(t_truth, times, truth_xy[:, 1])]
    truth = np.c_[xy, np.full(len(xy), 1.5)]
    _write(seq / "ground-truth" / "pose.csv", t_truth, truth, mirrored=True)
    t_phone = np.arange(0.0, times[-1], 1 / 60)
    in_truth = np.c_[np.interp(t_phone, t_truth, truth[:, 0]), np.interp(t_phone, t_truth, truth[:, 1])]
    frame = RigidTransform.from_yaw(0.7, [3.0, -2.0, -1.2])
    phone = frame.apply(np.c_[in_truth, np.full(len(t_phone), 1.5)])
    if drift is not None:
        phone = phone + drift(t_phone)
    phone[t_phone < 2.0] = 0.0  # before tracking starts, as ARKit
    _write(seq / "iphone" / "arkit.csv", t_phone, phone, mirrored=False)
    return seq


def test_a_rigid_frame_calibrates_and_places_the_wearer_where_it_is(tmp_path: Path) -> None:
    walk = random_walk(np.random.default_rng(3), np.zeros(2), 60.0, kind="S")
    seq = _sequence(tmp_path, walk.xy, walk.times, None)
    s = advio.run_device(seq, "arkit", seed=1)
    summary = advio._summary([s])
    assert s.first_calibrated_s is not None and s.first_calibrated_s < 25.0
    assert summary["calibrated_share"] > 0.8
    assert summary["placement_p95_m"] < 0.15  # the tracks' 5 cm noise, nothing of the frame
    assert summary["oracle_p95_m"] < 0.01 and summary["once_placement_p95_m"] < 0.01
    assert summary["max_tilt_deg"] < 0.5
    assert summary["uncertainty_covers_share"] > 0.9 and summary["wrong_trusted_share"] == 0.0


def test_a_drifting_frame_gives_the_errors_it_must(tmp_path: Path) -> None:
    """A walk along x with the frame drifting along it at v: the calibrate-once error at t is
    v·|t − t_c| (t_c the centre of its 10 s fit), the oracle's v·5 s (its window's end is 5 s past the
    window's centre) — rotation cannot absorb a drift along a straight line."""
    v = 0.05
    times = np.array([0.0, 80.0])
    xy = np.array([[0.0, 0.0], [1.2 * 80.0, 0.0]])
    frame_x = RigidTransform.from_yaw(0.7, [0.0, 0.0, 0.0]).rotation[:, 0]  # the walk's direction there
    seq = _sequence(tmp_path, xy, times, lambda t: (v * np.clip(t - 2.0, 0, None))[:, None] * frame_x)
    s = advio.run_device(seq, "arkit", seed=1)
    t, once, oracle = np.array(s.t), np.array(s.once), np.array(s.oracle)
    tracking_from = 2.0
    centre = tracking_from + 1.0 + advio.ONCE_WALK_S / 2 - 0.05
    later = t > tracking_from + 12.0
    assert np.allclose(once[later], v * np.abs(t[later] - centre), atol=0.02)
    assert np.allclose(oracle[later], v * (advio.ORACLE_WINDOW_S / 2 + 0.05), atol=0.02)
    assert s.first_calibrated_s is None  # a straight walk is refused, whatever the frame does
    # and counted by reason, about one per attempt a second: a straight walk, or walkers it cannot tell apart
    assert s.refusals.get("straight_line", 0) + s.refusals.get("ambiguous_ego", 0) >= 60, s.refusals


def test_eval_calibration_advio_prints_the_keys_other_tools_read(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import json

    from arcas import eval_calibration

    walk = random_walk(np.random.default_rng(3), np.zeros(2), 40.0, kind="S")
    _sequence(tmp_path, walk.xy, walk.times, None)
    assert eval_calibration.main(["--advio", str(tmp_path), "--devices", "arkit", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    total_keys = {
        "placement_p50_m", "placement_p95_m", "oracle_p50_m", "oracle_p95_m", "once_placement_p95_m",
        "calibrated_share", "calibrated_share_feasible", "uncertainty_covers_share", "wrong_trusted_share",
        "max_tilt_deg",
    }  # fmt: skip
    assert total_keys <= set(report["total"])
    sequence = report["sequences"]["advio-99"]
    assert {"first_calibrated_s", "recalibrations", "final_state", "refusals"} <= set(sequence)
    assert report["total"]["refusals"] == sequence["refusals"]  # one sequence: its counts are the total
    assert sequence["final_state"] == {"arkit": "calibrated"}
    assert eval_calibration.main(["--advio", str(tmp_path / "none")]) == 2


def test_on_real_drift_the_wearer_is_never_taken_for_a_distractor() -> None:
    """advio-02 (ARKit): a distractor's stretch of the same walk once fitted a drifted window better
    than the wearer's own track, and the transform went 50 m off. Identity holds while drifting."""
    s = advio.run_device(ADVIO / "advio-02", "arkit", seed=1)
    assert s.ego_track_ids == {s.wearer_track_id}
    error = np.array(s.error)[np.array(s.state) == "calibrated"]
    assert len(error) > 400 and np.percentile(error, 95) < 5.0  # calibrated for 20 s or more, never far off
