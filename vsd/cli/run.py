"""``vsd run CELL.yaml``: the cell daemon in the foreground, until SIGTERM or SIGINT.

A configuration that does not validate is refused before anything starts (exit 1, every
problem with file, line and key); a link that cannot start (port taken, no such serial
device) ends the daemon with exit 1 and the reason.
"""

from __future__ import annotations

import asyncio
import contextlib
import signal
import sys

from vsd.cli import load_cell
from vsd.cli.signals import EXIT_SIGINT, run_until_stopped, say_stopped
from vsd.config import CellConfig, ConfigError, load_config


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "run",
        help="run the cell daemon on a cell configuration",
        description="Run the cell daemon in the foreground until SIGTERM (exit 0) or "
        "Ctrl-C (exit 130).",
    )
    p.add_argument("config", help="cell configuration (YAML)")
    p.add_argument(
        "--log-level", choices=("debug", "info", "warning"), default="info", help="default info"
    )
    p.add_argument(
        "--log-format",
        choices=("auto", "json", "console"),
        default="auto",
        help="JSON lines on stdout under systemd (auto), readable lines on a terminal",
    )
    p.set_defaults(run=run_daemon)


def run_daemon(args) -> int:
    from vsd.daemon.links import LinkStartError
    from vsd.logs import configure

    configure(args.log_level, args.log_format)
    config = load_cell(args.config, "vsd run")
    if config is None:
        return 1
    try:
        signum, _ = run_until_stopped(lambda stop: _serve(config, args.config, stop))
    except LinkStartError as exc:
        print(f"vsd run: the robot link cannot start: {exc}", file=sys.stderr)
        return 1
    if signum is not None:
        say_stopped("vsd run", signum)
    # SIGTERM is the service manager's normal stop; Ctrl-C is an interruption
    return EXIT_SIGINT if signum == signal.SIGINT else 0


async def _serve(config: CellConfig, path: str, stop: asyncio.Event) -> None:
    import structlog

    from vsd.daemon.cell import CellDaemon
    from vsd.logs import bind_context
    from vsd.ops.control_socket import ControlServer
    from vsd.ops.metrics import Metrics
    from vsd.ops.notify import Notifier

    log = structlog.get_logger("vsd")
    notifier = Notifier()
    loop = asyncio.get_running_loop()  # SIGINT and SIGTERM set ``stop`` (vsd.cli.signals)

    def say(text: str) -> None:
        print(text, flush=True)

    bind_context(cell=config.cell.name)
    daemon = CellDaemon(config, say=say, metrics=Metrics)
    daemon.listeners.append(lambda t: notifier.status(f"{t.target}: {t.reason or t.event}"))

    async def reload() -> str:
        """SIGHUP and the operator's reload: validate the whole file, then swap between
        jobs; a bad file keeps the running configuration and says why."""
        notifier.reloading()
        try:
            outcome = await daemon.reload(load_config(path))
        except (ConfigError, OSError) as exc:
            daemon.reloads["refused"] += 1
            daemon.publish()
            problems = exc.problems if isinstance(exc, ConfigError) else [str(exc)]
            outcome = f"refused: {'; '.join(problems)}"
        log.info("configuration reload", file=path, outcome=outcome)
        notifier.ready()
        notifier.status(f"{daemon.status.state}: reload {outcome}"[:200])
        return outcome

    async with daemon:
        try:
            port = daemon.metrics.serve(config.metrics.address)
            say(f"metrics on http://{config.metrics.address.rpartition(':')[0]}:{port}/")
        except OSError as exc:
            log.error(
                "metrics endpoint not started", address=config.metrics.address, error=str(exc)
            )
        operator = config.operator
        server = ControlServer(daemon, operator.socket, group=operator.group, reload=reload)
        try:
            await server.start()
            say(f"operator socket {operator.socket}")
        except OSError as exc:
            log.error("operator socket not started", path=operator.socket, error=str(exc))
            server = None
        reloads: set[asyncio.Task] = set()  # held until done (the loop keeps weak references)

        def hangup() -> None:
            task = asyncio.create_task(reload())
            reloads.add(task)
            task.add_done_callback(reloads.discard)

        loop.add_signal_handler(signal.SIGHUP, hangup)
        watchdog = asyncio.create_task(notifier.watchdog())
        now = daemon.status
        notifier.ready(f"{now.state}: cell {config.cell.name}, {now.link.kind}")
        try:
            await stop.wait()
        finally:
            notifier.stopping()
            watchdog.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await watchdog
            if server is not None:
                await server.close()
            notifier.close()
