"""modelgen.polytope: the E box-vertex check and the certified E premise polytope."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import sympy as sp

from modelgen.bounds import numpy_function
from modelgen.model import to_json
from modelgen.polytope import E_at, enumerate_vertices, multilinear
from tsfuzzy.errors import ModelError


@pytest.fixture(scope="module")
def two(two_link_modelgen):
    model = two_link_modelgen  # build(load_model("models/two_link.toml")), once per session (tests/conftest.py)
    return model, json.loads(json.dumps(to_json(model)))  # through JSON, as the later stages read it


@pytest.fixture(scope="module")
def three(three_link_modelgen):
    model = three_link_modelgen  # build(load_model("models/three_link.toml")), once per session
    return model, json.loads(json.dumps(to_json(model)))


def _states(d: dict, count: int, seed: int) -> np.ndarray:
    """Seeded uniform states of the model's domain box, shape (count, 2n)."""
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(*d["domain"][s], size=count) for s in d["state"]])


def _premise_values(d: dict, X: np.ndarray, matrix: str = "E") -> np.ndarray:
    """The premises of one matrix at states X, from their model.json expression strings."""
    syms = [sp.Symbol(s) for s in d["state"]]
    loc = {s.name: s for s in syms} | {"sinc": sp.sinc}
    cols = []
    for p in d["premises"]:
        if p["matrix"] == matrix:
            f = numpy_function(sp.sympify(p["expr"], locals=loc), syms)
            cols.append(np.broadcast_to(np.asarray(f(*X.T), dtype=float), (len(X),)))
    return np.column_stack(cols)


def _halfspaces(d: dict) -> tuple[np.ndarray, np.ndarray]:
    hs = d["E_polytope"]["halfspaces"]
    return np.array([h["normal"] for h in hs]), np.array([h["offset"] for h in hs])


def test_two_link_box_vertices_pd_and_no_polytope(two):
    _, d = two
    check = d["E_vertex_check"]
    assert check["positive_definite"] is True and check["indefinite_vertices"] == []
    assert len(check["lambda_min"]) == len(d["E_vertices"]) == 2
    assert all(v > 0 for v in check["lambda_min"])
    assert d["E_polytope"] is None


@pytest.mark.slow
def test_three_link_box_vertices_flagged(three):
    _, d = three
    check = d["E_vertex_check"]
    lam = [np.linalg.eigvalsh(np.array(V)).min() for V in d["E_vertices"]]
    np.testing.assert_allclose(check["lambda_min"], lam, rtol=0, atol=1e-12)
    assert check["positive_definite"] is False
    assert check["indefinite_vertices"] == [k for k, v in enumerate(lam) if v <= 0]
    assert len(check["indefinite_vertices"]) == 7


@pytest.mark.slow
def test_three_link_polytope_vertices_pd(three):
    _, d = three
    poly = d["E_polytope"]
    assert poly["premises"] == [p["name"] for p in d["premises"] if p["matrix"] == "E"]
    assert poly["cuts"] == sum(h["kind"] == "cut" for h in poly["halfspaces"]) > 0
    assert len(poly["vertices"]) == len(poly["E_at_vertices_lambda_min"])
    lam = [np.linalg.eigvalsh(E_at(d, v)).min() for v in poly["vertices"]]
    np.testing.assert_allclose(poly["E_at_vertices_lambda_min"], lam, rtol=0, atol=1e-12)
    assert min(lam) == pytest.approx(poly["min_lambda_min"], abs=1e-12)
    assert min(lam) >= poly["margin"] > 0
    # the vertices are the polytope's: on it, and sorted lexicographically
    A, b = _halfspaces(d)
    V = np.array(poly["vertices"])
    assert np.all(V @ A.T <= b + 1e-9)
    key = [tuple(float(f"{x:.12g}") for x in v) for v in V]  # the documented sort key
    assert key == sorted(key)
    # a vertex on a box facet has that premise exactly at its certified bound
    for j, p in enumerate(poly["premises"]):
        bound = next(q for q in d["premises"] if q["name"] == p)
        near = np.abs(V[:, j] - bound["min"]) < 1e-9
        assert np.all(V[near, j] == bound["min"])


@pytest.mark.slow
def test_three_link_polytope_contains_the_domain(three):
    _, d = three
    A, b = _halfspaces(d)
    Z = _premise_values(d, _states(d, 20000, seed=7))
    lhs = Z @ A.T
    assert np.all(lhs <= b + 1e-12), float(np.max(lhs - b))  # 1e-12: rounding of the evaluation of z
    for h, sampled in zip(d["E_polytope"]["halfspaces"], lhs.max(axis=0)):
        assert h["offset"] >= h["proof"]["sampled_max"]  # certified bound >= what certify_range sampled
        assert h["offset"] >= sampled - 1e-12  # ... and >= what this test samples
        assert "interval" in h["proof"]["method"] and h["proof"]["boxes"] >= 1
    # E is positive definite at every sampled premise vector, and (convexity) the polytope holds them
    assert min(np.linalg.eigvalsh(E_at(d, z)).min() for z in Z[:500]) > 0


@pytest.mark.slow
def test_E_at_box_corners_and_physical_states(three, two):
    for _, d in (three, two):
        prem = [p for p in d["premises"] if p["matrix"] == "E"]
        p = len(prem)
        for k, Ek in enumerate(d["E_vertices"]):
            corner = [prem[j]["max"] if (k >> (p - 1 - j)) & 1 else prem[j]["min"] for j in range(p)]
            np.testing.assert_array_equal(E_at(d, corner), np.array(Ek))
        syms = [sp.Symbol(s) for s in d["state"]]
        loc = {s.name: s for s in syms} | {"sinc": sp.sinc}
        E_sym = sp.Matrix([[sp.sympify(e, locals=loc) for e in row] for row in d["descriptor"]["E"]])
        f = numpy_function(E_sym, syms)
        X = _states(d, 50, seed=3)
        Z = _premise_values(d, X)
        E0, coeff = np.array(d["E0"]), [np.array(q["coeff"]) for q in prem]
        for x, z in zip(X, Z):
            E = E_at(d, z)
            np.testing.assert_allclose(E, np.array(f(*x), dtype=float), rtol=0, atol=1e-12)
            np.testing.assert_allclose(E, E0 + sum(zj * Cj for zj, Cj in zip(z, coeff)), rtol=0, atol=1e-12)


@pytest.mark.slow
def test_multilinear_interpolates_A_vertices(three):
    _, d = three
    prem = [p for p in d["premises"] if p["matrix"] == "A"]
    X = _states(d, 20, seed=5)
    Z = _premise_values(d, X, "A")
    A0, coeff = np.array(d["A0"]), [np.array(q["coeff"]) for q in prem]
    for z in Z:
        got = multilinear(d["A_vertices"], [q["min"] for q in prem], [q["max"] for q in prem], z)
        np.testing.assert_allclose(got, A0 + sum(zj * Cj for zj, Cj in zip(z, coeff)), rtol=0, atol=1e-11)


@pytest.mark.slow
def test_every_cut_removes_its_vertex(three):
    _, d = three
    hs = d["E_polytope"]["halfspaces"]
    A, b = _halfspaces(d)
    n_box = sum(h["kind"] == "box" for h in hs)
    assert n_box == 2 * len(d["E_polytope"]["premises"]) and all(h["kind"] == "box" for h in hs[:n_box])
    interior = _premise_values(d, _states(d, 2000, seed=11)).mean(axis=0)
    for j in range(n_box, len(hs)):
        h = hs[j]
        assert h["kind"] == "cut"
        v = np.array(h["removes"]["vertex"])
        # v was a vertex of the polytope before this cut, with E not positive definite enough ...
        before = enumerate_vertices(A[:j], b[:j], interior)
        assert np.min(np.max(np.abs(before - v), axis=1)) < 1e-9
        assert h["removes"]["lambda_min"] < d["E_polytope"]["margin"]
        assert h["removes"]["lambda_min"] == pytest.approx(np.linalg.eigvalsh(E_at(d, v)).min(), abs=1e-12)
        # ... and the cut removes it
        assert np.dot(h["normal"], v) > h["offset"]
        assert h["removes"]["normal_dot_vertex"] == pytest.approx(np.dot(h["normal"], v), abs=1e-12)
        assert np.linalg.norm(h["normal"]) == pytest.approx(1.0, abs=1e-11)


@pytest.mark.slow
def test_vertex_enumeration_is_order_independent(three):
    _, d = three
    A, b = _halfspaces(d)
    interior = np.mean(d["E_polytope"]["vertices"], axis=0)
    perm = np.random.default_rng(0).permutation(len(b))
    np.testing.assert_allclose(enumerate_vertices(A[perm], b[perm], interior),
                               np.array(d["E_polytope"]["vertices"]), rtol=0, atol=1e-12)


@pytest.mark.slow
def test_cut_budget_exhausted_is_a_clear_model_error(three):
    from modelgen import polytope
    from modelgen.model import _box

    model, _ = three
    box = _box(model.spec, model.states)
    with pytest.raises(ModelError, match=r"z10, z11, z12.*cannot enclose the E premises.*after 1 cuts"):
        E0 = np.array(model.E_split.X0.tolist(), dtype=float)
        polytope.e_polytope(E0, [np.array(T.tolist(), dtype=float) for T in model.E_split.terms],
                            [p.expr for p in model.E_ts.premises], [p.name for p in model.E_ts.premises],
                            [p.bound for p in model.E_ts.premises], box, max_cuts=1)


def test_E_at_needs_numpy_only():
    code = ("import sys, numpy as np; from modelgen.polytope import E_at; "
            "print('sympy' in sys.modules, 'scipy' in sys.modules)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert r.stdout.split() == ["False", "False"]


@pytest.mark.slow
def test_model_md_reports_the_polytope(three):
    from modelgen.render import markdown

    model, d = three
    text = markdown(model)
    assert "7 of 8 box vertices are not positive definite" in text
    assert f"{len(d['E_polytope']['vertices'])} vertices" in text and "Certified E polytope" in text
