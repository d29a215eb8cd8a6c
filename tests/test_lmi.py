"""Tests of the lmi stage (issue 3). They read the model through modelgen's CLI, never a hand-typed copy.

Properties, not recorded outputs: the certificate holds, every vertex loop decays at rate ≥ α, its ZOH
discretisation at dt is stable with margin, and the design is at least as stiff against a torque
disturbance as the PD baseline of docs/design.md.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg as sla

from tsfuzzy.errors import DesignError, ModelError

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(ROOT)}
PD = {"kp": 1000.0, "kd": 30.0}


def run(*args, timeout=300):
    return subprocess.run([sys.executable, *args], cwd=ROOT, env=ENV, capture_output=True, text=True,
                          timeout=timeout)


def build_model(toml: str, out: Path) -> dict:
    r = run("-m", "modelgen", "build", toml, "--out", str(out))
    assert r.returncode == 0, r.stderr
    return json.loads((out / "model.json").read_text())


@pytest.fixture(scope="module")
def two_link(two_link_model, tmp_path_factory):
    """A folder of this module's own with the session's two-link model.json (tests/conftest.py): the
    tests write their designs next to it."""
    out = tmp_path_factory.mktemp("two_link")
    shutil.copy(two_link_model / "model.json", out / "model.json")
    return out


# The shipped model certifies an inertia-scheduled gain (analysis mode); these tests are about the
# Theorem 1 synthesis, which the same model file runs with these keys switched.
SYNTHESIS = {"method": "theorem1", "scheduled_gain": False, "implemented_loop": False, "implemented_rho": False,
             "zeta": "minimize", "sampled_hinf": True}
SYNTHESIS_SET = ["--set", 'method="theorem1"', "--set", "scheduled_gain=false", "--set", "implemented_loop=false",
                 "--set", "implemented_rho=false", "--set", 'zeta="minimize"', "--set", "sampled_hinf=true"]  # later --set of a test override these


@pytest.fixture(scope="module")
def model(two_link):
    m = json.loads((two_link / "model.json").read_text())
    m["design"] = {**m["design"], **SYNTHESIS}
    return m


@pytest.fixture(scope="module")
def designed(two_link):
    """The synthesis through the CLI, as the Makefile runs the lmi stage."""
    r = run("-m", "lmi", str(two_link / "model.json"), "--out", str(two_link), *SYNTHESIS_SET)
    assert r.returncode == 0, r.stderr
    assert "zeta" in r.stdout and "sampled-loop" in r.stdout
    return json.loads((two_link / "design.json").read_text())


def _zoh_radius(A, E, B, F, dt):
    N, n = B.shape
    Z = np.zeros((N + n, N + n))
    Z[:N, :N] = np.linalg.solve(E, A)
    Z[:N, N:] = np.linalg.solve(E, B)
    X = sla.expm(Z * dt)
    return max(abs(np.linalg.eigvals(X[:N, :N] - X[:N, N:] @ F)))


def _static_gain(A, B, F):
    n = B.shape[1]
    return np.linalg.norm(np.linalg.solve(A - B @ F, B)[:n], 2)


@pytest.mark.slow
def test_two_link_design_feasible_certified_and_sampled_stable(designed, model):
    d = designed
    for key in model:  # every key of model.json is kept
        assert key in d
    for key in ("gains", "P1", "P3", "P4", "alpha", "zeta", "variant", "certificate", "solver", "sampled"):
        assert key in d
    assert "C_z" not in d  # default performance output
    assert d["variant"] == "corrected" and d["certificate"]["holds"]
    assert d["certificate"]["worst_margin"] > d["certificate"]["rel_tol"]
    assert d["solver"]["status"] in ("optimal", "optimal_inaccurate")
    assert d["zeta"] > 0

    # Independent check, from the numbers in design.json only.
    A_v = [np.array(a) for a in d["A_vertices"]]
    E_v = [np.array(e) for e in d["E_vertices"]]
    B, dt, alpha = np.array(d["B"]), d["scenario"]["dt"], d["alpha"]
    n = B.shape[1]
    assert np.all(np.linalg.eigvalsh(np.array(d["P1"])) > 0)
    worst_rho, worst_static = 0.0, 0.0
    for i, A in enumerate(A_v):
        for k, E in enumerate(E_v):
            F = np.array(d["gains"][i][k])
            assert F.shape == (n, 2 * n)
            re = np.linalg.eigvals(np.linalg.solve(E, A - B @ F)).real
            assert re.max() <= -alpha * (1 - 1e-9), (i, k, re.max())
            worst_rho = max(worst_rho, _zoh_radius(A, E, B, F, dt))
            worst_static = max(worst_static, _static_gain(A, B, F))
    assert worst_rho < 1
    assert worst_rho <= d["sampled"]["rho_max"]
    assert abs(worst_rho - d["sampled"]["worst_modulus"]) < 1e-9

    # At least as stiff against a constant torque disturbance as feedforward + PD [1000 I, 30 I]
    # (which tracks at ~3.5e-4 rad RMSE): the error per N·m is the main driver of tracking RMSE.
    F_pd = np.hstack([PD["kp"] * np.eye(n), PD["kd"] * np.eye(n)])
    pd_static = max(_static_gain(A, B, F_pd) for A in A_v)
    assert worst_static <= pd_static


@pytest.mark.slow
def test_certificate_is_independent_of_the_solver(designed):
    """Tampering with the solution must break the numpy certificate."""
    from lmi import certificate

    d = designed
    args = (d["A_vertices"], d["E_vertices"], d["B"], d["D"])
    Cz = np.hstack([np.eye(4), np.zeros((4, 4))])
    ok = certificate.check(*args, d["gains"], d["P1"], d["P3"], d["P4"], d["alpha"], d["zeta"], Cz)
    assert ok["holds"]
    weak = [[(0.01 * np.array(F)).tolist() for F in row] for row in d["gains"]]
    bad = certificate.check(*args, weak, d["P1"], d["P3"], d["P4"], d["alpha"], d["zeta"], Cz)
    assert not bad["holds"]
    tight = certificate.check(*args, d["gains"], d["P1"], d["P3"], d["P4"], d["alpha"], 0.5 * d["zeta"], Cz)
    assert not tight["holds"]  # half the certified attenuation is not proven by this P


@pytest.mark.slow
def test_infeasible_request_exits_3_and_keeps_earlier_design(two_link, designed, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    earlier = out / "design.json"
    earlier.write_text('{"earlier": true}\n')
    # α = 3000 1/s asks every vertex loop to decay faster than the ZOH disk (|z| ≤ 0.95 at dt = 1 ms,
    # i.e. speeds below ~2000 rad/s) allows: no gain can satisfy both.
    r = run("-m", "lmi", str(two_link / "model.json"), "--out", str(out), *SYNTHESIS_SET, "--set", "alpha=3000")
    assert r.returncode == 3, r.stderr
    assert "alpha" in r.stderr and "relax" in r.stderr.lower()
    assert earlier.read_text() == '{"earlier": true}\n'
    assert sorted(p.name for p in out.iterdir()) == ["design.json"]  # no temporary files left


@pytest.mark.slow
def test_unshaped_design_is_refused_by_the_sampled_check(model):
    """The paper's LMIs alone (shaping = "none") give huge gains that diverge at 1 kHz."""
    from lmi import design

    with pytest.raises(DesignError) as exc:
        design(model, {"shaping": "none"})
    assert exc.value.exit_code == 3
    assert "zoh_disk" in str(exc.value) and "sampled" in str(exc.value)


@pytest.mark.slow
def test_as_printed_variant(model):
    from lmi import design

    d = design(model, {"variant": "as_printed"})
    c = d["certificate"]
    assert d["variant"] == "as_printed"
    # The printed eq. 29 holds at every pair and its leading block is the α-stability condition, so the
    # certificate holds for what it claims: stability with rate α.
    assert c["holds"]
    assert any("stability" in s for s in c["proves"])
    # But its Dᵀ sits under the first block column: the ζ it minimises bounds a disturbance entering the
    # kinematic row ė = v + D w, not the robot's torque channel D* = [0; D]. With the same P and F the
    # corrected inequality fails at that ζ, and the ζ it does prove for the real channel is much larger.
    assert not c["hinf_true_channel"]["holds_at_zeta"]
    smallest = c["hinf_true_channel"]["smallest_zeta"]
    assert smallest is None or smallest > d["zeta"]
    assert any("H-infinity bound for the robot's disturbance" in s for s in c["does_not_prove"])


def test_analysis_mode_certifies_the_pd_baseline(model):
    from lmi import design

    d = design(model, {"method": "certify", "fixed_gain": PD})
    assert d["mode"] == "analysis" and d["certificate"]["holds"]
    F = np.array(d["gains"][0][0])
    assert all(np.array_equal(np.array(G), F) for row in d["gains"] for G in row)
    assert d["zeta"] > 0 and d["sampled"]["passes"]


@pytest.mark.parametrize("key, value", [
    ("alpha", -1.0), ("zeta", 0.0), ("zeta", -2), ("zeta", "small"), ("variant", "printed"),
    ("zoh_radius", 1.5), ("zoh_rho_max", 1.0), ("alpha", "fast"), ("strictness", 0), ("max_rule_pairs", 0),
    ("C_z", [[1, 0]]), ("fixed_gain", {"kp": 1}), ("no_such_option", 1), ("fallback_scs", "yes"),
    ("sampled_hinf", "yes"), ("sampled_hinf", 1),
    ("scheduled_gain", {"omega": 100.0}), ("scheduled_gain", {"omega": -1.0, "damping": 0.5}),
    ("scheduled_gain", {"omega": [1.0, 2.0, 3.0], "damping": 0.5}), ("scheduled_gain", {"omega": 1, "damping": 1, "x": 1}),
    ("implemented_loop", "nope"), ("implemented_loop", {"delay_steps": 2}), ("implemented_loop", {"encoder_counts": 1}),
    ("implemented_loop", {"velocity_filter_hz": 600.0}), ("implemented_loop", 3), ("implemented_rho", 1.5),
    ("refine", "yes"), ("refine", {"iterations": 0}), ("refine", {"tolerance": 1.5}), ("refine", {"rounds": 2}),
    ("method", "synthesis"), ("solver", "clarabel2"), ("solver", []), ("solver", ["clarabel", "clarabel"]),
    ("multiplier_bound", False), ("implemented_rho", 0.99), ("effort_weight", 1e-3),
    ("set_lyapunov", {"per_plant": True}), ("set_lyapunov", True),
])
def test_bad_options_name_the_key(key, value):
    """Each bad value (refine's under method = "refine", which reads it) is exit 2 naming the key."""
    from lmi import parse_design

    base = {"refine": {"method": "refine", "fixed_gain": PD, "implemented_loop": {"delay_steps": 1}}}
    with pytest.raises(ModelError) as exc:
        parse_design({**base.get(key, {}), key: value}, {"dt": 0.001}, 2)
    assert exc.value.exit_code == 2
    assert f"[design].{key}" in str(exc.value)


@pytest.mark.parametrize("raw, key", [
    ({"method": "certify", "fixed_gain": PD, "shaping": "none"}, "shaping"),
    ({"method": "scheduled", "scheduled_gain": {"omega": 100.0, "damping": 0.7}, "gain_structure": "common"},
     "gain_structure"),
    ({"method": "certify", "fixed_gain": PD, "zoh_radius": 0.9}, "zoh_radius"),
    ({"refine": True}, "refine"),
    ({"fixed_gain": PD}, "fixed_gain"),
    ({"method": "certify", "fixed_gain": PD, "scheduled_gain": {"omega": 100.0, "damping": 0.7}}, "scheduled_gain"),
])
def test_a_key_the_method_does_not_read_is_refused(raw, key):
    """0.5 ignored these silently; now the message names the key, the method, and the methods that read it."""
    from lmi import parse_design

    with pytest.raises(ModelError) as exc:
        parse_design(raw, {"dt": 0.001}, 2)
    method = raw.get("method", "theorem1")
    assert exc.value.exit_code == 2 and f"[design].{key}" in str(exc.value)
    assert f'method = "{method}"' in str(exc.value) and "read by method" in str(exc.value)


def test_deprecated_keys_still_work_with_a_warning_naming_the_new_form():
    """The 0.5 spelling means what it meant (the same expanded options as the new one), with a
    warning per key; a key 0.5 ignored is dropped with a warning instead of an error."""
    from lmi import parse_design

    sched = {"omega": [220.0, 300.0], "damping": [0.55, 0.55]}
    old = parse_design({"mode": "analysis", "scheduled_gain": sched, "solver": "clarabel", "fallback_scs": True,
                        "shaping": "zoh_disk"}, {"dt": 0.001}, 2)
    new = parse_design({"method": "scheduled", "scheduled_gain": sched, "solver": ["clarabel", "scs"]},
                       {"dt": 0.001}, 2)
    assert old == new and old.as_dict() == new.as_dict() and not new.deprecations
    notes = "\n".join(old.deprecations)
    assert 'write method = "scheduled"' in notes and 'write solver = ["clarabel", "scs"]' in notes
    assert "[design].shaping: ignored" in notes
    refine = parse_design({"mode": "analysis", "fixed_gain": PD, "implemented_synthesis": {"iterations": 2},
                           "implemented_loop": {"delay_steps": 1}}, {"dt": 0.001}, 2)
    assert refine.method == "refine" and refine.implemented_synthesis == (2, 0.01)
    assert parse_design({"mode": "synthesis"}, {"dt": 0.001}, 2).method == "theorem1"
    with pytest.raises(ModelError, match="give method alone"):
        parse_design({"method": "theorem1", "mode": "synthesis"}, {"dt": 0.001}, 2)


def test_the_deprecated_keys_are_removed_on_time():
    """They were kept for one release: once the package reaches the version that removes them, this
    fails until lmi.options drops the 0.5 spelling (and this test)."""
    import tomllib

    from lmi.options import LEGACY_REMOVED_IN

    version = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]
    assert tuple(int(x) for x in version.split(".")[:2]) < LEGACY_REMOVED_IN, \
        f"version {version}: remove [design].mode, implemented_synthesis, fallback_scs and solver as a string"


def test_refine_needs_one_start_gain_and_a_loop():
    """method = "refine" refines given gains for a given loop: without the loop, or with no or both
    start gains, it is exit 2 naming the key; `false` switches a key off as if absent (for --set)."""
    from lmi import parse_design

    loop = {"implemented_loop": {"velocity": "difference", "delay_steps": 1}}
    start = {"fixed_gain": {"kp": 100.0, "kd": 10.0}}
    sched = {"scheduled_gain": {"omega": 100.0, "damping": 0.7}}
    opts = parse_design({"method": "refine", **loop, **start}, {"dt": 0.001}, 2)
    assert opts.implemented_synthesis == (6, 0.01) and opts.mode == "analysis" and not opts.deprecations
    for raw, key in (({"method": "refine", **start}, "implemented_loop"), ({"method": "refine", **loop}, "scheduled_gain"),
                     ({"method": "refine", **loop, **start, **sched}, "scheduled_gain")):
        with pytest.raises(ModelError) as exc:
            parse_design(raw, {"dt": 0.001}, 2)
        assert exc.value.exit_code == 2 and f"[design].{key}" in str(exc.value)
    assert parse_design({"method": "refine", **loop, **start, "scheduled_gain": False}, {"dt": 0.001}, 2).fixed_gain


@pytest.mark.parametrize("scenario", [{"dt": 0.0}, {"dt": -1e-3}, {"dt": "1ms"}, {"dt": True},
                                      {"dt": float("nan")}, {"dt": [0.001]}])
def test_bad_dt_names_the_scenario_key(scenario):
    from lmi import parse_design

    with pytest.raises(ModelError) as exc:
        parse_design({}, scenario, 2)
    assert exc.value.exit_code == 2
    assert "[scenario].dt" in str(exc.value)


@pytest.mark.slow
def test_missing_dt_uses_the_toolchain_default(model):
    """[scenario].dt is optional (README, harness): lmi uses tsfuzzy.defaults.DEFAULT_DT and says so."""
    from lmi import design, parse_design
    from tsfuzzy.defaults import DEFAULT_DT

    assert parse_design({}, {}, 2).dt == DEFAULT_DT
    assert parse_design({}, None, 2).dt_source == "default"
    assert parse_design({}, {"dt": 0.002}, 2).dt_source == "[scenario].dt"
    no_dt = {**model, "scenario": {k: v for k, v in model["scenario"].items() if k != "dt"}}
    d = design(no_dt)
    assert d["sampled"]["dt"] == DEFAULT_DT
    assert "default" in d["sampled"]["dt_source"]
    assert d["certificate"]["holds"] and d["sampled"]["passes"]


@pytest.mark.parametrize("design_keys", [
    {"method": "certify", "fixed_gain": PD, "zoh_rho_max": 0.9},  # no design disk in analysis mode
    {"shaping": "none", "zoh_rho_max": 0.9},                     # nor without the ZOH-disk shaping
])
def test_disk_wider_than_acceptance_is_fine_without_the_disk(design_keys):
    from lmi import parse_design

    opts = parse_design(design_keys, {"dt": 0.001}, 2)
    assert opts.zoh_rho_max == 0.9


@pytest.mark.parametrize("design_keys, named, not_named", [
    ({"zoh_rho_max": 0.9}, ["[design].zoh_rho_max"], "[design].zoh_radius"),
    ({"zoh_radius": 0.995}, ["[design].zoh_radius"], "[design].zoh_rho_max"),
    ({"zoh_radius": 0.97, "zoh_rho_max": 0.96}, ["[design].zoh_radius", "[design].zoh_rho_max"], None),
])
def test_disk_wider_than_acceptance_names_the_keys_set(design_keys, named, not_named):
    from lmi import parse_design

    with pytest.raises(ModelError) as exc:
        parse_design(design_keys, {"dt": 0.001}, 2)
    assert exc.value.exit_code == 2
    where = exc.value.where
    for key in named:
        assert key in where
    if not_named:
        assert not_named not in where


def test_cli_bad_option_exits_2_and_writes_nothing(two_link, tmp_path):
    r = run("-m", "lmi", str(two_link / "model.json"), "--out", str(tmp_path / "o"), "--set", "alpha=-1")
    assert r.returncode == 2 and "[design].alpha" in r.stderr
    assert not (tmp_path / "o").exists()


def test_cli_errors_use_the_shared_format(two_link, tmp_path):
    """`python -m lmi` goes through tsfuzzy.cli.run: `error: …` on stderr, like every other stage."""
    r = run("-m", "lmi", str(two_link / "model.json"), "--out", str(tmp_path / "o"), "--set", "zeta=0")
    assert r.returncode == 2
    assert r.stderr.startswith("error: ") and "lmi: error" not in r.stderr


@pytest.mark.slow
def test_certificate_checks_the_direct_inverse(designed):
    """E* inv(P) is judged on numpy's plain inverse of P: a P1 that is not symmetric (so that E* P⁻¹ is
    not) fails the Lyapunov part, even though the structured inverse would symmetrise it away."""
    from lmi import certificate

    d = designed
    args = (d["A_vertices"], d["E_vertices"], d["B"], d["D"], d["gains"])
    Cz = np.hstack([np.eye(4), np.zeros((4, 4))])
    P1 = np.array(d["P1"])
    ok = certificate.check(*args, P1, d["P3"], d["P4"], d["alpha"], d["zeta"], Cz)
    assert ok["lyapunov"]["holds"] and ok["lyapunov"]["EP_asymmetry"] <= ok["lyapunov"]["sym_tol"]
    skew = np.zeros_like(P1)
    skew[0, 1], skew[1, 0] = 1e-4 * np.abs(P1).max(), -1e-4 * np.abs(P1).max()
    bad = certificate.check(*args, P1 + skew, d["P3"], d["P4"], d["alpha"], d["zeta"], Cz)
    assert bad["lyapunov"]["EP_asymmetry"] > bad["lyapunov"]["sym_tol"]
    assert not bad["lyapunov"]["holds"] and not bad["holds"]


# --- the solve step, monkeypatched (issue 3: status, exceptions, fallback) -----------------------------
@pytest.fixture(scope="module")
def accurate_solution(model):
    """One real Clarabel solution of the default two-link problem: (x, info, the _Problem)."""
    from lmi import synthesis
    from lmi.options import parse_design

    ar = synthesis._arrays(model)
    prob = synthesis._Problem(ar, parse_design(model.get("design"), model.get("scenario"), ar["n"]))
    x, info = synthesis._solve(prob, "clarabel")
    assert info["status"] == "optimal" and x is not None
    return x, info, prob


def _fake_solve(x, info, status, calls=None):
    def fake(prob, solver):
        if calls is not None:
            calls.append(solver)
        return x.copy(), {**info, "name": solver, "status": status}
    return fake


@pytest.mark.slow
def test_optimal_inaccurate_passes_when_the_certificate_holds(model, accurate_solution, monkeypatch):
    from lmi import design, synthesis

    x, info, _ = accurate_solution
    monkeypatch.setattr(synthesis, "_solve", _fake_solve(x, info, "optimal_inaccurate"))
    d = design(model)
    assert d["solver"]["status"] == "optimal_inaccurate"
    assert d["certificate"]["holds"] and d["certificate"]["solver_status"] == "optimal_inaccurate"


@pytest.mark.slow
def test_optimal_inaccurate_fails_when_the_certificate_does_not(model, accurate_solution, monkeypatch):
    """The certificate judges the numbers that are written: a central point claiming a quarter of the
    attenuation its P and F prove is refused, whatever the solver's status said."""
    from lmi import design, synthesis

    x, info, prob = accurate_solution
    monkeypatch.setattr(synthesis, "_solve", _fake_solve(x, info, "optimal_inaccurate"))
    real = synthesis._central

    def tampered_central(p, x0):
        xc, cinfo = real(p, x0)
        xc = xc.copy()
        xc[p.gamma_index] *= 0.25
        return xc, cinfo

    monkeypatch.setattr(synthesis, "_central", tampered_central)
    with pytest.raises(DesignError) as exc:
        design(model)
    assert exc.value.exit_code == 3
    assert "optimal_inaccurate" in str(exc.value) and "certificate does not hold" in str(exc.value)


@pytest.mark.slow
def test_the_design_does_not_depend_on_the_solver_path(model, accurate_solution, monkeypatch):
    """A start the solver could have returned on another machine (γ off by 5 %, every other variable
    perturbed by 1e-4 relative) gives byte-identical written gains: the design is the central point."""
    from lmi import design, synthesis

    x, info, prob = accurate_solution
    ref = design(model)
    rng = np.random.default_rng(0)
    moved = x * (1 + 1e-4 * rng.standard_normal(x.shape))
    moved[prob.gamma_index] = x[prob.gamma_index] * 1.05
    monkeypatch.setattr(synthesis, "_solve", _fake_solve(moved, info, "optimal"))
    other = design(model)
    for key in ("gains", "P1", "P3", "P4", "zeta"):
        assert json.dumps(other[key]) == json.dumps(ref[key]), key


@pytest.mark.parametrize("what", ["nan", "singular P1"])
def test_numerically_unusable_solution_is_exit_3(model, accurate_solution, monkeypatch, what):
    from lmi import design, synthesis

    x, info, prob = accurate_solution
    bad = x.copy()
    if what == "nan":
        bad[-1] = np.nan
    else:
        N = prob.ar["N"]
        bad[:N * (N + 1) // 2] = 0.0  # P1 = 0: F = M P1⁻¹ does not exist
    monkeypatch.setattr(synthesis, "_solve", _fake_solve(bad, info, "optimal"))
    with pytest.raises(DesignError) as exc:
        design(model)
    assert exc.value.exit_code == 3
    assert "numerically unusable" in str(exc.value)
    assert ("non-finite" if what == "nan" else "singular") in str(exc.value)


def _raising_solvers(monkeypatch, calls, raise_for):
    """Record the solvers asked for, and raise a solver breakdown for those in ``raise_for``:
    Clarabel (native API, :func:`lmi.conic.solve`) raises as the Rust core does on a failed KKT
    factorisation; SCS (through cvxpy) raises SolverError, or is answered by Clarabel (fast) as if SCS
    had solved it."""
    import cvxpy as cp

    from lmi import conic

    original, original_conic = cp.Problem.solve, conic.solve

    def solve(self, *a, solver=None, **kw):
        calls.append(solver)
        if solver in raise_for:
            raise cp.error.SolverError(f"fake {solver} breakdown: KKT factorisation failed")
        return original(self, solver=cp.CLARABEL)

    def solve_conic(prob, **kw):
        calls.append(cp.CLARABEL)
        if cp.CLARABEL in raise_for:
            raise RuntimeError("fake CLARABEL breakdown: KKT factorisation failed")
        return original_conic(prob, **kw)

    monkeypatch.setattr(cp.Problem, "solve", solve)
    monkeypatch.setattr(conic, "solve", solve_conic)


def test_solver_exception_is_exit_3_with_the_solvers_message(two_link, tmp_path, monkeypatch, capsys):
    import cvxpy as cp
    from lmi.__main__ import main
    from tsfuzzy.cli import run as cli_run

    calls: list = []
    _raising_solvers(monkeypatch, calls, {cp.CLARABEL})
    rc = cli_run(main, [str(two_link / "model.json"), "--out", str(tmp_path / "o"), *SYNTHESIS_SET])
    err = capsys.readouterr().err
    assert rc == 3
    assert "fake CLARABEL breakdown: KKT factorisation failed" in err
    assert calls == [cp.CLARABEL]  # no fallback unless the model file asks for one
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("fallback", [False, pytest.param(True, marks=pytest.mark.slow)])
def test_scs_fallback_only_when_asked(model, monkeypatch, fallback):
    import cvxpy as cp
    from lmi import design

    calls: list = []
    _raising_solvers(monkeypatch, calls, {cp.CLARABEL})
    if not fallback:
        with pytest.raises(DesignError) as exc:
            design(model, {"solver": ["clarabel"]})
        assert exc.value.exit_code == 3 and "[design].solver" in str(exc.value)
        assert calls == [cp.CLARABEL]
    else:
        d = design(model, {"solver": ["clarabel", "scs"]})
        assert calls == [cp.CLARABEL, cp.SCS]
        assert d["solver"]["name"] == "scs" and d["certificate"]["holds"]


# --- [design].sampled_hinf: ζ also bounds the ZOH-sampled frozen vertex loops -------------------------
def _sampled_gain(A, E, B, D, F, dt, C1, points=40001):
    """ℓ2 gain of e[k+1] = (Ad − Bd F) e[k] + Bw w[k], p[k] = C1 e[k], on a plain uniform grid of the
    upper unit circle (θ = π included), written here again so that it shares nothing with lmi.sampled."""
    N, n = B.shape
    Z = np.zeros((N + 2 * n, N + 2 * n))
    Z[:N, :N] = np.linalg.solve(E, A)
    Z[:N, N:N + n] = np.linalg.solve(E, B)
    Z[:N, N + n:] = np.linalg.solve(E, D)
    X = sla.expm(Z * dt)
    Phi, Bw = X[:N, :N] - X[:N, N:N + n] @ F, X[:N, N + n:]
    z = np.exp(1j * np.linspace(0.0, np.pi, points))[:, None, None]
    G = C1[None] @ np.linalg.solve(z * np.eye(N)[None] - Phi[None], np.broadcast_to(Bw, (points, N, n)))
    return float(np.linalg.svd(G, compute_uv=False)[:, 0].max())


def test_hinf_sweep_on_a_known_resonance():
    """x⁺ = a x + b w with a = −0.94: the gain peaks at z = −1 (Nyquist) with |b|/(1 − |a|)."""
    from lmi.sampled import hinf_sweep

    g, theta = hinf_sweep(np.array([[-0.94]]), np.array([[0.3]]), np.array([[1.0]]))
    assert g == pytest.approx(0.3 / 0.06, rel=1e-9) and theta == pytest.approx(np.pi, abs=1e-6)
    # a lightly damped complex pair between grid points: the refinement finds the peak
    r, th0 = 0.999, 1.2345678
    Phi = r * np.array([[np.cos(th0), -np.sin(th0)], [np.sin(th0), np.cos(th0)]])
    g, theta = hinf_sweep(Phi, np.array([[1.0], [0.0]]), np.eye(2))
    grid = np.exp(1j * np.linspace(th0 - 1e-3, th0 + 1e-3, 200001))
    brute = max(np.linalg.norm(np.linalg.solve(zz * np.eye(2) - Phi, [1.0, 0.0])) for zz in grid[::100])
    assert g >= brute * (1 - 1e-9) and theta == pytest.approx(th0, abs=1e-3)
    assert hinf_sweep(np.array([[1.01]]), np.array([[1.0]]), np.array([[1.0]]))[0] == np.inf


def test_worst_hinf_refines_only_what_can_hold_the_maximum():
    """worst_hinf (grid every loop, refine those within REFINE_SHARE of the best grid peak) returns the
    same gain, loop and frequency as the sweep of every loop, on random stable 2-input loops; an
    unstable loop gives inf at the first one; an empty list is an error."""
    from lmi.sampled import hinf_sweep, worst_hinf

    rng = np.random.default_rng(12)
    for trial in range(6):
        loops = []
        for _ in range(7):
            Phi = rng.normal(size=(4, 4))
            Phi *= rng.uniform(0.5, 0.97) / np.max(np.abs(np.linalg.eigvals(Phi)))
            loops.append((Phi, rng.normal(size=(4, 2)), rng.normal(size=(2, 4))))
        each = [hinf_sweep(*lp) for lp in loops]
        j = int(np.argmax([h for h, _ in each]))
        g, jj, th = worst_hinf(loops)
        assert (g, jj, th) == (each[j][0], j, each[j][1])
    unstable = (np.diag([1.01, 0.2, 0.1, 0.3]), np.ones((4, 2)), np.ones((2, 4)))
    assert worst_hinf([loops[0], unstable, unstable])[:2] == (np.inf, 1)
    with pytest.raises(ValueError):
        worst_hinf([])


@pytest.mark.slow
def test_sampled_hinf_lmi_is_tight_for_one_loop(designed):
    """With P1 free and F fixed, minimising γ under the sampled LMI alone gives the swept ℓ2 gain: the
    LMI (with its √dt scaling of Bw and C_z1) bounds exactly Σ|p_k|²/Σ|w_k|², no dt factor."""
    import cvxpy as cp
    from lmi import sampled, theorem1
    from lmi.affine import Space

    d, dt = designed, designed["scenario"]["dt"]
    A, E = np.array(d["A_vertices"][1]), np.array(d["E_vertices"][1])
    B, D = np.array(d["B"]), np.array(d["D"])
    F = np.hstack([PD["kp"] * np.eye(2), PD["kd"] * np.eye(2)])
    Ad, Bd = sampled.zoh(A, B, E, dt)
    _, Bw = sampled.zoh(A, D, E, dt)
    s = Space()
    s.sym("P1", 4)
    s.scalar("gamma")
    P1 = s.expr("P1")
    L = theorem1.sampled_hinf_lmi(Ad, Bd, Bw, np.eye(4), dt, P1, F @ P1, s.expr("gamma"), s.size)
    x = cp.Variable(s.size)
    m = L.shape[0]
    lmi = cp.reshape(L.coef.reshape(m * m, -1) @ x + L.const.reshape(-1), (m, m), order="C")
    cp.Problem(cp.Minimize(x[s.size - 1]), [lmi << -1e-9 * np.eye(m)]).solve(solver=cp.CLARABEL)
    swept = _sampled_gain(A, E, B, D, F, dt, np.eye(4))
    assert np.sqrt(x.value[s.size - 1]) == pytest.approx(swept, rel=1e-4)


@pytest.fixture(scope="module")
def continuous_only_design(two_link):
    """The shipped model with ``sampled_hinf`` switched off (the code's default)."""
    out = two_link / "continuous_only"
    r = run("-m", "lmi", str(two_link / "model.json"), "--out", str(out), *SYNTHESIS_SET, "--set", "sampled_hinf=false")
    assert r.returncode == 0, r.stderr
    return json.loads((out / "design.json").read_text())


@pytest.mark.slow
def test_default_design_does_not_bound_the_sampled_loop(continuous_only_design):
    """Without the option the sweep is recorded but not enforced: on the shipped model one frozen vertex
    loop, sampled at 1 ms, has a gain above ζ near the Nyquist frequency (README, 'What the certificate
    covers'), which is why two_link.toml switches sampled_hinf on."""
    designed = continuous_only_design
    s = designed["sampled"]
    assert s["hinf_designed"] is False and "hinf_passes" not in s
    assert s["hinf_worst"] > designed["zeta"]
    assert s["hinf_worst_frequency"] > 0.9 * np.pi / s["dt"]  # near Nyquist
    i, k = s["hinf_worst_pair"]
    d = designed
    g = _sampled_gain(np.array(d["A_vertices"][i]), np.array(d["E_vertices"][k]), np.array(d["B"]),
                      np.array(d["D"]), np.array(d["gains"][i][k]), s["dt"], np.eye(4))
    assert g == pytest.approx(s["hinf_worst"], rel=1e-3)


@pytest.fixture(scope="module")
def sampled_hinf_design(two_link):
    out = two_link / "sampled_hinf"
    r = run("-m", "lmi", str(two_link / "model.json"), "--out", str(out), *SYNTHESIS_SET, "--set", "sampled_hinf=true")
    # Feasible (exit 0), not exit 3: the per-step dissipation carries the dt of the continuous one
    # (V⁺ − V + dt(|p|² − γ|w|²)), so the shared P1 is of Theorem 1's scale; the textbook form without
    # that dt would ask for a P1 ~1000× smaller and is infeasible (see lmi.theorem1).
    assert r.returncode == 0, r.stderr
    return json.loads((out / "design.json").read_text())


@pytest.mark.slow
def test_sampled_hinf_design_bounds_every_sampled_vertex_loop(sampled_hinf_design):
    d = sampled_hinf_design
    s, zeta = d["sampled"], d["zeta"]
    assert d["certificate"]["holds"] and s["passes"] and s["hinf_designed"] and s["hinf_passes"]
    assert d["design_options"]["sampled_hinf"] is True
    assert s["hinf_bound"] == zeta and s["hinf_worst"] <= zeta
    A_v, E_v = np.array(d["A_vertices"]), np.array(d["E_vertices"])
    B, D, dt = np.array(d["B"]), np.array(d["D"]), s["dt"]
    worst = 0.0
    for i, A in enumerate(A_v):
        for k, E in enumerate(E_v):
            F = np.array(d["gains"][i][k])
            g = _sampled_gain(A, E, B, D, F, dt, np.eye(4))
            assert g <= zeta, (i, k, g, zeta)
            worst = max(worst, g)
    assert worst <= s["hinf_worst"] * (1 + 1e-9)  # the refined sweep finds at least the plain grid's peak
    assert s["worst_modulus"] <= s["rho_max"]


def test_sampled_hinf_needs_cz2_zero():
    from lmi import parse_design

    cz1 = np.eye(4)[:2].tolist()  # p×2n: C_z2 = 0, supported
    assert parse_design({"sampled_hinf": True, "C_z": cz1}, {"dt": 0.001}, 2).sampled_hinf
    cz = np.hstack([np.eye(4), np.eye(4)]).tolist()  # penalises ė too
    with pytest.raises(ModelError) as exc:
        parse_design({"sampled_hinf": True, "C_z": cz}, {"dt": 0.001}, 2)
    assert exc.value.exit_code == 2 and "[design].sampled_hinf" in str(exc.value)
    assert parse_design({"C_z": cz}, {"dt": 0.001}, 2).C_z is not None  # fine without the option


@pytest.mark.slow
def test_an_implemented_loop_it_cannot_certify_is_exit_3(model):
    """The Theorem 1 synthesis's gains with [design].implemented_loop = "realistic": a frozen loop of that
    chain grows (radius 1.22), so the stage refuses the design instead of writing a certificate it lacks."""
    from lmi import design

    with pytest.raises(DesignError) as exc:
        design(model, {"implemented_loop": "realistic"})
    assert exc.value.exit_code == 3
    assert "implemented_loop" in str(exc.value) and "spectral radius" in str(exc.value)


def test_scheduled_gain_is_certified_in_analysis_mode(model):
    """scheduled_gain's gains are F_ik = M_k [w^2 I, 2 z w I] + (A_i - A_c) lower rows, written unrounded, and
    Theorem 1 certifies exactly them (the shipped design's route, without its loop certificate)."""
    from lmi import design

    d = design(model, {"method": "scheduled", "scheduled_gain": {"omega": 100.0, "damping": 0.7}, "zeta": 1.0,
                       "sampled_hinf": False})
    assert d["certificate"]["holds"] and d["mode"] == "analysis" and "implemented_certificate" not in d
    A = np.array(d["A_vertices"])
    Ac = A.mean(axis=0)
    for i, row in enumerate(d["gains"]):
        for k, F in enumerate(row):
            M = np.array(d["E_vertices"][k])[2:, 2:]
            want = np.hstack([M * 1e4, M * 140.0]) + (A[i] - Ac)[2:, :]
            assert np.allclose(F, want, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("value, sub", [
    ({"per_plant": "yes"}, "per_plant"), ({"filter_segments": 0}, "filter_segments"),
    ({"filter_segments": 17}, "filter_segments"), ({"filter_segments": 2.0}, "filter_segments"),
    ({"plants": True}, ""),
])
def test_set_lyapunov_is_checked_and_recorded(value, sub):
    """A bad [design].set_lyapunov names its sub-key (exit 2); a good one is complete in design_options."""
    from lmi import parse_design

    loop = {"method": "certify", "fixed_gain": PD, "implemented_loop": {"delay_steps": 1}}
    with pytest.raises(ModelError) as exc:
        parse_design({**loop, "set_lyapunov": value}, {"dt": 0.001}, 2)
    assert exc.value.exit_code == 2 and "[design].set_lyapunov" + (f".{sub}" if sub else "") in str(exc.value)
    opts = parse_design({**loop, "set_lyapunov": {"filter_segments": 3}}, {"dt": 0.001}, 2,
                        set_filter_hz=[150.0, 300.0])
    assert opts.set_lyapunov == (False, 3)
    assert opts.as_dict()["set_lyapunov"] == {"per_plant": False, "filter_segments": 3}
    assert parse_design(loop, {"dt": 0.001}, 2).as_dict()["set_lyapunov"] == {"per_plant": False, "filter_segments": 1}


@pytest.mark.parametrize("cutoffs", [None, [200.0], [200.0, 200.0], [0.0, 300.0]])
def test_filter_segments_need_a_filter_range(cutoffs):
    """Pieces of the filter range where the set gives no range of two positive cutoffs are refused
    (exit 2, naming the sub-key and [uncertainty.sensing]), not ignored; one piece needs no range."""
    from lmi import parse_design

    loop = {"method": "certify", "fixed_gain": PD, "implemented_loop": {"delay_steps": 1}}
    with pytest.raises(ModelError) as exc:
        parse_design({**loop, "set_lyapunov": {"filter_segments": 2}}, {"dt": 0.001}, 2, set_filter_hz=cutoffs)
    msg = str(exc.value)
    assert exc.value.exit_code == 2 and "[design].set_lyapunov.filter_segments" in msg
    assert "[uncertainty.sensing].velocity_filter_hz" in msg
    opts = parse_design({**loop, "set_lyapunov": {"per_plant": True}}, {"dt": 0.001}, 2, set_filter_hz=cutoffs)
    assert opts.set_lyapunov == (True, 1)


@pytest.mark.parametrize("value, where, words", [
    ([50.0, 100.0], "[design].velocity_lowpass_hz", "method = \"robust\""),
    (500.0, "[design].velocity_lowpass_hz", "Nyquist"),
    (-1.0, "[design].velocity_lowpass_hz", "≥ 0"),
    ("fast", "[design].velocity_lowpass_hz", "number"),
])
def test_the_controller_lowpass_is_checked_where_it_is_written(value, where, words):
    """[design].velocity_lowpass_hz: one cutoff in [0, Nyquist) for a method that runs one, refused with
    exit 2 naming the key otherwise; without implemented_loop it belongs nowhere."""
    from lmi import parse_design

    loop = {"method": "certify", "fixed_gain": PD, "implemented_loop": {"delay_steps": 1}}
    with pytest.raises(ModelError) as exc:
        parse_design({**loop, "velocity_lowpass_hz": value}, {"dt": 0.001}, 2)
    assert exc.value.exit_code == 2 and where in str(exc.value) and words in str(exc.value), str(exc.value)
    with pytest.raises(ModelError, match="implemented_loop"):
        parse_design({"method": "certify", "fixed_gain": PD, "velocity_lowpass_hz": 60.0}, {"dt": 0.001}, 2)
    opts = parse_design({**loop, "velocity_lowpass_hz": 60.0}, {"dt": 0.001}, 2)
    assert opts.velocity_lowpass == (60.0,) and opts.implemented_sensing()["velocity_lowpass_hz"] == 60.0
    assert parse_design(loop, {"dt": 0.001}, 2).implemented_sensing()["velocity_lowpass_hz"] == 0.0
