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
import warnings
from typing import Mapping, Sequence

import numpy as np

from tsfuzzy.cli import Parser, run
from tsfuzzy.errors import DesignError, ModelError

from .implemented import Chain, loop_matrices
from .synthesis import ceil_significant, round_matrix

REL_TOL = 1e-9       # least eigenvalue the diagonally normalised inequalities must show
SOLVE_SHRINK = 1e-3  # the solve asks for ρ (1 − this): the proof at ρ then has room for rounding
DIGITS = 9           # significant digits of P as reported (and proved)
ANGLE_SCALE = 1e4    # the performance output is 10⁴·e_q (0.1 mrad) so that γ² and P are of order 1

PROVES = [
    "one quadratic Lyapunov function V = xi' P xi (xi: the error, the previous measured angle, the filter "
    "state, the command waiting in the delay) decreases by the factor rho^2 per sample at every frozen "
    "vertex loop, and the l2 gain of every frozen vertex loop from the held torque disturbance to the "
    "angle error is below gamma",
]
DOES_NOT_PROVE = [
    "the time-varying blend: the ZOH vertex plants are not an exact polytope of the frozen plants, and the "
    "memberships use the measured state",
    "encoder quantization and measurement noise (bounded inputs not in the model), torque saturation, "
    "the feedforward's reference lag under one period of delay, plant parameters other than the model's",
]


def _vertex_loops(A_vertices, E_vertices, B, D, gains, chain: Chain):
    """``[(pair, 𝒜_cl, 𝒢)]`` of every frozen implemented loop and the performance rows ``C``."""
    G = np.asarray(gains, float)
    loops = []
    for i, Ai in enumerate(A_vertices):
        for k, Ek in enumerate(E_vertices):
            Acal, Bcal, Gw, H = loop_matrices(Ai, Ek, B, D, chain)
            F = G if G.ndim == 2 else G[i][k]
            loops.append(([i, k], Acal - Bcal @ F @ H, Gw))
    n = np.asarray(B).shape[1]
    C = np.zeros((n, loops[0][1].shape[0]))
    C[:, :n] = ANGLE_SCALE * np.eye(n)
    return loops, C


def _balancing(Acl: np.ndarray) -> np.ndarray:
    """Diagonal powers of two that normalise the Lyapunov matrix of one stable loop (exact scaling)."""
    import scipy.linalg as sla

    if np.max(np.abs(np.linalg.eigvals(Acl))) >= 1.0:
        return np.ones(Acl.shape[0])
    X = sla.solve_discrete_lyapunov(Acl.T, np.eye(Acl.shape[0]))
    return np.exp2(np.round(-0.5 * np.log2(np.abs(np.diag(X)))))


def _inequalities(P, Acl, Gw, C, rho: float, gamma: float) -> tuple[np.ndarray, np.ndarray]:
    """The two matrices that must be positive definite at one vertex (decay, bounded real)."""
    N, n, p = Acl.shape[0], Gw.shape[1], C.shape[0]
    PA = P @ Acl
    decay = np.block([[rho ** 2 * P, PA.T], [PA, P]])
    Z = np.zeros
    brl = np.block([[P, PA, P @ Gw, Z((N, p))],
                    [PA.T, P, Z((N, n)), C.T],
                    [(P @ Gw).T, Z((n, N)), gamma * np.eye(n), Z((n, p))],
                    [Z((p, N)), C, Z((p, n)), gamma * np.eye(p)]])
    return decay, brl


def _least_normalised(S: np.ndarray) -> float:
    """Least eigenvalue of ``S`` after the congruence that puts ones on its diagonal."""
    S = (S + S.T) / 2
    d = np.sqrt(np.abs(np.diag(S)))
    d = np.where(d > 0, 1.0 / d, 1.0)
    return float(np.linalg.eigvalsh(S * d[:, None] * d[None, :])[0])


def prove(P, scale, loops, C, rho: float, gamma: float) -> dict:
    """The numpy proof: both inequalities at every vertex pair for the given (rounded) P, ρ and γ."""
    P = np.asarray(P, float)
    s = np.asarray(scale, float)
    worst, pair = math.inf, None
    if _least_normalised(P) <= REL_TOL:
        return {"holds": False, "worst_margin": _least_normalised(P), "worst_pair": None, "reason": "P is not positive definite"}
    for pr, Acl, Gw in loops:
        At, Gt, Ct = Acl * s[None, :] / s[:, None], Gw / s[:, None], C * s[None, :]
        for M in _inequalities(P, At, Gt, Ct, rho, gamma):
            m = _least_normalised(M)
            if m < worst:
                worst, pair = m, pr
    return {"holds": bool(worst > REL_TOL), "worst_margin": worst, "worst_pair": pair}


def _solve(loops, C, scale, rho: float):
    """Clarabel (through cvxpy): the least γ with a common P at decay ρ; (P, γ, status) or (None, None, status)."""
    import cvxpy as cp

    N = loops[0][1].shape[0]
    s = np.asarray(scale, float)
    P = cp.Variable((N, N), symmetric=True)
    g = cp.Variable()
    cons = [P >> 0]  # the bounded-real inequality is not homogeneous in P: no normalisation of P
    for _, Acl, Gw in loops:
        At, Gt, Ct = Acl * s[None, :] / s[:, None], Gw / s[:, None], C * s[None, :]
        n, p = Gt.shape[1], Ct.shape[0]
        PA = P @ At
        Z = np.zeros
        decay = cp.bmat([[rho ** 2 * P, PA.T], [PA, P]])
        brl = cp.bmat([[P, PA, P @ Gt, Z((N, p))], [PA.T, P, Z((N, n)), Ct.T],
                       [(P @ Gt).T, Z((n, N)), g * np.eye(n), Z((n, p))],
                       [Z((p, N)), Ct, Z((p, n)), g * np.eye(p)]])
        cons += [(decay + decay.T) / 2 >> 0, (brl + brl.T) / 2 >> 0]
    prob = cp.Problem(cp.Minimize(g), cons)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            prob.solve(solver=cp.CLARABEL)
    except (cp.error.SolverError, ArithmeticError, ValueError):
        return None, None, "solver_error"
    if P.value is None or g.value is None or prob.status not in ("optimal", "optimal_inaccurate"):
        return None, None, str(prob.status)
    return np.asarray(P.value, float), float(g.value), str(prob.status)


def certify(A_vertices: Sequence, E_vertices: Sequence, B, D, gains, chain: Chain, rho: float = 0.995,
            *, label: str = "") -> dict:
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
    B, D = np.asarray(B, float), np.asarray(D, float)
    loops, C = _vertex_loops(A_vertices, E_vertices, B, D, gains, chain)
    radii = [float(np.max(np.abs(np.linalg.eigvals(Acl)))) for _, Acl, _ in loops]
    worst = int(np.argmax(radii))
    out = {
        "label": label, "holds": False, "rho": rho, "gamma": None,
        "worst_radius": radii[worst], "worst_radius_pair": loops[worst][0], "pairs": len(loops),
        "loop": {"dt": chain.dt, "hold": "zero-order", "delay_steps": chain.delay,
                 "velocity": "difference" if chain.difference else "exact", "velocity_filter_pole": chain.pole,
                 "velocity_filter_hz": (-math.log(chain.pole) / (2 * math.pi * chain.dt)) if chain.pole else 0.0},
        "method": ("common P over every frozen vertex loop: decay LMI [[rho^2 P, A'P], [P A, P]] > 0 and the "
                   "discrete bounded-real LMI from the held torque disturbance to 1e4 e_q, solved by Clarabel, "
                   f"P rounded to {DIGITS} significant digits and gamma rounded up, both re-proved with numpy"),
        "proves": PROVES, "does_not_prove": DOES_NOT_PROVE,
    }
    if radii[worst] >= rho:
        out["why"] = "radius"
        out["reason"] = (f"the frozen loop at vertex pair {loops[worst][0]} has spectral radius "
                         f"{radii[worst]:.4g} >= rho = {rho}: no common Lyapunov matrix exists")
        out["time"] = time.perf_counter() - t0
        return out
    scale = _balancing(loops[worst][1])
    P, g, status = _solve(loops, C, scale, rho * (1.0 - SOLVE_SHRINK))
    out["solver_status"] = status
    if P is None:
        out["why"] = "infeasible"
        out["reason"] = f"the LMIs have no solution at rho = {rho} (Clarabel: {status})"
        out["time"] = time.perf_counter() - t0
        return out
    Pr = round_matrix((P + P.T) / 2, DIGITS)
    Pr = (Pr + Pr.T) / 2
    for grow in (1e-4, 1e-3, 1e-2, 0.1, 1.0):  # γ rounded up, with room for the rounding of P
        gamma = ceil_significant(g * (1.0 + grow), 4)
        proof = prove(Pr, scale, loops, C, rho, gamma)
        if proof["holds"]:
            break
    out.update(proof)
    if proof["holds"]:
        out["gamma"] = gamma / ANGLE_SCALE  # the inequality bounds the gain to 1e4 e_q
        out["P_scaled"] = Pr.tolist()
        out["scale"] = scale.tolist()
    else:
        out["why"] = "proof"
        out["reason"] = (f"the solver's P does not survive the numpy proof (worst margin "
                         f"{proof['worst_margin']:.3g} at pair {proof['worst_pair']})")
    out["time"] = time.perf_counter() - t0
    return out


def certify_design(design: Mapping, sensing: Mapping | None, dt: float, gains=None, rho: float = 0.995,
                   label: str = "ts_pdc") -> dict:
    """:func:`certify` for a design.json value, the chain of ``sensing`` at ``dt`` and ``gains``
    (default: the design's own)."""
    return certify(design["A_vertices"], design["E_vertices"], design["B"], design["D"],
                   design["gains"] if gains is None else gains, Chain.of(sensing, dt), rho, label=label)


def inertia_scheduled(E_vertices: Sequence, n_a: int, omega: float, damping: float) -> list:
    """``F_ik = M_k [ω² I, 2ζω I]`` (M_k the inertia block of E_k), for every pair (i, k): a PD whose
    stiffness follows the inertia, the gains of design.json's layout."""
    out = []
    for _ in range(n_a):
        row = []
        for Ek in E_vertices:
            Ek = np.asarray(Ek, float)
            n = Ek.shape[0] // 2
            row.append((Ek[n:, n:] @ np.hstack([omega ** 2 * np.eye(n), 2 * damping * omega * np.eye(n)])).tolist())
        out.append(row)
    return out


def _preset_loop(design: Mapping, name: str) -> tuple[dict, float]:
    scn = design.get("scenario") or {}
    presets = scn.get("presets") or {}
    if name not in presets:
        raise ModelError(f"no preset {name!r} (the model file has: {', '.join(presets) or 'none'})",
                         where="--preset")
    pr = presets[name]
    return dict(pr.get("sensing") or scn.get("sensing") or {}), float(pr.get("dt", scn.get("dt", 1e-3)))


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
    args = ap.parse_args(argv)
    if not 0 < args.rho <= 1:
        raise ModelError(f"must lie in (0, 1], got {args.rho}", where="--rho")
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
        gains, label = inertia_scheduled(design["E_vertices"], len(design["A_vertices"]), om, ze), \
            f"inertia-scheduled PD, omega {om:g} rad/s, zeta {ze:g}"
    if gains is None:
        raise ModelError("has no gains (run the lmi stage)", where=args.design)
    c = certify_design(design, sensing, dt, gains, args.rho, label)
    lp = c["loop"]
    print(f"loop of preset {args.preset!r}: dt {lp['dt']:g} s, ZOH, delay {lp['delay_steps']}, velocity "
          f"{lp['velocity']}, filter {lp['velocity_filter_hz']:.4g} Hz; {c['pairs']} vertex pairs")
    print(f"{label}: worst frozen spectral radius {c['worst_radius']:.4f} at {c['worst_radius_pair']}")
    if c["holds"]:
        print(f"certificate holds: rho = {c['rho']:g}, gamma = {c['gamma']:.4g} rad/(N m) (margin "
              f"{c['worst_margin']:.3g}, {c['time']:.1f} s)")
        return 0
    print(f"no certificate: {c['reason']} ({c['time']:.1f} s)")
    return DesignError.exit_code


if __name__ == "__main__":
    sys.exit(run(main))
