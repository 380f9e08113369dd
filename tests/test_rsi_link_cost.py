"""What made the RSI link process cheaper (issue 23) must not change what it accepts: the
whole-element number check agrees with the per-value one on any strings, the reply
template with the old formatting, and the link's reader of the daemon's commands never
waits on a writer paused halfway."""

from __future__ import annotations

import math
import os

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.kuka_rsi import telegram
from drivers.kuka_rsi.shared import SeqlockBlock
from drivers.kuka_rsi.telegram import TelegramError, build_reply, parse_robot_telegram

BLAS_BEFORE = os.environ.get("OPENBLAS_NUM_THREADS")

# what numbers in telegrams look like, and what they must not
number_text = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.floats(-1e8, 1e8).map(lambda v: f"{v:.4f}"),
    st.text(alphabet="0123456789+-.eE _\t\r\n\x0b\u0663\u00b2", max_size=48),
    st.sampled_from(["1" * 41, "0." + "1" * 41, "1e00001", "1e0001", "+.5", "5.", ".", ""]),
)


def _one_by_one(values):
    try:
        return tuple(telegram._float(v, "x") for v in values)
    except TelegramError:
        return None


@given(st.lists(number_text, min_size=1, max_size=10))
@settings(max_examples=600)
def test_the_element_check_accepts_exactly_what_the_value_check_accepts(values):
    telegram._FLOATS_SEEN.clear()
    fast = telegram._floats(list(values))
    expected = _one_by_one(values)
    # the fast check may hand a value over to the per-value one, never accept more
    assert fast is None or fast == expected
    if fast is not None:  # remembered: the same answer the second time
        assert telegram._floats(list(values)) == expected
    if expected is not None and all(
        "e" not in v.lower() and len(v) <= 40 and v.isascii() for v in values
    ):
        assert fast == expected  # plain decimals do take the fast way


@given(
    st.lists(number_text, min_size=6, max_size=6),
    st.sampled_from(["RIst", "AIPos"]),
    st.booleans(),
)
@settings(max_examples=300)
def test_a_pose_parses_as_before_whatever_its_values_and_letter_case(values, element, lower):
    axes = telegram.POSE_ELEMENTS[element]
    names = [a.lower() if lower else a for a in axes]
    quoted = " ".join(f'{n}="{v.replace(chr(34), "")}"' for n, v in zip(names, values, strict=True))
    data = f"<Rob><{element} {quoted} /><IPOC>7</IPOC></Rob>".encode()
    try:
        parsed = parse_robot_telegram(data).pose(element)
    except TelegramError as exc:
        parsed = str(exc)
    # the reference: the per-value check on the attributes as expat gives them
    try:
        attrs = telegram._elements(data)[2][0][1]
        upper = {k.upper(): v for k, v in attrs.items()}
        expected = tuple(telegram._number(upper, element, axis) for axis in axes)
    except TelegramError as exc:
        expected = str(exc)
    assert parsed == expected


def test_the_first_bad_value_is_named_as_before():
    data = b'<Rob><Tech C11="1" C12="nan" C13="x" /><IPOC>7</IPOC></Rob>'
    try:
        parse_robot_telegram(data)
    except TelegramError as exc:
        assert "Tech C12" in str(exc)
    else:
        raise AssertionError("a NaN in Tech was accepted")


@given(
    st.lists(st.floats(-1e4, 1e4), min_size=6, max_size=6),
    st.integers(0, 8),
    st.integers(0, 2**64 - 1),  # the IPOC is an unsigned 64-bit number
)
def test_the_reply_template_formats_as_before(values, decimals, ipoc):
    reply = build_reply(ipoc, values, decimals=decimals)
    numbers = " ".join(f'{a}="{v:.{decimals}f}"' for a, v in zip("XYZABC", values, strict=True))
    assert reply == (
        f'<Sen Type="ImFree"><RKorr {numbers} /><IPOC>{ipoc}</IPOC></Sen>'.encode("ascii")
    )


def test_the_command_reader_does_not_wait_for_a_paused_writer():
    block = SeqlockBlock(np.zeros(5))  # sequence, three values, check
    block.write([1.0, 2.0, 3.0])
    sequence, values = block.snapshot()
    assert values == [1.0, 2.0, 3.0] and block.sequence == sequence
    block._view[0] += 1  # a writer stopped halfway (odd sequence)
    assert block.snapshot() is None
    block._view[0] += 1  # its sequence ended, its check not yet seen: not taken either
    assert block.snapshot() is None
    block.write([1.0, 2.0, 3.0])
    assert block.snapshot()[1] == [1.0, 2.0, 3.0] and block.sequence != sequence
    block.write([math.nan, 0.0, 0.0])
    assert math.isnan(block.snapshot()[1][0]) and math.isnan(block.read()[0])


def test_the_link_process_runs_one_thread_and_that_one_answers_at_its_priority():
    from drivers.kuka_rsi.process import RsiLink
    from drivers.kuka_rsi.server import LinkConfig

    with RsiLink(LinkConfig(host="127.0.0.1", port=0)) as link:
        pid = link._process.pid
        threads = [int(t) for t in os.listdir(f"/proc/{pid}/task")]
        # numpy's import would have started a BLAS worker per further core
        assert threads == [pid], (threads, link.notes)
        policy = os.sched_getscheduler(pid)
        assert (policy == os.SCHED_FIFO) == link.state().realtime, (policy, link.notes)
    assert os.environ.get("OPENBLAS_NUM_THREADS") == BLAS_BEFORE  # the daemon's own unchanged


BASES = [
    b'<Rob TYPE="KUKA"><RIst X="1" Y="2" Z="3" A="0" B="0" C="0" /><Delay D="0" />'
    b"<IPOC>{}</IPOC></Rob>",
    b"<Rob><IPOC>5</IPOC><Foo><IPOC>{}</IPOC></Foo></Rob>",  # not the root's IPOC
    b"<Rob><Tech C11='1.5' /><IPOC>{}</IPOC></Rob>",
    b"<Rob><IPOC>{}</IPOC>  </Rob>",
]


def _outcome(parse, data):
    try:
        return parse(data)
    except TelegramError as exc:
        return str(exc)


@given(
    st.sampled_from(BASES),
    st.integers(0, 2**64),
    st.one_of(
        st.integers(0, 2**65).map(lambda v: str(v).encode()),
        st.binary(max_size=24),
        st.sampled_from([b" 7", b"7 ", b"", b"0" * 21, b"\xd9\xa3", b"1</IPOC><IPOC>2"]),
    ),
)
@settings(max_examples=400)
def test_a_repeat_of_the_last_telegram_reads_as_a_full_parse_would(base, first, digits):
    _outcome(parse_robot_telegram, base.replace(b"{}", str(first).encode()))  # kept if good
    data = base.replace(b"{}", digits)
    assert _outcome(parse_robot_telegram, data) == _outcome(telegram._parse, data)


def test_a_repeat_is_a_telegram_of_its_own():
    data = b'<Rob><RIst X="1" Y="2" Z="3" A="0" B="0" C="0" /><IPOC>{}</IPOC></Rob>'
    first = parse_robot_telegram(data.replace(b"{}", b"1"))
    second = parse_robot_telegram(data.replace(b"{}", b"5"))
    assert (first.ipoc, second.ipoc) == (1, 5) and second.poses == first.poses
    second.poses["RIst"] = None  # what one holder does to its dicts, the other never sees
    assert first.pose("RIst") == (1.0, 2.0, 3.0, 0.0, 0.0, 0.0)
