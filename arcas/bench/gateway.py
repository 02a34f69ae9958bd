"""``arcas bench gateway --clients 100 --duration 60``: hazards to 100 headsets under load, as processes.

A client process runs ``--clients`` reference headsets (72 Hz poses, pings, heartbeats) against a
tcp_gateway process and the hazards stage; this process is the bus side: a Zenoh router, a calibrated
transform per headset and a track list of ``--targets`` moving objects at ``--rate`` Hz, each stamped
when it is published. Two figures, each against a baseline in the same run, a plain relay of the
same track list bytes to the same number of sockets (no hazard work):

- ``p50_ms``: the gateway alone, from the hazards' arrival on the bus to the frame's write to the
  socket (the relay: from the track list's arrival to its write);
- ``path_p50_ms``: what the headsets see, from the track list's publication to a client reading the
  frame of that list (through the hazards stage, the router twice and the gateway; the relay's readers
  time the same from the list's stamp).

Disconnects, dropped frames (slow readers) and the gateway's resident memory are reported.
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
from arcas.progress import elapsed
from shared.bus import BusSettings, open_bus
from shared.schemas import Box, FrameTransform, Track, TrackList, TransformQuality
from shared.topics import Topics

SITE = "benchgw"


def _clients(port: int, n: int, duration_s: float, out_path: str, ca: str | None = None) -> None:
    """Client process: n reference headsets for duration_s, then what they saw (over TLS with ``ca``)."""
    from services.tcp_gateway.client import HeadsetClient

    def standing(i: int):
        spot = np.array([i % 10 * 2.0, i // 10 * 2.0, 1.6])
        return lambda t: (spot, 0.0)

    path_ms: dict[str, list[float]] = {}

    def timed(client: HeadsetClient) -> HeadsetClient:
        mine = path_ms[client.headset_id] = []
        last = [0.0]

        def on_hazards(message: dict) -> None:  # the first frame of each track list: publication -> here
            stamp = message["track_stamp"]
            if stamp > 0 and stamp != last[0] and not message["stale"]:
                last[0] = stamp
                mine.append((time.time() - stamp) * 1e3)

        client.on_hazards = on_hazards
        return client

    async def main() -> dict[str, object]:
        clients = [
            timed(
                HeadsetClient(
                    f"h{i:03d}",
                    standing(i),
                    seed=i,
                    convention="unity",
                    decode_items=False,
                    ca_file=None if ca is None else Path(ca),
                )
            )
            for i in range(n)
        ]
        for c in clients:
            await c.connect("127.0.0.1", port)
        await asyncio.sleep(duration_s)
        disconnects = sum(c.stats.closed for c in clients)
        path = np.concatenate([np.asarray(v) for v in path_ms.values()] or [np.zeros(0)])
        latencies = np.concatenate([np.asarray(c.stats.receive_latency_ms) for c in clients] or [np.zeros(0)])
        frames = sum(c.stats.hazard_frames for c in clients)
        for c in clients:
            await c.close()
        return {
            "disconnects": int(disconnects),
            "hazard_frames": int(frames),
            "client_receive_ms": _pcts(latencies),
            "path_ms": _pcts(path),
        }

    Path(out_path).write_text(json.dumps(asyncio.run(main())))


def _pcts(values: np.ndarray) -> dict[str, float | None]:
    if not len(values):
        return {"p50": None, "p90": None}
    return {
        "p50": round(float(np.percentile(values, 50)), 3),
        "p90": round(float(np.percentile(values, 90)), 3),
    }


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


def _readers(port: int, n: int, duration_s: float, out_path: str) -> None:
    """Baseline clients: n sockets that read each relayed track list and time it from its stamp."""
    import msgpack

    path: list[float] = []

    async def main() -> None:
        async def one() -> None:
            reader, writer = await asyncio.open_connection("127.0.0.1", port)
            with contextlib.suppress(TimeoutError, asyncio.IncompleteReadError):
                await asyncio.wait_for(_read_lists(reader, path, msgpack), duration_s)
            writer.close()

        await asyncio.gather(*(one() for _ in range(n)))

    asyncio.run(main())
    Path(out_path).write_text(json.dumps(_pcts(np.asarray(path))))


async def _read_lists(reader: asyncio.StreamReader, path: list[float], msgpack: object) -> None:
    while True:
        n = int.from_bytes(await reader.readexactly(4), "big")
        payload = await reader.readexactly(n)
        stamp = msgpack.unpackb(payload)["stamp_s"]  # type: ignore[attr-defined]
        path.append((time.time() - stamp) * 1e3)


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
    clients: int,
    duration_s: float,
    rate_hz: float,
    targets: int,
    gateways: int = 1,
    tls: bool = False,
    tls_engine: str = "sslsocket",
) -> dict[str, object]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    certs = Path(tempfile.mkdtemp(prefix="arcas-gw-")) / "certs"
    if tls:  # headsets over TLS 1.3, as on a street; otherwise plain TCP, as in the demo
        from arcas.certs import init

        init(certs, ["127.0.0.1"])
    transport = (
        [
            "--tls-cert",
            str(certs / "gateway.pem"),
            "--tls-key",
            str(certs / "gateway.key"),
            "--tls-engine",
            tls_engine,
        ]
        if tls
        else ["--allow-plaintext"]
    )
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
                "--open-access",
                *transport,
                "--max-connections-per-address",
                "1000",  # every simulated headset is on 127.0.0.1
                *(["--reuse-port"] if gateways > 1 else []),
                "--log-level",
                "WARNING",
            ],
            start_new_session=True,
        )
        for k in range(gateways)
    ]
    procs.append(
        subprocess.Popen(
            [sys.executable, "-m", "services.hazards", "--bus.site", SITE, "--bus.connect", endpoint,
             "--instance", "bench", "--log-level", "WARNING"],
            start_new_session=True,
        )
    )  # fmt: skip
    topics = Topics(SITE)
    result: dict[str, object] = {
        "clients": clients, "duration_s": duration_s, "rate_hz": rate_hz, "gateways": gateways, "tls": tls,
        **({"tls_engine": tls_engine} if tls else {}),
    }  # fmt: skip
    try:
        with open_bus(BusSettings(site=SITE, connect=[endpoint])) as bus:
            deadline = time.monotonic() + 30
            while len(bus.alive_keys(topics.alive("tcp_gateway", "*"), 1.0)) < gateways or not bus.alive_keys(
                topics.alive("hazards", "*"), 1.0
            ):
                if time.monotonic() > deadline or any(g.poll() is not None for g in procs):
                    raise SystemExit("tcp_gateway or hazards did not come up")
            transforms = bus.publishers(topics.headset_transform, FrameTransform, congestion="block")
            tracks_pub = bus.publisher(topics.tracks(), TrackList, express=True)
            with tempfile.TemporaryDirectory() as tmp:
                out_path = str(Path(tmp) / "clients.json")
                proc = mp.get_context("spawn").Process(
                    target=_clients,
                    args=(port, clients, duration_s + 3.0, out_path, str(certs / "ca.pem") if tls else None),
                )
                proc.start()
                time.sleep(2.0)  # clients connect
                for i in range(clients):
                    transforms.put((f"h{i:03d}",), _transform(f"h{i:03d}"))
                time.sleep(1.0)
                gws = [psutil.Process(g.pid) for g in procs[:gateways]]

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
                stage_status = bus.get_json(topics.status("hazards", "*"), 3.0)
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
                readers_path = str(Path(tmp) / "readers.json")
                readers = ctx.Process(
                    target=_readers, args=(relay_port, clients, relay_s + 1.5, readers_path)
                )
                readers.start()
                time.sleep(1.0)
                _publish_tracks(bus, tracks_pub, rate_hz, relay_s, targets)
                readers.join(30)
                relay_proc.join(30)
                relay_result = json.loads(Path(relay_path).read_text())
                readers_result = json.loads(Path(readers_path).read_text())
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
    stage_state = stage_status[0][1].get("state", {}) if stage_status else {}
    path = client_result["path_ms"]
    result.update(
        {
            "path_p50_ms": path["p50"],
            "path_p90_ms": path["p90"],
            "baseline_path_p50_ms": readers_result["p50"],
            "baseline_path_p90_ms": readers_result["p90"],
            "path_ratio_p50": round(path["p50"] / readers_result["p50"], 2)
            if path["p50"] and readers_result["p50"]
            else None,
            "p50_ms": latency.get("p50"),
            "p90_ms": latency.get("p90"),
            "baseline_relay_p50_ms": relay.get("p50"),
            "baseline_relay_p90_ms": relay.get("p90"),
            "ratio_p50": round(latency["p50"] / relay["p50"], 2)
            if latency.get("p50") and relay.get("p50")
            else None,
            "stages_ms": {
                "hazards_stage": stage_state.get("bus_to_published_ms"),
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


class Sink:
    """A socket that takes everything at once (and keeps it, if asked)."""

    def __init__(self, keep: bool = False) -> None:
        self.frames: list[bytes] | None = [] if keep else None

    def get_write_buffer_size(self) -> int:
        return 0

    def write(self, data: bytes) -> None:
        if self.frames is not None:
            self.frames.append(data)

    def get_extra_info(self, name: str) -> None:
        return None


class NoBus:
    """A gateway's bus side that publishes nowhere."""

    def pose(self, pose: object) -> None: ...
    def calibrate(self, command: object) -> None: ...
    def group(self, command: object) -> None: ...


def broadcast_only(clients: int, targets: int, rounds: int = 200) -> dict[str, object]:
    """The hazard work alone, one process, no sockets, per track list to ``clients`` headsets: the
    hazards stage's update, its ``SiteHazards`` through the codec, and the gateway's broadcast, timed
    against relaying the same track list's bytes to every headset. Beside it, what per-headset
    messages would cost instead: one ``HazardList`` built and encoded for every headset."""
    from services.calibration.core import site_transform_message
    from services.hazards.core import HazardStage
    from services.tcp_gateway.server import Connection, Gateway, GatewayConfig, HeadsetState
    from shared.alignment import RigidTransform
    from shared.bus import StatusBoard
    from shared.headset_protocol.protocol import HEADER
    from shared.schemas import HeadsetPose, SiteHazards, decode, encode, hazard_list

    async def run_rounds() -> dict[str, list[float]]:
        gateway = Gateway(GatewayConfig(), NoBus(), StatusBoard("tcp_gateway", "bench"))
        stage = HazardStage()
        for i in range(clients):
            state = HeadsetState(f"h{i:03d}")
            frame = RigidTransform.from_yaw(0.1 * i, [i % 10 * 2.0, i // 10 * 2.0, 0.0])
            transform = site_transform_message(state.headset_id, frame, stamp_s=0.0, slam_session_id="s1")
            gateway.on_transform(transform)
            stage.on_transform(transform)
            conn = Connection(Sink(), gateway.config)  # type: ignore[arg-type]
            conn.state = state
            gateway.connections[state.headset_id] = conn
        times: dict[str, list[float]] = {"ours": [], "baseline": [], "per_headset": []}
        for _ in range(rounds):
            now = time.time()
            for i in range(clients):  # fresh wearer poses, walking
                for k in range(30):
                    stage.on_pose(
                        HeadsetPose(
                            stamp_s=now - 0.3 + k * 0.01, frame_id=f"h{i:03d}", headset_id=f"h{i:03d}",
                            position_m=(k * 0.014, 0.0, 1.6), orientation_xyzw=(0.0, 0.0, 0.0, 1.0),
                            slam_session_id="s1", device_stamp_s=now,
                        )
                    )  # fmt: skip
            tracks = _tracks(now, targets)
            started = time.perf_counter()
            hazards = stage.update(tracks, now)
            assert hazards is not None
            gateway.on_hazards(decode(encode(hazards), SiteHazards), now)
            times["ours"].append((time.perf_counter() - started) * 1e3)
            started = time.perf_counter()
            payload = encode(tracks)  # a relay: the track list's bytes, framed for every headset
            for conn in gateway.connections.values():
                conn.transport.write(HEADER.pack(len(payload)) + payload)
            times["baseline"].append((time.perf_counter() - started) * 1e3)
            started = time.perf_counter()
            for headset_id in hazards.headset_ids:
                encode(hazard_list(hazards, headset_id))
            times["per_headset"].append((time.perf_counter() - started) * 1e3)
        return times

    times = asyncio.run(run_rounds())
    return {
        "clients": clients,
        "targets": targets,
        "broadcast_p50_ms": round(float(np.percentile(times["ours"], 50)), 3),
        "broadcast_p90_ms": round(float(np.percentile(times["ours"], 90)), 3),
        "baseline_relay_p50_ms": round(float(np.percentile(times["baseline"], 50)), 3),
        "per_headset_lists_p50_ms": round(float(np.percentile(times["per_headset"], 50)), 3),
        "per_headset_lists_p90_ms": round(float(np.percentile(times["per_headset"], 90)), 3),
    }


def _ratio(a: object, b: object) -> float | None:
    if isinstance(a, (int, float)) and isinstance(b, (int, float)) and b:
        return round(a / b, 2)
    return None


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
    parser.add_argument(
        "--tls",
        action="store_true",
        help="headsets over TLS 1.3, then the same over plain TCP for the ratio (the relay stays plain TCP)",
    )
    parser.add_argument(
        "--tls-engine",
        choices=("sslsocket", "asyncio"),
        default="sslsocket",
        help="the gateway's TLS transport (tls_engine setting)",
    )
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    if args.broadcast_only:
        result = broadcast_only(args.clients, args.targets)
    else:
        with elapsed(f"bench gateway, {args.duration:g} s measured{' twice' if args.tls else ''}", args.json):
            result = run(
                args.clients, args.duration, args.rate, args.targets, args.gateways, args.tls, args.tls_engine
            )
            if args.tls:  # the plain TCP figures of the same run, for the ratio
                plain = run(args.clients, args.duration, args.rate, args.targets, args.gateways)
                result["plain"] = {k: plain[k] for k in ("p50_ms", "p90_ms", "path_p50_ms", "path_p90_ms")}
                result["tls_over_plain_p50"] = _ratio(result["p50_ms"], plain["p50_ms"])
                result["tls_over_plain_p90"] = _ratio(result["p90_ms"], plain["p90_ms"])
    if args.json:
        print(json.dumps(result))
    else:
        print(" ".join(f"{k}={v}" for k, v in result.items()))
    return 0
