"""The model-based signal-weighting analysis of thesis chapter 5, in closed form.

One DOF, n signals. The true deviation runs equidistantly over [r_min, r_max] in k samples;
the robot reports it with gain g_r and noise σ_r, signal i sees it with gain g_i and noise
σ_i (Table 5.1). From these parameters alone we get the Jacobian each method would
identify (5.30, 5.36, 5.40), the noise of the reconstructed DOF (5.42–5.45) and the COD
(5.56–5.59).

The COD is computed from its definition 1 − (g_e² τ + σ_e²) / (g_r² τ + σ_r²) with
g_e = Σ g_i j_i − g_r and σ_e² = Σ j_i² σ_i² + σ_r². (The printed 5.55 has j²/σ², and the
last form of 5.57 has ρ where g_r/ρ belongs; both are typesetting slips — the forms used
here are the ones that the derivation and 5.58/5.59 agree with; so is g_i/w_i in
5.40, which W (F W)⁺ gives as g_i/w_i².) Like the thesis, the total
square sum is Σ r² without removing the mean: identical to the centred COD of the CLI for
an interval symmetric about the working point.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ModelParameters:
    """Table 5.1."""

    gains: np.ndarray  # g_1 … g_n
    noises: np.ndarray  # σ_1 … σ_n
    robot_gain: float = 1.0  # g_r
    robot_noise: float = 0.0  # σ_r
    r_min: float = -1.0
    r_max: float = 1.0
    k: int = 100

    def __post_init__(self):
        object.__setattr__(self, "gains", np.asarray(self.gains, float))
        object.__setattr__(self, "noises", np.asarray(self.noises, float))
        if self.gains.shape != self.noises.shape or self.gains.ndim != 1:
            raise ValueError("gains and noises must be vectors of the same length")
        if not self.r_min < self.r_max:
            raise ValueError("the trace interval needs r_min < r_max")
        if self.k < 2:
            raise ValueError("the model needs k > 1 samples")

    @property
    def tau(self) -> float:
        """τ (5.23): Σ x² / k of the equidistant true deviations."""
        a, b, k = self.r_min, self.r_max, self.k
        return a * b + (b - a) ** 2 * (2 * k - 1) / (6 * k - 6)

    @property
    def rho(self) -> float:
        """ρ (5.37): the robot gain as the Feature Jacobian's regression reconstructs it."""
        return self.robot_gain + self.robot_noise**2 / (self.robot_gain * self.tau)


@dataclass(frozen=True)
class MethodPrediction:
    jacobian: np.ndarray  # n
    noise: float  # σ of the reconstructed DOF (5.42)
    cod: float


@dataclass(frozen=True)
class ModelAnalysis:
    direct: MethodPrediction
    feature: MethodPrediction
    weighted: MethodPrediction


def model_jacobians(p: ModelParameters) -> dict[str, np.ndarray]:
    g, sigma, gr = p.gains, p.noises, p.robot_gain
    information = float(np.sum(g**2 / sigma**2))
    direct = gr / (1.0 / p.tau + information) * (g / sigma**2)  # 5.30
    feature = p.rho / float(np.sum(g**2)) * g  # 5.36
    # 5.40 with w = σ (5.41); W(FW)⁺ gives g_i/w_i² (printed g_i/w_i; 5.45 needs w_i²)
    weighted = p.rho / information * g / sigma**2
    return {"direct": direct, "feature": feature, "weighted": weighted}


def reconstruction_noise(j: np.ndarray, noises: np.ndarray) -> float:
    """σ of the reconstructed DOF: sqrt(Σ j_i² σ_i²) (5.42)."""
    return float(np.sqrt(np.sum(j**2 * noises**2)))


def model_cod(p: ModelParameters, j: np.ndarray) -> float:
    """COD of a Jacobian column on a trace of the model (5.54–5.56)."""
    g_e = float(p.gains @ j) - p.robot_gain
    var_e = float(np.sum(j**2 * p.noises**2)) + p.robot_noise**2
    total = p.robot_gain**2 * p.tau + p.robot_noise**2
    return 1.0 - (g_e**2 * p.tau + var_e) / total


def analyse(p: ModelParameters) -> ModelAnalysis:
    """Jacobians, reconstruction noises and CODs of the three methods from the model."""
    predictions = {}
    for name, j in model_jacobians(p).items():
        predictions[name] = MethodPrediction(j, reconstruction_noise(j, p.noises), model_cod(p, j))
    return ModelAnalysis(**predictions)


def closed_form_noise(p: ModelParameters) -> dict[str, float]:
    """σ² of the reconstruction per method as printed in 5.43–5.45."""
    g, s2 = p.gains, p.noises**2
    info = float(np.sum(g**2 / s2))
    return {
        "direct": p.robot_gain**2 * info / (1.0 / p.tau + info) ** 2,
        "feature": p.rho**2 * float(np.sum(g**2 * s2)) / float(np.sum(g**2)) ** 2,
        "weighted": p.rho**2 / info,
    }


def closed_form_cod(p: ModelParameters) -> dict[str, float]:
    """The CODs as printed in 5.57 (first form), 5.58 and 5.59."""
    g, s2 = p.gains, p.noises**2
    gr, sr2, tau = p.robot_gain, p.robot_noise**2, p.tau
    info = float(np.sum(g**2 / s2))
    head = (gr**2 * tau - sr2) / (gr**2 * tau)
    tail = (gr**2 * tau + sr2) / (gr**2 * tau**2)
    return {
        "direct": gr / (gr + sr2 / (gr * tau)) * info / (1.0 / tau + info),
        "feature": head - tail * float(np.sum(g**2 * s2)) / float(np.sum(g**2)) ** 2,
        "weighted": head - tail / info,
    }


def model_trace(p: ModelParameters, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """R (k) and S (k×n) of one trace of the model (the Matlab snippet of 5.2.1)."""
    true_dev = np.linspace(p.r_min, p.r_max, p.k)
    R = p.robot_gain * true_dev + p.robot_noise * rng.standard_normal(p.k)
    S = true_dev[:, None] * p.gains + rng.standard_normal((p.k, len(p.gains))) * p.noises
    return R, S
