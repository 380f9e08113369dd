"""One trace, one answer: the daemon, ``vsd identify --cell``, ``vsd compare --cell`` and
``vsd report`` (``--cell``, ``--model``) give the same linear range and COD for the same
trace and cell settings (issue 19).

The trace is the B step of a six-DOF training of the simulated cell (joint play 0.05 mm):
the automatic linear range takes the play's kinks for the end of the linear range and cuts
B to a few tenths of a degree (COD −0.67), so the daemon takes the whole trained range
(COD 0.98) — which ``vsd identify`` without the cell's settings never showed."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from vsd.cli.main import main
from vsd.config import load_config
from vsd.daemon.jobs import JobFailedError
from vsd.daemon.modelling import check_quality, identify_trace, store_model
from vsd.identification.configured import WHOLE
from vsd.model_store import ModelStore
from vsd.report.build import _identification
from vsd.report.inputs import read_model
from vsd.trace_csv import read_trace

DATA = Path(__file__).parent / "data"
TRACE = DATA / "six-dof-b-step.csv"
CELL = Path(__file__).parents[1] / "vsd" / "data" / "cell-simulated-six-dof.yaml"


@pytest.fixture(scope="module")
def daemon():
    config = load_config(CELL)
    result, notes = identify_trace(read_trace(TRACE), config)
    return config, result, notes


def test_the_daemon_takes_the_whole_range_and_says_why_not_the_linear_one(daemon):
    _, result, notes = daemon
    assert notes[-1] == WHOLE == result.identified
    assert any(n.startswith("as recorded, linear range: COD of B") for n in notes)
    assert result.cod[0] > 0.95


def test_vsd_identify_and_compare_with_the_cell_give_the_daemons_answer(daemon, capsys):
    config, result, _ = daemon
    assert main(["identify", "--cell", str(CELL), str(TRACE), "--json"]) == 0
    cli = json.loads(capsys.readouterr().out)
    assert cli["identified"] == WHOLE and cli["passed"] is True
    assert cli["method"] == config.identification.method
    np.testing.assert_allclose(cli["cod"], result.cod, rtol=1e-12)
    np.testing.assert_allclose(cli["jacobian"], result.J, rtol=1e-9, atol=1e-12)
    assert cli["linear_range"]["B"] == pytest.approx(list(result.linear_range["B"]))
    assert main(["compare", "--cell", str(CELL), str(TRACE), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["identified"] == WHOLE
    same = next(e for e in out["methods"] if e["method"] == config.identification.method)
    np.testing.assert_allclose(same["cod"], result.cod, rtol=1e-12)


def test_the_report_shows_the_daemons_answer_from_the_cell_and_from_the_model(daemon, tmp_path):
    config, result, _ = daemon
    trace = read_trace(TRACE)
    found, _, notes = _identification(trace, None, None, config.identification)
    np.testing.assert_allclose(found.cod, result.cod, rtol=1e-12)
    assert found.linear_range == result.linear_range and WHOLE in notes[0]
    stored = store_model(ModelStore(tmp_path), result, trace, TRACE, config)
    path = next(tmp_path.glob("model-*.json"))
    assert stored.quality["identified"] == WHOLE
    view, _, notes = _identification(trace, read_model(path), path)
    np.testing.assert_allclose(view.cod, result.cod, rtol=1e-12)
    assert view.linear_range == {"B": result.linear_range["B"]}
    assert f"identified {WHOLE}" in notes[0]


def test_cell_and_method_options_together_are_refused(capsys):
    assert main(["identify", "--cell", str(CELL), str(TRACE), "--method", "lasso"]) == 2
    assert "--cell takes the settings from the cell file: drop --method" in capsys.readouterr().err


def test_a_refused_model_names_the_best_attempt_and_why_the_others_were_not_taken():
    """A refusal said only "COD of X is 0.9699 < 0.98": not whether the hysteresis could be
    compensated, nor which attempt the figure came from."""
    config = load_config(CELL)
    strict = config.identification.model_copy(update={"min_cod": 0.999})
    config = config.model_copy(update={"identification": strict})
    result, notes = identify_trace(read_trace(TRACE), config)
    with pytest.raises(JobFailedError) as refused:
        check_quality(result, config, notes)
    reason = str(refused.value)
    assert reason.startswith("model refused: COD of ") and "previous model stays" in reason
    assert f"the best attempt: {result.identified}" in reason
    assert len(notes) > 1 and all(note in reason for note in notes[:-1])
