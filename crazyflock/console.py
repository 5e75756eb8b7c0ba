"""The operator's console (stdout). A closed stdout -- `crazyflock fly ... | head`, a terminal
that went away -- must never end a flight or print a traceback: what is lost is only the echo
(every event is also in the flight log)."""

from __future__ import annotations

import os
import sys


def say(line: str) -> None:
    """Print one line now; silent from the first write that finds stdout closed."""
    try:
        print(line, flush=True)
    except (BrokenPipeError, ValueError):      # ValueError: stdout itself was closed
        silence_stdout()


def silence_stdout() -> None:
    """Point stdout's file descriptor at /dev/null, so that later prints and the interpreter's
    flush at exit succeed (Python's own advice for SIGPIPE-less pipelines)."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError):
        sys.stdout = open(os.devnull, "w")     # noqa: SIM115 -- lives as long as the process
