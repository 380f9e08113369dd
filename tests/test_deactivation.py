"""The YAML's deactivation (thesis 4.5) reaches the identification: control signals for all
DOFs, one control signal for one DOF, and DOFs — named as the configuration names them."""

from __future__ import annotations

import numpy as np

from vsd.config import load_config
from vsd.daemon.modelling import identify_trace
from vsd.example_cell import example_trace

CELL = """\
cell: {name: example}
robot: {link: 3964r, serial: {port: /dev/ttyS0}}
sensors:
  l1: {kind: optoncdt, url: /dev/ttyUSB0}
  l2: {kind: optoncdt, url: /dev/ttyUSB1}
  l3: {kind: optoncdt, url: /dev/ttyUSB2}
  l4: {kind: optoncdt, url: /dev/ttyUSB3}
  stripe: {kind: gocator, host: 10.0.0.2}
  camera: {kind: gige, host: 10.0.0.3}
signals:
  gap1: {sensor: l1, evaluation: distance}
  gap2: {sensor: l2, evaluation: distance}
  flush1: {sensor: l3, evaluation: distance}
  flush2: {sensor: l4, evaluation: distance}
  edge_y: {sensor: stripe, evaluation: edge_position}
  hole_y: {sensor: camera, evaluation: hole_y}
dofs: {train: [X, Y, Z, A], control: [X, Y, Z]}
training: {range: {A: 0.4}}
identification:
  method: direct
  compensate_hysteresis: false
"""


def _identified(tmp_path, settings: str):
    path = tmp_path / "cell.yaml"
    path.write_text(CELL + settings)
    result, _ = identify_trace(example_trace(), load_config(path), stop_and_go=True)
    return result


def test_each_kind_of_deactivation_is_applied(tmp_path):
    full = _identified(tmp_path, "")
    row, column = full.signals.index("edge_y"), full.dofs.index("X")
    assert abs(full.J[row, column]) > 0
    pair = _identified(tmp_path, "  disable: [edge_y:X]\n")
    assert pair.J[row, column] == 0 and np.any(pair.J[row] != 0)  # only for X
    every = _identified(tmp_path, "  disable_signals: [hole_y]\n")
    assert np.all(every.J[full.signals.index("hole_y")] == 0)
    dof = _identified(tmp_path, "  disable_dofs: [A]\n")
    assert np.all(dof.J[:, full.dofs.index("A")] == 0)
