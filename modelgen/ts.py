"""Takagi–Sugeno vertices and memberships (docs/design.md §3–§5).

With ``A(x) = A0 + Σ_j z_j(x) A_j`` and certified bounds ``z_j ∈ [z_j^min, z_j^max]`` on the domain:

* memberships ``w_j^0 = (z_j^max − z_j)/(z_j^max − z_j^min)``, ``w_j^1 = 1 − w_j^0``;
* rule ``i`` has binary digits ``(i_1 … i_p)``, premise 1 the most significant, digit 0 the premise at
  its minimum; ``h_i = Π_j w_j^{i_j}`` and ``A_i = A0 + Σ_j z_j^{(i_j)} A_j``;
* then ``Σ_i h_i A_i = A0 + Σ_j (w_j^0 z_j^min + w_j^1 z_j^max) A_j = A(x)`` exactly, because
  ``w_j^0 z_j^min + w_j^1 z_j^max ≡ z_j`` and the memberships of the other premises sum to 1.

The same holds for E with its own premises and index k.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
import sympy as sp

from .bounds import PremiseBound
from .premises import AffineSplit

RULE_ORDER = (
    "rule i has binary digits (i_1 ... i_p), premise 1 the most significant; digit 0 = the premise at "
    "its minimum. w_j^0 = (z_max - z)/(z_max - z_min), w_j^1 = 1 - w_j^0, h_i = prod_j w_j^{i_j}. "
    "A premises index the A rules i; E premises index the E rules k."
)


@dataclass(frozen=True)
class Premise:
    """One premise variable ``z = expr(x)`` with its certified bound and coefficient matrix."""

    name: str
    expr: sp.Expr  # numeric coefficients, in the state symbols
    matrix: str  # "A" or "E"
    entry: tuple[int, int]  # (row, column), 0-based, that the premise was taken from
    coeff: sp.Matrix  # X_j in X(x) = X0 + Σ z_j X_j (exact)
    bound: PremiseBound

    @property
    def zmin(self) -> float:
        return self.bound.lo

    @property
    def zmax(self) -> float:
        return self.bound.hi

    def memberships(self, z: sp.Expr | None = None) -> tuple[sp.Expr, sp.Expr]:
        """``(w^0, w^1)`` as exact sympy expressions of ``z`` (default: of the premise itself)."""
        z = self.expr if z is None else z
        lo, hi = sp.Rational(self.zmin), sp.Rational(self.zmax)
        w0 = (hi - z) / (hi - lo)
        return w0, 1 - w0


@dataclass(frozen=True)
class TSPart:
    """The T-S form of one matrix (A or E): constant part, premises and vertices."""

    X0: sp.Matrix
    premises: tuple[Premise, ...]
    vertices: tuple[np.ndarray, ...]  # 2^p float matrices in rule order

    @property
    def rules(self) -> int:
        return len(self.vertices)


def digits(i: int, p: int) -> tuple[int, ...]:
    """Binary digits of rule ``i`` over ``p`` premises, premise 1 first (most significant)."""
    return tuple((i >> (p - 1 - j)) & 1 for j in range(p))


def ts_part(split: AffineSplit, bounds: Sequence[PremiseBound], names: Sequence[str], matrix: str) -> TSPart:
    """Vertices ``X0 + Σ_j z_j^{(i_j)} X_j`` of one affine split with certified premise bounds."""
    premises = tuple(
        Premise(name, expr, matrix, where, coeff, bound)
        for name, expr, where, coeff, bound in zip(names, split.premises, split.where, split.terms, bounds)
    )
    X0 = np.array(split.X0.tolist(), dtype=float)
    coeffs = [np.array(p.coeff.tolist(), dtype=float) for p in premises]
    p = len(premises)
    vertices = []
    for i in range(2 ** p):
        V = X0.copy()
        for d, pr, Xj in zip(digits(i, p), premises, coeffs):
            V = V + (pr.zmax if d else pr.zmin) * Xj
        vertices.append(V)
    return TSPart(split.X0, premises, tuple(vertices))


def membership_values(premises: Sequence[Premise], z: np.ndarray, *, clamp: bool = True) -> np.ndarray:
    """Rule memberships ``h_i`` (length 2^p) for premise values ``z`` (length p), numerically.

    With ``clamp``, each ``w_j^0`` is clipped to [0, 1] (what the controller does outside the domain).
    """
    h = np.ones(1)
    for pr, zj in zip(premises, z):
        w0 = (pr.zmax - zj) / (pr.zmax - pr.zmin)
        if clamp:
            w0 = min(max(w0, 0.0), 1.0)
        h = np.outer(h, [w0, 1.0 - w0]).ravel()  # premise 1 ends up most significant
    return h
