"""The 3964R link: the serial line (``drivers.serial3964.Link3964``) and the jobs the robot
program drives over it (``vsd.daemon.serial_jobs.SerialJobs``) as a ``RobotLink``. The
program asks, the daemon answers in line: a job's result goes back as DONE or FAIL."""

from __future__ import annotations

import dataclasses
from collections.abc import Coroutine
from typing import Any

from drivers.serial3964.link import Link3964, RobotChannel
from drivers.serial_port import PortInUseError
from vsd.daemon.links.base import Counter, LinkStartError, LinkStatus, RobotLink
from vsd.daemon.serial_jobs import SerialJobs, serial_link
from vsd.daemon.states import TransitionRefusedError


class SerialRobotLink(RobotLink):
    kind = "3964r"

    def __init__(self, line: Link3964, jobs: SerialJobs, port: str):
        self.line, self.jobs, self.port = line, jobs, port
        self._open = False

    @classmethod
    def of(cls, config: Any, jobs: Any, **_options: Any) -> SerialRobotLink:
        serial = config.robot.serial
        return cls(serial_link(serial), SerialJobs(jobs, config.training.points), serial.port)

    @classmethod
    def settings(cls, config: Any) -> object:
        return cls, config.robot, config.training.points  # the robot program's points too

    async def start(self) -> str:
        try:
            await self.line.__aenter__()
        except PortInUseError as exc:  # its own line names the port
            raise LinkStartError(str(exc)) from None
        except OSError as exc:  # pyserial's SerialException is one
            raise LinkStartError(f"serial port {self.port}: {exc}") from exc
        self._open = True
        return f"robot link 3964R on {self.port}"

    async def close(self) -> None:
        if self._open:
            self._open = False
            await self.line.__aexit__(None, None, None)

    @property
    def linked(self) -> bool:
        return self._open and not self.line.port_down

    @property
    def restarts(self) -> int:
        return int(self.line.reopens)

    @property
    def down_reason(self) -> str:
        return self.line.down_reason if self._open else ""

    def status(self) -> LinkStatus:
        counters = self.line.engine.counters
        numbers = [
            Counter(f"serial3964_{f.name}", f"3964R {f.name}", getattr(counters, f.name))
            for f in dataclasses.fields(counters)
        ]
        numbers += [
            Counter(
                "serial3964_reopens",
                "3964R serial port opened again after it went away",
                self.line.reopens,
            ),
            Counter(
                "serial3964_port_in_use",
                "3964R opens of the serial port refused: another reader held it",
                self.line.port_in_use,
            ),
            Counter(
                "serial3964_write_errors",
                "3964R writes to the serial port that failed",
                self.line.write_errors,
            ),
        ]
        return LinkStatus(
            kind=self.kind,
            up=self._open,
            restarts=self.restarts,
            down_reason=self.down_reason,
            counters=tuple(numbers),
        )

    def tasks(self) -> list[Coroutine[Any, Any, None]]:
        return [self.jobs.serve(RobotChannel(self.line))]

    def request(self, job: str) -> bool:
        if job != "train":  # the robot program drives: it trains on its next run
            raise TransitionRefusedError(f"over 3964R the robot program runs {job!r} itself")
        self.jobs.train_requested = True
        return True
