"""tests/waiting.py: the suite's one wait returns the condition's value, and a timeout says what it
waited for (with the logs), at once when the process it waited on has ended."""

from __future__ import annotations

import subprocess
import sys
import time

import pytest

from tests.waiting import ended, wait_for


def test_returns_the_first_truthy_value() -> None:
    looks = iter([0, None, "", 7, 8])
    assert wait_for("a value", lambda: next(looks), 5.0, interval=0.0) == 7


def test_a_timeout_names_what_was_awaited_and_the_logs() -> None:
    start = time.monotonic()
    with pytest.raises(TimeoutError, match=r"^no the answer within 0.2 s:\nthe log$"):
        wait_for("the answer", lambda: False, 0.2, logs=lambda: "the log")
    assert 0.2 <= time.monotonic() - start < 2.0


def test_an_ended_process_fails_the_wait_at_once() -> None:
    proc = subprocess.Popen([sys.executable, "-c", "raise SystemExit(3)"])
    proc.wait(timeout=30)
    start = time.monotonic()
    with pytest.raises(TimeoutError, match=r"^child ended \(3\) before its port$"):
        wait_for("its port", lambda: None, 30.0, abort=ended(proc, "child"))
    assert time.monotonic() - start < 5.0
