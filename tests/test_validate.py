"""Every error of a model file before any work (issue 8, item 4).

``tsfuzzy validate MODEL`` (run by ``make model`` before ``modelgen build`` and by ``tsfuzzy pipeline``
before its first stage) runs every stage's own parser on the model file's tables: a bad ``[design]``,
``[scenario]``, ``[scenario.sensing]``, preset, baseline or reference key, or an unreachable path, is
exit 2 naming the file and the key, before any LMI solve and with nothing written. Also: lmi's errors
name the model file, and a joint-space reference's report does not compare with the seed's Tab. 1.
"""
from __future__ import annotations

import json
import re
import subprocess
from pathlib import Path

import pytest

from tsfuzzy.cli import run

ROOT = Path(__file__).resolve().parent.parent
TWO_LINK = ROOT / "models" / "two_link.toml"
ENERGY = ROOT / "models" / "two_link_energy.py"


def _model(tmp_path: Path, edit=None, append: str = "") -> Path:
    """The shipped two_link.toml, edited (a regex substitution that must match) and/or appended to."""
    text = TWO_LINK.read_text(encoding="utf-8")
    if edit:
        pattern, repl = edit
        text, count = re.subn(pattern, repl, text, count=1, flags=re.M)
        assert count == 1, pattern
    path = tmp_path / "two_link.toml"  # a model's name must equal its file's stem
    path.write_text(text + append, encoding="utf-8")
    return path


@pytest.fixture
def no_work(monkeypatch):
    """Validation must neither derive the model nor solve: both fail loudly if called."""
    import lmi.synthesis
    import tsfuzzy.__main__ as umbrella

    def forbidden(*a, **k):
        raise AssertionError("validation did work it must not do")

    monkeypatch.setattr(umbrella, "_built", forbidden)
    monkeypatch.setattr(lmi.synthesis, "design", forbidden)


def _validate(capsys, *argv) -> tuple[int, str]:
    from tsfuzzy.__main__ import main

    code = run(main, ["validate", *map(str, argv)])
    return code, capsys.readouterr().err


@pytest.mark.parametrize("edit, append, where, words", [
    pytest.param((r"^duration = 20\.0", "durration = 20.0"), "", "[scenario].durration", ["unknown key"],
                 id="scenario-typo"),
    pytest.param(None, '\n[scenario.sensing]\nvelocity = "diff"\n', "[scenario.sensing].velocity", ["'diff'"],
                 id="sensing-value"),
    pytest.param((r'^velocity = "difference"', 'velocity = "diff"'), "", "[scenario.sensing].velocity",
                 ["'diff'", "[scenario.presets.realistic]"], id="preset-sensing-value"),
    pytest.param((r"^settle_time = 2\.0 ", "settle_tme = 2.0 "), "", "[scenario].settle_tme",
                 ["unknown key", "[scenario.presets.realistic]"], id="preset-key"),
    pytest.param((r"^alpha = 0\.5 ", "alphaa = 0.5 "), "", "[design].alphaa", ["unknown key", "did you mean alpha?"],
                 id="design-key"),
    pytest.param((r"^zeta = 0\.3 ", 'shaping = "none"\nzeta = 0.3 '), "", "[design].shaping",
                 ['not read by method = "robust"', 'read by method = "theorem1"'], id="design-key-of-another-method"),
    pytest.param((r"^method = \"robust\"", 'method = "scheduled"'), "", "[design].scheduled_gain",
                 ['method = "scheduled"', "needs scheduled_gain"], id="design-method-switched"),
    pytest.param((r'^variant = "corrected"', 'variant = "as_printed"\nC_z = [[1, 0, 0, 0], [0, 1, 0, 0]]'), "",
                 "[design].C_z with [design].variant", ["corrected"], id="design-cross-rule-once-after-the-solve"),
    pytest.param((r"^implemented_loop = \"realistic\"", 'implemented_loop = "realstic"'), "",
                 "[design].implemented_loop", ["did you mean 'realistic'?"], id="design-preset-typo"),
    pytest.param((r"^alpha = 0\.5 ", "alpha = -1 "), "", "[design].alpha", ["must be ≥ 0"], id="design-value"),
    pytest.param((r"^velocity_filter_hz = \[150\.0, 300\.0\]", "velocity_filter_hz = [200.0, 200.0]"),
                 "\n[design.set_lyapunov]\nfilter_segments = 2\n", "[design].set_lyapunov.filter_segments",
                 ["[uncertainty.sensing].velocity_filter_hz"], id="design-segments-without-a-filter-range"),
    pytest.param((r"^start = \[-0\.25, -0\.6\]", "start = [-0.25, -0.95]"), "", "[scenario.reference]",
                 ["unreachable", "t = 0.000 s"], id="unreachable-path"),
    pytest.param((r"^pd_kp = 1000\.0", "pd_kp = -1"), "", "[scenario.baselines].pd_kp", ["must be ≥ 0, got -1"],
                 id="baseline-value"),
])
def test_every_bad_key_is_exit_2_naming_file_and_key_before_any_work(tmp_path, capsys, no_work, edit, append,
                                                                   where, words):
    path = _model(tmp_path, edit, append)
    code, err = _validate(capsys, path)
    assert code == 2, err
    assert f"error: {path}: {where}" in err, err
    for w in words:
        assert w in err, err
    assert err.count("error:") == 1, err  # one mistake, one message (not repeated for every preset)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["two_link.toml"]  # nothing written


def test_errors_of_several_tables_are_all_reported(tmp_path, capsys, no_work):
    path = _model(tmp_path, (r"^alpha = 0\.5 ", "alphaa = 0.5 "),
                  '\n[scenario.sensing]\ndelay_steps = 3\n')
    text = path.read_text(encoding="utf-8").replace("durations = [5.0, 3.0, 10.0]", "durations = [5.0, 3.0]")
    path.write_text(text, encoding="utf-8")
    code, err = _validate(capsys, path)
    assert code == 2
    for where in ("[design].alphaa", "[scenario.sensing].delay_steps", "[scenario.reference].durations"):
        assert f"error: {path}: {where}" in err, err


@pytest.mark.parametrize("model", [TWO_LINK, ENERGY, *(ROOT / "models" / f"{name}.toml" for name in
                                                         ("three_link", "two_link_urdf", "spatial_arm"))],
                         ids=lambda p: p.name)
def test_the_shipped_models_are_valid_without_deriving_them(capsys, no_work, model):
    code, err = _validate(capsys, model)
    assert code == 0 and not err, err


def test_set_options_are_checked_as_the_stages_apply_them(capsys, no_work):
    code, err = _validate(capsys, TWO_LINK, "--set-scenario", "dt=-1")
    assert code == 2 and f"{TWO_LINK}: [scenario].dt" in err, err
    code, err = _validate(capsys, TWO_LINK, "--set-design", "zoh_radius=2")
    assert code == 2 and "[design].zoh_radius" in err, err


def test_pipeline_validates_before_the_first_stage(tmp_path, capsys, no_work):
    from tsfuzzy.__main__ import main

    path = _model(tmp_path, (r"^duration = 20\.0", "durration = 20.0"))
    out = tmp_path / "out"
    code = run(main, ["pipeline", str(path), "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and f"{path}: [scenario].durration" in err, err
    assert not out.exists()  # not even model.json: the typo was found before modelgen ran


def test_make_model_validates_before_modelgen_build(tmp_path):
    """The model target's recipe, dry run (make -n executes nothing): validate first, then build."""
    path = _model(tmp_path)
    r = subprocess.run(["make", "-n", "-W", str(path), "model", f"MODEL={path}"], cwd=ROOT,
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
    lines = r.stdout.splitlines()
    val = [i for i, line in enumerate(lines) if f"-m tsfuzzy validate {path}" in line]
    build = [i for i, line in enumerate(lines) if f"-m modelgen build {path}" in line]
    assert val and build and val[0] < build[0], r.stdout


# --- the cheap model part is model.json's ----------------------------------------------------------------------


@pytest.fixture(scope="module")
def two_link_json(two_link_modelgen):
    """The shipped two-link model.json, from the session's in-memory derivation (tests/conftest.py)."""
    from modelgen.model import to_json

    return to_json(two_link_modelgen)


def test_the_file_part_is_what_model_json_says(two_link_json):
    from modelgen.spec import load_model
    from modelgen.model import file_part

    part = file_part(load_model("models/two_link.toml"))
    for key in ("name", "model_file", "n", "params", "design", "scenario"):
        assert part[key] == two_link_json[key], key
    assert part["dynamics"]["params"] == two_link_json["dynamics"]["params"]


# --- lmi names the model file ------------------------------------------------------------------------------------


def test_lmi_errors_name_the_model_file(tmp_path, capsys, two_link_json):
    from lmi.__main__ import main

    model = {**two_link_json, "design": {**two_link_json["design"], "alpha": -1}}
    path = tmp_path / "model.json"
    path.write_text(json.dumps(model), encoding="utf-8")
    code = run(main, [str(path), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 2
    assert "error: models/two_link.toml: [design].alpha: must be ≥ 0, got -1" in err, err
    assert not (tmp_path / "out").exists()
    # without model_file (a hand-made model.json): the file given
    del model["model_file"]
    path.write_text(json.dumps(model), encoding="utf-8")
    assert run(main, [str(path), "--out", str(tmp_path / "out")]) == 2
    assert f"error: {path}: [design].alpha" in capsys.readouterr().err


# --- a joint-space reference is not the seed's experiment --------------------------------------------------------


def _exp(reference_kind: str) -> tuple[dict, dict]:
    from experiment.run import _tab1
    from harness.scenario import parse_scenario

    def entry(q):
        return {"rmse_q": [q, q], "rmse_dq": [1e-3, 1e-3], "max_abs_u": [5.0, 3.0], "saturated_steps": 0,
                "domain_exits": 0, "diverged": False}

    entries = {"ts_pdc": entry(3e-5), "pd": entry(3e-4), "computed_torque": entry(1e-3)}
    t1 = _tab1(entries, reference_kind)
    t1["matches_report_json"] = "yes"
    sc = parse_scenario({}, n=2, params=["m1", "m2"], file="x.py").to_json()
    exp = {"name": "two_link_energy", "design_file": "build/two_link_energy/design.json", "set": [],
           "model_sha256": "0" * 64, "scenario": sc, "tab1": t1}
    return {"n": 2}, exp


def test_a_joint_space_reference_has_no_seed_comparison(no_work):
    from experiment.report import _header_section, _tab1_section

    design, exp = _exp("sines")
    assert "seed" not in exp["tab1"] and "vs_seed" not in exp["tab1"]
    assert exp["tab1"]["target_met"]  # against the better baseline only
    text = "\n".join(_header_section(design, exp) + _tab1_section(design, exp))
    for phrase in ("the seed's experiment", "seed paper Tab. 1", "vs the seed", "RMSE q / seed",
                   "at most the seed's", "Literature values"):
        assert phrase not in text, phrase
    assert "vs both baselines" in text and "at most the better baseline's" in text


def test_the_seeds_path_still_compares_with_the_seed():
    from experiment.report import _header_section, _seed_model, _tab1_section

    design, exp = _exp("path")
    design = {**design, "params": _seed_model()[1]}  # the seed model's robot on the seed's path
    assert exp["tab1"]["seed"]["rmse_q"] and len(exp["tab1"]["vs_seed"]) == 2
    text = "\n".join(_header_section(design, exp) + _tab1_section(design, exp))
    assert "this is the seed paper's arm" in text and "seed paper Tab. 1" in text


def test_the_python_example_without_link_lengths_gets_the_joint_space_reference():
    """What experiment.run keys the decision on: codegen's resolved reference kind."""
    from codegen.reference import reference_options
    from modelgen.spec import load_model
    from modelgen.model import file_part

    part = file_part(load_model(ENERGY))
    assert reference_options(part)["kind"] == "sines"
    part = file_part(load_model(TWO_LINK))
    assert reference_options(part)["kind"] == "path"
