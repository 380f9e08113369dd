"""Joint play benchmark: ``python -m benchmarks.bench_play [--seeds 1 2 3] [--camera]``.

``--seeds``: the built-in simulated cell (RSI over UDP, real time) trained once per seed;
printed per training: the play determination's half widths over the simulator's (0.05 mm
per joint in joint-like coordinates, 0.0029° of each arm axis), the phase's time and the
load average. Run it under ``flock`` on a shared machine: the phase's time is real time.

``--camera``: offline (no real time), the camera's hole centroid (the daemon's evaluation)
at known true tool positions along X and Y over the training's ±1.5 mm: its largest
departure from a straight line, and its slope over a 0.1 mm move at the working point over
that straight line's — the local gain a play determination through the camera reads. A
centroid of a thresholded 28-pixel hole locks to the pixels (0.575 mm each).

Figures are printed, not asserted.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

TRUE_HALF_WIDTH = 0.05 * 180 / (math.pi * 1000)  # ° of axis: the simulator's 0.05 mm


def trainings(seeds: list[int]) -> None:
    from simulators.simulated_cell import Simulation, run

    for seed in seeds:
        storage = Path(tempfile.mkdtemp(prefix="vsd-bench-play-"))
        said: list[str] = []
        try:
            asyncio.run(run(Simulation(cycles=0, seed=seed, storage=storage), said.append))
            model = json.loads(sorted((storage / "models").glob("model-*.json"))[-1].read_text())
            play = model["model"].get("joint_play") or {}
            ratios = [h / TRUE_HALF_WIDTH for h in play.get("half_width", [])]
            took = [s.strip() for s in map(str, said) if "joint play determined" in s]
            missing = [s.strip() for s in map(str, said) if "joint play not modelled" in s]
            figures = "  ".join(
                f"{j} {r:.3f}×" for j, r in zip(play.get("joints", []), ratios, strict=True)
            )
            print(
                f"seed {seed}: {figures or missing}  {took[0] if took else ''}  "
                f"(load {os.getloadavg()[0]:.1f})",
                flush=True,
            )
        finally:
            shutil.rmtree(storage, ignore_errors=True)


def camera_scan() -> None:
    from simulators.physics.example import CAMERA_MM_PER_PIXEL, HOME, example_cell
    from simulators.physics.pose import Pose
    from vsd.evaluation.image import hole_x, hole_y

    cell = example_cell(noise=0.5)
    camera = cell.sensor("camera")

    def reading(axis: int, offset: float) -> float:
        pose = np.asarray(HOME, float)
        pose[axis] += offset
        poses = lambda times: Pose.from_xyzabc_rows(np.tile(pose, (len(times), 1)))  # noqa: E731
        with camera.quiet():
            image = camera.measure(poses, cell.work_object, [0]).image[0]
        evaluation = hole_x if axis == 0 else hole_y
        return float(evaluation(image, CAMERA_MM_PER_PIXEL).value)

    for axis, name in ((0, "X (hole_x)"), (1, "Y (hole_y)")):
        offsets = np.linspace(-1.5, 1.5, 121)
        values = np.array([reading(axis, o) for o in offsets])
        slope, intercept = np.polyfit(offsets, values, 1)
        departure = np.abs(values - (slope * offsets + intercept)).max()
        local = (reading(axis, 0.05) - reading(axis, -0.05)) / 0.1
        print(
            f"{name}: slope {slope:.4f} over ±1.5 mm, off its line by up to {departure:.4f} mm; "
            f"over 0.1 mm at the working point {local / slope:.3f}× that slope"
        )


def main() -> None:
    from vsd.logs import configure as configure_logs

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="*", default=[])
    parser.add_argument("--camera", action="store_true")
    args = parser.parse_args()
    configure_logs("warning")
    if args.camera:
        camera_scan()
    trainings(args.seeds)


if __name__ == "__main__":
    main()
