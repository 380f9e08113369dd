"""The robot links against a hostile network (issue 17): every byte sequence is a
``TelegramError`` at worst, the link answers only the robot's own address and port, a dead
link process is restarted, and the guard holds still on non-finite numbers."""

from __future__ import annotations

import contextlib
import dataclasses
import socket
import threading
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.kuka_rsi.endpoint import EndpointConfig, RsiEndpoint
from drivers.kuka_rsi.framing import FramingError, TelegramFramer
from drivers.kuka_rsi.process import RsiLink
from drivers.kuka_rsi.safety import CorrectionGuard
from drivers.kuka_rsi.server import LAYOUT, STATE_FIELDS, LinkConfig, _Loop, serve
from drivers.kuka_rsi.shared import SharedArea
from drivers.kuka_rsi.telegram import (
    TelegramError,
    parse_robot_telegram,
    salvage_ipoc,
)
from simulators.physics.robot import RobotConfig, SimulatedRobot
from simulators.rsi_robot import RobotLinkConfig, SimulatedRsiRobot
from vsd.config import ControlConfig, RsiLinkConfig
from vsd.daemon import rsi_jobs

# each of these ended the link process for good (issue 17), or was taken as a valid value
POISON = [
    "<Rob><IPOC>²</IPOC></Rob>".encode(),
    "<Rob><IPOC>١٢</IPOC></Rob>".encode(),  # Arabic-Indic digits: int() takes them
    "<Rob><IPOC>1</IPOC><DiL>³</DiL></Rob>".encode(),
    b"<Rob><IPOC>" + b"9" * 25 + b"</IPOC></Rob>",  # beyond 2**64
    b'<Rob><IPOC>1</IPOC><Delay D="1e300"/></Rob>',
    b'<Rob><IPOC>1</IPOC><Delay D="2.5"/></Rob>',
    b'<Rob><IPOC>1</IPOC><Digout o1="1e300"/></Rob>',
    b'<Rob><IPOC>1</IPOC><Digout o1="0.5"/></Rob>',
    b'<Rob><IPOC>1</IPOC><Tech C11="inf"/></Rob>',
    b'<Rob><IPOC>1</IPOC><Tech C11="nan"/></Rob>',
    b'<Rob><IPOC>1</IPOC><Tech C11="1e300"/></Rob>',
    b'<Rob><IPOC>1</IPOC><RIst X="1_0" Y="0" Z="0" A="0" B="0" C="0"/></Rob>',
    '<Rob><IPOC>1</IPOC><RIst X="١" Y="0" Z="0" A="0" B="0" C="0"/></Rob>'.encode(),
    b'<Rob><IPOC>1</IPOC><RSol X="-infinity" Y="0" Z="0" A="0" B="0" C="0"/></Rob>',
    b'<Rob><IPOC>1</IPOC><RIst X="1e308" Y="0" Z="0" A="0" B="0" C="0"/></Rob>',
    b'<?xml version="1.0" encoding="latin-1"?><Rob a="\xe9"><IPOC>1</IPOC></Rob>',
]


@pytest.mark.parametrize("telegram", POISON)
def test_poison_telegrams_are_a_telegram_error(telegram):
    with pytest.raises(TelegramError):
        parse_robot_telegram(telegram)


@pytest.mark.parametrize("telegram", POISON)
def test_the_endpoint_survives_poison_and_counts_it(telegram):
    endpoint = RsiEndpoint(EndpointConfig(cycle=0.004))
    reply = endpoint.on_telegram(telegram, 0.0)
    assert endpoint.counters.bad_telegrams == 1 and endpoint.counters.last_error
    if reply.data is not None:  # answered holding still
        assert b'X="0.0000"' in reply.data


@pytest.mark.parametrize("encoding", ["x", "utf-8", "utf-16", "idna", "rot13"])
def test_a_declared_encoding_is_never_looked_up_the_telegram_is_read_as_utf8(encoding):
    """``encoding="x"`` raised LookupError from expat and ended the link process."""
    data = f'<?xml version="1.0" encoding="{encoding}"?><Rob><IPOC>7</IPOC></Rob>'.encode()
    assert parse_robot_telegram(data).ipoc == 7
    reply = RsiEndpoint().on_telegram(data, 0.0)
    assert b"<IPOC>7</IPOC>" in reply.data


def test_plain_telegrams_still_parse_at_the_bounds():
    t = parse_robot_telegram(
        b'<Rob><IPOC> 18446744073709551615 </IPOC><Delay D="3"/><Digout o1="1.0" o2="0"/>'
        b'<RIst X="+1.5E+03" Y="-.5" Z="2." A="0" B="0" C="0"/><DiL>-4</DiL></Rob>'
    )
    assert t.ipoc == 2**64 - 1 and t.delay == 3 and t.digital["Digout.o1"] == 1
    assert t.pose("RIst") == (1500.0, -0.5, 2.0, 0.0, 0.0, 0.0) and t.digital["DiL"] == -4
    assert salvage_ipoc("<Rob><IPOC>²</IPOC>".encode()) is None
    assert salvage_ipoc(b"<Rob><IPOC>" + b"9" * 25 + b"</IPOC></Rob>") is None


# arbitrary XML-ish text: the telegram's own tags and attributes with any values, any
# declaration, any Unicode text (digits of every script included)
_TAGS = st.sampled_from(
    ["Rob", "IPOC", "RIst", "RSol", "AIPos", "Delay", "Tech", "DiL", "Digout", "Sen", "x"]
)
_ATTRS = st.sampled_from(["X", "Y", "Z", "A", "B", "C", "A1", "D", "d", "C11", "o1", "TYPE"])
_VALUES = st.one_of(
    st.text(max_size=12),
    st.sampled_from(["nan", "inf", "-inf", "1e400", "1e308", "²", "١", "1_0", "0x10", "", " "]),
    st.floats().map(repr),
    st.integers(-(2**70), 2**70).map(str),
)


@st.composite
def _xmlish(draw) -> bytes:
    def element(depth: int) -> str:
        tag = draw(_TAGS)
        attrs = draw(st.dictionaries(_ATTRS, _VALUES, max_size=4))
        text = " ".join(f'{k}="{v}"' for k, v in attrs.items())
        inner = draw(st.one_of(_VALUES, st.just("")))
        if depth < 3 and draw(st.booleans()):
            inner += "".join(element(depth + 1) for _ in range(draw(st.integers(0, 4))))
        return f"<{tag} {text}>{inner}</{tag}>"

    declaration = draw(
        st.one_of(
            st.just(""),
            st.text(max_size=10).map(lambda e: f'<?xml version="1.0" encoding="{e}"?>'),
            st.sampled_from(["utf-8", "x", "utf-16", "idna", "rot13", "latin-1", "uu"]).map(
                lambda e: f'<?xml version="1.0" encoding="{e}"?>'
            ),
        )
    )
    ipoc = draw(st.one_of(_VALUES, st.integers(0, 2**66).map(str)))
    body = "".join(element(2) for _ in range(draw(st.integers(0, 5))))
    text = f"{declaration}<Rob>{body}<IPOC>{ipoc}</IPOC></Rob>"
    encoding = draw(st.sampled_from(["utf-8", "utf-16", "latin-1"]))
    return text.encode(encoding, errors="replace")


@given(_xmlish())
@settings(max_examples=400, deadline=None)
def test_arbitrary_xmlish_text_only_ever_raises_telegram_error(data):
    with contextlib.suppress(TelegramError):
        parse_robot_telegram(data)
    salvage_ipoc(data)  # never raises


@given(st.lists(st.one_of(_xmlish(), st.binary(max_size=200)), max_size=12))
@settings(max_examples=150, deadline=None)
def test_any_telegram_sequence_gets_replies_that_hold_the_robot_still(telegrams):
    endpoint = RsiEndpoint(EndpointConfig(cycle=0.004))
    for k, data in enumerate(telegrams):
        reply = endpoint.on_telegram(data, 0.004 * k)
        if reply.data is not None:  # no target was ever set: every reply is a zero
            assert parse_robot_telegram(reply.data.replace(b"Sen", b"Rob")).ipoc >= 0
            assert b'X="0.0000"' in reply.data
        endpoint.poll(0.004 * k + 0.002)


@given(st.lists(st.one_of(_xmlish(), st.binary(max_size=300)), max_size=10))
@settings(max_examples=100, deadline=None)
def test_the_framer_only_ever_raises_framing_error(chunks):
    framer = TelegramFramer(limit=2000)
    for chunk in chunks:
        with contextlib.suppress(FramingError):
            for telegram in framer.feed(chunk):
                with contextlib.suppress(TelegramError):
                    parse_robot_telegram(telegram)


# -- the session lock ------------------------------------------------------------------------

ROBOT, SAME_IP = ("192.168.1.147", 60001), ("192.168.1.147", 60002)


def _job_telegram(ipoc: int, job: float) -> bytes:
    return (
        f'<Rob TYPE="KUKA"><RIst X="1" Y="2" Z="3" A="0" B="0" C="0"/><Tech C11="{job}"/>'
        f"<IPOC>{ipoc}</IPOC></Rob>"
    ).encode()


def test_a_session_locks_to_the_robots_address_and_port():
    endpoint = RsiEndpoint(EndpointConfig(cycle=0.004, session_gap_cycles=100))
    # before any session a telegram that does not parse neither locks nor is answered
    assert endpoint.on_telegram(b"<Rob><IPOC>5</IPOC><x", 0.0, SAME_IP).data is None
    assert endpoint.on_telegram(_job_telegram(10, 0), 0.0, ROBOT).data is not None
    assert endpoint.peer == ROBOT
    for k in range(1, 50):
        now = 0.004 * k
        forged = endpoint.on_telegram(_job_telegram(10 + 4 * k, 1), now, SAME_IP)
        assert forged.data is None and forged.foreign
        poison = endpoint.on_telegram("<Rob><IPOC>²</IPOC></Rob>".encode(), now, SAME_IP)
        assert poison.data is None
        assert endpoint.on_telegram(_job_telegram(10 + 4 * k, 0), now, ROBOT).data is not None
    assert endpoint.counters.foreign == 98 and endpoint.counters.bad_telegrams == 1
    assert endpoint.last.tech["Tech.C11"] == 0.0  # the forged job request was never seen
    # the robot's own telegram that does not parse is still answered (holding still)
    assert endpoint.on_telegram(b"<Rob><RIst X='q'/><IPOC>300</IPOC></Rob>", 0.2, ROBOT).data


def test_the_lock_moves_only_after_the_session_timed_out_and_starts_from_zero():
    endpoint = RsiEndpoint(EndpointConfig(cycle=0.004, session_gap_cycles=100, mode="absolute"))
    endpoint.on_telegram(_job_telegram(1, 0), 0.0, ROBOT)
    endpoint.set_target([0.5, 0, 0, 0, 0, 0], 0.0)
    endpoint.on_telegram(_job_telegram(5, 0), 0.004, ROBOT)
    assert endpoint.guard.total[0] > 0
    # 0.39 s of silence is inside the robot's Timeout of 100 cycles: still locked
    assert endpoint.on_telegram(_job_telegram(9, 0), 0.394, SAME_IP).data is None
    # beyond it: the robot has broken RSI off; a new RSI_ON may come from another port
    moved = endpoint.on_telegram(_job_telegram(900, 0), 0.41, SAME_IP)
    assert moved.data is not None and endpoint.peer == SAME_IP
    assert "session moved" in [e.kind for e in moved.events] and b'X="0.0000"' in moved.data
    assert endpoint.counters.session_moves == 1  # the daemon says it in the log and status
    assert endpoint.on_telegram(_job_telegram(904, 0), 0.414, ROBOT).foreign


# -- the same over loopback: the real link process, the simulated robot, an attacker ---------


def _attack(port: int, stop: threading.Event, sent: list, answers: list) -> None:
    """A second sender on the robot's IP (another port): poison, and forged job requests."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        sock.setblocking(False)
        ipoc = 1_000_000
        while not stop.is_set():
            for data in [*POISON, _job_telegram(ipoc, 1), _job_telegram(ipoc + 4, 2)]:
                sock.sendto(data, ("127.0.0.1", port))
                sent.append(data)
            ipoc += 8
            with contextlib.suppress(BlockingIOError):
                while True:
                    answers.append(sock.recv(65536))
            time.sleep(0.002)


def test_the_link_keeps_answering_the_robot_while_its_ip_sends_poison_and_forged_jobs():
    config = EndpointConfig(cycle=0.004, envelope=(2.0,) * 3 + (0.2,) * 3)
    link_config = LinkConfig(port=0, host="127.0.0.1", endpoint=config, job_input="Tech.C11")
    with RsiLink(link_config).start() as link:
        physics = SimulatedRobot(RobotConfig(cycle=0.004))
        robot_config = RobotLinkConfig(port=link.port, timeout=100)
        with SimulatedRsiRobot(robot_config, physics) as robot:
            deadline = time.monotonic() + 10
            while link.state().counters["replies"] < 20:  # the robot's session first
                assert time.monotonic() < deadline, link.state()
                time.sleep(0.01)
            before = link.state().counters["replies"]
            stop, sent, answers, jobs = threading.Event(), [], [], set()
            attacker = threading.Thread(target=_attack, args=(link.port, stop, sent, answers))
            attacker.start()
            try:
                end = time.monotonic() + 1.5
                while time.monotonic() < end:
                    link.set_target([0.5, 0, 0, 0, 0, 0])
                    jobs.add(link.state().job)
                    time.sleep(0.01)
            finally:
                stop.set()
                attacker.join()
            state = link.state()
            assert link.alive and not robot.broke_off
            assert state.link == "linked"
            assert state.counters["replies"] > before + 50  # it went on answering the robot
            assert answers == []  # the attacker never got a reply
            assert state.counters["foreign_datagrams"] > len(POISON)
            assert jobs == {0.0}  # the forged job requests were never seen
            np.testing.assert_allclose(state.total[0], 0.5, atol=1e-9)


def _reply_with(conn: socket.socket, ipoc: int, buffer: bytearray) -> bytes:
    wanted = f"<IPOC>{ipoc}</IPOC>".encode()
    deadline = time.monotonic() + 5
    while True:
        while (end := buffer.find(b"</Sen>")) >= 0:
            reply = bytes(buffer[: end + 6])
            del buffer[: end + 6]
            if wanted in reply:
                return reply
        conn.settimeout(max(0.01, deadline - time.monotonic()))
        data = conn.recv(65536)
        assert data, "the link closed the robot's connection"
        buffer += data


def test_over_tcp_poison_in_the_robots_stream_is_answered_and_a_second_connection_refused():
    config = EndpointConfig(cycle=0.004)
    link_config = LinkConfig(
        transport="tcp", port=0, host="127.0.0.1", endpoint=config, job_input="Tech.C11"
    )
    with RsiLink(link_config).start() as link:
        robot = socket.create_connection(("127.0.0.1", link.port), timeout=5)
        buffer = bytearray()
        try:
            for k, poison in enumerate(POISON):
                robot.sendall(_job_telegram(100 + 2 * k, 0) + poison)
                assert _reply_with(robot, 100 + 2 * k, buffer)
            intruder = socket.create_connection(("127.0.0.1", link.port), timeout=5)
            with intruder:
                intruder.sendall(_job_telegram(1, 1))
                # closed on it, unanswered (a reset: its telegram was never read)
                with contextlib.suppress(ConnectionResetError):
                    assert intruder.recv(100) == b""
            robot.sendall(_job_telegram(500, 0))
            assert _reply_with(robot, 500, buffer)
        finally:
            robot.close()
        state = link.state()
        assert link.alive and state.counters["refused_connections"] == 1
        assert state.counters["bad_telegrams"] == len(POISON) and state.job == 0.0


def test_over_tcp_a_robot_that_stops_reading_is_cut_off_and_the_link_goes_on():
    """A connection that sends but never reads filled the send buffer and blocked the link
    loop in sendall for good: no watchdog, no daemon commands, no other connection taken,
    closing the link waited for the process to be killed."""
    config = LinkConfig(
        transport="tcp", port=0, host="127.0.0.1", endpoint=EndpointConfig(cycle=0.004)
    )
    with RsiLink(dataclasses.replace(config, realtime_priority=None)).start() as link:
        stuck = socket.socket()
        stuck.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1024)
        stuck.connect(("127.0.0.1", link.port))
        stuck.settimeout(1.0)
        try:
            ipoc, deadline, sending = 0, time.monotonic() + 60, True
            while link.state().counters["socket_errors"] == 0:
                assert time.monotonic() < deadline, "the link never cut the reader off"
                if not sending:
                    time.sleep(0.05)
                    continue
                batch = (f"<Rob><IPOC>{ipoc + k}</IPOC></Rob>" for k in range(100))
                try:
                    stuck.sendall("".join(batch).encode())
                    ipoc += 100
                except TimeoutError:
                    pass  # the link is still busy with what it has
                except OSError:
                    sending = False  # reset: the link cut it off
            robot = socket.create_connection(("127.0.0.1", link.port), timeout=5)
            with robot:
                robot.sendall(_job_telegram(7, 0))
                assert _reply_with(robot, 7, bytearray())
        finally:
            stuck.close()
        assert link.state().counters["socket_errors"] >= 1


def test_the_rsi_socket_binds_to_the_pc_address_not_every_interface():
    rsi = RsiLinkConfig(
        host="0.0.0.0",
        pc_address="127.0.0.1",
        robot_address="127.0.0.1",
        cycle=0.004,
        realtime_priority=None,
    )
    config = rsi_jobs.link_config(rsi, ControlConfig(), port=0)
    assert config.host == "127.0.0.1"
    unset = rsi.model_copy(update={"pc_address": None})  # host set in the YAML: kept
    assert rsi_jobs.link_config(unset, ControlConfig(), port=0).host == "0.0.0.0"
    with RsiLink(config).start() as link, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.2", link.port))  # free there: the link holds 127.0.0.1 only


@pytest.mark.parametrize("robot", ["127.0.0.1", "127.0.0.9"])
def test_without_pc_address_the_link_binds_where_this_pc_reaches_the_robot(robot):
    """Neither ``pc_address`` nor ``host`` in the YAML: the link listened on every
    interface (0.0.0.0); now on the address the kernel's route to the robot leaves from."""
    rsi = RsiLinkConfig.model_validate({"robot_address": robot, "realtime_priority": None})
    assert rsi_jobs.link_config(rsi, ControlConfig(), port=0).host == "127.0.0.1"


def test_with_no_route_to_the_robot_the_link_still_starts_on_every_interface():
    # the broadcast address has no route (EACCES); the configuration refuses it now, so it
    # is built here without validation
    rsi = RsiLinkConfig.model_construct(robot_address="255.255.255.255")
    with pytest.raises(OSError):
        rsi_jobs.address_towards(rsi.robot_address)
    assert rsi_jobs.bind_address(rsi) == "0.0.0.0"


# -- the guard fails closed on numbers --------------------------------------------------------

NAN, INF = float("nan"), float("inf")
FINE_ENVELOPE, FINE_RATE = [5.0] * 3 + [0.5] * 3, [0.02] * 3 + [0.002] * 3


def _with(values: list, index: int, value: float) -> list:
    return [value if i == index else v for i, v in enumerate(values)]


@pytest.mark.parametrize(
    ("envelope", "rate"),
    [
        (_with(FINE_ENVELOPE, 0, NAN), FINE_RATE),  # sent 39.98 mm in 8 s (issue 17)
        ([INF] * 6, [INF] * 6),  # sent 100 mm in one cycle
        (FINE_ENVELOPE, _with(FINE_RATE, 0, NAN)),  # sent 5 mm in one cycle
        (FINE_ENVELOPE, _with(FINE_RATE, 5, INF)),
        ([NAN] * 6, [NAN] * 6),
    ],
)
@pytest.mark.parametrize("mode", ["relative", "absolute"])
def test_a_guard_fed_non_finite_limits_sends_zero_corrections(envelope, rate, mode):
    guard = CorrectionGuard(envelope, rate, mode=mode, stale_after=0.05, cycle=0.004)
    assert guard.refusal
    outputs = []
    for k in range(2000):  # 8 s of a target 100 mm away, kept fresh
        now = 0.004 * (k + 1)
        guard.set_target([100.0, 0, 0, 0, 0, 0], now)
        outputs.append(guard.next_cycle(now))
    assert all(v == 0.0 for out in outputs for v in out)  # relative: zero; absolute: zero total
    assert guard.total == [0.0] * 6
    with pytest.raises(ValueError, match=">= 0"):  # a negative limit is misuse
        CorrectionGuard(_with(FINE_ENVELOPE, 4, -INF), FINE_RATE)


@pytest.mark.parametrize("bad", [NAN, INF, -INF])
def test_a_non_finite_target_is_refused_and_the_guard_holds_still(bad):
    guard = CorrectionGuard(FINE_ENVELOPE, FINE_RATE, mode="relative", stale_after=0.05)
    with pytest.raises(ValueError):
        guard.set_target(_with([1.0] * 6, 2, bad), 0.0)
    assert guard.next_cycle(0.004) == [0.0] * 6


def test_nan_inside_the_guard_state_holds_still_instead_of_moving_on_it():
    guard = CorrectionGuard(FINE_ENVELOPE, FINE_RATE, mode="relative", stale_after=0.05)
    guard.set_target([1.0, 0, 0, 0, 0, 0], 0.0)
    guard._target[1] = NAN  # however it got there
    assert guard.next_cycle(0.004) == [0.0] * 6 and guard.total == [0.0] * 6
    guard.set_target([1.0, 0, 0, 0, 0, 0], 0.004)
    assert guard.next_cycle(0.008)[0] == pytest.approx(0.02)  # a good target moves again


# -- the rate limit holds per cycle of time, whatever the robot's address sends -------------

ROBOT = ("127.0.0.1", 6008)


def _steady(mode: str) -> tuple[RsiEndpoint, float]:
    """An endpoint linked to the robot for a few cycles (IPOC step 4), a target 5 mm away."""
    endpoint = RsiEndpoint(EndpointConfig(mode=mode, rate=tuple(FINE_RATE)))
    now = 0.0
    for k in range(3):
        endpoint.on_telegram(f"<Rob><IPOC>{1000 + 4 * k}</IPOC></Rob>".encode(), now, ROBOT)
        now += 0.004
    endpoint.set_target([5.0, 0, 0, 0, 0, 0], now)
    return endpoint, now


@pytest.mark.parametrize("mode", ["relative", "absolute"])
def test_the_same_ipoc_again_holds_still_and_changes_nothing(mode):
    """20 repeats of one telegram moved the absolute total from 0.02 to 0.42 mm within one
    of the robot's cycles (each repeat was given the whole rate)."""
    endpoint, now = _steady(mode)
    telegram = b"<Rob><IPOC>1012</IPOC></Rob>"
    endpoint.on_telegram(telegram, now, ROBOT)
    assert endpoint.guard.total[0] == pytest.approx(0.02)
    for k in range(20):
        reply = endpoint.on_telegram(telegram, now + 1e-4 * (k + 1), ROBOT)
        held = "0.0200" if mode == "absolute" else "0.0000"
        assert f'X="{held}"'.encode() in reply.data
    assert endpoint.guard.total[0] == pytest.approx(0.02)
    reply = endpoint.on_telegram(b"<Rob><IPOC>1016</IPOC></Rob>", now + 0.004, ROBOT)
    assert endpoint.guard.total[0] == pytest.approx(0.04)  # the next cycle moves on


@pytest.mark.parametrize("mode", ["relative", "absolute"])
def test_a_flood_from_the_robots_address_and_port_moves_no_faster_than_the_rate(mode):
    """Spoofed telegrams with rising IPOCs, 100 within one cycle: each was given the whole
    rate. Now the total moves by at most the rate times (BURST + the cycles that passed)."""
    endpoint, now = _steady(mode)
    for k in range(100):
        endpoint.on_telegram(f"<Rob><IPOC>{1012 + k}</IPOC></Rob>".encode(), now, ROBOT)
        now += 0.004 / 100
    assert 0 < endpoint.guard.total[0] <= FINE_RATE[0] * (2 + 1) * (1 + 1e-9)


@given(st.lists(st.floats(0.2, 1.8), min_size=1, max_size=200))
@settings(max_examples=100, deadline=None)
def test_the_robots_one_telegram_a_cycle_gets_the_whole_rate_despite_arrival_jitter(gaps):
    """Arrivals due a cycle apart, each up to 0.4 cycle early or late (the IPOC one cycle
    on each time): every reply moves by the whole rate towards a far target."""
    guard = CorrectionGuard(FINE_ENVELOPE, FINE_RATE, mode="relative", cycle=0.004)
    due = arrival = 0.0
    for gap in gaps:
        due += 0.004
        arrival = max(arrival + 1e-5, due + (gap - 1.0) * 0.002)  # ±1.6 ms of a 4 ms cycle
        guard.set_target([100.0, 0, 0, 0, 0, 0], arrival)
        assert guard.next_cycle(arrival, cycles=1)[0] == pytest.approx(FINE_RATE[0])


def test_an_endpoint_with_corrupted_limits_replies_zero_and_its_config_refuses_them():
    for bad in (
        dict(envelope=_with(FINE_ENVELOPE, 0, NAN)),
        dict(rate=[INF] * 6),
        dict(cycle=NAN),
        dict(stale_after=INF),
    ):
        with pytest.raises(ValueError, match="finite"):
            EndpointConfig(**bad)
    for bad in (dict(decimals=400), dict(decimals=-1), dict(session_gap_cycles=0)):
        with pytest.raises(ValueError):  # a 400-digit reply would not fit the robot's buffer
            EndpointConfig(**bad)
    endpoint = RsiEndpoint(EndpointConfig(cycle=0.004))
    endpoint.guard.rate[0] = NAN  # defence in depth: the guard itself holds still
    for k in range(50):
        endpoint.set_target([3.0, 0, 0, 0, 0, 0], 0.004 * k)
        reply = endpoint.on_telegram(_job_telegram(1 + 4 * k, 0), 0.004 * k)
        assert b'<RKorr X="0.0000" Y="0.0000" Z="0.0000"' in reply.data


def test_nan_in_the_daemons_command_block_does_not_end_the_link_loop():
    area = SharedArea(LAYOUT)
    try:
        loop = _Loop(LinkConfig(port=0), area, realtime=False)
        area["command"].write([NAN] * 6 + [1.0, 0.0, 0.0, NAN, NAN, NAN])
        loop.commands()  # raised ValueError (int(nan)) before
        assert not loop.shutdown and loop.endpoint.digital_out is None
        reply = loop.answer(_job_telegram(1, 0), 1.0, ROBOT)
        assert b'X="0.0000"' in reply.data  # the NaN target was ignored: holding still
    finally:
        area.close()


class _RefusingSocket(socket.socket):
    """A real UDP socket whose first ``refusals`` sends fail as a full buffer would."""

    refusals = 3

    def sendto(self, data, address):
        if self.refusals > 0:
            self.refusals -= 1
            raise OSError(105, "No buffer space available")
        return super().sendto(data, address)


def test_a_reply_that_cannot_be_sent_is_counted_and_the_link_goes_on():
    area = SharedArea(LAYOUT)
    sock = _RefusingSocket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    robot = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    robot.settimeout(0.2)
    config = LinkConfig(port=0, realtime_priority=None)
    serving = threading.Thread(target=serve, args=(config, area, sock, False))
    serving.start()
    try:
        answered = []
        for ipoc in range(1, 40):
            robot.sendto(_job_telegram(ipoc, 0), sock.getsockname())
            with contextlib.suppress(TimeoutError):
                answered.append(robot.recv(65536))
            if len(answered) >= 3:
                break
        assert len(answered) >= 3  # the link went on answering after the failed sends
        errors = area["state"].read()[STATE_FIELDS.index("socket_errors")]
        assert errors == 3
    finally:
        area["command"].write([0.0] * 8 + [1.0])  # shutdown
        serving.join(5)
        robot.close()
        sock.close()
        area.close()


def test_the_watchdog_sees_a_silent_robot_while_another_sender_floods_the_port():
    config = EndpointConfig(cycle=0.004, watchdog_cycles=5)
    with RsiLink(LinkConfig(port=0, host="127.0.0.1", endpoint=config)).start() as link:
        robot = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        robot.settimeout(1)
        try:
            for ipoc in range(1, 6):  # the robot's session, then it falls silent
                robot.sendto(_job_telegram(ipoc, 0), ("127.0.0.1", link.port))
                robot.recv(65536)
            stop, sent, answers = threading.Event(), [], []
            attacker = threading.Thread(target=_attack, args=(link.port, stop, sent, answers))
            attacker.start()
            try:
                deadline = time.monotonic() + 10
                while link.state().link != "lost":
                    assert time.monotonic() < deadline, "the flood hid the robot's silence"
                    time.sleep(0.01)
            finally:
                stop.set()
                attacker.join()
            assert answers == [] and link.state().counters["links_lost"] == 1
        finally:
            robot.close()


def test_a_message_that_is_not_ascii_is_shown_plain_and_never_ends_the_reply():
    """The fuzzer's found-non-ascii-message: a daemon message with '\\xf0' raised
    UnicodeEncodeError in build_reply (the reply is ASCII)."""
    from drivers.kuka_rsi.telegram import build_reply

    data = build_reply(7, (0.0,) * 6, message="Prüfung \xf0 ✓ <ok>\n")
    assert b"<EStr>Pr?fung ? ? &lt;ok&gt;?</EStr>" in data and data.endswith(b"</Sen>")
