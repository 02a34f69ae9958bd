"""Tracker update time: 50 confirmed tracks and 50 detections per update, p50 / p90 on one core.

``p50_ms`` is the whole ``Tracker.update`` (the detection list applied and the 50-track message built);
it is timed again in its two parts, ``apply_p50_ms`` (filter, association, lifecycle) and
``track_list_p50_ms`` (the message), each on the same lists in the same run. What the service does per
detection list, ``published_p50_ms``: the update with its payload built from the track arrays
(``track_list_fields``) and encoded, against ``update_and_encode_p50_ms``, the update's message objects
encoded. ``cold_caches_p50_ms``: the update with the caches swept before each (as the service finds
them after the other stages ran between two of its revolutions). Baselines for the filter step (predict
+ update of all 50 tracks), in the same run on the same states: compiled and batched as the tracker
does it, ``filter_p50_ms``; the same equations as batched numpy matrix products,
``filter_numpy_p50_ms`` (checked to give the same states); and the compiled step called one track at a
time, ``filter_per_track_p50_ms``."""

from __future__ import annotations

import argparse
import copy
import json
import time
from collections.abc import Sequence

import numpy as np

from services.tracker import kalman
from services.tracker.core import Tracker
from shared.schemas import Box, Detection, DetectionList, TrackList, encode, encode_fields


def _detections(t: float, positions: np.ndarray, rng: np.random.Generator) -> DetectionList:
    noisy = positions + rng.normal(0, 0.05, positions.shape)
    return DetectionList(
        stamp_s=t,
        frame_id="site",
        sensor_id="bench",
        scan_index=0,
        detections=[
            Detection(
                box=Box(center_m=(float(x), float(y), 0.9), size_m=(0.5, 0.5, 1.7), yaw_rad=0.0),
                num_points=40,
                object_class="pedestrian",
                class_confidence=0.9,
                sensor_id="bench",
            )
            for x, y in noisy
        ],
    )


def run(targets: int = 50, updates: int = 400) -> dict[str, object]:
    rng = np.random.default_rng(0)
    start = rng.uniform(-40, 40, (targets, 2))
    velocity = rng.uniform(-1.5, 1.5, (targets, 2))
    tracker = Tracker()
    lists = [_detections(k * 0.1, start + velocity * k * 0.1, rng) for k in range(updates + 10)]
    for dl in lists[:10]:  # confirm every track first
        tracker.update(dl)
    # copies of one state, each timed on the same lists: whole updates, each update in its two parts, the
    # service's path, the objects encoded, and (below) the updates with cold caches
    twin = copy.deepcopy(tracker)
    published, encoded, cold = (copy.deepcopy(tracker) for _ in range(3))
    times, apply_times, message_times = [], [], []
    for dl in lists[10:]:
        started = time.perf_counter()
        tracker.update(dl)
        times.append((time.perf_counter() - started) * 1e3)
    for dl in lists[10:]:
        started = time.perf_counter()
        stamp = twin.apply(dl)
        apply_times.append((time.perf_counter() - started) * 1e3)
        started = time.perf_counter()
        twin.track_list(stamp, [dl.sensor_id])
        message_times.append((time.perf_counter() - started) * 1e3)
    published_times, encoded_times = [], []
    for dl in lists[10:]:  # alternating, so that both see the same machine
        started = time.perf_counter()
        encode_fields(TrackList, published.track_list_fields(published.apply(dl), [dl.sensor_id]))
        published_times.append((time.perf_counter() - started) * 1e3)
        started = time.perf_counter()
        encode(encoded.update(dl))
        encoded_times.append((time.perf_counter() - started) * 1e3)
    # the same updates with the caches swept first (8 MB read between updates): in the service, the
    # other stages run on these cores between two of its revolutions
    sweep = np.ones(1 << 20)
    cold_times = []
    for dl in lists[10:]:
        sweep.sum()
        started = time.perf_counter()
        cold.update(dl)
        cold_times.append((time.perf_counter() - started) * 1e3)
    batched, numpy_batched, per_track = _filter_step_times(twin)
    return {
        "tracks": len(tracker.tracks),
        "detections": targets,
        "updates": updates,
        "p50_ms": round(float(np.percentile(times, 50)), 3),
        "p90_ms": round(float(np.percentile(times, 90)), 3),
        "cold_caches_p50_ms": round(float(np.percentile(cold_times, 50)), 3),
        "apply_p50_ms": round(float(np.percentile(apply_times, 50)), 3),
        "apply_p90_ms": round(float(np.percentile(apply_times, 90)), 3),
        "track_list_p50_ms": round(float(np.percentile(message_times, 50)), 3),
        "published_p50_ms": round(float(np.percentile(published_times, 50)), 3),
        "published_p90_ms": round(float(np.percentile(published_times, 90)), 3),
        "update_and_encode_p50_ms": round(float(np.percentile(encoded_times, 50)), 3),
        "filter_p50_ms": round(float(np.percentile(batched, 50)), 3),
        "filter_numpy_p50_ms": round(float(np.percentile(numpy_batched, 50)), 3),
        "filter_per_track_p50_ms": round(float(np.percentile(per_track, 50)), 3),
    }


def _numpy_filter_step(
    x: np.ndarray,
    p: np.ndarray,
    dt: np.ndarray,
    lam: np.ndarray,
    mu: np.ndarray,
    z: np.ndarray,
    sigma: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """The baseline: predict + update as batched numpy matrix products (A P Aᵀ + Q, K = P Hᵀ S⁻¹,
    Joseph form)."""
    a = kalman.transition(dt)
    scale = np.maximum(dt, 0.0) / kalman.NOMINAL_STEP_S
    q = np.zeros_like(p)
    idx = np.arange(3)
    q[:, idx, idx] = (lam**2 * scale)[:, None]
    q[:, idx + 3, idx + 3] = (mu**2 * scale)[:, None]
    x = np.einsum("nij,nj->ni", a, x)
    p = a @ p @ a.transpose(0, 2, 1) + q
    r = (sigma**2)[:, None, None] * np.eye(3)
    k = p[:, :, :3] @ np.linalg.inv(p[:, :3, :3] + r)
    x = x + np.einsum("nij,nj->ni", k, z - x[:, :3])
    i_kh = np.eye(6) - k @ kalman.H
    return x, i_kh @ p @ i_kh.transpose(0, 2, 1) + k @ r @ k.transpose(0, 2, 1)


def _filter_step_times(tracker: Tracker, rounds: int = 200) -> tuple[list[float], list[float], list[float]]:
    """The Kalman predict + update of every track: compiled and batched as the tracker does it, the same
    as batched numpy, and the compiled step one track at a time, alternating on the same states."""
    x, p = tracker.x, tracker.p
    n = len(x)
    dt, lam, mu, sigma = np.full(n, 0.1), np.full(n, 0.02), np.full(n, 0.1), np.full(n, 0.12)
    z = x[:, :3] + 0.05
    compiled = kalman.update(*kalman.predict(x, p, dt, lam, mu), z, sigma)
    for mine, baseline in zip(compiled, _numpy_filter_step(x, p, dt, lam, mu, z, sigma), strict=True):
        np.testing.assert_allclose(mine, baseline, rtol=1e-9, atol=1e-12)  # the baseline does the same work
    batched, numpy_batched, per_track = [], [], []
    for _ in range(rounds):
        started = time.perf_counter()
        xp, pp = kalman.predict(x, p, dt, lam, mu)
        kalman.update(xp, pp, z, sigma)
        batched.append((time.perf_counter() - started) * 1e3)
        started = time.perf_counter()
        _numpy_filter_step(x, p, dt, lam, mu, z, sigma)
        numpy_batched.append((time.perf_counter() - started) * 1e3)
        started = time.perf_counter()
        for i in range(n):
            one = slice(i, i + 1)
            xp, pp = kalman.predict(x[one], p[one], dt[one], lam[one], mu[one])
            kalman.update(xp, pp, z[one], sigma[one])
        per_track.append((time.perf_counter() - started) * 1e3)
    return batched, numpy_batched, per_track


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="arcas bench tracker", description=__doc__)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    result = run()
    print(json.dumps(result) if args.json else f"p50 {result['p50_ms']} ms, p90 {result['p90_ms']} ms")
    return 0
