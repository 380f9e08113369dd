"""A GVCP request ends on cancel even when its answer came at the same moment. Python
3.11's ``asyncio.wait_for`` then returns the answer and drops the cancellation; the camera's
heartbeat and latch loops went on asking every period, so the driver never ended and the
daemon's stop waited for it (seen: "a task did not end when cancelled task='sensor camera'"
in a benchmark run)."""

from __future__ import annotations

import asyncio

import pytest

from drivers.gige import gvcp
from drivers.gige.camera import _Control


class _AnsweringTransport:
    """Answers every command at once and, in the same callback, cancels ``victim``: the
    answer and the cancellation reach the request together."""

    def __init__(self, control: _Control) -> None:
        self.control = control
        self.victim: asyncio.Task[object] | None = None

    def sendto(self, packet: bytes, _addr: object = None) -> None:
        command = gvcp.decode_command(packet)
        ack = gvcp.encode_ack(0, gvcp.READREG + 1, command.req_id, b"\0\0\0\0")

        def answer_and_cancel() -> None:
            self.control.datagram_received(ack, ("127.0.0.1", 3956))
            if self.victim is not None:
                self.victim.cancel()

        asyncio.get_running_loop().call_soon(answer_and_cancel)


def test_a_request_answered_as_it_is_cancelled_ends_cancelled():
    async def go() -> bool:
        control = _Control()
        transport = _AnsweringTransport(control)
        control.transport = transport  # type: ignore[assignment]

        async def keep_asking() -> None:  # as the heartbeat does
            while True:
                await control.request(gvcp.READREG, gvcp.readreg([0xA00]))

        task = asyncio.create_task(keep_asking())
        transport.victim = task
        done, _ = await asyncio.wait({task}, timeout=2.0)
        if not done:  # the test's own clean-up: stop answering, then cancel
            transport.victim = None
            control.transport = None
            task.cancel()
            with pytest.raises((asyncio.CancelledError, Exception)):
                await task
            return False
        return task.cancelled()

    assert asyncio.run(go())
