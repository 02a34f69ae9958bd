"""Bus adapter of the web service: ARCAS messages in, a page and its WebSocket out (Starlette + uvicorn).

Threads: the service loop decodes the bus's messages into the ``SiteState`` (under a lock); uvicorn
runs the HTTP side on an asyncio loop of its own, with the gateway observers of the wearers the pages
look at; a status thread asks every service for its status, a cloud thread the latest revolution.

Out of the pipeline's way, as the foxglove view is: every message is handled ``defer_s`` after it
arrived (once the stages have sent that revolution's hazards), the process runs niced, and clouds are
pulled (``lidar/<id>/latest``) at ``cloud_hz`` only while a page is open, never subscribed to. One
state document is built per tick (``rate_hz``) and shared by every page; a page that reads slowly is
sent the newest one when it is ready and misses those in between (counted), so nothing queues.

Read-only: the page sends only which headset it looks at. On loopback it needs no token; elsewhere a
viewer id and token (``?viewer=…&token=…`` or ``Authorization: Bearer viewer:token``) from ``tokens``
or ``tokens_file`` (salted hashes, ``arcas token new ID --file F``), as the gateway checks headsets.
"""

from __future__ import annotations

import asyncio
import contextlib
import hmac
import json
import logging
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import uvicorn
from starlette.applications import Starlette
from starlette.requests import HTTPConnection, Request
from starlette.responses import FileResponse, JSONResponse, Response
from starlette.routing import Mount, Route, WebSocketRoute
from starlette.staticfiles import StaticFiles
from starlette.websockets import WebSocket, WebSocketDisconnect

from services.web.core import SiteState, ViewSettings, wearer_view
from services.web.settings import WebSettings
from shared.bus import RawSample, StatusBoard, decode_or_count
from shared.bus.status import status_rows
from shared.errors import ConfigError
from shared.headset_protocol.observer import Observer
from shared.headset_protocol.tls import client_tls
from shared.headset_protocol.tokens import TokenFile
from shared.schemas import (
    FrameTransform,
    HeadsetPose,
    Message,
    PathSet,
    PointCloud,
    SiteHazards,
    TrackList,
    decode,
)
from shared.service import Handler, ServiceContext, main_for
from shared.topics import parse_alive_key

NAME = "web"
STATIC = Path(__file__).parent / "static"
log = logging.getLogger(__name__)


class Viewers:
    """Who may see the page: anyone on loopback with no tokens set, else a viewer id with its token."""

    def __init__(self, settings: WebSettings) -> None:
        self.tokens = {k: v.get_secret_value() for k, v in settings.tokens.items()}
        self.file = TokenFile(settings.tokens_file) if settings.tokens_file is not None else None
        self.required = settings.needs_token

    def allowed(self, connection: HTTPConnection) -> bool:
        if not self.required:
            return True
        viewer = connection.query_params.get("viewer", "")
        token = connection.query_params.get("token", "")
        auth = connection.headers.get("authorization", "")
        if auth.lower().startswith("bearer ") and ":" in auth:
            viewer, token = auth[7:].split(":", 1)
        if self.file is not None:
            with contextlib.suppress(ConfigError):  # a broken file keeps the tokens read before
                self.file.refresh()
            if self.file.check(viewer, token):
                return True
        expected = self.tokens.get(viewer)
        given = token.encode("utf-8", "surrogatepass")
        match = hmac.compare_digest((expected if expected is not None else "\0" * 32).encode(), given)
        return expected is not None and match


class Wearers:
    """One gateway observer per headset some page looks at, closed when none has for ``wearer_idle_s``.
    Lives on the HTTP loop."""

    def __init__(self, settings: WebSettings, board: StatusBoard) -> None:
        self.settings, self.board = settings, board
        self.tls = client_tls(settings.gateway_ca, settings.gateway_pin)
        self.observers: dict[str, Observer] = {}
        self.wanted_s: dict[str, float] = {}

    def want(self, headset_id: str) -> Observer | None:
        self.wanted_s[headset_id] = time.monotonic()
        observer = self.observers.get(headset_id)
        if observer is None:
            if len(self.observers) >= self.settings.max_wearers:
                self.board.count("wearers_refused")
                return None
            s = self.settings
            observer = Observer(
                s.gateway_id,
                s.gateway_token.get_secret_value(),
                headset_id,
                s.gateway_host,
                s.gateway_port,
                tls=self.tls,
                pin_sha256=s.gateway_pin,
            )
            observer.start()
            self.observers[headset_id] = observer
            self.board.count("wearers_watched")
        return observer

    async def prune(self) -> None:
        now = time.monotonic()
        for headset_id in [h for h, t in self.wanted_s.items() if now - t > self.settings.wearer_idle_s]:
            del self.wanted_s[headset_id]
            observer = self.observers.pop(headset_id, None)
            if observer is not None:
                await observer.close()

    async def close(self) -> None:
        for observer in list(self.observers.values()):
            await observer.close()
        self.observers.clear()


class Pages:
    """The documents every page is sent, built once per tick, and the pages' sockets."""

    def __init__(
        self, settings: WebSettings, site: SiteState, lock: threading.Lock, board: StatusBoard
    ) -> None:
        self.settings, self.site, self.lock, self.board = settings, site, lock, board
        self.viewers = Viewers(settings)
        self.wearers = Wearers(settings, board)
        self.open = 0
        self.version = 0
        self.site_json = "{}"
        self.cloud_json: str | None = None
        self.cloud_version = 0.0  # when the newest cloud sent came
        self.wearer_json: dict[str, str] = {}
        self.tick: asyncio.Condition | None = None
        self.closing = False

    # ---- the documents -----------------------------------------------------------------------------

    def build(self) -> None:
        now = time.time()
        with self.lock:
            state = self.site.state(now)
            clouds = list(self.site.clouds.values())
        self.site_json = json.dumps({"kind": "site", **state})
        newest_cloud = max((c["received_s"] for c in clouds), default=0.0)
        if clouds and newest_cloud != self.cloud_version:
            self.cloud_version = newest_cloud
            self.cloud_json = json.dumps({"kind": "cloud", "clouds": clouds})
        self.wearer_json = {
            h: json.dumps({"kind": "wearer", **wearer_view(h, o.watched)})
            for h, o in self.wearers.observers.items()
        }
        self.version += 1

    async def ticker(self) -> None:
        self.tick = asyncio.Condition()
        period = 1.0 / self.settings.rate_hz
        n = 0
        while not self.closing:
            await asyncio.sleep(period)
            n += 1
            if n % max(1, int(self.settings.rate_hz)) == 0:
                await self.wearers.prune()
            if self.open == 0:
                continue
            self.build()
            async with self.tick:
                self.tick.notify_all()

    # ---- HTTP --------------------------------------------------------------------------------------

    def refuse(self, request: HTTPConnection) -> Response | None:
        if self.viewers.allowed(request):
            return None
        self.board.reject("viewer_refused", str(request.client.host if request.client else "?"))
        return JSONResponse({"error": "a viewer id and token are needed (?viewer=ID&token=TOKEN)"}, 401)

    async def index(self, request: Request) -> Response:
        return self.refuse(request) or FileResponse(STATIC / "index.html", media_type="text/html")

    async def api_state(self, request: Request) -> Response:
        refused = self.refuse(request)
        if refused is not None:
            return refused
        with self.lock:
            state = self.site.state(time.time())
            if request.query_params.get("points") == "1":
                state["clouds"] = list(self.site.clouds.values())
        self.board.count("state_requests")
        return JSONResponse(state)

    async def api_wearer(self, request: Request) -> Response:
        refused = self.refuse(request)
        if refused is not None:
            return refused
        headset_id = request.path_params["headset"]
        observer = self.wearers.want(headset_id)
        if observer is None:
            return JSONResponse({"error": f"already watching {self.settings.max_wearers} headsets"}, 503)
        return JSONResponse(wearer_view(headset_id, observer.watched))

    async def socket(self, ws: WebSocket) -> None:
        if not self.viewers.allowed(ws):
            self.board.reject("viewer_refused", str(ws.client.host if ws.client else "?"))
            await ws.close(code=1008)
            return
        if self.open >= self.settings.max_pages:
            self.board.reject("too_many_pages", f"{self.open} open")
            await ws.close(code=1013)
            return
        await ws.accept()
        self.open += 1
        self.board.set_state(pages=self.open)
        wearer: list[str | None] = [None]
        reader = asyncio.get_running_loop().create_task(self._read(ws, wearer))
        try:
            await self._send(ws, wearer)
        except (WebSocketDisconnect, RuntimeError, OSError):
            pass
        finally:
            reader.cancel()
            self.open -= 1
            self.board.set_state(pages=self.open)

    async def _read(self, ws: WebSocket, wearer: list[str | None]) -> None:
        """The page says which headset it looks at ({"wearer": id} or null); nothing else is read."""
        try:
            while True:
                text = await ws.receive_text()
                try:
                    message = json.loads(text)
                    chosen = message.get("wearer") if isinstance(message, dict) else None
                except ValueError:
                    chosen = None
                if chosen is not None and (not isinstance(chosen, str) or len(chosen) > 64):
                    self.board.reject("bad_page_message", text[:80])
                    continue
                wearer[0] = chosen
        except (WebSocketDisconnect, RuntimeError, KeyError):
            return

    async def _send(self, ws: WebSocket, wearer: list[str | None]) -> None:
        assert self.tick is not None
        seen = self.version
        sent_cloud = 0.0
        if seen:
            await ws.send_text(self.site_json)
        while not self.closing:
            async with self.tick:
                await self.tick.wait_for(lambda last=seen: self.version > last or self.closing)  # type: ignore[misc]
            if self.closing:
                return
            if seen and self.version > seen + 1:
                self.board.count("page_frames_dropped", self.version - seen - 1)  # a slow page
            seen = self.version
            await ws.send_text(self.site_json)
            self.board.count("page_frames_sent")
            headset_id = wearer[0]
            if headset_id is not None:
                observer = self.wearers.want(headset_id)
                text = self.wearer_json.get(headset_id)
                if observer is not None and text is not None:
                    await ws.send_text(text)
            cloud = self.cloud_json
            if cloud is not None and self.cloud_version != sent_cloud:
                sent_cloud = self.cloud_version
                await ws.send_text(cloud)

    def app(self) -> Starlette:
        return Starlette(
            routes=[
                Route("/", self.index),
                Route("/api/state", self.api_state),
                Route("/api/wearer/{headset}", self.api_wearer),
                WebSocketRoute("/ws", self.socket),
                Mount("/static", StaticFiles(directory=STATIC), name="static"),
            ]
        )

    async def stop(self) -> None:
        self.closing = True
        if self.tick is not None:
            async with self.tick:
                self.tick.notify_all()
        await self.wearers.close()


class Server(uvicorn.Server):
    """uvicorn in a thread of its own; the ticker runs on its loop once it serves."""

    def __init__(self, config: uvicorn.Config, pages: Pages) -> None:
        super().__init__(config)
        self.pages = pages
        self.loop: asyncio.AbstractEventLoop | None = None

    async def startup(self, sockets: Any = None) -> None:
        await super().startup(sockets)
        self.loop = asyncio.get_running_loop()
        self.loop.create_task(self.pages.ticker())

    def port(self) -> int:
        return int(self.servers[0].sockets[0].getsockname()[1])


def setup(ctx: ServiceContext[WebSettings]) -> dict[str, Handler]:
    settings = ctx.settings
    topics = ctx.bus.topics
    lock = threading.Lock()
    site = SiteState(ViewSettings(max_points=settings.max_points))
    pages = Pages(settings, site, lock, ctx.board)
    config = uvicorn.Config(
        pages.app(),
        host=settings.host,
        port=settings.port,
        log_level="warning",
        lifespan="off",
        ws="websockets-sansio",
        ws_max_size=4096,  # a page sends a headset id, nothing more
        ssl_certfile=str(settings.tls_cert) if settings.tls_cert is not None else None,
        ssl_keyfile=str(settings.tls_key) if settings.tls_key is not None else None,
        timeout_graceful_shutdown=1,
    )
    server = Server(config, pages)
    thread = threading.Thread(target=server.run, name="web-http", daemon=True)
    thread.start()
    deadline = time.monotonic() + 10
    while not server.started:
        if not thread.is_alive() or time.monotonic() > deadline:
            raise ConfigError(f"web: cannot serve on {settings.listen} (taken, or not an address here)")
        time.sleep(0.02)
    scheme = "https" if settings.tls_cert is not None else "http"
    address = f"{scheme}://{settings.listen.rsplit(':', 1)[0]}:{server.port()}/"
    log.info("web view on %s", address)
    ctx.board.set_state(address=address, pages=0)

    def stop_http() -> None:
        if server.loop is not None:
            with_timeout = asyncio.run_coroutine_threadsafe(pages.stop(), server.loop)
            try:
                with_timeout.result(3.0)
            except Exception as exc:
                log.debug("closing the pages: %r", exc)
        server.should_exit = True
        thread.join(5.0)

    def handler(message_cls: type[Message], counter: str) -> Handler:
        def handle(sample: RawSample) -> None:
            wait = sample.received_s + settings.defer_s - time.time()
            if wait > 0:
                time.sleep(wait)  # after the stages: this view's work never competes with them
            message = decode_or_count(sample, message_cls, ctx.board)
            if message is None:
                return
            ctx.board.count(counter)
            with lock:
                if isinstance(message, TrackList):
                    site.on_tracks(message, sample.received_s)
                elif isinstance(message, HeadsetPose):
                    site.on_pose(message)
                elif isinstance(message, FrameTransform):
                    site.on_transform(message)
                elif isinstance(message, SiteHazards):
                    site.on_hazards(message)
                elif isinstance(message, PathSet):
                    site.on_paths(message)
            if isinstance(message, TrackList):
                fetcher.sensors = list(message.sensors)
                fetcher.due.set()

        return handle

    handlers: dict[str, Handler] = {}
    inputs: list[tuple[str, type[Message], str, int, float | None]] = [
        (topics.tracks(), TrackList, "track_lists_received", 4, None),
        (topics.hazards(), SiteHazards, "hazards_received", 4, None),
        (topics.headset_transform("*"), FrameTransform, "transforms_received", 64, None),
        (topics.headset_pose("*"), HeadsetPose, "poses_received", 256, 0.1),
        (topics.paths(), PathSet, "path_sets_received", 2, None),
    ]
    for key, message_cls, counter, depth, interval in inputs:
        name = ctx.bus.subscribe(key, ctx.inbox, depth=depth, accepts=message_cls, min_interval_s=interval)
        handlers[name] = handler(message_cls, counter)
    fetcher = CloudFetcher(ctx, site, lock, pages)
    poller = StatusPoller(ctx, site, lock)
    fetcher.start()
    poller.start()
    ctx.on_shutdown(stop_http)
    ctx.on_shutdown(fetcher.join)
    ctx.on_shutdown(poller.join)
    return handlers


class CloudFetcher(threading.Thread):
    """While a page is open: each sensor's latest revolution from lidar_ingest, at most ``cloud_hz``,
    asked a little after a track list (the pipeline is done with that revolution by then)."""

    def __init__(
        self, ctx: ServiceContext[WebSettings], site: SiteState, lock: threading.Lock, pages: Pages
    ) -> None:
        super().__init__(name="web-clouds", daemon=True)
        self.ctx, self.site, self.lock, self.pages = ctx, site, lock, pages
        self.due = threading.Event()
        self.sensors: list[str] = []
        self.fetched_s = 0.0

    def run(self) -> None:
        ctx = self.ctx
        hz = ctx.settings.cloud_hz
        while not ctx.stop.is_set():
            if not self.due.wait(0.5):
                with self.lock:
                    known = list(self.site.sensors)
                if self.pages.open and known and time.monotonic() - self.fetched_s > 1.0:
                    self.sensors = known  # no track lists (no tracker): still the clouds
                else:
                    continue
            self.due.clear()
            if hz <= 0 or not self.pages.open or time.monotonic() - self.fetched_s < 1.0 / hz:
                continue
            self.fetched_s = time.monotonic()
            for sensor_id in self.sensors:
                self.fetch(sensor_id)

    def fetch(self, sensor_id: str) -> None:
        ctx = self.ctx
        key = ctx.bus.topics.lidar_latest(sensor_id)
        try:
            for _, payload in ctx.bus.get_bytes(key, timeout_s=1.0):
                cloud = decode(payload, PointCloud)
                with self.lock:
                    self.site.on_cloud(cloud, time.time())
                ctx.board.count("clouds_received")
        except Exception as exc:  # a closing session, or a cloud that does not decode
            ctx.board.count("cloud_fetch_failed")
            log.debug("fetching %s failed: %r", key, exc)


class StatusPoller(threading.Thread):
    """Every service's status (``arcas status``'s rows) once per ``status_interval_s``, off the loop."""

    def __init__(self, ctx: ServiceContext[WebSettings], site: SiteState, lock: threading.Lock) -> None:
        super().__init__(name="web-status", daemon=True)
        self.ctx, self.site, self.lock = ctx, site, lock

    def run(self) -> None:
        ctx = self.ctx
        topics = ctx.bus.topics
        interval = ctx.settings.status_interval_s
        while not ctx.stop.wait(interval):
            try:
                timeout = min(2.0, interval * 2)
                alive = {parse_alive_key(k)[1:] for k in ctx.bus.alive_keys(topics.alive("*", "*"), timeout)}
                statuses = {
                    parse_alive_key(k)[1:]: v for k, v in ctx.bus.get_json(topics.status("*", "*"), timeout)
                }
            except Exception as exc:  # a closing session: the stop flag ends this thread next
                log.debug("status query failed: %r", exc)
                continue
            rows = status_rows(alive, statuses)
            with self.lock:
                self.site.on_status(rows, time.time())


def main(argv: Sequence[str] | None = None) -> int:
    return main_for(NAME, WebSettings, setup, argv)
