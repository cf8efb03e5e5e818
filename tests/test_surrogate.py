"""The forest surrogate: the same trees as scikit-learn's own random forest, built
without cloning a template tree for each; its mean and spread those of the trees'
predictions, as scikit-learn's checked ``predict`` gives them."""

from __future__ import annotations

import os
import signal
import threading
import time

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
    ours.model.n_jobs = 1  # scikit-learn's threaded predict sums the trees in any order
    assert np.array_equal(ours.model.predict(Z), ref.predict(Z))


def test_threads_give_the_same_trees_and_predictions_to_the_bit(monkeypatch):
    """The forest is fitted and read in threads (scikit-learn's for the fit, a pool for
    the trees' walks); each tree keeps its random state, so the mean and spread are
    those of one thread, whatever the count. A process forked from one with the pool
    gets a pool of its own (the parent's threads are not in the child)."""
    from wdn_control.optimize import surrogate
    rng = np.random.default_rng(5)
    X = rng.uniform(20.0, 40.0, size=(210, 48))
    y = (X ** 2).sum(axis=1) / 100 + rng.normal(size=210)
    Z = rng.uniform(20.0, 40.0, size=(1000, 48))
    out = {}
    for n in (1, 2, 3):
        monkeypatch.setattr(surrogate, "THREADS", n)
        f = ForestSurrogate(100, seed=3).fit(X, y)
        out[n] = ([t.tree_.threshold.tobytes() for t in f.model.estimators_], *f.predict(Z))
    for n in (2, 3):
        assert out[n][0] == out[1][0]
        assert np.array_equal(out[n][1], out[1][1]) and np.array_equal(out[n][2], out[1][2])
    # every thread of the pool started (each waits for the others), as a long night leaves it
    start = threading.Barrier(4)
    jobs = [surrogate._pool(3).submit(start.wait) for _ in range(3)]
    start.wait(timeout=30)
    for job in jobs:
        job.result()
    pid = os.fork()
    if pid == 0:  # the child reads the forest through a pool of its own, or hangs
        try:
            mu, _ = f.predict(Z)
            again, _ = ForestSurrogate(100, seed=3).fit(X, y).predict(Z)
            os._exit(0 if np.array_equal(mu, out[1][1]) and np.array_equal(again, mu) else 1)
        finally:
            os._exit(2)
    for _ in range(300):
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            break
        time.sleep(0.1)
    else:
        os.kill(pid, signal.SIGKILL)
        os.waitpid(pid, 0)
        pytest.fail("the forked child hung on the parent's thread pool")
    assert os.waitstatus_to_exitcode(status) == 0
