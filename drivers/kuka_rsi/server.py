"""The real-time link process: blocking socket loops that answer every telegram at once.

Runs in a process of its own (see ``process``): a thread doing numeric work in the daemon
would delay replies by milliseconds (the GIL). One thread: the one that calls ``serve`` does
everything and is the one ``take_priority`` gives SCHED_FIFO (``process`` explains why
there are no others, and what happens to one that exists anyway). The loop reads the
daemon's latest target from shared memory without waiting, lets the sans-IO endpoint
answer, sends, and publishes the robot state, the counters and the reply latency (receive
to send, at the socket). When the robot's job or position input changes, it also writes a
byte to the daemon's wake-up pipe (if it was given one): the daemon's loop then looks at the
request at once instead of polling for it; the pipe never blocks the loop (a full one
already holds a wake-up).
"""

from __future__ import annotations

import contextlib
import dataclasses
import gc
import math
import os
import select
import socket
import threading
import time
from dataclasses import dataclass, field
from typing import Any

from drivers.kuka_rsi.endpoint import LINKED, LOST, OFF, EndpointConfig, Reply, RsiEndpoint
from drivers.kuka_rsi.framing import FramingError, TelegramFramer
from drivers.kuka_rsi.shared import SharedArea
from drivers.kuka_rsi.telegram import RobotTelegram

RECEIVE_BUFFER = 256 * 1024  # ≥ 64 KiB (protocol notes): telegrams can exceed 1 KiB
LATENCY_RING = 65536

# state block fields, in order (then RIst ×6, RSol ×6, guard total ×6, AIPos ×6: the poses
# and the axes of the same telegram, NaN axes when it has no AIPos)
STATE_FIELDS = (
    "ipoc",
    "link",
    "last_telegram",  # when the last telegram that parsed (RIst, RSol, IPOC) arrived
    "telegrams",
    "replies",
    "bad_telegrams",
    "unanswerable",
    "missed_cycles",
    "links_lost",
    "robot_delay",
    "refused_connections",
    "foreign_datagrams",
    "framing_errors",
    "ipoc_jumps",
    "socket_errors",  # send/receive/accept failures the loop went on after
    "session_moves",  # the robot's session came back from another address or port
    "latency_count",
    "latency_max_us",
    "realtime",
    "job",  # the robot's job request: the configured input element (NaN when absent)
    "position",  # the position the job is for: its input element (NaN when absent)
    "session",  # the robot's RSI sessions so far: the number of the current one
)
# command block: target ×6, stamp, stops, shutdown, status bits (−1: none), message index,
# speed (0: the rate limit), the session the target is for (0: the current one; sessions
# count from 1)
LAYOUT = {
    "command": 13,
    "state": len(STATE_FIELDS) + 24,
    "latency": LATENCY_RING,  # µs, receive to send, per telegram
    "arrival": LATENCY_RING,  # monotonic receive time per telegram: cycle time and jitter
}
LINK_CODES = {"idle": 0.0, LINKED: 1.0, LOST: 2.0, OFF: 3.0}
NO_AXES = (math.nan,) * 6  # the published AIPos of a telegram without one (not in SEND)


@dataclass
class LinkConfig:
    transport: str = "udp"  # "udp" (KR C4/C5) or "tcp" (KR C2)
    host: str = "0.0.0.0"
    port: int = 49152  # 0: any free port (tests)
    robot_address: str = "127.0.0.1"  # only this peer is answered
    endpoint: EndpointConfig = field(default_factory=EndpointConfig)
    realtime_priority: int | None = 50  # SCHED_FIFO priority where permitted; None: never
    cpu: int | None = None  # pin the process to this CPU
    job_input: str | None = None  # e.g. "Tech.C11" or "DiL": carries the robot's job request
    position_input: str | None = None  # e.g. "Tech.C12": the position the job is for
    messages: tuple[str, ...] = ()  # EStr texts the daemon may choose by index (1-based; 0: none)

    def __post_init__(self) -> None:
        if self.transport not in ("udp", "tcp"):
            raise ValueError(f"transport must be udp or tcp, not {self.transport!r}")
        if not 0 <= self.port <= 65535:
            raise ValueError(f"port {self.port} is out of range")
        socket.inet_aton(self.robot_address)  # raises OSError for a malformed address


def _same(a: float, b: float) -> bool:
    """Equal, NaN (an input not sent) included."""
    return a == b or (math.isnan(a) and math.isnan(b))


def _watching_job_input(config: LinkConfig) -> EndpointConfig:
    """The endpoint's settings, watching the job input the link publishes (a program that
    takes its job back before vsd's end leaves RSI next)."""
    if config.endpoint.job_input is not None or config.job_input is None:
        return config.endpoint
    return dataclasses.replace(config.endpoint, job_input=config.job_input)


class _Loop:
    """Shared by the UDP and the TCP loop: commands in, endpoint, state out."""

    def __init__(
        self, config: LinkConfig, area: SharedArea, realtime: bool, wake: int | None = None
    ):
        self.config, self.area, self.realtime = config, area, realtime
        self.wake = wake  # the daemon's wake-up pipe (non-blocking write end), if any
        self._asked = (math.nan, math.nan)  # the job and position inputs last published
        self.endpoint = RsiEndpoint(_watching_job_input(config))
        # memoryviews: a Python float stored per telegram, not a numpy scalar
        self.latency: Any = area.raw("latency").data
        self.arrival: Any = area.raw("arrival").data  # typeshed types their items int
        self.latency_count = 0
        self.latency_max = 0.0
        self.refused = self.foreign = self.framing_errors = self.socket_errors = 0
        self._target_time = 0.0
        self._stops: float = 0
        self.shutdown = False
        self._parent = os.getppid()
        self._command = area["command"]
        self._command_sequence = -1.0

    def commands(self) -> None:
        # a daemon that died without telling us (SIGKILL, a crash) must not leave the link
        # answering on its own: the robot then sees the link break and stops RSI
        if os.getppid() != self._parent:
            self.shutdown = True
        if self._command.sequence == self._command_sequence:
            return  # nothing new since the last look (most cycles)
        snapshot = self._command.snapshot()
        if snapshot is None:
            return  # the daemon is writing: its command is read next cycle
        self._command_sequence, command = snapshot
        if command[8]:
            self.shutdown = True
        if command[6] != self._target_time:
            self._target_time = command[6]
            session = int(command[12]) if math.isfinite(command[12]) else 0
            with contextlib.suppress(ValueError):  # a non-finite target is ignored
                self.endpoint.set_target(
                    command[:6], command[6], command[11], session if session > 0 else None
                )
        if command[7] != self._stops:
            self._stops = command[7]
            self.endpoint.stop()
        # the daemon's own numbers, but a NaN must not end the link process (int() raises)
        bits = int(command[9]) if math.isfinite(command[9]) else -1
        index = int(command[10]) if math.isfinite(command[10]) else 0
        messages = self.config.messages
        message = messages[index - 1] if 0 < index <= len(messages) else None
        self.endpoint.set_status(bits if bits >= 0 else None, message)

    def answer(self, data: bytes, received: float, peer: object = None) -> Reply:
        self.commands()
        return self.endpoint.on_telegram(data, received, peer)

    def sent(self, received: float) -> None:
        micros = (time.monotonic() - received) * 1e6
        slot = self.latency_count % LATENCY_RING
        self.latency[slot] = micros
        self.arrival[slot] = received
        self.latency_count += 1
        self.latency_max = max(self.latency_max, micros)
        self.publish()

    def idle(self) -> None:
        self.commands()
        self.endpoint.poll(time.monotonic())
        self.publish()

    def publish(self) -> None:
        e, c = self.endpoint, self.endpoint.counters
        last = e.last
        rist = (last.pose("RIst") if last else None) or (0.0,) * 6
        rsol = (last.pose("RSol") if last else None) or (0.0,) * 6
        aipos = (last.pose("AIPos") if last else None) or NO_AXES
        job, position = self.job(last), self.element(last, self.config.position_input)
        values = [
            last.ipoc if last else 0,
            LINK_CODES[e.state],
            e.pose_time or 0.0,  # the instant of the pose published with it
            c.telegrams,
            c.replies,
            c.bad_telegrams,
            c.unanswerable,
            c.missed_cycles,
            c.links_lost,
            c.robot_delay,
            self.refused,
            self.foreign + c.foreign,
            self.framing_errors,
            c.ipoc_jumps,
            self.socket_errors,
            c.session_moves,
            self.latency_count,
            self.latency_max,
            1.0 if self.realtime else 0.0,
            job,
            position,
            e.session,
            *rist,
            *rsol,
            *e.guard.total,
            *aipos,
        ]
        self.area["state"].write(values)
        if not (_same(job, self._asked[0]) and _same(position, self._asked[1])):
            self._asked = (job, position)
            self.wake_daemon()

    def wake_daemon(self) -> None:
        """A byte to the daemon's wake-up pipe: the robot's request changed (published
        before, so the daemon reads the new one). A full pipe holds a wake-up already; a
        daemon that closed its end learns nothing more from us."""
        if self.wake is not None:
            with contextlib.suppress(OSError):  # BlockingIOError, BrokenPipeError
                os.write(self.wake, b"\x01")

    def job(self, last: RobotTelegram | None) -> float:
        return self.element(last, self.config.job_input)

    def element(self, last: RobotTelegram | None, name: str | None) -> float:
        """An input element's value in the last telegram (NaN: none, or not sent)."""
        if last is None or name is None:
            return float("nan")
        value = last.tech.get(name, last.digital.get(name))
        return float(value) if value is not None else float("nan")


def other_threads() -> list[int]:
    """The thread ids of this process besides the calling thread (Linux /proc)."""
    try:
        tasks = os.listdir("/proc/self/task")
    except OSError:
        return []
    own = threading.get_native_id()
    return [int(t) for t in tasks if t.isdigit() and int(t) != own]


def take_priority(config: LinkConfig) -> tuple[bool, str]:
    """Real-time scheduling and CPU pinning where permitted; the link works without them.

    SCHED_FIFO goes to the calling thread only (Linux schedules threads one by one), which
    must be the one that answers the robot. Any other thread of the process is not on the
    reply path: it is put to (or left at) SCHED_OTHER, as a real-time thread that spins —
    BLAS workers spin before they sleep — would take a core from everything else, the
    daemon included. Threads started later inherit the caller's policy: start none."""
    notes = []
    others = other_threads()
    for tid in others:
        with contextlib.suppress(OSError):
            if os.sched_getscheduler(tid) != os.SCHED_OTHER:
                os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
    if others:
        notes.append(f"{len(others)} other thread(s) at SCHED_OTHER (not on the reply path)")
    if config.cpu is not None:
        try:
            os.sched_setaffinity(0, {config.cpu})
            notes.append(f"pinned to CPU {config.cpu}")
        except (OSError, ValueError) as exc:
            notes.append(f"cannot pin to CPU {config.cpu}: {exc}")
    realtime = False
    if config.realtime_priority is not None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(config.realtime_priority))
            realtime = True
            notes.append(f"SCHED_FIFO priority {config.realtime_priority}")
        except (OSError, AttributeError) as exc:
            notes.append(f"no real-time priority ({exc}); replies may be late under load")
    return realtime, "; ".join(notes)


def open_socket(config: LinkConfig) -> socket.socket:
    kind = socket.SOCK_DGRAM if config.transport == "udp" else socket.SOCK_STREAM
    sock = socket.socket(socket.AF_INET, kind)
    # no SO_REUSEADDR: a second process on the port must fail, not steal the traffic
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER)
    sock.bind((config.host, config.port))
    if config.transport == "tcp":
        sock.listen(2)
    return sock


def serve(
    config: LinkConfig,
    area: SharedArea,
    sock: socket.socket,
    realtime: bool,
    wake: int | None = None,
) -> None:
    """Answer the robot until the daemon says stop; ``wake``: the write end of the daemon's
    wake-up pipe (set non-blocking here), written when the robot's request changes."""
    if wake is not None:
        os.set_blocking(wake, False)
    loop = _Loop(config, area, realtime, wake)
    loop.publish()
    gc.disable()  # a collection pause would make a cycle late; the loop allocates little
    try:
        (_serve_udp if config.transport == "udp" else _serve_tcp)(loop, sock)
    finally:
        gc.enable()


def _serve_udp(loop: _Loop, sock: socket.socket) -> None:
    cycle = loop.config.endpoint.cycle
    sock.settimeout(cycle)
    robot = loop.config.robot_address
    next_idle = time.monotonic() + cycle
    while not loop.shutdown:
        try:
            data, peer = sock.recvfrom(65536)
        except TimeoutError:
            data = None
        except OSError:  # e.g. an ICMP error reported on the socket: go on, not spinning
            loop.socket_errors += 1
            data = None
            time.sleep(cycle / 4)
        received = time.monotonic()
        if data is not None and peer[0] != robot:
            loop.foreign += 1
        elif data is not None:
            reply = loop.answer(data, received, peer)  # the endpoint's session lock
            if reply.data is not None:
                try:
                    sock.sendto(reply.data, peer)
                except OSError:  # no buffer, a firewall: this reply is lost, not the link
                    loop.socket_errors += 1
            if not reply.foreign:
                loop.sent(received)  # commands read, state published: no idle look due
                next_idle = received + cycle
        # the watchdog, the daemon's commands and the published state also while a flood
        # of foreign datagrams never lets the receive time out
        if data is None or received >= next_idle:
            loop.idle()
            next_idle = received + cycle


def _serve_tcp(loop: _Loop, listener: socket.socket) -> None:
    robot = loop.config.robot_address
    cycle = loop.config.endpoint.cycle
    conn: socket.socket | None = None
    framer = TelegramFramer()
    try:
        while not loop.shutdown:
            watched = [listener] if conn is None else [listener, conn]
            readable, _, _ = select.select(watched, [], [], cycle)
            if not readable:
                loop.idle()
                continue
            if listener in readable:
                try:
                    newcomer, peer = listener.accept()
                except OSError:  # aborted before we took it, out of descriptors
                    loop.socket_errors += 1
                    continue
                if conn is None and peer[0] == robot:
                    conn, framer = newcomer, TelegramFramer()
                    loop.endpoint.new_connection()  # a new RSI session: zero offset
                    conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                    # a peer that stops reading must not block the loop in sendall (no
                    # watchdog, no commands): a reply that cannot go out in a cycle ends it
                    conn.settimeout(cycle)
                else:  # one robot at a time, and only the configured one
                    loop.refused += 1
                    newcomer.close()
            if conn is not None and conn in readable:
                conn = _tcp_receive(loop, conn, framer)
    finally:
        if conn is not None:
            conn.close()


def _tcp_receive(loop: _Loop, conn: socket.socket, framer: TelegramFramer) -> socket.socket | None:
    try:
        data = conn.recv(65536)
    except OSError:
        data = b""
    received = time.monotonic()
    if not data:
        conn.close()
        loop.idle()
        return None
    try:
        telegrams = framer.feed(data)
    except FramingError:
        loop.framing_errors += 1
        conn.close()  # the stream is garbage: let the robot reconnect
        loop.idle()
        return None
    for telegram in telegrams:
        reply = loop.answer(telegram, received).data
        if reply is not None:
            try:
                conn.sendall(reply)
            except OSError:  # a time-out included: the robot reconnects
                loop.socket_errors += 1
                conn.close()
                loop.idle()
                return None
        loop.sent(received)
    return conn
