"""The sampled-loop check: every vertex loop, with the controller held over ``dt`` (ZOH).

:func:`sampled_check` takes the vertex matrices, the gains ``F_ik``, ``dt`` and ``zoh_rho_max``
(optionally ``D``, ``C_z1`` and ζ), discretises every frozen vertex loop exactly (:func:`zoh`) and
returns a JSON-ready dict: the worst spectral radius of ``Ad − Bd F_ik`` and its pair, the slowest
continuous mode, the static disturbance gain and, given ``D`` and ``C_z1``, the worst ℓ2 gain of the
sampled loops (``hinf_worst``, by the frequency sweep :func:`hinf_sweep`, independent of the LMIs:
no P1, no solver). ``passes`` is the verdict: radius ≤ ``zoh_rho_max`` and, when ζ is given,
``hinf_worst`` ≤ ζ. It covers the frozen vertex loops only, not the time-varying blended loop.

The discretisation, the sweep's grid and its accuracy: docs/lmi.md, "The sampled-loop check".
"""
from __future__ import annotations

import math

import numpy as np


TAYLOR_TERMS = 16     # of exp(Y) for ‖Y‖∞ ≤ 1/4 after scaling: remainder below 1e-21 relative


def expm_stack(X: np.ndarray) -> np.ndarray:
    """``exp`` of each matrix of a stack ``(..., m, m)``: scaling and squaring of a Taylor polynomial,
    vectorised over the stack (scipy's expm loops in Python per matrix: 18,432 ZOH matrices of the
    three-link check took minutes, this takes well under a second). Each matrix is scaled by its own
    ``2^-s`` so that ``‖X 2^-s‖∞ ≤ 1/4`` and squared ``s`` times."""
    X = np.asarray(X, float)
    shape = X.shape
    X = X.reshape((-1,) + shape[-2:])
    norm = np.max(np.sum(np.abs(X), axis=-1), axis=-1)
    s = np.maximum(0, np.ceil(np.log2(np.maximum(norm, 1e-300) / 0.25))).astype(int)
    Y = X / (2.0 ** s)[:, None, None]
    I = np.broadcast_to(np.eye(shape[-1]), Y.shape)
    R = I.copy()
    for j in range(TAYLOR_TERMS, 0, -1):  # Horner: I + Y/1 (I + Y/2 (I + …))
        R = I + (Y @ R) / j
    for step in range(int(s.max(initial=0))):
        sq = s > step
        R[sq] = R[sq] @ R[sq]
    return R.reshape(shape)


def zoh(A: np.ndarray, B: np.ndarray, E: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold discretisation of ``E ẋ = A x + B u`` at ``dt``: ``(Ad, Bd)``. ``A`` and ``E``
    may be stacks ``(..., N, N)`` (one discretisation per frozen loop, vectorised), ``B`` is ``N × m``."""
    A, E, B = (np.asarray(a, float) for a in (A, E, B))
    N, m = B.shape
    lead = np.broadcast_shapes(A.shape[:-2], E.shape[:-2])
    Z = np.zeros(lead + (N + m, N + m))
    Z[..., :N, :N] = np.linalg.solve(np.broadcast_to(E, lead + (N, N)), np.broadcast_to(A, lead + (N, N)))
    Z[..., :N, N:] = np.linalg.solve(np.broadcast_to(E, lead + (N, N)), np.broadcast_to(B, lead + (N, m)))
    X = expm_stack(Z * dt)
    return X[..., :N, :N], X[..., :N, N:]


GRID_UNIFORM = 20001   # points on [0, π]
GRID_CLUSTER = 400     # geometric points towards each end, from 1e-9 to 1e-1 rad away


def _sigma(Phi, Bw, C1, theta: np.ndarray) -> np.ndarray:
    """σ_max of ``C1 (e^{jθ} I − Φ)⁻¹ Bw`` at every θ, by a linear solve per point."""
    N = Phi.shape[0]
    z = np.exp(1j * np.asarray(theta, float))[:, None, None]
    G = np.linalg.solve(z * np.eye(N)[None] - Phi[None], np.broadcast_to(Bw, (len(z),) + Bw.shape))
    return np.linalg.norm(C1[None] @ G, ord=2, axis=(1, 2))


def _sigma_modal(Phi, Bw, C1):
    """A fast evaluator of the same σ_max through the eigendecomposition ``Φ = V Λ V⁻¹`` (the grid
    has ~2·10⁴ points per pair), or the solve-based one when V is ill-conditioned."""
    lam, V = np.linalg.eig(Phi)
    if np.linalg.cond(V) > 1e6:
        return lambda theta: _sigma(Phi, Bw, C1, theta)
    L, R = C1 @ V, np.linalg.solve(V, Bw)
    p, n = L.shape[0], R.shape[1]
    LR = (L.T[:, :, None] * R[:, None, :]).reshape(len(lam), p * n)   # mode k's term L[:, k] R[k, :]

    def f(theta):
        z = np.exp(1j * np.asarray(theta, float))
        G = ((1.0 / (z[:, None] - lam[None, :])) @ LR).reshape(len(z), p, n)   # (t, p, n), one product
        if n == 2:  # the largest eigenvalue of the 2×2 Hermitian GᴴG, in closed form, from G's columns
            g0, g1 = G[:, :, 0], G[:, :, 1]
            a = np.sum(g0.real ** 2 + g0.imag ** 2, axis=1)
            d = np.sum(g1.real ** 2 + g1.imag ** 2, axis=1)
            b = np.sum(g0.conj() * g1, axis=1)
            top = (a + d) / 2 + np.sqrt(((a - d) / 2) ** 2 + np.abs(b) ** 2)
        else:
            top = np.linalg.eigvalsh(np.swapaxes(G.conj(), 1, 2) @ G)[:, -1]
        return np.sqrt(np.maximum(top, 0.0))
    return f


REFINE_SHARE = 0.9  # grid peaks below this share of the best are not refined: refinement on this grid
                    # moves a peak by far less than the remaining 10 %


def _hinf_grid(Phi, Bw, C1) -> tuple[np.ndarray, np.ndarray] | tuple[float, float]:
    """σ_max on the sweep's grid, ``(θ, σ)``; ``(inf, θ of the unstable pole)`` when Φ is not Schur."""
    eig = np.linalg.eigvals(Phi)
    if np.max(np.abs(eig)) >= 1:
        return math.inf, float(np.abs(np.angle(eig[np.argmax(np.abs(eig))])))
    near = np.geomspace(1e-9, 1e-1, GRID_CLUSTER)
    poles = np.abs(np.angle(eig))
    theta = np.unique(np.clip(np.concatenate([
        np.linspace(0.0, math.pi, GRID_UNIFORM), near, math.pi - near,
        poles, poles - 1e-6, poles + 1e-6]), 0.0, math.pi))
    return theta, _sigma_modal(Phi, Bw, C1)(theta)


def _hinf_refine(Phi, Bw, C1, theta: np.ndarray, g: np.ndarray) -> tuple[float, float]:
    """The largest local maxima of the grid values ``g`` refined by a bounded scalar search between
    their neighbours, every value from here on by the direct solve: ``(gain, θ)``."""
    from scipy.optimize import minimize_scalar

    gp = np.concatenate([[-np.inf], g, [-np.inf]])
    peaks = np.flatnonzero((g >= gp[:-2]) & (g >= gp[2:]))
    peaks = peaks[np.argsort(-g[peaks])][:4]
    peaks = peaks[g[peaks] >= REFINE_SHARE * g[peaks[0]]]
    best, best_t = -1.0, 0.0
    for j in peaks:
        gj = float(_sigma(Phi, Bw, C1, theta[j:j + 1])[0])
        if gj > best:
            best, best_t = gj, float(theta[j])
        lo, hi = theta[max(j - 1, 0)], theta[min(j + 1, len(theta) - 1)]
        if hi <= lo:
            continue
        r = minimize_scalar(lambda t: -_sigma(Phi, Bw, C1, np.array([t]))[0], bounds=(lo, hi),
                            method="bounded", options={"xatol": 1e-12})
        if -r.fun > best:
            best, best_t = float(-r.fun), float(r.x)
    return best, best_t


def hinf_sweep(Phi, Bw, C1) -> tuple[float, float]:
    """ℓ2 gain of ``x⁺ = Φx + Bw w, p = C1 x`` by frequency sweep: ``(gain, θ at the peak)`` with θ in
    rad per sample (ω = θ/dt). ``inf`` when Φ is not Schur stable."""
    Phi, Bw, C1 = (np.asarray(X, float) for X in (Phi, Bw, C1))
    theta, g = _hinf_grid(Phi, Bw, C1)
    if not isinstance(theta, np.ndarray):
        return theta, g
    return _hinf_refine(Phi, Bw, C1, theta, g)


def worst_hinf(loops) -> tuple[float, int, float]:
    """The worst :func:`hinf_sweep` gain over ``loops`` (``(Φ, Bw, C1)`` triples, at least one):
    ``(gain, index, θ)``. Only the loops whose grid peak is within :data:`REFINE_SHARE` of the best
    grid peak are refined (refinement moves a peak by far less than the remaining 10 %, the same rule
    as within a loop); their grids are the only ones kept, pruned as the best peak rises."""
    if not loops:
        raise ValueError("worst_hinf needs at least one loop")
    kept, top = [], -1.0                           # (index, θ, σ, grid peak) of the candidates
    for j, (Phi, Bw, C1) in enumerate(loops):
        theta, g = _hinf_grid(Phi, Bw, C1)
        if not isinstance(theta, np.ndarray):
            return theta, j, g                     # unstable: the gain is infinite
        peak = float(np.max(g))
        if peak >= REFINE_SHARE * top:
            kept.append((j, theta, g, peak))
        if peak > top:
            top = peak
            kept = [c for c in kept if c[3] >= REFINE_SHARE * top]
    best, best_j, best_t = -1.0, -1, 0.0
    for j, theta, g, _ in kept:
        Phi, Bw, C1 = loops[j]
        h, t = _hinf_refine(Phi, Bw, C1, theta, g)
        if h > best:
            best, best_j, best_t = h, j, t
    return best, best_j, best_t


SWEEP_RECORD_PAIRS = 256  # above this many pairs the (informational) ℓ2-gain sweep is skipped


def sampled_check(A_vertices, E_vertices, B, gains, dt: float, rho_max: float, D=None, C1=None,
                  zeta: float | None = None) -> dict:
    """Largest ZOH eigenvalue modulus over all vertex pairs, the slowest continuous mode and, with
    ``D`` and ``C1`` (``C_z1``, p×2n), the worst ℓ2 gain of the sampled frozen loops.

    ``gains[i][k]`` is F_ik (n×2n). With ``zeta`` the sampled gain must be ≤ ζ for ``passes`` (the
    ``[design].sampled_hinf`` acceptance); otherwise it is only recorded. Returns a JSON-ready dict
    (``passes`` is the verdict).
    """
    B = np.asarray(B, float)
    pairs = len(A_vertices) * len(E_vertices)
    # the sweep is a few ms per pair: recorded for information on small models, always when it is the
    # [design].sampled_hinf acceptance
    sweep = D is not None and C1 is not None and (zeta is not None or pairs <= SWEEP_RECORD_PAIRS)
    hinf, hinf_pair, hinf_theta = -1.0, None, None
    worst, worst_pair = -1.0, None
    worst_re, worst_re_pair = -np.inf, None
    n = B.shape[1]
    static = 0.0
    Av = np.asarray(A_vertices, float)
    Ev = np.asarray(E_vertices, float)
    Fv = np.asarray(gains, float)                      # (n_A, n_E, n, 2n)
    nA, nE = len(Av), len(Ev)
    with_D = D is not None and C1 is not None
    Bfull = np.hstack([B, np.asarray(D, float)]) if with_D else B
    C1v = np.asarray(C1, float) if with_D else None
    swept = []                                         # the sampled loops of the ℓ2-gain sweep
    for i in range(nA):  # one A corner at a time: all E vertices in one vectorised step
        Ad, BB = zoh(Av[i][None], Bfull, Ev, dt)
        Bd, Bw = BB[..., :n], BB[..., n:]              # u and the held disturbance w, one exponential
        Phi = Ad - Bd @ Fv[i]
        rho = np.max(np.abs(np.linalg.eigvals(Phi)), axis=-1)
        k = int(np.argmax(rho))
        if rho[k] > worst:
            worst, worst_pair = float(rho[k]), [i, k]
        Acl = Av[i][None] - B[None] @ Fv[i]
        re = np.max(np.linalg.eigvals(np.linalg.solve(Ev, Acl)).real, axis=-1)
        k = int(np.argmax(re))
        if re[k] > worst_re:
            worst_re, worst_re_pair = float(re[k]), [i, k]
        # steady state of E ė = (A − BF) e + B w: how far a constant unit torque pushes the angles
        st = np.linalg.norm(np.linalg.solve(Acl, np.broadcast_to(B, (nE,) + B.shape))[:, :n], 2, axis=(-2, -1))
        static = max(static, float(np.max(st)))
        if sweep:
            swept += [(Phi[k], Bw[k], C1v) for k in range(nE)]
    if swept:
        hinf, j, hinf_theta = worst_hinf(swept)
        hinf_pair = [j // nE, j % nE]
    out = {
        "dt": dt,
        "method": "zero-order hold, exact discretisation of each frozen vertex loop E_k^-1(A_i - B F_ik)",
        "worst_modulus": worst,
        "worst_pair": worst_pair,
        "rho_max": rho_max,
        "passes": bool(worst <= rho_max),
        "worst_continuous_real_part": worst_re,
        "worst_continuous_pair": worst_re_pair,
        "static_disturbance_gain": static,
        "static_disturbance_gain_meaning": "max over vertex pairs of ||angle error|| per N m of constant "
                                           "torque disturbance (the PD baseline [1000 I, 30 I] has 1.0e-3)",
    }
    if D is not None and C1 is not None and not sweep:
        out["hinf_skipped"] = (f"{pairs} vertex pairs > {SWEEP_RECORD_PAIRS}: the l2-gain sweep is only run "
                               "when [design].sampled_hinf makes it an acceptance test")
    if hinf_pair is not None:
        out.update({
            "hinf_worst": hinf,
            "hinf_worst_pair": hinf_pair,
            "hinf_worst_frequency": hinf_theta / dt,  # rad/s (π/dt is the Nyquist frequency)
            "hinf_method": "l2 gain of e[k+1] = (Ad - Bd F_ik) e[k] + Bw w[k], p[k] = C_z1 e[k] (w held): "
                           "max singular value over a dense unit-circle sweep (uniform, clustered at "
                           "z = 1 and z = -1, pole arguments), local maxima refined; sum |p|^2 / sum "
                           "|w|^2, comparable with the continuous L2 gain without a dt factor",
        })
        if zeta is not None:
            out["hinf_bound"] = zeta
            out["hinf_passes"] = bool(hinf <= zeta)
            out["passes"] = bool(out["passes"] and out["hinf_passes"])
    return out
