"""A simulated roadside sensor: every firing ray-cast at its real time, packed as real data packets.

Each ray points exactly where the decoder will say it did: the block azimuths written into the packet,
advanced per firing by the packet's mean rotation rate in float32 and rounded to 0.01°, as the
decoder (and velodyne-decoder) recompute them. So a decoded point differs from the ray-cast one only
by the 2 mm range quantisation (≤ 1 mm).
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numpy as np

from services.lidar_ingest.decoder import COS_TABLE, SIN_TABLE
from shared.velodyne import MODELS, ReturnModeByte
from shared.velodyne.encode import encode_packet
from simulator.motion import AgentMotion
from simulator.raycast import GROUND, cast
from simulator.scene import SURFACE_REFLECTIVITY, Ground, Pole, Scene, SensorSpec, StaticBox
from simulator.shapes import BOX, MAX_PARTS, PART_COLUMNS

MIXED_EDGE_M = 0.3  # two surfaces this far apart in depth make an edge a beam can straddle
PACKETS_PER_POSE = 8  # a shape's gait is posed once per 8 packets (10.6 ms of a VLP-16: 1/100 of a stride)

RETURN_MODE_BYTE = {
    "strongest": ReturnModeByte.STRONGEST,
    "last": ReturnModeByte.LAST,
    "dual": ReturnModeByte.DUAL,
}


@dataclass
class SimulatedPackets:
    """One chunk of consecutive packets and what their rays hit."""

    times_s: np.ndarray  # (P,) first firing of each packet
    payloads: list[bytes]
    hit: np.ndarray  # (P, 12, 32) hit code per firing (see raycast), -1 where no return was produced
    points_site: np.ndarray  # (P, 12, 32, 3) the returned point in the site frame (before quantisation)


ABOVE_GROUND_M = 0.2  # a return lower than this over the road is road to a detector (feet, tyres' bottoms)


def visible_hits(chunk: SimulatedPackets, ground: Ground, above_m: float = ABOVE_GROUND_M) -> np.ndarray:
    """(P·12·32,) the chunk's hit codes, -1 for returns within ``above_m`` of the ground: what an agent
    shows a detector that takes the road away (an evaluation counts an agent visible by these)."""
    points = chunk.points_site.reshape(-1, 3)
    low = points[:, 2] - np.asarray(ground.height(points[:, 0], points[:, 1])) < above_m
    hits = chunk.hit.reshape(-1)
    return np.where((hits >= 0) & low, -1, hits)


class SimulatedLidar:
    def __init__(
        self,
        scene: Scene,
        sensor: SensorSpec,
        trajectories: Sequence[AgentMotion],
        seed: int,
        epoch_s: float = 0.0,
    ) -> None:
        """``epoch_s``: the site time at which the scenario (its trajectories' t = 0) starts."""
        self.epoch_s = epoch_s
        self.scene = scene
        self.spec = sensor
        self.model = MODELS[sensor.model]
        self.trajectories = trajectories
        self.rng = np.random.default_rng([seed, 0x5EED])
        self.mode_byte = int(RETURN_MODE_BYTE[sensor.return_mode])
        self.dual = sensor.return_mode == "dual"
        self.packet_period_s = self.model.packet_period_s / (2 if self.dual else 1)
        self.deg_per_s = sensor.rpm * 6.0
        self._offsets = self.model.firing_offsets_s(self.dual)  # (12, 32)
        self._offsets32 = self._offsets.astype(np.float32)
        self._rot = sensor.rotation()
        self._pos = np.asarray(sensor.position_m, np.float64)
        laser = self.model.channel_laser
        el = np.deg2rad(np.asarray(self.model.elevation_deg, np.float64))[laser]
        off = np.deg2rad(np.asarray(self.model.azimuth_offset_deg, np.float64))[laser]
        self._cos_el, self._sin_el = np.cos(el).astype(np.float32), np.sin(el).astype(np.float32)
        self._cos_off, self._sin_off = np.cos(off).astype(np.float32), np.sin(off).astype(np.float32)
        self._z_off = np.asarray(self.model.vertical_offset_m, np.float64)[laser]
        self._static_geometry()
        self._agent_half = np.array(
            [[a.agent.size[0] / 2, a.agent.size[1] / 2, a.agent.size[2] / 2] for a in trajectories],
            np.float64,
        ).reshape(-1, 3)
        self._agent_refl = np.array(
            [a.body.reflectivity if a.body is not None else a.agent.reflectivity for a in trajectories],
            np.float64,
        )
        self._shaped = any(a.body is not None for a in trajectories)
        self._still_parts: dict[int, np.ndarray] = {}  # cars: one pose for the whole drive

    def _static_geometry(self) -> None:
        boxes = [s for s in self.scene.static if isinstance(s, StaticBox)]
        poles = [s for s in self.scene.static if isinstance(s, Pole)]
        self.static_objects: list[StaticBox | Pole] = [*boxes, *poles]
        self._boxes = np.array(
            [
                [*b.center_m, b.size_m[0] / 2, b.size_m[1] / 2, b.size_m[2] / 2, np.deg2rad(b.yaw_deg)]
                for b in boxes
            ],
            np.float64,
        ).reshape(-1, 7)
        g = self.scene.ground
        self._cylinders = np.array(
            [
                [
                    p.position_m[0],
                    p.position_m[1],
                    p.radius_m,
                    g.height(*p.position_m),
                    g.height(*p.position_m) + p.height_m,
                ]
                for p in poles
            ],
            np.float64,
        ).reshape(-1, 5)
        self._ground = np.array([g.z_m, g.slope_x, g.slope_y], np.float64)
        self._static_refl = np.array(
            [SURFACE_REFLECTIVITY[s.surface] for s in self.static_objects] or [0], np.float64
        )
        self._ground_refl = float(SURFACE_REFLECTIVITY[g.surface])

    def block_azimuth_units(self, packet_times: np.ndarray) -> np.ndarray:
        """(P, 12) encoded block azimuths (0.01°) for packets whose first firing is at ``packet_times``."""
        columns = np.arange(12) // 2 if self.dual else np.arange(12)
        t = packet_times[:, None] + columns[None, :] * self.model.block_period_s
        return np.rint((self.deg_per_s * t) % 360.0 * 100).astype(np.int64) % 36000

    def firing_azimuth_units(self, block_az: np.ndarray) -> np.ndarray:
        """(P, 12, 32) rotor azimuth of each firing as the decoder recomputes it (float32, rounded)."""
        o = self._offsets32
        rate = ((block_az[:, -1] - block_az[:, 0]) % 36000).astype(np.float32) / (o[11, 0] - o[0, 0])
        advanced = (
            block_az[:, :, None].astype(np.float32)
            + rate[:, None, None] * (o - o[:, :1])[None]
            + np.float32(36000.0)
        )
        return np.floor(advanced.astype(np.float64) + 0.5).astype(np.int64) % 36000

    def packets(self, start_s: float, count: int) -> SimulatedPackets:
        """``count`` consecutive packets, the first firing at ``start_s`` (site time, seconds)."""
        times = start_s + np.arange(count) * self.packet_period_s
        block_az = self.block_azimuth_units(times)
        az = self.firing_azimuth_units(block_az)  # (P, 12, 32)
        ca, sa = COS_TABLE[az], SIN_TABLE[az]
        cos_rot = ca * self._cos_off - sa * self._sin_off
        sin_rot = sa * self._cos_off + ca * self._sin_off
        dirs = np.stack(
            [self._cos_el * cos_rot, -self._cos_el * sin_rot, np.broadcast_to(self._sin_el, cos_rot.shape)],
            axis=-1,
        ).astype(np.float64)
        origins = np.zeros(dirs.shape)
        origins[..., 2] = self._z_off
        dirs_site = dirs @ self._rot.T
        origins_site = origins @ self._rot.T + self._pos

        # agents posed at each block's first firing: they move during the revolution
        block_times = (times[:, None] + self._offsets[None, :, 0]).reshape(-1)
        # only the agents in the scene during this chunk are cast against (recorded ones come and go)
        here = [
            k for k, traj in enumerate(self.trajectories) if traj.present(block_times - self.epoch_s).any()
        ]
        agent_pose = np.zeros((len(block_times), len(here), 4))
        for j, k in enumerate(here):
            centre, _, heading = self.trajectories[k].state(block_times - self.epoch_s, self.scene.ground)
            agent_pose[:, j, :3], agent_pose[:, j, 3] = centre, heading
        ray_block = np.repeat(np.arange(count * 12, dtype=np.int32), 32)
        ray_group = ray_block // (12 * PACKETS_PER_POSE)
        parts = self._posed_parts(here, times[::PACKETS_PER_POSE])

        n = count * 12 * 32
        true_range = np.zeros(n)
        hit = np.zeros(n, np.int32)
        part_refl = np.zeros(n)
        cast(
            origins_site.reshape(n, 3),
            dirs_site.reshape(n, 3),
            ray_block,
            self._ground,
            self._boxes,
            self._cylinders,
            agent_pose,
            self._agent_half[here].reshape(-1, 3),
            ray_group,
            parts,
            float(self.spec.max_range_m),
            true_range,
            hit,
            part_refl,
        )
        if here and len(here) < len(self.trajectories):  # back to the scene's agent numbers
            hit = np.where(hit >= 0, np.asarray(here, np.int32)[np.clip(hit, 0, None)], hit)

        # what each return's surface reflects: a shape's part, else the agent's, ground's or object's
        refl = np.where(
            part_refl >= 0,
            part_refl,
            np.where(
                hit >= 0,
                self._agent_refl[np.clip(hit, 0, None)] if len(self._agent_refl) else 0.0,
                np.where(hit == GROUND, self._ground_refl, self._static_refl[np.clip(-3 - hit, 0, None)]),
            ),
        )
        hit = np.where((hit >= 0) & (part_refl == 0.0), -1, hit)  # a window: the beam ends, no return
        true_range = np.where(hit == -1, 0.0, true_range)
        true_range = self._mixed_pixels(true_range, hit, count)
        measured = (
            true_range + self.rng.normal(0.0, self.spec.range_noise_m, n)
            if self.spec.range_noise_m
            else true_range.copy()
        )
        keep = hit != -1
        # Far returns are weak, dark ones weaker: the received power falls as reflectivity / range², so
        # a surface's reach scales with √reflectivity against the reference one the ranges are rated for.
        reach = np.sqrt(np.maximum(refl, 1.0) / self.spec.reference_reflectivity)
        thin = np.clip(
            (true_range / reach - self.spec.sparse_from_m)
            / (self.spec.max_range_m - self.spec.sparse_from_m),
            0.0,
            1.0,
        )
        keep &= self.rng.random(n) >= np.maximum(self.spec.dropout, thin)
        keep &= measured > 0.3
        hit = np.where(keep, hit, -1)
        units = np.where(keep, np.rint(measured / self.model.distance_resolution_m), 0).astype(np.int64)
        units = np.clip(units, 0, 65535).astype(np.uint16)
        refl = np.clip(refl * self.rng.uniform(0.85, 1.15, n), 0, 255)
        refl = np.where(keep, refl, 0).astype(np.uint8)

        shape = (count, 12, 32)
        units, refl, hit = units.reshape(shape), refl.reshape(shape), hit.reshape(shape)
        measured, keep = measured.reshape(shape), keep.reshape(shape)
        if self.dual:  # one surface is one echo: the strongest block repeats the last block's return
            for array in (units, refl, hit, measured, keep):
                array[:, 1::2] = array[:, 0::2]
        timestamps = np.rint((times % 3600.0) * 1e6).astype(np.int64)
        payloads = [
            encode_packet(
                block_az[i], units[i], refl[i], int(timestamps[i]), self.mode_byte, self.model.product_id
            )
            for i in range(count)
        ]
        points = origins_site + dirs_site * np.where(keep, measured, 0.0)[..., None]
        return SimulatedPackets(times, payloads, hit, points)

    def _mixed_pixels(self, true_range: np.ndarray, hit: np.ndarray, count: int) -> np.ndarray:
        """Ranges with mixed pixels: where two consecutive firings of one laser end on surfaces more than
        ``MIXED_EDGE_M`` apart, the beam straddles the edge, and with the scene's share one of the two
        comes back with a range between the front and the back surface (uniformly)."""
        share = self.spec.mixed_pixel_share
        if share <= 0.0:
            return true_range
        grid = true_range.reshape(count, 12, 32)
        returned = hit.reshape(count, 12, 32) != -1
        blocks = slice(0, 12, 2) if self.dual else slice(0, 12)  # a dual packet repeats each firing
        laser = np.broadcast_to(self.model.channel_laser, (count, 12, 32))[:, blocks]
        # a laser's firings in time order: by packet, then by firing time within it (offsets < 1.4 ms)
        when = self._offsets[blocks][None] + np.arange(count)[:, None, None] * 1e3
        order = np.lexsort((when.reshape(-1), laser.reshape(-1)))
        index = np.arange(count * 12 * 32).reshape(count, 12, 32)[:, blocks].reshape(-1)[order]
        same_laser = laser.reshape(-1)[order][1:] == laser.reshape(-1)[order][:-1]
        a, b = index[:-1], index[1:]
        flat, ok = grid.reshape(-1), returned.reshape(-1)
        edge = same_laser & ok[a] & ok[b] & (np.abs(flat[a] - flat[b]) > MIXED_EDGE_M)
        edge &= self.rng.random(len(a)) < share
        a, b = a[edge], b[edge]
        mixed = np.where(self.rng.random(len(a)) < 0.5, a, b)  # which of the two beams comes back mixed
        near, far = np.minimum(flat[a], flat[b]), np.maximum(flat[a], flat[b])
        out = true_range.copy()
        out[mixed] = near + self.rng.random(len(a)) * (far - near)
        return out

    def _posed_parts(self, here: list[int], times: np.ndarray) -> np.ndarray:
        """(groups, agents here, MAX_PARTS, PART_COLUMNS): each shape posed at each group's first packet;
        no parts at all when the agents are boxes."""
        if not self._shaped:
            return np.zeros((len(times), len(here), 0, PART_COLUMNS))
        out = np.zeros((len(times), len(here), MAX_PARTS, PART_COLUMNS))
        for j, k in enumerate(here):
            motion = self.trajectories[k]
            body = motion.body
            if body is None:  # a box among shapes: one box-shaped part, its own box
                length, width, height = motion.agent.size
                half = (length / 2, width / 2, height / 2)
                out[:, j, 0] = (BOX, 0.0, 0.0, height / 2, *half, 0.0, self._agent_refl[k])
                out[:, j, 1:, 0] = -1.0
            elif body.kind == "car":
                if k not in self._still_parts:
                    self._still_parts[k] = body.parts(0.0, 0.0)
                out[:, j] = self._still_parts[k]
            else:
                t = times - self.epoch_s
                travelled, speed = motion.travelled(t), motion.speed(t)
                for g in range(len(times)):
                    out[g, j] = body.parts(float(travelled[g]), float(speed[g]))
        return out

    def stream(self, start_s: float, duration_s: float, chunk: int = 64) -> Iterator[SimulatedPackets]:
        total = int(duration_s / self.packet_period_s)
        done = 0
        while done < total:
            count = min(chunk, total - done)
            yield self.packets(start_s + done * self.packet_period_s, count)
            done += count
