"""The nominal re-teach after a sensor swap end to end on the simulated cell (the hardware
in its own process, the daemon on the cell YAML): over RSI (job 3) and over 3964R (the
NOMINAL telegram) the swapped laser's new nominal is measured and the following cycles
converge without a new training; a sensor turned on its mount is named as needing one.

One training over RSI is shared (~15 s); every test starts from a copy of its storage.
"""

from __future__ import annotations

import asyncio
import json
import shutil

import numpy as np
import pytest

from drivers.serial3964 import telegrams as tg
from simulators.sensor_swap import SWAPPED
from simulators.simulated_cell import Simulation, run
from tests.cell_files import vsd_ctl
from vsd.daemon import rsi_jobs
from vsd.daemon.states import READY, TransitionRefusedError
from vsd.model_store import ModelStore


def _quiet(_text: str) -> None:
    pass


def _from(trained, tmp_path, **options) -> Simulation:
    storage = tmp_path / "cell"
    shutil.copytree(trained, storage)
    return Simulation(seed=2, storage=storage, retrain=False, **options)


def _check_swap(out: dict, storage) -> None:
    assert out["trainings"] == 0 and out["reteaches"] == 1
    swap = out["swap"]
    assert SWAPPED in swap["retaught"]  # (a loaded machine can make another look changed)
    assert swap["shift"][SWAPPED] == pytest.approx(0.3, abs=0.02)
    after = out["cycles"][swap["cycles_before"] :]
    assert after and all(c["converged"] for c in after)
    assert max(abs(e) for c in after for e in c["final_error"]) < 0.01
    store = ModelStore(storage / "models")
    model, trained = store.load(), store.load(1)
    assert model.version == swap["version"] > 1
    assert model.provenance["job"] == "nominal" and model.provenance["from_version"] == 1
    assert SWAPPED in model.provenance["reason"]
    np.testing.assert_array_equal(model.J, trained.J)  # J kept, only s0 new


def test_the_sensor_swap_over_rsi_is_retaught_and_converges_without_a_training(trained, tmp_path):
    sim = _from(trained, tmp_path, cycles=1, scenario="sensor-swap")
    out = asyncio.run(run(sim, _quiet))
    _check_swap(out, sim.storage)


def test_the_sensor_swap_over_3964r_is_retaught_and_converges_without_a_training(trained, tmp_path):
    sim = _from(trained, tmp_path, cycles=1, scenario="sensor-swap", link="3964r")
    out = asyncio.run(run(sim, _quiet))
    _check_swap(out, sim.storage)


def test_a_re_teach_after_a_turned_sensor_names_it_and_corrections_wait_for_a_training(
    trained, tmp_path
):
    from vsd.ops.control_socket import ControlServer

    sock = tmp_path / "vsd.sock"

    async def scenario(hardware, daemon, program):
        server = await ControlServer(daemon, sock).start()
        try:
            # dz1 replaced by another type: 1.5 times the reading per mm, 0.3 mm further away
            await hardware.acall("swap_sensor", SWAPPED, [0, 0, -0.3, 0, 0, 0], 1.5)
            await hardware.acall("place", [0.0] * 6, {})
            code, out, _ = await vsd_ctl(sock, "nominal")
            status = (await hardware.acall("robot_status"))["status"]
            with pytest.raises(TransitionRefusedError, match=SWAPPED):
                daemon.request("correct")
            _, shown, _ = await vsd_ctl(sock, "status", "--json")
            return code, out, status, json.loads(shown), len(daemon.store.versions())
        finally:
            await server.close()

    sim = _from(trained, tmp_path, cycles=0)
    code, out, status, shown, versions = asyncio.run(run(sim, _quiet, scenario))
    assert code == 1 and "nominal: failed" in out
    assert f"needs a new training: {SWAPPED}" in out and "sensitivity differs" in out
    assert status & rsi_jobs.READY and not status & rsi_jobs.BUSY
    assert shown["state"] == READY and shown["needs_training"] == [SWAPPED]
    assert shown["last_job"]["retrain"] == [SWAPPED] and versions == 1  # the model as it was


def test_the_nominal_telegram_carries_a_pose_and_maybe_a_position():
    request = tg.decode_request(tg.nominal([0.0] * 6))
    assert request.verb == "NOMINAL" and request.pose == (0.0,) * 6 and request.position is None
    assert tg.decode_request(tg.nominal([0, 1, 2, 3, 4, 5], 7)).position == 7  # as TRAIN/CORR
    for bad in (b"NOMINAL 1 2 3", b"NOMINAL 0 0 0 0 0 0 a b", b"NOMINAL 0 0 0 0 0 0 left"):
        with pytest.raises(tg.TelegramFormatError, match="NOMINAL"):
            tg.decode_request(bad)
