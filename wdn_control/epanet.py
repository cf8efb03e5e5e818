"""Thin ctypes binding to the EPANET 2.3 library shipped by ``owa-epanet``.

The SWIG wrapper of ``owa-epanet`` raises on warnings it cannot report and copies
array results element by element; the evaluator needs the raw return codes
(warnings 1-6 are feasibility facts) and whole-array reads into numpy buffers, so
it calls the same shared library directly. Constants come from ``epanet.toolkit``
so that they always match the library.
"""

from __future__ import annotations

import ctypes
import os
import threading
from pathlib import Path

import numpy as np
from epanet import toolkit as _tk

LIB_PATH = Path(_tk.__file__).with_name("libepanet2.so")

# EPANET warning codes (epanet2_enums / errors.dat).
WARNINGS = {
    1: "system hydraulically unbalanced",
    2: "system may be hydraulically unstable",
    3: "system disconnected",
    4: "pumps cannot deliver enough flow or head",
    5: "valves cannot deliver enough flow",
    6: "system has negative pressures",
}
NEGATIVE_PRESSURES = 6  # raised when a junction with demand has a head below its elevation

# Constants, re-exported so that callers do not import the SWIG module.
NODECOUNT, LINKCOUNT, TANKCOUNT = _tk.NODECOUNT, _tk.LINKCOUNT, _tk.TANKCOUNT
PATCOUNT, RULECOUNT, CONTROLCOUNT = _tk.PATCOUNT, _tk.RULECOUNT, _tk.CONTROLCOUNT
ELEVATION, PRESSURE, HEAD, DEMAND, BASEDEMAND = (
    _tk.ELEVATION, _tk.PRESSURE, _tk.HEAD, _tk.DEMAND, _tk.BASEDEMAND)
MINLEVEL, MAXLEVEL, TANKLEVEL, TANKVOLUME = _tk.MINLEVEL, _tk.MAXLEVEL, _tk.TANKLEVEL, _tk.TANKVOLUME
FLOW, STATUS, ENERGY, PUMP_STATE = _tk.FLOW, _tk.STATUS, _tk.ENERGY, _tk.PUMP_STATE
INITSTATUS, INITSETTING = _tk.INITSTATUS, _tk.INITSETTING
LOWLEVEL, HILEVEL = _tk.LOWLEVEL, _tk.HILEVEL
DURATION, HYDSTEP, PATTERNSTEP, PATTERNSTART = (
    _tk.DURATION, _tk.HYDSTEP, _tk.PATTERNSTEP, _tk.PATTERNSTART)
RULESTEP, REPORTSTEP, STARTTIME, QUALSTEP = _tk.RULESTEP, _tk.REPORTSTEP, _tk.STARTTIME, _tk.QUALSTEP
JUNCTION, RESERVOIR, TANK, PUMP = _tk.JUNCTION, _tk.RESERVOIR, _tk.TANK, _tk.PUMP
GLOBALPRICE, GLOBALPATTERN, DEMANDCHARGE = (
    _tk.GLOBALPRICE, _tk.GLOBALPATTERN, _tk.DEMANDCHARGE)
PRESS_UNITS, SP_GRAVITY = _tk.PRESS_UNITS, _tk.SP_GRAVITY
# EN_PRESS_UNITS' values, and EN_getflowunits' codes, by EPANET's names
PRESSURE_UNITS = {_tk.PSI: "PSI", _tk.KPA: "KPA", _tk.METERS: "METERS", _tk.BAR: "BAR", _tk.FEET: "FEET"}
FLOW_UNITS = {_tk.CFS: "CFS", _tk.GPM: "GPM", _tk.MGD: "MGD", _tk.IMGD: "IMGD", _tk.AFD: "AFD",
              _tk.LPS: "LPS", _tk.LPM: "LPM", _tk.MLD: "MLD", _tk.CMH: "CMH", _tk.CMD: "CMD"}


class EpanetError(RuntimeError):
    """An EPANET call returned an error code (> 100)."""

    def __init__(self, code: int, message: str) -> None:
        self.code = code
        super().__init__(f"EPANET error {code}: {message}")


def _load() -> ctypes.CDLL:
    lib = ctypes.CDLL(os.fspath(LIB_PATH))
    p, i, d, c = ctypes.c_void_p, ctypes.c_int, ctypes.c_double, ctypes.c_char_p
    pi, pd, pl = ctypes.POINTER(i), ctypes.POINTER(d), ctypes.POINTER(ctypes.c_long)
    sig = {
        "EN_createproject": [ctypes.POINTER(p)],
        "EN_deleteproject": [p],
        "EN_open": [p, c, c, c],
        "EN_close": [p],
        "EN_geterror": [i, c, i],
        "EN_getcount": [p, i, pi],
        "EN_getnodeindex": [p, c, pi],
        "EN_getlinkindex": [p, c, pi],
        "EN_getnodeid": [p, i, c],
        "EN_getlinkid": [p, i, c],
        "EN_getnodetype": [p, i, pi],
        "EN_getlinktype": [p, i, pi],
        "EN_getnodevalue": [p, i, i, pd],
        "EN_getlinkvalue": [p, i, i, pd],
        "EN_setlinkvalue": [p, i, i, d],
        "EN_getnodevalues": [p, i, p],  # an address: callers pass numpy buffers' .ctypes.data
        "EN_getlinkvalues": [p, i, p],
        "EN_gettimeparam": [p, i, pl],
        "EN_getoption": [p, i, pd],
        "EN_getflowunits": [p, pi],
        "EN_settimeparam": [p, i, ctypes.c_long],
        "EN_getpatternindex": [p, c, pi],
        "EN_getpatternlen": [p, i, pi],
        "EN_setpattern": [p, i, pd, i],
        "EN_getpatternvalue": [p, i, i, pd],
        "EN_getpatternid": [p, i, c],
        "EN_getruleID": [p, i, c],
        "EN_getrule": [p, i, pi, pi, pi, pd],
        "EN_setpremisevalue": [p, i, i, d],
        "EN_getcontrol": [p, i, pi, pi, pd, pi, pd],
        "EN_setcontrol": [p, i, i, i, d, i, d],
        "EN_openH": [p],
        "EN_initH": [p, i],
        "EN_runH": [p, pl],
        "EN_nextH": [p, pl],
        "EN_closeH": [p],
        "EN_solveH": [p],
    }
    for name, args in sig.items():
        fn = getattr(lib, name)
        fn.argtypes = args
        fn.restype = ctypes.c_int
    return lib


_LIB = _load()

# EPANET's projects run side by side in threads, but its INP reader does not: two
# EN_open at once in one process fail now and then ("Error 213: invalid option value
# Duration" on a valid file; tests/test_simulator_threads.py). Opening and closing take
# this lock; the runs do not. Re-entrant: a project freed by the garbage collector
# inside the locked section closes in the same thread.
_OPEN = threading.RLock()


def error_text(code: int) -> str:
    """EPANET's own message for an error or warning code."""
    buf = ctypes.create_string_buffer(256)
    _LIB.EN_geterror(code, buf, 255)
    return buf.value.decode(errors="replace") or WARNINGS.get(code, f"code {code}")


class Project:
    """One EPANET project opened from an INP file and kept open for many runs.

    Parameters
    ----------
    inp : path to the INP file (EPANET reads it once).
    report : where EPANET writes its messages; discarded when not given.
    """

    def __init__(self, inp: str | os.PathLike[str],
                 report: str | os.PathLike[str] | None = None) -> None:
        self._h, self._hyd_open = ctypes.c_void_p(), False
        rpt = os.fsencode(report) if report is not None else os.fsencode(os.devnull)
        with _OPEN:
            self._check(_LIB.EN_createproject(ctypes.byref(self._h)))
            code = _LIB.EN_open(self._h, os.fsencode(inp), rpt, b"")
            if code > 100:
                msg = error_text(code)
                h, self._h = self._h, None  # as in close(): never freed twice
                _LIB.EN_close(h)  # flushes the report, where EPANET names the lines
                _LIB.EN_deleteproject(h)
        if code > 100:
            raise EpanetError(code, msg)
        self._i = ctypes.c_int()
        self._d = ctypes.c_double()
        self._l = ctypes.c_long()

    # -- plumbing -----------------------------------------------------------------
    @staticmethod
    def _check(code: int) -> int:
        if code > 100:
            raise EpanetError(code, error_text(code))
        return code

    def close(self) -> None:
        """Release the project (idempotent, also when an interrupt lands inside it)."""
        # the handle is taken before it is freed: a KeyboardInterrupt (a second SIGTERM)
        # between the calls below leaks the project at worst, and a later close() or
        # __del__ never frees it a second time (glibc aborts the process: "double free")
        h, self._h = self._h, None
        if h:
            with _OPEN:
                if self._hyd_open:
                    self._hyd_open = False
                    _LIB.EN_closeH(h)
                _LIB.EN_close(h)
                _LIB.EN_deleteproject(h)

    def __del__(self) -> None:  # pragma: no cover - interpreter shutdown order
        try:
            self.close()
        except Exception:
            pass

    # -- queries --------------------------------------------------------------------
    def count(self, what: int) -> int:
        self._check(_LIB.EN_getcount(self._h, what, ctypes.byref(self._i)))
        return self._i.value

    def node_index(self, node_id: str) -> int:
        self._check(_LIB.EN_getnodeindex(self._h, node_id.encode(), ctypes.byref(self._i)))
        return self._i.value

    def link_index(self, link_id: str) -> int:
        self._check(_LIB.EN_getlinkindex(self._h, link_id.encode(), ctypes.byref(self._i)))
        return self._i.value

    def node_value(self, index: int, prop: int) -> float:
        self._check(_LIB.EN_getnodevalue(self._h, index, prop, ctypes.byref(self._d)))
        return self._d.value

    def link_value(self, index: int, prop: int) -> float:
        self._check(_LIB.EN_getlinkvalue(self._h, index, prop, ctypes.byref(self._d)))
        return self._d.value

    def link_type(self, index: int) -> int:
        self._check(_LIB.EN_getlinktype(self._h, index, ctypes.byref(self._i)))
        return self._i.value

    def set_link_value(self, index: int, prop: int, value: float) -> None:
        self._check(_LIB.EN_setlinkvalue(self._h, index, prop, float(value)))

    def option(self, what: int) -> float:
        self._check(_LIB.EN_getoption(self._h, what, ctypes.byref(self._d)))
        return self._d.value

    def flow_units(self) -> str:
        """The INP's flow units, by EPANET's name (``GPM``, ``LPS``...)."""
        self._check(_LIB.EN_getflowunits(self._h, ctypes.byref(self._i)))
        return FLOW_UNITS.get(self._i.value, str(self._i.value))

    def pressure_units(self) -> str:
        """The unit EPANET reads and reports pressures in (``PSI``, ``METERS``, ``KPA``...)."""
        code = int(self.option(PRESS_UNITS))
        return PRESSURE_UNITS.get(code, str(code))

    def time_param(self, what: int) -> int:
        self._check(_LIB.EN_gettimeparam(self._h, what, ctypes.byref(self._l)))
        return int(self._l.value)

    def pattern_index(self, pattern_id: str) -> int:
        self._check(_LIB.EN_getpatternindex(self._h, pattern_id.encode(), ctypes.byref(self._i)))
        return self._i.value

    def pattern_len(self, index: int) -> int:
        self._check(_LIB.EN_getpatternlen(self._h, index, ctypes.byref(self._i)))
        return self._i.value

    def set_pattern(self, index: int, values: np.ndarray) -> None:
        arr = np.ascontiguousarray(values, dtype=np.float64)
        self._check(_LIB.EN_setpattern(
            self._h, index, arr.ctypes.data_as(ctypes.POINTER(ctypes.c_double)), len(arr)))

    def pattern_values(self, index: int) -> np.ndarray:
        """Multipliers of a pattern (1-based index)."""
        n = self.pattern_len(index)
        out = np.empty(n)
        for k in range(n):
            self._check(_LIB.EN_getpatternvalue(self._h, index, k + 1, ctypes.byref(self._d)))
            out[k] = self._d.value
        return out

    def pattern_id(self, index: int) -> str:
        buf = ctypes.create_string_buffer(64)
        self._check(_LIB.EN_getpatternid(self._h, index, buf))
        return buf.value.decode()

    def rule_id(self, index: int) -> str:
        buf = ctypes.create_string_buffer(64)
        self._check(_LIB.EN_getruleID(self._h, index, buf))
        return buf.value.decode()

    def set_premise_value(self, rule: int, premise: int, value: float) -> None:
        self._check(_LIB.EN_setpremisevalue(self._h, rule, premise, float(value)))

    def control(self, index: int) -> tuple[int, int, float, int, float]:
        """A simple control (1-based): ``(type, link, setting, node, level)``; the level
        in the INP's units (pressure at a junction, level above the bottom at a tank)."""
        t, lk, nd = ctypes.c_int(), ctypes.c_int(), ctypes.c_int()
        st, lv = ctypes.c_double(), ctypes.c_double()
        self._check(_LIB.EN_getcontrol(self._h, index, ctypes.byref(t), ctypes.byref(lk),
                                       ctypes.byref(st), ctypes.byref(nd), ctypes.byref(lv)))
        return t.value, lk.value, st.value, nd.value, lv.value

    def set_control(self, index: int, kind: int, link: int, setting: float, node: int,
                    level: float) -> None:
        self._check(_LIB.EN_setcontrol(self._h, index, kind, link, float(setting), node,
                                       float(level)))

    def set_time_param(self, what: int, value: int) -> None:
        self._check(_LIB.EN_settimeparam(self._h, what, int(value)))

    # -- hydraulics -------------------------------------------------------------------
    def open_hydraulics(self) -> None:
        if not self._hyd_open:
            self._check(_LIB.EN_openH(self._h))
            self._hyd_open = True

    def init_hydraulics(self) -> None:
        """Start a run with flows re-initialised (flag 10), so that a run never depends on
        the one before it: the same thresholds give the same numbers in any order."""
        self._check(_LIB.EN_initH(self._h, 10))

    def run_hydraulics(self) -> tuple[int, int]:
        """Solve at the current time; return ``(time_s, code)`` (code 0 or a warning)."""
        code = _LIB.EN_runH(self._h, ctypes.byref(self._l))
        self._check(code)
        return int(self._l.value), code

    def next_hydraulics(self) -> tuple[int, int]:
        """Advance; return ``(step_s, code)``; a step of 0 ends the run."""
        code = _LIB.EN_nextH(self._h, ctypes.byref(self._l))
        self._check(code)
        return int(self._l.value), code
