"""The core's terminal lines: written off the loop's thread, never blocking it."""

import os
import threading

from app.live.terminal import LINES_WAITING, TerminalLines
from processes import wait_for


def test_saying_never_blocks_on_a_pipe_nobody_reads_and_the_newest_lines_are_kept():
    read_end, write_end = os.pipe()
    terminal = TerminalLines(write_end)
    try:
        said = threading.Event()

        def say_many():  # far more than a 64 KiB pipe holds
            for k in range(20_000):
                terminal.say(f"line {k} " + "x" * 100)
            said.set()
        threading.Thread(target=say_many, daemon=True).start()
        wait_for(said.is_set, timeout=120.0, what="20 000 lines said")  # (the pipe is full)
        assert terminal.dropped > 0
        os.set_blocking(read_end, False)
        chunks = []
        wait_for(lambda: chunks.append(_read(read_end)) or b"line 19999 " in b"".join(chunks),
                 timeout=120.0, what="the newest line, once the pipe is read")
        text = b"".join(chunks).decode()
        assert "terminal lines dropped: the terminal did not take them" in text
        # what the full queue kept is the newest lines, in order
        tail = [line.split()[1] for line in text.splitlines() if line.startswith("line ")]
        assert tail[-LINES_WAITING:] == [str(k) for k in range(20_000 - LINES_WAITING, 20_000)]
    finally:
        terminal.close()
        os.close(read_end)
        os.close(write_end)


def _read(fd: int) -> bytes:
    try:
        return os.read(fd, 1 << 20)
    except BlockingIOError:
        return b""


def test_a_reader_gone_ends_the_output_and_is_said_once():
    read_end, write_end = os.pipe()
    os.close(read_end)
    terminal = TerminalLines(write_end)
    try:
        terminal.say("first")
        failures = []
        wait_for(lambda: failures.append(terminal.failure()) or any(failures), timeout=60.0,
                 what="the failure")
        failure = next(f for f in failures if f)
        assert failure.startswith("terminal output stopped (BrokenPipeError")
        assert terminal.failure() is None  # once
        terminal.say("after")  # (nothing to write to: dropped at once, no error)
    finally:
        terminal.close()
        os.close(write_end)


def test_a_long_line_is_cut():
    read_end, write_end = os.pipe()
    terminal = TerminalLines(write_end)
    try:
        terminal.say("y" * 100_000)
        terminal.close()
        assert len(os.read(read_end, 1 << 20)) < 2100
    finally:
        os.close(read_end)
        os.close(write_end)
