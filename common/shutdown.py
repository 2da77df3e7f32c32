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
from collections.abc import Iterator

LAUNCHER_ENV = "SHOAL_LAUNCHER_PID"
_PR_SET_PDEATHSIG = 1


class _SignalWatch:
    """Sets the stop event of a signal outside the signal handler.

    A Python signal handler runs in the main thread between two bytecodes, wherever that thread is:
    one that calls ``Event.set`` deadlocks when it interrupts the main thread inside that same
    event's lock (in ``Event.wait`` or ``Event.set``, or a first handler's ``set`` interrupted by a
    second signal -- a simulator hung so, nested four deep, after its launcher died). So the handler
    does nothing in Python: the interpreter's C handler writes the signal to a wake-up pipe
    (``signal.set_wakeup_fd``), and a thread of its own reads it and sets the event.
    """

    def __init__(self) -> None:
        self.target = threading.Event()
        read, write = os.pipe()
        os.set_blocking(write, False)
        signal.set_wakeup_fd(write, warn_on_full_buffer=False)
        threading.Thread(target=self._watch, args=(read,), name="signals", daemon=True).start()

    def _watch(self, fd: int) -> None:
        while os.read(fd, 64):
            self.target.set()


_watch: _SignalWatch | None = None  # one per process, as its signals are


def _no_op(_signum: int, _frame: object) -> None:
    """The Python-level handler: the wake-up pipe carries the signal (:class:`_SignalWatch`)."""


def stop_on_signals() -> threading.Event:
    """An event set by the first SIGINT or SIGTERM (the process then ends its run cleanly), or at
    once if the launcher that started this process is already gone. Call it from the main thread;
    a later call (a CLI run again in the same process) gets a fresh event."""
    global _watch  # noqa: PLW0603 -- the process's signals have one watcher
    if _watch is None:
        _watch = _SignalWatch()
    stop = _watch.target = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _no_op)
    launcher = os.environ.get(LAUNCHER_ENV)
    if launcher is not None:
        # Not on Linux the call fails: the launcher's own stop is then the only guard.
        with contextlib.suppress(OSError, AttributeError):
            ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
        if launcher != str(os.getppid()):  # it died before the request took effect
            stop.set()
    return stop


@contextlib.contextmanager
def stopped_by_signals() -> Iterator[threading.Event]:
    """:func:`stop_on_signals` for one block of a command run in-process (``shoal-fleet``,
    ``shoal-gcs watch``): the SIGINT and SIGTERM handlers it replaced are back after the block.
    Outside the main thread, where no handler can be set, the event is only the block's own."""
    if threading.current_thread() is not threading.main_thread():
        yield threading.Event()
        return
    previous = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield stop_on_signals()
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
