"""vsd — visual-servoing daemon: sensor-guided position correction for robot cells."""

__version__ = "0.1.0"
