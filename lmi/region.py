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

The initial tracking error ``ε₀ = [e_q; e_dq]`` enters the loop state ``ξ₀ = S ε₀ + s_r``: the harness
measures a zero velocity at the first sample, so the measured velocity error starts at ``−dq_r(0)``
(``s_r``, zero for a task that starts at rest), the integral starts at zero and, in the *warm start*
(``[scenario.sensing].first_command = "feedforward"``), the command before the first one is the
feedforward, so the delayed slot starts at zero. By the triangle inequality in √V, ε₀ is admitted when
``√(ε₀ᵀ SᵀPS ε₀) ≤ √c − max √V(s_r)``: the ellipse ``{ε : εᵀ R ε ≤ 1}`` of design.json's
``certified_region``, with the largest angle error per joint it admits alone (the others zero),
``1/√R_jj``. In the *cold start* (the harness's default) no torque acts before the first command and
the delayed slot holds ``−u_ff(0)`` too (``s₀``, bounded like the feedforward); ``cold_start`` says
whether any start is left, and gives its ellipse ``R`` when one is.

Bounded inputs: a torque disturbance ``|w_j| ≤ w̄_j`` and the encoder's rounding ``|n_j| ≤ Δ/2`` add at
most ``g_w = max ‖P^½ 𝒢 w‖`` and ``g_n = max ‖P^½ 𝒩 n‖`` to √V per sample (maxima over the vertex
loops and the corners of the input box: convex). The rounding also reaches the command directly
(``−F H_n n``), which takes ``r_j = max Σ|F H_n|_j Δ/2`` off each joint's budget: the level ``c_in`` of
those smaller budgets. So ``√V_{k+1} ≤ ρ √V_k + g`` and, when ``g ≤ (1 − ρ)√c_in``, the level set
``{V ≤ c_in}`` stays invariant with the inputs and no command saturates; √V then ends below
``g/(1 − ρ)``, which bounds ``|e_q,j|`` by ``g/(1 − ρ)·√(P⁻¹)_jj`` (the ultimate bound, an
input-to-state bound valid for any blend of the vertex loops, unlike :mod:`lmi.quantization`'s per-loop
ℓ1 bound). Without that invariance nothing keeps the state in the level set, and no ultimate bound is
proved (``ultimate_e_q`` is null). ρ is the least decay this P proves (bisection, proved by
:func:`lmi.loop_certificate.prove`).

What it does not cover: the same frozen-vertex reading as the certificate (design.json's
``sampled_blend`` finds the sampled loop outside the hull of the vertex loops by far more than P
tolerates), the nominal plant only (another member's feedforward mismatch is a further disturbance),
the memberships of the measured state, and the feedforward's lag under delay (a disturbance too).
:data:`ASSUMES` says it in design.json.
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
    "in their hull: see sampled_blend)",
    "the memberships of the feedback and the feedforward at the true state (the controller takes them at the "
    "measured one, a period early under delay: see measured_premises); the warm start's first command is taken "
    "at the reference x_r(0), not at x(0)",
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

    from tsfuzzy.defaults import DEFAULT_DT, DEFAULT_DURATION

    sc = model.get("scenario") or {}
    dt, T = float(sc.get("dt", DEFAULT_DT)), float(sc.get("duration", DEFAULT_DURATION))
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
    for rate in (r, hi):
        if prove(P, scale, loops, C, rate, None)["holds"]:
            return rate
    raise ValueError(f"the certificate's P does not prove decay at rho = {hi:.6g}")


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
    worst_row, direct = np.zeros(n), np.zeros(n)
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
            direct = np.maximum(direct, np.abs(K @ Hn).sum(axis=1))   # the rounding's share of the command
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
    # the initial state: ξ₀ = S ε₀ + s_r (+ s₀ in the cold start)
    S = np.zeros((size, N2))
    S[at["e"]] = np.eye(N2)
    s_r = np.zeros(size)
    if chain.difference:
        S[at["q_prev"], :n] = np.eye(n)
        dq0 = references[0][0][n:, 0]          # the harness measures v = 0 at k = 0: the error is -dq_r(0)
        s_r[at["q_prev"]] = chain.dt * dq0
        if chain.pole:
            s_r[at["v_prev"]] = -dq0
        if chain.lowpass:   # the controller's low-pass starts at the first estimate, as the filter does
            s_r[at["w_prev"]] = -dq0
    else:                   # exact velocity: the filter and the low-pass start at the first one, e_dq(0)
        for block in ("v_prev", "w_prev"):
            if block in at:
                S[at[block], n:] = np.eye(n)
    warm = cold = 0.0   # without a delay the cold start is the warm one
    for k in range(len(E_v)):
        T, _ = similarity(k)
        warm = max(warm, float(np.linalg.norm(Psq @ (T @ s_r))))
        cold = max(cold, warm)
        if chain.delay:
            for corner in _corners(n):
                s0 = s_r.copy()
                s0[at["u"]] = -corner * ff_first
                cold = max(cold, float(np.linalg.norm(Psq @ (T @ s0))))
    radius = math.sqrt(c)
    if warm >= radius:
        raise ValueError(f"the task's initial velocity alone leaves the region (sqrt V {warm:.4g} of {radius:.4g})")
    slice_ = S.T @ Pt @ S
    R = slice_ / (radius - warm) ** 2
    # bounded inputs: the level set of the budgets less the rounding's direct share of the command
    step = 2.0 * math.pi / counts if counts else 0.0
    amp = np.broadcast_to(np.asarray(disturbance or [0.0] * n, float), (n,))
    g_w = _input_gain(Psq, w_inputs, amp)
    g_n = _input_gain(Psq, n_inputs, np.full(n, step / 2.0))
    left = budget - direct * step / 2.0
    c_in = float(min(np.min(np.where(left > 0, left, 0.0) ** 2 / worst_row), np.min(margin ** 2 / diagQ)))
    room = (1.0 - rho) * math.sqrt(c_in)
    invariant = bool(g_w + g_n <= room)
    sd = np.sqrt(np.diag(Q)[:n])
    up = lambda v: [ceil_significant(float(x), DIGITS) for x in v]  # noqa: E731
    ultimate = ({"rounding": up(g_n / (1.0 - rho) * sd), "rounding_and_disturbance": up((g_n + g_w) / (1.0 - rho) * sd)}
                if invariant else None)
    return {
        "R": R.tolist(),
        "max_angle_error": [_floor_significant(1.0 / math.sqrt(R[j, j])) for j in range(n)],
        "level": c,
        "initial_velocity": {"sqrt_V": warm, "meaning": "the first sample's measured velocity error -dq_r(0) (the "
                                                          "harness measures zero velocity at k = 0), taken off the level"},
        "cold_start": {"sqrt_V": cold, "sqrt_level": radius, "admitted": bool(cold < radius),
                       **({"R": (slice_ / (radius - cold) ** 2).tolist()} if cold < radius else {}),
                       "meaning": ("the harness's default start, no torque before the first command: the delayed slot "
                                   "holds -u_ff(0) (its vertex bound) besides the initial velocity, worth sqrt_V of the "
                                   "region's sqrt_level; when admitted, R is the ellipse of initial errors left to it")},
        "feedforward": up(ff_task),
        "feedback_budget": budget.tolist(),
        "rho": rho,
        "with_inputs": {"disturbance": [float(v) for v in amp], "encoder_counts": int(counts or 0),
                        "per_sample": {"disturbance": g_w, "rounding": g_n},
                        "rounding_command": (direct * step / 2.0).tolist(), "level": c_in, "room": room,
                        "invariant": invariant,
                        "meaning": ("the inputs' share of sqrt V per sample against the room (1 - rho) sqrt(level) the "
                                    "decay leaves on the level set of the budgets less the rounding's direct share of the "
                                    "command: invariant means that level set holds the state and no command saturates "
                                    "with the inputs")},
        "ultimate_e_q": ultimate,
        "ultimate_note": (None if invariant else "not proved: the level set is not invariant with the inputs, so "
                          "nothing keeps the state where the linear bound applies"),
        "loop": {"delay_steps": chain.delay, "velocity": "difference" if chain.difference else "exact",
                 "velocity_filter_pole": chain.pole, "velocity_lowpass_pole": chain.lowpass, "dt": chain.dt},
        "covers": ("initial tracking errors [e_q; e_dq] with e' R e <= 1 on the task's placements, in the warm start "
                   "([scenario.sensing].first_command = \"feedforward\"), the integral at zero: the frozen vertex loops "
                   "never command more than the torque limit, stay in [domain] and converge (sqrt V by rho = "
                   f"{rho:.4g} per sample) without disturbance or rounding; with them, with_inputs says whether a level "
                   "set stays invariant, and ultimate_e_q bounds |e_q| after the transient only when it does"),
        "assumes": ASSUMES,
        "method": ("largest level set of the implemented-loop certificate's V on which no vertex gain's command can "
                   "reach the torque limit minus the feedforward's vertex bound over the task (and inside [domain]), "
                   "less the first sample's velocity error (triangle inequality in sqrt V)"),
    }
