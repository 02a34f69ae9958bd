"""KITTI 3D MOT scoring as AB3DMOT defines it (``../shared/testdata/kitti-tracking/README.md``), written
from the definition.

Per class, over every frame of the scored sequences:

- Label boxes of the class and of its neighbour (Van for Car, Person_sitting for Pedestrian) are matched
  to the output boxes of the class by Hungarian assignment on 1 − 3D IoU, pairs with IoU ≥ 0.25 only,
  frame by frame (the reference evaluator does not carry last frame's matches into the assignment;
  continuity is judged afterwards along each labelled trajectory, below).
- A label is "don't care" when it is a neighbour class, ``occluded`` > 2 or ``truncated`` > 0: matched,
  it is neither TP nor FP; missed, no FN. An output box that matches nothing is no FP when its image box
  is 25 px tall or less, or more than half of it (of its own area) lies in one ``DontCare`` region.
- Along each labelled trajectory (its matched output id per frame, −1 when missed): an ID switch where
  the id differs from the last one seen and neither this frame nor the one before is a miss; a
  fragmentation where a matched run starts again after a change (KITTI's devkit rules, frame by frame
  below in ``_switches``); a "don't care" frame breaks the run.
- MOTA = 1 − (FN + FP + IDS) / labels, MOTP the mean IoU of the TPs.
- A track's score is the mean of its boxes' scores; a threshold keeps the tracks whose mean is at least
  it. The thresholds are those of 40 recall levels r = 1/40 … 1 (the scores of the TPs, unthresholded,
  taken in decreasing order), where reachable; sMOTA_r = max(0, 1 − (IDS + FP + FN − (1 − r) GT) / (r GT))
  and sAMOTA, AMOTA are the means over the 40 levels (an unreached level counts 0). MOTA, MOTP, IDS, FRAG,
  FP, FN are reported at the threshold of the best MOTA.

One difference from the reference, on purpose: each track's mean is computed once, so a track whose mean
equals a threshold stays above it (the reference recomputes the means at each threshold in floating
point, and such a track can fall just below). MOTA is unaffected; sAMOTA may differ in the third decimal.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Literal

import numpy as np
from scipy.optimize import linear_sum_assignment

from evaluation.kitti.files import Objects
from evaluation.kitti.iou import iou_2d, iou_3d, overlap_of_first

MIN_IOU = 0.25
MIN_HEIGHT_PX = 25.0
MAX_OCCLUSION = 2
MAX_TRUNCATION = 0
MAX_DONTCARE_SHARE = 0.5
RECALL_LEVELS = 40
# a labelled neighbour is no error either way; the sitting person is "Person_sitting" in KITTI's object labels
# and "Person" in some tracking tools
NEIGHBOURS = {"car": ("van",), "pedestrian": ("person_sitting", "person")}
MIN_IOU_2D = 0.5  # KITTI's own 2D MOT protocol, image boxes: for checking against 2D evaluators
Mode = Literal["3d", "2d"]


@dataclass(frozen=True)
class ClassScore:
    MOTA: float
    MOTP: float
    sAMOTA: float
    AMOTA: float
    IDS: int
    FRAG: int
    FP: int
    FN: int
    TP: int
    GT: int
    best_threshold: float

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class _Frame:
    """One frame of one sequence, for one class: what every threshold's pass needs, computed once."""

    gt_ids: np.ndarray  # (G,) label track ids
    gt_ignored: np.ndarray  # (G,) don't care
    iou: np.ndarray  # (G, T)
    out_rows: np.ndarray  # (T,) row of each output box in the sequence's outputs
    out_ignorable: np.ndarray  # (T,) no FP if unmatched


@dataclass
class _Counts:
    tp: int = 0
    fp: int = 0
    fn: int = 0
    iou_sum: float = 0.0
    ids: int = 0
    frag: int = 0
    gt: int = 0


def _frames(labels: Objects, outputs: Objects, cls: str, mode: Mode) -> list[_Frame]:
    types = np.char.lower(labels.type.astype(str))
    neighbours = NEIGHBOURS.get(cls, ())
    is_class = (types == cls) | np.isin(types, neighbours)
    dontcare = types == "dontcare"
    out_types = np.char.lower(outputs.type.astype(str))
    out_of_class = (out_types == cls) | np.isin(out_types, neighbours)
    n_frames = int(max(labels.frame.max(initial=-1), outputs.frame.max(initial=-1))) + 1
    gt_by_frame = np.argsort(labels.frame, kind="stable")
    frames = []
    gt_frame, out_frame = labels.frame, outputs.frame
    gt_order = gt_by_frame[is_class[gt_by_frame]]
    dc_order = gt_by_frame[dontcare[gt_by_frame]]
    out_order = np.argsort(out_frame, kind="stable")
    out_order = out_order[out_of_class[out_order]]
    gt_starts = np.searchsorted(gt_frame[gt_order], np.arange(n_frames + 1))
    dc_starts = np.searchsorted(gt_frame[dc_order], np.arange(n_frames + 1))
    out_starts = np.searchsorted(out_frame[out_order], np.arange(n_frames + 1))
    for f in range(n_frames):
        g = gt_order[gt_starts[f] : gt_starts[f + 1]]
        dc = dc_order[dc_starts[f] : dc_starts[f + 1]]
        t = out_order[out_starts[f] : out_starts[f + 1]]
        gt_ignored = (
            (labels.occluded[g] > MAX_OCCLUSION)
            | (labels.truncated[g] > MAX_TRUNCATION)
            | np.isin(types[g], neighbours)
        )
        box2d = outputs.box2d[t]
        ignorable = (box2d[:, 3] - box2d[:, 1] <= MIN_HEIGHT_PX) | np.isin(out_types[t], neighbours)
        if len(dc) and len(t):
            ignorable |= (overlap_of_first(box2d, labels.box2d[dc]) > MAX_DONTCARE_SHARE).any(axis=1)
        if mode == "3d":
            iou = iou_3d(labels.take(g).boxes, outputs.take(t).boxes)
        else:
            iou = iou_2d(labels.box2d[g], box2d)
        frames.append(_Frame(labels.track_id[g], gt_ignored, iou, t, ignorable))
    return frames


def _switches(trajectory: list[int], ignored: list[bool]) -> tuple[int, int]:
    """ID switches and fragmentations along one labelled trajectory (matched output id per frame, −1 for
    a miss), by the KITTI devkit's rules."""
    if all(ignored) or all(i == -1 for i in trajectory):
        return 0, 0
    g = trajectory
    ids = frag = 0
    last = g[0]
    f = 0
    for f in range(1, len(g)):
        if ignored[f]:
            last = -1
            continue
        if last not in (g[f], -1) and g[f] != -1 and g[f - 1] != -1:
            ids += 1
        if f < len(g) - 1 and g[f - 1] != g[f] and last != -1 and g[f] != -1 and g[f + 1] != -1:
            frag += 1
        if g[f] != -1:
            last = g[f]
    if len(g) > 1 and g[f - 1] != g[f] and last != -1 and g[f] != -1 and not ignored[f]:
        frag += 1
    return ids, frag


_Sequence = tuple[list[_Frame], np.ndarray, np.ndarray]  # frames, output track ids, their tracks' scores


def _count(
    sequences: list[_Sequence], threshold: float, tp_scores: list[float] | None, min_iou: float
) -> _Counts:
    """One pass at ``threshold``; ``tp_scores`` collects the track score of every TP when given."""
    c = _Counts()
    for frames, out_ids, out_mean in sequences:
        kept_rows = out_mean >= threshold
        trajectories: dict[int, list[int]] = {}
        ignored: dict[int, list[bool]] = {}
        for fr in frames:
            cols = np.flatnonzero(kept_rows[fr.out_rows])
            iou = fr.iou[:, cols]
            matched_gt = np.full(len(fr.gt_ids), -1)
            out_matched = np.zeros(len(cols), bool)
            if iou.size:
                rows, pick = linear_sum_assignment(np.where(iou >= min_iou, 1 - iou, 1e9))
                good = iou[rows, pick] >= min_iou
                rows, pick = rows[good], pick[good]
                matched_gt[rows] = pick
                out_matched[pick] = True
                real = ~fr.gt_ignored[rows]
                c.tp += int(real.sum())
                c.iou_sum += float(iou[rows[real], pick[real]].sum())
                if tp_scores is not None:
                    tp_scores.extend(out_mean[fr.out_rows[cols[pick[real]]]].tolist())
            c.fn += int(((matched_gt < 0) & ~fr.gt_ignored).sum())
            c.fp += int((~out_matched & ~fr.out_ignorable[cols]).sum())
            c.gt += int((~fr.gt_ignored).sum())
            for k, gt_id in enumerate(fr.gt_ids.tolist()):
                m = matched_gt[k]
                trajectories.setdefault(gt_id, []).append(
                    int(out_ids[fr.out_rows[cols[m]]]) if m >= 0 else -1
                )
                ignored.setdefault(gt_id, []).append(bool(fr.gt_ignored[k]))
        for gt_id, trajectory in trajectories.items():
            ids, frag = _switches(trajectory, ignored[gt_id])
            c.ids += ids
            c.frag += frag
    return c


def _recall_thresholds(scores: list[float], n_gt: int) -> list[tuple[float, float]]:
    """(threshold, recall) for the recall levels 1/40 … reachable: the TP score nearest each level."""
    ordered = sorted(scores, reverse=True)
    step = 1.0 / RECALL_LEVELS
    out: list[tuple[float, float]] = []
    current = 0.0
    for i, score in enumerate(ordered):
        left = (i + 1) / n_gt
        right = (i + 2) / n_gt if i < len(ordered) - 1 else left
        if right - current < current - left and i < len(ordered) - 1:
            continue
        out.append((score, current))
        current += step
    return out[1:]


def _sequences(
    labels: dict[str, Objects], outputs: dict[str, Objects], cls: str, mode: Mode
) -> list[_Sequence]:
    out_sequences = []
    for name, seq_labels in labels.items():
        out = outputs.get(name, Objects.empty())
        ids, inverse = np.unique(out.track_id, return_inverse=True)
        means = np.bincount(inverse, weights=out.score, minlength=len(ids)) / np.maximum(
            np.bincount(inverse, minlength=len(ids)), 1
        )
        out_sequences.append((_frames(seq_labels, out, cls, mode), out.track_id, means[inverse]))
    return out_sequences


def _mota(c: _Counts) -> float:
    return 1.0 - (c.fn + c.fp + c.ids) / c.gt


def counts_at(
    labels: dict[str, Objects],
    outputs: dict[str, Objects],
    cls: str,
    threshold: float = -np.inf,
    mode: Mode = "3d",
) -> dict[str, float]:
    """One pass at one score threshold, no sweep: TP, FP, FN, IDS, FRAG, GT and MOTA. ``mode="2d"``
    matches image boxes at IoU ≥ 0.5 instead (KITTI's 2D MOT), to check against 2D evaluators."""
    c = _count(
        _sequences(labels, outputs, cls.lower(), mode),
        threshold,
        None,
        MIN_IOU if mode == "3d" else MIN_IOU_2D,
    )
    if c.gt == 0:
        raise ValueError(f"no {cls} labels to score")
    return {"TP": c.tp, "FP": c.fp, "FN": c.fn, "IDS": c.ids, "FRAG": c.frag, "GT": c.gt, "MOTA": _mota(c)}


def score_class(labels: dict[str, Objects], outputs: dict[str, Objects], cls: str) -> ClassScore:
    """The scores of one class (``car``, ``pedestrian``, ``cyclist``, any case) over the sequences of
    ``labels`` (a sequence missing from ``outputs`` has no output)."""
    sequences = _sequences(labels, outputs, cls.lower(), "3d")
    scores: list[float] = []
    base = _count(sequences, -np.inf, scores, MIN_IOU)
    n_gt = base.gt
    if n_gt == 0:
        raise ValueError(f"no {cls.lower()} labels to score")
    levels = _recall_thresholds(scores, n_gt)
    runs = [(threshold, recall, _count(sequences, threshold, None, MIN_IOU)) for threshold, recall in levels]
    if not runs:  # nothing was found: every level is unreached
        runs = [(-np.inf, 0.0, base)]

    smota = [
        min(1.0, max(0.0, 1.0 - (c.fn + c.fp + c.ids - (1 - r) * n_gt) / (r * n_gt))) if r > 0 else 0.0
        for _, r, c in runs
    ]
    threshold, _, best = max(runs, key=lambda run: _mota(run[2]))
    return ClassScore(
        MOTA=_mota(best),
        MOTP=best.iou_sum / best.tp if best.tp else 0.0,
        sAMOTA=sum(smota) / RECALL_LEVELS,
        AMOTA=sum(_mota(c) for _, r, c in runs if r > 0) / RECALL_LEVELS,
        IDS=best.ids,
        FRAG=best.frag,
        FP=best.fp,
        FN=best.fn,
        TP=best.tp,
        GT=n_gt,
        best_threshold=float(threshold),
    )
