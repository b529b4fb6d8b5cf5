"""Worker processes that end with their parent.

A spawned pool worker outlives a parent killed by a signal it cannot handle (``kill``, an OOM kill):
it finishes its current simulation and waits for more work, holding a core. Pool initialisers call
``exit_with_parent`` so that such orphans exit within a second.
"""

from __future__ import annotations

import os
import threading

_watching = False


def exit_with_parent(poll_seconds: float = 1.0) -> None:
    """Start (once per process) a daemon thread that ends this process as soon as its parent is gone."""
    global _watching
    if _watching:
        return
    _watching = True
    parent = os.getppid()

    def watch() -> None:
        while os.getppid() == parent:
            threading.Event().wait(poll_seconds)
        os._exit(1)  # no cleanup: the work belonged to the parent, which is gone

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


__all__ = ["exit_with_parent"]
