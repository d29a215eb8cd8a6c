"""The lmi stage on a model larger than the seed's (issue 11): the three-link arm.

Properties: the direct conic build solves what cvxpy solves; pairs with equal closed loops share one
LMI and the certificate still checks every pair; the E polytope's vertices make E positive definite and
the gains over it are affine; the three-link design (the model file's own [design]) is certified at
every (A corner, polytope vertex) pair; the size guard estimates the formulation it refuses and says what
would shrink it; an E box with indefinite corners is refused with the option that fixes it.
"""
from __future__ import annotations

import json

import numpy as np
import pytest
import scipy.sparse as sp

from tsfuzzy.errors import DesignError, ModelError



@pytest.fixture(scope="module")
def three(three_link_model):
    """(model.json as a dict, its folder): the session's three-link model (tests/conftest.py)."""
    return json.loads((three_link_model / "model.json").read_text()), three_link_model


@pytest.fixture(scope="module")
def three_design(three_link_build):
    """(design.json as a dict, the lmi stage's stdout): the session's three-link design."""
    return three_link_build[0], three_link_build[3]


def _random_lmi_problem(rng, nv=5, s=4, blocks=3):
    """minimise cᵀx over Σ x_j G_ij + C_i ⪰ 0 with C_i ≻ 0 (x = 0 is strictly feasible) and a box."""
    out = []
    for _ in range(blocks):
        G = rng.standard_normal((nv, s, s))
        G = G + G.transpose(0, 2, 1)
        C = np.eye(s) * s
        out.append((sp.csr_matrix(G.reshape(nv, s * s).T), C.reshape(-1), s))
    return out, rng.standard_normal(nv)


def test_direct_conic_build_solves_what_cvxpy_solves():
    import cvxpy as cp

    from lmi import conic

    rng = np.random.default_rng(7)
    blocks, c = _random_lmi_problem(rng)
    K = sp.vstack([sp.eye(5), -sp.eye(5)]).tocsr()
    h = np.ones(10)
    res = conic.solve(conic.build(5, blocks, c, K, h))
    assert res.status == "optimal"
    x = cp.Variable(5)
    cons = [cp.reshape(G @ x + cc, (s, s), order="C") >> 0 for G, cc, s in blocks] + [K @ x <= h]
    cp.Problem(cp.Minimize(c @ x), cons).solve(solver=cp.CLARABEL)
    assert abs(c @ res.x - c @ x.value) <= 1e-6 * max(1.0, abs(c @ x.value))
    for G, cc, s in blocks:  # the solution is feasible for the original (full, row-major) LMIs
        assert np.linalg.eigvalsh((G @ res.x + cc).reshape(s, s))[0] >= -1e-7


def test_triangle_order_is_clarabels():
    """Upper triangle, column-major, off-diagonals scaled by √2: the 2 × 2 inequality [[t, 1], [1, 4]] ⪰ 0
    has the least t = 1/4 only if the off-diagonal entry lands where Clarabel reads it."""
    from lmi import conic

    G = np.zeros((4, 1))
    G[0, 0] = 1.0
    c = np.array([0.0, 1.0, 1.0, 4.0])
    res = conic.solve(conic.build(1, [(sp.csr_matrix(G), c, 2)], np.array([1.0])))
    assert res.status == "optimal" and abs(res.x[0] - 0.25) < 1e-7


@pytest.mark.slow
def test_equal_closed_loops_share_one_lmi(three):
    """Scheduled gains cancel the matched premises: every A corner gives the same closed loop, so the
    LMIs built are one per E vertex; a fixed PD does not cancel, and every pair keeps its own LMI."""
    from lmi import synthesis
    from lmi.options import parse_design

    model, _ = three
    ar = synthesis._arrays(model)
    opts = parse_design(model["design"], model["scenario"], ar["n"])
    ar, pset = synthesis.premise_set(model, ar, opts)
    fixed = synthesis.fixed_gains(ar, opts)
    pairs = synthesis.distinct_pairs(ar, opts, fixed)
    assert len(pairs) == len(ar["E_lmi"]) == pset["polytope_vertices"]
    Acl = np.asarray(ar["A"])[:, None] - ar["B"] @ fixed
    assert np.max(np.abs(Acl - Acl[:1])) <= 1e-9 * np.max(np.abs(Acl))  # the A corners really drop out
    pd = parse_design({**model["design"], "method": "certify", "scheduled_gain": False,
                       "fixed_gain": {"kp": 1000.0, "kd": 30.0}},
                      model["scenario"], ar["n"])
    assert len(synthesis.distinct_pairs(ar, pd, synthesis.fixed_gains(ar, pd))) == len(ar["A"]) * len(ar["E_lmi"])


@pytest.mark.slow
def test_polytope_vertices_make_E_definite_and_gains_affine(three):
    from lmi import synthesis
    from lmi.options import parse_design
    from tsfuzzy.vertices import affinity_defect, interpolate, normalized

    model, _ = three
    ar = synthesis._arrays(model)
    opts = parse_design(model["design"], model["scenario"], ar["n"])
    ar, pset = synthesis.premise_set(model, ar, opts)
    assert pset["used"] == "polytope" and pset["box_indefinite"]
    assert min(np.linalg.eigvalsh(E)[0] for E in ar["E_lmi"]) > 0
    # E at a polytope vertex is the affine E of the premises (the corners interpolated)
    z = np.asarray(model["E_polytope"]["vertices"][0])
    E = interpolate(model["E_vertices"], normalized(z, ar["E_min"], ar["E_max"]))
    np.testing.assert_allclose(E, ar["E_lmi"][0], rtol=0, atol=1e-15)
    box = synthesis.fixed_gains(ar, opts, "E")
    assert affinity_defect(np.asarray(box).reshape(-1, ar["n"] * ar["N"])) < 1e-12
    # the gain at a polytope vertex is the corner gains interpolated there (what the C code computes)
    t = normalized(z, ar["E_min"], ar["E_max"])
    F_poly = synthesis.fixed_gains(ar, opts)[5][0]
    F_int = interpolate(np.asarray(box)[5], t)
    np.testing.assert_allclose(F_poly, F_int, rtol=1e-12, atol=1e-9)


@pytest.mark.slow
def test_box_with_indefinite_corners_is_refused_with_the_fix(three):
    from lmi import design

    model, _ = three
    with pytest.raises(DesignError) as exc:
        design(model, {"premise_set": "box"})
    assert exc.value.exit_code == 3 and "premise_set" in str(exc.value) and "polytope" in str(exc.value)


@pytest.mark.slow
def test_synthesis_over_the_polytope_is_refused(three):
    from lmi import design

    model, _ = three
    with pytest.raises(ModelError) as exc:
        design(model, {"method": "theorem1", "scheduled_gain": False})
    assert exc.value.exit_code == 2 and "premise_set" in str(exc.value)


@pytest.mark.slow
def test_size_guard_estimates_the_chosen_formulation(three):
    """The full PDC synthesis over the three-link box (4,096 pairs, the first release's problem) is
    refused before anything is built, with its estimated time and memory and the options that shrink
    it; the shipped analysis formulation is counted as what it builds (one LMI per polytope vertex)."""
    from lmi import synthesis
    from lmi.options import parse_design

    model, _ = three
    ar = synthesis._arrays(model)
    synth = parse_design({"method": "theorem1", "premise_set": "box"}, model["scenario"], ar["n"])
    with pytest.raises(DesignError) as exc:
        synthesis.size_guard(ar, synth)
    msg = str(exc.value)
    assert "4096 rule pairs" in msg and "GiB" in msg and "estimated" in msg
    assert "scheduled_gain" in msg and "gain_structure" in msg
    opts = parse_design(model["design"], model["scenario"], ar["n"])
    ar, _ = synthesis.premise_set(model, ar, opts)
    est = synthesis.size_guard(ar, opts)
    assert est.rule_pairs == 512 * len(ar["E_lmi"]) and est.lmis == len(ar["E_lmi"]) + 1
    assert est.seconds() < 60 and synth_estimate_is_larger(ar, synth, est)


def synth_estimate_is_larger(ar, synth, est) -> bool:
    from lmi import theorem1

    full = theorem1.estimate(512, 8, 3, 6, "corrected", True, 4096, False)
    return full.seconds() > 100 * est.seconds() and full.memory_bytes() > 100 * est.memory_bytes()


@pytest.mark.slow
def test_three_link_design_is_certified_at_every_pair(three_design):
    d, out = three_design
    cert = d["certificate"]
    n_pairs = 512 * d["premise_set"]["polytope_vertices"]
    assert cert["holds"] and cert["rule_pairs"] == n_pairs and cert["premise_set"] == "polytope"
    assert cert["distinct_closed_loops"] == d["premise_set"]["polytope_vertices"]
    assert d["sampled"]["passes"] and d["sampled"]["worst_modulus"] < 1.0
    # design.json's gains are at the box corners, in the layout the contract names (F[i][k], n × 2n)
    F = np.asarray(d["gains"])
    assert F.shape == (512, 8, 3, 6)
    s = d["solver"]
    assert s["interface"].startswith("clarabel native")
    assert s["build_time"] < s["setup_time"] + s["solve_time"]  # the build is not the bottleneck
    assert "setup" in out and "build" in out
