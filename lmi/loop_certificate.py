"""A certificate for the loop as implemented: one Lyapunov matrix for every frozen vertex loop.

For gains ``F_ik`` on the *measured* error and the chain of :mod:`lmi.implemented` (ZOH at dt,
velocity by filtered difference, one period of delay), :func:`certify` looks for one ``P ≻ 0`` with, at
every vertex pair, ``𝒜ᵀP𝒜 ≺ ρ²P`` (decay per sample) and the discrete bounded-real inequality that
bounds the ℓ2 gain from the held torque disturbance w to the angle error by γ. It solves with Clarabel,
then re-proves every inequality with numpy at the rounded numbers it reports. What it proves and what
it does not: ``PROVES`` and ``DOES_NOT_PROVE``, and docs/lmi.md, "The implemented-loop certificate".

Command line: ``python -m lmi.loop_certificate build/<name>/design.json --preset realistic`` certifies the
design's gains (or ``--pd KP,KD``, or ``--scheduled OMEGA,ZETA``: the inertia-scheduled PD
``F_k = M_k [ω² I, 2ζω I]``) for the loop of that ``[scenario.presets]`` table; ``--rho`` sets the decay.
Prints the verdict; exit 0 when it holds, 3 when it does not, 2 for bad input.
"""
from __future__ import annotations

import json
import math
import sys
import time
from typing import Mapping, Sequence

import numpy as np

from tsfuzzy.cli import Parser, run
from tsfuzzy.errors import DesignError, ModelError
from tsfuzzy.sensing import filter_hz

from .affine import lmi_block
from .center import NEWTON_MAX, CenteringError
from .implemented import Chain, has_integral, loop_matrices
from .rounding import ceil_significant, round_matrix

REL_TOL = 1e-9       # least eigenvalue the diagonally normalised inequalities must show
SOLVE_SHRINK = 1e-3  # the solve asks for ρ (1 − this): the proof at ρ then has room for rounding
DIGITS = 9           # significant digits of P as reported (and proved), of each entry's row and column scale
CENTRE_ROOM = 1.1    # the certificate is centred at γ (1 + 10 %), rounded up to 2 digits
# The KKT system of many small cones coupled by every entry of P: faer's supernodal LDLᵀ is about twice
# as fast as QDLDL here, and the numpy proof (not the solver's accuracy) is what certifies
CLARABEL_SETTINGS = {"direct_solve_method": "faer", "iterative_refinement_enable": False}
ACTIVE_LIMIT = 1500  # frozen loops the LMIs take at once; above it, constraint generation (see _certificate)
ACTIVE_START = 100   # the first subset at most (_first_active)
CUT_ADD = 60         # loops added per round: those the proof refutes, most violated first ...
CUT_PER_GROUP = 2    # ... at most this many of one E vertex, plant and chain
CUT_ROUNDS = 6       # rounds of constraint generation at most
LARGEST_KEPT = 16    # loops of largest spectral radius a certificate over more than ACTIVE_LIMIT loops names
SET_CENTRE_STEPS = 300  # Newton steps the set certificate's centring may take (its LMIs are large; see certify_set)
ANGLE_SCALE = 1e4    # the performance output is 10⁴·e_q (0.1 mrad) so that γ² and P are of order 1

PROVES = [
    "one quadratic Lyapunov function V = xi' P xi (xi: the error, the previous measured angle, the filter "
    "state, the integral of the measured angle error when the design has integral action, the command "
    "waiting in the delay) decreases by the factor rho^2 per sample at every frozen "
    "vertex loop, and the l2 gain of every frozen vertex loop from the held torque disturbance to the "
    "performance output (the angle error; [e_q; W u] with an effort weight W) is below gamma",
    "for the error loop of a feedforward that cancels the reference during the period its command acts; of the "
    "controller's forms under one period of delay, the split one ([scenario.sensing].delay_reference = "
    "\"split\": feedforward at the reference of t + dt, feedback and integral at the sample's) is that loop up "
    "to the reference's motion within the period and the memberships taken at the sample (disturbances outside "
    "the proof)",
]
DOES_NOT_PROVE = [
    "the time-varying blend: the ZOH vertex plants are not an exact polytope of the frozen plants, and the "
    "memberships use the measured state (design.json's sampled_blend bounds the first and says whether this P "
    "tolerates it)",
    "encoder quantization and measurement noise (bounded inputs not in the model; design.json's "
    "quantization_bound bounds the rounding's effect separately), torque saturation and the anti-windup "
    "(the integral held while the command saturates; design.json's certified_region gives the initial errors "
    "from which no command reaches the limit, in the same frozen-vertex sense), "
    "the feedforward's one-period lag when, under a delay, it takes the sample's reference "
    "(delay_reference = \"sample\" or \"applied\": a disturbance), plant parameters other than the model's",
    "the reference's share of the velocity filters: the robot's filter and the controller's own low-pass act on "
    "the measured velocity, the loop model on its error, so the lag they give the reference's velocity "
    "(about a/(1 − a) times its change per sample, per filter of pole a) is an input the model leaves out",
]


def performance_rows(Cq: np.ndarray, F, H, effort_weight: float) -> np.ndarray:
    """The bounded-real output rows of one loop: ``10⁴ e_q`` (``Cq`` selects e_q in the loop's
    coordinates) and, with an effort weight W > 0, ``10⁴ W u_k`` below them, ``u_k = −F H ξ_k`` the
    command computed at the sample (``H`` in the same coordinates)."""
    return ANGLE_SCALE * (np.vstack([Cq, -effort_weight * (F @ H)]) if effort_weight else Cq)


def acceleration_similarity(E_vertex, N: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    """``(T, T⁻¹)`` that write the delayed command (the last n of the N loop states) as an acceleration
    ``M_k⁻¹ u_k`` of the frozen inertia M_k (the lower right block of E_k)."""
    M = np.asarray(E_vertex, float)[n:, n:]
    T, Ti = np.eye(N), np.eye(N)
    T[-n:, -n:], Ti[-n:, -n:] = np.linalg.inv(M), M
    return T, Ti


def _vertex_loops(A_vertices, E_vertices, B, D, gains, chain: Chain, effort_weight: float = 0.0):
    """``[(pair, 𝒜_cl, 𝒢)]`` of every frozen implemented loop and its performance rows: ``C`` (one
    matrix for every loop: 10⁴ e_q) or, with an effort weight W > 0, one per loop (10⁴ [e_q; W u_k],
    u_k = −F_ik H ξ_k the command computed at the sample, W in rad/(N m))."""
    G = np.asarray(gains, float)
    loops, Cs = [], []
    n = np.asarray(B).shape[1]
    integral = has_integral(G, n)
    A = np.asarray(A_vertices, float)
    per_k = []
    for k, Ek in enumerate(E_vertices):   # every A vertex with this E vertex at once
        Acal, Bcal, Gw, H = loop_matrices(A, Ek, B, D, chain, integral)
        F = np.broadcast_to(G, (len(A),) + G.shape) if G.ndim == 2 else G[:, k]
        per_k.append((Acal - Bcal @ F @ H, Gw, F, H))
    for i in range(len(A)):
        for k in range(len(E_vertices)):
            Acl, Gw, F, H = per_k[k]
            loops.append(([i, k], Acl[i], Gw[i]))
            if effort_weight:
                Cq = np.zeros((n, Acl.shape[-1]))
                Cq[:, :n] = np.eye(n)
                Cs.append(performance_rows(Cq, F[i], H, effort_weight))
    if effort_weight:
        return loops, Cs
    C = np.zeros((n, loops[0][1].shape[0]))
    C[:, :n] = ANGLE_SCALE * np.eye(n)
    return loops, C


def follows_inertia(gains, chain: Chain, n_e: int) -> bool:
    """Whether the loops are written with the delayed command as an acceleration (one period of delay
    and gains that change with the E vertex: :func:`certified_loops`)."""
    G = np.asarray(gains, float)
    return bool(chain.delay) and G.ndim == 4 and n_e > 1 and any(
        not np.array_equal(G[i][k], G[i][0]) for i in range(G.shape[0]) for k in range(n_e))


def _per_loop(C, loops) -> list:
    """The performance rows of each loop: ``C`` is one matrix for all, or a list aligned with ``loops``."""
    return list(C) if isinstance(C, list) else [C] * len(loops)


def certified_loops(A_vertices, E_vertices, B, D, gains, chain: Chain, effort_weight: float = 0.0):
    """``(loops, C, coordinates)``: the frozen loops in the coordinates the certificate uses, and their
    performance rows (one matrix, or one per loop with an effort weight: see :func:`_vertex_loops`).

    With one period of delay and gains that change with the E vertex (they follow the inertia), the
    delayed command is written as an acceleration, ``M_k⁻¹ u_k``: an exact similarity per vertex that
    makes the loops of a gain scheduled on the inertia alike; otherwise the torque itself.
    """
    B, D = np.asarray(B, float), np.asarray(D, float)
    loops, C = _vertex_loops(A_vertices, E_vertices, B, D, gains, chain, effort_weight)
    z = ("; w_k-1" if chain.lowpass else "") + ("; z_k" if has_integral(gains, B.shape[1]) else "")
    if follows_inertia(gains, chain, len(E_vertices)):
        loops, C = _to_acceleration(loops, E_vertices, B.shape[1], C)
        return (loops, C, f"[e; e_q,k-1; v_k-1{z}; M_k^-1 u_k] (the delayed torque in acceleration units of the "
                          "frozen inertia)")
    return loops, C, f"[e; e_q,k-1; v_k-1{z}; u_k]"


def balancing(Acl: np.ndarray) -> np.ndarray:
    """Diagonal powers of two that normalise the Lyapunov matrix of one stable loop (exact scaling).

    Parameters
    ----------
    Acl : numpy.ndarray
        One frozen closed loop ``ξ⁺ = Acl ξ`` (N × N).

    Returns
    -------
    numpy.ndarray
        The N scale factors ``s`` (``ξ = diag(s) ξ̃``): powers of two that bring the diagonal of the
        loop's Lyapunov matrix to about one; ones when the loop is not stable.
    """
    import scipy.linalg as sla

    if np.max(np.abs(np.linalg.eigvals(Acl))) >= 1.0:
        return np.ones(Acl.shape[0])
    X = sla.solve_discrete_lyapunov(Acl.T, np.eye(Acl.shape[0]))
    return np.exp2(np.round(-0.5 * np.log2(np.abs(np.diag(X)))))


def schur_inequalities(P, Acl, Gw, C, rho, gamma) -> tuple:
    """The two matrices that must be positive definite at one vertex, for ``V = ξᵀPξ``: decay
    ``ρ²P − 𝒜ᵀP𝒜 ≻ 0`` and the bounded-real inequality ``V⁺ − V + |Cξ|²/γ − γ|w|² < 0`` (Schur form).

    These Schur forms are what :func:`prove` checks; the solver and the centring use the equivalent
    compact forms of :func:`_compact`.

    Parameters
    ----------
    P : numpy.ndarray
        The Lyapunov matrix (N × N).
    Acl, Gw, C : numpy.ndarray
        One loop ``ξ⁺ = Acl ξ + Gw w`` (N × N, N × n) and its performance rows ``z = C ξ`` (p × N).
    rho : float
        The decay rate.
    gamma : float
        The bound of the bounded-real inequality.

    Returns
    -------
    tuple of numpy.ndarray
        ``(decay, brl)``: the 2N × 2N decay matrix and the (2N + n + p)-square bounded-real matrix,
        both of which must be positive definite.
    """
    N, n, p = Acl.shape[0], Gw.shape[1], C.shape[0]
    PA, PG = P @ Acl, P @ Gw
    Z = np.zeros
    bmat = np.block
    decay = bmat([[rho ** 2 * P, PA.T], [PA, P]])
    brl = bmat([[P, Z((N, n)), PA.T, C.T],
                [Z((n, N)), gamma * np.eye(n), PG.T, Z((n, p))],
                [PA, PG, P, Z((N, p))],
                [C, Z((p, n)), Z((p, N)), gamma * np.eye(p)]])
    return decay, brl


def _scaled(loops, C, scale):
    """The loops and their performance rows (a list, one per loop) in the coordinates
    ``ξ = diag(scale) ξ̃`` (exact: powers of two)."""
    s = np.asarray(scale, float)
    return ([(pr, Acl * s[None, :] / s[:, None], Gw / s[:, None]) for pr, Acl, Gw in loops],
            [Ci * s[None, :] for Ci in _per_loop(C, loops)])


def _least_normalised(S: np.ndarray) -> float:
    """Least eigenvalue of ``S`` after the congruence that puts ones on its diagonal."""
    S = (S + S.T) / 2
    d = np.sqrt(np.abs(np.diag(S)))
    d = np.where(d > 0, 1.0 / d, 1.0)
    return float(np.linalg.eigvalsh(S * d[:, None] * d[None, :])[0])


PROOF_CHUNK = 1024   # loops per batched eigenvalue call of the proof


def _stacked_schur(P, At, Gt, Ct, rho: float, gamma: float) -> tuple[np.ndarray, np.ndarray]:
    """:func:`schur_inequalities` for a stack of loops (``At`` (m, N, N), ``Gt`` (m, N, n), ``Ct``
    (m, p, N)): the stacks of both matrices, entry for entry the same numbers."""
    m, N = At.shape[:2]
    n, p = Gt.shape[2], Ct.shape[1]
    PA, PG = P @ At, P @ Gt
    PAt = np.swapaxes(PA, 1, 2)
    Pm = np.broadcast_to(P, (m, N, N))
    decay = np.concatenate([np.concatenate([rho ** 2 * Pm, PAt], axis=2), np.concatenate([PA, Pm], axis=2)], axis=1)
    Z = lambda r, c: np.zeros((m, r, c))  # noqa: E731
    gI = lambda k: np.broadcast_to(gamma * np.eye(k), (m, k, k))  # noqa: E731
    brl = np.concatenate([
        np.concatenate([Pm, Z(N, n), PAt, np.swapaxes(Ct, 1, 2)], axis=2),
        np.concatenate([Z(n, N), gI(n), np.swapaxes(PG, 1, 2), Z(n, p)], axis=2),
        np.concatenate([PA, PG, Pm, Z(N, p)], axis=2),
        np.concatenate([Ct, Z(p, n), Z(p, N), gI(p)], axis=2)], axis=1)
    return decay, brl


def _least_normalised_stack(S: np.ndarray) -> np.ndarray:
    """:func:`_least_normalised` of every matrix of a stack."""
    S = (S + np.swapaxes(S, 1, 2)) / 2
    d = np.sqrt(np.abs(np.diagonal(S, axis1=1, axis2=2)))
    d = np.where(d > 0, 1.0 / d, 1.0)
    return np.linalg.eigvalsh(S * d[:, :, None] * d[:, None, :])[:, 0]


def _passes(S: np.ndarray) -> bool:
    """Whether every matrix of a stack has its normalised least eigenvalue above :data:`REL_TOL`: one
    batched Cholesky factorisation of the normalised matrices shifted by 2·REL_TOL (it exists only for
    positive definite matrices; the factor 2 leaves room for its rounding error, far below 1e-9 at these
    sizes), several times faster than their eigenvalues."""
    S = (S + np.swapaxes(S, 1, 2)) / 2
    d = np.sqrt(np.abs(np.diagonal(S, axis1=1, axis2=2)))
    d = np.where(d > 0, 1.0 / d, 1.0)
    try:
        np.linalg.cholesky(S * d[:, :, None] * d[:, None, :] - 2.0 * REL_TOL * np.eye(S.shape[1]))
    except np.linalg.LinAlgError:
        return False
    return True


def _per_chunk(P, scale, loops, C, rho: float, gamma: float | None, forms, quick: bool = False) -> np.ndarray:
    """Per loop, the least normalised eigenvalue of its two inequalities as ``forms`` builds them
    (:func:`_stacked_schur` or :func:`_compact`; the decay alone when γ is ``None``), :data:`PROOF_CHUNK`
    loops at a time in the coordinates of ``scale``. ``quick``: a chunk whose every inequality passes
    :func:`_passes` gets +inf instead of its eigenvalues."""
    P = np.asarray(P, float)
    Cs = _per_loop(C, loops)
    out = np.empty(len(loops))
    for a in range(0, len(loops), PROOF_CHUNK):
        part, Cts = _scaled(loops[a:a + PROOF_CHUNK], Cs[a:a + PROOF_CHUNK], scale)
        At = np.stack([x[1] for x in part])
        Gt = np.stack([x[2] for x in part])
        decay, brl = forms(P, At, Gt, np.stack(Cts), rho, 1.0 if gamma is None else gamma)
        if quick and _passes(decay) and (gamma is None or _passes(brl)):
            out[a:a + len(part)] = np.inf
            continue
        m = _least_normalised_stack(decay)
        if gamma is not None:
            m = np.minimum(m, _least_normalised_stack(brl))
        out[a:a + len(part)] = m
    return out


def violations(P, scale, loops, C, rho: float, gamma: float | None) -> np.ndarray:
    """Per loop, the least eigenvalue of its compact inequalities (:func:`_compact`, in the coordinates of
    ``scale``, diagonally normalised; the decay alone when γ is ``None``) for ``P ≻ 0``: negative exactly where
    :func:`margins` is, at a quarter of the cost (cones of half the side). For ranking the loops a P
    refutes; the proof is :func:`prove`."""
    return _per_chunk(P, scale, loops, C, rho, gamma, _compact)


def margins(P, scale, loops, C, rho: float, gamma: float | None, *, quick: bool = False) -> np.ndarray:
    """Per loop, the least normalised eigenvalue of its inequalities (:func:`schur_inequalities`: the
    decay alone when γ is ``None``) for ``P``: the loop is proved where it exceeds :data:`REL_TOL`.
    Batched over the loops, :data:`PROOF_CHUNK` at a time. ``quick``: a chunk whose every inequality
    passes :func:`_passes` gets +inf instead of its eigenvalues (proved, margin not computed)."""
    return _per_chunk(P, scale, loops, C, rho, gamma, _stacked_schur, quick)


def prove(P, scale, loops, C, rho: float, gamma: float | None, *, tight: Sequence[int] | None = None) -> dict:
    """The numpy proof: both inequalities at every vertex pair for the given (rounded) P, ρ and γ (the
    decay alone when γ is ``None``).

    ``tight``: the indices of the loops whose margins are computed (the subset the LMIs were solved
    on, where they are tightest); every other loop is proved by :func:`_passes` chunk by chunk, its
    eigenvalues computed only in a chunk that does not pass. The worst margin is then the least one
    computed, and ``"margins_of"`` says so."""
    P = np.asarray(P, float)
    if _least_normalised(P) <= REL_TOL:
        return {"holds": False, "worst_margin": _least_normalised(P), "worst_pair": None, "reason": "P is not positive definite"}
    if tight is None:
        m = margins(P, scale, loops, C, rho, gamma)
    else:
        Cs = _per_loop(C, loops)
        first = margins(P, scale, [loops[j] for j in tight], [Cs[j] for j in tight], rho, gamma)
        if np.min(first) <= REL_TOL:   # refuted on the subset: no need to look further
            j = int(np.argmin(first))
            return {"holds": False, "worst_margin": float(first[j]), "worst_pair": loops[tight[j]][0]}
        m = margins(P, scale, loops, C, rho, gamma, quick=True)
        m[list(tight)] = first
    j = int(np.argmin(m))
    out = {"holds": bool(m[j] > REL_TOL), "worst_margin": float(m[j]), "worst_pair": loops[j][0]}
    if tight is not None:
        out["margins_of"] = (f"the {len(tight)} loops the LMIs were solved on and every chunk of "
                             f"{PROOF_CHUNK} loops with one that fails a Cholesky test at 2e-9; the other "
                             "loops pass that test")
    return out


def _compact(P, Acl, Gw, C, rho, gamma, *, lifted: bool = False) -> tuple:
    """The inequalities of :func:`schur_inequalities` with the copy of ``P`` that carries ``𝒜`` and the
    output block removed by Schur complements (exact, ``P ≻ 0``, ``γ > 0``): decay
    ``ρ²P − 𝒜ᵀP𝒜 ⪰ 0`` (N × N) and the bounded-real matrix
    ``[[P − 𝒜ᵀP𝒜 − CᵀC/γ, −𝒜ᵀP𝒢], [−𝒢ᵀP𝒜, γI − 𝒢ᵀP𝒢]]`` (N + n). The same feasible set in (P, γ) as
    the Schur forms, in cones of half their side (a quarter of their triangle): the interior-point
    solver's work per step grows with the cube of each cone's triangle. ``lifted``: the bounded-real matrix times γ, in ``P' = γP``
    and ``g = γ²`` (passed as ``P`` and ``gamma``), ``[[P' − 𝒜ᵀP'𝒜 − CᵀC, −𝒜ᵀP'𝒢], [−𝒢ᵀP'𝒜,
    gI − 𝒢ᵀP'𝒢]]``: affine in (P', g), for the solve that minimises γ. ``P`` may be a stack
    (``(..., N, N)``); so are the results."""
    P = np.asarray(P, float)
    n = Gw.shape[-1]
    T = lambda X: np.swapaxes(X, -1, -2)  # noqa: E731 (the transpose of each matrix of a stack)
    PA, PG = P @ Acl, P @ Gw
    AtPA = T(Acl) @ PA
    decay = rho ** 2 * P - AtPA
    CtC = T(C) @ C if lifted else T(C) @ C / gamma
    brl = np.concatenate([
        np.concatenate([P - AtPA - CtC, -(T(Acl) @ PG)], axis=-1),
        np.concatenate([-(T(Gw) @ PA), gamma * np.eye(n) - T(Gw) @ PG], axis=-1)], axis=-2)
    return decay, brl


def _affine_blocks(loops, Cts, rho: float, gamma: float | None, *, gamma_free: bool = False,
                   margin: bool = False) -> tuple[int, list]:
    """The compact inequalities (:func:`_compact`) of every loop as affine maps ``G x + c`` of
    ``x = [upper triangle of P; extra]`` in the block format of :mod:`lmi.conic` and
    :mod:`lmi.center`, plus ``P ⪰ 0``. ``gamma_free``: the lifted bounded-real inequality, ``x`` the
    triangle of ``P' = γP`` and ``g = γ²``; ``margin``: the extra variable is a margin ``t``
    subtracted from every block (decay only); neither: no extra variable, γ fixed (or the decay alone
    for γ ``None``). Returns ``(number of variables, blocks)`` (:func:`lmi.affine.lmi_block`)."""
    N = loops[0][1].shape[0]
    iu = np.triu_indices(N)
    nP = len(iu[0])
    nv = nP + (1 if gamma_free or margin else 0)
    units = np.zeros((nP, N, N))
    units[np.arange(nP), iu[0], iu[1]] = 1.0
    units[np.arange(nP), iu[1], iu[0]] = 1.0
    count = 1 if (gamma is None and not gamma_free) else 2
    g0 = 0.0 if gamma_free else (1.0 if gamma is None else gamma)
    blocks = []
    for (_, At, Gt), Ct in zip(loops, Cts):
        zero = _compact(np.zeros((N, N)), At, Gt, Ct, rho, g0, lifted=gamma_free)
        lin = _compact(units, At, Gt, Ct, rho, g0, lifted=gamma_free)
        for j in range(count):
            s = zero[j].shape[0]
            cols = (lin[j] - zero[j]).reshape(nP, -1)
            if gamma_free:
                one = _compact(np.zeros((N, N)), At, Gt, Ct, rho, 1.0, lifted=True)[j]
                extra = (one - zero[j]).reshape(1, -1)
            elif margin:
                extra = -np.eye(s).reshape(1, -1)
            else:
                extra = np.zeros((0, s * s))
            blocks.append(lmi_block(zero[j], np.vstack([cols, extra])))
    cols = units.reshape(nP, -1)
    extra = (-np.eye(N).reshape(1, -1) if margin else np.zeros((nv - nP, N * N)))
    blocks.append(lmi_block(np.zeros((N, N)), np.vstack([cols, extra])))
    return nv, blocks


def solve_blocks(nv: int, blocks, objective, Aeq=None, beq=None):
    """Solve with :mod:`lmi.conic` (Clarabel's native API): ``x`` or ``None``, and the status. A
    Clarabel build without faer refuses :data:`CLARABEL_SETTINGS`; then its default LDLᵀ solves.

    Parameters
    ----------
    nv : int
        Number of variables.
    blocks : list
        The affine LMI blocks ``(G, c, side)`` of :func:`lmi.conic.build` (each ``G x + c ⪰ 0``).
    objective : numpy.ndarray
        The linear cost, minimised.
    Aeq, beq : numpy.ndarray, optional
        Equality constraints ``Aeq x = beq``.

    Returns
    -------
    tuple
        ``(x, status)``: the solution (``None`` when there is none) and Clarabel's status string.
    """
    from . import conic

    prob = conic.build(nv, blocks, objective, Aeq=Aeq, beq=beq)
    try:
        res = conic.solve(prob, settings=CLARABEL_SETTINGS)
    except Exception as exc:  # Clarabel raises a bare Exception for settings its build lacks
        if "settings" not in str(exc).lower():
            raise
        res = conic.solve(prob)
    return res.x, res.status


def _least_gamma(scaled, Cts, rho: float, L: np.ndarray):
    """The least γ of the (lifted, :func:`_compact`) bounded-real inequality with the decay ρ, in the
    coordinates ``ζ = Lᵀ ξ̃``, by Clarabel: ``(P, γ, status)`` in the coordinates of ``scaled``, or
    ``(None, None, status)``."""
    N = scaled[0][1].shape[0]
    iu = np.triu_indices(N)
    Lt, Lti = L.T, np.linalg.inv(L.T)
    # w and the output in units that make both channels of order one: γ = γ' · sw · sz
    sw = _pow2(max(np.linalg.norm(Lt @ Gt, 2) for _, _, Gt in scaled))
    sz = _pow2(max(np.linalg.norm(Ct @ Lti, 2) for Ct in Cts))
    moved = [(pr, Lt @ At @ Lti, Lt @ Gt / sw) for pr, At, Gt in scaled]
    nv, blocks = _affine_blocks(moved, [Ct @ Lti / sz for Ct in Cts], rho, None, gamma_free=True)
    objective = np.zeros(nv)
    objective[-1] = 1.0                                    # minimise g = γ'²
    x, status = solve_blocks(nv, blocks, objective)
    if x is None or not x[-1] > 0:
        return None, None, status
    g = math.sqrt(float(x[-1]))
    Q = np.zeros((N, N))
    Q[iu] = x[:-1] / g                                     # P' = γ' Q
    Q = Q + np.triu(Q, 1).T
    # solved with w' = sw w and z' = z / sz; times c = sz / sw it is the inequality for (P, γ)
    return L @ Q @ L.T * (sz / sw), g * sw * sz, status


def solve_common_lyapunov(loops, C, scale, rho: float):
    """Clarabel (:mod:`lmi.conic`, no modelling layer) on the compact inequalities
    (:func:`_compact`), in the coordinates of ``scale``, in two steps: the common P with the largest
    margin in the decay inequalities (trace P = N), then, in coordinates where that P is the identity,
    the least γ of the bounded-real inequality with the same decay (:func:`_least_gamma`; in one step
    from the balanced coordinates the solve takes more iterations and ends less accurate). Returns
    ``(P, γ, status)``; γ is ``None`` when only the first step succeeds, P is ``None`` when it fails
    too.

    Parameters
    ----------
    loops : list
        The frozen loops ``(pair, Acl, Gw)``.
    C : numpy.ndarray or list
        Their performance rows: one matrix, or one per loop.
    scale : numpy.ndarray
        The coordinates ``ξ = diag(scale) ξ̃`` of the solve (:func:`balancing`).
    rho : float
        The decay rate.

    Returns
    -------
    tuple
        ``(P, gamma, status)``, P in the scaled coordinates (see above for the ``None`` cases).
    """
    scaled, Cts = _scaled(loops, C, scale)
    N = scaled[0][1].shape[0]
    iu = np.triu_indices(N)
    nv, blocks = _affine_blocks(scaled, Cts, rho, None, margin=True)
    objective = np.zeros(nv)
    objective[-1] = -1.0                                   # maximise the margin t
    trace = np.where(iu[0] == iu[1], 1.0, 0.0)[None, :]
    x, status1 = solve_blocks(nv, blocks, objective, np.hstack([trace, [[0.0]]]), np.array([float(N)]))
    if x is None or x[-1] <= 0:
        return None, None, f"decay: {status1}"
    P0 = np.zeros((N, N))
    P0[iu] = x[:-1]
    P0 = P0 + np.triu(P0, 1).T
    P, g, status2 = _least_gamma(scaled, Cts, rho, np.linalg.cholesky(P0))  # P0 = L Lᵀ
    if P is None:
        return P0, None, f"decay: optimal; bounded real: {status2}"
    return P, g, status2


def _first_active(loops, radii: np.ndarray) -> list[int]:
    """The first subset of constraint generation: per E vertex, and per plant and chain, the loop of largest
    spectral radius (loops that differ only in the A corner are alike; these differ most), at most
    :data:`ACTIVE_START` of them, largest radius first."""
    best: dict = {}
    for j, (pr, _, _) in enumerate(loops):
        for key in (("E", pr[1]), ("plant", *pr[2:])):
            if key not in best or radii[j] > radii[best[key]]:
                best[key] = j
    return sorted(set(best.values()), key=lambda j: (-radii[j], j))[:ACTIVE_START]


def _most_violated(m: np.ndarray, loops, have: set) -> list[int]:
    """At most :data:`CUT_ADD` loops refuted (``m ≤ REL_TOL``) and not in ``have``, most violated first, at
    most :data:`CUT_PER_GROUP` of one group (its E vertex and the rest of its label but the A vertex: loops
    that differ only in the A corner are alike, and one of them often settles the others)."""
    out, per = [], {}
    for j in np.argsort(m, kind="stable"):
        j = int(j)
        if m[j] > REL_TOL:
            break
        if j in have:
            continue
        key = tuple(loops[j][0][1:])
        if per.get(key, 0) < CUT_PER_GROUP:
            per[key] = per.get(key, 0) + 1
            out.append(j)
            if len(out) == CUT_ADD:
                break
    return out


def _radii(loops) -> np.ndarray:
    """The spectral radius of every frozen loop (batched eigenvalues, :data:`PROOF_CHUNK` at a time)."""
    out = np.empty(len(loops))
    for a in range(0, len(loops), PROOF_CHUNK):
        out[a:a + PROOF_CHUNK] = np.max(np.abs(np.linalg.eigvals(np.stack([x[1] for x in loops[a:a + PROOF_CHUNK]]))),
                                        axis=1)
    return out


def _pow2(v: float) -> float:
    return float(np.exp2(np.round(np.log2(v)))) if v > 0 else 1.0


def centred_lyapunov(P, scale, loops, C, rho: float, gamma: float | None, *, max_steps: int = NEWTON_MAX) -> np.ndarray:
    """The analytic centre of ``{P : both inequalities at every pair}`` (their compact forms,
    :func:`_compact`) at fixed ρ and γ (the decay alone for γ ``None``), by the damped Newton method of
    :mod:`lmi.center` from ``P``: the same matrix on every machine to round-off, whichever solver path
    found ``P``.

    Parameters
    ----------
    P : numpy.ndarray
        A strictly feasible start (N × N, in the coordinates of ``scale``).
    scale : numpy.ndarray
        The coordinates ``ξ = diag(scale) ξ̃``.
    loops, C
        The frozen loops and their performance rows, as for :func:`solve_common_lyapunov`.
    rho : float
        The decay rate.
    gamma : float or None
        The bound of the bounded-real inequality; ``None``: the decay alone.
    max_steps : int, optional
        Newton steps allowed.

    Returns
    -------
    numpy.ndarray
        The centre P (N × N, symmetric).

    Raises
    ------
    lmi.center.CenteringError
        When Newton's method does not converge.
    """
    from .center import Barrier, central_point

    N = P.shape[0]
    iu = np.triu_indices(N)
    scaled, Cts = _scaled(loops, C, scale)
    nv, blocks = _affine_blocks(scaled, Cts, rho, gamma)
    cp_ = central_point(Barrier.build(nv, blocks), P[iu], None, 1.0, max_steps=max_steps)
    out = np.zeros((N, N))
    out[iu] = cp_.x
    return out + np.triu(out, 1).T


def _to_acceleration(loops, E_vertices, n: int, C):
    """The loops in ``[e; e_q,k−1; ê_v,k−1; M_k⁻¹ u_k]``: the delayed torque in acceleration units of the
    frozen inertia M_k (the lower right block of E_k); an exact similarity per vertex. Per-loop
    performance rows transform with it (``C T⁻¹``); the shared angle rows do not touch the torque."""
    out, Cs = [], []
    for (pr, Acl, Gw), Ci in zip(loops, _per_loop(C, loops)):
        T, Ti = acceleration_similarity(E_vertices[pr[1]], Acl.shape[0], n)
        out.append((pr, T @ Acl @ Ti, T @ Gw))
        Cs.append(Ci @ Ti)
    return out, (Cs if isinstance(C, list) else C)


def certify(A_vertices: Sequence, E_vertices: Sequence, B, D, gains, chain: Chain, rho: float = 0.995,
            *, label: str = "", effort_weight: float = 0.0) -> dict:
    """Certify the frozen implemented loops of ``gains`` with one Lyapunov matrix (see module docstring).

    Parameters
    ----------
    A_vertices, E_vertices, B, D : array_like
        The T-S vertex matrices of design.json (error coordinates).
    gains : array_like
        ``F[i][k]`` (n×2n per vertex pair, design.json's ``gains``) or one n×2n matrix for every pair,
        acting on the measured error ``[e_q; ê_v]``.
    chain : Chain
        The implemented loop (:meth:`Chain.of` a scenario's ``sensing`` and dt).
    rho : float
        The decay per sample to certify, in (0, 1].
    label : str
        Names the gains in the result.
    effort_weight : float
        W ≥ 0 in rad/(N m): the performance output is ``[e_q; W u]`` (u the command computed at the
        sample), so γ also bounds the torque the disturbance provokes, weighted by W. 0: the angle error.

    Returns
    -------
    dict
        JSON-ready: ``holds``; ``why`` it does not (``"radius"``, ``"infeasible"``, ``"proof"``); ``rho``; ``gamma`` (rad per N m, the ℓ2 gain bound from w to the angle
        error; ``None`` when it does not hold); ``worst_radius`` (the largest frozen-loop spectral radius,
        which alone rules a certificate out when it is ≥ ρ); the loop, the method and the proof margins.

    Examples
    --------
    >>> chain = Chain.of({"velocity": "difference", "velocity_filter_hz": 200.0, "delay_steps": 1}, 1e-3)
    >>> cert = certify(design["A_vertices"], design["E_vertices"], design["B"], design["D"],
    ...                design["gains"], chain)                                   # doctest: +SKIP
    """
    if not 0 < rho <= 1:
        raise ValueError(f"rho must lie in (0, 1], got {rho}")
    t0 = time.perf_counter()
    if not (effort_weight >= 0 and math.isfinite(effort_weight)):
        raise ValueError(f"effort_weight must be a finite number >= 0, got {effort_weight}")
    loops, C, coords = certified_loops(A_vertices, E_vertices, B, D, gains, chain, effort_weight)
    return _certificate(loops, C, coords, {**_loop_record(chain), "effort_weight": float(effort_weight)}, rho,
                        label, effort_weight, t0)


def _loop_record(chain: Chain) -> dict:
    return {"dt": chain.dt, "hold": "zero-order", "delay_steps": chain.delay,
            "velocity": "difference" if chain.difference else "exact", "velocity_filter_pole": chain.pole,
            "velocity_filter_hz": filter_hz(chain.pole, chain.dt),
            "velocity_lowpass_pole": chain.lowpass, "velocity_lowpass_hz": filter_hz(chain.lowpass, chain.dt)}


def _certificate(loops, C, coords: str, loop: dict, rho: float, label: str, effort_weight: float, t0: float,
                 centre_steps: int = NEWTON_MAX, log=None) -> dict:
    """The certificate of a list of frozen loops (one common P): the radius check, the solve, the
    numpy proof at the rounded numbers, the analytic centre. See :func:`certify`."""
    radii = _radii(loops)
    worst = int(np.argmax(radii))
    out = {
        "label": label, "holds": False, "rho": rho, "gamma": None,
        "worst_radius": float(radii[worst]), "worst_radius_pair": loops[worst][0], "pairs": len(loops),
        "loop": loop,
        "performance_output": ("e_q (the angle error)" if not effort_weight else
                               f"[e_q; W u] with W = {effort_weight:g} rad/(N m), u the command computed at the sample"),
        "method": ("common P over every frozen vertex loop: decay LMI [[rho^2 P, A'P], [P A, P]] > 0 and the "
                   "primal discrete bounded-real LMI from the held torque disturbance to 1e4 times the performance "
                   "output, solved by "
                   "Clarabel (decay margin first, then the least gamma), P the analytic centre (lmi.center) at "
                   f"gamma rounded up to 2 digits, rounded to {DIGITS} significant digits, both LMIs re-proved "
                   "with numpy at those numbers"
                   + (f"; more than {ACTIVE_LIMIT} loops: the LMIs are solved (and centred) on a subset grown by "
                      "the loops the proof refutes, and the proof covers every loop" if len(loops) > ACTIVE_LIMIT else "")),
        "proves": PROVES, "does_not_prove": DOES_NOT_PROVE,
    }
    if len(loops) > ACTIVE_LIMIT:   # where a search that screened a subset of the loops should look next
        out["largest_radius_pairs"] = [loops[int(j)][0] for j in np.argsort(-radii, kind="stable")[:LARGEST_KEPT]]
    if radii[worst] >= rho:
        out["why"] = "radius"
        out["reason"] = (f"the frozen loop at vertex pair {loops[worst][0]} has spectral radius "
                         f"{radii[worst]:.4g} >= rho = {rho}: no common Lyapunov matrix exists")
        out["time"] = time.perf_counter() - t0
        return out
    out["coordinates"] = coords
    scale = balancing(loops[worst][1])
    Cs = _per_loop(C, loops)
    # constraint generation: the LMIs of a subset (all loops when they are few), the proof over all;
    # the loops it refutes join the subset
    active = list(range(len(loops))) if len(loops) <= ACTIVE_LIMIT else _first_active(loops, radii)
    for rnd in range(CUT_ROUNDS + 1):
        sub = [loops[j] for j in active]
        Csub = [Cs[j] for j in active] if isinstance(C, list) else C
        t_solve = time.perf_counter()
        P, g, status = solve_common_lyapunov(sub, Csub, scale, rho * (1.0 - SOLVE_SHRINK))
        t_solve = time.perf_counter() - t_solve
        out["solver_status"] = status
        if P is None:
            out["why"] = "infeasible"
            out["reason"] = (f"the LMIs have no solution at rho = {rho} (Clarabel: {status}"
                             + (f", on {len(active)} of the {len(loops)} loops" if len(active) < len(loops) else "")
                             + ")")
            out["time"] = time.perf_counter() - t0
            return out
        Pr = round_matrix((P + P.T) / 2, DIGITS)
        Pr = (Pr + Pr.T) / 2
        tight = None if len(active) == len(loops) else active
        proof, gamma = prove(Pr, scale, loops, C, rho, None, tight=tight), None
        if proof["holds"] and g is not None:
            for grow in (1e-4, 1e-3, 1e-2, 0.1, 1.0):  # γ rounded up, with room for the rounding of P
                full = prove(Pr, scale, loops, C, rho, ceil_significant(g * (1.0 + grow), 4), tight=tight)
                if full["holds"]:
                    proof, gamma = full, ceil_significant(g * (1.0 + grow), 4)
                    break
        if log is not None and len(active) < len(loops):
            log(f"lmi: {label} certificate, round {rnd + 1}: LMIs on {len(active)} of {len(loops)} loops, "
                f"proof over all {'holds' if proof['holds'] else 'refutes'}"
                + (f" (gamma {gamma:.4g})" if gamma is not None else "")
                + f" [solve {t_solve:.1f} s, {time.perf_counter() - t0:.1f} s in all]")
        if len(active) == len(loops) or (proof["holds"] and (gamma is not None or g is None)) or rnd == CUT_ROUNDS:
            break
        m = violations(Pr, scale, loops, C, rho, None if not proof["holds"] else ceil_significant(g * 1.01, 4))
        new = _most_violated(m, loops, set(active))
        if not new:
            break
        active += new
    if len(active) < len(loops):
        out["constraint_generation"] = {"loops": len(loops), "solved_on": len(active), "rounds": rnd + 1}
    sub = [loops[j] for j in active]
    Csub = [Cs[j] for j in active] if isinstance(C, list) else C
    if proof["holds"] and not centre_steps:
        out["centring"] = "none: not asked for (the solver's P)"
    elif proof["holds"]:  # the analytic centre at a γ and a ρ with room: the same on every machine
        gamma_c = None if gamma is None else ceil_significant(gamma * CENTRE_ROOM, 2)
        try:
            Pc = round_matrix(centred_lyapunov(Pr, scale, sub, Csub, rho * (1.0 - SOLVE_SHRINK), gamma_c,
                                               max_steps=centre_steps), DIGITS)
            Pc = (Pc + Pc.T) / 2
            centred = prove(Pc, scale, loops, C, rho, gamma_c, tight=None if len(active) == len(loops) else active)
        except (CenteringError, np.linalg.LinAlgError) as exc:
            centred = {"holds": False, "reason": str(exc)}
        out["centring"] = ("analytic centre (lmi.center) at the reported gamma" if centred["holds"] else
                           f"none: the solver's P ({centred.get('reason') or 'the centre failed the proof'})")
        if centred["holds"]:
            proof, Pr, gamma = centred, Pc, gamma_c
    out.update(proof)
    if proof["holds"]:
        out["gamma"] = None if gamma is None else ceil_significant(gamma / ANGLE_SCALE, 4)  # it bounds 1e4 e_q
        out["P_scaled"] = Pr.tolist()
        out["scale"] = scale.tolist()
        if gamma is None:
            out["gamma_note"] = f"decay proved; no l2-gain bound proved (bounded real: {status})"
    else:
        out["why"] = "proof"
        out["reason"] = (f"the solver's P does not survive the numpy proof (worst margin "
                         f"{proof['worst_margin']:.3g} at pair {proof['worst_pair']})")
    out["time"] = time.perf_counter() - t0
    return out


def certify_design(design: Mapping, sensing: Mapping | None, dt: float, gains=None, rho: float = 0.995,
                   label: str = "ts_pdc", effort_weight: float = 0.0) -> dict:
    """:func:`certify` for a design.json value, the chain of ``sensing`` at ``dt`` and ``gains``
    (default: the design's own)."""
    return certify(design["A_vertices"], design["E_vertices"], design["B"], design["D"],
                   design["gains"] if gains is None else gains, Chain.of(sensing, dt), rho, label=label,
                   effort_weight=effort_weight)


def certify_set(A_sets: Sequence, E_sets: Sequence, B, D, gains, chains: Sequence[Chain], rho: float = 0.995,
                *, E_schedule: Sequence, label: str = "", centre: bool = True, keep_p: bool = False,
                log=None) -> dict:
    """One Lyapunov matrix for the frozen implemented loops of every plant of a set and every chain.

    The controller (``gains``, scheduled on the nominal model's memberships) is the same for every
    member; the plant's vertices change with the parameters (``A_sets[v]``, ``E_sets[v]``: modelgen's
    plant vertices of parameter vertex v, in the nominal premises, so the loop at vertex pair (i, k) of
    plant v is the plant's vertex with the controller's gain F_ik), and the chain with its filter pole
    (``chains``: the ends of the set's filter range, one delay; the pole enters the loop affinely).
    Every loop is written in the coordinates of :func:`certified_loops`, the delayed command scaled by
    the *nominal* inertia ``E_schedule[k]`` that the gains follow.

    Parameters
    ----------
    A_sets, E_sets : sequence of array_like
        Per parameter vertex: the A vertices and the E vertices (box corners or polytope vertices,
        the ones ``gains`` is indexed by).
    B, D : array_like
    gains : array_like
        ``F[i][k]`` or one n×2n matrix.
    chains : sequence of Chain
        The same delay and velocity estimate, different filter poles.
    rho : float
    E_schedule : sequence of array_like
        The nominal E vertices (the similarity of the delayed command).
    label : str
    centre : bool
        Replace the solver's P by the analytic centre (at most :data:`SET_CENTRE_STEPS` Newton steps per
        centring), so that P is the same on every machine. Without it, or when the centre does not
        converge, P is not returned and γ is rounded up to 2 digits (the verdict alone is the result).
    keep_p : bool
        Return the solver's P (proved, but machine-dependent) when it is not the centre: for a check
        that recomputes the inequalities with it, never for design.json.

    Returns
    -------
    dict
        As :func:`certify`; ``worst_radius_pair`` and ``worst_pair`` are ``[i, k, v, c]`` (plant vertex
        v, chain c), and ``loop`` lists the chains.
    """
    if len({c.delay for c in chains}) != 1 or len({c.difference for c in chains}) != 1:
        raise ValueError("one delay and one velocity estimate per set certificate")
    t0 = time.perf_counter()
    B, D = np.asarray(B, float), np.asarray(D, float)
    scheduled = follows_inertia(gains, chains[0], len(E_schedule))
    loops, C = [], None
    for v, (A_v, E_v) in enumerate(zip(A_sets, E_sets)):
        for c, chain in enumerate(chains):
            part, C = _vertex_loops(A_v, E_v, B, D, gains, chain)
            if scheduled:
                part, C = _to_acceleration(part, E_schedule, B.shape[1], C)
            loops += [(pr + [v, c], Acl, Gw) for pr, Acl, Gw in part]
    z = ("; w_k-1" if chains[0].lowpass else "") + ("; z_k" if has_integral(gains, B.shape[1]) else "")
    coords = (f"[e; e_q,k-1; v_k-1{z}; M_k^-1 u_k] (the delayed torque in acceleration units of the nominal inertia)"
              if scheduled else f"[e; e_q,k-1; v_k-1{z}; u_k]")
    loop = {**_loop_record(chains[0]), "velocity_filter_hz": [filter_hz(c.pole, c.dt) for c in chains],
            "velocity_filter_pole": [c.pole for c in chains], "plants": len(A_sets), "effort_weight": 0.0}
    out = _certificate(loops, C, coords, loop, rho, label, 0.0, t0, centre_steps=SET_CENTRE_STEPS if centre else 0,
                       log=log)
    if out["holds"] and not keep_p and not str(out.get("centring", "")).startswith("analytic centre"):
        # the solver's P: proved, but its digits depend on the machine's BLAS kernel; design.json keeps
        # the verdict and a gamma rounded up to 2 digits (proved: the bound holds a fortiori), not P
        for key in ("P_scaled", "scale"):
            out.pop(key, None)
        if out.get("gamma") is not None:
            out["gamma"] = ceil_significant(out["gamma"], 2)
        out["P_note"] = "not recorded: the analytic centre did not converge, and the solver's P is machine-dependent"
    return out


def pid_coefficients(omega, damping, integral=0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(kp, kd, ki)`` per joint (1/s², 1/s, 1/s³) of the closed-loop polynomial
    ``(s² + 2ζω s + ω²)(s + βω) = s³ + kd s² + kp s + ki`` (β = ``integral``): ``kp = ω²(1 + 2ζβ)``,
    ``kd = ω(2ζ + β)``, ``ki = βω³``. β = 0 is the PD ``(ω², 2ζω, 0)``."""
    om, ze, be = (np.atleast_1d(np.asarray(v, float)) for v in (omega, damping, integral))
    return om * om * (1.0 + 2.0 * ze * be), om * (2.0 * ze + be), be * om ** 3


def inertia_scheduled(A_vertices: Sequence, E_vertices: Sequence, omega, damping,
                      cancel_matched: bool = True, integral=None) -> np.ndarray:
    """The gains ``F_ik = M_k [diag(kp), diag(kd)] + (A_i − A_c)₂`` of every vertex pair (design.json's
    layout, as an array of shape (n_A, n_E, n, 2n); ``.tolist()`` for JSON), ``M_k`` the inertia block of
    E_k, ``(·)₂`` the actuated rows and ``A_c`` the centre of the A vertices (left out when
    ``cancel_matched`` is false), ``(kp, kd) = (ω², 2ζω)``.

    With ``integral`` (β per joint, a number ≥ 0 or one per joint) the gains act on ``[e_q; ê_v; z]``,
    shape (n_A, n_E, n, 3n): ``[M_k diag(kp), M_k diag(kd), M_k diag(ki)] + [(A_i − A_c)₂, 0]`` with the
    coefficients of :func:`pid_coefficients`, so that every frozen loop's error obeys the third-order
    polynomial of ω, ζ, β up to the same residue as without it.

    In the frozen loop ``M_k ë = A_i e − F_ik ê`` this gives ``ë = M_k⁻¹A_c e − K ê + M_k⁻¹(A_i − A_c)(e − ê)``:
    the same loop at every vertex pair up to the centre's gravity and friction and the measurement's
    error, whatever the inertia. Every number comes from the vertices and (ω, ζ) of the model file; the
    products are elementwise, so the same doubles on every machine.
    """
    A = np.asarray(A_vertices, float)
    E = np.asarray(E_vertices, float)
    n = E.shape[-1] // 2
    om, ze = np.broadcast_to(np.asarray(omega, float), (n,)), np.broadcast_to(np.asarray(damping, float), (n,))
    M = E[:, n:, n:]                                                   # (n_E, n, n)
    if integral is None:
        kp, kd, cols = om * om, 2.0 * ze * om, []
    else:
        kp, kd, ki = pid_coefficients(om, ze, np.broadcast_to(np.asarray(integral, float), (n,)))
        cols = [M * ki[None, None, :]]
    FE = np.concatenate([M * kp[None, None, :], M * kd[None, None, :]] + cols, axis=2)
    F = np.broadcast_to(FE[None], (len(A),) + FE.shape).copy()
    if cancel_matched:
        F[..., :2 * n] += (A - np.mean(A, axis=0))[:, None, n:, :]
    return F


def _preset_loop(design: Mapping, name: str) -> tuple[dict, float]:
    """The sensing and dt of a preset, as ``[design].implemented_loop`` reads them (``--preset``)."""
    from .options import preset_chain

    presets = (design.get("scenario") or {}).get("presets") or {}
    if name not in presets:
        raise ModelError(f"no preset {name!r} (the model file has: {', '.join(presets) or 'none'})",
                         where="--preset")
    chain = preset_chain(name, design.get("scenario"))
    return chain, chain["dt"]


def _pair(text: str, option: str) -> tuple[float, float]:
    try:
        a, b = (float(v) for v in text.split(","))
    except ValueError:
        raise ModelError(f"must be two numbers separated by a comma, got {text!r}", where=option) from None
    if not (a > 0 and b > 0 and math.isfinite(a) and math.isfinite(b)):
        raise ModelError(f"both numbers must be positive and finite, got {text!r}", where=option)
    return a, b


def main(argv: Sequence[str]) -> int:
    ap = Parser(prog="python -m lmi.loop_certificate", description=__doc__.split("\n")[0])
    ap.add_argument("design", help="build/<name>/design.json")
    ap.add_argument("--preset", required=True, help="the [scenario.presets] table whose loop is certified")
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--pd", metavar="KP,KD", help="certify the PD [KP I, KD I] instead of the design's gains")
    g.add_argument("--scheduled", metavar="OMEGA,ZETA", help="certify F_k = M_k [OMEGA^2 I, 2 ZETA OMEGA I]")
    ap.add_argument("--rho", type=float, default=0.995, help="decay per sample to certify (default 0.995)")
    ap.add_argument("--effort-weight", type=float, default=0.0, metavar="W",
                    help="performance output [e_q; W u], W in rad/(N m) (default 0: the angle error)")
    args = ap.parse_args(argv)
    if not 0 < args.rho <= 1:
        raise ModelError(f"must lie in (0, 1], got {args.rho}", where="--rho")
    if not (args.effort_weight >= 0 and math.isfinite(args.effort_weight)):
        raise ModelError(f"must be a finite number >= 0, got {args.effort_weight}", where="--effort-weight")
    try:
        with open(args.design, encoding="utf-8") as fh:
            design = json.load(fh)
        design["A_vertices"], design["E_vertices"], design["B"], design["D"]
    except (OSError, ValueError, KeyError) as exc:
        raise ModelError(f"cannot read a design from it ({exc})", where=args.design) from None
    sensing, dt = _preset_loop(design, args.preset)
    gains, label = design.get("gains"), "the design's gains"
    if args.pd:
        kp, kd = _pair(args.pd, "--pd")
        n = int(design["n"])
        gains, label = np.hstack([kp * np.eye(n), kd * np.eye(n)]), f"PD {kp:g}/{kd:g}"
    elif args.scheduled:
        om, ze = _pair(args.scheduled, "--scheduled")
        gains, label = inertia_scheduled(design["A_vertices"], design["E_vertices"], om, ze, cancel_matched=False), \
            f"inertia-scheduled PD, omega {om:g} rad/s, zeta {ze:g}"
    if gains is None:
        raise ModelError("has no gains (run the lmi stage)", where=args.design)
    c = certify_design(design, sensing, dt, gains, args.rho, label, args.effort_weight)
    lp = c["loop"]
    print(f"loop of preset {args.preset!r}: dt {lp['dt']:g} s, ZOH, delay {lp['delay_steps']}, velocity "
          f"{lp['velocity']}, filter {lp['velocity_filter_hz']:.4g} Hz; {c['pairs']} vertex pairs")
    print(f"{label}: worst frozen spectral radius {c['worst_radius']:.4f} at {c['worst_radius_pair']}")
    if c["holds"]:
        print(f"certificate holds: rho = {c['rho']:g}, gamma = {c['gamma']:.4g} from w [N m] to "
              f"{c['performance_output']} (margin "
              f"{c['worst_margin']:.3g}, {c['time']:.1f} s)")
        return 0
    print(f"no certificate: {c['reason']} ({c['time']:.1f} s)")
    return DesignError.exit_code


if __name__ == "__main__":
    sys.exit(run(main))
