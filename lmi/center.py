"""The design as a unique point: the central point of the LMIs, computed by Newton's method in numpy.

Input: the LMIs ``F_j(x) = G_j x + c_j ≻ 0`` (symmetric, stored row-major as ``s_j²`` rows), linear
bounds ``b − A x > 0`` and a linear objective ``cᵀx`` (γ = ζ², or nothing). Output: the minimiser of

    t·cᵀx + φ(x),     φ(x) = −Σ_j log det F_j(x) − Σ_i log (b − A x)_i,

the *central point* at ``t`` (the analytic centre when there is no objective). φ is strictly convex
where the LMIs' coefficient map is injective, so the minimiser is unique, and a damped Newton method
reaches it to round-off from any strictly feasible start: the result depends on the problem data only,
not on the path an interior-point solver took or on the BLAS kernel that computed its steps. The path
parameter follows the fixed grid ``t = 10^(k/2)`` until ``ν/t ≤ gap·cᵀx`` (ν = the barrier parameter,
Σ s_j plus the number of linear bounds), so the point carries the duality bound
``cᵀx − ν/t ≤ optimum ≤ cᵀx``.

Contract: :func:`central_point` raises :class:`CenteringError` when no strictly feasible point is found
or Newton does not converge; it never returns a point outside the LMIs.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp


class CenteringError(RuntimeError):
    """No strictly feasible point, or Newton's method did not converge."""


NEWTON_MAX = 200          # damped Newton steps per centring
DECREMENT_TOL = 1e-20     # stop when the Newton decrement λ² is below this (or stops decreasing)
QUADRATIC = 1e-2         # Newton decrement λ² below which pure Newton steps converge quadratically
T_STEP = math.sqrt(10.0)  # the path parameter grid: t = T_STEP^k, k integer


@dataclass(frozen=True)
class Barrier:
    """The strict LMIs ``G_j x + c_j ≻ 0`` and linear bounds ``b − A x > 0`` over ``nv`` variables.

    LMIs of the same size are stacked (``G``: (count, s·s, k) over the local columns ``cols``: (count, k),
    zero-padded), so that one Newton step is a handful of batched numpy calls.
    """

    nv: int
    groups: tuple            # (s, G, c, cols) per LMI size
    A: sp.csr_matrix | None  # linear bounds, or None
    b: np.ndarray | None

    @property
    def nu(self) -> float:
        """Barrier parameter: Σ s_j + number of linear bounds (the central path's gap is ≤ ν/t)."""
        return float(sum(s * len(G) for s, G, _, _ in self.groups) + (0 if self.b is None else len(self.b)))

    @staticmethod
    def build(nv: int, blocks, A: sp.spmatrix | None = None, b: np.ndarray | None = None) -> "Barrier":
        """From ``(G, c, s)`` triples (``G`` sparse s²×nv, ``c`` length s²) and optional ``b − A x > 0``."""
        by_size: dict[int, list] = {}
        for G, c, s in blocks:
            G = sp.csc_matrix(G)
            cols = np.flatnonzero(np.diff(G.indptr))
            by_size.setdefault(s, []).append((np.asarray(G[:, cols].todense()), np.asarray(c, float), cols))
        groups = []
        for s in sorted(by_size):
            items = by_size[s]
            k = max(len(cols) for _, _, cols in items)
            Gs = np.zeros((len(items), s * s, k))
            Cs = np.zeros((len(items), s * s))
            Cols = np.zeros((len(items), k), dtype=np.int64)
            for j, (Gd, c, cols) in enumerate(items):
                Gs[j, :, :len(cols)] = Gd
                Cs[j] = c
                Cols[j, :len(cols)] = cols
            groups.append((s, Gs, Cs, Cols))
        return Barrier(nv, tuple(groups), None if A is None else sp.csr_matrix(A),
                       None if b is None else np.asarray(b, float))

    def with_slack(self) -> "Barrier":
        """The phase-1 problem over ``(x, s)``: ``F_j(x) + s I ≻ 0``, ``b − A x + s > 0`` and ``s > −1``."""
        nv = self.nv + 1
        groups = []
        for s, G, C, cols in self.groups:
            I = np.eye(s).reshape(-1)
            G1 = np.concatenate([G, np.broadcast_to(I[None, :, None], (len(G), s * s, 1))], axis=2)
            cols1 = np.concatenate([cols, np.full((len(G), 1), self.nv)], axis=1)
            groups.append((s, G1, C, cols1))
        rows = [sp.hstack([self.A, -np.ones((self.A.shape[0], 1))])] if self.A is not None else []
        rows.append(sp.csr_matrix(([-1.0], ([0], [self.nv])), shape=(1, nv)))
        A = sp.vstack(rows).tocsr()
        b = np.concatenate([self.b if self.b is not None else np.zeros(0), [1.0]])
        return Barrier(nv, tuple(groups), A, b)

    # -----------------------------------------------------------------------------------------------
    def _factors(self, x: np.ndarray):
        """Cholesky factors of every F_j(x) and the linear slacks, or None when x is not strictly inside."""
        out = []
        for s, G, C, cols in self.groups:
            F = (np.einsum("jrk,jk->jr", G, x[cols]) + C).reshape(-1, s, s)
            try:
                L = np.linalg.cholesky((F + F.transpose(0, 2, 1)) / 2)
            except np.linalg.LinAlgError:
                return None
            out.append(L)
        r = None
        if self.A is not None:
            r = self.b - self.A @ x
            if not np.all(r > 0):
                return None
        return out, r

    def value(self, x: np.ndarray) -> float:
        """φ(x), or +inf outside."""
        fac = self._factors(x)
        if fac is None:
            return math.inf
        Ls, r = fac
        v = -2.0 * sum(float(np.sum(np.log(np.diagonal(L, axis1=1, axis2=2)))) for L in Ls)
        if r is not None:
            v -= float(np.sum(np.log(r)))
        return v

    def derivatives(self, x: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        """φ, ∇φ and ∇²φ at a strictly feasible x (CenteringError otherwise)."""
        fac = self._factors(x)
        if fac is None:
            raise CenteringError("the point is not strictly inside the LMIs")
        Ls, r = fac
        g = np.zeros(self.nv)
        H = np.zeros((self.nv, self.nv))
        v = 0.0
        for (s, G, C, cols), L in zip(self.groups, Ls):
            v -= 2.0 * float(np.sum(np.log(np.diagonal(L, axis1=1, axis2=2))))
            cnt, k = len(G), G.shape[2]
            Li = np.linalg.inv(L)                                    # (cnt, s, s), lower triangular
            T1 = Li @ G.reshape(cnt, s, s * k)                       # [a, (b, v)] = (L⁻¹G_v)[a, b]
            T2 = T1.reshape(cnt, s, s, k).transpose(0, 2, 1, 3).reshape(cnt, s, s * k)
            Gh = (Li @ T2).reshape(cnt, s, s, k)                     # L⁻¹ G_v L⁻ᵀ (G_v symmetric)
            Q = Gh.transpose(0, 3, 1, 2).reshape(cnt, k, s * s)
            tr = np.einsum("jaav->jv", Gh)                           # tr(F⁻¹ G_v)
            g -= np.bincount(cols.ravel(), weights=tr.ravel(), minlength=self.nv)
            Hj = Q @ Q.transpose(0, 2, 1)                            # tr(F⁻¹G_v F⁻¹G_w)
            idx = (cols[:, :, None] * self.nv + cols[:, None, :]).ravel()
            H += np.bincount(idx, weights=Hj.ravel(), minlength=self.nv * self.nv).reshape(self.nv, self.nv)
        if r is not None:
            v -= float(np.sum(np.log(r)))
            Ar = self.A.multiply(1.0 / r[:, None]).tocsr()
            g += np.asarray(Ar.sum(axis=0)).ravel()
            H += (Ar.T @ Ar).toarray()
        return v, g, H


def _newton_step(H: np.ndarray, grad: np.ndarray, damping: float = 0.0) -> np.ndarray:
    """Solve ``(H + damping·diag H) Δ = −grad`` with a symmetric diagonal scaling (H spans many orders
    of magnitude); the damping is only used when a plain Newton step fails its line search."""
    d = 1.0 / np.sqrt(np.maximum(np.diag(H), np.finfo(float).tiny))
    Hs = H * d[:, None] * d[None, :] + damping * np.eye(len(H))
    try:
        Lc = np.linalg.cholesky(Hs)
        y = np.linalg.solve(Lc.T, np.linalg.solve(Lc, -grad * d))
    except np.linalg.LinAlgError:
        y = np.linalg.lstsq(Hs, -grad * d, rcond=None)[0]
    return y * d


def center(bar: Barrier, x: np.ndarray, c: np.ndarray | None, t: float,
           stop=None, max_steps: int = NEWTON_MAX) -> tuple[np.ndarray, int]:
    """Minimise ``t·cᵀx + φ(x)`` from the strictly feasible ``x`` by damped Newton with backtracking.

    Returns the minimiser (to round-off) and the number of steps. ``stop(x)`` may end the
    minimisation early (phase 1: as soon as the slack is negative).
    """
    cc = np.zeros(bar.nv) if c is None else np.asarray(c, float)
    x = np.array(x, float)
    last = math.inf
    for it in range(1, max_steps + 1):
        v, g, H = bar.derivatives(x)
        grad = t * cc + g
        dx = _newton_step(H, grad)
        lam2 = float(-grad @ dx)
        if not math.isfinite(lam2):
            raise CenteringError("the Newton step is not finite (the barrier Hessian is singular: "
                                 "some direction is unconstrained)")
        if lam2 <= DECREMENT_TOL or (lam2 < 1e-9 and lam2 >= last):
            return x, it
        last = lam2
        f0 = t * float(cc @ x) + v
        xn = None
        for damping in (0.0, 1e-8, 1e-6, 1e-4, 1e-2, 1.0):
            if damping:
                dx = _newton_step(H, grad, damping)
            step = 1.0
            while step >= 1e-10:
                cand = x + step * dx
                fn = bar.value(cand)
                if math.isfinite(fn) and (lam2 < QUADRATIC and not damping or
                                          t * float(cc @ cand) + fn <= f0 + 0.25 * step * float(grad @ dx)):
                    xn = cand  # inside the region of quadratic convergence a feasible full step is taken
                    break
                step *= 0.5
            if xn is not None:
                break
        if xn is None:
            raise CenteringError(f"the line search failed (Newton decrement {lam2:.3g})")
        x = xn
        if stop is not None and stop(x):
            return x, it
    if stop is not None:
        return x, max_steps
    raise CenteringError(f"Newton's method did not converge in {max_steps} steps (decrement {last:.3g})")


def strictly_feasible(bar: Barrier, x0: np.ndarray) -> tuple[np.ndarray, int]:
    """A point strictly inside every LMI and bound, from any start ``x0`` (phase 1 with a slack ``s``:
    minimise s subject to ``F_j(x) + sI ≻ 0``; done as soon as ``s < 0``)."""
    if bar._factors(np.asarray(x0, float)) is not None:
        return np.asarray(x0, float), 0
    ph = bar.with_slack()
    lam = []
    for s, G, C, cols in bar.groups:
        F = (np.einsum("jrk,jk->jr", G, x0[cols]) + C).reshape(-1, s, s)
        lam.append(float(np.min(np.linalg.eigvalsh((F + F.transpose(0, 2, 1)) / 2))))
    if bar.A is not None:
        lam.append(float(np.min(bar.b - bar.A @ x0)))
    s0 = max(-min(lam), 0.0) * 2 + 1e-3
    z = np.concatenate([x0, [s0]])
    cs = np.zeros(ph.nv)
    cs[-1] = 1.0
    steps = 0
    t = ph.nu / s0
    for _ in range(40):
        z, k = center(ph, z, cs, t, stop=lambda zz: zz[-1] < 0, max_steps=30)
        steps += k
        if z[-1] < 0:
            x = z[:-1]
            if bar._factors(x) is not None:
                return x, steps
        t *= 10.0
    raise CenteringError(f"no strictly feasible point (the smallest slack reached is {z[-1]:.3g})")


@dataclass(frozen=True)
class CentralPoint:
    x: np.ndarray
    t: float            # 0 for the analytic centre
    objective: float    # cᵀx
    lower_bound: float  # cᵀx − ν/t: the optimum is at least this (−inf for the analytic centre)
    newton_steps: int
    centrings: int


def central_point(bar: Barrier, x0: np.ndarray, c: np.ndarray | None, gap: float, *,
                  max_steps: int = NEWTON_MAX) -> CentralPoint:
    """The central point on the grid ``t = T_STEP^k`` with ``ν/t ≤ gap·cᵀx`` (relative suboptimality of
    the objective at most ``gap``, which must be positive), or the analytic centre when ``c`` is None.
    ``x0`` is any start; the result does not depend on it (to round-off). ``max_steps``: Newton steps
    per centring before CenteringError (a start near the boundary can need more than the default)."""
    x, steps = strictly_feasible(bar, np.asarray(x0, float))
    if c is None:
        x, k = center(bar, x, None, 0.0, max_steps=max_steps)
        return CentralPoint(x, 0.0, 0.0, -math.inf, steps + k, 1)
    c = np.asarray(c, float)
    nu = bar.nu
    obj = float(c @ x)
    if not obj > 0:
        raise CenteringError(f"the objective must be positive on the feasible set (it is {obj:.3g})")
    # the design is the central point at the smallest grid index k with ν/t_k ≤ gap·cᵀx(t_k); start
    # at the index the start point predicts and walk down or up to it (only the final t matters)
    kk = math.ceil(math.log(nu / (gap * obj)) / math.log(T_STEP))
    centrings = 0
    seen: dict[int, tuple] = {}

    def at(k: int):
        nonlocal x, steps, centrings
        if k not in seen:
            x, n_it = center(bar, x, c, T_STEP ** k, max_steps=max_steps)
            steps += n_it
            centrings += 1
            if centrings > 80:
                raise CenteringError("the central path did not reach the requested gap")
            seen[k] = (x, float(c @ x))
        return seen[k]

    def ok(k: int) -> bool:
        return nu / T_STEP ** k <= gap * at(k)[1]

    while not ok(kk):
        kk += 1
    while ok(kk - 1):
        kk -= 1
    xk, objk = seen[kk]
    t = T_STEP ** kk
    return CentralPoint(xk, t, objk, objk - nu / t, steps, centrings)
