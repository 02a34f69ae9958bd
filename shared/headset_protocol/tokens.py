"""Headset tokens kept as salted hashes in a file the gateway rereads when it changes.

A token is 32 random bytes (``secrets``), so a salted SHA-256 is enough to keep it from whoever reads
the file (a key-stretching KDF is for passwords people choose). The file is JSON:
``{"hs1": "sha256$<salt hex>$<digest hex>", ...}``; ``arcas token new ID --file F`` adds a headset and
prints its token once, ``arcas token revoke ID --file F`` removes it; a running gateway takes either
within a second, with no restart.
"""

from __future__ import annotations

import argparse
import hashlib
import hmac
import json
import os
import secrets
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path

from shared.errors import ConfigError
from shared.topics import check_chunk


def hash_token(token: str, salt: bytes | None = None) -> str:
    salt = salt if salt is not None else secrets.token_bytes(16)
    digest = hashlib.sha256(salt + token.encode("utf-8", "surrogatepass")).hexdigest()
    return f"sha256${salt.hex()}${digest}"


def matches(stored: str, token: str) -> bool:
    """Whether ``token`` is the one ``stored`` was made from, in constant time."""
    try:
        scheme, salt, _ = stored.split("$")
        if scheme != "sha256":
            return False
        return hmac.compare_digest(hash_token(token, bytes.fromhex(salt)), stored)
    except ValueError:
        return False


class TokenFile:
    """The hashes of one file, reread when its modification time changes (``refresh``)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.hashes: dict[str, str] = {}
        self._stamp: tuple[int, int] | None = None
        self.refresh()

    def refresh(self) -> bool:
        """Reread the file if it changed; True if it did. A file that cannot be read keeps the old set."""
        try:
            stat = self.path.stat()
        except OSError:
            stamp = None
        else:
            stamp = (stat.st_mtime_ns, stat.st_size)
        if stamp == self._stamp:
            return False
        self._stamp = stamp
        self.hashes = load(self.path) if stamp is not None else {}
        return True

    def check(self, headset_id: str, token: str) -> bool:
        stored = self.hashes.get(headset_id)
        # An unknown id costs the same hash as a known one: the answer's timing tells nothing.
        return (
            matches(stored if stored is not None else hash_token("", b"\0" * 16), token)
            and stored is not None
        )


def load(path: Path) -> dict[str, str]:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ConfigError(f"token file {path}: {exc}") from None
    if not isinstance(data, dict) or not all(isinstance(v, str) for v in data.values()):
        raise ConfigError(f"token file {path}: a JSON map of headset id to 'sha256$salt$digest'")
    return {check_chunk(k, "headset id"): v for k, v in data.items()}


def _save(path: Path, hashes: dict[str, str]) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        json.dump(hashes, f, indent=1, sort_keys=True)
    os.chmod(tmp, 0o600)
    os.replace(tmp, path)  # atomic: the gateway never reads half a file


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="arcas token", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    for name, text in (("new", "a new token for a headset (printed once)"), ("revoke", "refuse a headset")):
        command = sub.add_parser(name, help=text)
        command.add_argument("headset")
        command.add_argument("--file", type=Path, required=True, help="the gateway's tokens_file")
    args = parser.parse_args(argv)
    try:
        headset = check_chunk(args.headset, "headset id")
        hashes = load(args.file) if args.file.exists() else {}
    except ConfigError as exc:
        sys.stderr.write(f"arcas token: {exc}\n")
        return 2
    if args.command == "revoke":
        if hashes.pop(headset, None) is None:
            sys.stderr.write(f"arcas token: {headset} has no token in {args.file}\n")
            return 1
        _save(args.file, hashes)
        print(f"{headset} revoked")
        return 0
    token = secrets.token_urlsafe(32)
    hashes[headset] = hash_token(token)
    _save(args.file, hashes)
    print(token)
    return 0
