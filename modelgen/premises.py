"""Premise variables: a minimal set of scalar functions making a matrix function affine.

Given a matrix ``X(x)`` whose entries are sums of (constant) × (state-dependent atom), find scalar
functions ``z_1 … z_p`` and constant matrices ``X0, X1 … Xp`` with

``X(x) = X0 + Σ_j z_j(x) X_j``  exactly,

and ``p`` as small as possible. Writing every non-constant part of an entry as a vector of
coefficients over the atoms, ``p`` is the rank of those vectors; the premises are chosen greedily
among the entries themselves (in row-major order), so each premise is a physical entry of the
matrix, as in the seed paper. All coefficients are exact rationals.

Minimality over *functions* (not only over atoms) is confirmed numerically by
:func:`functional_rank`: at random points, the number of linearly independent functions among
``1`` and the entries is a lower bound for ``p + 1`` for any premise choice.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np
import sympy as sp


def atoms_of(expr: sp.Expr, states: set[sp.Symbol]) -> dict[sp.Expr, sp.Expr]:
    """Split ``expr`` into ``{atom: coefficient}``; the atom ``1`` holds the constant part.

    An atom is the product of the state-dependent factors of one expanded term; the coefficient is
    the rest (a number once parameters are substituted).
    """
    out: dict[sp.Expr, sp.Expr] = {}
    for term in sp.Add.make_args(sp.expand(expr)):
        coeff, atom = sp.Integer(1), sp.Integer(1)
        for factor in sp.Mul.make_args(term):
            if factor.free_symbols & states:
                atom *= factor
            else:
                coeff *= factor
        out[atom] = out.get(atom, sp.Integer(0)) + coeff
    return {a: c for a, c in out.items() if c != 0}


@dataclass(frozen=True)
class AffineSplit:
    """``X(x) = X0 + Σ_j z_j(x) X_j`` with premises ``z_j`` (exact).

    ``where[j]`` is the (row, column) entry that premise j was taken from.
    """

    premises: tuple[sp.Expr, ...]
    X0: sp.Matrix
    terms: tuple[sp.Matrix, ...]
    where: tuple[tuple[int, int], ...]

    def rebuild(self, z: Sequence[sp.Expr] | None = None) -> sp.Matrix:
        """``X0 + Σ z_j X_j`` with the given (default: the premises' own) values of z."""
        z = self.premises if z is None else z
        out = self.X0
        for zj, Xj in zip(z, self.terms):
            out = out + zj * Xj
        return out


def affine_split(X: sp.Matrix, states: Sequence[sp.Symbol]) -> AffineSplit:
    """Minimal premises making ``X`` affine (see module docstring).

    Parameters
    ----------
    X : Matrix
        Entries with numeric (rational) coefficients, functions of ``states``.
    states : sequence of Symbol

    Returns
    -------
    AffineSplit

    Examples
    --------
    >>> q, d = sp.symbols("q d")
    >>> s = affine_split(sp.Matrix([[2 * d * sp.sin(q), d * sp.sin(q) + 1]]), [q, d])
    >>> s.premises, s.X0, s.terms
    ((2*d*sin(q),), Matrix([[0, 1]]), (Matrix([[1, 1/2]]),))
    """
    states = set(states)
    rows, cols = X.shape
    split = {(r, c): atoms_of(X[r, c], states) for r in range(rows) for c in range(cols)}
    atoms = sorted({a for d in split.values() for a in d if a != 1}, key=sp.default_sort_key)
    index = {a: k for k, a in enumerate(atoms)}

    def vector(d: Mapping) -> sp.Matrix:
        v = sp.zeros(len(atoms), 1)
        for a, c in d.items():
            if a != 1:
                v[index[a]] = c
        return v

    basis: list[sp.Matrix] = []
    where: list[tuple[int, int]] = []
    for rc, d in split.items():
        v = vector(d)
        if v.is_zero_matrix:
            continue
        if sp.Matrix.hstack(*basis, v).rank() > len(basis):
            basis.append(v)
            where.append(rc)
    premises = tuple(sp.expand(X[rc] - split[rc].get(sp.Integer(1), 0)) for rc in where)
    X0 = sp.Matrix(rows, cols, lambda r, c: split[(r, c)].get(sp.Integer(1), sp.Integer(0)))
    terms = [sp.zeros(rows, cols) for _ in basis]
    if basis:
        Bm = sp.Matrix.hstack(*basis)
        pinv = (Bm.T * Bm).inv() * Bm.T  # exact: Bm has full column rank
        for rc, d in split.items():
            v = vector(d)
            if v.is_zero_matrix:
                continue
            lam = pinv * v
            assert (Bm * lam - v).is_zero_matrix, "entry outside the premise span"
            for j in range(len(basis)):
                terms[j][rc] = lam[j]
    return AffineSplit(premises, X0, tuple(terms), tuple(where))


def functional_rank(exprs: Sequence[sp.Expr], states: Sequence[sp.Symbol],
                    box: Mapping[sp.Symbol, tuple[float, float]] | None = None,
                    *, samples: int = 400, seed: int = 0,
                    values: np.ndarray | None = None) -> int:
    """Number of linearly independent functions among ``1`` and ``exprs``, minus one.

    Evaluated at seeded random points (in ``box``, default ``[-3, 3]`` per state), this is the
    least number of premises that can make all ``exprs`` affine. Pass ``values`` (samples × exprs)
    instead when the functions are not available symbolically (e.g. ``E⁻¹A`` evaluated numerically).
    """
    if values is None:
        rng = np.random.default_rng(seed)
        states = list(states)
        pts = np.column_stack([
            rng.uniform(*(box or {}).get(s, (-3.0, 3.0)), size=samples) for s in states
        ])
        f = sp.lambdify(states, list(exprs), modules="numpy")
        values = np.column_stack([np.broadcast_to(np.asarray(v, float), (samples,)) for v in f(*pts.T)])
    F = np.column_stack([np.ones(values.shape[0]), values])
    F = F / np.maximum(np.linalg.norm(F, axis=0), 1e-300)
    s = np.linalg.svd(F, compute_uv=False)
    return int(np.sum(s > 1e-9 * s[0])) - 1
