"""The RSI endpoint, sans-IO: feed it a received telegram and the time, get the reply to
send at once and what happened. No sockets, no sleeping: the I/O loop (``server``) moves
bytes and passes ``now``; a watchdog check is ``poll(now)``.

States (the link as the robot drives it):

    state      event                          next       output
    ---------  -----------------------------  ---------  --------------------------------
    idle       telegram                       linked     reply; guard restarted (RSI_ON)
    linked     telegram                       linked     reply
    linked     no telegram for `watchdog`     lost       event "link lost"
    linked     … after a job's end, or after  off        event "rsi off" (the program's RSI_OFF)
               the robot took its job back
    off        telegram at another pose, or   linked     event "rsi on"; reply; guard restarted
               after the robot's Timeout
    off        telegram at the same pose,     linked     event "link back", counted as a lost
               the old total not ~0                      link; reply; total kept (a hiccup)
    lost       telegram                       linked     event "link back"; reply; guard
                                                         restarted if the silence outlasted
                                                         the robot's Timeout (a new RSI_ON)

RSI off or a hiccup (``off`` above): a break after a job's end, a withdrawn job request or a
not-ready call is the exported program's RSI_OFF, PTP VSD_NOMINAL, RSI_ON — the robot's
offset is zero after it — or, for a program that keeps RSI on, a network hiccup after which
the robot still holds the old total T. The robot's pose tells them apart: after the PTP it
stands at the nominal pose, T away from where the old session left it; after a hiccup it
stands where it was. So the first valid telegram after such a break (shorter than the
Timeout) is compared with the last one before it (RIst for Cartesian corrections, AIPos for
axis corrections): the same pose within ``POSE_TOLERANCE`` (distance in mm and rotation
angle in degrees; axis by axis for axes) while T exceeds it keeps the session and its
total; anything else starts a new one from zero, as every break after the Timeout does.
Where the pose cannot decide, the safe side:
- a total within the tolerance: it cannot matter (a step of at most the tolerance, in
  absolute mode, if the guess is wrong) and the pose could not show it: a new session;
- no pose on either side of the break (the SEND list has none: nothing to compare; or the
  first telegram holds only its IPOC, which is a context's first telegram): a new session,
  as the exported program does — such a cell keeps the older rule;
- a telegram that does not parse (a non-finite RIst included) decides nothing and is
  answered at rest with zero. In relative mode that is a zero increment: the next valid
  telegram's pose decides. In absolute mode there is no answer safe for both cases (the
  old total is a jump of T for a robot at zero, zero a jump of -T for one at T); zero is
  right for the exported program, and once it went out it is the robot's offset either
  way, so the next telegram starts from zero whatever its pose (never T again: a second
  jump). From there the guard ramps at its rate limit and clips to the envelope around
  the offset the robot truly holds.
What the pose cannot see: a program that moves the robot with RSI on across a hiccup
between jobs, or a robot still settling when the link broke, looks moved: a new session
from zero, as before (absolute mode: the old step of -T).

A telegram that does not parse still gets a reply holding the robot still (zero increment /
held total; zero while no session runs) when its IPOC can be read, and is counted: the reply
is never skipped for anything but an unreadable IPOC. It starts no session: only a valid
telegram takes the link out of idle or off.

The session lock (UDP, where any socket on the robot's IP can send): the first valid
telegram locks the session to its sender's address and port. Datagrams from any other
sender are counted as foreign and never parsed nor answered — not even its job request is
seen — until the locked sender has been silent for the robot's Timeout
(``session_gap_cycles``); then the next valid telegram locks again. A telegram that does
not parse never takes the lock, and is answered only when it comes from the locked sender.
TCP passes no peer: its one accepted connection is the lock.

Errors: ``on_telegram`` and ``poll`` never raise, whatever the bytes (a telegram that does not
parse is a counted "bad telegram"); ``EndpointConfig`` raises ``ValueError`` for settings
that are not usable (non-finite numbers included); ``set_target`` raises ``ValueError`` for
a non-finite target.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

from drivers.kuka_rsi.safety import CorrectionGuard
from drivers.kuka_rsi.telegram import (
    CORRECTION_ELEMENTS,
    RobotTelegram,
    TelegramError,
    build_reply,
    parse_robot_telegram,
    salvage_ipoc,
)

# off: the robot ended RSI after a job's Stop (the program's RSI_OFF, expected between jobs)
IDLE, LINKED, LOST, OFF = "idle", "linked", "lost", "off"
STEP_AGREEMENT = 3  # equal IPOC steps in a row before the step is taken as the robot's
# mm (distance) and degrees (rotation angle, axis angles): two poses of a robot standing
# under RSI agree within this. A standing robot's actual pose moves by its servo dither —
# micrometres, ten-thousandths of a degree — and is sent with 3 or 4 decimals; 0.005 is five
# units of the third decimal, above both, and a quarter of the default rate step (0.02 mm),
# so a total small enough to hide in it is a small step however the break is taken
POSE_TOLERANCE = 0.005
# the pose a correction element's offset shows in (Cartesian: RIst, in BASE like RKorr)
POSE_OF_CORRECTION = {"RKorr": "RIst", "AK": "AIPos", "AKorr": "AIPos"}


@dataclass
class EndpointConfig:
    cycle: float = 0.004  # s: 0.004 (IPO_FAST) or 0.012 (IPO)
    mode: str = "relative"
    sentype: str = "ImFree"
    element: str = "RKorr"
    envelope: tuple[float, ...] = (5.0, 5.0, 5.0, 0.5, 0.5, 0.5)  # mm, deg: total offset per DOF
    rate: tuple[float, ...] = (0.02, 0.02, 0.02, 0.002, 0.002, 0.002)  # per cycle
    stale_after: float = 0.05  # s without a new target: not fresh
    watchdog_cycles: int = 5  # missing telegrams until the link counts as lost
    # silence after which the robot has certainly broken RSI off (its Timeout, 100 cycles
    # in the shipped contexts): the next telegram starts a new session from zero offset
    session_gap_cycles: int = 100
    decimals: int = 4
    # status bits after which every reply carries <Stop>1</Stop> (0: never): a job's end
    # (DONE, FAILED) ends the robot's RSI_MOVECORR through its context's STOP object
    stop_bits: int = 0
    # status bits of a job's end (DONE, FAILED): after them the robot program ends RSI
    # (RSI_OFF, or ST_OFF on a KR C2, which gets no Stop), so the next break is RSI off
    end_bits: int = 0
    # the input element carrying the robot's job request (e.g. "Tech.C11"; None: not
    # watched): the program that takes its request back without vsd's end (its own timeout,
    # an abort) leaves RSI next as well, so the next break is RSI off there too
    job_input: str | None = None
    # status bits without which the program asks for no job (correct and nominal wait for
    # READY) and ends RSI after its wait: with ``job_input`` watched, a break in a session
    # that asked for no job while they are not set is RSI off too (0: never)
    ready_bits: int = 0

    def __post_init__(self) -> None:
        if self.cycle <= 0:
            raise ValueError("the cycle must be > 0 s")
        if self.element not in CORRECTION_ELEMENTS:
            raise ValueError(f"correction element must be one of {sorted(CORRECTION_ELEMENTS)}")
        if len(self.envelope) != len(CORRECTION_ELEMENTS[self.element]):
            raise ValueError(
                f"{self.element} needs {len(CORRECTION_ELEMENTS[self.element])} "
                "envelope and rate values"
            )
        # `not x >= 1`: NaN compares false both ways and would pass `x < 1`
        if not (math.isfinite(self.watchdog_cycles) and self.watchdog_cycles >= 1):
            raise ValueError(
                f"watchdog_cycles must be a finite number >= 1: {self.watchdog_cycles}"
            )
        if not (math.isfinite(self.session_gap_cycles) and self.session_gap_cycles >= 1):
            raise ValueError(
                f"session_gap_cycles must be a finite number >= 1: {self.session_gap_cycles}"
            )
        if not self.stale_after >= 0:
            raise ValueError(f"stale_after must be >= 0 s: {self.stale_after}")
        numbers = (self.cycle, self.stale_after, *self.envelope, *self.rate)
        if not all(math.isfinite(float(v)) for v in numbers):
            raise ValueError(
                f"cycle, stale_after, envelope and rate must be finite: {self.cycle}, "
                f"{self.stale_after}, {self.envelope}, {self.rate}"
            )
        if any(float(v) < 0 for v in (*self.envelope, *self.rate)):
            raise ValueError("envelope and rate must be >= 0")
        if self.session_gap_cycles < 1 or not 0 <= self.decimals <= 8:
            raise ValueError("session_gap_cycles must be >= 1 and decimals 0 to 8")


@dataclass
class Counters:
    telegrams: int = 0
    replies: int = 0
    bad_telegrams: int = 0  # did not parse (replied to if the IPOC was readable)
    unanswerable: int = 0  # no readable IPOC: no reply possible
    missed_cycles: int = 0  # IPOC gaps: telegrams we never saw
    robot_delay: int = 0  # the robot's own Delay counter (late replies it saw)
    links_lost: int = 0
    ipoc_jumps: int = 0  # IPOC leapt further than the time that passed allows
    foreign: int = 0  # datagrams from a sender other than the session's (never answered)
    session_moves: int = 0  # a new session locked to another sender than the last one
    last_error: str = ""


@dataclass
class Event:
    kind: str  # "link up", "link lost", "link back", "bad telegram"
    detail: str = ""


@dataclass
class Reply:
    data: bytes | None
    telegram: RobotTelegram | None
    events: list[Event] = field(default_factory=list)
    foreign: bool = False  # from another sender than the session's: not even parsed


class RsiEndpoint:
    def __init__(self, config: EndpointConfig | None = None):
        self.config = config = config or EndpointConfig()
        self.guard = CorrectionGuard(
            config.envelope,
            config.rate,
            mode=config.mode,
            stale_after=config.stale_after,
            cycle=config.cycle,
        )
        self.counters = Counters()
        self.state = IDLE
        self.last: RobotTelegram | None = None
        self.last_time: float | None = None
        self._ipoc_step: int | None = None
        self._step_seen: tuple[int, int] = (0, 0)  # (step, how many in a row) while learning
        self._last_valid_time = 0.0
        self._bad_since_valid = 0  # telegrams that arrived but did not parse
        self.digital_out: int | None = None  # the daemon's status bits for the robot (DiO)
        self.message: str | None = None  # the daemon's state, shown on the robot (EStr)
        self._message_sent: str | None = None
        self.peer: object = None  # the session's sender (address, port), once locked
        # a job's end (its Stop, or its DONE / FAILED) went out and no new motion was asked
        # for since: the robot's program leaves RSI (the exported KRL: RSI_OFF, PTP
        # VSD_NOMINAL, RSI_ON for the next job), so the next break of the link ends the session
        self._stopped = False
        # the robot took its job request back (non-zero, then zero) while no job's end went
        # out: its program left the job and ends RSI; its next job request clears it
        self._withdrawn = False
        self._asked = False  # the robot's job input is non-zero in its last telegram
        self._asked_in_session = False  # the robot asked for a job in this session
        # absolute mode, RSI off: a reply told the robot a total of zero (a telegram that did
        # not parse, answered at rest), so zero is its offset whatever the break was
        self._told_zero = False
        # RSI sessions so far (RSI_ON, a new connection): the current one's number, from 1
        self.session = 0

    @property
    def pose_time(self) -> float | None:
        """When the last telegram that parsed arrived: the instant of ``last``'s pose (a
        telegram that does not parse brings none; None before the first)."""
        return self._last_valid_time if self.last is not None else None

    def locked_out(self, peer: object, now: float) -> bool:
        """A datagram from ``peer`` belongs to another sender than the session's."""
        if peer is None or self.peer is None or peer == self.peer:
            return False
        silent = now - self._last_valid_time
        return silent <= self.config.session_gap_cycles * self.config.cycle

    def on_telegram(self, data: bytes, now: float, peer: object = None) -> Reply:
        """``peer``: the sender (UDP address and port), for the session lock."""
        if self.locked_out(peer, now):
            self.counters.foreign += 1
            return Reply(None, None, [], foreign=True)
        events: list[Event] = []
        self.counters.telegrams += 1
        telegram: RobotTelegram | None  # None: it did not parse
        ipoc: int | None
        try:
            telegram = parse_robot_telegram(data)
            ipoc = telegram.ipoc
        except TelegramError as exc:
            telegram, ipoc = None, salvage_ipoc(data)
            self.counters.bad_telegrams += 1
            self.counters.last_error = str(exc)
            events.append(Event("bad telegram", str(exc)))
            if peer is not None and peer != self.peer:
                ipoc = None  # not the session's sender (or no session yet): no answer
            if ipoc is None:
                self.counters.unanswerable += 1
                return Reply(None, None, events)
        if peer is not None and telegram is not None and peer != self.peer:
            if self.peer is not None:  # the old session timed out: this is a new RSI_ON
                events.append(Event("session moved", f"from {self.peer} to {peer}"))
                self.counters.session_moves += 1
                self._new_session()
                self.last, self._ipoc_step, self._step_seen = None, None, (0, 0)
            self.peer = peer
        if telegram is None and self.state in (IDLE, OFF):
            return self._answer_at_rest(ipoc, events)
        if self.state != LINKED:
            self._resume(telegram, now, events)
        elif self.last is not None and telegram is not None:
            self._track_ipoc(ipoc, now - self._last_valid_time)
        self.last_time = now
        if telegram is None:
            # unreadable content: hold still (relative: zero, absolute: the same total)
            self._bad_since_valid += 1
            held = self.config.mode == "absolute"
            correction = list(self.guard.total) if held else [0.0] * len(self.guard.total)
        else:
            self._last_valid_time, self._bad_since_valid = now, 0
            if telegram.delay is not None:
                self.counters.robot_delay = telegram.delay
            cycles = self._cycles_since(telegram.ipoc)
            self.last = telegram
            self._watch_job_request(telegram)
            correction = self.guard.next_cycle(now, cycles)
        # the message goes out once per change: the robot shows every EStr it receives
        message = self.message if self.message != self._message_sent else None
        self._message_sent = self.message
        stop = self._stop_asked()
        self._stopped = self._stopped or self._job_ended()  # the session ends at the next break
        return Reply(self._reply(ipoc, correction, message, stop), telegram, events)

    def _reply(
        self, ipoc: int, correction: list[float], message: str | None = None, stop: bool = False
    ) -> bytes:
        self.counters.replies += 1
        return build_reply(
            ipoc,
            correction,
            sentype=self.config.sentype,
            element=self.config.element,
            decimals=self.config.decimals,
            digital_out=self.digital_out,
            message=message,
            stop=stop,
        )

    def _answer_at_rest(self, ipoc: int, events: list[Event]) -> Reply:
        """A telegram that does not parse while no session runs (before the first, during
        RSI off) is no RSI_ON: the link stays as it was; the reply holds still from zero
        offset (the robot's, should a new session have begun)."""
        self._told_zero = self._told_zero or self.config.mode == "absolute"
        return Reply(self._reply(ipoc, [0.0] * len(self.guard.total)), None, events)

    def _resume(self, telegram: RobotTelegram | None, now: float, events: list[Event]) -> None:
        """Telegrams again after none: the same RSI session, or a new one from zero offset."""
        gap = self.config.session_gap_cycles * self.config.cycle
        long_break = self.last_time is None or now - self.last_time > gap
        if self.state == OFF and not long_break and self._session_went_on(telegram):
            self.counters.links_lost += 1  # it was a lost link after all: the operator sees it
            events.append(Event("link back", "the robot stands where it was: RSI stayed on"))
        else:
            events.append(Event({IDLE: "link up", OFF: "rsi on"}.get(self.state, "link back")))
            if self.state in (IDLE, OFF) or long_break:
                self._new_session()  # the robot starts from zero offset
        self._ipoc_step, self._step_seen, self._told_zero = None, (0, 0), False
        self.state = LINKED

    def _session_went_on(self, telegram: RobotTelegram | None) -> bool:
        """After a break taken for RSI off: does the robot still hold the old total (a
        hiccup of a program that keeps RSI on)? Only when its pose did not move, the total
        is large enough for the pose to show it, and no reply told it zero meanwhile."""
        if telegram is None or self.last is None or self._told_zero:
            return False
        name = POSE_OF_CORRECTION[self.config.element]
        cartesian = name == "RIst"
        total = self.guard.total
        if not _displacement([0.0] * len(total), total, cartesian) > POSE_TOLERANCE:
            return False  # too small to tell, and to matter
        before, after = self.last.pose(name), telegram.pose(name)
        if before is None or after is None:
            return False  # nothing to compare, or a context's first telegram: RSI_ON
        return _displacement(before, after, cartesian) <= POSE_TOLERANCE

    def _new_session(self) -> None:
        """RSI_ON: the robot's offset is zero, nothing of the last session's end holds."""
        self.session += 1
        self.guard.restart()
        self._stopped = self._withdrawn = self._asked = self._asked_in_session = False

    def _watch_job_request(self, telegram: RobotTelegram) -> None:
        """A job request taken back before vsd's end went out marks the session's end (the
        exported program clears it, then RSI_OFF); a new request unmarks it."""
        name = self.config.job_input
        if name is None:
            return
        value = telegram.tech.get(name, telegram.digital.get(name))
        asked = value is not None and round(value) != 0
        if asked:
            self._withdrawn, self._asked_in_session = False, True
        elif self._asked and not self._job_ended():
            self._withdrawn = True
        self._asked = asked

    def _session_over(self) -> bool:
        """Does the robot's program end RSI next (its RSI_OFF, not a lost link)? After a
        job's end, after it took its job back, or when it asked for none and cannot."""
        return self._stopped or self._withdrawn or self._not_ready()

    def _not_ready(self) -> bool:
        """A session without a job request while vsd is not ready: the program's wait for
        READY gives up (no model: 'train first') and it ends RSI."""
        if self.config.job_input is None or not self.config.ready_bits:
            return False
        ready = bool(self.digital_out and self.digital_out & self.config.ready_bits)
        return not (self._asked_in_session or ready)

    def _stop_asked(self) -> bool:
        """Do the daemon's status bits end the robot's RSI_MOVECORR (a job's end)?"""
        return bool(self.digital_out and self.digital_out & self.config.stop_bits)

    def _job_ended(self) -> bool:
        """Do the daemon's status bits say that a job ended (with a Stop or without)?"""
        bits = self.config.stop_bits | self.config.end_bits
        return bool(self.digital_out and self.digital_out & bits)

    def _cycles_since(self, ipoc: int) -> int | None:
        """The robot's cycles since its previous telegram, by its IPOC clock (None until
        the IPOC step is known): a ramp then follows the robot's time, not our arrival
        jitter."""
        if self.last is None or not self._ipoc_step:
            return None
        step = ipoc - self.last.ipoc
        return step // self._ipoc_step if 0 <= step <= 8 * self._ipoc_step else None

    def _track_ipoc(self, ipoc: int, elapsed: float) -> None:
        """Count the telegrams that never arrived. The IPOC step is learnt (a controller
        counts milliseconds, simulators often +1): the smallest positive step seen. A gap
        of more cycles than could have passed in the time since the last telegram is a jump
        of the robot's clock, not lost telegrams."""
        assert self.last is not None  # called once a telegram is known
        step = ipoc - self.last.ipoc
        if step <= 0:
            return
        self._learn_step(step)
        if self._ipoc_step is None:
            return
        missed = step // self._ipoc_step - 1 - self._bad_since_valid
        if missed <= 0:
            return
        if elapsed < (missed + 1 + self._bad_since_valid) * self.config.cycle / 2:
            self.counters.ipoc_jumps += 1
        else:
            self.counters.missed_cycles += missed

    def _learn_step(self, step: int) -> None:
        """The IPOC step is the smallest positive step seen ``STEP_AGREEMENT`` times in a
        row: one odd step (a clock glitch, a duplicate) would make every later regular
        step look like lost telegrams."""
        seen, count = self._step_seen
        count = count + 1 if step == seen else 1
        self._step_seen = (step, count)
        if count >= STEP_AGREEMENT and (self._ipoc_step is None or step < self._ipoc_step):
            self._ipoc_step = step

    def poll(self, now: float) -> list[Event]:
        """The watchdog: a link without telegrams for ``watchdog_cycles`` cycles is lost."""
        if self.state == LINKED and self.last_time is not None:
            silent = now - self.last_time
            if silent > self.config.watchdog_cycles * self.config.cycle:
                if self._session_over():  # the program's RSI_OFF, not a loss
                    self.state = OFF
                    return [Event("rsi off", f"no telegram for {silent * 1e3:.1f} ms")]
                self.state = LOST
                self.counters.links_lost += 1
                return [Event("link lost", f"no telegram for {silent * 1e3:.1f} ms")]
        return []

    def new_connection(self) -> None:
        """TCP: the robot connected anew — its program opened RSI again (ST_ETHERNET, ST_ON):
        a new session from zero offset, however short the break."""
        self._new_session()
        self.last, self._ipoc_step, self._step_seen = None, None, (0, 0)

    def set_target(
        self,
        target: Sequence[float],
        now: float,
        speed: float | None = None,
        session: int | None = None,
    ) -> None:
        """``speed`` (units/s, > 0): approach the target no faster than that. ``session``:
        the session the target was meant for (None: this one); a target for an earlier one
        is ignored — its job began from another session's offset, the robot's is zero now."""
        if session is not None and session != self.session:
            return
        if self._stopped and not self._job_ended():
            self._stopped = False  # a new job's motion in the same session (RSI kept on)
        self.guard.set_target(target, now, speed or None)

    def stop(self) -> None:
        self.guard.stop()

    def set_status(self, digital_out: int | None, message: str | None) -> None:
        """What every reply tells the robot besides the correction: status bits and a text."""
        self.digital_out, self.message = digital_out, message


def _displacement(before: Sequence[float], after: Sequence[float], cartesian: bool) -> float:
    """How far ``after`` is from ``before``: for a Cartesian pose (X Y Z A B C) the larger of
    the distance (mm) and the angle of the rotation between the two orientations (degrees,
    whatever the Euler angles: across ±180° and near B = ±90° too), which is exactly the
    size of a base-frame correction that turns one into the other; for axis angles the
    largest difference. A non-finite value is infinitely far: such poses never agree
    (``max`` would drop a NaN that is not first)."""
    if not all(math.isfinite(v) for v in (*before, *after)):
        return math.inf
    if not cartesian:
        return max(abs(a - b) for a, b in zip(before, after, strict=True))
    distance = math.dist(before[:3], after[:3])
    first, second = _orientation(*before[3:6]), _orientation(*after[3:6])
    # R = firstᵀ · second; its angle from the trace (cos) and the skew part (sin): exact
    # near zero too, where acos of the trace alone loses the small angle
    r = [[sum(first[k][i] * second[k][j] for k in range(3)) for j in range(3)] for i in range(3)]
    sine = math.hypot(r[2][1] - r[1][2], r[0][2] - r[2][0], r[1][0] - r[0][1]) / 2
    cosine = (r[0][0] + r[1][1] + r[2][2] - 1) / 2
    return max(distance, math.degrees(math.atan2(sine, cosine)))


def _orientation(a: float, b: float, c: float) -> list[list[float]]:
    """KUKA's A B C (degrees: A about Z, then B about Y, then C about X) as a rotation
    matrix, Rz(A)·Ry(B)·Rx(C)."""
    ca, sa = math.cos(math.radians(a)), math.sin(math.radians(a))
    cb, sb = math.cos(math.radians(b)), math.sin(math.radians(b))
    cc, sc = math.cos(math.radians(c)), math.sin(math.radians(c))
    return [
        [ca * cb, ca * sb * sc - sa * cc, ca * sb * cc + sa * sc],
        [sa * cb, sa * sb * sc + ca * cc, sa * sb * cc - ca * sc],
        [-sb, cb * sc, cb * cc],
    ]
