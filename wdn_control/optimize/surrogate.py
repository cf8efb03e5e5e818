"""Random-forest surrogate (paper §2.1): ``mu`` the forest mean, ``sigma`` the spread of
the trees' predictions, as SMAC does. Trained on feasible evaluations only."""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from sklearn.ensemble import RandomForestRegressor
from sklearn.tree import DecisionTreeRegressor


def cores() -> int:
    """The cores this process may run on (its CPU affinity, as a container limits it)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # no affinity on this platform
        return os.cpu_count() or 1


# threads a forest is fitted and read in. The trees are built and walked outside the GIL
# (scikit-learn's builder and ``apply``), and the loop asks while the workers wait, so the
# cores are free then; each tree keeps its own random state, so the trees, and every
# prediction, are the same to the bit in any number of threads. 1: no thread at all.
THREADS = min(4, cores())
_POOL: ThreadPoolExecutor | None = None


def _pool(n: int) -> ThreadPoolExecutor:
    global _POOL
    if _POOL is None or _POOL._max_workers != n:
        _POOL = ThreadPoolExecutor(n, thread_name_prefix="wdn-forest")
    return _POOL


def _forget_pool() -> None:
    global _POOL
    _POOL = None  # a forked child has none of the parent's threads: a pool of its own


os.register_at_fork(after_in_child=_forget_pool)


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
                             bootstrap=bootstrap, random_state=seed, n_jobs=THREADS)
        self.fitted = False

    def fit(self, X: np.ndarray, y: np.ndarray) -> "ForestSurrogate":
        self.model.n_jobs = THREADS  # scikit-learn's threads (its joblib backend for trees)
        self.model.fit(np.asarray(X, dtype=float), np.asarray(y, dtype=float))
        self.fitted = True
        return self

    def predict(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Mean and spread (population standard deviation) of the trees' predictions."""
        X = np.ascontiguousarray(X, dtype=np.float32)  # the trees' own dtype and layout
        # each tree's own predict (``tree_``), as DecisionTreeRegressor.predict returns it
        # for one output, without its per-call checks
        trees = self.model.estimators_
        per_tree = np.empty((len(trees), len(X)))

        def walk(k: slice) -> None:
            for i in range(*k.indices(len(trees))):
                per_tree[i] = trees[i].tree_.predict(X)[:, 0]

        if THREADS > 1 and len(X) >= 256:  # below that a thread's hand-off costs more than it saves
            step = -(-len(trees) // THREADS)
            list(_pool(THREADS).map(walk, [slice(a, a + step) for a in range(0, len(trees), step)]))
        else:
            walk(slice(None))
        return per_tree.mean(axis=0), per_tree.std(axis=0)
