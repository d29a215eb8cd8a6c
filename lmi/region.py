"""The certified region under the torque limit, and what bounded inputs leave of it.

The implemented-loop certificate (:mod:`lmi.loop_certificate`) proves one quadratic Lyapunov function
``V = ξᵀPξ`` that decreases by ρ² per sample at every frozen vertex loop, for the loop *without* the
torque limit. Saturation leaves that loop only where the command reaches the limit. This module
finds the largest level set ``{V ≤ c}`` on which no command can reach it:

* the command is ``u_ff + u_fb``. The feedforward ``u_ff = B₂⁻¹[E_v ẋ_r − A_h x_r]`` is affine in the
  memberships, so over *any* state of the domain it is bounded, per joint, by its largest value at the
  T-S vertices, at every sample of the task (the model file's reference, at each placement of
  ``[uncertainty].reference_offsets``): :func:`feedforward_bound`. The feedback has the rest, ``b_j =
  limit_j − max |u_ff,j|``;
* at vertex pair (i, k) the feedback is ``u_fb = −F_ik H ξ`` (``f_j ξ`` per joint), and on ``{V ≤ c}``
  ``|f_j ξ| ≤ √c ‖P^{−½} f_jᵀ‖``; the bound is convex in the gains, so the vertices bound every blend.
  Hence ``c = min_j b_j² / max_ik f_j P⁻¹ f_jᵀ``, also below the domain's margins (every state of the
  level set stays in ``[domain]`` along the whole task);
* ``{V ≤ c}`` is then invariant (V decreases on it and no command saturates), and the loop converges
  in it: ρ per sample in √V.

The initial tracking error ``ε₀ = [e_q; e_dq]`` enters the loop state ``ξ₀ = S ε₀ + s₀``: the previous
measured angle equals the first one, the filter and the integral start at zero, and with one period of
delay the harness applies no torque before the first command, so the delayed slot holds ``−u_ff(0)``
(``s₀``, bounded like the feedforward). By the triangle inequality in √V, ε₀ is admitted when
``√(ε₀ᵀ SᵀPS ε₀) ≤ √c − max √V(s₀)``: the ellipse ``{ε : εᵀ R ε ≤ 1}`` of design.json's
``certified_region``, with the largest angle error per joint it admits alone (the others zero),
``1/√R_jj``.

Bounded inputs: a torque disturbance ``|w_j| ≤ w̄_j`` and the encoder's rounding ``|n_j| ≤ Δ/2`` add at
most ``g_w = max ‖P^½ 𝒢 w‖`` and ``g_n = max ‖P^½ 𝒩 n‖`` to √V per sample (maxima over the vertex
loops and the corners of the input box: convex). So ``√V_{k+1} ≤ ρ √V_k + g``: the level set stays
invariant with the inputs when ``g ≤ (1 − ρ)√c``, and √V ends below ``g/(1 − ρ)``, which bounds
``|e_q,j|`` by ``g/(1 − ρ)·√(P⁻¹)_jj`` (the ultimate bound: an input-to-state bound of the rounding,
valid for any blend of the vertex loops, unlike :mod:`lmi.quantization`'s per-loop ℓ1 bound). ρ is the
least decay this P proves (bisection, proved by :func:`lmi.loop_certificate.prove`).

What it does not cover: the same frozen-vertex reading as the certificate (the sampled blend is
outside the hull of the vertex loops by a margin this module does not bound), the nominal plant only
(another member's feedforward mismatch is a further disturbance), and the feedforward's one-period
lag under delay (a disturbance too). :data:`ASSUMES` says it in design.json.
"""
from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

import numpy as np

from .implemented import Chain, has_integral, layout, loop_matrices, measurement_noise_input
from .loop_certificate import REL_TOL, acceleration_similarity, certified_loops, prove
from .rounding import ceil_significant

BISECT = 40          # bisection steps of the least proved decay rate
DIGITS = 3           # significant digits of the reported bounds (rounded the safe way)

ASSUMES = [
    "the frozen vertex loops of the implemented-loop certificate (the time-varying blend is not proven to stay "
    "in their hull)",
    "the nominal plant (a member of [uncertainty] adds its feedforward mismatch as a disturbance)",
    "the feedforward cancels the reference in the period the command acts (under one period of delay with the "
    "sample's reference it lags one period: a disturbance, not in the region)",
    "the command saturates only through the torque limit (no rate limit); the integral's anti-windup never "
    "acts inside the region",
]


def _floor_significant(v: float, digits: int = DIGITS) -> float:
    """``v`` rounded down to ``digits`` significant digits (a region reported smaller than proved)."""
    if v <= 0 or not math.isfinite(v):
        return v
    e = math.floor(math.log10(v)) - digits + 1
    return math.floor(v / 10.0 ** e) * 10.0 ** e


def reference_samples(model: Mapping[str, Any], offsets: Sequence[Sequence[float]] | None = None
                      ) -> list[tuple[np.ndarray, np.ndarray]]:
    """``[(x_r, ẋ_r)]``, each ``(2n, steps + 1)``: the model file's reference at every sample of
    ``[scenario].duration``, once per placement (``offsets`` added to the angles; default: none)."""
    from tsfuzzy.reference import reference_function

    sc = model["scenario"]
    dt, T = float(sc["dt"]), float(sc["duration"])
    ts = np.arange(int(round(T / dt)) + 1) * dt
    f, _ = reference_function(model)
    xr, dxr = (np.asarray(v, float) for v in f.map(len(ts))(ts.reshape(1, -1)))
    n = int(model["n"])
    out = []
    for off in offsets or [[0.0] * n]:
        x = xr.copy()
        x[:n] += np.asarray(off, float)[:, None]
        out.append((x, dxr))
    return out


def feedforward_bound(A_vertices, E_vertices, B, references) -> tuple[np.ndarray, np.ndarray]:
    """``(over the task, at t = 0)``: per joint, the largest ``|u_ff,j|`` that the T-S feedforward
    ``B₂⁻¹[E_v ẋ_r − A_h x_r]`` can take at any state of the domain (its value at every vertex pair, the
    blend being convex), over every sample of ``references`` (:func:`reference_samples`) and at the first."""
    A, E, B = (np.asarray(X, float) for X in (A_vertices, E_vertices, B))
    n = B.shape[1]
    B2 = B[n:]
    task, first = np.zeros(n), np.zeros(n)
    for xr, dxr in references:
        for Ek in E:
            ex = Ek @ dxr
            for Ai in A:
                u = np.abs(np.linalg.solve(B2, (ex - Ai @ xr)[n:]))
                task = np.maximum(task, u.max(axis=1))
                first = np.maximum(first, u[:, 0])
    return task, first


def least_decay(P, scale, loops, hi: float) -> float:
    """The least ρ ≤ ``hi`` at which ``P`` proves the decay LMI at every loop (bisection, proved), rounded
    up to 4 significant digits and proved again there."""
    C = np.zeros((1, np.shape(P)[0]))   # no performance rows: the decay alone
    lo = 0.0
    for _ in range(BISECT):
        mid = 0.5 * (lo + hi)
        if prove(P, scale, loops, C, mid, None)["holds"]:
            hi = mid
        else:
            lo = mid
    r = ceil_significant(hi, 4)
    return r if prove(P, scale, loops, C, r, None)["holds"] else hi


def _corners(n: int) -> np.ndarray:
    """The sign vectors of an n-box up to a common sign (``±s`` give the same norm)."""
    return np.array([[1.0] + [1.0 if (m >> j) & 1 else -1.0 for j in range(n - 1)] for m in range(2 ** (n - 1))])


def _input_gain(Psq: np.ndarray, inputs: Sequence[np.ndarray], amplitude: np.ndarray) -> float:
    """``max ‖P^½ G a‖`` over the input matrices ``G`` and the corners ``a`` of the box ``|a_j| ≤ amplitude_j``."""
    if not np.any(amplitude):
        return 0.0
    corners = _corners(len(amplitude)) * amplitude[None, :]
    return max(float(np.max(np.linalg.norm(Psq @ G @ corners.T, axis=0))) for G in inputs)


def certified_region(ar: Mapping[str, Any], gains, chain: Chain, certificate: Mapping[str, Any], *,
                     torque_limit: Sequence[float], references, domain: Mapping[str, Sequence[float]],
                     state: Sequence[str], disturbance: Sequence[float] | None = None,
                     counts: int | None = None) -> dict:
    """The region of initial tracking errors from which the loop provably never saturates (see the module
    docstring), and the bounds the disturbance and the encoder's rounding leave.

    Parameters
    ----------
    ar : mapping
        The lmi stage's nominal arrays (``A``, ``E_lmi``, ``B``, ``D``), the ones the certificate used.
    gains : array_like
        ``F[i][k]`` of the implemented loop (n×2n, or n×3n with integral action).
    chain : Chain
        The implemented loop's chain (the certificate's).
    certificate : mapping
        design.json's ``implemented_certificate`` that holds (``P_scaled``, ``scale``, ``rho``).
    torque_limit : sequence of float
        N·m per joint (the command saturates there).
    references : list of (x_r, ẋ_r)
        The task's samples (:func:`reference_samples`).
    domain : mapping
        ``[domain]``: per state name, its ``[low, high]``.
    state : sequence of str
        The state's names (domain keys), angles then velocities.
    disturbance : sequence of float, optional
        Per joint, the amplitude bound of the held torque disturbance (N·m).
    counts : int, optional
        Encoder counts per revolution (the rounding ``|n_j| ≤ π/counts``); None or 0: exact angles.

    Returns
    -------
    dict
        ``R`` (over ``[e_q; e_dq]``, rad and rad/s), ``max_angle_error`` (rad per joint, alone),
        ``level`` (c), ``feedforward`` (N·m per joint), ``rho`` (the decay used), ``with_inputs`` (the
        disturbance's and the rounding's share of √V per sample and whether the level set stays
        invariant with them), ``ultimate_e_q`` (rad per joint: from the rounding alone, and with the
        disturbance), ``covers``, ``assumes``.

    Raises
    ------
    ValueError
        When the certificate does not hold or has no P, or the feedforward alone reaches the limit.
    """
    if not certificate.get("holds") or "P_scaled" not in certificate:
        raise ValueError("the region needs an implemented-loop certificate that holds and records its P")
    B, D = np.asarray(ar["B"], float), np.asarray(ar["D"], float)
    N2, n = B.shape
    G = np.asarray(gains, float)
    integral = has_integral(G, n)
    A_v, E_v = np.asarray(ar["A"], float), np.asarray(ar["E_lmi"], float)
    loops, _, _ = certified_loops(A_v, E_v, B, D, G, chain)
    P, scale = np.asarray(certificate["P_scaled"], float), np.asarray(certificate["scale"], float)
    rho = least_decay(P, scale, loops, float(certificate["rho"]))
    Si = np.diag(1.0 / scale)
    Pt = Si @ P @ Si                       # V in the certificate's coordinates (before the powers of two)
    Q = np.linalg.inv(Pt)
    w_eig, U = np.linalg.eigh(Pt)
    if w_eig[0] <= 0:
        raise ValueError("the certificate's P is not positive definite")
    Psq = (U * np.sqrt(w_eig)) @ U.T
    at, size = layout(chain, N2, n, integral)
    accel = certificate.get("coordinates", "").find("M_k^-1 u_k") >= 0

    def similarity(k):
        return acceleration_similarity(E_v[k], size, n) if accel else (np.eye(size), np.eye(size))

    # the feedback's rows per vertex pair, and the inputs' matrices, in the certificate's coordinates
    worst_row = np.zeros(n)
    w_inputs, n_inputs = [], []
    J, Hn = measurement_noise_input(chain, N2, n, integral)
    for i in range(len(A_v)):
        for k in range(len(E_v)):
            Acal, Bcal, Gw, H = loop_matrices(A_v[i], E_v[k], B, D, chain, integral)
            T, Ti = similarity(k)
            K = G if G.ndim == 2 else G[i][k]
            rows = K @ H @ Ti
            worst_row = np.maximum(worst_row, np.einsum("ji,ik,jk->j", rows, Q, rows))
            w_inputs.append(T @ Gw)
            n_inputs.append(T @ (J - Bcal @ K @ Hn))
    limit = np.broadcast_to(np.asarray(torque_limit, float), (n,))
    ff_task, ff_first = feedforward_bound(A_v, E_v, B, references)
    budget = limit - ff_task
    if np.any(budget <= 0):
        j = int(np.argmin(budget))
        raise ValueError(f"the feedforward alone reaches the torque limit on joint {j + 1} "
                         f"({ff_task[j]:.4g} of {limit[j]:.4g} N m)")
    c = float(np.min(budget ** 2 / worst_row))
    # the domain: every state of the level set stays inside it along the task
    names = list(state)
    lows = np.array([float(domain[s][0]) for s in names])
    highs = np.array([float(domain[s][1]) for s in names])
    margin = np.full(N2, np.inf)
    for xr, _ in references:
        margin = np.minimum(margin, np.minimum(xr.min(axis=1) - lows, highs - xr.max(axis=1)))
    if np.any(margin <= 0):
        raise ValueError("the reference leaves [domain]")
    diagQ = np.diag(Q)[:N2]
    c = min(c, float(np.min(margin ** 2 / diagQ)))
    # the initial state: ξ₀ = S ε₀ + s₀
    S = np.zeros((size, N2))
    S[at["e"]] = np.eye(N2)
    if chain.difference:
        S[at["q_prev"], :n] = np.eye(n)
    kick = 0.0
    if chain.delay:
        for k in range(len(E_v)):
            T, _ = similarity(k)
            for corner in _corners(n):
                s0 = np.zeros(size)
                s0[at["u"]] = -corner * ff_first
                kick = max(kick, float(np.linalg.norm(Psq @ (T @ s0))))
    radius = math.sqrt(c)
    R = S.T @ Pt @ S / radius ** 2
    # bounded inputs
    step = 2.0 * math.pi / counts if counts else 0.0
    g_w = _input_gain(Psq, w_inputs, np.broadcast_to(np.asarray(disturbance or [0.0] * n, float), (n,)))
    g_n = _input_gain(Psq, n_inputs, np.full(n, step / 2.0))
    room = (1.0 - rho) * math.sqrt(c)
    sd = np.sqrt(np.diag(Q)[:n])
    ultimate = {"rounding": [ceil_significant(float(v), DIGITS) for v in g_n / (1.0 - rho) * sd],
                "rounding_and_disturbance": [ceil_significant(float(v), DIGITS) for v in (g_n + g_w) / (1.0 - rho) * sd]}
    return {
        "R": R.tolist(),
        "max_angle_error": [_floor_significant(1.0 / math.sqrt(R[j, j])) for j in range(n)],
        "level": c,
        "cold_start": {"sqrt_V": kick, "sqrt_level": radius, "admitted": bool(kick < radius),
                       "meaning": ("the harness applies no torque before the first command: the delayed slot then "
                                   "holds -u_ff(0) (its vertex bound), worth sqrt_V of the sqrt_level the region has; "
                                   "R is for the warm start, the command before the first one being the feedforward")},
        "feedforward": [ceil_significant(float(v), DIGITS) for v in ff_task],
        "feedback_budget": budget.tolist(),
        "rho": rho,
        "decay_proved": True,
        "with_inputs": {"disturbance": [float(v) for v in np.broadcast_to(np.asarray(disturbance or [0.0] * n, float), (n,))],
                        "encoder_counts": int(counts or 0),
                        "per_sample": {"disturbance": g_w, "rounding": g_n}, "room": room,
                        "invariant": bool(g_w + g_n <= room)},
        "ultimate_e_q": ultimate,
        "loop": {"delay_steps": chain.delay, "velocity": "difference" if chain.difference else "exact",
                 "velocity_filter_pole": chain.pole, "dt": chain.dt},
        "covers": ("initial tracking errors [e_q; e_dq] with e' R e <= 1 on the task's placements, the previous "
                   "measured angle equal to the first, the filter and the integral at zero and (with delay) no "
                   "torque in the first period: the loop never saturates, stays in [domain] and converges "
                   f"(sqrt V by rho = {rho:.4g} per sample) without disturbance or rounding; with them, "
                   "with_inputs says whether the level set stays invariant, and ultimate_e_q bounds |e_q| after the "
                   "transient"),
        "assumes": ASSUMES,
        "method": ("largest level set of the implemented-loop certificate's V on which no vertex gain's command can "
                   "reach the torque limit minus the feedforward's vertex bound over the task (and inside "
                   "[domain]), less the first period's missing feedforward (triangle inequality in sqrt V)"),
    }
