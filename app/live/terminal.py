"""The control core's terminal lines, written off the loop's thread.

A write to stdout blocks whenever what reads it does not: a terminal paused with Ctrl-S (XOFF),
a pipe nobody drains (64 KiB), a log shipper that hangs. The loop must never wait for that, so
it only hands a line to :class:`TerminalLines` (``say``: an append to a bounded queue) and one
thread of its own writes them. While the writer is held up the oldest lines are dropped and
counted, and the writer says how many once it can write again. A reader that went
away (EPIPE) or any other write error ends the terminal output, not the core: ``failure`` then
says why, once, for the loop to publish on the bus.

The writer writes the file descriptor itself (``os.write``), not ``sys.stdout``: a thread
blocked in ``sys.stdout.write`` holds the buffer's lock, and the interpreter's own flush at exit
would then wait for the terminal too.
"""

from __future__ import annotations

import collections
import contextlib
import io
import os
import sys
import threading

from app.wire.messages import Status

LINES_WAITING = 256  # lines, at most, waiting for the terminal; more are dropped and counted
LINE_LIMIT = 2000  # characters of one line (a status message is at most 1000)


class TerminalLines:
    """Lines for a file descriptor (stdout by default), written by a thread of its own. While
    the writer is held up, the newest ``LINES_WAITING`` lines are kept (the terminal then
    shows what the core is doing now) and the older ones dropped and counted."""

    def __init__(self, fd: int | None = None) -> None:
        self._fd = 1 if fd is None else fd
        self._lines: collections.deque[str] = collections.deque(maxlen=LINES_WAITING)
        self._dropped = 0  # lines pushed out of the queue, not yet said on the terminal
        self._lock = threading.Lock()  # the queue's and the count's; never held while writing
        self._waiting = threading.Event()  # lines are queued (or the writer is to stop)
        self._closing = False
        self._failure: str | None = None
        self._failure_said = False
        self._thread = threading.Thread(target=self._write_all, name="terminal-lines",
                                        daemon=True)
        self._thread.start()

    def say(self, line: str) -> None:
        """Queue ``line`` for the terminal; never blocks (called by the control loop)."""
        if self._failure is not None:
            return
        if len(line) > LINE_LIMIT:
            line = line[:LINE_LIMIT] + "..."
        with self._lock:
            if len(self._lines) == LINES_WAITING:
                self._dropped += 1
            self._lines.append(line)
        self._waiting.set()

    def report(self, status: Status) -> str | None:
        """A status for the terminal (``core_process.serve``'s ``report``): never blocks; the
        terminal's own trouble, once, for the bus."""
        self.say(f"{status.mode.value}: {status.message}")
        return self.failure()

    @property
    def dropped(self) -> int:
        """Lines dropped so far and not yet said on the terminal."""
        with self._lock:
            return self._dropped

    def failure(self) -> str | None:
        """Why the terminal output ended, the first time it is asked after it did; else None
        (the loop says it once on the bus)."""
        if self._failure is None or self._failure_said:
            return None
        self._failure_said = True
        return self._failure

    def close(self, timeout: float = 1.0) -> None:
        """Write what is queued, for ``timeout`` s at most (a paused terminal is not waited
        for), then stop the writer."""
        self._closing = True
        self._waiting.set()
        self._thread.join(timeout)

    def as_file(self) -> "LinesFile":
        """A text file whose whole lines go to ``say``: ``sys.stdout`` / ``sys.stderr`` of the
        core's process, so that no print or warning anywhere (numpy's, a thread's traceback)
        writes to the terminal from the loop's thread."""
        return LinesFile(self)

    def _write_all(self) -> None:
        while True:
            self._waiting.wait()
            with self._lock:
                self._waiting.clear()
                lines, dropped = list(self._lines), self._dropped
                self._lines.clear()
                self._dropped = 0
            if not lines and self._closing:
                return
            if dropped:  # said before the newest lines, which were kept
                lines.insert(0, f"({dropped} terminal line{'s' if dropped > 1 else ''} dropped: "
                                "the terminal did not take them; the bus's status has every "
                                "message)")
            try:
                self._write("".join(line + "\n" for line in lines).encode("utf-8", "replace"))
            except OSError as error:  # EPIPE, EIO, a full disk behind a redirect: stop here
                self._failure = (f"terminal output stopped ({type(error).__name__}: "
                                 f"{error.strerror or error}): the core goes on; its messages "
                                 "are on the bus")
                return

    def _write(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            view = view[os.write(self._fd, view):]


@contextlib.contextmanager
def lines_off_the_terminal():
    """Every line the process writes meanwhile, a stray warning's or a library's too, goes to
    stdout / stderr through a ``TerminalLines`` each: no thread of the process (the control
    loop, the page's, where an E-stop is pressed) waits for a paused terminal. Yields stdout's;
    at the end, what is queued is written (a second at most each) and plain files are back."""
    out, err = TerminalLines(1), TerminalLines(2)
    sys.stdout, sys.stderr = out.as_file(), err.as_file()
    try:
        yield out
    finally:
        out.close()
        err.close()
        sys.stdout, sys.stderr = sys.__stdout__, sys.__stderr__


class LinesFile(io.TextIOBase):
    """``TerminalLines`` as a writable text file: each whole line written is said; a partial
    one waits for its end (``LINE_LIMIT`` characters at most)."""

    def __init__(self, lines: TerminalLines) -> None:
        super().__init__()
        self.lines, self._partial = lines, ""

    def writable(self) -> bool:
        return True

    def write(self, text: str) -> int:
        *whole, self._partial = (self._partial + text).split("\n")
        for line in whole:
            self.lines.say(line)
        if len(self._partial) > LINE_LIMIT:
            self.lines.say(self._partial)
            self._partial = ""
        return len(text)
