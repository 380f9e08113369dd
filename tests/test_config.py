"""Cell configuration: the shipped files validate; every class of mistake is reported with
file, line, key path and problem, all at once."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from vsd.cli.main import main
from vsd.config import ConfigError, load_config, parse_combination

ETC = Path(__file__).resolve().parents[1] / "etc"

GOOD = """\
cell: {name: test}
robot:
  link: 3964r
  serial: {port: /dev/ttyS0, parity: E}
sensors:
  l1: {kind: optoncdt, url: /dev/ttyUSB0}
  l2: {kind: optoncdt, url: /dev/ttyUSB1}
signals:
  a: {sensor: l1, evaluation: distance}
  b: {sensor: l2, evaluation: distance, window: 3}
control_signals:
  sum: a + b
  diff: 0.5*a - 0.5 b
dofs: {train: [X, Z]}
"""


@pytest.mark.parametrize("name", ["cell-example.yaml", "cell-simulated.yaml"])
def test_the_shipped_configurations_validate(name, capsys):
    assert main(["check-config", str(ETC / name)]) == 0
    assert "valid" in capsys.readouterr().out


def test_defaults_and_the_control_signal_matrix(tmp_path):
    path = tmp_path / "cell.yaml"
    path.write_text(GOOD)
    config = load_config(path)
    assert config.robot.serial.baudrate == 9600  # defaults filled in
    assert config.identification.method == "lasso"
    np.testing.assert_allclose(config.C, [[1.0, 0.5], [1.0, -0.5]])


MISTAKES = [
    ("robot:\n  link: 3964r\n", "robot.link", None),  # placeholder replaced below
]


@pytest.mark.parametrize(
    ("old", "new", "where", "what"),
    [
        ("parity: E", "parity: no", "robot.serial.parity", "bare yes/no"),
        ("parity: E", "parity: E, colour: red", "robot.serial.colour", "unknown key"),
        ("port: /dev/ttyS0, ", "", "robot.serial.port", "is required"),
        ("link: 3964r", "link: ethercat", "robot.link", "not one of"),
        ("window: 3", "window: -3", "signals.b.evaluation", "must be a number > 0"),
        ("window: 3", "size: 3", "signals.b.evaluation", "no parameter size"),
        ("sensor: l1", "sensor: l9", "signals.a.sensor", "not a configured sensor"),
        ("sum: a + b", "sum: a + c", "control_signals.sum", "'c' is not a sensor signal"),
        ("sum: a + b", "sum: a b", "control_signals.sum", "cannot read"),
        ("train: [X, Z]", "train: [X, Q]", "dofs.train", "not a DOF"),
        (
            "dofs: {train: [X, Z]}",
            "dofs: {train: [X], control: [X, Z]}",
            "dofs.control",
            "not trained",
        ),
        ("url: /dev/ttyUSB0", "url: /dev/ttyUSB0, rate: fast", "sensors.l1.rate", "a number"),
    ],
)
def test_each_mistake_names_file_line_key_and_problem(tmp_path, old, new, where, what):
    path = tmp_path / "cell.yaml"
    text = GOOD.replace(old, new)
    assert text != GOOD
    path.write_text(text)
    with pytest.raises(ConfigError) as raised:
        load_config(path)
    problem = next(p for p in raised.value.problems if where in p)
    assert problem.startswith(f"{path}:") and what in problem
    line = int(problem.split(":")[1])
    # the line of the key, or of its section when the key is missing
    assert any(key in text.splitlines()[line - 1] for key in where.split("."))


def test_several_mistakes_are_reported_together_and_yaml_errors_have_a_line(tmp_path, capsys):
    path = tmp_path / "cell.yaml"
    path.write_text(GOOD.replace("parity: E", "parity: off").replace("name: test", "nom: x"))
    assert main(["check-config", str(path), "--json"]) == 1
    out = json.loads(capsys.readouterr().out)
    assert not out["valid"] and len(out["problems"]) >= 3  # unknown nom, missing name, parity
    path.write_text("cell: {name: [unclosed\n")
    with pytest.raises(ConfigError, match=r"cell.yaml:\d+: not valid YAML"):
        load_config(path)


def test_combinations_read_like_an_engineer_writes_them():
    assert parse_combination("gap1 - gap6", ["gap1", "gap6"]) == {"gap1": 1.0, "gap6": -1.0}
    assert parse_combination("0.25*a + .75 a", ["a"]) == {"a": 1.0}
    with pytest.raises(ValueError):
        parse_combination("", ["a"])
