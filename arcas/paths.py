"""Files the commands find by default, relative to the source tree."""

from __future__ import annotations

from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]
ROUTER_CONFIG = REPO_ROOT / "config" / "zenoh-router.json5"
SECURE_ROUTER_CONFIG = REPO_ROOT / "config" / "zenoh-router-secure.json5"


def default_router_config(secure: bool = False) -> Path | None:
    path = SECURE_ROUTER_CONFIG if secure else ROUTER_CONFIG
    return path if path.is_file() else None
