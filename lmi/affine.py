"""A small affine-matrix algebra: the LMIs are assembled as numeric coefficient arrays.

Each LMI is an affine function ``L(x) = L0 + Σ_j x_j L_j`` of one decision vector ``x``. Building it
with numpy coefficient tensors and handing cvxpy a single ``reshape(G @ x + c)`` per LMI keeps the
cvxpy compile step to a few atoms per rule pair, which is what makes the two-link build take tens of
milliseconds instead of seconds (cvxpy's canonicalisation of many small ``bmat`` blocks dominates
otherwise).

An :class:`Aff` holds ``const`` (r×c) and ``coef`` (r×c×m) over a *local* variable list of length m.

:func:`lmi_block` is the one builder of the block format ``(G, c, s)`` that :func:`lmi.conic.build`
and :meth:`lmi.center.Barrier.build` read, whichever way the coefficients were found: from an
:class:`Aff` (:mod:`lmi.synthesis`), from the inequalities evaluated at unit matrices
(:mod:`lmi.loop_certificate`) or from an affine function evaluated at unit vectors
(:func:`probed_lmi_block`, :mod:`lmi.loop_synthesis`).
"""
from __future__ import annotations

from typing import Callable

import numpy as np
import scipy.sparse as sp


class Aff:
    """Affine matrix expression ``const + coef · x_local``."""

    __slots__ = ("const", "coef")
    __array_ufunc__ = None  # so that ndarray @ Aff defers to Aff.__rmatmul__

    def __init__(self, const: np.ndarray, coef: np.ndarray):
        self.const = const
        self.coef = coef

    @property
    def shape(self) -> tuple[int, int]:
        return self.const.shape

    @property
    def T(self) -> "Aff":
        return Aff(self.const.T, self.coef.transpose(1, 0, 2))

    def __add__(self, other):
        if isinstance(other, Aff):
            return Aff(self.const + other.const, self.coef + other.coef)
        return Aff(self.const + np.asarray(other, dtype=float), self.coef)

    __radd__ = __add__

    def __neg__(self):
        return Aff(-self.const, -self.coef)

    def __sub__(self, other):
        return self + (-other)

    def __rsub__(self, other):
        return (-self) + other

    def __mul__(self, s: float):
        return Aff(self.const * s, self.coef * s)

    __rmul__ = __mul__

    def __matmul__(self, K: np.ndarray):
        K = np.asarray(K, dtype=float)
        return Aff(self.const @ K, np.einsum("ijv,jk->ikv", self.coef, K))

    def __rmatmul__(self, K: np.ndarray):
        K = np.asarray(K, dtype=float)
        return Aff(K @ self.const, np.einsum("ij,jkv->ikv", K, self.coef))

    def sym(self) -> "Aff":
        """``(X + Xᵀ)/2``."""
        return Aff((self.const + self.const.T) / 2, (self.coef + self.coef.transpose(1, 0, 2)) / 2)


def lmi_block(const: np.ndarray, columns) -> tuple[sp.csr_matrix, np.ndarray, int]:
    """The affine matrix inequality ``F(x) = F₀ + Σ_j x_j F_j ⪰ 0`` as a block ``(G, c, s)``.

    Parameters
    ----------
    const : numpy.ndarray
        ``F₀``, the s × s value at ``x = 0``.
    columns : array_like
        ``F_j`` for every variable ``j`` of the block: shape (nv, s, s) or (nv, s·s), row-major
        vectorised.

    Returns
    -------
    tuple
        ``(G, c, s)``: ``G`` the sparse s² × nv matrix whose column j is ``F_j`` vectorised, ``c`` the
        vectorised ``F₀`` and ``s`` the side, so that ``G x + c`` is ``F(x)`` row-major.
    """
    const = np.asarray(const, dtype=float)
    s = const.shape[0]
    G = np.asarray(columns, dtype=float).reshape(-1, s * s).T
    return sp.csr_matrix(G), const.reshape(-1), s


def probed_lmi_block(fn: Callable[[np.ndarray], np.ndarray], nv: int) -> tuple[sp.csr_matrix, np.ndarray, int]:
    """:func:`lmi_block` of ``fn``, an affine function of ``x`` (nv values) with symmetric matrix values,
    from its value at zero and at each unit vector (exact for an affine ``fn`` up to the rounding of
    those differences).

    Parameters
    ----------
    fn : callable
        ``x ↦ F(x)``, affine in ``x``, returning an s × s array.
    nv : int
        The number of variables.

    Returns
    -------
    tuple
        ``(G, c, s)`` as :func:`lmi_block` returns it.
    """
    c = fn(np.zeros(nv))
    return lmi_block(c, [fn(np.eye(nv)[j]) - c for j in range(nv)])


def const(K, m: int) -> Aff:
    K = np.atleast_2d(np.asarray(K, dtype=float))
    return Aff(K, np.zeros(K.shape + (m,)))


def bmat(blocks: list[list], m: int) -> Aff:
    """Block matrix of :class:`Aff` or numeric blocks (``None`` = zeros; sizes taken from the row/column)."""
    rows = [next(b.shape[0] for b in row if b is not None) for row in blocks]
    cols = [next(blocks[r][c].shape[1] for r in range(len(blocks)) if blocks[r][c] is not None)
            for c in range(len(blocks[0]))]
    C = np.zeros((sum(rows), sum(cols)))
    G = np.zeros((sum(rows), sum(cols), m))
    r0 = 0
    for r, row in enumerate(blocks):
        c0 = 0
        for c, b in enumerate(row):
            if b is not None:
                if isinstance(b, Aff):
                    C[r0:r0 + rows[r], c0:c0 + cols[c]] = b.const
                    G[r0:r0 + rows[r], c0:c0 + cols[c]] = b.coef
                else:
                    C[r0:r0 + rows[r], c0:c0 + cols[c]] = b
            c0 += cols[c]
        r0 += rows[r]
    return Aff(C, G)


class Space:
    """Allocates local decision variables; :meth:`sym` / :meth:`full` / :meth:`scalar` return them."""

    def __init__(self):
        self.blocks: list[tuple[str, str, tuple[int, int], int]] = []  # name, kind, shape, offset
        self.size = 0

    def _new(self, name, kind, shape, count):
        self.blocks.append((name, kind, shape, self.size))
        self.size += count
        return self.size - count

    def sym(self, name: str, N: int) -> int:
        return self._new(name, "sym", (N, N), N * (N + 1) // 2)

    def full(self, name: str, r: int, c: int) -> int:
        return self._new(name, "full", (r, c), r * c)

    def scalar(self, name: str) -> int:
        return self._new(name, "scalar", (1, 1), 1)

    def expr(self, name: str) -> Aff:
        """The variable ``name`` as an :class:`Aff` over this space."""
        for bname, kind, (r, c), off in self.blocks:
            if bname == name:
                break
        else:
            raise KeyError(name)
        G = np.zeros((r, c, self.size))
        if kind == "sym":
            j = off
            for a in range(r):
                for b in range(a, r):
                    G[a, b, j] = G[b, a, j] = 1.0
                    j += 1
        else:
            G[:, :, off:off + r * c] = np.eye(r * c).reshape(r, c, r * c)
        return Aff(np.zeros((r, c)), G)

    def value(self, name: str, x: np.ndarray) -> np.ndarray:
        """The numeric value of variable ``name`` from a local solution vector ``x``."""
        e = self.expr(name)
        return e.const + e.coef @ x
