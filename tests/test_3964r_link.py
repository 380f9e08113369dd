"""The 3964R link through a real pty: our asyncio link on one end, the KRL robot stand-in
on the other, a clean line and a bad one; the telegram layer; the shipped KRL programs."""

from __future__ import annotations

import asyncio
import contextlib
import os
import re
import termios
from pathlib import Path

import numpy as np
import pytest
import serial
from hypothesis import given
from hypothesis import strategies as st

from drivers.serial3964 import telegrams as tg
from drivers.serial3964.engine import Engine3964, Received, Settings
from drivers.serial3964.link import Link3964, PortSettings, RobotChannel, SendError
from drivers.serial_port import PortInUseError
from simulators.krl_robot import KrlRobotSimulator, LineFaults
from tests.krl_check import krl_problems
from vsd.daemon.links import LinkStartError
from vsd.daemon.links.serial import SerialRobotLink
from vsd.ops.metrics import link_families

# quick timers keep retries short in tests; vsd's telegrams alternate
FAST = dict(zvz=0.05, qvz=0.3, block_wait=0.6, alternating=True)
TARGETS = [np.array([d, 0, 0, 0, 0, 0]) for d in (1.0, -1.0, 0.0)] + [
    np.array([0, 0.5, -0.5, 0, 0, 0.1])
]
STEPS = [np.array([0.1, -0.05, 0.02, 0, 0, 0])] * 5


async def _daemon(channel: RobotChannel, log: list) -> None:
    """A stand-in for the cell daemon's side of the sequence."""
    assert (await channel.request()).verb == "HELLO"
    await channel.answer(tg.ready("idle"))
    for target in TARGETS:
        log.append(await channel.request())
        await channel.answer(tg.move(target))
    log.append(await channel.request())
    await channel.answer(tg.done(np.zeros(6)))
    for step in STEPS:
        log.append(await channel.request())
        await channel.answer(tg.move(step))
    log.append(await channel.request())
    await channel.answer(tg.done(np.sum(STEPS, axis=0)))


async def _session(faults: LineFaults | None, timeout: float = 60.0):
    robot = KrlRobotSimulator(settings=Settings(priority="high", **FAST), faults=faults)
    log: list = []
    with robot:
        link = Link3964(PortSettings(robot.port), Settings(priority="low", **FAST))
        async with link:
            channel = RobotChannel(link)
            await asyncio.wait_for(_daemon(channel, log), timeout)
            # like the daemon, stay on the line: a robot that missed the last answer asks
            # again and gets it again (the channel answers repeats by itself)
            serving = asyncio.create_task(channel.request())
            for _ in range(200):
                if robot.program.outcome != "running":
                    break
                await asyncio.sleep(0.05)
            serving.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await serving
        robot.join(10)
    return robot, log, link


def test_the_sequence_runs_through_a_pty():
    robot, log, link = asyncio.run(_session(None))
    assert robot.program.outcome == "done"
    assert [t.verb for t in log] == ["TRAIN"] * 5 + ["CORR"] * 6
    # the robot reported where each MOVE put it (offsets from the nominal pose)
    np.testing.assert_allclose(log[1].pose, TARGETS[0], atol=1e-4)
    np.testing.assert_allclose(log[4].pose, TARGETS[3], atol=1e-4)
    final = robot.robot.reported_pose() - robot.nominal
    np.testing.assert_allclose(final, TARGETS[-1] + np.sum(STEPS, axis=0), atol=1e-4)
    assert robot.program.moves == len(TARGETS) + len(STEPS)
    assert link.engine.counters.retries == 0 and link.engine.counters.bcc_errors == 0


@pytest.mark.parametrize("seed", [3, 11, 19])
def test_a_bad_line_still_delivers_every_telegram_once_and_in_order(seed):
    # about one byte in 300 garbled, lost or doubled, slow characters, unanswered blocks
    faults = LineFaults(flip=0.001, drop=0.001, extra=0.001, slow=0.002, mute=0.03, seed=seed)
    robot, log, link = asyncio.run(_session(faults, timeout=120))
    assert robot.program.outcome == "done"
    # what the PC saw is exactly what the robot delivered, once each, in order (a request
    # the robot repeated because its answer came garbled is answered, not seen, again)
    sent = [t for i, t in enumerate(robot.program.sent) if i == 0 or t != robot.program.sent[i - 1]]
    requests = [tg.decode_request(t) for t in sent[1:]]
    assert log == requests
    assert [a.verb for a in robot.program.answers] == ["READY"] + ["MOVE"] * 4 + ["DONE"] + [
        "MOVE"
    ] * 5 + ["DONE"]
    counters = link.engine.counters
    assert counters.retries + counters.bcc_errors + counters.naks_sent + counters.junk_bytes > 0


class _Wire:
    """The link's block interface without a line: blocks in, blocks out."""

    def __init__(self, incoming):
        self.incoming, self.sent = list(incoming), []

    async def receive(self):
        return self.incoming.pop(0)

    async def send(self, payload):
        self.sent.append(payload)


def test_bad_requests_are_answered_with_fail_badmsg_and_skipped():
    wire = _Wire([b"TRAIN 1 2 three 4 5 6", b"HELLO 1"])
    channel = RobotChannel(wire)
    request = asyncio.run(channel.request())
    assert request.verb == "HELLO" and channel.bad_telegrams == 1
    answer = tg.decode_answer(wire.sent[0])
    assert answer.verb == "FAIL" and answer.word == "BADMSG" and "three" in answer.text


def test_sending_to_nobody_fails_cleanly():
    async def run():
        robot = KrlRobotSimulator(settings=Settings(priority="high", **FAST))
        link = Link3964(
            PortSettings(robot.port), Settings(priority="low", qvz=0.05, connection_attempts=2)
        )
        async with link:  # the robot program never runs: nobody answers
            with pytest.raises(SendError, match="connection attempts"):
                await asyncio.wait_for(link.send(b"READY idle"), 5)
        robot.stop()

    asyncio.run(run())


def test_port_settings_are_validated():
    with pytest.raises(ValueError):
        PortSettings("/dev/ttyS0", parity="X")
    with pytest.raises(ValueError):
        PortSettings("/dev/ttyS0", stopbits=3)


# -- the telegram layer -----------------------------------------------------------------------

poses = st.lists(st.floats(-1e4, 1e4, allow_nan=False), min_size=6, max_size=6)


@given(poses)
def test_poses_round_trip_at_four_decimals(pose):
    for encode, decode in ((tg.train, tg.decode_request), (tg.move, tg.decode_answer)):
        assert np.allclose(decode(encode(pose)).pose, pose, atol=5e-5)


@given(st.binary(max_size=120))
def test_arbitrary_requests_only_raise_telegram_format_error(data):
    with contextlib.suppress(tg.TelegramFormatError):
        tg.decode_request(data)


@pytest.mark.parametrize(
    "bad",
    [
        b"",
        b"TRAIN 1 2 3",
        b"CORR 1 2 3 4 5 nan",
        b"HELLO x",
        b"JUMP 1",
        b"ABORT lower",
        b"TRAIN 1 2 3 4 5 6\x00",
        "CORR 1 2 3 4 5 6 ü".encode(),
        b"T" * 300,
        b"CORR 1e308 0 0 0 0 0",  # finite, but no offset from the working point
        b"TRAIN 0 0 0 0 0 -100000.5",
        "HELLO ²".encode(),
    ],
)
def test_malformed_requests_say_why(bad):
    with pytest.raises(tg.TelegramFormatError):
        tg.decode_request(bad)


# -- the KRL programs shipped in etc/krl ---------------------------------------------------------

KRL = Path(__file__).resolve().parents[1] / "etc" / "krl"


def test_every_telegram_the_krl_program_can_send_is_understood():
    source = (KRL / "vsd_3964r.src").read_text()
    formats = re.findall(r'CWRITE\([^,]+,[^,]+,[^,]+,\s*"([^"]+)"', source)
    assert {f.split()[0] for f in formats} == {"HELLO", "TRAIN", "CORR", "NOMINAL", "ABORT"}
    samples = {"%d": "1", "%f": "-12.345600", "%s": "TIMEOUT"}
    for fmt in formats:
        text = re.sub(r"%[dfs]", lambda m: samples[m.group(0)], fmt)
        tg.decode_request(text.encode())  # raises if the program could send nonsense
    # and it understands every answer the PC sends
    for verb in ("READY", "MOVE", "DONE", "FAIL"):
        assert f'"{verb}' in source or f"'{verb}" in source or verb in source


def test_the_krl_program_is_complete():
    for name in ("vsd_3964r.src", "vsd_3964r.dat"):
        assert krl_problems((KRL / name).read_text()) == [], name


def test_the_serial_settings_match_the_link_defaults():
    ini = (KRL / "serial.ini").read_text()
    assert re.search(r"BAUD\s*=\s*9600", ini) and re.search(r"PARITY\s*=\s*2", ini)
    assert re.search(r"SOURCE_PRIORITY\s*=\s*1", ini)  # KUKA high, vsd low
    defaults = PortSettings("x")
    assert (defaults.baudrate, defaults.parity, defaults.stopbits) == (9600, "E", 1)


class _SocketPeer:
    """A 3964R partner behind ``socket://`` (pyserial's TCP transport): an engine of its
    own on each accepted connection; ``drop()`` closes the connection (the peer is gone)."""

    def __init__(self):
        self.engine = Engine3964(Settings(priority="high", **FAST))
        self.received: list[bytes] = []
        self.connections = 0
        self._writer = None
        self._ticker = None

    async def start(self) -> int:
        self._server = await asyncio.start_server(self._serve, "127.0.0.1", 0)
        self._ticker = asyncio.create_task(self._tick())
        return self._server.sockets[0].getsockname()[1]

    async def _serve(self, reader, writer) -> None:
        self.connections += 1
        self.engine = Engine3964(Settings(priority="high", **FAST))  # a fresh line
        self._writer = writer
        while data := await reader.read(4096):
            self._events(self.engine.receive(data, asyncio.get_running_loop().time()))

    def _events(self, events) -> None:
        self.received += [e.payload for e in events if isinstance(e, Received)]
        out = self.engine.data_to_send()
        if out and self._writer is not None and not self._writer.is_closing():
            self._writer.write(out)

    async def _tick(self) -> None:
        while True:
            await asyncio.sleep(0.01)
            self._events(self.engine.poll(asyncio.get_running_loop().time()))

    def send(self, payload: bytes) -> None:
        self._events(self.engine.send(payload, asyncio.get_running_loop().time()))

    def drop(self) -> None:
        self._writer.close()
        self._writer = None

    async def close(self) -> None:
        self._ticker.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await self._ticker
        if self._writer is not None:
            self._writer.close()
        self._server.close()
        await self._server.wait_closed()


async def _until(check, timeout: float, what: str) -> None:
    deadline = asyncio.get_running_loop().time() + timeout
    while not check():
        assert asyncio.get_running_loop().time() < deadline, what
        await asyncio.sleep(0.02)


def test_a_port_that_goes_away_is_opened_again_and_the_link_goes_on():
    async def go():
        peer = _SocketPeer()
        port = await peer.start()
        link = Link3964(PortSettings(f"socket://127.0.0.1:{port}"), Settings(**FAST))
        try:
            async with link:
                await link.send(b"HELLO 1")
                await _until(lambda: peer.received == [b"HELLO 1"], 10, "not delivered")
                peer.drop()  # the peer is gone (a cable pulled, a pty closed)
                await _until(lambda: link.reopens == 1, 10, "the port was not opened again")
                assert peer.connections == 2 and link.port_error and not link.port_down
                await link.send(b"CORR 0 0 0 0 0 0")
                peer.send(b"MOVE 1 0 0 0 0 0")
                assert await asyncio.wait_for(link.receive(), 10) == b"MOVE 1 0 0 0 0 0"
                await _until(lambda: b"CORR 0 0 0 0 0 0" in peer.received, 10, "not delivered")
                status = SerialRobotLink(link, None, "socket").status()
                metrics = {f.name: f for f in link_families(status)}
                assert metrics["vsd_serial3964_reopens"].samples[0].value == 1
        finally:
            await peer.close()

    asyncio.run(go())


def test_a_write_that_fails_with_any_error_is_counted_and_the_writer_goes_on():
    """A pty whose peer went away fails ``flush`` with ``termios.error``, which is not an
    ``OSError``: it ended the writer task for good, so nothing was ever written again."""

    async def go():
        peer = _SocketPeer()
        port = await peer.start()
        link = Link3964(PortSettings(f"socket://127.0.0.1:{port}"), Settings(**FAST))
        try:
            async with link:
                flush, failures = link._serial.flush, []

                def flush_failing_once():
                    if not failures:
                        failures.append(1)
                        raise termios.error(5, "Input/output error")
                    flush()

                link._serial.flush = flush_failing_once
                await link.send(b"HELLO 1")  # its STX was lost: the engine repeats it
                await link.send(b"CORR 0 0 0 0 0 0")
                await _until(lambda: len(peer.received) == 2, 10, "not delivered")
                assert peer.received == [b"HELLO 1", b"CORR 0 0 0 0 0 0"]
                assert link.write_errors == 1
                status = SerialRobotLink(link, None, "socket").status()
                metrics = {f.name: f for f in link_families(status)}
                assert metrics["vsd_serial3964_write_errors"].samples[0].value == 1
        finally:
            await peer.close()

    asyncio.run(go())


def test_a_second_link_on_a_port_in_use_is_refused_in_one_clear_line_and_counted():
    """Two readers of one serial line split its bytes (a stale link reopening the path of a
    pty whose number the system gave to another program): the line is opened for one only.
    The second open says so in one line naming the port, is counted, and the daemon's link
    refuses to start with that line (``vsd run`` prints it and ends; a reload keeps the
    running link)."""
    master, slave = os.openpty()
    path = os.ttyname(slave)

    async def run():
        async with Link3964(PortSettings(path)):
            second = Link3964(PortSettings(path))
            with pytest.raises(PortInUseError) as refused:
                await second.open()
            robot_link = SerialRobotLink(Link3964(PortSettings(path)), None, path)
            with pytest.raises(LinkStartError) as start:
                await robot_link.start()
            await robot_link.close()  # nothing to close: it never opened
            return second, str(refused.value), str(start.value), robot_link.status()

    try:
        second, refused, start, status = asyncio.run(run())
    finally:
        os.close(master)
        os.close(slave)
    assert refused == start == f"serial port {path} is in use by another reader"
    assert second.port_in_use == 1 and not status.up
    metrics = {f.name: f for f in link_families(status)}
    assert metrics["vsd_serial3964_port_in_use"].samples[0].value == 1


def test_a_lost_port_held_by_another_reader_meanwhile_says_so_and_is_opened_once_free():
    """The link's port went away and, before it was opened again, another program took it:
    each refused attempt is counted, the link's down reason names the port and the problem
    (not pyserial's text), and once the other lets go the link opens it again."""
    master, slave = os.openpty()
    path = os.ttyname(slave)

    async def run():
        # no parity: pyserial cannot open a Linux pty again with parity E (tcsetattr EINVAL)
        line = Link3964(PortSettings(path, parity="N"), Settings(**FAST))
        robot_link = SerialRobotLink(line, None, path)
        await robot_link.start()
        try:
            loop = asyncio.get_running_loop()
            await loop.run_in_executor(None, line._serial.close)  # the port went away …
            other = serial.Serial(path, exclusive=True)  # … and another program took it
            try:
                await _until(lambda: line.port_in_use >= 2, 10, "no refused reopen")
                seen = robot_link.down_reason, robot_link.linked, line.reopens
            finally:
                other.close()
            await _until(lambda: line.reopens == 1, 10, "not opened again once free")
            return seen, robot_link.down_reason, robot_link.linked, robot_link.status()
        finally:
            await robot_link.close()

    try:
        (reason, linked, reopens), after, linked_after, status = asyncio.run(run())
    finally:
        os.close(master)
        os.close(slave)
    assert reason == f"serial port {path} is in use by another reader"
    assert not linked and reopens == 0
    assert after == "" and linked_after
    metrics = {f.name: f for f in link_families(status)}
    assert metrics["vsd_serial3964_port_in_use"].samples[0].value >= 2


def test_an_open_that_fails_in_any_way_is_tried_again_and_the_reader_lives_on():
    """pyserial cannot open a Linux pty again with parity E: tcsetattr fails with
    ``termios.error`` (no OSError), which ended the reader thread for good."""
    master, slave = os.openpty()
    path = os.ttyname(slave)

    async def run():
        line = Link3964(PortSettings(path), Settings(**FAST))  # parity E, the default
        async with line:
            await asyncio.get_running_loop().run_in_executor(None, line._serial.close)
            await _until(lambda: "error" in line.port_error, 10, "no failed reopen")
            await asyncio.sleep(0.5)  # a few more attempts
            return line.port_down, line._reader.is_alive(), line.reopens

    try:
        down, alive, reopens = asyncio.run(run())
    finally:
        os.close(master)
        os.close(slave)
    assert down and alive and reopens == 0
