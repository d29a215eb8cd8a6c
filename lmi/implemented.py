"""The loop as implemented, frozen at a vertex: ZOH plant, measurement chain and computation delay as one
discrete-time linear system.

Input: a frozen vertex plant ``E ẋ = A x + B u + D w`` (error coordinates), the sample period and the
chain (velocity by difference or exact, the first-order filter's pole ``a``, 0 or 1 period of delay),
and gains ``F`` (n×2n) acting on the *measured* error ``[e_q; ê_v]``. Output: the matrices of

    ξ_{k+1} = (𝒜 − ℬ F H) ξ_k + 𝒢 w_k,
    ξ_k = [e_k; e_q,k−1 (difference); ê_v,k−1 (filter); w_k−1 (low-pass); z_k (integral action); u_k (delay)],

where ``H ξ_k`` is what the controller measures and ``u_k`` the torque applied during period k. The
chain's filter (the robot's: its cutoff may be uncertain) gives ê_v; the controller's own first-order
low-pass (``[design].velocity_lowpass_hz``, pole ``a_c``) then gives ``w_k = a_c w_k−1 + (1 − a_c) ê_v,k``,
and it is w that the gains see in place of ê_v. With
integral action (``integral=True``: gains n×3n, ``F = [F_q, F_v, K]``) the controller also holds
``z_{k+1} = z_k + dt e_q,k``, the integral of the measured angle error (rad·s), and ``H ξ_k =
[e_q,k; ê_v,k; z_k]``; the anti-windup of the C code (hold z while the command saturates) acts only
outside this linear loop.
Encoder quantization and measurement noise are not in it (they act as bounded disturbances). A frozen
loop whose spectral radius exceeds 1 grows at that vertex; with a common Lyapunov matrix every frozen
loop would be stable, so a radius above 1 at a vertex rules out a vertex certificate of those gains.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

from tsfuzzy.sensing import filter_pole

from .sampled import zoh


@dataclass(frozen=True)
class Chain:
    """What the controller measures and when its command acts (report.json's ``scenario.sensing``)."""

    dt: float              # s
    difference: bool       # velocity from the measured angles (else the true velocity)
    pole: float            # a = exp(−2π f dt) of the velocity filter, 0 = none
    delay: int             # periods between the sample and the command acting: 0 or 1
    lowpass: float = 0.0   # a_c = exp(−2π f_c dt) of the controller's own low-pass on ê_v, 0 = none

    @staticmethod
    def of(sensing: Mapping | None, dt: float) -> "Chain":
        s = sensing or {}
        return Chain(dt=float(dt), difference=s.get("velocity") == "difference",
                     pole=filter_pole(s.get("velocity_filter_hz") or 0.0, dt), delay=int(s.get("delay_steps") or 0),
                     lowpass=filter_pole(s.get("velocity_lowpass_hz") or 0.0, dt))

    @property
    def ideal(self) -> bool:
        return not self.difference and not self.pole and not self.delay and not self.lowpass


def layout(chain: Chain, N: int, n: int, integral: bool = False) -> tuple[dict[str, slice], int]:
    """``({block: slice}, size)`` of the loop state ξ (see the module docstring): blocks ``e`` (N),
    ``q_prev``, ``v_prev``, ``w_prev``, ``z``, ``u`` (n each) where the chain and ``integral`` have them, in
    that order (the delayed command last)."""
    blocks = ["e"] + (["q_prev"] if chain.difference else []) + (["v_prev"] if chain.pole else []) \
        + (["w_prev"] if chain.lowpass else []) + (["z"] if integral else []) + (["u"] if chain.delay else [])
    at, off = {}, 0
    for b in blocks:
        size = N if b == "e" else n
        at[b] = slice(off, off + size)
        off += size
    return at, off


def measurement_noise_input(chain: Chain, N: int, n: int, integral: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """``(J, Hn)`` for an error n_k on the measured angles (the encoder's rounding): ``Hn n_k`` is what it adds
    to the controller's measurement ``H ξ_k`` at the sample, ``J n_k`` what it adds to the next loop state
    (the previous measured angle, the filter state and the integral carry it). The loop driven by it is
    ``ξ_{k+1} = (𝒜 − ℬ F H) ξ_k + (J − ℬ F Hn) n_k``."""
    at, size = layout(chain, N, n, integral)
    a, ac = chain.pole, chain.lowpass
    dv = ((1.0 - a) / chain.dt) * np.eye(n) if chain.difference else np.zeros((n, n))   # in ê_v,k
    dw = (1.0 - ac) * dv                                                                 # in w_k
    Hn = np.vstack([np.eye(n), dw if ac else dv] + ([np.zeros((n, n))] if integral else []))
    J = np.zeros((size, n))
    if chain.difference:
        J[at["q_prev"]] = np.eye(n)
        if a:
            J[at["v_prev"]] = dv
        if ac:
            J[at["w_prev"]] = dw
    if integral:
        J[at["z"]] = chain.dt * np.eye(n)
    return J, Hn


def loop_gains(F, K) -> np.ndarray:
    """The gains of the implemented loop: ``F[i][k]`` (n×2n), with integral action ``[F_ik, K_ik]`` (n×3n;
    ``K`` None: none)."""
    F = np.asarray(F, float)
    return F if K is None else np.concatenate([F, np.asarray(K, float)], axis=-1)


def has_integral(F, n: int) -> bool:
    """Whether gains of this shape act on ``[e_q; ê_v; z]`` (n×3n) rather than ``[e_q; ê_v]`` (n×2n)."""
    cols = np.shape(F)[-1]
    if cols not in (2 * n, 3 * n):
        raise ValueError(f"gains must have 2n = {2 * n} or 3n = {3 * n} columns, got {cols}")
    return cols == 3 * n


def loop_matrices(A, E, B, D, chain: Chain, integral: bool = False):
    """``(𝒜, ℬ, 𝒢, H)`` of the frozen implemented loop (see the module docstring); with ``integral``
    the loop holds the integral of the measured angle error and H measures it too. ``A`` and ``E`` may
    be stacks ``(..., N, N)`` (one loop per frozen plant, vectorised): 𝒜 and 𝒢 then carry the same
    leading axes (ℬ too without delay, where it is the plant's Γ); H (the same for every plant) does not."""
    A, E, B, D = (np.asarray(X, float) for X in (A, E, B, D))
    N, n = B.shape
    Phi, Gam = zoh(A, B, E, chain.dt)
    _, Gw = zoh(A, D, E, chain.dt)
    lead = Phi.shape[:-2]
    at, off = layout(chain, N, n, integral)
    Sq = np.zeros((n, off))
    Sq[:, at["e"].start:at["e"].start + n] = np.eye(n)          # e_q,k
    v = np.zeros((n, off))                                       # raw velocity estimate v_k
    if chain.difference:
        v = (Sq - _rows(at["q_prev"], n, off)) / chain.dt
    else:
        v[:, at["e"].start + n:at["e"].stop] = np.eye(n)         # e_dq,k
    a = chain.pole
    ve = a * _rows(at["v_prev"], n, off) + (1.0 - a) * v if a else v   # filtered ê_v,k
    ac = chain.lowpass
    vw = ac * _rows(at["w_prev"], n, off) + (1.0 - ac) * ve if ac else ve   # the controller's low-pass w_k
    H = np.vstack([Sq, vw] + ([_rows(at["z"], n, off)] if integral else []))
    Acal = np.zeros(lead + (off, off))
    Bcal = np.zeros((off, n))
    G = np.zeros(lead + (off, n))
    Acal[..., at["e"], at["e"]] = Phi
    G[..., at["e"], :] = Gw
    if chain.delay:
        Acal[..., at["e"], at["u"]] = Gam     # the torque applied now was computed one period ago
        Bcal[at["u"]] = np.eye(n)             # the new command waits one period
    else:
        Bcal = np.broadcast_to(Bcal, lead + (off, n)).copy()
        Bcal[..., at["e"], :] = Gam
    if chain.difference:
        Acal[..., at["q_prev"], :] = Sq
    if a:
        Acal[..., at["v_prev"], :] = ve
    if ac:
        Acal[..., at["w_prev"], :] = vw
    if integral:
        Acal[..., at["z"], :] = _rows(at["z"], n, off) + chain.dt * Sq   # z_{k+1} = z_k + dt e_q,k
    return Acal, Bcal, G, H


def _rows(sl: slice | None, n: int, width: int) -> np.ndarray:
    out = np.zeros((n, width))
    if sl is not None:
        out[:, sl] = np.eye(n)
    return out


def closed_loop(A, E, B, D, F, chain: Chain) -> np.ndarray:
    """``𝒜 − ℬ F H`` for gains F on the measured error (n×2n, or n×3n with integral action)."""
    F = np.asarray(F, float)
    Acal, Bcal, _, H = loop_matrices(A, E, B, D, chain, has_integral(F, F.shape[0]))
    return Acal - Bcal @ np.asarray(F, float) @ H


def worst_radius(A_vertices: Sequence, E_vertices: Sequence, B, D, gains, chain: Chain) -> tuple[float, list[int]]:
    """The largest spectral radius of the frozen implemented loop over every vertex pair (i, k), and that pair.

    ``gains`` is ``F[i][k]`` (design.json's layout) or one matrix for every pair (n×2n, or n×3n with
    integral action).
    """
    G = np.asarray(gains, float)
    worst, pair = -1.0, [0, 0]
    for i, Ai in enumerate(A_vertices):
        for k, Ek in enumerate(E_vertices):
            F = G if G.ndim == 2 else G[i][k]
            r = float(np.max(np.abs(np.linalg.eigvals(closed_loop(Ai, Ek, B, D, F, chain)))))
            if r > worst:
                worst, pair = r, [i, k]
    return worst, pair


def largest_radius_pairs(A_vertices, E_vertices, B, D, gains, chains: Sequence[Chain], keep: int) -> list[tuple[int, int]]:
    """The ``keep`` vertex pairs (i, k) whose frozen loops on the slowest of ``chains`` (the longest delay,
    the lowest filter cutoff) have the largest spectral radius for ``gains`` (``F[i][k]`` or one matrix;
    n×3n: with integral action), largest first in ties by index; sorted by (i, k)."""
    chain = max(chains, key=lambda c: (c.delay, c.pole, c.lowpass))
    A, G = np.asarray(A_vertices, float), np.asarray(gains, float)
    nA, nE = len(A), len(E_vertices)
    integral = has_integral(G, np.shape(B)[1])
    radius = np.zeros((nA, nE))
    for k in range(nE):
        Acal, Bcal, _, H = loop_matrices(A, E_vertices[k], B, D, chain, integral)
        F = np.broadcast_to(G, (nA,) + G.shape) if G.ndim == 2 else G[:, k]
        radius[:, k] = np.max(np.abs(np.linalg.eigvals(Acal - Bcal @ F @ H)), axis=1)
    top = np.argsort(-radius.ravel(), kind="stable")[:keep]
    return sorted((int(t // nE), int(t % nE)) for t in top)
