"""Certified H∞ PDC tracking gains that work at the controller's sample rate.

README section (paste as is)
----------------------------

**Gain shaping: the sampled-loop disk.** Theorem 1 alone is the wrong problem for a digital
controller. The torque disturbance is matched (``D = B``), so minimising ζ is achieved by ever larger
gains: Clarabel returns ‖F‖ ≈ 10⁶ with ζ ≈ 0.004, whose vertex loops, sampled with a zero-order
hold at 1 kHz, have eigenvalues of modulus 10²–10³ (``shaping = "none"`` shows it). Bounding ‖M_ik‖ and P1 from below (the naive gain
bound) keeps the loop stable but weak (≈ 4·10⁻² rad RMSE), and a continuous-time pole disk sized from
``dt`` with α = 0.5 gives position gains of a few hundred: ≈ 5× the disturbance error of the PD
baseline.

The ``lmi`` stage therefore constrains what is actually checked before code is written: for every rule
pair (i, k) it discretises the frozen vertex plant ``E_k ẋ = A_i x + B u`` exactly with a zero-order hold
at the model's ``dt`` — ``(Ad_ik, Bd_ik)`` — and adds the LMI

    [ −ρ P1 , Ad_ik P1 − Bd_ik M_ik ; ⋆ , −ρ P1 ] ≺ 0      ⇔      Φ_ik P1 Φ_ikᵀ ≺ ρ² P1,  Φ_ik = Ad_ik − Bd_ik F_ik

with the *same* ``P1`` and ``M_ik = F_ik P1`` as Theorem 1, so it stays linear and adds one 2N×2N block
per pair. It puts every sampled vertex loop inside the disk ``|z| ≤ ρ`` (``[design].zoh_radius``,
default 0.95) with a common Lyapunov matrix. The disk does two things at once: it caps the fast modes
(for the mechanical plant the ZOH loop is close to forward Euler, so ``|1 + λ dt| ≤ ρ``: speeds below
≈ (1+ρ)/dt) and, because ``|z| ≤ ρ`` means ``Re λ ≤ ln ρ / dt``, it makes every frozen vertex loop decay at
least at ≈ 51 rad/s at 1 kHz. ζ is then minimised inside that region, which pushes the gains to the
sampling limit instead of to infinity. On the shipped two-link model (α = 0.5, default C_z) this gives
a certified ζ below the PD baseline's (0.0999 vs 0.110), a static disturbance-to-angle gain about 1.7×
smaller than the PD's (6.0·10⁻⁴ vs 1.0·10⁻³ rad per N·m, so it should track the seed scenario at
least as well), max ‖F_ik‖ ≈ 1.9·10⁴, and a worst sampled eigenvalue modulus of 0.948.

**Well-posedness.** Without a bound, the infimum of ζ is approached only as the descriptor multipliers
P3, P4 grow without limit: Clarabel then stops at an arbitrary, ill-conditioned point (a *larger*
strictness even gave a *smaller* ζ). ``[design].multiplier_bound`` (default 10⁴ in synthesis) caps
``|P3_ij|, |P4_ij|``; ζ depends on it (0.100 at 10⁴, 0.057 at 10⁶) but the stiffness that matters for
tracking does not (static gain 5.9–6.2·10⁻⁴ for 10⁴–10⁶, set by the ZOH disk), and at 10⁴ Clarabel
reports ``optimal`` with a certificate margin far above round-off.

Why this rather than the alternatives: the gain-norm bound needs a bisection against the ZOH check and
still couples position and velocity gains crudely; a continuous disk is only an approximation of the
sampled loop; searching α or ζ multiplies solves. The discrete disk is exact for each frozen vertex loop,
costs one solve, and shares P1 so the certificate stays that of Theorem 1. After solving, the stage
still recomputes every vertex loop's ZOH spectral radius independently and refuses (exit 3) when it
exceeds ``[design].zoh_rho_max`` (default 0.99). ``shaping = "none"`` reproduces the paper's unshaped
design (and is refused by that check).

**Sampled-loop H∞ (optional).** ``[design].sampled_hinf = true`` adds, for every rule pair, the
discrete bounded-real LMI of the ZOH-sampled frozen vertex loop ``e_{k+1} = (Ad − Bd F_ik) e_k + Bw w_k``,
``p_k = C_z1 e_k`` (derivation and the dt scaling in :mod:`lmi.theorem1`), with the same P1, M_ik and
γ = ζ², so that the one reported ζ bounds both the continuous T-S loop and every sampled frozen vertex
loop (Σ|p_k|² < ζ² Σ|w_k|², which needs no dt factor to compare with the continuous L2 gain). Without it,
one sampled vertex loop of the shipped design (pair (12, 1)) has an ℓ2 gain of 1.12 at the Nyquist
frequency (a weakly damped mode at z ≈ −0.94). The independent frequency sweep of
:func:`lmi.sampled.hinf_sweep` always records the worst sampled gain (``sampled.hinf_worst``, its pair and
frequency); with the option the design is refused (exit 3) unless it is ≤ ζ. Only ``C_z2 = 0`` is
supported (ė at a sample is not a state of the ZOH model); another C_z is exit 2 naming the key. The
code's default stays off: the shared P1 makes the bound conservative, so ζ rises (0.0999 → 0.171 on
the two-link model) although the measured sampled gain falls to 0.070. The shipped ``two_link.toml``
switches it on: its certificate then covers the controller as it runs, and it tracks the seed scenario
better (RMSE q 3.7·10⁻⁵ / 4.7·10⁻⁵ rad against 3.6·10⁻⁵ / 9.7·10⁻⁵ without).

**Analysis mode.** ``mode = "analysis"`` with ``fixed_gain = {kp = 1000, kd = 30}`` (or an n×2n matrix)
certifies that gain for every rule pair (``M_ik = F P1`` is linear in P1) and reports the best ζ; the
same certificate and sampled check apply. For the PD baseline over the default domain: ζ ≈ 0.110 at
α = 0.5, worst sampled modulus ≈ 0.98.

**What the certificate proves.** See :mod:`lmi.certificate`: with the corrected variant, decay rate α
and an L2 gain < ζ from the torque disturbance to ``C_z e*`` for the continuous-time T-S loop inside the
domain; not the sampled-data loop (checked per frozen vertex only), not outside the domain, not under
parameter mismatch or saturation. The ``as_printed`` variant proves stability with rate α but its ζ
bounds a disturbance entering the wrong row; the certificate reports what ζ the same solution proves
for the real channel.

Entry point
-----------
:func:`design` is a pure function ``model dict → design dict`` (the ``model.json`` value plus the keys
documented in the README). :mod:`lmi.__main__` reads and writes the files.
"""
from __future__ import annotations

import math
import time
import warnings
from typing import Any, Mapping

import numpy as np
import scipy.sparse as sp

from modelgen.errors import DesignError, ModelError

from . import certificate, sampled, theorem1
from .affine import Aff
from .options import DesignOptions, parse_design


# ---------------------------------------------------------------------------------------------------
# model.json → arrays
def _arrays(model: Mapping[str, Any]) -> dict:
    """The numeric parts of a model, with their shapes checked (ModelError naming the key)."""
    def arr(key):
        if key not in model:
            raise ModelError("missing", where=f"model.json: {key}")
        try:
            a = np.asarray(model[key], dtype=float)
        except (TypeError, ValueError) as exc:
            raise ModelError(f"not a numeric array ({exc})", where=f"model.json: {key}") from None
        if not np.all(np.isfinite(a)):
            raise ModelError("contains non-finite numbers", where=f"model.json: {key}")
        return a

    B, D = arr("B"), arr("D")
    Av, Ev = arr("A_vertices"), arr("E_vertices")
    if B.ndim != 2 or B.shape[0] % 2 or B.shape[0] != 2 * B.shape[1]:
        raise ModelError(f"must be 2n×n, got shape {B.shape}", where="model.json: B")
    N, n = B.shape
    if "n" in model and model["n"] != n:
        raise ModelError(f"n = {model['n']} but B is {N}×{n}", where="model.json: n")
    if D.shape != (N, n):
        raise ModelError(f"must be {N}×{n} like B, got {D.shape}", where="model.json: D")
    for key, V in (("A_vertices", Av), ("E_vertices", Ev)):
        if V.ndim != 3 or V.shape[1:] != (N, N) or V.shape[0] < 1:
            raise ModelError(f"must be a list of {N}×{N} matrices, got shape {V.shape}",
                             where=f"model.json: {key}")
        count = V.shape[0]
        if count & (count - 1):
            raise ModelError(f"{count} vertices is not a power of two", where=f"model.json: {key}")
    prem = model.get("premises") or []
    for key, V, tag in (("A_vertices", Av, "A"), ("E_vertices", Ev, "E")):
        p = sum(1 for q in prem if isinstance(q, Mapping) and q.get("matrix") == tag)
        if prem and V.shape[0] != 2 ** p:
            raise ModelError(f"{V.shape[0]} vertices but {p} premises of matrix {tag!r} (expected 2^{p})",
                             where=f"model.json: {key}")
    for k, E in enumerate(Ev):
        if np.linalg.cond(E) > 1e12:
            raise ModelError(f"E vertex {k} is singular (the descriptor model needs an invertible E)",
                             where="model.json: E_vertices")
    return {"A": Av, "E": Ev, "B": B, "D": D, "N": N, "n": n}


def _gain_key(structure: str, i: int, k: int, n_e: int) -> int:
    if structure == "pdc":
        return i * n_e + k
    if structure == "E_rules":
        return k
    return 0


def _gain_count(structure: str, n_a: int, n_e: int) -> int:
    return {"pdc": n_a * n_e, "E_rules": n_e, "common": 1}[structure]


# ---------------------------------------------------------------------------------------------------
def size_guard(ar: dict, opts: DesignOptions) -> theorem1.SizeEstimate:
    """Refuse (DesignError) before building when the problem is larger than the configured limits."""
    n_a, n_e, n = len(ar["A"]), len(ar["E"]), ar["n"]
    p = opts.cz_matrix(n).shape[0]
    gv = 0 if opts.mode == "analysis" else _gain_count(opts.gain_structure, n_a, n_e)
    est = theorem1.estimate(n_a, n_e, n, p, opts.variant,
                            opts.shaping == "zoh_disk" and opts.mode == "synthesis", gv, opts.sampled_hinf)
    if est.rule_pairs > opts.max_rule_pairs or est.lmi_rows > opts.max_lmi_rows:
        pa, pe = int(math.log2(n_a)), int(math.log2(n_e))
        raise DesignError(
            f"refusing to build: {n_a} A rules × {n_e} E rules = {est.rule_pairs} rule pairs, "
            f"{est.lmis} LMIs with {est.lmi_rows} rows and {est.variables} variables, above the limits "
            f"[design].max_rule_pairs = {opts.max_rule_pairs} / [design].max_lmi_rows = {opts.max_lmi_rows}. "
            f"Every A premise doubles the pairs ({pa} A premises, {pe} E premises): narrow the domain so "
            f"that premises become constant or can be merged, use fewer premises in the model, or "
            f"(knowing it may take a long time) raise the limits.", where="lmi size guard")
    return est


# ---------------------------------------------------------------------------------------------------
class _Problem:
    """The LMIs of one design as (G, c, size) triples over a global decision vector x: G x + c ⪰ 0."""

    def __init__(self, ar: dict, opts: DesignOptions):
        t0 = time.perf_counter()
        self.ar, self.opts = ar, opts
        N, n = ar["N"], ar["n"]
        n_a, n_e = len(ar["A"]), len(ar["E"])
        synth = opts.mode == "synthesis"
        self.minimize = opts.zeta is None
        sp_loc = theorem1.shared_space(N, n, self.minimize, synth)
        self.space = sp_loc
        self.gamma_index = next((off for name, _, _, off in sp_loc.blocks if name == "gamma"), None)
        self.shared = sp_loc.size - (n * N if synth else 0)
        self.n_gain = _gain_count(opts.gain_structure, n_a, n_e) if synth else 0
        self.nv = self.shared + self.n_gain * n * N
        m = sp_loc.size
        P1, P3, P4 = sp_loc.expr("P1"), sp_loc.expr("P3"), sp_loc.expr("P4")
        gamma = sp_loc.expr("gamma") if self.minimize else opts.zeta ** 2
        Fix = np.asarray(opts.fixed_gain, float) if opts.fixed_gain is not None else None
        Cz = opts.cz_matrix(n)
        eps = opts.strictness
        self.blocks: list[tuple[sp.csr_matrix, np.ndarray, int, str]] = []

        self._add(-P1, None, eps, "P1 > 0")
        for i, A in enumerate(ar["A"]):
            for k, E in enumerate(ar["E"]):
                key = _gain_key(opts.gain_structure, i, k, n_e) if synth else None
                M = sp_loc.expr("M") if synth else Fix @ P1
                if opts.variant == "corrected":
                    L = theorem1.corrected_lmi(A, E, ar["B"], ar["D"], Cz, opts.alpha, P1, P3, P4, M, gamma, m)
                else:
                    L = theorem1.as_printed_lmi(A, E, ar["B"], ar["D"], opts.alpha, P1, P3, P4, M, gamma, m)
                self._add(L, key, eps, f"Theorem 1 ({opts.variant}) pair ({i},{k})")
                if synth and opts.shaping == "zoh_disk":
                    Ad, Bd = sampled.zoh(A, ar["B"], E, opts.dt)
                    Lz = theorem1.zoh_disk_lmi(Ad, Bd, opts.zoh_radius, P1, M, m)
                    self._add(Lz, key, eps, f"ZOH disk pair ({i},{k})")
                if opts.sampled_hinf:  # same P1, M_ik and γ: ζ bounds the sampled vertex loop too
                    Ad, BB = sampled.zoh(A, np.hstack([ar["B"], ar["D"]]), E, opts.dt)
                    Bd, Bw = BB[:, :n], BB[:, n:]  # u and the held disturbance w
                    Lh = theorem1.sampled_hinf_lmi(Ad, Bd, Bw, Cz[:, :N], opts.dt, P1, M, gamma, m)
                    self._add(Lh, key, eps, f"sampled H-infinity pair ({i},{k})")
        self.assembly_time = time.perf_counter() - t0

    def _add(self, L: Aff, key: int | None, eps: float, label: str) -> None:
        """Store ``−L − eps·I ⪰ 0`` with local columns mapped to global ones."""
        s = L.shape[0]
        C = -L.const - eps * np.eye(s)
        G = -L.coef.reshape(s * s, -1)
        nloc = G.shape[1]
        cols = np.arange(nloc)
        if key is not None:  # the local M block is gain number `key` in the global vector
            cols = np.where(cols < self.shared, cols, self.shared + key * (nloc - self.shared) + (cols - self.shared))
        Gs = sp.csr_matrix(G)
        Gs = sp.csr_matrix((Gs.data, cols[Gs.indices], Gs.indptr), shape=(s * s, self.nv))
        self.blocks.append((Gs, C.reshape(-1), s, label))

    def values(self, x: np.ndarray) -> dict:
        """P1, P3, P4, γ and the gains F[i][k] from a global solution vector."""
        sp_loc, ar, opts = self.space, self.ar, self.opts
        N, n = ar["N"], ar["n"]
        xs = np.zeros(sp_loc.size)
        xs[:self.shared] = x[:self.shared]
        P1 = sp_loc.value("P1", xs)
        P1 = (P1 + P1.T) / 2
        out = {"P1": P1, "P3": sp_loc.value("P3", xs), "P4": sp_loc.value("P4", xs),
               "gamma": float(sp_loc.value("gamma", xs)[0, 0]) if self.minimize else opts.zeta ** 2}
        n_e = len(ar["E"])
        if opts.mode == "analysis":
            F = np.asarray(opts.fixed_gain, float)
            out["F"] = [[F for _ in ar["E"]] for _ in ar["A"]]
        else:
            try:
                P1inv = np.linalg.inv(P1)
            except np.linalg.LinAlgError:
                raise _numerical(opts, "P1 is singular, so the gains F_ik = M_ik P1⁻¹ do not exist") from None
            Fs = []
            for g in range(self.n_gain):
                Mv = x[self.shared + g * n * N: self.shared + (g + 1) * n * N].reshape(n, N)
                Fs.append(Mv @ P1inv)
            if not all(np.all(np.isfinite(F)) for F in Fs):
                raise _numerical(opts, f"the gains F_ik = M_ik P1⁻¹ are not finite (P1 has condition number "
                                       f"{np.linalg.cond(P1):.3g})")
            out["F"] = [[Fs[_gain_key(opts.gain_structure, i, k, n_e)] for k in range(n_e)]
                        for i in range(len(ar["A"]))]
        return out


def _numerical(opts: DesignOptions, what: str) -> DesignError:
    """A solution the solver returned but that cannot be used: exit 3, with what to change."""
    return DesignError(f"{_describe(opts)}: the solver's solution is numerically unusable: {what}. Raise "
                       f"[design].strictness (now {opts.strictness}), keep [design].multiplier_bound finite, "
                       f"or relax: {_relax_hint(opts)}.", where="lmi solution")


SCS_EPS = 1e-6         # SCS is first order: tighter costs minutes on the two-link problem
SCS_MAX_ITERS = 50000
SCS_TIME_LIMIT = 60.0  # s


def _solve(prob: _Problem, solver: str) -> tuple[np.ndarray, dict]:
    import cvxpy as cp

    t0 = time.perf_counter()
    x = cp.Variable(prob.nv)
    cons = [cp.reshape(G @ x + c, (s, s), order="C") >> 0 for G, c, s, _ in prob.blocks]
    if prob.minimize:
        obj = cp.Minimize(x[prob.gamma_index])
    else:
        obj = cp.Minimize(0)
    if prob.opts.multiplier_bound is not None:  # |P3_ij|, |P4_ij| ≤ bound: see the module docstring
        N = prob.ar["N"]
        a = N * (N + 1) // 2
        cons.append(cp.abs(x[a:a + 2 * N * N]) <= prob.opts.multiplier_bound)
    problem = cp.Problem(obj, cons)
    kwargs: dict[str, Any] = {}
    if solver == "scs":
        kwargs = {"eps_abs": SCS_EPS, "eps_rel": SCS_EPS, "max_iters": SCS_MAX_ITERS,
                  "time_limit_secs": SCS_TIME_LIMIT}
    t1 = time.perf_counter()
    try:
        with warnings.catch_warnings():  # "solution may be inaccurate": the status and certificate say it
            warnings.simplefilter("ignore", UserWarning)
            problem.solve(solver=cp.CLARABEL if solver == "clarabel" else cp.SCS, **kwargs)
    except (cp.error.SolverError, ArithmeticError, ValueError) as exc:
        raise DesignError(f"the solver {solver} failed on {_describe(prob.opts)} over "
                          f"{len(prob.ar['A']) * len(prob.ar['E'])} rule pairs: {str(exc).rstrip('.')}. This usually means "
                          f"the LMIs are infeasible or numerically borderline. To relax: "
                          f"{_relax_hint(prob.opts)}"
                          f"{'' if prob.opts.fallback_scs or solver == 'scs' else '; or set [design].fallback_scs = true'}.",
                          where="lmi solve") from None
    t2 = time.perf_counter()
    comp = float(problem.compilation_time or 0.0)
    info = {"name": solver, "status": problem.status,
            "time": (t2 - t1) - comp,
            "solver_time": float(problem.solver_stats.solve_time or 0.0),
            "iterations": problem.solver_stats.num_iters,
            "build_time": prob.assembly_time + (t1 - t0) + comp}
    return (None if x.value is None else np.asarray(x.value, float)), info


def _relax_hint(opts: DesignOptions) -> str:
    hints = []
    if opts.alpha > 0:
        hints.append(f"lower [design].alpha (now {opts.alpha})")
    if opts.zeta is not None:
        hints.append(f"raise [design].zeta (now {opts.zeta}) or set it to \"minimize\"")
    if opts.mode == "synthesis" and opts.shaping == "zoh_disk":
        hints.append(f"raise [design].zoh_radius towards [design].zoh_rho_max (now {opts.zoh_radius} ≤ "
                     f"{opts.zoh_rho_max}) or shorten [scenario].dt")
    if opts.sampled_hinf:
        hints.append("set [design].sampled_hinf = false (ζ then bounds the continuous loop only)")
    if opts.mode == "analysis":
        hints.append("certify a different [design].fixed_gain")
    if opts.gain_structure != "pdc" and opts.mode == "synthesis":
        hints.append("use [design].gain_structure = \"pdc\"")
    hints.append("narrow the model's domain (tighter sector bounds)")
    return "; ".join(hints)


def _describe(opts: DesignOptions) -> str:
    z = "minimised ζ" if opts.zeta is None else f"ζ = {opts.zeta}"
    s = (f"ZOH disk ρ = {opts.zoh_radius} at dt = {opts.dt}"
         if opts.mode == "synthesis" and opts.shaping == "zoh_disk" else "no sampled-loop shaping")
    g = f", fixed gain {np.asarray(opts.fixed_gain).tolist()}" if opts.mode == "analysis" else ""
    h = f", sampled H∞ LMI (same ζ) at dt = {opts.dt}" if opts.sampled_hinf else ""
    return f"Theorem 1 ({opts.variant}) with α = {opts.alpha}, {z}, {s}{g}{h}"


# ---------------------------------------------------------------------------------------------------
def design(model: Mapping[str, Any], overrides: Mapping[str, Any] | None = None) -> dict:
    """Solve, certify and check a design for ``model`` (a model.json value). Pure: returns a new dict.

    ``overrides`` replaces keys of ``model["design"]`` (same validation). Raises ModelError (exit 2) for
    bad input and DesignError (exit 3) when the LMIs are infeasible, the solver fails, the certificate
    does not hold or the sampled loop is not stable with margin.
    """
    ar = _arrays(model)
    raw = dict(model.get("design") or {})
    raw.update(overrides or {})
    opts = parse_design(raw, model.get("scenario"), ar["n"])
    if opts.variant == "as_printed" and opts.C_z is not None:
        raise ModelError("the printed eq. 29 has its own output rows; C_z applies to the corrected "
                         "variant only", where="[design].C_z")
    est = size_guard(ar, opts)

    prob = _Problem(ar, opts)
    solvers = [opts.solver] + (["scs"] if opts.fallback_scs and opts.solver != "scs" else [])
    last: Exception | None = None
    for solver in solvers:
        try:
            x, info = _solve(prob, solver)
            break
        except DesignError as exc:
            last = exc
    else:
        raise last  # type: ignore[misc]
    status = info["status"]
    if x is None or status not in ("optimal", "optimal_inaccurate"):
        raise DesignError(f"{_describe(opts)} over {est.rule_pairs} rule pairs: the solver reports "
                          f"'{status}'. To relax: {_relax_hint(opts)}.", where="lmi")
    if not np.all(np.isfinite(x)):
        raise _numerical(opts, f"the solver ('{status}') returned non-finite values")
    vals = prob.values(x)
    zeta = math.sqrt(max(vals["gamma"], 0.0))
    Cz = opts.cz_matrix(ar["n"])
    try:
        cert = certificate.check(ar["A"], ar["E"], ar["B"], ar["D"], vals["F"], vals["P1"], vals["P3"],
                                 vals["P4"], opts.alpha, zeta, Cz, opts.variant)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise _numerical(opts, f"the certificate check could not evaluate it ({exc})") from None
    cert["solver_status"] = status
    if not cert["holds"]:
        raise DesignError(f"{_describe(opts)}: the solver says '{status}' but the independent certificate "
                          f"does not hold (worst margin {cert.get('worst_margin')} at pair "
                          f"{cert.get('worst_pair')}, Lyapunov part {cert.get('lyapunov')}). Raise "
                          f"[design].strictness (now {opts.strictness}) or relax: {_relax_hint(opts)}.",
                          where="lmi certificate")
    try:
        samp = sampled.sampled_check(ar["A"], ar["E"], ar["B"], vals["F"], opts.dt, opts.zoh_rho_max,
                                     D=ar["D"], C1=Cz[:, :ar["N"]],
                                     zeta=zeta if opts.sampled_hinf else None)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise _numerical(opts, f"the sampled-loop check could not evaluate it ({exc})") from None
    samp["dt_source"] = ("[scenario].dt" if opts.dt_source == "[scenario].dt" else
                         f"default (no [scenario].dt in the model: modelgen.spec.DEFAULT_DT = {opts.dt} s)")
    samp["hinf_designed"] = opts.sampled_hinf
    if opts.sampled_hinf:
        samp["hinf_meaning"] = ("[design].sampled_hinf: the discrete bounded-real LMI with the same P1, M_ik "
                                "and zeta holds for every pair, so zeta also bounds the l2 gain of every "
                                "ZOH-sampled frozen vertex loop (and of blends of the vertex "
                                "discretisations); hinf_worst is the independent sweep of that gain")
    if samp["worst_modulus"] > opts.zoh_rho_max:
        if opts.mode == "analysis":
            what = "certify smaller gains ([design].fixed_gain) or shorten [scenario].dt"
        elif opts.shaping != "zoh_disk":
            what = "set [design].shaping = \"zoh_disk\" (the unshaped design drives the gains far beyond dt)"
        else:
            what = (f"lower [design].zoh_radius (now {opts.zoh_radius}) or raise [design].strictness "
                    f"(the disk LMI holds, so the excess is numerical)")
        raise DesignError(f"the sampled loop is not stable with margin: worst ZOH eigenvalue modulus "
                          f"{samp['worst_modulus']:.6g} at rule pair {samp['worst_pair']} exceeds "
                          f"[design].zoh_rho_max = {opts.zoh_rho_max} at dt = {opts.dt} s; {what}.",
                          where="lmi sampled check")
    if opts.sampled_hinf and not samp["hinf_passes"]:
        raise DesignError(f"{_describe(opts)}: the LMI holds but the independent frequency sweep of the "
                          f"sampled vertex loops finds an l2 gain {samp['hinf_worst']:.6g} at rule pair "
                          f"{samp['hinf_worst_pair']} above ζ = {zeta:.6g}. Raise [design].strictness (now "
                          f"{opts.strictness}); the excess is numerical.", where="lmi sampled check")

    gains = [[np.asarray(F).tolist() for F in row] for row in vals["F"]]
    fmax = max(float(np.linalg.norm(np.asarray(F), 2)) for row in vals["F"] for F in row)
    out = dict(model)
    out.update({
        "gains": gains,
        "P1": vals["P1"].tolist(), "P3": vals["P3"].tolist(), "P4": vals["P4"].tolist(),
        "alpha": opts.alpha,
        "zeta": zeta,
        "variant": opts.variant,
        "mode": opts.mode,
        "certificate": cert,
        "solver": info,
        "sampled": samp,
        "gain_norm_max": fmax,
        "size": est.as_dict(),
        "design_options": opts.as_dict(),
    })
    if opts.C_z is not None:
        out["C_z"] = Cz.tolist()
    return out
