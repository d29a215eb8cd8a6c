"""LMIs straight into Clarabel's conic form: no modelling layer, build time proportional to the data.

The design's LMIs are already sparse affine maps ``G x + c`` (one per block, ``G`` of shape ``s² × n``,
see :class:`lmi.synthesis._Problem`). Clarabel wants ``A x + s = b`` with ``s`` in a product of cones,
its semidefinite cone holding the upper triangle of a symmetric matrix column by column with the
off-diagonal entries scaled by √2 (so that the vector inner product is the trace inner product). So for
``G x + c ⪰ 0``: the rows of ``A`` are ``−√2^{[r≠c]} G_(r,c)`` and ``b`` the same entries of ``c``,
for ``(r, c)`` over the upper triangle, column-major. Linear inequalities ``K x ≤ h`` go into one
non-negative cone. cvxpy did the same work per constraint in Python (its canonicalization is what made
the three-link problem take minutes before a solver saw it); here it is one sparse stack.

:func:`solve` returns the solution with the three times the issue asks for, separately: ``build``
(this module), ``setup`` (Clarabel's constructor: equilibration, KKT symbolic factorization) and
``solve`` (the interior-point iterations).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Sequence

import numpy as np
import scipy.sparse as sp

# Clarabel's status names → the cvxpy-style names the rest of the stage (and design.json) use.
STATUS = {
    "Solved": "optimal", "AlmostSolved": "optimal_inaccurate",
    "PrimalInfeasible": "infeasible", "AlmostPrimalInfeasible": "infeasible_inaccurate",
    "DualInfeasible": "unbounded", "AlmostDualInfeasible": "unbounded_inaccurate",
    "MaxIterations": "user_limit", "MaxTime": "user_limit",
    "NumericalError": "solver_error", "InsufficientProgress": "solver_error",
}


def _triangle(s: int) -> tuple[np.ndarray, np.ndarray]:
    """Row indices into the row-major ``s × s`` vectorisation, and scales, of Clarabel's triangle order
    (upper triangle, column-major: (0,0), (0,1), (1,1), (0,2), …)."""
    rows, cols = np.triu_indices(s)              # row-major upper triangle …
    order = np.lexsort((rows, cols))             # … sorted by column, then row
    rows, cols = rows[order], cols[order]
    scale = np.where(rows == cols, 1.0, math.sqrt(2.0))
    return rows * s + cols, scale


@dataclass(frozen=True)
class ConicProblem:
    """``minimize qᵀx`` subject to ``b − A x`` in ``cones`` (Clarabel's form), and its sizes."""
    q: np.ndarray
    A: sp.csc_matrix
    b: np.ndarray
    psd_sizes: tuple[int, ...]
    linear_rows: int
    build_time: float
    equality_rows: int = 0  # the first rows of A: b − A x = 0 (Clarabel's zero cone)

    @property
    def rows(self) -> int:
        return self.A.shape[0]


def build(nv: int, blocks: Sequence[tuple[sp.spmatrix, np.ndarray, int]], objective: np.ndarray | None = None,
          K: sp.spmatrix | None = None, h: np.ndarray | None = None, *,
          Aeq: sp.spmatrix | np.ndarray | None = None, beq: np.ndarray | None = None) -> ConicProblem:
    """Stack ``G_j x + c_j ⪰ 0`` (each ``G_j`` an ``s_j² × nv`` sparse matrix, ``c_j`` the row-major
    vectorised constant) and ``K x ≤ h`` into Clarabel's ``A x + s = b``.

    Parameters
    ----------
    nv : int
        Number of decision variables.
    blocks : sequence of (G, c, s)
        The symmetric matrix inequalities. Only the upper triangle of each is read: ``G`` and ``c``
        must be symmetric in (r, c), as the builders of :mod:`lmi.theorem1` make them.
    objective : array of nv, optional
        ``q`` of the linear objective (zero: a feasibility problem).
    K, h : sparse matrix and array, optional
        Linear inequalities ``K x ≤ h``.
    Aeq, beq : matrix and array, optional
        Linear equalities ``Aeq x = beq``.

    Returns
    -------
    ConicProblem
    """
    t0 = time.perf_counter()
    As, bs, sizes = [], [], []
    eq = 0
    if Aeq is not None:
        As.append(sp.csr_matrix(Aeq))
        bs.append(np.asarray(beq, float))
        eq = As[0].shape[0]
    for G, c, s in blocks:
        idx, scale = _triangle(s)
        G = sp.csr_matrix(G)
        As.append(-sp.diags(scale) @ G[idx])
        bs.append(scale * np.asarray(c, float)[idx])
        sizes.append(int(s))
    lin = 0
    if K is not None:
        As.append(sp.csr_matrix(K))
        bs.append(np.asarray(h, float))
        lin = K.shape[0]
    A = sp.vstack(As, format="csc") if As else sp.csc_matrix((0, nv))
    b = np.concatenate(bs) if bs else np.zeros(0)
    q = np.zeros(nv) if objective is None else np.asarray(objective, float)
    return ConicProblem(q, A, b, tuple(sizes), lin, time.perf_counter() - t0, eq)


@dataclass(frozen=True)
class ConicResult:
    x: np.ndarray | None
    status: str
    iterations: int
    setup_time: float
    solve_time: float


def solve(prob: ConicProblem, *, max_iter: int = 200, verbose: bool = False,
          settings: dict | None = None) -> ConicResult:
    """Solve with Clarabel's native API (single-threaded, so the path does not depend on the machine's
    core count). The numerical result still depends on the BLAS kernel in its last digits: the design
    stage replaces it by the analytic centre (:mod:`lmi.center`). ``settings``: further Clarabel
    settings by name (``DefaultSettings`` attributes)."""
    import clarabel

    t0 = time.perf_counter()
    opts = clarabel.DefaultSettings()
    opts.verbose = verbose
    opts.max_iter = max_iter
    opts.max_threads = 1
    for key, value in (settings or {}).items():
        if not hasattr(opts, key):
            raise ValueError(f"Clarabel has no setting {key!r}")
        setattr(opts, key, value)
    cones = [clarabel.ZeroConeT(prob.equality_rows)] if prob.equality_rows else []
    cones += [clarabel.PSDTriangleConeT(s) for s in prob.psd_sizes]
    if prob.linear_rows:
        cones.append(clarabel.NonnegativeConeT(prob.linear_rows))
    nv = prob.A.shape[1]
    solver = clarabel.DefaultSolver(sp.csc_matrix((nv, nv)), prob.q, prob.A, prob.b, cones, opts)
    t1 = time.perf_counter()
    sol = solver.solve()
    t2 = time.perf_counter()
    status = STATUS.get(str(sol.status), str(sol.status))
    x = np.asarray(sol.x, float) if status in ("optimal", "optimal_inaccurate") else None
    return ConicResult(x, status, int(sol.iterations), t1 - t0, t2 - t1)
