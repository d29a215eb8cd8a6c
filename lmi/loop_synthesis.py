"""Gains for the loop as implemented, by iterative LMIs: the P–F alternation from certified start gains.

The implemented loop's gains act on what the controller measures (``[e_q; ê_v]``, :mod:`lmi.implemented`),
which is output feedback: with a common Lyapunov matrix the decay and bounded-real conditions are
bilinear in (P, F), and the convex sufficient conditions for static output feedback that we tried are
infeasible for this loop (README, "LMI synthesis for the implemented loop"). Each condition is an LMI in
P for fixed gains (the certificate of :mod:`lmi.loop_certificate`) and an LMI in the gains for fixed P.
:func:`refine` alternates the two, from start gains the certificate accepts:

1. **P step.** For the current gains, the least γ of the implemented-loop certificate (decay ρ per
   sample, ℓ2 gain γ from the held torque disturbance to the performance output ``[e_q; W u]``), then
   the analytic centre P of its LMIs at γ·1.1 rounded up to 2 digits (an interior point: the next step
   has room, and the point does not depend on the solver's path).
2. **F step.** For that P, every vertex pair's gains ``F_ik`` separately (they no longer share a
   variable): the least γ of the pair's decay and bounded-real LMIs (Schur forms, linear in F for fixed
   P), then the analytic centre of that pair's gains at the rounded level, rounded to
   :data:`DIGITS` significant digits.

Both steps keep the previous gains feasible at their levels, so a round cannot raise the least γ by
more than the two steps' rooms (about 16 %, and the gains' rounding); the best gains seen are returned.
The coordinates are the certificate's for gains that follow the inertia (the delayed command as an
acceleration): for start gains that do not change with the E vertex the certificate itself uses
torque units, so the start's γ here can differ from its certificate's (the result is certified anew).

It is a local method: it improves the start's certified γ, it does not find the best gains, and it
optimises the certified bound (the worst-case ℓ2 gain, which peaks near the loop's resonance), not the
RMSE of a particular disturbance. The gains it returns are then certified like any other: by
:func:`lmi.loop_certificate.certify` (and, in the lmi stage, by Theorem 1 and the sampled-loop check
too).
"""
from __future__ import annotations

import math
import time
from typing import Callable, Sequence

import numpy as np

from . import loop_certificate as lc
from .affine import probed_lmi_block
from .center import Barrier, CenteringError, central_point
from .implemented import Chain, loop_matrices
from .options import SYNTHESIS_DEFAULTS
from .rounding import ceil_significant, round_matrix

DIGITS = 7           # significant digits of each step's gains (entry's row and column scale): differences
                     # of round-off size between machines then almost never reach the next round
F_ROOM = 0.05        # the F step's gains are the centre at its least γ (1 + 5 %), rounded up to 3 digits
CENTRE_STEPS = 2000  # Newton steps per centring: from the solver's P, near the boundary, the two-link
                     # P step needs about 200 (196–217 under different BLAS kernels), center.NEWTON_MAX
ITERATIONS = SYNTHESIS_DEFAULTS["iterations"]   # P–F rounds at most
TOLERANCE = SYNTHESIS_DEFAULTS["tolerance"]     # stop when a round lowers the least γ by less than this fraction


class StartError(ValueError):
    """The start gains cannot start the alternation: the implemented-loop certificate has no P for them."""


def _pair_parts(A_vertices, E_vertices, B, D, chain: Chain, start) -> tuple[dict, np.ndarray, float, tuple]:
    """The open-loop parts ``(𝒜, ℬ, 𝒢, H)`` of every pair in the certificate's coordinates for gains that
    follow the inertia: the delayed command as an acceleration ``M_k⁻¹ u`` (with one period of delay),
    then the diagonal powers of two that balance the start gains' worst loop. Also the rows selecting
    e_q in those coordinates, and the start's worst frozen radius and its pair."""
    B, D = np.asarray(B, float), np.asarray(D, float)
    n = B.shape[1]
    parts, radii = {}, {}
    for i, Ai in enumerate(A_vertices):
        for k, Ek in enumerate(E_vertices):
            Acal, Bcal, Gw, H = loop_matrices(Ai, Ek, B, D, chain)
            N = Acal.shape[0]
            T, Ti = lc.acceleration_similarity(Ek, N, n) if chain.delay else (np.eye(N), np.eye(N))
            At, Bt, Gt, Ht = parts[(i, k)] = (T @ Acal @ Ti, T @ Bcal, T @ Gw, H @ Ti)
            radii[(i, k)] = float(np.max(np.abs(np.linalg.eigvals(At - Bt @ start[i][k] @ Ht))))
    worst = max(radii, key=radii.get)
    At, Bt, _, Ht = parts[worst]
    s = lc.balancing(At - Bt @ start[worst[0]][worst[1]] @ Ht)
    S, Si = np.diag(s), np.diag(1.0 / s)
    hat = {pr: (Si @ At @ S, Si @ Bt, Si @ Gt, Ht @ S) for pr, (At, Bt, Gt, Ht) in parts.items()}
    Cq = np.zeros((n, len(s)))
    Cq[:, :n] = np.eye(n)
    return hat, Cq @ S, radii[worst], worst


def _p_step(hat: dict, Cq, F: dict, rho: float, weight: float):
    """``(least γ, centred P, None)`` of the certificate's LMIs for the gains ``F`` (γ scaled by 10⁴), or
    ``(γ or None, None, why)`` when the certificate's solve or the centre fails (never the solver's own
    P: its last digits follow the BLAS kernel)."""
    loops = [(pr, At - Bt @ F[pr] @ Ht, Gt) for pr, (At, Bt, Gt, Ht) in hat.items()]
    Cs = [lc.performance_rows(Cq, F[pr], hat[pr][3], weight) for pr in hat]
    one = np.ones(loops[0][1].shape[0])
    P, g, _ = lc.solve_common_lyapunov(loops, Cs, one, rho)
    if P is None or g is None:
        return None, None, "the certificate's solve failed"
    # the centre is found in coordinates where the solver's P is the identity (the same point: the
    # barrier is invariant under that congruence up to a constant), where Newton's method is well scaled
    try:
        L = np.linalg.cholesky((P + P.T) / 2)
        Lt, Lti = L.T, np.linalg.inv(L.T)
        moved = [(pr, Lt @ At @ Lti, Lt @ Gt) for pr, At, Gt in loops]
        Pc = lc.centred_lyapunov(np.eye(len(one)), one, moved, [Ci @ Lti for Ci in Cs], rho,
                                 ceil_significant(g * lc.CENTRE_ROOM, 2), max_steps=CENTRE_STEPS)
    except (CenteringError, np.linalg.LinAlgError) as exc:
        return g, None, f"the P step's centre failed ({exc})"
    P = L @ Pc @ L.T
    return g, (P + P.T) / 2, None


def _f_step_pair(parts, Cq, F0: np.ndarray, L: np.ndarray, rho: float, weight: float):
    """The pair's gains for the fixed P = L Lᵀ: least γ of its decay and bounded-real LMIs in the
    coordinates where P is the identity, then the centre at that γ with room. Returns ``(F, level)`` or
    ``(F0, None)`` when the small problem or its centre fails (the pair keeps its gains)."""
    At, Bt, Gt, Ht = parts
    Lt = L.T
    Lti = np.linalg.inv(Lt)
    A, Bm, G, H, Cq = Lt @ At @ Lti, Lt @ Bt, Lt @ Gt, Ht @ Lti, Cq @ Lti
    n, m = F0.shape
    N = A.shape[0]
    # F = F0 + Db X Dh: X in units where Bm Db and Dh H have unit columns and rows
    Db = np.diag(1.0 / np.linalg.norm(Bm, axis=0))
    Dh = np.diag(1.0 / np.linalg.norm(H, axis=1))
    nx = n * m

    def gains(x):
        return F0 + Db @ x[:nx].reshape(n, m) @ Dh

    def blocks(x, gamma=None):
        """The certificate's Schur forms (lmi.loop_certificate.schur_inequalities) at P = I."""
        F = gains(x)
        return lc.schur_inequalities(np.eye(N), A - Bm @ F @ H, G, lc.performance_rows(Cq, F, H, weight),
                                     rho, x[nx] if gamma is None else gamma)

    def decay(x):
        return blocks(x, 1.0)[0]

    def brl(x, gamma=None):
        return blocks(x, gamma)[1]

    nv = nx + 1
    objective = np.zeros(nv)
    objective[nx] = 1.0
    x, _ = lc.solve_blocks(nv, [probed_lmi_block(decay, nv), probed_lmi_block(brl, nv)], objective)
    if x is None or not x[nx] > 0:
        return F0, None
    level = ceil_significant(float(x[nx]) * (1.0 + F_ROOM), 3)
    try:
        bar = Barrier.build(nx, [probed_lmi_block(lambda y: decay(np.r_[y, 0.0]), nx),
                                 probed_lmi_block(lambda y: brl(np.r_[y, 0.0], level), nx)])
        y = central_point(bar, x[:nx], None, 1.0, max_steps=CENTRE_STEPS).x
    except (CenteringError, np.linalg.LinAlgError):
        return F0, None
    return round_matrix(gains(np.r_[y, 0.0]), DIGITS), level


def refine(A_vertices: Sequence, E_vertices: Sequence, B, D, gains, chain: Chain, rho: float = 0.995, *,
           effort_weight: float = 0.0, iterations: int = ITERATIONS, tolerance: float = TOLERANCE,
           progress: Callable[[str], None] | None = None) -> dict:
    """Lower the implemented-loop certificate's γ of ``gains`` by P–F alternation (module docstring).

    Parameters
    ----------
    A_vertices, E_vertices, B, D : array_like
        The T-S vertex matrices of design.json (error coordinates).
    gains : array_like
        Start gains ``F[i][k]`` (n×2n per vertex pair) or one n×2n matrix: the certificate must hold
        for them at ``rho``.
    chain : Chain
        The implemented loop (:meth:`Chain.of`).
    rho : float
        The decay per sample every iterate keeps, in (0, 1].
    effort_weight : float
        W ≥ 0 rad/(N m): γ bounds the gain to ``[e_q; W u]`` (as :func:`lmi.loop_certificate.certify`).
    iterations : int
        At most this many P–F rounds (≥ 1).
    tolerance : float
        Stop when a round lowers the least γ by less than this fraction of it.
    progress : callable, optional
        Receives one line per round.

    Returns
    -------
    dict
        ``gains`` (array n_A × n_E × n × 2n, the best round's, rounded to :data:`DIGITS` digits; the
        start's own numbers when no round lowers γ),
        ``gamma_start`` and ``gamma`` (the certificate's least γ, rad per N m, of the start and of
        those gains, before the certificate's own rounding), ``history`` (per round: the P step's least
        γ and the worst pair's F-step level), ``rounds``, ``stopped`` (why) and ``time``.

    Raises
    ------
    StartError
        (a ValueError) For start gains the alternation cannot start from: a frozen loop's radius is at
        least ρ, or the certificate's solve or its centre fails for them.
    ValueError
        For options out of range.

    Examples
    --------
    >>> chain = Chain.of({"velocity": "difference", "velocity_filter_hz": 200.0, "delay_steps": 1}, 1e-3)
    >>> out = refine(d["A_vertices"], d["E_vertices"], d["B"], d["D"], d["gains"], chain)  # doctest: +SKIP
    >>> out["gamma"] < out["gamma_start"]                                                  # doctest: +SKIP
    True
    """
    if not 0 < rho <= 1:
        raise ValueError(f"rho must lie in (0, 1], got {rho}")
    if not (effort_weight >= 0 and math.isfinite(effort_weight)):
        raise ValueError(f"effort_weight must be a finite number >= 0, got {effort_weight}")
    if isinstance(iterations, bool) or not isinstance(iterations, int) or iterations < 1:
        raise ValueError(f"iterations must be an integer >= 1, got {iterations!r}")
    if not 0 <= tolerance < 1:
        raise ValueError(f"tolerance must lie in [0, 1), got {tolerance}")
    t0 = time.perf_counter()
    G0 = np.asarray(gains, float)
    nA, nE = len(A_vertices), len(E_vertices)
    start = G0 if G0.ndim == 4 else np.broadcast_to(G0, (nA, nE) + G0.shape)
    hat, Cq, radius, pair = _pair_parts(A_vertices, E_vertices, B, D, chain, start)
    if radius >= rho:
        raise StartError(f"the start gains' frozen loop at vertex pair {list(pair)} has spectral radius "
                         f"{radius:.4g} >= rho = {rho}: no certificate to refine from")
    F = {pr: np.array(start[pr[0]][pr[1]], float) for pr in hat}
    rho_s = rho * (1.0 - lc.SOLVE_SHRINK)
    say = progress or (lambda line: None)
    g, P, why = _p_step(hat, Cq, F, rho_s, effort_weight)
    if P is None:
        raise StartError(f"no P step for the start gains at rho = {rho} ({why}): nothing to refine from")
    history = []
    best = (g, {pr: F[pr].copy() for pr in F})
    g_start = g
    stopped = f"{iterations} rounds"
    for r in range(iterations):
        t1 = time.perf_counter()
        L = np.linalg.cholesky(P)      # P is a centre, positive definite with margin
        levels = []
        for pr in hat:
            F[pr], level = _f_step_pair(hat[pr], Cq, F[pr], L, rho_s, effort_weight)
            levels.append(level)
        g_new, P_new, why = _p_step(hat, Cq, F, rho_s, effort_weight)
        moved = [v for v in levels if v is not None]
        history.append({"round": r + 1, "gamma": None if g_new is None else g_new / lc.ANGLE_SCALE,
                        "f_step_worst_level": (ceil_significant(max(moved) / lc.ANGLE_SCALE, 3) if moved
                                               else None),
                        "pairs_kept": len(levels) - len(moved), "time": time.perf_counter() - t1})
        say(f"  round {r + 1}: least gamma {('%.5g' % (g_new / lc.ANGLE_SCALE)) if g_new else 'none'} "
            f"rad/(N m) ({time.perf_counter() - t1:.1f} s)")
        if g_new is not None and g_new < best[0]:
            best = (g_new, {pr: F[pr].copy() for pr in F})
        if P_new is None:
            stopped = f"round {r + 1}: {why} (the best round so far is kept)"
            break
        if g_new > g:
            stopped = f"round {r + 1}: least gamma rose (the best round so far is kept)"
            break
        if g - g_new < tolerance * g:
            stopped = f"round {r + 1}: least gamma fell by less than {tolerance:g} of it"
            break
        g, P = g_new, P_new
    out = np.array([[best[1][(i, k)] for k in range(nE)] for i in range(nA)])
    return {"gains": out, "gamma_start": g_start / lc.ANGLE_SCALE, "gamma": best[0] / lc.ANGLE_SCALE,
            "history": history, "rounds": len(history), "stopped": stopped, "rho": rho,
            "effort_weight": float(effort_weight), "time": time.perf_counter() - t0}
