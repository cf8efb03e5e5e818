"""Acquisition functions (paper §4.2.1), each returned as a value to *maximise*.

- EI(x) = (y+ - mu) Phi(Z) + sigma phi(Z), Z = (y+ - mu) / sigma; 0 where sigma is
  (numerically) 0 -- mlrMBO's cut-off sigma < 1e-6.
- AEI(x) = (y+ - mu) Phi(Z) + sigma phi(Z) (1 - s_e / sqrt(s_e^2 + sigma^2)), the paper's
  formula, with ``y+`` the "effective best" min over the design of mu + sigma (mlrMBO's
  choice for AEI) and ``s_e`` the noise level (a small nugget when noiseless).
- LCB(x) = mu - beta sigma, minimised; returned negated.
"""

from __future__ import annotations

import numpy as np
from scipy.stats import norm

SIGMA_MIN = 1e-6


def expected_improvement(mu: np.ndarray, sigma: np.ndarray, y_best: float) -> np.ndarray:
    mu, sigma = np.asarray(mu, dtype=float), np.asarray(sigma, dtype=float)
    out = np.zeros_like(mu)
    ok = sigma >= SIGMA_MIN
    d = y_best - mu[ok]
    z = d / sigma[ok]
    out[ok] = d * norm.cdf(z) + sigma[ok] * norm.pdf(z)
    return out


def augmented_expected_improvement(mu: np.ndarray, sigma: np.ndarray, y_eff: float,
                                   noise: float) -> np.ndarray:
    mu, sigma = np.asarray(mu, dtype=float), np.asarray(sigma, dtype=float)
    out = np.zeros_like(mu)
    ok = sigma >= SIGMA_MIN
    d = y_eff - mu[ok]
    s = sigma[ok]
    z = d / s
    out[ok] = d * norm.cdf(z) + s * norm.pdf(z) * (1.0 - noise / np.sqrt(noise**2 + s**2))
    return out


def lower_confidence_bound(mu: np.ndarray, sigma: np.ndarray, beta: float) -> np.ndarray:
    """``-(mu - beta sigma)``: larger is better."""
    return -(np.asarray(mu, dtype=float) - beta * np.asarray(sigma, dtype=float))


def effective_best(mu_design: np.ndarray, sigma_design: np.ndarray) -> float:
    """AEI's reference: the lowest ``mu + sigma`` over the evaluated (feasible) points."""
    return float(np.min(np.asarray(mu_design) + np.asarray(sigma_design)))
