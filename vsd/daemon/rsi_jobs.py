"""The daemon's side of the RSI link, in cell terms: the robot's pose and when it was
measured, its job request, the correction target, and the status the robot sees.

The job handshake (the KRL program in ``vsd export-robot-config`` speaks it):
  robot → daemon   the configured input element (default Tech.C11): 0 nothing,
                   1 train, 2 correct, 3 nominal (the re-teach of s0 after a sensor
                   swap, vsd.daemon.reteach); held until the daemon reports the end; with
                   it ``position_input`` (default Tech.C12): the position's number (0 or
                   none: the first; a number the cell has none for fails the job)
  daemon → robot   DiO bits READY (a model exists), BUSY (a job runs), DONE, FAILED;
                   EStr "vsd: <state>" once per change
The program sets the job, waits for DONE or FAILED, then sets 0; the daemon clears DONE
and FAILED when it sees the 0. While DONE or FAILED is set every reply also carries
``<Stop>1</Stop>`` (``exit_movecorr``), which ends the robot's RSI_MOVECORR.

The link process is supervised: when it dies (a crash, SIGKILL, the OOM killer) it is
counted (``restarts``), logged once, and started again on the same port after a back-off
that is never shorter than the robot's Timeout — by then the robot has broken RSI off, so
the new process's zero offset is the robot's too (in absolute mode a shorter gap would make
the robot jump back). Meanwhile nothing answers the robot (it stops RSI on its own), the
link counts as silent (``silent_for`` is infinite) so a running job fails with
``down_reason``, and the cell's fault recovery waits for the link to be back.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import multiprocessing
import os
import socket
import time
from multiprocessing.connection import Connection

import numpy as np
import numpy.typing as npt
import structlog

from drivers.kuka_rsi.endpoint import EndpointConfig
from drivers.kuka_rsi.process import LinkState, RsiLink
from drivers.kuka_rsi.server import LinkConfig
from vsd.config import ControlConfig, RsiLinkConfig
from vsd.daemon.states import STATES
from vsd.daemon.supervise import Backoff, Watcher

log = structlog.get_logger("vsd")

READY, BUSY, DONE, FAILED = 1, 2, 4, 8
JOBS = {1: "train", 2: "correct", 3: "nominal"}
MESSAGES = tuple(f"vsd: {state}" for state in STATES)


def limits(
    control: ControlConfig, key: str, default: tuple[float, ...] | None = None
) -> tuple[float, ...]:
    """The envelope or the rate for all six DOFs (the config's defaults filled in)."""
    return control.limits(key)  # type: ignore[arg-type]


def movecorr_stop(rsi: RsiLinkConfig) -> bool:
    """Send <Stop> at a job's end? KR C4/C5 (UDP) only: the exported KR C2 program waits for
    the status bits instead of running RSI_MOVECORR."""
    return rsi.exit_movecorr and rsi.transport == "udp"


def bind_address(rsi: RsiLinkConfig) -> str:
    """Where the RSI socket listens: ``pc_address`` (the PC's address on the robot network,
    what the robot sends to), else a ``host`` the YAML sets, else the address this PC
    reaches the robot from (the kernel's route to ``robot_address``): every interface
    (``host``'s default 0.0.0.0) only when there is no route to the robot at all."""
    if rsi.pc_address:
        return rsi.pc_address
    if "host" in rsi.model_fields_set:
        return rsi.host
    try:
        return address_towards(rsi.robot_address)
    except OSError as exc:
        log.warning(
            "no route to the robot: the RSI link listens on every interface",
            robot_address=rsi.robot_address,
            error=str(exc),
        )
        return rsi.host


def address_towards(address: str) -> str:
    """This PC's address on the way to ``address`` (a UDP connect sends nothing)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.connect((address, 9))  # any port: only the route is looked up
        return str(probe.getsockname()[0])


def link_config(rsi: RsiLinkConfig, control: ControlConfig, port: int | None = None) -> LinkConfig:
    """The link process's settings from the cell YAML's ``robot.rsi`` and ``control``."""
    endpoint = EndpointConfig(
        cycle=rsi.cycle,
        mode=rsi.mode,
        sentype=rsi.sentype,
        element=rsi.element,
        envelope=control.limits("envelope"),
        rate=control.limits("rate"),
        stale_after=max(control.target_timeout, 2 * rsi.cycle),
        session_gap_cycles=rsi.timeout_cycles,
        stop_bits=DONE | FAILED if movecorr_stop(rsi) else 0,
        end_bits=DONE | FAILED,
        ready_bits=READY,  # the exported program asks for correct or nominal after READY
    )
    return LinkConfig(
        transport=rsi.transport,
        host=bind_address(rsi),
        port=rsi.port if port is None else port,
        robot_address=rsi.robot_address,
        endpoint=endpoint,
        realtime_priority=rsi.realtime_priority,
        cpu=rsi.cpu,
        job_input=rsi.job_input,
        position_input=rsi.position_input,
        messages=MESSAGES,
    )


@dataclasses.dataclass(frozen=True)
class JobRequest:
    """The robot's job and position inputs as sent (NaN: none)."""

    value: float
    position_value: float

    @property
    def job(self) -> str | None:
        if not math.isfinite(self.value):
            return None
        return JOBS.get(round(self.value))

    @property
    def position(self) -> int | None:
        """The position number sent with the job (None: none sent, or 0)."""
        value = self.position_value
        return round(value) if math.isfinite(value) and round(value) != 0 else None

    @property
    def cleared(self) -> bool:
        return not math.isfinite(self.value) or round(self.value) == 0


class RsiRobot:
    def __init__(self, config: LinkConfig):
        self.config = config
        self.kind = f"rsi-{config.transport}"
        self.link = RsiLink(config)
        self.target = np.zeros(6)
        self.speed: float | None = None
        self._status: tuple[int, str] | None = (0, "")
        self._restarting = ""  # the supervisor's note while it restarts the process
        self._started = False
        self._session: int | None = None  # the RSI session the running job began in
        self._retired: list[RsiLink] = []  # dead links, closed one restart later
        # the link processes' wake-up pipe (read end, write end), one for all restarts:
        # a byte comes whenever the robot's job or position input changes
        self._wakeups: tuple[Connection, Connection] | None = None
        gap = config.endpoint.session_gap_cycles * config.endpoint.cycle
        self.watcher = Watcher(
            "vsd-rsi-supervisor",
            lambda: self.link.alive,
            self._restart,
            Backoff(first=max(gap, 0.1) * 1.25),
            clock=time.monotonic,
            on_death=self._died,
        )

    @property
    def down_reason(self) -> str:
        """Why the link process is not running ("" while it runs): known at once, before
        the supervisor has noticed the death."""
        if self._started and not self.link.alive:
            code = self.link.exitcode
            return self._restarting or f"the RSI link process died (exit code {code})"
        if self.session_left():
            return "the robot started a new RSI session during the job (its program left it)"
        return ""

    @property
    def restarts(self) -> int:
        """How often the link process was started again after it died."""
        return self.watcher.restarts

    def start(self) -> RsiRobot:
        self._wakeups = multiprocessing.Pipe(duplex=False)
        os.set_blocking(self._wakeups[0].fileno(), False)
        self.link.wake = self._wakeups[1]
        self.link.start()
        self._started = True
        self.watcher.start()
        return self

    def close(self) -> None:
        self._started = False
        self.watcher.stop()
        self.link.close()
        for old in self._retired:
            old.close()
        self._retired.clear()
        if self._wakeups is not None:
            for end in self._wakeups:
                end.close()
            self._wakeups = None

    @property
    def wakeups(self) -> int | None:
        """The descriptor that turns readable when the robot's job request changed (None
        before ``start``); ``woken`` empties it."""
        return None if self._wakeups is None else self._wakeups[0].fileno()

    def woken(self) -> None:
        """Take the wake-ups that came (the request itself is in the link's state)."""
        if self._wakeups is not None:
            with contextlib.suppress(BlockingIOError):
                while os.read(self._wakeups[0].fileno(), 4096):
                    pass

    def _died(self, delay: float) -> None:
        code = self.link.exitcode
        self._restarting = (
            f"the RSI link process died (exit code {code}); restarting it in {delay:.1f} s"
        )
        log.error(
            "robot link process died", exit_code=code, restarts=self.restarts, retry_in_s=delay
        )

    def _restart(self) -> None:
        """A new link process on the port the robot sends to; the dead one's shared memory
        stays open until the next restart (a reader may still hold it)."""
        wake = None if self._wakeups is None else self._wakeups[1]
        fresh = RsiLink(
            dataclasses.replace(self.config, port=self.port or self.config.port), wake
        ).start()
        for old in self._retired:
            old.close()
        self._retired = [self.link]
        self.target, self.speed = np.zeros(6), None  # the new process starts from zero
        self._status = None  # tell the new process the status again
        self.link = fresh
        self._restarting = ""
        log.warning("robot link process restarted", port=fresh.port, restarts=self.restarts + 1)

    @property
    def port(self) -> int | None:
        return self.link.port

    # what the robot tells us ---------------------------------------------------------------
    def state(self) -> LinkState:
        return self.link.state()

    @property
    def linked(self) -> bool:
        return self.link.alive and self.link.link_state() == "linked"

    @property
    def resting(self) -> bool:
        """The robot ended RSI after a job's Stop (the program's RSI_OFF between jobs)."""
        return self.link.alive and self.link.link_state() == "off"

    def silent_for(self) -> float:
        """Seconds since the last telegram (inf: none yet, the link process is gone, or the
        running job's RSI session is over — ``down_reason`` then says why)."""
        if not self.link.alive:
            return float("inf")
        state = self.link.state()  # once: every look of a job asks
        if self._left(state):
            return float("inf")
        last = state.last_telegram
        return time.monotonic() - last if last > 0 else float("inf")

    def pose(self) -> tuple[float, np.ndarray, int]:
        """(when the telegram arrived, RIst, IPOC): the pose and its instant, together."""
        state = self.link.state()
        return state.last_telegram, np.array(state.rist), state.ipoc

    def pose_and_axes(self) -> tuple[float, np.ndarray, np.ndarray, int]:
        """(when the telegram arrived, RIst, AIPos, IPOC) from one read of the link's state:
        the pose and the axis angles are always of the same telegram (AIPos NaN: the robot
        does not send it)."""
        state = self.link.state()
        return state.last_telegram, np.array(state.rist), np.array(state.aipos), state.ipoc

    def request(self) -> JobRequest:
        """What the robot's job inputs say now, from one read of the link's state."""
        return JobRequest(*self.link.job_request())

    def job(self) -> str | None:
        return self.request().job

    def position(self) -> int | None:
        """The position number the robot sends with its job (None: none sent, or 0)."""
        return self.request().position

    def job_cleared(self) -> bool:
        return self.request().cleared

    # what we tell the robot --------------------------------------------------------------
    def move_to(self, target: npt.ArrayLike, speed: float | None = None) -> None:
        """The total correction wanted now (fresh for the endpoint's ``stale_after``);
        with ``speed`` the link ramps there at that constant speed (training)."""
        self.target = np.asarray(target, float).copy()
        self.speed = speed
        self.link.set_target(self.target, speed)

    def hold(self) -> None:
        """Keep the current target fresh (the endpoint stops motion when it goes stale)."""
        self.link.set_target(self.target, self.speed)

    def stop(self) -> None:
        self.link.stop_motion()

    def resync(self) -> None:
        """After the link came back: continue from what the robot was actually told (a new
        RSI session starts from zero offset), never jump to an old target."""
        self.target = np.array(self.link.state().total[:6], float)

    def begin_job(self) -> None:
        """A job begins in the robot's current RSI session and ends with it: its targets
        are for this session only (the link process ignores them in a later one), and a
        new session fails the job (``silent_for``, ``down_reason``) — the program that
        started it has left it. It starts from what the robot has been told."""
        state = self.link.state()
        self.target = np.array(state.total[:6], float)
        self._session = state.session
        self.link.aim_at(state.session)

    def end_job(self) -> None:
        if self._session is not None and self.link.alive:
            self.link.aim_at(None)
        self._session = None

    def session_left(self) -> bool:
        """The running job's RSI session is over (the robot started another)."""
        if self._session is None or not self.link.alive:
            return False  # no job runs, or no link to ask
        return self._left(self.link.state())

    def _left(self, state: LinkState) -> bool:
        """Does this link state show another RSI session than the running job's?"""
        return self._session is not None and state.session != self._session

    def report(self, bits: int, state: str) -> None:
        if (bits, state) != self._status:
            self._status = (bits, state)
            self.link.set_status(bits, STATES.index(state) + 1)

    def told_all(self) -> bool:
        """The robot has been told the whole target (it may still be moving there)."""
        total = np.array(self.link.state().total[:6])
        return bool(np.abs(total - self.target).max() < 1e-6)
