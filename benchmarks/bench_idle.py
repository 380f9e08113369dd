"""CPU of an idle daemon: ``python -m benchmarks.bench_idle [--seconds S] [--rounds R]``.

The simulated cell's hardware (``vsd simulate --hardware-only``, its own processes) with
five optoNCDT lasers at 750 Hz and a Gocator at 100 Hz (the cell file without its
camera), read in turn by
1. ``vsd run`` on that cell file: the daemon idle (no job; sensors streaming, signals
   evaluated, the RSI link process answering the robot every 4 ms);
2. the floor: a minimal process that starts the same streams (the same commands) and reads
   their bytes on one asyncio loop (pty readers, the Gocator's data socket, its pings),
   converting each read to numbers with numpy and nothing else.
Measured: the CPU time of the daemon's own process (all its threads; the link process
apart) and of the floor process over ``S`` seconds after a warm-up, as a share of one
core; ``R`` rounds, interleaved. Target (issue 23): the idle daemon ≤ 3 % of a core.

The simulated hardware shares the machine: on a busy one it sends fewer values and
profiles than configured, and the daemon then has less to do. Each round therefore says
what the daemon received (its ``vsd_sensor_samples_total`` over the window, from its
metrics endpoint), so that a low figure from a starved simulator is not mistaken for a
cheap daemon.

Figures are printed, not asserted: this machine is shared and timing is noisy.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import os
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

import yaml

from benchmarks.bench_rsi_cpu import process_cpu
from benchmarks.table import Row, render

WARM_UP = 8.0  # s after start before measuring (imports, connections, the link process)


def _free_port(kind: int = socket.SOCK_DGRAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _vsd(*args: str, **kw) -> subprocess.Popen:
    code = "import sys; from vsd.cli.main import main; sys.exit(main())"
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1"}
    return subprocess.Popen([sys.executable, "-c", code, *args], env=env, **kw)


def _idle_cell(cell: Path) -> Path:
    """The simulated cell's file without the camera (and the signals it feeds)."""
    config = yaml.safe_load(cell.read_text())
    cameras = {n for n, s in config["sensors"].items() if s["kind"] == "gige"}
    config["sensors"] = {n: s for n, s in config["sensors"].items() if n not in cameras}
    dropped = {n for n, s in config["signals"].items() if s["sensor"] in cameras}
    config["signals"] = {n: s for n, s in config["signals"].items() if n not in dropped}
    if "control_signals" in config:
        config["control_signals"] = [n for n in config["control_signals"] if n not in dropped]
    # a port of its own for the metrics (the received samples are read there)
    config["metrics"] = {"address": f"127.0.0.1:{_free_port(socket.SOCK_STREAM)}"}
    out = cell.with_name("idle.yaml")
    out.write_text(yaml.safe_dump(config, sort_keys=False))
    return out


def _received(metrics: str | None) -> dict[str, float]:
    """Samples received so far per sensor, from the daemon's metrics ({} without them)."""
    if metrics is None:
        return {}
    try:
        with urllib.request.urlopen(f"http://{metrics}/metrics", timeout=5) as reply:
            text = reply.read().decode()
    except OSError:
        return {}
    counts = {}
    for line in text.splitlines():
        if line.startswith('vsd_sensor_samples_total{sensor="'):
            name = line.split('"')[1]
            counts[name] = float(line.rsplit(" ", 1)[1])
    return counts


def _measure(
    process: subprocess.Popen, seconds: float, metrics: str | None = None
) -> tuple[float, dict[str, float]]:
    """(share of a core, samples received per second per sensor) over ``seconds``."""
    time.sleep(WARM_UP)
    if process.poll() is not None:
        raise RuntimeError(f"the measured process ended early ({process.returncode})")
    before, cpu, wall = _received(metrics), process_cpu(process.pid), time.monotonic()
    time.sleep(seconds)
    share = (process_cpu(process.pid) - cpu) / (time.monotonic() - wall)
    after, elapsed = _received(metrics), time.monotonic() - wall
    _end(process, signal.SIGTERM)
    rates = {k: (after[k] - before.get(k, 0.0)) / elapsed for k in after}
    return share, rates


def _end(process: subprocess.Popen, signum: int, patience: float = 20.0) -> None:
    process.send_signal(signum)
    try:
        process.wait(patience)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait()


# the floor ---------------------------------------------------------------------------------
async def _floor(cell: Path) -> None:
    """Start the cell's sensor streams and read them, nothing more (until SIGTERM)."""
    import numpy as np
    import serial

    from drivers.gocator import protocol as g
    from drivers.optoncdt import protocol as p

    config = yaml.safe_load(cell.read_text())
    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    loop.add_signal_handler(signal.SIGTERM, stop.set)
    total, count = [0], [0]

    def reader(fd: int):
        def read() -> None:
            try:
                data = os.read(fd, 65536)
            except OSError:  # the simulator's end closed: nothing more to read
                data = b""
            if not data:
                loop.remove_reader(fd)
                return
            count[0] += len(data)
            total[0] += int(np.frombuffer(data, np.uint8)[::2].sum())

        return read

    ports = []
    for spec in config["sensors"].values():
        if spec["kind"] == "optoncdt":
            port = serial.serial_for_url(spec["url"], baudrate=115200, timeout=0.02)
            ports.append(port)
            rate = p.SCANRATES_1402[int(spec.get("rate", 750))]
            for command in (
                p.ild1402_command("SET_OUTPUT_CHANNEL", 1),
                p.ild1402_command("SET_SCANRATE", rate),
                p.ild1402_command("DAT_OUT_ON"),
            ):
                port.write(command)
            os.set_blocking(port.fileno(), False)
            loop.add_reader(port.fileno(), reader(port.fileno()))
    streams = []
    for spec in config["sensors"].values():
        if spec["kind"] == "gocator":
            host = spec["host"]
            control = await asyncio.open_connection(host, spec["control_port"])
            data = await asyncio.open_connection(host, spec["data_port"])
            for name in ("protocol_version", "start"):  # one request, one reply
                control[1].write(g.command(name))
                await asyncio.wait_for(control[0].read(65536), 5.0)
            streams.append((control, data))

    async def drain(stream) -> None:
        while chunk := await stream.read(1 << 20):
            count[0] += len(chunk)
            total[0] += int(np.frombuffer(chunk, np.uint8)[::64].sum())

    async def ping(writer) -> None:
        while True:
            await asyncio.sleep(1.0)
            writer.write(g.ping(3_000_000))

    tasks = [asyncio.create_task(drain(reader)) for (reader, _), _ in streams]
    tasks += [asyncio.create_task(drain(reader)) for _, (reader, _) in streams]
    tasks += [asyncio.create_task(ping(c[1])) for c, _ in streams]
    started = time.monotonic()
    await stop.wait()
    for task in tasks:
        task.cancel()
    for (_, control), (_, data) in streams:
        control.close()
        data.close()
    for port in ports:  # as the driver leaves them
        loop.remove_reader(port.fileno())
        os.set_blocking(port.fileno(), True)
        with contextlib.suppress(serial.SerialException, OSError):  # the simulator ended
            port.write(p.ild1402_command("DAT_OUT_OFF"))
        port.close()
    print(
        f"  floor: {count[0] / (time.monotonic() - started) / 1e3:.1f} kB/s read",
        file=sys.stderr,
    )


# the benchmark -----------------------------------------------------------------------------
def measure(seconds: float, rounds: int) -> dict[str, list[float]]:
    """Shares of a core per round (``daemon``, ``floor``) and what the daemon received
    (``values``: optoNCDT values a second, ``profiles``: Gocator profiles a second)."""
    shares: dict[str, list[float]] = {"daemon": [], "floor": [], "values": [], "profiles": []}
    with tempfile.TemporaryDirectory(prefix="vsd-idle-") as tmp:
        hardware = _vsd(
            "simulate",
            "--hardware-only",
            "--storage",
            tmp,
            "--rsi-port",
            str(_free_port()),
            stdout=subprocess.PIPE,
            text=True,
        )
        try:
            cell = None
            for line in hardware.stdout:
                if line.startswith("cell file: "):
                    cell = Path(line.removeprefix("cell file: ").strip())
                    break
            if cell is None:
                raise RuntimeError("the simulated hardware did not start")
            idle = _idle_cell(cell)
            config = yaml.safe_load(idle.read_text())
            metrics = config["metrics"]["address"]
            kinds = {name: spec["kind"] for name, spec in config["sensors"].items()}
            for _ in range(rounds):  # interleaved
                if hardware.poll() is not None:
                    raise RuntimeError(f"the simulated hardware ended ({hardware.returncode})")
                daemon = _vsd(  # its health warnings under load are not the figure
                    "run", str(idle), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
                )
                share, rates = _measure(daemon, seconds, metrics)
                shares["daemon"].append(share)
                for key, kind in (("values", "optoncdt"), ("profiles", "gocator")):
                    shares[key].append(sum(r for n, r in rates.items() if kinds[n] == kind))
                floor = subprocess.Popen(
                    [sys.executable, "-m", "benchmarks.bench_idle", "--floor", str(idle)]
                )
                shares["floor"].append(_measure(floor, seconds)[0])
                print(
                    f"  round: daemon {shares['daemon'][-1]:.2%} (received "
                    f"{shares['values'][-1]:.0f} optoNCDT values/s, "
                    f"{shares['profiles'][-1]:.0f} profiles/s), floor "
                    f"{shares['floor'][-1]:.2%} of a core, load {os.getloadavg()[0]:.1f}",
                    flush=True,
                )
        finally:
            _end(hardware, signal.SIGINT)
    return shares


def rows(repeats: int = 3, seconds: float = 15.0) -> list[Row]:
    shares = measure(seconds, repeats)
    ours, floor = shares["daemon"], shares["floor"]
    values, profiles = statistics.median(shares["values"]), statistics.median(shares["profiles"])
    return [
        Row(
            "idle daemon CPU, 5 optoNCDT 750 Hz + Gocator 100 Hz; received (median) "
            f"{values:.0f} values/s + {profiles:.0f} profiles/s (baseline: bare stream reader)",
            "≤ 3 %",
            min(ours) * 100,
            min(floor) * 100,
            "% of a core",
            statistics.median(ours) * 100,
            statistics.median(floor) * 100,
        )
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=15.0)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--floor", type=Path, help=argparse.SUPPRESS)  # the floor process
    args = parser.parse_args()
    if args.floor:
        asyncio.run(_floor(args.floor))
        return
    print(f"load average at start: {os.getloadavg()[0]:.1f}")
    print(render(rows(max(3, args.rounds), args.seconds)))


if __name__ == "__main__":
    main()
