"""The one retry loop of every ground-station exchange: send, wait for the answer, send again.

Each protocol (commands, missions, parameters) describes its exchange to :func:`exchange` by two
functions: ``send(attempt)`` puts the request on the wire (attempt 0, then 1, 2... after each
timeout: it may send something else on a resend, or raise to end the exchange), and
``reply(msg)`` reads one message of the exchange and says what it means:

``None``
    Not the answer: keep waiting (the timer runs on).
:class:`Done`
    The answer: :func:`exchange` returns its value.
:class:`Progress`
    A step of a longer exchange (a mission item requested, a new parameter arrived): the retry
    count starts again, with a new timeout if given.
:class:`Extend`
    The vehicle is working on it (COMMAND_ACK IN_PROGRESS): wait this long more, without resending.

``reply`` raises for a refusal. STATUSTEXTs are the vehicle's explanations: :func:`exchange`
collects their text in ``texts`` and :func:`explanation` waits a moment for the first one.
After ``retries`` resends without an answer, :class:`RetriesExhausted` says how many tries were
made; the caller turns it into its own error (which names what was awaited).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

STATUSTEXT_GRACE = 0.3  # s to wait for the STATUSTEXT that explains a refusal


class Inbox(Protocol):
    """Where an exchange's messages arrive (a subscription of the connection)."""

    def get(self, timeout: float) -> Any:
        """The next message within ``timeout`` s, or None."""


@dataclass(frozen=True)
class Done:
    """The exchange's answer."""

    value: Any = None


@dataclass(frozen=True)
class Progress:
    """A step forward: the retry count restarts (and the timeout becomes ``timeout`` s if given)."""

    timeout: float | None = None


@dataclass(frozen=True)
class Extend:
    """Wait ``seconds`` more without resending."""

    seconds: float


Step = Done | Progress | Extend | None


class RetriesExhausted(Exception):  # noqa: N818  (not an error of the API: the caller names it)
    """No answer after ``tries`` sends, ``timeout`` s each (the last timeout in force)."""

    def __init__(self, tries: int, timeout: float) -> None:
        super().__init__(f"no answer after {tries} tries, {timeout:g} s each")
        self.tries = tries
        self.timeout = timeout


def exchange(inbox: Inbox, send: Callable[[int], None], reply: Callable[[Any], Step], *, timeout: float,
             retries: int, texts: list[str]) -> Any:
    """Run one exchange (see the module docstring); the value of its :class:`Done`.

    Parameters
    ----------
    inbox : Inbox
        The exchange's messages (STATUSTEXT included).
    send : callable
        ``send(attempt)``: transmit the request; ``attempt`` counts the resends since the last
        progress (0 the first time).
    reply : callable
        ``reply(msg)`` -> :data:`Step`; raises for a refusal.
    timeout : float
        s to wait for an answer before resending.
    retries : int
        Resends without progress before giving up.
    texts : list of str
        STATUSTEXTs received during the exchange are appended here.

    Raises
    ------
    RetriesExhausted
        After ``retries + 1`` sends without an answer.
    """
    attempt = 0
    send(attempt)
    deadline = time.monotonic() + timeout
    while True:
        left = deadline - time.monotonic()
        msg = inbox.get(left) if left > 0 else None
        if msg is None:
            attempt += 1
            if attempt > retries:
                raise RetriesExhausted(attempt, timeout)
            send(attempt)
            deadline = time.monotonic() + timeout
            continue
        if msg.get_type() == "STATUSTEXT":
            texts.append(str(msg.text))
            continue
        step = reply(msg)
        if isinstance(step, Done):
            return step.value
        if isinstance(step, Extend):
            deadline = time.monotonic() + step.seconds
        elif isinstance(step, Progress):
            attempt = 0
            timeout = timeout if step.timeout is None else step.timeout
            deadline = time.monotonic() + timeout


def explanation(inbox: Inbox, texts: list[str], grace: float = STATUSTEXT_GRACE) -> str | None:
    """The first STATUSTEXT of an exchange, waiting up to ``grace`` s for one if none came yet."""
    deadline = time.monotonic() + grace
    while not texts and (left := deadline - time.monotonic()) > 0:
        msg = inbox.get(left)
        if msg is not None and msg.get_type() == "STATUSTEXT":
            texts.append(str(msg.text))
    return texts[0] if texts else None
