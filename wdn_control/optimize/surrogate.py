"""Random-forest surrogate (paper §2.1): ``mu`` the forest mean, ``sigma`` the spread of
the trees' predictions, as SMAC does. Trained on feasible evaluations only."""

from __future__ import annotations

import numpy as np
from sklearn.ensemble import RandomForestRegressor
from sklearn.tree import DecisionTreeRegressor


class _Forest(RandomForestRegressor):
    """scikit-learn's random forest with its trees made directly, not cloned: ``clone``
    and ``set_params`` of the template tree cost a tenth of a fit of 100 trees on 210
    points. The trees are the same: the forest's parameters, and the random
    state of each drawn as scikit-learn draws it (one draw a tree, in order)."""

    def _make_estimator(self, append: bool = True, random_state=None) -> DecisionTreeRegressor:
        tree = DecisionTreeRegressor(**{p: getattr(self, p) for p in self.estimator_params})
        if random_state is not None:  # sklearn.ensemble._base._set_random_states, for a tree
            tree.random_state = random_state.randint(np.iinfo(np.int32).max)
        if append:
            self.estimators_.append(tree)
        return tree


class ForestSurrogate:
    """scikit-learn random forest with a per-point mean and standard deviation.

    Parameters
    ----------
    n_trees : number of trees.
    seed : random state of the forest (bootstrap, feature draws).
    max_features : share of features tried at each split (1/3, R randomForest's
        regression default that mlrMBO inherits).
    bootstrap : each tree on a bootstrap sample (the cost forest, as SMAC and mlrMBO);
        without, every tree holds every point, so at an evaluated point every tree
        predicts its own value (the margin forest: calibrated where it has data).
    """

    def __init__(self, n_trees: int = 100, seed: int = 0, max_features: float = 1 / 3,
                 bootstrap: bool = True) -> None:
        self.model = _Forest(n_estimators=n_trees, max_features=max_features,
                             bootstrap=bootstrap, random_state=seed, n_jobs=1)
        self.fitted = False

    def fit(self, X: np.ndarray, y: np.ndarray) -> "ForestSurrogate":
        self.model.fit(np.asarray(X, dtype=float), np.asarray(y, dtype=float))
        self.fitted = True
        return self

    def predict(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Mean and spread (population standard deviation) of the trees' predictions."""
        X = np.ascontiguousarray(X, dtype=np.float32)  # the trees' own dtype and layout
        # each tree's own predict (``tree_``), as DecisionTreeRegressor.predict returns it
        # for one output, without its per-call checks
        per_tree = np.stack([t.tree_.predict(X)[:, 0] for t in self.model.estimators_])
        return per_tree.mean(axis=0), per_tree.std(axis=0)
