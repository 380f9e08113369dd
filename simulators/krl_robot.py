"""A robot program stand-in on the far end of a serial line (a pty pair): the KRL sequence
of ``etc/krl/vsd_3964r.src`` — HELLO; NOMINAL loop when ``reteach`` is set (the re-teach
after a sensor swap); TRAIN loop; CORR loop — against the cell physics robot, with its own
3964R engine (high priority, the KUKA default). It moves only on MOVE.

The line can be made bad on request: flipped bits, lost bytes, extra characters (both
directions), characters slower than ZVZ, and stretches where the robot answers nothing.
"""

from __future__ import annotations

import contextlib
import os
import random
import select
import threading
import time
import tty
from dataclasses import dataclass, field

import numpy as np

from drivers.serial3964 import telegrams as tg
from drivers.serial3964.engine import Engine3964, Received, SendFailed, Sent, Settings
from simulators.physics.robot import RobotConfig, SimulatedRobot


@dataclass
class LineFaults:
    flip: float = 0.0  # share of bytes with one bit flipped
    drop: float = 0.0  # share of bytes lost
    extra: float = 0.0  # share of bytes followed by a random one
    slow: float = 0.0  # share of gaps stretched beyond ZVZ
    mute: float = 0.0  # share of writes the robot never sends (no answer)
    seed: int = 0

    def __post_init__(self):
        self.rng = random.Random(self.seed)

    def garble(self, data: bytes) -> bytes:
        out = bytearray()
        for byte in data:
            roll = self.rng.random()
            if roll < self.flip:
                out.append(byte ^ (1 << self.rng.randrange(8)))
            elif roll < self.flip + self.drop:
                continue
            else:
                out.append(byte)
                if self.rng.random() < self.extra:
                    out.append(self.rng.randrange(256))
        return bytes(out)


@dataclass
class RobotProgram:
    """What the simulated KRL program did and saw."""

    sent: list = field(default_factory=list)  # telegrams it delivered
    answers: list = field(default_factory=list)  # telegrams it received
    moves: int = 0
    outcome: str = "running"  # "done", "failed: …", "aborted: …"


class KrlRobotSimulator:
    def __init__(
        self,
        robot: SimulatedRobot | None = None,
        settings: Settings | None = None,
        faults: LineFaults | None = None,
        answer_timeout: float = 30.0,
        send_retries: int = 3,
        linger: float = 2.0,
        lock=None,
        clocked: bool = False,
    ):
        # clocked: someone else steps the robot in real time (the simulated cell's clock);
        # a move then takes as long as the robot needs, and time runs on at standstill
        self.robot = robot or SimulatedRobot(RobotConfig())
        # shared with whoever else reads the physics robot (the simulated cell's sensors)
        self._lock = lock or contextlib.nullcontext()
        self.clocked = clocked
        self.nominal = self.robot.reported_pose()
        self.engine = Engine3964(settings or Settings(priority="high", alternating=True))
        self.faults = faults or LineFaults()
        self.answer_timeout, self.send_retries = answer_timeout, send_retries
        self.linger = linger
        self.program = RobotProgram()
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)  # no echo, no line editing: bytes pass untouched
        tty.setraw(self._master)
        self.port = os.ttyname(self._slave)
        self._inbox: list[bytes] = []
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._target = self.nominal.copy()
        self._outcome = None  # Sent / SendFailed of the block being delivered
        self.reteach = False  # the next run asks for a nominal re-teach first (VSD_RETEACH)
        self.position = 0  # the position TRAIN and CORR name (0: none, as older programs)

    # lifecycle -------------------------------------------------------------------------
    def start(self) -> KrlRobotSimulator:
        self._thread = threading.Thread(target=self.run, name="krl-robot", daemon=True)
        self._thread.start()
        return self

    def restart(self) -> KrlRobotSimulator:
        """Run the program again on the same line (the next part): from the working point,
        with a fresh record of what it does."""
        self.join(10)
        if self._thread is not None and self._thread.is_alive():
            raise RuntimeError("the robot program is still running")
        self.program = RobotProgram()
        self._inbox.clear()  # the program opens its channel anew (COPEN): nothing stale
        self._target = self.nominal.copy()
        self._go(self.nominal)
        return self.start()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def join(self, timeout: float | None = None) -> None:
        if self._thread is not None:
            self._thread.join(timeout)

    def stop(self) -> None:
        self._stop.set()
        self.join(5)
        for fd in (self._master, self._slave):
            with contextlib.suppress(OSError):
                os.close(fd)

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()

    # the KRL program -------------------------------------------------------------------
    def run(self) -> None:
        try:
            answer = self._exchange(tg.hello())
            if answer.verb != "READY":
                return self._end(f"failed: {answer.verb} {answer.word or ''} {answer.text}")
            loops = (tg.nominal, tg.train, tg.corr) if self.reteach else (tg.train, tg.corr)
            for request in loops:
                while True:
                    offset = self.robot.reported_pose() - self.nominal
                    answer = self._exchange(request(offset, self.position or None))
                    if answer.verb == "MOVE":  # NOMINAL's moves are offsets, as TRAIN's
                        self._move(np.array(answer.pose), training=request is not tg.corr)
                    elif answer.verb == "DONE":
                        break
                    else:
                        return self._end(f"failed: {answer.word} {answer.text}".strip())
            self._end("done")
        except _ProgramAbortError as exc:
            with contextlib.suppress(_ProgramAbortError):
                self._deliver(tg.abort(exc.code))
            self._end(f"aborted: {exc.code} {exc}")

    def _move(self, pose: np.ndarray, training: bool) -> None:
        """Training: go to the nominal pose plus ``pose``; control: add the increment."""
        self._target = self.nominal + pose if training else self._target + pose
        self._go(self._target)
        self.program.moves += 1

    def _go(self, pose) -> None:
        """Move there and stand (the robot runs its move before it talks again)."""
        with self._lock:
            self.robot.move_to(pose)
            while not self.clocked and not self.robot.at_rest:
                self.robot.step()
        while self.clocked and not self._stop.is_set():
            with self._lock:
                if self.robot.at_rest:
                    return
            time.sleep(self.robot.config.cycle)

    def _end(self, outcome: str) -> None:
        """The program ends; the controller's 3964R driver keeps answering the line a
        while longer (a repeat of the last block still gets its DLE)."""
        self.program.outcome = outcome
        until = time.monotonic() + self.linger
        with contextlib.suppress(_ProgramAbortError):
            while time.monotonic() < until:
                self._pump(until)

    def _exchange(self, request: bytes, attempts: int = 3) -> tg.Telegram:
        """Send a request and wait for its answer; a garbled answer (one the 8-bit BCC
        missed) is asked for again with the same request, and so is FAIL BADMSG (the PC
        could not read the request)."""
        for attempt in range(attempts):
            self._deliver(request)
            deadline = time.monotonic() + self.answer_timeout
            while not self._inbox:
                if time.monotonic() > deadline:
                    raise _ProgramAbortError("TIMEOUT", "no answer from the PC")
                self._pump(deadline)
            data = self._inbox.pop(0)
            self.engine.taken()
            try:
                answer = tg.decode_answer(data)
            except tg.TelegramFormatError as exc:
                if attempt == attempts - 1:
                    raise _ProgramAbortError("BADANSWER", str(exc)) from None
                continue
            self.program.answers.append(answer)
            if answer.verb == "FAIL" and answer.word == "BADMSG" and attempt < attempts - 1:
                continue  # the PC could not read the request: say it again
            return answer
        raise AssertionError("unreachable")

    def _deliver(self, request: bytes) -> None:
        for _ in range(self.send_retries):
            self._handle(self.engine.send(request, time.monotonic()))
            while True:
                outcome = self._outcome
                if outcome is not None:
                    self._outcome = None
                    break
                self._pump(time.monotonic() + 60)
            if isinstance(outcome, Sent):
                self.program.sent.append(request)
                return
        raise _ProgramAbortError("LINE", f"could not deliver {request[:20]!r}")

    # the line -------------------------------------------------------------------------
    def _pump(self, limit: float) -> None:
        if self._stop.is_set():
            raise _ProgramAbortError("STOPPED", "simulator stopped")
        now = time.monotonic()
        deadline = self.engine.next_deadline()
        wait = min(limit, deadline if deadline is not None else now + 0.05) - now
        readable, _, _ = select.select([self._master], [], [], max(0.0, min(wait, 0.05)))
        now = time.monotonic()
        if readable:
            try:
                data = os.read(self._master, 4096)
            except OSError:
                data = b""
            if data:
                self._handle(self.engine.receive(self.faults.garble(data), now))
        self._handle(self.engine.poll(now))

    def _handle(self, events) -> None:
        for event in events:
            if isinstance(event, Received):
                self._inbox.append(event.payload)
            elif isinstance(event, Sent | SendFailed):
                self._outcome = event
        out = self.engine.data_to_send()
        if out and self.faults.rng.random() >= self.faults.mute:
            self._write(self.faults.garble(out))

    def _write(self, data: bytes) -> None:
        with contextlib.suppress(OSError):
            if not self.faults.slow:
                os.write(self._master, data)
                return
            zvz = self.engine.settings.zvz
            for i in range(len(data)):
                if i and self.faults.rng.random() < self.faults.slow:
                    time.sleep(zvz * 1.5)  # a character later than the partner's ZVZ
                os.write(self._master, data[i : i + 1])


class _ProgramAbortError(Exception):
    def __init__(self, code: str, text: str):
        super().__init__(text)
        self.code = code
