"""The robot links against a hostile network (issue 17): every byte sequence is a
``TelegramError`` at worst, the link answers only the robot's own address and port, a dead
link process is restarted, and the guard holds still on non-finite numbers."""

from __future__ import annotations

import contextlib

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.kuka_rsi.endpoint import EndpointConfig, RsiEndpoint
from drivers.kuka_rsi.framing import FramingError, TelegramFramer
from drivers.kuka_rsi.telegram import (
    TelegramError,
    parse_robot_telegram,
    salvage_ipoc,
)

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
        b'<Rob><IPOC> 18446744073709551616 </IPOC><Delay D="3"/><Digout o1="1.0" o2="0"/>'
        b'<RIst X="+1.5E+03" Y="-.5" Z="2." A="0" B="0" C="0"/><DiL>-4</DiL></Rob>'
    )
    assert t.ipoc == 2**64 and t.delay == 3 and t.digital["Digout.o1"] == 1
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
