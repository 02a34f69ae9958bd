"""Simulated headsets: every agent that ``wears_headset`` connects to a gateway as the reference client.

They run on their own asyncio thread beside a live simulation and follow their agent in whichever
trial is playing (``set_trial``), at the eye height of the agent, so the LiDAR and the headset see
the same walk: the calibration service aligns them as it would a real wearer. What each headset
would show is appended as JSON lines to ``log_path``: twice a second for ``arcas up``'s live view,
and at once, with its site position, the first time each target is shown (a box in view or an
arrow) and the first alert (shown at a risk above low) in each trial (``arcas eval-ttc --realtime``
times awareness by them).
"""

from __future__ import annotations

import asyncio
import json
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from services.tcp_gateway.client import HeadsetClient
from shared.headset_protocol.conventions import point_to_rh
from shared.schemas.headset import EYE_BELOW_TOP_M
from simulator.motion import Trajectory
from simulator.scene import Scene


def eyes(trajectory: Trajectory, scene: Scene, t: float) -> tuple[np.ndarray, float]:
    """Where an agent's eyes are (site frame) and which way it faces at trial time ``t``."""
    centre, _, heading = trajectory.state(np.array([t]), scene.ground)
    height = trajectory.agent.size[2]
    return centre[0] + np.array([0.0, 0.0, height / 2 - EYE_BELOW_TOP_M]), float(heading[0])


class SimulatedHeadsets:
    def __init__(
        self,
        scene: Scene,
        gateway: str,
        token: str,
        log_path: Path | None,
        seed: int = 0,
        ca_file: Path | None = None,
    ) -> None:
        self.scene = scene
        self.ca_file = ca_file
        host, _, port = gateway.rpartition(":")
        self.host, self.port = host or "127.0.0.1", int(port)
        self.token = token
        self.log_path = log_path
        self.seed = seed
        self.wearers = [a.id for a in scene.agents if a.wears_headset]
        self._trial: dict[str, Trajectory] = {}
        self._trial_seed: int | None = None
        self._alerted: set[tuple[str, int | str, str]] = set()  # this trial's (headset, target, level)
        self._alerted_in: int | None = None
        self._epoch = time.time()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="simulated-headsets", daemon=True)

    def start(self) -> None:
        if self.wearers:
            self._thread.start()

    def set_trial(self, trajectories: list[Trajectory], epoch_s: float, seed: int | None = None) -> None:
        with self._lock:
            self._trial = {tr.agent.id: tr for tr in trajectories}
            self._epoch = epoch_s
            self._trial_seed = seed
        self._log({"t": time.time(), "trial_started": seed, "epoch": epoch_s})

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(5.0)

    def _where(self, agent_id: str):
        def where(t: float) -> tuple[np.ndarray, float]:
            with self._lock:
                trajectory, epoch = self._trial.get(agent_id), self._epoch
            if trajectory is None:
                return np.array([0.0, 0.0, 1.6]), 0.0
            return eyes(trajectory, self.scene, t - epoch)

        return where

    def _log(self, record: dict[str, Any]) -> None:
        if self.log_path is None:
            return
        with self.log_path.open("a") as f:
            f.write(json.dumps(record) + "\n")

    def _log_alerts(self, agent: str, client: HeadsetClient, items: list[dict[str, Any]], now: float) -> None:
        """Log the first time, in this trial, each target is shown to ``agent`` and first alerts it."""
        with self._lock:
            seed, epoch = self._trial_seed, self._epoch
        if seed != self._alerted_in:
            self._alerted.clear()
            self._alerted_in = seed
        for item in items:
            if item["cue"] == "none":
                continue
            for level in ("shown", "alert") if item["risk"] != "low" else ("shown",):
                key = (agent, item["id"], level)  # a track id, or a teammate's headset id
                if key in self._alerted:
                    continue
                self._alerted.add(key)
                to_site = client.slam_frame.inverse()
                site_p = to_site.apply(np.asarray(point_to_rh(client.convention, tuple(item["p"]))))
                site_v = to_site.rotate(np.asarray(point_to_rh(client.convention, tuple(item["v"]))))
                fields = (
                    "id",
                    "class",
                    "cue",
                    "risk",
                    "ttc_s",
                    "distance_m",
                    "closest_dist_m",
                    "closest_t_s",
                )
                alert = {k: item[k] for k in fields}
                alert["site_p"] = [round(float(c), 3) for c in site_p]
                alert["site_v"] = [round(float(c), 3) for c in site_v]
                record = {"t": now, "headset": agent, "seed": seed, "trial_t": now - epoch, "alert": alert}
                self._log({**record, "level": level})

    def _run(self) -> None:
        asyncio.run(self._main())

    async def _main(self) -> None:
        clients: dict[str, HeadsetClient] = {}
        last: dict[str, float] = {}

        def on_hazards(agent: str):
            def handle(message: dict[str, Any]) -> None:
                now = time.time()
                self._log_alerts(agent, clients[agent], message["items"], now)
                if now - last.get(agent, 0.0) < 0.5:  # the view refreshes twice a second
                    return
                last[agent] = now
                items = [
                    {
                        k: item[k]
                        for k in ("id", "class", "distance_m", "ttc_s", "ttc_other_s", "risk", "cue", "side")
                    }
                    for item in message["items"]
                ]
                self._log(
                    {
                        "t": now,
                        "headset": agent,
                        "seq": message["seq"],
                        "hazards": items,
                        "stale": bool(message.get("stale")),
                    }
                )

            return handle

        for k, agent in enumerate(self.wearers):
            clients[agent] = HeadsetClient(
                agent,
                self._where(agent),
                token=self.token,
                seed=self.seed + k,
                on_hazards=on_hazards(agent),
                ca_file=self.ca_file,
            )
        seen_calibration: dict[str, Any] = {}
        while not self._trial and not self._stop.is_set():  # no walk to follow yet: a pose would be a jump
            await asyncio.sleep(0.05)
        while not self._stop.is_set():
            for agent, client in clients.items():
                if not client.connected:
                    try:
                        await client.close()
                        await client.connect(self.host, self.port, resume=client.session_id is not None)
                    except OSError:
                        continue  # the gateway is not up yet: try again
                calibration = client.stats.calibration
                if calibration is not None and calibration != seen_calibration.get(agent):
                    seen_calibration[agent] = calibration
                    self._log({"t": time.time(), "headset": agent, "calibration": calibration})
            await asyncio.sleep(0.5)
        for client in clients.values():
            await client.close()
