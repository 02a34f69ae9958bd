"""The headset gateway: hazard math against hand-computed cases, conventions, and the TCP server itself.

Server tests run the gateway with the hazards stage's core beside it (``RecordingBus``), wired as
the bus wires them: the gateway's poses and group commands go to the stage, the stage's hazards to
the gateway."""

from __future__ import annotations

import asyncio
import math
import struct
import time
from collections.abc import Awaitable, Callable
from typing import Any

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from services.calibration.core import site_transform_message
from services.hazards.core import HazardConfig, HazardStage
from services.hazards.risk import CueSettings, Targets, arrow, compute
from services.tcp_gateway.client import HeadsetClient
from services.tcp_gateway.server import Gateway, GatewayConfig
from shared.alignment import RigidTransform
from shared.bus import StatusBoard
from shared.headset_protocol import conventions
from shared.headset_protocol.protocol import HEADER, encode_frame
from shared.schemas import (
    Box,
    FrameTransform,
    SharedPose,
    SiteHazards,
    Track,
    TrackList,
    TransformQuality,
    decode,
    encode,
)

# --- hazards -----------------------------------------------------------------------------------------


def one(wearer_p, wearer_v, forward, p, v, cue=None):
    return compute(
        np.array(wearer_p, float),
        np.array(wearer_v, float),
        np.array(forward, float),
        Targets(np.array([p], float), np.array([v], float)),
        cue or CueSettings(),
    )


def test_ttc_and_eip_of_a_right_angle_crossing() -> None:
    # Wearer walks +x at 1.5 m/s from the origin; a scooter comes down -y at 4 m/s from (6, 10).
    cols = one([0, 0, 1.6], [1.5, 0, 0], [1, 0, 0], [6, 10, 1.0], [0, -4, 0])
    assert cols.eip[0][:2] == pytest.approx([6.0, 0.0])
    assert cols.ttc_s[0] == pytest.approx(6.0 / 1.5)
    assert cols.ttc_other_s[0] == pytest.approx(10.0 / 4.0)
    # Closest approach of the relative motion r = (6, 10), w = (-1.5, -4).
    r, w = np.array([6.0, 10.0]), np.array([-1.5, -4.0])
    t_star = -(r @ w) / (w @ w)
    assert cols.closest_t_s[0] == pytest.approx(t_star)
    assert cols.closest_dist_m[0] == pytest.approx(np.linalg.norm(r + w * t_star))


def test_paths_that_do_not_cross_ahead_have_no_ttc() -> None:
    parallel = one([0, 0, 0], [1, 0, 0], [1, 0, 0], [0, 3, 0], [1, 0, 0])
    behind = one([0, 0, 0], [1, 0, 0], [1, 0, 0], [-5, 5, 0], [0, 1, 0])  # crossing point behind the wearer
    assert math.isnan(parallel.ttc_s[0]) and math.isnan(behind.ttc_s[0])


def test_a_standing_wearer_gets_the_target_ttc_to_the_nearest_point_of_its_path() -> None:
    cols = one([0, 0, 0], [0, 0, 0], [1, 0, 0], [10, 2, 0], [-5, 0, 0])
    assert math.isnan(cols.ttc_s[0]) and cols.ttc_other_s[0] == pytest.approx(2.0)
    assert cols.eip[0][:2] == pytest.approx([0.0, 2.0])


@pytest.mark.parametrize(
    ("d", "theta", "expected"),
    [
        (2.0, 10.0, (False, None, None)),  # close, in view: the box is enough
        (2.0, 60.0, (True, "right", "up")),  # close, just out of view on the right
        (2.0, -60.0, (True, "left", "up")),
        (2.0, 130.0, (True, "right", "down")),  # behind: |θ| ≥ 180 - 53
        (2.0, -127.0, (True, "left", "down")),
        (2.0, 126.9, (True, "right", "up")),
        (3.0, 90.0, (True, "right", "up")),  # d ≤ 3 is close
        (3.01, 90.0, (False, None, None)),  # far and out of view: no arrow (the paper's rule)
        (1.0, 53.0, (False, None, None)),  # |θ| ≤ FoV/2 is in view
    ],
)
def test_arrow_logic_follows_the_papers_algorithm(d: float, theta: float, expected: tuple) -> None:
    assert arrow(d, theta, 106.0) == expected


def test_bearing_is_positive_to_the_right_and_cues_follow() -> None:
    right = one([0, 0, 0], [0, 0, 0], [1, 0, 0], [0, -2, 0], [0, 0, 0], CueSettings(arrow_ttc_s=None))
    ahead = one([0, 0, 0], [0, 0, 0], [1, 0, 0], [5, 0.5, 0], [0, 0, 0], CueSettings(arrow_ttc_s=None))
    assert right.bearing_deg[0] == pytest.approx(90.0) and right.cue == ["arrow"] and right.side == ["right"]
    assert ahead.cue == ["box"]


def test_an_out_of_view_hazard_beyond_3m_gets_an_arrow_when_its_ttc_is_short() -> None:
    # Approaching from the left at 8 m, out of view, crossing the wearer's path in 2 s.
    args = ([0, 0, 0], [1.4, 0, 0], [1, 0, 0], [2.8, 8, 0], [0, -4, 0])
    assert one(*args, CueSettings(arrow_ttc_s=None)).cue == ["none"]
    with_option = one(*args, CueSettings(arrow_ttc_s=4.0))
    assert with_option.cue == ["arrow"] and with_option.side == ["left"]


# --- conventions ---------------------------------------------------------------------------------------


@settings(max_examples=100, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_unity_conversions_round_trip_and_agree_with_the_matrices(seed: int) -> None:
    rng = np.random.default_rng(seed)
    p_u = tuple(rng.normal(size=3) * 10)
    q_u = tuple(Rotation.random(random_state=seed).as_quat())
    p_rh = conventions.point_to_rh("unity", p_u)
    assert np.allclose(conventions.points_from_rh("unity", np.array([p_rh]))[0], p_u)
    q_rh = conventions.quat_to_rh("unity", q_u)
    assert np.allclose(conventions.quat_from_rh("unity", q_rh), q_u)
    m = conventions.UNITY_TO_RH
    r_rh = m @ Rotation.from_quat(q_u).as_matrix() @ m.T
    assert np.allclose(Rotation.from_quat(q_rh).as_matrix(), r_rh, atol=1e-9)
    # The rotated point agrees whichever side of the boundary it is rotated on.
    assert np.allclose(m @ (Rotation.from_quat(q_u).apply(p_u)), Rotation.from_quat(q_rh).apply(p_rh))
    assert conventions.point_to_rh("rh_zup", p_rh) == pytest.approx(p_rh)


def test_unity_forward_is_body_x_and_up_is_z() -> None:
    assert conventions.point_to_rh("unity", (0, 0, 1)) == (1, 0, 0)  # forward
    assert conventions.point_to_rh("unity", (0, 1, 0)) == (0, 0, 1)  # up
    assert conventions.point_to_rh("unity", (1, 0, 0)) == (0, -1, 0)  # right
    yaw = conventions.yaw_quats_from_rh("unity", np.array([0.7]))[0]
    assert np.allclose(yaw, conventions.quat_from_rh("unity", tuple(Rotation.from_euler("z", 0.7).as_quat())))


# --- the server ------------------------------------------------------------------------------------------


class RecordingBus:
    """The gateway's bus side in a test: what it publishes is kept, and poses and group commands also
    reach a hazards stage whose output goes back to the gateway, as the services do over Zenoh."""

    def __init__(self, idle_after_s: float = 0.15) -> None:
        self.poses: list[Any] = []
        self.commands: list[Any] = []
        self.groups: list[Any] = []
        self.stage = HazardStage(HazardConfig(sustain_hits=1))  # each update's risk as the rule gives it
        self.gateway: Gateway | None = None
        self.idle_after_s = idle_after_s
        self.last_tracks_s = 0.0

    def pose(self, pose: Any) -> None:
        self.poses.append(pose)
        self.stage.on_pose(pose)

    def calibrate(self, command: Any) -> None:
        self.commands.append(command)

    def group(self, command: Any) -> None:
        self.groups.append(command)
        self.stage.on_group_command(command)

    # what the other services put on the bus
    def on_transform(self, transform: FrameTransform) -> None:
        self.stage.on_transform(transform)
        assert self.gateway is not None
        self.gateway.on_transform(transform)

    def on_group_transform(self, transform: FrameTransform) -> None:
        self.stage.on_group_transform(transform)

    def on_shared_pose(self, pose: SharedPose) -> None:
        self.stage.on_shared_pose(pose)

    def on_tracks(self, tracks: TrackList, arrived_s: float) -> None:
        self.last_tracks_s = time.time()
        self._forward(self.stage.update(tracks, time.time()), arrived_s)

    def _forward(self, hazards: Any, arrived_s: float) -> None:
        if hazards is not None:
            assert self.gateway is not None
            self.gateway.on_hazards(decode(encode(hazards), SiteHazards), arrived_s)  # through the codec

    async def idle(self) -> None:
        """The stage's idle timer: the last tracks again while none come."""
        while True:
            await asyncio.sleep(0.05)
            if time.time() - self.last_tracks_s > self.idle_after_s:
                self._forward(self.stage.update(None, time.time(), idle=True), time.time())


# How the socket tests connect: plain TCP here; test_gateway_tls.py sets a server context, a client
# context and the CA file, and runs the same tests again over TLS.
LINK: dict[str, Any] = {"server": None, "client": None, "ca_file": None, "engine": "sslsocket"}


def headset(*args: Any, **kwargs: Any) -> HeadsetClient:
    """The reference client, over TLS when LINK says so."""
    return HeadsetClient(*args, **{"ca_file": LINK["ca_file"], **kwargs})


def run_gateway(test: Callable[[Gateway, int, RecordingBus], Awaitable[None]], **config: Any) -> StatusBoard:
    config.setdefault("tls", LINK["server"])
    config.setdefault("tls_engine", LINK["engine"])
    board = StatusBoard("tcp_gateway", "test")
    bus = RecordingBus(config.get("idle_after_s", 0.15))

    async def main() -> None:
        config.setdefault("tokens", {"hs1": "secret", "hs2": "other"})
        cfg = GatewayConfig(host="127.0.0.1", port=0, **config)
        gateway = bus.gateway = Gateway(cfg, bus, board)
        port = await gateway.start()
        idle = asyncio.get_running_loop().create_task(bus.idle())
        try:
            await asyncio.wait_for(test(gateway, port, bus), 30)
        finally:
            idle.cancel()
            while RAW_WRITERS:
                RAW_WRITERS.pop().close()
            await gateway.stop()
            await asyncio.sleep(0)

    asyncio.run(main())
    for name, n in bus.stage.counters.items():  # the stage's counters, read like the gateway's
        board.count(name, n)
    return board


RAW_WRITERS: list[asyncio.StreamWriter] = []


async def raw_connection(port: int) -> tuple[asyncio.StreamReader, asyncio.StreamWriter]:
    client = LINK["client"]
    reader, writer = await asyncio.open_connection(
        "127.0.0.1", port, ssl=client, server_hostname="127.0.0.1" if client is not None else None
    )
    RAW_WRITERS.append(writer)  # closed when the test's gateway stops
    return reader, writer


async def read_frame(reader: asyncio.StreamReader, timeout: float = 5.0) -> dict[str, Any]:
    (length,) = HEADER.unpack(await asyncio.wait_for(reader.readexactly(4), timeout))
    return msgpack.unpackb(await asyncio.wait_for(reader.readexactly(length), timeout), raw=False)


async def read_until(reader: asyncio.StreamReader, kind: str, timeout: float = 5.0) -> dict[str, Any]:
    deadline = time.monotonic() + timeout
    while True:
        frame = await read_frame(reader, max(0.05, deadline - time.monotonic()))
        if frame["type"] == kind:
            return frame


def hello(headset_id: str = "hs1", token: str = "secret", **extra: Any) -> bytes:
    return encode_frame({"type": "hello", "headset_id": headset_id, "token": token, "versions": [1], **extra})


def standing(t: float) -> tuple[np.ndarray, float]:
    return np.array([0.0, 0.0, 1.6]), 0.0


@pytest.mark.parametrize(
    ("garbage", "code"),
    [
        (struct.pack(">I", 10_000_000), "frame_too_large"),
        (struct.pack(">I", 3) + b"\xc1\xc1\xc1", "bad_msgpack"),
        (encode_frame([1, 2, 3]), "not_a_map"),  # type: ignore[arg-type]
        (encode_frame({"kind": "hello"}), "no_type"),
        (encode_frame({"type": "pose", "t": 0}), "hello_expected"),
        (encode_frame({"type": "hello", "headset_id": "hs1", "versions": "one"}), "bad_field"),
        (encode_frame({"type": "hello", "headset_id": "hs/1", "token": "x", "versions": [1]}), "bad_field"),
        (hello(versions=[7]), "unsupported_version"),
    ],
)
def test_malformed_frames_close_that_connection_only_with_a_reason(garbage: bytes, code: str) -> None:
    async def test(gateway: Gateway, port: int, bus: RecordingBus) -> None:
        good = headset("hs1", standing, token="secret")
        await good.connect("127.0.0.1", port)
        reader, writer = await raw_connection(port)
        writer.write(garbage)
        error = await read_until(reader, "error")
        assert error["code"] == code
        assert await reader.read() == b""  # closed by the server
        await asyncio.sleep(0.2)
        assert not good.stats.closed and good.stats.welcome is not None
        await good.close()

    board = run_gateway(test)
    assert board.rejected(code) == 1


def test_bad_frames_after_hello_close_the_connection_and_are_counted() -> None:
    async def test(gateway: Gateway, port: int, bus: RecordingBus) -> None:
        for bad in (
            {"type": "pose", "t": 1.0, "p": [0, 0], "q": [0, 0, 0, 1]},
            {"type": "pose", "t": 1.0, "p": [0, 0, float("nan")], "q": [0, 0, 0, 1]},
            {"type": "pose", "t": 1.0, "p": [0, 0, 0], "q": [0, 0, 0, 2]},
            {"type": "teleport"},
            {"type": "calibrate", "action": "explode"},
        ):
            reader, writer = await raw_connection(port)
            writer.write(hello() + encode_frame(bad))
            await read_until(reader, "welcome")
            assert (await read_until(reader, "error"))["code"] in ("bad_field", "unknown_type")
            writer.close()

    board = run_gateway(test)
    assert board.rejected("bad_field") == 4 and board.rejected("unknown_type") == 1


@settings(max_examples=30, deadline=None)
@given(blob=st.binary(min_size=1, max_size=300))
def test_random_bytes_never_break_the_server(blob: bytes) -> None:
    async def test(gateway: Gateway, port: int, bus: RecordingBus) -> None:
        reader, writer = await raw_connection(port)
        writer.write(blob)
        writer.write_eof()
        try:
            while await asyncio.wait_for(reader.read(4096), 5):
                pass
        except ConnectionError:
            pass
        # The server still serves a proper client afterwards.
        reader2, writer2 = await raw_connection(port)
        writer2.write(hello())
        assert (await read_until(reader2, "welcome"))["version"] == 1
        writer2.close()

    run_gateway(test, auth_timeout_s=0.5)


def test_a_wrong_token_is_refused_and_a_silent_connection_gets_nothing() -> None:
    async def test(gateway: Gateway, port: int, bus: RecordingBus) -> None:
        reader, writer = await raw_connection(port)
        writer.write(hello(token="guess"))
        assert (await read_frame(reader))["code"] == "auth_failed"
        silent_reader, _ = await raw_connection(port)
        started = time.monotonic()
        assert await asyncio.wait_for(silent_reader.read(), 5) == b""  # closed, not a byte sent
        assert 0.4 < time.monotonic() - started < 3.0

    board = run_gateway(test, auth_timeout_s=0.5)
    assert board.rejected("auth_failed") == 1 and board.rejected("no_hello") == 1


def test_a_headset_that_goes_silent_is_closed() -> None:
    async def test(gateway: Gateway, port: int, bus: RecordingBus) -> None:
        reader, writer = await raw_connection(port)
        writer.write(hello())
        await read_until(reader, "welcome")
        heartbeat = await read_until(reader, "heartbeat", timeout=3)
        assert heartbeat["t"] > 0
        error = await read_until(reader, "error", timeout=5)
        assert error["code"] == "heartbeat_timeout"

    run_gateway(test, heartbeat_every_s=0.2, silence_timeout_s=1.0)


def test_poses_reach_the_bus_in_server_time_and_right_handed_z_up() -> None:
    async def test(gateway: Gateway, port: int, bus: RecordingBus) -> None:
        client = headset("hs1", standing, token="secret", clock_offset_s=-50.0)
        await client.connect("127.0.0.1", port)
        await asyncio.sleep(2.5)  # two pings for the clock offset
        await client.close()
        late = [p for p in bus.poses if p.stamp_s > bus.poses[0].stamp_s + 1.5]
        assert late and all(abs(p.stamp_s - (p.device_stamp_s + 50.0)) < 0.05 for p in late)
        expected = client.slam_frame.apply(np.array([0.0, 0.0, 1.6]))
        assert np.allclose(late[-1].position_m, expected, atol=1e-6)
        assert 60 < len(bus.poses) / 2.5 < 80  # 72 Hz

    run_gateway(test)


def tracks_at(
    stamp: float, targets: list[tuple[int, tuple[float, float, float], tuple[float, float, float]]]
) -> TrackList:
    return TrackList(
        stamp_s=stamp,
        frame_id="site",
        tracks=[
            Track(
                track_id=tid,
                state="confirmed",
                object_class="cyclist",
                class_confidence=0.8,
                position_m=p,
                velocity_mps=v,
                covariance=np.eye(6) * 0.01,
                box=Box(center_m=p, size_m=(1.6, 0.6, 1.7), yaw_rad=0.3),
                age_s=1.0,
                hits=5,
                misses=0,
            )
            for tid, p, v in targets
        ],
    )


def calibrated(headset: str, frame: RigidTransform, ego: int | None = None) -> FrameTransform:
    quality = TransformQuality(rmse_m=0.05, samples=100, path_length_m=10, mode="4dof", ego_track_id=ego)
    return site_transform_message(headset, frame, stamp_s=time.time(), slam_session_id="s1", quality=quality)


@pytest.mark.parametrize("convention", ["unity", "rh_zup"])
def test_hazards_arrive_in_the_headset_frame_and_convention_without_the_wearer(convention: str) -> None:
    async def test(gateway: Gateway, port: int, bus: RecordingBus) -> None:
        client = headset("hs1", standing, token="secret", convention=convention)  # type: ignore[arg-type]
        await client.connect("127.0.0.1", port)
        await asyncio.sleep(0.3)
        bus.on_transform(calibrated("hs1", client.slam_frame, ego=1))
        now = time.time()
        bus.on_tracks(
            tracks_at(now, [(1, (0.0, 0.0, 0.9), (0, 0, 0)), (2, (4.0, 1.0, 0.85), (0, 0, 0))]), now
        )
        await asyncio.sleep(0.2)
        frame = client.stats.last_hazards
        assert frame is not None and [i["id"] for i in frame["items"]] == [2]
        item = frame["items"][0]
        expected_rh = client.slam_frame.apply(np.array([4.0, 1.0, 0.85]))
        got_rh = conventions.point_to_rh(convention, item["p"])  # type: ignore[arg-type]
        assert np.allclose(got_rh, expected_rh, atol=1e-6)
        assert item["distance_m"] == pytest.approx(math.hypot(4.0, 1.0), abs=1e-6)
        assert item["cue"] == "box" and item["source"] == "lidar" and item["class"] == "cyclist"
        assert client.stats.calibration is not None and client.stats.calibration["status"] == "calibrated"
        await client.close()

    run_gateway(test)


def test_a_tentative_track_is_not_a_hazard() -> None:
    async def test(gateway: Gateway, port: int, bus: RecordingBus) -> None:
        client = headset("hs1", standing, token="secret")
        await client.connect("127.0.0.1", port)
        await asyncio.sleep(0.3)
        bus.on_transform(calibrated("hs1", client.slam_frame))
        now = time.time()
        tracks = tracks_at(now, [(3, (4.0, 1.0, 0.85), (0, 0, 0)), (4, (2.0, -1.0, 0.85), (-3.0, 0, 0))])
        young = tracks.tracks[1].model_copy(update={"state": "tentative", "hits": 1, "age_s": 0.0})
        bus.on_tracks(tracks.model_copy(update={"tracks": [tracks.tracks[0], young]}), now)
        await asyncio.sleep(0.2)
        frame = client.stats.last_hazards
        assert frame is not None and [i["id"] for i in frame["items"]] == [3]
        await client.close()

    run_gateway(test)


def test_tracks_are_predicted_to_the_send_time() -> None:
    async def test(gateway: Gateway, port: int, bus: RecordingBus) -> None:
        client = headset(
            "hs1", standing, token="secret", convention="rh_zup", slam_frame=RigidTransform.identity()
        )
        await client.connect("127.0.0.1", port)
        await asyncio.sleep(0.4)
        bus.on_transform(calibrated("hs1", RigidTransform.identity()))
        stamp = time.time() - 0.3  # 0.3 s old: still young enough to predict from
        bus.on_tracks(tracks_at(stamp, [(5, (10.0, 0.0, 0.9), (-4.0, 0.0, 0.0))]), time.time())
        await asyncio.sleep(0.2)
        frame = client.stats.last_hazards
        assert frame is not None and not frame["stale"]
        assert frame["data_age_s"] == pytest.approx(frame["t"] - stamp)
        x = frame["items"][0]["p"][0]
        assert x == pytest.approx(10.0 - 4.0 * (frame["t"] - stamp), abs=1e-6)
        assert frame["items"][0]["ttc_other_s"] == pytest.approx(x / 4.0, abs=0.1)
        await client.close()

    run_gateway(test, idle_after_s=10.0)


def test_teammates_come_as_hazards_and_are_not_duplicated_by_lidar_tracks() -> None:
    async def test(gateway: Gateway, port: int, bus: RecordingBus) -> None:
        client = headset("hs1", standing, token="secret", group="team", convention="rh_zup")
        await client.connect("127.0.0.1", port)
        await asyncio.sleep(0.3)
        assert bus.groups and bus.groups[0].action == "join"
        member_to_group = client.slam_frame.inverse()  # the group frame is the site here
        bus.on_group_transform(
            calibrated("hs1", member_to_group).model_copy(update={"frame_id": "site", "group_id": "team"})
        )

        def teammate(p: tuple[float, float, float]) -> SharedPose:
            return SharedPose(
                stamp_s=time.time(),
                frame_id="site",
                group_id="team",
                headset_id="hs2",
                position_m=p,
                orientation_xyzw=(0, 0, 0, 1),
                velocity_mps=(0.0, -1.0, 0.0),
            )

        bus.on_shared_pose(teammate((2.0, 5.0, 1.6)))
        await asyncio.sleep(0.3)  # no LiDAR: the idle timer sends teammates
        items = client.stats.last_hazards["items"]  # type: ignore[index]
        assert [i["source"] for i in items] == ["teammate"] and items[0]["id"] == "hs2"
        bus.on_transform(calibrated("hs1", client.slam_frame))
        now = time.time()
        bus.on_tracks(tracks_at(now, [(9, (2.2, 5.1, 0.9), (0.0, -1.0, 0.0))]), now)
        await asyncio.sleep(0.1)
        items = client.stats.last_hazards["items"]  # type: ignore[index]
        assert [i["source"] for i in items] == ["lidar"]
        await client.close()

    run_gateway(test)


def test_a_slow_reader_gets_the_newest_hazards_and_memory_stays_bounded() -> None:
    async def test(gateway: Gateway, port: int, bus: RecordingBus) -> None:
        reader, writer = await raw_connection(port)
        writer.write(hello(convention="rh_zup"))
        await read_until(reader, "welcome")
        for _k in range(5):
            writer.write(
                encode_frame({"type": "pose", "t": time.time(), "p": [0, 0, 1.6], "q": [0, 0, 0, 1]})
            )
            await asyncio.sleep(0.01)
        bus.on_transform(calibrated("hs1", RigidTransform.identity()))
        targets = [(k, (5.0 + k, 1.0, 0.9), (0.0, 0.0, 0.0)) for k in range(40)]
        pose = {"type": "pose", "p": [0, 0, 1.6], "q": [0, 0, 0, 1]}
        for n in range(3000):  # far more than the socket buffers hold while nobody reads
            bus.on_tracks(tracks_at(time.time(), targets), time.time())
            if n % 20 == 0:  # the wearer stays fresh however slow this machine is
                writer.write(encode_frame({**pose, "t": time.time()}))
                await asyncio.sleep(0)
            if gateway.board.counter("hazard_frames_dropped") > 100:
                break
        conn = gateway.connections["hs1"]
        assert conn.transport.get_write_buffer_size() < 4 * gateway.config.write_buffer_limit
        assert gateway.board.counter("hazard_frames_dropped") > 0
        # Reading again, the last frame is the newest one. The headset answers heartbeats while it reads
        # the backlog (over TLS on a loaded machine reading it took longer than the heartbeat timeout)
        seqs = []
        last_sent = time.monotonic()
        while True:
            try:
                frame = await read_frame(reader, timeout=1.0)
            except TimeoutError:
                break
            if frame["type"] == "hazards":
                seqs.append(frame["seq"])
            if time.monotonic() - last_sent > 0.5:
                writer.write(encode_frame({"type": "heartbeat"}))
                last_sent = time.monotonic()
        assert seqs[-1] == conn.seq

    run_gateway(test)


def test_a_reconnecting_headset_resumes_its_session_and_calibration() -> None:
    async def test(gateway: Gateway, port: int, bus: RecordingBus) -> None:
        client = headset("hs1", standing, token="secret")
        await client.connect("127.0.0.1", port)
        await asyncio.sleep(0.3)
        bus.on_transform(calibrated("hs1", client.slam_frame))
        await asyncio.sleep(0.1)
        first = client.stats.welcome
        await client.close()
        client.stats.calibration = None
        await client.connect("127.0.0.1", port, resume=True)
        await asyncio.sleep(0.3)
        assert client.stats.welcome["resumed"] and client.stats.welcome["session_id"] == first["session_id"]  # type: ignore[index]
        assert client.stats.calibration is not None and client.stats.calibration["status"] == "calibrated"
        await client.close()

    board = run_gateway(test)
    assert board.counter("sessions_resumed") == 1


def test_calibrate_and_group_frames_become_bus_commands() -> None:
    async def test(gateway: Gateway, port: int, bus: RecordingBus) -> None:
        reader, writer = await raw_connection(port)
        writer.write(hello(group="team", primary=True))
        await read_until(reader, "welcome")
        writer.write(encode_frame({"type": "calibrate", "action": "start"}))
        writer.write(encode_frame({"type": "group", "action": "anchor"}))
        writer.write(encode_frame({"type": "ping", "t0": 5.0}))
        pong = await read_until(reader, "pong")
        assert pong["t0"] == 5.0 and pong["t2"] >= pong["t1"]
        assert [c.action for c in bus.commands] == ["start"]
        assert [(g.action, g.primary) for g in bus.groups] == [("join", True), ("anchor", False)]

    run_gateway(test)


def test_gateway_service_bridges_a_headset_and_the_bus(processes, router_endpoint: str) -> None:
    import signal

    from shared.bus import BusSettings, Inbox, open_bus
    from shared.schemas import HeadsetPose, decode
    from shared.topics import Topics
    from tests.conftest import free_port, wait_until

    topics = Topics("gw")
    port = free_port()
    proc = processes.python(
        "-m", "services.tcp_gateway", "--bus.site", "gw", "--bus.connect", router_endpoint,
        "--port", str(port), "--host", "127.0.0.1", "--tokens", '{"hs1": "secret"}', "--allow-plaintext",
    )  # fmt: skip
    stage = processes.python("-m", "services.hazards", "--bus.site", "gw", "--bus.connect", router_endpoint)
    inbox = Inbox()
    with open_bus(BusSettings(site="gw", connect=[router_endpoint])) as bus:
        for service in ("tcp_gateway", "hazards"):
            assert wait_until(lambda s=service: bool(bus.alive_keys(topics.alive(s, "*"), 1.0)), 20.0)
        bus.subscribe(topics.headset_pose("hs1"), inbox, depth=1000)
        transforms = bus.publisher(topics.headset_transform("hs1"), FrameTransform)
        tracks = bus.publisher(topics.tracks(), TrackList)

        async def connected() -> HeadsetClient:
            client = HeadsetClient("hs1", standing, token="secret")
            await client.connect("127.0.0.1", port)
            await asyncio.sleep(0.5)
            transforms.put(calibrated("hs1", client.slam_frame))
            for _ in range(10):
                now = time.time()
                tracks.put(tracks_at(now, [(3, (6.0, 2.0, 0.9), (-2.0, 0.0, 0.0))]))
                await asyncio.sleep(0.1)
            await client.close()
            return client

        client = asyncio.run(connected())
        poses = []
        while (sample := inbox.get(0.2)) is not None:
            poses.append(decode(sample.payload, HeadsetPose))
    assert client.stats.calibration is not None and client.stats.calibration["status"] == "calibrated"
    assert client.stats.hazard_frames >= 5 and client.stats.last_hazards is not None
    assert client.stats.last_hazards["items"][0]["id"] == 3
    assert len(poses) > 50 and poses[-1].headset_id == "hs1"
    for p in (proc, stage):
        p.send_signal(signal.SIGTERM)
        assert p.wait(10) == 0


def test_broadcast_only_benchmark_times_the_real_broadcast() -> None:
    from arcas.bench.gateway import broadcast_only

    result = broadcast_only(clients=5, targets=3, rounds=10)
    assert result["broadcast_p50_ms"] > 0 and result["baseline_relay_p50_ms"] > 0  # type: ignore[operator]
    assert result["broadcast_p90_ms"] >= result["broadcast_p50_ms"]  # type: ignore[operator]


def test_arcas_headset_help_says_how_to_point_it_at_a_gateway_and_a_trajectory(processes) -> None:
    proc = processes.python("-m", "arcas", "headset", "--help")
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 0
    for option in ("--gateway", "--token", "--scene", "--agent", "--walk", "--convention"):
        assert option in out


def test_a_turning_vehicle_is_a_risk_before_its_straight_line_says_so() -> None:
    from services.hazards.risk import TurnRates

    # Heading south at 6.5 m/s, turning towards a pedestrian walking north: 0.6 rad/s to the left.
    args = ([10.0, -3, 1.6], [0, 1.1, 0], [0, 1.0, 0], [-4.0, 12, 1.0], [0, -6.5, 0])
    straight = one(*args)
    wearer_p, wearer_v, forward, p, v = (np.array(a, float) for a in args)
    turning = compute(wearer_p, wearer_v, forward, Targets(p[None], v[None]), CueSettings(), np.array([0.6]))
    assert straight.risk == ["low"] and straight.closest_dist_m[0] > 10
    assert turning.risk != ["low"] and turning.closest_dist_m[0] < 3.0
    rates = TurnRates()
    for k in range(5):  # the heading turns 0.06 rad per 0.1 s
        heading = -np.pi / 2 + 0.06 * k
        estimate = rates.update([7], 0.1 * k, np.array([[np.cos(heading) * 6.5, np.sin(heading) * 6.5, 0.0]]))
    assert estimate[0] == pytest.approx(0.6, rel=0.1)
    # the same turn seen on a track still converging (younger than min_age_s) gives no rate
    young = TurnRates()
    for k in range(5):
        heading = -np.pi / 2 + 0.06 * k
        v = np.array([[np.cos(heading) * 6.5, np.sin(heading) * 6.5, 0.0]])
        estimate = young.update([7], 0.1 * k, v, np.array([0.1 * k]))
    assert estimate[0] == 0.0


def test_two_gateways_share_one_port_and_every_headset_is_served() -> None:
    from tests.conftest import free_port

    async def main() -> None:
        port = free_port()
        boards = [StatusBoard("tcp_gateway", f"g{k}") for k in range(2)]
        gateways = [
            Gateway(
                GatewayConfig(
                    host="127.0.0.1",
                    port=port,
                    open_access=True,
                    reuse_port=True,
                    tls=LINK["server"],
                    tls_engine=LINK["engine"],
                ),
                RecordingBus(),
                b,
            )
            for b in boards
        ]
        for gateway in gateways:
            assert await gateway.start() == port
        clients = [headset(f"h{k}", standing) for k in range(16)]
        for client in clients:
            await client.connect("127.0.0.1", port)
        await asyncio.sleep(0.5)
        assert all(c.stats.welcome is not None for c in clients)
        counts = [len(g.connections) for g in gateways]
        assert sum(counts) == 16
        for client in clients:
            await client.close()
        for gateway in gateways:
            await gateway.stop()

    asyncio.run(main())


@settings(max_examples=60, deadline=None)
@given(
    headsets=st.integers(1, 5),
    targets=st.integers(0, 20),
    seed=st.integers(0, 2**31),
)
def test_hazard_bytes_built_with_numpy_are_what_msgpack_packs_for_the_list_form(
    headsets: int, targets: int, seed: int
) -> None:
    import msgpack

    from services.tcp_gateway import wire

    rng = np.random.default_rng(seed)
    shape = (headsets, targets)
    p = rng.normal(0, 30, (*shape, 3))
    ttc = np.where(rng.random(shape) < 0.4, np.nan, rng.uniform(0, 1e4, shape))
    eip = rng.normal(0, 1e6, (*shape, 3))
    valid = rng.random(shape) < 0.7
    ids: list[int | str] = [int(i) for i in rng.integers(-(2**40), 2**40, targets)]
    ids[: targets // 3] = [f"headset-{k}" for k in range(targets // 3)]  # teammates have string ids
    words = [None, "left", "x" * 40]
    label = rng.integers(0, 3, shape)

    # the items of every headset one after the other, as the gateway lays them out
    flat = headsets * targets
    seg = wire.Segments((flat,))
    seg.fixed(wire.item_header())
    table, lengths = wire.byte_table([msgpack.packb(i) + msgpack.packb("lidar") for i in ids] or [b""])
    which = np.tile(np.arange(targets), headsets)
    seg.variable(table[which], lengths[which])
    seg.fixed(wire.float_block(p.reshape(flat, 3), fixarray=True))
    seg.nullable(wire.float_block(ttc.reshape(flat, 1), fixarray=False), np.isnan(ttc.reshape(flat)))
    seg.nullable(wire.float_block(eip.reshape(flat, 3), fixarray=True), np.isnan(ttc.reshape(flat)))
    words_table, words_len = wire.byte_table([msgpack.packb(w) for w in words])
    seg.variable(words_table[label.reshape(flat)], words_len[label.reshape(flat)])
    # the 18-field header is what this test does not vary: pad each item to 18 fields with fixed ones
    for _ in range(18 - 6):
        seg.fixed(wire.float_block(np.ones((1, 1)), fixarray=False))
    counts = valid.sum(axis=1).tolist()
    row_of = np.repeat(np.arange(headsets), targets)
    built = wire.frames(
        [7 + h for h in range(headsets)],
        1.5,
        1.25,
        0.25,
        False,
        counts,
        seg.row_bytes(valid.reshape(flat), row_of, headsets),
    )
    for h, frame in enumerate(built):
        assert int.from_bytes(frame[:4], "big") == len(frame) - 4
        body = frame[4:]
        expected_items = [
            [
                ids[k], "lidar", p[h, k].tolist(),
                None if np.isnan(ttc[h, k]) else float(ttc[h, k]),
                None if np.isnan(ttc[h, k]) else eip[h, k].tolist(),
                words[label[h, k]], *[1.0] * 12,
            ]
            for k in range(targets)
            if valid[h, k]
        ]  # fmt: skip
        expected = {
            "type": "hazards",
            "seq": 7 + h,
            "t": 1.5,
            "track_stamp": 1.25,
            "data_age_s": 0.25,
            "stale": False,
            "items": expected_items,
        }
        assert body == msgpack.packb(expected, use_bin_type=True)


def test_the_wearer_velocity_is_taken_over_the_last_fifth_of_a_second_of_poses() -> None:
    from services.hazards.core import VELOCITY_WINDOW_S
    from shared.schemas import HeadsetPose

    stage = HazardStage()
    now = time.time()
    start = now - 200 / 72
    for k in range(200):  # 72 Hz, walking +x at 1.2 m/s, then stopping for the last 0.1 s
        t = start + k / 72
        x = 1.2 * (min(t, now - 0.1) - start)
        stage.on_pose(
            HeadsetPose(
                stamp_s=t, frame_id="hs1", headset_id="hs1", position_m=(x, 0.0, 1.6),
                orientation_xyzw=(0.0, 0.0, 0.0, 1.0), slam_session_id="s1", device_stamp_s=t,
            )
        )  # fmt: skip
    state = stage.wearers["hs1"]
    span = state.poses[-1][0] - state.poses[0][0]
    assert VELOCITY_WINDOW_S <= span < VELOCITY_WINDOW_S + 1.5 / 72  # bounded by time, not by count
    vx, vy, _ = stage.rows.velocity[state.slot]
    # the mean velocity over the window: walking until 0.1 s ago, standing since
    t_last = state.poses[-1][0]
    walked = (now - 0.1) - (t_last - span)
    assert vx == pytest.approx(1.2 * walked / span, rel=1e-4) and vy == 0.0  # epoch stamps: ~1e-7 s
    assert tuple(stage.rows.forward[state.slot]) == pytest.approx((1.0, 0.0, 0.0))


# --- observers (the web view's wearer view) ---------------------------------------------------------------


async def watched_headset(
    port: int, bus: RecordingBus, targets: list[Any], updates: int
) -> tuple[HeadsetClient, Any, dict[int, dict[str, Any]]]:
    """A calibrated headset hs1 standing at its SLAM origin, the observer ``web`` watching it, and
    ``updates`` track lists of ``targets``; returns both and the headset's frames by seq."""
    from shared.headset_protocol.observer import Observer

    got: dict[int, dict[str, Any]] = {}
    client = headset("hs1", standing, token="secret", on_hazards=lambda m: got.__setitem__(m["seq"], m))
    await client.connect("127.0.0.1", port)
    observer = Observer("web", "watch", "hs1", "127.0.0.1", port, tls=LINK["client"])
    observer.start()
    await asyncio.sleep(0.3)
    bus.on_transform(calibrated("hs1", client.slam_frame, ego=1))
    for _ in range(updates):
        now = time.time()
        bus.on_tracks(tracks_at(now, targets), now)
        await asyncio.sleep(0.1)
    return client, observer, got


def test_an_observer_is_sent_exactly_what_the_watched_headset_is_sent_and_its_poses() -> None:
    async def test(gateway: Gateway, port: int, bus: RecordingBus) -> None:
        targets = [(2, (4.0, 1.0, 0.85), (0.5, 0, 0)), (3, (0.5, 2.5, 0.9), (0, 0, 0))]
        client, observer, got = await watched_headset(port, bus, targets, 5)
        watched = observer.watched
        assert watched.welcome is not None and watched.welcome["observing"] == "hs1"
        assert watched.calibration is not None and watched.calibration["status"] == "calibrated"
        assert watched.hazards is not None and len(watched.seqs) >= 5
        for seq in watched.seqs:  # the same frames: same seq, same items, same prediction time
            assert seq in got
        frame = watched.hazards
        assert frame["items"] == got[frame["seq"]]["items"] and frame["t"] == got[frame["seq"]]["t"]
        assert sorted(i["cue"] for i in frame["items"]) == ["arrow", "box"]
        pose = watched.pose  # as the headset sent it: Unity convention, its SLAM frame
        assert pose is not None and pose["convention"] == "unity" and pose["fov_deg"] == 106.0
        expected = client.pose_frame(time.time())["p"]
        assert np.allclose(pose["p"], expected, atol=1e-6)
        assert gateway.board.counter("observer_frames_sent") >= 5
        n_poses = len(bus.poses)
        await observer.close()
        await client.close()
        assert all(p.headset_id == "hs1" for p in bus.poses[:n_poses])  # the observer published nothing

    board = run_gateway(test, tokens={"hs1": "secret", "web": "watch"}, observers=frozenset({"web"}))
    assert board.counter("observers_started") == 1


@pytest.mark.parametrize(
    ("who", "token", "extra", "code"),
    [
        ("hs2", "other", {"observe": "hs1"}, "not_an_observer"),  # a headset's token does not watch others
        ("web", "watch", {}, "observer_only"),  # the observer's token is never a headset
        ("web", "wrong", {"observe": "hs1"}, "auth_failed"),
        ("web", "watch", {"observe": "hs/1"}, "bad_field"),
    ],
)
def test_an_observer_must_be_one_and_authenticated(who: str, token: str, extra: dict, code: str) -> None:
    async def test(gateway: Gateway, port: int, bus: RecordingBus) -> None:
        reader, writer = await raw_connection(port)
        writer.write(hello(who, token, **extra))
        error = await read_until(reader, "error")
        assert error["code"] == code
        assert "hs1" not in gateway.observers

    run_gateway(test, tokens={"hs1": "secret", "hs2": "other", "web": "watch"}, observers=frozenset({"web"}))


def test_an_observer_is_read_only_and_observers_per_headset_are_capped() -> None:
    async def test(gateway: Gateway, port: int, bus: RecordingBus) -> None:
        reader, writer = await raw_connection(port)
        writer.write(hello("web", "watch", observe="hs1"))
        assert (await read_until(reader, "welcome"))["observing"] == "hs1"
        second, second_writer = await raw_connection(port)
        second_writer.write(hello("web", "watch", observe="hs1"))
        assert (await read_until(second, "error"))["code"] == "too_many_observers"
        writer.write(encode_frame({"type": "ping", "t0": 1.0}))
        assert (await read_until(reader, "pong"))["t0"] == 1.0
        for frame in (
            {"type": "pose", "t": time.time(), "p": [0, 0, 1.6], "q": [0, 0, 0, 1]},
            {"type": "calibrate", "action": "reset"},
        ):
            writer.write(encode_frame(frame))
            assert (await read_until(reader, "error"))["code"] == "read_only"
            reader, writer = await raw_connection(port)
            writer.write(hello("web", "watch", observe="hs1"))
            await read_until(reader, "welcome")
        await asyncio.sleep(0.1)
        assert bus.poses == [] and bus.commands == []

    board = run_gateway(
        test, tokens={"web": "watch"}, observers=frozenset({"web"}), max_observers_per_headset=1
    )
    assert board.rejected("read_only") == 2 and board.rejected("too_many_observers") == 1
