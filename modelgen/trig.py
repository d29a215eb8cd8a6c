"""Exact trigonometric polynomials in the joint angles, for the kinematics of URDF chains.

A :class:`Trig` is ``Σ c·cos(kᵀq) + Σ c·sin(kᵀq)`` with integer frequency vectors ``k`` and exact
rational coefficients (:class:`fractions.Fraction`). Products use the product-to-sum identities, so
every result is in the unique harmonic form (equal functions of q are equal expressions), without
sympy's ``expand`` and ``fu.TR8``, which take minutes on a three-joint chain whose URDF has rotated
frames. Each harmonic is stored once, with ``k``'s first nonzero entry positive.
"""
from __future__ import annotations

from fractions import Fraction
from typing import Iterable, Mapping, Sequence

import sympy as sp

COS, SIN = 0, 1
HALF = Fraction(1, 2)


class Trig:
    """A trigonometric polynomial ``{(kind, k): coefficient}``; ``(COS, 0…0)`` is the constant."""

    __slots__ = ("n", "terms")

    def __init__(self, n: int, terms: Mapping[tuple[int, tuple[int, ...]], Fraction] | None = None):
        self.n = n
        self.terms: dict[tuple[int, tuple[int, ...]], Fraction] = {}
        for (kind, k), c in (terms or {}).items():
            self._add(kind, k, c)

    @classmethod
    def constant(cls, n: int, value) -> Trig:
        return cls(n, {(COS, (0,) * n): Fraction(value)})

    @classmethod
    def harmonic(cls, n: int, kind: int, j: int) -> Trig:
        """``cos q_j`` (``kind = COS``) or ``sin q_j``."""
        k = tuple(1 if i == j else 0 for i in range(n))
        return cls(n, {(kind, k): Fraction(1)})

    def _add(self, kind: int, k: tuple[int, ...], c: Fraction) -> None:
        if c == 0:
            return
        lead = next((x for x in k if x), 0)
        if lead == 0:
            if kind == SIN:
                return
        elif lead < 0:
            k = tuple(-x for x in k)
            if kind == SIN:
                c = -c
        key = (kind, k)
        total = self.terms.get(key, 0) + c
        if total:
            self.terms[key] = total
        else:
            self.terms.pop(key, None)

    def __add__(self, other: Trig) -> Trig:
        out = Trig(self.n, self.terms)
        for (kind, k), c in other.terms.items():
            out._add(kind, k, c)
        return out

    def scale(self, factor) -> Trig:
        factor = Fraction(factor)
        return Trig(self.n, {key: c * factor for key, c in self.terms.items()})

    def __mul__(self, other: Trig) -> Trig:
        out = Trig(self.n)
        for (ka, a), ca in self.terms.items():
            for (kb, b), cb in other.terms.items():
                c = ca * cb * HALF
                diff = tuple(x - y for x, y in zip(a, b))
                summ = tuple(x + y for x, y in zip(a, b))
                if ka == COS and kb == COS:  # cos a cos b = ½ cos(a−b) + ½ cos(a+b)
                    out._add(COS, diff, c)
                    out._add(COS, summ, c)
                elif ka == SIN and kb == SIN:  # sin a sin b = ½ cos(a−b) − ½ cos(a+b)
                    out._add(COS, diff, c)
                    out._add(COS, summ, -c)
                elif ka == SIN:  # sin a cos b = ½ sin(a+b) + ½ sin(a−b)
                    out._add(SIN, summ, c)
                    out._add(SIN, diff, c)
                else:  # cos a sin b = ½ sin(a+b) − ½ sin(a−b)
                    out._add(SIN, summ, c)
                    out._add(SIN, diff, -c)
        return out

    def diff(self, j: int) -> Trig:
        """∂/∂q_j."""
        out = Trig(self.n)
        for (kind, k), c in self.terms.items():
            if k[j]:
                out._add(SIN if kind == COS else COS, k, (-c if kind == COS else c) * k[j])
        return out

    def is_zero(self) -> bool:
        return not self.terms

    def largest(self) -> Fraction:
        """The largest |coefficient| (0 for the zero polynomial)."""
        return max((abs(c) for c in self.terms.values()), default=Fraction(0))

    def pruned(self, below: Fraction) -> Trig:
        """The polynomial without the harmonics whose |coefficient| is at most ``below``."""
        return Trig(self.n, {key: c for key, c in self.terms.items() if abs(c) > below})

    def to_sympy(self, q: Sequence[sp.Symbol], factor: sp.Expr = sp.Integer(1)) -> sp.Expr:
        """``factor`` times the polynomial as a sympy expression, already expanded (one product per harmonic)."""
        parts = []
        for (kind, k), c in sorted(self.terms.items()):
            arg = sp.Add(*(x * qj for x, qj in zip(k, q)))
            f = sp.Integer(1) if not any(k) else (sp.cos(arg) if kind == COS else sp.sin(arg))
            parts.append(sp.Mul(sp.Rational(c.numerator, c.denominator), factor, f))
        return sp.Add(*parts)


def fraction(value) -> Fraction:
    """A sympy Rational (or an int) as a Fraction."""
    value = sp.Rational(value)
    return Fraction(int(value.p), int(value.q))


def const_matrix(n: int, rows: Iterable[Iterable]) -> list[list[Trig]]:
    """A matrix of constants (ints or sympy Rationals) as Trig entries."""
    return [[Trig.constant(n, fraction(v)) for v in row] for row in rows]


def matmul(A: list[list[Trig]], B: list[list[Trig]]) -> list[list[Trig]]:
    n = A[0][0].n
    return [[sum((A[i][k] * B[k][j] for k in range(len(B))), Trig(n)) for j in range(len(B[0]))]
            for i in range(len(A))]


def transpose(A: list[list[Trig]]) -> list[list[Trig]]:
    return [list(col) for col in zip(*A)]
