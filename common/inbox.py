"""The one way Shoal's processes read what their Zenoh callbacks enqueued (callbacks only enqueue).

A process owns one :class:`Inbox`. Its Zenoh callbacks put ``(kind, key, value)`` items into it and
return; the process's loop takes them out with :meth:`Inbox.drain` and owns all state.

Two choices keep a message's trip from the socket to the loop short, which is most of a tick's wall
time on a loaded machine (see the README's fleet benchmarks):

* the queue is a :class:`queue.SimpleQueue` (C, lock-free put, never blocks the callback);
* :meth:`Inbox.handler` runs the callback *directly* in the Zenoh thread that received the sample
  (``zenoh.handlers.Callback(..., indirect=False)``) instead of zenoh-python's default, which hands
  every sample to a Python thread of its own first: one thread wake-up (and GIL hand-over) less per
  message. The callback only copies the payload and enqueues, so holding the GIL there is brief.
"""

from __future__ import annotations

import queue
from collections.abc import Callable
from typing import Any, Generic, Protocol, TypeVar

import zenoh

T = TypeVar("T")
T_co = TypeVar("T_co", covariant=True)


class _Queue(Protocol[T_co]):
    def get(self, block: bool = ..., timeout: float | None = ...) -> T_co: ...
    def get_nowait(self) -> T_co: ...


def drain(inbox: _Queue[T], handle: Callable[[T], None], timeout: float) -> None:
    """Handle the next item, waiting up to ``timeout`` s for it, then every item already queued."""
    try:
        handle(inbox.get(timeout=max(timeout, 0.0)))
    except queue.Empty:
        return
    get = inbox.get_nowait
    while True:
        try:
            item = get()
        except queue.Empty:
            return
        handle(item)


def direct_callback(fn: Callable[[Any], None], *, direct: bool = True) -> Any:
    """A Zenoh subscriber handler calling ``fn`` in the receiving Zenoh thread (``direct``), or in
    zenoh-python's own Python thread (``direct=False``, its default). ``fn`` must only enqueue."""
    if direct:
        try:
            return zenoh.handlers.Callback(fn, indirect=False)
        except TypeError:  # a zenoh-python without the (unstable) option: its default then
            pass
    return fn


class Inbox(Generic[T]):
    """What a process's Zenoh callbacks enqueued, for its loop to handle.

    Parameters
    ----------
    direct : bool
        Run the callbacks in the Zenoh thread (see the module docstring); default on.
    """

    def __init__(self, *, direct: bool = True) -> None:
        self.direct = direct
        self._q: queue.SimpleQueue[T] = queue.SimpleQueue()
        self.put: Callable[[T], None] = self._q.put

    def handler(self, fn: Callable[[Any], None]) -> Any:
        """The Zenoh handler for a subscriber whose callback ``fn`` enqueues into this inbox."""
        return direct_callback(fn, direct=self.direct)

    def drain(self, handle: Callable[[T], None], timeout: float) -> None:
        """:func:`drain` this inbox."""
        drain(self._q, handle, timeout)

    def qsize(self) -> int:
        return self._q.qsize()
