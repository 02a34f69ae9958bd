"""Files named after ids: always inside their configured directory."""

from __future__ import annotations

from pathlib import Path

from shared.errors import ConfigError


def inside(directory: Path, name: str) -> Path:
    """``directory / name``, refused unless it resolves to a file directly in ``directory`` (ids are
    checked where they arrive; this is the last guard before a file is written or deleted)."""
    path = (directory / name).resolve()
    if path.parent != directory.resolve() or path.name != name:
        raise ConfigError(f"{name!r} would be a file outside {directory}")
    return path
