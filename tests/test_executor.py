"""The executors of experiment/executor.py: the local process pool and a Dask distributed cluster.

A small Monte Carlo batch (4 runs of 0.5 s, seed 0) of the shipped two-link design (tests/conftest.py)
runs in a pool of 2 processes and on a Dask ``LocalCluster`` of 2 workers: the results are the same
bit for bit, except the wall-clock time. An unreachable scheduler address is an option error (exit 2)
naming ``--scheduler``, raised within the connect timeout.
"""
from __future__ import annotations

import logging
import multiprocessing as mp
import time

import pytest

try:
    import distributed  # noqa: F401  (its logging set up before the test records the level)
except ImportError:  # the optional [cluster] extra: the pool tests still run
    distributed = None

import experiment as X
from experiment import executor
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
