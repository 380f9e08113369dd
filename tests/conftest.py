"""Shared fixtures. The leak check fails a test that leaves threads or child processes."""

from __future__ import annotations

import asyncio
import multiprocessing
import os
import threading
import time

import numpy as np
import pytest
from hypothesis import settings as hypothesis_settings

from vsd.synthetic import LinearCell

# The suite gates every commit: its property tests draw the same examples on every run, so a
# failure belongs to the change that caused it and is reproduced from the commit alone.
# `HYPOTHESIS_PROFILE=explore make test` draws new examples each run, to look for more.
hypothesis_settings.register_profile("gate", derandomize=True)
hypothesis_settings.register_profile("explore", derandomize=False)
hypothesis_settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "gate"))


@pytest.fixture(autouse=True)
def no_leaks():
    threads_before = set(threading.enumerate())
    children_before = set(multiprocessing.active_children())  # a module fixture's own
    yield
    new_threads = [t for t in threading.enumerate() if t not in threads_before]
    # A thread that is already finishing (asyncio's waitpid watcher ends just after the
    # child's exit was reported) gets a moment; one that is still running after it leaked.
    deadline = time.monotonic() + 2.0
    for thread in new_threads:
        thread.join(max(0.0, deadline - time.monotonic()))
    leaked_threads = [t for t in new_threads if t.is_alive()]
    children = [c for c in multiprocessing.active_children() if c not in children_before]
    assert not leaked_threads, f"test left threads running: {leaked_threads}"
    assert not children, f"test left child processes: {children}"


@pytest.fixture(scope="session")
def trained(tmp_path_factory):
    """The built-in simulated cell (RSI over UDP) trained once for the whole run: tests copy
    its storage and correct from it (a training takes half a minute)."""
    from simulators.simulated_cell import Simulation, run

    storage = tmp_path_factory.mktemp("trained-rsi")
    asyncio.run(run(Simulation(cycles=0, seed=1, storage=storage), lambda _text: None))
    return storage


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


def three_dof_cell(**overrides) -> LinearCell:
    """Four distance sensors on a tool, three translational DOFs (like thesis Fig. 4.5)."""
    params = dict(
        F=np.array([[1.0, 0.0, 0.0, 1.0], [0.0, 0.0, -1.0, 0.0], [0.0, 1.0, 0.0, 0.02]]),
        noise=np.array([0.01, 0.01, 0.02, 0.01]),
        dofs=["X", "Y", "Z"],
        signals=["d1", "d2", "d3", "d4"],
        s0=np.array([10.0, 12.0, 8.0, 10.5]),
        r0=np.array([1200.0, -350.0, 900.0]),
    )
    params.update(overrides)
    return LinearCell(**params)
