"""The new-sensor scenario's re-adjusted laser (simulators.cell_hardware `rescale`): a
change of sensitivity only — it reports its changes about the nominal ×factor, and still
reads what it read at the nominal pose over the nominal part. Scaled about whatever it read
when re-adjusted (the robot at a production part, or off by its repeatability), it also read
an offset at nominal that production data cannot see (a cycle "converged" 0.0126 mm off)."""

from __future__ import annotations

import numpy as np

from simulators.cell_hardware import HardwareSettings, _Hardware
from simulators.physics.pose import Pose


def _at_nominal(hardware: _Hardware, name: str) -> float:
    sensor, nominal = hardware.cell.sensor(name), hardware.cell.robot.home
    poses = lambda times: Pose.from_xyzabc_rows(np.tile(nominal, (len(times), 1)))  # noqa: E731
    return float(
        np.mean(sensor.measure(poses, hardware.cell.nominal_work_object, np.arange(256)).distance)
    )


def test_a_rescaled_laser_reads_its_nominal_as_before():
    hardware = _Hardware(HardwareSettings(seed=1, robot_process=False))
    try:
        hardware.place([0.3, 0.0, 0.2, 0.0, 0.0, 0.0], {})  # the last production part
        about = hardware.rescale("dz1", 1.2)
        assert abs(about - _at_nominal(hardware, "dz1")) < 0.002
    finally:
        hardware.close()
