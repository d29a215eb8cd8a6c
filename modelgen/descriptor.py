"""Descriptor form ``E(x) ẋ = A(x) x + B u + D w`` of the dynamics (docs/design.md §2).

``E = diag(I, M(q))``, ``A = [[0, I], [A21(x), A22(x)]]``, ``B = D = [[0], [I]]`` with

* ``A21(x) q = −G(q)``: each gravity term ``c·sin(aᵀq)`` becomes ``c·sinc(aᵀq)·(aᵀq)``; terms linear
  in q are taken as they are; anything else by the exact fallback ``G̃(q) = ∫₀¹ ∂G/∂q(s q) ds``
  (which needs ``G(0) = 0``);
* ``A22(x) dq = −(C(q, dq) + Fv) dq``: the factorization of ``C·dq`` into a matrix times ``dq`` is
  not unique. Every cross term ``c(q) dq_a dq_b`` may go to column a (as ``c dq_b``) or to column b
  (as ``c dq_a``); the Christoffel form splits it. We pick the factorization whose A needs the
  fewest premises (exhaustive over the choices when there are at most 2¹⁴, greedy beyond).
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
import sympy as sp

from .dynamics import Dynamics
from tsfuzzy.errors import ModelError
from .premises import atoms_of

EXHAUSTIVE_LIMIT = 14  # cross-term groups searched exhaustively (2**14 candidate factorizations)


@dataclass(frozen=True)
class Descriptor:
    """``E(x) ẋ = A(x) x + B u + D w``, symbolic in states and parameters.

    ``coriolis`` says which factorization of C·dq was chosen; ``gravity`` how G was factored.
    """

    E: sp.Matrix
    A: sp.Matrix
    B: sp.Matrix
    D: sp.Matrix
    coriolis: str
    gravity: str


def _linear_coeffs(arg: sp.Expr, q) -> list[sp.Expr] | None:
    """``a`` with ``arg = aᵀq`` (constant ``a``, no offset), or None."""
    try:
        poly = sp.Poly(arg, *q)
    except sp.PolynomialError:
        return None
    if poly.total_degree() != 1 or poly.coeff_monomial(1) != 0:
        return None
    a = [poly.coeff_monomial(qj) for qj in q]
    return a if all(not c.free_symbols & set(q) for c in a) else None


def gravity_matrix(dyn: Dynamics, where: str) -> tuple[sp.Matrix, str]:
    """``A21`` with ``A21 q = −G(q)`` (see module docstring) and a word on the method used."""
    q, n = dyn.q, dyn.n
    G0 = dyn.G.subs({qj: 0 for qj in q}).subs(dyn.values)
    if any(sp.simplify(v) != 0 for v in G0):
        raise ModelError(
            f"G(0) = {list(G0)} ≠ 0: gravity does not vanish at q = 0, so A21(x) q = −G(q) has no solution; "
            "measure the joint angles from an equilibrium (for a chain: from the downward vertical)",
            where=f"{where}: dynamics",
        )
    A21 = sp.zeros(n, n)
    states = set(q)
    used_fallback = False
    s = sp.Dummy("s")
    for k in range(n):
        for term in sp.Add.make_args(sp.expand(dyn.G[k])):
            if term == 0:  # a row without gravity (a yaw joint): nothing to factor
                continue
            coeff, atom = sp.Integer(1), sp.Integer(1)
            for f in sp.Mul.make_args(term):
                (atom, coeff) = (atom * f, coeff) if f.free_symbols & states else (atom, coeff * f)
            a = _linear_coeffs(atom.args[0], q) if isinstance(atom, sp.sin) else None
            if a is not None:  # c sin(aᵀq) = Σ_j c a_j sinc(aᵀq) q_j
                for j in range(n):
                    A21[k, j] -= coeff * a[j] * sp.sinc(atom.args[0])
            elif atom in states:  # linear (a spring): c q_j
                A21[k, q.index(atom)] -= coeff
            else:
                used_fallback = True
                for j in range(n):
                    integrand = term.diff(q[j]).subs({qi: s * qi for qi in q}, simultaneous=True)
                    integral = sp.integrate(integrand, (s, 0, 1))
                    if integral.has(sp.Integral):
                        raise ModelError(
                            f"cannot factor the gravity term {term} as A21(q) q: the integral ∫₀¹ ∂G/∂q(s q) ds "
                            "has no closed form; write gravity as sums of c·sin(aᵀq)",
                            where=f"{where}: dynamics.G[{k + 1}]",
                        )
                    A21[k, j] -= sp.simplify(integral)
    method = "sinc factorization" + (" + integral fallback" if used_fallback else "")
    return A21.applyfunc(sp.expand), method


def _coriolis_groups(dyn: Dynamics, where: str):
    """Terms of ``−C·dq``: (forced entries, cross-term groups) with their coefficients."""
    n, dq = dyn.n, dyn.dq
    forced: dict[tuple[int, int], sp.Expr] = {}
    cross: dict[tuple[int, int, int], sp.Expr] = {}
    for k in range(n):
        expr = sp.expand(-dyn.Cdq[k])
        if expr == 0:
            continue
        poly = sp.Poly(expr, *dq)
        for monom, coeff in poly.terms():
            idx = [j for j, e in enumerate(monom) for _ in range(e)]
            if len(idx) == 2 and idx[0] != idx[1]:
                key = (k, idx[0], idx[1])
                cross[key] = cross.get(key, 0) + coeff
            elif len(idx) == 2:  # c dq_a²: column a, entry c dq_a
                forced[(k, idx[0])] = forced.get((k, idx[0]), 0) + coeff * dq[idx[0]]
            elif len(idx) == 1:
                forced[(k, idx[0])] = forced.get((k, idx[0]), 0) + coeff
            else:
                raise ModelError(
                    f"C(q,dq)·dq row {k + 1} has a term of degree {len(idx)} in the joint speeds "
                    f"({sp.Mul(coeff, *[dq[j] for j in idx])}); Coriolis and centrifugal torques are quadratic",
                    where=f"{where}: dynamics.Cdq[{k + 1}]",
                )
    return forced, cross


def _assemble(n, forced, cross, choice, dq) -> sp.Matrix:
    A22 = sp.zeros(n, n)
    for (k, j), c in forced.items():
        A22[k, j] += c
    for ((k, a, b), c), pick in zip(cross.items(), choice):
        if pick == 0:
            A22[k, a] += c * dq[b]
        else:
            A22[k, b] += c * dq[a]
    return A22.applyfunc(sp.expand)


def coriolis_matrix(dyn: Dynamics, A21: sp.Matrix, where: str) -> tuple[sp.Matrix, str]:
    """``A22`` with ``A22 dq = −(C + Fv) dq`` whose full A needs the fewest premises."""
    n, dq = dyn.n, dyn.dq
    states = set(dyn.q) | set(dq)
    vals = dyn.values
    forced, cross = _coriolis_groups(dyn, where)

    # Atom-coefficient vectors (numeric parameters) of every piece an entry can receive.
    pieces: dict = {}
    for (k, j), c in forced.items():
        pieces[("f", k, j)] = atoms_of(sp.expand(c).subs(vals), states)
    for (k, a, b), c in cross.items():
        pieces[("c0", k, a, b)] = atoms_of(sp.expand(c * dq[b]).subs(vals), states)
        pieces[("c1", k, a, b)] = atoms_of(sp.expand(c * dq[a]).subs(vals), states)
    gravity = {(k, j): atoms_of(A21[k, j].subs(vals), states) for k in range(n) for j in range(n)}
    christ = (-dyn.christoffel_C()).applyfunc(sp.expand)
    christ_atoms = {(k, j): atoms_of(christ[k, j].subs(vals), states) for k in range(n) for j in range(n)}
    all_atoms = sorted(
        {a for d in [*pieces.values(), *gravity.values(), *christ_atoms.values()] for a in d if a != 1},
        key=sp.default_sort_key,
    )
    col = {a: i for i, a in enumerate(all_atoms)}

    def vec(d) -> np.ndarray:
        v = np.zeros(len(all_atoms))
        for a, c in d.items():
            if a != 1:
                v[col[a]] += float(c)
        return v

    base = {rc: vec(d) for rc, d in gravity.items()}
    forced_v = {k: vec(d) for k, d in pieces.items() if k[0] == "f"}
    keys = list(cross)
    opt_v = [(vec(pieces[("c0", *key)]), vec(pieces[("c1", *key)])) for key in keys]

    def rank(choice) -> int:
        lower = {(k, j): np.zeros(len(all_atoms)) for k in range(n) for j in range(n)}
        for (_, k, j), v in forced_v.items():
            lower[(k, j)] = lower[(k, j)] + v
        for (k, a, b), pick, (v0, v1) in zip(keys, choice, opt_v):
            lower[(k, a) if pick == 0 else (k, b)] = lower[(k, a) if pick == 0 else (k, b)] + (v1 if pick else v0)
        return _rank([*base.values(), *lower.values()])

    if not keys:
        best = ()
        how = "no cross terms (the factorization is unique)"
    elif len(keys) <= EXHAUSTIVE_LIMIT:
        best = min(itertools.product((0, 1), repeat=len(keys)), key=rank)
        how = f"minimal over all {2 ** len(keys)} column assignments of the cross terms"
    else:  # coordinate descent from 'all to the lower column'
        best = [0] * len(keys)
        improved = True
        while improved:
            improved = False
            for i in range(len(keys)):
                trial = list(best)
                trial[i] = 1 - trial[i]
                if rank(trial) < rank(best):
                    best, improved = trial, True
        how = f"greedy over {len(keys)} cross-term groups (2^{len(keys)} too many to search)"
    christ_rank = _rank([*base.values(), *(vec(d) for d in christ_atoms.values())])
    if christ_rank < rank(best):
        return (christ - dyn.Fv).applyfunc(sp.expand), "Christoffel symbols (fewest premises)"
    return (_assemble(n, forced, cross, best, dq) - dyn.Fv).applyfunc(sp.expand), how


def _rank(vectors) -> int:
    if not vectors:
        return 0
    X = np.vstack(vectors)
    if not X.any():
        return 0
    s = np.linalg.svd(X, compute_uv=False)
    return int(np.sum(s > 1e-10 * s[0]))


def descriptor_form(dyn: Dynamics, where: str = "model") -> Descriptor:
    """The descriptor form of ``dyn`` (docs/design.md §2).

    Parameters
    ----------
    dyn : Dynamics
    where : str
        The model file, for error messages.

    Returns
    -------
    Descriptor

    Raises
    ------
    ModelError
        ``G(0) ≠ 0``, a gravity term without a closed-form factorization, or a C·dq that is not
        quadratic in the joint speeds.
    """
    n = dyn.n
    A21, gmethod = gravity_matrix(dyn, where)
    A22, cmethod = coriolis_matrix(dyn, A21, where)
    I, Z = sp.eye(n), sp.zeros(n, n)
    E = sp.BlockMatrix([[I, Z], [Z, dyn.M]]).as_explicit()
    A = sp.BlockMatrix([[Z, I], [A21, A22]]).as_explicit()
    B = sp.Matrix.vstack(sp.zeros(n, n), sp.eye(n))
    return Descriptor(E=E, A=A, B=B, D=B.copy(), coriolis=cmethod, gravity=gmethod)
