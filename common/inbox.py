"""The one way Shoal's processes read what their Zenoh callbacks enqueued (callbacks only enqueue).

A process owns one :class:`Inbox`. Its Zenoh callbacks put ``(kind, key, value)`` items into it and
return; the process's loop takes them out with :meth:`Inbox.drain` and owns all state.

What a message costs on its way from the socket to the loop is most of a tick's CPU time (the
README's fleet benchmarks), so the inbox keeps that way short:

* the queue is a :class:`queue.SimpleQueue` (C, lock-free put, never blocks the callback);
* :meth:`Inbox.handler` runs the callback *directly* in the Zenoh thread that received the sample
  (``zenoh.handlers.Callback(..., indirect=False)``) instead of zenoh-python's default, which hands
  every sample to a Python thread of its own first: one thread wake-up (and GIL hand-over) less per
  message. The callback only copies the payload and enqueues, so it holds the GIL briefly;
* such a Zenoh thread gets a Python thread state the first time it runs a callback and keeps it
  (:func:`keep_thread_state`). Without that, CPython creates and destroys one around every callback
  of a thread it does not know, an ``mmap`` and a ``munmap`` per message -- and a ``munmap`` of a
  multi-threaded process is a TLB shoot-down on every core: a quarter of a message's CPU time;
* a message the loop does not need at once is put "quietly" (:meth:`Inbox.put_quiet`): queued in
  order with the rest, but it does not wake the loop (a vehicle's Clock, needed only if bundles
  stop; the realtime simulator's commands, taken at its next tick).
"""

from __future__ import annotations

import collections
import contextlib
import ctypes
import queue
import threading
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


_kept: set[int] = set()  # threads whose Python thread state is kept
_kept_lock = threading.Lock()


def keep_thread_state() -> None:
    """Keep the calling thread's Python thread state for the life of the thread.

    Call it from a callback running in a thread Python did not start (it holds the GIL there): it
    takes one more reference on the thread state (``PyGILState_Ensure``, never released), so the
    state outlives the callback. Once per thread; cheap after that.
    """
    ident = threading.get_ident()
    if ident in _kept:
        return
    with _kept_lock:
        if ident not in _kept:
            ctypes.pythonapi.PyGILState_Ensure()
            _kept.add(ident)


def direct_callback(fn: Callable[[Any], None], *, direct: bool = True) -> Any:
    """A Zenoh subscriber handler calling ``fn`` in the receiving Zenoh thread (``direct``), or in
    zenoh-python's own Python thread (``direct=False``, its default). ``fn`` must only enqueue."""
    if not direct:
        return fn
    kept = _kept

    def callback(arg: Any) -> None:
        if threading.get_ident() not in kept:
            keep_thread_state()
        fn(arg)

    try:
        return zenoh.handlers.Callback(callback, indirect=False)
    except TypeError:  # a zenoh-python without the (unstable) option: its default then
        return fn


class Inbox(Generic[T]):
    """What a process's Zenoh callbacks enqueued, for its loop to handle, in arrival order.

    Items wait in a deque; the loop sleeps on a doorbell (a :class:`queue.SimpleQueue` of tokens)
    that :meth:`put` rings and :meth:`put_quiet` does not.
    Either way no item overtakes another. Any thread may put (a Zenoh callback, a socket reader).

    Parameters
    ----------
    direct : bool
        Run the Zenoh callbacks in the Zenoh thread (see the module docstring); default on.
    """

    def __init__(self, *, direct: bool = True) -> None:
        self.direct = direct
        self._items: collections.deque[T] = collections.deque()
        self._bell: queue.SimpleQueue[None] = queue.SimpleQueue()

    def put(self, item: T) -> None:
        """Queue ``item`` and wake the loop."""
        self._items.append(item)
        self._bell.put(None)

    def put_quiet(self, item: T) -> None:
        """Queue ``item`` without waking the loop: it is handled with whatever wakes it next."""
        self._items.append(item)

    def handler(self, fn: Callable[[Any], None]) -> Any:
        """The Zenoh handler for a subscriber whose callback ``fn`` enqueues into this inbox."""
        return direct_callback(fn, direct=self.direct)

    def drain(self, handle: Callable[[T], None], timeout: float) -> None:
        """Handle every queued item; if there is none, wait up to ``timeout`` s for a wake-up first
        (an item put quietly meanwhile waits for the next one)."""
        items, bell = self._items, self._bell
        if not items and timeout > 0.0:
            with contextlib.suppress(queue.Empty):
                bell.get(timeout=timeout)
        while True:  # the tokens of what is handled below, and of anything older
            try:
                bell.get_nowait()
            except queue.Empty:
                break
        pop = items.popleft
        while items:
            handle(pop())

    def qsize(self) -> int:
        return len(self._items)
