"""The cell physics model shared by every simulator (robot, work object, sensors, time).

So far: rigid-transform poses in KUKA's convention and trapezoid motion profiles; the rest
of the model (joint play, work object, sensor geometry, the simulated clock) is still to
come (see the cell physics simulator issue).
"""
