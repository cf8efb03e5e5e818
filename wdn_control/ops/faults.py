"""Named phase boundaries where a fault test can kill the process for real.

The nightly job calls :func:`fault` at each boundary of its work (a batch inside its
transaction, after its commit, the publication's steps). Nothing happens unless the
environment variable ``WDN_FAULT`` names that phase: ``WDN_FAULT=deployed`` SIGKILLs the
process the first time it reaches ``deployed``, ``WDN_FAULT=evaluations@3`` the third
time, ``@*`` every time. A SIGKILL cannot be caught, so what survives it is what the store and the outbox
hold -- exactly the operator's worst night.
"""

from __future__ import annotations

import os
import signal
from collections import Counter

PHASES = (
    "start",            # the lock taken, the store opened and recovered
    "evaluations",      # a batch's rows inserted, its transaction not yet committed
    "batch-committed",  # a batch committed, not yet told to the optimizer
    "publishing",       # the publication's folder name recorded as pending
    "publish-files",    # run.json and the exports written under the temporary name
    "published",        # the night's folder renamed into place
    "deployed",         # the run finished and its deployment row committed
    "latest",           # latest repointed
    "worker",           # a worker process about to evaluate (kills the worker)
    "rollback",         # a rollback's target chosen and checked, its row not yet written
)
# rollback passes "rollback", then "deployed" (its row and pending mark committed), then
# "latest" (latest repointed, the mark not yet cleared): a retry ends one step back.

_seen: Counter[str] = Counter()


def fault(phase: str) -> None:
    """SIGKILL this process if ``WDN_FAULT`` asks for ``phase`` (at this passage)."""
    want = os.environ.get("WDN_FAULT")
    if not want:
        return
    name, _, nth = want.partition("@")
    if name != phase:
        return
    _seen[phase] += 1
    if nth == "*" or _seen[phase] == int(nth or 1):
        os.kill(os.getpid(), signal.SIGKILL)
