"""Certified sector bounds of premise variables over the operating domain (docs/design.md §5).

:func:`certify_range` takes one premise ``z(x)`` and a box domain and returns a :class:`PremiseBound`
with a **certified** range ``[lo, hi]`` (``lo <= z(x) <= hi`` on the whole box, proved with
:mod:`modelgen.intervals` and refined by branch and bound) and a **sampled** range found
independently of the interval code (:func:`sample_range`). A sampled value outside the certified
range, or an inconsistent enclosure, raises :class:`RuntimeError` (never widened away); a premise
or domain it cannot handle raises :class:`~tsfuzzy.errors.ModelError`.

The branch and bound, its stopping rule and its cost: docs/modelgen.md.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

import numpy as np
import sympy as sp

from tsfuzzy.errors import ModelError
from modelgen.intervals import IntervalFunction, compile_interval, iadd, imul, number_enclosure

__all__ = ["PremiseBound", "certify_range", "sample_range", "numpy_function"]


@dataclass(frozen=True)
class PremiseBound:
    """Certified and sampled range of one premise variable over the domain box.

    Attributes
    ----------
    name : str
        Premise name, e.g. ``"z3"``.
    lo, hi : float
        Certified bounds: ``lo <= z(x) <= hi`` for every ``x`` in the domain (units of ``z``).
    sampled_lo, sampled_hi : float
        Lowest / highest value found by dense sampling plus local optimization (independent of the
        interval code); ``lo <= sampled_lo <= sampled_hi <= hi``.
    method : str
        How the certified bound was obtained, e.g. ``"interval, 1 box (exact to rel_tol)"`` or
        ``"interval + bisection, 412 boxes"``; says so when ``max_boxes`` stopped the refinement.
    boxes : int
        Number of boxes enclosed for the certified bound (max and min together).
    """

    name: str
    lo: float
    hi: float
    sampled_lo: float
    sampled_hi: float
    method: str
    boxes: int

    @property
    def gap_lo(self) -> float:
        """``sampled_lo - lo >= 0``: how much the certified lower bound may be conservative."""
        return self.sampled_lo - self.lo

    @property
    def gap_hi(self) -> float:
        """``hi - sampled_hi >= 0``: how much the certified upper bound may be conservative."""
        return self.hi - self.sampled_hi


# --------------------------------------------------------------------------------------------
# domain checks
# --------------------------------------------------------------------------------------------

def _domain_of(expr: sp.Expr, box: Mapping, name: str) -> tuple[list[sp.Symbol], np.ndarray, np.ndarray]:
    """The free symbols of ``expr`` (sorted by name) and their bounds from ``box``, checked."""
    syms = sorted(expr.free_symbols, key=lambda s: s.name)
    by_name = {str(k): v for k, v in box.items()}
    lo, hi = [], []
    for s in syms:
        if s in box:
            bounds = box[s]
        elif s.name in by_name:
            bounds = by_name[s.name]
        else:
            bounds = None
        try:
            a, b = (float(v) for v in bounds)
        except (TypeError, ValueError):
            a = b = math.nan
        if not (math.isfinite(a) and math.isfinite(b)):
            raise ModelError(f"premise {name} = {expr} depends on {s}, which has no bound in the domain; "
                             f"give one in [domain]")
        if a > b:
            raise ModelError(f"premise {name} = {expr}: the domain interval of {s} is empty "
                             f"(lower bound {a!r} > upper bound {b!r}); fix it in [domain]")
        lo.append(a)
        hi.append(b)
    return syms, np.array(lo, dtype=float), np.array(hi, dtype=float)


# --------------------------------------------------------------------------------------------
# branch and bound
# --------------------------------------------------------------------------------------------

def _up(x):
    return np.nextafter(x, np.inf)


def _corners(lo: np.ndarray, hi: np.ndarray, limit: int = 10) -> np.ndarray:
    """All ``2**d`` corners of the box (only when ``d <= limit``), plus the centre."""
    d = lo.size
    pts = [0.5 * lo + 0.5 * hi]
    if d <= limit:
        bits = (np.arange(2**d)[:, None] >> np.arange(d)[None, :]) & 1
        pts.append(np.where(bits == 1, hi, lo))
    return np.vstack(pts)


def _maximize(f: IntervalFunction, lo0: np.ndarray, hi0: np.ndarray, sign: float,
              rel_tol: float, max_boxes: int, seeds: np.ndarray | None = None
              ) -> tuple[float, float, int, bool]:
    """Certified upper bound of ``sign * f`` over the box, with the incumbent.

    ``seeds`` (points in the box, shape (k, d)) are extra candidates for the incumbent, e.g. the
    best points of the sampling; they are evaluated with the interval code, so the incumbent stays
    a value ``sign * f`` certainly reaches, and they only speed up pruning.

    Returns ``(upper, incumbent, boxes, converged)``: ``incumbent <= max(sign f) <= upper``.
    """

    def enclose(lo, hi):
        vlo, vhi = f(lo, hi)
        return (vlo, vhi) if sign > 0 else (-vhi, -vlo)

    def enclose_grad(lo, hi):
        vlo, vhi, glo, ghi = f.with_gradient(lo, hi)
        if sign > 0:
            return vlo, vhi, glo, ghi
        return -vhi, -vlo, -ghi, -glo

    pts = _corners(lo0, hi0)
    if seeds is not None and len(seeds):
        pts = np.vstack([pts, np.clip(np.atleast_2d(seeds), lo0, hi0)])
    incumbent = float(np.max(enclose(pts, pts)[0]))
    blo, bhi = lo0[None, :].copy(), hi0[None, :].copy()
    scale = np.where(hi0 > lo0, hi0 - lo0, 1.0)
    settled_upper = -np.inf
    boxes = 0
    while True:
        boxes += len(blo)
        vlo, vhi, glo, ghi = enclose_grad(blo, bhi)
        # monotonicity: the maximum over the box lies on the face the gradient points to
        inc = glo > 0
        dec = ghi < 0
        blo, bhi = np.where(inc, bhi, blo), np.where(dec, blo, bhi)
        centre = 0.5 * blo + 0.5 * bhi
        radius = _up(np.maximum(_up(centre - blo), _up(bhi - centre)))
        clo, chi = enclose(centre, centre)
        incumbent = max(incumbent, float(np.max(clo)))
        with np.errstate(invalid="ignore"):  # 0 * inf on collapsed dimensions: no contribution
            contrib = np.where(radius == 0.0, 0.0, _up(radius * np.maximum(np.abs(glo), np.abs(ghi))))
        mv = chi
        for j in range(contrib.shape[1]):
            mv = _up(mv + contrib[:, j])
        upper = np.minimum(vhi, mv)
        upper = np.where(np.isnan(upper), np.inf, upper)
        tol = rel_tol * max(1.0, abs(incumbent)) if math.isfinite(incumbent) else rel_tol
        keep = upper >= incumbent
        done = keep & ((upper <= incumbent + tol) | np.all(radius == 0.0, axis=1))
        if done.any():
            settled_upper = max(settled_upper, float(np.max(upper[done])))
        active = keep & ~done
        n_active = int(active.sum())
        # (never max'ed with the incumbent: an upper bound below it exposes an enclosure bug)
        best = max(settled_upper, float(np.max(upper[active])) if n_active else -np.inf)
        if n_active == 0:
            return best, incumbent, boxes, True
        if best - incumbent <= tol:
            return best, incumbent, boxes, True
        room = (max_boxes - boxes) // 2
        if room <= 0:
            return best, incumbent, boxes, False
        idx = np.flatnonzero(active)
        if n_active > room:  # budget: split the most promising boxes, the rest keep their bound
            order = np.argsort(-upper[idx], kind="stable")
            settled_upper = max(settled_upper, float(np.max(upper[idx[order[room:]]])))
            idx = idx[order[:room]]
        slo, shi = blo[idx], bhi[idx]
        score = contrib[idx]
        rel_width = (shi - slo) / scale
        score = np.where(np.all(np.isfinite(score), axis=1, keepdims=True), score, rel_width)
        score = np.where(np.any(score > 0, axis=1, keepdims=True), score, rel_width)
        dim = np.argmax(score, axis=1)
        rows = np.arange(len(idx))
        mid = 0.5 * slo[rows, dim] + 0.5 * shi[rows, dim]
        left_hi = shi.copy()
        left_hi[rows, dim] = mid
        right_lo = slo.copy()
        right_lo[rows, dim] = mid
        blo = np.vstack([slo, right_lo])
        bhi = np.vstack([left_hi, shi])


# --------------------------------------------------------------------------------------------
# independent sampling check
# --------------------------------------------------------------------------------------------

def _np_sinc(x):
    """Unnormalized ``sin(x)/x`` with ``sinc(0) = 1`` (numpy's ``sinc`` is ``sin(pi x)/(pi x)``)."""
    x = np.asarray(x, dtype=float)
    safe = np.where(x == 0.0, 1.0, x)
    return np.where(x == 0.0, 1.0, np.sin(safe) / safe)


_SINC_F = sp.Function("_sinc_unnormalized")


def numpy_function(expr: sp.Expr, symbols):
    """Plain floating-point numpy function of ``expr`` (not rigorous; for sampling).

    ``sinc`` is replaced by an explicit unnormalized ``sin(x)/x`` so that neither the printer's nor
    numpy's (normalized) ``sinc`` can be picked up by mistake.

    Parameters
    ----------
    expr : sympy.Expr
        The expression.
    symbols : sequence of sympy.Symbol
        Argument order.

    Returns
    -------
    callable
        ``f(*arrays) -> ndarray``.

    Examples
    --------
    >>> x = sp.Symbol("x")
    >>> f = numpy_function(sp.sinc(x), [x])
    >>> float(f(0.0)), round(float(f(np.pi / 2)), 12) == round(2 / np.pi, 12)
    (1.0, True)
    """
    e = sp.sympify(expr).replace(sp.sinc, _SINC_F)
    return sp.lambdify(list(symbols), e, modules=[{"_sinc_unnormalized": _np_sinc}, "numpy"])


def sample_range(expr: sp.Expr, symbols, lo: np.ndarray, hi: np.ndarray, *, n_grid: int = 20000,
                 n_random: int = 20000, n_starts: int = 3, seed: int = 0):
    """Lowest and highest value of ``expr`` over a box by sampling plus local optimization.

    Parameters
    ----------
    expr : sympy.Expr
        The expression.
    symbols : sequence of sympy.Symbol
        The variables, in the order of ``lo`` and ``hi``.
    lo, hi : ndarray, shape (d,)
        The box.
    n_grid : int
        Approximate number of points of the regular grid (it includes the corners).
    n_random : int
        Number of uniformly distributed points (seeded by ``seed``).
    n_starts : int
        L-BFGS-B runs, from the best samples, for each of min and max.

    Returns
    -------
    (float, ndarray), (float, ndarray)
        ``(min_value, argmin), (max_value, argmax)``.

    Examples
    --------
    >>> x = sp.Symbol("x")
    >>> (vmin, _), (vmax, _) = sample_range(sp.sinc(x), [x], np.array([-7.0]), np.array([7.0]))
    >>> round(vmin, 6), vmax
    (-0.217234, 1.0)
    """
    from scipy.optimize import minimize  # ~0.5 s to import: only when sampling is needed

    f = numpy_function(expr, symbols)
    d = len(symbols)
    per_dim = max(2, int(round(n_grid ** (1.0 / d))))
    if per_dim**d <= 4 * n_grid:
        axes = [np.linspace(a, b, per_dim) for a, b in zip(lo, hi)]
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, d)
    else:  # many variables: the corners (at most 2**12 of them) and the random points only
        grid = _corners(lo, hi, limit=12)
    rng = np.random.default_rng(seed)
    rand = lo + (hi - lo) * rng.random((n_random, d))
    pts = np.vstack([grid, rand])
    with np.errstate(all="ignore"):
        vals = np.broadcast_to(np.asarray(f(*pts.T), dtype=float), (len(pts),))
    vals = np.where(np.isfinite(vals), vals, np.nan)
    bounds = list(zip(lo, hi))

    def scalar(x, s):
        with np.errstate(all="ignore"):
            v = float(f(*x))
        return s * v if math.isfinite(v) else math.inf

    results = []
    for s in (1.0, -1.0):  # minimize f, then minimize -f
        key = np.where(np.isnan(vals), np.inf, s * vals)
        k = min(500, len(key) - 1)
        top = np.argpartition(key, k)[: k + 1]
        order = top[np.argsort(key[top], kind="stable")]
        best_x = pts[order[0]].copy()
        best_v = float(key[order[0]])
        # starts: the best samples, at least 1% of the box apart from each other (scaled max-norm)
        width = np.where(hi > lo, hi - lo, 1.0)
        starts: list[np.ndarray] = []
        for i in order:
            u = (pts[i] - lo) / width
            if all(np.max(np.abs(u - (x - lo) / width)) > 0.01 for x in starts):
                starts.append(pts[i])
                if len(starts) >= n_starts:
                    break
        for x0 in starts:
            r = minimize(scalar, x0, args=(s,), method="L-BFGS-B", bounds=bounds,
                         options={"ftol": 1e-15, "gtol": 1e-12, "maxiter": 200})
            x = np.clip(r.x, lo, hi)
            v = scalar(x, s)
            if v < best_v:
                best_v, best_x = v, x
        results.append((s * best_v, best_x))
    return results[0], results[1]


# --------------------------------------------------------------------------------------------
# exact dimension reduction: a group of variables that enters only through one linear form
# --------------------------------------------------------------------------------------------

_TRIG = (sp.sin, sp.cos, sp.sinc)


def _linear(arg: sp.Expr, syms: set) -> tuple[dict, sp.Expr] | None:
    """``arg = sum c_i x_i + b`` with rationals ``c_i`` and a number ``b``: ``({x_i: c_i}, b)``."""
    coeffs: dict = {}
    const = sp.Integer(0)
    for term in sp.Add.make_args(arg):
        if not term.free_symbols & syms:
            const += term
            continue
        c, rest = term.as_coeff_Mul()
        if rest in syms and c.is_Rational:  # exact coefficients only: the reduction stays exact
            coeffs[rest] = coeffs.get(rest, 0) + c
        else:
            return None
    coeffs = {k: v for k, v in coeffs.items() if v != 0}
    return (coeffs, const) if coeffs else None


@dataclass(frozen=True)
class _Reduction:
    expr: sp.Expr                 # the expression in the reduced variables
    symbols: list                 # reduced variables (kept originals and new linear-form symbols)
    lo: np.ndarray
    hi: np.ndarray
    forms: list                   # for each reduced variable: {original symbol: coefficient}
    note: str                     # human-readable, empty if nothing was reduced

    def project(self, syms, x: np.ndarray) -> np.ndarray:
        """Map points of the original variables to the reduced ones (for seeds), clipped."""
        pos = {s: i for i, s in enumerate(syms)}
        out = np.array([sum(float(c) * x[pos[v]] for v, c in form.items()) for form in self.forms])
        return np.clip(out, self.lo, self.hi)


def _reduce(expr: sp.Expr, syms: list, lo: np.ndarray, hi: np.ndarray) -> _Reduction:
    """Replace each group of variables that enters ``expr`` only through one linear form by it.

    The arguments of ``sin``/``cos``/``sinc`` that are linear in the variables and the variables
    that occur anywhere else are the "forms" (normalized by their first coefficient). Variables are
    grouped when they share a form. A group whose occurrences are all one form with two or more
    variables, say ``s = q2 + q3``, becomes one variable: the image of the box under a single
    linear form is the interval ``[sum min(c_i lo_i, c_i hi_i), sum max(...)]``, so the range of
    the premise is unchanged, while the branch and bound no longer has to resolve, box by box, a
    line or plane of optima such as ``q2 + q3 = const`` (e.g. ``cos(q2 + q3) sinc(q2 + q3)``).
    The image interval is computed with outward rounding, and only rational coefficients are
    normalized (exactly), so the reduction is rigorous. The sampling check runs on the original
    expression and variables, so it checks the reduction too.
    """
    symset = set(syms)
    occ: list = []  # (node or None, coeffs, const) ; None = bare symbol

    def walk(e):
        if e.func in _TRIG:
            lin = _linear(e.args[0], symset)
            if lin is not None:
                occ.append((e, lin[0], lin[1]))
                return
        if e.is_Symbol:
            if e in symset:
                occ.append((None, {e: sp.Integer(1)}, sp.Integer(0)))
            return
        for a in e.args:
            walk(a)

    walk(expr)
    order = {s: i for i, s in enumerate(syms)}
    parent = {s: s for s in syms}

    def find(v):
        while parent[v] != v:
            parent[v] = parent[parent[v]]
            v = parent[v]
        return v

    keys = []
    for _, coeffs, _ in occ:
        vs = sorted(coeffs, key=order.get)
        first = coeffs[vs[0]]
        keys.append((tuple((v, coeffs[v] / first) for v in vs), first))
        for v in vs[1:]:
            parent[find(v)] = find(vs[0])
    groups: dict = {}
    for (key, _), _o in zip(keys, occ):
        groups.setdefault(find(key[0][0]), set()).add(key)
    replace: dict = {}
    new_of: dict = {}
    for root, ks in groups.items():
        if len(ks) == 1:
            (key,) = ks
            if len(key) >= 2:
                form = sp.Add(*[c * v for v, c in key])
                new_of[key] = sp.Dummy(f"({form})")
    if not new_of:
        return _Reduction(expr, list(syms), lo, hi, [{s: 1} for s in syms], "")
    for (node, coeffs, const), (key, first) in zip(occ, keys):
        if key in new_of and node is not None:
            replace[node] = node.func(first * new_of[key] + const)
    expr2 = expr.xreplace(replace)
    reduced_vars = {v for key in new_of for v, _ in key}
    new_syms, new_lo, new_hi, forms = [], [], [], []
    for s in syms:
        if s not in reduced_vars:
            new_syms.append(s)
            new_lo.append(lo[order[s]])
            new_hi.append(hi[order[s]])
            forms.append({s: 1})
    for key, d in new_of.items():
        slo, shi = np.float64(0.0), np.float64(0.0)
        for v, c in key:
            clo, chi = number_enclosure(sp.sympify(c))
            plo, phi = imul(clo, chi, lo[order[v]], hi[order[v]])
            slo, shi = iadd(slo, shi, plo, phi)
        new_syms.append(d)
        new_lo.append(float(slo))
        new_hi.append(float(shi))
        forms.append(dict(key))
    note = ", ".join(f"{d.name} as one variable" for d in new_of.values())
    return _Reduction(expr2, new_syms, np.array(new_lo), np.array(new_hi), forms, note)


# --------------------------------------------------------------------------------------------
# the public entry point
# --------------------------------------------------------------------------------------------

def certify_range(expr, box: Mapping, *, name: str, rel_tol: float = 1e-6,
                  max_boxes: int = 20000) -> PremiseBound:
    """Certified range of a premise variable over a box, checked against sampling.

    Parameters
    ----------
    expr : sympy.Expr or str
        The premise, built from numbers, symbols, ``+``, ``*``, integer powers, ``sin``, ``cos``,
        ``sinc`` (see :func:`modelgen.intervals.compile_interval`).
    box : mapping of sympy.Symbol (or its name) to (float, float)
        The operating domain, e.g. ``{q1: (-pi, pi), dq1: (-4, 4)}`` (rad, rad/s). Symbols that do
        not occur in ``expr`` are ignored.
    name : str
        Premise name, used in messages and in the result.
    rel_tol : float
        Stop refining when the certified bound is within ``rel_tol * max(1, |value|)`` of a value
        the premise takes.
    max_boxes : int
        Budget of boxes per premise (max and min together share it); when reached, the bound
        obtained so far is returned (still valid) and ``method`` says so.

    Returns
    -------
    PremiseBound

    Raises
    ------
    ModelError
        A free symbol without a finite bound in ``box``, an empty (inverted) interval, an
        unsupported expression, or a premise that is unbounded on the domain.
    RuntimeError
        A sampled value lies outside the certified range (a bug of the enclosure).

    Examples
    --------
    >>> q1, q2 = sp.symbols("q1 q2")
    >>> b = certify_range(-sp.Rational(981, 400) * sp.sinc(q1 + q2),
    ...                   {q1: (-np.pi, np.pi), q2: (-np.pi, np.pi)}, name="z4")
    >>> round(b.lo, 4), round(b.hi, 4), b.lo <= b.sampled_lo <= b.sampled_hi <= b.hi
    (-2.4525, 0.5328, True)
    """
    if isinstance(expr, str):
        names = {str(k): (k if isinstance(k, sp.Symbol) else sp.Symbol(str(k))) for k in box}
        expr = sp.sympify(expr, locals=names | {"sinc": sp.sinc})
    expr = sp.sympify(expr)
    if not (rel_tol > 0):
        raise ModelError(f"premise {name}: rel_tol must be positive, got {rel_tol}")
    syms, lo0, hi0 = _domain_of(expr, box, name)
    if not syms:
        value = sp.N(expr, 30)
        if not (value.is_real and value.is_finite):
            raise ModelError(f"premise {name} = {expr} is not a finite real constant")
        v = float(value)
        return PremiseBound(name, v, v, v, v, "constant", 0)

    try:
        compile_interval(expr, syms)  # unsupported nodes are reported on the premise as written
        red = _reduce(expr, syms, lo0, hi0)
        f = compile_interval(red.expr, red.symbols)
    except ModelError as err:
        raise ModelError(f"premise {name}: {err}") from None
    # sampling first (in the original variables, independent of the reduction and the interval
    # code): its best points seed the incumbents of the branch and bound, which only speeds up
    # pruning; the certified bounds come from the enclosures alone
    (s_lo, x_lo), (s_hi, x_hi) = sample_range(expr, syms, lo0, hi0)
    budget = max(2, int(max_boxes))
    hi, inc_hi, n_hi, ok_hi = _maximize(f, red.lo, red.hi, +1.0, rel_tol, budget // 2,
                                        seeds=red.project(syms, x_hi)[None])
    neg_lo, inc_lo, n_lo, ok_lo = _maximize(f, red.lo, red.hi, -1.0, rel_tol, budget - n_hi,
                                            seeds=red.project(syms, x_lo)[None])
    lo = -neg_lo
    boxes = n_hi + n_lo
    if hi < inc_hi or lo > -inc_lo:
        raise RuntimeError(f"premise {name} = {expr}: certified range [{lo!r}, {hi!r}] excludes a value "
                           f"the enclosure itself proves is taken ({inc_hi!r} or {-inc_lo!r}): "
                           f"interval enclosure bug")
    if not (math.isfinite(lo) and math.isfinite(hi)):
        raise ModelError(f"premise {name} = {expr} is unbounded on the domain "
                         f"({', '.join(f'{s} in [{a:g}, {b:g}]' for s, a, b in zip(syms, lo0, hi0))}); "
                         f"narrow the domain or reformulate the premise")

    scale = max(1.0, abs(lo), abs(hi))
    tiny = 1e-12 * scale  # floating-point noise of the plain evaluation
    where = lambda x: ", ".join(f"{s}={v!r}" for s, v in zip(syms, x))  # noqa: E731
    if not (s_lo >= lo - tiny):
        raise RuntimeError(f"premise {name} = {expr}: certified lower bound {lo!r} is above the "
                           f"sampled value {s_lo!r} at {where(x_lo)}: interval enclosure bug")
    if not (s_hi <= hi + tiny):
        raise RuntimeError(f"premise {name} = {expr}: certified upper bound {hi!r} is below the "
                           f"sampled value {s_hi!r} at {where(x_hi)}: interval enclosure bug")
    # within the noise of the float evaluation, report the sample at the certified bound
    s_lo = max(s_lo, lo)
    s_hi = min(s_hi, hi)

    if boxes == 2:
        method = "interval, 1 box (exact to rel_tol)"
    else:
        method = f"interval + bisection, {boxes} boxes"
    if red.note:
        method += f" ({red.note})"
    if not (ok_hi and ok_lo):
        which = " and ".join(w for w, ok in (("max", ok_hi), ("min", ok_lo)) if not ok)
        method += (f"; stopped at max_boxes={max_boxes} before rel_tol={rel_tol:g} for the {which} "
                   f"(bound valid; certified-to-attained gaps: max {hi - inc_hi:.3g}, "
                   f"min {(-inc_lo) - lo:.3g})")
    return PremiseBound(name, float(lo), float(hi), float(s_lo), float(s_hi), method, int(boxes))
