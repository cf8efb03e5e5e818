"""The forest surrogate: the same trees as scikit-learn's own random forest, built
without cloning a template tree for each; its mean and spread those of the trees'
predictions, as scikit-learn's checked ``predict`` gives them."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.ensemble import RandomForestRegressor

from wdn_control.optimize.surrogate import ForestSurrogate


@pytest.mark.parametrize("bootstrap", [True, False], ids=["cost_forest", "margin_forest"])
def test_the_forest_is_scikit_learns_to_the_bit(bootstrap):
    rng = np.random.default_rng(4)
    X = rng.uniform(20.0, 40.0, size=(210, 48))
    y = (X ** 2).sum(axis=1) / 100 + rng.normal(size=210)
    ours = ForestSurrogate(100, seed=11, bootstrap=bootstrap).fit(X, y)
    ref = RandomForestRegressor(n_estimators=100, max_features=1 / 3, bootstrap=bootstrap,
                                random_state=11, n_jobs=1).fit(X, y)
    assert [t.random_state for t in ours.model.estimators_] == [t.random_state for t in ref.estimators_]
    Z = rng.uniform(20.0, 40.0, size=(1000, 48))
    per_tree = np.stack([t.predict(Z) for t in ref.estimators_])
    mu, sd = ours.predict(Z)
    assert np.array_equal(mu, per_tree.mean(axis=0)) and np.array_equal(sd, per_tree.std(axis=0))
    assert np.array_equal(ours.model.predict(Z), ref.predict(Z))
