"""Tests of the interval enclosures (modelgen.intervals) and the certified sector bounds (modelgen.bounds).

Every check is a property (an enclosure contains the function, a certified bound brackets the
sampled one, an error names what is wrong), never a pasted output; reference values are computed
here with mpmath or scipy.
"""
from __future__ import annotations

import doctest

import mpmath as mp
import numpy as np
import pytest
import sympy as sp
from scipy.optimize import minimize_scalar

from modelgen import bounds, intervals
from modelgen.bounds import PremiseBound, certify_range, numpy_function
from tsfuzzy.errors import ModelError
from modelgen.intervals import (compile_interval, cos_interval, dsinc_interval, sin_interval,
                                sinc_interval, sinc_point)

q1, q2, q3, dq1, dq2, dq3, x, y = sp.symbols("q1 q2 q3 dq1 dq2 dq3 x y")
R = sp.Rational
PI = np.pi

TWO_LINK_DOMAIN = {q1: (-PI, PI), q2: (-PI, PI), dq1: (-4.0, 4.0), dq2: (-4.0, 4.0)}  # rad, rad/s
TWO_LINK_PREMISES = {
    "z1": R(1, 8) * dq2 * sp.sin(q2),
    "z2": -R(1, 8) * dq1 * sp.sin(q2),
    "z3": -R(981, 200) * sp.sinc(q1) - R(981, 400) * sp.sinc(q1 + q2),
    "z4": -R(981, 400) * sp.sinc(q1 + q2),
    "z5": R(1, 4) * sp.cos(q2),
}


def _slack(v):
    """Rounding error of a plain float evaluation (the samples, not the enclosure)."""
    return 8 * np.finfo(float).eps * np.maximum(np.abs(v), 1.0)


def _np_sinc(t):
    t = np.asarray(t, dtype=float)
    safe = np.where(t == 0, 1.0, t)
    return np.where(t == 0, 1.0, np.sin(safe) / safe)


def _random_intervals(rng, n):
    """Intervals of all kinds: containing 0, tiny near 0, around critical points, wide to ±50."""
    out = []
    for i in range(n):
        kind = i % 5
        if kind == 0:    # contains 0
            a, b = -rng.uniform(0, 10), rng.uniform(0, 10)
        elif kind == 1:  # tiny, near 0 (Taylor branch and its threshold 1e-4)
            c = rng.uniform(-3e-4, 3e-4)
            w = 10 ** rng.uniform(-12, -4)
            a, b = c - w, c + w
        elif kind == 2:  # wide
            a, b = np.sort(rng.uniform(-50, 50, 2))
        elif kind == 3:  # narrow, anywhere
            c = rng.uniform(-50, 50)
            w = 10 ** rng.uniform(-10, 0)
            a, b = c - w, c + w
        else:            # around k*pi/2 (extrema of sin and cos) and x_k (extrema of sinc)
            c = rng.integers(-30, 31) * PI / 2 + rng.uniform(-1e-6, 1e-6)
            w = 10 ** rng.uniform(-12, -1)
            a, b = c - w * rng.random(), c + w * rng.random()
        out.append((float(a), float(b)))
    return out


# ------------------------------------------------------------------------------------------
# exact ranges with mpmath, for tightness and rigour checks
# ------------------------------------------------------------------------------------------

mp.mp.dps = 30


def _mp_sinc(t):
    t = mp.mpf(t)
    return mp.mpf(1) if t == 0 else mp.sin(t) / t


def _sinc_critical(upto):
    """Roots of tan x = x in (0, upto], by mpmath (independent of the module's table)."""
    roots = []
    k = 1
    while k * mp.pi <= upto:
        b = (k + mp.mpf(1) / 2) * mp.pi
        roots.append(mp.findroot(lambda t: mp.sin(t) - t * mp.cos(t), b - 1 / b))
        k += 1
    return roots


_CRIT = _sinc_critical(60)


def _exact_range(fn, a, b):
    """Range of sin / cos / sinc over [a, b] from endpoints and interior critical points."""
    a, b = mp.mpf(a), mp.mpf(b)
    pts = [a, b]
    if fn == "sinc":
        f = _mp_sinc
        if a <= 0 <= b:
            pts.append(mp.mpf(0))
        for r in _CRIT:
            for s in (r, -r):
                if a <= s <= b:
                    pts.append(s)
    else:
        f = mp.sin if fn == "sin" else mp.cos
        k0 = int(mp.floor(a / (mp.pi / 2))) - 1
        k1 = int(mp.ceil(b / (mp.pi / 2))) + 1
        pts += [k * mp.pi / 2 for k in range(k0, k1 + 1) if a <= k * mp.pi / 2 <= b]
    vals = [f(p) for p in pts]
    return min(vals), max(vals)


# ------------------------------------------------------------------------------------------
# sinc
# ------------------------------------------------------------------------------------------

def test_sinc_at_zero_is_exactly_one():
    lo, hi = sinc_point(np.array([0.0, -0.0]))
    assert np.all(lo == 1.0) and np.all(hi == 1.0)
    lo, hi = sinc_interval(0.0, 0.0)
    assert lo == 1.0 and hi == 1.0
    f = compile_interval(sp.sinc(x), [x])
    lo, hi = f(np.zeros((1, 1)), np.zeros((1, 1)))
    assert lo[0] == 1.0 and hi[0] == 1.0
    # any interval containing 0 has the maximum exactly 1
    assert sinc_interval(-1e-300, 3.0)[1] == 1.0
    # the plain numpy function used for sampling (not numpy's normalized sinc)
    g = numpy_function(sp.sinc(x), [x])
    assert g(0.0) == 1.0
    assert abs(g(4.0) - np.sin(4.0) / 4.0) < 1e-15


def test_sinc_enclosure_contains_dense_samples():
    rng = np.random.default_rng(12345)
    ivs = _random_intervals(rng, 600)
    a = np.array([iv[0] for iv in ivs])
    b = np.array([iv[1] for iv in ivs])
    lo, hi = sinc_interval(a, b)          # vectorized over all intervals at once
    t = np.linspace(0.0, 1.0, 2001)
    xs = a[:, None] + (b - a)[:, None] * t[None, :]
    v = _np_sinc(xs)
    assert np.all(lo[:, None] <= v + _slack(v))
    assert np.all(hi[:, None] >= v - _slack(v))
    assert np.all(lo >= -0.2173) and np.all(hi <= 1.0)


def test_sinc_enclosure_is_rigorous_and_tight_against_mpmath():
    rng = np.random.default_rng(7)
    for a, b in _random_intervals(rng, 150):
        lo, hi = sinc_interval(a, b)
        tmin, tmax = _exact_range("sinc", a, b)
        assert mp.mpf(float(lo)) <= tmin and tmax <= mp.mpf(float(hi)), (a, b, lo, hi)
        # tight: beyond the table (|x| <= 805 here) only rounding is lost
        assert float(tmin - mp.mpf(float(lo))) < 1e-12 and float(mp.mpf(float(hi)) - tmax) < 1e-12, (a, b)


def test_sinc_point_near_zero_full_accuracy():
    xs = np.concatenate([10.0 ** -np.arange(1, 17), -(10.0 ** -np.arange(1, 17)), [1e-4, 9.99e-5, 1.0001e-4]])
    lo, hi = sinc_point(xs)
    for xv, l, h in zip(xs, lo, hi):
        ref = _mp_sinc(xv)
        assert mp.mpf(float(l)) <= ref <= mp.mpf(float(h))
        assert h - l <= 32 * np.finfo(float).eps  # a few ulps of widening, at any distance from 0


def test_sinc_minimum_over_two_pi_is_certified():
    ref = minimize_scalar(lambda t: np.sin(t) / t, bounds=(4.0, 5.0), method="bounded",
                          options={"xatol": 1e-12})
    b = certify_range(sp.sinc(x), {x: (-2 * PI, 2 * PI)}, name="s")
    assert b.lo <= ref.fun
    assert ref.fun - b.lo <= 1e-6
    assert b.hi == 1.0
    assert abs(b.sampled_lo - ref.fun) <= 1e-9


def test_dsinc_enclosure_contains_samples():
    rng = np.random.default_rng(3)
    for a, b in _random_intervals(rng, 300):
        lo, hi = dsinc_interval(a, b)
        t = np.linspace(a, b, 1001)
        t2 = t * t
        # accurate reference: series near 0 (the direct formula cancels there)
        ref = np.where(np.abs(t) < 0.1, t * (-1 / 3 + t2 * (1 / 30 - t2 / 840 + t2 * t2 / 45360)),
                       (t * np.cos(t) - np.sin(t)) / np.where(t == 0, 1.0, t2))
        assert np.all(lo <= ref + 1e-13) and np.all(ref - 1e-13 <= hi), (a, b)


# ------------------------------------------------------------------------------------------
# sin, cos, products, powers
# ------------------------------------------------------------------------------------------

@pytest.mark.parametrize("name,fn,npf", [("sin", sin_interval, np.sin), ("cos", cos_interval, np.cos)])
def test_trig_enclosures_rigorous_tight_and_contain_samples(name, fn, npf):
    rng = np.random.default_rng(11)
    ivs = _random_intervals(rng, 600)
    a = np.array([iv[0] for iv in ivs])
    b = np.array([iv[1] for iv in ivs])
    lo, hi = fn(a, b)
    t = np.linspace(0.0, 1.0, 2001)
    v = npf(a[:, None] + (b - a)[:, None] * t[None, :])
    assert np.all(lo[:, None] <= v + _slack(v)) and np.all(hi[:, None] >= v - _slack(v))
    for i in range(0, 600, 4):
        tmin, tmax = _exact_range(name, a[i], b[i])
        assert mp.mpf(float(lo[i])) <= tmin and tmax <= mp.mpf(float(hi[i])), (a[i], b[i])
        assert float(tmin - mp.mpf(float(lo[i]))) < 1e-14 and float(mp.mpf(float(hi[i])) - tmax) < 1e-14


EXPRESSIONS = [
    x * y,
    x**2,
    x**3 - 2 * x,
    (x + y) ** 2 * sp.sin(x * y),
    sp.cos(x) * sp.sin(y) ** 2 - x / 3,
    dq1 * sp.sin(q2 + q3),
    -R(1, 8) * dq1 * sp.sin(q2),
    sp.sinc(x + y) * sp.cos(y) + sp.pi * x,
    1 / (2 + sp.cos(x)),
    (x * y - 1) ** 4 / 7,
    sp.Float("0.1") * x - R(1, 10) * x,  # not identically 0 in floating point
]


@pytest.mark.parametrize("expr", EXPRESSIONS, ids=str)
def test_compiled_enclosure_contains_dense_samples(expr):
    syms = sorted(expr.free_symbols, key=lambda s: s.name)
    f = compile_interval(expr, syms)
    g = numpy_function(expr, syms)
    rng = np.random.default_rng(99)
    nbox, d = 200, len(syms)
    c = rng.uniform(-4, 4, (nbox, d))
    w = 10 ** rng.uniform(-6, 0.5, (nbox, d))
    lo, hi = c - w * rng.random((nbox, d)), c + w * rng.random((nbox, d))
    vlo, vhi, glo, ghi = f.with_gradient(lo, hi)
    vlo2, vhi2 = f(lo, hi)
    assert np.array_equal(vlo, vlo2) and np.array_equal(vhi, vhi2)
    grads = [numpy_function(sp.diff(expr, s), syms) for s in syms]
    u = rng.random((nbox, 300, d))
    pts = lo[:, None, :] + (hi - lo)[:, None, :] * u
    pts[:, 0, :] = lo  # corners are the usual trouble spots
    pts[:, 1, :] = hi
    v = np.broadcast_to(g(*np.moveaxis(pts, -1, 0)), pts.shape[:2])
    assert np.all(vlo[:, None] <= v + _slack(v)) and np.all(vhi[:, None] >= v - _slack(v))
    for j, dg in enumerate(grads):
        dv = np.broadcast_to(dg(*np.moveaxis(pts, -1, 0)), pts.shape[:2])
        assert np.all(glo[:, j, None] <= dv + 1e-12) and np.all(ghi[:, j, None] >= dv - 1e-12)


def test_integer_powers_including_negative():
    f = compile_interval(x**-2 + y**-3, [x, y])
    lo, hi = f(np.array([[0.5, -3.0]]), np.array([[2.0, -1.0]]))
    true_lo, true_hi = 0.25 - 1.0, 4.0 - 1 / 27
    assert lo[0] <= true_lo <= lo[0] + 1e-14 and hi[0] - 1e-14 <= true_hi <= hi[0]
    # an interval containing 0 makes 1/x unbounded; the enclosure says so instead of lying
    lo, hi = f(np.array([[-0.5, -3.0]]), np.array([[2.0, -1.0]]))
    assert lo[0] == -np.inf and hi[0] == np.inf
    # even powers over an interval containing 0
    lo, hi = compile_interval(x**4, [x])(np.array([[-1.0]]), np.array([[2.0]]))
    assert lo[0] <= 0.0 and 16.0 <= hi[0] <= 16.0 + 1e-13


def test_numbers_are_enclosed_not_rounded():
    one = (np.ones((1, 1)), np.ones((1, 1)))
    for c, exact in [(R(1, 3), mp.mpf(1) / 3), (sp.pi, mp.pi), (R(981, 400), mp.mpf(981) / 400)]:
        lo, hi = compile_interval(x * c, [x])(*one)
        assert mp.mpf(float(lo[0])) < exact < mp.mpf(float(hi[0]))
    lo, hi = compile_interval(x * R(1, 4), [x])(*one)  # exactly representable: only the product rounding
    assert lo[0] <= 0.25 <= hi[0] and hi[0] - lo[0] <= 2 * np.finfo(float).eps


def test_unsupported_nodes_name_the_subexpression():
    with pytest.raises(ModelError, match=r"tan\(x\)"):
        compile_interval(sp.tan(x) + 1, [x])
    with pytest.raises(ModelError, match=r"sqrt\(x\)|x\*\*\(1/2\)"):
        compile_interval(sp.sqrt(x) * y, [x, y])
    with pytest.raises(ModelError, match="y"):
        compile_interval(x + y, [x])


# ------------------------------------------------------------------------------------------
# certified premise bounds
# ------------------------------------------------------------------------------------------

def test_two_link_premises_certified_and_tight():
    results = {n: certify_range(e, TWO_LINK_DOMAIN, name=n) for n, e in TWO_LINK_PREMISES.items()}
    for n, b in results.items():
        assert isinstance(b, PremiseBound) and b.name == n
        assert b.lo <= b.sampled_lo <= b.sampled_hi <= b.hi, b
        assert 0.0 <= b.gap_lo <= 1e-5 * max(1.0, abs(b.lo)), b
        assert 0.0 <= b.gap_hi <= 1e-5 * max(1.0, abs(b.hi)), b
        assert b.boxes >= 2 and "max_boxes" not in b.method
    # premises that share the sinc(q1 + q2) term: z3 reaches at least what z4 reaches at q1 = ±pi
    assert results["z3"].hi >= results["z4"].sampled_hi - 1e-12


def test_branch_and_bound_converges_without_sampling_seeds():
    """The certified bound does not rely on the sampled incumbent, only speeds up with it."""
    for expr in [TWO_LINK_PREMISES["z3"], TWO_LINK_PREMISES["z4"], x * (1 - x),
                 -R(3, 7) * sp.sinc(q1 + q2 + q3) - sp.sinc(q2 + q3) / 5]:
        syms = sorted(expr.free_symbols, key=lambda s: s.name)
        box = {**TWO_LINK_DOMAIN, q3: (-PI, PI), x: (0.0, 1.0)}
        lo0 = np.array([box[s][0] for s in syms])
        hi0 = np.array([box[s][1] for s in syms])
        f = compile_interval(expr, syms)
        (s_lo, _), (s_hi, _) = bounds.sample_range(expr, syms, lo0, hi0)
        for sign, sampled in ((1.0, s_hi), (-1.0, -s_lo)):
            upper, incumbent, boxes, ok = bounds._maximize(f, lo0, hi0, sign, 1e-6, 20000)
            assert ok, (expr, sign, upper, incumbent, boxes)
            assert incumbent <= sampled + 1e-12 and sampled <= upper + 1e-12
            assert upper - incumbent <= 1e-6 * max(1.0, abs(incumbent))


def test_dependency_needs_subdivision_and_max_boxes_is_reported():
    box = {x: (0.0, 1.0)}
    full = certify_range(x * (1 - x), box, name="p")
    assert "bisection" in full.method and full.boxes > 2
    assert full.lo <= full.sampled_lo <= full.sampled_hi <= full.hi
    assert full.gap_hi <= 1e-6 and full.gap_lo <= 1e-6
    short = certify_range(x * (1 - x), box, name="p", max_boxes=4)
    assert "max_boxes=4" in short.method
    assert short.lo <= full.lo and short.hi >= full.hi  # still valid, just looser
    assert short.lo <= short.sampled_lo <= short.sampled_hi <= short.hi


def test_only_the_premise_symbols_are_subdivided():
    b = certify_range(dq1 * sp.sin(q3), {**TWO_LINK_DOMAIN, q3: (-PI, PI), dq3: (-4.0, 4.0)}, name="z")
    assert b.lo <= b.sampled_lo <= b.sampled_hi <= b.hi
    assert b.gap_lo <= 1e-5 * max(1, abs(b.lo)) and b.gap_hi <= 1e-5 * max(1, abs(b.hi))


def test_variables_entering_through_one_linear_form_are_reduced_exactly():
    """cos(s) sinc(s) with s = q1 + q2 + q3: a plane of optima in 3-D, a point in 1-D."""
    box = {**TWO_LINK_DOMAIN, q3: (-PI, PI)}
    for expr in [-R(17, 9) * sp.cos(q1 + q2 + q3) * sp.sinc(q1 + q2 + q3),
                 dq2 * sp.cos(q2 + q3) * sp.sinc(2 * q2 + 2 * q3 + 1) + dq1 / 3]:
        b = certify_range(expr, box, name="r")
        assert "as one variable" in b.method and "max_boxes" not in b.method, b.method
        assert b.lo <= b.sampled_lo <= b.sampled_hi <= b.hi
        assert b.gap_lo <= 1e-5 * max(1, abs(b.lo)) and b.gap_hi <= 1e-5 * max(1, abs(b.hi)), b
    # a variable that also occurs on its own (q2 below) keeps the group unreduced
    b = certify_range(sp.sin(q1 + q2) * q2, box, name="r")
    assert "as one variable" not in b.method
    assert b.lo <= b.sampled_lo <= b.sampled_hi <= b.hi


def test_constant_premise():
    b = certify_range(sp.Integer(3) / 7 + sp.cos(0), TWO_LINK_DOMAIN, name="c")
    assert b.lo == b.hi == b.sampled_lo == b.sampled_hi == float(sp.Rational(10, 7))
    assert b.method == "constant"


def test_string_expression_and_string_keys():
    b = certify_range("-(1/8)*dq1*sin(q2)", {"q2": (-PI, PI), "dq1": (-4, 4)}, name="z2")
    ref = certify_range(TWO_LINK_PREMISES["z2"], TWO_LINK_DOMAIN, name="z2")
    assert (b.lo, b.hi) == (ref.lo, ref.hi)


def test_degenerate_and_tiny_boxes():
    for box in [(3.0, 3.0), (1e-9, 2e-9), (-1e-6, 1e-7), (790.0, 900.0)]:
        b = certify_range(sp.sinc(x), {x: box}, name="s")
        assert b.lo <= b.sampled_lo <= b.sampled_hi <= b.hi
        assert b.hi - b.lo <= abs(box[1] - box[0]) + 1e-12


@pytest.mark.parametrize("bad", [None, (-np.inf, 4.0), (-4.0, np.inf), (np.nan, 1.0)])
def test_missing_or_infinite_bound_names_premise_and_variable(bad):
    box = {q2: (-PI, PI)}
    if bad is not None:
        box[dq1] = bad
    with pytest.raises(ModelError) as err:
        certify_range(TWO_LINK_PREMISES["z2"], box, name="z2")
    msg = str(err.value)
    assert "z2" in msg and "dq1" in msg and "[domain]" in msg


def test_inverted_interval_names_premise_and_variable():
    with pytest.raises(ModelError) as err:
        certify_range(TWO_LINK_PREMISES["z1"], {q2: (1.0, -1.0), dq2: (-4, 4)}, name="z1")
    msg = str(err.value)
    assert "z1" in msg and "q2" in msg and "empty" in msg


def test_unbounded_premise_is_a_model_error():
    with pytest.raises(ModelError, match="z9.*unbounded"):
        certify_range(1 / x, {x: (-1.0, 1.0)}, name="z9", max_boxes=200)


def test_unsupported_premise_names_premise():
    with pytest.raises(ModelError, match=r"z7.*tan\(q1\)"):
        certify_range(sp.tan(q1), TWO_LINK_DOMAIN, name="z7")


def test_a_too_narrow_enclosure_is_caught(monkeypatch):
    """A bug in the enclosure must surface as an error, never be widened away silently."""
    real = bounds.compile_interval

    class Shrunk:
        def __init__(self, f):
            self.f = f

        def __call__(self, lo, hi):
            a, b = self.f(lo, hi)
            return a + 0.01, b - 0.01

        def with_gradient(self, lo, hi):
            a, b, ga, gb = self.f.with_gradient(lo, hi)
            return a + 0.01, b - 0.01, ga, gb

    monkeypatch.setattr(bounds, "compile_interval", lambda e, s: Shrunk(real(e, s)))
    with pytest.raises(RuntimeError, match="z5.*enclosure bug"):
        certify_range(TWO_LINK_PREMISES["z5"], TWO_LINK_DOMAIN, name="z5")

    class ShrunkBoxesOnly(Shrunk):  # point evaluations right, box enclosures too narrow
        def with_gradient(self, lo, hi):
            a, b, ga, gb = self.f.with_gradient(lo, hi)
            return a + 0.01, b - 0.01, ga * 0, gb * 0

        def __call__(self, lo, hi):
            return self.f(lo, hi)

    monkeypatch.setattr(bounds, "compile_interval", lambda e, s: ShrunkBoxesOnly(real(e, s)))
    with pytest.raises(RuntimeError, match="z5.*enclosure bug"):
        certify_range(TWO_LINK_PREMISES["z5"], TWO_LINK_DOMAIN, name="z5")

    class Shifted(Shrunk):  # consistent with itself, but off by 0.01: only sampling can tell
        def __call__(self, lo, hi):
            a, b = self.f(lo, hi)
            return a - 0.01, b - 0.01

        def with_gradient(self, lo, hi):
            a, b, ga, gb = self.f.with_gradient(lo, hi)
            return a - 0.01, b - 0.01, ga, gb

    monkeypatch.setattr(bounds, "compile_interval", lambda e, s: Shifted(real(e, s)))
    with pytest.raises(RuntimeError, match="z5.*upper bound.*sampled value.*enclosure bug"):
        certify_range(TWO_LINK_PREMISES["z5"], TWO_LINK_DOMAIN, name="z5")


@pytest.mark.parametrize("module", [intervals, bounds])
def test_docstring_examples(module):
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS)
    assert result.attempted > 0 and result.failed == 0
