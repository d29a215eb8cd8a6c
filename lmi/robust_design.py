"""``[design] method = "robust"``: inertia-scheduled gains chosen and certified over the set.

No start is given. The family is the inertia-scheduled PDC of :func:`lmi.loop_certificate.inertia_scheduled`
(``F_ik = M_k [diag(ω²), diag(2ζω)] + (A_i − A_c)₂``, the matched premises cancelled), one ω per joint
and one damping ζ for all. For every ζ of ``robust.damping``:

1. **Edge.** The largest common ω for which every frozen implemented loop of the set — the nominal
   plant and every parameter vertex of ``[uncertainty]`` (:mod:`lmi.set_certificate`), both ends of the
   filter range, every delay — has spectral radius below ρ (``implemented_rho``): a geometric scan from
   1 s⁻¹ to the Nyquist rate, then bisection on the first crossing. Then each joint's ω alone is raised
   the same way, the others held (the joints need not share a bandwidth).
2. **Margin.** ω times ``robust.margin`` (default 0.8: the edge has no decay to spare). Then, with an
   encoder in the set, each joint's ω is lowered until the RMS command that the coarsest encoder's
   rounding causes (white noise of variance Δ²/12 on the measured angles, through the frozen loops of
   the set: :meth:`_Set.noise_rms`) is at most ``robust.quantization_torque`` (default 0.3) of that
   joint's torque limit — a stiffer loop amplifies the rounding into torque spikes that saturate.
   Rounded to 3 significant digits (the same gains on every machine).
3. **Score.** The worst static disturbance gain over the set's frozen loops: the largest ‖(I − 𝒜)⁻¹𝒢‖
   from a constant torque disturbance to the angle error, rad per N·m — the low-frequency error
   the design lets through, which sets the tracking RMSE under the slow disturbances and the payload
   mismatch of the feedforward.

The damping with the least score whose gains the set certificate accepts (tried in order of score; the
ω is lowered by 10 % up to :data:`BACKOFF` times when the LMIs refuse it) is the design. Without
``[uncertainty]`` the set is the nominal plant on the implemented loop. The predicted RMS torque rate
of the rounding is recorded, not constrained (the white-noise model over-states the measured torque
rate 2–3× on the shipped arms, where the rounding error is correlated with the slow motion).
"""
from __future__ import annotations

import math
import time
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from tsfuzzy.errors import DesignError

from .implemented import closed_loop, loop_matrices
from .loop_certificate import inertia_scheduled
from .set_certificate import certify_over_set, plant_sets, set_chains

DEFAULTS = {"margin": 0.8, "damping": (0.5, 0.6, 0.7, 0.8), "quantization_torque": 0.3}
BACKOFF = 6          # at most this many 10 % steps down when the set certificate refuses the gains
SCAN = 48            # geometric scan points of the common ω between 1 s⁻¹ and the Nyquist rate
BISECT = 30          # bisection steps on an edge (relative width 2⁻³⁰ of the bracket)


def _round3(v: float) -> float:
    return float(f"{v:.3g}")


class _Set:
    """The frozen implemented loops of the set for any gains of the family: plants × chains × pairs."""

    def __init__(self, ar: Mapping, record: Mapping | None, sensing: Mapping, polytope: bool):
        A_sets, E_sets = plant_sets(ar, record, polytope)
        self.A = [np.asarray(A, float) for A in A_sets]
        self.E = [np.asarray(E, float) for E in E_sets]
        self.ar = ar
        self.chains = [c for cs in set_chains(sensing, record or {}).values() for c in cs]
        self.B, self.D = np.asarray(ar["B"], float), np.asarray(ar["D"], float)
        self.n = self.B.shape[1]

    def gains(self, omega, zeta) -> np.ndarray:
        return inertia_scheduled(self.ar["A"], self.ar["E_lmi"], omega, zeta)

    def loops(self, omega, zeta):
        """Every ``(A_i, E_k, chain, F_ik)`` of the set: plant vertices, chains, vertex pairs."""
        F = self.gains(omega, zeta)
        for A, E in zip(self.A, self.E):
            for chain in self.chains:
                for i in range(len(A)):
                    for k in range(len(E)):
                        yield A[i], E[k], chain, F[i][k]

    def radius(self, omega, zeta) -> float:
        return max(float(np.max(np.abs(np.linalg.eigvals(closed_loop(A, E, self.B, self.D, F, chain)))))
                   for A, E, chain, F in self.loops(omega, zeta))

    def noise_rms(self, omega, zeta, counts: int) -> tuple[np.ndarray, np.ndarray]:
        """The steady-state RMS command and RMS command rate per joint (N·m, N·m/s) that the encoder's
        rounding alone causes, worst over the set's frozen loops: the rounding as white noise of
        variance Δ²/12 (Δ = 2π/counts) on every measured angle, through the loop (the difference, the
        filter and the controller see it; the previous measured angle and filter state carry it)."""
        import scipy.linalg as sla

        n, step = self.n, 2.0 * math.pi / counts
        var = step * step / 12.0
        worst_u, worst_r = np.zeros(n), np.zeros(n)
        for A, E, chain, K in self.loops(omega, zeta):
            Acal, Bcal, _, H = loop_matrices(A, E, self.B, self.D, chain)
            N, a = Acal.shape[0], chain.pole
            Hn = np.vstack([np.eye(n), ((1.0 - a) / chain.dt) * np.eye(n) if chain.difference else np.zeros((n, n))])
            J = np.zeros((N, n))
            at = 2 * n
            if chain.difference:
                J[at:at + n] = np.eye(n)          # the previous measured angle keeps the rounding
                at += n
                if a:
                    J[at:at + n] = (1.0 - a) / chain.dt * np.eye(n)   # and so does the filter state
            Acl = Acal - Bcal @ K @ H
            Nn = J - Bcal @ K @ Hn
            X = sla.solve_discrete_lyapunov(Acl, var * Nn @ Nn.T)
            KH, KHn = K @ H, K @ Hn
            Su = KH @ X @ KH.T + var * KHn @ KHn.T
            C1 = KH @ Acl @ X @ KH.T + var * KH @ Nn @ KHn.T
            Sr = (2.0 * Su - C1 - C1.T) / chain.dt ** 2
            worst_u = np.maximum(worst_u, np.sqrt(np.maximum(np.diag(Su), 0.0)))
            worst_r = np.maximum(worst_r, np.sqrt(np.maximum(np.diag(Sr), 0.0)))
        return worst_u, worst_r

    def static_gain(self, omega, zeta) -> float:
        """The worst ‖(I − 𝒜_cl)⁻¹ 𝒢‖₂ restricted to the angle error, over every loop of the set."""
        worst = 0.0
        for A, E, chain, F in self.loops(omega, zeta):
            Acal, Bcal, G, H = loop_matrices(A, E, self.B, self.D, chain)
            Acl = Acal - Bcal @ F @ H
            S = np.linalg.solve(np.eye(Acl.shape[0]) - Acl, G)[:self.n]
            worst = max(worst, float(np.linalg.norm(S, 2)))
        return worst


def _edge(ok: Callable[[float], bool], lo: float, hi: float) -> float:
    """The largest x in [lo, hi] with ok(x) after lo (ok(lo) must hold), by bisection on log x."""
    a, b = math.log(lo), math.log(hi)
    if ok(hi):
        return hi
    for _ in range(BISECT):
        m = 0.5 * (a + b)
        a, b = (m, b) if ok(math.exp(m)) else (a, m)
    return math.exp(a)


def choose(ar: Mapping, record: Mapping | None, sensing: Mapping, rho: float, *, polytope: bool,
           margin: float = DEFAULTS["margin"], damping: Sequence[float] = DEFAULTS["damping"],
           counts: int | None = None, torque_limit: Sequence[float] | None = None,
           quantization_torque: float = DEFAULTS["quantization_torque"],
           log: Callable[[str], None] = lambda s: None) -> tuple[tuple, tuple, dict]:
    """The robust design: ``(omega per joint, damping per joint, record)`` (see the module docstring).

    Parameters
    ----------
    ar : mapping
        The lmi stage's nominal arrays (``A``, ``E_lmi``, ``B``, ``D``).
    record : mapping or None
        model.json's ``uncertainty`` (None: the nominal plant only).
    sensing : mapping
        The implemented loop's chain (with ``dt``); the set's filter range and delays extend it.
    rho : float
        The decay per sample every loop must show.
    polytope : bool
        The E vertices are modelgen's polytope's.
    margin : float
        The fraction of the edge bandwidth the design keeps, in (0, 1).
    damping : sequence of float
        The dampings tried.
    counts : int or None
        The coarsest encoder of the set (counts/rev; None: exact angles, no rounding).
    torque_limit : sequence of float or None
        Per joint, N·m.
    quantization_torque : float
        With ``counts`` and ``torque_limit``: every joint's ω is lowered (one common factor per joint
        found by bisection) until the RMS command the rounding causes (:meth:`_Set.noise_rms`, worst over
        the set) is at most this fraction of that joint's torque limit.
    log : callable
        Receives one progress line per damping.

    Returns
    -------
    tuple
        ``(omega, zeta, record)``; ``record`` has every candidate (edge, chosen ω, score, verdict), the
        chosen one, its set certificate and the time.

    Raises
    ------
    DesignError
        No damping gives gains whose every frozen loop of the set decays, or the set certificate
        refuses every candidate after the back-off (exit 3).
    """
    t0 = time.perf_counter()
    S = _Set(ar, record, sensing, polytope)
    n = S.n
    nyquist = math.pi / float(sensing["dt"])
    grid = np.geomspace(1.0, nyquist, SCAN)
    candidates = []
    for z in damping:
        zeta = (float(z),) * n
        decays = [S.radius((w,) * n, zeta) < rho for w in grid]
        if not any(decays):
            candidates.append({"damping": float(z), "verdict": f"no common omega in [1, {nyquist:.4g}] 1/s "
                               f"decays at rho = {rho} on every loop of the set"})
            log(f"lmi: robust design, damping {z:g}: no omega decays on every loop of the set")
            continue
        i0 = decays.index(True)           # the lowest bandwidth that decays: the run of decaying ones from it
        i1 = next((i for i in range(i0, SCAN) if not decays[i]), SCAN)
        common = (float(grid[-1]) if i1 == SCAN else
                  _edge(lambda w: S.radius((w,) * n, zeta) < rho, float(grid[i1 - 1]), float(grid[i1])))
        edge = [common] * n
        for j in range(n):   # each joint alone, the others at the edge
            def ok(w, j=j):
                om = list(edge)
                om[j] = w
                return S.radius(tuple(om), zeta) < rho
            edge[j] = _edge(ok, edge[j], min(3.0 * edge[j], nyquist))
        omega = [margin * w for w in edge]
        capped = []
        if counts and torque_limit is not None:
            for j in range(n):   # the rounding's RMS torque on joint j below its share of the limit
                cap = quantization_torque * float(torque_limit[j])

                def quiet(f, j=j):
                    om = list(omega)
                    om[j] = f * omega[j]
                    return S.noise_rms(tuple(om), zeta, counts)[0][j] <= cap
                if not quiet(1.0):
                    f = _edge(quiet, 1e-3, 1.0) if quiet(1e-3) else 1e-3
                    omega[j] *= f
                    capped.append(j + 1)
        omega = tuple(_round3(w) for w in omega)
        score = S.static_gain(omega, zeta)
        u_rms, rate_rms = S.noise_rms(omega, zeta, counts) if counts else (np.zeros(n), np.zeros(n))
        candidates.append({"damping": float(z), "edge_omega": [float(w) for w in edge], "omega": list(omega),
                           "worst_radius": S.radius(omega, zeta), "static_gain": score,
                           "quantization": {"counts": counts, "rms_torque": u_rms.tolist(),
                                            "rms_torque_rate": rate_rms.tolist(), "capped_joints": capped}})
        log(f"lmi: robust design, damping {z:g}: edge omega {', '.join(f'{w:.4g}' for w in edge)} 1/s, "
            f"keep {', '.join(f'{w:g}' for w in omega)}"
            + (f" (joint(s) {', '.join(map(str, capped))} lowered for the {counts} counts/rev encoder)" if capped else "")
            + f"; worst static disturbance gain {score:.4g} rad/(N m)")
    ranked = sorted((c for c in candidates if "omega" in c), key=lambda c: c["static_gain"])
    if not ranked:
        raise DesignError("method = \"robust\": no damping of [design].robust.damping gives gains whose every "
                          "frozen loop of the set decays; widen the damping list, raise [design].implemented_rho "
                          f"(now {rho}), or narrow [uncertainty]", where="[design].method")
    for c in ranked:
        omega, zeta = tuple(c["omega"]), (c["damping"],) * n
        for step in range(BACKOFF + 1):
            cert = certify_over_set(ar, record or {"vertices": [], "parameters": {}, "tied": [], "sensing": {}},
                                    sensing, S.gains(omega, zeta), polytope=polytope, rho=rho, label="robust",
                                    centre=False)
            c.setdefault("tries", []).append({"omega": list(omega), "holds": cert["holds"],
                                              "reason": cert.get("reason")})
            if cert["holds"]:
                log(f"lmi: robust design: omega {', '.join(f'{w:g}' for w in omega)} 1/s, damping {zeta[0]:g}: "
                    f"certified over the set ({time.perf_counter() - t0:.1f} s)")
                return omega, zeta, {"candidates": candidates, "chosen": {"omega": list(omega), "damping": list(zeta)},
                                     "margin": margin, "set_certificate": cert, "time": time.perf_counter() - t0,
                                     "criterion": "least worst static disturbance gain from w to e_q over the set's "
                                                  "frozen loops, among gains its certificate accepts; the torque "
                                                  "rate is not part of it"}
            omega = tuple(_round3(0.9 * w) for w in omega)
    raise DesignError("method = \"robust\": the set certificate refused every candidate after "
                      f"{BACKOFF} back-off steps (last: {ranked[-1]['tries'][-1]['reason']}); lower "
                      "[design].robust.margin or raise [design].implemented_rho", where="[design].method")
