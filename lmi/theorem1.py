"""Theorem 1 of the seed paper as LMIs, one per rule pair (i, k), plus the sampled-loop disk.

Each builder takes one rule pair's vertex matrices (``A_i, E_k, B, D, C_z``, or the ZOH matrices
``Ad, Bd, Bw`` of that frozen vertex loop) and the pair's affine variables from :func:`shared_space`
(``P1`` symmetric, ``P3``, ``P4``, ``M_ik = F_ik P1``, ``γ = ζ²``), and returns the symmetric block
matrix that must be ≺ 0; the caller imposes it as ``⪯ −strictness·I``. Sizes, with ``N = 2n`` and p
performance outputs: ``corrected_lmi`` 2N + n + p, ``as_printed_lmi`` 10n, ``zoh_disk_lmi`` 2N,
``sampled_hinf_lmi`` 2N + n + p; :func:`estimate` counts pairs, rows and variables before anything
is built. Nothing here solves or checks a solution.

The block matrices, the derivation of the sampled H∞ LMI and what it proves: docs/lmi.md, "The LMIs
as built".
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .affine import Aff, Space, bmat, const


def _scaled_identity(g: Aff | float, n: int, m: int) -> Aff:
    if isinstance(g, Aff):
        return Aff(np.eye(n) * g.const[0, 0], np.eye(n)[:, :, None] * g.coef[0, 0, :][None, None, :])
    return const(np.eye(n) * g, m)


def _xi_phi_pi(A, E, B, alpha, P1: Aff, P3: Aff, P4: Aff, M: Aff) -> tuple[Aff, Aff, Aff]:
    """The blocks common to both variants: Ξ = −P3 − P3ᵀ + 2αP1, Φ = A_iP1 − BM_ik + E_kP3 + P4ᵀ and
    Π = −E_kP4 − (E_kP4)ᵀ."""
    Xi = -P3 - P3.T + 2 * alpha * P1
    Phi = A @ P1 - B @ M + E @ P3 + P4.T
    Pi = -(E @ P4) - (E @ P4).T
    return Xi, Phi, Pi


def corrected_lmi(A, E, B, D, Cz, alpha, P1: Aff, P3: Aff, P4: Aff, M: Aff, gamma, m: int) -> Aff:
    """The corrected Theorem 1 block matrix for one rule pair (must be ≺ 0)."""
    N, n = B.shape
    p = Cz.shape[0]
    Cz1, Cz2 = Cz[:, :N], Cz[:, N:]
    Xi, Phi, Pi = _xi_phi_pi(A, E, B, alpha, P1, P3, P4, M)
    Z1 = Cz1 @ P1 - Cz2 @ P3
    Z2 = Cz2 @ P4
    L = bmat([[Xi, Phi.T, np.zeros((N, n)), Z1.T],
              [Phi, Pi, D, Z2.T],
              [np.zeros((n, N)), D.T, -_scaled_identity(gamma, n, m), np.zeros((n, p))],
              [Z1, Z2, np.zeros((p, n)), -np.eye(p)]], m)
    return L.sym()


def as_printed_lmi(A, E, B, D, alpha, P1: Aff, P3: Aff, P4: Aff, M: Aff, gamma, m: int) -> Aff:
    """Eq. 29 exactly as printed, with its errors (must be ≺ 0)."""
    N, n = B.shape
    Xi, Phi, Pi = _xi_phi_pi(A, E, B, alpha, P1, P3, P4, M)
    g = _scaled_identity(gamma, n, m)
    zN, zn, zNn = np.zeros((N, N)), np.zeros((n, n)), np.zeros((N, n))
    L = bmat([[Xi, Phi.T, D, zNn, P1, zN],
              [Phi, Pi, zNn, zNn, zN, P4.T],
              [D.T, zNn.T, -g, zn, zNn.T, zNn.T],
              [zNn.T, zNn.T, zn, -g, zNn.T, zNn.T],
              [P1, zN, zNn, zNn, -np.eye(N), zN],
              [zN, P4, zNn, zNn, zN, -np.eye(N)]], m)
    return L.sym()


def zoh_disk_lmi(Ad, Bd, rho, P1: Aff, M: Aff, m: int) -> Aff:
    """Sampled vertex loop ``Ad − Bd F`` has spectral radius < ρ (must be ≺ 0)."""
    X = Ad @ P1 - Bd @ M
    return bmat([[-rho * P1, X], [X.T, -rho * P1]], m).sym()


def sampled_hinf_lmi(Ad, Bd, Bw, C1, dt: float, P1: Aff, M: Aff, gamma: Aff | float, m: int) -> Aff:
    """Discrete bounded-real LMI of the sampled vertex loop ``(Ad − Bd F, Bw, C1)``: ℓ2 gain < √γ
    (must be ≺ 0; derivation in docs/lmi.md, "The LMIs as built")."""
    N, n = Bw.shape
    p = C1.shape[0]
    r = float(np.sqrt(dt))
    X = Ad @ P1 - Bd @ M
    g = _scaled_identity(gamma, n, m)
    zNn, zNp, znp = np.zeros((N, n)), np.zeros((N, p)), np.zeros((n, p))
    L = bmat([[-P1, X, Bw / r, zNp],
              [X.T, -P1, zNn, r * (P1 @ C1.T)],
              [Bw.T / r, zNn.T, -g, znp],
              [zNp.T, r * (C1 @ P1), znp.T, -np.eye(p)]], m)
    return L.sym()


def lmi_size(variant: str, n: int, p: int) -> int:
    """Rows of one Theorem 1 LMI."""
    return 4 * n + n + p if variant == "corrected" else 10 * n


@dataclass(frozen=True)
class SizeEstimate:
    """What a formulation will cost, counted before anything is built."""
    rule_pairs: int        # all (A corner, E vertex) pairs the certificate checks
    lmis: int              # LMIs built (Theorem 1 for the distinct pairs, plus the per-pair sampled ones)
    lmi_rows: int
    variables: int
    block_sizes: tuple = ()   # (size, count) of the semidefinite blocks

    def cone_work(self) -> float:
        """Σ over blocks of d³, d = s(s+1)/2 the block's triangle: the dense factorisation work of one
        interior-point iteration, which dominates Clarabel's time on these problems."""
        return float(sum(c * (s * (s + 1) / 2) ** 3 for s, c in self.block_sizes))

    def seconds(self) -> float:
        """Order-of-magnitude setup + solve time on the reference machine (2 cores): ``cone_work`` times
        :data:`SECONDS_PER_WORK`, calibrated on three measurements that agree within 30 %: two-link
        analysis (2 blocks of 14 rows, 0.03 s), three-link analysis over the E polytope (36 of 21 rows,
        4 s), three-link full PDC, Theorem 1 only (4,096 of 21 rows, about 630 s)."""
        return self.cone_work() * SECONDS_PER_WORK

    def memory_bytes(self) -> float:
        """Order of magnitude of the solver's memory: :data:`BYTES_PER_TRIANGLE_SQUARED` per squared
        triangle entry (the cones' scaling blocks and their factors), calibrated as ``seconds``
        (three-link full PDC: 3.2 GB)."""
        return float(sum(c * (s * (s + 1) / 2) ** 2 for s, c in self.block_sizes)) * BYTES_PER_TRIANGLE_SQUARED

    def as_dict(self) -> dict:
        return {"rule_pairs": self.rule_pairs, "lmis": self.lmis, "lmi_rows": self.lmi_rows,
                "variables": self.variables,
                "blocks": [{"size": s, "count": c} for s, c in self.block_sizes],
                "estimated_seconds": self.seconds(), "estimated_memory_bytes": self.memory_bytes()}


SECONDS_PER_WORK = 1.2e-8         # s per unit of SizeEstimate.cone_work (see SizeEstimate.seconds)
BYTES_PER_TRIANGLE_SQUARED = 15.0  # bytes per squared triangle entry (see SizeEstimate.memory_bytes)


def estimate(n_a: int, n_e: int, n: int, p: int, variant: str, shaping: bool, gain_vars: int,
             hinf_sampled: bool = False, theorem_pairs: int | None = None) -> SizeEstimate:
    """Count rule pairs, LMIs, LMI rows and decision variables before anything is built.
    ``theorem_pairs`` is the number of distinct Theorem 1 LMIs (all pairs unless analysis mode found
    equal closed loops, :func:`lmi.synthesis.distinct_pairs`); the sampled LMIs are per pair."""
    N = 2 * n
    pairs = n_a * n_e
    tp = pairs if theorem_pairs is None else theorem_pairs
    t_size = lmi_size(variant, n, p)
    blocks = [(N, 1), (t_size, tp)]
    if shaping:
        blocks.append((2 * N, pairs))
    if hinf_sampled:
        blocks.append((2 * N + n + p, pairs))
    blocks = tuple((s, c) for s, c in blocks if c)
    lmis = sum(c for _, c in blocks)
    rows = sum(s * c for s, c in blocks)
    variables = N * (N + 1) // 2 + 2 * N * N + 1 + gain_vars * n * N
    return SizeEstimate(pairs, lmis, rows, variables, blocks)


def shared_space(N: int, n: int, with_gamma: bool, with_M: bool) -> Space:
    """The local variable space of one rule pair: P1, P3, P4, [γ], [M]. Shared blocks come first."""
    s = Space()
    s.sym("P1", N)
    s.full("P3", N, N)
    s.full("P4", N, N)
    if with_gamma:
        s.scalar("gamma")
    if with_M:
        s.full("M", n, N)
    return s
