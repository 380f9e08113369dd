"""The daemon as a service: systemd notifications and watchdog pings under a fake
NOTIFY_SOCKET, SIGHUP reloads (good and bad files), the metrics endpoint (parsed, and
checked by promtool where it is installed), and the operator socket: its commands, its
permissions, and clients that misbehave."""

from __future__ import annotations

import asyncio
import json
import os
import re
import shutil
import signal
import socket
import stat
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest
from prometheus_client.parser import text_string_to_metric_families

from tests.cell_files import cell_text, free_port
from vsd.config import load_config
from vsd.daemon.cell import CellDaemon
from vsd.ops.control_socket import ControlServer
from vsd.ops.notify import Notifier

REPO = Path(__file__).resolve().parents[1]
# -- systemd, reload, metrics: the real entry point in a subprocess --------------------------


class _Notifications:
    def __init__(self, path):
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(path))
        self.sock.settimeout(0.2)
        self.messages: list[tuple[float, str]] = []

    def until(self, predicate, timeout=20.0) -> str:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                text = self.sock.recv(4096).decode()
            except TimeoutError:
                continue
            self.messages.append((time.monotonic(), text))
            if predicate(text):
                return text
        raise AssertionError(f"no such notification; got {[m for _, m in self.messages]}")


def test_the_service_notifies_systemd_pings_the_watchdog_reloads_and_exports_metrics(tmp_path):
    metrics_port = free_port(socket.SOCK_STREAM)
    path = tmp_path / "cell.yaml"
    path.write_text(cell_text(tmp_path, metrics_port=metrics_port))
    notify = _Notifications(tmp_path / "notify.sock")
    env = {**os.environ, "NOTIFY_SOCKET": str(tmp_path / "notify.sock"), "WATCHDOG_USEC": "200000"}
    daemon = subprocess.Popen(
        [sys.executable, "-m", "vsd.cli.main", "run", str(path), "--log-level", "warning"],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        ready = notify.until(lambda m: "READY=1" in m)
        assert "STATUS=idle: cell simulated, rsi-udp" in ready
        first = notify.until(lambda m: m == "WATCHDOG=1")
        notify.until(lambda m: m == "WATCHDOG=1")
        pings = [t for t, m in notify.messages if m == "WATCHDOG=1"]
        # they repeat at half of WATCHDOG_USEC: that interval is the daemon's setting (the
        # gaps between arrivals are the machine's, and systemd, not this test, judges those)
        assert len(pings) >= 2
        assert Notifier({"WATCHDOG_USEC": env["WATCHDOG_USEC"]}).watchdog_interval == 0.1
        assert first

        exposition = urllib.request.urlopen(f"http://127.0.0.1:{metrics_port}/metrics").read()
        families = {f.name: f for f in text_string_to_metric_families(exposition.decode())}
        state = {s.labels["state"]: s.value for s in families["vsd_cell_state"].samples}
        assert state["idle"] == 1 and sum(state.values()) == 1
        assert "vsd_rsi_reply_latency_seconds" in families
        health = families["vsd_sensor_health"].samples
        assert {s.labels["sensor"] for s in health} >= {"dz1", "dx", "stripe"}
        # every metric the shipped Grafana dashboard graphs exists (3964R ones on 3964R
        # cells, the model's quality once there is a model)
        dashboard = (REPO / "etc" / "grafana-dashboard.json").read_text()
        for name in set(re.findall(r"vsd_[a-z0-9_]+", dashboard)):
            base = re.sub(r"_(bucket|total|info)$", "", name)
            later = ("vsd_serial3964", "vsd_model_cod", "vsd_model_condition")
            assert name in families or base in families or base.startswith(later), name
        if shutil.which("promtool"):
            check = subprocess.run(
                ["promtool", "check", "metrics"], input=exposition, capture_output=True
            )
            assert check.returncode == 0 and not check.stdout.strip(), check.stdout + check.stderr

        # a good reload: a control setting changes in place
        path.write_text(path.read_text().replace("gain: 0.7", "gain: 0.5"))
        daemon.send_signal(signal.SIGHUP)
        notify.until(lambda m: m.startswith("RELOADING=1") and "MONOTONIC_USEC=" in m)
        notify.until(lambda m: "READY=1" in m)
        assert "reload applied" in notify.until(lambda m: "reload" in m)
        # a bad file keeps the running configuration and says why
        path.write_text(path.read_text().replace("gain: 0.5", "gain: fast"))
        daemon.send_signal(signal.SIGHUP)
        refused = notify.until(lambda m: "reload refused" in m)
        assert "control.gain" in refused and "must be a number" in refused
        exposition = urllib.request.urlopen(f"http://127.0.0.1:{metrics_port}/metrics").read()
        reloads = {
            s.labels["result"]: s.value
            for f in text_string_to_metric_families(exposition.decode())
            if f.name == "vsd_config_reloads"
            for s in f.samples
        }
        assert reloads == {"applied": 1.0, "refused": 1.0, "rolled_back": 0.0}

        daemon.send_signal(signal.SIGTERM)
        notify.until(lambda m: m == "STOPPING=1")
        assert daemon.wait(15) == 0
    finally:
        if daemon.poll() is None:
            daemon.kill()
            daemon.wait()
        notify.sock.close()


# -- the operator socket, in process ---------------------------------------------------------


async def _with_server(tmp_path, body, **server_kw):
    path = tmp_path / "cell.yaml"
    path.write_text(cell_text(tmp_path))
    config = load_config(path)
    daemon = CellDaemon(config, say=lambda _t: None, rsi_port=0)
    async with daemon:
        server = await ControlServer(daemon, tmp_path / "vsd.sock", **server_kw).start()
        try:
            return await body(daemon, server)
        finally:
            await server.close()


async def _ask(path, *requests, raw: bytes | None = None):
    reader, writer = await asyncio.open_unix_connection(str(path))
    try:
        writer.write(
            raw if raw is not None else b"".join(json.dumps(r).encode() + b"\n" for r in requests)
        )
        await writer.drain()
        answers = []
        for _ in range(len(requests) or 1):
            line = await asyncio.wait_for(reader.readline(), 5)
            if not line:
                break
            answers.append(json.loads(line))
        return answers
    finally:
        writer.close()


def test_the_operator_socket_answers_and_refuses_what_it_cannot_do(tmp_path):
    sock = tmp_path / "vsd.sock"

    async def body(daemon, server):
        mode = stat.S_IMODE(os.stat(sock).st_mode)
        status, correct, models, rollback, trace = await _ask(
            sock,
            {"v": 1, "cmd": "status"},
            {"v": 1, "cmd": "correct"},
            {"v": 1, "cmd": "models"},
            {"v": 1, "cmd": "rollback"},
            {"v": 1, "cmd": "trace"},
        )
        return mode, status, correct, models, rollback, trace

    mode, status, correct, models, rollback, trace = asyncio.run(_with_server(tmp_path, body))
    assert mode == 0o660  # the group's, never the world's
    assert status["ok"] and status["v"] == 1 and status["state"] == "idle"
    assert status["model"] is None and set(status["sensors"]) >= {"dz1", "stripe"}
    assert not correct["ok"] and "no model" in correct["error"]
    assert models["ok"] and models["models"] == [] and models["current"] is None
    assert not rollback["ok"] and "no older model" in rollback["error"]
    assert not trace["ok"] and "no training trace" in trace["error"]


def test_malformed_requests_and_vanishing_clients_do_not_hurt_the_socket(tmp_path):
    sock = tmp_path / "vsd.sock"

    async def body(daemon, server):
        answers = []
        answers += await _ask(sock, raw=b"this is not json\n")
        answers += await _ask(sock, raw=b'["a list"]\n')
        answers += await _ask(sock, {"v": 99, "cmd": "status"})
        answers += await _ask(sock, {"v": 1, "cmd": "format-disk"})
        answers += await _ask(sock, {"v": 1, "cmd": "accept", "version": "latest"})
        answers += await _ask(sock, raw=b"x" * (70 * 1024) + b"\n")
        # a client that sends half a request and goes away
        _, writer = await asyncio.open_unix_connection(str(sock))
        writer.write(b'{"v": 1, "cmd": "sta')
        await writer.drain()
        writer.close()
        await asyncio.sleep(0.1)
        after = await _ask(sock, {"v": 1, "cmd": "status"})
        return answers, after, server.bad_requests

    answers, after, bad = asyncio.run(_with_server(tmp_path, body))
    errors = [a["error"] for a in answers]
    assert all(not a["ok"] for a in answers) and len(answers) == 6
    assert "not a JSON object" in errors[0] and "JSON object" in errors[1]
    assert "protocol version 1" in errors[2] and "unknown command" in errors[3]
    assert "whole number" in errors[4] and "longer than" in errors[5]
    assert after[0]["ok"] and bad == 5


def test_a_peer_that_is_not_allowed_is_refused(tmp_path):
    sock = tmp_path / "vsd.sock"

    async def body(daemon, server):
        answers = await _ask(sock, {"v": 1, "cmd": "status"})
        return answers, server.refused_peers

    answers, refused = asyncio.run(_with_server(tmp_path, body, allowed={987654}))
    assert not answers[0]["ok"] and "permission denied" in answers[0]["error"] and refused == 1


@pytest.mark.skipif(not shutil.which("systemd-analyze"), reason="systemd-analyze not installed")
def test_the_unit_file_verifies_and_scores_well_on_security(tmp_path):
    unit = REPO / "systemd" / "vsd.service"
    verify = subprocess.run(
        ["systemd-analyze", "verify", "--man=no", str(unit)], capture_output=True, text=True
    )
    problems = [
        line
        for line in (verify.stdout + verify.stderr).splitlines()
        if "vsd.service" in line and "not executable" not in line and "ExecStart" not in line
    ]
    assert not problems, problems
    security = subprocess.run(
        ["systemd-analyze", "security", "--offline=yes", str(unit)],
        capture_output=True,
        text=True,
    )
    score = float(security.stdout.split("Overall exposure level for vsd.service:")[1].split()[0])
    assert score <= 3.5, security.stdout[-2000:]


def test_old_traces_go_by_count_and_age_but_never_the_one_the_model_names(tmp_path):
    from types import SimpleNamespace

    path = tmp_path / "cell.yaml"
    path.write_text(
        cell_text(tmp_path).replace("storage:\n", "storage:\n  keep_traces: 3\n  keep_days: 30\n")
    )
    daemon = CellDaemon(load_config(path), say=lambda _t: None, rsi_port=0)
    folder = tmp_path / "traces"
    folder.mkdir()
    now = time.time()
    ages = {"a": 90, "b": 5, "c": 4, "d": 3, "e": 2, "f": 0}  # days
    for name, days in ages.items():
        trace = folder / f"training-{name}.csv"
        trace.write_text("x")
        os.utime(trace, (now - days * 86400, now - days * 86400))
    daemon.model = SimpleNamespace(trace=folder / "training-a.csv")  # the model's own trace
    daemon._retain_traces(folder / "training-f.csv")
    left = sorted(p.stem.removeprefix("training-") for p in folder.iterdir())
    assert left == ["a", "d", "e", "f"]  # b, c beyond the count; a kept for the model
