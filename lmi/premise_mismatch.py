"""Measured premises: the gap between the memberships the controller evaluates and the plant's.

The implemented-loop certificate (:mod:`lmi.loop_certificate`) and the sampled blend (:mod:`lmi.blend`)
schedule the gains with the memberships of the *true* premise ``z_k = z(x(t_k))``. The generated controller
evaluates them, and the T-S feedforward, at the measured state ``y_k = [q_m; v_m]`` (the encoder's rounding,
the velocity by filtered difference; :class:`harness.scenario.Sensing`), and with one period of delay its
command acts during ``[t_{k+1}, t_{k+2}]``. This module bounds that mismatch rigorously and asks whether the
certificate's P tolerates it:

1. **Premise errors.** ``|q_m − q| ≤ Δ/2`` (Δ = 2π/counts). The filtered difference
   ``v_f,k = a v_f,k−1 + (1 − a)(q_m,k − q_m,k−1)/dt`` (``v_f,0 = 0``) of a signal with ``|q̈| ≤ ā`` errs by
   at most ``ā dt (1/2 + a/(1 − a)) + (1 − a) Δ/dt + a^k v̄`` (:func:`velocity_error_bound`). The mean value
   theorem with interval enclosures of each premise's gradient (:mod:`modelgen.intervals`) over the domain
   widened by these errors gives ``|ẑ_p − z_p(t_k)|``; the premise rate of :func:`lmi.blend.premise_rates`
   times ``(1 + delay) dt`` adds the motion until the end of the period the command acts in. The
   memberships clamp ẑ to the premise box, so each bound is also capped by the box's width.
2. **Gains.** ``F(z) = Σ h_i v_k F_ik`` is multilinear in z, so ``F(ẑ) − F(z) = Σ_p (ẑ_p − z_p) ∂_pF(w_p)``
   along a path through the box, and ``‖∂_pF‖`` (a multilinear function of the other premises: convex in
   each) is largest at a corner, where it is a difference of vertex gains divided by the box's width. In the
   certificate's coordinates the mismatch changes only the delayed command's row of the one-step map:
   ``Δ = −[0; M⁻¹ (F(ẑ) − F(z)) H]``, bounded in the two norms of :mod:`lmi.blend` (the certificate's scaled
   coordinates and the norm of P) and compared with the S-procedure tolerance of P
   (:func:`lmi.blend.tolerance`), alone and added to the blend's bound.
3. **Feedforward.** ``u_ff = B₂⁻¹[E(ẑ) ẋ_r − A(ẑ) x_r]`` is affine in ẑ, so its error is
   ``Σ_p |ẑ_p − z_p| |B₂⁻¹ (C_p r)|`` per joint (C_p the premise's coefficient, r the reference or its rate),
   bounded over every sample of the task (:func:`lmi.region.reference_samples`): a torque disturbance, in N·m.

The two-link numbers and what is and is not covered: docs/lmi.md, "Measured premises".
"""
from __future__ import annotations

import math
import time
from typing import Mapping, Sequence

import numpy as np

from tsfuzzy.errors import DesignError, ModelError

from .blend import (PAD, best_mu, check_design, floor3, norm_up, sup_inv_M, pad_up, interpolation_bound, norm_in,
                    p_tolerances, premise_rates, proves, rate_bound, structure)
from .implemented import Chain, has_integral, layout, loop_gains, loop_matrices
from .loop_certificate import REL_TOL, follows_inertia, certified_loops
from .rounding import ceil_significant

START_SAMPLES = 10   # the bound holds from this sample on (the filter's start v_f,0 = 0 has decayed to a^k v̄)

COVERS = [
    "the memberships and the feedforward evaluated at the measured state y_k = [q_m; v_m] of the preset's chain "
    "(encoder rounding |q_m - q| <= pi/counts, the velocity by filtered difference), against the plant's premise "
    "at the sample (the gains, as the certificate and the blend schedule them) and anywhere in the period the "
    "delayed command acts in (the feedforward)",
    "every trajectory in the domain whose acceleration stays within the bound of lmi.blend.premise_rates "
    "(torque limit, disturbance amplitude, dynamics enclosed over the domain), from the sample start_samples on",
    "the gain mismatch as a norm-bounded change of the delayed command's row of the one-step map, in the "
    "certificate's coordinates, tolerated (or not) by the certificate's P through the S-procedure, alone and "
    "added to the sampled blend's bound",
]
ASSUMES = [
    "the true state stays in the model's domain and its acceleration within acceleration_bound (the applied "
    "torque within the torque limit, the disturbance within its amplitude)",
    "no random measurement noise (noise_q, noise_dq: Gaussian, unbounded); the rounding error of each angle is "
    "any value in [-pi/counts, pi/counts] (not assumed independent or uniform)",
    "the filter has run for start_samples samples (its start v_f,0 = 0 is in the bound as a^k v_max)",
    "the feedforward's mismatch is a torque disturbance added to the scenario's: the certificate's gamma and "
    "the certified region do not include it",
]


# ---------------------------------------------------------------------------------------------------
# the measurement chain
# ---------------------------------------------------------------------------------------------------

def velocity_error_bound(chain: Chain, step: float, acceleration: float, velocity: float,
                         start: int = START_SAMPLES) -> dict:
    """A rigorous bound of ``|v_m,k − q̇(t_k)|`` (rad/s) for one joint, from sample ``start`` on.

    With ``q_m,k = q_k + n_k``, ``|n_k| ≤ Δ/2``, ``|q̈| ≤ ā``, ``|q̇| ≤ v̄``, and the chain of
    :class:`harness.scenario.Sensing`:

    * difference: ``v_k = (q_m,k − q_m,k−1)/dt`` (``v_0 = 0``), ``v_f,k = a v_f,k−1 + (1 − a) v_k``, so
      ``v_f,k − q̇_k = −a^k q̇_k + (1 − a) Σ_{i<k} a^i (v_k−i − q̇_k)``. The difference quotient is the mean of q̇
      over ``[t_{k−i−1}, t_{k−i}]``, within ``ā dt (i + 1/2)`` of ``q̇_k``, and ``(1 − a) Σ a^i (i + 1/2) ≤
      1/2 + a/(1 − a)``: the **lag** ``ā dt (1/2 + a/(1 − a))`` (reached by a constant acceleration). The
      rounding enters as ``(1 − a)/dt [n_k + Σ_{i=1}^{k−1} (a^i − a^{i−1}) n_k−i − a^{k−1} n_0]``, whose
      coefficients' absolute values sum to 2: the **rounding** ``(1 − a) Δ/dt`` (reached by n_k = Δ/2 and
      every earlier n = −Δ/2). The **start** ``a^k v̄``.
    * exact velocity through the filter: ``v_f,0 = q̇_0``; ``a^k |q̇_0 − q̇_k| + (1 − a) Σ a^i |q̇_k−i − q̇_k| ≤
      ā dt (1 − a) Σ_{i≥0} i a^i``: the lag ``ā dt a/(1 − a)``, no rounding, no start term.
    * exact velocity, no filter: 0.
    * the controller's own low-pass (pole b, ``w_0 = v_m,0``) after any of these: the lag grows by
      ``ā dt b/(1 − b)``, the rounding stays (a convex combination of the filter's), and with the difference
      the start becomes ``v̄ (b^k + (1 − b) Σ_{i=1}^{k} b^{k−i} a^i)`` (nonincreasing in k).

    Parameters
    ----------
    chain : Chain
        The implemented loop's chain (dt, difference or exact, the filter's pole a, the low-pass's b).
    step : float
        The encoder's step Δ = 2π/counts (rad), 0 for exact angles.
    acceleration : float
        ā, a bound of ``|q̈_j|`` (rad/s²).
    velocity : float
        v̄, a bound of ``|q̇_j|`` (rad/s).
    start : int
        The first sample the bound is for (k ≥ 1 with the difference).

    Returns
    -------
    dict
        ``lag``, ``rounding``, ``start`` and ``total`` (rad/s; floating point padded up).
    """
    a, dt = float(chain.pole), float(chain.dt)
    if not (0.0 <= a < 1.0 and dt > 0 and step >= 0 and acceleration >= 0 and velocity >= 0):
        raise ValueError("needs 0 <= a < 1, dt > 0 and nonnegative step, acceleration and velocity")
    if chain.difference:
        if start < 1:
            raise ValueError("with the difference the bound starts at sample 1 (v_0 = 0)")
        lag = acceleration * dt * (0.5 + a / (1.0 - a))
        rnd = (1.0 - a) * step / dt
        st = a ** start * velocity
    else:
        lag, rnd, st = acceleration * dt * a / (1.0 - a), 0.0, 0.0
    b = float(chain.lowpass)
    if b:   # the controller's own low-pass after the filter: w_k = b w_k−1 + (1 − b) v_m,k, w_0 = v_m,0
        # E_k = w_k − q̇_k = b (E_k−1 + q̇_k−1 − q̇_k) + (1 − b)(v_f,k − q̇_k): the lag grows by ā dt b/(1 − b), the
        # rounding's part is a convex combination of the filter's (no larger), and the start, from
        # |E_0| ≤ v̄ with the difference, is v̄ (b^k + (1 − b) Σ_{i=1..k} b^(k−i) a^i), nonincreasing in k
        lag += acceleration * dt * b / (1.0 - b)
        if chain.difference:
            st = velocity * (b ** start + (1.0 - b) * sum(b ** (start - i) * a ** i for i in range(1, start + 1)))
    out = {"lag": float(pad_up(lag)), "rounding": float(pad_up(rnd)), "start": float(pad_up(st))}
    out["total"] = float(pad_up(out["lag"] + out["rounding"] + out["start"]))
    return out


def _gradients(model: Mapping, s, widen: np.ndarray) -> np.ndarray:
    """``(p, 2n)``: per premise (A premises first), an upper bound of ``|∂z_p/∂x_j|`` over the domain widened by
    ``widen`` (per state), by :mod:`modelgen.intervals`."""
    import sympy as sp

    from modelgen.intervals import compile_interval

    try:
        state = list(model["state"])
        dom = model["domain"]
        lo = np.array([[float(dom[x][0]) for x in state]]) - widen[None, :]
        hi = np.array([[float(dom[x][1]) for x in state]]) + widen[None, :]
    except (KeyError, TypeError, ValueError) as exc:
        raise ModelError(f"cannot read the state or its domain ({exc})", where="model.json") from None
    syms = [sp.Symbol(x) for x in state]
    loc = {x: sym for x, sym in zip(state, syms)} | {"sinc": sp.sinc}
    out = []
    for expr in s.A_exprs + s.E_exprs:
        e = sp.sympify(expr, locals=loc)
        f = compile_interval(e, syms)
        _, _, glo, ghi = f.with_gradient(lo, hi)
        g = pad_up(np.maximum(np.abs(glo[0]), np.abs(ghi[0])))
        out.append(np.where([x in e.free_symbols for x in syms], g, 0.0))   # exactly 0 where z_p does not depend
    return np.array(out)


def premise_error_bounds(model: Mapping, s, chain: Chain, counts: int | None,
                         start: int = START_SAMPLES, acceleration: float | None = None, rates: dict | None = None) -> dict:
    """Per premise, rigorous bounds of ``|ẑ_p − z_p|``: at the sample (``at_sample``: the premise of the
    measured state against the true one at t_k) and over the period the command acts in (``while_acting``:
    against ``z_p(t)`` for any ``t ∈ [t_k, t_{k+1+delay}]``), with their parts, each capped by the premise
    box's width (the memberships clamp ẑ to the box; z stays in it). ``acceleration`` replaces the bound of
    :func:`lmi.blend.premise_rates` (then the premise rates use it too); ``rates`` is that function's value,
    when already computed.

    Returns
    -------
    dict
        ``state``: the angle and velocity error bounds (rad, rad/s, per joint; velocity parts of
        :func:`velocity_error_bound`), ``acceleration_bound``, ``rates`` (1/s); per premise lists
        ``rounding`` (the angle's rounding through the angle gradient and the rounding in the velocity
        estimate through the velocity gradient), ``velocity_estimate`` (the filter's lag and start),
        ``delay`` (the premise's rate times ``(1 + delay) dt``), ``at_sample``, ``while_acting``,
        ``width`` and ``gradient`` (``(p, 2n)``).
    """
    n = s.n
    step = 2.0 * math.pi / counts if counts else 0.0
    rates = premise_rates(model, s) if rates is None else rates
    vmax = [float(v) for v in rates["velocity_bound"]]
    grad_dom = _gradients(model, s, np.zeros(2 * n))
    if acceleration is None:
        acc = float(rates["acceleration_bound"])
        prate = np.asarray(rates["premise_rate"], float)
    else:   # the premise rates of lmi.blend.premise_rates with this acceleration bound
        acc = float(acceleration)
        prate = pad_up(grad_dom @ np.concatenate([vmax, np.full(n, acc)]))
    vel = [velocity_error_bound(chain, step, acc, vmax[j], start) for j in range(n)]
    eq = float(pad_up(step / 2.0))
    ev = np.array([v["total"] for v in vel])
    grad = _gradients(model, s, np.concatenate([np.full(n, eq), ev]))
    gq, gv = grad[:, :n], grad[:, n:]
    rnd = pad_up(gq @ np.full(n, eq) + gv @ np.array([v["rounding"] for v in vel]))
    est = pad_up(gv @ np.array([v["lag"] + v["start"] for v in vel]))
    dly = pad_up(prate * (1 + chain.delay) * chain.dt)
    width = s.box[:, 1] - s.box[:, 0]
    at = np.minimum(pad_up(rnd + est), width)
    acting = np.minimum(pad_up(rnd + est + dly), width)
    return {"state": {"angle": [eq] * n, "velocity": ev.tolist(), "velocity_parts": vel, "encoder_step": step},
            "acceleration_bound": acc, "velocity_bound": vmax, "rates": [float(r) for r in prate],
            "rounding": rnd.tolist(), "velocity_estimate": est.tolist(), "delay": dly.tolist(),
            "at_sample": at.tolist(), "while_acting": acting.tolist(), "width": width.tolist(), "gradient": grad}


# ---------------------------------------------------------------------------------------------------
# the gains and the feedforward
# ---------------------------------------------------------------------------------------------------

def gain_derivatives(s, G) -> np.ndarray:
    """``(p, 2^(p−1), n, cols)``: per premise p, ``∂F/∂z_p`` at every corner of the other premises (the exact
    differences of the vertex gains ``G[i][k]`` across premise p, divided by its width). F is multilinear, so
    ∂_pF does not depend on z_p and is multilinear in the others."""
    G = np.asarray(G, float)
    p = len(s.names)
    V = G.reshape((2,) * p + G.shape[-2:])
    width = s.box[:, 1] - s.box[:, 0]
    out = []
    for j in range(p):
        D = (np.take(V, 1, axis=j) - np.take(V, 0, axis=j)) / width[j]
        out.append(D.reshape((-1,) + G.shape[-2:]))
    return np.array(out)


def gain_mismatch_bound(s, G, dz: Sequence[float], H: np.ndarray, scale: np.ndarray, P: np.ndarray,
                        u_block: slice) -> dict:
    """Upper bounds of the gain mismatch for premise errors ``|ẑ_p − z_p| ≤ dz_p``.

    ``gain``: ``‖F(ẑ) − F(z)‖₂`` (``Σ_p dz_p max ‖∂_pF‖``, the gains' own units). ``scaled`` and ``P``: the
    norms of the one-step map's change ``Δ = −e_u M(z')⁻¹ (F(ẑ) − F(z)) H`` (e_u the delayed command's rows,
    z' any premise of the box: the blend writes the command in the coordinates of the next sample) in the
    certificate's scaled coordinates (``S⁻¹ Δ S``, S = diag(scale)) and in the norm of P there (``‖Lᵀ S⁻¹ΔS
    L⁻ᵀ‖``, P = L Lᵀ): ``m̄/s_u Σ_p dz_p max ‖∂_pF H S‖`` and ``‖(Lᵀ)_{:,u}‖ m̄/s_u Σ_p dz_p max ‖∂_pF H S
    L⁻ᵀ‖``, m̄ ≥ ‖M⁻¹‖ over the box, s_u the least scale of the command's rows. H reads no delayed command, so
    the coordinates' change of the command's column does not enter."""
    dz = np.asarray(dz, float)
    D = gain_derivatives(s, G)
    Sd = np.diag(np.asarray(scale, float))
    su = float(np.min(np.asarray(scale, float)[u_block]))   # ‖S_u⁻¹‖ = 1 / min s_u
    Lt = np.linalg.cholesky(P).T
    Lti = np.linalg.inv(Lt)
    m = sup_inv_M(s, s.E_box)
    per = {"gain": [], "scaled": [], "P": []}
    for Dp in D:
        per["gain"].append(max(norm_up(X) for X in Dp))
        per["scaled"].append(max(norm_up(X @ H @ Sd) for X in Dp))
        per["P"].append(max(norm_up(X @ H @ Sd @ Lti) for X in Dp))
    col = norm_up(Lt[:, u_block])
    out = {"gain": float(pad_up(np.dot(dz, per["gain"]))),
           "scaled": float(pad_up(m / su * np.dot(dz, per["scaled"]))),
           "P": float(pad_up(col * m / su * np.dot(dz, per["P"]))),
           "per_premise_sup": {k: [float(v) for v in vals] for k, vals in per.items()},
           "inverse_inertia_bound": m}
    return out


def feedforward_mismatch(s, B, references, dz: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    """``(bound, per_premise)``: per joint, an upper bound (N·m) of ``|u_ff(ẑ) − u_ff(z)|`` over every sample of
    ``references`` for ``|ẑ_p − z_p| ≤ dz_p``: ``u_ff = B₂⁻¹[E(ẑ) ẋ_r − A(ẑ) x_r]_{n+1..2n}`` is affine in ẑ,
    so the error is ``Σ_p (ẑ_p − z_p) B₂⁻¹ [C_p r]``, r = ẋ_r for an E premise and −x_r for an A premise, at
    most ``max_t Σ_p dz_p |B₂⁻¹ [C_p r(t)]|`` (reached at the worst sample with the worst signs when the box
    leaves room); ``per_premise`` ``(p, n)`` is ``max_t |B₂⁻¹ [C_p r(t)]|`` per unit premise error."""
    B = np.asarray(B, float)
    dz = np.asarray(dz, float)
    n = s.n
    B2inv = np.linalg.inv(B[n:])
    pA = len(s.A_box)
    coeffs = list(s.A_coeff) + list(s.E_coeff)
    per = np.zeros((len(coeffs), n))
    bound = np.zeros(n)
    for xr, dxr in references:
        c = np.array([np.abs(B2inv @ (-(C @ xr) if p < pA else C @ dxr)[n:]) for p, C in enumerate(coeffs)])
        per = np.maximum(per, np.max(c, axis=2))
        bound = np.maximum(bound, np.max(np.einsum("p,pjt->jt", dz, c), axis=1))
    return pad_up(pad_up(bound)), pad_up(per)


# ---------------------------------------------------------------------------------------------------
# the record
# ---------------------------------------------------------------------------------------------------

def _preset(model: Mapping, design: Mapping) -> tuple[str | None, dict, dict]:
    """(preset name, its table, the scenario) of the implemented loop (design.json's design_options)."""
    scenario = model.get("scenario") or design.get("scenario") or {}
    name = ((design.get("design_options") or {}).get("implemented_loop") or {}).get("preset")
    preset = (scenario.get("presets") or {}).get(name or "") or {}
    return name, preset, scenario


def _sensing(preset: Mapping, scenario: Mapping) -> dict:
    return dict(preset.get("sensing") or scenario.get("sensing") or {})


def _up3(x: float) -> float:
    return ceil_significant(x, 3) if math.isfinite(x) and x > 0 else float(x)


def _down3(x: float) -> float:
    return -ceil_significant(-x, 3) if x < 0 else (0.0 if x == 0 else floor3(x))


def premise_mismatch(model: Mapping, design: Mapping, *, counts: int | None = None,
                     start: int = START_SAMPLES, rhos: Sequence[float] | None = None,
                     acceleration: float | None = None) -> dict:
    """Bound the measured premises' mismatch and ask whether the implemented-loop certificate's P tolerates it.

    Parameters
    ----------
    model : mapping
        The model.json value (premises, domain, dynamics, scenario with its presets, reference).
    design : mapping
        The design.json value: gains (and ``integral_gains``), ``implemented_certificate`` with its P
        (``P_scaled``, ``scale``, ``rho``, ``loop``), ``design_options.implemented_loop.preset``.
    counts : int, optional
        Encoder counts per revolution; default the implemented loop's preset's ``sensing.encoder_counts``
        (else ``[scenario.sensing]``'s; 0 or missing: exact angles).
    start : int
        The first sample the bound is for (the filter's start, ``v_f,0 = 0``, enters as ``a^start v̄``).
    rhos : sequence of float, optional
        Decay rates for the tolerance; default the certificate's ρ and 1 (any decay).
    acceleration : float, optional
        A bound of every ``|q̈_j|`` (rad/s²) to use instead of the one derived from the torque limit
        (:func:`lmi.blend.premise_rates`): the result is then conditional on it (``assumes`` says so).

    Returns
    -------
    dict
        JSON-ready: ``premise_error`` (per premise: ``rounding``, ``velocity_estimate``, ``delay``,
        ``at_sample``, ``while_acting``; the state's error bounds), ``gain_mismatch`` (‖F(ẑ) − F(z)‖ and the
        one-step map's change in the two norms, for the errors at the sample and while acting),
        ``blend`` (the sampled blend's bound, recomputed with :mod:`lmi.blend`), ``tolerance`` (per norm and ρ),
        ``holds`` (the gain mismatch alone at the sample is tolerated in some norm at some ρ), ``holds_with_blend``,
        ``ratio`` and ``ratio_with_blend`` (bound / tolerance, least), ``break_even_acceleration`` (the
        largest acceleration bound, found by a linear estimate and proved there, at which the gain mismatch
        alone at the sample is tolerated; null when none), ``feedforward_mismatch`` (N·m per joint)
        with the scenario's disturbance amplitude, ``covers``, ``assumes``, ``time``. Bounds are rounded up to 3
        significant digits, tolerances down.

    Raises
    ------
    ModelError
        The model is not of the form :func:`lmi.blend.structure` needs, or lacks a field.
    DesignError
        No implemented-loop certificate with its P, the E polytope, or a loop not in acceleration coordinates
        (one period of delay, gains that follow the inertia); random measurement noise in the preset.
    ValueError
        ``counts``, ``start`` or ``rhos`` out of range.
    """
    t0 = time.perf_counter()
    s = structure(model)
    cert, chain = check_design(design)
    G = loop_gains(design["gains"], design.get("integral_gains"))
    if not (chain.delay == 1 and follows_inertia(G, chain, len(design["E_vertices"]))):
        raise DesignError("the premise mismatch needs the certificate's acceleration coordinates (one period of "
                          "delay, gains that follow the inertia)", where="implemented_certificate")
    if not (np.allclose(design["A_vertices"], model["A_vertices"]) and np.allclose(design["E_vertices"], model["E_vertices"])):
        raise DesignError("its vertices are not the model's", where="design.json")
    name, preset, scenario = _preset(model, design)
    sensing = _sensing(preset, scenario)
    if any(np.any(np.asarray(sensing.get(k) or 0.0, float)) for k in ("noise_q", "noise_dq")):
        raise DesignError("the chain has random measurement noise (noise_q / noise_dq): unbounded, not covered",
                          where=f"[scenario.presets.{name}.sensing]" if name else "[scenario.sensing]")
    if counts is None:
        counts = int(sensing.get("encoder_counts") or 0)
    if int(counts) < 0:
        raise ValueError(f"counts must be >= 0, got {counts}")
    if int(start) < 1:
        raise ValueError(f"start must be >= 1, got {start}")
    if acceleration is not None and not (math.isfinite(float(acceleration)) and float(acceleration) >= 0):
        raise ValueError(f"acceleration must be a finite bound >= 0, got {acceleration}")
    rhos = [float(cert["rho"]), 1.0] if rhos is None else [float(r) for r in rhos]
    if not rhos or not all(0 < r <= 1 for r in rhos):
        raise ValueError(f"every rho must lie in (0, 1], got {rhos}")
    n = s.n
    # 1. premise errors
    rates = premise_rates(model, s)
    pe = premise_error_bounds(model, s, chain, int(counts), int(start), acceleration, rates)
    t1 = time.perf_counter()
    # 2. gain mismatch, in the certificate's coordinates
    P = np.asarray(cert["P_scaled"], float)
    scale = np.asarray(cert["scale"], float)
    integral = has_integral(G, n)
    at, size = layout(chain, 2 * n, n, integral)
    if size != len(P):
        raise DesignError(f"P is {len(P)}x{len(P)}, the loop has {size} states", where="implemented_certificate")
    _, _, _, H = loop_matrices(np.zeros((2 * n, 2 * n)), np.eye(2 * n), design["B"], design["D"], chain, integral)
    if np.any(H[:, at["u"]]):
        raise DesignError("the measurement reads the delayed command", where="implemented_certificate")
    gm = {key: gain_mismatch_bound(s, G, pe[key], H, scale, P, at["u"]) for key in ("at_sample", "while_acting")}
    # the blend's bound (lmi.blend), to add
    Lt = np.linalg.cholesky(P).T
    b = interpolation_bound(s, design, chain, [1] * len(s.names)) + rate_bound(s, design, chain, pe["rates"])
    blend = {"scaled": norm_in(b, scale, n), "P": norm_in(b, scale, n, Lt)}
    t2 = time.perf_counter()
    # 3. tolerance of P (S-procedure) and the verdicts
    loops, _, _ = certified_loops(design["A_vertices"], design["E_vertices"], design["B"], design["D"], G, chain)
    hull_s = np.array([A for _, A, _ in loops]) * scale[None, None, :] / scale[None, :, None]
    W = {"scaled": np.eye(len(P)), "P": P}
    tol = p_tolerances(P, hull_s, rhos)

    def verdict(bounds: Mapping[str, float]) -> tuple[bool, float, dict | None]:
        holds, best, how = False, math.inf, None
        for key in W:
            for t in tol[key]:
                best = min(best, bounds[key] / t["delta"] if t["delta"] > 0 else math.inf)
                if not holds and bounds[key] < t["delta"]:
                    mu, _ = best_mu(P, W[key], hull_s, t["rho"], bounds[key])
                    if proves(P, W[key], hull_s, t["rho"], bounds[key], mu):
                        holds, how = True, {"norm": key, "rho": t["rho"]}
        return holds, best, how

    def proved(bounds: Mapping[str, float], key: str, rho: float) -> bool:
        mu, _ = best_mu(P, W[key], hull_s, rho, bounds[key])
        return proves(P, W[key], hull_s, rho, bounds[key], mu)

    # the break-even acceleration: the at-sample bound is affine in it up to the gradients' widening and the
    # box caps, so estimate it from two evaluations and prove it (stepping down 10 % until proved, 8 times)
    def at_sample(acc: float) -> dict:
        e = premise_error_bounds(model, s, chain, int(counts), int(start), acc, rates)
        return gain_mismatch_bound(s, G, e["at_sample"], H, scale, P, at["u"])

    g0, g1 = at_sample(0.0), at_sample(1.0)
    zero = verdict(g0)     # no acceleration at all: the encoder's rounding alone
    even = None
    for key in W:
        for t in tol[key]:
            slope = g1[key] - g0[key]
            if t["delta"] <= g0[key] or slope <= 0:
                continue
            cand = float(floor3((t["delta"] - g0[key]) / slope))
            for _ in range(8):
                if cand > (even or {}).get("value", 0.0) and proved(at_sample(cand), key, t["rho"]) \
                        and at_sample(cand)[key] < t["delta"]:
                    even = {"value": cand, "norm": key, "rho": t["rho"], "proved": True}
                    break
                cand = float(floor3(0.9 * cand))
    alone = verdict(gm["at_sample"])
    acting = verdict(gm["while_acting"])
    both = {k: float(pad_up(gm["at_sample"][k] + blend[k])) for k in W}
    with_blend = verdict(both)
    t3 = time.perf_counter()
    # 4. the feedforward's mismatch
    from .region import reference_samples

    refs = reference_samples(model, (model.get("uncertainty") or {}).get("reference_offsets"))
    ff_act, ff_per = feedforward_mismatch(s, design["B"], refs, pe["while_acting"])
    ff_at, _ = feedforward_mismatch(s, design["B"], refs, pe["at_sample"])
    amp = [float(v) for v in np.broadcast_to(np.asarray(preset.get("disturbance_amplitude",
                                             scenario.get("disturbance_amplitude", 0.0)), float), (n,))]
    limit = [float(v) for v in np.broadcast_to(np.asarray(preset.get("torque_limit",
                                               scenario.get("torque_limit", math.inf)), float), (n,))]
    up = lambda v: [_up3(float(x)) for x in v]  # noqa: E731
    parts = pe["state"]["velocity_parts"]
    out = {
        "holds": alone[0],
        "proved_with": alone[2],
        "holds_while_acting": acting[0],
        "holds_with_blend": with_blend[0],
        "ratio": _up3(alone[1]), "ratio_while_acting": _up3(acting[1]), "ratio_with_blend": _up3(with_blend[1]),
        "break_even_acceleration": even and {**even, "unit": "rad/s^2", "meaning": (
            "the gain mismatch alone at the sample is tolerated (proved) when every |ddq_j| stays below this "
            "value (the derived bound is acceleration_bound)")},
        "acceleration_given": acceleration is not None,
        "rounding_only": {"gain_mismatch": {k: _up3(g0[k]) for k in ("gain", "scaled", "P")},
                          "holds": zero[0], "ratio": _up3(zero[1]),
                          "meaning": "the gain mismatch at the sample with a zero acceleration bound: the encoder's "
                                     "rounding alone (in the angle and through the velocity estimate)"},
        "preset": name, "encoder_counts": int(counts), "start_samples": int(start),
        "premises": list(s.names),
        "premise_error": {
            "rounding": up(pe["rounding"]), "velocity_estimate": up(pe["velocity_estimate"]),
            "delay": up(pe["delay"]), "at_sample": up(pe["at_sample"]), "while_acting": up(pe["while_acting"]),
            "box_width": [float(w) for w in pe["width"]],
            "meaning": ("|z_hat_p - z_p|: the premise of the measured state against the plant's at the sample "
                        "(at_sample = rounding + velocity_estimate) and anywhere until the end of the period the "
                        "delayed command acts in (while_acting = at_sample + delay), each capped by the box width"),
        },
        "state_error": {"angle_rad": up(pe["state"]["angle"]), "velocity_rad_per_s": up(pe["state"]["velocity"]),
                        "velocity_parts": {k: up([p[k] for p in parts]) for k in ("lag", "rounding", "start")},
                        "encoder_step_rad": pe["state"]["encoder_step"],
                        "acceleration_bound": _up3(pe["acceleration_bound"]),
                        "velocity_bound": pe["velocity_bound"], "filter_pole": chain.pole, "dt": chain.dt},
        "premise_rate_per_s": up(pe["rates"]),
        "gain_mismatch": {k: {"gain": _up3(v["gain"]), "scaled": _up3(v["scaled"]), "P": _up3(v["P"])}
                          for k, v in gm.items()},
        "blend": {k: _up3(v) for k, v in blend.items()},
        "with_blend": {k: _up3(v) for k, v in both.items()},
        "tolerance": {k: [{"rho": t["rho"], "delta": _down3(t["delta"])} for t in v] for k, v in tol.items()},
        "feedforward_mismatch": {"while_acting": up(ff_act), "at_sample": up(ff_at),
                                 "per_unit_premise_error": [up(r) for r in ff_per],
                                 "disturbance_amplitude": amp, "torque_limit": limit,
                                 "unit": "N m per joint"},
        "norms": {"gain": "||F(z_hat) - F(z)||_2 of the n x cols gain matrix (its own mixed units)",
                  "scaled": "the one-step map's change in the certificate's scaled coordinates (P_scaled, scale)",
                  "P": "the same in the norm of P (|L' x|, P = L L'), where the S-procedure is lossless"},
        "method": ("premise errors by the mean value theorem with interval gradients (modelgen.intervals) over the "
                   "domain widened by the state's error bounds; the filtered difference's error a_max dt (1/2 + "
                   "a/(1 - a)) + (1 - a) step/dt + a^k v_max; the delay part the premise rate (lmi.blend."
                   "premise_rates) times (1 + delay) dt; the gain mismatch sum_p dz_p max_corners ||dF/dz_p ...|| "
                   "(F multilinear: exact differences of vertex gains); the S-procedure of lmi.blend (proved by "
                   f"numpy, normalised least eigenvalue > {REL_TOL:g}); floating point padded up by {PAD:g}"),
        "covers": COVERS,
        "assumes": ASSUMES + ([f"every |ddq_j| <= {float(acceleration):g} rad/s^2 (given, not derived from the "
                               "torque limit)"] if acceleration is not None else []),
        "time": {"premises": round(t1 - t0, 3), "gains_and_blend": round(t2 - t1, 3),
                 "tolerance": round(t3 - t2, 3), "total": round(time.perf_counter() - t0, 3)},
    }
    return out


def main(argv: Sequence[str]) -> int:
    import json

    from tsfuzzy.cli import Parser

    ap = Parser(prog="python -m lmi.premise_mismatch", description=__doc__.split("\n")[0])
    ap.add_argument("model", help="build/<name>/model.json")
    ap.add_argument("design", help="build/<name>/design.json")
    ap.add_argument("--counts", type=int, default=None, help="encoder counts per revolution (default: the preset's)")
    ap.add_argument("--acceleration", type=float, default=None,
                    help="a bound of |ddq_j| in rad/s^2 instead of the derived one (the result is conditional on it)")
    args = ap.parse_args(argv)
    try:
        with open(args.model, encoding="utf-8") as fh:
            model = json.load(fh)
        with open(args.design, encoding="utf-8") as fh:
            design = json.load(fh)
    except (OSError, ValueError) as exc:
        raise ModelError(f"cannot read ({exc})", where=f"{args.model} / {args.design}") from None
    if args.counts is not None and args.counts < 0:
        raise ModelError(f"must be >= 0, got {args.counts}", where="--counts")
    if args.acceleration is not None and not (math.isfinite(args.acceleration) and args.acceleration >= 0):
        raise ModelError(f"must be a finite number >= 0, got {args.acceleration}", where="--acceleration")
    out = premise_mismatch(model, design, counts=args.counts, acceleration=args.acceleration)
    print(json.dumps({k: v for k, v in out.items() if k not in ("covers", "assumes", "method", "norms")}, indent=1))
    return 0 if out["holds"] else DesignError.exit_code


if __name__ == "__main__":
    import sys

    from tsfuzzy.cli import run

    sys.exit(run(main))
