"""Positions (correction points, part variants): the cell YAML's ``positions:``, checked
per position; the position a job is for in the 3964R telegrams; each position's own
storage; and end to end over RSI and 3964R on the simulated part with two correction
points, both trained and corrected, a position the cell does not have refused without
motion."""

from __future__ import annotations

import asyncio
import json
import re

import numpy as np
import pytest

from drivers.serial3964 import telegrams as tg
from simulators.simulated_cell import SCENARIOS, Simulation, _go_to, run
from tests.krl_check import krl_problems
from tests.test_config import GOOD
from vsd.commissioning.export import export
from vsd.config import ConfigError, load_config
from vsd.model_store import ModelStore
from vsd.ops.metrics import DaemonCollector

POSITIONS = SCENARIOS["positions"]


def _quiet(_text: str) -> None:
    pass


def _load(tmp_path, text: str):
    path = tmp_path / "cell.yaml"
    path.write_text(text)
    return load_config(path)


def _problems(tmp_path, text: str) -> list[str]:
    with pytest.raises(ConfigError) as caught:
        _load(tmp_path, text)
    return caught.value.problems


def test_a_cell_without_positions_is_one_implicit_position(tmp_path):
    config = _load(tmp_path, GOOD)
    assert config.position_names == ("default",)
    assert config.for_position("default") is config
    assert config.position_of(None) == config.position_of(0) == config.position_of(1)
    assert config.position_of(2) is None


def test_each_position_has_its_own_settings_over_the_cells(tmp_path):
    config = _load(
        tmp_path,
        GOOD
        + "control: {gain: 0.5, timeout: 4}\n"
        + "positions:\n"
        + "  left: {number: 3}\n"
        + "  right: {number: 7, signals: [diff], control: {gain: 0.2}, dofs: {train: [X]}}\n",
    )
    assert config.position_names == ("left", "right")
    assert config.position_of(7) == "right" and config.position_of(0) == "left"
    assert config.position_of(5) is None
    left, right = config.for_position("left"), config.for_position("right")
    assert left.control == config.control and left.control_signal_names == ("sum", "diff")
    # the keys the position gives replace the cell's, the others are the cell's
    assert right.control.gain == 0.2 and right.control.timeout == 4
    assert right.control_signal_names == ("diff",) and right.dofs.train == ("X",)
    np.testing.assert_allclose(right.C, [[0.5], [-0.5]])


def test_position_mistakes_name_file_line_and_key(tmp_path):
    text = (
        GOOD
        + "positions:\n"
        + "  left: {number: 3}\n"
        + "  right: {number: 3, signals: [sum, nope]}\n"
        + "  back: {number: 4, identification: {disable_signals: [diff, sum]}}\n"
        + "  '9x': {number: 5}\n"
    )
    problems = "\n".join(_problems(tmp_path, text))
    assert "positions: '9x' is not a position name" in problems
    text = text.replace("  '9x': {number: 5}\n", "")
    problems = _problems(tmp_path, text)
    path = str(tmp_path / "cell.yaml")
    assert f"{path}:17: positions.right.number: 3 is left's too" in problems
    assert any(
        p.startswith(f"{path}:17: positions.right.signals.1: 'nope' is not") for p in problems
    )
    assert any(
        "positions.back.identification.disable_signals: every control signal is disabled" in p
        for p in problems
    )
    assert _problems(tmp_path, GOOD + "positions: {left: {number: 0}}\n")


def test_the_3964r_requests_carry_the_position_and_older_ones_still_read():
    pose = (1, 2, 3, 0, 0, 0)
    assert tg.decode_request(tg.train(pose)).position is None  # protocol 1 as before
    assert tg.decode_request(tg.corr(pose, 12)).position == 12
    assert tg.corr(pose, 12).endswith(b" 12")
    for bad in (b"CORR 1 2 3 0 0 0 0", b"CORR 1 2 3 0 0 0 x", b"TRAIN 1 2 3 0 0 0 1000"):
        with pytest.raises(tg.TelegramFormatError):
            tg.decode_request(bad)
    with pytest.raises(ValueError):
        tg.train(pose, 0)
    assert tg.decode_request(tg.hello()).word == "1"  # HELLO and READY unchanged


@pytest.mark.parametrize("link", ["udp", "tcp", "3964r"])
def test_the_exported_robot_program_takes_the_positions_number(tmp_path, link):
    text = POSITIONS.read_text().replace("transport: udp", f"transport: {link}")
    if link == "tcp":
        text = text.replace("cycle: 0.004", "cycle: 0.012")
    if link == "3964r":
        text = re.sub(
            r"robot:\n(  .*\n|    .*\n)+",
            "robot: {link: 3964r, serial: {port: /dev/ttyS0}}\n",
            text,
        )
    config = _load(tmp_path, text)
    written = {p.name: p.read_text() for p in export(config, "cell.yaml", tmp_path / "out")}
    sources = {n: t for n, t in written.items() if n.endswith((".src", ".dat"))}
    for name, source in sources.items():
        assert krl_problems(source) == [], name
    if link == "3964r":
        source = sources["vsd_3964r.src"]
        assert "DEF vsd_3964r(POSITION:IN)" in source
        formats = re.findall(r'CWRITE\([^,]+,[^,]+,[^,]+,\s*"([^"]+)"', source)
        samples = {"%d": "2", "%f": "-1.5", "%s": "TIMEOUT"}
        for fmt in formats:  # what it sends is understood, each job with the position
            sent = tg.decode_request(re.sub(r"%[dfs]", lambda m: samples[m[0]], fmt).encode())
            assert sent.position == (2 if sent.verb in ("TRAIN", "CORR", "NOMINAL") else None)
        return
    src = sources["vsd_simulated_positions.src"]
    dat = sources["vsd_simulated_positions.dat"]
    assert "DEF vsd_simulated_positions(JOB:IN, POSITION:IN)" in src
    assert "$TECHPAR_C[1,2] = POSITION" in src  # Tech.C12, before the job itself
    assert src.index("= POSITION") < src.index("$TECHPAR_C[1,1] = JOB")
    assert "CASE 1\n  PTP VSD_P1" in src and "CASE 2\n  PTP VSD_P2" in src
    assert "VSD_NOMINAL" not in dat and "DECL E6POS VSD_P2=" in dat


# -- end to end on the simulated part with two correction points --------------------------


async def _refused_elsewhere(hardware, daemon, program):
    """Both positions corrected once more, then a job for position 9: refused."""
    results = []
    for name, number in (("hole", 1), ("side", 2)):
        await _go_to(hardware, daemon.config, number)
        await hardware.acall("place", [0.4, -0.3, 0.2, 0, 0, 0], {})
        results.append((name, await program.correct(number)))
        results[-1] += (np.array(await hardware.acall("truth"))[:3],)
    refused = await program.correct(9)
    # RSI: the job's RSI session (the program went back to its working point, PTP
    # VSD_NOMINAL, and started RSI) got no correction; 3964R: the program (which goes back to
    # its working point when it starts, as a KRL program does) got no MOVE
    moved = np.array((await hardware.acall("robot_status"))["offset"])
    if daemon.link_kind == "3964r":
        moved = np.full(6, float((await hardware.acall("program"))["moves"]))
    return results, refused, moved, daemon.publish()


@pytest.mark.parametrize("link", ["rsi-udp", "3964r"])
def test_both_correction_points_are_trained_and_corrected_and_an_unknown_one_refused(
    tmp_path, link
):
    sim = Simulation(cycles=0, seed=2, link=link, storage=tmp_path, config=POSITIONS)
    results, refused, moved, status = asyncio.run(run(sim, _quiet, _refused_elsewhere))
    for name, result, truth in results:
        assert result["position"] == name and result["converged"], result
        assert np.abs(truth).max() < 0.01
    assert not refused["ok"]  # RSI: FAILED; 3964R: FAIL STATE no position 9 …
    np.testing.assert_allclose(moved, 0, atol=2e-3)  # nothing moved
    assert status.unknown_positions == 1
    answer = status.as_json()
    assert list(answer["positions"]) == ["hole", "side"]
    assert answer["positions"]["side"]["number"] == 2
    # (the 3964R program corrects once right after its training, too)
    side = answer["positions"]["side"]["jobs"]
    assert side["train ok"] == 1 and side["correct ok"] >= 1 and "correct failed" not in side
    families = {f.name: f for f in DaemonCollector(lambda: status).collect()}
    jobs = {tuple(s.labels.values()): s.value for s in families["vsd_position_jobs"].samples}
    assert jobs[("side", "correct", "ok")] >= 1 and jobs[("hole", "train", "ok")] == 1
    assert families["vsd_unknown_positions"].samples[0].value == 1
    # each position keeps its own traces, models and control runs
    for name, signals in (("hole", 8), ("side", 6)):
        folder = tmp_path / "positions" / name
        assert len(ModelStore(folder / "models").load().signals) == signals
        assert len(list((folder / "traces").glob("training-*.csv"))) == 1
        runs = [json.loads(p.read_text()) for p in (folder / "controls").glob("control-*.json")]
        assert runs and all(r["position"] == name for r in runs)
    assert not (tmp_path / "models").exists()


def test_a_refused_training_says_what_each_sensor_sent_and_the_daemon_got():
    """The end-to-end tests' refused trainings said only the COD: not whether a laser's
    values were lost on the way (a second reader on its line) or its connection flapped."""
    from types import SimpleNamespace

    from drivers.sensor import SensorCounters
    from simulators.simulated_cell import stream_report

    lost = SensorCounters(samples=9869, framing_errors=3, failures={"DriverError": 35})
    lost.last_error = "sensor dx: no answer to b'+++'"
    drivers = [SimpleNamespace(name="dx", counters=lost)]
    drivers.append(SimpleNamespace(name="dy", counters=SensorCounters(samples=29006)))
    assert stream_report({"dx": 30092, "dy": 29124}, drivers) == (
        "sensors got/sent: dx 9869/30092 (35 DriverError, 3 framing errors, "
        "last: sensor dx: no answer to b'+++'), dy 29006/29124"
    )
