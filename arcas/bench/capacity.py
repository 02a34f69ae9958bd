"""``arcas bench capacity --sensors N --duration 60``: N LiDARs on one edge box, every stage a process.

N VLP-16 streams at 10 Hz, each a simulated trial of ``--scene`` (default ``real_motion``: 10–20 road
users at a time along recorded trajectories; another seed per stream), go over UDP into one
lidar_ingest; one detector instance per sensor (``--sensors`` of each: the design's scale-out), one
tracker fusing them all, hazards and tcp_gateway with ``--headsets`` (20) reference headsets connected
and calibrated; one Zenoh router. Everything runs on this machine.

The streams are rendered before the run (the ray casting would otherwise take the cores the services
need) and played by one process at their firing times, the streams' revolutions staggered as
unsynchronised sensors' are; each packet carries its send time as its device clock (as ``arcas sim
--udp`` does), so a revolution's end is when its last packet left. A stream longer than ``--clip``
seconds plays its clip again (its road users start over).

Per stream: revolutions sent in the measured window (``revolutions_in``), revolutions whose track list
came out of the tracker (``revolutions_out``: the tracker publishes one per detection list, naming the
sensor), ``dropped`` the difference. ``e2e_p50_ms`` / ``e2e_p90_ms``: from a revolution's last packet to
each headset's reading of the hazards frame of that revolution's tracks, over every revolution and
headset. ``cpu_percent``: each process's CPU time over the window (100 = one core), the bench's own
(router, headsets, the receiving) as ``bench``.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import multiprocessing as mp
import os
import shutil
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import psutil
import zenoh

from arcas.loopback import free_port, stop_processes, zenoh_config
from arcas.progress import elapsed
from shared.bus import BusSettings, open_bus
from shared.schemas import TrackList, decode
from shared.topics import Topics

SITE = "benchcap"
PACKET_BYTES = 1206
STAMP_AT = 1200  # a data packet's device time: µs past the top of the hour, little-endian
AZIMUTH_AT = 2  # the first block's azimuth, hundredths of a degree


def _render(scene: str, seed: int, seconds: float, directory: Path) -> Path:
    """One stream's packets (their bytes and firing times from 0), as ``seconds`` of the scene."""
    from simulator.run import simulate
    from simulator.scene import load_scene

    payloads: list[bytes] = []
    stamps: list[float] = []

    class Keep:
        def write(self, payload: bytes, stamp_s: float) -> None:
            payloads.append(payload)
            stamps.append(stamp_s)

        def close(self) -> None:
            pass

    simulate(load_scene(scene), seed, seconds, 0.0, [Keep()])
    if any(len(p) != PACKET_BYTES for p in payloads):
        raise SystemExit(f"arcas bench capacity: {scene} gave packets that are not VLP-16 data packets")
    path = directory / f"stream{seed}.npz"
    np.savez(path, packets=np.frombuffer(b"".join(payloads), np.uint8).reshape(-1, PACKET_BYTES), t=stamps)
    return path


def _loop_length_s(t: np.ndarray) -> float:
    """How long a rendered stream plays before it starts again: its last firing time and one packet."""
    return float(t[-1]) + float(np.diff(t).mean())


def revolution_ends(packets: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Firing times of each revolution's last packet: where the next packet's azimuth wraps around."""
    azimuth = packets[:, AZIMUTH_AT].astype(np.int64) | (packets[:, AZIMUTH_AT + 1].astype(np.int64) << 8)
    wraps = np.nonzero(np.diff(azimuth) < 0)[0]
    return np.asarray(t[wraps], np.float64)


def _play(streams: list[tuple[str, int, str]], t0: float, stop_s: float, phase_s: float) -> None:
    """Send every stream to its port at its firing times from ``t0`` (stream k ``k × phase_s`` later),
    each packet's device time its send time, its clip again at its end; until ``t0 + stop_s``. One
    schedule of every packet of the run, merged in time: each wake-up sends what is due, then sleeps to
    the next (a Python loop per packet with a sleep each took 7 % of a core per stream)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4 << 20)
    packets, dues, which, rows = [], [], [], []
    for k, (_, _, path) in enumerate(streams):
        with np.load(path) as d:
            t, data = np.asarray(d["t"], np.float64), bytearray(d["packets"].tobytes())
        clip = _loop_length_s(t)
        laps = int(stop_s / clip) + 1
        due = (t[None, :] + clip * np.arange(laps)[:, None]).ravel() + t0 + k * phase_s
        packets.append(data)
        dues.append(due)
        which.append(np.full(len(due), k, np.int64))
        rows.append(np.tile(np.arange(len(t)), laps))
    due = np.concatenate(dues)
    order = np.argsort(due, kind="stable")
    due, which_l, rows_l = (
        due[order],
        np.concatenate(which)[order].tolist(),
        np.concatenate(rows)[order].tolist(),
    )
    due = due[due <= t0 + stop_s]
    stamps = (np.round((due % 3600.0) * 1e6).astype(np.int64) % 3_600_000_000).tolist()
    due_l = due.tolist()
    addresses = [(host, port) for host, port, _ in streams]
    pack = struct.Struct("<I").pack_into
    j, n = 0, len(due_l)
    while j < n:
        ahead = due_l[j] - time.time()
        if ahead > 0.0002:
            time.sleep(ahead)
        now = time.time()
        while j < n and due_l[j] <= now:
            k, off = which_l[j], rows_l[j] * PACKET_BYTES
            pack(packets[k], off + STAMP_AT, stamps[j])
            sock.sendto(memoryview(packets[k])[off : off + PACKET_BYTES], addresses[k])
            j += 1
    sock.close()


def _wearers(
    endpoint: str, gw_port: int, headsets: int, until: float, frames_out: Any, ready: Any, shm: bool
) -> None:
    """``headsets`` reference headsets on the gateway, each calibrated (site = its SLAM frame), standing
    around the crossing; every hazards frame's (track stamp, time read) sent back at the end."""
    from services.calibration.core import site_transform_message
    from services.tcp_gateway.client import HeadsetClient
    from shared.alignment import RigidTransform
    from shared.schemas import FrameTransform, TransformQuality

    frames: list[tuple[float, float]] = []

    def standing(spot: np.ndarray, yaw: float) -> Any:
        return lambda t: (spot, yaw)

    def on_hazards(message: dict[str, Any]) -> None:
        frames.append((float(message["track_stamp"]), time.time()))

    async def play(bus: Any) -> None:
        clients = []
        for h in range(headsets):
            client = HeadsetClient(
                f"cap{h}",
                standing(np.array([6.0 * np.cos(h), 6.0 * np.sin(h), 1.6]), float(h)),
                convention="rh_zup",
                slam_frame=RigidTransform.identity(),
                on_hazards=on_hazards,
                keep_latency=False,
                decode_items=False,
            )
            await client.connect("127.0.0.1", gw_port)
            bus.publisher(Topics(SITE).headset_transform(f"cap{h}"), FrameTransform).put(
                site_transform_message(
                    f"cap{h}",
                    RigidTransform.identity(),
                    stamp_s=time.time(),
                    slam_session_id="s1",
                    quality=TransformQuality(rmse_m=0.0, samples=0, path_length_m=0.0, mode="4dof"),
                )
            )
            clients.append(client)
        ready.set()
        await asyncio.sleep(max(0.0, until - time.time()))
        for client in clients:
            await client.close()

    with open_bus(BusSettings(site=SITE, connect=[endpoint], shared_memory=shm)) as bus:
        asyncio.run(play(bus))
    frames_out.put(frames)


def _inbox_dropped(bus: Any, topics: Topics, service: str, instance: str, of: str) -> int:
    """What a service's inbox let go unprocessed (a newer one came first) of the keys containing ``of``:
    a detector's clouds (its track lists' drops are of no account), the tracker's detection lists."""
    replies = bus.get_json(topics.status(service, instance), 2.0)
    dropped = replies[0][1]["state"].get("inbox_dropped", {}) if replies else {}
    return sum(n for key, n in dropped.items() if of in key)


def run(
    sensors: int,
    duration_s: float,
    scene: str = "real_motion",
    headsets: int = 20,
    clip_s: float = 20.0,
    warm_up_s: float = 8.0,
    shared_memory: bool = True,
) -> dict[str, object]:
    """One run; ``shared_memory`` False: every process's bus (the router's too) without Zenoh's shared
    memory, the clouds copied through the router's TCP sockets as between hosts."""
    tmp = Path(tempfile.mkdtemp(prefix="arcas-capacity-"))
    rendered = [_render(scene, k + 1, min(clip_s, duration_s + warm_up_s), tmp) for k in range(sensors)]
    sensor_ids = [f"vlp16_{k}" for k in range(sensors)]
    ports = [free_port(socket.SOCK_DGRAM) for _ in range(sensors)]
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    gw_port = free_port()
    router_config = zenoh_config("router", endpoint)
    if not shared_memory:
        router_config.insert_json5("transport/shared_memory/enabled", "false")
    router = zenoh.open(router_config)
    topics = Topics(SITE)
    common = ["--bus.site", SITE, "--bus.connect", endpoint, "--log-level", "WARNING"]
    if not shared_memory:
        common.append("--no-bus.shared-memory")
    sources = json.dumps(
        [
            {"id": sid, "source": f"udp://127.0.0.1:{port}"}
            for sid, port in zip(sensor_ids, ports, strict=True)
        ]
    )
    procs: dict[str, subprocess.Popen[bytes]] = {}
    py = [sys.executable, "-m"]

    def start(name: str, argv: list[str], env: dict[str, str] | None = None) -> None:
        procs[name] = subprocess.Popen(argv, env={**os.environ, **(env or {})}, start_new_session=True)

    tracks_seen: dict[float, str] = {}  # track stamp -> the sensor whose revolution it is
    frames: list[tuple[float, float]] = []  # (track stamp, read by a headset)
    lock = threading.Lock()
    player: Any = None
    wearers: Any = None
    spawn = mp.get_context("spawn")  # not fork: this process runs the router's threads
    try:
        start(
            "lidar_ingest",
            [*py, "services.lidar_ingest", *common, "--instance", "cap"],
            {"ARCAS_LIDAR_INGEST__SENSORS": sources},
        )
        for k, sid in enumerate(sensor_ids):
            start(
                f"detector_{k}",
                [*py, "services.detector", *common, "--instance", f"cap{k}", "--sensors", json.dumps([sid])],
            )
        start("tracker", [*py, "services.tracker", *common, "--instance", "cap"])
        start("hazards", [*py, "services.hazards", *common, "--instance", "cap"])
        start(
            "tcp_gateway",
            [
                *py, "services.tcp_gateway", *common, "--instance", "cap", "--port", str(gw_port),
                "--host", "127.0.0.1", "--open-access", "--allow-plaintext",
            ],
        )  # fmt: skip
        with open_bus(BusSettings(site=SITE, connect=[endpoint], shared_memory=shared_memory)) as bus:
            deadline = time.monotonic() + 60
            for service, instance in [
                ("lidar_ingest", "cap"),
                *(("detector", f"cap{k}") for k in range(sensors)),
                ("tracker", "cap"),
                ("hazards", "cap"),
                ("tcp_gateway", "cap"),
            ]:
                while not bus.alive_keys(topics.alive(service, instance), 1.0):
                    if time.monotonic() > deadline:
                        raise SystemExit(f"arcas bench capacity: {service} {instance} did not come up")

            def on_tracks(sample: zenoh.Sample) -> None:
                message = decode(bytes(sample.payload.to_bytes()), TrackList)
                with lock:
                    tracks_seen[message.stamp_s] = message.sensors[0] if message.sensors else ""

            sub = bus.session.declare_subscriber(topics.tracks(), on_tracks)
            frames_back, ready = spawn.Queue(), spawn.Event()
            t0 = time.time() + 6.0  # the headsets connected and calibrated first
            window = (t0 + warm_up_s, t0 + warm_up_s + duration_s)
            wearers = spawn.Process(
                target=_wearers,
                args=(endpoint, gw_port, headsets, window[1] + 1.5, frames_back, ready, shared_memory),
            )
            wearers.start()
            if not ready.wait(30):
                raise SystemExit("arcas bench capacity: the headsets did not connect")
            player = spawn.Process(
                target=_play,
                args=(
                    [("127.0.0.1", port, str(path)) for port, path in zip(ports, rendered, strict=True)],
                    t0,
                    warm_up_s + duration_s + 1.0,
                    0.1 / sensors,
                ),
            )
            player.start()
            named = {**{name: proc.pid for name, proc in procs.items()}, "player": player.pid}
            named.update(headsets=wearers.pid, bench=os.getpid())
            time.sleep(max(0.0, window[0] - time.time()))
            cpu = {name: _cpu_s(pid) for name, pid in named.items()}
            drops = [_inbox_dropped(bus, topics, "detector", f"cap{k}", "/lidar/") for k in range(sensors)]
            tracker_drops = _inbox_dropped(bus, topics, "tracker", "cap", "/detections/")
            time.sleep(max(0.0, window[1] - time.time()))
            cpu = {name: _cpu_s(pid) - cpu[name] for name, pid in named.items()}
            drops = [
                _inbox_dropped(bus, topics, "detector", f"cap{k}", "/lidar/") - d for k, d in enumerate(drops)
            ]
            tracker_drops = _inbox_dropped(bus, topics, "tracker", "cap", "/detections/") - tracker_drops
            frames = frames_back.get(timeout=60)
            wearers.join(10)
            timings = {
                service: {
                    key: value
                    for key, value in (replies[0][1]["state"] if replies else {}).items()
                    if key.endswith("_ms")
                }
                for service in ("tracker", "hazards", "tcp_gateway")
                for replies in [bus.get_json(topics.status(service, "cap"), 2.0)]
            }
            ingest = bus.get_json(topics.status("lidar_ingest", "cap"), 2.0)
            ingest_sensors = ingest[0][1]["state"].get("sensors", {}) if ingest else {}
            sub.undeclare()
    finally:
        for child in (player, wearers):
            if child is not None:
                child.join(5)
                if child.is_alive():
                    child.kill()
        stop_processes(procs.values())
        router.close()

    # each stream's revolutions in the window, by their last packet's send time
    ends: dict[str, np.ndarray] = {}
    for k, (sid, path) in enumerate(zip(sensor_ids, rendered, strict=True)):
        with np.load(path) as d:
            one = revolution_ends(d["packets"], d["t"])
            clip = _loop_length_s(d["t"])
        laps = np.arange(int((warm_up_s + duration_s) / clip) + 2)[:, None] * clip
        ends[sid] = np.sort((one[None, :] + laps).ravel()) + t0 + k * 0.1 / sensors
    shutil.rmtree(tmp, ignore_errors=True)  # the rendered streams: ~18 MB each
    in_window = {sid: e[(e >= window[0]) & (e < window[1])] for sid, e in ends.items()}
    matched: dict[str, set[float]] = {sid: set() for sid in sensor_ids}
    end_of: dict[float, float] = {}  # track stamp -> its revolution's last packet
    for stamp, sid in tracks_seen.items():
        if sid not in ends:
            continue
        k = int(np.searchsorted(ends[sid], stamp))  # the revolution that ends after its mean firing time
        if k < len(ends[sid]) and window[0] <= ends[sid][k] < window[1]:
            matched[sid].add(float(ends[sid][k]))
            end_of[stamp] = float(ends[sid][k])
    latency = [(read - end_of[stamp]) * 1e3 for stamp, read in frames if stamp in end_of]

    def pct(values: list[float], q: float) -> float | None:
        return round(float(np.percentile(values, q)), 3) if values else None

    revolutions_in = {sid: len(v) for sid, v in in_window.items()}
    out = {sid: len(v) for sid, v in matched.items()}
    return {
        "sensors": sensors,
        "scene": scene,
        "shared_memory": shared_memory,
        "headsets": headsets,
        "duration_s": duration_s,
        "revolutions_in": sum(revolutions_in.values()),
        "revolutions_out": sum(out.values()),
        "dropped": sum(max(0, revolutions_in[s] - out[s]) for s in sensor_ids),
        "per_stream": {s: {"in": revolutions_in[s], "out": out[s]} for s in sensor_ids},
        "e2e_p50_ms": pct(latency, 50),
        "e2e_p90_ms": pct(latency, 90),
        "frames_timed": len(latency),
        "cpu_percent": {name: round(100.0 * s / duration_s, 1) for name, s in cpu.items()},
        "detector_clouds_dropped": dict(zip(sensor_ids, drops, strict=True)),
        "tracker_detection_lists_dropped": tracker_drops,
        "stage_timings_ms": timings,
        # where a revolution can go missing before the detector: the socket (kernel drops) or assembly
        # (the pipeline's counts), over the whole run
        "ingest": {
            sid: {k: v for k, v in st.items() if isinstance(v, int | float) or k == "kernel_drops"}
            for sid, st in ingest_sensors.items()
        },
    }


def _cpu_s(pid: int) -> float:
    try:
        times = psutil.Process(pid).cpu_times()
    except psutil.Error:
        return 0.0
    return float(times.user + times.system)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="arcas bench capacity", description=__doc__)
    parser.add_argument("--sensors", type=int, default=8, help="VLP-16 streams at 10 Hz (default 8)")
    parser.add_argument("--duration", type=float, default=60.0, help="seconds measured, after the warm-up")
    parser.add_argument(
        "--scene", default="real_motion", help="the scene each stream plays (default real_motion)"
    )
    parser.add_argument(
        "--headsets", type=int, default=20, help="headsets connected to the gateway (default 20)"
    )
    parser.add_argument(
        "--clip", type=float, default=20.0, help="seconds rendered per stream, played in a loop"
    )
    parser.add_argument(
        "--no-shared-memory",
        action="store_true",
        help="every bus without Zenoh's shared memory (clouds copied through the router, as between hosts)",
    )
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    if args.sensors < 1 or args.duration <= 0 or args.headsets < 1:
        parser.error("--sensors and --headsets must be at least 1, --duration positive")
    with elapsed(f"bench capacity, {args.sensors} sensors, {args.duration:g} s measured", args.json):
        shm = not args.no_shared_memory
        result = run(args.sensors, args.duration, args.scene, args.headsets, args.clip, shared_memory=shm)
    print(json.dumps(result) if args.json else " ".join(f"{k}={v}" for k, v in result.items()))
    return 0
