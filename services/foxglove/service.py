"""Bus adapter of the foxglove service: ARCAS messages in, Foxglove's WebSocket protocol out.

The server is foxglove-sdk's (``foxglove.start_server``): it speaks the protocol, keeps per-viewer queues
of ``message_backlog`` messages and drops the oldest for a viewer that falls behind, so a slow viewer
never holds the bus. Nothing is built for a channel no viewer subscribes to (``has_sinks``).

Out of the pipeline's way: every sample is handled ``defer_s`` after it arrived, once the stages have
sent that revolution's hazards, status is asked for right after a track list, and the process runs
niced (``nice``, 10). On this 2-core box the view's work done while the stages ran cost them 1.3 ms at
the p50; deferred, a viewer showing everything costs nothing measurable (``arcas bench e2e --foxglove
--toggle 2``: the viewer on and off within one run).

Clouds are pulled, not subscribed to: 460 KB a revolution delivered to a second subscriber while the
detector works on it cost the pipeline 2–3 ms (``arcas bench e2e --foxglove``, 3 pairs). Instead, while
a viewer shows a sensor's cloud, the latest revolution is asked of lidar_ingest (``lidar/<id>/latest``)
``cloud_delay_s`` after each track list, once the pipeline is done with it.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections.abc import Sequence
from typing import Any

import foxglove
from foxglove import Channel, Context, Schema
from foxglove.channels import FrameTransformsChannel, PointCloudChannel, SceneUpdateChannel

from services.foxglove.core import (
    SCENE_TOPIC,
    STATS_TOPIC,
    TF_TOPIC,
    BusView,
    Output,
    cloud_topic,
    json_schema,
    json_topic,
    sensor_of_cloud_topic,
)
from services.foxglove.settings import FoxgloveSettings
from shared.bus import RawSample, decode_or_count
from shared.schemas import (
    CalibrationCommand,
    DetectionList,
    FrameTransform,
    GroupCommand,
    HeadsetPose,
    Message,
    PointCloud,
    Pose,
    SharedPose,
    SiteHazards,
    TrackList,
)
from shared.service import Handler, ServiceContext, main_for
from shared.topics import id_from_key

NAME = "foxglove"
log = logging.getLogger(__name__)

CLOUDS = "clouds"  # the inbox queue clouds come into while subscribed


class Channels:
    """The Foxglove channels, made when first needed: a channel is advertised to viewers once it exists."""

    def __init__(self, context: Context, max_json: int) -> None:
        self.context = context
        self.scene = SceneUpdateChannel(SCENE_TOPIC, context=context)
        self.tf = FrameTransformsChannel(TF_TOPIC, context=context)
        self.stats = Channel(STATS_TOPIC, message_encoding="json", context=context)
        self.clouds: dict[str, PointCloudChannel] = {}
        self.json: dict[str, Channel] = {}
        self.max_json = max_json
        self.lock = threading.Lock()  # the status thread adds channels too

    def cloud(self, sensor_id: str) -> PointCloudChannel:
        with self.lock:
            channel = self.clouds.get(sensor_id)
            if channel is None:
                channel = self.clouds[sensor_id] = PointCloudChannel(
                    cloud_topic(sensor_id), context=self.context
                )
            return channel

    def json_channel(self, topic: str, message_cls: type[Message] | None) -> Channel | None:
        with self.lock:
            channel = self.json.get(topic)
            if channel is None:
                if len(self.json) >= self.max_json:
                    return None
                schema = None
                if message_cls is not None:
                    data = json.dumps(json_schema(message_cls)).encode()
                    schema = Schema(name=f"arcas.{message_cls.msg_type}", encoding="jsonschema", data=data)
                channel = self.json[topic] = Channel(
                    topic, schema=schema, message_encoding="json", context=self.context
                )
            return channel

    def of(self, topic: str, message_cls: type[Message] | None = None) -> Any:
        if topic == SCENE_TOPIC:
            return self.scene
        if topic == TF_TOPIC:
            return self.tf
        if topic == STATS_TOPIC:
            return self.stats
        sensor_id = sensor_of_cloud_topic(topic)
        if sensor_id is not None:
            return self.cloud(sensor_id)
        return self.json_channel(topic, message_cls)


# key pattern -> (message class, what it is counted as)
def _inputs(ctx: ServiceContext[FoxgloveSettings]) -> list[tuple[str, type[Message], str, int]]:
    t = ctx.bus.topics
    return [
        (t.tracks(), TrackList, "track_lists_received", 4),
        (t.detections("*"), DetectionList, "detection_lists_received", 8),
        (t.hazards(), SiteHazards, "hazards_received", 4),
        (t.headset_transform("*"), FrameTransform, "transforms_received", 64),
        (t.headset_command("*"), CalibrationCommand, "calibration_commands_received", 64),
        (t.group_transform("*", "*"), FrameTransform, "group_transforms_received", 64),
        (t.group_pose("*", "*"), SharedPose, "shared_poses_received", 256),
        (t.group_command("*", "*"), GroupCommand, "group_commands_received", 64),
    ]


def setup(ctx: ServiceContext[FoxgloveSettings]) -> dict[str, Handler]:
    settings = ctx.settings
    topics = ctx.bus.topics
    context = Context()
    tls = settings.tls_cert is not None and settings.tls_key is not None
    server = foxglove.start_server(
        name=f"ARCAS site {topics.site}",
        host=settings.host,
        port=settings.port,
        context=context,
        message_backlog_size=settings.message_backlog,
        tls_cert=settings.tls_cert.read_bytes() if settings.tls_cert is not None else None,
        tls_key=settings.tls_key.read_bytes() if settings.tls_key is not None else None,
    )
    scheme = "wss" if tls else "ws"
    address = f"{scheme}://{settings.host}:{server.port}"
    log.info("Foxglove WebSocket server on %s", address)
    ctx.board.set_state(address=address)
    channels = Channels(context, settings.max_channels)
    view = BusView(settings.scene())
    lock = threading.Lock()  # the view is changed on the loop and (sensor poses) from the status thread

    def wanted(topic: str, message_cls: type[Message] | None = None) -> bool:
        channel = channels.of(topic, message_cls)
        return channel is not None and bool(channel.has_sinks())

    def log_all(outputs: list[Output], log_time_ns: int) -> None:
        for topic, message in outputs:
            channel = channels.of(topic)
            if channel is None:
                ctx.board.count("channels_full")
                continue
            channel.log(message, log_time=log_time_ns)
            ctx.board.count("foxglove_messages")

    def handler(message_cls: type[Message], counter: str) -> Handler:
        def handle(sample: RawSample) -> None:
            # Out of the pipeline's way: a sample is handled no sooner than defer_s after it arrived, by
            # when the stages have sent that revolution's hazards (on a 2-core box the view's work, done
            # while they run, cost them 1.3 ms at the p50: arcas bench e2e --foxglove --toggle 2).
            wait = sample.received_s + settings.defer_s - time.time()
            if wait > 0:
                time.sleep(wait)
            message = decode_or_count(sample, message_cls, ctx.board)
            if message is None:
                return
            ctx.board.count(counter)
            if isinstance(message, TrackList):
                for sensor_id in message.sensors:
                    channels.cloud(sensor_id)  # advertised: a viewer can ask for it
            with lock:
                outputs = view.outputs(sample.key, message, sample.received_s, wanted)
            log_all(outputs, int(sample.received_s * 1e9))
            if isinstance(message, TrackList):
                fetcher.due.set()  # this revolution's tracks are out: its cloud can be fetched
                poller.due.set()  # and the services can be asked for their status

        return handle

    handlers: dict[str, Handler] = {}
    for key, message_cls, counter, depth in _inputs(ctx):
        name = ctx.bus.subscribe(key, ctx.inbox, depth=depth, accepts=message_cls)
        handlers[name] = handler(message_cls, counter)
    poses = ctx.bus.subscribe(
        topics.headset_pose("*"),
        ctx.inbox,
        depth=256,
        accepts=HeadsetPose,
        min_interval_s=settings.pose_interval_s,
    )
    handlers[poses] = handler(HeadsetPose, "poses_received")
    # No subscription to headsets/*/hazards: each HazardList is built here from SiteHazards, and a
    # subscriber would make the hazards stage publish one per headset for nobody else.

    # Clouds: one queue, fed by the fetcher while a viewer shows a sensor's cloud.
    ctx.inbox.add_queue(CLOUDS, depth=2, max_sample_bytes=PointCloud.wire_limits.max_bytes)
    handlers[CLOUDS] = handler(PointCloud, "clouds_received")
    fetcher = CloudFetcher(ctx, channels)
    poller = StatusPoller(ctx, channels, view, lock)

    def every_second() -> None:
        now = time.time()
        with lock:
            tf = view.scene.transforms(now)
        if tf is not None and channels.tf.has_sinks():
            channels.tf.log(tf, log_time=int(now * 1e9))

    def idle() -> None:
        now = time.time()
        with lock:
            outputs = view.idle(now, settings.idle_scene_s, wanted)
        log_all(outputs, int(now * 1e9))
        if now - view.last_tracks_s > settings.idle_scene_s:
            fetcher.due.set()  # no tracks (no tracker running): clouds at the idle rate still

    poller.start()
    fetcher.start()
    ctx.on_shutdown(poller.join)
    ctx.on_shutdown(fetcher.join)
    ctx.on_shutdown(server.stop)
    ctx.every(1.0, every_second)
    ctx.every(settings.idle_scene_s, idle)
    return handlers


class CloudFetcher(threading.Thread):
    """Asks lidar_ingest for each shown sensor's latest revolution, ``cloud_delay_s`` after ``due`` is set
    (a track list came), at most ``cloud_hz`` a second per sensor; the reply goes to the loop's inbox."""

    def __init__(self, ctx: ServiceContext[FoxgloveSettings], channels: Channels) -> None:
        super().__init__(name="foxglove-clouds", daemon=True)
        self.ctx, self.channels = ctx, channels
        self.due = threading.Event()
        self.fetched_s: dict[str, float] = {}

    def run(self) -> None:
        ctx, settings = self.ctx, self.ctx.settings
        while not ctx.stop.is_set():
            if not self.due.wait(0.1):
                continue
            self.due.clear()
            if ctx.stop.wait(settings.cloud_delay_s):
                return
            with self.channels.lock:
                shown = [s for s, channel in self.channels.clouds.items() if channel.has_sinks()]
            ctx.board.set_state(clouds_shown=shown)
            for sensor_id in shown:
                now = time.monotonic()
                if now - self.fetched_s.get(sensor_id, -1e9) < 1.0 / settings.cloud_hz:
                    continue
                self.fetched_s[sensor_id] = now
                self.fetch(sensor_id)

    def fetch(self, sensor_id: str) -> None:
        ctx = self.ctx
        key = ctx.bus.topics.lidar_latest(sensor_id)
        try:
            for reply_key, payload in ctx.bus.get_bytes(key, timeout_s=1.0):
                if ctx.inbox.accepts(CLOUDS, len(payload)):
                    ctx.inbox.push(RawSample(CLOUDS, reply_key, payload, time.time()))
        except Exception as exc:  # a closing session: the stop flag ends this thread next
            log.debug("fetching %s failed: %r", key, exc)


class StatusPoller(threading.Thread):
    """Asks every service for its status once per ``status_interval_s`` (a query can wait its whole
    timeout, so not on the loop): each reply on a JSON channel of its own, and the sensors' poses from
    lidar_ingest's status, so their frames and cloud channels exist before any cloud is taken."""

    def __init__(
        self, ctx: ServiceContext[FoxgloveSettings], channels: Channels, view: BusView, lock: threading.Lock
    ) -> None:
        super().__init__(name="foxglove-status", daemon=True)
        self.ctx, self.channels, self.view, self.lock = ctx, channels, view, lock
        self.due = threading.Event()

    def run(self) -> None:
        ctx = self.ctx
        selector = ctx.bus.topics.status("*", "*")
        last = 0.0
        while not ctx.stop.is_set():
            # Right after a track list has been handled (the pipeline is between revolutions), at most
            # once per interval; on the interval alone when no track list comes.
            self.due.wait(ctx.settings.status_interval_s)
            if time.monotonic() - last < ctx.settings.status_interval_s:
                self.due.clear()
                continue
            self.due.clear()
            last = time.monotonic()
            try:
                replies = ctx.bus.get_json(selector, timeout_s=min(2.0, ctx.settings.status_interval_s * 2))
            except Exception as exc:  # a closing session: the loop's stop flag ends this thread next
                log.debug("status query failed: %r", exc)
                continue
            now_ns = time.time_ns()
            for key, body in replies:
                channel = self.channels.json_channel(json_topic(key), None)
                if channel is not None and channel.has_sinks():
                    channel.log(body, log_time=now_ns)
                if id_from_key(key, "status") == "lidar_ingest":
                    self.sensors(body)

    def sensors(self, body: Any) -> None:
        sensors = body.get("state", {}).get("sensors", {}) if isinstance(body, dict) else {}
        for sensor_id, state in sensors.items():
            self.channels.cloud(sensor_id)  # advertised: a viewer can ask for it
            pose = state.get("pose") if isinstance(state, dict) else None
            if pose is None:
                continue
            try:
                parsed = Pose.model_validate(pose)
            except ValueError:
                continue
            with self.lock:
                tf = self.view.scene.on_sensor_pose(sensor_id, parsed, time.time())
            if tf is not None and self.channels.tf.has_sinks():
                self.channels.tf.log(tf, log_time=time.time_ns())


def main(argv: Sequence[str] | None = None) -> int:
    return main_for(NAME, FoxgloveSettings, setup, argv)
