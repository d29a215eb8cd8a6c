"""The experiment stage (experiment/): the seed's scenario at a short
duration, the H∞ check, the figures, the Monte Carlo's determinism and the command line.

Everything is built fresh in a temporary folder through the stages' command lines (modelgen → lmi →
codegen), like tests/test_harness.py; ``TSFUZZY_DESIGN=path/to/design.json`` tests another design (tests/conftest.py).
Runs are 2 s at the model's dt; the Monte Carlo has 4 runs.
"""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

import experiment as X
from experiment.figures import FIGURES, planar_fk
from harness import CONTROLLERS, compile_harness, scenario_with
from tests.helpers import run_cli
from tsfuzzy.cli import merged

MODEL = "models/two_link.toml"
DURATION = 2.0
SET = [f"duration={DURATION}"]


_cli = run_cli


@pytest.fixture(scope="module")
def built(two_link_build, tmp_path_factory):
    """(design dict, design.json path, generated C folder, harness binary)."""
    design, design_path, gen = two_link_build
    binary = compile_harness(design["name"], gen, tmp_path_factory.mktemp("experiment_bin") / "harness")
    return design, design_path, gen, binary


@pytest.fixture(scope="module")
def result(built, tmp_path_factory):
    """The whole experiment, 2 s runs, 4 Monte Carlo runs, through the CLI (2 workers)."""
    _, design_path, gen, _ = built
    out = tmp_path_factory.mktemp("exp_out")
    r = _cli("-m", "experiment", str(design_path), "--out", str(out), "--generated", str(gen),
             "--set", SET[0], "--runs", "4", "--seed", "7", "--workers", "2", "--docs", str(out / "docs"), "--no-tune")
    assert r.returncode == 0, r.stdout + r.stderr
    return out, json.loads((out / "experiment.json").read_text()), r.stdout


# ----------------------------------------------------------------------------------------------
# the scenario and the H-infinity check


def test_scenario_tracking_bound_from_the_certificate(built, result):
    """With zero initial error the certificate gives ‖e‖₂ ≤ ζ ‖w‖₂ over any horizon, i.e. for the
    RMS values over the run: sqrt(Σ_j rmse_q,j² + rmse_dq,j²) ≤ ζ · rms|w|. The bound scales with the
    run's own disturbance; the scenario's initial error must be zero for it to apply."""
    design = built[0]
    _, exp, _ = result
    scn = scenario_with(design, {"duration": DURATION})
    assert not any(scn.initial_error), "the shipped scenario starts on the reference"
    ts = exp["tab1"]["controllers"]["ts_pdc"]
    assert not ts["diverged"]
    e_rms = math.sqrt(sum(v * v for v in ts["rmse_q"] + ts["rmse_dq"]))
    w = scn.disturbance()
    w_rms = math.sqrt(float(np.mean(np.sum(w ** 2, axis=1))))
    assert e_rms <= float(design["zeta"]) * w_rms
    assert ts["domain_exits"] == 0 and ts["saturated_steps"] == 0
    assert exp["scenario"]["duration"] == DURATION


def test_certified_design_not_worse_than_the_better_baseline(result):
    """Against the model file's (untuned) baselines, in the ideal loop: same run, disturbance and limits.
    The tuned baselines are compared in the full experiment (tests below, and REPORT.md)."""
    _, exp, _ = result
    t1 = exp["tab1"]
    q = np.array(t1["controllers"]["ts_pdc"]["rmse_q"])
    better = t1["better_baseline"]
    assert better in X.BASELINES
    assert np.all(q <= np.array(t1["controllers"][better]["rmse_q"]))
    assert all(r <= 1.0 for r in t1["vs_better_baseline"])


def test_measured_hinf_ratio_below_zeta(built, result):
    design = built[0]
    _, exp, _ = result
    h = exp["hinf"]
    zeta = float(design["zeta"])
    assert h["zeta"] == zeta
    groups = {r["group"] for r in h["cases"]}
    assert {"scenario", "sinusoid", "peak", "step", "noise", "sampling"} <= groups
    for r in h["cases"]:
        t = r["controllers"]["ts_pdc"]
        assert t["w_l2"] > 0, r["key"]
        assert not t["diverged"], r["key"]
        assert 0 < t["ratio"] <= zeta, (r["key"], t["ratio"], zeta)
    assert h["holds"] and h["largest_ratio"] <= zeta
    # the worst-direction sinusoid at the frozen path peak comes close to that frozen gain (a sanity
    # check of the measurement: it is the largest ratio of the sweep within a factor 2)
    peak = max(r["controllers"]["ts_pdc"]["ratio"] for r in h["cases"] if r["group"] == "peak")
    assert peak >= 0.5 * h["frozen_path"]["peak_gain_sampled"]
    # every frozen vertex loop in continuous time is below zeta (the LMI holds at every vertex)
    assert h["frozen_vertex"]["peak_gain_continuous"] < zeta


def test_norms_match_a_recorded_trajectory(built, tmp_path):
    """‖e‖₂ from the report's RMSEs equals dt·Σ|x − x_r|² of the CSV; ‖w‖₂ is dt·Σ|w_k|²."""
    from harness import read_trajectory, run_harness

    design, _, gen, binary = built
    over = {"duration": 1.0, "initial_error": 0.0, "noise_amplitude": 0.3, "noise_seed": 5}
    scn = scenario_with(design, over)
    run_harness(design, scn, out_dir=tmp_path / "csv", gen_dir=gen, binary=binary, csv=True, controllers=["ts_pdc"])
    tr = read_trajectory(tmp_path / "csv" / "trajectory_ts_pdc.csv")
    e_l2 = math.sqrt(scn.dt * float(np.sum((tr["x"] - tr["xr"]) ** 2)))
    from experiment import cases

    cases._init(design, str(gen), str(binary), over, True)
    res = cases._run_case(X.Case("k", "k", {}, "g"))
    t = res["controllers"]["ts_pdc"]
    assert t["p_l2"] == pytest.approx(e_l2, rel=1e-9)
    assert t["w_l2"] == pytest.approx(math.sqrt(scn.dt * float(np.sum(scn.disturbance() ** 2))), rel=1e-12)


def test_memberships_sum_to_one_and_fk(built):
    design = built[0]
    rng = np.random.default_rng(0)
    Xs = rng.uniform(-1, 1, size=(50, 2 * int(design["n"])))
    h, v = X.memberships_at(design, Xs)
    assert h.shape[1] == design["rules"]["A"] and v.shape[1] == design["rules"]["E"]
    assert np.allclose(h.sum(axis=1), 1.0) and np.allclose(v.sum(axis=1), 1.0)
    assert np.all(h >= 0) and np.all(v >= 0)
    # the arm hangs down at q = 0; q1 = pi/2 points it along +x
    assert np.allclose(planar_fk([[0.0, 0.0]], [0.5, 0.5]), [[0.0, -1.0]])
    assert np.allclose(planar_fk([[math.pi / 2, 0.0]], [0.5, 0.5]), [[1.0, 0.0]])
    assert np.allclose(planar_fk([[0.0, math.pi / 2, 0.0]], [1.0, 1.0, 1.0]), [[2.0, -1.0]])


# ----------------------------------------------------------------------------------------------
# outputs


@pytest.mark.slow
def test_figures_are_real_images(result):
    import matplotlib.image as mpimg

    out, exp, _ = result
    assert exp["figures"] == FIGURES
    for key, fname in FIGURES.items():
        p = out / fname
        assert p.is_file(), fname
        data = p.read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n", fname
        assert len(data) > 8_000, (fname, len(data))
        img = mpimg.imread(p)
        assert img.ndim == 3 and img.shape[0] > 300 and img.shape[1] > 500, (fname, img.shape)
        colours = np.unique(img[..., :3].reshape(-1, 3), axis=0)
        assert len(colours) > 20, (fname, len(colours))  # axes, lines in several colours, text


def test_report_md_links_every_figure_and_table(result):
    out, exp, stdout = result
    text = (out / "REPORT.md").read_text()
    for fname in FIGURES.values():
        assert f"]({fname})" in text
    for heading in ("## Tab. 1", "## H∞ check", "## Robustness", "## Monte Carlo", "## Design summary"):
        assert heading in text
    assert "4.6657e-04" in text and "seed paper" in text  # the literature column, labelled as such
    assert "Target met" in text or "Target missed" in text
    # the robustness table has every factor of both groups, each with all three controllers
    rob = exp["robustness"]["cases"]
    assert len(rob) == 1 + len(X.ROBUST_FACTORS) * len(exp["robustness"]["groups"])
    assert {r["overrides"].get("mismatch", {}).get("m2") for r in rob} >= set(X.ROBUST_FACTORS)
    assert all(set(r["controllers"]) == set(CONTROLLERS) for r in rob)
    assert "Monte Carlo" in stdout and "wrote" in stdout
    # no harness-stage outputs are written by the experiment
    assert not (out / "report.json").exists() and not list(out.glob("trajectory_*.csv"))


def test_l2_ratio_after_settling_matches_a_recorded_trajectory(built, tmp_path):
    """The preset table's ‖e_q‖₂/‖w‖₂ after settling is the CSV's angle error over the rows t ≥ settle_time
    against the same rows' disturbance samples; a diverged run, or one without disturbance, has none."""
    from experiment.run import l2_ratios
    from harness import read_trajectory, run_harness

    design, _, gen, binary = built
    over = {"duration": 1.0, "settle_time": 0.4, "initial_error": [0.01, -0.01, 0.0, 0.0]}
    scn = scenario_with(design, over)
    rep = run_harness(design, scn, out_dir=tmp_path / "csv", gen_dir=gen, binary=binary, csv=True,
                      controllers=["ts_pdc"])
    tr = read_trajectory(tmp_path / "csv" / "trajectory_ts_pdc.csv")
    first, n = scn.settle_row, int(design["n"])
    e = (tr["x"] - tr["xr"])[first:, :n]
    w = scn.disturbance()[first:first + len(e)]
    entries = {c["controller"]: c for c in rep.report["controllers"]}
    r = l2_ratios(entries, scn.disturbance(), first)
    assert r["ts_pdc"] == pytest.approx(math.sqrt(float(np.sum(e ** 2)) / float(np.sum(w ** 2))), rel=1e-9)
    assert l2_ratios({"x": {**entries["ts_pdc"], "diverged": True}}, scn.disturbance(), first) == {"x": None}
    assert l2_ratios(entries, np.zeros_like(scn.disturbance()), first) == {"ts_pdc": None}   # no w: no ratio


def test_docs_copy(built, result):
    out, _, _ = result
    name = built[0]["name"]
    md = (out / "docs" / f"{name}_REPORT.md").read_text()
    png = out / "docs" / f"{name}_path.png"
    assert png.read_bytes() == (out / "path.png").read_bytes()
    assert f"]({name}_path.png)" in md and "](joint_angles.png)" not in md


def test_monte_carlo_is_deterministic_for_a_seed(built):
    design, _, gen, binary = built
    base = {"duration": 1.0}
    a = X.monte_carlo_cases(design, 4, seed=11)
    b = X.monte_carlo_cases(design, 4, seed=11)
    c = X.monte_carlo_cases(design, 4, seed=12)
    assert [x.overrides for x in a] == [x.overrides for x in b]
    assert [x.overrides for x in a] != [x.overrides for x in c]
    for case in a:
        m = case.overrides["mismatch"]
        assert set(m) == set(X.mc_params(design)) and {"m2", "fv1", "fv2"} <= set(m)
        assert all(1 - X.MC_SPREAD <= f <= 1 + X.MC_SPREAD for f in m.values())
    r2 = X.run_cases(design, a, gen_dir=gen, binary=binary, base=base, workers=2)
    r1 = X.run_cases(design, b, gen_dir=gen, binary=binary, base=base, workers=1)
    strip = lambda rs: [{k: v for k, v in r.items() if k != "wall_s"} for r in rs]  # noqa: E731
    assert strip(r1) == strip(r2)  # bit-identical, whatever the pool
    s = X.summarize_mc(r1, ["ts_pdc", "pd", "computed_torque"])
    assert s["ts_pdc"]["runs"] == 4
    assert s["ts_pdc"]["worst_rmse_q_norm"] >= s["ts_pdc"]["median_rmse_q_norm"] > 0


def test_cli_monte_carlo_summary_is_reproducible(result):
    _, exp, _ = result
    mc = exp["monte_carlo"]
    assert mc["runs"] == 4 and mc["seed"] == 7 and len(mc["cases"]) == 4
    again = X.monte_carlo_cases({"n": 2, "dynamics": {"params": list(exp["plant_params"])}}, 4, 7)
    assert [c.overrides for c in again] == [r["overrides"] for r in mc["cases"]]


# ----------------------------------------------------------------------------------------------
# the command line


@pytest.mark.parametrize("args", [
    ["--runs", "-1"],
    ["--workers", "0"],
    ["--seed", "-3"],
    ["--set", "bogus=1"],
    ["--set", "duration=0"],
    ["--set", "mismatch.nope=1.1"],
    ["--no-such-option"],
])
def test_bad_options_exit_2_and_write_nothing(built, tmp_path, args):
    _, design_path, gen, _ = built
    out = tmp_path / "out"
    r = _cli("-m", "experiment", str(design_path), "--out", str(out), "--generated", str(gen), *args)
    assert r.returncode == 2, r.stdout + r.stderr
    assert r.stderr.startswith("error:")
    assert not out.exists() or not any(out.iterdir())


def test_missing_design_exits_2(tmp_path):
    r = _cli("-m", "experiment", str(tmp_path / "nope" / "design.json"))
    assert r.returncode == 2 and "error:" in r.stderr


# ----------------------------------------------------------------------------------------------
# tuned baselines and presets


def test_tuning_score_excludes_saturated_and_diverged_runs():
    from experiment.tuning import score
    ok = {"diverged": False, "after_settle": {"rmse_q": [1e-4, 3e-4], "saturated_steps": 0}}
    assert score(ok) == 3e-4
    assert score({**ok, "after_settle": {"rmse_q": [1e-4, 3e-4], "saturated_steps": 2}}) == math.inf
    assert score({**ok, "diverged": True}) == math.inf
    assert score({"diverged": False, "after_settle": {"rmse_q": [None, None], "saturated_steps": 0}}) == math.inf


def test_tuning_improves_on_its_grid_and_reports_what_it_ran(built, monkeypatch):
    """A small grid and one step size on a 1 s run: the local search never ends worse than the grid,
    the result is the best run it made, and re-running the tuned gains gives the same score."""
    from experiment import tuning
    design, _, gen, binary = built
    monkeypatch.setattr(tuning, "GRIDS", {"pd": ((500.0, 2000.0), (10.0, 30.0))})
    monkeypatch.setattr(tuning, "STEPS", (2.0,))
    monkeypatch.setattr(tuning, "MAX_BATCHES", 2)
    base = {"duration": 1.0, "settle_time": 0.5, "initial_error": [0.02, 0.0, 0.0, 0.0],
            "sensing": {"encoder_counts": 2**16, "velocity": "difference", "velocity_filter_hz": 200.0}}
    r = tuning.tune(design, "pd", gen_dir=gen, binary=binary, base=base, workers=1)
    assert math.isfinite(r["score"]) and r["score"] <= r["grid_best"]["score"]
    assert 4 <= r["evaluations"] <= 4 + 2 * 8
    again = X.run_cases(design, [X.Case("again", "again", {"baselines": r["gains"]}, "", ("pd",))], gen_dir=gen,
                        binary=binary, base=base, workers=1)[0]["controllers"]["pd"]
    assert tuning.score(again) == r["score"]


def test_preset_verdict_follows_the_numbers():
    from experiment.run import preset_verdict
    def e(q, sat=0, rate=(100.0, 100.0)):
        return {"diverged": False, "after_settle": {"rows": 10, "rmse_q": list(q), "saturated_steps": sat,
                                                    "rms_torque_rate": list(rate)}}
    good = {"ts_pdc": e([1e-5, 2e-5]), "pd_tuned": e([2e-5, 3e-5]), "computed_torque_tuned": e([3e-5, 3e-5])}
    assert preset_verdict(good)["target_met"]
    worse = {**good, "ts_pdc": e([1e-5, 4e-5])}
    v = preset_verdict(worse)
    assert not v["target_met"] and "joint(s) 2" in v["reason"]
    assert not preset_verdict({**good, "ts_pdc": e([1e-5, 2e-5], sat=3)})["target_met"]
    assert not preset_verdict({**good, "ts_pdc": e([1e-5, 2e-5], rate=(100.0, 250.0))})["target_met"]


def test_presets_are_checked_before_any_work(built, tmp_path):
    """A missing preset or a bad key inside one is exit 2 naming it, before the harness runs."""
    from harness import preset
    from tsfuzzy.errors import ModelError
    design = built[0]
    assert preset(design, "realistic")["sensing"]["delay_steps"] == 1
    with pytest.raises(ModelError, match=r"\[scenario.presets\].*'nope'"):
        preset(design, "nope")
    bad = json.loads(json.dumps(design))
    bad["scenario"]["presets"]["realistic"]["sensing"]["delay_steps"] = 3
    with pytest.raises(ModelError, match=r"\[scenario.sensing\].delay_steps"):
        preset(bad, "realistic")
    path = tmp_path / "design.json"
    path.write_text(json.dumps(bad))
    r = _cli("-m", "experiment", str(path), "--out", str(tmp_path / "out"), "--generated", str(built[2]))
    assert r.returncode == 2 and "delay_steps" in r.stderr and not (tmp_path / "out").exists()


def test_sensitivity_points_are_valid_scenarios_and_coverage_is_honest(built):
    """Every point of the sweep is a valid scenario (the filter kept below Nyquist), and only a point
    with a loop the certificate covers counts as covered: the ideal one (exact state, no delay, its dt)
    or the implemented one (the preset's delay, velocity estimate, filter and dt; any encoder)."""
    from experiment import sweeps
    from harness import preset
    design = built[0]
    real = preset(design, "realistic")
    cases = sweeps.sensitivity_cases(real, {"pd_kp": 7000.0, "pd_kd": 30.0})
    assert {c.group for c in cases} == {"delay", "rate", "encoder"}
    scns = [scenario_with(design, merged(real, c.overrides)).to_json() for c in cases]
    for c, s in zip(cases, scns):
        assert s["sensing"]["velocity_filter_hz"] < 0.5 / s["dt"], c.key
        assert c.controllers == sweeps.CONTROLLERS
    cl = design["certified_loop"]
    covered = {c.key for c, s in zip(cases, scns) if sweeps.covered(s, cl)}
    same_loop = {c.key for c, s in zip(cases, scns)
                 if s["dt"] == cl["implemented"]["dt"] and s["sensing"]["delay_steps"] == cl["implemented"]["delay_steps"]
                 and s["sensing"]["velocity_filter_hz"] == cl["implemented"]["velocity_filter_hz"]}
    assert covered == same_loop and covered  # the 1 kHz, one-delay points: every encoder, not delay 0 or 2 kHz
    assert not any(sweeps.covered(s, {k: v for k, v in cl.items() if k != "implemented"}) for s in scns)
    ideal = scenario_with(design, {}).to_json()
    assert sweeps.covered(ideal, design["certified_loop"])
    assert not sweeps.covered(ideal, {**design["certified_loop"], "dt": 2e-3})


def test_sensitivity_summary_and_figure(tmp_path):
    from experiment import sweeps
    from experiment.figures import fig_sensitivity
    cases = sweeps.sensitivity_cases({"sensing": {"velocity": "difference", "velocity_filter_hz": 200.0}}, {})
    ok = {"diverged": False, "after_settle": {"rmse_q": [1e-4, 2e-4], "saturated_steps": 0}}
    sat = {"diverged": False, "after_settle": {"rmse_q": [1e-4, 2e-4], "saturated_steps": 5}}
    results = [{"controllers": {"ts_pdc": sat if i % 3 == 0 else ok, "pd": ok, "computed_torque": ok}}
               for i in range(len(cases))]
    scns = [{"dt": c.overrides.get("dt", 1e-3), "sensing": {"delay_steps": 0, "encoder_counts": 0, "velocity": "exact",
                                                             **(c.overrides.get("sensing") or {})}} for c in cases]
    summ = sweeps.summarize(cases, results, scns, {"dt": 1e-3})
    assert [p["x"] for p in summ["rate"]] == list(sweeps.RATES_HZ)
    assert summ["delay"][0]["rmse_q_worst"]["ts_pdc"] is None and summ["delay"][0]["rmse_q_worst"]["pd"] == 2e-4
    path = fig_sensitivity(summ, tmp_path / "s.png", title="t")
    assert path.stat().st_size > 10_000


# ----------------------------------------------------------------------------------------------
# the frozen-loop analysis (experiment/analysis.py)


def test_largest_singular_values_are_numpys():
    """The closed-form σ_max (Gram matrices of size 1 to 3, eigvalsh above) is the SVD's, and the pruned
    search (Frobenius bounds) finds the same maximum at the same point."""
    from experiment.analysis import _sigma_max, _sigma_max_where_needed

    rng = np.random.default_rng(1)
    for p, n in ((6, 3), (4, 2), (3, 1), (5, 4), (2, 3), (1, 1)):
        G = rng.standard_normal((7, 60, p, n)) + 1j * rng.standard_normal((7, 60, p, n))
        G[:, 10] *= 5.0  # a peak
        ref = np.linalg.norm(G, ord=2, axis=(-2, -1))
        assert np.allclose(_sigma_max(G), ref, rtol=1e-13, atol=0.0)
        pruned = _sigma_max_where_needed(G)
        assert np.array_equal(np.argmax(pruned, axis=1), np.argmax(ref, axis=1))
        assert np.allclose(pruned.max(axis=1), ref.max(axis=1), rtol=1e-13, atol=0.0)


def test_modal_responses_equal_the_linear_solves(built):
    """The frozen vertex loops' responses from their modes equal a linear solve per frequency."""
    from experiment.analysis import _Frozen, _grid, frozen_pairs, performance_output

    design = built[0]
    fp = frozen_pairs(design)
    fr = _Frozen(fp["A"], fp["E"], np.asarray(design["B"], float), np.asarray(design["D"], float), fp["F"], 1e-3,
                 performance_output(design))
    om = np.broadcast_to(_grid(1e-3, 50), (len(fr), 50))
    for sampled in (False, True):
        G, ref = fr.response(om, sampled), fr._solved(om, sampled, np.arange(len(fr)))
        assert np.allclose(G, ref, rtol=1e-9, atol=1e-12 * np.abs(ref).max())


def test_frozen_pairs_follow_the_certificates_premise_set(built):
    """Over the E polytope (design.json premise_set.used), the vertex pairs are (A corner, polytope vertex)
    with E and the gains interpolated there; otherwise the box corners."""
    from experiment.analysis import frozen_pairs, vertex_analysis

    design = built[0]
    box = frozen_pairs(design)
    nA, nE = len(design["A_vertices"]), len(design["E_vertices"])
    assert box["set"] == "box" and len(box["pairs"]) == nA * nE
    prem = [p for p in design["premises"] if p["matrix"] == "E"]
    lo, hi = [p["min"] for p in prem], [p["max"] for p in prem]
    poly = {"premises": [p["name"] for p in prem], "vertices": [lo, hi, [(a + b) / 2 for a, b in zip(lo, hi)]]}
    d = {**design, "E_polytope": poly, "premise_set": {"used": "polytope"}}
    fp = frozen_pairs(d)
    assert fp["set"] == "polytope" and fp["E_count"] == 3 and len(fp["pairs"]) == nA * 3
    E, F = np.asarray(design["E_vertices"]), np.asarray(design["gains"])
    if nE == 2:  # one E premise: the polytope's vertices are the two corners and the middle
        assert np.allclose(fp["E_vertices"], [E[0], E[1], (E[0] + E[1]) / 2], rtol=1e-14, atol=1e-15)
        assert np.allclose(fp["gains"], np.stack([F[:, 0], F[:, 1], (F[:, 0] + F[:, 1]) / 2], axis=1),
                           rtol=1e-14, atol=1e-10)
    va = vertex_analysis(d, 1e-3, points=60)
    assert va["pairs"] == nA * 3 and va["premise_set"] == "polytope" and va["peak_pair_sampled"][1] < 3


def test_loop_certificates_above_the_pair_limit_give_the_radius_alone(built, monkeypatch):
    """Above MAX_CERTIFY_PAIRS the preset's loop certificates are not solved: the worst frozen spectral
    radius (the same as certify's), ruled out when ≥ ρ, and for the design's own gains the certificate
    design.json holds for that loop."""
    import experiment.run as R
    from lmi.implemented import Chain

    design = built[0]
    n = int(design["n"])
    chain = Chain.of({"velocity": "difference", "velocity_filter_hz": 200.0, "delay_steps": 1}, float(design["sampled"]["dt"]))
    pd = np.hstack([np.diag([1000.0] * n), np.diag([30.0] * n)])
    solved = R.loop_certificates(design, chain, {"pd": pd})["pd"]
    monkeypatch.setattr(R, "MAX_CERTIFY_PAIRS", 0)
    from experiment.analysis import own_loop_gains

    quick = R.loop_certificates(design, chain, {"ts_pdc": None, "pd": pd, "given": own_loop_gains(design)})
    assert math.isclose(quick["pd"]["radius"], solved["radius"], rel_tol=1e-12)
    assert quick["pd"]["pair"] == solved["pair"]
    assert quick["pd"]["certificate"]["why"] == solved["certificate"]["why"] == "radius"
    given = quick["given"]["certificate"]  # the design's gains given explicitly: not design.json's certificate
    assert math.isclose(quick["given"]["radius"], quick["ts_pdc"]["radius"], rel_tol=1e-15)
    if quick["given"]["radius"] < R.LOOP_RHO:
        assert given["why"] == "size" and given["holds"] is None
    own = design.get("implemented_certificate")
    if own and own.get("holds"):
        ts = quick["ts_pdc"]
        assert math.isclose(ts["radius"], own["worst_radius"], rel_tol=1e-9)
        assert ts["certificate"]["holds"] and ts["certificate"]["gamma"] == own["gamma"]
        assert "design.json" in ts["certificate"]["source"]
