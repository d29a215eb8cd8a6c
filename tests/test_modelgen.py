"""modelgen: dynamics, descriptor form, premises, bounds, vertices and the symbolic checks."""
from __future__ import annotations

import json

import numpy as np
import pytest
import sympy as sp
from sympy.physics import mechanics as me

from modelgen.checks import compare_descriptor, load_hand_model, run_checks, sinc_to_sin
from modelgen.dynamics import derive
from modelgen.model import build
from modelgen.spec import load_model
from modelgen.ts import membership_values

FIXTURES = "tests/fixtures"


@pytest.fixture(scope="module")
def two(two_link_modelgen):
    return two_link_modelgen  # build(load_model("models/two_link.toml")), once per session (tests/conftest.py)


@pytest.fixture(scope="module")
def three(three_link_modelgen):
    return three_link_modelgen  # build(load_model("models/three_link.toml")), once per session


def _sym(model, name):
    return {s.name: s for s in model.dynamics.q + model.dynamics.dq + tuple(p for p, _ in model.dynamics.params)}[name]


def test_two_link_matches_seed_closed_form(two):
    """M, C·dq, G of the seed's Sec. 5 (with α, β as printed) and the corrected E(3,3)."""
    s = lambda name: _sym(two, name)  # noqa: E731
    q1, q2, dq1, dq2 = s("q1"), s("q2"), s("dq1"), s("dq2")
    m1, m2, L1, r1, r2, I1, I2, g = (s(k) for k in ("m1", "m2", "L1", "r1", "r2", "I1", "I2", "g"))
    alpha = m1 * r1**2 + I1 + m2 * L1**2 + m2 * r2**2 + I2
    beta = m2 * r2**2 + I2
    h = m2 * L1 * r2 * sp.sin(q2)
    M = sp.Matrix([[alpha + 2 * m2 * L1 * r2 * sp.cos(q2), beta + m2 * L1 * r2 * sp.cos(q2)],
                   [beta + m2 * L1 * r2 * sp.cos(q2), beta]])
    Cdq = sp.Matrix([-h * (2 * dq1 * dq2 + dq2**2), h * dq1**2])
    G = sp.Matrix([(m1 * r1 + m2 * L1) * g * sp.sin(q1) + m2 * g * r2 * sp.sin(q1 + q2),
                   m2 * g * r2 * sp.sin(q1 + q2)])
    dyn = two.dynamics
    assert sp.simplify(dyn.M - M) == sp.zeros(2, 2)
    assert sp.simplify(dyn.Cdq - Cdq) == sp.zeros(2, 1)
    assert sp.simplify(dyn.G - G) == sp.zeros(2, 1)
    E = sp.diag(1, 1, M)  # docs/design.md §2: E = diag(I, M), E(3,3) = α + 2 m2 L1 r2 cos q2
    assert sp.simplify(two.descriptor.E - E) == sp.zeros(4, 4)


@pytest.mark.parametrize("n", [2, pytest.param(3, marks=pytest.mark.slow)])
def test_lagrange_agrees_with_sympy_mechanics(n):
    """The chain's M, C·dq, G equal LagrangesMethod on the same chain built from points and frames."""
    spec = load_model(f"models/{ {2: 'two', 3: 'three'}[n] }_link.toml")
    dyn = derive(spec)
    par = {s.name: s for s, _ in dyn.params}
    q, dq = dyn.q, dyn.dq
    t = me.dynamicsymbols._t
    qf = [me.dynamicsymbols(f"qq{i + 1}") for i in range(n)]
    N = me.ReferenceFrame("N")
    O = me.Point("O")
    O.set_vel(N, 0)
    frame, joint, bodies = N, O, []
    for i in range(n):
        Fi = frame.orientnew(f"F{i}", "Axis", [qf[i], N.z])
        # angle from the downward vertical: the link points along -y of its frame
        com = joint.locatenew(f"C{i}", -par[f"r{i + 1}"] * Fi.y)
        com.v2pt_theory(O, N, Fi) if i == 0 else com.set_vel(N, com.pos_from(O).dt(N))
        inertia = me.inertia(Fi, 0, 0, par[f"I{i + 1}"])
        bodies.append(me.RigidBody(f"B{i}", com, Fi, par[f"m{i + 1}"], (inertia, com)))
        bodies[-1].potential_energy = par[f"m{i + 1}"] * par["g"] * com.pos_from(O).dot(N.y)
        nxt = joint.locatenew(f"J{i + 1}", -par[f"L{i + 1}"] * Fi.y)
        nxt.set_vel(N, nxt.pos_from(O).dt(N))
        frame, joint = Fi, nxt
    L = me.Lagrangian(N, *bodies)
    lm = me.LagrangesMethod(L, qf)
    lm.form_lagranges_equations()
    to_plain = {**{qf[i].diff(t): dq[i] for i in range(n)}, **{qf[i]: q[i] for i in range(n)}}
    M_ref = lm.mass_matrix.subs(to_plain)
    rest = lm.forcing.subs(to_plain)  # forcing = −(C·dq + G)
    clean = lambda e: sp.expand(sp.expand_trig(e))  # noqa: E731
    assert (M_ref - dyn.M).applyfunc(clean) == sp.zeros(n, n)
    assert (rest + dyn.Cdq + dyn.G).applyfunc(clean) == sp.zeros(n, 1)


def test_two_link_premise_counts(two):
    """4 premises in A and 1 in E (2 × 16 rules) as in the seed; the standard form needs more."""
    assert (len(two.A_ts.premises), len(two.E_ts.premises)) == (4, 1)
    assert (two.A_ts.rules, two.E_ts.rules) == (16, 2)
    assert two.standard.premises > 5 and two.standard.rules == 2 ** two.standard.premises


@pytest.mark.parametrize("which", ["two", pytest.param("three", marks=pytest.mark.slow)])
def test_symbolic_checks_hold(which, request):
    model = request.getfixturevalue(which)
    failed = [c for c in run_checks(model) if not c.ok]
    assert not failed, failed


@pytest.mark.parametrize("which", ["two", pytest.param("three", marks=pytest.mark.slow)])
def test_vertex_sums_at_random_points(which, request):
    """Σ h_i A_i = A(x) and Σ v_k E_k = E(x) to 1e-12 relative at 1,000 in-domain points."""
    model = request.getfixturevalue(which)
    states = model.states
    rng = np.random.default_rng(42)
    box = [model.spec.domain[s.name] for s in states]
    pts = np.column_stack([rng.uniform(lo, hi, 1000) for lo, hi in box])
    mods = "numpy"  # sympy prints sinc(x) as numpy.sinc(x/pi)
    fA = sp.lambdify(states, model.A_num, modules=mods)
    fE = sp.lambdify(states, model.E_num, modules=mods)
    for part, f in ((model.A_ts, fA), (model.E_ts, fE)):
        fz = sp.lambdify(states, [p.expr for p in part.premises], modules=mods)
        V = np.array(part.vertices)
        worst = 0.0
        for x in pts:
            h = membership_values(part.premises, np.array(fz(*x), float), clamp=False)
            assert np.all(h >= 0) and np.all(h <= 1) and abs(h.sum() - 1) < 1e-12
            X = np.array(f(*x), float)
            blended = np.tensordot(h, V, axes=1)
            worst = max(worst, np.max(np.abs(blended - X)) / max(1.0, np.max(np.abs(X))))
        assert worst < 1e-12


def test_bounds_contain_samples(two):
    for p in two.premises:
        b = p.bound
        assert b.lo <= b.sampled_lo <= b.sampled_hi <= b.hi
        assert b.gap_lo < 1e-4 * max(1.0, abs(b.lo)) and b.gap_hi < 1e-4 * max(1.0, abs(b.hi))


def test_sinc_premise_reaches_its_interior_minimum(two):
    """z2 = −m2 g r2 sinc(q1+q2): q1+q2 spans [−2π, 2π], which holds sinc's minimum ≈ −0.2172 at ±4.4934."""
    z2 = two.A_ts.premises[1]
    assert "sinc(q1 + q2)" in str(z2.expr)
    coeff = -float(z2.expr.subs({_sym(two, "q1"): 0, _sym(two, "q2"): 0}))  # = m2 g r2
    from scipy.optimize import minimize_scalar
    smin = minimize_scalar(lambda x: np.sinc(x / np.pi), bounds=(3, 6), method="bounded").fun
    assert z2.zmax == pytest.approx(-coeff * smin, rel=1e-6)


def test_seed_printed_model_flags_only_E33(two):
    hand = load_hand_model(f"{FIXTURES}/seed_printed_descriptor.py")
    mismatches = compare_descriptor(two, hand)
    assert [(m.matrix, m.row, m.col) for m in mismatches] == [("E", 3, 3)]
    d = mismatches[0].difference
    s = lambda name: _sym(two, name)  # noqa: E731
    # the difference is 2 m2 (r1 L2 − L1 r2) cos q2: zero exactly when r1 L2 = L1 r2
    expected = 2 * s("m2") * (s("r1") * sp.Symbol("L2", positive=True) - s("L1") * s("r2")) * sp.cos(s("q2"))
    names = {x.name: x for x in d.free_symbols}
    assert sp.simplify(d - expected.xreplace({sp.Symbol("L2", positive=True): names.get("L2", sp.Symbol("L2"))})) == 0
    # the default robot has r1 L2 = L1 r2 = 0.125, so the printed entry happens to hold numerically
    assert mismatches[0].vanishes_here


def test_seed_printed_model_flagged_numerically_when_r1L2_ne_L1r2(tmp_path):
    text = open("models/two_link.toml").read().replace("com = 0.25", "com = 0.2", 1).replace("two_link", "lopsided")
    path = tmp_path / "lopsided.toml"
    path.write_text(text)
    model = build(load_model(path))
    mismatches = compare_descriptor(model, load_hand_model(f"{FIXTURES}/seed_printed_descriptor.py"))
    assert [(m.matrix, m.row, m.col, m.vanishes_here) for m in mismatches] == [("E", 3, 3, False)]


def test_python_energy_model_equals_chain(two):
    model = build(load_model("models/two_link_energy.py"))
    for mine, ref in ((model.E_num, two.E_num), (model.A_num, two.A_num)):
        assert (mine - ref).applyfunc(lambda e: sp.simplify(e)) == sp.zeros(4, 4)
    assert [str(p.expr) for p in model.premises] == [str(p.expr) for p in two.premises]


def test_matrix_form_python_model_with_integral_fallback():
    """G = m g l sin q + k q³: the sinc part plus the exact integral fallback for the cubic spring."""
    model = build(load_model(f"{FIXTURES}/pendulum_cubic_spring.py"))
    assert "integral fallback" in model.descriptor.gravity
    failed = [c for c in run_checks(model) if not c.ok]
    assert not failed, failed
    q = model.dynamics.q[0]
    A21 = model.descriptor.A[1, 0]
    assert sp.simplify(sinc_to_sin(A21 * q) + model.dynamics.G[0]) == 0


def test_vertex_index_convention_literally(two):
    """the rule order of docs/design.md §4, read off the vertices: rule 0 has every premise at its minimum, rule 1
    the last premise at its maximum, rule 2^(p-1) the first premise at its maximum."""
    for part in (two.A_ts, two.E_ts):
        prem = part.premises
        p = len(prem)
        X0 = np.array(part.X0.tolist(), float)
        coeff = [np.array(pr.coeff.tolist(), float) for pr in prem]

        def at(values):
            return X0 + sum(v * C for v, C in zip(values, coeff))

        lows = [pr.zmin for pr in prem]
        np.testing.assert_allclose(part.vertices[0], at(lows), rtol=0, atol=1e-12)
        np.testing.assert_allclose(part.vertices[1], at(lows[:-1] + [prem[-1].zmax]), rtol=0, atol=1e-12)
        np.testing.assert_allclose(part.vertices[2 ** (p - 1)], at([prem[0].zmax] + lows[1:]), rtol=0, atol=1e-12)
        np.testing.assert_allclose(part.vertices[-1], at([pr.zmax for pr in prem]), rtol=0, atol=1e-12)
        # and the memberships: at a premise's minimum its digit-0 membership is 1
        z = np.array(lows)
        h = membership_values(prem, z, clamp=False)
        assert h[0] == pytest.approx(1.0) and np.sum(h) == pytest.approx(1.0)


def test_model_json_keeps_the_design_contract(two, tmp_path):
    """The keys docs/design.md §14 lists for the model part of design.json, and premise expressions that parse
    with sympy.sympify over the state names and sinc back to the derived premises."""
    from modelgen.model import to_json

    d = json.loads(json.dumps(to_json(two)))  # through JSON, as outside tools read it
    for key in ("state", "inputs", "params", "domain", "premises", "rule_order", "E_vertices",
                "A_vertices", "B", "D"):
        assert key in d, key
    assert d["state"] == ["q1", "q2", "dq1", "dq2"]
    names = {s: sp.Symbol(s, real=True) for s in d["state"]}
    for entry, premise in zip(d["premises"], two.premises):
        assert {"name", "expr", "min", "max", "matrix"} <= set(entry)
        parsed = sp.sympify(entry["expr"], locals={**names, "sinc": sp.sinc})
        assert sp.simplify(parsed - premise.expr) == 0
        assert entry["min"] == premise.zmin and entry["max"] == premise.zmax
        assert entry["matrix"] in ("A", "E")
    n_a = sum(p["matrix"] == "A" for p in d["premises"])
    assert len(d["A_vertices"]) == 2 ** n_a and len(d["E_vertices"]) == 2 ** (len(d["premises"]) - n_a)
    assert np.array(d["A_vertices"]).shape[1:] == (4, 4) and np.array(d["B"]).shape == (4, 2)
