"""The hazards stage: its core's rows against the gateway's frames, its messages, and the service on Zenoh."""

from __future__ import annotations

import asyncio
import contextlib
import json
import signal
import threading
import time

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from arcas.bench.gateway import NoBus, Sink
from services.hazards.core import HazardConfig, HazardStage
from services.tcp_gateway.client import HeadsetClient
from services.tcp_gateway.server import Connection, Gateway, GatewayConfig, HeadsetState
from shared.alignment import RigidTransform
from shared.bus import BusSettings, Inbox, StatusBoard, open_bus
from shared.schemas import (
    FrameTransform,
    GroupCommand,
    HeadsetPose,
    SharedPose,
    SiteHazards,
    TrackList,
    decode,
    encode,
    hazard_list,
    headset_rows,
)
from shared.schemas.cli_codec import decode_to_json_line
from shared.topics import Topics
from tests.conftest import wait_until
from tests.test_cli_codec import _zenoh_cli
from tests.test_gateway import calibrated, standing, tracks_at


def pose(headset: str, t: float, p: tuple[float, float, float], yaw: float = 0.0) -> HeadsetPose:
    return HeadsetPose(
        stamp_s=t,
        frame_id=headset,
        headset_id=headset,
        position_m=p,
        orientation_xyzw=(0.0, 0.0, float(np.sin(yaw / 2)), float(np.cos(yaw / 2))),
        slam_session_id="s1",
        device_stamp_s=t,
    )


def walking(
    stage: HazardStage, headset: str, now: float, start: tuple[float, float], v: tuple[float, float]
) -> None:
    for k in range(20):
        t = now - 0.3 + k * 0.015
        x, y = start[0] + v[0] * (t - now), start[1] + v[1] * (t - now)
        stage.on_pose(pose(headset, t, (x, y, 1.6), yaw=float(np.arctan2(v[1], v[0])) if any(v) else 0.0))


def test_only_calibrated_headsets_get_lidar_items_and_never_their_own_track() -> None:
    stage = HazardStage(HazardConfig(sustain_hits=1))  # this update's risk by the rule
    now = time.time()
    walking(stage, "cal", now, (0.0, 0.0), (1.0, 0.0))
    walking(stage, "uncal", now, (0.0, 0.0), (1.0, 0.0))
    stage.on_transform(calibrated("cal", RigidTransform.identity(), ego=1))
    tracks = tracks_at(now, [(1, (0.0, 0.0, 0.9), (1.0, 0.0, 0.0)), (2, (6.0, 0.5, 0.9), (-2.0, 0.0, 0.0))])
    hazards = stage.update(tracks, now)
    assert hazards is not None and sorted(hazards.headset_ids) == ["cal", "uncal"]
    rows = headset_rows(hazards, "cal")
    assert [hazards.targets[t].id for t in rows["target"]] == [2]
    assert len(headset_rows(hazards, "uncal")) == 0
    # head-on at 3 m/s closing from 6 m: closest 0.5 m in 2 s, a high risk, in view
    assert rows["closest_dist_m"][0] == pytest.approx(0.5, abs=0.02)
    assert rows["closest_t_s"][0] == pytest.approx(2.0, abs=0.05)
    assert hazard_list(hazards, "cal").items[0].risk == "high"
    assert hazard_list(hazards, "cal").items[0].cue == "box"


def test_a_drifting_transform_places_nothing_until_calibrated_again() -> None:
    """Calibration found the transform wrong (drifting): hazards placed with it would be in the wrong
    place, so the wearer gets none from the LiDAR (the headset shows it is recalibrating)."""
    stage = HazardStage()
    now = time.time()
    walking(stage, "a", now, (0.0, 0.0), (1.0, 0.0))
    tracks = tracks_at(now, [(2, (6.0, 0.5, 0.9), (-2.0, 0.0, 0.0))])
    good = calibrated("a", RigidTransform.identity())
    stage.on_transform(good)
    assert len(headset_rows(stage.update(tracks, now), "a")) == 1
    stage.on_transform(good.model_copy(update={"status": "drifting"}))
    assert len(headset_rows(stage.update(tracks, now), "a")) == 0
    stage.on_transform(good)
    assert len(headset_rows(stage.update(tracks, now), "a")) == 1


def test_no_fresh_pose_means_no_rows_and_old_tracks_mean_stale() -> None:
    stage = HazardStage()
    now = time.time()
    assert stage.update(tracks_at(now, [(1, (3.0, 0.0, 0.9), (0.0, 0.0, 0.0))]), now) is None
    walking(stage, "a", now - 2.0, (0.0, 0.0), (0.0, 0.0))  # its last pose is 2 s old
    assert stage.update(None, now, idle=True) is None
    walking(stage, "a", now, (0.0, 0.0), (0.0, 0.0))
    stage.on_transform(calibrated("a", RigidTransform.identity()))
    hazards = stage.update(tracks_at(now - 0.6, [(1, (3.0, 0.0, 0.9), (0.0, 0.0, 0.0))]), now)
    assert hazards is not None and hazards.stale and len(hazards.items) == 0
    assert hazards.data_age_s == pytest.approx(0.6)
    assert stage.counters["stale_track_lists"] == 1


def test_teammates_need_a_group_and_its_transform() -> None:
    stage = HazardStage()
    now = time.time()
    walking(stage, "a", now, (0.0, 0.0), (0.0, 0.0))
    mate = SharedPose(
        stamp_s=now, frame_id="site", group_id="team", headset_id="b",
        position_m=(2.0, 3.0, 1.6), orientation_xyzw=(0, 0, 0, 1), velocity_mps=(0.0, -1.0, 0.0),
    )  # fmt: skip
    stage.on_shared_pose(mate)
    hazards = stage.update(None, now, idle=True)
    assert hazards is not None and len(hazards.items) == 0  # not in the group yet
    stage.on_group_command(
        GroupCommand(stamp_s=now, frame_id="team", group_id="team", headset_id="a", action="join")
    )
    stage.on_group_transform(
        calibrated("a", RigidTransform.identity()).model_copy(update={"frame_id": "site", "group_id": "team"})
    )
    items = hazard_list(stage.update(None, now, idle=True), "a").items  # type: ignore[arg-type]
    assert [(i.id, i.source, i.object_class) for i in items] == [("b", "teammate", "pedestrian")]
    stage.on_group_command(
        GroupCommand(stamp_s=now, frame_id="team", group_id="team", headset_id="a", action="leave")
    )
    assert len(stage.update(None, now, idle=True).items) == 0  # type: ignore[union-attr]


def test_the_stage_forgets_the_headset_heard_from_least_recently_when_full() -> None:
    from services.hazards.core import HazardConfig

    stage = HazardStage(HazardConfig(max_headsets=3))
    now = time.time()
    for k in range(5):
        stage.on_pose(pose(f"h{k}", now + k, (0.0, 0.0, 1.6)))
    assert sorted(stage.wearers) == ["h2", "h3", "h4"] and stage.counters["headsets_forgotten"] == 2


@settings(max_examples=25, deadline=None)
@given(
    headsets=st.integers(1, 4),
    targets=st.integers(0, 8),
    seed=st.integers(0, 2**31),
    convention=st.sampled_from(["rh_zup", "unity"]),
    one_by_one=st.booleans(),
)
def test_the_gateways_frame_is_the_stages_list_predicted_to_the_send_time(
    headsets: int, targets: int, seed: int, convention: str, one_by_one: bool
) -> None:
    """Whatever the scene: each headset's hazards frame carries exactly its HazardList's items, in
    its convention, positions moved on by the velocity over the time between list and frame."""
    from shared.headset_protocol import conventions

    rng = np.random.default_rng(seed)
    now = time.time()
    stage = HazardStage()
    for h in range(headsets):
        hid = f"h{h}"
        walking(stage, hid, now, tuple(rng.uniform(-5, 5, 2)), tuple(rng.uniform(-1.5, 1.5, 2)))  # type: ignore[arg-type]
        frame = RigidTransform.from_yaw(float(rng.uniform(-3, 3)), [*rng.uniform(-10, 10, 2), 0.0])
        stage.on_transform(calibrated(hid, frame))
    tracks = tracks_at(
        now,
        [(k, (*rng.uniform(-15, 15, 2), 0.9), (*rng.uniform(-5, 5, 2), 0.0)) for k in range(targets)],  # type: ignore[misc]
    )
    hazards = stage.update(tracks, now)
    assert hazards is not None
    hazards = decode(encode(hazards), SiteHazards)

    sent = frames_of(hazards, [convention] * headsets, pack_one_by_one_up_to=10**6 if one_by_one else 0)
    for hid, raw in sent.items():
        frame = msgpack.unpackb(raw[4:])
        expected = hazard_list(hazards, hid)
        assert frame["track_stamp"] == expected.track_stamp_s and frame["stale"] == expected.stale
        assert len(frame["items"]) == len(expected.items)
        ahead = frame["t"] - expected.stamp_s
        for got, want in zip(frame["items"], expected.items, strict=True):
            (tid, source, cls, p, v, size, q, dist, bearing, ttc, ttc_o, eip, closest, closest_t, *labels) = (
                got
            )
            assert (tid, source, cls) == (want.id, want.source, want.object_class)
            moved = np.array(want.p) + np.array(want.v) * ahead
            assert np.allclose(conventions.point_to_rh(convention, p), moved, atol=1e-9)  # type: ignore[arg-type]
            assert np.allclose(conventions.point_to_rh(convention, v), want.v, atol=1e-12)  # type: ignore[arg-type]
            assert np.allclose(conventions.quat_to_rh(convention, q), want.q, atol=1e-12)  # type: ignore[arg-type]
            assert tuple(size) == want.size
            assert (dist, bearing, ttc, ttc_o) == (
                want.distance_m,
                want.bearing_deg,
                want.ttc_s,
                want.ttc_other_s,
            )
            assert (closest, closest_t) == (want.closest_dist_m, want.closest_t_s)
            assert (eip is None) == (want.eip is None)
            if eip is not None:
                assert np.allclose(conventions.point_to_rh(convention, eip), want.eip, atol=1e-9)  # type: ignore[arg-type]
            assert labels == [want.risk, want.cue, want.side, want.vertical]


def frames_of(
    hazards: SiteHazards, conventions: list[str], at: float | None = None, **config: object
) -> dict:
    """The hazards frame each headset ``h<k>`` (in ``conventions[k]``) gets from a gateway; at time ``at``."""
    from unittest import mock

    gateway = Gateway(GatewayConfig(**config), NoBus(), StatusBoard("tcp_gateway", "t"))  # type: ignore[arg-type]
    sinks = {}
    for h, convention in enumerate(conventions):
        conn = Connection(sinks.setdefault(f"h{h}", Sink(keep=True)), gateway.config)  # type: ignore[arg-type]
        conn.state = HeadsetState(f"h{h}", convention=convention)  # type: ignore[arg-type]
        gateway.connections[f"h{h}"] = conn
    with (
        mock.patch("services.tcp_gateway.server.time.time", return_value=at)
        if at
        else contextlib.nullcontext()
    ):
        gateway.on_hazards(hazards, hazards.stamp_s)
    return {hid: (sink.frames or [b""])[0] for hid, sink in sinks.items()}


@settings(max_examples=40, deadline=None)
@given(
    headsets=st.integers(1, 5),
    targets=st.integers(0, 12),
    seed=st.integers(0, 2**31),
    late_s=st.sampled_from([0.01, 0.6]),
)
def test_items_packed_one_by_one_are_the_bytes_of_the_array_pass(
    headsets: int, targets: int, seed: int, late_s: float
) -> None:
    """The gateway packs a few items one by one and many in one array pass: the same bytes either way,
    for every convention and teammate, fresh or too old to send (stale)."""
    rng = np.random.default_rng(seed)
    now = time.time()
    stage = HazardStage()
    for h in range(headsets):
        walking(stage, f"h{h}", now, tuple(rng.uniform(-5, 5, 2)), tuple(rng.uniform(-1.5, 1.5, 2)))  # type: ignore[arg-type]
        stage.on_transform(
            calibrated(f"h{h}", RigidTransform.from_yaw(float(rng.uniform(-3, 3)), [1.0, 2.0, 0.0]))
        )
        stage.on_group_command(
            GroupCommand(stamp_s=now, frame_id="g", group_id="g", headset_id=f"h{h}", action="join")
        )
        stage.on_group_transform(
            calibrated(f"h{h}", RigidTransform.identity()).model_copy(
                update={"frame_id": "site", "group_id": "g"}
            )
        )
        stage.on_shared_pose(
            SharedPose(
                stamp_s=now, frame_id="site", group_id="g", headset_id=f"h{h}",
                position_m=(*rng.uniform(-9, 9, 2), 1.6), orientation_xyzw=(0, 0, 0, 1),
                velocity_mps=(*rng.uniform(-2, 2, 2), 0.0),
            )
        )  # fmt: skip
    tracks = tracks_at(
        now, [(k, (*rng.uniform(-15, 15, 2), 0.9), (*rng.uniform(-5, 5, 2), 0.0)) for k in range(targets)]
    )  # type: ignore[misc]
    hazards = decode(encode(stage.update(tracks, now)), SiteHazards)  # type: ignore[arg-type]
    kinds = [("unity", "rh_zup")[int(k)] for k in rng.integers(0, 2, headsets)]
    one = frames_of(hazards, kinds, now + late_s, pack_one_by_one_up_to=10**6)
    many = frames_of(hazards, kinds, now + late_s, pack_one_by_one_up_to=0)
    assert one == many
    if late_s > 0.4:
        assert all(msgpack.unpackb(f[4:])["stale"] for f in one.values())


def test_the_zenoh_cli_codec_decodes_both_hazard_messages() -> None:
    stage = HazardStage()
    now = time.time()
    walking(stage, "a", now, (0.0, 0.0), (1.0, 0.0))
    stage.on_transform(calibrated("a", RigidTransform.identity()))
    hazards = stage.update(tracks_at(now, [(4, (5.0, 1.0, 0.9), (-1.0, 0.0, 0.0))]), now)
    assert hazards is not None
    line = json.loads(decode_to_json_line("arcas/demo/headsets/a/hazards", encode(hazard_list(hazards, "a"))))
    assert line["msg_type"] == "headset.HazardList" and line["items"][0]["id"] == 4
    assert line["items"][0]["object_class"] == "cyclist"
    site = json.loads(decode_to_json_line("arcas/demo/hazards", encode(hazards)))
    assert site["msg_type"] == "headset.SiteHazards" and site["items"]["shape"] == [1]


def test_hazards_service_publishes_the_site_list_and_a_headsets_list_only_while_subscribed(
    processes, router_endpoint: str
) -> None:
    topics = Topics("hz")
    processes.python("-m", "services.hazards", "--bus.site", "hz", "--bus.connect", router_endpoint)
    with open_bus(BusSettings(site="hz", connect=[router_endpoint])) as bus:
        assert wait_until(lambda: bool(bus.alive_keys(topics.alive("hazards", "*"), 1.0)), 20.0)
        poses = bus.publishers(topics.headset_pose, HeadsetPose)
        bus.publisher(topics.headset_transform("w1"), FrameTransform).put(
            calibrated("w1", RigidTransform.identity())
        )
        tracks = bus.publisher(topics.tracks(), TrackList)
        site_inbox = Inbox()
        bus.subscribe(topics.hazards(), site_inbox, depth=100)

        def play(seconds: float) -> None:
            end = time.time() + seconds
            while time.time() < end:
                now = time.time()
                for _ in range(7):
                    poses.put(("w1",), pose("w1", time.time(), (0.0, 0.0, 1.6)))
                    time.sleep(0.014)
                tracks.put(tracks_at(now, [(7, (4.0, 0.5, 0.9), (-1.0, 0.0, 0.0))]))

        play(1.5)
        status = lambda: bus.get_json(topics.status("hazards", "*"), 2.0)[0][1]  # noqa: E731
        assert status()["counters"].get("headset_lists_published", 0) == 0  # nobody listens: not built
        # the zenoh CLI with ARCAS's decoder, as an operator would look at one wearer's hazards
        cli = processes.start(
            [_zenoh_cli(), "--mode", "client", "--connect", router_endpoint, "subscribe",
             "-k", topics.headset_hazards("w1"), "--decoder", "arcas"]
        )  # fmt: skip
        lines: list[str] = []
        threading.Thread(target=lambda: lines.extend(iter(cli.stdout.readline, "")), daemon=True).start()
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and not any('"headset.HazardList"' in ln for ln in lines):
            play(0.5)
        cli.terminate()
        cli.wait(10)
        lists = [json.loads(ln) for ln in lines if '"headset.HazardList"' in ln]
        assert lists and lists[-1]["key"] == topics.headset_hazards("w1") and lists[-1]["headset_id"] == "w1"
        item = lists[-1]["items"][0]
        assert len(lists[-1]["items"]) == 1 and item["id"] == 7 and item["risk"] == "medium"  # 0.5 m in 4 s
        sites = []
        while (sample := site_inbox.get(0.2)) is not None:
            sites.append(decode(sample.payload, SiteHazards))
        assert sum(not s.idle for s in sites) >= 20 and sites[-1].headset_ids == ["w1"]
        assert status()["counters"]["headset_lists_published"] >= len(lists)


def test_a_headset_through_the_gateway_and_the_stage_as_processes(processes, router_endpoint: str) -> None:
    """The wiring of ``arcas up`` for hazards: tracks on the bus, the stage, the gateway, a headset."""
    from tests.conftest import free_port

    topics = Topics("hzgw")
    port = free_port()
    gateway = processes.python(
        "-m", "services.tcp_gateway", "--bus.site", "hzgw", "--bus.connect", router_endpoint,
        "--port", str(port), "--host", "127.0.0.1", "--open-access", "--allow-plaintext",
    )  # fmt: skip
    stage = processes.python("-m", "services.hazards", "--bus.site", "hzgw", "--bus.connect", router_endpoint)
    with open_bus(BusSettings(site="hzgw", connect=[router_endpoint])) as bus:
        for service in ("tcp_gateway", "hazards"):
            assert wait_until(lambda s=service: bool(bus.alive_keys(topics.alive(s, "*"), 1.0)), 20.0)
        tracks = bus.publisher(topics.tracks(), TrackList)

        async def headset() -> HeadsetClient:
            client = HeadsetClient("hs1", standing, convention="rh_zup", slam_frame=RigidTransform.identity())
            await client.connect("127.0.0.1", port)
            await asyncio.sleep(0.5)
            bus.publisher(topics.headset_transform("hs1"), FrameTransform).put(
                calibrated("hs1", RigidTransform.identity())
            )
            for _ in range(15):
                tracks.put(tracks_at(time.time(), [(3, (6.0, 2.0, 0.9), (-2.0, 0.0, 0.0))]))
                await asyncio.sleep(0.1)
            with_items = client.stats.last_hazards
            stage.send_signal(signal.SIGTERM)  # the stage stops: the gateway says "no data" on its own
            assert stage.wait(10) == 0
            await asyncio.sleep(0.8)
            await client.close()
            return client, with_items  # type: ignore[return-value]

        client, with_items = asyncio.run(headset())  # type: ignore[misc]
    assert with_items is not None and [i["id"] for i in with_items["items"]] == [3]
    last = client.stats.last_hazards
    assert last is not None and last["stale"] and last["items"] == []
    gateway.send_signal(signal.SIGTERM)
    assert gateway.wait(10) == 0


@pytest.mark.parametrize(
    "forged",
    [
        {"counts": np.array([2], np.int32)},  # 1 item, counted as 2
        {"counts": np.array([1, 0], np.int32)},  # 2 counts for 1 headset
        {"targets": []},  # the item's target is not there
    ],
)
def test_a_forged_site_list_that_would_index_out_of_range_is_refused(forged: dict) -> None:
    """What the gateway indexes with is checked when the message is decoded: refused and counted."""
    from shared.errors import SchemaError

    stage = HazardStage()
    now = time.time()
    walking(stage, "a", now, (0.0, 0.0), (0.0, 0.0))
    stage.on_transform(calibrated("a", RigidTransform.identity()))
    good = stage.update(tracks_at(now, [(4, (5.0, 1.0, 0.9), (-1.0, 0.0, 0.0))]), now)
    assert good is not None and len(good.items) == 1
    bad = good.model_copy(update=forged)
    with pytest.raises(SchemaError) as refused:
        decode(encode(bad), SiteHazards)
    assert refused.value.reason == "invalid_fields"


@settings(max_examples=200, deadline=None)
@given(
    headsets=st.integers(1, 4),
    targets=st.integers(0, 9),
    seed=st.integers(0, 2**31),
    arrow_ttc_s=st.sampled_from([None, 4.0]),
)
def test_the_compiled_pairs_are_the_array_definitions_bit_for_bit(
    headsets: int, targets: int, seed: int, arrow_ttc_s: float | None
) -> None:
    """The stage runs a compiled loop; the array code is the reference: every field identical, standing
    and walking wearers, still and moving targets, turning ones along their arcs."""
    from services.hazards.risk import compute_batch, compute_batch_numpy

    rng = np.random.default_rng(seed)
    shape = (headsets, targets)
    args = (
        rng.normal(0, 5, (headsets, 3)),
        rng.normal(0, 1, (headsets, 3)) * rng.integers(0, 2, (headsets, 1)),  # some stand
        rng.normal(0, 1, (headsets, 3)),
        rng.normal(0, 10, (*shape, 3)),
        rng.normal(0, 3, (*shape, 3)) * rng.integers(0, 2, (*shape, 1)),  # some still
        rng.uniform(60, 180, headsets),
        3.0,
        arrow_ttc_s,
        rng.normal(0, 0.4, shape) * rng.integers(0, 2, shape),  # some turn
    )
    compiled, reference = compute_batch(*args), compute_batch_numpy(*args)
    for name in reference.__dataclass_fields__:
        np.testing.assert_array_equal(getattr(compiled, name), getattr(reference, name), err_msg=name)
