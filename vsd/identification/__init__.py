"""The numerical heart: from trace data to a Jacobian and how good it is (thesis ch. 4, 5).

Pure numerics: no I/O, no asyncio. Usable from a notebook with plain arrays.
"""

from vsd.identification.geometry import FormCheck, form_deviation
from vsd.identification.methods import (
    METHODS,
    DirectLeastSquares,
    FeatureInverse,
    Lasso,
    Method,
    Ridge,
    WeightedInverse,
    feature_jacobian,
    identify,
)
from vsd.identification.problem import Deactivation, IdentificationError, IdentificationProblem
from vsd.identification.result import IdentificationResult

__all__ = [
    "METHODS",
    "Deactivation",
    "DirectLeastSquares",
    "FeatureInverse",
    "FormCheck",
    "IdentificationError",
    "IdentificationProblem",
    "IdentificationResult",
    "Lasso",
    "Method",
    "Ridge",
    "WeightedInverse",
    "feature_jacobian",
    "form_deviation",
    "identify",
]
