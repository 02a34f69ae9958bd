"""arcas record and arcas replay: MCAP files read back with the mcap library, cut files, killed recorders,
and a whole ``arcas up`` run recorded, replayed byte for byte and re-perceived from its packets."""

from __future__ import annotations

import json
import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from arcas.recording import ReadResult, Recorded, RecordingError, RecordingWriter, pace, read
from shared.bus import BusSettings, Inbox, open_bus
from shared.schemas import HeadsetPose, PointCloud, TrackList, decode, encode, zenoh_encoding_string
from shared.topics import Topics
from tests.conftest import Processes, free_port, wait_until
from tests.test_foxglove import cloud
from tests.test_gateway import tracks_at
from tests.test_hazards_stage import pose


def bus_samples(n: int = 60) -> list[Recorded]:
    """What a bus carries: poses, track lists, a cloud now and then, a status reply in JSON, raw bytes."""
    out: list[Recorded] = []
    t0 = 1_800_000_000.0
    for k in range(n):
        t = t0 + 0.05 * k
        ns = int(t * 1e9)
        message = [pose("w1", t, (0.1 * k, 0.0, 1.6)), tracks_at(t, [(1, (k * 0.1, 2.0, 0.9), (1.0, 0, 0))])][
            k % 2
        ]
        key = "arcas/rt/headsets/w1/pose" if k % 2 == 0 else "arcas/rt/tracks"
        out.append(Recorded(key, encode(message), zenoh_encoding_string(type(message)), ns, ns - 1000))
        if k % 10 == 0:
            c = cloud(2000, stamp=t)
            out.append(
                Recorded("arcas/rt/lidar/s1/cloud", encode(c), zenoh_encoding_string(PointCloud), ns, ns)
            )
            body = json.dumps({"service": "x", "k": k}).encode()
            out.append(Recorded("arcas/rt/status/x/0", body, "application/json", ns, ns))
            out.append(Recorded("elsewhere/raw", bytes([k]) * 7, "zenoh/bytes", ns, ns))
    return out


def write(path: Path, samples: list[Recorded], **options) -> RecordingWriter:
    with path.open("wb") as stream:
        writer = RecordingWriter(stream, **options)
        for s in samples:
            writer.add(s.key, s.payload, s.zenoh_encoding, s.log_time_ns, s.publish_time_ns)
        writer.close()
    return writer


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_a_recording_gives_back_every_message_byte_for_byte_in_order(
    tmp_path: Path, compression: str
) -> None:
    samples = bus_samples()
    path = tmp_path / "r.mcap"
    write(path, samples, compression=compression, chunk_size=64 * 1024)
    result = ReadResult()
    assert list(read(path, result)) == samples and not result.truncated
    # The mcap library's own reader: chunks compressed as asked, the channels as documented
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.chunk_indexes
    assert {c.compression for c in summary.chunk_indexes} == {"" if compression == "none" else compression}
    channels = {c.topic: c for c in summary.channels.values()}
    tracks = channels["arcas/rt/tracks"]
    assert tracks.message_encoding == "msgpack" and tracks.metadata["source"] == "zenoh"
    assert tracks.metadata["zenoh_encoding"] == zenoh_encoding_string(TrackList)
    assert summary.schemas[tracks.schema_id].name == "arcas.perception.TrackList"
    assert summary.schemas[tracks.schema_id].encoding == "jsonschema"
    assert channels["arcas/rt/status/x/0"].message_encoding == "json"
    assert channels["elsewhere/raw"].message_encoding == "zenoh/bytes"
    # and the Foxglove app's channels beside them
    for topic, schema in [
        ("/arcas/scene", "foxglove.SceneUpdate"),
        ("/tf", "foxglove.FrameTransforms"),
        ("/arcas/s1/cloud", "foxglove.PointCloud"),
    ]:
        assert summary.schemas[channels[topic].schema_id].name == schema, topic
        assert channels[topic].message_encoding == "protobuf"
    assert summary.statistics.channel_message_counts[channels["/arcas/scene"].id] == 30  # one per track list


def test_a_file_cut_anywhere_reads_up_to_its_last_complete_chunk(tmp_path: Path) -> None:
    samples = bus_samples(200)
    whole = tmp_path / "whole.mcap"
    write(whole, samples, chunk_size=32 * 1024)
    data = whole.read_bytes()
    got_before = 0
    for share in (0.2, 0.5, 0.8, 0.97, 0.999):
        cut = tmp_path / f"cut-{share}.mcap"
        cut.write_bytes(data[: int(len(data) * share)])
        result = ReadResult()
        got = list(read(cut, result))
        assert result.truncated and result.reason
        assert got == samples[: len(got)]  # a prefix, each message whole
        assert len(got) >= got_before and (share < 0.5 or len(got) > 0.3 * len(samples))
        got_before = len(got)


def test_a_file_that_is_not_mcap_gets_a_clear_error(tmp_path: Path, processes: Processes) -> None:
    bogus = tmp_path / "notes.mcap"
    bogus.write_text("a text file\n")
    with pytest.raises(RecordingError, match="is not an MCAP file"):
        list(read(bogus))
    proc = processes.python("-m", "arcas", "replay", str(bogus), "--connect", "tcp/127.0.0.1:1")
    out, _ = proc.communicate(timeout=30)
    assert proc.returncode != 0 and "is not an MCAP file" in out and "Traceback" not in out


def test_replay_paces_by_the_recorded_times_against_the_first_message() -> None:
    recorded = [Recorded("k", b"", "", int(t * 1e9), 0) for t in (10.0, 10.5, 10.5, 12.0)]
    slept: list[float] = []
    clock = [0.0]

    def sleep(s: float) -> None:
        slept.append(s)
        clock[0] += s

    import arcas.recording as recording

    real = recording.time.monotonic
    recording.time.monotonic = lambda: clock[0]  # type: ignore[assignment]
    try:
        assert len(list(pace(iter(recorded), 2.0, sleep))) == 4
        assert slept == pytest.approx([0.25, 0.75])  # 0.5 s and 1.5 s of recording at ×2
        slept.clear()
        assert len(list(pace(iter(recorded), 0.0, sleep))) == 4 and not slept
    finally:
        recording.time.monotonic = real  # type: ignore[assignment]


# ---- the commands as processes --------------------------------------------------------------------


def _poses_until(bus, topics: Topics, stop_after_s: float) -> list[bytes]:
    sent = []
    publisher = bus.publisher(topics.headset_pose("w1"), HeadsetPose)
    end = time.monotonic() + stop_after_s
    k = 0
    while time.monotonic() < end:
        message = pose("w1", time.time(), (0.01 * k, 0.0, 1.6))
        publisher.put(message)
        sent.append(encode(message))
        k += 1
        time.sleep(0.01)
    return sent


def test_ctrl_c_finishes_the_file_and_kill_9_leaves_it_readable(
    processes: Processes, router_endpoint: str, tmp_path: Path
) -> None:
    topics = Topics("rk")
    with open_bus(BusSettings(site="rk", connect=[router_endpoint])) as bus:
        for how, path in [("sigint", tmp_path / "clean.mcap"), ("kill", tmp_path / "killed.mcap")]:
            recorder = processes.python(
                "-m", "arcas", "record", "--out", str(path), "--connect", router_endpoint, "--site", "rk",
                "--flush-interval", "0.5",
            )  # fmt: skip
            assert wait_until(lambda p=path: p.exists() and p.stat().st_size > 0, 20.0)
            time.sleep(1.0)  # its subscription reaches the router
            sent = _poses_until(bus, topics, 3.0)
            if how == "sigint":
                recorder.send_signal(signal.SIGINT)
                out, _ = recorder.communicate(timeout=20)
                assert recorder.returncode == 0, out
                assert f"-> {path}" in out
                with path.open("rb") as f:
                    summary = make_reader(f).get_summary()
                assert summary is not None  # finished: summary and index written
                result = ReadResult()
                got = [m.payload for m in read(path, result)]
                assert got == sent and not result.truncated
            else:
                time.sleep(1.0)  # past a flush
                os.kill(recorder.pid, signal.SIGKILL)
                recorder.wait(10)
                result = ReadResult()
                got = [m.payload for m in read(path, result)]
                assert result.truncated  # no footer: cut
                assert got == sent[: len(got)] and len(got) >= 0.6 * len(sent)
                replay = processes.python(
                    "-m", "arcas", "replay", str(path), "--speed", "0", "--connect", router_endpoint,
                    "--site", "rk2",
                )  # fmt: skip
                out, _ = replay.communicate(timeout=60)
                assert replay.returncode == 0 and f"replayed {len(got)} messages" in out, out
                assert "cut short" in out


def test_a_replay_that_exits_at_once_reaches_a_slow_subscriber_whole(
    processes: Processes, router_endpoint: str, tmp_path: Path
) -> None:
    # 600 batch-sized messages (40 KB: over Zenoh's shared-memory threshold) replayed as fast as possible
    # to a subscriber that takes 2 ms each: the replay is gone long before the last is read. Sent from
    # shared memory, the ~400 still in flight when it exited were lost.
    n, t0 = 600, 1_800_000_000_000_000_000
    samples = [
        Recorded(
            "arcas/src/lidar/s1/packets", k.to_bytes(4, "little") + bytes(40_000), "zenoh/bytes", t0 + k, t0
        )
        for k in range(n)
    ]
    path = tmp_path / "burst.mcap"
    write(path, samples)
    seen: list[int] = []

    def slowly(sample) -> None:
        time.sleep(0.002)
        seen.append(int.from_bytes(sample.payload.to_bytes()[:4], "little"))

    with open_bus(BusSettings(site="burst", connect=[router_endpoint])) as bus:
        subscriber = bus.session.declare_subscriber("arcas/burst/lidar/s1/packets", slowly)
        time.sleep(0.5)
        replay = processes.python(
            "-m", "arcas", "replay", str(path), "--speed", "0", "--connect", router_endpoint,
            "--site", "burst",
        )  # fmt: skip
        out, _ = replay.communicate(timeout=60)
        assert replay.returncode == 0, out
        assert wait_until(lambda: len(seen) >= n, 20.0), f"{n - len(seen)} of {n} never arrived"
        subscriber.undeclare()
    assert seen == list(range(n))


def _collect(inbox: Inbox) -> list[tuple[str, bytes]]:
    out = []
    while (sample := inbox.get(0.5)) is not None:
        out.append((sample.key, sample.payload))
    return out


@pytest.mark.slow
def test_an_arcas_up_run_recorded_replays_byte_for_byte_and_its_packets_give_the_same_clouds(
    processes: Processes, router_endpoint: str, tmp_path: Path
) -> None:
    # 1. arcas up on the simulated scene, recording itself (--record)
    recording = tmp_path / "demo.mcap"
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    launcher = processes.python(
        "-m", "arcas", "up", "--listen", endpoint, "--site", "rec", "--state-dir", str(tmp_path / "state"),
        "--gateway-port", str(free_port()), "--foxglove-port", str(free_port()), "--view", "lines",
        "--record", str(recording), "--web-port", str(free_port()),
    )  # fmt: skip
    settings = BusSettings(site="rec", connect=[endpoint])
    assert wait_until(lambda: recording.exists() and recording.stat().st_size > 2_000_000, 60.0, 0.5)
    time.sleep(10.0)
    launcher.send_signal(signal.SIGINT)
    out, _ = launcher.communicate(timeout=60)
    assert launcher.returncode == 0 and "recording the bus into" in out, out
    del settings
    recorded = list(read(recording))
    keys = {m.key for m in recorded}
    assert {"arcas/rec/lidar/vlp16/packets", "arcas/rec/lidar/vlp16/cloud", "arcas/rec/tracks"} <= keys
    with recording.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    topics_in_file = {c.topic for c in summary.channels.values()}
    assert {"/arcas/scene", "/tf", "/arcas/vlp16/cloud"} <= topics_in_file

    with open_bus(BusSettings(site="copy", connect=[router_endpoint])) as bus:
        # 2. every message back on a second bus, on site "copy": same bytes, same order
        everything = Inbox()
        bus.subscribe("arcas/copy/**", everything, depth=1_000_000)
        time.sleep(0.5)
        replay = processes.python(
            "-m", "arcas", "replay", str(recording), "--speed", "0", "--connect", router_endpoint,
            "--site", "copy", "--json",
        )  # fmt: skip
        out, _ = replay.communicate(timeout=120)
        assert replay.returncode == 0, out
        assert json.loads(out.strip().splitlines()[-1])["messages"] == len(recorded)
        time.sleep(1.0)
        got = _collect(everything)
        want = [(m.key.replace("arcas/rec/", "arcas/copy/", 1), m.payload) for m in recorded]
        assert got == want

        # 3. its packets alone into lidar_ingest (source bus://) on site "again": the same clouds
        sensors = json.dumps([{"id": "vlp16", "source": "bus://"}])
        ingest = processes.python(
            "-m", "services.lidar_ingest", "--bus.site", "again", "--bus.connect", router_endpoint,
            env={"ARCAS_LIDAR_INGEST__SENSORS": sensors},
        )  # fmt: skip
        topics = Topics("again")
        assert wait_until(lambda: bool(bus.alive_keys(topics.alive("lidar_ingest", "*"), 1.0)), 30.0)
        clouds_inbox = Inbox()
        bus.subscribe(topics.lidar_cloud("vlp16"), clouds_inbox, depth=10_000)
        packets_inbox = Inbox()
        bus.subscribe(topics.lidar_packets("vlp16"), packets_inbox, depth=100_000)
        time.sleep(0.5)
        replay = processes.python(
            "-m", "arcas", "replay", str(recording), "--speed", "0", "--connect", router_endpoint,
            "--site", "again", "--keys", "arcas/*/lidar/*/packets",
        )  # fmt: skip
        out, _ = replay.communicate(timeout=120)
        assert replay.returncode == 0, out
        again = {}
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            sample = clouds_inbox.get(2.0)
            if sample is None:
                break
            c = decode(sample.payload, PointCloud)
            again[round(c.end_stamp_s, 6)] = c
        ingest.send_signal(signal.SIGTERM)
        ingest.communicate(timeout=20)
        assert _collect(packets_inbox) == [
            (topics.lidar_packets("vlp16"), m.payload) for m in recorded if m.key.endswith("/packets")
        ]  # the replayed batches only: the ingest did not publish them again
    originals = [decode(m.payload, PointCloud) for m in recorded if m.key.endswith("/cloud")]
    complete = [c for c in originals if c.complete]
    matched = [c for c in complete if round(c.end_stamp_s, 6) in again]
    assert len(complete) >= 50 and len(matched) >= len(complete) - 2
    for c in matched:
        twin = again[round(c.end_stamp_s, 6)]
        assert twin.complete and np.array_equal(twin.points, c.points), c.scan_index


# ---- arcas decode into files other tools open ------------------------------------------------------


def _decoded_scans(path: Path) -> list[np.ndarray]:
    from services.lidar_ingest.offline import decode_capture
    from services.lidar_ingest.pipeline import scan_points

    return [scan_points(scan) for scan in decode_capture(path)]


@pytest.mark.parametrize("fmt", ["pcd", "ply", "npy", "mcap"])
def test_decode_writes_a_file_per_revolution_that_independent_readers_read(
    fmt: str, processes: Processes, tmp_path: Path
) -> None:
    from tests.velodyne_data import capture

    source = capture("vlp16_rustlidar_example.pcap")
    proc = processes.python(
        "-m", "arcas", "decode", str(source), "--format", fmt, "--out", str(tmp_path), "--json"
    )
    out, _ = proc.communicate(timeout=120)
    assert proc.returncode == 0, out
    summary = json.loads(out.strip().splitlines()[-1])
    files = sorted(tmp_path.glob(f"scan_*.{fmt}"))
    expected = _decoded_scans(source)
    assert len(files) == summary["revolutions"] == len(expected) >= 2
    for path, want in list(zip(files, expected, strict=True))[:3]:
        if fmt == "pcd":
            from pypcd4 import PointCloud as Pcd

            pcd = Pcd.from_path(path)
            got = {name: pcd.numpy((name,))[:, 0] for name in ("x", "y", "z", "intensity", "ring", "time")}
        elif fmt == "ply":
            from plyfile import PlyData

            vertex = PlyData.read(str(path))["vertex"]
            got = {name: vertex[name] for name in ("x", "y", "z", "intensity", "ring", "time")}
        elif fmt == "npy":
            array = np.load(path)
            got = {name: array[name] for name in array.dtype.names}
            assert array.dtype == want.dtype and np.array_equal(array, want)
            got["time"] = array["time_s"]
        else:
            got = _mcap_cloud(path)
        for name in ("x", "y", "z", "intensity", "ring"):
            assert np.allclose(got[name], want[name]), (path.name, name)
        if "time" in got:
            assert np.allclose(got["time"], want["time_s"])


def _mcap_cloud(path: Path) -> dict[str, np.ndarray]:
    """The one PointCloud of a file, decoded with the schema the file carries."""
    import base64

    from services.foxglove.core import CLOUD_DTYPE
    from tests.foxglove_ws import decoder_of

    with path.open("rb") as f:
        [(schema, channel, message)] = list(make_reader(f).iter_messages())
    assert schema.name == "foxglove.PointCloud" and channel.message_encoding == "protobuf"
    decode_fn = decoder_of(
        {"encoding": "protobuf", "schemaName": schema.name, "schema": base64.b64encode(schema.data).decode()}
    )
    body = decode_fn(message.data)
    assert body["frame_id"] == "lidar/capture" and body["point_stride"] == CLOUD_DTYPE.itemsize
    data = np.frombuffer(base64.b64decode(body["data"]), CLOUD_DTYPE)
    return {name: data[name] for name in CLOUD_DTYPE.names}


def test_decode_into_one_mcap_holds_every_revolution_for_foxglove(
    processes: Processes, tmp_path: Path
) -> None:
    from tests.velodyne_data import capture

    source = capture("vlp16_rustlidar_example.pcap")
    target = tmp_path / "capture.mcap"
    proc = processes.python("-m", "arcas", "decode", str(source), "--format", "mcap", "--out", str(target))
    out, _ = proc.communicate(timeout=120)
    assert proc.returncode == 0, out
    with target.open("rb") as f:
        messages = list(make_reader(f).iter_messages())
    expected = _decoded_scans(source)
    assert len(messages) == len(expected)
    assert {c.topic for _, c, _ in messages} == {"/arcas/capture/cloud"}
    assert [m.log_time for _, _, m in messages] == sorted(m.log_time for _, _, m in messages)
