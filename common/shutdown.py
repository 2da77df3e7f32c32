"""How a Shoal process is stopped: SIGINT or SIGTERM sets one event that its loops watch.

A process started by the fleet launcher (``SHOAL_LAUNCHER_PID`` in its environment) also asks the
kernel for SIGTERM when the launcher dies (Linux ``PR_SET_PDEATHSIG``), so a killed launcher leaves
no orphan; asked from the child itself, since a ``preexec_fn`` is unsafe in a threaded launcher.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import threading

LAUNCHER_ENV = "SHOAL_LAUNCHER_PID"
_PR_SET_PDEATHSIG = 1


def stop_on_signals() -> threading.Event:
    """An event set by the first SIGINT or SIGTERM (the process then ends its run cleanly), or at
    once if the launcher that started this process is already gone."""
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    launcher = os.environ.get(LAUNCHER_ENV)
    if launcher is not None:
        # Not on Linux the call fails: the launcher's own stop is then the only guard.
        with contextlib.suppress(OSError, AttributeError):
            ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
        if launcher != str(os.getppid()):  # it died before the request took effect
            stop.set()
    return stop
