"""``python -m wdn_control ...`` as a real process of its own, forked from one that has
already imported the CLI's heavy dependencies (WNTR and what it pulls in, scikit-learn,
plotly), so that a test does not pay their import (1.5–3 s) for every command it runs.

The child is a whole process: its own pid, its own file descriptors 0, 1 and 2 (pipes
the test reads, or its files), its environment and working folder as given, the signal
dispositions of a fresh interpreter, and the interpreter's normal shutdown (atexit,
the multiprocessing and executor finalizers) when the command returns. A signal sent to
it, a ``SIGKILL`` injected by ``WDN_FAULT``, its exit code: all as with ``subprocess``.
Only the imports are shared, and of this project's modules only the layers below the
CLI, none of which reads the environment, the working folder or ``sys.argv`` at import
(``wdn_control.cli`` makes its consoles at import, from ``COLUMNS`` and the terminal:
the child imports it, after its environment is set, and the server refuses to start if
a preload pulled it in). One per-process cache is filled before the fork, as a
long-running service has it after its first night: plotly.js compressed for the report.

What an interpreter reads at its start or at a preloaded module's import (``PYTHON*``,
the locale, thread counts) is the server's: a command whose environment differs in it is
forked from a server started with that environment (one per such environment; an
in-process Dask cluster, for one, sets ``OMP_NUM_THREADS`` and ``PYTHONHASHSEED`` in the
test process's own environment). Dask is not preloaded, so its settings are the
child's. A command runs as a plain subprocess with a ``preexec_fn``, ``fork=False``, or
``WDN_FORK=0`` for the whole run; ``file_size_limit=`` (``ulimit -f``, SIGXFSZ ignored so
that a write past it fails with EFBIG) is set in the forked child itself.

Use :func:`run` and :class:`Popen` like their ``subprocess`` namesakes, with the CLI's
arguments only (no ``sys.executable -m wdn_control``), or with ``code=`` a script run as
``python -c code args...`` runs it.

The server freezes its heap before it forks (``gc.freeze``): the preloaded modules'
objects are then never scanned by a child's collections, whose writes to them would
otherwise copy the server's memory into the child page by page (0.3-0.5 s of every
command).
"""

from __future__ import annotations

import atexit
import os
import pickle
import select
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

PIPE, STDOUT, DEVNULL = subprocess.PIPE, subprocess.STDOUT, subprocess.DEVNULL

# read at interpreter start or at a preloaded module's import: a child whose environment
# differs in one of them runs as a plain subprocess
_START_KEYS = ("PYTHON", "LANG", "LC_", "OMP_", "OPENBLAS_", "MKL_", "MPL")

_SERVER = r'''
import os, pickle, signal, socket, struct, sys, threading

def _recv(conn, n):
    b = b""
    while len(b) < n:
        part = conn.recv(n - len(b))
        if not part:
            raise EOFError
        b += part
    return b

def _reap(pid, conn):
    _, status = os.waitpid(pid, 0)
    try:
        conn.sendall(struct.pack("!i", os.waitstatus_to_exitcode(status)))
    except OSError:
        pass
    conn.close()

def _file_size_limit(nbytes):
    import resource
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # writes past it fail with EFBIG instead
    resource.setrlimit(resource.RLIMIT_FSIZE, (nbytes, nbytes))

def _orphaned():
    while os.read(0, 1024):  # the test process gone (its end of the pipe closed): so is this
        pass
    os._exit(0)

def serve(path):
    import importlib
    for m in sys.argv[2:]:
        name, _, warm = m.partition(":")
        try:
            mod = importlib.import_module(name)
        except ImportError:  # a preload only saves time: a module gone is imported by the child
            continue
        if warm:  # a per-process cache, filled as a long-running process has it
            getattr(mod, warm)()
    if any(m.startswith("wdn_control.cli") for m in sys.modules):
        sys.exit("the preload imported wdn_control.cli, whose consoles read the environment")
    import gc
    gc.collect()
    gc.freeze()  # what the children share is never collected by them (copy-on-write)
    srv = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    srv.bind(path)
    srv.listen(64)
    threading.Thread(target=_orphaned, daemon=True).start()
    os.write(1, b"ready\n")
    while True:
        conn, _ = srv.accept()
        n, = struct.unpack("!I", _recv(conn, 4))
        msg, fds, _, _ = socket.recv_fds(conn, n, 3)
        while len(msg) < n:
            msg += _recv(conn, n - len(msg))
        pid = os.fork()
        if pid == 0:
            srv.close()
            conn.close()
            for i, fd in enumerate(fds):
                os.dup2(fd, i)
                os.close(fd)
            return pickle.loads(msg)
        for fd in fds:
            os.close(fd)
        conn.sendall(struct.pack("!i", pid))
        threading.Thread(target=_reap, args=(pid, conn), daemon=True).start()

def child(req):
    if req["new_session"]:
        os.setsid()
    os.environ.clear()
    os.environ.update(req["env"])
    os.chdir(req["cwd"])
    import tempfile
    tempfile.tempdir = None
    # fresh standard streams on the new 0, 1 and 2, buffered as a new interpreter's
    enc, err = sys.stdout.encoding, sys.stdout.errors
    sys.stdin = sys.__stdin__ = open(0, "r", closefd=False, encoding=enc, errors=err)
    sys.stdout = sys.__stdout__ = open(1, "w", closefd=False, encoding=enc, errors=err)
    sys.stderr = sys.__stderr__ = open(2, "w", buffering=1, closefd=False, encoding=enc,
                                       errors="backslashreplace")
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    if req["fsize"] is not None:
        _file_size_limit(req["fsize"])
    if req["code"] is None:
        sys.path[0] = os.getcwd()  # as "python -m" has it
        sys.argv = ["-m", *req["args"]]
    else:
        sys.path[0] = ""  # as "python -c" has it
        sys.argv = ["-c", *req["args"]]
    return req["code"]

_code = child(serve(sys.argv[1]))
del child, serve
if _code is None:
    import runpy
    runpy.run_module("wdn_control", run_name="__main__", alter_sys=True)
else:  # a module __main__ of its own, as "python -c" runs its code in
    import types
    _main = types.ModuleType("__main__")
    sys.modules["__main__"] = _main
    exec(compile(_code, "<string>", "exec"), _main.__dict__)
'''

_PRELOAD = ("numpy", "pandas", "scipy.stats", "scipy.optimize", "sklearn.ensemble", "sklearn.svm",
            "sklearn.cluster", "sklearn.pipeline", "sklearn.preprocessing", "wntr", "epanet.toolkit",
            "typer", "typer._adapters", "rich.console", "plotly.offline",
            "apscheduler.schedulers.blocking", "apscheduler.triggers.cron", "apscheduler.triggers.interval",
            "apscheduler.executors.pool", "tomllib", "sqlite3",
            # this project's layers below the CLI (which makes its consoles at import, from
            # the environment): none of them reads the environment, cwd or argv at import
            "wdn_control.model.site", "wdn_control.onboard.init", "wdn_control.ops.jobs",
            "wdn_control.ops.nightly", "wdn_control.ops.service", "wdn_control.ops.fleet",
            "wdn_control.ops.exports", "wdn_control.report",
            # plotly.js compressed (0.15 s), as a report after a service's first has it
            "wdn_control.report.html:plotly_gz_b64", "wdn_control.report.html:_template")


class _Server:
    """The process the children are forked from: one per test process and start
    environment, started on the first command that has it."""

    def __init__(self, env: dict[str, str]) -> None:
        self.folder = tempfile.mkdtemp(prefix="wdn-forkcli-")
        self.path = str(Path(self.folder) / "s")
        env = {**env}
        self.proc = subprocess.Popen([sys.executable, "-c", _SERVER, self.path, *_PRELOAD],
                                     stdin=PIPE, stdout=PIPE, env=env, cwd=self.folder)
        line = self.proc.stdout.readline()
        if line.strip() != b"ready":
            raise RuntimeError(f"the fork server did not start ({line!r})")
        atexit.register(self.close)

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        for p in Path(self.folder).glob("*"):
            p.unlink()
        os.rmdir(self.folder)


_servers: dict[tuple[tuple[str, str], ...], _Server] = {}  # by what an interpreter reads at start
_lock = threading.Lock()


def _start_env(env: dict[str, str]) -> tuple[tuple[str, str], ...]:
    return tuple(sorted((k, v) for k, v in env.items() if k.startswith(_START_KEYS)))


def _server_for(env: dict[str, str]) -> _Server | None:
    if os.environ.get("WDN_FORK", "1") == "0" or not hasattr(os, "fork"):
        return None
    key = _start_env(env)
    with _lock:
        server = _servers.get(key)
        if server is None or server.proc.poll() is not None:
            server = _servers[key] = _Server(env)
        return server


class Popen:
    """``subprocess.Popen([sys.executable, "-m", "wdn_control", *args], ...)``, forked
    from the server where it can be (see the module's docstring)."""

    def __init__(self, args: list[str], *, stdin: Any = None, stdout: Any = None, stderr: Any = None,
                 text: bool = False, env: dict[str, str] | None = None, cwd: str | Path | None = None,
                 start_new_session: bool = False, preexec_fn: Any = None, fork: bool = True,
                 code: str | None = None, file_size_limit: int | None = None) -> None:
        self.args = ([sys.executable, "-m", "wdn_control"] if code is None
                     else [sys.executable, "-c", code]) + list(map(str, args))
        env = dict(os.environ if env is None else env)
        # a preexec_fn (a closure of the test's) cannot be sent to the server: plain
        server = _server_for(env) if fork and preexec_fn is None else None
        self._plain: subprocess.Popen | None = None
        self._rc: int | None = None
        if server is None:
            if file_size_limit is not None:
                if preexec_fn is not None:
                    raise ValueError("give file_size_limit or preexec_fn, not both")
                preexec_fn = _limit_file_size(file_size_limit)
            self._plain = subprocess.Popen(self.args, stdin=stdin, stdout=stdout, stderr=stderr,
                                           text=text, env=env, cwd=cwd, start_new_session=start_new_session,
                                           preexec_fn=preexec_fn)
            self.pid, self.stdout, self.stderr = self._plain.pid, self._plain.stdout, self._plain.stderr
            return
        mine: list[int] = []  # the child's ends, closed here once it has them
        fds = []
        for i, want in enumerate((stdin, stdout, stderr)):
            fds.append(self._fd(i, want, mine, fds))
        self.text = text
        self.stdout = self._reader(self._out_r) if stdout == PIPE else None
        self.stderr = self._reader(self._err_r) if stderr == PIPE else None
        req = pickle.dumps(dict(args=list(map(str, args)), env=env, cwd=str(cwd or os.getcwd()),
                                new_session=start_new_session, code=code, fsize=file_size_limit))
        self._conn = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self._conn.connect(server.path)
        self._conn.sendall(struct.pack("!I", len(req)))
        socket.send_fds(self._conn, [req], fds)
        for fd in mine:
            os.close(fd)
        self.pid = struct.unpack("!i", self._recv(4))[0]
        self._rc: int | None = None
        self._readers: list[threading.Thread] = []
        self._got: dict[str, Any] = {}  # what each pipe gave: str when text, else bytes

    # -- the child's file descriptors -------------------------------------------------------
    _out_r = _err_r = -1

    def _fd(self, i: int, want: Any, mine: list[int], so_far: list[int]) -> int:
        if want == PIPE:
            if i == 0:
                raise ValueError("stdin=PIPE is not supported: pass input through a file")
            r, w = os.pipe()
            if i == 1:
                self._out_r = r
            else:
                self._err_r = r
            mine.append(w)
            return w
        if want == STDOUT and i == 2:
            return so_far[1]
        if want is None or want == DEVNULL:
            fd = os.open(os.devnull, os.O_RDWR) if (want == DEVNULL or i == 0) else os.dup(i)
            mine.append(fd)
            return fd
        return want if isinstance(want, int) else want.fileno()

    def _reader(self, fd: int):
        return os.fdopen(fd, "r") if self.text else os.fdopen(fd, "rb")

    # -- the subprocess.Popen interface ------------------------------------------------------
    @property
    def returncode(self) -> int | None:
        return self._plain.returncode if self._plain is not None else self._rc

    def _recv(self, n: int) -> bytes:
        b = b""
        while len(b) < n:
            part = self._conn.recv(n - len(b))
            if not part:
                raise RuntimeError("the fork server is gone")
            b += part
        return b

    def poll(self) -> int | None:
        if self._plain is not None:
            return self._plain.poll()
        if self._rc is None and select.select([self._conn], [], [], 0)[0]:
            self._rc = struct.unpack("!i", self._recv(4))[0]
            self._conn.close()
        return self._rc

    def wait(self, timeout: float | None = None) -> int:
        if self._plain is not None:
            return self._plain.wait(timeout)
        if self._rc is None:
            if not select.select([self._conn], [], [], timeout)[0]:
                raise subprocess.TimeoutExpired(self.args, timeout)
            self.poll()
        assert self._rc is not None
        return self._rc

    def communicate(self, input: Any = None, timeout: float | None = None) -> tuple[Any, Any]:
        if self._plain is not None:
            return self._plain.communicate(input, timeout)
        if input is not None:
            raise ValueError("input is not supported")
        if not self._readers:
            for name, f in (("out", self.stdout), ("err", self.stderr)):
                if f is not None:
                    t = threading.Thread(target=self._drain, args=(name, f), daemon=True)
                    t.start()
                    self._readers.append(t)
        end = None if timeout is None else time.monotonic() + timeout
        for t in self._readers:
            t.join(None if end is None else max(0.0, end - time.monotonic()))
            if t.is_alive():
                raise subprocess.TimeoutExpired(self.args, timeout)
        self.wait(None if end is None else max(0.0, end - time.monotonic()))
        return self._decoded("out", self.stdout), self._decoded("err", self.stderr)

    def _drain(self, name: str, f: Any) -> None:
        self._got[name] = f.read()
        f.close()

    def _decoded(self, name: str, f: Any) -> Any:
        if f is None:
            return None
        return self._got.get(name, "" if self.text else b"")

    def send_signal(self, sig: int) -> None:
        if self._plain is not None:
            return self._plain.send_signal(sig)
        if self.poll() is None:
            os.kill(self.pid, sig)

    def terminate(self) -> None:
        import signal

        self.send_signal(signal.SIGTERM)

    def kill(self) -> None:
        import signal

        self.send_signal(signal.SIGKILL)


def _limit_file_size(nbytes: int) -> Any:
    """A ``preexec_fn`` doing what a forked child does for ``file_size_limit``."""
    def limit() -> None:
        import resource
        import signal

        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (nbytes, nbytes))
    return limit


def run(args: list[str], *, capture_output: bool = False, text: bool = False, timeout: float | None = None,
        env: dict[str, str] | None = None, cwd: str | Path | None = None, check: bool = False,
        stdout: Any = None, stderr: Any = None, preexec_fn: Any = None,
        fork: bool = True, code: str | None = None,
        file_size_limit: int | None = None) -> subprocess.CompletedProcess:
    """``subprocess.run([sys.executable, "-m", "wdn_control", *args], ...)``, or with
    ``code``, ``subprocess.run([sys.executable, "-c", code, *args], ...)``."""
    if capture_output:
        stdout = stderr = PIPE
    p = Popen(args, stdout=stdout, stderr=stderr, text=text, env=env, cwd=cwd, preexec_fn=preexec_fn,
              fork=fork, code=code, file_size_limit=file_size_limit)
    try:
        out, err = p.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        p.kill()
        p.communicate()
        raise
    r = subprocess.CompletedProcess(p.args, p.wait(), out, err)
    if check:
        r.check_returncode()
    return r
