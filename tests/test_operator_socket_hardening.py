"""The operator socket against a misbehaving local peer, over a real Unix socket: idle
connections cannot use up the daemon's file descriptors, a client has a bounded time and
line length to send its request, a request nested too deeply is answered with an error,
repeated refusals are logged once per period, and a socket that cannot be given to its
group says so at start."""

from __future__ import annotations

import asyncio
import contextlib
import io
import json
import logging
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import textwrap
from pathlib import Path

import pytest
import structlog

from tests.test_operations import _ask, _with_server
from vsd.logs import configure
from vsd.ops.control_socket import ControlServer, parse_request

REPO = Path(__file__).resolve().parents[1]
PATIENCE = 20.0  # how long a test waits for an effect before it fails (not a measurement)


async def _line(reader) -> dict | None:
    line = await asyncio.wait_for(reader.readline(), PATIENCE)
    return json.loads(line) if line else None


def test_idle_connections_beyond_the_limit_are_refused_and_the_socket_stays_usable(tmp_path):
    sock = tmp_path / "vsd.sock"

    async def body(daemon, server):
        idle = [await asyncio.open_unix_connection(str(sock)) for _ in range(4)]
        # the limit is reached: every further connection is told so and closed
        refused = []
        for _ in range(40):
            reader, writer = await asyncio.open_unix_connection(str(sock))
            refused.append(await _line(reader))
            assert await asyncio.wait_for(reader.read(), PATIENCE) == b""  # closed
            writer.close()
        for _, writer in idle:
            writer.close()
        while server._clients:  # the server notices the idle ones went away
            await asyncio.sleep(0.01)
        after = await _ask(sock, {"v": 1, "cmd": "status"})
        return refused, after, server.refused_busy

    refused, after, busy = asyncio.run(_with_server(tmp_path, body, max_clients=4))
    assert all(not a["ok"] and "busy: 4 clients" in a["error"] for a in refused)
    assert busy == 40 and after[0]["ok"]


@pytest.mark.parametrize("sent", [b"", b'{"v": 1, "cmd": "sta'], ids=["nothing", "half a line"])
def test_a_client_that_does_not_finish_its_request_is_closed_after_the_idle_timeout(tmp_path, sent):
    sock = tmp_path / "vsd.sock"

    async def body(daemon, server):
        reader, writer = await asyncio.open_unix_connection(str(sock))
        writer.write(sent)
        await writer.drain()
        answer = await _line(reader)  # comes once the (tiny) idle timeout has passed
        end = await asyncio.wait_for(reader.read(), PATIENCE)
        writer.close()
        return answer, end, server.idle_closed

    answer, end, closed = asyncio.run(_with_server(tmp_path, body, idle_timeout=0.05))
    assert not answer["ok"] and "idle for 0.05 s" in answer["error"]
    assert end == b"" and closed == 1


def test_a_request_nested_thirty_thousand_deep_gets_an_error_and_the_connection_lives(tmp_path):
    sock = tmp_path / "vsd.sock"

    async def body(daemon, server):
        reader, writer = await asyncio.open_unix_connection(str(sock))
        writer.write(b"[" * 30_000 + b"\n" + b'{"v": 1, "cmd": "status"}\n')
        await writer.drain()
        answers = [await _line(reader), await _line(reader)]
        writer.close()
        return answers, server.bad_requests

    (deep, status), bad = asyncio.run(_with_server(tmp_path, body))
    assert not deep["ok"] and "nested too deeply" in deep["error"]
    assert status["ok"] and status["state"] == "idle" and bad == 1


def _flood(path: str) -> bytes:
    """Send a line without end (up to 64 MiB, a thousand times the bound) until the server
    stops it, then read what it answered; a blocking client reads what arrived first."""
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as client:
        client.settimeout(PATIENCE)
        client.connect(path)
        with contextlib.suppress(BrokenPipeError, ConnectionResetError):
            for _ in range(1024):
                client.sendall(b"x" * 65536)
        return client.recv(4096)


def test_a_line_without_end_is_cut_off_at_the_bound(tmp_path):
    sock = tmp_path / "vsd.sock"

    async def body(daemon, server):
        return await asyncio.get_running_loop().run_in_executor(None, _flood, str(sock))

    answer = json.loads(asyncio.run(_with_server(tmp_path, body)))
    assert not answer["ok"] and "longer than 65536 bytes" in answer["error"]


def test_repeated_refusals_are_logged_once_per_period_with_the_count(tmp_path):
    sock = tmp_path / "vsd.sock"
    out = io.StringIO()
    now = [0.0]

    async def body(daemon, server):
        reader, writer = await asyncio.open_unix_connection(str(sock))
        for _ in range(200):
            writer.write(b"not json\n")
        await writer.drain()
        answers = [await _line(reader) for _ in range(200)]
        now[0] = 11.0  # the period has passed: the next one is logged with the count
        writer.write(b"not json either\n")
        await writer.drain()
        answers.append(await _line(reader))
        writer.close()
        return answers

    configure("info", "json", stream=out, clock=lambda: now[0])
    try:
        answers = asyncio.run(_with_server(tmp_path, body))
    finally:
        structlog.reset_defaults()
        logging.getLogger().handlers.clear()
    assert len(answers) == 201 and not any(a["ok"] for a in answers)
    logged = [json.loads(line) for line in out.getvalue().splitlines()]
    bad = [e for e in logged if e["event"] == "bad operator request"]
    assert len(bad) == 2 and bad[1]["repeated"] == 199


@pytest.mark.parametrize(
    "line",
    [b"[" * 30_000, b"\xff\xfe", b'{"v": 1, "cmd": ["status"]}', b'{"v": 1, "cmd": {}}', b"1e999"],
)
def test_every_malformed_line_is_a_refusal_with_a_reason(line):
    problem, request = parse_request(line)
    assert problem and request == {}


def test_an_unknown_operator_group_is_reported_at_start(tmp_path):
    out = io.StringIO()
    configure("info", "json", stream=out)

    async def start():
        server = await ControlServer(None, tmp_path / "vsd.sock", group="no-such-group").start()
        await server.close()
        return server.group_problem

    try:
        problem = asyncio.run(start())
    finally:
        structlog.reset_defaults()
        logging.getLogger().handlers.clear()
    warnings = [json.loads(line) for line in out.getvalue().splitlines()]
    assert len(warnings) == 1 and warnings[0]["level"] == "warning"
    assert "not given to its group" in warnings[0]["event"] and "no group" in problem


CHOWN_REFUSED = """
import asyncio, os, sys
from vsd.logs import configure
from vsd.ops.control_socket import ControlServer
configure("info", "json", stream=sys.stdout)
os.setgid(65534)  # nobody, who is no member of root: chown to it is not permitted
os.setuid(65534)
async def main():
    server = await ControlServer(None, sys.argv[1], group="root", allowed={65534}).start()
    await server.close()
asyncio.run(main())
"""


@pytest.mark.skipif(os.getuid() != 0, reason="needs root to become a user who cannot chown")
def test_a_daemon_that_may_not_give_the_socket_to_its_group_says_so():
    directory = Path(tempfile.mkdtemp(prefix="vsd-chown-"))
    try:
        directory.chmod(0o777)
        run = subprocess.run(
            [sys.executable, "-c", textwrap.dedent(CHOWN_REFUSED), str(directory / "vsd.sock")],
            capture_output=True,
            text=True,
            cwd=REPO,
            timeout=120,
        )
    finally:
        shutil.rmtree(directory)
    assert run.returncode == 0, run.stderr
    lines = [json.loads(line) for line in run.stdout.splitlines()]
    assert len(lines) == 1 and lines[0]["level"] == "warning" and lines[0]["group"] == "root"
    assert "not permitted" in lines[0]["reason"].lower()
