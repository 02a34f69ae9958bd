"""The web view in a real browser: Debian's chromium, headless, driven by Playwright, on `arcas up`.

The page is checked against sources that are not the page: the site view's boxes against the track
lists on the bus (same stamp), the wearer view's boxes and arrows against the frames the simulated
headset itself received (its log, same ``seq``). ``ARCAS_SCREENSHOTS_DIR=DIR`` keeps the two
screenshots (``scripts/web-screenshots`` writes the README's)."""

from __future__ import annotations

import json
import os
import shutil
import signal
import threading
from collections import Counter
from pathlib import Path
from typing import Any

import pytest

from shared.bus import BusSettings, Inbox, open_bus
from shared.schemas import TrackList, decode
from shared.topics import Topics
from tests.conftest import Processes, free_port, wait_until

CHROMIUM = "/usr/bin/chromium"
# As root on a closed network (../shared/docs/browser-notes.md): no sandbox, no background connections.
CHROMIUM_ARGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
]  # fmt: skip


def _browser_or_skip() -> Any:
    missing = []
    if not Path(CHROMIUM).exists():
        missing.append(f"{CHROMIUM} (apt-get install chromium)")
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        missing.append("playwright (pip install playwright)")
        sync_playwright = None
    if missing:
        if os.environ.get("CI") and shutil.which("apt-get"):
            pytest.fail(
                f"scripts/setup installs the browser test's tools where apt exists: missing {missing}"
            )
        pytest.skip(f"no browser to test the page in: missing {', '.join(missing)}")
    return sync_playwright


def _status(url: str) -> int:
    import httpx2

    try:
        return httpx2.get(url, timeout=1.0).status_code
    except httpx2.HTTPError:
        return 0


def _not_blank(png: bytes) -> float:
    """The share of pixels unlike the most common colour (the background)."""
    import io

    import numpy as np
    from PIL import Image

    pixels = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).reshape(-1, 3)
    _, counts = np.unique(pixels, axis=0, return_counts=True)
    return 1.0 - counts.max() / len(pixels)


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_the_site_and_wearer_views_show_what_the_bus_and_the_headset_say(
    processes: Processes, tmp_path: Path
) -> None:
    sync_playwright = _browser_or_skip()
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    web_port = free_port()
    launcher = processes.python(
        "-m", "arcas", "up", "--listen", endpoint, "--site", "webtest", "--state-dir", str(tmp_path),
        "--gateway-port", str(free_port()), "--web-port", str(web_port), "--no-foxglove", "--view", "lines",
    )  # fmt: skip
    lines: list[str] = []

    def read() -> None:
        for line in launcher.stdout or []:
            lines.append(line)

    threading.Thread(target=read, daemon=True).start()
    url = f"http://127.0.0.1:{web_port}/"
    assert wait_until(lambda: any(f"web view: open {url}" in line for line in lines), 20.0), lines
    assert wait_until(lambda: _status(url) == 200, 30.0, 0.2), lines

    # The track lists on the bus: stamp -> (drawn boxes: confirmed and coasting, confirmed)
    on_bus: dict[float, tuple[int, int]] = {}
    inbox = Inbox()
    with open_bus(BusSettings(site="webtest", connect=[endpoint])) as bus:
        name = bus.subscribe(Topics("webtest").tracks(), inbox, depth=64)
        stop = threading.Event()

        def collect() -> None:
            while not stop.is_set():
                sample = inbox.get(0.1)
                if sample is not None and sample.subscription == name:
                    tracks = decode(sample.payload, TrackList).tracks
                    shown = sum(t.state in ("confirmed", "coasting") for t in tracks)
                    on_bus[round(decode(sample.payload, TrackList).stamp_s, 6)] = (
                        shown,
                        sum(t.state == "confirmed" for t in tracks),
                    )

        collector = threading.Thread(target=collect, daemon=True)
        collector.start()
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            try:
                site_page = browser.new_page(viewport={"width": 1400, "height": 800})
                errors: list[str] = []
                site_page.on("pageerror", lambda e: errors.append(str(e)))
                assert site_page.goto(url).status == 200

                # the site: once the wearer is calibrated, its cone; boxes as the bus's track lists say
                def drawn_site() -> list[dict[str, Any]]:
                    return site_page.evaluate("window.arcas.drawnSite")

                assert wait_until(lambda: any(d["cones"] >= 1 for d in drawn_site()), 120.0, 0.5), lines[-20:]
                wait_until(lambda: sum(round(d["stamp"], 6) in on_bus for d in drawn_site()) >= 30, 30.0, 0.5)
                matched = [
                    (d, on_bus[round(d["stamp"], 6)]) for d in drawn_site() if round(d["stamp"], 6) in on_bus
                ]
                assert len(matched) >= 20, (len(matched), len(on_bus))
                assert all(
                    d["boxes"] == shown and d["confirmed"] == confirmed for d, (shown, confirmed) in matched
                )
                assert any(d["confirmed"] >= 1 for d, _ in matched)
                site_png = site_page.screenshot()

                # the wearer: boxes and arrows as the frames of the same seq the headset itself received
                wearer_page = browser.new_page(viewport={"width": 1400, "height": 800})
                wearer_page.on("pageerror", lambda e: errors.append(str(e)))
                wearer_page.goto(url + "#wearer=pedestrian")
                log = tmp_path / "headsets.jsonl"

                def received() -> dict[int, dict[str, int]]:
                    frames = {}
                    for line in log.read_text().splitlines():
                        record = json.loads(line)
                        if record.get("headset") == "pedestrian" and "seq" in record:
                            cues = Counter(h["cue"] for h in record["hazards"])
                            frames[record["seq"]] = {"boxes": cues["box"], "arrows": cues["arrow"]}
                    return frames

                def both_seen() -> bool:
                    frames = received()
                    drawn = [
                        d for d in wearer_page.evaluate("window.arcas.drawnWearer") if d["seq"] in frames
                    ]
                    return any(d["arrows"] for d in drawn) and any(d["boxes"] for d in drawn)

                wait_until(both_seen, 90.0, 1.0)
                frames = received()
                drawn = [d for d in wearer_page.evaluate("window.arcas.drawnWearer") if d["seq"] in frames]
                assert drawn, "no frame both drawn and logged by the headset"
                for d in drawn:
                    assert (d["boxes"], d["arrows"]) == (
                        frames[d["seq"]]["boxes"],
                        frames[d["seq"]]["arrows"],
                    ), d
                assert any(d["arrows"] for d in drawn), "no arrow drawn for an off-view hazard"
                assert any(d["boxes"] for d in drawn), "no box drawn for a hazard in view"
                # a screenshot while a box is on screen (else an arrow)
                last = "window.arcas.drawnWearer.at(-1)"
                if not wait_until(lambda: wearer_page.evaluate(f"{last}.boxes") > 0, 20.0, 0.05):
                    wait_until(lambda: wearer_page.evaluate(f"{last}.arrows") > 0, 20.0, 0.05)
                wearer_png = wearer_page.screenshot()
                assert errors == []
            finally:
                browser.close()
        stop.set()
        collector.join(2.0)
    assert _not_blank(site_png) > 0.02 and _not_blank(wearer_png) > 0.02
    keep = os.environ.get("ARCAS_SCREENSHOTS_DIR")
    if keep:
        Path(keep).mkdir(parents=True, exist_ok=True)
        (Path(keep) / "web-site.png").write_bytes(site_png)
        (Path(keep) / "web-wearer.png").write_bytes(wearer_png)
    launcher.send_signal(signal.SIGINT)
    assert launcher.wait(30) == 0
