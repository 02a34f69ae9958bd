"""``arcas record --out FILE.mcap``: every message on the chosen keys, byte for byte, into an MCAP file.

The Zenoh callback only queues each sample (payload, key, encoding, receive time, the router's
timestamp); a writer thread compresses and writes, so a slow disk never holds up the bus. A writer that
falls behind by more than ``--max-backlog-mb`` drops the newest samples and says how many. Ctrl-C (or
SIGTERM, or ``--duration``) finishes the file with its index; a killed recorder leaves a file readable up
to its last flushed chunk (``arcas/recording.py``).
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zenoh
from tqdm import tqdm

from arcas.progress import run_until_stopped
from arcas.recording import RecordingWriter
from arcas.status import add_site_options, site_settings
from shared.bus import open_bus
from shared.errors import ArcasError
from shared.topics import Topics


@dataclass
class Sample:
    key: str
    payload: bytes
    encoding: str
    received_ns: int
    zenoh_ns: int | None


@dataclass
class Backlog:
    """Samples between the Zenoh callback and the writer thread, bounded in bytes."""

    max_bytes: int
    items: deque[Sample] = field(default_factory=deque)
    bytes: int = 0
    dropped: int = 0
    failed: int = 0
    cond: threading.Condition = field(default_factory=threading.Condition)

    def push(self, sample: Sample) -> None:
        with self.cond:
            if self.bytes + len(sample.payload) > self.max_bytes:
                self.dropped += 1
                return
            self.items.append(sample)
            self.bytes += len(sample.payload)
            self.cond.notify()

    def take(self, timeout_s: float) -> list[Sample]:
        with self.cond:
            if not self.items:
                self.cond.wait(timeout_s)
            out = list(self.items)
            self.items.clear()
            self.bytes = 0
            return out


def on_sample(backlog: Backlog) -> Any:
    def callback(sample: zenoh.Sample) -> None:
        try:
            stamp = sample.timestamp  # the router's HLC time, where it stamped the sample
            backlog.push(
                Sample(
                    str(sample.key_expr),
                    sample.payload.to_bytes(),
                    str(sample.encoding),
                    time.time_ns(),
                    stamp.get_time_as_ntp64().as_nanos() if stamp is not None else None,
                )
            )
        except Exception:  # never into Zenoh's thread; counted, and the recording goes on
            backlog.failed += 1

    return callback


def record(args: argparse.Namespace, stop: threading.Event, progress: tqdm | None = None) -> dict[str, Any]:
    settings = site_settings(args)
    keys = args.keys or [Topics(args.site).all()]
    backlog = Backlog(int(args.max_backlog_mb * 1e6))
    started = time.monotonic()
    with args.out.open("wb") as stream:
        writer = RecordingWriter(
            stream,
            compression=args.compression,
            chunk_size=int(args.chunk_mb * 1e6),
            flush_interval_s=args.flush_interval,
            foxglove=not args.no_foxglove,
        )
        with open_bus(settings, stop) as bus:
            subscribers = [bus.session.declare_subscriber(key, on_sample(backlog)) for key in keys]
            try:
                while not stop.is_set():
                    if args.duration is not None and time.monotonic() - started >= args.duration:
                        break
                    for sample in backlog.take(0.2):
                        writer.add(
                            sample.key, sample.payload, sample.encoding, sample.received_ns, sample.zenoh_ns
                        )
                    writer.tick()
                    if progress is not None:
                        progress.n = writer.stats.messages
                        seconds = max(1e-9, time.monotonic() - started)
                        progress.set_postfix_str(
                            f"{writer.stats.bytes / 1e6:.1f} MB, {writer.stats.messages / seconds:.0f} msg/s",
                            refresh=True,
                        )
            finally:
                for subscriber in subscribers:
                    subscriber.undeclare()
        for sample in backlog.take(0.0):  # what arrived before the subscribers went
            writer.add(sample.key, sample.payload, sample.encoding, sample.received_ns, sample.zenoh_ns)
        writer.close()
    stats = writer.stats
    return {
        "file": str(args.out),
        "keys": keys,
        "messages": stats.messages,
        "bus_bytes": stats.bytes,
        "file_bytes": args.out.stat().st_size,
        "foxglove_messages": stats.foxglove_messages,
        "dropped": backlog.dropped + backlog.failed,
        "seconds": round(time.monotonic() - started, 3),
    }


def numbered(path: Path) -> Path:
    """``path`` if it is free, else the first free ``<stem>-<k><suffix>``."""
    k = 0
    candidate = path
    while candidate.exists():
        k += 1
        candidate = path.with_name(f"{path.stem}-{k}{path.suffix}")
    return candidate


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="arcas record",
        description="Record every message on a site's keys, byte for byte, with the Foxglove channels, "
        "into an MCAP file (chunked, compressed) that arcas replay and the Foxglove app both read.",
    )
    parser.add_argument("--out", type=Path, required=True, metavar="FILE.mcap", help="the recording")
    parser.add_argument(
        "--keys",
        action="append",
        metavar="KEYEXPR",
        help="Zenoh key expression to record (repeatable; default arcas/<site>/**)",
    )
    parser.add_argument("--duration", type=float, metavar="S", help="stop after S seconds (default: Ctrl-C)")
    parser.add_argument(
        "--compression", choices=["zstd", "lz4", "none"], default="zstd", help="chunk compression"
    )
    parser.add_argument("--chunk-mb", type=float, default=1.0, help="uncompressed size of a chunk (MB)")
    parser.add_argument(
        "--flush-interval",
        type=float,
        default=1.0,
        metavar="S",
        help="close the open chunk and flush at least this often: what a crash can lose (default 1 s)",
    )
    parser.add_argument(
        "--max-backlog-mb", type=float, default=512.0, help="samples waiting for the disk, at most (MB)"
    )
    parser.add_argument("--no-foxglove", action="store_true", help="the bus channels only")
    parser.add_argument("--force", action="store_true", help="overwrite FILE if it exists")
    parser.add_argument(
        "--numbered",
        action="store_true",
        help="if FILE exists, write FILE-1.mcap, FILE-2.mcap, … instead (a recorder restarted by arcas up)",
    )
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    add_site_options(parser)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.numbered:
        args.out = numbered(args.out)
    if args.out.exists() and not args.force:
        sys.stderr.write(f"arcas record: {args.out} exists (--force overwrites it)\n")
        return 1
    if not args.out.parent.is_dir():
        sys.stderr.write(f"arcas record: {args.out.parent} is not a directory\n")
        return 1
    return run_until_stopped(
        "arcas record",
        "recording",
        args.json,
        lambda stop, progress: record(args, stop, progress),
        lambda summary: (
            f"recorded {summary['messages']} messages ({summary['bus_bytes'] / 1e6:.1f} MB on the bus, "
            f"{summary['file_bytes'] / 1e6:.1f} MB in the file) in {summary['seconds']:.1f} s "
            f"-> {summary['file']}"
            + (f"; {summary['dropped']} dropped: the disk fell behind" if summary["dropped"] else "")
        ),
        (ArcasError, ValueError, OSError),
    )
