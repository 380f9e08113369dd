"""``vsd ctl`` for people: against a real daemon's operator socket, its answers are short
lines with rounded numbers, a refusal is one line on stderr with exit 1, and a malformed
command line is one usage line with exit 2."""

from __future__ import annotations

import asyncio

import numpy as np

from tests.cell_files import cell_text, vsd_ctl
from vsd.config import load_config
from vsd.daemon.cell import CellDaemon
from vsd.ops.control_socket import ControlServer


def _save_model(daemon, cod: float) -> int:
    config = daemon.config
    signals = list(config.control_signals or config.signals)
    dofs = list(config.dofs.controlled)
    return daemon.store.save(
        dofs=dofs,
        signals=signals,
        J=np.full((len(signals), len(dofs)), 0.123456789),
        F=np.zeros((len(dofs), len(signals))),
        s0=np.zeros(len(signals)),
        r0=np.zeros(len(dofs)),
        noise=np.ones(len(signals)),
        quality={"method": "lasso", "cod": [cod] * len(dofs), "cod_total": cod, "condition": 2.0},
        trace="t.csv",
        config_hash="x",
    )


def test_vsd_ctl_speaks_to_people(tmp_path):
    path = tmp_path / "cell.yaml"
    path.write_text(cell_text(tmp_path))
    sock = tmp_path / "vsd.sock"
    reloads = []

    async def scenario():
        daemon = CellDaemon(load_config(path), say=lambda _t: None, rsi_port=0)
        async with daemon:

            async def reload() -> str:
                reloads.append(1)
                return "applied"

            server = await ControlServer(daemon, sock, reload=reload).start()
            try:
                results = {"none": await vsd_ctl(sock, "models")}
                _save_model(daemon, 0.987654321987)
                results["models"] = await vsd_ctl(sock, "models")
                results["accept 5"] = await vsd_ctl(sock, "accept", "5")
                results["accept"] = await vsd_ctl(sock, "accept")
                results["reload"] = await vsd_ctl(sock, "reload")
                results["status 3"] = await vsd_ctl(sock, "status", "3")
                return results
            finally:
                await server.close()

    results = asyncio.run(scenario())
    code, out, err = results["none"]
    assert code == 0 and out.strip() == "no models yet: train the cell (vsd ctl train)", err
    code, out, _ = results["models"]
    assert code == 0 and "COD 0.9877" in out and "κ 2" in out and "0.98765" not in out, out
    code, out, err = results["accept 5"]
    assert code == 1 and out == ""
    assert err.strip() == "vsd ctl accept: refused: no model version 5; versions: 1", err
    code, out, err = results["accept"]
    assert code == 2 and err.strip().splitlines() == [
        "vsd ctl: usage error: accept needs the model version: vsd ctl accept N"
    ]
    code, out, _ = results["reload"]
    assert code == 0 and out.strip() == "configuration reloaded" and reloads == [1]
    code, _, err = results["status 3"]
    assert code == 2 and len(err.strip().splitlines()) == 1, err


def test_status_says_when_the_robot_has_rsi_off_between_jobs():
    from vsd.cli.ctl import _link_word

    assert _link_word({"link_up": True, "link_resting": False}) == "up"
    assert _link_word({"link_up": False, "link_resting": True}).startswith("resting")
    assert _link_word({"link_up": False, "link_resting": False}) == "down"
    assert _link_word({"link_up": False}) == "down"  # a daemon from before the field
