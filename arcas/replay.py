"""``arcas replay FILE.mcap``: the recorded bus messages put back on the bus, at their recorded pacing.

Each message goes out on its recorded key (or the same key on another site with ``--site``) with its
recorded Zenoh encoding and bytes; ``--keys`` picks some keys (``'arcas/*/lidar/*/packets'`` alone
re-runs perception on a recording: lidar_ingest with ``source: bus://`` turns them into clouds).
Replaying needs a bus that lets this session put (not a secure site's read-only ``operator``).
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import zenoh
from tqdm import tqdm

from arcas.progress import run_until_stopped
from arcas.recording import ReadResult, Recorded, RecordingError, check_mcap, pace, read
from arcas.status import add_site_options, site_settings
from shared.bus import open_bus
from shared.errors import ArcasError
from shared.topics import ROOT, check_chunk


def on_site(key: str, site: str | None) -> str:
    """``arcas/<recorded site>/…`` as ``arcas/<site>/…``."""
    parts = key.split("/")
    if site is None or len(parts) < 2 or parts[0] != ROOT:
        return key
    return "/".join([ROOT, site, *parts[2:]])


def selected(messages: Iterator[Recorded], keys: list[str] | None) -> Iterator[Recorded]:
    if not keys:
        yield from messages
        return
    patterns = [zenoh.KeyExpr(k) for k in keys]
    chosen: dict[str, bool] = {}
    for message in messages:
        take = chosen.get(message.key)
        if take is None:
            take = chosen[message.key] = any(p.intersects(zenoh.KeyExpr(message.key)) for p in patterns)
        if take:
            yield message


def channels(path: Path, keys: list[str] | None) -> list[tuple[str, str]]:
    """The (key, Zenoh encoding) pairs of the bus messages to replay, in the order first met."""
    seen: dict[tuple[str, str], None] = {}
    for message in selected(read(path), keys):
        seen.setdefault((message.key, message.zenoh_encoding))
    return list(seen)


def replay(args: argparse.Namespace, stop: threading.Event, progress: tqdm | None = None) -> dict[str, Any]:
    # Copies, not shared memory: a replay exits when it is done, and the messages still in flight from
    # its shared memory then would be lost (a --speed 0 replay lost its last ~400 batches that way).
    settings = site_settings(args, shared_memory=False)
    site = args.site if args.site_given else None
    loops, sent, sent_bytes = 0, 0, 0
    result = ReadResult()
    started = time.monotonic()
    with open_bus(settings, stop) as bus:
        publishers: dict[tuple[str, str], zenoh.Publisher] = {}

        def declare(key: str, encoding: str) -> zenoh.Publisher:
            publisher = publishers[(key, encoding)] = bus.session.declare_publisher(
                key,
                encoding=zenoh.Encoding(encoding),
                congestion_control=zenoh.CongestionControl.BLOCK,  # a replay loses nothing
            )
            return publisher

        try:
            # Every publisher first, then a pause: a new Zenoh publisher drops what it puts until it has
            # heard which subscribers match (the first 200 batches of a --speed 0 replay went that way).
            for key, encoding in channels(args.file, args.keys):
                declare(on_site(key, site), encoding)
            stop.wait(args.settle)
            while not stop.is_set():
                result = ReadResult()
                for message in pace(selected(read(args.file, result), args.keys), args.speed, stop.wait):
                    if stop.is_set():
                        break
                    key = on_site(message.key, site)
                    publisher = publishers.get((key, message.zenoh_encoding))
                    if publisher is None:  # a channel the first pass did not reach (a file cut there)
                        publisher = declare(key, message.zenoh_encoding)
                    publisher.put(message.payload)
                    sent += 1
                    sent_bytes += len(message.payload)
                    if progress is not None and sent % 50 == 0:
                        progress.n = sent
                        progress.set_postfix_str(f"{sent_bytes / 1e6:.1f} MB", refresh=True)
                loops += 1
                if not args.loop or sent == 0:
                    break
        finally:
            for publisher in publishers.values():
                publisher.undeclare()
    return {
        "file": str(args.file),
        "messages": sent,
        "bytes": sent_bytes,
        "loops": loops,
        "truncated": result.truncated,
        "seconds": round(time.monotonic() - started, 3),
    }


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="arcas replay",
        description="Put a recording's bus messages back on the bus, byte for byte, at the recorded pacing.",
    )
    parser.add_argument("file", type=Path, metavar="FILE.mcap")
    parser.add_argument("--speed", type=float, default=1.0, help="pace × this (0: as fast as possible)")
    parser.add_argument("--loop", action="store_true", help="start again at the end, until Ctrl-C")
    parser.add_argument(
        "--keys", action="append", metavar="KEYEXPR", help="replay only keys matching this (repeatable)"
    )
    parser.add_argument(
        "--settle",
        type=float,
        default=1.0,
        metavar="S",
        help="seconds between declaring the publishers and the first message (they learn their "
        "subscribers meanwhile; default 1)",
    )
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    add_site_options(parser)
    parser.set_defaults(site=None)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    args.site_given = args.site is not None
    if args.site is None:
        args.site = "demo"  # only names the session's site: recorded keys keep their own unless --site
    try:
        check_chunk(args.site, "site id")
        if args.speed < 0:
            raise ValueError("--speed must be 0 (as fast as possible) or more")
        if not args.file.is_file():
            raise RecordingError(f"{args.file} does not exist")
        check_mcap(args.file)  # before waiting for any router
    except (ArcasError, ValueError) as exc:
        sys.stderr.write(f"arcas replay: {exc}\n")
        return 2
    return run_until_stopped(
        "arcas replay",
        "replaying",
        args.json,
        lambda stop, progress: replay(args, stop, progress),
        lambda summary: (
            f"replayed {summary['messages']} messages in {summary['seconds']:.1f} s"
            + ("; the file was cut short (read to its last complete chunk)" if summary["truncated"] else "")
        ),
        (ArcasError, ValueError, OSError),
    )
