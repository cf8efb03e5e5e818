"""The paper's protocol (§4.2 of the method's paper, docs/design.md) on a site, with peers
at the same budget.

For each of ``--designs`` initial designs (a 10-point Latin hypercube per design seed,
the same for every method): RF-SMBO with EI, AEI and LCB, in discrete and relaxed mode,
10 + 200 evaluations; random search; and the peers SMAC3 (HPO facade, random forest),
Optuna TPE and scikit-optimize ``forest_minimize``, started from the same initial design
where the peer allows it. Every evaluation is the real 24-h EPANET simulation.

Results are appended run by run to a JSON-lines file, so an interrupted benchmark resumes
where it stopped (default ``benchmarks/results/protocol_SITE.jsonl``); ``--report`` turns
them into figures (best seen mean +/- sd against evaluations, as the paper's Fig. 3/4;
``docs/protocol_SITE.png``) and a Table-1-style summary (``benchmarks/results/protocol_SITE.md``).

    python benchmarks/paper_protocol.py --site demo --designs 10 [--jobs 1]
    python benchmarks/paper_protocol.py --site demo --report [--compare OTHER.jsonl]

``--local-points N`` adds our local search (N neighbours of the best feasible evaluations,
tried when focus search finds no candidate predicted feasible) to the paper's method.
The constrained method's parts can be switched for an A/B run (each run's row records
them under ``variant``): ``--rule product|threshold|svm``, ``--gamma``, ``--p-min``,
``--perturb``, ``--perturb-target``, ``--trust-points``, ``--trust-region`` /
``--no-trust-region``,
``--trust-alone`` (the box without focus search once it has a centre; defaults:
the method's own). ``--logs DIR`` keeps each run's
evaluation journal (``DIR/SITE-METHOD-DESIGN.jsonl``, with margins and notes).

``--today`` puts today's control, translated into the site's space, first in every
method's initial design (11 points, then the budget), as a night starts: for networks
where a Latin hypercube alone finds nothing feasible. It is refused where today's
control is not a point of the space.
"""

from __future__ import annotations

import argparse
import inspect
import json
import math
import platform
import time
import warnings
from pathlib import Path

import numpy as np

from wdn_control.model.config import OptimizerSettings
from wdn_control.model.site import load_site
from wdn_control.model.today import today_point
from wdn_control.ops.execution import SerialExecutor
from wdn_control.optimize.constrained import ConstrainedSMBO, Feasibility, TrustRegion
from wdn_control.optimize.journal import JsonlJournal
from wdn_control.optimize.local import CompassSearch
from wdn_control.optimize.loop import best_seen as running_best
from wdn_control.optimize.loop import run_loop
from wdn_control.optimize.maximizer import FocusSearch, LocalSearch
from wdn_control.optimize.optimizer import SMBO, RandomSearch, Trial, initial_design
from wdn_control.optimize.space import SearchSpace
from wdn_control.simulation.evaluator import Evaluator

ROOT = Path(__file__).resolve().parents[1]
SITES = {"demo": ROOT / "deployments" / "demo" / "site.toml",
         "net6": ROOT / "deployments" / "net6" / "site.toml"}


def onboarded(name: str) -> Path:
    """The site that ``wdn-control init`` writes for WNTR's network ``name`` (its library
    or its test networks), unedited, as in benchmarks/onboarding.py; written afresh into a
    temporary folder, so it always names the installed WNTR's INP."""
    import tempfile

    from onboarding import candidates

    from wdn_control.onboard.init import init_site

    hits = [(p, why) for n, p, why in candidates() if n == name]
    if not hits:
        raise SystemExit(f"--network {name}: not an INP shipped with WNTR")
    path, why = hits[0]
    if why:
        raise SystemExit(f"--network {name}: {why}")
    out = Path(tempfile.mkdtemp(prefix=f"wdn-proto-{name}-")) / "site.toml"
    init_site(path, out)
    return out


OURS = [f"{a}-{m}" for m in ("discrete", "relaxed") for a in ("ei", "aei", "lcb")]  # the paper's
# the constrained method: margins learned by a forest (constrained acquisition)
NEW = [f"c{a}-{m}" for m in ("discrete", "relaxed") for a in ("ei", "aei", "lcb")]
PEERS = ["random-discrete", "smac-discrete", "optuna-discrete", "skopt-discrete",
         "local-discrete", "hybrid-discrete"]  # local: compass search from today's control (optimize/local.py)
N_INIT, BUDGET = 10, 200
LOCAL_POINTS = 0  # the paper's focus search alone; --local-points N adds local search
DEFAULT_TRUST = inspect.signature(ConstrainedSMBO).parameters["trust"].default
TRUST: TrustRegion | None = DEFAULT_TRUST  # --trust-region / --no-trust-region
FEASIBILITY: Feasibility = inspect.signature(ConstrainedSMBO).parameters["feasibility"].default
LOGS: Path | None = None  # --logs: keep the runs' journals there
TODAY = False  # --today: today's control first in every initial design
NEAR = OptimizerSettings().design_near_today  # --near: the constrained method's design near today


class _Counter:
    """Wraps the evaluator: every evaluation as (cost or nan, feasible)."""

    def __init__(self, ev: Evaluator, space: SearchSpace) -> None:
        self.ev, self.space, self.trials = ev, space, []

    def __call__(self, x: np.ndarray) -> tuple[float, bool]:
        r = self.ev.evaluate(np.asarray(x, float))
        c = r.cost if r.completed else math.nan
        self.trials.append(Trial(tuple(map(float, x)), c, r.feasible, "", (), r.wall_s))
        return c, r.feasible


def _levels(space: SearchSpace) -> list[np.ndarray]:
    return [np.asarray(lv) for lv in space.space.levels]


# -- our SMBO and random search -------------------------------------------------------------
def run_ours(ev: Evaluator, method: str, design: int, log: Path,
             warm: list[np.ndarray]) -> list[Trial]:
    acq, mode = method.split("-")
    space = SearchSpace(ev.space, mode == "discrete")
    # the default's design: a share near today's control where --today gives it
    init = initial_design(space, N_INIT, design, warm, NEAR if acq.startswith("c") else 0.0)
    if acq == "random":
        opt = RandomSearch(space, design, init)
    elif acq == "local":  # from today's control where given: the design's points go to moves
        opt = CompassSearch(space, design, init[:len(warm)] if warm else init)
    elif acq == "hybrid":  # method = "local-then-model", as a site runs it (cap: half the budget)
        from wdn_control.optimize.methods import make_optimizer

        opt = make_optimizer(space, "ei", design, N_INIT, warm, method="local-then-model",
                             cap=len(init) + BUDGET // 2, focus=FocusSearch(), trust=TRUST,
                             feasibility=FEASIBILITY)
    elif acq.startswith("c") and acq[1:] in ("ei", "aei", "lcb"):
        opt = ConstrainedSMBO(space, acq[1:], design, init, focus=FocusSearch(), trust=TRUST,
                              feasibility=FEASIBILITY)
    else:
        opt = SMBO(space, acq, design, init, focus=FocusSearch(),
                   local=LocalSearch(points=LOCAL_POINTS))
    out = run_loop(opt, SerialExecutor(ev), JsonlJournal(log, ev.space.names), len(init) + BUDGET)
    return [r.trial for r in out.records]


# -- peers ------------------------------------------------------------------------------------
def run_smac(ev: Evaluator, design: int, workdir: Path, penalty: float,
             warm: list[np.ndarray]) -> list[Trial]:
    from ConfigSpace import Configuration, ConfigurationSpace, OrdinalHyperparameter
    from smac import HyperparameterOptimizationFacade, Scenario
    from smac.runhistory.dataclasses import TrialValue
    from smac.runhistory.enumerations import StatusType

    space = SearchSpace(ev.space, True)
    names = [n.replace("/", "__") for n in ev.space.names]
    cs = ConfigurationSpace(seed=design)
    # no forbidden clauses for c2: ConfigSpace samples by rejection, and with 24 pairs on
    # the same grid (Net6) almost no random configuration passes them all, so SMAC's
    # random search never returns; like TPE and scikit-optimize, SMAC's proposal is
    # repaired onto c2 (as a user would) and the cost of the repaired point is told
    cs.add([OrdinalHyperparameter(n, [float(v) for v in lv]) for n, lv in zip(names, _levels(space))])
    points = initial_design(space, N_INIT, design, warm)
    scen = Scenario(cs, deterministic=True, n_trials=len(points) + BUDGET, seed=design,
                    crash_cost=penalty, output_directory=workdir / f"smac-{design}")
    init = [Configuration(cs, values=dict(zip(names, map(float, x)))) for x in points]
    idesign = HyperparameterOptimizationFacade.get_initial_design(scen, n_configs=0,
                                                                  additional_configs=init)
    smac = HyperparameterOptimizationFacade(scen, lambda config, seed=0: 0.0, initial_design=idesign,
                                            overwrite=True, logging_level=40)
    f = _Counter(ev, space)
    for _ in range(len(points) + BUDGET):
        info = smac.ask()
        x = np.array([info.config[n] for n in names], dtype=float)
        c, ok = f(space.repair(x))
        if ok:
            smac.tell(info, TrialValue(cost=c))
        else:
            smac.tell(info, TrialValue(cost=penalty, status=StatusType.CRASHED))
    return f.trials


def run_optuna(ev: Evaluator, design: int, warm: list[np.ndarray]) -> list[Trial]:
    import optuna

    optuna.logging.set_verbosity(optuna.logging.ERROR)
    space = SearchSpace(ev.space, True)
    names = ev.space.names
    grids = [c.grid for c in ev.space.coordinates]
    study = optuna.create_study(sampler=optuna.samplers.TPESampler(seed=design))
    points = initial_design(space, N_INIT, design, warm)
    for x in points:
        study.enqueue_trial(dict(zip(names, map(float, x))))
    f = _Counter(ev, space)
    for _ in range(len(points) + BUDGET):
        t = study.ask()
        x = np.array([t.suggest_float(n, g.min_m, g.max_m, step=g.step_m) for n, g in zip(names, grids)])
        c, ok = f(space.repair(x))  # TPE has no c2: repair, as a user would
        if ok:
            study.tell(t, c)
        else:
            study.tell(t, state=optuna.trial.TrialState.FAIL)
    return f.trials


def run_skopt(ev: Evaluator, design: int, penalty: float, warm: list[np.ndarray]) -> list[Trial]:
    from skopt import forest_minimize
    from skopt.space import Integer

    space = SearchSpace(ev.space, True)
    lv = _levels(space)
    dims = [Integer(0, len(v) - 1) for v in lv]  # grid level indices, ordered
    f = _Counter(ev, space)

    def to_x(ix):
        return np.array([v[i] for v, i in zip(lv, ix)], dtype=float)

    def obj(ix):
        c, ok = f(space.repair(to_x(ix)))  # skopt has no c2: repair, as a user would
        return c if ok else penalty  # infeasible: a finite penalty (skopt needs one)

    x0 = [[int(np.argmin(np.abs(v - xi))) for v, xi in zip(lv, x)]
          for x in initial_design(space, N_INIT, design, warm)]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        forest_minimize(obj, dims, x0=x0, n_calls=len(x0) + BUDGET, n_initial_points=0,
                        random_state=design, base_estimator="RF")
    return f.trials


def one(site_name: str, method: str, design: int, tmp: Path) -> dict:
    site = load_site(SITES[site_name])
    with Evaluator(site.cfg, site.info) as ev:
        base = ev.baseline().cost
        warm = []
        if TODAY:
            x = today_point(ev.space, site.info.path)
            if x is None:
                raise SystemExit(f"--today: today's control on {site_name} is not a point of its space")
            warm = [x]
        t0 = time.perf_counter()
        if method.startswith("smac"):
            trials = run_smac(ev, design, tmp, penalty=2 * base, warm=warm)
        elif method.startswith("optuna"):
            trials = run_optuna(ev, design, warm)
        elif method.startswith("skopt"):
            trials = run_skopt(ev, design, penalty=2 * base, warm=warm)
        else:
            log = (LOGS or tmp) / f"{site_name}-{method}-{design}.jsonl"
            log.unlink(missing_ok=True)
            trials = run_ours(ev, method, design, log, warm)
        wall = time.perf_counter() - t0
    from wdn_control.optimize.loop import Record
    bs = running_best([Record(i, t) for i, t in enumerate(trials)])
    return {"site": site_name, "method": method, "design": design, "baseline": base,
            "n_init": N_INIT + len(warm),
            "best_seen": bs, "feasible": sum(t.feasible for t in trials),
            "evaluations": len(trials), "wall_s": wall,
            "sim_s": sum(t.wall_s for t in trials),
            **({} if method.split("-")[0] in ("random", "smac", "optuna", "skopt", "local", "hybrid")
               else {"local_points": LOCAL_POINTS}),
            **({"variant": variant()} if method.startswith("c") else {})}


def variant() -> dict:
    """The constrained method's settings of this run."""
    from dataclasses import asdict

    return {"feasibility": asdict(FEASIBILITY), "trust": None if TRUST is None else asdict(TRUST)}


def run(args: argparse.Namespace) -> None:
    import tempfile

    out = args.results
    done = set()
    if out.exists():
        for line in out.read_text().splitlines():
            d = json.loads(line)
            done.add((d["method"], d["design"]))
    methods = args.methods.split(",") if args.methods else NEW + OURS + PEERS
    todo = [(m, d) for d in range(args.first_design, args.designs) for m in methods
            if (m, d) not in done]
    print(f"{len(todo)} runs to do on {args.site}", flush=True)
    with tempfile.TemporaryDirectory(prefix="wdn-proto-") as tmp:
        for m, d in todo:
            r = one(args.site, m, d, Path(tmp))
            with open(out, "a") as fh:
                fh.write(json.dumps(r) + "\n")
            last = r["best_seen"][-1]
            print(f"{m:16s} design {d}: best {last if last is None else round(last, 2)} "
                  f"({r['feasible']} feasible, {r['wall_s']:.0f} s)", flush=True)


def within(best_seen: list[float | None], share: float) -> int:
    """Evaluations until the best seen is within ``share`` of the run's final best."""
    final = best_seen[-1]
    if final is None:
        return len(best_seen)
    return next(i + 1 for i, v in enumerate(best_seen) if v is not None and v <= final * (1 + share))


def report(args: argparse.Namespace) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [json.loads(l) for p in sorted(args.results.parent.glob(args.results.stem + "*.jsonl"))
            for l in p.read_text().splitlines()]
    by: dict[str, list[dict]] = {}
    for r in rows:
        by.setdefault(r["method"], []).append(r)
    base = rows[0]["baseline"]
    fig, axes = plt.subplots(1, 2, figsize=(13, 4.5), sharey=True)
    table = []
    for m in NEW + OURS + PEERS:
        if m not in by:
            continue
        runs = by[m]
        B = np.array([[np.nan if v is None else v for v in r["best_seen"]] for r in runs], float)
        finals = B[:, -1]
        ax = axes[0] if (m.endswith("discrete")) else axes[1]
        # drawn from the first evaluation at which every design has a feasible point: a
        # mean over the designs that have one so far would rise as the others join
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            mean, sd = np.nanmean(B, axis=0), np.nanstd(B, axis=0)
        mean[np.isnan(B).any(axis=0)] = np.nan
        k = np.arange(1, B.shape[1] + 1)
        ax.plot(k, mean, label=m)
        ax.fill_between(k, mean - sd, mean + sd, alpha=0.15)
        table.append((m, len(runs), np.nanmin(finals), np.nanmedian(finals), np.nanmean(finals),
                      np.nanstd(finals), np.mean([r["feasible"] / r["evaluations"] for r in runs]),
                      np.mean([r["wall_s"] - r["sim_s"] for r in runs]) / (N_INIT + BUDGET),
                      np.median([within(r["best_seen"], 0.01) for r in runs]),
                      sum(not moved(r["best_seen"], r.get("n_init", N_INIT)) for r in runs)))
    lows = [t[2] for t in table]
    for ax, title in zip(axes, ("discrete grid (c1) and peers", "relaxed (continuous)")):
        span = base - min(lows)
        ax.set_ylim(min(lows) - 0.1 * span, base + 0.15 * span)  # early worst points off-scale
        ax.axhline(base, color="k", ls="--", lw=1, label="current control")
        ax.axvline(N_INIT, color="grey", ls=":", lw=1)
        ax.set_title(f"{args.site}: {title}")
        ax.set_xlabel("evaluations")
        ax.legend(fontsize=8)
    axes[0].set_ylabel("best seen cost (currency/day), mean ± sd over designs\n"
                       "(from the first evaluation with a feasible point in every design)")
    fig.tight_layout()
    png = ROOT / "docs" / f"protocol_{args.site}.png"
    fig.savefig(png, dpi=110)
    lines = [f"| method | designs | best final | median final | mean ± sd final | saving of best vs current ({base:.2f}) | feasible share | optimizer s/eval | evaluations to within 1 % of the run's final (median) | runs ending at their initial design |",
             "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for m, n, b, med, mu, sd, fs, ov, w1, st in table:
        lines.append(f"| {m} | {n} | {b:.2f} | {med:.2f} | {mu:.2f} ± {sd:.2f} | "
                     f"{base - b:.2f} ({100 * (base - b) / base:.1f} %) | {100 * fs:.0f} % | {ov:.3f} | "
                     f"{w1:.0f} | {st} |")
    md = ROOT / "benchmarks" / "results" / f"protocol_{args.site}.md"
    md.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    print(f"wrote {png} and {md}")
    if args.compare:
        compare(by, args)


def compare(by: dict[str, list[dict]], args: argparse.Namespace) -> None:
    """Our methods against runs of the same designs in ``--compare`` (e.g. focus search
    alone, or with ``--local-points``): mean final best, and how many runs beat their design."""
    old: dict[tuple[str, int], dict] = {}
    for path in sorted(args.compare.parent.glob(args.compare.stem + "*.jsonl")):
        for line in path.read_text().splitlines():
            d = json.loads(line)
            old[(d["method"], d["design"])] = d
    a, b = args.compare.stem, args.results.stem
    lines = [f"| method | designs | mean final, {a} | mean final, {b} | "
             f"runs better than their initial design, {a} / {b} |",
             "| --- | ---: | ---: | ---: | ---: |"]
    for m in OURS:
        pairs = [(old[(m, r["design"])], r) for r in by.get(m, []) if (m, r["design"]) in old]
        if not pairs:
            continue
        fin = lambda r: r["best_seen"][-1]
        beat = lambda r: moved(r["best_seen"], r.get("n_init", N_INIT))
        lines.append(f"| {m} | {len(pairs)} | {np.mean([fin(a) for a, _ in pairs]):.2f} | "
                     f"{np.mean([fin(b) for _, b in pairs]):.2f} | "
                     f"{sum(map(beat, (a for a, _ in pairs)))} / {sum(map(beat, (b for _, b in pairs)))} |")
    md = ROOT / "benchmarks" / "results" / f"protocol_{args.site}_compare.md"
    md.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    print(f"wrote {md}")


def moved(bs: list[float | None], n_init: int = N_INIT) -> bool:
    """Whether a run ended below the best of its initial design (``n_init`` points)."""
    start = bs[n_init - 1]
    return bs[-1] is not None and (start is None or bs[-1] < start)


def summary(paths: list[Path]) -> None:
    """One row per results file and method: final best per design, mean, median, the median
    evaluations to within 1 % of each run's final best, and to within 1 % of the best final
    of all the rows (a common target; runs that never reach it count as their length)."""
    groups = []
    for path in paths:
        by: dict[str, dict[int, dict]] = {}
        for line in path.read_text().splitlines():
            d = json.loads(line)
            by.setdefault(d["method"], {})[d["design"]] = d
        groups += [(path.stem, m, runs) for m, runs in by.items()]
    target = min(r["best_seen"][-1] for _, _, runs in groups for r in runs.values()
                 if r["best_seen"][-1] is not None) * 1.01

    def reach(bs: list[float | None]) -> int:
        return next((i + 1 for i, v in enumerate(bs) if v is not None and v <= target), len(bs))

    print("| results | method | designs | final best per design | mean | median | "
          "evaluations to within 1 % of the run's final (median) | "
          f"evaluations to {target:.2f} (median; runs reaching it) | runs better than their "
          "initial design | feasible share | wall s per run |")
    print("| --- | --- | ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for stem, m, runs in groups:
        ds = sorted(runs)
        bs = [runs[d]["best_seen"] for d in ds]
        fin = [b[-1] for b in bs]
        ok = [f for f in fin if f is not None]
        names = f"{ds[0]}–{ds[-1]}" if ds == list(range(ds[0], ds[-1] + 1)) else ",".join(map(str, ds))
        feas = sum(runs[d]["feasible"] for d in ds) / sum(runs[d]["evaluations"] for d in ds)
        print(f"| {stem} | {m} | {names} | "
              + " ".join("-" if f is None else f"{f:.2f}" for f in fin)
              + f" | {np.mean(ok):.2f} | {np.median(ok):.2f} | "
              f"{np.median([within(b, 0.01) for b in bs]):.0f} | "
              f"{np.median([reach(b) for b in bs]):.0f} ({sum(f is not None and f <= target for f in fin)}) | "
              f"{sum(moved(runs[d]['best_seen'], runs[d].get('n_init', N_INIT)) for d in ds)} of {len(bs)} | {100 * feas:.0f} % | {np.mean([runs[d]['wall_s'] for d in ds]):.0f} |")


def main() -> None:
    global BUDGET, LOCAL_POINTS, TRUST, FEASIBILITY, LOGS, TODAY, NEAR
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--site", choices=sorted(SITES), default="demo")
    ap.add_argument("--network", default=None,
                    help="instead of --site: a network shipped with WNTR (e.g. Net1), onboarded by init")
    ap.add_argument("--designs", type=int, default=10, help="designs 0 .. N-1")
    ap.add_argument("--first-design", type=int, default=0, help="start at this design (split a run)")
    ap.add_argument("--methods", default="", help="comma-separated subset (default: all)")
    ap.add_argument("--results", type=Path, default=None)
    ap.add_argument("--report", action="store_true")
    ap.add_argument("--budget", type=int, default=BUDGET, help="evaluations after the initial design")
    ap.add_argument("--local-points", type=int, default=LOCAL_POINTS,
                    help="local-search candidates of our SMBO (default 0: the paper's focus search alone)")
    ap.add_argument("--compare", type=Path, default=None,
                    help="with --report: results of the same designs to compare our methods with")
    ap.add_argument("--rule", default=FEASIBILITY.rule, help="constrained: product, threshold or svm")
    ap.add_argument("--gamma", type=float, default=FEASIBILITY.gamma, help="constrained: a P^gamma")
    ap.add_argument("--p-min", type=float, default=FEASIBILITY.p_min, help="constrained: threshold on P")
    ap.add_argument("--perturb", type=lambda v: tuple(float(p) for p in v.split(",")),
                    default=TrustRegion.perturb,
                    help="constrained: coordinates changed per trust-region candidate "
                         "(comma-separated: the candidates split between the values)")
    ap.add_argument("--perturb-target", type=float, default=TrustRegion.perturb_target,
                    help="constrained: fewer coordinates per box candidate while fewer than this "
                         "share of the last 10 proposals were feasible (0: a fixed count)")
    ap.add_argument("--trust-points", type=int, default=TrustRegion.points,
                    help="constrained: trust-region candidates per ask")
    ap.add_argument("--trust-region", dest="trust_region", action="store_true", default=None,
                    help="constrained: a trust region beside focus search")
    ap.add_argument("--no-trust-region", dest="trust_region", action="store_false",
                    help="constrained: focus search alone")
    ap.add_argument("--trust-alone", action="store_true",
                    help="constrained: the trust region alone once it has a centre (TuRBO-1)")
    ap.add_argument("--summary", type=Path, nargs="+", default=None,
                    help="print the A/B table of these results files and stop")
    ap.add_argument("--logs", type=Path, default=None, help="keep the runs' journals in this folder")
    ap.add_argument("--near", type=float, default=NEAR,
                    help="with --today: the share of the constrained method's design drawn near "
                    "today's control (the site default; 0: the whole space)")
    ap.add_argument("--today", action="store_true",
                    help="today's control first in every method's initial design")
    args = ap.parse_args()
    if args.network:
        SITES[args.network] = onboarded(args.network)
        args.site = args.network
    if args.summary:
        summary(args.summary)
        return
    FEASIBILITY = Feasibility(args.rule, args.gamma, args.p_min)
    on = DEFAULT_TRUST is not None if args.trust_region is None else args.trust_region
    TRUST = (TrustRegion(perturb=args.perturb, points=args.trust_points,
                         perturb_target=args.perturb_target,
                         global_search=not args.trust_alone) if on else None)
    LOGS, TODAY, NEAR = args.logs, args.today, args.near
    if LOGS:
        LOGS.mkdir(parents=True, exist_ok=True)
    args.results = args.results or ROOT / "benchmarks" / "results" / f"protocol_{args.site}.jsonl"
    BUDGET, LOCAL_POINTS = args.budget, args.local_points
    meta = {"machine": platform.platform(), "date": time.strftime("%Y-%m-%d")}
    if args.report:
        report(args)
    else:
        print(json.dumps(meta))
        run(args)


if __name__ == "__main__":
    main()
