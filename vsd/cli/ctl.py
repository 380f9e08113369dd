"""``vsd ctl``: the operator's client for the daemon's control socket.

vsd ctl status                  what the cell is doing
vsd ctl train [--no-follow]     a training job, with its progress
vsd ctl correct [--no-follow]   a correction job (commissioning, RSI)
vsd ctl nominal [POSITION] [--signal S]…  the nominal re-teach after a sensor swap (RSI)
vsd ctl models                  stored models; accept N; rollback
vsd ctl trace                   the latest training trace
vsd ctl reload                  read the configuration file again
"""

from __future__ import annotations

import json
import socket
import sys

from vsd.cli.analysis import UsageError
from vsd.ops.control_socket import COMMANDS, VERSION

DEFAULT_SOCKET = "/run/vsd/vsd.sock"


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "ctl", help="talk to the running daemon", description=__doc__.splitlines()[0]
    )
    p.add_argument("--socket", default=DEFAULT_SOCKET, help=f"default {DEFAULT_SOCKET}")
    p.add_argument("--json", action="store_true", help="print the daemon's JSON answers")
    p.add_argument("--timeout", type=float, default=600.0, help="seconds to wait (default 600)")
    p.add_argument(
        "action",  # not "command": that is the subcommand's own name (vsd ctl)
        metavar="COMMAND",
        choices=COMMANDS,
        help="status, train, correct, nominal [POSITION], models, accept N, rollback, trace or "
        "reload",
    )
    p.add_argument("version", nargs="?", help="accept: the model version N; nominal: the position")
    p.add_argument(
        "--signal",
        action="append",
        metavar="S",
        help="nominal: re-teach only this control signal (repeatable; default every one)",
    )
    p.add_argument("--no-follow", action="store_true", help="train/correct/nominal: do not wait")
    p.set_defaults(run=run_ctl)


def run_ctl(args) -> int:
    request = {"v": VERSION, "cmd": args.action}
    if args.action == "accept":
        if args.version is None or not args.version.isdigit():
            raise UsageError("accept needs the model version: vsd ctl accept N")
        request["version"] = int(args.version)
    elif args.action == "nominal":
        request.update(position=args.version, signals=args.signal)
    elif args.version is not None:
        raise UsageError(f"{args.action} takes no version (only accept N does)")
    if args.signal and args.action != "nominal":
        raise UsageError("--signal goes with nominal")
    if args.action in ("train", "correct", "nominal"):
        request["follow"] = not args.no_follow
    try:
        client = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        client.settimeout(args.timeout)
        client.connect(args.socket)
    except OSError as exc:
        print(
            f"vsd ctl: cannot reach the daemon at {args.socket}: {exc.strerror or exc}",
            file=sys.stderr,
        )
        return 1
    ok, answered = False, False
    with client, client.makefile("rwb") as stream:
        stream.write((json.dumps(request) + "\n").encode())
        stream.flush()
        for line in stream:
            try:
                answer = json.loads(line)
                if not isinstance(answer, dict):
                    raise ValueError("not an object")
            except ValueError as exc:
                print(f"vsd ctl: the daemon's answer is not JSON: {exc}", file=sys.stderr)
                return 1
            answered = True
            if args.json:
                print(json.dumps(answer), flush=True)
            else:
                _show(args.action, answer)
            ok = bool(answer.get("ok"))
            if "progress" in answer or (answer.get("started") and not args.no_follow):
                continue
            break
    if not answered:
        print(f"vsd ctl: the daemon at {args.socket} closed without answering", file=sys.stderr)
    return 0 if ok else 1


def _numbers(value, fmt: str) -> str:
    """A number or a list of numbers, rounded for people (None: "?")."""
    if isinstance(value, list):
        return " ".join(_numbers(v, fmt) for v in value)
    if isinstance(value, int | float) and not isinstance(value, bool):
        return format(value, fmt)
    return "?"


def _model_lines(quality: dict) -> list[str]:
    """What the model in use learnt from production and the delays its training measured."""
    lines = []
    learned = quality.get("learned")
    if isinstance(learned, dict):
        relearnt = ", ".join(learned.get("relearnt", [])) or "none"
        lines.append(
            f"learnt from {learned.get('jobs')} production jobs (from version "
            f"{learned.get('from_version')}; signals relearnt: {relearnt})"
        )
    applied = quality.get("aligned_delay") or {}
    for name, d in (quality.get("measured_delay") or {}).items():
        if isinstance(d, dict) and d.get("offered") is not None:
            used = " — this version pairs with it" if name in applied else ""
            lines.append(
                f"signal {name}: measured delay {d['offered']:g} s (configured "
                f"{d.get('configured', 0):g} s){used}"
            )
    return lines


def _show(command: str, answer: dict) -> None:
    if not answer.get("ok") and "error" in answer:
        print(f"vsd ctl {command}: refused: {answer['error']}", file=sys.stderr)
    elif "progress" in answer:
        progress = answer["progress"]
        fraction = progress.get("fraction")
        bar = ""
        if fraction is not None:
            filled = round(20 * min(max(fraction, 0.0), 1.0))
            bar = f"[{'#' * filled}{'.' * (20 - filled)}] {fraction:4.0%} "
        print(f"  {bar}{progress['text']}", flush=True)
    elif answer.get("started"):
        print(f"{answer['job']} started", flush=True)
    elif answer.get("done"):
        result = answer["result"]
        print(
            f"{result.get('job')}: {'ok' if result.get('ok') else 'failed'} — "
            f"{result.get('reason', '')}".rstrip(" —")
        )
        if result.get("retrain"):
            print(f"  needs a new training: {', '.join(result['retrain'])} (vsd ctl train)")
    elif command == "status":
        model = answer["model"]
        print(
            f"cell {answer['cell']}: {answer['state']}, link {answer['link']} {_link_word(answer)}"
        )
        if answer.get("link_down_reason"):
            print(f"  link down: {answer['link_down_reason']}")
        if answer.get("link_restarts") or answer.get("link_foreign"):
            print(
                f"  link restarts {answer.get('link_restarts', 0)}, "
                f"foreign senders {answer.get('link_foreign', 0)}"
            )
        print(f"model: {'version ' + str(model['version']) if model else 'none'}")
        for line in _model_lines((model or {}).get("quality", {})):
            print(f"  {line}")
        if answer.get("model_problem"):
            print(f"  {answer['model_problem']}: train the cell (vsd ctl train)")
        if answer.get("needs_training"):
            changed = ", ".join(answer["needs_training"])
            print(f"  {changed} changed sensitivity (nominal re-teach): train the cell")
        _print_positions(answer)
        for name, health in answer["sensors"].items():
            print(f"  sensor {name}: {health}")
    elif command == "models":
        if not answer["models"]:
            print("no models yet: train the cell (vsd ctl train)")
        for m in answer["models"]:
            mark = "*" if m["version"] == answer["current"] else " "
            if "quality" not in m:
                print(f"{mark} {m['version']:>4}  damaged: {m['damaged']}")
                continue
            quality = m["quality"]
            print(
                f"{mark} {m['version']:>4}  {quality.get('method', '?'):<9} "
                f"COD {_numbers(quality.get('cod'), '.4f')}  "
                f"κ {_numbers(quality.get('condition'), '.3g')}"
                + (f"  {m['provenance'].get('reason', '')}" if m.get("provenance") else "")
            )
    elif command == "reload":
        outcome = answer.get("reload", "")
        print("configuration reloaded" if outcome == "applied" else f"reload {outcome}")
    elif command in ("accept", "rollback"):
        print(f"model version {answer['current']} is used from the next job on")
    elif command == "trace":
        steps = ", ".join(f"{s['name']} {s['rows']}" for s in answer["steps"])
        print(f"{answer['rows']} rows ({steps}); signals {', '.join(answer['signals'])}")
    else:
        print(json.dumps({k: v for k, v in answer.items() if k not in ("v", "ok")}))


def _print_positions(answer: dict) -> None:
    """Each position's model and jobs, for a cell with more than its one implicit position."""
    positions = answer.get("positions") or {}
    if list(positions) in ([], ["default"]):
        return
    for name, p in positions.items():
        model = p.get("model")
        jobs = ", ".join(f"{k} {n}" for k, n in p.get("jobs", {}).items()) or "no jobs"
        mark = " (selected)" if name == answer.get("position") else ""
        version = f"model version {model['version']}" if model else "no model"
        print(f"  position {name} ({p['number']}){mark}: {version}; {jobs}")
    if answer.get("unknown_positions"):
        print(f"  jobs refused for unknown positions: {answer['unknown_positions']}")


def _link_word(answer: dict) -> str:
    """up, down, or RSI off between jobs (the robot program's RSI_OFF after a job: expected)."""
    if answer["link_up"]:
        return "up"
    return "resting (RSI off between jobs)" if answer.get("link_resting") else "down"
