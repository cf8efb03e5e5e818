"""Acquisition functions (paper §4.2.1), each returned as a value to *maximise*.

- EI(x) = (y+ - mu) Phi(Z) + sigma phi(Z), Z = (y+ - mu) / sigma; 0 where sigma is
  (numerically) 0 -- mlrMBO's cut-off sigma < 1e-6.
- AEI(x) = (y+ - mu) Phi(Z) + sigma phi(Z) (1 - s_e / sqrt(s_e^2 + sigma^2)), the paper's
  formula, with ``y+`` the "effective best" min over the design of mu + sigma (mlrMBO's
  choice for AEI) and ``s_e`` the noise level (a small nugget when noiseless).
- LCB(x) = mu - beta sigma, minimised; returned negated.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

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


# -- acquisitions as objects: the SMBO loop holds one and never compares names ------------
@dataclass(frozen=True)
class ExpectedImprovement:
    """EI against the best feasible cost seen."""

    name: str = "ei"

    def reference(self, mu_design: np.ndarray, sigma_design: np.ndarray, y_design: np.ndarray) -> float:
        return float(np.min(y_design))

    def __call__(self, mu: np.ndarray, sigma: np.ndarray, ref: float) -> np.ndarray:
        return expected_improvement(mu, sigma, ref)


@dataclass(frozen=True)
class AugmentedExpectedImprovement:
    """AEI against mlrMBO's effective best, with nugget noise ``noise`` (currency/day)."""

    noise: float = 1e-6
    name: str = "aei"

    def reference(self, mu_design: np.ndarray, sigma_design: np.ndarray, y_design: np.ndarray) -> float:
        return effective_best(mu_design, sigma_design)

    def __call__(self, mu: np.ndarray, sigma: np.ndarray, ref: float) -> np.ndarray:
        return augmented_expected_improvement(mu, sigma, ref, self.noise)


@dataclass(frozen=True)
class LowerConfidenceBound:
    """LCB ``mu - beta sigma`` (returned negated); no reference is needed."""

    beta: float = 2.0
    name: str = "lcb"

    def reference(self, mu_design: np.ndarray, sigma_design: np.ndarray, y_design: np.ndarray) -> float:
        return float(np.min(y_design))

    def __call__(self, mu: np.ndarray, sigma: np.ndarray, ref: float) -> np.ndarray:
        return lower_confidence_bound(mu, sigma, self.beta)


class Acquisition(Protocol):
    """An acquisition: a reference value from the design, then values to maximise."""

    name: str

    def reference(self, mu_design: np.ndarray, sigma_design: np.ndarray, y_design: np.ndarray) -> float: ...

    def __call__(self, mu: np.ndarray, sigma: np.ndarray, ref: float) -> np.ndarray: ...


def acquisition_named(name: str, discrete: bool, lcb_beta: float | None = None,
                      aei_noise: float = 1e-6) -> Acquisition:
    """``ei``, ``aei`` or ``lcb``; LCB's beta defaults to mlrMBO's rule (2 on a grid, 1 relaxed)."""
    if name == "ei":
        return ExpectedImprovement()
    if name == "aei":
        return AugmentedExpectedImprovement(aei_noise)
    if name == "lcb":
        return LowerConfidenceBound(lcb_beta if lcb_beta is not None else (2.0 if discrete else 1.0))
    raise ValueError(f"unknown acquisition {name!r}; expected ei, aei or lcb")
