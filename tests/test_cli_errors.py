"""Every command meets bad input with one line on standard error — never a traceback — and
exit status 1 (bad input) or 2 (a malformed command line)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
EXAMPLE = REPO / "vsd" / "examples" / "example-trace.csv"


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict:
    d = tmp_path_factory.mktemp("bad")
    (d / "garbage.csv").write_text("step,t,r.X,s.a\nnominal,0,1,x\n")
    (d / "binary.bin").write_bytes(bytes(range(256)) * 4)
    (d / "empty.json").write_text("{}")
    (d / "afile").write_text("x")
    models = d / "models"
    models.mkdir()
    (models / "model-000001.json").write_text("{}")
    return {
        "missing": str(d / "no-such-file"),
        "garbage": str(d / "garbage.csv"),
        "binary": str(d / "binary.bin"),
        "empty": str(d / "empty.json"),
        "damaged": str(models / "model-000001.json"),
        "afile": str(d / "afile"),
        "dir": str(d),
    }


# (command line with {placeholders}, expected exit status)
CASES = [
    ("identify {missing}", 1),
    ("identify {garbage}", 1),
    ("identify {binary}", 1),
    ("identify {example} --method nosuch", 2),
    ("compare {missing}", 1),
    ("compare {garbage}", 1),
    ("hysteresis {missing}", 1),
    ("hysteresis {binary}", 1),
    ("hysteresis {example} --robust nosuch", 2),
    ("simulate --cycles -1", 2),
    ("simulate --link nosuch", 2),
    ("simulate --hardware-only --rsi-port 99999", 2),
    ("simulate --rsi-port 5000", 2),
    ("run {missing}", 1),
    ("run", 2),
    ("ctl --socket {missing} status", 1),
    ("ctl --socket {missing} nosuch", 2),
    ("ctl --socket {missing} accept", 2),
    ("report {missing}", 1),
    ("report {binary}", 1),
    ("report {example} --model {example}", 1),
    ("report {example} --model {empty}", 1),
    ("report {example} --model {damaged}", 1),
    ("report {example} --control {example}", 1),
    ("report {example} --control {empty}", 1),
    ("report {example} --out {afile}", 1),
    ("report {example} --format nosuch", 2),
    ("plot {missing} nominal", 1),
    ("plot {example} nosuch", 2),
    ("plot {example} nominal --out {dir}/x.txt", 2),
    ("export-robot-config {missing} --out {dir}/robot", 1),
    ("link-test {missing}", 1),
    ("link-test {missing} --duration 0", 2),
    ("sensor-test {missing}", 1),
    ("sensor-test {missing} --duration abc", 2),
    ("nosuch", 2),
]


@pytest.mark.parametrize(("line", "expected"), CASES, ids=[c[0] for c in CASES])
def test_bad_input_is_one_line_and_an_exit_status(files, line, expected):
    args = line.format(example=EXAMPLE, **files).split()
    done = subprocess.run(
        [sys.executable, "-m", "vsd.cli.main", *args],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=files["dir"],
    )
    output = done.stdout + done.stderr
    assert "Traceback" not in output, output
    assert done.returncode == expected, output
    lines = [text for text in done.stderr.splitlines() if text.strip()]
    assert len(lines) == 1, done.stderr
    assert lines[0].startswith("vsd"), lines  # says which program speaks
    assert done.stdout.strip() == "", done.stdout


def test_save_frames_without_a_camera_says_so(tmp_path):
    from tests.cell_files import cell_file

    path = cell_file(tmp_path)  # the simulated cell: lasers and a stripe sensor, no camera
    done = subprocess.run(
        [sys.executable, "-m", "vsd.cli.main", "sensor-test", str(path), "dz1"]
        + ["--duration", "0.5", "--save-frames", str(tmp_path / "frames")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert "Traceback" not in done.stdout + done.stderr
    assert "--save-frames: no camera (kind gige) among dz1: no frames will be saved" in done.stderr


def test_a_simulated_run_that_cannot_go_on_is_one_line(monkeypatch, capsys):
    """A refused training (on a busy machine, say) ends `vsd simulate` with one line naming
    the reason, exit status 1 — never a traceback."""
    import simulators.simulated_cell as simulated_cell
    from vsd.cli.main import main

    async def refused(sim, say, *rest):
        say("training default …")
        raise simulated_cell.SimulationError(
            "training default failed: model refused: COD of X is 0.9191 < 0.98"
        )

    monkeypatch.setattr(simulated_cell, "run", refused)
    assert main(["simulate", "--cycles", "1"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("vsd simulate: failed: training default failed")
