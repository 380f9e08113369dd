"""The measured sample delay applied (vsd.daemon.delays): after a training whose trace
measured a delay, the next model version is the trace paired again with it, stored only
when it passes the training's checks and is at least as good; correction jobs pair the
signals with its delays, trainings with the configured ones."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from simulators.simulated_cell import CONFIG
from tests.test_hysteresis import _trace
from vsd.config import load_config
from vsd.daemon.delays import measured_delays, model_delays, store_aligned, use_delays
from vsd.daemon.modelling import identify_trace, store_model
from vsd.model_store import ModelStore


@pytest.fixture(scope="module")
def training():
    """A dual-speed training of the physics cell whose sensors are 78 ms late, their delay
    not configured; the COD bar at 0.95 (unaligned it reaches 0.966 … 0.971)."""
    trace, _ = _trace(dual=(0.5, 2.0), seed=5)
    config = load_config(CONFIG)
    ident = config.identification.model_copy(update={"min_cod": 0.95})
    config = config.model_copy(update={"identification": ident})
    return trace, config, measured_delays(trace, config), identify_trace(trace, config)[0]


def test_the_aligned_version_is_stored_and_better(tmp_path, training):
    trace, config, delays, first = training
    store = ModelStore(tmp_path)
    model = store_model(store, first, trace, "t.csv", config, {"measured_delay": delays})
    aligned, result, moved, lines = store_aligned(
        store, trace, "t.csv", config, delays, first, model
    )
    assert aligned is not None and aligned.version == model.version + 1
    offered = {n: d["offered"] for n, d in delays.items() if d["offered"] is not None}
    assert offered and aligned.quality["aligned_delay"] == offered
    assert aligned.quality["aligned_from"] == model.version
    assert np.all(result.cod >= first.cod)  # the delay was the pairing's error
    assert np.all(result.cod > 0.98) and not np.all(first.cod > 0.98)
    assert "realigned" in moved.metadata and aligned.trace == model.trace
    assert any(f"model version {aligned.version}" in line for line in lines)
    # correction jobs pair with the measured delays, trainings with the configured ones
    hub = SimpleNamespace(delays=dict.fromkeys(config.signals, 0.5))
    use_delays(hub, aligned, config)
    for name, spec in config.signals.items():
        assert hub.delays[name] == offered.get(name, spec.delay)
    use_delays(hub, None, config)
    assert hub.delays == {name: spec.delay for name, spec in config.signals.items()}
    assert model_delays(model, config) == hub.delays  # the unaligned version: configured


def test_nothing_is_stored_when_nothing_is_sure_or_the_aligned_model_is_worse(tmp_path, training):
    trace, config, delays, first = training
    store = ModelStore(tmp_path)
    model = store_model(store, first, trace, "t.csv", config, {"measured_delay": delays})
    unsure = {n: {**d, "offered": None} for n, d in delays.items()}
    assert store_aligned(store, trace, "t.csv", config, unsure, first, model)[0] is None
    # the wrong sign: the pairing made worse is refused, with the reason said
    wrong = {n: {**d, "measured_age": -d["measured_age"]} for n, d in delays.items()}
    found = store_aligned(store, trace, "t.csv", config, wrong, first, model)
    assert found[0] is None and "not applied" in found[3][0]
    assert store.versions() == [model.version]


def test_status_says_what_was_measured_and_whether_this_version_pairs_with_it():
    from vsd.cli.ctl import _model_lines

    measured = {"dz1": {"configured": 0.0, "offered": 0.078}, "dx": {"offered": None}}
    (line,) = _model_lines({"measured_delay": measured})
    assert "measured delay 0.078 s (configured 0 s)" in line and "pairs" not in line
    (line,) = _model_lines({"measured_delay": measured, "aligned_delay": {"dz1": 0.078}})
    assert line.endswith("this version pairs with it")


def test_an_alignment_that_fails_leaves_the_trainings_model(tmp_path, training):
    trace, config, delays, first = training
    store = ModelStore(tmp_path)
    model = store_model(store, first, trace, "t.csv", config, {"measured_delay": delays})
    broken = {"no such signal": {"offered": 0.05, "measured_age": 0.05}}
    found = store_aligned(store, trace, "t.csv", config, broken, first, model)
    assert found[0] is None and "not applied" in found[3][0]
    assert store.versions() == [model.version]
