"""How a Shoal process is stopped: SIGINT or SIGTERM sets one event that its loops watch."""

from __future__ import annotations

import signal
import threading


def stop_on_signals() -> threading.Event:
    """An event set by the first SIGINT or SIGTERM (the process then ends its run cleanly)."""
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    return stop
