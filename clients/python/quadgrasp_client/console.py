"""What every quadgrasp command does at its edge: ``grasp-client``, and the service's
``grasp-plan``, ``grasp-service``, ``grasp-replay`` and ``grasp-calibrate`` (which depend on
this distribution)."""

from __future__ import annotations

import functools
import os
import select
import signal
import sys
from collections.abc import Callable
from typing import ParamSpec

P = ParamSpec("P")

# The exit status of a Unix tool killed by SIGPIPE (a shell reports 128 + the signal).
EXIT_STDOUT_CLOSED = 128 + int(signal.SIGPIPE) if hasattr(signal, "SIGPIPE") else 1


def quiet_when_stdout_closes(main: Callable[P, int]) -> Callable[P, int]:
    """Wrap a command's ``main`` so that output to a reader that has gone
    (``grasp-plan part.png --json | head -c 100``) ends it with :data:`EXIT_STDOUT_CLOSED`, as
    a Unix tool stops, instead of a BrokenPipeError traceback. A broken pipe while standard
    output is fine (a socket's, a child process's pipe) is raised as before; where standard
    output cannot be polled (Windows), every one is.

    Parameters
    ----------
    main : callable
        The entry point, returning the exit code.

    Returns
    -------
    callable
        ``main``, flushing standard output before it returns (so that a closed pipe shows
        here, not at interpreter exit).
    """

    @functools.wraps(main)
    def run(*args: P.args, **kwargs: P.kwargs) -> int:
        try:
            code = main(*args, **kwargs)
            if sys.stdout is None:
                # Started with standard output closed (``>&-``): Python's print() wrote
                # nothing, and said nothing; as a reader gone from the start.
                return EXIT_STDOUT_CLOSED
            sys.stdout.flush()
        except BrokenPipeError:
            if not stdout_closed():
                raise
            # Python flushes standard output again at exit: send what is left to /dev/null.
            devnull = os.open(os.devnull, os.O_WRONLY)
            try:
                os.dup2(devnull, sys.stdout.fileno())
            finally:
                os.close(devnull)
            return EXIT_STDOUT_CLOSED
        return code

    return run


def stdout_closed() -> bool:
    """Whether standard output is a pipe or socket whose reader has gone (poll reports an
    error on it; False where there is no poll, on Windows)."""
    try:
        fd = sys.stdout.fileno()
    except (AttributeError, ValueError, OSError):  # replaced (tests) or closed
        return False
    if not hasattr(select, "poll"):
        return False
    poller = select.poll()
    poller.register(fd, select.POLLOUT)
    return any(events & (select.POLLERR | select.POLLHUP) for _, events in poller.poll(0))
