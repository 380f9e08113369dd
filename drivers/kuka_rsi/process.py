"""The daemon's handle on the real-time link process: start it, hand it targets, read the
robot state and the counters, stop it. Nothing here blocks on the link process except
``start`` (until the socket is bound) and ``close``.

Threads of the link process (docs/protocols/kuka-rsi.md, "Threads of the link process"):
one. Its main thread does all of the link's work — receive, answer, send, publish — and is
the one that gets SCHED_FIFO. The link needs no other: numpy there is only a view of the
shared memory, never linear algebra, so the process is started with its BLAS thread pool at
one thread (``BLAS_THREADS``); without that, numpy's import alone would leave an idle
OpenBLAS worker per further core, at SCHED_OTHER. ``server.take_priority`` leaves any
thread that exists anyway at SCHED_OTHER and says so in the start notes.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import signal
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from multiprocessing.connection import Connection
from multiprocessing.process import BaseProcess

import numpy as np
import numpy.typing as npt

from drivers.kuka_rsi.server import LATENCY_RING, LAYOUT, STATE_FIELDS, LinkConfig
from drivers.kuka_rsi.shared import SharedArea

LINK_NAMES = {0: "idle", 1: "linked", 2: "lost", 3: "off"}
_JOB_AT, _POSITION_AT = STATE_FIELDS.index("job"), STATE_FIELDS.index("position")
_LINK_AT = STATE_FIELDS.index("link")
# the environment the link process starts with: no BLAS worker threads (see above)
BLAS_THREADS = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


@contextlib.contextmanager
def _child_environment(values: dict[str, str]) -> Iterator[None]:
    """``values`` in the environment while a child is spawned (it copies the environment
    then), the daemon's own environment as it was afterwards."""
    saved = {name: os.environ.get(name) for name in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value


class LinkError(RuntimeError):
    """The link process could not start (port taken, bad address, …)."""


@dataclass(frozen=True)
class LinkState:
    ipoc: int
    link: str
    last_telegram: float
    counters: dict[str, int]
    realtime: bool
    rist: tuple[float, ...]
    rsol: tuple[float, ...]
    # the axis angles A1…A6 (degrees, motor-side) of the telegram RIst is from; NaN when it
    # had none (AIPos not in the robot's SEND list)
    aipos: tuple[float, ...]
    total: tuple[float, ...]  # the correction offset the robot has been told so far
    job: float  # the robot's job request (the configured input element; NaN: none sent)
    position: float = float("nan")  # the position the job is for (NaN: none sent)
    session: int = 0  # the robot's RSI sessions so far: the number of the current one


_STOP_SIGNALS = {signal.SIGINT, signal.SIGTERM}


def _child(
    config: LinkConfig, area_name: str, conn: Connection, wake: Connection | None = None
) -> None:
    from drivers.kuka_rsi.server import open_socket, serve, take_priority

    # Ctrl-C and systemd's stop (SIGTERM to the whole cgroup) reach this process too; the
    # daemon ends it itself, after its stop, so a stop is never mistaken for a death (a
    # daemon that is gone is noticed by the parent pid changing)
    for signum in _STOP_SIGNALS:
        signal.signal(signum, signal.SIG_IGN)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, _STOP_SIGNALS)  # blocked by start()

    area = SharedArea(LAYOUT, area_name)
    try:
        realtime, notes = take_priority(config)
        try:
            sock = open_socket(config)
        except OSError as exc:
            conn.send(
                (
                    "error",
                    f"cannot bind {config.transport} {config.host}:{config.port}: "
                    f"{exc.strerror or exc}",
                )
            )
            return
        conn.send(("ready", sock.getsockname()[1], notes))
        conn.close()
        try:
            serve(config, area, sock, realtime, None if wake is None else wake.fileno())
        finally:
            sock.close()
    finally:
        area.close()


class RsiLink:
    """``wake``: the write end of a pipe (``multiprocessing.Pipe(duplex=False)[1]``) the
    link process writes a byte to whenever the robot's job or position input changes; the
    caller keeps both ends and reads the other (``job_request`` says what changed)."""

    def __init__(self, config: LinkConfig, wake: Connection | None = None):
        self.config = config
        self.wake = wake
        self.port: int | None = None
        self.notes = ""
        self._area: SharedArea | None = None
        self._process: BaseProcess | None = None
        self._stops = 0
        self._last_target = np.zeros(6)
        self._status = (-1.0, 0.0)  # status bits (−1: none), message index
        self._speed = 0.0  # approach speed of the current target (0: the rate limit)
        self._session = 0.0  # the RSI session the targets are for (0: whichever is on)

    def start(self, timeout: float = 15.0) -> RsiLink:
        context = multiprocessing.get_context("spawn")  # no inherited threads or numpy state
        self._area = SharedArea(LAYOUT)
        parent, child = context.Pipe(duplex=False)
        self._process = context.Process(
            target=_child,
            args=(self.config, self._area.name, child, self.wake),
            name="vsd-rsi",
            daemon=True,
        )
        # the stop signals stay blocked in the child until it ignores them (a Ctrl-C or a
        # systemd stop while it starts)
        old_mask = signal.pthread_sigmask(signal.SIG_BLOCK, _STOP_SIGNALS)
        try:
            with _child_environment(BLAS_THREADS):
                self._process.start()
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, old_mask)
        child.close()
        if not parent.poll(timeout):
            self.close()
            raise LinkError(f"the RSI link process did not start within {timeout} s")
        try:
            message = parent.recv()
        except EOFError:
            message = (
                "error",
                f"the RSI link process ended while starting (exit code {self._process.exitcode})",
            )
        parent.close()
        if message[0] != "ready":
            self.close()
            raise LinkError(message[1])
        self.port, self.notes = message[1], message[2]
        return self

    def __enter__(self) -> RsiLink:
        return self if self._process is not None else self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def _shared(self) -> SharedArea:
        if self._area is None:
            raise LinkError("the RSI link process is not started")
        return self._area

    @property
    def alive(self) -> bool:
        return self._process is not None and self._process.is_alive()

    @property
    def exitcode(self) -> int | None:
        """How the link process ended (negative: the signal), None while it runs."""
        return self._process.exitcode if self._process is not None else None

    def _command(self, target: Iterable[float], stamp: float, shutdown: float = 0.0) -> None:
        self._shared["command"].write(
            [*target, stamp, self._stops, shutdown, *self._status, self._speed, self._session]
        )

    def aim_at(self, session: int | None) -> None:
        """Targets from now on are for that RSI session (``LinkState.session``) only: the
        link process ignores them once the robot has started another (None: any session)."""
        self._session = 0.0 if session is None else float(session)

    def set_status(self, bits: int | None, message: int = 0) -> None:
        """Status bits for the robot's DiO and the index of a ``LinkConfig.messages`` text
        for its EStr, sent with every reply from now on (the target is unchanged)."""
        self._status = (-1.0 if bits is None else float(bits), float(message))
        self._command(self._last_target, self._shared["command"].read()[6])

    def set_target(self, target: npt.ArrayLike, speed: float | None = None) -> None:
        """The total correction offset wanted now (X Y Z A B C or A1…A6), fresh for the
        endpoint's ``stale_after`` seconds; ``speed`` (mm/s or °/s per DOF) makes the link
        process ramp there at that constant speed (training), else at the rate limit."""
        values = np.asarray(target, float)
        if values.shape != (6,) or not np.all(np.isfinite(values)):
            raise ValueError(f"a target needs six finite values, got {target!r}")
        if speed is not None and not (np.isfinite(speed) and speed > 0):
            raise ValueError(f"a ramp speed must be > 0, got {speed!r}")
        self._last_target = values
        self._speed = float(speed or 0.0)
        self._command(values, time.monotonic())

    def stop_motion(self) -> None:
        """Ramp the correction motion down to a standstill."""
        self._stops += 1
        self._command(self._last_target, time.monotonic())

    def state(self) -> LinkState:
        values = self._shared["state"].read()
        n = len(STATE_FIELDS)
        fields = dict(zip(STATE_FIELDS, values[:n], strict=True))
        flags = ("ipoc", "link", "last_telegram", "realtime", "job", "position", "session")
        counters = {k: int(v) for k, v in fields.items() if k not in flags}
        return LinkState(
            ipoc=int(fields["ipoc"]),
            link=LINK_NAMES[int(fields["link"])],
            last_telegram=float(fields["last_telegram"]),
            counters=counters,
            realtime=bool(fields["realtime"]),
            rist=tuple(values[n : n + 6]),
            rsol=tuple(values[n + 6 : n + 12]),
            aipos=tuple(values[n + 18 : n + 24]),
            total=tuple(values[n + 12 : n + 18]),
            job=float(fields["job"]),
            position=float(fields["position"]),
            session=int(fields["session"]),
        )

    def job_request(self) -> tuple[float, float]:
        """(job, position) as the robot sends them (NaN: none), without the rest of the
        state: the daemon's loop looks at them 100 times a second."""
        values = self._shared["state"].read()
        return float(values[_JOB_AT]), float(values[_POSITION_AT])

    def link_state(self) -> str:
        """``LinkState.link`` ("idle", "linked", "lost", "off") without the rest of the state:
        the daemon's health log asks ten times a second."""
        return LINK_NAMES[int(self._shared["state"].read()[_LINK_AT])]

    def latencies(self) -> np.ndarray:
        """Reply latencies (s) of up to the last 65,536 telegrams, oldest first."""
        return np.asarray(self._ring("latency") / 1e6)

    def arrivals(self) -> np.ndarray:
        """Receive times (monotonic s) of up to the last 65,536 telegrams, oldest first."""
        return self._ring("arrival")

    def _ring(self, key: str) -> np.ndarray:
        count = self.state().counters["latency_count"]
        ring = self._shared.raw(key)
        if count <= LATENCY_RING:
            return ring[:count].copy()
        start = count % LATENCY_RING
        return np.concatenate([ring[start:], ring[:start]])

    def close(self, timeout: float = 2.0) -> None:
        if self._process is not None:
            if self._area is not None and self._process.is_alive():
                self._command(self._last_target, 0.0, shutdown=1.0)
            self._process.join(timeout)
            if self._process.is_alive():
                self._process.kill()  # it ignores SIGTERM
                self._process.join(timeout)
            self._process = None
        if self._area is not None:
            self._area.close()
            self._area = None
