"""``arcas bench gateway --clients 100 --duration 60``: the headset gateway under load, as its own process.

A client process runs ``--clients`` reference headsets (72 Hz poses, pings, heartbeats) against a
tcp_gateway process; this process is the bus side: a Zenoh router, a calibrated transform per headset
and a track list of ``--targets`` moving objects at ``--rate`` Hz. The gateway times every hazards
frame from its track list's arrival on the bus to the frame's write to the socket; the baseline, in
the same run, is a plain relay of the same track list bytes to the same number of sockets (no
hazard work) over the same loop, so the ratio says what the hazard work costs. Disconnects, dropped
frames (slow readers) and the gateway's resident memory at the start and end are reported.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import multiprocessing as mp
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import psutil
import zenoh

from arcas.loopback import free_port, zenoh_config
from shared.bus import BusSettings, open_bus
from shared.schemas import Box, FrameTransform, Track, TrackList, TransformQuality
from shared.topics import Topics

SITE = "benchgw"


def _clients(port: int, n: int, duration_s: float, out_path: str) -> None:
    """Client process: n reference headsets for duration_s, then what they saw."""
    from services.tcp_gateway.client import HeadsetClient

    def standing(i: int):
        spot = np.array([i % 10 * 2.0, i // 10 * 2.0, 1.6])
        return lambda t: (spot, 0.0)

    async def main() -> dict[str, object]:
        clients = [
            HeadsetClient(f"h{i:03d}", standing(i), seed=i, convention="unity", decode_items=False)
            for i in range(n)
        ]
        for c in clients:
            await c.connect("127.0.0.1", port)
        await asyncio.sleep(duration_s)
        disconnects = sum(c.stats.closed for c in clients)
        latencies = np.concatenate([np.asarray(c.stats.receive_latency_ms) for c in clients] or [np.zeros(0)])
        frames = sum(c.stats.hazard_frames for c in clients)
        for c in clients:
            await c.close()
        return {
            "disconnects": int(disconnects),
            "hazard_frames": int(frames),
            "client_receive_ms": {
                "p50": round(float(np.percentile(latencies, 50)), 3) if len(latencies) else None,
                "p90": round(float(np.percentile(latencies, 90)), 3) if len(latencies) else None,
            },
        }

    Path(out_path).write_text(json.dumps(asyncio.run(main())))


def _relay(endpoint: str, port: int, duration_s: float, out_path: str) -> None:
    """Baseline process: the same track list bytes from the bus, framed and written to every socket."""
    import struct

    conf = zenoh_config("client", endpoint)
    latencies: list[float] = []

    async def main() -> None:
        writers: list[asyncio.StreamWriter] = []
        loop = asyncio.get_running_loop()

        async def accept(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
            writers.append(writer)
            while await reader.read(65536):
                pass

        def relay(payload: bytes, arrived: float) -> None:
            frame = struct.pack(">I", len(payload)) + payload
            for writer in writers:
                writer.write(frame)
                latencies.append((time.time() - arrived) * 1e3)

        server = await asyncio.start_server(accept, "127.0.0.1", port)
        session = zenoh.open(conf)
        sub = session.declare_subscriber(
            Topics(SITE).tracks(),
            lambda sample: loop.call_soon_threadsafe(relay, sample.payload.to_bytes(), time.time()),
        )
        await asyncio.sleep(duration_s)
        sub.undeclare()
        session.close()
        server.close()
        for writer in writers:
            writer.close()

    asyncio.run(main())
    lat = np.asarray(latencies)
    Path(out_path).write_text(
        json.dumps(
            {"p50": float(np.percentile(lat, 50)), "p90": float(np.percentile(lat, 90))} if len(lat) else {}
        )
    )


def _readers(port: int, n: int, duration_s: float) -> None:
    """Baseline clients: n sockets that read and discard."""

    async def main() -> None:
        async def one() -> None:
            reader, writer = await asyncio.open_connection("127.0.0.1", port)
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(_drain(reader), duration_s)
            writer.close()

        await asyncio.gather(*(one() for _ in range(n)))

    asyncio.run(main())


async def _drain(reader: asyncio.StreamReader) -> None:
    while await reader.read(65536):
        pass


def _publish_tracks(
    bus: object,
    publisher: object,
    rate_hz: float,
    duration_s: float,
    targets: int,
    every_10_s: object = None,
) -> int:
    start = time.monotonic()
    next_t = start
    sent = 0
    while time.monotonic() - start < duration_s:
        if every_10_s is not None and sent % int(10 * rate_hz) == 0:
            every_10_s()  # type: ignore[operator]
        publisher.put(_tracks(time.time(), targets))  # type: ignore[attr-defined]
        sent += 1
        next_t += 1.0 / rate_hz
        time.sleep(max(0.0, next_t - time.monotonic()))
    return sent


def _tracks(t: float, n: int) -> TrackList:
    rng = np.random.default_rng(0)
    starts = rng.uniform(-15, 15, (n, 2))
    velocities = rng.uniform(-4, 4, (n, 2))
    tracks = []
    for k in range(n):
        x, y = starts[k] + velocities[k] * (t % 10.0)
        tracks.append(
            Track(
                track_id=k,
                state="confirmed",
                object_class="car" if k % 3 == 0 else "pedestrian",
                class_confidence=0.9,
                position_m=(float(x), float(y), 0.9),
                velocity_mps=(float(velocities[k, 0]), float(velocities[k, 1]), 0.0),
                covariance=np.eye(6) * 0.02,
                box=Box(center_m=(float(x), float(y), 0.9), size_m=(1.0, 0.6, 1.8), yaw_rad=0.2),
                age_s=5.0,
                hits=50,
                misses=0,
            )
        )
    return TrackList(stamp_s=t, frame_id="site", tracks=tracks)


def _transform(headset: str) -> FrameTransform:
    from services.calibration.core import site_transform_message
    from shared.alignment import RigidTransform

    quality = TransformQuality(rmse_m=0.05, samples=100, path_length_m=10.0, mode="4dof")
    return site_transform_message(
        headset, RigidTransform.identity(), stamp_s=time.time(), slam_session_id="s1", quality=quality
    )


def run(
    clients: int, duration_s: float, rate_hz: float, targets: int, gateways: int = 1
) -> dict[str, object]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    port = free_port()
    router = zenoh.open(zenoh_config("router", endpoint))
    # With --gateways N, N processes share the port (SO_REUSEPORT) and the kernel spreads the headsets.
    procs = [
        subprocess.Popen(
            [
                sys.executable,
                "-m",
                "services.tcp_gateway",
                "--bus.site",
                SITE,
                "--bus.connect",
                endpoint,
                "--instance",
                f"bench{k}",
                "--port",
                str(port),
                "--host",
                "127.0.0.1",
                "--open_access",
                "--allow_plaintext",
                "--max_connections_per_address",
                "1000",  # every simulated headset is on 127.0.0.1
                *(["--reuse_port"] if gateways > 1 else []),
                "--log_level",
                "WARNING",
            ],
            start_new_session=True,
        )
        for k in range(gateways)
    ]
    topics = Topics(SITE)
    result: dict[str, object] = {
        "clients": clients, "duration_s": duration_s, "rate_hz": rate_hz, "gateways": gateways
    }  # fmt: skip
    try:
        with open_bus(BusSettings(site=SITE, connect=[endpoint])) as bus:
            deadline = time.monotonic() + 30
            while len(bus.alive_keys(topics.alive("tcp_gateway", "*"), 1.0)) < gateways:
                if time.monotonic() > deadline or any(g.poll() is not None for g in procs):
                    raise SystemExit("tcp_gateway did not come up")
            transforms = bus.publishers(topics.headset_transform, FrameTransform, congestion="block")
            tracks_pub = bus.publisher(topics.tracks(), TrackList, express=True)
            with tempfile.TemporaryDirectory() as tmp:
                out_path = str(Path(tmp) / "clients.json")
                proc = mp.get_context("spawn").Process(
                    target=_clients, args=(port, clients, duration_s + 3.0, out_path)
                )
                proc.start()
                time.sleep(2.0)  # clients connect
                for i in range(clients):
                    transforms.put((f"h{i:03d}",), _transform(f"h{i:03d}"))
                time.sleep(1.0)
                gws = [psutil.Process(g.pid) for g in procs]

                def rss_mb() -> float:
                    return round(sum(g.memory_info().rss for g in gws) / 2**20, 1)

                result["rss_mb_start"] = rss_mb()
                trace: list[float] = []
                sent = _publish_tracks(
                    bus, tracks_pub, rate_hz, duration_s, targets, lambda: trace.append(rss_mb())
                )
                result["rss_mb_every_10_s"] = trace
                result["rss_mb_end"] = rss_mb()
                status = bus.get_json(topics.status("tcp_gateway", "*"), 3.0)
                proc.join(30)
                client_result = json.loads(Path(out_path).read_text())
                for g in procs:
                    g.send_signal(signal.SIGTERM)
                for g in procs:
                    g.wait(10)

                # Baseline, same run: the plain relay, for a quarter of the time.
                relay_port = free_port()
                relay_s = max(5.0, duration_s / 4)
                relay_path = str(Path(tmp) / "relay.json")
                ctx = mp.get_context("spawn")
                relay_proc = ctx.Process(
                    target=_relay, args=(endpoint, relay_port, relay_s + 4.0, relay_path)
                )
                relay_proc.start()
                time.sleep(2.0)
                readers = ctx.Process(target=_readers, args=(relay_port, clients, relay_s + 1.5))
                readers.start()
                time.sleep(1.0)
                _publish_tracks(bus, tracks_pub, rate_hz, relay_s, targets)
                readers.join(30)
                relay_proc.join(30)
                relay_result = json.loads(Path(relay_path).read_text())
            result["track_lists_sent"] = sent
    finally:
        for g in procs:
            if g.poll() is None:
                g.send_signal(signal.SIGTERM)
            try:
                g.wait(10)
            except subprocess.TimeoutExpired:
                os.killpg(g.pid, signal.SIGKILL)
        router.close()
    bodies = [body for _, body in status]
    # With several gateways each reports its own p50/p90: the figure is the worse of them.
    latencies = [b.get("state", {}).get("hazard_latency_ms") or {} for b in bodies]
    latency = {q: max((lat[q] for lat in latencies if q in lat), default=None) for q in ("p50", "p90")}
    body = bodies[0] if bodies else {}
    relay = {k: round(v, 3) for k, v in relay_result.items()}
    counters = {
        name: sum(b.get("counters", {}).get(name, 0) for b in bodies)
        for name in ("hazard_frames_dropped", "hazard_frames_sent")
    }
    result.update(
        {
            "p50_ms": latency.get("p50"),
            "p90_ms": latency.get("p90"),
            "baseline_relay_p50_ms": relay.get("p50"),
            "baseline_relay_p90_ms": relay.get("p90"),
            "ratio_p50": round(latency["p50"] / relay["p50"], 2)
            if latency.get("p50") and relay.get("p50")
            else None,
            "stages_ms": {
                "bus_to_broadcast": body.get("state", {}).get("bus_to_broadcast_ms"),
                "broadcast_all_headsets": body.get("state", {}).get("broadcast_ms"),
            },
            "disconnects": client_result["disconnects"],
            "dropped": counters.get("hazard_frames_dropped", 0),
            "hazard_frames_sent": counters.get("hazard_frames_sent", 0),
            "hazard_frames_received": client_result["hazard_frames"],
            "client_receive_ms": client_result["client_receive_ms"],
        }
    )
    return result


def broadcast_only(clients: int, targets: int, rounds: int = 200) -> dict[str, object]:
    """The hazard work alone, one process, no sockets: one broadcast to ``clients`` headsets, timed,
    against relaying the same track list's bytes to every headset."""
    from services.calibration.core import site_transform_message
    from services.tcp_gateway.protocol import HEADER
    from services.tcp_gateway.server import Connection, Gateway, GatewayConfig, HeadsetState
    from shared.alignment import RigidTransform
    from shared.bus import StatusBoard
    from shared.schemas import encode

    class Sink:  # a socket that takes everything at once
        def get_write_buffer_size(self) -> int:
            return 0

        def write(self, data: bytes) -> None:
            pass

        def get_extra_info(self, name: str) -> None:
            return None

    class NoBus:
        def pose(self, pose: object) -> None: ...
        def calibrate(self, command: object) -> None: ...
        def group(self, command: object) -> None: ...

    async def run_rounds() -> tuple[list[float], list[float]]:
        gateway = Gateway(GatewayConfig(), NoBus(), StatusBoard("tcp_gateway", "bench"))
        for i in range(clients):
            state = HeadsetState(f"h{i:03d}")
            frame = RigidTransform.from_yaw(0.1 * i, [i % 10 * 2.0, i // 10 * 2.0, 0.0])
            gateway.on_transform(
                site_transform_message(state.headset_id, frame, stamp_s=0.0, slam_session_id="s1")
            )
            state.site_to_headset = frame
            conn = Connection(Sink(), gateway.config)  # type: ignore[arg-type]
            conn.state = state
            gateway.connections[state.headset_id] = conn
        ours, baseline = [], []
        for _ in range(rounds):
            now = time.time()
            for conn in gateway.connections.values():  # fresh wearer poses, walking
                assert conn.state is not None
                conn.state.poses.clear()
                for k in range(30):
                    conn.state.add_pose(now - 0.3 + k * 0.01, (k * 0.014, 0.0, 1.6), (0.0, 0.0, 0.0, 1.0))
            tracks = _tracks(now, targets)
            started = time.perf_counter()
            gateway.broadcast(tracks, now)
            ours.append((time.perf_counter() - started) * 1e3)
            started = time.perf_counter()
            payload = encode(tracks)  # a relay: the track list's bytes, framed for every headset
            for conn in gateway.connections.values():
                conn.transport.write(HEADER.pack(len(payload)) + payload)
            baseline.append((time.perf_counter() - started) * 1e3)
        return ours, baseline

    ours, baseline = asyncio.run(run_rounds())
    return {
        "clients": clients,
        "targets": targets,
        "broadcast_p50_ms": round(float(np.percentile(ours, 50)), 3),
        "broadcast_p90_ms": round(float(np.percentile(ours, 90)), 3),
        "baseline_relay_p50_ms": round(float(np.percentile(baseline, 50)), 3),
    }


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="arcas bench gateway", description=__doc__)
    parser.add_argument("--clients", type=int, default=100)
    parser.add_argument("--duration", type=float, default=60.0, help="seconds of track lists")
    parser.add_argument("--rate", type=float, default=20.0, help="track lists per second")
    parser.add_argument("--targets", type=int, default=10, help="objects per track list")
    parser.add_argument(
        "--gateways", type=int, default=1, help="gateway processes sharing the port (SO_REUSEPORT)"
    )
    parser.add_argument(
        "--broadcast-only", action="store_true", help="time the hazard work alone, in one process, no sockets"
    )
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    if args.broadcast_only:
        result = broadcast_only(args.clients, args.targets)
    else:
        result = run(args.clients, args.duration, args.rate, args.targets, args.gateways)
    if args.json:
        print(json.dumps(result))
    else:
        print(" ".join(f"{k}={v}" for k, v in result.items()))
    return 0
