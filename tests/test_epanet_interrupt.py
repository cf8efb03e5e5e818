"""An EPANET project closed while an interrupt lands inside ``close()``: a second SIGTERM
to a night raises KeyboardInterrupt wherever its main thread is, and a close cut short
must not leave a handle that a later ``close()`` or ``__del__`` frees again (glibc
aborts the process, "double free or corruption", exit -6 instead of the night's 130).

The interrupt is put at every line of ``close()`` in turn with a trace function, in a
process of its own, since a double free aborts the interpreter that makes it.
"""

from __future__ import annotations

import subprocess
import sys

from conftest import NET3_INP

SCRIPT = '''
import sys
from wdn_control import epanet

code = epanet.Project.close.__code__


def interrupted_close(inp, k):
    p = epanet.Project(inp)
    p.open_hydraulics()
    seen = 0

    def tracer(frame, event, arg):
        nonlocal seen
        if frame.f_code is not code:
            return None
        if event == "line":
            seen += 1
            if seen == k:
                raise KeyboardInterrupt
        return tracer

    landed = False
    sys.settrace(tracer)
    try:
        p.close()
    except KeyboardInterrupt:
        landed = True
    finally:
        sys.settrace(None)
    p.close()  # as the night's own close in a finally
    del p  # and __del__
    return landed


print(sum(interrupted_close(sys.argv[1], k) for k in range(1, 20)), flush=True)
'''


def test_a_close_interrupted_at_any_line_never_frees_the_project_twice():
    r = subprocess.run([sys.executable, "-c", SCRIPT, str(NET3_INP)], capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0, (r.returncode, r.stderr)
    assert "double free" not in r.stderr
    assert int(r.stdout.strip()) >= 3  # the interrupt landed at each of close()'s lines
