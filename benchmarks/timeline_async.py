"""Where an async cycle's time goes: ``python -m benchmarks.timeline_async [--cycles N]``.

Runs N cycles of the simulated cell in async mode with the thesis' stop criterion (0.01 mm
held 0.12 s) and reads each job's timeline from its stored run record (``timeline``: receive
times and data times, s since the job began). Printed per cycle and as medians: when the
robot last moved (the travel's end, from the RSI pose stream), when the first sample of the
standing robot arrived, when the hold was met, when the confirming measurement ended, and
the job's control time.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import shutil
import tempfile
from pathlib import Path

import numpy as np

from benchmarks.bench_cell import STOP, _quiet, train


def phases(timeline: list[dict]) -> dict[str, float] | None:
    """The phases of one converged job's timeline (s since the job began)."""
    met = [e for e in timeline if e["event"] == "hold met"]
    done = [e for e in timeline if e["event"] == "confirmed"]
    if not met or not done:
        return None
    last_met = met[-1]
    stood = last_met["stood"]
    standing = [
        e for e in timeline if e["event"] == "sample" and e["still"] and e["begin"] >= stood - 1e-3
    ]
    first = standing[0] if standing else last_met
    return {
        "stood": stood,
        "first standing sample (data)": first.get("data", np.nan),
        "first standing sample (received)": first["at"],
        "hold met": last_met["at"],
        "confirmed": done[-1]["at"],
    }


def print_events(cycle: dict, record: dict) -> None:
    """One job's timeline, an event a line, and its offset and steps' totals."""
    run = record.get("run", record)
    print(f"\noffset {np.round(cycle['offset'], 3).tolist()}  {cycle['reason']}")
    for event in run.get("timeline", []):
        figures = " ".join(f"{k}={v}" for k, v in event.items() if k not in ("at", "event"))
        print(f"  {event['at']:.3f} {event['event']} {figures}")
    for step in run.get("steps", []):
        executed = np.round(step.get("executed", []), 4).tolist()
        print(
            f"  step t={step['t']:.3f} total {np.round(step['total'], 4).tolist()} "
            f"executed {executed} error {np.round(step['error'], 4).tolist()}"
        )


def main() -> None:
    from simulators.simulated_cell import Simulation, run
    from vsd.logs import configure as configure_logs

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=10)
    parser.add_argument("--seed", type=int, default=11)
    parser.add_argument("--trained", type=Path)
    parser.add_argument(
        "--control", type=json.loads, default={}, metavar="JSON", help="control settings over STOP"
    )
    parser.add_argument("--events", action="store_true", help="print every job's timeline")
    args = parser.parse_args()
    configure_logs("warning")
    storage = Path(tempfile.mkdtemp(prefix="vsd-timeline-"))
    try:
        train(storage, args.trained, args.seed)
        shutil.rmtree(storage / "controls", ignore_errors=True)
        sim = Simulation(
            cycles=args.cycles,
            seed=args.seed,
            storage=storage,
            retrain=False,
            overrides={"control": {**STOP, **args.control}},
            control_mode="async",
        )
        result = asyncio.run(run(sim, _quiet))
        runs = [json.loads(p.read_text()) for p in sorted((storage / "controls").glob("*.json"))]
        rows = []
        for cycle, record in zip(result["cycles"], runs, strict=False):
            if args.events:
                print_events(cycle, record)
            got = phases(record.get("timeline", []))
            if got is None:
                print(f"cycle: {cycle['reason']} (no converged timeline)")
                continue
            got["done"] = cycle["control_time_s"]
            rows.append(got)
            print("  ".join(f"{k} {v:.3f}" for k, v in got.items()))
        if rows:
            print("\nmedian s after the robot last moved:")
            for key in rows[0]:
                if key != "stood":
                    after = [r[key] - r["stood"] for r in rows]
                    print(
                        f"  {key:<34} {np.median(after):.3f}  (p90 {np.percentile(after, 90):.3f})"
                    )
            print(
                f"  travel (stood since job start)     {np.median([r['stood'] for r in rows]):.3f}"
            )
    finally:
        shutil.rmtree(storage, ignore_errors=True)


if __name__ == "__main__":
    main()
