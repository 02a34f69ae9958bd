"""Every message survives encode -> decode unchanged; every kind of bad payload gives a clear SchemaError."""

from __future__ import annotations

import contextlib
import math

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from shared.errors import SchemaError, UnknownMessageType
from shared.schemas import (
    HAZARD_ITEM_DTYPE,
    POINT_DTYPE,
    REGISTRY,
    Box,
    CalibrationCommand,
    Detection,
    DetectionList,
    FrameTransform,
    GroupCommand,
    HazardItem,
    HazardList,
    HazardTarget,
    HeadsetPose,
    Message,
    PacketBatch,
    PathSet,
    PointCloud,
    Pose,
    SharedPose,
    SiteHazards,
    SitePath,
    Track,
    TrackList,
    TransformQuality,
    decode,
    encode,
)
from shared.schemas.arrays import array_from_wire, array_to_wire, stack_to_wire

finite = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, allow_infinity=False)
nonneg = st.floats(min_value=0.0, max_value=1e6, allow_nan=False)
unit = st.floats(min_value=0.0, max_value=1.0)
stamp = st.floats(min_value=0.0, max_value=4e9, allow_nan=False)
ident = st.from_regex(r"[a-z][a-z0-9_\-]{0,11}", fullmatch=True)
vec3 = st.tuples(finite, finite, finite)


@st.composite
def quats(draw: st.DrawFn) -> tuple[float, float, float, float]:
    v = draw(
        st.tuples(*[st.floats(-1, 1, allow_nan=False)] * 4).filter(lambda q: sum(c * c for c in q) > 0.01)
    )
    n = math.sqrt(sum(c * c for c in v))
    return (v[0] / n, v[1] / n, v[2] / n, v[3] / n)


boxes = st.builds(Box, center_m=vec3, size_m=st.tuples(nonneg, nonneg, nonneg), yaw_rad=finite)
classes = st.sampled_from(["pedestrian", "cyclist", "car", "unknown"])
detections = st.builds(
    Detection,
    box=boxes,
    num_points=st.integers(0, 10_000),
    object_class=classes,
    class_confidence=unit,
    sensor_id=ident,
)
covariances = hnp.arrays(np.float64, (6, 6), elements=finite)
tracks = st.builds(
    Track,
    track_id=st.integers(0, 2**31),
    state=st.sampled_from(["tentative", "confirmed", "coasting"]),
    object_class=classes,
    class_confidence=unit,
    position_m=vec3,
    velocity_mps=vec3,
    covariance=covariances,
    box=boxes,
    age_s=nonneg,
    hits=st.integers(0, 10**6),
    misses=st.integers(0, 1000),
)
points = hnp.arrays(POINT_DTYPE, st.integers(0, 300))
qualities = st.builds(
    TransformQuality,
    rmse_m=nonneg,
    samples=st.integers(0, 10**5),
    path_length_m=nonneg,
    mode=st.sampled_from(["6dof", "4dof"]),
    ego_track_id=st.none() | st.integers(0, 1000),
    singular_values=st.none() | st.tuples(nonneg, nonneg, nonneg),
)


@st.composite
def packet_batches(draw: st.DrawFn) -> PacketBatch:
    n = draw(st.integers(0, 5))
    return PacketBatch(
        stamp_s=draw(stamp),
        frame_id="vlp16",
        sensor_id="vlp16",
        model="VLP-16",
        payloads=draw(hnp.arrays(np.uint8, (n, 1206))),
        stamps_s=draw(hnp.arrays(np.float64, (n,), elements=stamp)),
    )


targets = st.builds(
    HazardTarget,
    id=st.integers(0, 10**6) | ident,
    source=st.sampled_from(["lidar", "teammate"]),
    object_class=st.sampled_from(["pedestrian", "cyclist", "car", "unknown"]),
)


@st.composite
def site_hazards(draw: st.DrawFn) -> SiteHazards:
    who = draw(st.lists(targets, min_size=1, max_size=4))
    counts = draw(st.lists(st.integers(0, 3), max_size=4))
    items = draw(hnp.arrays(HAZARD_ITEM_DTYPE, (sum(counts),)))
    items["target"] %= len(who)
    items["risk"] %= 3
    items["cue"] %= 3
    return SiteHazards(
        stamp_s=draw(stamp),
        frame_id="site",
        track_stamp_s=draw(stamp),
        data_age_s=draw(st.none() | finite),
        stale=draw(st.booleans()),
        idle=draw(st.booleans()),
        headset_ids=[f"h{k}" for k in range(len(counts))],
        counts=np.array(counts, np.int32),
        targets=who,
        items=items,
    )


@st.composite
def site_paths(draw: st.DrawFn) -> SitePath:
    n = draw(st.integers(2, 12))
    return SitePath(
        path_id=draw(st.integers(0, 1000)),
        group=draw(st.sampled_from(["vehicle", "cyclist", "pedestrian"])),
        source=draw(st.sampled_from(["learned", "site_file"])),
        centre_m=draw(hnp.arrays(np.float64, (n, 2), elements=finite)),
        width_m=draw(hnp.arrays(np.float64, (n,), elements=st.floats(0.01, 10.0))),
        speed_mps=draw(hnp.arrays(np.float64, (n,), elements=st.floats(0.0, 40.0))),
        tracks=draw(hnp.arrays(np.int32, (n,), elements=st.integers(0, 10_000))),
    )


hazard_items = st.builds(
    HazardItem,
    id=st.integers(0, 10**6) | ident,
    source=st.sampled_from(["lidar", "teammate"]),
    object_class=st.sampled_from(["pedestrian", "cyclist", "car", "unknown"]),
    p=vec3,
    v=vec3,
    size=vec3,
    q=quats(),
    distance_m=finite,
    bearing_deg=finite,
    ttc_s=st.none() | finite,
    ttc_other_s=st.none() | finite,
    eip=st.none() | vec3,
    closest_dist_m=finite,
    closest_t_s=finite,
    risk=st.sampled_from(["low", "medium", "high"]),
    cue=st.sampled_from(["none", "box", "arrow"]),
    side=st.sampled_from([None, "left", "right"]),
    vertical=st.sampled_from([None, "up", "down"]),
)

MESSAGES: dict[type[Message], st.SearchStrategy[Message]] = {
    SiteHazards: site_hazards(),
    HazardList: st.builds(
        HazardList,
        stamp_s=stamp,
        frame_id=ident,
        headset_id=ident,
        track_stamp_s=stamp,
        data_age_s=st.none() | finite,
        stale=st.booleans(),
        items=st.lists(hazard_items, max_size=4),
    ),
    PacketBatch: packet_batches(),
    PointCloud: st.builds(
        PointCloud,
        stamp_s=stamp,
        frame_id=ident,
        sensor_id=ident,
        model=st.sampled_from(["VLP-16", "VLP-32C", "HDL-32E"]),
        return_mode=st.sampled_from(["strongest", "last", "dual"]),
        scan_index=st.integers(0, 10**9),
        end_stamp_s=stamp,
        points=points,
        sensor_pose=st.builds(Pose, position_m=vec3, orientation_xyzw=quats()),
        coverage=unit,
        complete=st.booleans(),
        packets=st.integers(0, 200),
    ),
    DetectionList: st.builds(
        DetectionList,
        stamp_s=stamp,
        frame_id=st.just("site"),
        sensor_id=ident,
        scan_index=st.integers(0, 10**9),
        detections=st.lists(detections, max_size=5),
        dropped=st.integers(0, 100),
    ),
    TrackList: st.builds(
        TrackList,
        stamp_s=stamp,
        frame_id=st.just("site"),
        tracks=st.lists(tracks, max_size=5),
        sensors=st.lists(ident, max_size=3),
    ),
    HeadsetPose: st.builds(
        HeadsetPose,
        stamp_s=stamp,
        frame_id=ident,
        headset_id=ident,
        position_m=vec3,
        orientation_xyzw=quats(),
        tracking_state=st.sampled_from(["tracking", "limited", "lost"]),
        slam_session_id=ident,
        device_stamp_s=stamp,
        fov_deg=st.floats(1.0, 360.0),
    ),
    FrameTransform: st.builds(
        FrameTransform,
        stamp_s=stamp,
        frame_id=ident,
        headset_id=ident,
        source_frame=ident,
        group_id=st.none() | ident,
        status=st.sampled_from(["collecting", "calibrated", "failed"]),
        progress=unit,
        rotation_xyzw=quats(),
        translation_m=vec3,
        quality=st.none() | qualities,
        failure_reason=st.none() | st.text(max_size=40),
    ),
    SharedPose: st.builds(
        SharedPose,
        stamp_s=stamp,
        frame_id=ident,
        group_id=ident,
        headset_id=ident,
        position_m=vec3,
        orientation_xyzw=quats(),
        velocity_mps=vec3,
        needs_reanchor=st.booleans(),
    ),
    CalibrationCommand: st.builds(
        CalibrationCommand,
        stamp_s=stamp,
        frame_id=ident,
        headset_id=ident,
        action=st.sampled_from(["start", "cancel", "reset"]),
    ),
    PathSet: st.builds(
        PathSet,
        stamp_s=stamp,
        frame_id=st.just("site"),
        paths=st.lists(site_paths(), max_size=4),
        tracks_learned=st.dictionaries(
            st.sampled_from(["vehicle", "cyclist", "pedestrian"]), st.integers(0, 99)
        ),
    ),
    GroupCommand: st.builds(
        GroupCommand,
        stamp_s=stamp,
        frame_id=ident,
        group_id=ident,
        headset_id=ident,
        action=st.sampled_from(["join", "leave", "anchor"]),
        primary=st.booleans(),
    ),
}


def test_every_registered_message_has_a_round_trip_strategy() -> None:
    assert set(REGISTRY.values()) == set(MESSAGES)


@pytest.mark.parametrize("cls", list(MESSAGES), ids=lambda c: c.msg_type)
@settings(max_examples=40, deadline=None)
@given(data=st.data())
def test_round_trip(cls: type[Message], data: st.DataObject) -> None:
    message = data.draw(MESSAGES[cls])
    payload = encode(message)
    back = decode(payload)
    assert type(back) is cls
    # Re-encoding the decoded message gives the same bytes: every field, array and nested model survived.
    assert encode(back) == payload
    assert decode(payload, cls) is not None


def test_cloud_points_travel_as_raw_bytes_not_lists() -> None:
    pts = np.zeros(1000, POINT_DTYPE)
    pts["x"] = np.linspace(0, 1, 1000)
    cloud = PointCloud(
        stamp_s=1.0,
        frame_id="s",
        sensor_id="s",
        model="VLP-16",
        return_mode="dual",
        scan_index=0,
        end_stamp_s=1.1,
        points=pts,
        coverage=1.0,
        complete=True,
        packets=75,
    )
    raw = msgpack.unpackb(encode(cloud))
    assert isinstance(raw["points"]["data"], bytes)
    assert len(raw["points"]["data"]) == 1000 * POINT_DTYPE.itemsize
    assert raw["msg_type"] == "lidar.PointCloud" and raw["schema_version"] == 1
    np.testing.assert_array_equal(decode(encode(cloud), PointCloud).points, pts)


def test_big_endian_arrays_are_sent_little_endian() -> None:
    big = np.arange(4, dtype=">f8")
    wire = array_to_wire(big)
    assert wire["dtype"] == "<f8"
    np.testing.assert_array_equal(array_from_wire(wire), big)


@pytest.mark.parametrize(
    "stack",
    [
        np.arange(3 * 36, dtype=np.float64).reshape(3, 6, 6),
        np.arange(8, dtype=">i4").reshape(4, 2),
        np.empty((0, 6, 6)),
        np.empty((2, 0)),
    ],
)
def test_a_stack_goes_on_the_wire_as_each_of_its_arrays_would(stack: np.ndarray) -> None:
    wire = stack_to_wire(stack)
    assert msgpack.packb(wire) == msgpack.packb([array_to_wire(a) for a in stack])
    for entry, a in zip(wire, stack, strict=True):
        np.testing.assert_array_equal(array_from_wire(entry), a)


def _valid_fields() -> dict:
    return msgpack.unpackb(encode(TrackList(stamp_s=1.0, frame_id="site", tracks=[])))


@pytest.mark.parametrize(
    ("payload", "reason"),
    [
        (b"", "not_msgpack"),
        (b"\xc1", "not_msgpack"),
        (b"\x93\x01\x02", "not_msgpack"),  # truncated array
        (msgpack.packb([1, 2]), "not_a_map"),
        (msgpack.packb({"stamp_s": 1.0}), "no_header"),
        (msgpack.packb({"msg_type": "perception.TrackList", "schema_version": "1"}), "no_header"),
        (msgpack.packb({"msg_type": "nope.Thing", "schema_version": 1}), "unknown_type"),
        (msgpack.packb({"msg_type": "perception.TrackList", "schema_version": 99}), "unknown_type"),
        (msgpack.packb({**_valid_fields(), "tracks": "many"}), "invalid_fields"),
        (msgpack.packb({**_valid_fields(), "extra": 1}), "invalid_fields"),
        (msgpack.packb({k: v for k, v in _valid_fields().items() if k != "stamp_s"}), "invalid_fields"),
        (encode(TrackList(stamp_s=1.0, frame_id="site", tracks=[])) + b"\x00", "not_msgpack"),
    ],
)
def test_bad_payload_gives_a_reasoned_error(payload: bytes, reason: str) -> None:
    with pytest.raises(SchemaError) as info:
        decode(payload)
    assert info.value.reason == reason
    assert str(info.value)  # a readable message


def test_unknown_type_lists_known_types() -> None:
    with pytest.raises(UnknownMessageType, match=rf"perception\.TrackList v{TrackList.schema_version}"):
        decode(msgpack.packb({"msg_type": "x", "schema_version": 1}))


def test_expected_type_mismatch() -> None:
    with pytest.raises(SchemaError) as info:
        decode(encode(TrackList(stamp_s=1.0, frame_id="site", tracks=[])), PointCloud)
    assert info.value.reason == "wrong_type"


@pytest.mark.parametrize(
    "array",
    [
        {"dtype": "<f4", "shape": [3], "data": b"\x00" * 11},  # byte count does not match
        {"dtype": "<f4", "shape": [-1], "data": b""},
        {"dtype": "nonsense", "shape": [1], "data": b"\x00"},
        {"dtype": "|O", "shape": [1], "data": b"\x00" * 8},  # objects never come off the wire
        {"dtype": [["a", "|S4"]], "shape": [1], "data": b"\x00" * 4},
        {"dtype": [["a", 3]], "shape": [1], "data": b"\x00" * 4},  # a type that is not a string
        {"dtype": [[["a"], "<f4"]], "shape": [1], "data": b"\x00" * 4},  # a name that is a list
        {"dtype": [["a", "<f4", "x"]], "shape": [1], "data": b"\x00" * 4},  # not a pair
        {"dtype": [], "shape": [1], "data": b"\x00" * 4},
        {"dtype": {"a": "<f4"}, "shape": [1], "data": b"\x00" * 4},
        {"dtype": "<f4", "shape": [1], "data": "text"},
        {"dtype": "<f4", "shape": [1]},
    ],
)
def test_malformed_arrays_are_invalid_fields(array: dict) -> None:
    fields = msgpack.unpackb(
        encode(
            PacketBatch(
                stamp_s=0,
                frame_id="v",
                sensor_id="v",
                model="VLP-16",
                payloads=np.zeros((0, 1206), np.uint8),
                stamps_s=np.zeros(0),
            )
        )
    )
    fields["stamps_s"] = array
    with pytest.raises(SchemaError) as info:
        decode(msgpack.packb(fields))
    assert info.value.reason == "invalid_fields"


def test_array_shape_is_enforced() -> None:
    with pytest.raises(ValueError, match="shape"):
        PacketBatch(
            stamp_s=0,
            frame_id="v",
            sensor_id="v",
            model="VLP-16",
            payloads=np.zeros((2, 1000), np.uint8),
            stamps_s=np.zeros(2),
        )
    with pytest.raises(ValueError, match="stamps"):
        PacketBatch(
            stamp_s=0,
            frame_id="v",
            sensor_id="v",
            model="VLP-16",
            payloads=np.zeros((2, 1206), np.uint8),
            stamps_s=np.zeros(3),
        )


def test_non_unit_quaternion_is_refused() -> None:
    with pytest.raises(ValueError, match="unit quaternion"):
        Pose(orientation_xyzw=(0.0, 0.0, 0.0, 2.0))


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=512))
def test_random_bytes_never_escape_as_anything_but_schema_error(blob: bytes) -> None:
    with contextlib.suppress(SchemaError):
        decode(blob)
