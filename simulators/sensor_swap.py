"""``vsd simulate --scenario sensor-swap``: two production cycles on the trained cell, then
a service engineer replaces one laser — the new one sits 0.3 mm further from the part on
its mount — and the robot program asks for the nominal re-teach with the master part at the
nominal pose (over RSI job 3, over 3964R a run that sends NOMINAL first). The following
cycles must converge to ±0.01 mm with the same J, without a new training.

The robot comes back to the nominal pose with its repeatability error (the simulator draws
a new one whenever a part is placed), so the re-teach has to tell the swapped sensor's new
nominal from the robot's own deviation (``vsd.control.nominal``)."""

from __future__ import annotations

SWAPPED = "dz1"
MOUNT_OFFSET = (0.0, 0.0, -0.3, 0.0, 0.0, 0.0)  # mm along its beam: 0.3 mm further away
BEFORE = 2  # production cycles before the swap


async def swap_and_reteach(production) -> dict:
    """The scenario on a ``simulated_cell.Production``; the summary's extra keys."""
    hardware, program, say = production.hardware, production.program, production.say
    await production.cycles(BEFORE)
    await hardware.acall("swap_sensor", SWAPPED, list(MOUNT_OFFSET))
    say(f"  the simulator replaced {SWAPPED}: the new one is mounted 0.3 mm further away")
    await hardware.acall("place", [0.0] * 6, {})  # the master part at the nominal pose
    result = await program.reteach()
    if not result.get("ok"):
        from simulators.simulated_cell import SimulationError  # it imports this module

        raise SimulationError(f"the nominal re-teach failed: {result.get('reason')}")
    say(f"  nominal re-teach: {result['reason']}")
    await production.cycles(production.sim.cycles)
    shift = dict(zip(result["signals"], result["shift"], strict=True))
    return {
        "swap": {
            "sensor": SWAPPED,
            "mount_offset": list(MOUNT_OFFSET),
            "cycles_before": BEFORE,
            "retaught": result["retaught"],
            "shift": shift,
            "pose_deviation": result["pose_deviation"],
            "version": result["version"],
            "reteach_s": result.get("duration_s"),  # over RSI (3964R: the program's steps)
        }
    }
