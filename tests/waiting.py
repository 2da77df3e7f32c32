"""The suite's one wait: poll a condition until it holds, or fail saying what was awaited.

Tests never sleep for an outcome; they wait on a condition with a deadline::

    from tests.waiting import wait_for

    port = wait_for("the vehicle's MAVLink port", lambda: manifest().get("port"), 30.0,
                    abort=ended(proc, "shoal-fleet"), logs=fleet_logs)

A timeout raises :class:`TimeoutError` whose message names ``what`` (and the logs, when given), so a
failed run says what it waited for; a process that ended first fails at once through ``abort``.
"""

from __future__ import annotations

import subprocess
import time
from collections.abc import Callable
from typing import TypeVar

__all__ = ["ended", "wait_for"]

T = TypeVar("T")

#: Default time between two looks at the condition, s: short against every wait of the suite.
INTERVAL_S = 0.05


def wait_for(what: str, condition: Callable[[], T], timeout: float, *, interval: float = INTERVAL_S,
             abort: Callable[[], str | None] | None = None, logs: Callable[[], str] | None = None) -> T:
    """Poll ``condition()`` until it returns something truthy, and return that value.

    Parameters
    ----------
    what
        What is awaited, for the failure message ("no <what> within <timeout> s").
    condition
        Looked at once per ``interval``; the first truthy value is returned. It may do work (read a
        socket without blocking, kill a process) as long as each call is short.
    timeout
        Deadline, s from now. The condition is looked at once more at the deadline.
    interval
        Time between two looks, s.
    abort
        Looked at after each false look: a string is a reason the condition can no longer come (a
        process ended) and fails the wait at once with it.
    logs
        Called on failure; its text is appended to the message (a process's output).

    Raises
    ------
    TimeoutError
        The condition did not hold within ``timeout`` s, or ``abort`` gave a reason.
    """
    deadline = time.monotonic() + timeout
    while True:
        value = condition()
        if value:
            return value
        reason = abort() if abort is not None else None
        if reason is not None or time.monotonic() >= deadline:
            message = f"{reason} before {what}" if reason is not None else f"no {what} within {timeout:g} s"
            raise TimeoutError(message + (f":\n{logs()}" if logs is not None else ""))
        time.sleep(min(interval, max(deadline - time.monotonic(), 0.0)))


def ended(proc: subprocess.Popen[bytes] | subprocess.Popen[str], name: str) -> Callable[[], str | None]:
    """An ``abort`` for :func:`wait_for`: the reason "<name> ended (<status>)" once ``proc`` has exited."""

    def check() -> str | None:
        code = proc.poll()
        return None if code is None else f"{name} ended ({code})"

    return check
