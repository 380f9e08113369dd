"""The bundled example: a door-gap cell with four DOFs and six signals, trained over an
extended range so that the linear-range detection has something to find.

``python -m vsd.example_cell`` regenerates ``vsd/examples/example-trace.csv``.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import numpy as np

from vsd.synthetic import Irregularity, LinearCell
from vsd.trace import Trace
from vsd.trace_csv import write_trace

EXAMPLE_NAME = "example-trace.csv"

DOFS = ["X", "Y", "Z", "A"]
SIGNALS = ["gap1", "gap2", "flush1", "flush2", "edge_y", "hole_y"]

# Sensitivities ∂s/∂r (rows: DOFs; mm/mm, mm/deg): two gap sensors left and right of the
# part see X and the rotation A, two flush sensors see Z, an edge and a hole see Y.
F_TRUE = np.array(
    [
        [1.00, -1.00, 0.00, 0.00, 0.05, 0.00],  # X
        [0.00, 0.00, 0.00, 0.00, 1.00, 0.98],  # Y
        [0.02, 0.00, 1.00, 1.00, 0.00, 0.00],  # Z
        [2.10, 2.00, 0.10, -0.10, 0.00, 0.30],  # A (deg)
    ]
)
NOISE = np.array([0.004, 0.004, 0.002, 0.006, 0.010, 0.020])


def example_cell() -> LinearCell:
    return LinearCell(
        F=F_TRUE,
        noise=NOISE,
        dofs=DOFS,
        signals=SIGNALS,
        s0=np.array([1.013, 0.998, 0.120, -0.080, 12.402, -3.101]),
        r0=np.array([1200.0, -350.0, 900.0, 0.0]),
        robot_noise=0.001,
        hysteresis=0.002 * np.sign(F_TRUE),
        irregularities=[
            Irregularity("saturation", signal=0, dof=0, start=4.0),  # gap closes: collision
            Irregularity("hole", signal=5, dof=1, start=-4.2),  # hole leaves the camera view
        ],
    )


def example_trace(seed: int = 20091210) -> Trace:
    return example_cell().trace(
        ranges=[6.0, 6.0, 3.0, 1.0],
        speed=1.0,
        period=0.024,
        cycles=1,
        nominal_samples=200,
        rng=np.random.default_rng(seed),
        metadata={"cell": "example-door-gap", "robot": "simulated", "source": "vsd.synthetic"},
    )


def bundled_example_path() -> Path:
    return Path(str(resources.files("vsd") / "examples" / EXAMPLE_NAME))


if __name__ == "__main__":
    write_trace(example_trace(), bundled_example_path(), decimals=5)
    print(bundled_example_path())
