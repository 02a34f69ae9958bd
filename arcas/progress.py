"""Progress bars for long commands (``tqdm``): on a terminal only, never with ``--json``.

A bar goes to stderr and only when stdout is a terminal, so a pipe, a file or another tool reading the
JSON sees exactly what it did before. The evaluations report their steps through a ``tick`` callback
(one call per trial, seed or sequence); with no bar it is a no-op.
"""

from __future__ import annotations

import json
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

from tqdm import tqdm


def wanted(json_output: bool) -> bool:
    """A bar is shown on a terminal, and not when the command prints JSON."""
    return not json_output and sys.stdout.isatty()


@contextmanager
def bar(total: int, what: str, json_output: bool, enabled: bool = True) -> Iterator[tqdm]:
    """A bar of ``total`` steps of ``what`` (its ``update`` is the evaluations' ``tick``); ``enabled``
    False: none whatever the terminal (a simulator playing at real time)."""
    show = enabled and wanted(json_output)
    with tqdm(
        total=total, desc=what, unit="step", file=sys.stderr, leave=False, disable=not show
    ) as progress:
        yield progress


@contextmanager
def elapsed(what: str, json_output: bool) -> Iterator[None]:
    """Seconds elapsed, for commands that run for a set time (the benchmarks: their setup and baselines
    add to the time asked for); updated twice a second from a thread of its own, none off a terminal."""
    if not wanted(json_output):
        yield
        return
    stop = threading.Event()
    started = time.monotonic()
    with tqdm(desc=what, unit="s", file=sys.stderr, leave=False, bar_format="{desc}: {elapsed}") as progress:

        def advance() -> None:
            while not stop.wait(0.5):
                progress.n = round(time.monotonic() - started)
                progress.refresh()

        thread = threading.Thread(target=advance, name="progress", daemon=True)
        thread.start()
        try:
            yield
        finally:
            stop.set()
            thread.join(1.0)


def run_until_stopped(
    command: str,
    what: str,
    json_output: bool,
    work: Callable[[threading.Event, tqdm | None], dict[str, Any]],
    say: Callable[[dict[str, Any]], str],
    errors: tuple[type[BaseException], ...],
) -> int:
    """A command that runs until done or Ctrl-C / SIGTERM (``arcas record``, ``arcas replay``): ``work``
    gets the stop flag and a counter bar (None off a terminal) and returns its summary, printed as JSON
    with ``--json`` or as ``say``'s line; an error of ``errors`` is one line on stderr and exit 1."""
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    show = wanted(json_output)
    try:
        with tqdm(desc=what, unit=" msg", file=sys.stderr, leave=False, disable=not show) as progress:
            summary = work(stop, progress if show else None)
    except errors as exc:
        sys.stderr.write(f"{command}: {exc}\n")
        return 1
    print(json.dumps(summary) if json_output else say(summary))
    return 0
