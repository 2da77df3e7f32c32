"""What Shoal's command lines share: a parser whose errors are one line, and its number types.

A bad flag is reported as ``PROG: error: ...`` on one line with exit status 2 by every command;
the parser raises :class:`UsageError` instead of printing its usage and exiting, so a ``main``
stays testable in-process.
"""

from __future__ import annotations

import argparse
import math
import os
from collections.abc import Callable
from pathlib import Path
from typing import NoReturn, TypeVar

N = TypeVar("N", int, float)


class UsageError(Exception):
    """A bad command line; reported as one line, exit status 2."""


class Parser(argparse.ArgumentParser):
    """argparse that raises :class:`UsageError` instead of printing usage and exiting."""

    def error(self, message: str) -> NoReturn:
        raise UsageError(message)


def _number(kind: Callable[[str], N], text: str, what: str) -> N:
    try:
        val = kind(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be {what}, got {text!r}") from None
    if not math.isfinite(val):
        raise argparse.ArgumentTypeError(f"must be {what}, got {text!r}")
    return val


def finite(text: str) -> float:
    """An argparse type: any finite number (a coordinate, a parameter value)."""
    return _number(float, text, "a finite number")


def positive(kind: Callable[[str], N]) -> Callable[[str], N]:
    """An argparse type: a finite number > 0 of ``kind`` (``int`` or ``float``)."""

    def parse(text: str) -> N:
        val = _number(kind, text, "a number > 0")
        if val <= 0:
            raise argparse.ArgumentTypeError(f"must be > 0, got {text!r}")
        return val
    return parse


def seconds(text: str) -> float:
    """An argparse type: a wall-time duration in seconds, a finite number >= 0."""
    val = _number(float, text, "a finite number of seconds >= 0")
    if val < 0:
        raise argparse.ArgumentTypeError(f"must be a finite number of seconds >= 0, got {text!r}")
    return val


def _whole(text: str, lo: int, hi: float, what: str) -> int:
    val = _number(int, text, what)
    if not lo <= val <= hi:
        raise argparse.ArgumentTypeError(f"must be {what}, got {text!r}")
    return val


def seed(text: str) -> int:
    """An argparse type: a seed for numpy's generators, a whole number >= 0."""
    return _whole(text, 0, math.inf, "a whole number >= 0")


def port_base(text: str) -> int:
    """An argparse type: a UDP port base, 0 .. 65535 (the ports are base + vehicle id)."""
    return _whole(text, 0, 65535, "a port number 0..65535")


def directory(text: str) -> Path:
    """An argparse type: a directory to write into -- one that exists, or one that can be made in
    its nearest existing parent (checked here; made when the run starts)."""
    path = Path(text)
    probe = path
    while not probe.exists() and probe.parent != probe:
        probe = probe.parent
    if not probe.is_dir():
        raise argparse.ArgumentTypeError(f"{probe} is not a directory")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise argparse.ArgumentTypeError(f"{probe} is not writable")
    return path
