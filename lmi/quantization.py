"""A bound on what the encoder's rounding does, for the frozen implemented loops of the set.

The encoder rounds each measured angle to its count: the controller sees ``q + n`` with
``|n_j| ≤ Δ/2`` (Δ = 2π/counts rad), an error that is bounded, not random. For one frozen loop
``ξ_{k+1} = 𝒜_cl ξ_k + 𝒩 n_k`` (:mod:`lmi.implemented`; 𝒩 carries the rounding into the difference, the
filter, the integral and the command), the largest |output| that *any* such sequence can cause is
the ℓ1 norm of the output's impulse response from n, times Δ/2 (exact for a linear time-invariant
loop). :func:`rounding_bound` computes it for two outputs, the angle error e_q (rad) and the command
rate (u_k − u_{k−1})/dt (N·m/s), per joint, worst over every frozen loop of the set (plants ×
filter ends × vertex pairs, one delay at a time):

* the response is summed over the first ``K`` samples, and the rest is bounded from ‖𝒜_cl^K‖_F < 1:
  ``Σ_{k ≥ K} |c 𝒜^k 𝒩|₁ ≤ √m ‖c‖₂ ‖𝒩‖_F · K · max_{r<K} ‖𝒜^r‖_F · a / (1 − a)``, a = ‖𝒜^K‖_F
  (m noise inputs), so the bound is an upper bound whatever K, and tight once the loop has decayed;
* it is a bound for the frozen loops (the same sense as the set certificate: the time-varying blend
  and saturation are outside it), in floating point (not interval arithmetic), on top of the error
  the disturbance and the tracking cause (the loop is linear: the effects add).

Measured values sit beside it in the report: the bound is a worst case over all rounding sequences,
the measured error comes from the one the trajectory produces.
"""
from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np

from .implemented import has_integral, largest_radius_pairs, loop_matrices, measurement_noise_input
from .set_certificate import plant_sets, set_chains

HORIZON = 4000      # samples summed exactly before the tail bound (4 s at 1 kHz)
LOOP_LIMIT = 4000    # frozen loops of the set above which the bound is computed at the pairs of largest radius only
PAIRS_KEPT = 32      # those pairs
ROUND_UP = 1e-9     # relative: room for the floating-point rounding of the sums (thousands of terms)


def _l1_bounds(Acl: np.ndarray, Nn: np.ndarray, C: np.ndarray, D0: np.ndarray, D1: np.ndarray,
               horizon: int) -> np.ndarray:
    """Per output row, an upper bound of the ℓ1 norm of the impulse response ``y_0 = D0``, ``y_1 = D1``,
    ``y_k = C 𝒜^{k−2} 𝒩`` (k ≥ 2), for a stack of loops: shape (loops, outputs)."""
    m = Nn.shape[2]
    total = np.abs(D0).sum(axis=2) + np.abs(D1).sum(axis=2)
    X = Nn.copy()                                          # 𝒜^r 𝒩
    P = np.broadcast_to(np.eye(Acl.shape[1]), Acl.shape).copy()   # 𝒜^r
    peak = np.linalg.norm(P, axis=(1, 2))                  # max over r of ‖𝒜^r‖_F
    for _ in range(horizon):
        total += np.abs(C @ X).sum(axis=2)
        X = Acl @ X
        P = Acl @ P
        peak = np.maximum(peak, np.linalg.norm(P, axis=(1, 2)))
    a = np.linalg.norm(P, axis=(1, 2))                     # ‖𝒜^K‖_F
    if np.any(a >= 1.0):
        return np.full(total.shape, math.inf)
    # Σ_{r ≥ K} |c 𝒜^r 𝒩|₁ ≤ √m ‖c‖₂ Σ_{r ≥ K} ‖𝒜^r‖_F ‖𝒩‖_F, and ‖𝒜^{qK + s}‖ ≤ a^q · peak
    tail = (math.sqrt(m) * np.linalg.norm(C, axis=2) * np.linalg.norm(Nn, axis=(1, 2))[:, None]
            * (horizon * peak * a / (1.0 - a))[:, None])
    return total + tail


def rounding_bound(ar: Mapping[str, Any], record: Mapping[str, Any] | None, sensing: Mapping[str, Any], gains,
                   counts: int, *, polytope: bool, horizon: int = HORIZON) -> dict:
    """The worst |e_q| and |command rate| per joint that a rounding error ``|n_j| ≤ π/counts`` can cause,
    over the frozen implemented loops of the set (see the module docstring).

    Parameters
    ----------
    ar : mapping
        The lmi stage's nominal arrays (``A``, ``E_lmi``, ``B``, ``D``).
    record : mapping or None
        model.json's ``uncertainty`` (None: the nominal plant on the implemented loop).
    sensing : mapping
        The implemented loop's chain (with ``dt``).
    gains : array_like
        ``F[i][k]`` (n×2n, or n×3n with integral action).
    counts : int
        Counts per revolution of the encoder (the coarsest of the set).
    polytope : bool
        The E vertices are modelgen's polytope's.
    horizon : int
        Samples summed before the tail bound.

    Returns
    -------
    dict
        ``{"counts", "step", "per_delay": {delay: {"e_q", "torque_rate"}}, "e_q", "torque_rate",
        "covers"}``, rad and N·m/s per joint, the worst over the delays at the top level.
    """
    F = np.asarray(gains, float)
    B, D = np.asarray(ar["B"], float), np.asarray(ar["D"], float)
    N, n = B.shape
    integral = has_integral(F, n)
    A_sets, E_sets = plant_sets(ar, record, polytope)
    half = math.pi / counts
    per: dict[str, dict] = {}
    chain_sets = set_chains(sensing, record or {})
    nA, nE = len(A_sets[0]), len(E_sets[0])
    every = len(A_sets) * sum(len(c) for c in chain_sets.values()) * nA * nE
    pairs = (None if every <= LOOP_LIMIT else
             largest_radius_pairs(A_sets[0], E_sets[0], B, D, F, [c for cs in chain_sets.values() for c in cs], PAIRS_KEPT))
    for delay, chains in chain_sets.items():
        Acls, Nns, Cs, D0s, D1s = [], [], [], [], []
        for A_v, E_v in zip(A_sets, E_sets):
            for chain in chains:
                J, Hn = measurement_noise_input(chain, N, n, integral)
                for i, k in (pairs if pairs is not None else [(i, k) for i in range(nA) for k in range(nE)]):
                    Acal, Bcal, _, H = loop_matrices(A_v[i], E_v[k], B, D, chain, integral)
                    K = F if F.ndim == 2 else F[i][k]
                    Acl = Acal - Bcal @ K @ H
                    Nn = J - Bcal @ K @ Hn
                    Cq = np.zeros((n, Acl.shape[0]))
                    Cq[:, :n] = np.eye(n)
                    # e_q: y_0 = 0, y_k = Cq 𝒜^{k−1} 𝒩. The command u_k = −K H ξ_k − K Hn n_k has
                    # h_u[0] = −K Hn, h_u[k] = −K H 𝒜^{k−1} 𝒩, and its rate (h_u[k] − h_u[k−1]) / dt
                    KH, KHn = K @ H, K @ Hn
                    Cs.append(np.vstack([Cq @ Acl, -KH @ (Acl - np.eye(Acl.shape[0])) / chain.dt]))
                    D0s.append(np.vstack([np.zeros((n, n)), -KHn / chain.dt]))
                    D1s.append(np.vstack([Cq @ Nn, (KHn - KH @ Nn) / chain.dt]))
                    Acls.append(Acl)
                    Nns.append(Nn)
        # rounded up by ROUND_UP: the sums run in floating point, and the bound must stay an upper one
        b = _l1_bounds(np.array(Acls), np.array(Nns), np.array(Cs), np.array(D0s), np.array(D1s), horizon) * half \
            * (1.0 + ROUND_UP)
        worst = b.max(axis=0)
        per[str(delay)] = {"e_q": worst[:n].tolist(), "torque_rate": worst[n:].tolist(), "loops": len(Acls)}
    top = {key: np.max([v[key] for v in per.values()], axis=0).tolist() for key in ("e_q", "torque_rate")}
    which = ("every frozen implemented loop of the set (plants, filter ends, vertex pairs, each delay)" if pairs is None
             else f"the frozen implemented loops of the set (plants, filter ends, each delay) at the {len(pairs)} of "
                  f"{nA * nE} vertex pairs of largest spectral radius (the set has {every} loops, more than "
                  f"{LOOP_LIMIT}): NOT a bound over every loop")
    out = {"counts": int(counts), "step": 2.0 * half, "per_delay": per, **top, "horizon": horizon,
           "covers": ("every rounding sequence |n_j| <= pi/counts on the measured angles, through " + which
                      + ": the worst |e_q| and |command rate| it adds, per joint (l1 norm of the impulse response, "
                        "summed over the horizon with a bounded tail); not the time-varying blend, not saturation")}
    if pairs is not None:
        out["pairs"] = [list(p) for p in pairs]
    return out
