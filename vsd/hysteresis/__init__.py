"""Hysteresis in trace data (thesis chapter 6): determination, speed model, compensation."""

from vsd.hysteresis.determination import (
    HysteresisResult,
    apply_compensation,
    compensate,
    determine,
)
from vsd.hysteresis.robust import ROBUST_METHODS, robust_fit, robust_fits

__all__ = [
    "ROBUST_METHODS",
    "HysteresisResult",
    "apply_compensation",
    "compensate",
    "determine",
    "robust_fit",
    "robust_fits",
]
