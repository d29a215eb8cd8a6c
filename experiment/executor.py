"""Where the runs of a batch execute: in this process, a local process pool, or a Dask cluster.

:func:`run_batch` calls ``fn(context, item)`` for every item and returns the results in item order.
``context`` (what every item shares) travels once per worker, never through a worker-global set
by hand on a remote machine:

* ``scheduler=None``: in this process when ``workers <= 1`` (or one item), else a
  ``concurrent.futures.ProcessPoolExecutor`` of ``workers`` spawned processes, each given the
  context by its initializer;
* ``scheduler=<LocalPool>``: that pool of ``workers`` spawned processes, kept open over many batches
  (:func:`shared_executor`): starting a pool costs about 1.4 s per process (Python, numpy, CasADi),
  more than a batch of ten 20 s harness runs, so a search of many small batches (the tuning) pays it
  once. Each batch's context is pickled once and unpickled once per worker (cached by a token);
* ``scheduler="local"``: a ``distributed.LocalCluster`` of ``workers`` single-threaded processes,
  started and closed within the call (quiet: its logging is kept at ERROR);
* ``scheduler="tcp://host:port"``: the Dask distributed scheduler at that address, reached within
  :data:`SCHEDULER_TIMEOUT` seconds (else :class:`~tsfuzzy.errors.ModelError` naming
  ``--scheduler``); the context is scattered to every worker and each item is one task;
* ``scheduler=<distributed.Client>``: that client, left open.

On a cluster, ``fn`` must be importable by the scheduler and the workers (the same toolchain, same
version, installed there). Before each batch, :func:`check_cluster` probes the scheduler and every
worker (within :data:`SCHEDULER_TIMEOUT` seconds): one that cannot import the task's modules, or runs
another version of this package, or no worker at all, is a :class:`~tsfuzzy.errors.ModelError`
naming ``--scheduler`` and the fix, never a traceback or a hang. No shared filesystem is needed for a
file the context ships: :func:`local_file` turns its bytes into a private file on a worker that does
not have it at the same path (written once per worker machine, keyed by its sha256).
"""
from __future__ import annotations

import concurrent.futures as cf
import contextlib
import hashlib
import itertools
import logging
import multiprocessing as mp
import os
import pickle
import platform
import stat
import sys
import tempfile
import threading
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence

from tsfuzzy.errors import ModelError

SCHEDULER_TIMEOUT = 10.0  #: seconds to reach a scheduler address, for a worker to join, for the probe to answer
INSTALL_HINT = ("pip install 'tsfuzzy-codegen[cluster]' and this package, at the same version as the calling "
                "machine's, in the environment of the scheduler and of every worker")
LOCAL = "local"           #: the ``scheduler`` value that starts a LocalCluster for the call

_CONTEXT: list = []       # this process's context, set by set_context (the pool's initializer)


def set_context(context: Any) -> None:
    """Make ``context`` this process's context for :func:`_with_context` and :func:`current_context`.

    The initializer of :func:`run_batch`'s process pool; call it directly to run one task by hand.

    Parameters
    ----------
    context : Any
        The value :func:`current_context` returns from now on in this process.
    """
    _CONTEXT[:] = [context]


def current_context() -> Any:
    """The context last set in this process (by a pool's initializer or :func:`set_context`)."""
    if not _CONTEXT:
        raise RuntimeError("no batch context set in this process")
    return _CONTEXT[0]


def _with_context(fn: Callable[[Any, Any], Any], item: Any) -> Any:
    """``fn(current context, item)``: the task a pool worker runs."""
    return fn(current_context(), item)


_BLOBS: dict = {}   # token -> unpickled context, in a LocalPool worker (the last few batches)
_BLOBS_KEPT = 4


def _with_blob(fn: Callable[[Any, Any], Any], token: int, blob: bytes, item: Any) -> Any:
    """``fn(context, item)`` with the context of batch ``token``, unpickled once per worker: the task a
    :class:`LocalPool` worker runs."""
    ctx = _BLOBS.get(token)
    if ctx is None:
        ctx = pickle.loads(blob)
        _BLOBS[token] = ctx
        while len(_BLOBS) > _BLOBS_KEPT:
            del _BLOBS[next(iter(_BLOBS))]  # the oldest batch's
    return fn(ctx, item)


class LocalPool:
    """A local pool of ``workers`` spawned processes kept open over many batches (see the module docstring).

    Use it as a context manager (:func:`shared_executor` opens one) and pass it as ``scheduler`` to
    :func:`run_batch`. The results are those of the per-batch pool: every task is pure and gets its
    batch's context.
    """

    def __init__(self, workers: int):
        self.workers = max(1, int(workers))
        self._ex: cf.ProcessPoolExecutor | None = None
        self._tokens = itertools.count()

    def __enter__(self) -> "LocalPool":
        self._ex = cf.ProcessPoolExecutor(max_workers=self.workers, mp_context=mp.get_context("spawn"))
        return self

    def __exit__(self, *exc) -> None:
        if self._ex is not None:
            self._ex.shutdown(wait=True, cancel_futures=True)
            self._ex = None

    def run(self, fn: Callable[[Any, Any], Any], context: Any, items: Sequence,
            report: Callable[[int], None]) -> list:
        """``[fn(context, item) for item in items]`` on the pool, in item order."""
        if self._ex is None:
            raise RuntimeError("LocalPool used outside its with block")
        token, blob = next(self._tokens), pickle.dumps(context, protocol=pickle.HIGHEST_PROTOCOL)
        futs = {self._ex.submit(_with_blob, fn, token, blob, item): i for i, item in enumerate(items)}
        try:
            return _collect(futs, cf.as_completed, report)
        except BaseException:
            for f in futs:
                f.cancel()
            raise


def run_batch(fn: Callable[[Any, Any], Any], context: Any, items: Sequence, *, workers: int = 2,
              scheduler: Any = None, progress: Callable[[int], None] | None = None) -> list:
    """``[fn(context, item) for item in items]``, on the executor that ``scheduler`` names.

    Parameters
    ----------
    fn
        A module-level (picklable by reference) function of ``(context, item)``.
    context
        What every call shares; picklable.
    items
        The items, one call each.
    workers
        Local pool processes (``scheduler=None``) or LocalCluster workers (``"local"``); ignored for
        a :class:`LocalPool`, a scheduler address or a client, which have their own workers.
    scheduler
        ``None``, a :class:`LocalPool`, ``"local"``, a scheduler address or a ``distributed.Client``
        (module docstring).
    progress
        Called with the number of items done after each one completes.

    Returns
    -------
    list
        The results, in the order of ``items``.

    Raises
    ------
    ModelError
        The scheduler address is malformed or not reached within :data:`SCHEDULER_TIMEOUT`, or the
        cluster cannot run the tasks (:func:`check_cluster`).
    """
    report = progress or (lambda done: None)
    if not items:
        return []
    if isinstance(scheduler, LocalPool):
        if scheduler.workers <= 1 or len(items) <= 1:
            return run_batch(fn, context, items, workers=1, progress=progress)
        return scheduler.run(fn, context, items, report)
    if scheduler is None and (workers <= 1 or len(items) <= 1):
        out = []
        for item in items:
            out.append(fn(context, item))
            report(len(out))
        return out
    if scheduler is None:
        with cf.ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"),
                                    initializer=set_context, initargs=(context,)) as ex:
            futs = {ex.submit(_with_context, fn, item): i for i, item in enumerate(items)}
            return _collect(futs, cf.as_completed, report)
    as_completed = _distributed().as_completed

    with dask_client(scheduler, workers) as client:
        check_cluster(client, task_modules(fn, context, items))
        ctx = client.scatter(context, broadcast=True, hash=False)
        futs = {client.submit(fn, ctx, item, pure=False): i for i, item in enumerate(items)}
        try:
            return _collect(futs, as_completed, report)
        except BaseException:
            client.cancel(list(futs) + [ctx])
            raise


def task_modules(fn: Callable, context: Any, items: Sequence = ()) -> tuple[str, ...]:
    """The modules a task of ``fn`` on ``context`` and ``items`` imports when it is unpickled.

    The modules of ``fn``, of the context's and the first item's types, and ``tsfuzzy`` (whose version
    :func:`check_cluster` compares); builtins and ``__main__`` left out.
    """
    names = {getattr(fn, "__module__", None), type(context).__module__, "tsfuzzy"}
    if items:
        names.add(type(items[0]).__module__)
    return tuple(sorted(n for n in names if n and n not in ("builtins", "__main__")))


def _make_probe() -> Callable[[Sequence[str]], dict]:
    """The probe :func:`check_cluster` runs on the scheduler and every worker.

    A closure, so that Dask pickles it by value: it runs where this package cannot be imported, to say
    so. Everything it uses is imported inside it.
    """
    def probe(modules):
        import importlib
        import platform
        import socket
        import sys
        from pathlib import Path

        missing = {}
        for name in modules:
            try:
                importlib.import_module(name)
            except ImportError as exc:
                missing[name] = exc.name or str(exc)
            except Exception as exc:  # noqa: BLE001  (a broken install: reported, not raised)
                missing[name] = f"{type(exc).__name__}: {exc}"
        version = None
        tsfuzzy = sys.modules.get("tsfuzzy")
        if tsfuzzy is not None:
            try:  # a checkout: the pyproject.toml beside the package is the version that runs
                import tomllib
                meta = tomllib.loads((Path(tsfuzzy.__file__).parent.parent / "pyproject.toml")
                                     .read_text(encoding="utf-8"))["project"]
                if meta.get("name") == "tsfuzzy-codegen":
                    version = str(meta["version"])
            except (OSError, KeyError, TypeError, ValueError):
                pass
            if version is None:
                from importlib import metadata
                try:
                    version = metadata.version("tsfuzzy-codegen")
                except metadata.PackageNotFoundError:
                    pass
        return {"missing": missing, "version": version, "python": platform.python_version(),
                "host": socket.gethostname()}
    return probe


def toolchain_version() -> str | None:
    """This package's version as :func:`check_cluster` compares it: the ``pyproject.toml`` of the
    checkout it runs from, else the installed distribution's (``tsfuzzy-codegen``), else ``None``."""
    return _make_probe()(("tsfuzzy",))["version"]


def _problem(who: str, got: Any, here: dict) -> str | None:
    """What keeps ``who`` (the scheduler or a worker) from running the tasks, from its probe's answer."""
    if isinstance(got, BaseException):
        return f"{who}: the probe failed there ({type(got).__name__}: {got})"
    host = f" on {got.get('host')}" if got.get("host") else ""
    if got["missing"]:
        what = ", ".join(f"{m} (missing: {why})" for m, why in sorted(got["missing"].items()))
        return f"{who}{host} cannot import {what}"
    if got["version"] != here["version"]:
        return f"{who}{host} runs tsfuzzy-codegen {got['version']}, this machine {here['version']}"
    if got["python"].split(".")[:2] != here["python"].split(".")[:2]:
        return f"{who}{host} runs Python {got['python']}, this machine {here['python']}"
    return None


def check_cluster(client: Any, modules: Sequence[str]) -> None:
    """Raise unless the scheduler and at least one worker, every worker, can run tasks needing ``modules``.

    The scheduler (which unpickles the task graph) and every worker run a probe that imports
    ``modules`` and reports this package's version (:func:`toolchain_version`) and Python's; any
    missing module, other version, or another Python ``major.minor`` than this machine's is an error.
    Each step is bounded by :data:`SCHEDULER_TIMEOUT` seconds: the probe answer of the scheduler, a
    first worker joining, the probe answers of the workers.

    Parameters
    ----------
    client : distributed.Client
        The open client of the cluster.
    modules : sequence of str
        What a task imports when it is unpickled (:func:`task_modules`).

    Raises
    ------
    ModelError
        Naming ``--scheduler`` (``where``), every scheduler or worker that cannot run the tasks, and
        the fix; or that no worker joined, or a probe was not answered, within the timeout.
    """
    modules = tuple(modules)
    probe = _make_probe()
    here = probe(modules)
    addr = client.scheduler.address
    where = "command line: --scheduler"
    timeout = SCHEDULER_TIMEOUT
    try:
        # callback_timeout: taken by Client.sync, through which every blocking Client method goes
        on_scheduler = client.run_on_scheduler(probe, modules, callback_timeout=timeout)
    except TimeoutError:
        raise ModelError(f"the Dask scheduler at {addr} did not answer within {timeout:g} s: restart it, "
                         f"or give another scheduler's address", where=where) from None
    except Exception as exc:  # noqa: BLE001  (the probe itself could not run there)
        on_scheduler = exc
    problems = [p for p in [_problem("the scheduler", on_scheduler, here)] if p]
    if not problems:  # a scheduler that cannot unpickle the graph: no worker needed to say so
        try:
            client.wait_for_workers(1, timeout=timeout)
        except TimeoutError:
            raise ModelError(f"no Dask worker joined the scheduler at {addr} within {timeout:g} s: start one "
                             f"on each machine that should run the cases (dask worker {addr} --nthreads 1) "
                             f"after {INSTALL_HINT}",
                             where=where) from None
        try:
            answers = client.run(probe, modules, on_error="return", callback_timeout=timeout)
        except TimeoutError:
            raise ModelError(f"a worker of the Dask scheduler at {addr} did not answer within {timeout:g} s: "
                             f"restart or stop the workers that hang", where=where) from None
        problems += [p for w, got in sorted(answers.items()) if (p := _problem(f"worker {w}", got, here))]
    if problems:
        raise ModelError(f"the Dask cluster at {addr} cannot run these tasks: {'; '.join(problems)}; "
                         f"fix: {INSTALL_HINT} (or leave out --scheduler: the runs then use the local "
                         f"process pool)", where=where)


def platform_tag() -> str:
    """This machine's ``<sys.platform>-<machine>``, e.g. ``linux-x86_64``: where a compiled file runs."""
    return f"{sys.platform}-{platform.machine()}"


def file_digest(path: str | os.PathLike) -> str | None:
    """The sha256 (hex) of the file at ``path``, or ``None`` when it cannot be read."""
    try:
        return hashlib.sha256(Path(path).read_bytes()).hexdigest()
    except OSError:
        return None


_LOCAL_FILES: dict = {}          # sha256 -> the private copy this process wrote or checked
_LOCAL_LOCK = threading.Lock()
_PRIVATE_DIR: list = []


def _private_dir() -> Path:
    """This user's folder for shipped files: ``<tmp>/tsfuzzy-files-<uid>`` (mode 0700, owned by this
    user), else a new private temporary folder for this process."""
    if _PRIVATE_DIR:
        return _PRIVATE_DIR[0]
    uid = os.getuid() if hasattr(os, "getuid") else None
    folder = Path(tempfile.gettempdir()) / f"tsfuzzy-files-{uid if uid is not None else 'user'}"
    try:
        folder.mkdir(mode=0o700, exist_ok=True)
        st = os.lstat(folder)
        ok = stat.S_ISDIR(st.st_mode) and not st.st_mode & 0o077 and (uid is None or st.st_uid == uid)
    except OSError:
        ok = False
    if not ok:  # someone else's, a link or open to others: not trusted with an executable
        folder = Path(tempfile.mkdtemp(prefix="tsfuzzy-files-"))
    _PRIVATE_DIR.append(folder)
    return folder


def local_file(path: str, data: bytes | None, sha256: str | None, *, built_on: str | None = None) -> str:
    """The path of a file shipped with a context, on the machine that runs the task.

    ``data is None`` (nothing shipped: the local pool): ``path`` itself. Else ``path`` when the file
    there has ``sha256`` (this machine, or a shared filesystem); otherwise a private copy of ``data``,
    ``<tmp>/tsfuzzy-files-<uid>/<sha256>`` (mode 0755), written once per machine (atomically: tasks
    and worker processes running at the same time reuse it) and checked against ``sha256``.

    Parameters
    ----------
    path : str
        Where the file is on the calling machine.
    data : bytes or None
        Its bytes, shipped with the context (``None``: not shipped).
    sha256 : str or None
        The sha256 of ``data`` (hex).
    built_on : str, optional
        The :func:`platform_tag` of the machine the file was compiled on: the file runs on no other.

    Returns
    -------
    str
        A path to the file on this machine.

    Raises
    ------
    ModelError
        ``built_on`` is not this machine's platform (``where`` is ``command line: --scheduler``).
    ValueError
        ``data`` does not have ``sha256``.
    """
    if data is None:
        return str(path)
    if built_on is not None and built_on != platform_tag():
        raise ModelError(f"the harness binary was compiled on {built_on}, and this worker is "
                         f"{platform_tag()}: run the Dask workers on machines of the calling machine's "
                         f"platform", where="command line: --scheduler")
    if file_digest(path) == sha256:
        return str(path)
    with _LOCAL_LOCK:
        known = _LOCAL_FILES.get(sha256)
        if known is not None and os.path.isfile(known):
            return known
        if hashlib.sha256(data).hexdigest() != sha256:
            raise ValueError(f"the shipped bytes of {path} do not have the sha256 {sha256}")
        folder = _private_dir()
        target = folder / str(sha256)
        if file_digest(target) != sha256:
            fd, tmp = tempfile.mkstemp(dir=folder, prefix=f".{str(sha256)[:16]}.")
            try:
                with os.fdopen(fd, "wb") as f:
                    f.write(data)
                os.chmod(tmp, 0o755)
                os.replace(tmp, target)  # whole or absent, for another process reading it
            except BaseException:
                with contextlib.suppress(OSError):
                    os.unlink(tmp)
                raise
        _LOCAL_FILES[sha256] = str(target)
        return str(target)


def _collect(futs: dict, as_completed: Callable, report: Callable[[int], None]) -> list:
    """The results of ``{future: index}`` in index order, ``report(done)`` as each one completes."""
    out: list = [None] * len(futs)
    for done, fut in enumerate(as_completed(list(futs)), 1):
        out[futs[fut]] = fut.result()
        report(done)
    return out


@contextlib.contextmanager
def _quiet(name: str, level: int = logging.ERROR) -> Iterator[None]:
    """Logger ``name`` (and its children without a level of their own) at ``level`` within the block."""
    logger = logging.getLogger(name)
    old = logger.level
    logger.setLevel(max(level, old))
    try:
        yield
    finally:
        logger.setLevel(old)


@contextlib.contextmanager
def shared_scheduler(scheduler: Any, workers: int = 2) -> Iterator[Any]:
    """``scheduler`` to pass to several batches: ``None`` (and a :class:`LocalPool`) stays as it is,
    anything else one open client.

    So a run of many batches connects to a scheduler address (or starts the ``"local"`` cluster) once,
    not once per batch. :func:`shared_executor` also keeps one local pool for them.

    Parameters
    ----------
    scheduler, workers
        As for :func:`run_batch`.

    Raises
    ------
    ModelError
        As :func:`dask_client`.
    """
    if scheduler is None or isinstance(scheduler, LocalPool):
        yield scheduler
    else:
        with dask_client(scheduler, workers) as client:
            yield client


@contextlib.contextmanager
def shared_executor(scheduler: Any, workers: int = 2) -> Iterator[Any]:
    """:func:`shared_scheduler`, except that ``None`` with ``workers > 1`` opens one :class:`LocalPool`
    for every batch of the block (``workers <= 1``: ``None``, every run in this process).

    Parameters
    ----------
    scheduler, workers
        As for :func:`run_batch`.

    Raises
    ------
    ModelError
        As :func:`dask_client`.
    """
    if scheduler is None and int(workers) > 1:
        with LocalPool(workers) as pool:
            yield pool
    else:
        with shared_scheduler(scheduler, workers) as sched:
            yield sched


def _distributed() -> Any:
    """The ``distributed`` module; a :class:`~tsfuzzy.errors.ModelError` naming ``--scheduler`` and the
    extra that installs it when it is not installed (it is optional: only this path imports it)."""
    try:
        import distributed
    except ImportError:
        raise ModelError("a Dask cluster needs the `distributed` package, which is not installed: "
                         "pip install 'tsfuzzy-codegen[cluster]' (or leave out --scheduler: the runs then "
                         "use the local process pool)", where="command line: --scheduler") from None
    return distributed


@contextlib.contextmanager
def dask_client(scheduler: Any, workers: int = 2) -> Iterator[Any]:
    """A ``distributed.Client`` for ``scheduler``, closed on exit if opened here.

    Parameters
    ----------
    scheduler
        A ``distributed.Client`` (yielded as it is, left open), ``"local"`` (a LocalCluster of
        ``workers`` single-threaded processes for the duration of the block) or a scheduler address
        such as ``"tcp://10.0.0.5:8786"``.
    workers
        The LocalCluster's worker processes (``"local"`` only).

    Raises
    ------
    ModelError
        The address is malformed or the scheduler is not reached within :data:`SCHEDULER_TIMEOUT`
        seconds (``where`` is ``command line: --scheduler``).
    """
    distributed = _distributed()
    Client, LocalCluster = distributed.Client, distributed.LocalCluster

    if isinstance(scheduler, Client):
        yield scheduler
    elif scheduler == LOCAL:
        # ":0": the scheduler's HTTP server on a free port (its default, 8787, may be taken)
        with _quiet("distributed"), LocalCluster(n_workers=max(1, int(workers)), threads_per_worker=1,
                                                 processes=True, dashboard_address=":0",
                                                 silence_logs=logging.ERROR) as cluster, Client(cluster) as client:
            yield client
    elif isinstance(scheduler, str):
        try:
            client = Client(scheduler, timeout=SCHEDULER_TIMEOUT)
        except (OSError, ValueError) as exc:
            raise ModelError(f"cannot reach a Dask scheduler at {scheduler!r}: {exc}; give a running "
                             f"scheduler's address, tcp://HOST:PORT, or {LOCAL!r}",
                             where="command line: --scheduler") from None
        with client:
            yield client
    else:
        raise TypeError(f"scheduler must be None, {LOCAL!r}, an address or a distributed.Client, "
                        f"not {type(scheduler).__name__}")
