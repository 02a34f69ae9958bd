"""Files the commands find by default, relative to the source tree."""

from __future__ import annotations

from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]
ROUTER_CONFIG = REPO_ROOT / "config" / "zenoh-router.json5"


def default_router_config() -> Path | None:
    return ROUTER_CONFIG if ROUTER_CONFIG.is_file() else None
