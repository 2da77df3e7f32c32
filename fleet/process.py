"""A child process of the fleet launcher: started with its log file, stopped in escalating steps.

Children run in their own process group, so a Ctrl-C on the terminal reaches the launcher only and
the launcher stops them in order (simulator first). Each learns the launcher's pid from
``SHOAL_LAUNCHER_PID`` and dies with it (:func:`common.shutdown.stop_on_signals`).
"""

from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path
from typing import IO

from common.shutdown import LAUNCHER_ENV

#: s a child gets after SIGINT, then after SIGTERM, before the next signal.
STOP_GRACE_S = 5.0


def describe_exit(code: int) -> str:
    """``exit status 1`` or ``killed by SIGKILL``."""
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit status {code}"


class Child:
    """One subprocess and its log (appended to, so a restarted child keeps its predecessor's lines)."""

    def __init__(self, name: str, cmd: list[str], log_path: Path, *, start: bool = True) -> None:
        self.name = name
        self.cmd = cmd
        self.log_path = log_path
        self.starts = 0
        self.proc: subprocess.Popen[bytes] | None = None
        self._log: IO[bytes] | None = None
        if start:
            self.start()

    def start(self) -> None:
        """Start (or start again) the command."""
        self.close_log()
        self._log = open(self.log_path, "ab")  # noqa: SIM115 -- closed by close_log()
        env = dict(os.environ, PYTHONUNBUFFERED="1", **{LAUNCHER_ENV: str(os.getpid())})
        self.proc = subprocess.Popen(self.cmd, stdout=self._log, stderr=subprocess.STDOUT, env=env,
                                     stdin=subprocess.DEVNULL, process_group=0)
        self.starts += 1

    @property
    def pid(self) -> int:
        assert self.proc is not None  # started in __init__
        return self.proc.pid

    def poll(self) -> int | None:
        return None if self.proc is None else self.proc.poll()

    def signal(self, sig: int) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(sig)

    def wait(self, timeout: float) -> int | None:
        if self.proc is None:
            return None
        try:
            return self.proc.wait(timeout=max(timeout, 0.0))
        except subprocess.TimeoutExpired:
            return None

    def close_log(self) -> None:
        if self._log is not None:
            self._log.close()
            self._log = None


def stop_all(children: list[Child], grace: float = STOP_GRACE_S) -> dict[str, int]:
    """SIGINT, then SIGTERM after ``grace`` s, then SIGKILL after ``grace`` s more, to every child
    still running; returns each child's exit code and closes the logs."""
    for sig in (signal.SIGINT, signal.SIGTERM):
        for c in children:
            c.signal(sig)
        deadline = time.monotonic() + grace
        for c in children:
            c.wait(deadline - time.monotonic())
        if all(c.poll() is not None for c in children):
            break
    codes = {}
    for c in children:
        if c.poll() is None and c.proc is not None:
            c.proc.kill()
        codes[c.name] = c.proc.wait() if c.proc is not None else 0
        c.close_log()
    return codes
