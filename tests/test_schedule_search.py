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
    """At the model file's (omega, damping) the search's evaluation equals the shipped design's own run on
    the preset: the search scores the controller that ships."""
    design, path, gen = two_link_build
    sg = design["design_options"]["scheduled_gain"]
    s, rq = _evaluate(design, np.array(sg["omega"] + sg["damping"]), "realistic", tmp_path, "e")
    r = run_cli("-m", "harness", str(path), "--generated", str(gen), "--out", str(tmp_path / "run"),
                "--preset", "realistic", "--controllers", "ts_pdc")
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
