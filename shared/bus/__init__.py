"""Zenoh bus adapter: session from settings, typed publishers, inbox subscriptions, liveliness, status."""

from shared.bus.inbox import Inbox, RawSample
from shared.bus.session import Bus, PublisherFamily, TypedPublisher, decode_or_count, open_bus
from shared.bus.settings import DEFAULT_ROUTER_ENDPOINT, BusSettings, RetrySettings, zenoh_config
from shared.bus.status import StatusBoard

__all__ = [
    "DEFAULT_ROUTER_ENDPOINT",
    "Bus",
    "BusSettings",
    "Inbox",
    "PublisherFamily",
    "RawSample",
    "RetrySettings",
    "StatusBoard",
    "TypedPublisher",
    "decode_or_count",
    "open_bus",
    "zenoh_config",
]
