"""Theorem 1 of the seed paper as LMIs, one per rule pair (i, k), plus the sampled-loop disk.

Notation (DESIGN.md items 4 and 6): ``N = 2n`` states, ``P = [P1 0; −P3 P4]`` with ``P1 = P1ᵀ``,
``M_ik = F_ik P1``, γ = ζ², and ``C_z = [C_z1 C_z2]`` (p×4n) so that ``C_z P = [C_z1 P1 − C_z2 P3,
C_z2 P4]``. Every LMI below is written as ``L ≺ 0`` and imposed as ``L ⪯ −strictness·I``.

``corrected`` (DESIGN.md item 6; size 2N + n + p, i.e. 7n for the default C_z)::

    ⎡ −P3 − P3ᵀ + 2αP1              ⋆                  ⋆      ⋆  ⎤
    ⎢ A_iP1 − BM_ik + E_kP3 + P4ᵀ   −E_kP4 − (E_kP4)ᵀ  ⋆      ⋆  ⎥
    ⎢ 0                             Dᵀ                 −γI    ⋆  ⎥
    ⎣ C_z1P1 − C_z2P3               C_z2P4             0      −I ⎦

``as_printed`` (eq. 29 exactly as printed; size 10n): block rows ``[Ξ ⋆ …]``, ``[Φ Π ⋆ …]``,
``[Dᵀ 0 −γI …]`` (Dᵀ under the *first* block column), ``[0 0 0 −γI …]`` (coupled to nothing),
``[P1 0 0 0 −I …]`` and ``[0 P4 0 0 0 −I]``.

``zoh_disk`` (the gain shaping, docs/lmi.md; size 2N): with ``(Ad, Bd)`` the zero-order-hold
discretisation at ``dt`` of the frozen vertex plant ``ẋ = E_k⁻¹A_i x + E_k⁻¹B u``::

    ⎡ −ρP1                ⋆    ⎤
    ⎣ (Ad P1 − Bd M_ik)ᵀ  −ρP1 ⎦  ≺ 0   ⇔   Φ P1 Φᵀ ≺ ρ² P1  with  Φ = Ad − Bd F_ik,

so the spectral radius of the sampled vertex loop is below ρ (P1 is a common Lyapunov matrix).

``sampled_hinf`` (``[design].sampled_hinf``; size 2N + n + p): the discrete bounded-real lemma for the
ZOH-sampled frozen vertex loop, with the *same* ``P1``, ``M_ik`` and γ as the Theorem 1 LMI, and
``r = √dt``::

    ⎡ −P1                   ⋆        ⋆     ⋆  ⎤
    ⎢ (Ad P1 − Bd M_ik)ᵀ    −P1      ⋆     ⋆  ⎥  ≺ 0
    ⎢ Bwᵀ / r               0        −γI   ⋆  ⎥
    ⎣ 0                     r C_z1P1 0     −I ⎦

Derivation. Sampled at ``t_k = k·dt`` with u and w held (ZOH) over each period, the frozen vertex loop is
``e_{k+1} = Φ e_k + Bw w_k``, ``p_k = C_z1 e_k`` with ``Φ = Ad − Bd F_ik`` and ``Bw`` the ZOH input
matrix of the disturbance (``∫₀^dt e^{E_k⁻¹A_i s} ds E_k⁻¹D``; equal to ``Bd`` here because D = B).
Take ``V(e) = eᵀXe`` with ``X = P1⁻¹``, the storage of the continuous certificate
(``V = e*ᵀE*P⁻¹e*``, whose dissipation ``V̇ + |p|² − γ|w|²`` is *per unit time*). Its sampled
counterpart, per step of length dt, is

    V(e_{k+1}) − V(e_k) + dt (|p_k|² − γ |w_k|²) < 0     for all (e_k, w_k) ≠ 0,
    i.e.  [Φ Bw]ᵀ X [Φ Bw] + diag(−X + dt C_z1ᵀC_z1, −dt γ I) ≺ 0.

Congruence with ``diag(I, I/r)`` on (e, w) turns ``Bw`` into ``Bw/r`` and ``−dtγ`` into ``−γ``; the Schur
complements of ``X⁻¹ = P1`` (for the quadratic term) and of ``I`` (for ``(r C_z1)ᵀ(r C_z1)``) give
``[[−P1, Φ, Bw/r, 0], [Φᵀ, −X, 0, r C_z1ᵀ], [⋆, 0, −γI, 0], [0, r C_z1, 0, −I]] ≺ 0``, and the congruence
``diag(I, P1, I, I)`` gives the LMI above (``P1 X P1 = P1``, ``Φ P1 = Ad P1 − Bd M_ik``): linear in
P1, M_ik and γ. Its leading 2×2 block is ``Φ P1 Φᵀ ≺ P1``, so it also makes the sampled loop stable.

Scaling of sums versus integrals. Summing from ``e_0 = 0`` gives ``Σ_k dt |p_k|² < γ Σ_k dt |w_k|²``:
the dt is on both sides, so the same γ bounds the plain ``Σ|p_k|²/Σ|w_k|²`` (the ℓ2 gain, or H∞ norm on
the unit circle, that :func:`lmi.sampled.hinf_sweep` measures) *and* the time-weighted sums. For the
held disturbance ``Σ dt |w_k|² = ∫|w|² dt`` exactly, and ``Σ dt |p_k|²`` is the rectangle-rule value of
``∫|p|² dt`` (the inter-sample ripple is not bounded), so ζ is directly comparable with the continuous
``‖C_z e*‖₂/‖w‖₂`` (at z = 1 the sampled and continuous static gains coincide). The dt *does* matter
for the storage: without it (``V⁺ − V + |p|² − γ|w|²``, the textbook form with Bw and C_z1 unscaled)
the storage would have to be ``P1⁻¹/dt``, i.e. a P1 a thousand times smaller than Theorem 1's at 1 ms,
and the shared-P1 problem is infeasible (measured: infeasible even at a fixed ζ = 0.5).

What it proves: the ℓ2 gain < ζ of every frozen ZOH vertex loop, and (P1 common, the LMI affine in
``(Ad P1 − Bd M, Bw)``) of any time-varying convex blend of the *vertex discretisations*; the exact ZOH
of the blended plant is not such a blend (the matrix exponential and E⁻¹ are not affine in the
memberships), so for the blended sampled-data loop this is strong evidence, not a proof.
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
    (must be ≺ 0; derivation in the module docstring)."""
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
    rule_pairs: int
    lmis: int
    lmi_rows: int
    variables: int

    def as_dict(self) -> dict:
        return {"rule_pairs": self.rule_pairs, "lmis": self.lmis, "lmi_rows": self.lmi_rows,
                "variables": self.variables}


def estimate(n_a: int, n_e: int, n: int, p: int, variant: str, shaping: bool, gain_vars: int,
             hinf_sampled: bool = False) -> SizeEstimate:
    """Count rule pairs, LMIs, LMI rows and decision variables before anything is built."""
    N = 2 * n
    pairs = n_a * n_e
    per = lmi_size(variant, n, p) + (2 * N if shaping else 0) + (2 * N + n + p if hinf_sampled else 0)
    lmis = pairs * (1 + int(shaping) + int(hinf_sampled)) + 1
    variables = N * (N + 1) // 2 + 2 * N * N + 1 + gain_vars * n * N
    return SizeEstimate(pairs, lmis, pairs * per + N, variables)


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
