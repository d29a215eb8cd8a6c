"""The certified region under the torque limit (lmi.region, design.json ``certified_region``).

Properties: the feedforward bound contains the T-S feedforward at random states of the domain; on the
level set no vertex gain commands more than the feedback's share of the limit, and some state of it
reaches that share exactly (the level is the largest); the ellipse R is the level set's slice; a
loop switching at random between the frozen vertex loops from R's boundary keeps every command
inside the limit and converges; and the harness, from initial errors on R's boundary, never
saturates and converges (experiment.region).
"""
from __future__ import annotations

import copy
import json

import numpy as np
import pytest

from lmi.implemented import Chain, layout, loop_gains, loop_matrices
from lmi.loop_certificate import acceleration_similarity, certified_loops
from lmi.region import _corners, certified_region, feedforward_bound, reference_samples


def _arrays(design):
    return {"A": design["A_vertices"], "E_lmi": design["E_vertices"], "B": design["B"], "D": design["D"],
            "n": design["n"]}


def _chain(design):
    lp = design["implemented_certificate"]["loop"]
    return Chain(dt=lp["dt"], difference=lp["velocity"] == "difference", pole=lp["velocity_filter_pole"],
                 delay=lp["delay_steps"])


@pytest.fixture(scope="module")
def region(two_link_build):
    design = two_link_build[0]
    assert design["certified_region"]["holds"], design["certified_region"]
    return design, design["certified_region"]


def _setup(design):
    G = loop_gains(design["gains"], design.get("integral_gains"))
    chain = _chain(design)
    ic = design["implemented_certificate"]
    Si = np.diag(1.0 / np.asarray(ic["scale"]))
    P = Si @ np.asarray(ic["P_scaled"]) @ Si
    return G, chain, P


def test_the_feedforward_bound_contains_the_feedforward_at_random_states(region):
    from codegen.reference_np import NumpyController

    design, cr = region
    refs = reference_samples(design, design["uncertainty"]["reference_offsets"])
    task, first = feedforward_bound(design["A_vertices"], design["E_vertices"], design["B"], refs)
    assert np.allclose(task, cr["feedforward"], rtol=1e-2)   # design.json rounds it up to 3 significant digits
    assert np.all(np.asarray(cr["feedforward"]) >= task)
    ff_only = copy.deepcopy(design)
    ff_only["gains"] = np.zeros_like(np.asarray(design["gains"])).tolist()   # u = u_ff
    ctrl = NumpyController(ff_only)
    rng = np.random.default_rng(3)
    lo = np.array([design["domain"][s][0] for s in design["state"]])
    hi = np.array([design["domain"][s][1] for s in design["state"]])
    most = np.zeros(design["n"])
    for _ in range(400):
        xr, dxr = refs[rng.integers(len(refs))]
        k = rng.integers(xr.shape[1])
        x = lo + (hi - lo) * rng.random(len(lo))
        u, _ = ctrl(x, xr[:, k], dxr[:, k])
        most = np.maximum(most, np.abs(u))
    assert np.all(most <= task * (1 + 1e-12)), (most, task)
    assert np.all(first <= task)


def test_the_level_is_the_largest_on_which_no_vertex_command_reaches_the_feedback_share(region):
    design, cr = region
    G, chain, P = _setup(design)
    n, c = design["n"], cr["level"]
    budget = np.asarray(cr["feedback_budget"])
    Q = np.linalg.inv(P)
    loops = []
    at, size = layout(chain, 2 * n, n, True)
    reached = np.zeros(n)
    for i in range(len(design["A_vertices"])):
        for k in range(len(design["E_vertices"])):
            _, _, _, H = loop_matrices(design["A_vertices"][i], design["E_vertices"][k], design["B"], design["D"],
                                       chain, True)
            _, Ti = acceleration_similarity(design["E_vertices"][k], size, n)
            rows = G[i][k] @ H @ Ti
            loops.append(rows)
            for j in range(n):   # the state of the level set that maximises this row's command
                xi = np.sqrt(c) * Q @ rows[j] / np.sqrt(rows[j] @ Q @ rows[j])
                reached[j] = max(reached[j], abs(rows[j] @ xi))
    rng = np.random.default_rng(5)
    L = np.linalg.cholesky(Q)
    for _ in range(300):   # random states of the level set's boundary: V = c
        xi = np.sqrt(c) * L @ (lambda v: v / np.linalg.norm(v))(rng.standard_normal(size))
        assert xi @ P @ xi == pytest.approx(c, rel=1e-9)
        for rows in loops:
            assert np.all(np.abs(rows @ xi) <= budget * (1 + 1e-9))
    # the largest: some joint's share is met exactly (the domain constraint, the other cap, did not bind here)
    assert np.max(reached / budget) == pytest.approx(1.0, rel=1e-9)


def test_R_is_the_slice_of_the_level_set_at_the_warm_start(region):
    design, cr = region
    _, chain, P = _setup(design)
    n = design["n"]
    at, size = layout(chain, 2 * n, n, True)
    R = np.asarray(cr["R"])
    rng = np.random.default_rng(7)
    for _ in range(20):
        e = rng.standard_normal(2 * n)
        e /= np.sqrt(e @ R @ e)
        xi = np.zeros(size)
        xi[at["e"]] = e
        xi[at["q_prev"]] = e[:n]
        assert xi @ P @ xi == pytest.approx(cr["level"], rel=1e-9)
    assert cr["max_angle_error"] == [pytest.approx(1 / np.sqrt(R[j, j]), rel=1e-2) for j in range(n)]
    assert all(m <= 1 / np.sqrt(R[j, j]) for j, m in enumerate(cr["max_angle_error"]))


def test_a_loop_switching_between_vertex_loops_from_the_boundary_stays_below_the_limit_and_converges(region):
    """The frozen-vertex reading the region is proved in: switching among the certificate's vertex loops,
    each in its own coordinates (the delayed command in units of that vertex's inertia)."""
    design, cr = region
    G, chain, P = _setup(design)
    n = design["n"]
    loops, _, _ = certified_loops(design["A_vertices"], design["E_vertices"], design["B"], design["D"], G, chain)
    at, size = layout(chain, 2 * n, n, True)
    rows = {}
    for i in range(len(design["A_vertices"])):
        for k in range(len(design["E_vertices"])):
            _, _, _, H = loop_matrices(design["A_vertices"][i], design["E_vertices"][k], design["B"], design["D"],
                                       chain, True)
            rows[(i, k)] = G[i][k] @ H @ acceleration_similarity(design["E_vertices"][k], size, n)[1]
    budget = np.asarray(cr["feedback_budget"])
    R = np.asarray(cr["R"])
    rng = np.random.default_rng(11)
    for trial in range(6):
        e = rng.standard_normal(2 * n)
        e /= np.sqrt(e @ R @ e)
        xi = np.zeros(size)
        xi[at["e"]] = e
        xi[at["q_prev"]] = e[:n]
        V0 = xi @ P @ xi
        for step in range(3000):
            pair, Acl, _ = loops[rng.integers(len(loops))]
            assert np.all(np.abs(rows[tuple(pair)] @ xi) <= budget * (1 + 1e-9))
            Vb = xi @ P @ xi
            xi = Acl @ xi
            assert xi @ P @ xi <= cr["rho"] ** 2 * Vb * (1 + 1e-9)
        assert xi @ P @ xi < 1e-6 * V0


def test_an_ultimate_bound_is_given_exactly_when_a_level_set_stays_invariant_with_the_inputs(region):
    design, cr = region
    G, chain, _ = _setup(design)
    refs = reference_samples(design, design["uncertainty"]["reference_offsets"])
    kw = dict(torque_limit=[50.0, 50.0], references=refs, domain=design["domain"], state=design["state"])
    tiny = certified_region(_arrays(design), G, chain, design["implemented_certificate"], disturbance=[1e-9, 1e-9],
                            counts=None, **kw)
    assert tiny["with_inputs"]["invariant"] and tiny["ultimate_e_q"] is not None
    big = certified_region(_arrays(design), G, chain, design["implemented_certificate"], disturbance=[0.5, 0.5],
                           counts=2 ** 17, **kw)
    wi = big["with_inputs"]
    assert wi["invariant"] == (wi["per_sample"]["disturbance"] + wi["per_sample"]["rounding"] <= wi["room"])
    assert (big["ultimate_e_q"] is None) == (not wi["invariant"])
    # the rounding's direct share of the command: no rounding sequence of the box gives more, at any vertex pair
    n = design["n"]
    from lmi.implemented import measurement_noise_input
    _, Hn = measurement_noise_input(chain, 2 * n, n, True)
    half = np.pi / 2 ** 17
    rng = np.random.default_rng(4)
    most = np.zeros(n)
    for i in range(len(design["A_vertices"])):
        for k in range(len(design["E_vertices"])):
            for _ in range(50):
                most = np.maximum(most, np.abs(G[i][k] @ Hn @ (half * np.sign(rng.standard_normal(n)))))
    assert np.all(most <= np.asarray(wi["rounding_command"]) * (1 + 1e-12))
    assert wi["level"] < big["level"]     # less budget, a smaller level set


def test_a_region_is_refused_when_the_feedforward_alone_reaches_the_limit(region):
    design, cr = region
    G, chain, _ = _setup(design)
    refs = reference_samples(design, design["uncertainty"]["reference_offsets"])
    with pytest.raises(ValueError, match="feedforward alone reaches the torque limit on joint 1"):
        certified_region(_arrays(design), G, chain, design["implemented_certificate"],
                         torque_limit=[0.9 * cr["feedforward"][0], 50.0], references=refs, domain=design["domain"],
                         state=design["state"])


def test_the_input_gain_takes_the_worst_box_corner():
    from lmi.region import _input_gain

    rng = np.random.default_rng(2)
    Psq = rng.standard_normal((5, 5))
    Gs = [rng.standard_normal((5, 3)) for _ in range(4)]
    amp = np.array([0.5, 1.0, 2.0])
    g = _input_gain(Psq, Gs, amp)
    for _ in range(2000):   # any input in the box gives at most g
        a = amp * (2 * rng.random(3) - 1)
        assert max(np.linalg.norm(Psq @ G @ a) for G in Gs) <= g * (1 + 1e-12)
    assert len(_corners(3)) == 4


@pytest.mark.slow
def test_the_harness_from_the_boundary_never_saturates_and_converges(region, two_link_build, tmp_path):
    """experiment.region's boundary runs on the generated C: no saturated step, every run converged."""
    from experiment.cases import run_cases
    from experiment.region import region_cases, region_summary
    from harness import compile_harness, preset

    design, design_path, gen = two_link_build
    binary = compile_harness(design["name"], gen, tmp_path / "harness")
    over = preset(design, design["certified_region"]["preset"])
    cases = [c for c in region_cases(design, over) if c.group in ("boundary", "preset start")]
    res = run_cases(design, cases, gen_dir=gen, binary=binary, base={}, workers=1)
    out = region_summary(design, cases, res, "realistic", over.get("initial_error"))
    b = out["groups"]["boundary"]
    assert b["runs"] == len([c for c in cases if c.group == "boundary"]) >= 16
    assert b["saturated"] == 0 and b["domain_exits"] == 0 and b["converged"] == b["runs"], b
    assert out["start"]["inside"] is False      # 0.05 rad is far outside, and says so
    # far outside the region (the preset's 0.05 rad), the same loop saturates: the check can fail
    assert out["groups"]["preset start"]["saturated"] == 1, out["groups"]["preset start"]
    json.dumps(out)


def test_design_json_lists_what_is_not_proven(region):
    """``not_proven`` names the blend exactly when sampled_blend does not hold, and saturation outside the region."""
    from lmi.synthesis import not_proven

    design, cr = region
    listed = design["not_proven"]
    assert listed == not_proven(design)
    assert any("time-varying blend" in s for s in listed) == (not design["sampled_blend"]["holds"])
    assert any(s.startswith("torque saturation outside certified_region") for s in listed)
    assert any(s.startswith("memberships and feedforward computed from the measured") for s in listed) == \
        (not design["measured_premises"]["holds"])
    no_region = {**design, "certified_region": {"holds": False, "reason": "x"}}
    assert any(s == "torque saturation everywhere: no certified region" for s in not_proven(no_region))
