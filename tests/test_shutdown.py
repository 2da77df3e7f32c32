"""How a process stops: signals set the stop event from outside the signal handler, so a burst of
them landing while the main thread is inside that event's lock cannot deadlock it."""

from __future__ import annotations

import os
import signal
import subprocess
import sys

from common.shutdown import stopped_by_signals

_CHILD = """
import sys
from common.shutdown import stop_on_signals
stop = stop_on_signals()
print("ready", flush=True)
while not stop.wait(0.0001):  # the main thread in and out of the event's lock all the time
    stop.is_set()
print("stopped", flush=True)
sys.stdin.read()  # until the parent has sent every signal: none may land in the interpreter's exit
"""


def test_a_burst_of_signals_stops_the_process_once_and_cleanly() -> None:
    with subprocess.Popen([sys.executable, "-c", _CHILD], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                          text=True, env={**os.environ, "PYTHONPATH": os.getcwd()}) as child:
        try:
            assert child.stdin is not None and child.stdout is not None
            assert child.stdout.readline().strip() == "ready"
            for k in range(200):
                child.send_signal(signal.SIGTERM if k % 2 else signal.SIGINT)
            assert child.stdout.readline().strip() == "stopped"
            child.stdin.close()
            assert child.wait(timeout=20) == 0
            assert child.stdout.read() == ""  # stopped once
        finally:
            if child.poll() is None:
                child.kill()


def test_a_block_stopped_by_signals_gives_the_handlers_back() -> None:
    # shoal-gcs watch and shoal-fleet run in-process (tests, a user's script): after them, Ctrl-C is
    # the caller's again.
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with stopped_by_signals() as stop:
            assert signal.getsignal(signal.SIGINT) is not signal.default_int_handler
            os.kill(os.getpid(), signal.SIGINT)
            assert stop.wait(10.0)  # set by the watcher thread, no KeyboardInterrupt raised here
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    finally:
        signal.signal(signal.SIGINT, previous)
