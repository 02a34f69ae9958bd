"""Condition B of the TTC experiment through the real processes (``arcas eval-ttc --realtime N``).

The wiring of ``arcas up``: a router and the services as processes, the simulator sending VLP-16
packets over UDP at real time, and the scene's wearer as a reference headset on the gateway — in its
own SLAM frame, calibrated by the calibration service from its walk. The first trial played is a
warm-up (the background is learned and the wearer calibrates); then each trial seed is played once.
The pedestrian's awareness is the first hazard item that makes the wearer aware (``awareness``: an
alert, or any shown item) the headset receives for a target within 2 m of the counterpart, timed on
the trial's clock; the simulated-time path (``lidar_first_cue``) is run on the same seed, and both
awareness times and the pedestrian's TTC at them are reported side by side. Agents do not react in
the live simulation, and the simulated path times awareness on the same unreacted motion, so the
two are comparable.
"""

from __future__ import annotations

import json
import secrets
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from arcas.loopback import free_port
from arcas.supervisor import Supervisor
from evaluation.ttc import ExperimentSettings, alerts, lidar_first_cue, path_crossing, ttc_pair
from services.paths.core import PathLearner, save_traces
from simulator.motion import trial
from simulator.scene import Scene

COUNTERPART_GATE_M = 2.0  # as in lidar_first_cue


def _commands(
    scene: Scene, first_seed: int, duration_s: float, state: Path
) -> list[tuple[str, list[str], dict[str, str]]]:
    """``arcas up``'s wiring on free ports and a fresh site, its simulator playing ``first_seed - 1`` (the
    warm-up) onwards, each trial ``duration_s`` long."""
    from arcas.launcher import build_parser, child_commands

    args = build_parser().parse_args(
        [
            "--lidar", f"sim://{scene.name}", "--site", f"ttc{secrets.token_hex(3)}",
            "--listen", f"tcp/127.0.0.1:{free_port()}", "--gateway-port", str(free_port()),
            "--state-dir", str(state), "--log-level", "WARNING",
        ]
    )  # fmt: skip
    commands = child_commands(args, state)
    for name, argv, _ in commands:
        if name == "simulator":  # the last --seed / --duration given wins
            argv += ["--seed", str(first_seed - 1), "--duration", str(duration_s)]
    return commands


def _read_log(log: Path) -> list[dict[str, Any]]:
    if not log.exists():
        return []
    records = []
    for line in log.read_text().splitlines():
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return records


def _pedestrian_ttc(scene: Scene, seed: int, t: float | None) -> float | None:
    if t is None:
        return None
    ped_id, other_id = scene.conflicts[0]
    ids = [a.id for a in scene.agents]
    trajectories = trial(scene, seed)
    ped, other = trajectories[ids.index(ped_id)], trajectories[ids.index(other_id)]
    crossing = path_crossing(ped, other)
    assert crossing is not None
    p, vp, _ = ped.state(np.array([t]), scene.ground)
    q, vq, _ = other.state(np.array([t]), scene.ground)
    ttc, _ = ttc_pair(p[0, :2], vp[0, :2], q[0, :2], vq[0, :2], crossing[0])
    return None if ttc is None else round(ttc, 3)


def realtime_trials(
    scene: Scene,
    first_seed: int,
    trials: int,
    settings: ExperimentSettings,
    say: Callable[[str], object] = print,
    keep_in: Path | None = None,
    learned: PathLearner | None = None,
) -> dict[str, Any]:
    """Play ``trials`` seeds (after one warm-up) through the processes and compare with simulated time.
    ``keep_in``: a directory for the headset log, calibrations and the services' output (else temporary).
    ``learned``: the site's paths, as the live paths service then starts with them (its saved tracks)
    and the simulated path is given them."""
    ped_id, other_id = scene.conflicts[0]
    ids = [a.id for a in scene.agents]
    if not any(a.id == ped_id and a.wears_headset for a in scene.agents):
        raise ValueError(f"{scene.name}: the pedestrian {ped_id} wears no headset")
    duration = settings.duration_s
    with tempfile.TemporaryDirectory(prefix="arcas-ttc-") as tmp:
        state = keep_in or Path(tmp)
        state.mkdir(parents=True, exist_ok=True)
        paths = None
        if learned is not None:  # the live service starts from the same tracks the simulated side learned
            (state / "paths").mkdir(parents=True, exist_ok=True)
            save_traces(learned, state / "paths" / "paths.npz")
            paths = learned.paths()
        commands, log = _commands(scene, first_seed, duration, state), state / "headsets.jsonl"
        service_log = (state / "services.log").open("ab")
        supervisor = Supervisor(log=service_log)
        for name, argv, env in commands:
            supervisor.add(name, argv, env)
        last_seed = first_seed + trials - 1
        try:
            supervisor.start_all()
            # the warm-up, then every trial; a trial is over when the simulator starts the next one
            deadline = time.monotonic() + (trials + 1) * (duration + 1.0) + 30.0
            while time.monotonic() < deadline:
                supervisor.poll()
                started = [r["trial_started"] for r in _read_log(log) if "trial_started" in r]
                if any(isinstance(s, int) and s > last_seed for s in started):
                    break
                time.sleep(0.5)
        finally:
            supervisor.stop_all()
            service_log.close()
        records = _read_log(log)
    calibrations = [r["calibration"] for r in records if "calibration" in r and r["headset"] == ped_id]
    rows = []
    for seed in range(first_seed, last_seed + 1):
        trajectories = trial(scene, seed)
        other = trajectories[ids.index(other_id)]
        live = None
        for r in records:
            if r.get("seed") != seed or r.get("headset") != ped_id or "alert" not in r:
                continue
            if not alerts(settings, r["alert"]["cue"], r["alert"]["risk"]):
                continue
            t = float(r["trial_t"])
            where, _, _ = other.state(np.array([t]), scene.ground)
            if np.hypot(*(np.asarray(r["alert"]["site_p"][:2]) - where[0, :2])) <= COUNTERPART_GATE_M:
                live = t if live is None else min(live, t)
        simulated = lidar_first_cue(scene, seed, ids.index(ped_id), ids.index(other_id), settings, paths)
        row = {
            "seed": seed,
            "simulated_aware_s": None if simulated is None else round(simulated, 3),
            "realtime_aware_s": None if live is None else round(live, 3),
            "delta_s": None if live is None or simulated is None else round(live - simulated, 3),
            "simulated_pedestrian_ttc_s": _pedestrian_ttc(scene, seed, simulated),
            "realtime_pedestrian_ttc_s": _pedestrian_ttc(scene, seed, live),
        }
        rows.append(row)
        say(json.dumps(row))
    deltas = [abs(r["delta_s"]) for r in rows if r["delta_s"] is not None]
    return {
        "scene": scene.name,
        "trials": rows,
        "compared": len(deltas),
        "within_0_2_s": sum(d <= 0.2 for d in deltas),
        "paths": None if paths is None else len(paths.paths),
        "abs_delta_p50_s": round(float(np.median(deltas)), 3) if deltas else None,
        "abs_delta_max_s": round(float(max(deltas)), 3) if deltas else None,
        "calibration_rmse_m": next(
            (
                round(c["rmse_m"], 3)
                for c in reversed(calibrations)
                if c.get("status") == "calibrated" and c.get("rmse_m") is not None
            ),
            None,
        ),
    }
