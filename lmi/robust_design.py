"""``[design] method = "robust"``: inertia-scheduled gains with integral action, chosen and certified over the set.

No start is given. The family is the inertia-scheduled PDC of :func:`lmi.loop_certificate.inertia_scheduled`
with an integral ratio β: per joint the closed-loop polynomial (s² + 2ζωs + ω²)(s + βω), so
``F_ik = M_k [diag(ω²(1 + 2ζβ)), diag(ω(2ζ + β))] + (A_i − A_c)₂`` on the measured error and
``K_ik = M_k diag(βω³)`` on its integral (β = 0: no integral action), one ω per joint and one ζ, β
for all. For every ζ of ``robust.damping`` and β of ``robust.integral``:

1. **Edge.** The largest common ω for which every frozen implemented loop of the set — the nominal
   plant and every parameter vertex of ``[uncertainty]`` (:mod:`lmi.set_certificate`), both ends of the
   filter range, every delay — has spectral radius below ρ (``implemented_rho``): a geometric scan from
   1 s⁻¹ to the Nyquist rate, then bisection on the first crossing. Then each joint's ω alone is raised
   the same way, the others held (the joints need not share a bandwidth).
2. **Margins.** For every fraction of ``robust.margin`` (the edge has no decay to spare): ω times it;
   then, with an encoder in the set, each joint's ω lowered until the RMS command that the coarsest
   encoder's rounding causes (white noise of variance Δ²/12 on the measured angles, through the frozen
   loops of the set: :meth:`_Set.noise_rms`) is at most ``robust.quantization_torque`` of that joint's
   torque limit and at most a quarter (1 / PEAK) of what the static load leaves of it (:func:`static_load`) — a stiffer
   loop amplifies the rounding into torque spikes that saturate; with ``robust.torque_rate``, until the
   RMS command rate it causes is at most that. Rounded to 3 significant digits (the same gains on
   every machine).
3. **Score.** The predicted worst RMSE q over the set (:meth:`_Set.predicted_rmse`): per joint the
   rounding's angle error and the scenario's sinusoidal disturbance through the loop, each worst over
   the set's frozen loops; the worse joint's. With integral action a constant disturbance and the
   feedforward's payload mismatch leave no steady error, so what is left to rank is the rounding and
   the moving disturbance.

With several cutoffs of the controller's own velocity low-pass (``[design].velocity_lowpass_hz``, a list),
steps 1–3 run on the loops with each, and the candidates of all of them are ranked together: a low-pass
lowers the rounding's command (so the rounding caps of step 2 bind later) at the price of phase, which
lowers the edge. So when the list has 0 and no candidate without a low-pass had a joint lowered for the
encoder, the other cutoffs are not searched (design.json ``robust_design.lowpass_not_searched``).

The candidate with the least score whose gains the set certificate accepts (tried in order of score; the
ω is lowered by 10 % up to :data:`BACKOFF` times when the LMIs refuse it) is the design. Without
``[uncertainty]`` the set is the nominal plant on the implemented loop. The loop matrices do not depend
on the gains: they are built once (:meth:`_Set.matrices`) and every candidate is batched products and
eigenvalues. The prediction over-states the measured RMSE (every frozen loop's worst, premise corners
the task never reaches included) and the torque rate (2–7×: the rounding error is correlated with the
slow motion, not white).
"""
from __future__ import annotations

import math
import time
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from tsfuzzy.defaults import DEFAULT_DISTURBANCE_AMPLITUDE, default_disturbance_frequency
from tsfuzzy.errors import DesignError

from .implemented import largest_radius_pairs, loop_matrices, measurement_noise_input
from .loop_certificate import inertia_scheduled
from .options import ROBUST_DEFAULTS as DEFAULTS  # margin, damping, quantization_torque, integral
from .set_certificate import certify_over_set, plant_sets, set_chains

BACKOFF = 1          # at most this many 10 % steps down when the set certificate refuses the gains: the
#                      margins below (robust.margin) are the same gains further down, and on the new arm of
#                      docs/results.md §4 none of 7 steps helped while each cost a set certificate (~18 s)
SCAN = 48            # geometric scan points of the common ω between 1 s⁻¹ and the Nyquist rate
SCREEN_LIMIT = 4000  # frozen loops of the set above which the search screens a subset of vertex pairs (_Set._screen)
SCREEN_PAIRS = 8     # the vertex pairs each probe keeps
SCREEN_PROBES = ((0.01, None), (0.01, 1.0), (0.03, None), (0.03, 1.0))   # (ω / Nyquist rate, β) of the probes
SCREEN_WIDEN = 2     # times the search starts again with the pairs a refusing set certificate found worst
SCREEN_TRIES = 4     # set certificates a screened search may ask for in all (each checks every loop: minutes)
BISECT = 16          # bisection steps on an edge (relative width 2⁻¹⁶ of the log bracket: far below the 3 kept digits)


def _round3(v: float) -> float:
    return float(f"{v:.3g}")


class _Set:
    """The frozen implemented loops of the set for any gains of the family: plants × chains × pairs.

    The loop matrices do not depend on the gains, so they are built once (per flavour: with or
    without the integral state) and every candidate costs batched products and eigenvalues only."""

    def __init__(self, ar: Mapping, record: Mapping | None, sensing: Mapping, polytope: bool):
        A_sets, E_sets = plant_sets(ar, record, polytope)
        self.A = [np.asarray(A, float) for A in A_sets]
        self.E = [np.asarray(E, float) for E in E_sets]
        self.ar = ar
        self.chains = [c for cs in set_chains(sensing, record or {}).values() for c in cs]
        self.B, self.D = np.asarray(ar["B"], float), np.asarray(ar["D"], float)
        self.n = self.B.shape[1]
        self._mats: dict = {}
        self._failed: dict = {}   # per flavour (integral or not): (group, loop) that last failed decays()
        self.loops = len(self.A) * len(self.chains) * len(self.A[0]) * len(self.E[0])
        self.pairs = None if self.loops <= SCREEN_LIMIT else self._screen()

    def _screen(self) -> np.ndarray:
        """The vertex pairs (i, k) the search looks at when the set has more than :data:`SCREEN_LIMIT`
        frozen loops: per probe of :data:`SCREEN_PROBES` (ω as a fraction of the Nyquist rate, integral
        ratio β; the family's first damping), the :data:`SCREEN_PAIRS` pairs whose loops of the nominal
        plant on the slowest chain of the set (the longest delay, the lowest filter cutoff) have the
        largest spectral radius; then every plant and chain at those pairs. The set certificate of the
        chosen gains checks every loop, and the pairs it finds worst join the screen when it refuses
        (:meth:`widen`)."""
        dt = self.chains[0].dt
        keep: set = set()
        for fraction, beta in SCREEN_PROBES:
            F = inertia_scheduled(self.ar["A"], self.ar["E_lmi"], fraction * math.pi / dt, DEFAULTS["damping"][0],
                                  integral=beta)
            keep |= set(largest_radius_pairs(self.A[0], self.E[0], self.B, self.D, F, self.chains, SCREEN_PAIRS))
        return np.array(sorted(keep))

    def widen(self, pairs) -> int:
        """Add vertex pairs to the screen (the loops are rebuilt); the number added."""
        have = {tuple(p) for p in self.pairs.tolist()}
        new = [tuple(int(x) for x in p) for p in pairs if tuple(int(x) for x in p) not in have]
        if new:
            self.pairs = np.array(sorted(have | set(new)))
            self._mats, self._failed = {}, {}
        return len(new)

    def gains(self, omega, zeta, beta=None) -> np.ndarray:
        """``F[i][k]``: n×2n, or n×3n with an integral ratio β (:func:`lmi.loop_certificate.inertia_scheduled`)."""
        return inertia_scheduled(self.ar["A"], self.ar["E_lmi"], omega, zeta, integral=beta)

    def matrices(self, integral: bool) -> list:
        """Per group of loops of one size (one delay): stacked ``(𝒜, ℬ, 𝒢, H, pairs, chains)``, each
        loop's vertex pair (i, k) and chain."""
        if integral not in self._mats:
            groups: dict = {}
            for A, E in zip(self.A, self.E):
                for chain in self.chains:
                    g = groups.setdefault((chain.delay, chain.difference, bool(chain.pole), bool(chain.lowpass)),
                                          ([], [], []))
                    pairs = self.pairs if self.pairs is not None else [(i, k) for i in range(len(A)) for k in range(len(E))]
                    for i, k in pairs:
                        g[0].append(loop_matrices(A[i], E[k], self.B, self.D, chain, integral))
                        g[1].append((i, k))
                        g[2].append(chain)
            self._mats[integral] = [tuple(np.stack([r[j] for r in rows]) for j in range(4))
                                    + (np.array(pairs), chains) for rows, pairs, chains in groups.values()]
        return self._mats[integral]

    def closed(self, omega, zeta, beta=None) -> list:
        """Per group of :meth:`matrices`: ``(𝒜_cl stack, per-loop F, the group)`` of the candidate."""
        F = self.gains(omega, zeta, beta)
        out = []
        for mats in self.matrices(beta is not None):
            Acal, Bcal, _, H, pairs, _ = mats
            Fl = F[pairs[:, 0], pairs[:, 1]]
            out.append((Acal - Bcal @ Fl @ H, Fl, mats))
        return out

    def radius(self, omega, zeta, beta=None) -> float:
        return max(float(np.max(np.abs(np.linalg.eigvals(Acl)))) for Acl, _, _ in self.closed(omega, zeta, beta))

    def decays(self, omega, zeta, rho: float, beta=None) -> bool:
        """``radius(omega, zeta, beta) < rho``, answered sooner when it is False: the loop that last failed
        the test is looked at first (one eigenvalue problem when it fails again, as it mostly does on an
        edge's bisection), then every loop, group by group."""
        closed, flavour = self.closed(omega, zeta, beta), beta is not None
        if flavour in self._failed:
            g, j = self._failed[flavour]
            if not np.max(np.abs(np.linalg.eigvals(closed[g][0][j]))) < rho:
                return False
        for g, (Acl, _, _) in enumerate(closed):
            r = np.max(np.abs(np.linalg.eigvals(Acl)), axis=-1)
            j = int(np.argmax(r))
            if not r[j] < rho:
                self._failed[flavour] = (g, j)
                return False
        return True

    def noise_rms(self, omega, zeta, counts: int, beta=None, *, angle: bool = False):
        """The steady-state RMS command and RMS command rate per joint (N·m, N·m/s) that the encoder's
        rounding alone causes, worst over the set's frozen loops: the rounding as white noise of
        variance Δ²/12 (Δ = 2π/counts) on every measured angle, through the loop (the difference, the
        filter, the integral and the controller see it; the previous measured angle, the filter state
        and the integral carry it). With ``angle``, also the RMS error of the true angle it causes
        (rad per joint), worst over the loops, as a third array. Every loop of a group at once
        (:func:`stationary_covariance`)."""
        n, step = self.n, 2.0 * math.pi / counts
        var = step * step / 12.0
        worst_u, worst_r, worst_q = np.zeros(n), np.zeros(n), np.zeros(n)
        noise_inputs: dict = {}

        def diag(M):   # the worst RMS over the loops per joint; a loop that does not decay has no bound (inf)
            return np.nan_to_num(np.sqrt(np.maximum(np.diagonal(M, axis1=-2, axis2=-1), 0.0)), nan=np.inf).max(axis=0)

        for Acl, K, (_, Bcal, _, H, _, chains) in self.closed(omega, zeta, beta):
            for chain in chains:
                if chain not in noise_inputs:
                    noise_inputs[chain] = measurement_noise_input(chain, self.B.shape[0], n, beta is not None)
            J = np.stack([noise_inputs[c][0] for c in chains])
            Hn = np.stack([noise_inputs[c][1] for c in chains])
            Nn = J - Bcal @ K @ Hn
            X = stationary_covariance(Acl, var * Nn @ np.swapaxes(Nn, -1, -2))
            KH, KHn = K @ H, K @ Hn
            KHt, KHnt = np.swapaxes(KH, -1, -2), np.swapaxes(KHn, -1, -2)
            with np.errstate(over="ignore", invalid="ignore"):   # a loop that does not decay: X is inf, so NaN here
                Su = KH @ X @ KHt + var * KHn @ KHnt
                C1 = KH @ Acl @ X @ KHt + var * KH @ Nn @ KHnt
                Sr = (2.0 * Su - C1 - np.swapaxes(C1, -1, -2)) / chains[0].dt ** 2
            worst_u, worst_r = np.maximum(worst_u, diag(Su)), np.maximum(worst_r, diag(Sr))
            worst_q = np.maximum(worst_q, diag(X[:, :n, :n]))
        return (worst_u, worst_r, worst_q) if angle else (worst_u, worst_r)

    def predicted_rmse(self, omega, zeta, beta, counts: int | None, disturbance: tuple) -> dict:
        """The steady-state prediction of the score: per joint the RMS angle error of the rounding
        (:meth:`noise_rms`, none without an encoder) and of the disturbance (:meth:`disturbance_rms`),
        each worst over the loops, combined as sqrt(σ_q² + σ_w²); with the rounding's RMS command and rate."""
        n = self.n
        if counts:
            u_rms, rate_rms, q_rms = self.noise_rms(omega, zeta, counts, beta, angle=True)
        else:
            u_rms, rate_rms, q_rms = np.zeros(n), np.zeros(n), np.zeros(n)
        d_rms = self.disturbance_rms(omega, zeta, beta, *disturbance)
        return {"rmse_q": np.sqrt(q_rms ** 2 + d_rms ** 2), "from_quantization": q_rms, "from_disturbance": d_rms,
                "rms_torque": u_rms, "rms_torque_rate": rate_rms}

    def disturbance_rms(self, omega, zeta, beta, amplitude: Sequence[float], frequency: Sequence[float]) -> np.ndarray:
        """The RMS angle error per joint (rad) that the sinusoidal torque disturbance of the scenario
        (``amplitude`` N·m at ``frequency`` rad/s, per joint, held over each step) causes in steady state,
        worst over the set's frozen loops: ``sqrt(Σ_k A_k²/2 |T_jk(e^{iω_k dt})|²)``, T the loop's
        transfer from the held torque to the angle error. A constant disturbance (ω = 0) with integral
        action leaves none."""
        n = self.n
        worst = np.zeros(n)
        for Acl, _, (_, _, G, _, _, chains) in self.closed(omega, zeta, beta):
            N = Acl.shape[1]
            power = np.zeros((Acl.shape[0], n))
            for k in range(n):
                zs = np.array([np.exp(1j * float(frequency[k]) * c.dt) for c in chains])
                T = np.linalg.solve(zs[:, None, None] * np.eye(N)[None] - Acl, G[:, :, k:k + 1].astype(complex))
                power += 0.5 * float(amplitude[k]) ** 2 * np.abs(T[:, :n, 0]) ** 2
            worst = np.maximum(worst, np.sqrt(power.max(axis=0)))
        return worst


DOUBLINGS = 40   # squarings of the loop matrix: the sum covers 2^40 samples (a loop decays far sooner)


def stationary_covariance(A: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """X = Σ_k A^k Q (A^k)ᵀ, the solution of X = A X Aᵀ + Q, for a stack of stable loops ``A`` (…, N, N)
    and covariances ``Q`` (…, N, N), by doubling: X ← X + A X Aᵀ, A ← A² (after j steps X holds the
    first 2^j terms). A sum of positive semidefinite terms, so it stays symmetric and semidefinite; it
    stops when no loop's X changes any more (at most :data:`DOUBLINGS` steps)."""
    X, P = np.array(Q, dtype=float), np.array(A, dtype=float)
    with np.errstate(over="ignore", invalid="ignore"):   # a loop that does not decay ends at inf: not quiet
        for _ in range(DOUBLINGS):
            add = P @ X @ np.swapaxes(P, -1, -2)
            X = X + add
            if not np.any(np.abs(add) > 1e-16 * np.abs(X)):
                break
            P = P @ P
        return 0.5 * (X + np.swapaxes(X, -1, -2))


GRAVITY_GRID = 25   # points per joint angle of the grid the static load is bounded on


def static_load(model: Mapping, record: Mapping | None) -> np.ndarray:
    """The largest |G_j(q)| per joint (N·m) over the angles of ``[domain]`` and the plants of the set (the
    nominal parameters and every parameter vertex): the torque that holding the arm still can take from
    the limit. On a grid of :data:`GRAVITY_GRID` points per angle, the box's corners included; G is
    model.json's ``dynamics.G``."""
    import sympy as sp

    dyn = model["dynamics"]
    n = int(model["n"])
    names = list(model["state"])[:n]
    params = list(dyn["params"])
    syms = sp.symbols(names + params)
    G = sp.lambdify(syms, [sp.sympify(g) for g in dyn["G"]], "numpy")
    grids = [np.linspace(*model["domain"][q], GRAVITY_GRID) if q in model["domain"] else np.zeros(1) for q in names]
    Q = [g.ravel() for g in np.meshgrid(*grids, indexing="ij")]
    worst = np.zeros(n)
    for factors in [{}] + [v["factors"] for v in (record or {}).get("vertices") or []]:
        p = [float(model["params"][k]) * float(factors.get(k, 1.0)) for k in params]
        vals = G(*Q, *p)
        worst = np.maximum(worst, [float(np.max(np.abs(np.broadcast_to(v, Q[0].shape)))) for v in vals])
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


def _edge_of(S: _Set, zeta: tuple, b: tuple | None, rho: float, grid: np.ndarray, nyquist: float) -> list | None:
    """The edge bandwidth per joint for (ζ, β): the largest common ω whose every frozen loop of the set
    decays at ρ, then each joint's own (module docstring); None when no ω of the scan decays."""
    n = S.n
    ok = lambda w: S.decays((w,) * n, zeta, rho, b)   # noqa: E731
    i0 = next((i for i, w in enumerate(grid) if ok(float(w))), None)   # the lowest bandwidth that decays
    if i0 is None:
        return None
    # the run of decaying bandwidths from it ends at the first that does not (scanned no further)
    i1 = next((i for i in range(i0 + 1, len(grid)) if not ok(float(grid[i]))), len(grid))
    common = float(grid[-1]) if i1 == len(grid) else _edge(ok, float(grid[i1 - 1]), float(grid[i1]))
    edge = [common] * n
    for j in range(n):   # each joint alone, the others at the edge
        def joint_ok(w, j=j):
            om = list(edge)
            om[j] = w
            return S.decays(tuple(om), zeta, rho, b)
        edge[j] = _edge(joint_ok, edge[j], min(3.0 * edge[j], nyquist))
    return edge


QUIET_STEP, QUIET_STEPS = 0.7, 20   # the downward steps of ω (to 0.7²⁰ ≈ 8e-4 of it) before the bisection
ROOT_TOL, ROOT_STEPS = 1e-6, 40     # the root of the rounding's cap: width of the log bracket, most steps


def _largest_quiet(ratio: Callable[[float], float], lo: float, hi: float) -> float:
    """The largest factor f in [lo, hi] with ``ratio(f)`` ≤ 1 (the rounding's RMS over its cap, growing
    with f; ``ratio(lo)`` ≤ 1 < ``ratio(hi)``), to a relative :data:`ROOT_TOL`: regula falsi on
    (log f, log ratio) with the Illinois halving, bisection where the secant leaves the bracket or a value
    is not finite. Returns the quiet end of the last bracket."""
    a, b = math.log(lo), math.log(hi)
    ga, gb = math.log(max(ratio(lo), 1e-300)), math.log(ratio(hi))
    side = 0
    for _ in range(ROOT_STEPS):
        if b - a <= ROOT_TOL:
            break
        c = b - gb * (b - a) / (gb - ga) if math.isfinite(ga) and math.isfinite(gb) and gb != ga else 0.5 * (a + b)
        if not a < c < b:
            c = 0.5 * (a + b)
        r = ratio(math.exp(c))
        gc = math.log(r) if r > 0 else -math.inf
        if gc <= 0:
            a, ga = c, gc
            if gc >= -ROOT_TOL:   # at the cap to that precision, from below
                break
            if side == -1:
                gb *= 0.5
            side = -1
        else:
            b, gb = c, gc
            if side == 1:
                ga *= 0.5
            side = 1
    return math.exp(a)


def _quieted(S: _Set, omega: list, zeta: tuple, b: tuple | None, counts: int, caps: Sequence[float],
             which: int = 0) -> tuple[list | None, list]:
    """ω with each joint lowered until the RMS command (``which`` = 0, N·m) or the RMS command rate (1, N·m/s)
    that the encoder's rounding causes is at most that joint's cap, and the joints that were lowered; ω is
    None when no ω down to :data:`QUIET_STEP` ** :data:`QUIET_STEPS` of it is quiet enough (with every
    loop of the set decaying)."""
    omega, capped = list(omega), []
    for j in range(S.n):
        def ratio(f, j=j):   # the rounding's RMS over joint j's cap, joint j's ω scaled by f
            om = list(omega)
            om[j] = f * omega[j]
            return S.noise_rms(tuple(om), zeta, counts, b)[which][j] / float(caps[j])
        if ratio(1.0) > 1.0:
            # the rounding's command grows with ω where the loops decay, and a loop that does not decay (ω too
            # low for an arm that gravity destabilizes) has none: step down to the first quiet ω, then bisect up
            lo, hi = None, 1.0
            for k in range(1, QUIET_STEPS + 1):
                if ratio(QUIET_STEP ** k) <= 1.0:
                    lo = QUIET_STEP ** k
                    break
                hi = QUIET_STEP ** k
            if lo is None:
                return None, capped + [j + 1]
            omega[j] *= _largest_quiet(ratio, lo, hi)
            capped.append(j + 1)
    return omega, capped


PEAK = 4.0   # the rounding's command peaks at up to this many times its RMS (measured 3.4 on a new arm's worst member)


def _torque_caps(torque_limit: Sequence[float], share: float, load: Sequence[float] | None) -> list[float]:
    """Per joint, the RMS command the rounding may cause: ``share`` of the limit, and at most the part of it
    the static load leaves, divided by :data:`PEAK` (a joint that holds a heavy arm has little room)."""
    caps = [share * float(v) for v in torque_limit]
    if load is not None:
        caps = [min(c, max(float(v) - float(g), 0.0) / PEAK) for c, v, g in zip(caps, torque_limit, load)]
    return caps


def _candidates(S: _Set, z: float, beta: float, rho: float, grid: np.ndarray, nyquist: float,
                margins: Sequence[float], counts: int | None, torque_limit: Sequence[float] | None, share: float,
                disturbance: tuple, log: Callable[[str], None], torque_rate: Sequence[float] | None = None,
                load: Sequence[float] | None = None, nominal: tuple | None = None) -> list[dict]:
    """The candidates of one (damping, integral ratio): its edge, then per margin the kept ω and the
    predicted worst RMSE over the set (module docstring)."""
    n = S.n
    zeta = (float(z),) * n
    b = None if beta == 0 else (float(beta),) * n
    name = f"damping {z:g}, integral ratio {beta:g}"
    edge = _edge_of(S, zeta, b, rho, grid, nyquist)
    if edge is None:
        log(f"lmi: robust design, {name}: no omega decays on every loop of the set")
        return [{"damping": float(z), "integral": float(beta),
                 "verdict": f"no common omega in [1, {nyquist:.4g}] 1/s decays at rho = {rho} on every loop of the set"}]
    out = []
    for m in margins:
        omega, capped = [m * w for w in edge], []
        if counts and torque_limit is not None:
            omega, capped = _quieted(S, omega, zeta, b, counts, _torque_caps(torque_limit, share, load))
        if omega is not None and counts and torque_rate is not None:
            omega, slowed = _quieted(S, omega, zeta, b, counts, torque_rate, which=1)
            capped = sorted(set(capped) | set(slowed))
        if omega is not None:
            omega = [_round3(w) for w in omega]
            pr = S.predicted_rmse(tuple(omega), zeta, b, counts, disturbance)
        if omega is None or not np.all(np.isfinite(pr["rmse_q"])):
            out.append({"damping": float(z), "integral": float(beta), "margin": float(m),
                        "edge_omega": [float(w) for w in edge], "capped_joints": capped,
                        "verdict": (f"no omega of joint(s) {', '.join(map(str, capped))} keeps the encoder's rounding "
                                    "within its cap with every loop of the set decaying" if capped else
                                    "the loops of the set do not all decay at the kept omega")})
            continue
        rec = {"damping": float(z), "integral": float(beta), "margin": float(m),
               "edge_omega": [float(w) for w in edge], "omega": omega,
               "worst_radius": S.radius(tuple(omega), zeta, b), "score": float(pr["rmse_q"].max()),
               "predicted_rmse_q": pr["rmse_q"].tolist(), "from_disturbance": pr["from_disturbance"].tolist(),
               "from_quantization": pr["from_quantization"].tolist(),
               "quantization": {"counts": counts, "rms_torque": pr["rms_torque"].tolist(),
                                "rms_torque_rate": pr["rms_torque_rate"].tolist(), "capped_joints": capped}}
        if nominal is not None:   # the same prediction for the nominal plant on the designed loop alone
            S_nom, nominal_counts = nominal
            rec["predicted_nominal_rmse_q"] = S_nom.predicted_rmse(tuple(omega), zeta, b, nominal_counts,
                                                                   disturbance)["rmse_q"].tolist()
        out.append(rec)
    if not any("omega" in c for c in out):
        log(f"lmi: robust design, {name}: edge omega {', '.join(f'{w:.4g}' for w in edge)} 1/s; no margin keeps the "
            "encoder's rounding within its caps")
        return out
    best = min((c for c in out if "omega" in c), key=lambda c: c["score"])
    log(f"lmi: robust design, {name}: edge omega {', '.join(f'{w:.4g}' for w in edge)} 1/s; best at margin "
        f"{best['margin']:g}: omega {', '.join(f'{w:g}' for w in best['omega'])}"
        + (f" (joint(s) {', '.join(map(str, best['quantization']['capped_joints']))} lowered for the {counts} "
           "counts/rev encoder)" if best["quantization"]["capped_joints"] else "")
        + f", predicted worst RMSE q {', '.join(f'{v:.3g}' for v in best['predicted_rmse_q'])} rad")
    return out


def _screen_record(S: _Set, widened: list) -> dict | None:
    """What the search looked at, for design.json: every loop, or the screened vertex pairs."""
    if S.pairs is None:
        return None
    return {"loops_of_the_set": S.loops, "pairs_screened": len(S.pairs),
            "pairs_of_the_set": len(S.A[0]) * len(S.E[0]), "widened": widened,
            "rule": (f"the set has more than {SCREEN_LIMIT} frozen loops: the search looks at the vertex pairs of "
                     "largest spectral radius for its probe gains (lmi.robust_design._Set._screen), with every plant "
                     "and chain, and the set certificate of the chosen gains checks every loop")}


def choose(ar: Mapping, record: Mapping | None, sensing: Mapping, rho: float, *, polytope: bool,
           margin: Sequence[float] = DEFAULTS["margin"], damping: Sequence[float] = DEFAULTS["damping"],
           counts: int | None = None, torque_limit: Sequence[float] | None = None,
           quantization_torque: float = DEFAULTS["quantization_torque"],
           integral: Sequence[float] = DEFAULTS["integral"], disturbance: tuple | None = None,
           torque_rate: Sequence[float] | None = None, load: Sequence[float] | None = None,
           nominal_counts: int | None = None, lyapunov: tuple = (False, 1), lowpass: Sequence[float] = (0.0,),
           accept: Callable[[tuple, tuple, tuple | None], str | None] | None = None, workers: int = 1,
           log: Callable[[str], None] = lambda s: None) -> tuple[tuple, tuple, tuple | None, dict]:
    """The robust design: ``(omega per joint, damping per joint, integral ratio per joint or None, record)``
    (see the module docstring).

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
    margin : sequence of float
        The fractions of the edge bandwidth tried, each in (0, 1).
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
    integral : sequence of float
        The integral ratios β tried with every damping (0: no integral action).
    disturbance : tuple or None
        ``(amplitude, frequency)`` per joint (N·m, rad/s) of the scenario's torque disturbance, for the
        score (:meth:`_Set.disturbance_rms`); None: 0.5 N·m at 2, 3, … rad/s.
    load : sequence of float or None
        Per joint, the largest static torque the arm needs (:func:`static_load`, N·m): the rounding's RMS
        command is also kept below ``(limit − load) / PEAK``.
    nominal_counts : int or None
        The designed loop's own encoder: each candidate also gets the prediction for the nominal plant on
        that loop alone (``predicted_nominal_rmse_q``, the nominal end of the trade-off curve).
    torque_rate : sequence of float or None
        With ``counts``: per joint, the largest predicted RMS command rate (N·m/s) the rounding may cause;
        each joint's ω is lowered until it holds (the white-noise prediction over-states the measured
        rate 2–3× on the shipped arms, so this cap is conservative). None: no cap.
    lyapunov : tuple
        ``(per_plant, filter_segments)``: the Lyapunov matrices of the set certificate
        (:func:`lmi.set_certificate.certify_over_set`).
    lowpass : sequence of float
        The cutoffs (Hz, 0 = none) of the controller's own low-pass on the velocity estimate tried
        (``[design].velocity_lowpass_hz``): every candidate is searched on each, the loop with that low-pass.
    accept : callable or None
        ``accept(omega, zeta, beta)``: None when the gains pass the checks the caller runs after the search
        (the lmi stage: Theorem 1 for the ideal loop and the sampled check), else why not; asked before
        each set certificate, and a refused candidate gives way to the next (no back-off: a lower ω does
        not attenuate better).
    workers : int
        Processes for each set certificate (its delays side by side; the same verdicts).
    log : callable
        Receives one progress line per candidate.

    Returns
    -------
    tuple
        ``(omega, zeta, beta, record)``; ``beta`` is None for a design without integral action;
        ``record`` has every candidate (edge, chosen ω, score, verdict), the chosen one, its set
        certificate and the time.

    Raises
    ------
    DesignError
        No candidate gives gains whose every frozen loop of the set decays, or the set certificate
        refuses every candidate after the back-off (exit 3).
    """
    t0 = time.perf_counter()
    chains = {float(f): {**sensing, "velocity_lowpass_hz": float(f)} for f in lowpass}
    sets = {f: _Set(ar, record, chain, polytope) for f, chain in chains.items()}
    nominals = {f: (_Set(ar, None, chain, polytope), nominal_counts) for f, chain in chains.items()}
    n = next(iter(sets.values())).n
    if disturbance is None:
        disturbance = ([DEFAULT_DISTURBANCE_AMPLITUDE] * n, default_disturbance_frequency(n))
    nyquist = math.pi / float(sensing["dt"])
    grid = np.geomspace(1.0, nyquist, SCAN)
    margins = (margin,) if isinstance(margin, (int, float)) else tuple(margin)
    empty = {"vertices": [], "parameters": {}, "tied": [], "sensing": {}}
    widened, asked = [], 0
    for attempt in range(SCREEN_WIDEN + 1):
        candidates, skipped = [], None
        for f, S in sorted(sets.items()):   # no low-pass (0) first
            capped = any(c.get("capped_joints") or (c.get("quantization") or {}).get("capped_joints")
                         for c in candidates)   # the candidates so far: those without a low-pass
            if f and 0.0 in sets and candidates and not capped:
                skipped = sorted(g for g in sets if g)
                log(f"lmi: robust design: without a low-pass no joint is lowered for the encoder, so the low-pass "
                    f"cutoffs {', '.join(f'{g:g}' for g in skipped)} Hz are not searched (they would cost phase only)")
                break
            candidates += [{**c, "velocity_lowpass_hz": f} for z in damping for beta in integral
                           for c in _candidates(S, z, beta, rho, grid, nyquist, margins, counts, torque_limit,
                                                quantization_torque, disturbance,
                                                lambda line, f=f: log(line if len(sets) == 1 else line.replace(
                                                    "robust design, ", f"robust design, low-pass {f:g} Hz, ", 1)),
                                                torque_rate, load, nominals[f])]
        ranked = sorted((c for c in candidates if "omega" in c), key=lambda c: c["score"])
        if not ranked:
            raise DesignError("method = \"robust\": no damping of [design].robust.damping gives gains whose every "
                              "frozen loop of the set decays; widen the damping list, raise [design].implemented_rho "
                              f"(now {rho}), or narrow [uncertainty]", where="[design].method")
        restart = False
        for c in ranked:
            omega, zeta = tuple(c["omega"]), (c["damping"],) * n
            beta = None if c["integral"] == 0 else (c["integral"],) * n
            S, chain = sets[c["velocity_lowpass_hz"]], chains[c["velocity_lowpass_hz"]]
            for step in range(BACKOFF + 1):
                refused = accept(omega, zeta, beta) if accept is not None else None
                if refused is not None:
                    c.setdefault("tries", []).append({"omega": list(omega), "holds": False, "reason": refused,
                                                      "refused_by": "accept"})
                    log(f"lmi: robust design: omega {', '.join(f'{w:g}' for w in omega)}, damping {zeta[0]:g}, "
                        f"integral ratio {c['integral']:g}: {refused.split('. To relax')[0]}; the next candidate")
                    break
                cert = certify_over_set(ar, record or empty, chain, S.gains(omega, zeta, beta), polytope=polytope,
                                        rho=rho, label="robust", centre=False, lyapunov=lyapunov,
                                        verdict_only=S.pairs is None,   # a screened search widens from every delay
                                        workers=workers, log=log)
                c.setdefault("tries", []).append({"omega": list(omega), "holds": cert["holds"],
                                                  "reason": cert.get("reason")})
                asked += 1
                if cert["holds"]:
                    log(f"lmi: robust design: omega {', '.join(f'{w:g}' for w in omega)} 1/s, damping {zeta[0]:g}, "
                        f"integral ratio {c['integral']:g}"
                        + (f", velocity low-pass {c['velocity_lowpass_hz']:g} Hz" if c["velocity_lowpass_hz"] else "")
                        + f": certified over the set ({time.perf_counter() - t0:.1f} s)")
                    chosen = {"omega": list(omega), "damping": list(zeta), "integral": None if beta is None else list(beta),
                              "velocity_lowpass_hz": c["velocity_lowpass_hz"]}
                    return omega, zeta, beta, {
                        "candidates": candidates, "chosen": chosen, "chosen_candidate": c,
                        "set_certificate": cert, "time": time.perf_counter() - t0,
                        "screen": _screen_record(S, widened), "lowpass_not_searched": skipped,
                        "rounding_torque_caps": (None if torque_limit is None else
                                                 _torque_caps(torque_limit, quantization_torque, load)),
                        "static_load": None if load is None else [float(v) for v in load],
                        "disturbance": {"amplitude": list(disturbance[0]), "frequency": list(disturbance[1])},
                        "criterion": ("least predicted worst RMSE q over the set's frozen loops (the encoder's rounding "
                                      "of the coarsest encoder as white noise, and the scenario's sinusoidal torque "
                                      "disturbance, in steady state), among gains its certificate accepts; the torque "
                                      "rate is not part of it")}
                if S.pairs is not None and attempt < SCREEN_WIDEN:
                    worst = [p[:2] for d in (cert.get("per_delay") or {}).values() if not d["holds"]
                             for p in d.get("largest_radius_pairs", [])]
                    added = S.widen(worst)
                    if added:
                        widened.append({"after": list(omega), "added": added})
                        log(f"lmi: robust design: the set certificate refused omega {', '.join(f'{w:g}' for w in omega)} "
                            f"({cert.get('reason')}); {added} vertex pair(s) join the screen, the search starts again")
                        restart = True
                        break
                if S.pairs is not None and asked >= SCREEN_TRIES:
                    raise DesignError(
                        f"method = \"robust\": the set has {S.loops} frozen loops, so the search screened "
                        f"{len(S.pairs)} vertex pairs, and the set certificate over every loop refused the "
                        f"{SCREEN_TRIES} gains it tried (last: omega {', '.join(f'{w:g}' for w in omega)}, damping "
                        f"{zeta[0]:g}, integral ratio {c['integral']:g}: {cert.get('reason')}); narrow "
                        "[uncertainty] or [domain], or raise [design].implemented_rho", where="[design].method")
                omega = tuple(_round3(0.9 * w) for w in omega)
            if restart:
                break
        if not restart:
            break
    by_accept = sum(1 for c in ranked if c.get("tries") and c["tries"][-1].get("refused_by") == "accept")
    if by_accept:
        raise DesignError(f"method = \"robust\": no candidate passed: {by_accept} of {len(ranked)} failed the checks "
                          "of the ideal loop (Theorem 1 at [design].zeta and alpha, the sampled check)"
                          + ("" if by_accept == len(ranked) else ", the set certificate refused the others")
                          + f" (last: {ranked[-1]['tries'][-1]['reason'].split('. To relax')[0]}); set "
                          "[design].zeta = \"minimize\" (the ideal loop's attenuation is then reported, not "
                          "required), lower [design].alpha, or raise [design].implemented_rho", where="[design].method")
    raise DesignError("method = \"robust\": the set certificate refused every candidate after "
                      f"{BACKOFF} back-off steps (last: {ranked[-1]['tries'][-1]['reason']}); lower "
                      "[design].robust.margin or raise [design].implemented_rho", where="[design].method")
