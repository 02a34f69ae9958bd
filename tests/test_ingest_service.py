"""lidar_ingest as a process: a capture sent over UDP loopback at its real rate arrives whole on the bus."""

from __future__ import annotations

import json
import signal
import socket
import time

from services.lidar_ingest.offline import data_packets
from shared.bus import BusSettings, Inbox, open_bus
from shared.schemas import PacketBatch, PointCloud, decode
from shared.topics import Topics
from tests.conftest import Processes, wait_until
from tests.velodyne_data import capture


def _udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _alive(settings: BusSettings, service: str) -> bool:
    with open_bus(settings) as bus:
        return bool(bus.alive_keys(Topics(settings.site).alive(service, "*"), 1.0))


def test_live_udp_capture_at_real_rate_arrives_on_the_bus(processes: Processes, router_endpoint: str) -> None:
    settings = BusSettings(site="ingest", connect=[router_endpoint])
    port = _udp_port()
    sensors = json.dumps([{"id": "front", "source": f"udp://127.0.0.1:{port}"}])
    proc = processes.python(
        "-m",
        "services.lidar_ingest",
        "--bus.site",
        "ingest",
        "--bus.connect",
        router_endpoint,
        "--instance",
        "u1",
        "--log-level",
        "WARNING",
        env={"ARCAS_LIDAR_INGEST__SENSORS": sensors},
    )
    assert wait_until(lambda: _alive(settings, "lidar_ingest"), 20.0), proc.poll()

    topics = Topics("ingest")
    inbox = Inbox()
    packets = data_packets(capture("vlp16_einride_strongest.pcap"))
    with open_bus(settings) as bus:
        bus.subscribe(topics.lidar_packets("front"), inbox, depth=10_000, name="packets")
        bus.subscribe(topics.lidar_cloud("front"), inbox, depth=1000, name="clouds")
        time.sleep(0.5)
        sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        period = 1 / 754.0
        started = time.perf_counter()
        for i, payload in enumerate(packets):  # the capture's own rate: 754 packets/s
            while time.perf_counter() < started + i * period:
                time.sleep(0.0002)
            sender.sendto(payload, ("127.0.0.1", port))
        sender.sendto(b"\x00" * 2000, ("127.0.0.1", port))  # an oversize datagram, refused and counted
        sender.close()

        received, clouds = 0, []
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and received < len(packets):
            sample = inbox.get(0.2)
            if sample is None:
                continue
            message = decode(sample.payload)
            if isinstance(message, PacketBatch):
                received += len(message.payloads)
            elif isinstance(message, PointCloud):
                clouds.append(message)
        while (sample := inbox.get(0.3)) is not None:
            message = decode(sample.payload)
            if isinstance(message, PointCloud):
                clouds.append(message)
        replies = bus.get_json(topics.status("lidar_ingest", "u1"), 2.0)

    assert received == len(packets)  # every packet sent arrived on the bus
    assert len(clouds) >= 12  # 1000 packets at 600 rpm are 13 revolutions
    assert all(c.sensor_id == "front" and c.model == "VLP-16" for c in clouds)
    full = [c for c in clouds if c.complete]
    assert len(full) >= 11 and all(15_000 < len(c.points) < 16_000 for c in full)
    status = replies[0][1]
    assert status["rejected"] == {"wrong_size": 1}
    sensor_state = status["state"]["sensors"]["front"]
    assert sensor_state["kernel_drops"] == 0 and sensor_state["rcvbuf_bytes"] >= 212_992
    assert set(sensor_state["publish_latency_ms"]) == {"p50", "p90"}

    proc.send_signal(signal.SIGTERM)
    assert proc.wait(10) == 0


def test_pcap_replay_source_publishes_clouds(processes: Processes, router_endpoint: str) -> None:
    settings = BusSettings(site="replay", connect=[router_endpoint])
    sensors = json.dumps(
        [
            {
                "id": "quirk",
                "model": "VLP-16",
                "source": f"pcap://{capture('vlp16_rustlidar_productid21.pcap')}",
                "speed": 0,
            }
        ]
    )
    inbox = Inbox()
    with open_bus(settings) as bus:
        bus.subscribe(Topics("replay").lidar_cloud("quirk"), inbox, depth=100)
        time.sleep(0.3)
        proc = processes.python(
            "-m",
            "services.lidar_ingest",
            "--bus.site",
            "replay",
            "--bus.connect",
            router_endpoint,
            "--instance",
            "r1",
            env={"ARCAS_LIDAR_INGEST__SENSORS": sensors},
        )
        clouds = []
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and len(clouds) < 2:
            sample = inbox.get(0.2)
            if sample is not None:
                clouds.append(decode(sample.payload, PointCloud))
    assert sum(len(c.points) for c in clouds) > 15_000
    proc.send_signal(signal.SIGTERM)
    out, _ = proc.communicate(timeout=10)
    assert proc.returncode == 0
    assert "decoding as VLP-16" in out  # the product-id warning reaches the log


def test_a_bad_sensor_config_is_refused_with_the_field_named(processes: Processes) -> None:
    sensors = json.dumps([{"id": "x", "source": "pcap:///no/such/file.pcap"}])
    proc = processes.python("-m", "services.lidar_ingest", env={"ARCAS_LIDAR_INGEST__SENSORS": sensors})
    out, _ = proc.communicate(timeout=30)
    assert proc.returncode == 2
    assert "sensors.0.source" in out and "does not exist" in out


def test_several_sensors_in_one_service_each_with_its_pose(
    processes: Processes, router_endpoint: str
) -> None:
    settings = BusSettings(site="multi", connect=[router_endpoint])
    sensors = json.dumps(
        [
            {
                "id": "north",
                "source": f"pcap://{capture('vlp16_einride_strongest.pcap')}",
                "speed": 0,
                "pose": {
                    "position_m": [10.0, 0.0, 3.0],
                    "orientation_xyzw": [0.0, 0.0, 0.7071068, 0.7071068],
                },
            },
            {
                "id": "south",
                "model": "VLP-32C",
                "source": f"pcap://{capture('vlp32c_nebula_strongest.pcap')}",
                "speed": 0,
            },
        ]
    )
    inbox = Inbox()
    with open_bus(settings) as bus:
        bus.subscribe(Topics("multi").lidar_cloud("*"), inbox, depth=200)
        time.sleep(0.3)
        proc = processes.python(
            "-m",
            "services.lidar_ingest",
            "--bus.site",
            "multi",
            "--bus.connect",
            router_endpoint,
            "--instance",
            "m1",
            env={"ARCAS_LIDAR_INGEST__SENSORS": sensors},
        )
        by_sensor: dict[str, list[PointCloud]] = {"north": [], "south": []}
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and (len(by_sensor["north"]) < 14 or len(by_sensor["south"]) < 6):
            sample = inbox.get(0.2)
            if sample is not None:
                cloud = decode(sample.payload, PointCloud)
                assert sample.key == Topics("multi").lidar_cloud(cloud.sensor_id)
                by_sensor[cloud.sensor_id].append(cloud)
    assert len(by_sensor["north"]) == 14 and len(by_sensor["south"]) == 6
    assert by_sensor["north"][0].sensor_pose.position_m == (10.0, 0.0, 3.0)
    assert by_sensor["north"][0].model == "VLP-16" and by_sensor["south"][0].model == "VLP-32C"
    assert by_sensor["south"][0].sensor_pose.position_m == (0.0, 0.0, 0.0)
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(10) == 0


def test_arcas_decode_writes_one_csv_per_revolution(processes: Processes, tmp_path) -> None:
    proc = processes.python(
        "-m", "arcas", "decode", str(capture("vlp16_nebula_dual.pcap")), "--out", str(tmp_path)
    )
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 0, out
    files = sorted(tmp_path.glob("scan_*.csv"))
    assert [f.name for f in files[:2]] == ["scan_0000.csv", "scan_0001.csv"]
    lines = [ln for ln in out.splitlines() if ln.startswith("scan_")]
    assert len(lines) == len(files) and "coverage=100.0%" in lines[0] and "complete" in lines[0]
    table = files[0].read_text().splitlines()
    assert table[0] == "x,y,z,intensity,ring,azimuth_deg,time_s,return_type"
    assert len(table) - 1 == int(lines[0].split("points=")[1].split()[0])
    _, _, _, _, ring, azimuth, _, kind = table[1].split(",")
    assert 0 <= int(ring) <= 15 and 0 <= float(azimuth) < 360 and int(kind) in (1, 2, 3)


def test_decode_benchmark_reports_both_decoders(processes: Processes) -> None:
    proc = processes.python("-m", "arcas", "bench", "decode", "--rounds", "1", "--json")
    out, _ = proc.communicate(timeout=120)
    assert proc.returncode == 0, out
    result = json.loads(out.strip().splitlines()[-1])
    assert {"packets_per_s", "baseline_packets_per_s", "ratio"} <= set(result)
    assert result["ratio"] == round(result["packets_per_s"] / result["baseline_packets_per_s"], 2)
