"""The Monte Carlo over the set of ``[uncertainty]`` (experiment.set_cases): members and statistics."""
from __future__ import annotations

import itertools
import math

import pytest

from experiment.set_cases import covered, set_cases, summarize_set, tuning_members

RECORD = {"parameters": {"m2": [0.8, 1.3], "I2": [0.8, 1.3], "fv1": [0.5, 2.0]}, "tied": [["m2", "I2"]],
          "sensing": {"velocity_filter_hz": [150.0, 300.0], "delay_steps": [0, 1], "encoder_counts": [65536, 1048576]}}
PRESET = {"initial_error": [0.05, -0.05, 0, 0],
          "sensing": {"encoder_counts": 131072, "velocity": "difference", "velocity_filter_hz": 200.0, "delay_steps": 1}}
GAINS = {"pd_kp": [7000.0, 7000.0], "pd_kd": [40.0, 20.0]}


def test_the_vertices_come_first_then_reproducible_members_inside_the_set():
    cases = set_cases(RECORD, PRESET, GAINS, 50, seed=3)
    vertices = [c for c in cases if c.group == "vertex"]
    assert len(vertices) == 2 ** 5 and cases[:32] == vertices  # (m2, I2), fv1, filter, delay, encoder
    corners = {(c.overrides["mismatch"]["m2"], c.overrides["mismatch"]["fv1"], c.overrides["sensing"]["velocity_filter_hz"],
                c.overrides["sensing"]["delay_steps"], c.overrides["sensing"]["encoder_counts"]) for c in vertices}
    assert corners == set(itertools.product((0.8, 1.3), (0.5, 2.0), (150.0, 300.0), (0, 1), (65536, 1048576)))
    assert cases == set_cases(RECORD, PRESET, GAINS, 50, seed=3)
    assert cases != set_cases(RECORD, PRESET, GAINS, 50, seed=4)
    for c in cases:
        m, s = c.overrides["mismatch"], c.overrides["sensing"]
        assert m["m2"] == m["I2"] and 0.8 <= m["m2"] <= 1.3 and 0.5 <= m["fv1"] <= 2.0
        assert 150.0 <= s["velocity_filter_hz"] <= 300.0 and s["delay_steps"] in (0, 1)
        assert 65536 <= s["encoder_counts"] <= 1048576 and isinstance(s["encoder_counts"], int)
        assert s["velocity"] == "difference"                   # the preset's chain, the set's ranges
        assert c.overrides["baselines"] == GAINS


def test_placements_are_an_axis_of_the_set_and_the_tuning_sample_is_its_hardest_chain():
    record = {**RECORD, "reference_offsets": [[0.0, 0.0], [0.0, 1.5]]}
    cases = set_cases(record, PRESET, GAINS, 40, seed=3)
    vertices = [c for c in cases if c.group == "vertex"]
    assert len(vertices) == 2 ** 6
    offsets = [tuple(c.overrides["reference_offset"]) for c in cases]
    assert set(offsets) == {(0.0, 0.0), (0.0, 1.5)}
    assert {offsets[k] for k in range(len(vertices), len(cases))} == {(0.0, 0.0), (0.0, 1.5)}  # drawn too
    sample = tuning_members(record, PRESET)
    assert len(sample) == 2 ** 4   # (m2, I2), fv1, filter ends, placements at the largest delay, coarsest encoder
    assert all(m["sensing"]["delay_steps"] == 1 and m["sensing"]["encoder_counts"] == 65536 for m in sample)
    assert {tuple(m["reference_offset"]) for m in sample} == {(0.0, 0.0), (0.0, 1.5)}
    assert "reference_offset" not in set_cases(RECORD, PRESET, GAINS, 2, seed=3)[0].overrides


def test_reference_offsets_are_validated_with_the_joint_count():
    from modelgen.uncertainty import parse_uncertainty
    from tsfuzzy.errors import ModelError

    u = parse_uncertainty({"reference_offsets": [[0, 0], [0, 1.5], [0, 1.5]]}, ["m2"], dt=1e-3, n=2)
    assert u.reference_offsets == ((0.0, 0.0), (0.0, 1.5)) and u.to_json()["reference_offsets"] == [[0, 0], [0, 1.5]]
    for bad, where in (([[0.0]], "reference_offsets[0]"), ([0.0, 1.0], "reference_offsets"),
                       ([[0.0, "x"]], "reference_offsets[0][1]")):
        with pytest.raises(ModelError) as exc:
            parse_uncertainty({"reference_offsets": bad}, ["m2"], dt=1e-3, n=2, file="arm.toml")
        assert f"arm.toml: [uncertainty].{where}" in str(exc.value) and exc.value.exit_code == 2


def _result(q, sat=0, diverged=False):
    late = {"rmse_q": q, "saturated_steps": sat, "rms_torque_rate": [100.0, 50.0]}
    return {"rmse_q": q, "diverged": diverged, "domain_exits": 3, "after_settle": late}


def test_the_statistics_leave_failed_members_out_and_count_them():
    cases = set_cases(RECORD, PRESET, GAINS, 0, seed=0)[:4]
    good = [[1e-5, 2e-5], [3e-5, 1e-5]]
    results = [{"controllers": {"ts_pdc": _result(good[0]), "pd": _result(good[0], sat=7),
                                "computed_torque": _result(good[0])}},
               {"controllers": {"ts_pdc": _result(good[1]), "pd": _result(good[1]), "computed_torque": _result(good[1])}},
               {"controllers": {"ts_pdc": _result([5e-5, 5e-5], sat=2), "pd": _result(None, diverged=True),
                                "computed_torque": _result(good[1])}},
               {"controllers": {"ts_pdc": _result(good[0]), "pd": _result(good[1]), "computed_torque": _result(good[0])}}]
    cert = {"per_delay": {"0": {"holds": True}, "1": {"holds": False}}}
    s = summarize_set(cases, results, {"ts_pdc": cert, "pd": None, "computed_torque": None})
    ts, pd = s["controllers"]["ts_pdc"], s["controllers"]["pd"]
    assert ts["failed"] == 1 and ts["saturated_after_settle"] == 1 and ts["worst_rmse_q"] == [3e-5, 2e-5]
    assert pd["failed"] == 2 and pd["median_rmse_q"] == pytest.approx([3e-5, 1e-5])  # runs 2 and 4: good[1]
    assert s["covered"]["ts_pdc"] == sum(c.overrides["sensing"]["delay_steps"] == 0 for c in cases)
    assert s["covered"]["pd"] == 0
    assert ts["failed_covered"] == int(cases[2].overrides["sensing"]["delay_steps"] == 0)
    assert covered(cases[0], None) is False and math.isclose(ts["median_domain_exit_steps"], 3.0)


def test_the_targets_over_the_set_compare_with_every_baseline_tuned_over_it():
    """Met only when the design never fails, its worst RMSE is at most every set-tuned baseline's on every
    joint (within the 5 % tie), and its worst torque rate within twice the set-tuned PD's."""
    from experiment.set_cases import set_targets

    def row(worst, rate=(100.0, 100.0), failed=0):
        return {"failed": failed, "runs": 10, "worst_rmse_q": list(worst), "worst_torque_rate": list(rate)}

    rows = {"ts_pdc": row((1.0, 1.04), (150.0, 190.0)), "pd_set": row((2.0, 2.0)), "computed_torque_set": row((1.5, 1.0)),
            "pid_set": row((3.0, 3.0)), "ct_pid_set": row((1.2, 1.1))}
    t = set_targets({"controllers": rows})
    assert t["never_saturates"]["met"] and t["worst_rmse_at_most_every_set_tuned_baseline"]["met"]
    assert "tie" in t["worst_rmse_at_most_every_set_tuned_baseline"]["detail"]
    assert t["torque_rate_within_limit"]["met"]
    rows["computed_torque_set"] = row((1.5, 0.98))        # 1.04 / 0.98 = 1.061: more than a tie
    rows["ts_pdc"] = row((1.0, 1.04), (150.0, 201.0), failed=1)
    t = set_targets({"controllers": rows})
    assert not t["worst_rmse_at_most_every_set_tuned_baseline"]["met"]
    assert not t["never_saturates"]["met"] and not t["torque_rate_within_limit"]["met"]
