"""The executors of experiment/executor.py: the local process pool and a Dask distributed cluster.

A small Monte Carlo batch (4 runs of 0.5 s, seed 0) of the shipped two-link design (tests/conftest.py)
runs in a pool of 2 processes and on a Dask ``LocalCluster`` of 2 workers: the results are the same
bit for bit, except the wall-clock time. An unreachable scheduler address is an option error (exit 2)
naming ``--scheduler``, raised within the connect timeout.

A real cluster (``python -m dask scheduler`` / ``dask worker`` subprocesses on 127.0.0.1, the workers
in another working directory) runs the batch from the shipped binary bytes after the generated C and
the binary were deleted, with the pool's results; a worker or scheduler that cannot import the package,
a worker of another version, and a scheduler without workers are option errors within seconds.
"""
from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import multiprocessing as mp
import os
import shutil
import signal
import stat
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

try:
    import distributed  # noqa: F401  (its logging set up before the test records the level)
except ImportError:  # the optional [cluster] extra: the pool tests still run
    distributed = None

import experiment as X
from experiment import cases as cases_module, executor
from tsfuzzy.errors import ModelError

BASE = {"duration": 0.5}
needs_cluster = pytest.mark.skipif(distributed is None,
                                   reason="distributed not installed: pip install 'tsfuzzy-codegen[cluster]'")


def _timeless(results: list[dict]) -> list[dict]:
    """The results without their ``wall_s`` timing."""
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in results]


@pytest.fixture(scope="module")
def batch(two_link_build, tmp_path_factory):
    """(design, generated C folder, harness binary path, the 4 Monte Carlo cases of seed 0)."""
    design, _, gen = two_link_build
    binary = tmp_path_factory.mktemp("executor_bin") / "harness"
    return design, gen, binary, X.monte_carlo_cases(design, 4, seed=0)


@needs_cluster
@pytest.mark.slow
def test_local_cluster_gives_the_pools_results(batch, capsys, caplog):
    design, gen, binary, cases = batch
    caplog.set_level(logging.INFO)
    level = logging.getLogger("distributed").level
    pool = X.run_cases(design, cases, gen_dir=gen, binary=binary, base=BASE, workers=2, label="pool")
    dask = X.run_cases(design, cases, gen_dir=gen, binary=binary, base=BASE, workers=2, label="dask",
                       scheduler="local")
    assert [r["key"] for r in dask] == [c.key for c in cases]
    assert _timeless(dask) == _timeless(pool)
    assert all(r["wall_s"] > 0 for r in dask)
    out = capsys.readouterr()
    assert "dask: 4/4 runs" in out.out
    assert "Traceback" not in out.err and "WARNING" not in out.err
    assert not [r for r in caplog.records if r.name.startswith("distributed") and r.levelno < logging.ERROR]
    assert not mp.active_children(), "the LocalCluster's worker processes are stopped"
    assert logging.getLogger("distributed").level == level, "quiet only within the call"


def test_a_cluster_without_distributed_is_an_option_error_naming_the_extra(batch, monkeypatch):
    """`distributed` is the [cluster] extra: without it --scheduler is exit 2 with the fix, not a traceback."""
    import sys

    design, gen, binary, cases = batch
    monkeypatch.setitem(sys.modules, "distributed", None)  # `import distributed` raises ImportError
    for scheduler in ("local", "tcp://127.0.0.1:9"):
        with pytest.raises(ModelError) as err:
            X.run_cases(design, cases[:1], gen_dir=gen, binary=binary, base=BASE, workers=1, scheduler=scheduler)
        assert err.value.exit_code == 2 and err.value.where == "command line: --scheduler"
        assert "tsfuzzy-codegen[cluster]" in str(err.value)


@needs_cluster
@pytest.mark.slow
def test_unreachable_scheduler_is_an_option_error(batch, monkeypatch):
    design, gen, binary, cases = batch
    monkeypatch.setattr(executor, "SCHEDULER_TIMEOUT", 1.0)
    t0 = time.perf_counter()
    with pytest.raises(ModelError, match="tcp://127.0.0.1:9") as err:
        X.run_cases(design, cases[:2], gen_dir=gen, binary=binary, base=BASE, workers=2, scheduler="tcp://127.0.0.1:9")
    assert time.perf_counter() - t0 < 10.0
    assert err.value.exit_code == 2 and err.value.where == "command line: --scheduler"
    assert "--scheduler" in str(err.value)


@needs_cluster
@pytest.mark.slow
def test_a_client_is_reused_and_left_open(batch):
    """One client (what a caller opens once for many batches) runs several batches and stays open."""
    design, gen, binary, cases = batch
    with executor.shared_scheduler("local", 2) as client:
        first = X.run_cases(design, cases[:2], gen_dir=gen, binary=binary, base=BASE, scheduler=client)
        again = X.run_cases(design, cases[:2], gen_dir=gen, binary=binary, base=BASE, scheduler=client)
        assert client.status == "running"
    assert client.status == "closed"
    assert _timeless(first) == _timeless(again)
    with executor.shared_scheduler(None) as nothing:
        assert nothing is None


def test_serial_and_pool_share_the_task(batch):
    """One worker runs in this process, through the same function as the pool and the cluster."""
    design, gen, binary, cases = batch
    one = X.run_cases(design, cases[:2], gen_dir=gen, binary=binary, base=BASE, workers=1)
    two = X.run_cases(design, cases[:2], gen_dir=gen, binary=binary, base=BASE, workers=2)
    assert _timeless(one) == _timeless(two)


def test_a_kept_local_pool_gives_the_per_batch_pools_results(batch):
    """One LocalPool (what run_experiment and tune open once) runs batches with different contexts and
    gives the results of a pool started for each batch; workers <= 1 stays in this process."""
    design, gen, binary, cases = batch
    other = {"duration": 0.3}
    fresh = [X.run_cases(design, cases[:3], gen_dir=gen, binary=binary, base=b, workers=2) for b in (BASE, other)]
    with executor.shared_executor(None, 2) as pool:
        assert isinstance(pool, executor.LocalPool)
        kept = [X.run_cases(design, cases[:3], gen_dir=gen, binary=binary, base=b, scheduler=pool)
                for b in (BASE, other, BASE)]
    assert [_timeless(r) for r in kept] == [_timeless(r) for r in fresh + fresh[:1]]
    assert not mp.active_children(), "the pool's processes are stopped"
    with executor.shared_executor(None, 1) as nothing:
        assert nothing is None


# ----------------------------------------------------------------------------------------------
# shipped files: the private copy of a binary a worker does not have at its path

@pytest.fixture
def private_tmp(tmp_path, monkeypatch):
    """A fresh temporary folder for :func:`executor.local_file`'s copies (and no copies cached)."""
    monkeypatch.setattr(executor.tempfile, "tempdir", str(tmp_path / "tmp"))
    (tmp_path / "tmp").mkdir()
    monkeypatch.setattr(executor, "_PRIVATE_DIR", [])
    monkeypatch.setattr(executor, "_LOCAL_FILES", {})
    return tmp_path / "tmp"


def test_a_shipped_file_is_the_path_if_there_else_one_private_executable_copy(tmp_path, private_tmp):
    data = b"#!/bin/sh\necho shipped\n"
    sha = hashlib.sha256(data).hexdigest()
    here = tmp_path / "harness"
    here.write_bytes(data)
    assert executor.local_file(str(here), None, None) == str(here), "nothing shipped: the path as it is"
    assert executor.local_file(str(here), data, sha) == str(here), "the same file at the path: no copy"
    assert not any(private_tmp.iterdir())
    here.write_bytes(b"another build")  # the path names another file: not that one
    gone = tmp_path / "absent" / "harness"
    got = set()
    threads = [threading.Thread(target=lambda p=p: got.add(executor.local_file(p, data, sha)))
               for p in (str(here), str(gone)) * 4]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(got) == 1
    copy = Path(got.pop())
    assert copy.name == sha and copy.read_bytes() == data
    assert stat.S_IMODE(copy.stat().st_mode) == 0o755
    assert stat.S_IMODE(copy.parent.stat().st_mode) == 0o700 and copy.parent.parent == private_tmp
    assert sorted(p.name for p in copy.parent.iterdir()) == [sha], "written once, no temporary left"
    assert subprocess.run([str(copy)], capture_output=True, text=True).stdout == "shipped\n"
    executor._LOCAL_FILES.clear()  # another process of the machine: reuses the copy, checked
    assert executor.local_file(str(gone), data, sha) == str(copy)
    with pytest.raises(ValueError, match="sha256"):
        executor.local_file(str(gone), b"corrupted", "0" * 64)


def test_a_shipped_binary_of_another_platform_is_an_option_error(tmp_path, private_tmp):
    data = b"\x7fELF"
    with pytest.raises(ModelError, match="compiled on plan9-mips") as err:
        executor.local_file(str(tmp_path / "x"), data, hashlib.sha256(data).hexdigest(), built_on="plan9-mips")
    assert err.value.exit_code == 2 and err.value.where == "command line: --scheduler"
    assert not any(private_tmp.iterdir())


# ----------------------------------------------------------------------------------------------
# a real cluster: scheduler and workers as subprocesses, as a user starts them

REPO = Path(__file__).resolve().parents[1]


def _env(pythonpath: Path | None, tmpdir: Path | None = None) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    if pythonpath is not None:
        env["PYTHONPATH"] = str(pythonpath)
    if tmpdir is not None:
        env["TMPDIR"] = str(tmpdir)
    return env


@contextlib.contextmanager
def _process(args: list[str], cwd: Path, env: dict, log: Path):
    """A subprocess in its own session, stopped (SIGTERM, then SIGKILL) on exit."""
    cwd.mkdir(parents=True, exist_ok=True)
    with open(log, "wb") as out:
        proc = subprocess.Popen(args, cwd=cwd, env=env, stdout=out, stderr=subprocess.STDOUT,
                                start_new_session=True)
    try:
        yield proc
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(15)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(5)


@contextlib.contextmanager
def _scheduler(folder: Path, pythonpath: Path | None):
    """``python -m dask scheduler`` on 127.0.0.1, a free port; yields its address."""
    folder.mkdir(parents=True, exist_ok=True)
    info = folder / "scheduler.json"
    with _process([sys.executable, "-m", "dask", "scheduler", "--host", "127.0.0.1", "--port", "0",
                   "--no-dashboard", "--scheduler-file", str(info)], folder / "cwd", _env(pythonpath),
                  folder / "scheduler.log") as proc:
        t0 = time.monotonic()
        while not info.exists() or not info.read_text().strip():
            assert proc.poll() is None, (folder / "scheduler.log").read_text()
            assert time.monotonic() - t0 < 60, "the scheduler did not start"
            time.sleep(0.1)
        time.sleep(0.1)
        yield json.loads(info.read_text())["address"]


@contextlib.contextmanager
def _worker(address: str, folder: Path, pythonpath: Path | None, name: str):
    """``python -m dask worker ADDRESS --nthreads 1`` in ``folder/cwd`` (TMPDIR ``folder/tmp``); yields
    its address once it joined."""
    (folder / "tmp").mkdir(parents=True, exist_ok=True)
    with distributed.Client(address, timeout=30) as client:
        before = set(client.scheduler_info()["workers"])
        with _process([sys.executable, "-m", "dask", "worker", address, "--nthreads", "1", "--host",
                       "127.0.0.1", "--no-dashboard", "--name", name], folder / "cwd",
                      _env(pythonpath, folder / "tmp"), folder / "worker.log") as proc:
            t0 = time.monotonic()
            while not (new := set(client.scheduler_info()["workers"]) - before):
                assert proc.poll() is None, (folder / "worker.log").read_text()
                assert time.monotonic() - t0 < 60, "the worker did not join"
                time.sleep(0.2)
            (joined,) = new
            yield joined
            os.killpg(proc.pid, signal.SIGTERM)
            t0 = time.monotonic()
            while joined in client.scheduler_info()["workers"] and time.monotonic() - t0 < 20:
                time.sleep(0.2)


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """(scheduler address, the worker's address, its TMPDIR): a scheduler and one worker that import
    this checkout through PYTHONPATH, the worker in another working directory."""
    if distributed is None:
        pytest.skip("distributed not installed: pip install 'tsfuzzy-codegen[cluster]'")
    root = tmp_path_factory.mktemp("cluster")
    with _scheduler(root / "scheduler", REPO) as address, \
            _worker(address, root / "worker", REPO, "good") as worker:
        yield address, worker, root / "worker" / "tmp"


@pytest.fixture
def spy_run_batch(monkeypatch):
    """The contexts given to executor.run_batch; ``spy.before`` runs before each call."""
    real = cases_module.run_batch
    seen: list = []

    def spy(fn, ctx, items, **kw):
        seen.append(ctx)
        spy.before()
        return real(fn, ctx, items, **kw)
    spy.before = lambda: None
    spy.seen = seen
    monkeypatch.setattr(cases_module, "run_batch", spy)
    return spy


@needs_cluster
@pytest.mark.slow
def test_a_worker_without_the_files_runs_the_shipped_binary_with_the_pools_results(
        batch, cluster, tmp_path, spy_run_batch):
    """No shared filesystem: the generated C and the binary are deleted before the cluster runs."""
    design, gen, _, cases = batch
    address, _, worker_tmp = cluster
    own_gen, binary = tmp_path / "generated", tmp_path / "bin" / "harness"
    shutil.copytree(gen, own_gen)
    pool = X.run_cases(design, cases, gen_dir=own_gen, binary=binary, base=BASE, workers=2, label="pool")
    assert spy_run_batch.seen[-1].binary_bytes is None, "the local pool ships no bytes"
    sha = hashlib.sha256(binary.read_bytes()).hexdigest()

    def delete():
        shutil.rmtree(own_gen)
        shutil.rmtree(binary.parent)
    spy_run_batch.before = delete
    dask = X.run_cases(design, cases, gen_dir=own_gen, binary=binary, base=BASE, label="dask", scheduler=address)
    ctx = spy_run_batch.seen[-1]
    assert ctx.binary == str(binary) and ctx.binary_sha256 == sha and not binary.exists() and not own_gen.exists()
    assert [r["key"] for r in dask] == [c.key for c in cases]
    assert _timeless(dask) == _timeless(pool)
    copies = list(worker_tmp.glob("tsfuzzy-files-*/*"))
    assert [c.name for c in copies] == [sha], "one private copy on the worker, named by its sha256"
    assert stat.S_IMODE(copies[0].stat().st_mode) == 0o755
    assert hashlib.sha256(copies[0].read_bytes()).hexdigest() == sha


def _error_within(seconds: float, call) -> tuple[ModelError, float]:
    """The ModelError ``call()`` raises and the seconds it took; fails (does not hang) if it runs longer
    than ``seconds`` or raises nothing."""
    box: dict = {}

    def target():
        t0 = time.perf_counter()
        try:
            call()
        except BaseException as exc:  # noqa: BLE001  (checked below)
            box["exc"] = exc
        box["took"] = time.perf_counter() - t0
    thread = threading.Thread(target=target, daemon=True)
    thread.start()
    thread.join(seconds)
    assert not thread.is_alive(), f"no answer within {seconds:g} s (a hang)"
    assert isinstance(box.get("exc"), ModelError), f"not a ModelError: {box.get('exc')!r}"
    return box["exc"], box["took"]


@needs_cluster
@pytest.mark.slow
def test_a_worker_that_cannot_import_the_package_is_an_option_error_not_a_hang(batch, cluster, tmp_path):
    design, gen, binary, cases = batch
    address, good, _ = cluster
    with _worker(address, tmp_path / "bare", None, "bare") as bare:  # no PYTHONPATH: no `experiment`
        err, took = _error_within(30, lambda: X.run_cases(design, cases[:2], gen_dir=gen, binary=binary,
                                                          base=BASE, scheduler=address))
    msg = str(err)
    assert took < 5.0, f"{took:.1f} s"
    assert err.exit_code == 2 and err.where == "command line: --scheduler"
    assert f"worker {bare} on " in msg and f"worker {good}" not in msg and "the scheduler on " not in msg, msg
    assert "cannot import experiment" in msg and "tsfuzzy-codegen[cluster]" in msg and "every worker" in msg


@needs_cluster
@pytest.mark.slow
def test_a_worker_of_another_version_is_an_option_error(batch, cluster, tmp_path):
    """A checkout whose pyproject.toml says 0.0.1 (the same sources, linked)."""
    design, gen, binary, cases = batch
    address, good, _ = cluster
    tree = tmp_path / "old"
    tree.mkdir()
    for pkg in REPO.iterdir():
        if (pkg / "__init__.py").is_file():
            (tree / pkg.name).symlink_to(pkg, target_is_directory=True)
    text = (REPO / "pyproject.toml").read_text()
    here = executor.toolchain_version()
    assert here and f'version = "{here}"' in text
    (tree / "pyproject.toml").write_text(text.replace(f'version = "{here}"', 'version = "0.0.1"', 1))
    with _worker(address, tmp_path / "old_worker", tree, "old") as old:
        err, took = _error_within(30, lambda: X.run_cases(design, cases[:2], gen_dir=gen, binary=binary,
                                                          base=BASE, scheduler=address))
    msg = str(err)
    assert took < 5.0, f"{took:.1f} s"
    assert err.exit_code == 2 and err.where == "command line: --scheduler"
    assert f"worker {old}" in msg and f"runs tsfuzzy-codegen 0.0.1, this machine {here}" in msg
    assert f"worker {good}" not in msg


@needs_cluster
@pytest.mark.slow
def test_a_scheduler_without_the_package_or_without_workers_is_an_option_error(batch, tmp_path, monkeypatch):
    design, gen, binary, cases = batch
    monkeypatch.setattr(executor, "SCHEDULER_TIMEOUT", 1.0)
    with _scheduler(tmp_path / "bare", None) as bare:  # cannot unpickle the tasks: said before any worker
        err, took = _error_within(30, lambda: X.run_cases(design, cases[:2], gen_dir=gen, binary=binary,
                                                          base=BASE, scheduler=bare))
    assert took < 5.0, f"{took:.1f} s"
    assert err.exit_code == 2 and err.where == "command line: --scheduler"
    assert "the scheduler on " in str(err) and "cannot import experiment" in str(err), str(err)
    assert "tsfuzzy-codegen[cluster]" in str(err)
    with _scheduler(tmp_path / "empty", REPO) as empty:
        err, took = _error_within(30, lambda: X.run_cases(design, cases[:2], gen_dir=gen, binary=binary,
                                                          base=BASE, scheduler=empty))
    assert "no Dask worker joined" in str(err)
    assert 1.0 <= took < 5.0, f"{took:.1f} s"
    assert err.where == "command line: --scheduler" and f"dask worker {empty}" in str(err)


@needs_cluster
@pytest.mark.slow
def test_a_worker_that_does_not_answer_is_an_option_error_within_the_timeout(batch, cluster, tmp_path, monkeypatch):
    """A frozen worker process (SIGSTOP): the probe gives up after SCHEDULER_TIMEOUT, no hang."""
    design, gen, binary, cases = batch
    address, _, _ = cluster
    monkeypatch.setattr(executor, "SCHEDULER_TIMEOUT", 2.0)
    with _worker(address, tmp_path / "frozen", REPO, "frozen") as frozen:
        with distributed.Client(address, timeout=30) as client:
            pid = client.run(os.getpid, workers=[frozen])[frozen]
        os.kill(pid, signal.SIGSTOP)
        try:
            err, took = _error_within(30, lambda: X.run_cases(design, cases[:2], gen_dir=gen, binary=binary,
                                                              base=BASE, scheduler=address))
        finally:
            os.kill(pid, signal.SIGCONT)
    assert 2.0 <= took < 6.0, f"{took:.1f} s"
    assert err.exit_code == 2 and err.where == "command line: --scheduler"
    assert "did not answer within 2 s" in str(err), str(err)
