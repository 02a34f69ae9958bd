"""The web view: its core against closed forms, its routes and auth, its wearer view through a real
gateway, the service as a process on a real bus, and (tests/test_web_browser.py) the page in Chromium."""

from __future__ import annotations

import asyncio
import itertools
import json
import math
import signal
import time
from pathlib import Path
from typing import Any

import httpx2 as httpx
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from starlette.testclient import TestClient

from services.web.core import SiteState, project, wearer_view
from services.web.service import Pages
from services.web.settings import WebSettings
from shared.alignment import RigidTransform
from shared.bus import BusSettings, StatusBoard, open_bus
from shared.headset_protocol import conventions
from shared.headset_protocol.observer import Watched
from shared.schemas import HeadsetPose
from tests.conftest import Processes, free_port, service_argv, wait_until
from tests.test_gateway import RecordingBus, calibrated, run_gateway, tracks_at, watched_headset

# --- the core -------------------------------------------------------------------------------------------


@settings(max_examples=200, deadline=None)
@given(
    yaw=st.floats(-math.pi, math.pi),
    bearing_deg=st.floats(-52.0, 52.0),
    distance=st.floats(0.5, 60.0),
    height=st.floats(-2.0, 2.0),
)
def test_a_point_projects_where_its_bearing_and_elevation_say(
    yaw: float, bearing_deg: float, distance: float, height: float
) -> None:
    eye = np.array([3.0, -2.0, 1.6])
    rotation = RigidTransform.from_yaw(yaw, [0.0, 0.0, 0.0]).rotation
    b = math.radians(bearing_deg)  # positive to the right, as the protocol's bearing_deg
    direction = rotation @ np.array([math.cos(b), -math.sin(b), 0.0])
    point = eye + distance * direction + np.array([0.0, 0.0, height])
    (uv,) = project(eye, rotation, point[None, :], 106.0)
    scale = 1.0 / math.tan(math.radians(53.0))
    assert uv[0] == pytest.approx(math.tan(b) * scale, abs=2e-4)  # the FoV's edges are u = ±1
    assert uv[1] == pytest.approx(height / (distance * math.cos(b)) * scale, abs=2e-4)


def test_a_point_behind_or_at_the_eye_is_not_projected() -> None:
    eye, rotation = np.zeros(3), np.eye(3)
    points = np.array([[-1.0, 0.0, 0.0], [0.05, 0.0, 0.0], [1.0, 0.0, 0.0]])
    assert project(eye, rotation, points, 106.0) == [None, None, [0.0, 0.0]]


def test_the_site_state_places_a_calibrated_headset_and_its_hazards_in_the_site() -> None:
    site = SiteState()
    slam = RigidTransform.from_yaw(1.1, [4.0, -7.0, 0.0])  # site -> this headset's SLAM frame
    now = time.time()
    site.on_transform(calibrated("hs1", slam))
    eye_site, heading = np.array([2.0, 1.0, 1.6]), 0.4
    eye_slam = slam.apply(eye_site[None, :])[0]
    q = RigidTransform.from_yaw(heading + 1.1, [0.0, 0.0, 0.0]).quaternion_xyzw()
    pose = HeadsetPose(
        stamp_s=now,
        frame_id="hs1",
        headset_id="hs1",
        position_m=tuple(eye_slam),
        orientation_xyzw=q,
        slam_session_id="s1",
        device_stamp_s=now,
    )
    site.on_pose(pose)
    tracks = tracks_at(now, [(7, (4.0, 2.0, 0.9), (0.0, -1.0, 0.0)), (8, (30.0, 0.0, 0.9), (0, 0, 0))])
    young = tracks.tracks[1].model_copy(update={"state": "tentative"})
    site.on_tracks(tracks.model_copy(update={"tracks": [tracks.tracks[0], young]}), now)
    from services.hazards.core import HazardStage

    stage = HazardStage()
    stage.on_transform(calibrated("hs1", slam))
    stage.on_pose(pose)
    hazards = stage.update(tracks, now)
    assert hazards is not None
    site.on_hazards(hazards)
    state = site.state(now)
    assert [t["id"] for t in state["tracks"]] == [7]  # a tentative track is not drawn
    (row,) = state["headsets"]
    assert row["placed"] and row["calibration"] == "calibrated"
    assert (row["x"], row["y"]) == pytest.approx((2.0, 1.0), abs=1e-3)
    assert row["yaw"] == pytest.approx(heading, abs=1e-3)
    target = next(h for h in row["hazards"] if h["target"] == 7)
    assert (target["x"], target["y"]) == pytest.approx((4.0, 2.0), abs=0.05)  # predicted to its stamp
    # uncalibrated: listed, not placed
    site.on_transform(calibrated("hs1", slam).model_copy(update={"status": "drifting"}))
    (row,) = site.state(now)["headsets"]
    assert not row["placed"] and row["x"] is None and row["hazards"] == []


def test_the_site_state_carries_the_site_paths_decimated_in_the_site_frame() -> None:
    from shared.schemas import PathSet, SitePath

    site = SiteState()
    assert site.state(time.time())["paths"] == []
    x = np.linspace(-20.0, 20.0, 81)  # every 0.5 m
    centre = np.column_stack([x, 0.1 * x])
    n = len(x)
    path = SitePath(
        path_id=3, group="vehicle", centre_m=centre, width_m=np.full(n, 0.6), speed_mps=np.full(n, 9.0),
        tracks=np.full(n, 12, np.int32),
    )  # fmt: skip
    site.on_paths(PathSet(stamp_s=1.0, frame_id="site", paths=[path]))
    (row,) = site.state(time.time())["paths"]
    assert row["id"] == 3 and row["group"] == "vehicle" and row["tracks"] == 12 and row["source"] == "learned"
    points = np.array(row["points"]).reshape(-1, 2)
    assert 15 <= len(points) <= 25  # about every 2 m of the 40 m, not all 81
    np.testing.assert_allclose(points[[0, -1]], centre[[0, -1]])
    np.testing.assert_allclose(points[:, 1], 0.1 * points[:, 0], atol=0.01)
    site.on_paths(PathSet(stamp_s=2.0, frame_id="site", paths=[]))
    assert site.state(time.time())["paths"] == []


def test_status_rows_become_rates_and_timings() -> None:
    site = SiteState()
    row = {
        "service": "tracker",
        "instance": "0",
        "alive": True,
        "healthy": True,
        "counters": {"track_lists_published": 100},
        "rejected": {"stale": 2, "bad": 1},
        "state": {"update_ms": {"p50": 0.4, "p90": 0.6}, "tracks": 3},
    }
    site.on_status([row], 10.0)
    site.on_status([{**row, "counters": {"track_lists_published": 120}}], 12.0)
    (service,) = site.services
    assert service["rates"] == {"track_lists_published": 10.0}
    assert service["timings"] == {"update_ms": {"p50": 0.4, "p90": 0.6}}
    assert service["rejected"] == 3 and service["alive"] and service["healthy"]


def test_the_wearer_view_keeps_the_frames_cues_and_puts_a_box_ahead_in_the_middle() -> None:
    # A Unity-convention headset at its SLAM origin looking down its +z (body x): a box 5 m ahead,
    # an arrow item to its right; the frame's cues are kept as they are.
    forward_box = {
        "id": 3, "source": "lidar", "class": "car", "p": [0.0, 1.0, 5.0], "v": [0, 0, 0],
        "size": [4.0, 1.8, 1.5], "q": [0.0, 0.0, 0.0, 1.0], "distance_m": 5.0, "bearing_deg": 0.0,
        "ttc_s": 2.0, "ttc_other_s": 2.5, "eip": None, "closest_dist_m": 0.5, "closest_t_s": 2.0,
        "risk": "high", "cue": "box", "side": None, "vertical": None,
    }  # fmt: skip
    right_arrow = {
        **forward_box,
        "id": 4,
        "p": [2.0, 1.0, 0.0],
        "cue": "arrow",
        "side": "right",
        "vertical": "up",
    }
    watched = Watched(
        welcome={"hazard_fields": []},
        calibration={"status": "calibrated"},
        pose={
            "t": 1.0,
            "p": [0.0, 1.6, 0.0],
            "q": [0.0, 0.0, 0.0, 1.0],
            "convention": "unity",
            "fov_deg": 90.0,
        },
        hazards={
            "seq": 12,
            "t": 1.0,
            "stale": False,
            "data_age_s": 0.02,
            "items": [forward_box, right_arrow],
        },
        connected=True,
    )
    view = wearer_view("hs1", watched)
    assert view["seq"] == 12 and view["boxes"] == 1 and view["arrows"] == 1 and view["fov_deg"] == 90.0
    box, arrow = view["items"]
    assert arrow["cue"] == "arrow" and arrow["side"] == "right" and arrow["corners"] is None
    assert box["p"] == pytest.approx(list(conventions.point_to_rh("unity", (0.0, 1.0, 5.0))))
    us = [c[0] for c in box["corners"]]
    vs = [c[1] for c in box["corners"]]
    assert np.mean(us) == pytest.approx(0.0, abs=1e-3)  # straight ahead: centred
    # 0.25–1.75 m high, 4 m long ahead: its near face 3 m from an eye 1.6 m up; FoV 90°: v = dz / x
    assert max(vs) == pytest.approx((1.75 - 1.6) / 3.0, abs=1e-3)
    assert min(vs) == pytest.approx((0.25 - 1.6) / 3.0, abs=1e-3)
    assert box["label"][1] == pytest.approx((1.75 - 1.6) / 5.0, abs=0.02)


# --- the routes and their auth ----------------------------------------------------------------------------


def pages(**settings: Any) -> Pages:
    import threading

    return Pages(WebSettings(**settings), SiteState(), threading.Lock(), StatusBoard("web", "test"))


def test_the_page_and_the_state_are_served_and_tokens_are_needed_off_loopback(tmp_path: Path) -> None:
    with TestClient(pages().app()) as client:
        page = client.get("/")
        assert page.status_code == 200 and '<canvas id="site"' in page.text
        assert client.get("/static/app.js").status_code == 200
        state = client.get("/api/state").json()
        assert {"tracks", "headsets", "services", "sensors"} <= set(state)
    locked = pages(listen="0.0.0.0:0", tokens={"alice": "s3cret"}, allow_plaintext=True)
    with TestClient(locked.app()) as client:
        assert client.get("/").status_code == 401
        assert client.get("/api/state?viewer=alice&token=wrong").status_code == 401
        assert client.get("/api/state?viewer=bob&token=s3cret").status_code == 401
        assert client.get("/api/state?viewer=alice&token=s3cret").status_code == 200
        assert client.get("/api/state", headers={"Authorization": "Bearer alice:s3cret"}).status_code == 200
        from starlette.websockets import WebSocketDisconnect

        with pytest.raises(WebSocketDisconnect), client.websocket_connect("/ws"):  # refused before accept
            pass
    assert locked.board.rejected("viewer_refused") == 4


@pytest.mark.parametrize(
    ("settings", "says"),
    [
        ({"listen": "0.0.0.0:8080"}, "give viewers tokens"),
        ({"listen": "0.0.0.0:8080", "tokens": {"a": "b"}}, "tls_cert and tls_key"),
        ({"listen": "8080"}, "HOST:PORT"),
        ({"gateway": "gateway"}, "HOST:PORT"),
    ],
)
def test_bad_settings_say_what_is_wrong(settings: dict[str, Any], says: str) -> None:
    with pytest.raises(ValueError, match=says):
        WebSettings(**settings)


# --- the wearer view through a real gateway -----------------------------------------------------------


def test_the_wearer_view_is_built_from_the_frames_the_headset_is_sent() -> None:
    async def test(gateway: Any, port: int, bus: RecordingBus) -> None:
        targets = [(2, (6.0, 0.0, 0.85), (0, 0, 0)), (3, (0.5, -2.0, 0.9), (0, 0, 0))]
        client, observer, got = await watched_headset(port, bus, targets, 4)
        view = wearer_view("hs1", observer.watched)
        frame = got[view["seq"]]
        assert [i["cue"] for i in view["items"]] == [i["cue"] for i in frame["items"]]
        assert view["boxes"] == 1 and view["arrows"] == 1  # ahead in view; 2 m to the right, out of it
        box = next(i for i in view["items"] if i["cue"] == "box")
        assert np.mean([c[0] for c in box["corners"]]) == pytest.approx(0.0, abs=0.02)  # straight ahead
        arrow = next(i for i in view["items"] if i["cue"] == "arrow")
        assert arrow["side"] == "right"
        await observer.close()
        await client.close()

    run_gateway(test, tokens={"hs1": "secret", "web": "watch"}, observers=frozenset({"web"}))


# --- the service as a process -------------------------------------------------------------------------


@pytest.mark.slow
def test_the_service_serves_the_bus_state_over_http_and_websocket_and_stops_on_sigterm(
    processes: Processes, router_endpoint: str
) -> None:
    from websockets.sync.client import connect

    from shared.schemas import TrackList
    from shared.topics import Topics

    port = free_port()
    web = processes.python(
        *service_argv("web", router_endpoint),
        "--listen",
        f"127.0.0.1:{port}",
        "--defer-s",
        "0",
        "--rate-hz",
        "10",
    )
    assert wait_until(lambda: _get(port, "/") == 200, 20.0), web.poll()
    topics = Topics("test")
    with open_bus(BusSettings(site="test", connect=[router_endpoint])) as bus:
        publisher = bus.publisher(topics.tracks(), TrackList)

        def seen() -> bool:
            publisher.put(tracks_at(time.time(), [(5, (3.0, 4.0, 0.9), (1.0, 0.0, 0.0))]))
            state = httpx.get(f"http://127.0.0.1:{port}/api/state", timeout=2).json()
            return [t["id"] for t in state["tracks"]] == [5]

        assert wait_until(seen, 15.0, interval_s=0.2)
        with connect(f"ws://127.0.0.1:{port}/ws", open_timeout=5) as ws:
            kinds = set()
            deadline = time.monotonic() + 10
            while "site" not in kinds and time.monotonic() < deadline:
                publisher.put(tracks_at(time.time(), [(5, (3.0, 4.0, 0.9), (1.0, 0.0, 0.0))]))
                message = json.loads(ws.recv(timeout=5))
                kinds.add(message["kind"])
            assert "site" in kinds
            assert [t["speed"] for t in message["tracks"]] == [1.0]
            assert any(s["service"] == "web" for s in message["services"]) or message["services"] == []
    web.send_signal(signal.SIGTERM)
    assert web.wait(15) == 0


def _get(port: int, path: str) -> int:
    try:
        return httpx.get(f"http://127.0.0.1:{port}{path}", timeout=1).status_code
    except httpx.HTTPError:
        return 0


def test_the_page_script_parses() -> None:
    """A syntax error would leave the page blank; the browser test finds it too, where chromium exists."""
    import shutil
    import subprocess

    node = shutil.which("node")
    if node is None:
        pytest.skip("node is not installed: the browser test checks the page instead")
    from services.web.service import STATIC

    result = subprocess.run([node, "--check", str(STATIC / "app.js")], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr


def test_a_slow_page_is_sent_the_newest_state_and_the_rest_is_dropped_not_queued() -> None:
    site_pages = pages(rate_hz=10.0)
    sent: list[float] = []

    class SlowPage:
        async def send_text(self, text: str) -> None:
            sent.append(json.loads(text)["t"])
            await asyncio.sleep(0.35)  # a browser that takes 3.5 ticks to read each update

    async def main() -> None:
        ticker = asyncio.get_running_loop().create_task(site_pages.ticker())
        site_pages.open = 1
        sender = asyncio.get_running_loop().create_task(site_pages._send(SlowPage(), [None]))  # type: ignore[arg-type]
        await asyncio.sleep(2.0)
        await site_pages.stop()
        await asyncio.wait_for(sender, 2.0)
        ticker.cancel()
        await asyncio.gather(ticker, return_exceptions=True)

    asyncio.run(main())
    ticks = site_pages.version
    assert 3 <= len(sent) <= 8 and ticks >= 12  # it was sent what it could read, not every tick
    assert site_pages.board.counter("page_frames_dropped") >= ticks - len(sent) - 2
    assert all(b - a >= 0.3 for a, b in itertools.pairwise(sent))  # each the newest at the time


def test_the_package_data_ships_every_file_of_the_page() -> None:
    """The wheel takes the page from ``[tool.setuptools.package-data]``: every file must match it."""
    import fnmatch
    import tomllib

    from services.web.service import STATIC
    from tests.conftest import REPO

    patterns = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"][
        "services"
    ]
    files = [str(p.relative_to(REPO / "services")) for p in STATIC.rglob("*") if p.is_file()]
    assert files and all(any(fnmatch.fnmatch(f, pattern) for pattern in patterns) for f in files)
