"""``vsd simulate --hardware-only``: the simulated cell's hardware on its own, as a bench
for the commissioning commands. It writes the cell file (with the hardware's ports) and
the robot files, installs those on the simulated controller, and keeps the robot program
running — restarted whenever it ends, as an operator would — until stopped. Then
``vsd link-test``, ``vsd sensor-test`` and ``vsd run`` work against it as against a cell.
"""

from __future__ import annotations

import asyncio
from pathlib import Path

from simulators.cell_hardware import SimulatedHardware
from simulators.simulated_cell import (
    ROBOT_3964R,
    Simulation,
    cell_config,
    install_robot_files,
    link_hardware,
)


async def serve_hardware(sim: Simulation, stop: asyncio.Event, say=print, rsi_port=None) -> Path:
    """Run until ``stop`` is set; returns the cell file written."""
    with SimulatedHardware(link_hardware(sim)) as hardware:
        serial = None
        if sim.link == "3964r":
            serial = hardware.call("open_krl", ROBOT_3964R)
        config = cell_config(
            sim.config, hardware.ports, sim.storage, sim.link, serial, sim.overrides, rsi_port
        )
        cell = sim.storage / "cell.yaml"
        rsi_args = install_robot_files(config, sim.storage)
        await hardware.acall("keep_robot_program_running", rsi_args)
        if serial:
            robot = f"robot on {serial} (3964R)"
        else:
            rsi = config.robot.rsi
            robot = (
                f"robot sending to {rsi.host}:{rsi.port} "
                f"({rsi.transport.upper()}, restarted after a break-off)"
            )
        say(f"simulated hardware running: {robot}, {len(config.sensors)} sensors")
        say(f"cell file: {cell}")
        say(f"try:  vsd link-test {cell}   vsd sensor-test {cell}   vsd run {cell}")
        say("Ctrl-C ends it")
        await stop.wait()
    return cell
