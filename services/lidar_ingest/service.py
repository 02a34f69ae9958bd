"""Bus adapter of lidar_ingest: one thread per sensor reads its source, feeds its pipeline and publishes
packet batches and one cloud per revolution."""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from services.lidar_ingest.clock import LiveClock
from services.lidar_ingest.pipeline import Output, SensorPipeline, batch_message, model_by_name, scan_to_cloud
from services.lidar_ingest.settings import LidarIngestSettings, SensorSettings
from services.lidar_ingest.sources import UdpSource, parse_source, replay
from shared.bus import RawSample
from shared.errors import SchemaError
from shared.schemas import PacketBatch, PointCloud, decode
from shared.service import Handler, ServiceContext, main_for
from shared.service.timings import Timings
from shared.velodyne import DATA_PACKET_BYTES, MODELS
from shared.velodyne.encode import RotatingSensor

NAME = "lidar_ingest"
log = logging.getLogger(__name__)

RETRY_AFTER_ERROR_S = 1.0
BUS_BACKLOG_BATCHES = 4096  # about 2 minutes of one VLP-16 at 32 packets a batch


def _timestamp_us(payload: bytes) -> int:
    return int.from_bytes(payload[1200:1204], "little")


class SensorRunner(threading.Thread):
    """Reads one sensor's source until the service stops."""

    def __init__(self, ctx: ServiceContext[LidarIngestSettings], sensor: SensorSettings) -> None:
        super().__init__(name=f"ingest-{sensor.id}", daemon=True)
        self.ctx = ctx
        self.sensor = sensor
        self.source = parse_source(sensor.source)
        self.latency_ms = Timings()
        self.stage_ms = {name: Timings() for name in ("assemble_decode", "build", "encode_put")}
        self.udp: UdpSource | None = None
        self._lost_counted = 0
        self.clock = LiveClock(
            sensor.clock, max_skew_s=sensor.max_clock_skew_s, confirm_packets=sensor.clock_confirm_packets
        )
        self.pipeline = SensorPipeline(
            sensor.id,
            model_by_name(sensor.model),
            self._reject,
            strict_product_id=sensor.strict_product_id,
            cut_azimuth_deg=sensor.cut_azimuth_deg,
            min_range_m=sensor.min_range_m,
            max_range_m=sensor.max_range_m,
            packets_per_batch=ctx.settings.packets_per_batch,
            max_revolution_s=sensor.max_revolution_s,
        )
        topics = ctx.bus.topics
        self.cloud_pub = ctx.bus.publisher(
            topics.lidar_cloud(sensor.id), PointCloud, congestion="block", priority="data_high", express=True
        )
        self.latest_cloud: bytes | None = None  # answered to those who pull (the foxglove view)
        ctx.bus.serve_latest(topics.lidar_latest(sensor.id), lambda: self.latest_cloud, PointCloud)
        self.packet_pub = ctx.bus.publisher(
            topics.lidar_packets(sensor.id), PacketBatch, congestion="block", priority="data_low"
        )
        if self.source.kind == "udp":  # bind now so a bad address fails at start, not in the thread
            self.udp = UdpSource(self.source.host, self.source.port, sensor.rcvbuf_bytes, sensor.sensor_ip)
        self.batches: queue.Queue[bytes] | None = None
        if self.source.kind == "bus":  # a replayed recording: its batches, in order, none dropped
            self.batches = queue.Queue(maxsize=BUS_BACKLOG_BATCHES)
            ctx.bus.subscribe_direct(
                topics.lidar_packets(sensor.id), self._on_batch, PacketBatch.wire_limits.max_bytes
            )

    def _on_batch(self, sample: RawSample) -> None:
        assert self.batches is not None
        try:
            self.batches.put(sample.payload, timeout=1.0)  # back-pressure on the replay, not a drop
        except queue.Full:
            self._reject("backlog_full", "packet batch dropped: the decoder fell behind the replay")

    def _reject(self, reason: str, detail: str = "") -> None:
        self.ctx.board.reject(reason, f"{self.sensor.id}: {detail}")

    def _publish(self, out: Output, trigger_recv_s: float | None) -> None:
        model = self.pipeline.model
        republish = self.ctx.settings.publish_packets and self.batches is None  # bus: they are on it already
        if out.batch is not None and republish and model is not None:
            self.packet_pub.put(batch_message(self.sensor.id, model, *out.batch))
            self.ctx.board.count("packets_published", len(out.batch[0]))
        for scan in out.scans:
            assert model is not None
            built = time.perf_counter()
            cloud = scan_to_cloud(scan, self.sensor.id, model, self.sensor.pose)
            put = time.perf_counter()
            self.latest_cloud = self.cloud_pub.put_encoded(cloud)
            done = time.perf_counter()
            self.stage_ms["build"].add((put - built) * 1e3)
            self.stage_ms["encode_put"].add((done - put) * 1e3)
            self.ctx.board.count("clouds_published")
            if trigger_recv_s is not None:
                self.latency_ms.add((time.time() - trigger_recv_s) * 1e3)

    def run(self) -> None:
        while not self.ctx.stop.is_set():
            self.ctx.watchdog.beat(self.name)
            try:
                if self.udp is not None:
                    self._run_udp(self.udp)
                elif self.batches is not None:
                    self._run_bus(self.batches)
                else:
                    self._run_replay()
                    if not self.sensor.loop:
                        self.ctx.board.set_state(**{f"{self.sensor.id}.source": "capture finished"})
                        self.ctx.watchdog.done(self.name)
                        return
            except Exception as exc:  # a source failure must not end the service: report and retry
                self.ctx.board.error(f"{self.sensor.id}: {type(exc).__name__}: {exc}")
                log.exception("%s: source failed; retrying in %.0f s", self.sensor.id, RETRY_AFTER_ERROR_S)
                self.ctx.stop.wait(RETRY_AFTER_ERROR_S)
            finally:
                self._publish(self.pipeline.finish(), None)

    def _feed(self, payload: bytes, stamp: float) -> Output:
        out = self.pipeline.feed(payload, stamp)
        lost = self.pipeline.counts["lost_packets"]
        if lost != self._lost_counted:  # the sensor's packets the assembler found missing, in counters
            if lost > self._lost_counted:
                self.ctx.board.count("lost_packets", lost - self._lost_counted)
            self._lost_counted = lost
        return out

    def _run_udp(self, udp: UdpSource) -> None:
        clock = self.clock
        while not self.ctx.stop.is_set():
            self.ctx.watchdog.beat(self.name)  # at least every 0.1 s: the socket's timeout
            datagram = udp.receive(lambda reason: self._reject(reason, "datagram refused"))
            if datagram is None:  # the sensor went quiet: do not sit on the packets already received
                self._publish(Output(batch=self.pipeline.take_batch()), None)
                continue
            self.ctx.board.count("datagrams_received")
            payload = datagram.payload
            stamp = (
                clock.stamp(_timestamp_us(payload), datagram.recv_s)
                if len(payload) == DATA_PACKET_BYTES
                else datagram.recv_s
            )
            if stamp is None:  # a time the clock does not believe: refused, and the clock unmoved
                assert clock.refused is not None
                self._reject(clock.refused, f"packet time off the receive clock (offset {clock.offset_s} s)")
                continue
            fed = time.perf_counter()
            out = self._feed(payload, stamp)
            if out.scans:
                self.stage_ms["assemble_decode"].add((time.perf_counter() - fed) * 1e3)
            self._publish(out, datagram.recv_s)

    def _run_bus(self, batches: queue.Queue[bytes]) -> None:
        while not self.ctx.stop.is_set():
            self.ctx.watchdog.beat(self.name)
            try:
                payload = batches.get(timeout=0.1)
            except queue.Empty:  # the replay paused or ended: do not sit on a started revolution's batch
                continue
            try:
                batch = decode(payload, PacketBatch)
            except SchemaError as exc:
                self._reject(exc.reason, f"packet batch: {exc.detail}")
                continue
            received = time.time()
            for row, stamp in zip(batch.payloads, batch.stamps_s, strict=True):
                self.ctx.board.count("datagrams_received")
                self._publish(self._feed(row.tobytes(), float(stamp)), received)

    def _run_replay(self) -> None:
        assert self.source.path is not None
        path = self.source.path
        for payload, stamp in replay(
            path,
            lambda reason: self._reject(reason, str(path)),
            speed=self.sensor.speed,
            sleep=self.ctx.stop.wait,
            source_ip=self.sensor.sensor_ip,
            one_source=True,
        ):
            if self.ctx.stop.is_set():
                return
            self.ctx.watchdog.beat(self.name)
            self.ctx.board.count("datagrams_received")
            self._publish(self._feed(payload, stamp), time.time())

    def close(self) -> None:
        if self.udp is not None:
            self.udp.close()

    def state(self) -> dict[str, Any]:
        state: dict[str, Any] = {
            "model": self.pipeline.model.name if self.pipeline.model else "detecting",
            "source": self.sensor.source,
            "pose": self.sensor.pose.model_dump(mode="json"),  # for viewers that do not take its clouds
            **self.pipeline.counts,
        }
        if len(self.latency_ms):
            state["publish_latency_ms"] = self.latency_ms.summary()
        state["stage_ms"] = {name: t.summary() for name, t in self.stage_ms.items() if len(t)}
        if self.udp is not None:
            state["clock"] = {"offset_s": self.clock.offset_s, "jumps": self.clock.jumps}
            state["rcvbuf_bytes"] = self.udp.stats.rcvbuf_bytes
            state["kernel_drops"] = self.udp.stats.kernel_drops if self.udp.drops_supported else None
        return state


def warm_up() -> None:
    """Decode one synthetic revolution before any packet is read: the decode kernel compiles (or
    loads from numba's cache) here, not on the first live revolution, where the stall would leave a
    second of packets waiting in the socket, too old to keep."""
    sensor = RotatingSensor(MODELS["VLP-16"], rpm=600)
    pipeline = SensorPipeline("warm-up", MODELS["VLP-16"], lambda reason, detail: None)
    for t, payload in sensor.packets(lambda i, az: np.full((12, 32), 10.0), 1000.0, 80):
        pipeline.feed(payload, t)
    pipeline.finish()


def setup(ctx: ServiceContext[LidarIngestSettings]) -> dict[str, Handler]:
    warm_up()
    runners = [SensorRunner(ctx, sensor) for sensor in ctx.settings.sensors]
    for runner in runners:
        runner.start()

    def stop_runners() -> None:
        for runner in runners:
            runner.join(1.5)
            runner.close()

    ctx.on_shutdown(stop_runners)
    ctx.board.add_state_provider(lambda: {"sensors": {r.sensor.id: r.state() for r in runners}})
    return {}


def main(argv: Sequence[str] | None = None) -> int:
    return main_for(NAME, LidarIngestSettings, setup, argv)
