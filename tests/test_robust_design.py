"""method = "robust" (lmi.robust_design): gains chosen by the pipeline, certified over the set.

Properties: with [uncertainty] and no gain keys the method is the default; the edge it reports is a
real edge (every frozen loop of the set decays just below it, one does not just above); the chosen
gains are the margin of the edge, certified over the set, the same on a second run; bad settings are
exit 2. The set here has delay 0 only (its certificate takes seconds; the shipped set's delay-1
certificate is exercised by the pipeline).
"""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from tsfuzzy.errors import ModelError

PD = {"kp": 1000.0, "kd": 30.0}


def test_the_default_with_a_set_and_no_gains_is_robust_on_the_first_preset():
    from lmi import parse_design

    scenario = {"dt": 0.001, "presets": {"realistic": {"sensing": {"velocity": "difference", "delay_steps": 1,
                                                                  "velocity_filter_hz": 200.0}}}}
    o = parse_design({}, scenario, 2, has_set=True)
    assert o.method == "robust" and o.implemented_loop[0] == "realistic" and o.robust == ((0.8, 0.6, 0.45), (0.2, 0.3, 0.5, 0.7), 0.3, (0.0, 0.5, 1.0, 2.0), None)
    assert o.velocity_lowpass == (0.0, 50.0, 100.0) and "velocity_lowpass_hz" not in o.implemented_sensing()
    assert parse_design({"velocity_lowpass_hz": [0, 80]}, scenario, 2, has_set=True).velocity_lowpass == (0.0, 80.0)
    assert parse_design({"velocity_lowpass_hz": 0}, scenario, 2, has_set=True).implemented_sensing()[
        "velocity_lowpass_hz"] == 0.0
    with pytest.raises(ModelError, match=r"\[design\]\.velocity_lowpass_hz\[1\]"):   # above 500 Hz at 1 ms
        parse_design({"velocity_lowpass_hz": [0, 600]}, scenario, 2, has_set=True)
    assert parse_design({}, scenario, 2).method == "theorem1"
    assert parse_design({"fixed_gain": PD, "method": "certify"}, scenario, 2, has_set=True).method == "certify"
    with pytest.raises(ModelError, match=r"\[design\].fixed_gain"):   # gains given: not robust, and theorem1 reads none
        parse_design({"fixed_gain": PD}, scenario, 2, has_set=True)
    with pytest.raises(ModelError) as exc:                          # no loop to design for
        parse_design({}, {"dt": 0.001}, 2, has_set=True)
    assert "[design].implemented_loop" in str(exc.value)


@pytest.mark.parametrize("value, where", [({"margin": 1.0}, "robust.margin"), ({"damping": []}, "robust.damping"),
                                          ({"damping": [0.5, -1]}, "robust.damping[1]"), ({"margins": 0.5}, "robust.margins"),
                                          ({"integral": [0.5, -1]}, "robust.integral[1]"),
                                          ({"margin": [0.6, 1.0]}, "robust.margin[1]"),
                                          ({"torque_rate": [1.0, 2.0, 3.0]}, "robust.torque_rate"),
                                          ({"torque_rate": 0}, "robust.torque_rate"),
                                          ("yes", "robust")])
def test_bad_settings_name_the_key(value, where):
    from lmi import parse_design

    with pytest.raises(ModelError) as exc:
        parse_design({"method": "robust", "robust": value, "implemented_loop": {"delay_steps": 1}}, {"dt": 0.001}, 2)
    assert exc.value.exit_code == 2 and f"[design].{where}" in str(exc.value)


@pytest.fixture(scope="module")
def chosen(two_link_model):
    from lmi.options import parse_design
    from lmi.robust_design import _Set, choose
    from lmi.synthesis import _arrays, premise_set

    model = json.loads((two_link_model / "model.json").read_text())
    record = {**model["uncertainty"], "sensing": {**model["uncertainty"]["sensing"], "delay_steps": [0]}}
    ar = _arrays(model)
    opts = parse_design(model["design"], model["scenario"], 2)
    ar, _ = premise_set(model, ar, opts)
    sensing = opts.implemented_sensing()
    out = choose(ar, record, sensing, 0.995, polytope=False, damping=(0.6, 0.8), integral=(0.0, 0.3))
    return out, _Set(ar, record, sensing, False), (ar, record, sensing)


@pytest.mark.slow
def test_the_reported_edge_is_an_edge_and_the_gains_keep_the_margin(chosen):
    (omega, zeta, beta, rec), S, _ = chosen
    for c in rec["candidates"]:
        edge, z = np.array(c["edge_omega"]), (c["damping"],) * 2
        b = (c["integral"],) * 2 if c["integral"] else None
        assert S.radius(tuple(0.999 * edge), z, b) < 0.995 <= S.radius(tuple(1.01 * edge), z, b)
        assert c["omega"] == [float(f"{c['margin'] * w:.3g}") for w in edge]
    assert rec["set_certificate"]["holds"] and list(omega) in [t["omega"] for c in rec["candidates"]
                                                                for t in c.get("tries", []) if t["holds"]]


@pytest.mark.slow
def test_the_quick_decay_test_answers_as_the_spectral_radius(chosen):
    """``_Set.decays`` (the edge's test: the loop that last failed first) gives ``radius < rho`` for every
    gain, in an order that moves the failing loop around: across the edge, with and without integral action."""
    (_, _, _, rec), S, _ = chosen
    rng = np.random.default_rng(7)
    for c in rec["candidates"][:4]:
        edge, z = np.array(c["edge_omega"]), (c["damping"],) * 2
        b = (c["integral"],) * 2 if c["integral"] else None
        for factor in rng.uniform(0.5, 1.6, size=(12, 2)):
            omega = tuple(factor * edge)
            assert S.decays(omega, z, 0.995, b) == (S.radius(omega, z, b) < 0.995)


@pytest.mark.slow
def test_the_lazy_edge_is_the_edge_of_the_whole_scan(chosen):
    """``_edge_of`` stops its scan past the edge and uses the quick test; the edge is the one of the plain
    rule, written out here with the spectral radius at every scan point: the first run of decaying
    bandwidths from the lowest, bisected at its end (the same bisection, ``_edge``), then each joint alone."""
    from lmi.robust_design import SCAN, _edge as bisect, _edge_of

    (_, _, _, rec), S, (_, _, sensing) = chosen
    nyquist = math.pi / float(sensing["dt"])
    grid = np.geomspace(1.0, nyquist, SCAN)

    for c in rec["candidates"][:6]:
        z = (c["damping"],) * 2
        b = (c["integral"],) * 2 if c["integral"] else None
        decays = [S.radius((w, w), z, b) < 0.995 for w in grid]
        i0 = decays.index(True)
        i1 = next((i for i in range(i0, len(grid)) if not decays[i]), len(grid))
        common = float(grid[-1]) if i1 == len(grid) else bisect(
            lambda w: S.radius((w, w), z, b) < 0.995, float(grid[i1 - 1]), float(grid[i1]))
        edge = [common, common]
        for j in range(2):
            def ok(w, j=j):
                om = list(edge)
                om[j] = w
                return S.radius(tuple(om), z, b) < 0.995
            edge[j] = bisect(ok, edge[j], min(3.0 * edge[j], nyquist))
        assert _edge_of(S, z, b, 0.995, grid, nyquist) == edge == c["edge_omega"]


@pytest.mark.slow
def test_the_choice_is_the_least_score_certified_and_rounded(chosen):
    (omega, zeta, beta, rec), S, (ar, record, sensing) = chosen
    tried = [c for c in rec["candidates"] if c.get("tries")]
    assert min(rec["candidates"], key=lambda c: c["score"]) is tried[0]  # the best score is tried first
    # the gains are 3-digit numbers from the margin of the edge (then 10 % steps): no solver digits in them
    assert all(w == float(f"{w:.3g}") for w in omega) and zeta[0] in (0.6, 0.8)


@pytest.mark.slow
def test_a_candidate_the_later_checks_refuse_gives_way_to_the_next(chosen):
    """``accept`` (the lmi stage's ideal-loop checks) is asked before the set certificate: the candidate it
    refuses is recorded with why, and the search goes on to the next one by score, not to exit 3."""
    from lmi.robust_design import choose

    (omega, zeta, beta, rec), _, (ar, record, sensing) = chosen
    asked = []

    def accept(om, z, b):
        asked.append(list(om))
        return "refused here" if list(om) == list(omega) else None

    om2, _, _, rec2 = choose(ar, record, sensing, 0.995, polytope=False, damping=(0.6, 0.8), integral=(0.0, 0.3),
                             accept=accept)
    assert list(omega) in asked and list(om2) != list(omega) and rec2["set_certificate"]["holds"]
    refused = [t for c in rec2["candidates"] for t in c.get("tries", []) if t.get("refused_by") == "accept"]
    assert refused == [{"omega": list(omega), "holds": False, "reason": "refused here", "refused_by": "accept"}]
    assert rec2["chosen_candidate"]["score"] >= rec["chosen_candidate"]["score"]


def test_when_the_later_checks_refuse_every_candidate_the_error_says_which_and_what_to_relax(two_link_model):
    """Every candidate refused by ``accept``: exit 3 naming the ideal-loop checks and [design].zeta, after
    asking each candidate once (no set certificate, no back-off)."""
    from lmi.options import parse_design
    from lmi.robust_design import choose
    from lmi.synthesis import _arrays, premise_set
    from tsfuzzy.errors import DesignError

    model = json.loads((two_link_model / "model.json").read_text())
    ar = _arrays(model)
    opts = parse_design(model["design"], model["scenario"], 2)
    ar, _ = premise_set(model, ar, opts)
    asked = []
    with pytest.raises(DesignError) as exc:
        choose(ar, None, opts.implemented_sensing(), 0.995, polytope=False, damping=(0.6,), integral=(0.0, 0.3),
               accept=lambda om, z, b: asked.append(om) or "not attenuated enough")
    assert exc.value.exit_code == 3 and "[design].zeta" in str(exc.value) and "not attenuated enough" in str(exc.value)
    assert len(asked) == len(set(asked)) == 6    # 2 integral ratios x 3 margins, each asked once


def test_the_lowpass_cutoffs_are_searched_where_the_rounding_binds(two_link_model):
    """With no joint lowered for the encoder (no encoder here), a list with 0 searches no other cutoff and
    says so; a list without 0 searches every cutoff; each candidate carries its cutoff, and the chosen
    one's set certificate is for the loop with that low-pass."""
    from lmi.options import parse_design
    from lmi.robust_design import choose
    from lmi.synthesis import _arrays, premise_set

    model = json.loads((two_link_model / "model.json").read_text())
    ar = _arrays(model)
    opts = parse_design(model["design"], model["scenario"], 2)
    ar, _ = premise_set(model, ar, opts)
    kw = dict(polytope=False, damping=(0.6,), integral=(0.3,))
    _, _, _, rec = choose(ar, None, opts.implemented_sensing(), 0.995, lowpass=(0.0, 100.0), **kw)
    assert rec["lowpass_not_searched"] == [100.0]
    assert {c["velocity_lowpass_hz"] for c in rec["candidates"]} == {0.0}
    _, _, _, rec = choose(ar, None, opts.implemented_sensing(), 0.995, lowpass=(50.0, 100.0), **kw)
    assert rec["lowpass_not_searched"] is None
    assert {c["velocity_lowpass_hz"] for c in rec["candidates"]} == {50.0, 100.0}
    for d in rec["set_certificate"]["per_delay"].values():
        assert d["loop"]["velocity_lowpass_hz"] == pytest.approx(rec["chosen"]["velocity_lowpass_hz"], rel=1e-12)


@pytest.mark.parametrize("beta, lowpass", [(None, 0.0), (0.3, 0.0), (0.3, 100.0)])
def test_the_rounding_model_matches_a_simulation_of_the_loop(two_link_model, beta, lowpass):
    """_Set.noise_rms against the loop simulated step by step from its definition (ZOH plant, rounding
    as uniform noise of ±Δ/2 on the measured angles, difference, filter, the controller's own low-pass,
    integral of the measured angle error, one period of delay): the RMS command agrees to 3 %, and it
    scales with Δ as a linear model must."""
    from lmi.implemented import Chain
    from lmi.robust_design import _Set
    from lmi.sampled import zoh
    from lmi.synthesis import _arrays

    model = json.loads((two_link_model / "model.json").read_text())
    ar = _arrays(model)
    ar["E_lmi"] = ar["E"]
    sensing = {"velocity": "difference", "velocity_filter_hz": 200.0, "delay_steps": 1, "dt": 0.001,
               "velocity_lowpass_hz": lowpass}
    S = _Set(ar, None, sensing, False)
    S.A, S.E = [np.asarray(ar["A"])[:1]], [np.asarray(ar["E"])[:1]]     # one frozen loop: pair (0, 0)
    omega, zeta, counts = (150.0, 150.0), (0.6, 0.6), 65536
    b = None if beta is None else (beta, beta)
    u_rms, _ = S.noise_rms(omega, zeta, counts, b)
    np.testing.assert_allclose(S.noise_rms(omega, zeta, counts // 2, b)[0], 2 * u_rms, rtol=1e-9)
    F = S.gains(omega, zeta, b)[0][0]
    chain = Chain.of(sensing, 0.001)
    Phi, Gam = zoh(np.asarray(ar["A"])[0], np.asarray(ar["B"]), np.asarray(ar["E"])[0], 0.001)
    rng = np.random.default_rng(1)
    step = 2 * np.pi / counts
    e, q_prev, v_prev, u_prev, z, w = np.zeros(4), np.zeros(2), np.zeros(2), np.zeros(2), np.zeros(2), np.zeros(2)
    us = []
    for k in range(60000):
        q = e[:2] + rng.uniform(-step / 2, step / 2, 2)      # the measured angle error
        ve = chain.pole * v_prev + (1 - chain.pole) * (q - q_prev) / 0.001
        w = chain.lowpass * w + (1 - chain.lowpass) * ve     # the controller's own low-pass (none: w = ve)
        u = -F @ np.concatenate([q, w] + ([z] if beta is not None else []))
        e = Phi @ e + Gam @ u_prev                           # the command of the previous sample acts now
        q_prev, v_prev, u_prev, z = q, ve, u, z + 0.001 * q
        if k >= 5000:
            us.append(u)
    np.testing.assert_allclose(np.sqrt(np.mean(np.square(us), axis=0)), u_rms, rtol=0.03)


def test_the_stationary_covariance_solves_the_lyapunov_equation():
    """lmi.robust_design.stationary_covariance (batched doubling): X = A X Aᵀ + Q for a stack of stable
    loops, slow ones included (radius 0.9999), equal to scipy's solver; symmetric, semidefinite."""
    import scipy.linalg as sla

    from lmi.robust_design import stationary_covariance

    rng = np.random.default_rng(3)
    A = rng.normal(size=(6, 9, 9))
    A *= (np.array([0.3, 0.9, 0.99, 0.999, 0.9999, 0.5]) / np.max(np.abs(np.linalg.eigvals(A)), axis=1))[:, None, None]
    N = rng.normal(size=(6, 9, 2))
    Q = N @ np.swapaxes(N, -1, -2)
    X = stationary_covariance(A, Q)
    for a, q, x in zip(A, Q, X):
        np.testing.assert_allclose(x, a @ x @ a.T + q, rtol=0, atol=1e-9 * np.abs(x).max())
        np.testing.assert_allclose(x, sla.solve_discrete_lyapunov(a, q), rtol=0, atol=1e-7 * np.abs(x).max())
        assert np.array_equal(x, x.T) and np.linalg.eigvalsh(x).min() >= -1e-9 * np.abs(x).max()


@pytest.mark.parametrize("root, power", [(0.37, 3.0), (0.9, 1.0), (0.012, 6.0)])
def test_the_largest_quiet_factor_is_the_root_from_below(root, power):
    """lmi.robust_design._largest_quiet: on a ratio growing like f^p (and infinite above the bracket's top,
    as a loop's rounding without a bound), the largest f with ratio ≤ 1, to 1e-6 relative, never above it."""
    from lmi.robust_design import _largest_quiet

    calls = []

    def ratio(f):
        calls.append(f)
        return (f / root) ** power if f < 0.95 else float("inf")

    f = _largest_quiet(ratio, root * 0.7 ** 3, 1.0)
    assert ratio(f) <= 1.0 and f == pytest.approx(root, rel=1e-6)
    assert len(calls) < 30
