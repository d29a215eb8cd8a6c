"""sympy → CasADi SX: the one translator every codegen expression goes through.

Every expression of the generated code (premises, descriptor entries, M, C·dq, G, Fv) is a string in
``design.json``; :func:`parse` turns it into sympy over named symbols and :func:`to_sx` into CasADi SX.
Nothing is typed twice: the controller, the plant and the reference all call these two functions.

``sinc`` is the unnormalized ``sin(x)/x`` with ``sinc(0) = 1`` (see :func:`sinc`).
"""
from __future__ import annotations

from typing import Mapping

import casadi as ca
import sympy as sp

from tsfuzzy.errors import CodegenError

#: Below this |x| sinc uses its Taylor polynomial ``1 − x²/6 + x⁴/120 − x⁶/5040 + x⁸/362880``. The
#: first omitted term, x¹⁰/39916800, is < 2.5e-21 there (far below half an ulp of sinc ≈ 1,
#: 1.1e-16); above it sin(x)/x is accurate to about 1 ulp with ``ca.sin``, and, with a sine of
#: absolute error ε (the angle-sum expansion of :func:`to_sx`: ε ≤ 8e-16 for two angles), to ε/|x| ≤
#: 1.6e-14 *absolute* (not relative: near the zeros of sinc, x = ±π, ±2π, the relative error grows).
SINC_SWITCH = 0.05


def sinc(x, sin_x=None):
    """``sin(x)/x`` with ``sinc(0) = 1``, no NaN anywhere on the finite reals.

    ``sin(x)`` (``sin_x``, default ``ca.sin(x)``: :func:`to_sx` passes the angle-sum expansion, so that
    the sine is shared with the other uses of the joint angles) is divided by a *safe* denominator (1
    where |x| < :data:`SINC_SWITCH`), so neither branch of the (non-short-circuit) ``if_else`` ever
    computes 0/0: the generated C evaluates both. Accuracy: :data:`SINC_SWITCH`.
    """
    small = ca.fabs(x) < SINC_SWITCH
    xs = ca.if_else(small, 1.0, x)
    x2 = x * x
    taylor = 1.0 + x2 * (-1.0 / 6.0 + x2 * (1.0 / 120.0 + x2 * (-1.0 / 5040.0 + x2 * (1.0 / 362880.0))))
    return ca.if_else(small, taylor, (ca.sin(x) if sin_x is None else sin_x) / xs)


def _angle_sum(arg: sp.Expr) -> tuple[sp.Expr, sp.Expr] | None:
    """``(a, b)`` with ``arg = a + b`` when ``arg`` is a sum of joint angles with coefficients ±1
    (``q1 + q2``, ``q2 − q1 + q3``): its sine and cosine are then expanded, ``sin(a + b) = sin a cos b +
    cos a sin b``, so that every angle's sine and cosine are computed once (gcc merges them into one
    ``sincos`` call) instead of one libm call per distinct sum. None otherwise."""
    if not arg.is_Add:
        return None
    for t in arg.args:
        if not (t.is_Symbol or (t.is_Mul and len(t.args) == 2 and t.args[0] == -1 and t.args[1].is_Symbol)):
            return None
    return arg.args[0], sp.Add(*arg.args[1:])


_FUNCS = {
    sp.sin: ca.sin, sp.cos: ca.cos, sp.tan: ca.tan, sp.exp: ca.exp, sp.log: ca.log,
    sp.asin: ca.asin, sp.acos: ca.acos, sp.atan: ca.atan, sp.sinh: ca.sinh, sp.cosh: ca.cosh,
    sp.tanh: ca.tanh, sp.Abs: ca.fabs, sp.sign: ca.sign, sp.sinc: sinc,
}


def parse(text: str, names) -> sp.Expr:
    """Parse a design.json expression string over the given symbol names (and ``sinc``).

    Raises :class:`CodegenError` when the text does not parse or uses a name outside ``names``.
    """
    local = {n: sp.Symbol(n) for n in names}
    local["sinc"] = sp.sinc
    try:
        expr = sp.sympify(text, locals=local)
    except (sp.SympifyError, SyntaxError, TypeError) as exc:
        raise CodegenError(f"cannot parse expression {text!r}: {exc}") from None
    unknown = sorted(s.name for s in expr.free_symbols if s.name not in local)
    if unknown:
        raise CodegenError(f"expression {text!r} uses unknown symbols {unknown} (known: {list(names)})")
    return expr


def to_sx(expr: sp.Expr, symbols: Mapping[str, ca.SX], cache: dict | None = None) -> ca.SX:
    """Translate a sympy expression into CasADi SX.

    ``symbols`` maps each sympy symbol name to an SX scalar. ``cache`` (sympy node → SX) shares common
    subexpressions between calls; pass the same dict for all expressions of one function.
    """
    cache = {} if cache is None else cache

    def go(e):
        hit = cache.get(e)
        if hit is not None:
            return hit
        if e.is_Symbol:
            try:
                out = symbols[e.name]
            except KeyError:
                raise CodegenError(f"no value for symbol {e.name!r}") from None
        elif e.is_Integer or e.is_Rational or e.is_Float:
            out = ca.SX(float(e))
        elif e is sp.pi:
            out = ca.SX(float(sp.pi))
        elif e is sp.E:
            out = ca.SX(float(sp.E))
        elif e.is_Add:
            args = [go(a) for a in e.args]
            out = args[0]
            for a in args[1:]:
                out = out + a
        elif e.is_Mul:
            num = [a for a in e.args if not (a.is_Pow and a.exp.is_Integer and a.exp < 0)]
            den = [a.base ** -a.exp for a in e.args if a.is_Pow and a.exp.is_Integer and a.exp < 0]
            out = ca.SX(1.0)
            for i, a in enumerate(num):
                out = go(a) if i == 0 else out * go(a)
            for a in den:
                out = out / go(a)
        elif e.is_Pow:
            base, ex = go(e.base), e.exp
            if ex.is_Integer:
                k = int(ex)
                if k == 0:
                    out = ca.SX(1.0)
                elif k < 0:
                    out = 1.0 / _ipow(base, -k)
                else:
                    out = _ipow(base, k)
            elif ex == sp.Rational(1, 2):
                out = ca.sqrt(base)
            elif ex == sp.Rational(-1, 2):
                out = 1.0 / ca.sqrt(base)
            else:
                out = base ** go(ex)
        elif e.func in (sp.sin, sp.cos) and _angle_sum(e.args[0]) is not None:
            a, b = _angle_sum(e.args[0])
            sa, ca_, sb, cb = go(sp.sin(a)), go(sp.cos(a)), go(sp.sin(b)), go(sp.cos(b))
            out = sa * cb + ca_ * sb if e.func is sp.sin else ca_ * cb - sa * sb
        elif e.func is sp.sinc:
            out = sinc(go(e.args[0]), go(sp.sin(e.args[0])))
        elif e.func in _FUNCS:
            out = _FUNCS[e.func](*[go(a) for a in e.args])
        else:
            raise CodegenError(f"cannot translate {e.func.__name__} in {e} to CasADi")
        cache[e] = out
        return out

    return go(sp.sympify(expr))


def _ipow(base, k: int):
    """base**k for a positive integer k by repeated squaring (exact like sympy's integer powers)."""
    if k == 1:
        return base
    if k == 2:
        return base * base
    half = _ipow(base, k // 2)
    sq = half * half
    return sq * base if k % 2 else sq


def translate(text: str, symbols: Mapping[str, ca.SX], cache: dict | None = None) -> ca.SX:
    """:func:`parse` then :func:`to_sx`: a design.json string straight to SX."""
    return to_sx(parse(text, list(symbols)), symbols, cache)


def translate_matrix(rows, symbols: Mapping[str, ca.SX], cache: dict | None = None) -> ca.SX:
    """A nested list of expression strings (a matrix, or a flat list = column) to an SX matrix."""
    if rows and not isinstance(rows[0], (list, tuple)):
        rows = [[r] for r in rows]
    out = ca.SX(len(rows), len(rows[0]) if rows else 0)
    for r, row in enumerate(rows):
        for c, text in enumerate(row):
            out[r, c] = translate(str(text), symbols, cache)
    return out
