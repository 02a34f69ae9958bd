"""Simulated packets straight onto the bus, decoded by the same pipeline lidar_ingest runs: packet
batches and one cloud per revolution on the sensor's keys, as if lidar_ingest had received them."""

from __future__ import annotations

import math

from scipy.spatial.transform import Rotation

from services.lidar_ingest.pipeline import Output, SensorPipeline, batch_message, scan_to_cloud
from shared.bus import Bus
from shared.schemas import PacketBatch, PointCloud, Pose
from shared.velodyne import MODELS
from simulator.scene import SensorSpec


def sensor_pose(sensor: SensorSpec) -> Pose:
    if sensor.roll_deg == 0.0 and sensor.pitch_deg == 0.0:  # in closed form: the shipped scenes' poses
        half_yaw = math.radians(sensor.yaw_deg) / 2
        return Pose(
            position_m=sensor.position_m, orientation_xyzw=(0.0, 0.0, math.sin(half_yaw), math.cos(half_yaw))
        )
    x, y, z, w = Rotation.from_matrix(sensor.rotation()).as_quat()
    return Pose(position_m=sensor.position_m, orientation_xyzw=(float(x), float(y), float(z), float(w)))


class BusSink:
    def __init__(self, bus: Bus, sensor: SensorSpec) -> None:
        self.sensor = sensor
        self.model = MODELS[sensor.model]
        self.pose = sensor_pose(sensor)
        self.pipeline = SensorPipeline(sensor.id, self.model, self._refuse)
        self.clouds = bus.publisher(
            bus.topics.lidar_cloud(sensor.id), PointCloud, congestion="block", express=True
        )
        self.packets = bus.publisher(bus.topics.lidar_packets(sensor.id), PacketBatch, congestion="block")
        self.published = 0

    @staticmethod
    def _refuse(reason: str, detail: str) -> None:
        raise AssertionError(f"the simulator produced a packet the decoder refuses: {reason} ({detail})")

    def write(self, payload: bytes, stamp_s: float) -> None:
        self._send(self.pipeline.feed(payload, stamp_s))

    def _send(self, out: Output) -> None:
        if out.batch is not None:
            self.packets.put(batch_message(self.sensor.id, self.model, *out.batch))
        for scan in out.scans:
            self.clouds.put(scan_to_cloud(scan, self.sensor.id, self.model, self.pose))
            self.published += 1

    def close(self) -> None:
        self._send(self.pipeline.finish())
