"""A stored model fits the configuration it was trained with: after a change of what it
depends on (control signals, C, signals, DOFs, method) and a restart, it is not used; the
cell stays idle, says which part differs and asks for a training."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest
from prometheus_client import generate_latest

from tests.cell_files import cell_text
from vsd.config import load_config
from vsd.daemon.cell import CellDaemon
from vsd.daemon.modelling import config_hash, model_misfit
from vsd.daemon.states import TransitionRefusedError
from vsd.model_store import ModelStore
from vsd.ops.control_socket import status
from vsd.ops.metrics import Metrics


def _config(tmp_path, extra: str = "", replace: tuple[str, str] = ("", "")):
    path = tmp_path / "cell.yaml"
    text = cell_text(tmp_path)
    assert replace[0] in text
    path.write_text(text.replace(*replace) + extra)
    return load_config(path)


def _store_model(config) -> int:
    names, dofs = config.control_signal_names, config.dofs.train
    n, m = len(names), len(dofs)
    return ModelStore(f"{config.storage.directory}/models").save(
        dofs=dofs,
        signals=names,
        J=np.ones((n, m)),
        F=np.ones((m, n)),
        s0=np.zeros(n),
        r0=np.zeros(m),
        noise=np.ones(n),
        quality={"method": config.identification.method},
        trace="none.csv",
        config_hash=config_hash(config),
    )


async def _started(config, seen: list[str]):
    daemon = CellDaemon(config, say=seen.append, rsi_port=0, metrics=Metrics)
    async with daemon:
        return daemon.model, daemon.states.state, status(daemon.status), daemon


COMBINED = "control_signals:\n  z: 0.5*dz1 + 0.5*dz2\n  dx: dx\n  dy: dy\n  edge_x: edge_x\n"


def test_a_model_of_the_same_configuration_is_used(tmp_path):
    config = _config(tmp_path)
    version = _store_model(config)
    model, state, answer, daemon = asyncio.run(_started(config, []))
    assert model is not None and model.version == version and state == "ready"
    assert answer["model_problem"] is None and "vsd_model_unfit 0.0" in _exposition(daemon)


@pytest.mark.parametrize(
    ("extra", "replace", "part"),
    [
        (COMBINED, ("", ""), "control_signals"),
        ("", ("method: weighted", "method: lasso"), "method"),
        (
            "",
            (
                "edge_x: {sensor: stripe, evaluation: edge_position}",
                "edge_x: {sensor: stripe, evaluation: edge_position, min_step: 1.5}",
            ),
            "signals",
        ),
    ],
)
def test_after_a_change_and_a_restart_the_old_model_is_not_used(tmp_path, extra, replace, part):
    _store_model(_config(tmp_path))
    seen: list[str] = []
    changed = _config(tmp_path, extra, replace)
    model, state, answer, daemon = asyncio.run(_started(changed, seen))
    assert model is None and state != "ready"
    assert part in answer["model_problem"] and "not used" in answer["model_problem"]
    assert any("needs training" in line and part in line for line in seen)
    assert "vsd_model_unfit 1.0" in _exposition(daemon)
    with pytest.raises(TransitionRefusedError, match="does not fit"):
        daemon.use_model(1)


def test_which_part_differs_is_named(tmp_path):
    old = _config(tmp_path)
    _store_model(old)
    model = ModelStore(f"{old.storage.directory}/models").load()
    assert model_misfit(model, old) is None
    text = cell_text(tmp_path).replace("dofs:\n  train: [X, Y, Z]", "dofs:\n  train: [X, Y]")
    text = text.replace("control: [X, Y, Z]", "control: [X, Y]")
    path = tmp_path / "other.yaml"
    path.write_text(text)
    assert model_misfit(model, load_config(path)) == "dofs changed since it was trained"
    older = model.__class__(**{**model.__dict__, "config_hash": "0123456789abcdef"})
    assert "older vsd" in model_misfit(older, old)


def _exposition(daemon) -> str:
    return generate_latest(daemon.metrics.registry).decode()


def test_a_reload_that_the_model_no_longer_fits_says_train(tmp_path):
    config = _config(tmp_path)
    _store_model(config)
    path = tmp_path / "changed.yaml"  # the same file (the same RSI port), another method
    path.write_text(
        (tmp_path / "cell.yaml").read_text().replace("method: weighted", "method: lasso")
    )
    changed = load_config(path)

    async def go():
        async with CellDaemon(config, say=lambda _t: None, rsi_port=0, metrics=Metrics) as daemon:
            same = await daemon.reload(config)
            other = await daemon.reload(changed)
            return same, other, daemon.config.identification.method

    same, other, method = asyncio.run(go())
    assert same == "applied" and method == "lasso", other
    assert other.startswith("applied;") and "method changed" in other and "train" in other


def test_vsd_ctl_status_says_why_the_stored_model_is_not_used(tmp_path, capsys):
    from vsd.cli.ctl import _show

    _store_model(_config(tmp_path))
    _, _, answer, _ = asyncio.run(_started(_config(tmp_path, COMBINED), []))
    _show("status", answer)
    out = capsys.readouterr().out
    assert "model: none" in out and "control_signals, C changed" in out and "train the cell" in out
