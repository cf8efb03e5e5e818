"""The learned feasible region (the paper's two-stage SVM-CBO): an SVM classifier of where
simulations are feasible; the acquisition is maximised only where it predicts feasible."""

from __future__ import annotations

import numpy as np
from sklearn.pipeline import make_pipeline
from sklearn.preprocessing import MinMaxScaler
from sklearn.svm import SVC


class FeasibleRegion:
    """RBF-kernel SVM on coordinates scaled to the unit box.

    Parameters
    ----------
    lower, upper : the search box (m), for the scaling.
    """

    def __init__(self, lower: np.ndarray, upper: np.ndarray) -> None:
        self.lower, self.upper = np.asarray(lower, float), np.asarray(upper, float)
        self.model = None
        self.state = "empty"  # "empty" | "all_feasible" | "none_feasible" | "learned"

    def fit(self, X: np.ndarray, feasible: np.ndarray) -> "FeasibleRegion":
        feasible = np.asarray(feasible, dtype=bool)
        if feasible.size == 0:
            self.state = "empty"
        elif feasible.all():
            self.state = "all_feasible"
        elif not feasible.any():
            self.state = "none_feasible"
        else:
            scaler = MinMaxScaler().fit(np.vstack([self.lower, self.upper]))
            self.model = make_pipeline(scaler, SVC(kernel="rbf", C=10.0, gamma="scale",
                                                   class_weight="balanced"))
            self.model.fit(np.asarray(X, float), feasible.astype(int))
            self.state = "learned"
        return self

    def score(self, X: np.ndarray) -> np.ndarray:
        """SVM decision value: > 0 predicted feasible. +1 everywhere until it can learn."""
        if self.state != "learned":
            return np.ones(len(X))
        return self.model.decision_function(np.asarray(X, float))
