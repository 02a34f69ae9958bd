"""``arcas bench e2e --rate 10 --duration 30``: from a revolution's last packet to a headset's hazards frame.

Every stage is its own process, as in ``arcas up``: the simulator plays ``ped_scooter`` as a VLP-16
over UDP (``--rate`` 10 or 20 Hz), then lidar_ingest, detector, tracker, hazards and tcp_gateway, through one
Zenoh router; a reference headset, calibrated with a known transform, reads the hazards. The
simulator's packets carry their send time as the device clock (it paces them), so a cloud's
``end_stamp_s`` is when the revolution's last packet left. This process also listens to the clouds,
detections, tracks and hazards, which splits the time into stages: ingest (last packet → cloud on
the bus), detector (→ detections), tracker (→ tracks), gateway + transport (→ hazards frame read by
the headset: the hazards stage, the gateway and the sockets), and within it hazards (tracks → the
hazards stage's ``SiteHazards`` on the bus).

The baseline, in the same run, is a plain relay over the same path: the raw packet batches that
lidar_ingest puts on the bus, forwarded by a process that only frames them onto a TCP socket to a
reader here (UDP → ingest → bus → relay → TCP, no detection, tracking or hazard work).

``--secure``: the same on the secure bus (``arcas up --secure``): mutual TLS to the router and its
access control, every process with its own certificate (this one reads as ``operator`` and puts the
bench headset's calibration as ``calibration``; the relay reads as ``operator``).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import multiprocessing as mp
import os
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
import yaml
import zenoh

from arcas.loopback import free_port, stop_processes, zenoh_config
from arcas.progress import elapsed
from shared.bus import BusSettings, open_bus
from shared.bus import zenoh_config as bus_config
from shared.bus.settings import secure
from shared.schemas import DetectionList, PacketBatch, PointCloud, SiteHazards, TrackList, decode
from shared.topics import Topics

SITE = "benche2e"


def _scene_at(rate_hz: float, directory: Path) -> Path:
    """ped_scooter with its VLP-16 spinning at ``rate_hz`` revolutions per second."""
    from simulator.scene import load_scene

    scene = load_scene("ped_scooter")
    data = scene.model_dump(mode="json")
    data["sensors"][0]["rpm"] = 60.0 * rate_hz
    path = directory / "scene.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def _client_config(endpoint: str, certs: Path | None, who: str) -> zenoh.Config:
    if certs is None:
        return zenoh_config("client", endpoint)
    return bus_config(BusSettings(site=SITE, connect=[endpoint], **secure(certs, who)))


def _relay(endpoint: str, port: int, sensor: str, stop_after_s: float, certs: Path | None = None) -> None:
    """Baseline process: packet batches from the bus, framed onto one TCP socket."""
    conf = _client_config(endpoint, certs, "operator")
    server = socket.create_server(("127.0.0.1", port))
    conn, _ = server.accept()
    lock = threading.Lock()

    def forward(sample: zenoh.Sample) -> None:
        payload = sample.payload.to_bytes()
        with lock, contextlib.suppress(OSError):  # the reader leaves first at the end
            conn.sendall(struct.pack(">I", len(payload)) + payload)

    session = zenoh.open(conf)
    sub = session.declare_subscriber(Topics(SITE).lidar_packets(sensor), forward)
    time.sleep(stop_after_s)
    sub.undeclare()
    session.close()
    conn.close()
    server.close()


class ViewerProcess:
    """A viewer in a process of its own (its reading must not share this process's interpreter with the
    timing callbacks): ``target(*args, stop, on, messages, bytes)`` reads while ``on`` is set."""

    def __init__(self, target: Any, args: tuple[Any, ...], name: str) -> None:
        spawn = mp.get_context("spawn")  # not fork: this process runs the router's threads
        self.stop = spawn.Event()
        self.on = spawn.Event()
        self.on.set()
        self._messages, self._bytes = spawn.Value("q", 0), spawn.Value("q", 0)
        self.process = spawn.Process(
            target=target,
            args=(*args, self.stop, self.on, self._messages, self._bytes),
            name=name,
            daemon=True,
        )

    def start(self) -> None:
        self.process.start()

    def join(self, timeout_s: float) -> None:
        self.stop.set()
        self.process.join(timeout_s)
        if self.process.is_alive():
            self.process.kill()

    @property
    def messages(self) -> int:
        return int(self._messages.value)

    @property
    def bytes(self) -> int:
        return int(self._bytes.value)


class FoxgloveViewer(ViewerProcess):
    """A viewer as the Foxglove app is one: connects to the foxglove service, subscribes to every channel
    it advertises (the clouds too) while ``on`` is set, to nothing while clear, and reads what comes."""

    def __init__(self, port: int, clouds: bool = True) -> None:
        super().__init__(_view, (port, clouds), "foxglove-viewer")


def _view(port: int, clouds: bool, stop: Any, on: Any, messages: Any, received: Any) -> None:
    from websockets.sync.client import connect
    from websockets.typing import Subprotocol

    # The Foxglove app runs on someone's laptop, not on the edge box: here it takes only the CPU the
    # pipeline leaves, so what is measured is the service's cost, not the stand-in viewer's.
    os.nice(19)
    advertised: set[int] = set()
    subscribed: set[int] = set()
    for _ in range(100):
        try:
            with connect(
                f"ws://127.0.0.1:{port}", subprotocols=[Subprotocol("foxglove.sdk.v1")], max_size=None
            ) as ws:
                while not stop.is_set():
                    want = advertised if on.is_set() else set()
                    if want - subscribed:
                        subs = [{"id": c, "channelId": c} for c in want - subscribed]
                        ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                    if subscribed - want:
                        ws.send(
                            json.dumps({"op": "unsubscribe", "subscriptionIds": sorted(subscribed - want)})
                        )
                    subscribed = set(want)
                    try:
                        frame = ws.recv(timeout=0.1)
                    except TimeoutError:
                        continue
                    if isinstance(frame, str):
                        body = json.loads(frame)
                        if body.get("op") == "advertise":
                            advertised.update(
                                c["id"]
                                for c in body["channels"]
                                if clouds or not c["topic"].endswith("/cloud")
                            )
                    elif on.is_set():
                        messages.value += 1
                        received.value += len(frame)
            return
        except OSError:
            time.sleep(0.2)


class WebPage(ViewerProcess):
    """A browser with the web view open (niced: it stands for a laptop's browser): connected to the web
    service's WebSocket while ``on`` is set, looking at the wearer ``wearer`` (so the gateway observer
    runs too), reading whatever comes; the page closed while clear."""

    def __init__(self, port: int, wearer: str) -> None:
        super().__init__(_page, (port, wearer), "web-page")


def _page(port: int, wearer: str, stop: Any, on: Any, messages: Any, received: Any) -> None:
    from websockets.sync.client import connect

    os.nice(19)
    while not stop.is_set():
        if not on.wait(0.1):
            continue
        try:
            with connect(f"ws://127.0.0.1:{port}/ws", max_size=None, open_timeout=2) as ws:
                ws.send(json.dumps({"wearer": wearer}))
                while on.is_set() and not stop.is_set():
                    try:
                        frame = ws.recv(timeout=0.1)
                    except TimeoutError:
                        continue
                    messages.value += 1
                    received.value += len(frame)
        except OSError:
            time.sleep(0.2)


def run(
    rate_hz: float,
    duration_s: float,
    streams: int = 1,
    secure_bus: bool = False,
    foxglove: bool = False,
    viewer_clouds: bool = True,
    toggle_s: float | None = None,
    web: bool = False,
) -> dict[str, object]:
    """One run; ``foxglove`` or ``web``: that view's service and one viewer of it (``toggle_s``: the
    viewer on and off every so often, each revolution timed in the state it was in)."""
    from arcas.certs import init
    from arcas.paths import default_router_config
    from services.calibration.core import site_transform_message
    from services.tcp_gateway.client import HeadsetClient
    from shared.alignment import RigidTransform
    from shared.schemas import FrameTransform, TransformQuality

    tmp = Path(tempfile.mkdtemp(prefix="arcas-e2e-"))
    certs = None
    if secure_bus:
        certs = tmp / "certs"
        init(certs, ["127.0.0.1"])
    endpoint = f"{'tls' if certs else 'tcp'}/127.0.0.1:{free_port()}"
    udp_ports = [free_port(socket.SOCK_DGRAM) for _ in range(streams)]
    sensor_ids = ["vlp16", *(f"vlp16_{k}" for k in range(1, streams))]  # stream 0 is the one timed
    gw_port = free_port()
    relay_port = free_port()
    fox_port = free_port()
    web_port = free_port()
    viewer: ViewerProcess | None = None
    if foxglove:
        viewer = FoxgloveViewer(fox_port, viewer_clouds)
    elif web:
        viewer = WebPage(web_port, "bench")
    if certs is None:
        router = zenoh.open(zenoh_config("router", endpoint))
    else:
        secure_router = default_router_config(secure=True)
        router_settings = BusSettings(
            site=SITE,
            mode="router",
            listen=[endpoint],
            connect=[],
            config_file=secure_router,
            **secure(certs, "router"),
        )
        router = zenoh.open(bus_config(router_settings))
    topics = Topics(SITE)
    common = ["--bus.site", SITE, "--bus.connect", endpoint, "--instance", "e2e", "--log-level", "WARNING"]

    def identity(service: str) -> list[str]:
        return [
            arg
            for field, path in secure(certs, service).items()
            for arg in (f"--bus.{field.replace('_', '-')}", str(path))
        ]

    sources = zip(sensor_ids, udp_ports, strict=True)
    sensors = json.dumps([{"id": sid, "source": f"udp://127.0.0.1:{port}"} for sid, port in sources])
    stamps_by_sensor: dict[str, list[float]] = {sid: [] for sid in sensor_ids}
    procs: list[subprocess.Popen[bytes]] = []

    def start(argv: list[str], env: dict[str, str] | None = None) -> None:
        procs.append(subprocess.Popen(argv, env={**os.environ, **(env or {})}, start_new_session=True))

    clouds: dict[float, tuple[float, float]] = {}  # stamp -> (end_stamp, arrived)
    detections: dict[float, float] = {}
    tracks: list[tuple[float, float]] = []  # (track stamp, arrived)
    site_hazards: dict[float, float] = {}  # track stamp -> the stage's hazards arrived
    relay_latency: list[float] = []
    hazards: list[tuple[float, float]] = []  # (track stamp, read by the headset)
    lock = threading.Lock()
    try:
        py = [sys.executable, "-m"]
        start(
            [*py, "services.lidar_ingest", *common, *identity("lidar_ingest")],
            {"ARCAS_LIDAR_INGEST__SENSORS": sensors},
        )
        start([*py, "services.detector", *common, *identity("detector"), "--learn-s", "2"])
        start([*py, "services.tracker", *common, *identity("tracker")])
        start([*py, "services.hazards", *common, *identity("hazards")])
        start(
            [
                *py,
                "services.tcp_gateway",
                *common,
                *identity("tcp_gateway"),
                "--port",
                str(gw_port),
                "--host",
                "127.0.0.1",
                "--open-access",
                "--allow-plaintext",
            ]
        )
        if foxglove and viewer is not None:  # the live view and one Foxglove app showing everything
            start([*py, "services.foxglove", *common, *identity("foxglove"), "--port", str(fox_port)])
            viewer.start()
        if web and viewer is not None:  # the web service and one page on the bench wearer's view
            gateway = ["--gateway", f"127.0.0.1:{gw_port}"]
            start(
                [
                    *py,
                    "services.web",
                    *common,
                    *identity("web"),
                    "--listen",
                    f"127.0.0.1:{web_port}",
                    *gateway,
                ]
            )
            viewer.start()
        with (
            open_bus(BusSettings(site=SITE, connect=[endpoint], **secure(certs, "operator"))) as bus,
            open_bus(
                BusSettings(site=SITE, connect=[endpoint], **secure(certs, "calibration"))
            ) as calibration,
        ):
            deadline = time.monotonic() + 40
            for service in ("lidar_ingest", "detector", "tracker", "hazards", "tcp_gateway"):
                while not bus.alive_keys(topics.alive(service, "e2e"), 1.0):
                    if time.monotonic() > deadline:
                        raise SystemExit(f"{service} did not come up")

            def on_cloud(sample: zenoh.Sample) -> None:
                now = time.time()
                cloud = decode(sample.payload.to_bytes(), PointCloud)
                with lock:
                    if cloud.sensor_id == "vlp16":
                        clouds[round(cloud.stamp_s, 6)] = (cloud.end_stamp_s, now)
                    stamps_by_sensor.setdefault(cloud.sensor_id, []).append(cloud.end_stamp_s)

            def on_detections(sample: zenoh.Sample) -> None:
                now = time.time()
                dets = decode(sample.payload.to_bytes(), DetectionList)
                with lock:
                    detections[round(dets.stamp_s, 6)] = now

            def on_tracks(sample: zenoh.Sample) -> None:
                now = time.time()
                track_list = decode(sample.payload.to_bytes(), TrackList)
                if track_list.sensors == ["vlp16"]:  # the timed stream's updates only
                    with lock:
                        tracks.append((track_list.stamp_s, now))

            def on_site_hazards(sample: zenoh.Sample) -> None:
                now = time.time()
                message = decode(sample.payload.to_bytes(), SiteHazards)
                if not message.idle:
                    with lock:
                        site_hazards.setdefault(message.track_stamp_s, now)

            subs = [
                bus.session.declare_subscriber(topics.hazards(), on_site_hazards),
                bus.session.declare_subscriber(topics.lidar_cloud("*"), on_cloud),
                bus.session.declare_subscriber(topics.detections("vlp16"), on_detections),
                bus.session.declare_subscriber(topics.tracks(), on_tracks),
            ]
            relay = mp.get_context("spawn").Process(
                target=_relay, args=(endpoint, relay_port, "vlp16", duration_s + 12.0, certs)
            )
            relay.start()
            scene = _scene_at(rate_hz, tmp)
            for port in udp_ports:
                start(
                    [
                        *py,
                        "arcas",
                        "sim",
                        str(scene),
                        "--udp",
                        f"127.0.0.1:{port}",
                        "--duration",
                        str(duration_s + 30),  # one trial longer than the measurement: no loop restart in it
                    ]
                )

            async def headset_and_relay() -> None:
                # The wearer stands south of the crossing, facing it; site -> SLAM is the identity.
                client = HeadsetClient(
                    "bench",
                    lambda t: (np.array([2.0, -4.0, 1.6]), np.pi / 2),
                    convention="rh_zup",
                    slam_frame=RigidTransform.identity(),
                )

                def on_hazards(message: dict) -> None:
                    if message["items"]:  # a frame that carries an object of that revolution
                        with lock:
                            hazards.append((message["track_stamp"], time.time()))

                client.on_hazards = on_hazards
                client.keep_latency = False
                await client.connect("127.0.0.1", gw_port)
                quality = TransformQuality(rmse_m=0.0, samples=0, path_length_m=0.0, mode="4dof")
                calibration.publisher(topics.headset_transform("bench"), FrameTransform).put(
                    site_transform_message(
                        "bench",
                        RigidTransform.identity(),
                        stamp_s=time.time(),
                        slam_session_id="s1",
                        quality=quality,
                    )
                )
                for _ in range(50):
                    try:
                        reader, writer = await asyncio.open_connection("127.0.0.1", relay_port)
                        break
                    except OSError:
                        await asyncio.sleep(0.1)
                started = time.monotonic()
                while time.monotonic() - started < duration_s + 6.0:
                    try:
                        (n,) = struct.unpack(">I", await asyncio.wait_for(reader.readexactly(4), 1.0))
                        batch = decode(await reader.readexactly(n), PacketBatch)
                    except TimeoutError:
                        continue
                    now = time.time()
                    if time.monotonic() - started > 6.0:  # after the background is learned
                        relay_latency.append((now - float(batch.stamps_s[-1])) * 1e3)
                writer.close()
                await client.close()

            measure_from = time.time() + 6.0
            switches: list[tuple[float, bool]] = []  # (when, viewer on) for toggled windows
            if viewer is not None and toggle_s is not None:
                toggler = threading.Thread(
                    target=_toggle, args=(viewer, toggle_s, duration_s + 6.0, switches), daemon=True
                )
                toggler.start()
            asyncio.run(headset_and_relay())
            status = {
                s: bus.get_json(topics.status(s, "e2e"), 2.0)
                for s in ("lidar_ingest", "detector", "hazards", "tcp_gateway")
            }
            for sub in subs:
                sub.undeclare()
            relay.join(20)
    finally:
        if viewer is not None:
            viewer.join(5)
        stop_processes(procs)
        router.close()

    # Join the stages by stamp: a track list is stamped at its detections' mean firing time, so it
    # belongs to the last cloud that started before it.
    cloud_stamps = np.array(sorted(clouds))
    stages: dict[str, list[float]] = {
        "ingest": [],
        "detector": [],
        "tracker": [],
        "gateway_and_transport": [],
        "hazards": [],
    }
    total: list[float] = []
    timed: list[tuple[float, float]] = []  # (revolution's end, its total)
    tracks_at = dict(tracks)
    for track_stamp, read_at in hazards:
        k = int(np.searchsorted(cloud_stamps, track_stamp, side="right")) - 1
        if k < 0:
            continue
        stamp = float(cloud_stamps[k])
        end_stamp, cloud_at = clouds[stamp]
        window = measure_from <= end_stamp < measure_from + duration_s
        if not window or stamp not in detections or track_stamp not in tracks_at:
            continue
        stages["ingest"].append((cloud_at - end_stamp) * 1e3)
        stages["detector"].append((detections[stamp] - cloud_at) * 1e3)
        stages["tracker"].append((tracks_at[track_stamp] - detections[stamp]) * 1e3)
        stages["gateway_and_transport"].append((read_at - tracks_at[track_stamp]) * 1e3)
        if track_stamp in site_hazards:
            stages["hazards"].append((site_hazards[track_stamp] - tracks_at[track_stamp]) * 1e3)
        total.append((read_at - end_stamp) * 1e3)
        timed.append((end_stamp, total[-1]))

    def pct(values: list[float], q: float) -> float | None:
        return round(float(np.percentile(values, q)), 3) if values else None

    # A dropped revolution is a gap in a stream's cloud stamps within the measured window.
    def dropped_in(end_stamps: list[float]) -> int:
        window = np.array(sorted(e for e in end_stamps if measure_from <= e < measure_from + duration_s))
        gaps = np.diff(window) * rate_hz if len(window) > 1 else np.zeros(0)
        missing = int(np.sum(np.round(gaps[gaps > 1.5]) - 1))
        return max(missing, int(duration_s * rate_hz) - 1 - len(window))  # a stream that stalled at the end

    in_window = [e for e, _ in clouds.values() if measure_from <= e < measure_from + duration_s]
    dropped_per_stream = {sid: dropped_in(stamps) for sid, stamps in stamps_by_sensor.items()}
    dropped = sum(dropped_per_stream.values())
    ingest_state = (status["lidar_ingest"][0][1]["state"] if status["lidar_ingest"] else {}).get(
        "sensors", {}
    )
    windows = None
    if viewer is not None and toggle_s is not None:
        windows = {}
        for state in (True, False):
            values = [ms for end, ms in timed if _viewer_state(switches, end, settle_s=0.5) is state]
            windows["viewer_on" if state else "viewer_off"] = {
                "p50_ms": pct(values, 50),
                "p90_ms": pct(values, 90),
                "revolutions": len(values),
            }
    return {
        "secure": secure_bus,
        "toggled": windows,
        "foxglove": None
        if viewer is None or not foxglove
        else {"viewer_messages": viewer.messages, "viewer_bytes": viewer.bytes},
        "web": None
        if viewer is None or not web
        else {"page_messages": viewer.messages, "page_bytes": viewer.bytes},
        "rate_hz": rate_hz,
        "duration_s": duration_s,
        "p50_ms": pct(total, 50),
        "p90_ms": pct(total, 90),
        "baseline_p50_ms": pct(relay_latency, 50),
        "baseline_p90_ms": pct(relay_latency, 90),
        "stages": {name: {"p50": pct(v, 50), "p90": pct(v, 90)} for name, v in stages.items()},
        "revolutions_timed": len(total),
        "revolutions_in_window": len(in_window),
        "revolutions_dropped": dropped,
        "streams": streams,
        "revolutions_dropped_per_stream": dropped_per_stream,
        "detector_clouds_dropped": sum(
            (
                status["detector"][0][1]["state"].get("inbox_dropped", {}) if status["detector"] else {}
            ).values()
        ),
        "incomplete_revolutions": ingest_state.get("vlp16", {}).get("incomplete_revolutions"),
        # inside the last two stages, as each service times itself (ms): the hazards stage's update and
        # its bus arrival -> published; the gateway's bus arrival -> frame written
        "hazards_before_update_ms": _state(status, "hazards").get("before_update_ms"),
        "hazards_update_ms": _state(status, "hazards").get("update_ms"),
        "hazards_publish_ms": _state(status, "hazards").get("publish_ms"),
        "hazards_bus_to_published_ms": _state(status, "hazards").get("bus_to_published_ms"),
        "gateway_bus_to_socket_ms": _state(status, "tcp_gateway").get("hazard_latency_ms"),
        "gateway_bus_to_broadcast_ms": _state(status, "tcp_gateway").get("bus_to_broadcast_ms"),
        "gateway_broadcast_ms": _state(status, "tcp_gateway").get("broadcast_ms"),
    }


def _toggle(viewer: ViewerProcess, every_s: float, for_s: float, switches: list[tuple[float, bool]]) -> None:
    """The viewer on and off every ``every_s`` seconds, each switch noted with its time."""
    end, state = time.monotonic() + for_s, True
    while time.monotonic() < end:
        (viewer.on.set if state else viewer.on.clear)()
        switches.append((time.time(), state))
        time.sleep(every_s)
        state = not state


def _viewer_state(switches: list[tuple[float, bool]], at: float, settle_s: float) -> bool | None:
    """Whether the viewer was on at ``at``; None within ``settle_s`` of a switch (neither)."""
    state = None
    for when, on in switches:
        if when > at:
            break
        state = on if at - when >= settle_s else None
    return state


def with_and_without_foxglove(
    rate_hz: float, duration_s: float, pairs: int, secure_bus: bool, clouds: bool = True
) -> dict[str, object]:
    """Alternating runs without and with the foxglove service (and a viewer): the end-to-end p50 and p90
    of each, and the difference of their medians."""
    runs: dict[str, list[dict[str, object]]] = {"without": [], "with": []}
    for _ in range(pairs):
        runs["without"].append(run(rate_hz, duration_s, 1, secure_bus, foxglove=False))
        runs["with"].append(run(rate_hz, duration_s, 1, secure_bus, foxglove=True, viewer_clouds=clouds))
        seen = runs["with"][-1]["foxglove"]
        if not isinstance(seen, dict) or not seen["viewer_messages"]:
            raise SystemExit("arcas bench e2e: the Foxglove viewer received nothing: no cost was measured")

    def median(name: str, key: str) -> float | None:
        values = [float(r[key]) for r in runs[name] if r[key] is not None]  # type: ignore[arg-type]
        return round(float(np.median(values)), 3) if values else None

    out: dict[str, object] = {
        "rate_hz": rate_hz,
        "duration_s": duration_s,
        "pairs": pairs,
        "viewer_clouds": clouds,
    }
    for name in runs:
        out[f"p50_ms_{name}"] = median(name, "p50_ms")
        out[f"p90_ms_{name}"] = median(name, "p90_ms")
        out[f"runs_{name}"] = [
            {k: r[k] for k in ("p50_ms", "p90_ms", "stages", "revolutions_timed", "foxglove")}
            for r in runs[name]
        ]
    with_p50, without_p50 = out["p50_ms_with"], out["p50_ms_without"]
    if isinstance(with_p50, float) and isinstance(without_p50, float):
        out["foxglove_cost_p50_ms"] = round(with_p50 - without_p50, 3)
    return out


def _state(status: dict[str, list[tuple[str, dict]]], service: str) -> dict:
    replies = status.get(service) or []
    return replies[0][1].get("state", {}) if replies else {}


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if "--two-boxes" in argv:  # the stages on two edge boxes (network namespaces): its own options
        from arcas.bench import two_boxes

        return two_boxes.main([a for a in argv if a != "--two-boxes"])
    parser = argparse.ArgumentParser(prog="arcas bench e2e", description=__doc__)
    parser.add_argument("--rate", type=float, default=10.0, help="revolutions per second (10 or 20)")
    parser.add_argument("--duration", type=float, default=30.0, help="seconds measured, after a 6 s warm-up")
    parser.add_argument(
        "--streams", type=int, default=1, help="VLP-16 streams at once into one ingest, detector and tracker"
    )
    parser.add_argument(
        "--two-boxes",
        action="store_true",
        help="the stages on two edge boxes joined by a lossy link (root; see arcas.bench.two_boxes)",
    )
    parser.add_argument(
        "--secure",
        action="store_true",
        help="on the secure bus: mutual TLS and access control (arcas up --secure)",
    )
    parser.add_argument(
        "--foxglove",
        action="store_true",
        help="the cost of the live view: the run without the foxglove service, then with it and a viewer "
        "subscribed to every channel, --pairs times, alternating",
    )
    parser.add_argument(
        "--web",
        action="store_true",
        help="the cost of the web view: one run with the web service and a page on the wearer's view, the "
        "page opened and closed every --toggle S seconds (default 2)",
    )
    parser.add_argument("--pairs", type=int, default=1, help="with --foxglove: pairs of runs (default 1)")
    parser.add_argument(
        "--toggle",
        type=float,
        metavar="S",
        help="with --foxglove: one run with the service, its viewer subscribed and unsubscribed every S "
        "seconds; revolutions timed in each state (the machine's drift between runs cancels out)",
    )
    parser.add_argument(
        "--viewer-without-clouds",
        action="store_true",
        help="with --foxglove: the viewer subscribes to every channel but the clouds",
    )
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    with elapsed(f"bench e2e, {args.duration:g} s measured", args.json):
        if args.web:
            result = run(args.rate, args.duration, 1, args.secure, toggle_s=args.toggle or 2.0, web=True)
            page = result["web"]
            if not isinstance(page, dict) or not page["page_messages"]:
                raise SystemExit("arcas bench e2e: the page received nothing: no cost was measured")
        elif args.foxglove and args.toggle:
            result = run(
                args.rate, args.duration, 1, args.secure, True, not args.viewer_without_clouds, args.toggle
            )
        elif args.foxglove:
            result = with_and_without_foxglove(
                args.rate, args.duration, args.pairs, args.secure, not args.viewer_without_clouds
            )
        else:
            result = run(args.rate, args.duration, args.streams, args.secure)
    print(json.dumps(result) if args.json else " ".join(f"{k}={v}" for k, v in result.items()))
    return 0
