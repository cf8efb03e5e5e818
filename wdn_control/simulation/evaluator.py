"""The evaluator: what does a set of thresholds cost on these demand days, and is it safe?

Each scenario runs the site's horizon (``[objective] days``): one day, or several
consecutive days with the tanks carried from one to the next, as the multi-day check
runs them; its cost is then the mean day, and its limits are calibrated on today's
control over the same days, so that today's control is feasible on every one of them.

Two EPANET projects are opened once per process and re-run for every evaluation: the
site under its current control (the baseline, which also calibrates the pressure
floors) and the site under threshold control, simple controls whose levels are changed
in memory (formats/rules.py). Scenarios change the demand patterns in memory too;
nothing is re-opened per scenario. The controlled pumps' status at 00:00 is set from the
thresholds before every run (:meth:`ThresholdSpace.start_status`), in memory and in
exported INPs alike.

A candidate whose day needs more than :data:`STEP_LIMIT` times the hydraulic steps of
today's control on that day (a pump chattering on a noisy sensor, a tank filled in
seconds) is stopped there and is infeasible with that reason: one candidate cannot eat
the night.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np

from wdn_control.formats.inpfile import CONTROLS, InpText, standalone_form, write_inp
from wdn_control.formats.rules import threshold_to_inp
from wdn_control.model.config import SiteConfig
from wdn_control.model.demand import REFERENCE, DemandScenario
from wdn_control.model.horizon import horizon_days
from wdn_control.model.network import NetworkInfo
from wdn_control.model.problem import ThresholdSet, ThresholdSpace
from wdn_control.simulation import feasibility
from wdn_control.simulation.margins import day_margin
from wdn_control.simulation.multiday import horizon_text
from wdn_control.simulation.results import DayRun, EvaluationResult, Limits, ScenarioResult
from wdn_control.simulation.simulator import STEP_LIMIT, Simulator
from wdn_control.simulation.storage import NO_STORAGE, StoragePrices, storage_prices


@dataclass(frozen=True)
class Calibration:
    """What today's control on one scenario fixes for every candidate on it.

    ``limits`` its feasibility limits, ``storage`` the price of its stored water,
    ``start_sensors_m`` and ``start_pumps`` today's sensor values (m) and pump statuses
    at 00:00, ``steps`` its hydraulic steps (the step limit's base). Computed once, by
    :meth:`Evaluator.baseline`; a worker given them evaluates without running today's
    control itself.
    """

    limits: Limits
    storage: StoragePrices
    start_sensors_m: Mapping[str, float]
    start_pumps: Mapping[str, bool]
    steps: int


class Evaluator:
    """Evaluate the current control and candidate thresholds of one site.

    Parameters
    ----------
    cfg : the site, sensors resolved (:func:`wdn_control.model.network.check_config`).
    info : the network description.
    scenarios : the demand days; weights need not be normalised.
    objective : ``mean``, ``worst`` or ``cvar:ALPHA`` over scenarios.
    days : consecutive days each scenario runs, tanks carried over (its cost is the mean
        day); default the site's horizon (:func:`~wdn_control.model.horizon.horizon_days`).
    engines : the two projects' INP texts (:meth:`engine_texts` of an evaluator of the same
        site, days and thresholds): a pool worker is given them, so that it runs exactly
        the texts its run wrote and needs no INP reader (WNTR) of its own.
    calibrations : scenario name -> :class:`Calibration` (:meth:`calibrations` of an
        evaluator of the same site, days and engines): given, those scenarios' candidates
        are evaluated without running today's control here (a worker's start).
    """

    def __init__(self, cfg: SiteConfig, info: NetworkInfo,
                 scenarios: Sequence[DemandScenario] = (REFERENCE,),
                 objective: str = "mean", days: int | None = None,
                 engines: tuple[InpText, InpText] | None = None,
                 calibrations: Mapping[str, Calibration] | None = None) -> None:
        if not scenarios:
            raise ValueError("at least one scenario is needed")
        self.cfg, self.info = cfg, info
        self.days = days if days is not None else horizon_days(cfg, info)
        self.space = ThresholdSpace(cfg.pumps)
        self.scenarios = tuple(scenarios)
        self.objective = objective
        self.sensors = tuple(dict.fromkeys(q.sensor for q in self.space.pairs))
        self._rules: Simulator | None = None
        self._base: Simulator | None = None
        self._limits: dict[str, feasibility.Limits] = {}
        self._storage: dict[str, StoragePrices] = {}  # per scenario, from today's run
        # per scenario, today's state at 00:00: sensor values (m) and pump statuses
        self._start: dict[str, tuple[dict[str, float], dict[str, bool]]] = {}
        self._baseline: EvaluationResult | None = None
        self._base_steps: dict[str, int] = {}  # per scenario, today's hydraulic steps
        self._texts: list[InpText | None] = list(engines) if engines else [None, None]
        for name, c in (calibrations or {}).items():
            self._calibrated(name, c)

    def _calibrated(self, name: str, c: Calibration) -> None:
        self._limits[name], self._storage[name] = c.limits, c.storage
        self._start[name] = (dict(c.start_sensors_m), dict(c.start_pumps))
        self._base_steps[name] = c.steps

    def calibrations(self) -> dict[str, Calibration]:
        """Per scenario, what today's control fixes for candidates (runs it if not yet)."""
        if any(sc.name not in self._limits for sc in self.scenarios):
            self.baseline()
        return {sc.name: Calibration(self._limits[sc.name], self._storage[sc.name],
                                     *self._start[sc.name], self._base_steps[sc.name])
                for sc in self.scenarios}

    # -- engines (opened on first use, once) -----------------------------------------------
    def engine_texts(self) -> tuple[InpText, InpText]:
        """The INP texts of the two projects, as long as the horizon: threshold control
        (at the thresholds' midpoint; every run sets its own in memory) and today's
        control. Each written once (WNTR), when first needed, then kept."""
        return self._text(0), self._text(1)

    def _text(self, k: int) -> InpText:
        text = self._texts[k]
        if text is None:
            one_day = (write_inp(self.cfg, self.info, space=self.space,
                                 thresholds=self.space.to_set(self.space.midpoint()))
                       if k == 0 else write_inp(self.cfg, self.info))
            text = self._texts[k] = horizon_text(one_day, self.info, self.days)
        return text

    def _rules_sim(self) -> Simulator:
        if self._rules is None:
            self._rules = Simulator(self._text(0), self.info, self.sensors)
        return self._rules

    def _base_sim(self) -> Simulator:
        if self._base is None:
            self._base = Simulator(self._text(1), self.info, self.sensors)
        return self._base

    def close(self) -> None:
        for s in (self._rules, self._base):
            if s is not None:
                s.close()
        self._rules = self._base = None

    def __enter__(self) -> "Evaluator":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- evaluations --------------------------------------------------------------------------
    def limits(self, scenario: DemandScenario) -> feasibility.Limits:
        """Feasibility limits of a scenario, calibrated on the current control."""
        if scenario.name not in self._limits:
            self.baseline()
        return self._limits[scenario.name]

    def storage(self, scenario: DemandScenario) -> StoragePrices:
        """The price of stored water on a scenario, from today's control on it."""
        if scenario.name not in self._storage:
            self.baseline()
        return self._storage[scenario.name]

    def baseline(self, trace: bool = False) -> EvaluationResult:
        """The current control (the INP's own controls and rules) on every scenario."""
        if self._baseline is not None and not trace:
            return self._baseline
        t0 = time.perf_counter()
        sim = self._base_sim()
        per = []
        for sc in self.scenarios:
            sim.set_patterns(sc.patterns)
            run = sim.run(trace=True)  # the flows and volumes price the stored water
            lim = feasibility.calibrate(run, self.info.demand_junctions, self.cfg.feasibility)
            self._limits[sc.name] = lim
            self._base_steps[sc.name] = max(run.n_steps, sim.last_steps)
            self._start[sc.name] = self._today_start(run)
            self._storage[sc.name] = (storage_prices(run, self.cfg.storage, float(min(sim.prices)))
                                      if len(sim.prices) else NO_STORAGE)
            if not trace:
                run = replace(run, trace=None)
            per.append(_scenario_result(sc, run, lim, self._storage[sc.name]))
        res = EvaluationResult("current control", None, tuple(per), self.objective,
                               time.perf_counter() - t0)
        if not trace:
            self._baseline = res
        return res

    def _today_start(self, run) -> tuple[dict[str, float], dict[str, bool]]:
        """Today's control at 00:00 on one day: sensor values and pump statuses."""
        if run.completed and run.pumps_on_start:
            return (dict(zip(self.sensors, run.sensors_start_m)),
                    {p.id: on for p, on in zip(self.info.pumps, run.pumps_on_start)})
        return {}, {p.id: p.initial_status.lower() == "open" for p in self.info.pumps}

    def start_status(self, x: np.ndarray, scenario: DemandScenario) -> dict[str, bool]:
        """The controlled pumps' (and bypasses') status at 00:00 under thresholds ``x``."""
        if scenario.name not in self._start:
            self.baseline()
        return self.space.start_status(x, *self._start[scenario.name], self.info.start_clock_s)

    def evaluate(self, x: np.ndarray | ThresholdSet, trace: bool = False,
                 label: str = "candidate") -> EvaluationResult:
        """Thresholds (a decision vector in metres, or a :class:`ThresholdSet`)."""
        if isinstance(x, ThresholdSet):
            x = self.space.to_vector(x)
        x = np.asarray(x, dtype=float)
        if not self.space.satisfies_c2(x, band=False):  # the band binds what is proposed
            raise ValueError("thresholds violate on_below < off_above (c2)")
        if any(sc.name not in self._limits for sc in self.scenarios):
            self.baseline()
        t0 = time.perf_counter()
        sim = self._rules_sim()
        fu = self.info.flow_units
        sim.set_thresholds([threshold_to_inp(v, fu, tank)
                            for v, tank in zip(x, self.space.coord_is_tank)])
        per = []
        for sc in self.scenarios:
            sim.set_patterns(sc.patterns)
            sim.set_initial_status(self.start_status(x, sc))
            m = self.step_limit(sc)
            run = sim.run(trace=trace, max_steps=m,
                          slow_reason=f", today's control takes {m // STEP_LIMIT} on this day")
            per.append(_scenario_result(sc, run, self._limits[sc.name], self._storage[sc.name]))
        return EvaluationResult(label, tuple(float(v) for v in x), tuple(per), self.objective,
                                time.perf_counter() - t0)

    def step_limit(self, scenario: DemandScenario) -> int:
        """The most hydraulic steps a candidate's day may take on ``scenario``."""
        if scenario.name not in self._base_steps:
            self.baseline()
        return STEP_LIMIT * max(1, self._base_steps[scenario.name])

    def inp_text(self, x: np.ndarray | ThresholdSet | None,
                 scenario: DemandScenario | None = None, form: str | None = None) -> InpText:
        """The INP of exactly what :meth:`evaluate` runs (``None``: the current control),
        as long as the horizon (its days, the tanks carried over).

        ``form`` None gives the standalone INP that EPANET runs alone (what is exported:
        :func:`~wdn_control.formats.inpfile.standalone_form`); ``controls`` the
        evaluator's own, whose periods a :class:`Simulator` enables."""
        sc = scenario or self.scenarios[0]
        if x is None:
            return horizon_text(write_inp(self.cfg, self.info, patterns=sc.patterns), self.info, self.days)
        v = self.space.to_vector(x) if isinstance(x, ThresholdSet) else np.asarray(x, dtype=float)
        return horizon_text(write_inp(self.cfg, self.info, space=self.space, thresholds=self.space.to_set(v),
                                      patterns=sc.patterns, initial_status=self.start_status(v, sc),
                                      form=form or standalone_form(self.space)), self.info, self.days)

    def engine_text(self, x: np.ndarray | ThresholdSet | None,
                    scenario: DemandScenario | None = None) -> InpText:
        """:meth:`inp_text` in the evaluator's own form (the multi-day check runs it)."""
        return self.inp_text(x, scenario, CONTROLS)


def _scenario_result(sc: DemandScenario, run: DayRun, lim: feasibility.Limits,
                     storage: StoragePrices = NO_STORAGE) -> ScenarioResult:
    """A day checked against its limits, with its worst margin, the limits kept and the
    value of the water it leaves the tanks short of."""
    v = feasibility.check(run, lim)
    return ScenarioResult(sc.name, sc.weight, run, v, day_margin(run, lim, v), lim,
                          storage.value(run), storage)
