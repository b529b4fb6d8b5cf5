"""In-process publish/subscribe of labeling events, per execution, for Server-Sent Events.

``publish`` may be called from any thread (request threads, the simulation writer); subscribers are
asyncio queues living on the app's event loop. Events are small JSON dicts; a page that misses some
(it was not connected) reloads ``GET /api/executions/{id}/current``, which is always complete.
"""

from __future__ import annotations

import asyncio
import contextlib
import threading
from typing import Any

Event = tuple[str, dict[str, Any]]
_CLOSED: Event = ("closed", {})


class EventBroker:
    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._subscribers: dict[int, set[tuple[asyncio.AbstractEventLoop, asyncio.Queue[Event]]]] = {}
        self._closed = False

    def publish(self, execution_id: int, event: str, data: dict[str, Any]) -> None:
        with self._lock:
            targets = list(self._subscribers.get(execution_id, ()))
        for loop, queue in targets:
            with contextlib.suppress(RuntimeError):  # a closed loop: the subscriber is gone
                loop.call_soon_threadsafe(queue.put_nowait, (event, data))

    def subscribe(self, execution_id: int) -> tuple[asyncio.Queue[Event], Any]:
        """A queue receiving the execution's events, and the function that unsubscribes it.
        Call from the event loop."""
        loop = asyncio.get_running_loop()
        queue: asyncio.Queue[Event] = asyncio.Queue()
        entry = (loop, queue)
        with self._lock:
            if self._closed:
                queue.put_nowait(_CLOSED)
            self._subscribers.setdefault(execution_id, set()).add(entry)

        def unsubscribe() -> None:
            with self._lock:
                self._subscribers.get(execution_id, set()).discard(entry)

        return queue, unsubscribe

    def close(self) -> None:
        """End every stream (app shutdown)."""
        with self._lock:
            self._closed = True
            targets = [entry for entries in self._subscribers.values() for entry in entries]
        for loop, queue in targets:
            with contextlib.suppress(RuntimeError):
                loop.call_soon_threadsafe(queue.put_nowait, _CLOSED)
