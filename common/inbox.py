"""The one way Shoal's processes read what their Zenoh callbacks enqueued (callbacks only enqueue)."""

from __future__ import annotations

import queue
from collections.abc import Callable
from typing import TypeVar

T = TypeVar("T")


def drain(inbox: queue.Queue[T], handle: Callable[[T], None], timeout: float) -> None:
    """Handle the next item, waiting up to ``timeout`` s for it, then every item already queued."""
    try:
        handle(inbox.get(timeout=max(timeout, 0.0)))
    except queue.Empty:
        return
    while True:
        try:
            handle(inbox.get_nowait())
        except queue.Empty:
            return
