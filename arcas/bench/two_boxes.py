"""``arcas bench e2e --two-boxes``: the stages on two edge boxes, joined by routers over a lossy link.

Box A (its own router): the simulator as a VLP-16 over UDP, lidar_ingest, detector. Box B (its own
router, linked to A's): tracker, calibration, multi_headset_sync, tcp_gateway, and a headset. The
boxes are network namespaces joined by an emulated link (``arcas.testbed``: 5 ms ± 1 ms each way, 1 %
of packets lost). Reported:

- e2e p50/p90 across the link: from a revolution's last packet (the start of the next revolution, in
  the detections' stamps) to the headset reading the hazards frame of that revolution's tracks;
- as the baseline, in the same run: one-byte TCP round trips over the same link (two one-way delays);
- then the link is cut for ``--cut`` seconds and healed: how long until the headset's frames say
  ``stale``, how long after the heal until they carry fresh LiDAR data, whether any service died, and
  the data age after the heal against before the cut (nothing left queued: no backlog replayed).

Both boxes cap TCP's retransmission backoff at 1 s (``net.ipv4.tcp_rto_max_ms``, Linux ≥ 6.15): after
a cut, a link's TCP otherwise waits up to its doubled timeout (3 s and more) before it sends again.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import zenoh

from arcas.testbed import ADDRESS, TwoBoxes, why_not_available

SITE = "twoboxes"
ROUTER = "tcp/127.0.0.1:7447"
GATEWAY_PORT = 7800
UDP_PORT = 2368
A_SERVICES = ("lidar_ingest", "detector")
B_SERVICES = ("tracker", "calibration", "multi_headset_sync", "hazards", "tcp_gateway")


def _probe(out: Path, duration_s: float) -> None:
    """In box B: a standing headset and a detections listener, one JSON line per event."""
    from services.tcp_gateway.client import HeadsetClient
    from shared.bus import BusSettings, open_bus
    from shared.schemas import DetectionList, decode
    from shared.topics import Topics

    lines = out.open("w", buffering=1)

    def on_hazards(message: dict) -> None:
        row = {"k": "frame", "t": time.time(), "ts": message["track_stamp"], "stale": message.get("stale")}
        lines.write(json.dumps(row | {"age": message.get("data_age_s")}) + "\n")

    def on_detections(sample: zenoh.Sample) -> None:
        stamp = decode(sample.payload.to_bytes(), DetectionList).stamp_s
        lines.write(json.dumps({"k": "det", "t": time.time(), "stamp": stamp}) + "\n")

    async def headset() -> None:
        client = HeadsetClient(
            "probe",
            lambda t: (np.array([2.0, -4.0, 1.6]), np.pi / 2),
            on_hazards=on_hazards,
            keep_latency=False,
        )
        started = time.monotonic()
        while time.monotonic() - started < duration_s:
            try:
                await client.connect("127.0.0.1", GATEWAY_PORT)
                while not client.stats.closed and time.monotonic() - started < duration_s:
                    await asyncio.sleep(0.1)
                await client.close()
            except OSError:
                await asyncio.sleep(0.3)

    with open_bus(BusSettings(site=SITE, connect=[ROUTER])) as bus:
        sub = bus.session.declare_subscriber(Topics(SITE).detections("vlp16"), on_detections)
        asyncio.run(headset())
        sub.undeclare()
    lines.close()


_ECHO_SERVER = """
import socket
server = socket.create_server(("{host}", 5000))
conn, _ = server.accept()
while data := conn.recv(64):
    conn.sendall(data)
"""
_ECHO_CLIENT = """
import json, socket, time
conn = socket.create_connection(("{host}", 5000), timeout=10)
conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
rtts = []
for _ in range(300):
    t = time.perf_counter()
    conn.sendall(b"x")
    conn.recv(64)
    rtts.append((time.perf_counter() - t) * 1e3)
print(json.dumps(rtts))
"""


def link_round_trips(boxes: TwoBoxes) -> list[float]:
    """The baseline: 300 one-byte TCP round trips A -> B -> A over the same link, in ms."""
    server = subprocess.Popen(
        boxes.command("b", [sys.executable, "-c", _ECHO_SERVER.format(host=ADDRESS["b"])])
    )
    try:
        time.sleep(0.5)
        done = subprocess.run(
            boxes.command("a", [sys.executable, "-c", _ECHO_CLIENT.format(host=ADDRESS["b"])]),
            capture_output=True,
            text=True,
            timeout=60,
        )
        return list(json.loads(done.stdout)) if done.returncode == 0 else []
    finally:
        server.kill()
        server.wait()


def _pct(values: Sequence[float], q: float) -> float | None:
    return round(float(np.percentile(values, q)), 3) if len(values) else None


def analyse(rows: list[dict], measure: tuple[float, float], cut_s: float, heal_s: float) -> dict[str, object]:
    """The figures, from the probe's lines: e2e in the window, then the cut and heal."""
    starts = np.array(sorted({r["stamp"] for r in rows if r["k"] == "det"}))
    frames = [r for r in rows if r["k"] == "frame"]
    first_read: dict[float, float] = {}
    for r in frames:
        if not r["stale"]:
            first_read.setdefault(r["ts"], r["t"])
    e2e = []
    for track_stamp, read_at in first_read.items():
        k = int(np.searchsorted(starts, track_stamp, side="right")) - 1
        if 0 <= k < len(starts) - 1 and measure[0] <= starts[k + 1] < measure[1]:
            e2e.append((read_at - starts[k + 1]) * 1e3)  # the next revolution starts where this one ended
    stale_at = next((r["t"] for r in frames if r["t"] > cut_s and r["stale"]), None)
    fresh_at = next((r["t"] for r in frames if r["t"] > heal_s and not r["stale"]), None)
    before = [r["age"] for r in frames if measure[0] <= r["t"] < cut_s and not r["stale"] and r["age"]]
    after = [r["age"] for r in frames if heal_s + 2.0 <= r["t"] and not r["stale"] and r["age"]]
    return {
        "e2e_p50_ms": _pct(e2e, 50),
        "e2e_p90_ms": _pct(e2e, 90),
        "revolutions_timed": len(e2e),
        "stale_after_cut_s": None if stale_at is None else round(stale_at - cut_s, 3),
        "fresh_after_heal_s": None if fresh_at is None else round(fresh_at - heal_s, 3),
        "data_age_before_cut_p50_s": _pct(before, 50),
        "data_age_after_heal_p50_s": _pct(after, 50),
    }


def run(duration_s: float = 20.0, cut_s: float = 5.0, after_s: float = 6.0) -> dict[str, object]:
    reason = why_not_available()
    if reason is not None:
        raise SystemExit(f"arcas bench e2e --two-boxes: {reason}")
    tmp = Path(tempfile.mkdtemp(prefix="arcas-two-boxes-"))
    py = [sys.executable, "-m"]
    common = ["--bus.site", SITE, "--bus.connect", ROUTER, "--log-level", "WARNING", "--instance", "0"]
    procs: dict[str, subprocess.Popen[bytes]] = {}
    with TwoBoxes() as boxes:
        logs = (tmp / "processes.log").open("wb")

        def start(box: str, name: str, argv: list[str], env: dict[str, str] | None = None) -> None:
            command = boxes.command(box, ["env", *(f"{k}={v}" for k, v in (env or {}).items()), *argv])
            procs[name] = subprocess.Popen(
                command, stdout=logs, stderr=subprocess.STDOUT, start_new_session=True
            )

        try:
            rtts = link_round_trips(boxes)
            for box in ("a", "b"):
                subprocess.run(
                    boxes.command(box, ["sysctl", "-qw", "net.ipv4.tcp_rto_max_ms=1000"]), capture_output=True
                )
            start(
                "a",
                "router_a",
                [*py, "arcas", "router", "--listen", ROUTER, "--listen", f"tcp/{ADDRESS['a']}:7447"],
            )
            time.sleep(1.0)
            start(
                "b",
                "router_b",
                [*py, "arcas", "router", "--listen", ROUTER, "--connect", f"tcp/{ADDRESS['a']}:7447"],
            )
            sensors = json.dumps([{"id": "vlp16", "source": f"udp://127.0.0.1:{UDP_PORT}"}])
            start(
                "a",
                "lidar_ingest",
                [*py, "services.lidar_ingest", *common],
                {"ARCAS_LIDAR_INGEST__SENSORS": sensors},
            )
            start("a", "detector", [*py, "services.detector", *common, "--learn-s", "2"])
            start("b", "tracker", [*py, "services.tracker", *common])
            start("b", "calibration", [*py, "services.calibration", *common])
            start("b", "multi_headset_sync", [*py, "services.multi_headset_sync", *common])
            start("b", "hazards", [*py, "services.hazards", *common])
            gateway = [
                "--port",
                str(GATEWAY_PORT),
                "--host",
                "127.0.0.1",
                "--open-access",
                "--allow-plaintext",
            ]
            start("b", "tcp_gateway", [*py, "services.tcp_gateway", *common, *gateway])
            time.sleep(3.0)  # the services connect; the warm-up below waits for data
            warmup_s = 15.0
            total_s = warmup_s + duration_s + cut_s + after_s
            start(
                "a",
                "simulator",
                [*py, "arcas", "sim", "ped_scooter", "--udp", f"127.0.0.1:{UDP_PORT}", "--loop"],
            )
            probe_out = tmp / "probe.jsonl"
            start(
                "b",
                "probe",
                [*py, "arcas.bench.two_boxes", "--probe", str(probe_out), "--duration", str(total_s)],
            )
            t0 = time.time()
            measure = (t0 + warmup_s, t0 + warmup_s + duration_s)
            time.sleep(max(0.0, measure[1] - time.time()))
            cut_at = time.time()
            boxes.cut()
            time.sleep(cut_s)
            heal_at = time.time()
            boxes.heal()
            time.sleep(after_s)
            died = sorted(n for n, p in procs.items() if n != "probe" and p.poll() is not None)
            procs["probe"].wait(30)
        finally:
            for proc in procs.values():
                if proc.poll() is None:
                    proc.send_signal(signal.SIGTERM)
            for proc in procs.values():
                try:
                    proc.wait(10)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
            logs.close()
    rows = [json.loads(line) for line in probe_out.read_text().splitlines() if line.strip()]
    result = analyse(rows, measure, cut_at, heal_at)
    return {
        **result,
        "link_rtt_p50_ms": _pct(rtts, 50),
        "link_rtt_p90_ms": _pct(rtts, 90),
        "duration_s": duration_s,
        "cut_s": cut_s,
        "link": {"delay_ms": boxes.delay_ms, "jitter_ms": boxes.jitter_ms, "loss": boxes.loss},
        "services_died": died,
        "log": str(tmp / "processes.log"),
    }


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="arcas bench e2e --two-boxes", description=__doc__)
    parser.add_argument("--duration", type=float, default=20.0, help="seconds measured before the cut")
    parser.add_argument("--cut", type=float, default=5.0, help="seconds the link is cut")
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--probe", type=Path, help=argparse.SUPPRESS)  # the probe, inside box B
    args = parser.parse_args(argv)
    if args.probe is not None:
        _probe(args.probe, args.duration)
        return 0
    result = run(args.duration, args.cut)
    print(json.dumps(result) if args.json else " ".join(f"{k}={v}" for k, v in result.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
