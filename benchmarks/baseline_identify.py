"""The strongest plain baseline for ``vsd identify --method lasso --cod-drop P --json``:
numpy reads the trace CSV (``np.loadtxt``), scikit-learn computes the exact LASSO path
(``lars_path`` on the Gram matrix, method='lasso') and the λ with COD = (1 − P)·COD(0) is
found in closed form on the path (the RSS is quadratic between knots). No linear range.

``python -m benchmarks.baseline_identify TRACE.csv P`` prints λ and COD per DOF as JSON.
"""

from __future__ import annotations

import json
import math
import sys

import numpy as np
from sklearn.linear_model import lars_path


def crossing(S, r, G, c, p: float) -> tuple[float, float]:
    """(λ, COD) where COD = (1 − p)·COD(0), on scikit-learn's exact path."""
    n = len(r)
    alphas, _, coefs = lars_path(S, r, Xy=c, Gram=G, method="lasso", return_path=True)
    rr = float(r @ r)
    rss = rr - 2.0 * c @ coefs + np.einsum("ik,ij,jk->k", coefs, G, coefs)
    tss = float(((r - r.mean()) ** 2).sum())
    cod0 = 1.0 - rss[-1] / tss
    target = tss * (1.0 - (1.0 - p) * cod0)
    k = int(np.argmax(rss <= target))  # the first knot at or below the target RSS
    k = min(max(k, 1), len(rss) - 1)
    b0, b1 = coefs[:, k - 1], coefs[:, k]
    d = b1 - b0
    qa = float(d @ G @ d)
    qb = float(2.0 * (b0 @ G @ d - c @ d))
    qc = float(rss[k - 1] - target)
    s = -qc / qb if qa == 0 else (-qb - math.sqrt(max(qb * qb - 4 * qa * qc, 0.0))) / (2 * qa)
    s = min(max(s, 0.0), 1.0)
    alpha = alphas[k - 1] + s * (alphas[k] - alphas[k - 1])
    beta = b0 + s * d
    rss_s = rr - 2.0 * c @ beta + beta @ G @ beta
    return 2.0 * n * float(alpha), 1.0 - float(rss_s) / tss


def main() -> None:
    path, p = sys.argv[1], float(sys.argv[2])
    with open(path) as handle:
        skip = 0
        for line in handle:
            skip += 1
            if not line.startswith("#"):
                header = line.strip().split(",")
                break
    dofs = [h[2:] for h in header if h.startswith("r.")]
    code = {"nominal": -1.0, **{d: float(i) for i, d in enumerate(dofs)}}
    data = np.loadtxt(path, delimiter=",", skiprows=skip, converters={0: code.__getitem__})
    steps, m = data[:, 0], len(dofs)
    R, S = data[:, 2 : 2 + m], data[:, 2 + m :]
    nominal = steps == -1
    r0, s0 = R[nominal].mean(axis=0), S[nominal].mean(axis=0)
    train = ~nominal
    dS = S[train] - s0
    dR = R[train] - r0
    G = dS.T @ dS
    out = {"lambda": [], "cod": []}
    for i in range(m):
        lam, cod = crossing(dS, dR[:, i], G, dS.T @ dR[:, i], p)
        out["lambda"].append(lam)
        out["cod"].append(cod)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
