"""What a test measures of its own process and those it starts: ``descendants(pid)`` (a
process's children, grandchildren and so on, from ``/proc``: the tests that kill a sweep
driver and look for what it left running) and ``traced_peak()`` (the most memory Python
allocated in a block: the tests that a large blob is never read)."""

from __future__ import annotations

import contextlib
import tracemalloc
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path


@dataclass
class Peak:
    bytes: int = 0  #: the most bytes Python had allocated at once inside the block


@contextlib.contextmanager
def traced_peak() -> Iterator[Peak]:
    """``with traced_peak() as peak:`` … then ``peak.bytes`` (tracemalloc's peak over the
    block, set however the block ends, an exception included)."""
    peak = Peak()
    tracemalloc.start()
    try:
        yield peak
    finally:
        peak.bytes = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()


def descendants(pid: int) -> list[int]:
    """Every descendant of ``pid`` now running (Linux: read from ``/proc``)."""
    kids: dict[int, list[int]] = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            kids.setdefault(ppid, []).append(int(d.name))
    out, todo = [], [pid]
    while todo:
        for c in kids.get(todo.pop(), []):
            out.append(c)
            todo.append(c)
    return out
