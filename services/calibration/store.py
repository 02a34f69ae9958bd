"""Calibrated transforms on disk, one JSON file per (headset id, SLAM session id).

A SLAM session id names one map of the headset: while it is unchanged the site -> headset transform
stays valid, so a restart of this service or a reconnect of the headset gets it back without a walk.
"""

from __future__ import annotations

import logging
import os
import tempfile
from pathlib import Path

from pydantic import ValidationError

from shared.files import inside
from shared.schemas import FrameTransform
from shared.topics import check_chunk

log = logging.getLogger(__name__)


class TransformStore:
    def __init__(self, directory: Path) -> None:
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)

    def _path(self, headset_id: str, slam_session_id: str) -> Path:
        # Both ids are key-expression chunks (letters, digits, _ - .): safe as file names.
        name = f"{check_chunk(headset_id, 'headset id')}__{check_chunk(slam_session_id, 'SLAM session id')}"
        return inside(self.directory, f"{name}.json")

    def save(self, transform: FrameTransform) -> None:
        if transform.slam_session_id is None:
            return
        path = self._path(transform.headset_id, transform.slam_session_id)
        fd, tmp = tempfile.mkstemp(dir=self.directory, suffix=".tmp")
        with os.fdopen(fd, "w") as f:
            f.write(transform.model_dump_json())
        os.replace(tmp, path)  # atomic: a crash leaves the old file or the new one, never half

    def load(self, headset_id: str, slam_session_id: str) -> FrameTransform | None:
        try:
            path = self._path(headset_id, slam_session_id)
        except Exception:
            return None
        if not path.exists():
            return None
        try:
            return FrameTransform.model_validate_json(path.read_text())
        except (ValidationError, OSError) as exc:
            log.warning("ignoring unreadable stored transform %s: %s", path, exc)
            return None

    def forget(self, headset_id: str) -> None:
        # A key chunk: no '*', '/' or '[' that would make the pattern reach other headsets' files or others.
        for path in self.directory.glob(f"{check_chunk(headset_id, 'headset id')}__*.json"):
            path.unlink(missing_ok=True)
