"""Module-level tasks for the executor tests (spawned workers and Ray import them by name)."""

from __future__ import annotations

import os
import time
from pathlib import Path


class Offset:
    """A worker's setup state: counts the calls it served, knows when it was closed."""

    def __init__(self, offset: int) -> None:
        self.offset = offset
        self.calls = 0

    def close(self) -> None:
        self.offset = -1


def offset_state(offset: int) -> Offset:
    return Offset(offset)


def add_offset(state: Offset, x: int) -> tuple[int, int, int]:
    """(x + offset, this worker's pid, how many items this state served before)."""
    state.calls += 1
    return x + state.offset, os.getpid(), state.calls - 1


def pid_then_sleep(state: Offset, item: tuple[int, str, float]) -> tuple[int, int]:
    """Write this worker's pid to ``<dir>/<k>.pid``, sleep, return (k + offset, pid)."""
    k, directory, seconds = item
    Path(directory, f"{k}.pid").write_text(str(os.getpid()))
    time.sleep(seconds)
    return k + state.offset, os.getpid()


def fail(x: int) -> int:
    raise ValueError(f"bad item {x}")
