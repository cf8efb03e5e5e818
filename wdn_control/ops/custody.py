"""The store and the outbox read against each other when a command starts.

The store says what is deployed; the outbox holds what was published and ``latest``.
Where they disagree, a command says what it found and does only what loses nothing:

- **No store, but the outbox holds nights** (the store deleted, or ``[nightly] store``
  mistyped): refused. An empty store would run the same night again, publish
  ``<night>-2``, repoint ``latest`` and forget the deployment chain and the deployed
  baseline. ``nightly --once --fresh-store`` starts over on purpose.
- **``latest`` is a real folder or file** (copied over the link): moved aside whole to
  ``latest.replaced-<UTC time>`` and the link made again to the store's deployment.
- **``latest`` differs from the store's deployment** (a kill between the deployment row
  and the link, a hand edit): repointed, and said.
- **The deployed run's folder is gone** (``latest`` dangles): nothing can rebuild it;
  said plainly by every command, which states only what it did.
"""

from __future__ import annotations

import logging
from pathlib import Path

from wdn_control.ops.publish import (
    Latest,
    latest_of,
    move_latest_aside,
    published_nights,
    repoint_latest,
)
from wdn_control.ops.store import NoStoreError, Store, StoreError

log = logging.getLogger("wdn_control.ops.custody")

FRESH_STORE = "--fresh-store"


def outbox_holds(outbox: Path) -> str | None:
    """What the outbox holds of earlier nights, in words (``latest`` and the night
    folders' ``run.json``: which run of which site), or None when it holds none."""
    nights = published_nights(outbox)
    latest = latest_of(outbox)
    if not nights and latest.kind == "missing":
        return None
    by_folder = {p.folder.resolve(): p for p in nights}
    parts = []
    if latest.kind in ("link", "dangling"):
        pub = by_folder.get(latest.target) if latest.target is not None else None
        who = ""
        if pub is not None and pub.run_id is not None:
            who = f", run {pub.run_id}" + (f" of site {pub.site!r}" if pub.site else "")
        gone = "" if latest.kind == "link" else ", a folder that no longer exists"
        parts.append(f"latest -> {latest.target.name if latest.target else '?'}{who}{gone}")
    elif latest.kind != "missing":
        parts.append(f"latest, a real {latest.kind}")
    if nights:
        sites = sorted({p.site for p in nights if p.site})
        names = [p.folder.name for p in nights]
        span = names[0] if len(names) == 1 else f"{names[0]} ... {names[-1]}"
        parts.append(f"{len(nights)} night folder{'s' if len(nights) > 1 else ''} ({span})"
                     + (f" of site{'s' if len(sites) > 1 else ''} {', '.join(map(repr, sites))}" if sites else ""))
    deployed = latest.kind != "missing" or any(p.gate_passed for p in nights)
    return f"{'deployed' if deployed else 'published'} nights ({'; '.join(parts)})"


def missing_store(store: Path, outbox: Path) -> str | None:
    """The refusal of a missing store whose outbox holds nights; None: no such outbox."""
    held = outbox_holds(outbox)
    if held is None:
        return None
    return (f"the outbox {outbox} holds {held} but the store {store} does not exist: restore it, or "
            f"point [nightly] store at it; to start over on purpose (a new, empty store: the runs, the "
            f"evaluations and the deployment chain start again, tonight against the network's own "
            f"control), run 'wdn-control nightly --once {FRESH_STORE}' (or move the outbox aside); "
            "nothing was changed")


def writer_store(store: Path, site: str, outbox: Path, *, create: bool = False,
                 fresh_store: bool = False) -> Store:
    """The store a writing command opens (nightly creates it, deploy and rollback do
    not), exclusively; a missing store is refused while the outbox holds nights, unless
    ``fresh_store`` starts over on purpose.

    Raises
    ------
    StoreError
        the store is missing (and the outbox holds nights, or ``create`` is False), or
        ``fresh_store`` asks for a new store where one exists; or as :class:`Store`.
    """
    store = Path(store)
    if store.exists() or store.is_symlink():
        if fresh_store:
            raise StoreError(f"{FRESH_STORE}: a store exists at {store}; it is not replaced (move it aside "
                             f"yourself to start over, or run without {FRESH_STORE}); nothing was changed")
        return Store(store, site, create=create, exclusive=True)
    refusal = missing_store(store, outbox)
    if refusal is not None and not (create and fresh_store):
        raise (StoreError if create else NoStoreError)(refusal)
    st = Store(store, site, create=create, exclusive=True)
    if refusal is not None:
        note = (f"a new, empty store was created at {store} on purpose ({FRESH_STORE}), although "
                + refusal.split(" but the store", 1)[0])
        log.warning("%s", note)
        st.notes.append(note)
    return st


def reader_store(store: Path, site: str, outbox: Path) -> Store:
    """The store a read command opens (read-only, never created); a missing one says
    what the outbox holds."""
    try:
        return Store(store, site, read_only=True)
    except NoStoreError as exc:
        refusal = missing_store(Path(store), outbox)
        raise NoStoreError(refusal) if refusal is not None else exc from None


def mend_latest(store: Store, site: str, outbox: Path) -> list[str]:
    """``latest`` made the store's deployment, as far as that loses nothing; returns what
    was done or found, each a sentence. Call it holding the site's lock.

    A real folder or file named ``latest`` is moved aside (:func:`move_latest_aside`); a
    link that differs from the deployment in force is repointed; a deployment whose
    folder is gone leaves ``latest`` as it is, and says so."""
    latest = latest_of(outbox)
    moved = ""
    if latest.kind in ("folder", "file"):
        aside = move_latest_aside(outbox)
        moved = f"{latest.path} was a real {latest.kind}, not the link: moved aside whole to {aside}"
    cur = store.current(site)
    if cur is None:
        return [f"{moved}; the store has no deployment, so latest was not made again"] if moved else []
    target = Path(cur.folder)
    if not target.is_dir():
        found = (f"the deployment in force, run {cur.run_id}, has lost its published folder {target}: "
                 f"{dangling(store, site, latest_of(outbox), target)}; latest was left as it is")
        return [moved, found] if moved else [found]
    now = latest_of(outbox)
    if now.kind != "link" or now.target != target.resolve():
        repoint_latest(outbox, target)
        made = f"latest made again as the link to {target}" if moved else f"latest repointed to {target}"
        why = (f"{made}, the store's deployment in force (run {cur.run_id})"
               + ("" if moved else f"; it was: {latest.describe()}"))
        return [f"{moved}; {why}"] if moved else [why]
    return [moved] if moved else []


def dangling(store: Store, site: str, latest: Latest, target: Path) -> str:
    """The plain words for a deployment whose folder is gone, and the ways out that
    exist for this store."""
    where = ("latest dangles (it points at that folder)"
             if latest.kind == "dangling" and latest.target == target.resolve() else latest.describe())
    back = ("; or roll back to the deployment before it (wdn-control rollback)"
            if len(store.chain(site)) > 1 else "")
    return (f"{where}; its rules are still in the store: restore the folder from a backup{back}; "
            "a night that passes the gate points latest at its own new folder")


def latest_words(store: Store, site: str, outbox: Path, repointed: Path | None = None) -> str:
    """What ``latest`` is after a command, in one sentence: repointed by it (``repointed``),
    or unchanged -- and where it points, and whether that folder is there."""
    latest = latest_of(outbox)
    if repointed is not None and latest.kind == "link" and latest.target == repointed.resolve():
        return f"latest repointed to {repointed}"
    cur = store.current(site)
    if cur is not None and not Path(cur.folder).is_dir():
        return (f"latest unchanged: the deployment in force, run {cur.run_id}, has lost its published folder "
                f"{cur.folder}; {dangling(store, site, latest, Path(cur.folder))}")
    if latest.kind == "dangling":
        return f"latest unchanged: {latest.describe()}"
    if latest.kind == "link":
        run = f", run {cur.run_id}" if cur is not None and Path(cur.folder).resolve() == latest.target else ""
        return f"latest unchanged (-> {latest.target}{run})"
    return f"latest unchanged ({latest.describe()})"


def latest_problem(store: Store, site: str, outbox: Path) -> str | None:
    """Where ``latest`` is not the link to the store's deployment in force, what it is
    instead (a read command's warning; nothing is changed); None: it is."""
    latest = latest_of(outbox)
    cur = store.current(site)
    if cur is None:
        return None if latest.kind == "missing" else (
            f"the store has no deployment, yet {latest.describe()}")
    target = Path(cur.folder)
    if not target.is_dir():
        return (f"the deployment in force, run {cur.run_id}, has lost its published folder {target}; "
                f"{dangling(store, site, latest, target)}")
    if latest.kind == "link" and latest.target == target.resolve():
        return None
    return (f"{latest.describe()}, not the deployment in force (run {cur.run_id}, {target}); the next "
            "nightly, deploy or rollback makes it so")
