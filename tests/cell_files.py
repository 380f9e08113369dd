"""A cell file for tests that run the daemon without the simulated hardware: the simulated
cell's YAML on a chosen RSI port, with its storage, operator socket and metrics in the
test's own places, and sensors that point nowhere (their drivers keep retrying)."""

from __future__ import annotations

import asyncio
import socket
import sys
from pathlib import Path

from simulators.simulated_cell import CONFIG


def free_port(kind=socket.SOCK_DGRAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def cell_text(tmp_path: Path, *, rsi_port: int | None = None, metrics_port: int = 0) -> str:
    return (
        CONFIG.read_text()
        .replace("port: 49152", f"port: {rsi_port or free_port()}")
        .replace("./vsd-simulated", str(tmp_path / "state"))
        .replace("url: simulated", f"url: {tmp_path}/no-such-tty")
        + f"\nmetrics: {{address: '127.0.0.1:{metrics_port}'}}\n"
        + f"operator: {{socket: '{tmp_path}/vsd.sock', group: null}}\n"
    )


def cell_file(tmp_path: Path, **kw) -> Path:
    path = tmp_path / "cell.yaml"
    path.write_text(cell_text(tmp_path, **kw))
    return path


async def vsd_ctl(sock, *args) -> tuple[int, str, str]:
    """``vsd ctl --socket SOCK ARGS…`` as its own process: exit status, stdout, stderr."""
    process = await asyncio.create_subprocess_exec(
        sys.executable,
        "-m",
        "vsd.cli.main",
        "ctl",
        "--socket",
        str(sock),
        *args,
        stdout=asyncio.subprocess.PIPE,
        stderr=asyncio.subprocess.PIPE,
    )
    out, err = await asyncio.wait_for(process.communicate(), 60)
    return process.returncode, out.decode(), err.decode()
