"""The daemon's stop ends: a task that does not end when cancelled (a driver stuck in a
call that swallowed the cancellation) is named in the log and left behind after a bounded
wait, and the robot link is still closed — a stop that hangs is a service systemd has to
kill, with the link's last state unknown."""

from __future__ import annotations

import asyncio

from structlog.testing import capture_logs

import vsd.daemon.cell as cell
from tests.cell_files import cell_text
from vsd.config import load_config
from vsd.daemon.cell import CellDaemon


async def _stubborn(released: asyncio.Event) -> None:
    """Swallows every cancellation until ``released``, as a stuck call would."""
    while not released.is_set():
        try:
            await released.wait()
        except asyncio.CancelledError:
            continue


def test_a_task_that_does_not_end_on_cancel_does_not_hang_the_stop(tmp_path, monkeypatch):
    monkeypatch.setattr(cell, "STOP_WAIT", 0.3)
    path = tmp_path / "cell.yaml"
    path.write_text(cell_text(tmp_path))
    closed: list[bool] = []

    async def go():
        released = asyncio.Event()
        async with CellDaemon(load_config(path), say=lambda _t: None, rsi_port=0) as daemon:
            close = daemon.link.close

            async def recorded_close() -> None:
                await close()
                closed.append(True)

            daemon.link.close = recorded_close  # type: ignore[method-assign]
            stuck = asyncio.create_task(_stubborn(released), name="sensor stuck")
            daemon._tasks.append(stuck)
            await asyncio.sleep(0)
        left_behind = not stuck.done()  # the stop did not wait for it
        released.set()  # the test's own clean-up
        await stuck
        return left_behind

    with capture_logs() as logs:
        assert asyncio.run(go())
    assert closed == [True]
    lines = [e for e in logs if e["event"].startswith("a task did not end")]
    assert [e["task"] for e in lines] == ["sensor stuck"], logs
