"""A KUKA controller stand-in for the RSI link: it drives the cell physics robot and talks
to the daemon like a KR C4 (UDP datagrams) or a KR C2 (TCP client) would.

On its own clock, every 4 or 12 ms and whatever the replies do, it sends a ``<Rob>``
telegram (RIst = the reported pose, RSol, AIPos = the motor-side axis angles at that pose,
Delay, IPOC in milliseconds) and waits for the reply until the next cycle. A valid reply
(right SENTYPE, IPOC echoed) is applied: relative mode adds the increment, absolute mode
sets the offset from the pose at RSI_ON. A missing, late or invalid reply is counted in
Delay and, with HOLDON, repeats the last increment (relative) or keeps the last offset
(absolute). After ``timeout`` faulty cycles in a row RSI breaks off, as on the real
controller.

Late is judged by when the reply reached this host (the kernel's receive timestamp), not
by when this thread got round to reading it: a Python stand-in sharing a busy machine
wakes late now and then, and a reply that was in the socket in time is the daemon's
success. Its own misses — it woke after the deadline, sent its telegram late, or skipped
cycles while stalled — are counted apart (``own_missed_cycles``) from the daemon's late
replies (``late_replies``).

Faults on request: ``pause`` (no telegrams for a while), ``disconnect`` (TCP: close and
reconnect; UDP: silence), ``garbage`` (malformed telegrams), ``ipoc_jump``.
"""

from __future__ import annotations

import contextlib
import os
import socket
import struct
import sys
import threading
import time
import xml.etree.ElementTree as ET
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from defusedxml.ElementTree import fromstring

from simulators.physics.robot import RobotConfig, SimulatedRobot

GARBAGE = (
    b"\x00\xff\xfe binary junk \x01",
    b"<Rob><RIst X='1' ",  # cut off
    b"<Rob TYPE='KUKA'><RIst X='abc' Y='0' Z='0' A='0' B='0' C='0'/><IPOC>7</IPOC></Rob>",
    b'<?xml version="1.0"?><!DOCTYPE r [<!ENTITY a "aaaa">]><Rob>&a;<IPOC>1</IPOC></Rob>',
)


@dataclass
class Fault:
    # "pause", "disconnect", "garbage", "ipoc_jump"; "rsi_off": the program's RSI_OFF, PTP
    # VSD_NOMINAL and RSI_ON (the exported KRL between jobs): no telegrams meanwhile, the
    # robot back at the pose of the first RSI_ON, the new session's offset zero
    kind: str
    at_cycle: int
    cycles: int = 10  # how long (pause, disconnect) or how many (garbage)


@dataclass
class RobotLinkConfig:
    host: str = "127.0.0.1"
    port: int = 49152
    transport: str = "udp"
    cycle: float = 0.004
    mode: str = "relative"
    sentype: str = "ImFree"
    timeout: int = 100  # faulty cycles in a row until RSI breaks off
    holdon: bool = True
    faults: list = field(default_factory=list)
    source_address: str | None = None  # bind the sender here (UDP)
    # what the robot's Ethernet configuration declares (defaults: a typical KR C4 one)
    send: tuple = ("RIst", "RSol", "AIPos", "Delay", "Tech.C1")
    job_attribute: str = "C11"  # where the program's job request goes in <Tech>
    position_attribute: str = "C12"  # … and the position the job is for
    configured_by: str | None = None  # the Ethernet configuration file it was read from
    # SCHED_FIFO for the cycle thread where permitted (None: never), as a controller's
    # interpolation clock has it: otherwise a busy machine stalls the stand-in itself
    realtime_priority: int | None = 50

    @classmethod
    def from_ethernet_config(cls, path, cycle: float, mode: str, **kw) -> RobotLinkConfig:
        """As a controller configured with this RSI Ethernet XML (what ``vsd
        export-robot-config`` writes): address, port, protocol, SENTYPE, the SEND elements,
        the correction elements' HOLDON. ``mode`` and the job parameter are the KRL
        program's (RSI_ON, $TECHPAR_C)."""
        root = fromstring(Path(path).read_bytes(), forbid_dtd=True)
        send = tuple(
            e.get("TAG").removeprefix("DEF_") for e in root.iterfind("SEND/ELEMENTS/ELEMENT")
        )
        receive = {e.get("TAG"): e for e in root.iterfind("RECEIVE/ELEMENTS/ELEMENT")}
        corrections = [e for tag, e in receive.items() if tag.startswith("RKorr.")]
        if not corrections:
            raise ValueError(f"{path}: no RKorr elements in RECEIVE")
        tech = next((t for t in send if t.startswith("Tech.C")), None)
        return cls(
            host=root.findtext("CONFIG/IP_NUMBER").strip(),
            port=int(root.findtext("CONFIG/PORT")),
            transport="tcp" if (root.findtext("CONFIG/PROTOCOL") or "").strip() == "TCP" else "udp",
            cycle=cycle,
            mode=mode,
            sentype=root.findtext("CONFIG/SENTYPE").strip(),
            holdon=all(e.get("HOLDON", "1") == "1" for e in corrections),
            send=send,
            job_attribute=kw.pop("job_attribute", f"{tech.removeprefix('Tech.')}1" if tech else ""),
            configured_by=str(path),
            **kw,
        )


class SimulatedRsiRobot:
    def __init__(self, config: RobotLinkConfig, robot: SimulatedRobot | None = None, lock=None):
        self.config = config
        self.robot = robot or SimulatedRobot(RobotConfig(cycle=config.cycle))
        if abs(self.robot.config.cycle - config.cycle) > 1e-12:
            raise ValueError("the physics robot must run at the RSI cycle")
        self.rsi_on_pose = self.robot.reported_pose()
        self.ipoc = 1_000_000
        self.delay = 0
        self.faulty_in_row = 0
        self.broke_off = False
        self.cycles = 0
        self.replies_applied = 0
        self.telegrams_sent = 0  # well-formed telegrams (not the garbage faults)
        self.late_replies = 0  # the daemon's: no valid reply reached us inside its cycle
        self.own_late_cycles = 0  # ours: we sent late or woke late, the reply was in time
        self.late_episodes = 0  # runs of late replies in a row (a stall of the daemon's)
        self.unanswered_at_start = 0  # late replies before the first valid one (not serving)
        self.broke_off_at: float | None = None  # monotonic s
        self.skipped_cycles = 0  # cycles that passed while this stand-in was stalled
        self.stalls = 0  # times it fell behind (its next telegram then jumps in IPOC)
        self._sent_at = 0.0
        self._send_stalled = False
        self._late_last = False
        self.send_times: deque[float] = deque(maxlen=65536)  # monotonic s, per telegram
        self._woke_late = False
        self._last_increment = np.zeros(6)
        self._offset = np.zeros(6)
        self._sock: socket.socket | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._rx = b""
        self._rx_arrival = 0.0  # when the last TCP bytes reached this host (monotonic s)
        self.job = 0.0  # the program's job request, sent as Tech.C11 (0: none)
        self.position = 0.0  # the position the job is for, sent as Tech.C12 (0: none)
        self.status: int | None = None  # the daemon's DiO from the last valid reply
        self.messages: list[str] = []  # every EStr the daemon sent
        self.movecorr_stops = 0  # replies carrying <Stop>1</Stop> (a job's end)
        self.realtime = False  # the cycle thread runs at real-time priority
        # shared with whoever else reads the physics robot (the simulated cell's sensors)
        self._lock = lock or contextlib.nullcontext()

    # lifecycle -------------------------------------------------------------------------
    def start(self) -> SimulatedRsiRobot:
        self._thread = threading.Thread(target=self.run, name="rsi-robot", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5)
            self._thread = None
        self._close()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()

    @property
    def own_missed_cycles(self) -> int:
        """The cycles this stand-in, not the daemon, got wrong."""
        return self.own_late_cycles + self.skipped_cycles

    @property
    def offset(self) -> list[float]:
        """The correction applied in this RSI session (zero after each RSI_ON)."""
        return [float(v) for v in self._offset]

    def rsi_off_on(self, cycles: int) -> None:
        """Between two jobs, as the exported KRL program: RSI_OFF, PTP VSD_NOMINAL, and
        RSI_ON after ``cycles`` cycles."""
        self.config.faults.append(Fault("rsi_off", self.cycles + 1, int(cycles)))

    def run_cycles(self, count: int) -> None:
        """Run ``count`` cycles in the calling thread (then stop)."""
        self.run(limit=count)

    def run(self, limit: int | None = None) -> None:
        self.realtime = _take_priority(self.config.realtime_priority)
        period = self.config.cycle
        deadline = time.monotonic()
        try:
            while not self._stop.is_set() and not self.broke_off:
                if limit is not None and self.cycles >= limit:
                    break
                deadline += period
                self._cycle(deadline)
                pause = deadline - time.monotonic()
                if pause > 0:
                    time.sleep(pause)
                else:
                    # fell behind (this stand-in was stalled, not the daemon): the
                    # controller's clock does not stop, so the cycles that passed are run
                    # without telegrams — the robot moves on, the IPOC jumps, the daemon
                    # counts missed cycles — but they are not the daemon's late replies
                    behind = int(-pause / period)
                    self.stalls += behind > 0
                    for _ in range(behind):
                        self.ipoc += round(period * 1000)
                        self.skipped_cycles += 1
                        with self._lock:
                            self.robot.step()
                    deadline += behind * period
        finally:
            self._close()

    # one interpolation cycle ----------------------------------------------------------
    def _cycle(self, deadline: float) -> None:
        self.cycles += 1
        self.ipoc += round(self.config.cycle * 1000)
        fault = self._fault_now()
        if fault is not None and fault.kind in ("pause", "disconnect", "rsi_off"):
            if fault.kind == "disconnect":
                self._close()
            if fault.kind == "rsi_off" and fault.at_cycle == self.cycles:
                if self.config.transport == "tcp":
                    self._close()  # ST_OFF ends the connection; the next ST_ETHERNET opens one
                self._offset, self._last_increment = np.zeros(6), np.zeros(6)
                with self._lock:
                    self.robot.ptp_to(self.rsi_on_pose)  # PTP VSD_NOMINAL
            self._no_reply(late=False)
            with self._lock:
                self.robot.step()
            return
        if fault is not None and fault.kind == "ipoc_jump" and fault.at_cycle == self.cycles:
            self.ipoc += 10_000_000
        garbage = fault is not None and fault.kind == "garbage"
        telegram = GARBAGE[self.cycles % len(GARBAGE)] if garbage else self._telegram()
        self._woke_late = False
        reply = self._exchange(telegram, deadline, wellformed=not garbage)
        correction = self._valid(reply)
        if correction is None:
            # a garbage telegram gets no valid answer by design: not the daemon's lateness
            self._no_reply(late=not garbage and reply is None)
        else:
            self._late_last = False
            late_send = self._send_stalled or self._sent_at > deadline - self.config.cycle / 2
            if self._woke_late or late_send:
                self.own_late_cycles += 1
            self.faulty_in_row = 0
            self.replies_applied += 1
            self._apply(correction)
        with self._lock:
            self.robot.step()

    def _fault_now(self) -> Fault | None:
        for fault in self.config.faults:
            if fault.at_cycle <= self.cycles < fault.at_cycle + fault.cycles:
                return fault
        return None

    def _telegram(self) -> bytes:
        x = self.robot.reported_pose()
        axes = self.robot.axes_at(x)  # AIPos of the same instant as RIst: motor-side

        def attrs(names, values):
            return " ".join(f'{n}="{v:.4f}"' for n, v in zip(names, values, strict=True))

        pose = attrs("XYZABC", x)
        parts = ['<Rob TYPE="KUKA">']
        for element in self.config.send:  # in the order of the SEND list, IPOC last
            if element in ("RIst", "RSol"):
                parts.append(f"<{element} {pose} />")
            elif element == "AIPos":
                parts.append(f"<AIPos {attrs(['A1', 'A2', 'A3', 'A4', 'A5', 'A6'], axes)} />")
            elif element == "Delay":
                parts.append(f'<Delay D="{self.delay}" />')
            elif element.startswith("Tech.C"):
                n = element.removeprefix("Tech.C")
                values = {f"C{n}{m}": 0.0 for m in range(1, 11)}
                if self.config.job_attribute in values:
                    values[self.config.job_attribute] = self.job
                if self.config.position_attribute in values:
                    values[self.config.position_attribute] = self.position
                parts.append("<Tech " + attrs(list(values), list(values.values())) + " />")
        parts.append(f"<IPOC>{self.ipoc}</IPOC></Rob>")
        return "".join(parts).encode()

    def _valid(self, reply: bytes | None):
        if reply is None:
            return None
        try:
            root = fromstring(reply, forbid_dtd=True)
        except (ET.ParseError, ValueError):
            return None
        ipoc = root.findtext("IPOC")
        korr = root.find("RKorr")
        if root.tag != "Sen" or root.get("Type") != self.config.sentype or korr is None:
            return None
        if ipoc is None or ipoc.strip() != str(self.ipoc):
            return None
        try:
            correction = np.array([float(korr.get(a)) for a in "XYZABC"])
        except (TypeError, ValueError):
            return None
        digital, message = root.findtext("DiO"), root.findtext("EStr")
        if digital is not None and digital.strip().isdigit():
            self.status = int(digital)
        if message is not None:
            self.messages.append(message)
        if (root.findtext("Stop") or "").strip() == "1":
            self.movecorr_stops += 1  # the context's STOP object would end RSI_MOVECORR
        return correction

    def _apply(self, correction: np.ndarray) -> None:
        if self.config.mode == "relative":
            self._last_increment = correction
            self._offset = self._offset + correction
        else:
            self._offset = correction
        self.robot.move_to(self.rsi_on_pose + self._offset)

    def _no_reply(self, late: bool) -> None:
        self.late_episodes += late and not self._late_last
        self._late_last = late
        self.delay += 1
        self.late_replies += late
        self.unanswered_at_start += late and self.replies_applied == 0
        self.faulty_in_row += 1
        if self.config.holdon and self.config.mode == "relative":
            self._apply(self._last_increment)  # HOLDON: the robot keeps going
        if self.faulty_in_row >= self.config.timeout:
            self.broke_off = True  # "RSI stopped" (KSS29002)
            self.broke_off_at = time.monotonic()

    # transport -------------------------------------------------------------------------
    def _exchange(self, telegram: bytes, deadline: float, wellformed: bool) -> bytes | None:
        try:
            sock = self._socket()
            if sock is None:
                return None
            sock.settimeout(self.config.cycle)
            before = time.monotonic()
            if self.config.transport == "udp":
                sock.sendto(telegram, (self.config.host, self.config.port))
            else:
                sock.sendall(telegram)
            # the daemon's cycle starts once the telegram is out: after the send returns (a
            # thread that lost the GIL around the send would otherwise shorten the daemon's
            # time); a send that took long is our stall, not the daemon's lateness
            self._sent_at = time.monotonic()
            self._send_stalled = self._sent_at - before > self.config.cycle / 4
            self.telegrams_sent += wellformed
            self.send_times.append(self._sent_at)
            return self._receive(sock, deadline)
        except OSError:
            self._close()
            return None

    def _receive(self, sock: socket.socket, deadline: float) -> bytes | None:
        """The reply to this cycle's telegram if it reached this host inside the daemon's
        cycle (from our send, so that a telegram we sent late does not shorten its time);
        replies to earlier cycles (late ones) are dropped on the way. Past the deadline one
        last non-blocking read takes what is already in the socket."""
        wanted = f"<IPOC>{self.ipoc}</IPOC>".encode()
        budget = max(deadline, self._sent_at + self.config.cycle)
        while True:
            if self.config.transport == "tcp":
                while (end := self._rx.find(b"</Sen>")) >= 0:
                    reply, self._rx = self._rx[: end + 6], self._rx[end + 6 :]
                    if wanted in reply:
                        return reply if self._rx_arrival <= budget else None
            left = budget - time.monotonic()
            if left <= 0:
                self._woke_late = left < -self.config.cycle / 4
                sock.settimeout(0)  # the final look: only what has arrived already
            else:
                sock.settimeout(left)
            try:
                data, arrival = _recv_stamped(sock)
            except (TimeoutError, BlockingIOError):
                return None
            if self.config.transport == "udp":
                if wanted in data:
                    return data if arrival <= budget else None
                continue
            if not data:
                raise ConnectionResetError
            self._rx += data
            self._rx_arrival = arrival

    def _open_stamped(self, sock: socket.socket) -> socket.socket:
        if sys.platform.startswith("linux"):
            with contextlib.suppress(OSError):
                sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMP, 1)
        return sock

    def _socket(self) -> socket.socket | None:
        if self._sock is not None:
            return self._sock
        if self.config.transport == "udp":
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            if self.config.source_address:
                sock.bind((self.config.source_address, 0))
        else:
            sock = socket.create_connection((self.config.host, self.config.port), timeout=0.05)
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self._rx, self._rx_arrival = b"", 0.0
        self._sock = self._open_stamped(sock)
        return sock

    def _close(self) -> None:
        if self._sock is not None:
            with contextlib.suppress(OSError):
                self._sock.close()
            self._sock = None


def _take_priority(priority: int | None) -> bool:
    """SCHED_FIFO for the calling thread (Linux schedules threads on their own)."""
    if priority is None:
        return False
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError):
        return False
    return True


SO_TIMESTAMP = 29  # Linux: the receive time of each datagram / TCP read, CLOCK_REALTIME


def _recv_stamped(sock: socket.socket) -> tuple[bytes, float]:
    """Data and the monotonic time at which the kernel received it (the read time where
    the kernel gives no timestamp)."""
    data, ancillary, _flags, _addr = sock.recvmsg(65536, 64)
    now_mono, now_real = time.monotonic(), time.time()
    for level, kind, payload in ancillary:
        if level == socket.SOL_SOCKET and kind == SO_TIMESTAMP and len(payload) >= 16:
            seconds, micros = struct.unpack("qq", payload[:16])
            return data, now_mono - max(0.0, now_real - (seconds + micros / 1e6))
    return data, now_mono
