"""Fuzz targets of the RSI link: the telegram parser, the TCP framer, and the endpoint
driven through sequences of telegrams, targets and time (every reply inside the envelope
and the rate limit)."""

from __future__ import annotations

import contextlib
import inspect
import math
import re

import atheris

from drivers.kuka_rsi.endpoint import EndpointConfig, RsiEndpoint
from drivers.kuka_rsi.framing import END, START, FramingError, TelegramFramer
from drivers.kuka_rsi.safety import BURST
from drivers.kuka_rsi.telegram import (
    MAX_IPOC,
    TelegramError,
    parse_robot_telegram,
    salvage_ipoc,
)
from tests.fuzz.common import held_bytes, records


def telegram(data: bytes) -> None:
    """``parse_robot_telegram`` raises only ``TelegramError``; what parses is a usable
    telegram (an IPOC in range, finite pose values); ``salvage_ipoc`` never raises."""
    ipoc = salvage_ipoc(data)
    assert ipoc is None or (isinstance(ipoc, int) and 0 <= ipoc <= MAX_IPOC), ipoc
    try:
        parsed = parse_robot_telegram(data)
    except TelegramError:
        return
    assert isinstance(parsed.ipoc, int) and 0 <= parsed.ipoc <= MAX_IPOC
    for pose in parsed.poses.values():
        assert all(isinstance(v, float) and math.isfinite(v) for v in pose), pose
    for value in parsed.tech.values():
        assert math.isfinite(value), parsed.tech


def framer(data: bytes) -> None:
    """Any stream, cut anywhere: only ``FramingError``; every telegram handed out runs from
    ``<Rob`` to ``</Rob>``; the buffer never holds more than the limit."""
    fdp = atheris.FuzzedDataProvider(data)
    framer_ = TelegramFramer(limit=fdp.ConsumeIntInRange(16, 4096))
    while fdp.remaining_bytes():
        chunk = fdp.ConsumeBytes(fdp.ConsumeIntInRange(1, 512))
        try:
            out = framer_.feed(chunk)
        except FramingError:
            continue
        for frame in out:
            assert frame.startswith(START) and frame.endswith(END), frame[:40]
        assert held_bytes(framer_) <= framer_.limit, held_bytes(framer_)


_VALUE = re.compile(rb'([A-Z][A-Z0-9]?)="([^"]*)"')
_CORRECTION = re.compile(rb"<(RKorr|AKorr|AK) ([^/>]*)/>")
# the reply rounds to the configured decimals: half a unit of the last one, and a little
EPSILON = 0.5e-4 + 1e-9


def _telegram_from(payload: bytes, ipoc: int) -> bytes:
    """A well-formed telegram (most of them) or the raw bytes (the rest)."""
    if payload[:1] == b"!":
        return payload[1:]
    tech = f' C11="{payload[1] if len(payload) > 1 else 0}"'
    return (
        f'<Rob Type="KUKA"><RIst X="1" Y="2" Z="3" A="0" B="0" C="0"/><Tech{tech}/>'
        f"<IPOC>{ipoc}</IPOC></Rob>"
    ).encode()


_TAKES_PEER = "peer" in inspect.signature(RsiEndpoint.on_telegram).parameters
ROBOT = ("10.0.0.2", 49152)  # the robot's socket; 49153 is another sender on its IP


def endpoint(data: bytes) -> None:
    """Sequences of telegrams (valid and not, from the robot's and from other ports), targets
    (any floats, NaN and infinity included), speeds, stops and time: no exception but
    ``ValueError`` from ``set_target`` (a non-finite target is the caller's fault), and every
    reply's correction stays inside the rate limit and its total inside the envelope; in
    relative mode the increments sent within any one cycle of time add up to at most
    ``BURST + 1`` cycles' worth of the rate, however many telegrams came. A limit that is
    not a finite positive number is refused, or that DOF holds still. Once
    the robot holds the session, each of its telegrams is answered, whatever another port
    on its IP sends meanwhile."""
    relative, envelope, rate = _limits(data[:HEADER])
    try:
        config = EndpointConfig(
            mode="relative" if relative else "absolute",
            envelope=tuple(envelope),
            rate=tuple(rate),
        )
        link = RsiEndpoint(config)
    except ValueError:
        return  # refusing such limits is right too
    now, ipoc = 0.0, 1000
    sent: list = []  # (when, increments) of the replies within the last cycle (relative)
    for op, payload in records(data[HEADER:]):
        kind = op % 6
        if kind == 0:  # a telegram from the robot (port 1) or another sender (port 2)
            ipoc += 4 if payload[:1] != b"\xff" else 400
            peer = (ROBOT[0], ROBOT[1] + (op >> 7))
            telegram = _telegram_from(payload, ipoc)
            if _TAKES_PEER:
                session = getattr(link, "peer", None)
                reply = link.on_telegram(telegram, now, peer)
                # the robot's session is never blinded, whatever else arrives on its IP
                valid = payload[:1] != b"!" and ipoc <= MAX_IPOC
                if session == ROBOT and peer == ROBOT and valid:
                    assert reply.data is not None, "no reply to the robot's telegram"
            else:
                reply = link.on_telegram(telegram, now)
            if reply.data is not None:
                values = _check_reply(reply.data, link, relative, envelope, rate)
                if relative:
                    _check_window(sent, now, values, config.cycle, rate)
        elif kind == 1:  # time passes
            now += (payload[0] if payload else 1) * 0.001
            link.poll(now)
        elif kind == 2:  # a target, any floats
            values = atheris.FuzzedDataProvider(payload)
            target = [values.ConsumeRegularFloat() if op & 0x80 else values.ConsumeFloat()]
            target += [values.ConsumeFloat() for _ in range(5)]
            speed = values.ConsumeFloat() if values.ConsumeBool() else None
            with contextlib.suppress(ValueError):
                link.set_target(target, now, speed)
        elif kind == 3:
            link.stop()
        elif kind == 4:
            link.set_status(payload[0] if payload else None, payload[1:].decode("latin-1"))
        else:
            ipoc = int.from_bytes(payload[:8].ljust(8, b"\0"), "little") % MAX_IPOC


HEADER = 16  # bytes of an endpoint input that choose the mode and the limits


def _limits(header: bytes) -> tuple[bool, list, list]:
    """(relative?, envelope, rate) from the input's first bytes, plainly: byte 0 the mode
    and whether a limit is broken, bytes 1-12 the limits, 13-14 which one and how. (Eight
    bytes read by FuzzedDataProvider ran out before its last choice, which then always
    broke a limit: every input was refused at the configuration, no telegram was ever
    sent, and the target checked nothing.)"""
    header = header.ljust(HEADER, b"\0")
    envelope = [(b % 200 + 1) / 10 for b in header[1:7]]
    rate = [(b % 100 + 1) / 1000 for b in header[7:13]]
    if header[0] & 0x06 == 0x06:  # one input in four: a limit that is not a finite number
        limits = envelope if header[13] % 12 < 6 else rate
        limits[header[13] % 6] = (math.nan, math.inf, -math.inf, -1.0)[header[14] % 4]
    return bool(header[0] & 1), envelope, rate


def _check_reply(data: bytes, link, relative: bool, envelope, rate) -> list[float]:
    match = _CORRECTION.search(data)
    assert match, data
    values = [float(v) for _, v in _VALUE.findall(match.group(2))]
    assert len(values) == 6 and all(math.isfinite(v) for v in values), data
    totals = link.guard.total
    for i, value in enumerate(values):
        if not (_usable(envelope[i]) and _usable(rate[i])):
            assert value == 0 and totals[i] == 0, (i, value, envelope[i], rate[i])
            continue
        if relative:
            assert abs(value) <= rate[i] + EPSILON, (i, value, rate[i])
        else:
            assert abs(value) <= envelope[i] + EPSILON, (i, value, envelope[i])
        assert abs(totals[i]) <= envelope[i] + EPSILON, (i, totals[i], envelope[i])
    return values


def _check_window(sent: list, now: float, values: list, cycle: float, rate) -> None:
    """The rate limit per cycle of time: what the replies of the last cycle moved."""
    sent.append((now, values))
    sent[:] = [(t, v) for t, v in sent if t > now - cycle]
    for i in range(6):
        moved = sum(abs(v[i]) for _, v in sent)
        if _usable(rate[i]):
            assert moved <= rate[i] * (BURST + 1) + EPSILON * len(sent), (i, moved, rate[i])


def _usable(limit: float) -> bool:
    return math.isfinite(limit) and limit > 0
