"""A child process of the fleet launcher: started with its log file, stopped in escalating steps.

Children run in their own process group, so a Ctrl-C on the terminal reaches the launcher only and
the launcher stops them in order (simulator first). Each learns the launcher's pid from
``SHOAL_LAUNCHER_PID`` and dies with it (:func:`common.shutdown.stop_on_signals`).

A process a person started again by hand, with the manifest's command, after the launcher's own had
died, is adopted (:meth:`Child.adopt`): watched and stopped by its pid like a child, though its exit
status is not ours to read, its output goes where that person sent it, and it does not die with the
launcher.
"""

from __future__ import annotations

import contextlib
import os
import select
import signal
import subprocess
import threading
import time
from pathlib import Path
from typing import IO

from common.shutdown import LAUNCHER_ENV

#: s a child gets after SIGINT, then after SIGTERM, before the next signal.
STOP_GRACE_S = 5.0


#: The "exit code" of an adopted process that ended: not our child, its status is unknown.
EXIT_UNKNOWN = 256


def describe_exit(code: int) -> str:
    """``exit status 1`` or ``killed by SIGKILL``."""
    if code == EXIT_UNKNOWN:
        return "exit status unknown (started by hand, not the launcher's child)"
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit status {code}"


class Adopted:
    """A process that is not our child, with the part of :class:`subprocess.Popen`'s interface a
    :class:`Child` uses. Held by a pidfd where Linux has them, so that a pid reused after the process
    ended is never signalled; else by its pid. Ended means gone, or a zombie its own parent has not
    reaped yet; its exit status is :data:`EXIT_UNKNOWN`."""

    def __init__(self, pid: int) -> None:
        self.pid = pid
        self.returncode: int | None = None
        self._fd: int | None = None
        with contextlib.suppress(AttributeError, OSError):
            self._fd = os.pidfd_open(pid)

    def poll(self) -> int | None:
        if self.returncode is None:
            gone = (select.select([self._fd], [], [], 0.0)[0] != [] if self._fd is not None
                    else not running(self.pid))  # a pidfd is readable once its process has ended
            if gone:
                self.returncode = EXIT_UNKNOWN
                self.close()
        return self.returncode

    def send_signal(self, sig: int) -> None:
        if self.poll() is not None:
            return
        try:
            if self._fd is not None:
                signal.pidfd_send_signal(self._fd, sig)
            else:
                os.kill(self.pid, sig)
        except (ProcessLookupError, PermissionError):  # gone (its pid may name another user's now)
            self.returncode = EXIT_UNKNOWN

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)

    def wait(self, timeout: float | None = None) -> int:
        deadline = None if timeout is None else time.monotonic() + timeout
        pause = threading.Event()
        while (code := self.poll()) is None:
            if deadline is not None and time.monotonic() >= deadline:
                raise subprocess.TimeoutExpired(f"pid {self.pid}", timeout or 0.0)
            pause.wait(0.02)  # no child to wait on: look again, 50 times a second
        return code

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


def running(pid: int) -> bool:
    """Whether process ``pid`` exists and is not a zombie."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return False


def command_line(pid: int) -> list[str] | None:
    """The argv of process ``pid`` on this host, or None if there is none we may read."""
    try:
        raw = Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return None
    return [a.decode(errors="replace") for a in raw.split(b"\0")[:-1]] or None


def last_line(path: Path, limit: int = 200) -> str:
    """The last non-empty line of the log at ``path`` (at most ``limit`` characters; "" if none):
    what a process that exited with an error said last, usually why."""
    try:
        with open(path, "rb") as fh:
            fh.seek(0, os.SEEK_END)
            fh.seek(max(fh.tell() - 4096, 0))
            lines = [ln.strip() for ln in fh.read().decode(errors="replace").splitlines() if ln.strip()]
    except OSError:
        return ""
    text = lines[-1] if lines else ""
    return text if len(text) <= limit else text[:limit - 3] + "..."


class Child:
    """One subprocess and its log (appended to, so a restarted child keeps its predecessor's lines)."""

    def __init__(self, name: str, cmd: list[str], log_path: Path, *, start: bool = True) -> None:
        self.name = name
        self.cmd = cmd
        self.log_path = log_path
        self.starts = 0
        self.proc: subprocess.Popen[bytes] | Adopted | None = None
        self._log: IO[bytes] | None = None
        if start:
            self.start()

    @property
    def adopted(self) -> bool:
        return isinstance(self.proc, Adopted)

    def adopt(self, proc: Adopted) -> None:
        """Watch and stop ``proc``, started by someone else with this child's command."""
        self.close_log()
        self.proc = proc
        self.starts += 1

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
