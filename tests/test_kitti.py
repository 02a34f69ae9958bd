"""KITTI: frames, files, the 3D IoU, the scoring protocol, and ``arcas track`` / ``arcas eval-kitti`` on the
real training sequences in ``../shared/testdata/kitti-tracking`` (read there, never copied)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import shapely

from arcas import eval_kitti, track
from evaluation.kitti.files import Objects, read_labels, read_pointrcnn, read_results, write_results
from evaluation.kitti.frames import (
    Calibration,
    CameraBoxes,
    camera_to_velo,
    corners_rect,
    image_boxes,
    velo_to_camera,
)
from evaluation.kitti.iou import intersection_area, iou_3d
from evaluation.kitti.score import score_class
from shared.errors import DataFileError

KITTI = Path(__file__).resolve().parents[2] / "shared" / "testdata" / "kitti-tracking"
needs_kitti = pytest.mark.skipif(not KITTI.is_dir(), reason="../shared/testdata/kitti-tracking is not here")
CONFIG = Path(__file__).resolve().parents[1] / "config" / "tracker-kitti.yaml"


def _calib() -> Calibration:
    return Calibration.read(KITTI / "calib" / "0000.txt")


def _random_boxes(rng: np.random.Generator, n: int) -> CameraBoxes:
    return CameraBoxes(
        rng.uniform([-10, 0.5, 5], [10, 2.0, 40], (n, 3)),
        rng.uniform([1.0, 0.5, 0.5], [2.0, 2.0, 5.0], (n, 3)),
        rng.uniform(-np.pi, np.pi, n),
    )


# --- frames -------------------------------------------------------------------------------------------


@needs_kitti
def test_camera_lidar_round_trip_is_exact() -> None:
    calib, rng = _calib(), np.random.default_rng(1)
    boxes = _random_boxes(rng, 200)
    back = velo_to_camera(camera_to_velo(boxes, calib), calib)
    assert np.abs(back.bottom - boxes.bottom).max() <= 1e-9
    assert np.abs(back.hwl - boxes.hwl).max() <= 1e-12
    assert np.abs(np.angle(np.exp(1j * (back.ry - boxes.ry)))).max() <= 1e-12
    points = rng.uniform(-50, 50, (100, 3))
    assert np.abs(calib.to_rect(calib.to_velo(points)) - points).max() <= 1e-9


@needs_kitti
@pytest.mark.parametrize("ry", [0.0, np.pi / 2, np.pi - 1e-3, -np.pi / 2, 0.7])
def test_yaw_convention_follows_the_length_axis(ry: float) -> None:
    """The LiDAR yaw points along the box's length axis as the camera frame has it (front face corners
    0, 1 in KITTI's corner order: x = +l/2), up to the calibration's fraction of a degree of tilt; the
    centre is the bottom raised by h/2."""
    calib = _calib()
    boxes = CameraBoxes(np.array([[2.0, 1.6, 15.0]]), np.array([[1.5, 1.7, 4.2]]), np.array([ry]))
    velo = camera_to_velo(boxes, calib)
    corners = calib.to_velo(corners_rect(boxes)[0])
    front = (corners[0] + corners[1] + corners[4] + corners[5]) / 4
    axis = front - velo.center[0]
    assert np.linalg.norm(axis) == pytest.approx(4.2 / 2, abs=1e-6)  # the stored rotation is rounded
    yaw_of_axis = np.arctan2(axis[1], axis[0])
    assert abs(np.angle(np.exp(1j * (yaw_of_axis - velo.yaw[0])))) < np.radians(1.0)
    assert velo.center[0] == pytest.approx(corners.mean(axis=0), abs=1e-6)
    assert velo.lwh[0] == pytest.approx([4.2, 1.7, 1.5])


@needs_kitti
def test_projected_boxes_are_the_labels_image_boxes() -> None:
    """A label's 2D box is its 3D box projected with P2 and clipped: ours agree within a few pixels."""
    labels = read_labels(KITTI / "label_02" / "0000.txt")
    rows = np.flatnonzero((labels.type == "Car") & (labels.truncated == 0))
    boxes = image_boxes(labels.take(rows).boxes, _calib())
    assert np.median(np.abs(boxes - labels.box2d[rows])) < 1.0
    assert np.percentile(np.abs(boxes - labels.box2d[rows]), 99) < 4.0


def test_calibration_errors_name_the_file_and_line(tmp_path: Path) -> None:
    path = tmp_path / "0000.txt"
    path.write_text("P2: 1 2 3\nR0_rect: 1 0 0 0 1 0 0 0 1\n")
    with pytest.raises(DataFileError, match=r"0000.txt:1: P2 has 3 numbers, not 12"):
        Calibration.read(path)
    path.write_text("R0_rect: 1 0 0 0 1 0 0 0 x\n")
    with pytest.raises(DataFileError, match=r"0000.txt:1: R0_rect"):
        Calibration.read(path)
    path.write_text("R0_rect: 1 0 0 0 1 0 0 0 1\n")
    with pytest.raises(DataFileError, match=r"no P2, Tr_velo_to_cam"):
        Calibration.read(path)


# --- files --------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("line", "message"),
    [
        ("0,2,1,2,3,4,5,1,1,1,0,0,10,0", r"d.txt:2: 14 fields, a line has 15"),
        ("0,2,1,2,3,4,five,1,1,1,0,0,10,0,0", r"d.txt:2: field 'score' is 'five', not a number"),
        ("0,7,1,2,3,4,5,1,1,1,0,0,10,0,0", r"d.txt:2: field 'type' is '7'"),
        ("0,2,1,2,3,4,5,1,0,1,0,0,10,0,0", r"d.txt:2: the box's h, w and l must be positive"),
        ("0,2,1,2,3,4,nan,1,1,1,0,0,10,0,0", r"d.txt:2: field 'score' is 'nan', not a finite number"),
        ("-1,2,1,2,3,4,5,1,1,1,0,0,10,0,0", r"d.txt:2: field 'frame'"),
    ],
)
def test_a_bad_detection_line_is_named(tmp_path: Path, line: str, message: str) -> None:
    path = tmp_path / "d.txt"
    path.write_text(f"0,2,1,2,3,4,5,1,1,1,0,0,10,0,0\n{line}\n")
    with pytest.raises(DataFileError, match=message):
        read_pointrcnn(path)


@needs_kitti
def test_results_written_read_back_the_same(tmp_path: Path) -> None:
    labels = read_labels(KITTI / "label_02" / "0002.txt")
    cars = labels.take(np.flatnonzero(labels.type == "Car"))
    cars = dataclasses.replace(cars, score=np.linspace(-1, 5, len(cars)))
    write_results(tmp_path / "r.txt", cars)
    back = read_results(tmp_path / "r.txt")
    order = np.lexsort((cars.track_id, cars.frame))
    assert np.array_equal(back.frame, cars.frame[order]) and np.array_equal(
        back.track_id, cars.track_id[order]
    )
    assert np.abs(back.bottom - cars.bottom[order]).max() < 1e-6
    assert np.abs(back.score - cars.score[order]).max() < 1e-6


# --- 3D IoU -------------------------------------------------------------------------------------------


def test_rectangle_intersection_agrees_with_shapely() -> None:
    rng = np.random.default_rng(7)
    boxes = _random_boxes(rng, 400)
    bev = corners_rect(boxes)[:, :4][:, :, [0, 2]]
    for i in range(0, 400, 2):
        a, b = np.ascontiguousarray(bev[i]), np.ascontiguousarray(bev[i + 1] * 0.3 + bev[i] * 0.7)
        expected = shapely.Polygon(a).intersection(shapely.Polygon(b)).area
        assert intersection_area(a, b) == pytest.approx(expected, abs=1e-9)
        assert intersection_area(b[::-1].copy(), a) == pytest.approx(expected, abs=1e-9)  # either winding


def test_iou_3d_closed_forms() -> None:
    box = CameraBoxes(np.array([[0.0, 1.0, 10.0]]), np.array([[2.0, 2.0, 4.0]]), np.array([0.3]))
    assert iou_3d(box, box)[0, 0] == pytest.approx(1.0)
    # half the height overlapping: intersection 8, union 24
    up = dataclasses.replace(box, bottom=box.bottom - np.array([0.0, 1.0, 0.0]))
    assert iou_3d(box, up)[0, 0] == pytest.approx(8 / 24)
    # turned a quarter turn about its own centre: a 2 × 2 square of the 4 × 2 footprint, times the height
    turned = dataclasses.replace(box, ry=box.ry + np.pi / 2)
    assert iou_3d(box, turned)[0, 0] == pytest.approx(8 / (16 + 16 - 8))
    far = dataclasses.replace(box, bottom=box.bottom + np.array([10.0, 0.0, 0.0]))
    assert iou_3d(box, far)[0, 0] == 0.0


# --- scoring ------------------------------------------------------------------------------------------


def _as_results(labels: Objects) -> Objects:
    kept = labels.take(np.flatnonzero(np.isin(labels.type, ["Car", "Pedestrian", "Cyclist"])))
    return dataclasses.replace(kept, score=np.ones(len(kept)))


@needs_kitti
def test_labels_fed_back_score_one() -> None:
    labels = {seq: read_labels(KITTI / "label_02" / f"{seq}.txt") for seq in ("0000", "0017")}
    results = {seq: _as_results(lab) for seq, lab in labels.items()}
    for cls in ("Car", "Pedestrian", "Cyclist"):
        if not any(np.any(lab.type == cls) for lab in labels.values()):
            continue
        score = score_class(labels, results, cls)
        assert (score.MOTA, score.sAMOTA, score.AMOTA) == (1.0, 1.0, 1.0), cls
        assert (score.IDS, score.FP, score.FN) == (0, 0, 0)
        assert pytest.approx(1.0) == score.MOTP


def _scored_car_row(results: Objects, labels: Objects) -> int:
    """A car box scored in the middle of a long trajectory (not truncated, not occluded)."""
    ok = (results.type == "Car") & (results.truncated == 0) & (results.occluded <= 2)
    for track_id in np.unique(results.track_id[ok]):
        rows = np.flatnonzero(ok & (results.track_id == track_id))
        if len(rows) >= 20 and np.all(np.diff(np.sort(results.frame[rows])) == 1):
            return int(rows[np.argsort(results.frame[rows])[10]])
    raise AssertionError("no long car trajectory")


@needs_kitti
def test_one_error_of_each_kind_moves_its_count_by_one() -> None:
    labels = {"0000": read_labels(KITTI / "label_02" / "0000.txt")}
    perfect = _as_results(labels["0000"])
    base = score_class(labels, {"0000": perfect}, "Car")
    row = _scored_car_row(perfect, labels["0000"])

    # an ID switch: the trajectory's id changes from this frame on
    later = (perfect.track_id == perfect.track_id[row]) & (perfect.frame >= perfect.frame[row])
    switched = dataclasses.replace(perfect, track_id=np.where(later, 9999, perfect.track_id))
    s = score_class(labels, {"0000": switched}, "Car")
    assert (s.IDS, s.FP, s.FN) == (base.IDS + 1, base.FP, base.FN)

    # a missed box
    missed = perfect.take(np.flatnonzero(np.arange(len(perfect)) != row))
    s = score_class(labels, {"0000": missed}, "Car")
    assert (s.IDS, s.FP, s.FN) == (base.IDS, base.FP, base.FN + 1)

    # a false box: a copy of the scored car's box 3 m up (no 3D overlap; its image box, tall and where the
    # car is, lies in no DontCare region)
    false = perfect.take(np.array([row]))
    false = dataclasses.replace(
        false, track_id=np.array([8888]), bottom=false.bottom + np.array([0.0, -3.0, 0.0])
    )
    added = Objects.concatenate([perfect, false])
    s = score_class(labels, {"0000": added}, "Car")
    assert (s.IDS, s.FP, s.FN) == (base.IDS, base.FP + 1, base.FN)

    # ... unless it is 25 px tall or less, which is no error
    small = dataclasses.replace(
        false, box2d=false.box2d * np.array([1, 1, 1, 0]) + np.array([0, 0, 0, false.box2d[0, 1] + 20])
    )
    added = Objects.concatenate([perfect, small])
    assert score_class(labels, {"0000": added}, "Car").FP == base.FP


@needs_kitti
def test_a_score_threshold_removes_whole_tracks() -> None:
    """Low-scored false tracks are what the threshold sweep is for: the best MOTA drops them."""
    labels = {"0000": read_labels(KITTI / "label_02" / "0000.txt")}
    perfect = _as_results(labels["0000"])
    row = _scored_car_row(perfect, labels["0000"])
    false = perfect.take(np.array([row] * 5))
    false = dataclasses.replace(
        false,
        frame=false.frame + np.arange(5),
        track_id=np.full(5, 7777),
        bottom=false.bottom + np.array([0.0, -3.0, 0.0]),
        score=np.full(5, -2.0),
    )
    added = Objects.concatenate([perfect, false])
    s = score_class(labels, {"0000": added}, "Car")
    assert s.MOTA == 1.0 and s.FP == 0 and s.best_threshold == 1.0


# --- the tools on the real training sequences ---------------------------------------------------------


@needs_kitti
def test_track_and_eval_kitti_on_two_training_sequences(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    code = track.main(
        [
            "--format", "kitti", "--detections", str(KITTI / "detections" / "pointrcnn"),
            "--calib", str(KITTI / "calib"), "--out", str(out), "--seqs", "0000,0017",
            "--config", str(CONFIG), "--json",
        ]
    )  # fmt: skip
    assert code == 0
    speed = json.loads(capsys.readouterr().out)
    assert set(speed) == {"frames", "seconds", "frames_per_s"} and speed["frames"] == 154 + 145
    lines = (out / "0000.txt").read_text().splitlines()
    assert lines and all(len(line.split()) == 18 for line in lines)
    results = read_results(out / "0000.txt")
    assert set(results.type) <= {"Car", "Pedestrian", "Cyclist"}
    assert np.all((results.box2d[:, [0, 2]] >= 0) & (results.box2d[:, [0, 2]] <= 1242))
    # every (frame, id) once
    assert len(set(zip(results.frame.tolist(), results.track_id.tolist(), strict=True))) == len(results)

    code = eval_kitti.main(
        ["--results", str(out), "--labels", str(KITTI / "label_02"), "--seqs", "0000,0017", "--json"]
    )
    assert code == 0
    scores = json.loads(capsys.readouterr().out)
    keys = {"MOTA", "MOTP", "sAMOTA", "AMOTA", "IDS", "FRAG", "FP", "FN", "best_threshold"}
    assert set(scores) == {"Car", "Pedestrian", "Cyclist"} and all(keys <= set(v) for v in scores.values())
    # a floor well under today's (Car 0.85 on these two), to catch a broken conversion or tracker
    assert scores["Car"]["MOTA"] > 0.75 and scores["Car"]["IDS"] <= 5


def test_track_refuses_bad_input_with_a_reason(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "Car").mkdir()
    (tmp_path / "Car" / "0000.txt").write_text("0,2,1,2,3,4,oops,1,1,1,0,0,10,0,0\n")
    (tmp_path / "calib").mkdir()
    code = track.main(
        [
            "--format",
            "kitti",
            "--detections",
            str(tmp_path),
            "--calib",
            str(tmp_path / "calib"),
            "--out",
            str(tmp_path / "o"),
        ]
    )
    assert code == 2
    assert "Car/0000.txt:1: field 'score' is 'oops', not a number" in capsys.readouterr().err
    code = track.main(["--format", "kitti", "--detections", str(tmp_path), "--out", str(tmp_path / "o")])
    assert code == 2 and "--calib" in capsys.readouterr().err


# --- CSV ----------------------------------------------------------------------------------------------


def test_csv_tracks_a_walker_and_a_car(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rows = ["t_s,class,score,x,y,z,length,width,height,yaw"]
    for k in range(30):
        t = 0.1 * k
        rows.append(f"{t:.1f},pedestrian,0.9,{1.4 * t:.3f},5,0.9,0.5,0.5,1.7,0")
        rows.append(f"{t:.1f},car,0.8,{20 - 10 * t:.3f},-3,0.8,4.5,1.8,1.5,3.14159")
    (tmp_path / "d.csv").write_text("\n".join(rows) + "\n")
    assert (
        track.main(
            ["--format", "csv", "--detections", str(tmp_path / "d.csv"), "--out", str(tmp_path / "t.csv")]
        )
        == 0
    )
    assert json.loads(json.dumps(capsys.readouterr().out.split()))  # one summary line
    import csv

    with (tmp_path / "t.csv").open() as handle:
        tracks = list(csv.DictReader(handle))
    last = [r for r in tracks if r["t_s"] == "2.900000" and r["state"] == "confirmed"]
    assert sorted(r["class"] for r in last) == ["car", "pedestrian"]
    car = next(r for r in last if r["class"] == "car")
    assert float(car["vx"]) == pytest.approx(-10, abs=0.3) and float(car["score"]) == pytest.approx(0.8)
    assert len({r["track_id"] for r in tracks}) == 2


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("", r"d.csv:1: empty"),
        ("t_s,class,x\n", r"d.csv:1: the header lacks score, y, z"),
        (
            "t_s,class,score,x,y,z,length,width,height,yaw\n0,bus,1,0,0,0,1,1,1,0\n",
            r"d.csv:2: field 'class' is 'bus'",
        ),
        (
            "t_s,class,score,x,y,z,length,width,height,yaw\n0,car,1,0,zero,0,1,1,1,0\n",
            r"d.csv:2: field 'y' is 'zero'",
        ),
        (
            "t_s,class,score,x,y,z,length,width,height,yaw\n0,car,1,0,0\n",
            r"d.csv:2: 5 fields, the header has 10",
        ),
        ("t_s,class,score,x,y,z,length,width,height,yaw\n0,car,1,0,0,0,0,1,1,0\n", r"d.csv:2: length, width"),
    ],
)
def test_a_bad_csv_is_named(
    tmp_path: Path, text: str, message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "d.csv").write_text(text)
    assert (
        track.main(
            ["--format", "csv", "--detections", str(tmp_path / "d.csv"), "--out", str(tmp_path / "t.csv")]
        )
        == 2
    )
    assert __import__("re").search(message, capsys.readouterr().err)


@needs_kitti
@pytest.mark.parametrize("baseline", [False, True])
def test_fed_the_labels_each_tracker_keeps_every_car(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], baseline: bool
) -> None:
    """Perfect detections (the labels, score 1) through ours and through the reference tracker: no ID
    switch, no false box, nearly every car found (what misses is each track's first boxes)."""
    argv = [
        "--format",
        "kitti-labels",
        "--detections",
        str(KITTI / "label_02"),
        "--calib",
        str(KITTI / "calib"),
    ]
    argv += ["--out", str(tmp_path), "--seqs", "0000", "--config", str(CONFIG)] + (
        ["--baseline"] if baseline else []
    )
    assert track.main(argv) == 0
    capsys.readouterr()
    labels = {"0000": read_labels(KITTI / "label_02" / "0000.txt")}
    score = score_class(labels, {"0000": read_results(tmp_path / "0000.txt")}, "Car")
    assert (score.IDS, score.FP) == (0, 0)
    assert score.MOTA >= 0.9


@needs_kitti
def test_the_bookkeeping_agrees_with_trackeval_on_2d_boxes(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """TrackEval (an independent implementation of KITTI's tracking evaluation) scores 2D boxes at IoU 0.5
    with the same rules (neighbour classes, occluded and truncated labels, DontCare regions, 25 px): our
    scoring in its 2D mode, on the same results, finds the same TP, FP and FN (within a few boxes: ties
    in the assignment), and a MOTA within 0.01 (TrackEval counts ID switches as MOTChallenge does, not as
    the KITTI devkit)."""
    trackeval = pytest.importorskip("trackeval")
    from evaluation.kitti.score import counts_at

    seqs = ["0000", "0003", "0011"]
    out = tmp_path / "trackers" / "ours" / "data"
    argv = ["--format", "kitti", "--detections", str(KITTI / "detections" / "pointrcnn"), "--calib"]
    argv += [str(KITTI / "calib"), "--out", str(out), "--seqs", ",".join(seqs), "--config", str(CONFIG)]
    assert track.main(argv) == 0
    capsys.readouterr()
    gt = tmp_path / "gt"
    (gt / "label_02").mkdir(parents=True)
    labels = {s: read_labels(KITTI / "label_02" / f"{s}.txt") for s in seqs}
    for s in seqs:  # TrackEval's layout, by links to the shared files
        (gt / "label_02" / f"{s}.txt").symlink_to(KITTI / "label_02" / f"{s}.txt")
    (gt / "evaluate_tracking.seqmap.training").write_text(
        "".join(f"{s} empty 000000 {int(labels[s].frame.max()) + 1:06d}\n" for s in seqs)
    )
    quiet = {
        k: False
        for k in ("PRINT_RESULTS", "PRINT_CONFIG", "OUTPUT_SUMMARY", "OUTPUT_DETAILED", "PLOT_CURVES")
    }
    evaluator = trackeval.Evaluator({**quiet, "TIME_PROGRESS": False, "USE_PARALLEL": False})
    dataset = trackeval.datasets.Kitti2DBox(
        {
            "GT_FOLDER": str(gt),
            "TRACKERS_FOLDER": str(tmp_path / "trackers"),
            "OUTPUT_FOLDER": str(tmp_path / "o"),
        }
        | {"PRINT_CONFIG": False, "SPLIT_TO_EVAL": "training"}
    )
    theirs, _ = evaluator.evaluate([dataset], [trackeval.metrics.CLEAR({"PRINT_CONFIG": False})])
    capsys.readouterr()
    results = {s: read_results(out / f"{s}.txt") for s in seqs}
    for cls in ("car", "pedestrian"):
        clear = theirs["Kitti2DBox"]["ours"]["COMBINED_SEQ"][cls]["CLEAR"]
        ours = counts_at(labels, results, cls, mode="2d")
        for key, their_key in (("TP", "CLR_TP"), ("FP", "CLR_FP"), ("FN", "CLR_FN")):
            assert abs(ours[key] - clear[their_key]) <= max(2, 0.002 * ours["GT"]), (cls, key)
        assert ours["MOTA"] == pytest.approx(float(clear["MOTA"]), abs=0.01), cls


@needs_kitti
def test_what_is_written_can_be_chosen(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["--format", "kitti", "--detections", str(KITTI / "detections" / "pointrcnn"), "--calib"]
    argv += [str(KITTI / "calib"), "--seqs", "0017"]
    rows = {}
    for name, extra in (
        ("default", []),
        ("young", ["--write", "confirmed,tentative"]),
        ("all", ["--write-unmatched"]),
    ):
        assert track.main([*argv, "--out", str(tmp_path / name), *extra]) == 0
        rows[name] = len(read_results(tmp_path / name / "0017.txt"))
    assert rows["default"] < rows["young"] and rows["default"] < rows["all"]
    with pytest.raises(SystemExit):
        track.main([*argv, "--out", str(tmp_path / "x"), "--write", "everything"])
    capsys.readouterr()
