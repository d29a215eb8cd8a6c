"""experiment.schedule_search: its evaluation is the harness run of the scheduled gains, its options are checked."""
from __future__ import annotations

import json

import numpy as np
import pytest

from experiment.schedule_search import _evaluate
from experiment.tuning import score
from tests.helpers import run_cli


@pytest.mark.slow
def test_an_evaluation_is_the_harness_run_of_the_shipped_gains(two_link_build, tmp_path):
    """At the shipped design's (omega, damping) the search's evaluation is the harness run, on the preset,
    of the design.json it wrote: the inertia-scheduled gains of that point (no integral action), generated
    and compiled, so the search scores the controller it reports."""
    from lmi.loop_certificate import inertia_scheduled

    design, path, gen = two_link_build
    sg = design["design_options"]["scheduled_gain"]
    s, rq = _evaluate(design, np.array(sg["omega"] + sg["damping"]), "realistic", tmp_path, "e")
    written = json.loads((tmp_path / "e" / "design.json").read_text())
    assert "integral_gains" not in written
    np.testing.assert_array_equal(written["gains"], inertia_scheduled(design["A_vertices"], design["E_vertices"],
                                                                      sg["omega"], sg["damping"]))
    r = run_cli("-m", "harness", str(tmp_path / "e" / "design.json"), "--generated", str(tmp_path / "e" / "gen"),
                "--out", str(tmp_path / "run"), "--preset", "realistic", "--controllers", "ts_pdc")
    assert r.returncode == 0, r.stderr
    entry = json.loads((tmp_path / "run" / "report.json").read_text())["controllers"][0]
    assert s == score(entry) and rq == entry["after_settle"]["rmse_q"]
    assert np.isfinite(s)
    # the per-joint score: the largest ratio to the per-joint targets, so at targets equal to the run's
    # own RMSEs it is exactly 1, and halving one joint's target doubles the score through that joint
    late = entry["after_settle"]["rmse_q"]
    s1, _ = _evaluate(design, np.array(sg["omega"] + sg["damping"]), "realistic", tmp_path, "r1", None, late)
    assert s1 == 1.0
    s2, _ = _evaluate(design, np.array(sg["omega"] + sg["damping"]), "realistic", tmp_path, "r2", None,
                      [late[0] / 2, late[1]])
    assert s2 == 2.0


@pytest.mark.slow
def test_bad_options_exit_2(two_link_build):
    path = str(two_link_build[1])
    for args, key in ((["--start", "1,2"], "--start"), (["--start", "a,b,c,d"], "--start"),
                      (["--start", "1,2,3,4", "--max-torque-rate", "x"], "--max-torque-rate"),
                      (["--start", "1,2,3,4", "--max-torque-rate", "1,2,3"], "--max-torque-rate"),
                      (["--start", "1,2,3,4", "--relative-to", "1e-5,0"], "--relative-to"),
                      (["--start", "1,2,3,4", "--relative-to", "1e-5"], "--relative-to")):
        r = run_cli("-m", "experiment.schedule_search", path, "--preset", "realistic", *args)
        assert r.returncode == 2 and key in r.stderr, r.stderr
    r = run_cli("-m", "experiment.schedule_search", path, "--preset", "nope", "--start", "1,2,3,4")
    assert r.returncode == 2 and "nope" in r.stderr, r.stderr


def test_a_search_with_nothing_admissible_says_so_and_exits_3(two_link_build, monkeypatch, capsys):
    """Every evaluation infinite (saturated, diverged or over the rate cap): the search reports it plainly,
    names the automatic design, and exits 3 instead of printing the start as the best point."""
    import math

    from experiment import schedule_search

    path = two_link_build[1]   # every evaluation is replaced: nothing is generated or run
    calls = []
    monkeypatch.setattr(schedule_search, "_evaluate", lambda *a, **k: calls.append(a[1]) or (math.inf, None))
    assert schedule_search.main([str(path), "--preset", "realistic", "--start", "150,300,0.2,0.55"]) == 3
    err = capsys.readouterr()
    text = err.out + err.err
    assert "NOTHING ADMISSIBLE FOUND" in text and 'method = "robust"' in text and len(calls) > 1
