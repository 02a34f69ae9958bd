"""Progress bars for long commands (``tqdm``): on a terminal only, never with ``--json``.

A bar goes to stderr and only when stdout is a terminal, so a pipe, a file or another tool reading the
JSON sees exactly what it did before. The evaluations report their steps through a ``tick`` callback
(one call per trial, seed or sequence); with no bar it is a no-op.
"""

from __future__ import annotations

import sys
from collections.abc import Iterator
from contextlib import contextmanager

from tqdm import tqdm


def wanted(json_output: bool) -> bool:
    """A bar is shown on a terminal, and not when the command prints JSON."""
    return not json_output and sys.stdout.isatty()


@contextmanager
def bar(total: int, what: str, json_output: bool) -> Iterator[tqdm]:
    """A bar of ``total`` steps of ``what`` (its ``update`` is the evaluations' ``tick``)."""
    with tqdm(
        total=total, desc=what, unit="step", file=sys.stderr, leave=False, disable=not wanted(json_output)
    ) as progress:
        yield progress
