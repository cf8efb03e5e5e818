"""``[optimizer]``: the SMBO loop's budget, method and models (docs/optimizer.md)."""

from __future__ import annotations

from wdn_control.model.config.keys import Key, keyed
from wdn_control.model.config.reader import TableReader
from wdn_control.model.config.records import OptimizerSettings

ACQUISITIONS = ("ei", "aei", "lcb", "random")
# local: compass search (optimize/local.py); local-then-model: it, then the constrained
# model beside it (optimize/hybrid.py), the default's choice from today's control
METHODS = ("auto", "constrained", "paper", "local", "local-then-model")
FEASIBILITY_RULES = ("threshold", "product", "svm")  # the constrained method's (optimize/constrained.py)
MODES = ("discrete", "relaxed")
MAX_EVALUATIONS = 100_000  # initial design, budget: each one 24 h of EPANET per scenario
_D = OptimizerSettings()

OPTIMIZER_KEYS = keyed(
    Key("initial_design", "integer", "Evaluations of the initial design (a Latin hypercube, "
        "today's control first).", _D.initial_design, "evaluations", 2, MAX_EVALUATIONS,
        bound_why="each point is a full simulation of every demand day, and the models are "
        "refitted on all of them at every step"),
    Key("design_near_today", "number", "The share of the initial design drawn near today's "
        "control (at night: the deployed rules), each point changing about two thresholds "
        "within a quarter of their ranges; the rest spans the whole space. For the default "
        '("auto") and "constrained" methods; the paper\'s method keeps its design over the '
        "whole space. 0.5 helped the robust Net6 case and hurt the onboarding networks "
        "(docs/benchmarks.md).", _D.design_near_today,
        "share", 0.0, 1.0),
    Key("budget", "integer", "Evaluations after the initial design.", _D.budget,
        "evaluations", 0, MAX_EVALUATIONS,
        bound_why="each evaluation is a full simulation of every demand day"),
    Key("acquisition", "one of", "How the cost model picks the next candidate.",
        _D.acquisition, choices=ACQUISITIONS),
    Key("seed", "integer", "Random seed: the same seed gives the same run.", _D.seed, lo=0),
    Key("mode", "one of", '"discrete": thresholds on their grids; "relaxed": continuous, '
        "rounded to the grid when evaluated.", _D.mode, choices=MODES),
    Key("lcb_beta", "number", "LCB's exploration weight.", _D.lcb_beta, lo=0.0,
        none="2 on the grid, 1 relaxed"),
    Key("aei_noise", "number", "AEI's noise variance.", _D.aei_noise, "currency²", 0.0),
    Key("n_trees", "integer", "Trees of each random forest.", _D.n_trees, lo=2),
    Key("focus_points", "integer", "Points per round of the focus search.", _D.focus_points,
        lo=1),
    Key("focus_maxit", "integer", "Shrinking rounds of the focus search.", _D.focus_maxit,
        lo=1),
    Key("focus_restarts", "integer", "Restarts of the focus search.", _D.focus_restarts, lo=1),
    Key("local_points", "integer", "Extra candidates drawn around the best points "
        "(0: the focus search alone).", _D.local_points, lo=0),
    Key("local_anchors", "integer", "Best points those candidates are drawn around.",
        _D.local_anchors, lo=1),
    Key("method", "one of", '"auto": "local-then-model" from today\'s control or up to 20 '
        'thresholds, else the constrained method with its margin rule and local fallback; '
        '"local": compass search from today\'s control; "local-then-model": that compass while '
        "it has moves of one threshold, then the constrained model (margin rule) and the "
        'compass\'s moves of two or three thresholds in turn; "paper": forest + SVM region + '
        'focus search, as published; "constrained": the constraint-aware SMBO with the '
        "settings below.", _D.method, choices=METHODS),
    Key("trust_region", "true or false", "The constrained method's trust region.",
        _D.trust_region),
    Key("trust_failure_tol", "integer", "Proposals without improvement before the trust "
        "region shrinks (0: max(4, ⌈thresholds / 4⌉)).", _D.trust_failure_tol, "proposals", 0),
    Key("trust_perturb_target", "number", "The trust region's candidates change fewer "
        "thresholds while fewer than this share of the last 10 proposals were feasible "
        "(0: a fixed count).", _D.trust_perturb_target, "share", 0.0, 1.0),
    Key("feasibility_rule", "one of", 'How feasibility enters the constrained method\'s '
        'acquisition: a forest on the check margins among P ≥ `p_min` ("threshold"), the '
        'acquisition × P^`gamma` ("product"), or the paper\'s SVM region ("svm").',
        _D.feasibility_rule, choices=FEASIBILITY_RULES),
    Key("p_min", "number", 'Least predicted P(feasible) of a "threshold" candidate; below 1.',
        _D.p_min, "probability", 0.0, above=True),
    Key("gamma", "number", 'Exponent of P(feasible) in the "product" rule.', _D.gamma, lo=0.0),
)


def read_optimizer(r: TableReader) -> OptimizerSettings:
    """The ``[optimizer]`` table."""
    r.check_keys()
    p_min = r.number("p_min")
    if p_min >= 1.0:  # P >= 1 is never predicted
        raise r.fail("p_min", f"expected a number < 1, got {p_min}")
    return OptimizerSettings(
        initial_design=r.integer("initial_design"),
        design_near_today=r.number("design_near_today"),
        budget=r.integer("budget"),
        acquisition=r.choice("acquisition"),
        seed=r.integer("seed"),
        mode=r.choice("mode"),
        lcb_beta=r.number("lcb_beta"),
        aei_noise=r.number("aei_noise"),
        n_trees=r.integer("n_trees"),
        focus_points=r.integer("focus_points"),
        focus_maxit=r.integer("focus_maxit"),
        focus_restarts=r.integer("focus_restarts"),
        local_points=r.integer("local_points"),
        local_anchors=r.integer("local_anchors"),
        method=r.choice("method"),
        trust_region=r.get("trust_region", bool),
        trust_failure_tol=r.integer("trust_failure_tol"),
        trust_perturb_target=r.number("trust_perturb_target"),
        feasibility_rule=r.choice("feasibility_rule"),
        p_min=p_min,
        gamma=r.number("gamma"),
    )
