"""REPORT.md for any arm (experiment/report.py), from small synthetic inputs: no harness run, seconds.

The title is the model's name and description; the seed paper's Tab. 1 appears, and counts in the
target, only for the seed's arm (the shipped seed model's robot parameters and the seed's path, see
:func:`experiment.report.seed_arm`); a missed target says what to try next.
"""
from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def _entry(q, *, sat=0, rate=None, late_q=None):
    e = {"rmse_q": list(q), "rmse_dq": [1e-3, 1e-3], "max_abs_u": [5.0, 3.0], "saturated_steps": sat,
         "domain_exits": 0, "diverged": False}
    if late_q is not None:
        e["after_settle"] = {"rmse_q": list(late_q), "rows": 100, "saturated_steps": sat,
                             "rms_torque_rate": rate or [100.0, 100.0]}
    return e


def _inputs(ts_q, *, params=None, reference=None, description=None, name="two_link", pd_q=(3e-4, 3e-4)):
    """(design, experiment dict) with Tab. 1 made by experiment.run._tab1 (the seed's path)."""
    from experiment.report import _seed_model
    from experiment.run import _tab1
    from harness.scenario import parse_scenario

    seed = _seed_model()
    assert seed is not None, "the shipped seed model models/two_link.toml does not load"
    entries = {"ts_pdc": _entry(ts_q), "pd": _entry(pd_q), "computed_torque": _entry([1e-3, 1e-3])}
    t1 = _tab1(entries, "path")
    t1["matches_report_json"] = "identical to report.json"
    sc = parse_scenario({}, n=2, params=list(seed[1]), file="x.toml").to_json()
    design = {"n": 2, "name": name, "params": dict(params or seed[1]),
              "model_file": str(ROOT / "models" / "two_link.toml"),
              "scenario": {"reference": dict(reference or {}), "presets": {"realistic": {}}},
              "design_options": {"scheduled_gain": {"omega": [220.0, 300.0], "damping": [0.55, 0.55]},
                                 "implemented_loop": {"preset": "realistic"}}}
    if description is not None:
        design["description"] = description
    exp = {"name": name, "design_file": f"build/{name}/design.json", "set": [], "model_sha256": "0" * 64,
           "scenario": sc, "tab1": t1}
    return design, exp


def _text(design, exp) -> str:
    from experiment.report import _header_section, _tab1_section

    return "\n".join(_header_section(design, exp) + _tab1_section(design, exp))


def test_the_title_is_the_model_name_and_description():
    design, exp = _inputs([3e-5, 3e-5])
    title = _text(design, exp).splitlines()[0]
    assert title.startswith("# two_link: ") and "Seed paper robot" in title  # the model file's description
    assert "reproduced" not in title
    design, exp = _inputs([3e-5, 3e-5], description="heavy payload arm", name="payload_arm")
    assert _text(design, exp).splitlines()[0] == "# payload_arm: heavy payload arm"


def test_the_seed_model_gets_the_seed_papers_tab1():
    design, exp = _inputs([3e-5, 3e-5])
    text = _text(design, exp)
    assert "seed paper Tab. 1 †" in text and "4.6657e-04" in text and "RMSE q / seed" in text
    assert "This is the seed paper's arm" in text and "models/two_link.toml" in text
    assert "**Target met**" in text and "What to try next" not in text


def test_a_modified_arm_gets_no_seed_column_and_says_why():
    from experiment.report import _seed_model

    params = {**_seed_model()[1], "m2": 1.5}
    # its design beats both baselines but is above the seed's published RMSE: not its target
    design, exp = _inputs([5e-4, 5e-5], params=params, pd_q=(8e-4, 8e-4))
    assert not exp["tab1"]["target_met"]  # experiment.run compared it with the seed (any Cartesian path)
    text = _text(design, exp)
    for phrase in ("seed paper Tab. 1", "4.6657e-04", "RMSE q / seed", "at most the seed's", "Literature values"):
        assert phrase not in text, phrase
    assert "Not the seed paper's arm" in text and "m2 = 1.5 (seed 1)" in text
    assert "**Target met**" in text


def test_another_path_is_not_the_seeds_arm():
    from experiment.report import seed_arm

    design, _ = _inputs([3e-5, 3e-5], reference={"radius": 0.2})
    seed, why = seed_arm(design)
    assert not seed and "radius" in why
    assert seed_arm({**design, "n": 3})[0] is False
    assert seed_arm(_inputs([3e-5, 3e-5])[0]) == (True, pytest.approx(
        "the robot parameters of the seed model `models/two_link.toml` and the seed's Cartesian path"))


def test_a_missed_target_says_what_to_try_next():
    design, exp = _inputs([6e-4, 2e-5])  # joint 1 above the PD (3e-4) and the seed
    text = _text(design, exp)
    assert "**Target missed**" in text and "What to try next" in text
    assert "`[design].scheduled_gain` omega at joint(s) 1" in text
    assert "python -m experiment.schedule_search build/two_link/design.json --preset realistic" in text


def test_a_missed_preset_target_says_what_to_try_next():
    from experiment.report import _advice_lines, preset_advice
    from experiment.run import preset_verdict

    entries = {"ts_pdc": _entry([1e-4, 1e-4], late_q=[3e-5, 9e-5], rate=[500.0, 100.0]),
               "pd_tuned": _entry([1e-4, 1e-4], late_q=[5e-5, 5e-5], rate=[200.0, 200.0]),
               "computed_torque_tuned": _entry([1e-4, 1e-4], late_q=[4e-5, 6e-5], rate=[300.0, 300.0])}
    pr = {"verdict": preset_verdict(entries), "entries": entries}
    assert not pr["verdict"]["target_met"]
    design, _ = _inputs([3e-5, 3e-5])
    text = "\n".join(_advice_lines(preset_advice(design, "realistic", pr)))
    assert "What to try next" in text and "omega at joint(s) 2" in text
    assert "--relative-to 4e-05,5e-05" in text and "--max-torque-rate 400,400" in text  # the verdict's own targets
    assert "damping" in text  # the torque rate above twice the tuned PD's
    met = {"verdict": {"target_met": True, "reason": ""}, "entries": entries}
    assert preset_advice(design, "realistic", met) == []
