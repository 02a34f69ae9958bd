"""arcas bench capacity: its rendering, its player (packets at their times, each stamped with its send
time) and a short run of every stage as processes."""

from __future__ import annotations

import json
import socket
import struct
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from arcas.bench.capacity import PACKET_BYTES, STAMP_AT, _play, _render, revolution_ends
from arcas.loopback import free_port
from tests.conftest import Processes


@pytest.fixture(scope="module")
def one_second(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _render("busy", 1, 1.0, tmp_path_factory.mktemp("capacity"))


def test_a_rendered_stream_has_its_revolutions_ends_a_tenth_of_a_second_apart(one_second: Path) -> None:
    with np.load(one_second) as d:
        packets, t = d["packets"], d["t"]
    assert packets.shape[1] == PACKET_BYTES and len(t) == len(packets) and np.all(np.diff(t) > 0)
    ends = revolution_ends(packets, t)
    assert len(ends) in (9, 10)  # 10 revolutions in 1 s: the last may not have ended inside it
    np.testing.assert_allclose(np.diff(ends), 0.1, atol=0.002)


def test_the_player_sends_each_stream_at_its_times_stamped_with_its_send_time(one_second: Path) -> None:
    """Two streams, the second 50 ms behind: every packet arrives once, its device time (µs past the hour)
    within a few ms of when it was received, and the second stream's first packet 50 ms after the first's."""
    ports = [free_port(socket.SOCK_DGRAM) for _ in range(2)]
    socks = []
    for port in ports:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
        sock.bind(("127.0.0.1", port))
        sock.settimeout(0.5)
        socks.append(sock)
    got: list[list[tuple[float, float]]] = [[], []]  # (device time, received), µs past the hour / s

    def receive(k: int) -> None:
        while True:
            try:
                data = socks[k].recv(2048)
            except TimeoutError:
                return
            (stamp_us,) = struct.unpack_from("<I", data, STAMP_AT)
            got[k].append((stamp_us * 1e-6, time.time() % 3600.0))

    readers = [threading.Thread(target=receive, args=(k,)) for k in range(2)]
    for reader in readers:
        reader.start()
    t0 = time.time() + 0.3
    _play([("127.0.0.1", ports[0], str(one_second)), ("127.0.0.1", ports[1], str(one_second))], t0, 0.6, 0.05)
    for reader in readers:
        reader.join()
    for sock in socks:
        sock.close()
    with np.load(one_second) as d:
        t = d["t"]
    for k in range(2):
        stamps, received = np.array(got[k]).T
        expected = t[t + 0.05 * k <= 0.6]
        assert len(stamps) == len(expected)
        np.testing.assert_allclose(stamps, (t0 + 0.05 * k + expected) % 3600.0, atol=2e-6)
        late = (received - stamps + 1800.0) % 3600.0 - 1800.0
        assert np.median(late) < 0.005 and late.min() > -0.0005  # sent when due, never ahead of its stamp
    assert got[1][0][0] - got[0][0][0] == pytest.approx(0.05, abs=1e-5)


@pytest.mark.slow
def test_bench_capacity_runs_every_stage_with_a_detector_per_sensor(processes: Processes) -> None:
    argv = ["-m", "arcas", "bench", "capacity", "--sensors", "2", "--duration", "4", "--headsets", "3"]
    proc = processes.python(*argv, "--scene", "busy", "--json")
    out, _ = proc.communicate(timeout=240)
    assert proc.returncode == 0, out
    result = json.loads(out.strip().splitlines()[-1])
    assert result["sensors"] == 2 and set(result["per_stream"]) == {"vlp16_0", "vlp16_1"}
    assert result["revolutions_in"] >= 70  # 2 × 4 s at 10 Hz, less the window's edges
    assert result["revolutions_out"] >= 0.9 * result["revolutions_in"]
    assert result["dropped"] == sum(max(0, s["in"] - s["out"]) for s in result["per_stream"].values())
    assert 0 < result["e2e_p50_ms"] <= result["e2e_p90_ms"] and result["frames_timed"] > 100
    cpu = result["cpu_percent"]
    assert {"lidar_ingest", "detector_0", "detector_1", "tracker", "hazards", "tcp_gateway"} <= set(cpu)
    assert cpu["detector_0"] > 0 and cpu["detector_1"] > 0  # each sensor's clouds went to its own detector
