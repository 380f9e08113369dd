"""The built-in simulated cell: a sheet-metal part with walls, a step and a hole under a
tool carrying five laser distance sensors, a stripe sensor and a camera.

Work object frame (z up, origin 65 mm under the tool at the working point):
  sheet      z = 0, x −200…100, y −100…100, a hole of r = 8 mm at (0, 40)
  step       a plate 20 mm high for x 100…200 (its edge at x = 100 faces −x)
  end        the part's end wall at x = −200, facing +x (a part "too short" moves it)
  side       a wall at y = −120, facing +y
Sensors (tool frame; the tool's axes are the base axes at the working point):
  dz1 dz2 dz3  looking down at the sheet (Z, B, C)
  dx           looking −x at the end wall (X, and A through its 30 mm side offset)
  dy           looking −y at the side wall (Y, and A)
  stripe       looking down across the step edge (X by the edge, Z by the sheet distance)
  camera       looking down at the hole (X, Y, A)
"""

from __future__ import annotations

from simulators.physics.camera import Camera
from simulators.physics.cell import Cell
from simulators.physics.pose import Pose
from simulators.physics.robot import RobotConfig, SimulatedRobot
from simulators.physics.sensors import LaserDistanceSensor
from simulators.physics.stripe import StripeSensor
from simulators.physics.workobject import Face, Hole, WorkObject
from simulators.signals import Signal

HOME = (1200.0, -350.0, 900.0, 0.0, 0.0, 0.0)
STANDOFF = 65.0  # mm from the tool down to the sheet at the working point
DOWN = (0.0, 0.0, 0.0, 0.0, 0.0, 180.0)  # a sensor whose +Z points along the tool's −Z
CAMERA_FOCAL = 200.0  # px; a small image keeps trace generation quick
CAMERA_MM_PER_PIXEL = (STANDOFF + 50.0) / CAMERA_FOCAL  # on the sheet, 115 mm below the camera


def example_work_object() -> WorkObject:
    faces = (
        Face("sheet", (-200, -100, 0), (300, 0, 0), (0, 200, 0), holes=(Hole((200, 140), 8.0),)),
        Face("step", (100, -100, 20), (100, 0, 0), (0, 200, 0)),
        Face("step_face", (100, -100, 0), (0, 0, 20), (0, 200, 0)),
        Face("end", (-200, -100, 0), (0, 200, 0), (0, 0, 100)),
        Face("side", (-200, -120, 0), (0, 0, 100), (400, 0, 0)),
    )
    x, y, z = HOME[:3]
    return WorkObject(faces, Pose.from_xyzabc([x, y, z - STANDOFF, 0, 0, 0]))


def _at(x, y, z, a=0.0, b=0.0, c=0.0) -> Pose:
    return Pose.from_xyzabc([x, y, z, a, b, c])


def example_sensors(
    seed: int = 0, delay: float = 0.0, noise: float = 1.0, camera=True, camera_rate: float = 25.0
):
    """The sensor tree. ``noise`` scales every sensor's nominal noise (0: exact)."""
    down = dict(start_of_range=40.0, measuring_range=50.0, noise=0.002 * noise, delay=delay)
    sensors = [
        LaserDistanceSensor("dz1", _at(-100, 40, 0, *DOWN[3:]), seed=seed + 1, **down),
        LaserDistanceSensor("dz2", _at(-100, -40, 0, *DOWN[3:]), seed=seed + 2, **down),
        LaserDistanceSensor("dz3", _at(50, 0, 0, *DOWN[3:]), seed=seed + 3, **down),
        # horizontal sensors: +Z along the tool's −X / −Y
        LaserDistanceSensor("dx", _at(-130, 30, -20, 0, -90, 0), seed=seed + 4, **down),
        LaserDistanceSensor("dy", _at(-60, -50, -20, 0, 0, 90), seed=seed + 5, **down),
        StripeSensor(
            "stripe",
            _at(100, -40, 20, *DOWN[3:]),
            rate=500.0,
            points=800,
            noise=0.005 * noise,
            delay=delay,
            seed=seed + 6,
        ),
    ]
    if camera:
        sensors.append(
            Camera(
                "camera",
                _at(0, 40, 50, *DOWN[3:]),
                rate=camera_rate,
                width=160,
                height=120,
                focal=CAMERA_FOCAL,
                noise=1.5 * noise,
                delay=delay,
                seed=seed + 7,
            )
        )
    return sensors


def example_signals(camera=True) -> list[Signal]:
    signals = [Signal(name, name, "distance") for name in ("dz1", "dz2", "dz3", "dx", "dy")]
    signals += [Signal("edge_x", "stripe", "edge_x"), Signal("edge_gap", "stripe", "edge_far_z")]
    if camera:
        signals += [
            Signal("hole_x", "camera", "hole_u", CAMERA_MM_PER_PIXEL),
            Signal("hole_y", "camera", "hole_v", CAMERA_MM_PER_PIXEL),
        ]
    return signals


def example_cell(
    robot: RobotConfig | None = None,
    seed: int = 0,
    delay: float = 0.0,
    noise: float = 1.0,
    camera: bool = True,
    clock=None,
    camera_rate: float = 25.0,
) -> Cell:
    config = robot or RobotConfig(home=HOME, seed=seed)
    return Cell(
        SimulatedRobot(config),
        example_work_object(),
        example_sensors(seed, delay, noise, camera, camera_rate),
        clock,
    )
