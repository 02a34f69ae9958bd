"""UDP loopback -> lidar_ingest (its own process) -> Zenoh router -> this process.

A sender process paces a synthetic dual-return VLP-16 at ``--rate`` packets/s (1508 = 600 rpm dual) with
device clocks set to the send time, as a GPS-synchronised sensor would. We count the packets that arrive
in PacketBatch messages and time each cloud: from the moment the packet that completes a revolution
left the sender to the moment its cloud arrived here (the packet that straddles the 0° cut, which is
the one the assembler emits on).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import zenoh

from arcas.loopback import free_port, zenoh_config
from shared.bus import BusSettings, open_bus
from shared.schemas import PacketBatch, PointCloud, decode
from shared.topics import Topics
from shared.velodyne import MODELS, ReturnModeByte
from shared.velodyne.encode import RotatingSensor

SITE = "bench"
SENSOR = "bench"


def _sensor(rate: float) -> RotatingSensor:
    """A 600 rpm VLP-16, in dual-return mode when the rate is above the single-return 754 packets/s."""
    model = MODELS["VLP-16"]
    dual = rate > 1.5 / model.packet_period_s
    return RotatingSensor(
        model, rpm=600.0, return_mode=ReturnModeByte.DUAL if dual else ReturnModeByte.STRONGEST
    )


def _send(port: int, rate: float, duration_s: float, start_s: float, out_path: str) -> None:
    """Sender process: pace packets, record when each revolution-completing packet left."""
    sensor = _sensor(rate)
    # Paced by the sensor's own packet period (1507 packets/s in dual mode), not 1/rate: the device
    # clock then keeps the send time, over a 10-minute run as over a minute.
    period = sensor.packet_period_s
    count = int(duration_s / period)
    rng = np.random.default_rng(0)
    walls = rng.uniform(5.0, 40.0, size=(64, 12, 32))
    # most firings see one surface (both returns the same echo); 5% see a second one behind it
    behind = walls + np.where(rng.random(walls.shape) < 0.05, rng.uniform(1.0, 5.0, walls.shape), 0.0)
    # Made as they are sent: made all first, a long run's packets would be due (and old) at once.
    packets = sensor.packets(
        lambda i, az: behind[i % 64], start_s, count, strongest_range_m=lambda i, az: walls[i % 64]
    )
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4 << 20)
    straddle_sent: list[tuple[float, float]] = []
    cols = 6 if sensor.dual else 12
    # Send whatever is due, then sleep: a spinning sender would take one of the two cores from the
    # service under test (a real sensor costs the host nothing).
    i = 0
    while i < count:
        now = time.time()
        while i < count and start_s + i * period <= now:
            t_device, payload = next(packets)
            sock.sendto(payload, ("127.0.0.1", port))
            az = sensor.block_azimuths_deg(i) * 100
            sweep = (az[-1] - az[0]) % 36000
            if az[0] + sweep + sweep / (cols - 1) >= 36000:
                straddle_sent.append((t_device, time.time()))
            i += 1
        time.sleep(0.0003)
    sock.close()
    Path(out_path).write_text(json.dumps({"sent": count, "rate": 1.0 / period, "straddles": straddle_sent}))


def run(rate: float, duration_s: float) -> dict[str, object]:
    router_endpoint = f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}"
    udp_port = free_port(socket.SOCK_DGRAM)
    router = zenoh.open(zenoh_config("router", router_endpoint))
    sensors = json.dumps([{"id": SENSOR, "source": f"udp://127.0.0.1:{udp_port}"}])
    service = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "services.lidar_ingest",
            "--bus.site",
            SITE,
            "--bus.connect",
            router_endpoint,
            "--instance",
            "bench",
            "--log-level",
            "WARNING",
        ],
        env={**os.environ, "ARCAS_LIDAR_INGEST__SENSORS": sensors},
        start_new_session=True,
    )
    topics = Topics(SITE)
    lock = threading.Lock()
    # Counted and stamped as they arrive: kept whole, a 10-minute run's payloads were gigabytes and
    # the receiver, not the service, became what was measured.
    received = [0]
    clouds: list[tuple[float, float]] = []  # (arrived, end stamp)
    try:
        with open_bus(BusSettings(site=SITE, connect=[router_endpoint])) as bus:

            def on_packets(sample: zenoh.Sample) -> None:
                count = len(decode(sample.payload.to_bytes(), PacketBatch).payloads)
                with lock:
                    received[0] += count

            def on_cloud(sample: zenoh.Sample) -> None:
                arrived = time.time()
                end = decode(sample.payload.to_bytes(), PointCloud).end_stamp_s
                with lock:
                    clouds.append((arrived, end))

            subs = [
                bus.session.declare_subscriber(topics.lidar_packets(SENSOR), on_packets),
                bus.session.declare_subscriber(topics.lidar_cloud(SENSOR), on_cloud),
            ]
            deadline = time.monotonic() + 30
            while not bus.alive_keys(topics.alive("lidar_ingest", "bench"), 1.0):
                if time.monotonic() > deadline or service.poll() is not None:
                    raise SystemExit("lidar_ingest did not come up")
            time.sleep(1.0)  # let the first JIT-compiled decode load from cache before the clock starts
            with tempfile.TemporaryDirectory() as tmp:
                out_path = str(Path(tmp) / "sent.json")
                sender = mp.get_context("spawn").Process(
                    target=_send, args=(udp_port, rate, duration_s, time.time() + 2.0, out_path)
                )
                sender.start()
                sender.join()
                sent_info = json.loads(Path(out_path).read_text())
            time.sleep(1.5)
            status = bus.get_json(topics.status("lidar_ingest", "bench"), 2.0)
            for sub in subs:
                sub.undeclare()
    finally:
        service.send_signal(signal.SIGTERM)
        try:
            service.wait(10)
        except subprocess.TimeoutExpired:
            os.killpg(service.pid, signal.SIGKILL)
        router.close()

    straddles = np.asarray(sent_info["straddles"])  # (device time, wall time sent)
    latencies = []
    for arrived, end_stamp in clouds:
        k = int(np.argmin(np.abs(straddles[:, 0] - end_stamp))) if len(straddles) else -1
        if k >= 0 and abs(straddles[k, 0] - end_stamp) < 0.01:
            latencies.append((arrived - straddles[k, 1]) * 1e3)
    state = status[0][1]["state"]["sensors"][SENSOR] if status else {}
    lat = np.asarray(latencies)
    return {
        "rate": round(sent_info["rate"], 3),  # as paced: the sensor's own packet rate
        "duration_s": duration_s,
        "sent": sent_info["sent"],
        "received": received[0],
        "lost": sent_info["sent"] - received[0],
        "clouds": len(clouds),
        "clouds_timed": len(latencies),
        "publish_latency_ms": {
            "p50": round(float(np.percentile(lat, 50)), 3) if len(lat) else None,
            "p90": round(float(np.percentile(lat, 90)), 3) if len(lat) else None,
        },
        "kernel_drops": state.get("kernel_drops"),
        "rcvbuf_bytes": state.get("rcvbuf_bytes"),
        "service_publish_latency_ms": state.get("publish_latency_ms"),
        "service_stage_ms": state.get("stage_ms"),
    }


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="arcas bench ingest", description=__doc__)
    parser.add_argument("--rate", type=float, default=1508.0, help="packets/s (1508 = VLP-16 dual return)")
    parser.add_argument(
        "--dual", action="store_true", help="a VLP-16 in dual-return mode at its real rate (--rate 1508)"
    )
    parser.add_argument("--duration", type=float, default=60.0, help="seconds of sending")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    result = run(1508.0 if args.dual else args.rate, args.duration)
    if args.json:
        print(json.dumps(result))
    else:
        lat = result["publish_latency_ms"]
        assert isinstance(lat, dict)
        print(
            f"sent {result['sent']} received {result['received']} lost {result['lost']}; "
            f"last packet of a revolution -> its cloud here: p50 {lat['p50']} ms, p90 {lat['p90']} ms; "
            f"kernel drops {result['kernel_drops']}"
        )
    return 0 if result["lost"] == 0 else 1
