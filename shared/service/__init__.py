"""The runtime every service process shares: settings loading and the signal-driven service loop."""

from shared.service.runner import Handler, ServiceContext, main_for, serve
from shared.service.settings import ServiceSettings, load_settings

__all__ = ["Handler", "ServiceContext", "ServiceSettings", "load_settings", "main_for", "serve"]
