"""Cell configuration: the shipped files validate; every class of mistake is reported with
file, line, key path and problem, all at once."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from tests.cell_files import cell_text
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


def _problems(tmp_path, text: str) -> list[str]:
    path = tmp_path / "cell.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError) as raised:
        load_config(path)
    for problem in raised.value.problems:  # file:line: key.path: text, one line each
        assert problem.startswith(f"{path}:") and "\n" not in problem
        assert int(problem.split(":")[1]) >= 1
    return raised.value.problems


def _one(problems: list[str], where: str, what: str) -> str:
    found = [p for p in problems if f": {where}: " in p and what in p]
    assert found, problems
    return found[0]


@pytest.mark.parametrize(
    ("extra", "where", "what"),
    [
        ("control: {gain: .nan}", "control.gain", "finite"),
        ("control: {envelope: {X: .inf}}", "control.envelope.X", "finite"),
        ("control: {rate: {X: .nan}}", "control.rate.X", "finite"),
        ("control: {tolerance: {Z: -.inf}}", "control.tolerance.Z", "finite"),
        ("training: {speeds: [-1.0]}", "training.speeds.0", "out of range"),
        ("training: {speeds: [.nan]}", "training.speeds.0", "finite"),
        ("training: {range: {X: 0}}", "training.range.X", "out of range"),
        ("training: {range: {X: -1.5}}", "training.range.X", "out of range"),
        ("training: {range: {Q: 1}}", "training.range.Q", "not a DOF"),
        ("control: {timeout: 1:30}", "(top)", "base-60"),
        ("training: {range: {X: 8}}", "training.range.X", "outside control.envelope X = 5"),
        (
            "training: {range: {Z: 1}}\ncontrol: {envelope: {Z: 0.5}}",
            "training.range.Z",
            "outside control.envelope Z = 0.5",
        ),
    ],
)
def test_settings_accepted_before_are_refused(tmp_path, extra, where, what):
    problems = _problems(tmp_path, GOOD + extra + "\n")
    if where == "(top)":  # a YAML-level refusal names the line
        assert any(what in p and p.split(":")[1] == str(GOOD.count("\n") + 1) for p in problems)
    else:
        _one(problems, where, what)


def test_over_3964r_the_approach_point_must_be_inside_the_envelope_too(tmp_path):
    # stop and go starts each DOF 1.25 half ranges out: 4.5 mm passes RSI, not 3964R
    text = GOOD + "training: {range: {X: 4.5}}\n"
    _one(_problems(tmp_path, text), "training.range.X", "1.25")


def test_a_key_given_twice_is_refused_with_both_lines(tmp_path):
    text = GOOD.replace("dofs: {train: [X, Z]}", "dofs: {train: [X, Z]}\ndofs: {train: [X]}")
    (problem,) = _problems(tmp_path, text)
    line = text.splitlines().index("dofs: {train: [X]}") + 1
    assert f":{line}: " in problem and "given twice" in problem
    assert f"first on line {line - 1}" in problem
    (problem,) = _problems(tmp_path, GOOD.replace("parity: E", "parity: E, parity: O"))
    assert "'parity' is given twice" in problem


def test_yaml_1_1_base_60_numbers_are_refused(tmp_path):
    (problem,) = _problems(tmp_path, GOOD + "control: {timeout: 1:30}\n")
    assert "base-60" in problem and "1:30" in problem
    # quoted, it is text, and a number field says so
    problem = _one(
        _problems(tmp_path, GOOD + "control: {timeout: '1:30'}\n"), "control.timeout", "number"
    )
    assert "'1:30'" in problem


def test_a_sensor_no_signal_uses_is_a_warning_not_an_error(tmp_path, capsys):
    path = tmp_path / "cell.yaml"
    path.write_text(
        GOOD.replace("  l2: {kind", "  l3: {kind: gocator, host: 10.0.0.1}\n  l2: {kind")
    )
    config = load_config(path)
    (warning,) = config.warnings
    assert warning.startswith(f"{path}:7: sensors.l3: ") and "no signal uses" in warning
    assert main(["check-config", str(path)]) == 0
    assert "warning: " + warning in capsys.readouterr().out
    path.write_text(GOOD)
    assert load_config(path).warnings == ()


DISABLE = GOOD.replace("dofs: {train: [X, Z]}", "dofs: {train: [X, Z]}\nidentification:\n")


@pytest.mark.parametrize(
    ("settings", "where", "what"),
    [
        # checked against the control signals, not the sensor signals (the old bug)
        ("  disable_signals: [a]", "identification.disable_signals.0", "not a control signal"),
        ("  disable_signals: [sum, diff]", "identification.disable_signals", "every control"),
        ("  disable: [sum:Y]", "identification.disable.0", "not a trained DOF"),
        ("  disable: [a:X]", "identification.disable.0", "not a control signal"),
        ("  disable: [sum]", "identification.disable.0", "not signal:DOF"),
        ("  method: feature\n  disable: [sum:X]", "identification.disable.0", "thesis 4.5.2"),
        ("  method: weighted\n  disable: [sum:X]", "identification.disable.0", "per DOF"),
        ("  disable_dofs: [Y]", "identification.disable_dofs.0", "not a trained DOF"),
        ("  disable_dofs: [X]", "identification.disable_dofs", "disabled but controlled"),
    ],
)
def test_deactivation_is_checked_against_the_right_names(tmp_path, settings, where, what):
    _one(_problems(tmp_path, DISABLE + settings + "\n"), where, what)


def test_deactivation_offers_what_the_toolkit_offers(tmp_path):
    path = tmp_path / "cell.yaml"
    text = DISABLE.replace("dofs: {train: [X, Z]}", "dofs: {train: [X, Z], control: [X]}")
    path.write_text(text + "  disable_signals: [diff]\n  disable: ['sum:X']\n  disable_dofs: [Z]\n")
    settings = load_config(path).identification
    assert settings.disable_signals == ("diff",)
    assert settings.pairs() == [("sum", "X")] and settings.disable_dofs == ("Z",)


def test_the_configuration_is_frozen_and_typed(tmp_path):
    path = tmp_path / "cell.yaml"
    path.write_text(GOOD)
    config = load_config(path)
    with pytest.raises(ValueError):
        config.control.gain = 2.0  # type: ignore[misc]
    assert config.robot.settings is config.robot.serial and config.robot.rsi is None
    assert config.control.limits("envelope") == (5.0, 5.0, 5.0, 0.5, 0.5, 0.5)
    assert config.control_signal_names == ("sum", "diff")
    assert isinstance(config.training.speeds, tuple) and config.dofs.controlled == ("X", "Z")


def test_one_mistake_is_one_problem(tmp_path):
    # a NaN is named once; a broken sensor does not also make its signals "unknown sensor"
    text = GOOD.replace("url: /dev/ttyUSB0}", "url: /dev/ttyUSB0, rate: fast}")
    problems = _problems(tmp_path, text + "control: {gain: .nan}\n")
    assert len(problems) == 2, problems
    _one(problems, "sensors.l1.rate", "must be a number")
    _one(problems, "control.gain", "finite")


def test_checks_across_sections_run_beside_the_mistakes_of_other_sections(tmp_path):
    text = GOOD.replace("parity: E", "parity: off").replace(
        "train: [X, Z]", "train: [X], control: [Z]"
    )
    text = text.replace("window: 3", "window: 3, delay: 7")
    problems = _problems(tmp_path, text + "training: {range: {X: 9}}\n")
    _one(problems, "robot.serial.parity", "bare yes/no")
    _one(problems, "signals.b.delay", "out of range")
    _one(problems, "dofs.control", "Z not trained")
    # the robot section stands in as a placeholder: its checks (the envelope) wait
    assert not any("envelope" in p for p in problems) and len(problems) == 3, problems


RSI = GOOD.replace(
    "  link: 3964r\n  serial: {port: /dev/ttyS0, parity: E}\n",
    "  link: rsi\n  rsi: {robot_address: 10.0.0.2, transport: TRANSPORT, cycle: CYCLE}\n",
)


@pytest.mark.parametrize(("transport", "cycle"), [("udp", 0.004), ("udp", 0.012), ("tcp", 0.012)])
def test_the_rsi_cycles_each_controller_can_do_are_accepted(tmp_path, transport, cycle):
    path = tmp_path / "cell.yaml"
    path.write_text(RSI.replace("TRANSPORT", transport).replace("CYCLE", str(cycle)))
    assert load_config(path).robot.rsi.cycle == cycle


def test_a_kr_c2_cell_at_4_ms_is_refused(tmp_path):
    # RSI over TCP is the KR C2's Ethernet RSI XML: its cycle is IPO, 12 ms, nothing faster
    text = RSI.replace("TRANSPORT", "tcp").replace("CYCLE", "0.004")
    _one(_problems(tmp_path, text), "robot.rsi.cycle", "KR C2")


def test_a_gige_camera_takes_its_pixel_format_and_trigger(tmp_path):
    camera = "  cam: {kind: gige, host: 10.0.0.9, pixel_format: Mono12p, trigger: software}\n"
    text = GOOD.replace("sensors:\n", "sensors:\n" + camera)
    text = text.replace("\nsignals:\n", "\nsignals:\n  hole: {sensor: cam, evaluation: hole_x}\n")
    path = tmp_path / "cell.yaml"
    path.write_text(text)
    settings = load_config(path).sensors["cam"].settings()
    assert settings["pixel_format"] == "Mono12p" and settings["trigger"] == "software"
    from drivers.sensor import driver_class

    camera = driver_class("gige")("cam", **settings)  # the driver takes them as they are
    assert (camera.pixel_format, camera.trigger_mode) == ("Mono12p", "software")
    for bad, where in (("pixel_format: RGB8", "pixel_format"), ("trigger: line1", "trigger")):
        wrong = text.replace("pixel_format: Mono12p, trigger: software", bad)
        _one(_problems(tmp_path, wrong), f"sensors.cam.{where}", "")


def test_check_config_of_a_missing_file_says_so_in_one_line(tmp_path, capsys):
    missing = tmp_path / "nothing.yaml"
    assert main(["check-config", str(missing)]) == 1
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 1 and str(missing) in lines[0] and "cannot be read" in lines[0]


def test_learning_with_async_control_is_warned_of(tmp_path):
    """The learning skips async jobs: learning on over RSI without control.mode: sync learns
    nothing, which the check says at load time, naming the key."""
    path = tmp_path / "cell.yaml"
    text = cell_text(tmp_path).replace(
        "identification:\n", "identification:\n  learn: {enabled: true}\n"
    )
    path.write_text(text)
    (warning,) = [w for w in load_config(path).warnings if "learn" in w]
    assert "identification.learn.enabled" in warning and "control.mode: sync" in warning
    path.write_text(text.replace("control:\n", "control:\n  mode: sync\n"))
    assert not [w for w in load_config(path).warnings if "learn" in w]


def test_one_rule_gives_the_default_control_mode_to_the_checks_and_the_daemon(
    tmp_path, monkeypatch
):
    """The learning warning (vsd.config.checks) and the controller (vsd.daemon) both take
    the mode from ``vsd.config.control_mode``: no second copy of the default to drift. The
    config package keeps to its layer (it imports nothing of the daemon)."""
    import vsd.config.checks as checks
    import vsd.daemon.control as control
    from vsd.config import control_mode

    assert control.control_mode is control_mode
    path = tmp_path / "cell.yaml"
    path.write_text(
        cell_text(tmp_path).replace(
            "identification:\n", "identification:\n  learn: {enabled: true}\n"
        )
    )
    config = load_config(path)
    assert config.control.mode is None and control_mode(config) == "async"  # over RSI
    serial = config.robot.model_copy(update={"link": "3964r"})
    assert control_mode(config.model_copy(update={"robot": serial})) == "sync"
    # the warning asks the rule: it follows whatever the rule says
    monkeypatch.setattr(checks, "control_mode", lambda _config: "sync")
    assert not [p for p in checks.warnings(config) if "learn" in p[1]]
    monkeypatch.setattr(checks, "control_mode", lambda _config: "async")
    assert [p for p in checks.warnings(config) if "learn" in p[1]]
