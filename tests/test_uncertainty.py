"""``[uncertainty]``: the set's validation, and the plant's vertices in the nominal premises.

Properties: at random states of the domain, the plant with the set's parameters (the symbolic
descriptor with the scaled values) equals the blend of its vertices with the *nominal* memberships
(so the controller's memberships describe every plant of the set); factor 1 gives the nominal
vertices; bad tables are exit 2 naming the key.
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import sympy as sp

from modelgen.uncertainty import parse_uncertainty
from tsfuzzy.errors import ModelError

PARAMS = ["m1", "L1", "r1", "I1", "fv1", "m2", "L2", "r2", "I2", "fv2", "g"]
SET = {"parameters": {"m2": [0.8, 1.3], "I2": [0.8, 1.3], "fv1": [0.5, 2.0], "L1": [0.9, 1.1]},
       "tied": [["m2", "I2"]],
       "sensing": {"velocity_filter_hz": [150.0, 300.0], "delay_steps": [1, 0], "encoder_counts": [65536, 1048576]}}


@pytest.fixture(scope="module")
def built():
    from modelgen.model import build
    from modelgen.spec import load_model

    spec = dataclasses.replace(load_model("models/two_link.toml"), uncertainty=SET)
    return build(spec)


@pytest.fixture(scope="module")
def built3():
    """The three-link model with a payload set: the nominal premises do not span it (m3 changes the
    ratio of two Coriolis terms), so modelgen adds premises."""
    from modelgen.model import build
    from modelgen.spec import load_model

    payload = {"parameters": {"m3": [0.8, 1.3], "I3": [0.8, 1.3]}, "tied": [["m3", "I3"]]}
    return build(dataclasses.replace(load_model("models/three_link.toml"), uncertainty=payload))


def _numeric(expr_matrix, states, x):
    f = sp.lambdify(states, expr_matrix, modules=[{"sinc": lambda v: np.sinc(v / np.pi)}, "numpy"])
    return np.array(f(*x), dtype=float)


def _check_blend(m, vertices_expected):
    from modelgen.ts import membership_values

    states = m.dynamics.q + m.dynamics.dq
    names = {s.name: s for s, _ in m.dynamics.params}
    lo = np.array([m.spec.domain[s.name][0] for s in states])
    hi = np.array([m.spec.domain[s.name][1] for s in states])
    rng = np.random.default_rng(7)
    premises_A = [p.expr for p in m.A_ts.premises]
    premises_E = [p.expr for p in m.E_ts.premises]
    assert len(m.uncertainty["vertices"]) == vertices_expected
    for vert in m.uncertainty["vertices"]:
        values = dict(m.dynamics.values)
        for name, f in vert["factors"].items():
            values[names[name]] = values[names[name]] * sp.Rational(repr(f))
        A_true, E_true = m.descriptor.A.subs(values), m.descriptor.E.subs(values)
        for x in lo + (hi - lo) * rng.random((20, len(states))):
            zA = np.array([float(_numeric(sp.Matrix([z]), states, x)[0, 0]) for z in premises_A])
            zE = np.array([float(_numeric(sp.Matrix([z]), states, x)[0, 0]) for z in premises_E])
            hA = membership_values(m.A_ts.premises, zA)
            hE = membership_values(m.E_ts.premises, zE)
            A_blend = np.tensordot(hA, np.array(vert["A_vertices"]), axes=1)
            E_blend = np.tensordot(hE, np.array(vert["E_vertices"]), axes=1)
            np.testing.assert_allclose(A_blend, _numeric(A_true, states, x), rtol=0, atol=1e-12)
            np.testing.assert_allclose(E_blend, _numeric(E_true, states, x), rtol=0, atol=1e-12)


def test_the_plant_is_the_blend_of_its_vertices_with_the_models_memberships(built):
    _check_blend(built, 8)  # 3 coordinates: (m2, I2) tied, fv1, L1


def test_a_set_the_nominal_premises_span_keeps_the_nominal_model(built):
    """The planar two-link arm's premises span its set (geometry and friction included): the model,
    and so its C, is the one without [uncertainty]."""
    from modelgen.model import build
    from modelgen.spec import load_model

    plain = build(dataclasses.replace(load_model("models/two_link.toml"), uncertainty={}))
    assert [str(p.expr) for p in built.premises] == [str(p.expr) for p in plain.premises]
    assert all(np.array_equal(a, b) for a, b in zip(built.A_ts.vertices, plain.A_ts.vertices))


@pytest.mark.slow
def test_a_set_the_nominal_premises_do_not_span_adds_premises_and_stays_exact(built3):
    from modelgen.model import build
    from modelgen.spec import load_model

    spec = load_model("models/three_link.toml")
    plain = build(dataclasses.replace(spec, uncertainty={}))
    assert len(built3.A_ts.premises) > len(plain.A_ts.premises)
    assert built3.minimal["A"][0] == built3.minimal["A"][1]   # minimal for the set (modelgen check passes)
    _check_blend(built3, 2)


def test_factor_one_gives_the_nominal_vertices():
    from modelgen.model import build
    from modelgen.spec import load_model

    spec = dataclasses.replace(load_model("models/two_link.toml"),
                               uncertainty={"parameters": {"m2": [1.0, 1.0], "fv2": [1.0, 1.0]}})
    m = build(spec)
    for vert in m.uncertainty["vertices"]:
        assert np.array_equal(np.array(vert["A_vertices"]), np.array([np.asarray(v) for v in m.A_ts.vertices]))
        assert np.array_equal(np.array(vert["E_vertices"]), np.array([np.asarray(v) for v in m.E_ts.vertices]))


def test_the_set_is_resolved_in_order():
    u = parse_uncertainty(SET, PARAMS, dt=1e-3)
    assert [p for p, _, _ in u.parameters] == ["L1", "fv1", "m2", "I2"]  # the plant parameter order
    assert u.groups == (("m2", "I2"), ("L1",), ("fv1",))
    assert u.delay_steps == (0, 1) and u.velocity_filter_hz == (150.0, 300.0)
    assert u.parameter_vertices()[0] == {"m2": 0.8, "I2": 0.8, "L1": 0.9, "fv1": 0.5}
    assert parse_uncertainty({}, PARAMS, dt=1e-3) is None


@pytest.mark.parametrize("raw, where", [
    ({"parameter": {}}, "[uncertainty].parameter"),
    ({"parameters": {"m3": [0.8, 1.2]}}, "[uncertainty].parameters.m3"),
    ({"parameters": {"m2": [1.2, 0.8]}}, "[uncertainty].parameters.m2"),
    ({"parameters": {"m2": [0.0, 1.2]}}, "[uncertainty].parameters.m2[0]"),
    ({"parameters": {"m2": 1.2}}, "[uncertainty].parameters.m2"),
    ({"parameters": {"m2": [0.8, 1.2]}, "tied": [["m2", "I2"]]}, "[uncertainty].tied[0]"),
    ({"parameters": {"m2": [0.8, 1.2], "I2": [0.8, 1.3]}, "tied": [["m2", "I2"]]}, "[uncertainty].tied[0]"),
    ({"sensing": {"velocity_filter_hz": [150.0, 600.0]}}, "[uncertainty.sensing].velocity_filter_hz"),
    ({"sensing": {"delay_steps": [0, 2]}}, "[uncertainty.sensing].delay_steps[1]"),
    ({"sensing": {"encoder_counts": [0, 10]}}, "[uncertainty.sensing].encoder_counts[0]"),
    ({"sensing": {"latency": [0, 1]}}, "[uncertainty.sensing].latency"),
])
def test_bad_tables_name_the_key(raw, where):
    with pytest.raises(ModelError) as exc:
        parse_uncertainty(raw, PARAMS, dt=1e-3, file="arm.toml")
    assert exc.value.exit_code == 2 and f"arm.toml: {where}" in str(exc.value)
