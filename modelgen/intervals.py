"""Rigorous interval arithmetic on numpy arrays, for enclosing premise variables over boxes.

:func:`compile_interval` takes a scalar sympy expression in the state symbols, built from numbers,
symbols, ``+``, ``*``, integer powers, ``sin``, ``cos`` and ``sinc`` (``sinc(x) = sin(x)/x``,
``sinc(0) = 1``), and returns an :class:`IntervalFunction`. Called on two ``(nbox, nvar)`` arrays
``lo``, ``hi`` (one box per row), it returns two ``(nbox,)`` arrays with ``lo <= f(x) <= hi`` for every
``x`` in the box, for the exact real value of the expression, not its floating-point evaluation;
:meth:`IntervalFunction.with_gradient` also encloses the gradient. An unsupported expression raises
:class:`~tsfuzzy.errors.ModelError`, badly shaped boxes a :class:`ValueError`.

How rounding is made rigorous, and the ``sinc`` and gradient enclosures: docs/modelgen.md.
"""
from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction
from typing import Sequence

import numpy as np
import sympy as sp

from tsfuzzy.errors import ModelError

__all__ = [
    "IntervalFunction",
    "compile_interval",
    "sin_interval",
    "cos_interval",
    "sinc_interval",
    "dsinc_interval",
    "sinc_point",
    "SINC_CRITICAL_POINTS",
    "SINC_MIN",
]

_EPS = np.finfo(float).eps  # 2**-52, the spacing of doubles at 1
_INF = np.inf


# --------------------------------------------------------------------------------------------
# directed rounding and elementary interval operations (lo, hi are arrays that broadcast)
# --------------------------------------------------------------------------------------------

def _down(x):
    """The next double toward -inf: a lower bound of a value that ``x`` approximates to 1/2 ulp."""
    return np.nextafter(x, -_INF)


def _up(x):
    """The next double toward +inf."""
    return np.nextafter(x, _INF)


def _nan_out(lo, hi):
    """Replace NaN (e.g. ``0 * inf``) by the widest bound: conservative, never narrower."""
    lo = np.where(np.isnan(lo), -_INF, lo)
    hi = np.where(np.isnan(hi), _INF, hi)
    return lo, hi


def iadd(alo, ahi, blo, bhi):
    """Enclosure of ``A + B``."""
    return _down(alo + blo), _up(ahi + bhi)


def ineg(alo, ahi):
    """Enclosure of ``-A`` (exact)."""
    return -ahi, -alo


def imul(alo, ahi, blo, bhi):
    """Enclosure of ``A * B`` (the four endpoint products, widened by one ulp)."""
    with np.errstate(invalid="ignore", over="ignore"):
        p1 = alo * blo
        p2 = alo * bhi
        p3 = ahi * blo
        p4 = ahi * bhi
        lo = np.minimum(np.minimum(p1, p2), np.minimum(p3, p4))
        hi = np.maximum(np.maximum(p1, p2), np.maximum(p3, p4))
    # np.minimum propagates NaN, so a NaN product is caught here and widened to the whole line.
    return _nan_out(_down(lo), _up(hi))


def _pow_abs(a, n: int, upward: bool):
    """``a**n`` for ``a >= 0`` and ``n >= 1``, rounded down (``upward=False``) or up.

    Binary exponentiation with one directed rounding after every product; for non-negative
    factors rounding each partial product in one direction keeps the final bound on that side.
    """
    rnd = _up if upward else _down
    result = None
    base = a
    while True:
        if n & 1:
            result = base if result is None else rnd(result * base)
        n >>= 1
        if not n:
            break
        base = rnd(base * base)
    if not upward:
        result = np.maximum(result, 0.0)
    return result


def ipow(alo, ahi, n: int):
    """Enclosure of ``A**n`` for an integer ``n`` (``n < 0`` gives ``[-inf, inf]`` where A ∋ 0)."""
    alo = np.asarray(alo, dtype=float)
    ahi = np.asarray(ahi, dtype=float)
    if n == 0:
        return np.ones_like(alo), np.ones_like(ahi)
    if n < 0:
        plo, phi = ipow(alo, ahi, -n)
        return irecip(plo, phi)
    if n == 1:
        return alo, ahi
    if n % 2:  # odd: increasing on the whole line
        lo = np.where(alo >= 0, _pow_abs(np.abs(alo), n, False), -_pow_abs(np.abs(alo), n, True))
        hi = np.where(ahi >= 0, _pow_abs(np.abs(ahi), n, True), -_pow_abs(np.abs(ahi), n, False))
        return lo, hi
    # even: decreasing for x < 0, increasing for x > 0
    m_abs = np.where((alo <= 0) & (ahi >= 0), 0.0, np.minimum(np.abs(alo), np.abs(ahi)))
    big_abs = np.maximum(np.abs(alo), np.abs(ahi))
    return _pow_abs(m_abs, n, False), _pow_abs(big_abs, n, True)


def irecip(alo, ahi):
    """Enclosure of ``1 / A``; ``[-inf, inf]`` where ``A`` contains 0."""
    bad = (alo <= 0) & (ahi >= 0)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        lo = _down(1.0 / ahi)
        hi = _up(1.0 / alo)
    lo = np.where(bad, -_INF, lo)
    hi = np.where(bad, _INF, hi)
    return _nan_out(lo, hi)


# --------------------------------------------------------------------------------------------
# sin and cos
# --------------------------------------------------------------------------------------------

_TWO_PI = 2.0 * np.pi
_TRIG_HUGE = 1e8  # |x| beyond this: enclose by [-1, 1] (range reduction not trusted)


def _trig_err(v):
    """Error bound (absolute) of a libm-style ``sin``/``cos`` value ``v`` (|argument| <= 1e8)."""
    return 8.0 * _EPS * np.abs(v) + _EPS


def _contains_periodic(lo, hi, phase: float):
    """True where some ``phase + 2 pi k`` lies in ``[lo - eps, hi + eps]`` (conservative)."""
    tol = 1e-9 * (1.0 + np.maximum(np.abs(lo), np.abs(hi)))
    k = np.ceil((lo - tol - phase) / _TWO_PI)
    return phase + _TWO_PI * k <= hi + tol


def _trig_interval(alo, ahi, fn, phase_max: float, phase_min: float):
    alo = np.asarray(alo, dtype=float)
    ahi = np.asarray(ahi, dtype=float)
    v1 = fn(alo)
    v2 = fn(ahi)
    lo = np.minimum(v1 - _trig_err(v1), v2 - _trig_err(v2))
    hi = np.maximum(v1 + _trig_err(v1), v2 + _trig_err(v2))
    lo = np.where(_contains_periodic(alo, ahi, phase_min), -1.0, _down(lo))
    hi = np.where(_contains_periodic(alo, ahi, phase_max), 1.0, _up(hi))
    huge = ~((np.abs(alo) <= _TRIG_HUGE) & (np.abs(ahi) <= _TRIG_HUGE))  # also catches NaN/inf
    lo = np.where(huge, -1.0, np.maximum(lo, -1.0))
    hi = np.where(huge, 1.0, np.minimum(hi, 1.0))
    return lo, hi


def sin_interval(alo, ahi):
    """Rigorous enclosure of ``sin`` over ``[alo, ahi]`` (arrays, elementwise).

    Parameters
    ----------
    alo, ahi : array_like
        Lower and upper ends of the argument intervals (``alo <= ahi``), radians.

    Returns
    -------
    lo, hi : ndarray
        ``lo <= sin(x) <= hi`` for every real ``x`` in ``[alo, ahi]``.

    Examples
    --------
    >>> lo, hi = sin_interval(0.0, 2.0)
    >>> float(hi), 0.0 >= float(lo) > -1e-15
    (1.0, True)
    """
    return _trig_interval(alo, ahi, np.sin, 0.5 * np.pi, -0.5 * np.pi)


def cos_interval(alo, ahi):
    """Rigorous enclosure of ``cos`` over ``[alo, ahi]``; see :func:`sin_interval`.

    Examples
    --------
    >>> lo, hi = cos_interval(-np.pi, np.pi)
    >>> float(lo), float(hi)
    (-1.0, 1.0)
    """
    return _trig_interval(alo, ahi, np.cos, 0.0, np.pi)


# --------------------------------------------------------------------------------------------
# sinc
# --------------------------------------------------------------------------------------------

def _sinc_table(count: int = 256):
    """Critical points ``x_k`` (k = 1..count) of sinc on x > 0 and enclosures of ``sinc(x_k)``.

    ``x_k`` is the root of ``h(x) = sin x - x cos x`` (i.e. ``tan x = x``) in
    ``(k pi, k pi + pi/2)``, the only one there. Newton from the asymptotic expansion converges to
    full double precision; the root is then verified by a sign change of ``h`` over
    ``x_k ± tol`` with the same ``tol`` that :func:`sinc_interval` uses to decide inclusion, so a
    true critical point inside an interval can never be missed. ``sinc(x_k) = cos(x_k) =
    (-1)**k / sqrt(1 + x_k**2)``, padded outward by 16 ulp.
    """
    k = np.arange(1, count + 1, dtype=float)
    b = (k + 0.5) * np.pi
    x = b - 1.0 / b - 2.0 / (3.0 * b**3)
    for _ in range(8):
        x = x - (np.sin(x) - x * np.cos(x)) / (x * np.sin(x))
    tol = 1e-9 * (1.0 + x)
    h = lambda t: np.sin(t) - t * np.cos(t)  # noqa: E731
    ok = (np.sign(h(x - tol)) * np.sign(h(x + tol)) < 0) & (x > k * np.pi) & (x < b)
    if not np.all(ok):  # pragma: no cover - a failure here is a bug in this module
        raise RuntimeError("sinc critical point table failed to verify")
    mag = 1.0 / np.sqrt(1.0 + x * x)
    sign = np.where(k % 2 == 1, -1.0, 1.0)
    val = sign * mag
    pad = 16.0 * _EPS * mag
    return x, x - tol, x + tol, _down(val - pad), _up(val + pad)


(SINC_CRITICAL_POINTS, _XK_LO, _XK_HI, _VK_LO, _VK_HI) = _sinc_table()
#: certified lower bound of sinc on the real line (sinc(x_1) ≈ -0.21723, x_1 ≈ 4.49341)
SINC_MIN = float(_VK_LO[0])
_XK_LAST = float(SINC_CRITICAL_POINTS[-1])
_SINC_TAYLOR = 1e-4  # below this |x|, sinc(x) = 1 - x²/6 + O(x⁴) with x⁴/120 < 1e-18


def sinc_point(x):
    """Rigorous enclosure of ``sinc`` at the points ``x`` (floats, any sign).

    Parameters
    ----------
    x : array_like
        Points (radians).

    Returns
    -------
    lo, hi : ndarray
        ``lo <= sinc(x) <= hi``; at ``x == 0`` both are exactly 1.

    Notes
    -----
    For ``|x| < 1e-4`` the alternating Taylor series gives ``1 - x²/6 <= sinc(x) <= 1 - x²/6 +
    x⁴/120`` and ``x⁴/120`` is below half an ulp of 1; otherwise ``sin(x)/x`` with the error of
    ``sin`` (see the module notes) divided by ``|x|``.

    Examples
    --------
    >>> lo, hi = sinc_point(np.array([0.0, 1e-8, 1.0]))
    >>> float(lo[0]), float(hi[0])
    (1.0, 1.0)
    >>> bool(lo[2] <= np.sin(1.0) <= hi[2])
    True
    """
    x = np.abs(np.asarray(x, dtype=float))
    small = x < _SINC_TAYLOR
    # Taylor branch (only its values where small are used)
    xs = np.where(small, x, 0.0)
    x2 = xs * xs
    t_hi = _up(_up(x2) / 6.0)
    t_lo = np.maximum(_down(_down(x2) / 6.0), 0.0)
    s_lo = np.where(xs == 0.0, 1.0, _down(1.0 - t_hi))
    s_hi = np.minimum(1.0, _up(1.0 - t_lo))
    # sin(x)/x branch
    xl = np.where(small, 1.0, x)
    s = np.sin(xl)
    v = s / xl
    err = (8.0 * _EPS * np.abs(s) + np.where(xl >= 1.0, _EPS, 0.0)) / xl + 2.0 * _EPS * np.abs(v)
    l_lo = np.maximum(_down(v - err), SINC_MIN)
    l_hi = np.minimum(_up(v + err), 1.0)
    huge = ~(x <= 1e300)  # inf / NaN: sinc in [SINC_MIN, 1] (NaN: still the global range)
    lo = np.where(small, s_lo, l_lo)
    hi = np.where(small, s_hi, l_hi)
    return np.where(huge, SINC_MIN, lo), np.where(huge, 1.0, hi)


def sinc_interval(alo, ahi):
    """Rigorous enclosure of ``sinc(x) = sin(x)/x`` (``sinc(0) = 1``) over ``[alo, ahi]``.

    sinc is even, so it is enclosed over ``|X| = [m, M]``: the hull of its values at ``m`` and
    ``M`` (:func:`sinc_point`), of its extremum values at every tabulated critical point ``x_k``
    inside ``[m, M]`` (only the first two matter: ``|sinc(x_k)|`` decreases with ``k`` and the signs
    alternate), and of ``±1/max(m, x_K)`` if ``M`` goes beyond the last tabulated ``x_K ≈ 805``
    (``|sinc(x)| <= 1/|x|``).

    Parameters
    ----------
    alo, ahi : array_like
        Lower and upper ends of the argument intervals (``alo <= ahi``), radians.

    Returns
    -------
    lo, hi : ndarray
        ``lo <= sinc(x) <= hi`` for every real ``x`` in ``[alo, ahi]``.

    Examples
    --------
    >>> lo, hi = sinc_interval(-2 * np.pi, 2 * np.pi)
    >>> float(hi), round(float(lo), 6)
    (1.0, -0.217234)
    """
    alo = np.asarray(alo, dtype=float)
    ahi = np.asarray(ahi, dtype=float)
    zero_in = (alo <= 0.0) & (ahi >= 0.0)
    m = np.where(zero_in, 0.0, np.minimum(np.abs(alo), np.abs(ahi)))
    big = np.maximum(np.abs(alo), np.abs(ahi))
    l1, h1 = sinc_point(m)
    l2, h2 = sinc_point(big)
    lo = np.minimum(l1, l2)
    hi = np.maximum(h1, h2)
    # interior critical points: indices i0 <= j < i1 are the x_k that may lie in [m, M]
    i0 = np.searchsorted(_XK_HI, m, side="left")
    i1 = np.searchsorted(_XK_LO, big, side="right")
    last = len(_XK_LO) - 1
    for j in (i0, i0 + 1):
        inside = j < i1
        jj = np.minimum(j, last)
        lo = np.where(inside, np.minimum(lo, _VK_LO[jj]), lo)
        hi = np.where(inside, np.maximum(hi, _VK_HI[jj]), hi)
    beyond = ~(big <= _XK_LAST)
    with np.errstate(divide="ignore"):
        env = _up(1.0 / np.maximum(m, _XK_LAST))
    lo = np.where(beyond, np.minimum(lo, -env), lo)
    hi = np.where(beyond, np.maximum(hi, env), hi)
    return np.maximum(lo, SINC_MIN), np.minimum(hi, 1.0)


def _dsinc_point(c):
    """Enclosure of ``sinc'(c) = (c cos c - sin c)/c²`` at points ``c`` (any sign)."""
    c = np.asarray(c, dtype=float)
    a = np.abs(c)
    small = a < 0.1
    # Taylor: sinc'(c) = -c/3 + c³/30 - c⁵/840 + R, |R| <= |c|⁷/45360 (alternating, decreasing)
    cs = np.where(small, c, 0.0)
    c2 = cs * cs
    p = cs * (-1.0 / 3.0 + c2 * (1.0 / 30.0 - c2 / 840.0))
    p_err = np.abs(cs) * (c2 * c2 * c2 / 45360.0 + 16.0 * _EPS)
    # direct formula
    cl = np.where(small, 1.0, c)
    al = np.abs(cl)
    cc = np.cos(cl)
    ss = np.sin(cl)
    floor = np.where(al >= 1.0, _EPS, 0.0)
    num = cl * cc - ss
    num_err = (al * (8.0 * _EPS * np.abs(cc) + floor) + 8.0 * _EPS * np.abs(ss) + floor
               + 4.0 * _EPS * (al * np.abs(cc) + np.abs(ss)))
    q = num / (cl * cl)
    q_err = num_err / (cl * cl) * (1.0 + 8.0 * _EPS) + 4.0 * _EPS * np.abs(q)
    v = np.where(small, p, q)
    e = np.where(small, p_err, q_err)
    return _down(v - e), _up(v + e)


def dsinc_interval(alo, ahi):
    """Rigorous enclosure of ``sinc'`` over ``[alo, ahi]``: ``sinc'(c) ± r/3`` and ``|sinc'| <= 1/2``.

    ``c`` is the midpoint and ``r`` the radius; the width shrinks linearly with the interval, which
    is what the mean-value form of :mod:`modelgen.bounds` needs.

    Examples
    --------
    >>> lo, hi = dsinc_interval(-0.1, 0.1)
    >>> bool(lo <= -0.1 / 3 and 0.1 / 3 <= hi)
    True
    """
    alo = np.asarray(alo, dtype=float)
    ahi = np.asarray(ahi, dtype=float)
    with np.errstate(invalid="ignore", over="ignore"):
        c = 0.5 * alo + 0.5 * ahi
        r = _up(np.maximum(_up(c - alo), _up(ahi - c)))
        dlo, dhi = _dsinc_point(c)
        slack = _up(r / 3.0)
        lo = np.maximum(_down(dlo - slack), -0.5)
        hi = np.minimum(_up(dhi + slack), 0.5)
    bad = ~np.isfinite(c)
    return np.where(bad, -0.5, lo), np.where(bad, 0.5, hi)


# --------------------------------------------------------------------------------------------
# compiling a sympy expression into a tape of interval operations
# --------------------------------------------------------------------------------------------

_SUPPORTED = ("numbers, the listed symbols, +, *, integer powers, sin, cos and sinc "
              "(sinc(x) = sin(x)/x)")


def number_enclosure(expr: sp.Expr) -> tuple[float, float]:
    """Doubles ``lo <= value <= hi`` around a real sympy number (exact when representable).

    Parameters
    ----------
    expr : sympy.Expr
        A real number (rational, float or a closed form such as ``pi``).

    Returns
    -------
    tuple of float
        ``(lo, hi)`` with ``lo <= expr <= hi``: equal for a rational that is a double, one ulp either
        side for another rational, two ulps either side of the rounded value otherwise.

    Raises
    ------
    ModelError
        The number is not finite and real, or too large for double precision.
    """
    if expr.is_Rational:
        exact = Fraction(int(expr.p), int(expr.q))
        f = float(exact)
        if not np.isfinite(f):
            raise ModelError(f"the number {expr} is too large for double precision")
        if Fraction(f) == exact:
            return f, f
        return float(_down(f)), float(_up(f))
    value = sp.N(expr, 40)
    if not value.is_real or not value.is_finite:
        raise ModelError(f"the constant {expr} is not a finite real number")
    f = float(value)
    if not np.isfinite(f):
        raise ModelError(f"the number {expr} is too large for double precision")
    return float(_down(_down(f))), float(_up(_up(f)))


@dataclass(frozen=True)
class _Op:
    kind: str             # "const", "var", "add", "mul", "pow", "sin", "cos", "sinc"
    args: tuple[int, ...]  # slots of the operands
    data: object = None    # (lo, hi) for const, index for var, exponent for pow


class IntervalFunction:
    """An interval enclosure of one scalar expression, compiled by :func:`compile_interval`.

    Calling it encloses the expression over boxes; :meth:`with_gradient` also encloses the gradient.

    Attributes
    ----------
    expr : sympy.Expr
        The expression.
    symbols : tuple of sympy.Symbol
        The variables, in the column order of the boxes.
    """

    def __init__(self, expr: sp.Expr, symbols: Sequence[sp.Symbol], ops: list[_Op]):
        self.expr = expr
        self.symbols = tuple(symbols)
        self._ops = ops

    def __repr__(self) -> str:
        return f"IntervalFunction({self.expr}, {list(self.symbols)}, {len(self._ops)} ops)"

    def _check(self, lo, hi):
        lo = np.asarray(lo, dtype=float)
        hi = np.asarray(hi, dtype=float)
        if lo.ndim == 1:
            lo = lo[None, :]
        if hi.ndim == 1:
            hi = hi[None, :]
        n = len(self.symbols)
        if lo.shape != hi.shape or lo.ndim != 2 or lo.shape[1] != n:
            raise ValueError(f"boxes must be two arrays of shape (nbox, {n}); got {lo.shape} and {hi.shape}")
        return lo, hi

    def __call__(self, lo, hi):
        """Enclose the expression over boxes.

        Parameters
        ----------
        lo, hi : ndarray, shape (nbox, nvar)
            Box corners, columns in the order of :attr:`symbols` (``lo <= hi``).

        Returns
        -------
        lo, hi : ndarray, shape (nbox,)
            ``lo <= expr(x) <= hi`` for every ``x`` in each box.
        """
        lo, hi = self._check(lo, hi)
        vlo, vhi, _, _ = self._run(lo, hi, gradient=False)
        return vlo, vhi

    def with_gradient(self, lo, hi):
        """Enclose the expression and its gradient over boxes.

        Parameters
        ----------
        lo, hi : ndarray, shape (nbox, nvar)
            Box corners.

        Returns
        -------
        lo, hi : ndarray, shape (nbox,)
            Enclosure of the value.
        glo, ghi : ndarray, shape (nbox, nvar)
            Enclosure of the partial derivatives over each box.
        """
        lo, hi = self._check(lo, hi)
        return self._run(lo, hi, gradient=True)

    def _run(self, lo, hi, *, gradient: bool):
        nbox, nvar = lo.shape
        val: list = []
        grad: list = []  # None = identically zero
        for op in self._ops:
            g = None
            k = op.kind
            if k == "const":
                v = (np.full(nbox, op.data[0]), np.full(nbox, op.data[1]))
            elif k == "var":
                v = (lo[:, op.data], hi[:, op.data])
                if gradient:
                    e = np.zeros((1, nvar))
                    e[0, op.data] = 1.0
                    g = (e, e)
            elif k == "add":
                a, *rest = op.args
                v = val[a]
                g = grad[a]
                for b in rest:
                    v = iadd(*v, *val[b])
                    if gradient and grad[b] is not None:
                        g = grad[b] if g is None else iadd(*g, *grad[b])
            elif k == "mul":
                a, *rest = op.args
                v = val[a]
                g = grad[a]
                for b in rest:
                    vb, gb = val[b], grad[b]
                    if gradient:
                        terms = []
                        if g is not None:
                            terms.append(imul(g[0], g[1], vb[0][:, None], vb[1][:, None]))
                        if gb is not None:
                            terms.append(imul(v[0][:, None], v[1][:, None], gb[0], gb[1]))
                        g = None if not terms else (terms[0] if len(terms) == 1 else iadd(*terms[0], *terms[1]))
                    v = imul(*v, *vb)
            elif k == "pow":
                (a,) = op.args
                n = op.data
                va = val[a]
                v = ipow(*va, n)
                if gradient and grad[a] is not None:
                    dlo, dhi = ipow(*va, n - 1)
                    dlo, dhi = imul(dlo, dhi, float(n), float(n))
                    g = imul(dlo[:, None], dhi[:, None], *grad[a])
            else:  # sin, cos, sinc
                (a,) = op.args
                va = val[a]
                if k == "sin":
                    v = sin_interval(*va)
                    if gradient and grad[a] is not None:
                        d = cos_interval(*va)
                elif k == "cos":
                    v = cos_interval(*va)
                    if gradient and grad[a] is not None:
                        d = ineg(*sin_interval(*va))
                else:
                    v = sinc_interval(*va)
                    if gradient and grad[a] is not None:
                        d = dsinc_interval(*va)
                if gradient and grad[a] is not None:
                    g = imul(d[0][:, None], d[1][:, None], *grad[a])
            val.append(v)
            grad.append(g)
        vlo, vhi = _nan_out(*val[-1])
        if not gradient:
            return vlo, vhi, None, None
        g = grad[-1]
        if g is None:
            glo = np.zeros((nbox, nvar))
            ghi = np.zeros((nbox, nvar))
        else:
            glo = np.broadcast_to(g[0], (nbox, nvar)).copy()
            ghi = np.broadcast_to(g[1], (nbox, nvar)).copy()
            glo, ghi = _nan_out(glo, ghi)
        return vlo, vhi, glo, ghi


def compile_interval(expr, symbols: Sequence[sp.Symbol]) -> IntervalFunction:
    """Compile a sympy expression into a vectorized rigorous interval enclosure.

    The tree is walked once here; shared sub-expressions are evaluated once per call.

    Parameters
    ----------
    expr : sympy.Expr or str
        Scalar expression built from numbers (Integer, Rational, Float, pi, ...), symbols,
        ``Add``, ``Mul``, ``Pow`` with an integer exponent, ``sin``, ``cos`` and ``sinc``.
    symbols : sequence of sympy.Symbol
        The variables; their order is the column order of the boxes. Every free symbol of
        ``expr`` must be among them.

    Returns
    -------
    IntervalFunction
        ``f(lo, hi) -> (lo, hi)`` over arrays of boxes, see :meth:`IntervalFunction.__call__`.

    Raises
    ------
    ModelError
        For an unsupported node (naming the offending sub-expression) or a symbol not in ``symbols``.

    Examples
    --------
    >>> import sympy as sp, numpy as np
    >>> q1, q2 = sp.symbols("q1 q2")
    >>> f = compile_interval(-sp.Rational(981, 400) * sp.sinc(q1 + q2), [q1, q2])
    >>> lo, hi = f(np.array([[-np.pi, -np.pi]]), np.array([[np.pi, np.pi]]))
    >>> round(float(lo[0]), 4), round(float(hi[0]), 4)
    (-2.4525, 0.5328)
    """
    if isinstance(expr, str):
        expr = sp.sympify(expr, locals={s.name: s for s in symbols} | {"sinc": sp.sinc})
    expr = sp.sympify(expr)
    symbols = tuple(symbols)
    index = {s: i for i, s in enumerate(symbols)}
    if len(index) != len(symbols):
        raise ModelError(f"repeated symbols in {list(symbols)}")
    ops: list[_Op] = []
    slot: dict = {}

    def visit(e) -> int:
        if e in slot:
            return slot[e]
        if e.is_Symbol:
            if e not in index:
                raise ModelError(f"{expr} depends on {e}, which is not among the variables "
                                 f"{[str(s) for s in symbols]}")
            op = _Op("var", (), index[e])
        elif e.is_number:
            op = _Op("const", (), number_enclosure(e))
        elif e.is_Add:
            op = _Op("add", tuple(visit(a) for a in e.args))
        elif e.is_Mul:
            op = _Op("mul", tuple(visit(a) for a in e.args))
        elif e.is_Pow:
            base, exp = e.args
            if not exp.is_Integer:
                raise ModelError(f"cannot enclose {e} in {expr}: only integer powers are supported "
                                 f"(supported: {_SUPPORTED})")
            n = int(exp)
            if abs(n) > 10_000:
                raise ModelError(f"cannot enclose {e} in {expr}: exponent too large")
            op = _Op("pow", (visit(base),), n)
        elif e.func in (sp.sin, sp.cos, sp.sinc):
            op = _Op(e.func.__name__, (visit(e.args[0]),))
        else:
            raise ModelError(f"cannot enclose {e} (a {type(e).__name__}) in {expr}; "
                             f"supported: {_SUPPORTED}")
        ops.append(op)
        slot[e] = len(ops) - 1
        return slot[e]

    visit(expr)
    return IntervalFunction(expr, symbols, ops)
