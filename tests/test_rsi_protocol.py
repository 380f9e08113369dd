"""RSI sans-IO core: telegrams, framing, the correction guard and the endpoint state machine,
against the golden telegrams of docs/protocols/kuka-rsi.md and hostile input."""

from __future__ import annotations

import contextlib
import itertools
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.kuka_rsi.endpoint import EndpointConfig, RsiEndpoint
from drivers.kuka_rsi.framing import FramingError, TelegramFramer
from drivers.kuka_rsi.safety import CorrectionGuard
from drivers.kuka_rsi.telegram import (
    TelegramError,
    build_reply,
    parse_robot_telegram,
    salvage_ipoc,
)

GOLDEN_ROB = (
    b'<Rob TYPE="KUKA"><RIst X="1200.0" Y="-350.0" Z="900.0" A="0.0" B="90.0" C="0.0" />'
    b'<RSol X="1200.0" Y="-350.0" Z="900.0" A="0.0" B="90.0" C="0.0" /><AIPos A1="0.1" '
    b'A2="-90.0" A3="90.0" A4="0.0" A5="90.0" A6="0.0" /><Delay D="0" /><IPOC>299</IPOC></Rob>'
)
GOLDEN_SEN = (
    b'<Sen Type="ImFree"><EStr>vsd: control</EStr><RKorr X="0.0100" Y="0.0000" Z="-0.0020" '
    b'A="0.0000" B="0.0000" C="0.0000" /><DiO>0</DiO><IPOC>299</IPOC></Sen>'
)


def test_golden_robot_telegram_parses():
    t = parse_robot_telegram(GOLDEN_ROB)
    assert t.ipoc == 299 and t.type == "KUKA" and t.delay == 0
    assert t.pose("RIst") == (1200.0, -350.0, 900.0, 0.0, 90.0, 0.0)
    assert t.pose("AIPos") == (0.1, -90.0, 90.0, 0.0, 90.0, 0.0)
    assert t.pose("MACur") is None


def test_golden_reply_is_built_byte_for_byte():
    reply = build_reply(299, [0.01, 0, -0.002, 0, 0, 0], message="vsd: control", digital_out=0)
    assert reply == GOLDEN_SEN


@pytest.mark.parametrize(
    "telegram",
    [
        # KUKA's own spelling, newlines and indentation, another element order
        b'<Rob Type="KUKA">\n  <Delay D="3"/>\n  <RIst X="1" Y="2" Z="3" A="4" B="5" C="6"/>\n'
        b"  <IPOC> 4294967296004 </IPOC>\n</Rob>\n",
        # an IPOC-only first telegram (RSI 2.x)
        b"<Rob><IPOC>12</IPOC></Rob>",
        # unknown elements and IO are kept, not fatal
        b'<Rob TYPE="KUKA"><Digout o1="1" o2="0" o3="1"/><DiL>5</DiL><Tech C11="0.5"/>'
        b'<Source1>17.25</Source1><FooBar a="b"/><IPOC>7</IPOC></Rob>',
    ],
)
def test_telegram_variants_are_understood(telegram):
    t = parse_robot_telegram(telegram)
    assert t.ipoc in (4294967296004, 12, 7)
    if t.ipoc == 4294967296004:  # beyond 2^32
        assert t.pose("RIst") == (1, 2, 3, 4, 5, 6) and t.delay == 3
    if t.ipoc == 7:
        assert t.digital == {"Digout.o1": 1, "Digout.o2": 0, "Digout.o3": 1, "DiL": 5}
        assert t.tech == {"Tech.C11": 0.5}
        assert t.other == {"Source1": "17.25", "FooBar": {"a": "b"}}


HOSTILE = [
    b'<?xml version="1.0"?><!DOCTYPE lolz [<!ENTITY lol "lol"><!ENTITY lol2 "&lol;&lol;&lol;">]>'
    b"<Rob>&lol2;<IPOC>1</IPOC></Rob>",
    b'<?xml version="1.0"?><!DOCTYPE r [<!ENTITY x SYSTEM "file:///etc/passwd">]><Rob>&x;</Rob>',
    b"<Rob>" + b"<a>" * 50 + b"</a>" * 50 + b"<IPOC>1</IPOC></Rob>",
    b"<Rob>" + b"<x/>" * 300 + b"<IPOC>1</IPOC></Rob>",
    b"<Rob><IPOC>1</IPOC>" + b" " * 70_000 + b"</Rob>",
    b"\x00\x01\x02\xff\xfe",
    b"<Rob><IPOC>1</IPOC>",
    b"<Rob><IPOC>-5</IPOC></Rob>",
    b"<Rob><IPOC>1</IPOC><RIst X='nan' Y='0' Z='0' A='0' B='0' C='0'/></Rob>",
    b"<Rob><IPOC>1</IPOC><RIst X='1' Y='0'/></Rob>",
    b"<Rob><RIst X='1' Y='0' Z='0' A='0' B='0' C='0'/></Rob>",
    b"<Sen><IPOC>1</IPOC></Sen>",
    b"<Rob><IPOC>1</IPOC><![CDATA[x]]></Rob>",
]


@pytest.mark.parametrize("telegram", HOSTILE)
def test_hostile_and_broken_telegrams_are_refused(telegram):
    with pytest.raises(TelegramError):
        parse_robot_telegram(telegram)


@given(st.binary(max_size=400))
@settings(max_examples=300)
def test_arbitrary_bytes_only_ever_raise_telegram_error(data):
    with contextlib.suppress(TelegramError):
        parse_robot_telegram(data)


finite = st.floats(-1e5, 1e5, allow_nan=False)


@given(
    st.lists(finite, min_size=6, max_size=6),
    st.integers(0, 2**64 - 1),  # the IPOC is unsigned 64-bit (2**64 is refused)
    st.booleans(),
    st.sampled_from(["", " ", "\n", "\r\n  "]),
)
def test_generated_telegrams_round_trip(values, ipoc, upper, gap):
    attrs = " ".join(f'{a}="{v!r}"' for a, v in zip("XYZABC", values, strict=True))
    kind = "TYPE" if upper else "Type"
    data = f'<Rob {kind}="KUKA">{gap}<RIst {attrs}/>{gap}<IPOC>{ipoc}</IPOC>{gap}</Rob>'
    t = parse_robot_telegram(data.encode())
    assert t.ipoc == ipoc and t.pose("RIst") == tuple(values)


def test_ipoc_is_salvaged_from_a_telegram_that_does_not_parse():
    assert salvage_ipoc(b"<Rob><RIst X='zz'/><IPOC>4711</IPOC></Rob>") == 4711
    assert salvage_ipoc(b"<Rob><RIst X='zz'/>") is None


def test_reply_refuses_misuse():
    with pytest.raises(ValueError):
        build_reply(-1, [0] * 6)
    with pytest.raises(ValueError):
        build_reply(1, [0] * 5)
    with pytest.raises(ValueError):
        build_reply(1, [0] * 6, sentype='x" injected="1')
    assert b"<EStr>a&lt;b</EStr>" in build_reply(1, [0] * 6, message="a<b")


# -- framing -----------------------------------------------------------------------------


@given(st.lists(st.integers(1, 40), max_size=30))
def test_framing_finds_every_telegram_however_the_stream_is_split(cuts):
    stream = b"\n\n".join([GOLDEN_ROB] * 3) + b"junk"
    pieces, at = [], 0
    for cut in cuts:
        pieces.append(stream[at : at + cut])
        at += cut
    pieces.append(stream[at:])
    framer = TelegramFramer()
    found = [t for piece in pieces for t in framer.feed(piece)]
    assert found == [GOLDEN_ROB] * 3


def test_framing_drops_junk_and_bounds_its_buffer():
    framer = TelegramFramer(limit=1000)
    assert framer.feed(b"\x00\x05len" + GOLDEN_ROB) == [GOLDEN_ROB]
    assert framer.discarded == 5
    with pytest.raises(FramingError):
        framer.feed(b"<Rob>" + b"x" * 2000)
    assert framer.feed(GOLDEN_ROB) == [GOLDEN_ROB]  # recovers with the next telegram


# -- the correction guard ------------------------------------------------------------------

ENVELOPE = [2.0, 2.0, 1.0, 0.2, 0.2, 0.2]
RATE = [0.05, 0.05, 0.02, 0.005, 0.005, 0.005]
action = st.one_of(
    st.tuples(st.just("target"), st.lists(st.floats(-1e6, 1e6), min_size=6, max_size=6)),
    st.tuples(st.just("stop"), st.none()),
    st.tuples(st.just("wait"), st.floats(0, 0.2)),
    st.tuples(st.just("restart"), st.none()),
)


@given(st.sampled_from(["relative", "absolute"]), st.lists(action, max_size=60))
@settings(max_examples=200)
def test_the_guard_never_leaves_the_envelope_nor_exceeds_the_rate(mode, actions):
    guard = CorrectionGuard(ENVELOPE, RATE, mode=mode, stale_after=0.05)
    now, total = 0.0, [0.0] * 6
    for kind, value in actions:
        if kind == "target":
            guard.set_target(value, now)
        elif kind == "stop":
            guard.stop()
        elif kind == "wait":
            now += value
        else:
            guard.restart()
            total = [0.0] * 6
        for _ in range(3):
            now += 0.004
            out = guard.next_cycle(now)
            new = [t + o for t, o in zip(total, out, strict=True)] if mode == "relative" else out
            for i in range(6):
                assert abs(new[i] - total[i]) <= RATE[i] * (1 + 1e-9)
                assert abs(new[i]) <= ENVELOPE[i] * (1 + 1e-9)
            total = new


def test_a_stale_target_stops_relative_motion_at_once_and_stop_ramps_down():
    guard = CorrectionGuard(ENVELOPE, RATE, mode="relative", stale_after=0.05)
    guard.set_target([1, 0, 0, 0, 0, 0], 0.0)
    assert guard.next_cycle(0.004)[0] == pytest.approx(0.05)
    assert guard.next_cycle(0.06) == [0.0] * 6  # no fresh target: zero increments
    guard.set_target([1, 0, 0, 0, 0, 0], 0.1)
    guard.next_cycle(0.104)
    guard.stop()
    steps = [guard.next_cycle(0.108 + 0.004 * k)[0] for k in range(12)]
    assert all(a >= b for a, b in itertools.pairwise(steps))
    assert steps[0] < 0.05 and steps[-1] == 0.0
    with pytest.raises(ValueError):
        guard.set_target([math.nan] * 6, 0.2)


# -- the endpoint ---------------------------------------------------------------------------


def _rob(ipoc: int, extra: str = "") -> bytes:
    return (
        f'<Rob TYPE="KUKA"><RIst X="1" Y="2" Z="3" A="0" B="0" C="0"/>{extra}'
        f"<IPOC>{ipoc}</IPOC></Rob>"
    ).encode()


def test_endpoint_echoes_ipoc_counts_missed_cycles_and_holds_still_on_bad_telegrams():
    endpoint = RsiEndpoint(EndpointConfig(cycle=0.004))
    reply = endpoint.on_telegram(_rob(1000), 0.0)
    assert b"<IPOC>1000</IPOC>" in reply.data and reply.events[0].kind == "link up"
    endpoint.set_target([1, 0, 0, 0, 0, 0], 0.0)
    assert b'X="0.0200"' in endpoint.on_telegram(_rob(1004), 0.004).data  # rate limited
    endpoint.on_telegram(_rob(1008), 0.008)
    endpoint.on_telegram(_rob(1012), 0.012)  # three equal steps: the IPOC step is known
    endpoint.on_telegram(_rob(1024), 0.024)  # 1016 and 1020 never came
    assert endpoint.counters.missed_cycles == 2
    broken = endpoint.on_telegram(b"<Rob><RIst X='q'/><IPOC>1028</IPOC></Rob>", 0.028)
    assert b"<IPOC>1028</IPOC>" in broken.data and b'X="0.0000"' in broken.data
    assert endpoint.counters.bad_telegrams == 1
    assert endpoint.on_telegram(b"\xff\x00", 0.032).data is None
    assert endpoint.counters.unanswerable == 1
    unknown = endpoint.on_telegram(_rob(1032, "<Weird><Thing/></Weird>"), 0.032)
    assert unknown.data is not None and unknown.telegram.other["Weird"] == ""


def test_simulators_that_count_ipoc_by_one_are_tracked_too():
    endpoint = RsiEndpoint()
    for k, ipoc in enumerate([5, 6, 7, 8, 10, 11]):
        endpoint.on_telegram(_rob(ipoc), 0.004 * k)
    assert endpoint.counters.missed_cycles == 1


def test_watchdog_reports_a_lost_link_and_a_long_break_starts_a_new_session():
    endpoint = RsiEndpoint(EndpointConfig(cycle=0.004, watchdog_cycles=5, mode="absolute"))
    endpoint.on_telegram(_rob(1), 0.0)
    endpoint.set_target([0.1, 0, 0, 0, 0, 0], 0.0)
    for k in range(1, 10):
        endpoint.on_telegram(_rob(1 + 4 * k), 0.004 * k)
        endpoint.set_target([0.1, 0, 0, 0, 0, 0], 0.004 * k)
    assert endpoint.guard.total[0] == pytest.approx(0.1)
    assert endpoint.poll(0.04) == []
    assert [e.kind for e in endpoint.poll(0.06)] == ["link lost"]
    assert endpoint.poll(0.07) == []  # reported once
    # a short break: the robot still holds our offset (absolute mode), keep it
    back = endpoint.on_telegram(_rob(100), 0.1)
    assert [e.kind for e in back.events] == ["link back"] and b'X="0.1000"' in back.data
    endpoint.poll(0.2)
    # a break longer than the robot's Timeout: RSI was restarted, offsets start from zero
    again = endpoint.on_telegram(_rob(900), 2.0)
    assert b'X="0.0000"' in again.data and endpoint.counters.links_lost == 2


def _session_to(endpoint: RsiEndpoint, offset: float, cycles: int = 20) -> tuple[int, float]:
    """A linked session whose offset reached ``offset`` in X: (last IPOC, last time)."""
    endpoint.on_telegram(_rob(1), 0.0)
    for k in range(1, cycles):
        endpoint.set_target([offset, 0, 0, 0, 0, 0], 0.004 * k)
        endpoint.on_telegram(_rob(1 + 4 * k), 0.004 * k)
    assert endpoint.guard.total[0] == pytest.approx(offset)
    return 1 + 4 * (cycles - 1), 0.004 * (cycles - 1)


@pytest.mark.parametrize("mode", ["absolute", "relative"])
def test_after_a_jobs_stop_a_short_break_is_rsi_off_and_the_next_session_starts_from_zero(mode):
    # the exported KRL program: vsd's Stop ends RSI_MOVECORR, the program clears the job
    # and waits for vsd's status to clear, then RSI_OFF, PTP VSD_NOMINAL, RSI_ON for the
    # next job — a break far shorter than the robot's Timeout, after which the robot's
    # offset is zero: sending the old total (absolute) would make it jump back there
    DONE = 4
    config = EndpointConfig(cycle=0.004, watchdog_cycles=5, mode=mode, stop_bits=DONE)
    endpoint = RsiEndpoint(config)
    ipoc, t = _session_to(endpoint, 0.1)
    endpoint.set_status(DONE, "done")
    stopped = endpoint.on_telegram(_rob(ipoc + 4), t + 0.004)
    assert b"<Stop>1</Stop>" in stopped.data
    endpoint.set_status(0, "ready")  # the program cleared the job: vsd cleared DONE
    endpoint.on_telegram(_rob(ipoc + 8), t + 0.008)
    # RSI_OFF: silence (0.2 s, half the Timeout) — expected, not a lost link — then the new
    # session's first telegram
    assert [e.kind for e in endpoint.poll(t + 0.05)] == ["rsi off"]
    assert endpoint.state == "off" and endpoint.counters.links_lost == 0
    # PTP VSD_NOMINAL: the robot stands 0.1 mm off where the old session left it
    nominal = '<Rob TYPE="KUKA"><RIst X="0.9" Y="2" Z="3" A="0" B="0" C="0"/>'
    back = endpoint.on_telegram(f"{nominal}<IPOC>{ipoc + 60}</IPOC></Rob>".encode(), t + 0.2)
    assert [e.kind for e in back.events] == ["rsi on"]
    assert endpoint.guard.total[0] == 0.0
    assert b'X="0.0000"' in back.data


def test_a_new_tcp_connection_is_a_new_session_from_zero_offset():
    # KR C2 over TCP: the program's ST_OFF closes the connection, the next job's
    # ST_ETHERNET and ST_ON open a new one with the robot's offset at zero
    endpoint = RsiEndpoint(EndpointConfig(cycle=0.012, watchdog_cycles=5, mode="absolute"))
    ipoc, t = _session_to(endpoint, 0.1)
    endpoint.new_connection()
    back = endpoint.on_telegram(_rob(ipoc + 40), t + 0.2)
    assert endpoint.guard.total[0] == 0.0 and b'X="0.0000"' in back.data


def test_kr_c2_without_stop_a_break_after_the_jobs_end_is_rsi_off_too():
    # the exported KR C2 program waits for DONE or FAILED instead of a Stop, then ST_OFF
    # (over TCP: the connection closes): that break is RSI off as well, not a lost link
    DONE, FAILED = 4, 8
    config = EndpointConfig(cycle=0.012, watchdog_cycles=5, end_bits=DONE | FAILED)
    endpoint = RsiEndpoint(config)
    ipoc, t = _session_to(endpoint, 0.1)
    endpoint.set_status(FAILED, "fault")
    ended = endpoint.on_telegram(_rob(ipoc + 4), t + 0.004)
    assert b"<Stop>" not in ended.data  # no Stop without stop_bits
    endpoint.set_status(0, "ready")
    endpoint.on_telegram(_rob(ipoc + 8), t + 0.008)
    assert [e.kind for e in endpoint.poll(t + 0.2)] == ["rsi off"]
    assert endpoint.counters.links_lost == 0


def test_a_short_break_without_a_stop_keeps_the_session_and_a_new_job_clears_the_stop():
    DONE = 4
    config = EndpointConfig(cycle=0.004, watchdog_cycles=5, mode="absolute", stop_bits=DONE)
    endpoint = RsiEndpoint(config)
    ipoc, t = _session_to(endpoint, 0.1)
    endpoint.set_status(DONE, "done")
    endpoint.on_telegram(_rob(ipoc + 4), t + 0.004)
    endpoint.set_status(0, "ready")
    # a program that keeps RSI on: the next job's motion starts in the same session …
    endpoint.set_target([0.2, 0, 0, 0, 0, 0], t + 0.008)
    endpoint.on_telegram(_rob(ipoc + 8), t + 0.008)
    # … and a network hiccup during it is not an RSI_OFF: the robot still holds our offset
    assert [e.kind for e in endpoint.poll(t + 0.05)] == ["link lost"]
    back = endpoint.on_telegram(_rob(ipoc + 30), t + 0.1)
    assert endpoint.guard.total[0] > 0.1 and b'X="0.0000"' not in back.data


def test_a_ramp_target_moves_at_its_speed_by_the_time_that_passed_within_the_rate_limit():
    guard = CorrectionGuard(ENVELOPE, RATE, mode="absolute", stale_after=0.05, cycle=0.004)
    guard.set_target([1, 0, 0, 0, 0, 0], 0.0, speed=2.0)  # 2 mm/s: 0.008 mm per 4 ms
    assert guard.next_cycle(0.004)[0] == pytest.approx(0.008)
    assert guard.next_cycle(0.008)[0] == pytest.approx(0.016)
    # the robot skipped a telegram: the ramp keeps its speed (two cycles' worth) …
    assert guard.next_cycle(0.016)[0] == pytest.approx(0.032)
    # … and with the robot's own count of cycles (its IPOC), arrival jitter does not matter
    assert guard.next_cycle(0.0161, cycles=1)[0] == pytest.approx(0.040)
    assert guard.next_cycle(0.0162, cycles=0)[0] == pytest.approx(0.040)
    # … but never beyond the rate limit per telegram, however long the gap
    guard.set_target([1, 0, 0, 0, 0, 0], 0.017, speed=100.0)
    assert guard.next_cycle(0.06)[0] == pytest.approx(0.040 + RATE[0])
