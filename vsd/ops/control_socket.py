"""The operator interface: a Unix socket, one JSON object per line each way (like gpsd and
chrony). Every request names the protocol version and a command:

    {"v": 1, "cmd": "status"}
    {"v": 1, "cmd": "train", "follow": true}     progress lines until the job ends
    {"v": 1, "cmd": "correct"}                    a correction job (RSI; commissioning)
    {"v": 1, "cmd": "nominal", "position": null, "signals": ["dz1"]}
                                                  the nominal re-teach after a sensor swap
    {"v": 1, "cmd": "models"}                     stored versions with their quality
    {"v": 1, "cmd": "accept", "version": 3}       use that version from now on
    {"v": 1, "cmd": "rollback"}                   back to the version before the current one
    {"v": 1, "cmd": "trace"}                      the latest training trace, summarised
    {"v": 1, "cmd": "reload"}                     read the configuration file again

Every answer has ``"v"`` and ``"ok"``; a refusal says why in ``"error"``. Progress lines
have ``"progress"``; the last line of a followed job has ``"done": true``. The socket file
is group-restricted (0660); a peer whose credentials are not allowed is told so and cut
off. A malformed or oversized request is answered with an error, never with a crash, and
a client that goes away mid-request costs nothing.

What a local peer can hold is bounded: at most ``max_clients`` connections at once (one
more is told so and closed, so idle clients cannot use up the daemon's file descriptors),
a request line of at most ``MAX_REQUEST`` bytes, and ``idle_timeout`` seconds to finish a
request. Every refusal is counted and logged at most once per period with the number held
back (``vsd.logs``).
"""

from __future__ import annotations

import asyncio
import contextlib
import grp
import json
import os
import pwd
import socket
import struct
from collections.abc import Awaitable, Callable
from pathlib import Path

import numpy as np
import structlog

from vsd.daemon.states import TransitionRefusedError
from vsd.daemon.status import CellStatus
from vsd.model_store import ModelStoreError

VERSION = 1
MAX_REQUEST = 64 * 1024
MAX_CLIENTS = 16  # operators, vsd ctl, a dashboard: a handful at most
IDLE_TIMEOUT = 60.0  # seconds to send a whole request line
log = structlog.get_logger("vsd.ops")
COMMANDS = (
    "status",
    "train",
    "correct",
    "nominal",
    "models",
    "accept",
    "rollback",
    "trace",
    "reload",
)
MUTATING = ("train", "correct", "nominal", "accept", "rollback", "reload")
JOBS = ("train", "correct", "nominal")


def allowed_peers(group: str | None) -> set[int]:
    """uids that may talk to the daemon: root, the daemon's own user, members of ``group``."""
    uids = {0, os.getuid()}
    if group:
        with contextlib.suppress(KeyError):
            entry = grp.getgrnam(group)
            for member in entry.gr_mem:
                with contextlib.suppress(KeyError):
                    uids.add(pwd.getpwnam(member).pw_uid)
            uids |= {p.pw_uid for p in pwd.getpwall() if p.pw_gid == entry.gr_gid}
    return uids


def _peer_uid(writer) -> int | None:
    sock = writer.get_extra_info("socket")
    try:
        creds = sock.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, struct.calcsize("3i"))
    except OSError:
        return None
    _pid, uid, _gid = struct.unpack("3i", creds)
    return uid


class ControlServer:
    def __init__(
        self,
        daemon,
        path: str | Path,
        *,
        group: str | None = None,
        allowed: set[int] | None = None,
        reload: Callable[[], Awaitable[str]] | None = None,
        max_clients: int = MAX_CLIENTS,
        idle_timeout: float = IDLE_TIMEOUT,
    ):
        if max_clients < 1 or not idle_timeout > 0:  # also refuses NaN
            raise ValueError("max_clients must be ≥ 1 and idle_timeout > 0")
        self.daemon, self.path, self.group = daemon, Path(path), group
        self.allowed = allowed if allowed is not None else allowed_peers(group)
        self.reload = reload
        self.max_clients, self.idle_timeout = max_clients, idle_timeout
        self.bad_requests = 0
        self.refused_peers = 0
        self.refused_busy = 0  # connections over max_clients
        self.idle_closed = 0  # clients that sent no whole request in idle_timeout
        self.internal_errors = 0
        self.group_problem: str | None = None  # why the socket is not the group's
        self._server = None
        self._clients: set[asyncio.Task] = set()

    async def start(self) -> ControlServer:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with contextlib.suppress(FileNotFoundError):
            self.path.unlink()  # a socket left by a daemon that died
        old = os.umask(0o117)  # born 0660: never reachable by others, not even briefly
        try:
            self._server = await asyncio.start_unix_server(
                self._client, path=str(self.path), limit=MAX_REQUEST
            )
        finally:
            os.umask(old)
        if self.group:
            self._give_to_group()
        return self

    def _give_to_group(self) -> None:
        """chown to the operators' group; if that fails its members get EACCES, so say it."""
        try:
            os.chown(self.path, -1, grp.getgrnam(self.group).gr_gid)
            return
        except KeyError:
            self.group_problem = f"there is no group {self.group!r}"
        except OSError as exc:
            self.group_problem = f"{exc.strerror or exc} (the daemon's uid is {os.getuid()})"
        log.warning(
            "operator socket not given to its group: only root and the daemon's user can use it",
            path=str(self.path),
            group=self.group,
            reason=self.group_problem,
        )

    async def close(self) -> None:
        if self._server is not None:
            self._server.close()
            await self._server.wait_closed()
            self._server = None
        for task in list(self._clients):
            task.cancel()
        for task in list(self._clients):
            with contextlib.suppress(asyncio.CancelledError):
                await task
        with contextlib.suppress(FileNotFoundError):
            self.path.unlink()

    async def _client(self, reader, writer) -> None:
        task = asyncio.current_task()
        self._clients.add(task)
        try:
            if len(self._clients) > self.max_clients:
                self.refused_busy += 1
                log.warning("operator connection refused: too many", limit=self.max_clients)
                await self._send(writer, _error(f"busy: {self.max_clients} clients connected"))
                return
            uid = _peer_uid(writer)
            if uid not in self.allowed:
                self.refused_peers += 1
                log.warning("operator connection refused: not allowed", uid=uid, repeat_key=uid)
                await self._send(writer, _error(f"permission denied for uid {uid}"))
                return
            while True:
                try:
                    line = await asyncio.wait_for(reader.readuntil(b"\n"), self.idle_timeout)
                except asyncio.IncompleteReadError:
                    return  # the client went away
                except TimeoutError:
                    self.idle_closed += 1
                    log.warning("operator connection idle: closed", timeout=self.idle_timeout)
                    await self._send(writer, _error(f"idle for {self.idle_timeout:g} s: closed"))
                    return
                except asyncio.LimitOverrunError:
                    self._bad(f"request longer than {MAX_REQUEST} bytes")
                    await self._send(writer, _error(f"request longer than {MAX_REQUEST} bytes"))
                    return
                await self._answer(line, writer)
        except (ConnectionError, BrokenPipeError):
            return
        except TimeoutError:
            self.idle_closed += 1
            log.warning("operator connection not reading: closed", timeout=self.idle_timeout)
        except Exception as exc:  # a bug here must cost one connection, never the daemon
            self.internal_errors += 1
            log.exception("operator connection failed", error=f"{type(exc).__name__}: {exc}")
            with contextlib.suppress(Exception):
                await self._send(writer, _error(f"internal error: {type(exc).__name__}"))
        finally:
            writer.close()
            with contextlib.suppress(ConnectionError, BrokenPipeError):
                await writer.wait_closed()
            self._clients.discard(task)

    async def _send(self, writer, answer: dict) -> None:
        writer.write((json.dumps({"v": VERSION, **answer}, default=_jsonable) + "\n").encode())
        # a client that never reads must not hold its place for ever
        await asyncio.wait_for(writer.drain(), self.idle_timeout)

    def _bad(self, why: str) -> None:
        self.bad_requests += 1
        log.warning("bad operator request", error=why[:200], repeat_key="bad request")

    async def _answer(self, line: bytes, writer) -> None:
        problem, request = parse_request(line)
        if problem is not None:
            self._bad(problem)
            await self._send(writer, _error(problem))
            return
        command = request["cmd"]
        try:
            if command in JOBS:
                options = nominal_options(request) if command == "nominal" else {}
                await self._job(command, bool(request.get("follow")), writer, options)
                return
            answer = getattr(self, f"_cmd_{command}")(request)
            if command == "reload":  # the link or the sensors may restart meanwhile
                answer = await answer
        except (TransitionRefusedError, ModelStoreError, ValueError, KeyError) as exc:
            answer = _error(str(exc))
        await self._send(writer, answer)

    # commands -----------------------------------------------------------------------------
    def _cmd_status(self, _request) -> dict:
        return {"ok": True, **status(self.daemon.status)}

    async def _job(self, job: str, follow: bool, writer, options: dict | None = None) -> None:
        queue: asyncio.Queue = asyncio.Queue()
        self.daemon.progress.append(queue.put_nowait)
        try:
            task = self.daemon.request(job, **(options or {}))
        except TransitionRefusedError as exc:
            self.daemon.progress.remove(queue.put_nowait)
            await self._send(writer, _error(str(exc)))
            return
        try:
            await self._send(writer, {"ok": True, "job": job, "started": True})
            if not follow or task is None:
                return
            while not task.done():
                getter = asyncio.ensure_future(queue.get())
                done, _ = await asyncio.wait({getter, task}, return_when=asyncio.FIRST_COMPLETED)
                if getter in done:
                    await self._send(writer, {"ok": True, "progress": getter.result()})
                else:
                    getter.cancel()
            while not queue.empty():
                await self._send(writer, {"ok": True, "progress": queue.get_nowait()})
            result = task.result()
            answer = {"ok": bool(result.get("ok")), "done": True, "result": dict(result)}
            await self._send(writer, answer)
        finally:
            with contextlib.suppress(ValueError):
                self.daemon.progress.remove(queue.put_nowait)

    def _cmd_models(self, _request) -> dict:
        store = self.daemon.store
        model = self.daemon.status.model
        current = model.version if model else None
        models = []
        for version in store.versions():
            try:
                model = store.load(version)
                entry = {"version": version, "quality": model.quality, "trace": model.trace}
                if model.provenance:  # a version a nominal re-teach made: why, from which
                    entry["provenance"] = model.provenance
                models.append(entry)
            except ModelStoreError as exc:
                models.append({"version": version, "damaged": str(exc)})
        return {"ok": True, "current": current, "models": models}

    def _cmd_accept(self, request) -> dict:
        version = request.get("version")
        if not isinstance(version, int) or isinstance(version, bool):
            raise ValueError("accept needs a model version (a whole number)")
        versions = self.daemon.store.versions()
        if version not in versions:
            known = ", ".join(map(str, versions)) or "none yet"
            raise ValueError(f"no model version {version}; versions: {known}")
        return {"ok": True, "current": self.daemon.use_model(version)}

    def _cmd_rollback(self, _request) -> dict:
        model = self.daemon.status.model
        current = model.version if model else None
        older = [v for v in self.daemon.store.versions() if current is None or v < current]
        if not older:
            raise ValueError("no older model to roll back to")
        return {"ok": True, "current": self.daemon.use_model(older[-1])}

    def _cmd_trace(self, _request) -> dict:
        trace = self.daemon.trace
        if trace is None:
            raise ValueError("no training trace since the daemon started")
        stats = trace.nominal_statistics()
        return {
            "ok": True,
            "dofs": trace.dofs,
            "signals": trace.signals,
            "rows": len(trace),
            "steps": [{"name": st.name, "rows": len(st)} for st in trace.steps],
            "nominal": [{"signal": s.name, "mean": s.mean, "sigma": s.sigma} for s in stats],
        }

    async def _cmd_reload(self, _request) -> dict:
        if self.reload is None:
            raise ValueError("this daemon has no configuration file to reload")
        outcome = await self.reload()
        return {"ok": outcome.startswith("applied"), "reload": outcome}


def parse_request(line: bytes) -> tuple[str | None, dict]:
    """(None, request) for a well-formed request line, else (why not, {}): the sans-IO part
    of the socket, fed any bytes. A nesting too deep for the parser is a refusal too."""
    try:
        request = json.loads(line)
    except (ValueError, UnicodeDecodeError) as exc:
        return f"not a JSON object: {exc}", {}
    except RecursionError:
        return "not a JSON object: nested too deeply", {}
    if not isinstance(request, dict):
        return "not a JSON object: a request is a JSON object", {}
    version = request.get("v")
    if type(version) is not int or version != VERSION:  # True and 1.0 equal 1 in Python
        return f"protocol version {VERSION} expected", {}
    command = request.get("cmd")
    if not isinstance(command, str) or command not in COMMANDS:
        return f"unknown command {str(command)[:40]!r}; known: {COMMANDS}", {}
    return None, request


def nominal_options(request: dict) -> dict:
    """The nominal job's ``position`` (a name or null) and ``signals`` (a list of names or
    null: every signal), checked; ValueError names what is wrong."""
    position, signals = request.get("position"), request.get("signals")
    if position is not None and not (isinstance(position, str) and 0 < len(position) <= 64):
        raise ValueError("nominal: position must be a name (a string) or null")
    if signals is not None and not (
        isinstance(signals, list)
        and 0 < len(signals) <= 1000
        and all(isinstance(n, str) and 0 < len(n) <= 64 for n in signals)
    ):
        raise ValueError("nominal: signals must be a list of signal names or null")
    return {"position": position, "signals": signals}


def status(cell: CellStatus) -> dict:
    """The ``status`` answer: the daemon's published snapshot, as JSON."""
    return cell.as_json()


def _error(text: str) -> dict:
    return {"ok": False, "error": text}


def _jsonable(value):
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return str(value)
