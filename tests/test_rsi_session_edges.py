"""RSI sessions at their edges: the sequences the exported KRL program can play besides the
plain one (a job, vsd's end, RSI_OFF, PTP VSD_NOMINAL, RSI_ON), and what the endpoint and the
daemon's side of the link make of them. A break the endpoint takes for a lost link keeps the
old total; one it takes for RSI off starts the next session from zero. Sans-IO endpoint on a
manual clock; the robot stand-in reports its pose (RIst) as its nominal pose plus the X
correction it holds, so a PTP back to the nominal pose shows in its telegrams."""

from __future__ import annotations

import math

import pytest

from drivers.kuka_rsi.endpoint import EndpointConfig, RsiEndpoint
from drivers.kuka_rsi.server import LAYOUT, STATE_FIELDS, LinkConfig, _Loop, _watching_job_input
from drivers.kuka_rsi.shared import SharedArea

READY, BUSY, DONE, FAILED = 1, 2, 4, 8
CYCLE = 0.004
OFFSET = 1.0  # mm in X: the running job's correction when the program leaves it
NOMINAL = (1.0, 2.0, 3.0, 0.0, 0.0, 0.0)  # the robot's pose at RSI_ON (PTP VSD_NOMINAL)


def _rob(ipoc: int, job: int | None = None, pose: tuple[float, ...] = NOMINAL) -> bytes:
    tech = "" if job is None else f'<Tech C11="{job}" />'
    rist = " ".join(f'{axis}="{value:.4f}"' for axis, value in zip("XYZABC", pose, strict=True))
    return f'<Rob TYPE="KUKA"><RIst {rist}/>{tech}<IPOC>{ipoc}</IPOC></Rob>'.encode()


def _x(reply: bytes | None) -> float:
    assert reply is not None
    text = reply.decode()
    start = text.index(' X="') + 4
    return float(text[start : text.index('"', start)])


class Session:
    """The robot's side on a manual clock: one telegram a cycle, IPOC in milliseconds. It
    holds the X correction it was told (absolute: the last total, relative: the sum of the
    increments) and reports its pose as the nominal pose plus that correction."""

    def __init__(self, endpoint: RsiEndpoint):
        self.endpoint, self.ipoc, self.now = endpoint, 1000, 0.0
        self.peer = ("10.0.0.9", 49152)  # the robot's address and port (UDP)
        self.offset = 0.0  # mm in X: the correction the robot holds
        self.events: list[str] = []  # the last telegram's events

    @property
    def pose(self) -> tuple[float, ...]:
        return (NOMINAL[0] + self.offset, *NOMINAL[1:])

    def cycle(self, job: int | None = None, target: float | None = None) -> bytes | None:
        """One telegram; ``target``: the daemon's job refreshes its target first (hold)."""
        return self.send(_rob(self.ipoc + 4, job, self.pose), target)

    def send(self, telegram: bytes, target: float | None = None) -> bytes | None:
        """``telegram`` as the next cycle's (its IPOC the next one); the robot applies the
        reply's X."""
        self.ipoc, self.now = self.ipoc + 4, self.now + CYCLE
        if target is not None:
            self.endpoint.set_target([target, 0, 0, 0, 0, 0], self.now)
        reply = self.endpoint.on_telegram(telegram, self.now, self.peer)
        self.events = [e.kind for e in reply.events]
        if reply.data is not None:
            x = _x(reply.data)
            self.offset = x if self.endpoint.config.mode == "absolute" else self.offset + x
        return reply.data

    def silence(self, seconds: float) -> list[str]:
        """No telegram reaches vsd for ``seconds`` while RSI stays on (a network hiccup: the
        robot holds its correction): the watchdog's events meanwhile."""
        events = []
        end = self.now + seconds
        while self.now + CYCLE < end:
            self.now += CYCLE
            events += [e.kind for e in self.endpoint.poll(self.now)]
        self.ipoc += round(seconds * 1000)
        return events

    def rsi_off_and_on(self, seconds: float) -> list[str]:
        """RSI_OFF, PTP VSD_NOMINAL, RSI_ON in ``seconds`` (or RSI stopped by its Timeout
        and started again): the robot is back at its nominal pose, its correction zero."""
        events = self.silence(seconds)
        self.offset = 0.0
        return events


def _endpoint(mode: str) -> RsiEndpoint:
    config = EndpointConfig(
        cycle=CYCLE,
        mode=mode,
        watchdog_cycles=5,
        session_gap_cycles=100,  # the robot's Timeout: 0.4 s
        stop_bits=DONE | FAILED,
        end_bits=DONE | FAILED,
        job_input="Tech.C11",
        ready_bits=READY,
    )
    return RsiEndpoint(config)


def _job_running_at_offset(mode: str, offset: float = OFFSET) -> Session:
    """A correction job (Tech.C11 = 2) whose total reached ``offset``, vsd BUSY."""
    endpoint = _endpoint(mode)
    robot = Session(endpoint)
    endpoint.set_status(READY, "vsd: ready")
    robot.cycle(job=0)
    endpoint.set_status(READY | BUSY, "vsd: controlling")
    for _ in range(80):  # 0.02 mm a cycle: 50 cycles to 1 mm
        robot.cycle(job=2, target=offset)
    assert endpoint.guard.total[0] == pytest.approx(offset)
    return robot


@pytest.mark.parametrize("mode", ["absolute", "relative"])
def test_a_program_that_leaves_the_job_before_vsds_end_starts_the_next_session_from_zero(mode):
    # the exported program's own timeout (VSD_TIMEOUT: BRAKE, VSD_RESULT 3) or an abort:
    # it clears the job input while vsd is still BUSY (no DONE, no FAILED, no Stop), waits
    # for the end bits to be clear (they are), RSI_OFF; the next call's PTP VSD_NOMINAL and
    # RSI_ON take 0.2 s, half the robot's Timeout. Its offset is zero then: the endpoint
    # must not go on from the old total (absolute: a 1 mm jump in one cycle)
    robot = _job_running_at_offset(mode)
    endpoint = robot.endpoint
    for _ in range(3):  # the daemon's job still holds its target meanwhile
        robot.cycle(job=0, target=OFFSET)
    assert robot.rsi_off_and_on(0.2) == ["rsi off"]
    assert endpoint.state == "off" and endpoint.counters.links_lost == 0
    first = robot.cycle(job=0)
    assert endpoint.guard.total[0] == 0.0
    assert _x(first) == 0.0


def test_a_job_input_that_stays_set_keeps_a_short_break_a_lost_link():
    # the same break while the robot still asks for its job: a hiccup of the network, the
    # robot holds our offset (absolute) — the endpoint keeps the total
    robot = _job_running_at_offset("absolute")
    assert robot.silence(0.2) == ["link lost"]
    back = robot.cycle(job=2)
    assert robot.endpoint.counters.links_lost == 1
    assert _x(back) == pytest.approx(OFFSET)


def test_a_program_that_keeps_rsi_on_clears_the_withdrawal_with_its_next_job_request():
    # RSI kept on from one job to the next: the next job request (the job input set again)
    # keeps the session, and a hiccup after it is a lost link with the total kept
    robot = _job_running_at_offset("absolute")
    endpoint = robot.endpoint
    robot.cycle(job=0, target=OFFSET)
    robot.cycle(job=2, target=OFFSET)
    assert robot.silence(0.2) == ["link lost"]
    assert _x(robot.cycle(job=2)) == pytest.approx(OFFSET)
    assert endpoint.counters.links_lost == 1


def test_the_link_process_watches_the_job_input_it_publishes():
    watched = _watching_job_input(LinkConfig(job_input="Tech.C11"))
    assert watched.job_input == "Tech.C11"
    assert _watching_job_input(LinkConfig()).job_input is None


def test_a_target_for_an_earlier_session_is_ignored():
    # the daemon's job began in one session; the robot started another (RSI_ON, a new
    # connection): that job's targets move nothing there, a target for this one does
    endpoint = _endpoint("absolute")
    robot = Session(endpoint)
    robot.cycle(job=0)
    began_in = endpoint.session
    endpoint.new_connection()
    endpoint.set_target([OFFSET, 0, 0, 0, 0, 0], robot.now, session=began_in)
    assert _x(robot.cycle(job=0)) == 0.0 and endpoint.guard.total[0] == 0.0
    endpoint.set_target([OFFSET, 0, 0, 0, 0, 0], robot.now, session=endpoint.session)
    assert _x(robot.cycle(job=0)) == pytest.approx(0.02)  # one rate step


def test_a_session_without_a_model_and_without_a_job_ends_in_rsi_off_not_a_lost_link():
    # no model yet: the program's correct or nominal call waits for READY after RSI_ON,
    # gives up (VSD_RESULT 5, 'train first') and does RSI_OFF without asking for a job —
    # every such call counted a lost link and warned; the cell had lost nothing
    endpoint = _endpoint("absolute")
    robot = Session(endpoint)
    endpoint.set_status(0, "vsd: idle")  # no READY
    for _ in range(25):
        robot.cycle(job=0)
    assert robot.rsi_off_and_on(0.2) == ["rsi off"]
    assert endpoint.counters.links_lost == 0 and endpoint.state == "off"
    assert _x(robot.cycle(job=0)) == 0.0


def test_a_break_before_the_job_request_while_ready_is_a_lost_link():
    # READY is set: the program asks for its job next; a break now is not its RSI_OFF
    endpoint = _endpoint("absolute")
    robot = Session(endpoint)
    endpoint.set_status(READY, "vsd: ready")
    for _ in range(25):
        robot.cycle(job=0)
    assert robot.silence(0.2) == ["link lost"]
    assert endpoint.counters.links_lost == 1


def _rsi_off_and_on(robot: Session) -> None:
    robot.endpoint.set_status(READY | DONE, "vsd: ready")
    robot.cycle(job=2)
    robot.endpoint.set_status(READY, "vsd: ready")
    robot.cycle(job=0)
    assert robot.rsi_off_and_on(0.2) == ["rsi off"]


def _long_break(robot: Session) -> None:
    assert robot.rsi_off_and_on(1.0) == ["link lost"]  # longer than the robot's Timeout


def _reconnect(robot: Session) -> None:
    robot.endpoint.new_connection()


def _another_port(robot: Session) -> None:
    assert robot.rsi_off_and_on(1.0) == ["link lost"]  # the old session timed out …
    robot.peer = ("10.0.0.9", 49153)  # … and the robot's next one sends from another port


@pytest.mark.parametrize("mode", ["absolute", "relative"])
@pytest.mark.parametrize("restart", [_rsi_off_and_on, _long_break, _reconnect, _another_port])
def test_a_new_session_starts_at_zero_and_moves_one_rate_step_a_cycle(mode, restart):
    # whatever starts the new session: the old session's target (still fresh after a
    # reconnect) moves nothing (the first reply holds the robot at zero); a target for the
    # new session moves it from zero by one rate step a cycle, never by the old total
    robot = _job_running_at_offset(mode)
    restart(robot)
    assert _x(robot.cycle(job=2)) == 0.0 and robot.endpoint.guard.total[0] == 0.0
    for k in range(1, 4):
        reply = _x(robot.cycle(job=2, target=OFFSET))
        assert reply == pytest.approx(0.02 if mode == "relative" else 0.02 * k)
    assert robot.endpoint.guard.total[0] == pytest.approx(0.06)
    assert robot.endpoint.counters.session_moves == (restart is _another_port)


def test_a_job_refused_before_any_target_ends_its_session_in_rsi_off_at_zero():
    # the robot asks (a position the cell does not have, a model that does not fit): vsd
    # answers FAILED with its Stop at once, nothing was ever asked to move
    endpoint = _endpoint("absolute")
    robot = Session(endpoint)
    endpoint.set_status(READY, "vsd: ready")
    robot.cycle(job=0)
    robot.cycle(job=2)
    endpoint.set_status(READY | FAILED, "vsd: ready")
    assert b"<Stop>1</Stop>" in (robot.cycle(job=2) or b"")
    robot.cycle(job=0)
    assert robot.rsi_off_and_on(0.2) == ["rsi off"]
    assert endpoint.counters.links_lost == 0
    assert _x(robot.cycle(job=0)) == 0.0 and endpoint.guard.total[0] == 0.0


@pytest.mark.parametrize("mode", ["absolute", "relative"])
def test_one_odd_datagram_during_rsi_off_starts_no_session(mode):
    # between jobs (RSI off) one datagram from the robot's address that does not parse —
    # a stray, a garbled late one: it is no RSI_ON. Before, it made the link 'linked' for
    # a few cycles, then a counted lost link and a link-down warning
    robot = _job_running_at_offset(mode)
    endpoint = robot.endpoint
    _rsi_off_and_on(robot)
    robot.ipoc += 4
    odd = endpoint.on_telegram(b"<Rob><RIst X=oops/><IPOC>%d</IPOC></Rob>" % robot.ipoc, robot.now)
    assert odd.data is not None and _x(odd.data) == 0.0  # held still, from zero offset
    assert endpoint.state == "off" and endpoint.counters.bad_telegrams == 1
    assert robot.silence(0.2) == []
    assert endpoint.state == "off" and endpoint.counters.links_lost == 0
    back = robot.cycle(job=0)  # the next job's RSI_ON
    assert endpoint.state == "linked" and _x(back) == 0.0


def test_the_published_pose_keeps_the_instant_of_the_telegram_it_came_in():
    # the daemon pairs the robot's pose with its instant (RsiRobot.pose: last_telegram,
    # RIst, IPOC); a telegram that does not parse brings no pose, so it must not restamp
    # the last one — a training's pose would read one cycle younger than it is
    area = SharedArea(LAYOUT)
    try:
        loop = _Loop(LinkConfig(port=0), area, realtime=False)
        loop.answer(_rob(1000), 1.0)
        loop.sent(1.0)
        bad = loop.answer(b"<Rob><RIst X=oops/><IPOC>1004</IPOC></Rob>", 1.004)
        assert bad.data is not None  # held still, answered
        loop.sent(1.004)
        state = area["state"].read()
        assert state[STATE_FIELDS.index("last_telegram")] == 1.0
        assert state[STATE_FIELDS.index("ipoc")] == 1000
    finally:
        area.close()


# -- RSI off or a hiccup: told apart by the robot's pose --------------------------------------


def _job_end(robot: Session) -> None:
    """vsd's end (DONE with its Stop), the job input cleared: the next break is RSI off."""
    robot.endpoint.set_status(READY | DONE, "vsd: ready")
    robot.cycle(job=2)
    robot.endpoint.set_status(READY, "vsd: ready")
    robot.cycle(job=0)


def _withdrawal(robot: Session) -> None:
    """The program takes its job request back while vsd is still BUSY."""
    for _ in range(3):
        robot.cycle(job=0, target=OFFSET)


@pytest.mark.parametrize("mode", ["absolute", "relative"])
@pytest.mark.parametrize("ending", [_job_end, _withdrawal])
def test_a_program_that_keeps_rsi_on_keeps_its_total_across_a_hiccup_between_jobs(mode, ending):
    # a custom program keeps RSI on after vsd's end; the network drops 0.2 s of telegrams
    # (half the robot's Timeout). The robot still holds 1 mm in X and stands where it was.
    # Before, the break counted as RSI off and the next telegram started from zero:
    # absolute mode sent X = 0 (a -1 mm jump in one cycle), relative mode measured the
    # envelope from the wrong zero (the robot could be driven to 1 mm + the envelope)
    robot = _job_running_at_offset(mode)
    endpoint = robot.endpoint
    ending(robot)
    session = endpoint.session
    assert robot.silence(0.2) == ["rsi off"]  # what it looks like while nothing comes
    back = robot.cycle(job=0)
    assert robot.events == ["link back"]  # a lost link that came back: counted as one
    assert endpoint.counters.links_lost == 1 and endpoint.session == session
    assert endpoint.guard.total[0] == pytest.approx(OFFSET)
    assert _x(back) == pytest.approx(OFFSET if mode == "absolute" else 0.0)
    assert robot.offset == pytest.approx(OFFSET)  # no jump
    # the next job's targets are measured from the robot's true zero: the envelope holds
    for _ in range(400):
        robot.cycle(job=2, target=100.0)
    assert robot.offset == pytest.approx(endpoint.config.envelope[0])


@pytest.mark.parametrize("mode", ["absolute", "relative"])
@pytest.mark.parametrize(
    ("offset", "pause", "seconds"),
    [
        # the exported program's RSI_OFF, PTP VSD_NOMINAL, RSI_ON: its pose moved by -1 mm
        pytest.param(OFFSET, Session.rsi_off_and_on, 0.2, id="rsi-off-and-on"),
        # the robot's RSI stopped itself after its Timeout: zero offset whatever its pose
        pytest.param(OFFSET, Session.silence, 1.0, id="over-the-timeout-same-pose"),
        # 0.002 mm: too small for the pose to tell, and to matter (a tenth of a rate step)
        pytest.param(0.002, Session.silence, 0.2, id="about-zero-same-pose"),
        pytest.param(0.002, Session.rsi_off_and_on, 0.2, id="about-zero-pose-moved"),
    ],
)
def test_a_break_after_a_jobs_end_starts_from_zero_unless_the_pose_says_otherwise(
    mode, offset, pause, seconds
):
    robot = _job_running_at_offset(mode, offset)
    endpoint = robot.endpoint
    _job_end(robot)
    session = endpoint.session
    assert pause(robot, seconds) == ["rsi off"]
    back = robot.cycle(job=0)
    assert robot.events == ["rsi on"] and endpoint.session == session + 1
    assert endpoint.guard.total[0] == 0.0 and _x(back) == 0.0
    assert endpoint.counters.links_lost == 0


@pytest.mark.parametrize("mode", ["absolute", "relative"])
def test_a_non_finite_pose_at_the_breaks_end_decides_nothing(mode):
    # the first telegram after the hiccup carries RIst X="nan": it does not parse, starts no
    # session and is answered at rest (zero). Relative mode: a zero increment changes
    # nothing, the next valid telegram's pose decides (the same pose: the total is kept).
    # Absolute mode: the robot has been told a total of zero — that is its offset now,
    # whichever the break was — so the next valid telegram starts from zero whatever its
    # pose (sending the old total then would be a second jump)
    robot = _job_running_at_offset(mode)
    endpoint = robot.endpoint
    _job_end(robot)
    robot.silence(0.2)
    pose = robot.pose
    bad = _rob(robot.ipoc + 4, 0, pose).replace(b'X="2.0000"', b'X="nan"')
    assert _x(robot.send(bad)) == 0.0 and endpoint.state == "off"
    back = robot.send(_rob(robot.ipoc + 4, 0, pose))  # a real robot's pose lags its command
    kept = mode == "relative"
    assert endpoint.guard.total[0] == pytest.approx(OFFSET if kept else 0.0)
    assert _x(back) == 0.0
    assert robot.events == (["link back"] if kept else ["rsi on"])


@pytest.mark.parametrize("mode", ["absolute", "relative"])
def test_a_telegram_without_a_pose_after_the_break_is_a_new_sessions_first(mode):
    # the session's telegrams carried RIst; one without it is a context's first telegram
    # (a first telegram may hold only its IPOC): RSI was switched on anew
    robot = _job_running_at_offset(mode)
    endpoint = robot.endpoint
    _job_end(robot)
    session = endpoint.session
    robot.silence(0.2)
    back = robot.send(b'<Rob TYPE="KUKA"><IPOC>%d</IPOC></Rob>' % (robot.ipoc + 4))
    assert endpoint.session == session + 1 and endpoint.guard.total[0] == 0.0
    assert _x(back) == 0.0


def test_a_rotation_across_plus_minus_180_degrees_is_a_small_one():
    # A = 179.9990 before the break, -179.9995 after: 0.0015 degrees apart, the same pose
    robot = _job_running_at_offset("absolute")
    endpoint = robot.endpoint
    _job_end(robot)
    before = (*robot.pose[:3], 179.999, 0.0, 0.0)
    robot.send(_rob(robot.ipoc + 4, 0, before))
    robot.silence(0.2)
    robot.send(_rob(robot.ipoc + 4, 0, (*robot.pose[:3], -179.9995, 0.0, 0.0)))
    assert robot.events == ["link back"] and endpoint.guard.total[0] == pytest.approx(OFFSET)


def test_poses_are_compared_by_distance_and_rotation_angle_not_euler_angle_by_angle():
    from drivers.kuka_rsi.endpoint import _displacement

    # the same orientation in two spellings of its Euler angles: nothing moved
    assert _displacement((1, 2, 3, 0, 0, 0), (1, 2, 3, 180, 180, 180), True) < 1e-9
    # 0.01 degrees about Z, 0.003 mm in X and Y: the angle and the distance, exactly
    assert _displacement((1, 2, 3, 30, 0, 0), (1, 2, 3, 30.01, 0, 0), True) == pytest.approx(0.01)
    assert _displacement((0,) * 6, (0.003, 0.004, 0, 0, 0, 0), True) == pytest.approx(0.005)
    # a non-finite value: never the same pose, wherever it stands
    assert _displacement((0,) * 6, (0, 0, 0, 0, 0, math.nan), True) == math.inf
    assert _displacement((0,) * 6, (0, math.nan, 0, 0, 0, 0), False) == math.inf
    # axis angles: the largest difference
    assert _displacement((10, 20, 0, 0, 0, 0), (10, 20.006, 0, 0, 0, 0), False) == pytest.approx(
        0.006
    )
