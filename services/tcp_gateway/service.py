"""Bus adapter of the gateway: hazards and calibration transforms in; headset poses and commands out.

The headset server runs on its own asyncio loop in a thread; bus messages are handed to it with
``call_soon_threadsafe``, so a slow headset never holds up the bus and the bus never blocks a socket.
"""

from __future__ import annotations

import asyncio
import ssl
import threading
from collections.abc import Sequence
from pathlib import Path

from services.tcp_gateway.server import Gateway, GatewayConfig
from services.tcp_gateway.settings import TcpGatewaySettings
from shared.bus import Bus, RawSample
from shared.errors import ConfigError
from shared.schemas import (
    CalibrationCommand,
    FrameTransform,
    GroupCommand,
    HeadsetPose,
    SiteHazards,
)
from shared.service import Handler, ServiceContext, main_for
from shared.service.inputs import typed

NAME = "tcp_gateway"


class ZenohBusOut:
    def __init__(self, bus: Bus) -> None:
        topics = bus.topics
        # Not express: 72 Hz poses from every headset batch well; unbatched, each put is a syscall.
        self._poses = bus.publishers(topics.headset_pose, HeadsetPose, priority="interactive_high")
        self._calibrate = bus.publishers(topics.headset_command, CalibrationCommand, congestion="block")
        self._group = bus.publishers(topics.group_command, GroupCommand, congestion="block")

    def pose(self, pose: HeadsetPose) -> None:
        self._poses.put((pose.headset_id,), pose)

    def calibrate(self, command: CalibrationCommand) -> None:
        self._calibrate.put((command.headset_id,), command)

    def group(self, command: GroupCommand) -> None:
        self._group.put((command.group_id, command.headset_id), command)


def tls_context(cert: Path, key: Path) -> ssl.SSLContext:
    """TLS 1.3 only, the server's certificate and key."""
    context = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
    context.minimum_version = ssl.TLSVersion.TLSv1_3
    context.load_cert_chain(cert, key)
    return context


def config_from(settings: TcpGatewaySettings) -> GatewayConfig:
    tls = None
    if settings.tls_cert is not None and settings.tls_key is not None:
        tls = tls_context(settings.tls_cert, settings.tls_key)
    return GatewayConfig(
        tls=tls,
        tls_engine=settings.tls_engine,
        tls_handshake_timeout_s=settings.tls_handshake_timeout_s,
        host=settings.host,
        port=settings.port,
        max_frame=settings.max_frame_bytes,
        auth_timeout_s=settings.auth_timeout_s,
        max_data_age_s=settings.max_data_age_s,
        max_connections=settings.max_connections,
        max_auth_failures=settings.max_auth_failures,
        auth_backoff_s=settings.auth_backoff_s,
        auth_backoff_max_s=settings.auth_backoff_max_s,
        max_connections_per_address=settings.max_connections_per_address,
        silence_timeout_s=settings.silence_timeout_s,
        tokens=dict(settings.tokens),
        tokens_file=settings.tokens_file,
        open_access=settings.open_access,
        observers=frozenset(settings.observers),
        max_observers_per_headset=settings.max_observers_per_headset,
        reuse_port=settings.reuse_port,
    )


def setup(ctx: ServiceContext[TcpGatewaySettings]) -> dict[str, Handler]:
    topics = ctx.bus.topics
    gateway = Gateway(config_from(ctx.settings), ZenohBusOut(ctx.bus), ctx.board)
    loop = asyncio.new_event_loop()
    started = threading.Event()
    failure: list[BaseException] = []

    async def beat() -> None:  # the headset server's loop is watched like the service's own
        while True:
            ctx.watchdog.beat("headset_server")
            await asyncio.sleep(ctx.settings.watchdog_s / 4)

    def run() -> None:
        asyncio.set_event_loop(loop)
        try:
            port = loop.run_until_complete(gateway.start())
            ctx.board.set_state(port=port)
        except OSError as exc:
            failure.append(exc)
            return
        finally:
            started.set()
        beating = loop.create_task(beat())
        loop.run_forever()
        beating.cancel()
        loop.run_until_complete(asyncio.gather(beating, return_exceptions=True))
        loop.close()

    thread = threading.Thread(target=run, name="headset-server", daemon=True)
    thread.start()
    started.wait(10.0)
    if failure:
        raise ConfigError(f"cannot listen on {ctx.settings.host}:{ctx.settings.port}: {failure[0]}")

    def shutdown() -> None:
        if loop.is_running():
            asyncio.run_coroutine_threadsafe(gateway.stop(), loop).result(5.0)
            loop.call_soon_threadsafe(loop.stop)
        thread.join(5.0)

    ctx.on_shutdown(shutdown)

    def on_hazards(hazards: SiteHazards, sample: RawSample) -> None:
        loop.call_soon_threadsafe(gateway.on_hazards, hazards, sample.received_s)

    def on_transform(transform: FrameTransform, sample: RawSample) -> None:
        loop.call_soon_threadsafe(gateway.on_transform, transform)

    def state() -> dict[str, object]:
        return {
            "connections": len(gateway.connections),
            "headsets_calibrated": sum(s.calibrated for s in gateway.headsets.values()),
            "hazard_latency_ms": gateway.latency_ms.summary(),
            "bus_to_broadcast_ms": gateway.queue_ms.summary(),
            "broadcast_ms": gateway.broadcast_ms.summary(),
        }

    ctx.board.add_state_provider(state)
    # Hazards go from the Zenoh thread straight to the headset server's loop: one thread hop, not two.
    ctx.direct(topics.hazards(), SiteHazards, "hazard_updates_received", on_hazards)
    transforms = ctx.bus.subscribe(topics.headset_transform("*"), ctx.inbox, depth=64, accepts=FrameTransform)
    return {transforms: typed(ctx, FrameTransform, "transforms_received", on_transform)}


def main(argv: Sequence[str] | None = None) -> int:
    return main_for(NAME, TcpGatewaySettings, setup, argv)
