"""Ctrl-C and SIGTERM for the long-running commands.

A terminal's Ctrl-C sends SIGINT to the whole foreground process group, so the child
processes (the RSI link, the simulated hardware) ignore it and are ended by their parent;
the parent stops its work through asyncio (``async with`` blocks close what they opened)
and the command prints one line and exits 130. SIGTERM is how systemd stops a service:
``vsd run`` exits 0 for it.
"""

from __future__ import annotations

import asyncio
import signal
import sys
from collections.abc import Awaitable, Callable
from typing import TypeVar

T = TypeVar("T")
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
EXIT_SIGINT = 128 + signal.SIGINT  # 130, the shells' convention
EXIT_SIGTERM = 128 + signal.SIGTERM  # 143: work that SIGTERM cut short


class Stopped:
    """Which signal asked the command to stop (``signum`` None: none did)."""

    def __init__(self) -> None:
        self.signum: int | None = None
        self.event = asyncio.Event()

    def _set(self, signum: int) -> None:
        if self.signum is None:
            self.signum = signum
        self.event.set()


def run_until_stopped(main: Callable[[asyncio.Event], Awaitable[T]]) -> tuple[int | None, T]:
    """``asyncio.run(main(stop))`` for a command that serves until stopped: SIGINT and
    SIGTERM set ``stop``. Returns the signal that came (or None) and main's result."""

    async def wrapper():
        stopped = Stopped()
        loop = asyncio.get_running_loop()
        for signum in STOP_SIGNALS:
            loop.add_signal_handler(signum, stopped._set, signum)
        try:
            result = await main(stopped.event)
            return stopped.signum, result
        finally:
            for signum in STOP_SIGNALS:
                loop.remove_signal_handler(signum)

    signum, result = asyncio.run(wrapper())
    return signum, result


def run_cancelled_by_signal(work: Awaitable[T]) -> tuple[int | None, T | None]:
    """``asyncio.run(work)`` for a command that does a job: SIGINT or SIGTERM cancels it
    (once; a second signal while it cleans up is ignored). Returns the signal (or None)
    and the result (None when a signal cut it short)."""

    async def wrapper():
        task = asyncio.current_task()
        stopped = Stopped()
        loop = asyncio.get_running_loop()

        def cancel(signum: int) -> None:
            if stopped.signum is None:
                stopped._set(signum)
                task.cancel()

        for signum in STOP_SIGNALS:
            loop.add_signal_handler(signum, cancel, signum)
        try:
            result = await work
        except asyncio.CancelledError:
            if stopped.signum is None:
                raise
            return stopped.signum, None
        finally:
            for signum in STOP_SIGNALS:
                loop.remove_signal_handler(signum)
        return stopped.signum, (None if stopped.signum is not None else result)

    return asyncio.run(wrapper())


def say_stopped(prog: str, signum: int) -> None:
    """The one line a stopped command prints."""
    name = "Ctrl-C" if signum == signal.SIGINT else signal.Signals(signum).name
    print(f"{prog}: stopped ({name})", file=sys.stderr, flush=True)
