"""A reload between jobs is a new CellConfig: the sensors can change in place (their drivers
are replaced), the signals and the robot link still need a restart."""

from __future__ import annotations

import asyncio

from tests.cell_files import cell_text
from vsd.config import load_config
from vsd.daemon.cell import CellDaemon


def test_a_sensor_change_replaces_its_driver_and_a_signal_change_is_refused(tmp_path):
    text = cell_text(tmp_path)
    first, second, third, bad = (tmp_path / f"{n}.yaml" for n in ("a", "b", "c", "d"))
    first.write_text(text)
    old = "dz1: {kind: optoncdt, url: " + f"{tmp_path}/no-such-tty, start_of_range: 40, rate: 750}}"
    assert old in text
    second.write_text(text.replace(old, old.replace("rate: 750", "rate: 375")))
    bad.write_text(text.replace(old, old.replace("rate: 750", "rate: 500")))  # not an ILD1402's
    third.write_text(
        text.replace(
            "dz1: {sensor: dz1, evaluation: distance}", "dz1: {sensor: dz2, evaluation: distance}"
        )
    )

    async def go():
        async with CellDaemon(load_config(first), say=lambda _t: None, rsi_port=0) as daemon:
            before = {d.name: d for d in daemon.drivers}
            failed = daemon.reload(load_config(bad))  # the driver refuses: the old ones stay
            assert failed.startswith("refused: the new sensors cannot be set up"), failed
            assert daemon.drivers == list(before.values())
            tasks = [t for t in daemon._tasks if t.get_name() == "sensor dz1"]
            assert len(tasks) == 1 and not tasks[0].done()
            applied = daemon.reload(load_config(second))
            await asyncio.sleep(0.05)
            after = {d.name: d for d in daemon.drivers}
            running = [t for t in daemon._tasks if t.get_name() == "sensor dz1"]
            assert all(t.done() for t in tasks) and len(running) == 1 and not running[0].done()
            refused = daemon.reload(load_config(third))
            return before, after, applied, refused, daemon.config

    before, after, applied, refused, config = asyncio.run(go())
    assert applied == "applied" and config.sensors["dz1"].rate == 375
    assert after["dz1"] is not before["dz1"] and after["dz1"].rate == 375
    assert set(after) == set(before)
    assert refused.startswith("refused: signals changed")


def test_a_change_of_the_sample_delays_alone_is_applied(tmp_path):
    text = cell_text(tmp_path)
    first, second = tmp_path / "a.yaml", tmp_path / "b.yaml"
    first.write_text(text)
    old = "dz2: {sensor: dz2, evaluation: distance}"
    assert old in text
    second.write_text(text.replace(old, old.replace("}", ", delay: 0.03}")))

    async def go():
        async with CellDaemon(load_config(first), say=lambda _t: None, rsi_port=0) as daemon:
            return daemon.reload(load_config(second)), dict(daemon.hub.delays), daemon.config

    outcome, delays, config = asyncio.run(go())
    assert outcome.startswith("applied") and delays["dz2"] == 0.03 and delays["dz1"] == 0.0
    assert config.signals["dz2"].delay == 0.03


def test_the_drivers_are_paced_idle_while_no_job_runs_and_new_drivers_too(tmp_path):
    """The daemon's loop tells the drivers whether a job runs (they read less often while
    the cell waits); drivers a reload put in are told at the next look."""
    first = tmp_path / "a.yaml"
    first.write_text(cell_text(tmp_path))
    daemon = CellDaemon(load_config(first), say=lambda _t: None, rsi_port=0)
    told: list = []
    for driver in daemon.drivers:
        driver.pace = told.append  # what each driver is told
    paced = daemon._pace(None)
    assert told == [False] * len(daemon.drivers)
    assert daemon._pace(paced) == paced and len(told) == len(daemon.drivers)  # no change
    daemon.runner.states.state = "training"  # a job runs
    paced = daemon._pace(paced)
    assert told[len(daemon.drivers) :] == [True] * len(daemon.drivers)
    daemon.drivers = list(daemon.drivers)  # a reload's new list
    told.clear()
    daemon._pace(paced)
    assert told == [True] * len(daemon.drivers)
