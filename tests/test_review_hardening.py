"""Leftovers of the hardening review (issue 17): limits that were off by one or could not
be reached, duplicates that were accepted, and numbers that slipped through as NaN or bool."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from drivers.kuka_rsi.endpoint import EndpointConfig, RsiEndpoint
from drivers.kuka_rsi.telegram import (
    MAX_IPOC,
    TelegramError,
    parse_robot_telegram,
    salvage_ipoc,
)
from tests.test_config import RSI, _one, _problems
from vsd.ops.control_socket import parse_request

REPO = Path(__file__).resolve().parents[1]


def _rob(ipoc, extra: str = "") -> bytes:
    return (
        f'<Rob TYPE="KUKA"><RIst X="1" Y="2" Z="3" A="0" B="0" C="0"/>{extra}'
        f"<IPOC>{ipoc}</IPOC></Rob>"
    ).encode()


# -- RSI telegrams --------------------------------------------------------------------------


def test_the_ipoc_is_an_unsigned_64_bit_number():
    assert MAX_IPOC == 2**64 - 1
    assert parse_robot_telegram(_rob(2**64 - 1)).ipoc == 2**64 - 1
    with pytest.raises(TelegramError, match="IPOC"):
        parse_robot_telegram(_rob(2**64))
    assert salvage_ipoc(b"<Rob><RIst X='q'/><IPOC>18446744073709551616</IPOC></Rob>") is None


def test_a_telegram_with_two_ipocs_is_refused():
    with pytest.raises(TelegramError, match="more than one <IPOC>"):
        parse_robot_telegram(_rob(7, "<IPOC>8</IPOC>"))


def test_io_values_are_32_bit_not_limited_to_the_pose_magnitude():
    # an IO word with high bits set is above the 1e7 that limits poses, and still an IO
    # value; beyond 32 bits it is refused by the 32-bit check (which could not be reached)
    word = parse_robot_telegram(_rob(1, '<Digout o1="4294967295"/>'))
    assert word.digital["Digout.o1"] == 2**32 - 1
    with pytest.raises(TelegramError, match=r"Digout o1.*integer up to 4294967296"):
        parse_robot_telegram(_rob(1, '<Digout o1="4294967297"/>'))
    with pytest.raises(TelegramError, match=r"Digout o1.*integer"):
        parse_robot_telegram(_rob(1, '<Digout o1="1.5"/>'))


# -- the RSI endpoint -----------------------------------------------------------------------


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("watchdog_cycles", float("nan")),
        ("session_gap_cycles", float("nan")),
        ("watchdog_cycles", float("inf")),
        ("stale_after", -0.01),
        ("stale_after", float("nan")),
    ],
)
def test_endpoint_config_refuses_nan_and_negative_timings(field, value):
    with pytest.raises(ValueError, match=field):
        EndpointConfig(**{field: value})


def test_the_ipoc_step_is_learnt_from_agreeing_steps_not_from_one():
    """A controller counts 4 ms; one telegram 1 ms after the previous one (a clock glitch,
    a duplicate) must not make every later 4 ms step look like three lost telegrams."""
    endpoint = RsiEndpoint(EndpointConfig(cycle=0.004))
    ipocs = [1000, 1001, *range(1005, 1005 + 4 * 30, 4)]
    for k, ipoc in enumerate(ipocs):
        endpoint.on_telegram(_rob(ipoc), 0.004 * k)
    assert endpoint.counters.missed_cycles == 0 and endpoint.counters.ipoc_jumps == 0
    # once learnt, a gap counts: 2 telegrams never came
    last = ipocs[-1]
    endpoint.on_telegram(_rob(last + 12), 0.004 * (len(ipocs) + 2))
    assert endpoint.counters.missed_cycles == 2


# -- configuration --------------------------------------------------------------------------


@pytest.mark.parametrize("address", ["0.0.0.0", "255.255.255.255"])
@pytest.mark.parametrize("key", ["robot_address", "pc_address"])
def test_the_robot_and_pc_addresses_must_be_one_host(tmp_path, key, address):
    text = RSI.replace("TRANSPORT", "udp").replace("CYCLE", "0.004")
    if key == "robot_address":
        text = text.replace("robot_address: 10.0.0.2", f"robot_address: {address}")
    else:
        text = text.replace("robot_address: 10.0.0.2", f"robot_address: 10.0.0.2, {key}: {address}")
    _one(_problems(tmp_path, text), f"robot.rsi.{key}", "not one host's address")


# -- the operator socket --------------------------------------------------------------------


@pytest.mark.parametrize("version", ["true", "1.0"])
def test_the_protocol_version_is_the_integer_1_not_true_or_1_0(version):
    why, request = parse_request(f'{{"v": {version}, "cmd": "status"}}'.encode())
    assert why == "protocol version 1 expected" and request == {}
    assert parse_request(b'{"v": 1, "cmd": "status"}')[0] is None


# -- fuzzing --------------------------------------------------------------------------------


def test_the_config_fuzz_target_imports_the_config_when_loaded():
    """atheris instruments what is imported while the target is loaded; an import inside
    the target function happens later and is never instrumented (no coverage guidance)."""
    code = (
        "import sys\n"
        "from tests.fuzz.targets import load\n"
        "load('config')\n"
        "assert 'vsd.config.loader' in sys.modules, 'vsd.config is imported too late'\n"
    )
    done = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
