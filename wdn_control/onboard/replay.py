"""Today's control replayed as threshold rules on a site: is it a feasible point of the space?

Where every controlled pump is switched today by one ON-below/OFF-above pair on its
sensor, that pair is a point of the site's space (:func:`wdn_control.model.today.today_point`)
and the optimizer starts from it. It evaluates as today's control does: the evaluator
runs thresholds as EPANET simple controls, as today's level controls are (with periods,
enabled at their edges; docs/design.md, section 6). Where a junction's lowest pressure
still moves (a grid that cannot hold today's value, a period edge inside a step), a
junction below the service pressure today is held to today's minimum with
``pressure_allowance_m`` of slack, 0 by default;
``init`` sets the allowance to that shortfall rounded up to the centimetre, at most
:data:`MAX_ALLOWANCE_M`. A larger shortfall, or any other failed check, is not a timing
difference: it is reported (:func:`finding`), never absorbed.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np

from wdn_control.model.config import Feasibility, SiteConfig
from wdn_control.model.demand import REFERENCE, DemandScenario
from wdn_control.model.network import NetworkInfo
from wdn_control.model.problem import OFF, ON, ThresholdSpace
from wdn_control.model.today import today_point
from wdn_control.onboard.diagnosis import WARNING, Finding
from wdn_control.simulation import feasibility
from wdn_control.simulation.evaluator import Evaluator
from wdn_control.simulation.results import EvaluationResult, Violation

MAX_ALLOWANCE_M = 0.1  # a pressure reading's resolution: more is not a timing difference
CM = 0.01
SAME_COST = 1e-3  # today's control as thresholds costs what today costs: within 0.1 %
SAME_HOURS_H = 0.1  # and runs every pump the same hours, within 0.1 h a day


@dataclass(frozen=True)
class Replay:
    """Today's control as thresholds (``x``, m) against today's control, on each scenario.

    ``shortfall_m`` is how far the replay fell below today's minimum at a junction held to
    it (the worst over scenarios, 0 when none did); ``violations`` are the replay's failed
    checks per scenario under the site's limits with ``allowance_m`` of pressure slack.
    """

    x: np.ndarray
    cost: float
    today_cost: float
    shortfall_m: float
    shortfall_at: str  # the junction of the worst shortfall ("" when none)
    allowance_m: float
    violations: tuple[tuple[str, tuple[Violation, ...]], ...]
    # per pump of the INP: (today's hours ON, the replay's), on the scenario where they
    # differ most
    hours: tuple[tuple[str, float, float], ...] = ()
    # per pump of the INP: today's most starts in one day of the horizon (any scenario)
    today_starts: tuple[tuple[str, int], ...] = ()
    # ``x`` is init's translation of today's tank thresholds onto junction sensors, not
    # today's control itself
    translated: bool = False

    @property
    def feasible(self) -> bool:
        return not any(v for _, v in self.violations)

    @property
    def cost_diff(self) -> float:
        """The replay's cost less today's, relative (0.001: 0.1 % dearer)."""
        return (self.cost - self.today_cost) / abs(self.today_cost) if self.today_cost else 0.0

    def differing(self) -> tuple[tuple[str, float, float], ...]:
        """The pumps whose hours ON differ by more than :data:`SAME_HOURS_H`, most first."""
        bad = [h for h in self.hours if abs(h[2] - h[1]) > SAME_HOURS_H]
        return tuple(sorted(bad, key=lambda h: -abs(h[2] - h[1])))

    @property
    def reproduced(self) -> bool:
        """Whether today's control as thresholds is today's: cost and every pump's hours."""
        return abs(self.cost_diff) <= SAME_COST and not self.differing()


def _shortfall(run, base, junctions: tuple[str, ...], settings: Feasibility) -> tuple[float, str]:
    """The replay's worst drop below today's minimum at a junction below service today (m,
    and where; 0 and "" when none dropped)."""
    if not (run.completed and base.completed and settings.calibrate):
        return 0.0, ""
    drop = np.where(base.junction_min_m < settings.service_pressure_m,
                    base.junction_min_m - run.junction_min_m, 0.0)
    k = int(np.argmax(drop)) if drop.size else 0
    return (float(drop[k]), junctions[k]) if drop.size and drop[k] > 0.0 else (0.0, "")


def replay_today(cfg: SiteConfig, info: NetworkInfo,
                 scenarios: Sequence[DemandScenario] = (REFERENCE,),
                 fit_allowance: bool = True,
                 translated: Mapping[str, tuple[float, float]] | None = None) -> Replay | None:
    """Run today's control as thresholds on the site (``cfg``, sensors resolved).

    Parameters
    ----------
    cfg, info : the site and its network.
    scenarios : the demand days (the INP's own by default).
    fit_allowance : set the pressure allowance to the shortfall, rounded up to the
        centimetre, when it is at most :data:`MAX_ALLOWANCE_M` (``init``); otherwise the
        site's own allowance is kept (``check``).
    translated : pump id -> today's ON-below / OFF-above on its sensor (m), in every
        period: run where today's control is not a point of the space (``init``'s
        translation of a tank's thresholds onto a junction beside it).

    Returns
    -------
    Replay, or None when today's control is not a point of the site's space and
    ``translated`` does not give every controlled pump's pair.
    """
    with Evaluator(cfg, info, scenarios) as ev:
        x = today_point(ev.space, info.path)
        shifted = x is None
        if shifted:
            x = _translated_point(ev.space, translated or {})
        if x is None:
            return None
        base, res = ev.baseline(), ev.evaluate(x)
    f = cfg.feasibility
    short, where = max(_shortfall(r.run, b.run, info.demand_junctions, f)
                       for r, b in zip(res.per_scenario, base.per_scenario))
    allowance = f.pressure_allowance_m
    if fit_allowance and allowance < short <= MAX_ALLOWANCE_M:
        allowance = float(np.ceil(short / CM - 1e-9) * CM)
    g = replace(f, pressure_allowance_m=allowance)
    out = []
    for r, b in zip(res.per_scenario, base.per_scenario):
        lim = feasibility.calibrate(b.run, info.demand_junctions, g)
        out.append((r.scenario, feasibility.check(r.run, lim)))
    worst: dict[str, tuple[str, float, float]] = {}
    for r, b in zip(res.per_scenario, base.per_scenario):
        for pb, pr in zip(b.run.pumps, r.run.pumps):
            h = (pb.pump, pb.hours_on, pr.hours_on)
            if pb.pump not in worst or abs(h[2] - h[1]) > abs(worst[pb.pump][2] - worst[pb.pump][1]):
                worst[pb.pump] = h
    return Replay(x, res.cost, base.cost, short, where, allowance, tuple(out), tuple(worst.values()),
                  tuple(_most_starts(base).items()), shifted)


def _translated_point(space: ThresholdSpace, translated: Mapping[str, tuple[float, float]]
                      ) -> np.ndarray | None:
    """The point of ``space`` with each pair at its pump's ``translated`` thresholds (m),
    or None when a pump has none (or its ON is not below its OFF)."""
    if not all(q.pump in translated for q in space.pairs):
        return None
    named = {space.coordinate_name(q.pump, q.period.name, kind): v for q in space.pairs
             for kind, v in zip((ON, OFF), translated[q.pump])}
    return space.vector_of(named)


def horizon_starts(cfg: SiteConfig, info: NetworkInfo) -> dict[str, int]:
    """Today's control over the site's horizon (``[objective] days``, tanks carried
    over): each pump's most starts in one day, which ``max_starts_per_day`` must allow
    for today's control to be a feasible baseline (a day after the first may start a
    pump more often than the first)."""
    with Evaluator(cfg, info) as ev:
        return _most_starts(ev.baseline())


def _most_starts(base: EvaluationResult) -> dict[str, int]:
    """Each pump's most starts in one day of a result, over its scenarios."""
    most: dict[str, int] = {}
    for sc in base.per_scenario:
        for p in sc.run.pumps:
            most[p.pump] = max(most.get(p.pump, 0), p.starts)
    return most


_TIMED = re.compile(r"\b(?:AT\s+(?:CLOCK)?TIME|CLOCKTIME|SYSTEM\s+TIME)\b", re.I)


def why_not_today(info: NetworkInfo, controlled: dict[str, tuple[str, ...]]) -> dict[str, str]:
    """What may keep a pump's thresholds from running it as today, read from today's
    controls (``controlled``: each controlled pump's bypass links)."""
    why = {}
    for p in info.pumps:
        timed = [c.text for c in info.controls if p.id in c.targets and _TIMED.search(c.text)]
        if timed:
            why[p.id] = f"today's controls of it include time controls: {timed[0].strip()}"
        elif controlled.get(p.id):
            why[p.id] = (f"its bypass {', '.join(controlled[p.id])} follows its thresholds here; "
                         "today's own controls of it act otherwise")
        elif p.id not in controlled:
            why[p.id] = "left out of control: it follows the levels the others leave"
        elif any(p.id in c.targets and c.kind == "rule" for c in info.controls):
            step = f" ({info.rule_step_s / 60:g} min here)" if info.rule_step_s else ""
            why[p.id] = ("today's rules of it are checked at EPANET's rule time step" + step
                         + ", its thresholds at the exact crossing")
    return why


def not_reproduced(rep: Replay, why: dict[str, str] | None = None) -> list[Finding]:
    """A warning when today's control, as thresholds, is not today's: its cost differs by
    more than 0.1 % or a pump's hours ON by more than 0.1 h. It names the pumps, the
    differences and, where ``why`` knows it (pump -> reason), why."""
    if rep.reproduced:
        return []
    why = why or {}
    pumps = rep.differing()
    said = "; ".join(f"pump {p} runs {r:.2f} h against today's {t:.2f} h"
                     + (f" ({why[p]})" if p in why else "") for p, t, r in pumps[:4])
    if not pumps and why:  # the hours agree: what may still move the cost
        said = "; ".join(f"pump {p}: {w}" for p, w in list(why.items())[:4])
    return [Finding(WARNING, "today_not_reproduced",
                    f"today's control run as threshold rules costs {rep.cost:.2f} against "
                    f"today's {rep.today_cost:.2f} ({100 * rep.cost_diff:+.2f} %)"
                    + (f"; {said}" if said else ""),
                    tuple(p for p, _, _ in pumps)[:8], "",
                    "the optimizer starts from this translation, not from today: savings are "
                    "measured against today's own control, and a pump whose control the "
                    "thresholds cannot express (time controls, rules on other links) may need "
                    "to be left out ([[pumps]]) or its controls simplified in the INP")]


def finding(rep: Replay, why: dict[str, str] | None = None) -> list[Finding]:
    """Warnings when today's control, as thresholds, fails a check or is not today's
    (nothing when it passes and reproduces today)."""
    if rep.feasible:
        return not_reproduced(rep, why)
    many = len(rep.violations) > 1
    bad = [(s, v) for s, v in rep.violations if v]
    msgs = [(f"{s}: " if many else "") + x.message for s, vs in bad for x in vs[:3]]
    todo = ("the optimizer starts without a known-feasible point; look at the checks it fails "
            "(a junction held to today's minimum: [feasibility] pressure_allowance_m; a tank: "
            "[feasibility.tanks.ID] end_tolerance_m)")
    if rep.shortfall_m > MAX_ALLOWANCE_M:
        todo += (f"; it falls {rep.shortfall_m:.3f} m below today's minimum pressure, more than "
                 f"a timing difference ({MAX_ALLOWANCE_M:g} m)")
    if rep.translated:
        todo += ("; on a junction sensor today's tank levels are taken as the junction's pressure "
                 "at them (today's median offset), which the pump's own flow and an emptied "
                 "tank move: a tank sensor (init's default) keeps today's control")
    return [Finding(WARNING, "today_point_infeasible",
                    f"today's control run as threshold rules (cost {rep.cost:.2f} against "
                    f"today's {rep.today_cost:.2f}) fails the site's limits: " + "; ".join(msgs[:4])
                    + (f" (and {len(msgs) - 4} more)" if len(msgs) > 4 else ""),
                    tuple(dict.fromkeys(x.subject for _, vs in bad for x in vs))[:8],
                    "", todo)] + not_reproduced(rep, why)
