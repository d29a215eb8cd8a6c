"""Certified H∞ PDC tracking gains that work at the controller's sample rate.

:func:`design` is a pure function ``model dict → design dict`` (the ``model.json`` value plus the keys
the README lists). It builds the corrected Theorem 1 for every rule pair (or the printed eq. 29), the
ZOH-disk gain shaping and, optionally, the sampled-loop H∞ LMI (:mod:`lmi.theorem1`); solves the
ζ-minimisation with Clarabel (SCS on request); replaces that solution by the unique central point of
the same LMIs (:mod:`lmi.center`); rounds the gains, P1, P3, P4 and ζ (``[design].gain_digits``); and
re-proves exactly the rounded numbers with the independent certificate (:mod:`lmi.certificate`) and
the sampled-loop checks (:mod:`lmi.sampled`). Bad input raises ModelError (exit 2); an infeasible
problem, a solver failure or a failed check raises DesignError (exit 3). Why the formulation is what
it is, with the measurements: ``docs/lmi.md``. :mod:`lmi.__main__` reads and writes the files.
"""
from __future__ import annotations

import math
import time
import warnings
from typing import Any, Mapping

import numpy as np
import scipy.sparse as sp

from tsfuzzy.cli import say
from tsfuzzy.errors import DesignError, ModelError

from . import center, certificate, conic, sampled, theorem1
from .affine import Aff, lmi_block
from .implemented import loop_gains
from .options import DesignOptions, parse_design, set_arguments
from .set_certificate import certify_over_set
from .rounding import ceil_significant, round_matrix
from tsfuzzy.vertices import affinity_defect, interpolate, normalized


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
    prem_E = [q for q in prem if isinstance(q, Mapping) and q.get("matrix") == "E"]
    return {"A": Av, "E": Ev, "B": B, "D": D, "N": N, "n": n, "E_lmi": Ev,
            "E_premises": [str(q.get("name")) for q in prem_E],
            "E_min": [float(q["min"]) for q in prem_E], "E_max": [float(q["max"]) for q in prem_E]}


def premise_set(model: Mapping[str, Any], ar: dict, opts: DesignOptions) -> tuple[dict, dict]:
    """The E matrices the LMIs range over, chosen by ``[design].premise_set``.

    ``"box"``: the 2^p corners of the E premises' certified box (model.json ``E_vertices``).
    ``"polytope"``: the vertices of modelgen's certified polytope (model.json ``E_polytope``: the box
    cut by facets whose offsets are interval-certified over the domain), E there being the affine
    interpolation of the box corners (:func:`tsfuzzy.vertices.interpolate`). ``"auto"``: the box when
    every box corner has E ≻ 0, else the polytope; an indefinite E at a vertex makes the −He(E_k P4)
    block infeasible whatever the gains (docs/lmi.md, "Premise sets").

    Returns the arrays with ``E_lmi`` set, and the record for design.json.
    """
    lam = [float(np.linalg.eigvalsh((E + E.T) / 2)[0]) for E in ar["E"]]
    box_pd = min(lam) > 0
    choice = opts.premise_set
    poly = model.get("E_polytope")
    if choice == "auto":
        choice = "box" if box_pd or not poly else "polytope"
    record = {"requested": opts.premise_set, "used": choice, "box_vertices": len(ar["E"]),
              "box_lambda_min": min(lam), "box_indefinite": [k for k, v in enumerate(lam) if v <= 0]}
    if choice == "box":
        if not box_pd:
            raise DesignError(f"E is not positive definite at E box corner(s) {record['box_indefinite']} "
                              f"(lambda_min down to {min(lam):.3g}): Theorem 1's block -He(E_k P4) < 0 cannot hold "
                              "there whatever the gains. Set [design].premise_set = \"polytope\" (or \"auto\") "
                              "to use modelgen's certified E polytope", where="lmi premise set")
        return ar, record
    if not poly:
        raise ModelError("premise_set = \"polytope\" but model.json has no E_polytope (modelgen computes one "
                         "only when a box corner of the E premises has an indefinite E)",
                         where="[design].premise_set")
    names = list(poly.get("premises") or [])
    if names != ar["E_premises"]:
        raise ModelError(f"E_polytope is over premises {names}, the model's E premises are {ar['E_premises']}",
                         where="model.json: E_polytope.premises")
    Z = np.asarray(poly.get("vertices"), float)
    if Z.ndim != 2 or Z.shape[1] != len(names) or not np.all(np.isfinite(Z)):
        raise ModelError(f"must be a list of points with {len(names)} coordinates", where="model.json: E_polytope.vertices")
    E_lmi = np.array([interpolate(ar["E"], normalized(z, ar["E_min"], ar["E_max"])) for z in Z])
    lam_p = [float(np.linalg.eigvalsh((E + E.T) / 2)[0]) for E in E_lmi]
    record.update({"polytope_vertices": len(Z), "polytope_lambda_min": min(lam_p),
                   "polytope_facets": len(poly.get("halfspaces") or []),
                   "meaning": "the LMIs hold at every (A box corner, E polytope vertex) pair; they are affine in "
                              "the premises for gains affine in them, so they hold on the product of the A box "
                              "and the polytope, which contains the premise image over the domain (modelgen's "
                              "interval proof of every facet, model.json E_polytope)"})
    if min(lam_p) <= 0:
        raise DesignError(f"E is not positive definite at E_polytope vertex {int(np.argmin(lam_p))} "
                          f"(lambda_min {min(lam_p):.3g}): no descriptor LMI can hold there", where="lmi premise set")
    return {**ar, "E_lmi": E_lmi}, record


def _gain_key(structure: str, i: int, k: int, n_e: int) -> int:
    if structure == "pdc":
        return i * n_e + k
    if structure == "E_rules":
        return k
    return 0


def _gain_count(structure: str, n_a: int, n_e: int) -> int:
    return {"pdc": n_a * n_e, "E_rules": n_e, "common": 1}[structure]


# ---------------------------------------------------------------------------------------------------
def size_guard(ar: dict, opts: DesignOptions, distinct: list | None = None) -> theorem1.SizeEstimate:
    """Count the formulation actually chosen (premise set, distinct closed loops, sampled LMIs) and
    refuse (DesignError) before building when it exceeds the configured limits, with its estimated time
    and memory and the options that would shrink it."""
    n_a, n_e, n = len(ar["A"]), len(ar["E_lmi"]), ar["n"]
    p = opts.cz_matrix(n).shape[0]
    synth = opts.mode == "synthesis"
    gv = _gain_count(opts.gain_structure, n_a, n_e) if synth else 0
    if distinct is None and not synth:
        distinct = distinct_pairs(ar, opts, fixed_gains(ar, opts))
    est = theorem1.estimate(n_a, n_e, n, p, opts.variant, opts.shaping == "zoh_disk" and synth, gv,
                            opts.sampled_hinf, None if synth else len(distinct))
    built = est.lmis - 1  # the LMIs per rule pair that are built (P1 > 0 aside)
    if built > opts.max_rule_pairs or est.lmi_rows > opts.max_lmi_rows:
        pa, pe = int(math.log2(n_a)), len(ar["E_premises"])
        shrink = []
        if synth or opts.scheduled_gain is None:
            shrink.append("method = \"scheduled\" with scheduled_gain (it cancels the matched A premises, so the "
                          f"A box drops out of Theorem 1: {est.rule_pairs} pairs become {n_e})")
        if opts.sampled_hinf:
            shrink.append(f"sampled_hinf = false (removes {est.rule_pairs} sampled LMIs)")
        if synth and opts.shaping == "zoh_disk":
            shrink.append(f"shaping = \"none\" (removes {est.rule_pairs} ZOH-disk LMIs; the sampled check "
                          "still runs)")
        if synth and opts.gain_structure == "pdc":
            shrink.append(f"gain_structure = \"E_rules\" ({n_a * n_e} gains become {n_e})")
        shrink.append("narrow the domain so that premises become constant or can be merged")
        raise DesignError(
            f"refusing to build: {n_a} A rules × {n_e} E vertices = {est.rule_pairs} rule pairs, "
            f"{built} LMIs with {est.lmi_rows} rows and {est.variables} variables (estimated "
            f"{_duration(est.seconds())} and {est.memory_bytes() / 2 ** 30:.2g} GiB for Clarabel), above the "
            f"limits [design].max_rule_pairs = {opts.max_rule_pairs} LMIs / [design].max_lmi_rows = "
            f"{opts.max_lmi_rows}. {pa} A premises, {pe} E premises. To shrink it: {'; '.join(shrink)}; or "
            f"(knowing the estimate) raise the limits.", where="lmi size guard")
    return est


def _duration(s: float) -> str:
    return f"{s:.2g} s" if s < 120 else (f"{s / 60:.2g} min" if s < 7200 else f"{s / 3600:.2g} h")


# ---------------------------------------------------------------------------------------------------
class _Problem:
    """The LMIs of one design as (G, c, size) triples over a global decision vector x: G x + c ⪰ 0."""

    def __init__(self, ar: dict, opts: DesignOptions, fixed: Any = None, distinct: list | None = None):
        """``fixed`` (analysis mode's gains over the LMIs' vertex pairs) and ``distinct`` (the pairs whose
        Theorem 1 LMI is built) are computed here when not given."""
        t0 = time.perf_counter()
        self.ar, self.opts = ar, opts
        N, n = ar["N"], ar["n"]
        n_a, n_e = len(ar["A"]), len(ar["E_lmi"])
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
        Fix = None if synth else (fixed_gains(ar, opts) if fixed is None else fixed)
        self.fixed = Fix  # analysis: the gains the LMIs are built for (the file's, or refined ones)
        Cz = opts.cz_matrix(n)
        eps = opts.strictness
        self.blocks: list[tuple[sp.csr_matrix, np.ndarray, int, str]] = []

        self._add(-P1, None, eps, "P1 > 0")
        self.distinct = distinct_pairs(ar, opts, Fix) if distinct is None else distinct
        for (i, k) in self.distinct:
            A, E = ar["A"][i], ar["E_lmi"][k]
            key = _gain_key(opts.gain_structure, i, k, n_e) if synth else None
            M = sp_loc.expr("M") if synth else Fix[i][k] @ P1
            if opts.variant == "corrected":
                L = theorem1.corrected_lmi(A, E, ar["B"], ar["D"], Cz, opts.alpha, P1, P3, P4, M, gamma, m)
            else:
                L = theorem1.as_printed_lmi(A, E, ar["B"], ar["D"], opts.alpha, P1, P3, P4, M, gamma, m)
            self._add(L, key, eps, f"Theorem 1 ({opts.variant}) pair ({i},{k})")
        per_pair = (synth and opts.shaping == "zoh_disk") or opts.sampled_hinf
        for i, A in enumerate(ar["A"] if per_pair else []):
            for k, E in enumerate(ar["E_lmi"]):
                key = _gain_key(opts.gain_structure, i, k, n_e) if synth else None
                M = sp_loc.expr("M") if synth else Fix[i][k] @ P1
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
        Gs, c, s = lmi_block(-L.const - eps * np.eye(s), -L.coef.transpose(2, 0, 1))
        nloc = Gs.shape[1]
        cols = np.arange(nloc)
        if key is not None:  # the local M block is gain number `key` in the global vector
            cols = np.where(cols < self.shared, cols, self.shared + key * (nloc - self.shared) + (cols - self.shared))
        Gs = sp.csr_matrix((Gs.data, cols[Gs.indices], Gs.indptr), shape=(s * s, self.nv))
        self.blocks.append((Gs, c, s, label))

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
            out["F"] = self.fixed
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


def fixed_gains(ar: dict, opts: DesignOptions, E_key: str = "E_lmi") -> list:
    """Analysis mode's gains ``F[i][k]`` at the pairs (A box corner i, E vertex k of ``ar[E_key]``: the
    LMIs' vertex set by default, ``"E"`` for the box corners the controller interpolates):
    ``[design].fixed_gain`` at every pair, or the inertia-scheduled ``[design].scheduled_gain``
    (:func:`lmi.loop_certificate.inertia_scheduled`, linear in E_k and A_i, so affine in the premises)."""
    Ev = ar.get(E_key, ar["E"])
    if opts.scheduled_gain is not None:
        from .loop_certificate import inertia_scheduled

        om, ze, cancel, beta = opts.scheduled_gain
        return inertia_scheduled(ar["A"], Ev, om, ze, cancel, integral=beta)[..., :2 * ar["n"]]
    F = np.asarray(opts.fixed_gain, float)
    return np.broadcast_to(F, (len(ar["A"]), len(Ev)) + F.shape)


def integral_gains(ar: dict, opts: DesignOptions, E_key: str = "E_lmi") -> np.ndarray | None:
    """The gains ``K[i][k]`` (n×n) on the integral of the measured angle error at the pairs of
    :func:`fixed_gains`, or None when the design has no integral action (``scheduled_gain.integral``,
    or the ratio ``method = "robust"`` chose)."""
    if opts.scheduled_gain is None or opts.scheduled_gain[3] is None:
        return None
    from .loop_certificate import inertia_scheduled

    om, ze, cancel, beta = opts.scheduled_gain
    return inertia_scheduled(ar["A"], ar.get(E_key, ar["E"]), om, ze, cancel, integral=beta)[..., 2 * ar["n"]:]


CLOSED_LOOP_DIGITS = 11  # closed loops equal to this many significant digits share one Theorem 1 LMI


def distinct_pairs(ar: dict, opts: DesignOptions, gains: list | None) -> list[tuple[int, int]]:
    """The rule pairs whose Theorem 1 LMIs are built: all of them in synthesis; in analysis, one pair
    per distinct frozen closed loop ``(A_i − B F_ik, E_k)``. Theorem 1 sees the pair only through
    ``A_i P1 − B F_ik P1 = (A_i − B F_ik) P1`` and ``E_k``, so pairs with equal closed loops have equal
    LMIs. With the matched premises cancelled (``scheduled_gain``: ``F_ik ∋ (A_i − A_c)``, B = [0; I])
    every A corner gives the same closed loop and the A box drops out of the problem exactly: 512 × 8
    pairs of the three-link arm become 8. Equality is judged to :data:`CLOSED_LOOP_DIGITS` digits
    (``A_i − (A_i − A_c)`` is ``A_c`` only to rounding); the certificate then checks every pair with
    its own numbers, so the collapse cannot hide a failing pair."""
    n_a, n_e = len(ar["A"]), len(ar["E_lmi"])
    if opts.mode == "synthesis" or gains is None:
        return [(i, k) for i in range(n_a) for k in range(n_e)]
    Acl = np.asarray(ar["A"])[:, None] - ar["B"] @ np.asarray(gains, float)       # (n_A, n_E, N, N)
    scale = np.maximum(np.max(np.abs(Acl), axis=(2, 3), keepdims=True), 1e-300)
    keys = np.round(Acl / scale, CLOSED_LOOP_DIGITS) + 0.0                         # + 0.0: no −0
    seen: dict = {}
    for i in range(n_a):
        for k in range(n_e):
            seen.setdefault((k, keys[i, k].tobytes()), (i, k))
    return sorted(seen.values(), key=lambda ik: (ik[1], ik[0]))


def _numerical(opts: DesignOptions, what: str) -> DesignError:
    """A solution the solver returned but that cannot be used: exit 3, with what to change."""
    return DesignError(f"{_describe(opts)}: the solver's solution is numerically unusable: {what}. Raise "
                       f"[design].strictness (now {opts.strictness}), keep [design].multiplier_bound finite, "
                       f"or relax: {_relax_hint(opts)}.", where="lmi solution")


SCS_EPS = 1e-6         # SCS is first order: tighter costs minutes on the two-link problem
SCS_MAX_ITERS = 50000
SCS_TIME_LIMIT = 60.0  # s


def _bound_rows(prob: _Problem, bound: float | None) -> tuple[sp.csr_matrix, np.ndarray] | None:
    """``|P3_ij|, |P4_ij| ≤ bound`` as ``K x ≤ h`` (see docs/lmi.md), or None without a bound."""
    if bound is None:
        return None
    N = prob.ar["N"]
    a, m = N * (N + 1) // 2, 2 * N * N
    I = sp.csr_matrix((np.ones(m), (np.arange(m), a + np.arange(m))), shape=(m, prob.nv))
    return sp.vstack([I, -I], format="csr"), np.full(2 * m, float(bound))


def _solve(prob: _Problem, solver: str) -> tuple[np.ndarray, dict]:
    """Minimise ζ² (or find a feasible point) over the LMIs: Clarabel through its native API
    (:mod:`lmi.conic`, no modelling layer), SCS through cvxpy. The info has build, setup and solve
    times separately."""
    objective = None
    if prob.minimize:
        objective = np.zeros(prob.nv)
        objective[prob.gamma_index] = 1.0
    # the centring's set (analysis mode bounds the multipliers for the centring): the solver's point is
    # then inside it, and the centring needs no phase 1
    bounds = _bound_rows(prob, CENTRING_BOUND if prob.opts.multiplier_bound is None else prob.opts.multiplier_bound)
    if solver == "clarabel":
        cp_ = conic.build(prob.nv, [(G, c, s) for G, c, s, _ in prob.blocks], objective,
                          *(bounds or (None, None)))
        try:
            res = conic.solve(cp_)
        except (BaseException) as exc:  # Clarabel raises PanicException (a BaseException) on bad data
            if isinstance(exc, (KeyboardInterrupt, SystemExit)):
                raise
            raise DesignError(f"the solver clarabel failed on {_describe(prob.opts)} over "
                              f"{len(prob.ar['A']) * len(prob.ar['E'])} rule pairs: {str(exc).rstrip('.')}. "
                              f"This usually means the LMIs are infeasible or numerically borderline. To relax: "
                              f"{_relax_hint(prob.opts)}"
                              f"{'' if 'scs' in prob.opts.solvers else SCS_NEXT}.",
                              where="lmi solve") from None
        info = {"name": solver, "status": res.status, "interface": "clarabel native API (lmi.conic)",
                "build_time": prob.assembly_time + cp_.build_time, "setup_time": res.setup_time,
                "solve_time": res.solve_time, "time": res.setup_time + res.solve_time,
                "solver_time": res.solve_time, "iterations": res.iterations,
                "conic_rows": cp_.rows, "psd_blocks": len(cp_.psd_sizes)}
        return res.x, info
    import cvxpy as cvx

    t0 = time.perf_counter()
    x = cvx.Variable(prob.nv)
    cons = [cvx.reshape(G @ x + c, (s, s), order="C") >> 0 for G, c, s, _ in prob.blocks]
    if bounds is not None:
        cons.append(bounds[0] @ x <= bounds[1])
    problem = cvx.Problem(cvx.Minimize(objective @ x) if objective is not None else cvx.Minimize(0), cons)
    kwargs = {"eps_abs": SCS_EPS, "eps_rel": SCS_EPS, "max_iters": SCS_MAX_ITERS,
              "time_limit_secs": SCS_TIME_LIMIT}
    t1 = time.perf_counter()
    try:
        with warnings.catch_warnings():  # "solution may be inaccurate": the status and certificate say it
            warnings.simplefilter("ignore", UserWarning)
            problem.solve(solver=cvx.SCS, **kwargs)
    except (cvx.error.SolverError, ArithmeticError, ValueError) as exc:
        raise DesignError(f"the solver {solver} failed on {_describe(prob.opts)} over "
                          f"{len(prob.ar['A']) * len(prob.ar['E'])} rule pairs: {str(exc).rstrip('.')}. This usually means "
                          f"the LMIs are infeasible or numerically borderline. To relax: "
                          f"{_relax_hint(prob.opts)}.", where="lmi solve") from None
    t2 = time.perf_counter()
    comp = float(problem.compilation_time or 0.0)
    solve_t = float(problem.solver_stats.solve_time or 0.0)
    info = {"name": solver, "status": problem.status, "interface": "cvxpy",
            "build_time": prob.assembly_time + (t1 - t0) + comp,
            "setup_time": max((t2 - t1) - comp - solve_t, 0.0), "solve_time": solve_t,
            "time": (t2 - t1) - comp, "solver_time": solve_t,
            "iterations": problem.solver_stats.num_iters}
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
    g = ""
    if opts.mode == "analysis":
        g = (f", fixed gain {np.asarray(opts.fixed_gain).tolist()}" if opts.fixed_gain is not None else
             f", inertia-scheduled gain omega {list(opts.scheduled_gain[0])} 1/s, damping {list(opts.scheduled_gain[1])}")
        if opts.implemented_synthesis is not None:
            g += " refined for the implemented loop (method = \"refine\")"
    h = f", sampled H∞ LMI (same ζ) at dt = {opts.dt}" if opts.sampled_hinf else ""
    return f"Theorem 1 ({opts.variant}) with α = {opts.alpha}, {z}, {s}{g}{h}"


SCS_NEXT = '; or let SCS try next: [design].solver = ["clarabel", "scs"]'
CENTRING_BOUND = 1e4  # |P3_ij|, |P4_ij| bound of the centring when [design].multiplier_bound is off


def _central(prob: _Problem, x0: np.ndarray) -> tuple[np.ndarray, dict]:
    """The central point of the design's LMIs (see :mod:`lmi.center`) from the solver's solution."""
    opts = prob.opts
    t0 = time.perf_counter()
    # The central point needs a bounded set: without [design].multiplier_bound (analysis mode) the
    # multipliers are bounded for the centring only (a fixed number: the result must not depend on x0).
    bound = CENTRING_BOUND if opts.multiplier_bound is None else opts.multiplier_bound
    A, b = _bound_rows(prob, bound)
    bar = center.Barrier.build(prob.nv, [(G, c, s) for G, c, s, _ in prob.blocks], A, b)
    c = None
    if prob.minimize:
        c = np.zeros(prob.nv)
        c[prob.gamma_index] = 1.0
    try:
        cp = center.central_point(bar, x0, c, opts.central_gap)
    except center.CenteringError as exc:
        if opts.mode == "analysis":
            # the gains are the file's, so the C code does not depend on this point; P and ζ do
            return x0, {"method": "none: the solver's solution (centring failed in analysis mode)",
                        "error": str(exc), "multiplier_bound": bound,
                        "time": time.perf_counter() - t0}
        raise DesignError(f"{_describe(opts)}: the solver's solution could not be centred ({exc}). "
                          f"Raise [design].central_gap (now {opts.central_gap}) or "
                          f"[design].strictness (now {opts.strictness}).", where="lmi centring") from None
    info = {"method": "central point of the LMI barrier (damped Newton, lmi.center)",
            "gap": opts.central_gap, "multiplier_bound": bound, "t": cp.t, "barrier_parameter": bar.nu,
            "newton_steps": cp.newton_steps, "centrings": cp.centrings,
            "time": time.perf_counter() - t0}
    if prob.minimize:
        info["zeta_lower_bound"] = math.sqrt(max(cp.lower_bound, 0.0))
    return cp.x, info


def _rounded(vals: dict, opts: DesignOptions) -> dict:
    """The values as written: gains (synthesis) and P1, P3, P4 to ``gain_digits`` significant digits of
    each entry's row and column scale (:func:`round_matrix`), ζ rounded up to as many."""
    dg = opts.gain_digits
    out = {k: round_matrix(vals[k], dg) for k in ("P1", "P3", "P4")}
    if opts.mode == "synthesis":
        out["F"] = [[round_matrix(F, dg) for F in row] for row in vals["F"]]
    else:
        out["F"] = vals["F"]
    out["zeta"] = ceil_significant(math.sqrt(max(vals["gamma"], 0.0)), dg)
    return out


# ---------------------------------------------------------------------------------------------------
def certified_loop(opts: DesignOptions, implemented: Mapping | None = None) -> dict:
    """Which loop the certificate covers (design.json ``certified_loop``): the ideal sampled loop, and
    with ``[design].implemented_loop`` also the implemented one (``implemented``, the result of
    :func:`lmi.loop_certificate.certify`)."""
    hinf = " and the l2 gain of every ZOH-sampled frozen vertex loop" if opts.sampled_hinf else ""
    out = {
        "dt": opts.dt, "hold": "zero-order", "delay_steps": 0, "measured": "the exact state [q; dq]",
        "velocity": "exact", "encoder_counts": 0, "velocity_filter_hz": 0.0, "effort_weight": 0.0,
        "summary": (f"the continuous-time T-S loop with exact state (Theorem 1){hinf}, every frozen vertex loop "
                    f"sampled at dt = {opts.dt:g} s with a zero-order hold inside |z| <= {opts.zoh_rho_max:g}; "
                    "exact state, no computation delay, no quantization or velocity filter"),
    }
    if implemented is not None:
        lp = implemented["loop"]
        out["implemented"] = {
            "preset": (opts.implemented_loop or ("",))[0] or None, **lp,
            "measured": ("q and the backward difference of q through the filter" if lp["velocity"] == "difference"
                         else "q and dq"),
            "rho": implemented["rho"], "gamma": implemented["gamma"],
            "summary": (f"also every frozen vertex loop as implemented: ZOH at dt = {lp['dt']:g} s, "
                        f"{lp['delay_steps']} period(s) of delay, velocity {lp['velocity']}"
                        + (f" through a {lp['velocity_filter_hz']:g} Hz low-pass" if lp["velocity_filter_hz"] else "")
                        + (f", then the controller's own {lp['velocity_lowpass_hz']:g} Hz low-pass"
                           if lp.get("velocity_lowpass_hz") else "")
                        + f", one Lyapunov matrix, decay {implemented['rho']:g} per sample"
                        + (f", l2 gain from w to {implemented['performance_output']} <= {implemented['gamma']:.4g}"
                           if implemented["gamma"] is not None else "")),
        }
    return out


def _implemented_certificate(ar: dict, opts: DesignOptions, gains) -> dict | None:
    """``[design].implemented_loop``: the certificate of the loop as implemented, or exit 3."""
    if opts.implemented_loop is None:
        return None
    from .implemented import Chain
    from .loop_certificate import certify

    sensing = opts.implemented_sensing()
    cert = certify(ar["A"], ar["E_lmi"], ar["B"], ar["D"], gains, Chain.of(sensing, sensing["dt"]),
                   opts.implemented_rho, label="design", effort_weight=opts.effort_weight)
    if not cert["holds"]:
        raise DesignError(f"{_describe(opts)}: the loop as implemented ([design].implemented_loop) is not "
                          f"certified: {cert['reason']}. Lower the gains, or raise [design].implemented_rho "
                          f"(now {opts.implemented_rho}).", where="[design].implemented_loop")
    return cert


def _refined_gains(ar: dict, opts: DesignOptions, start) -> tuple[np.ndarray, dict]:
    """``[design].implemented_synthesis``: the start gains refined for the implemented loop by
    :func:`lmi.loop_synthesis.refine`, and design.json's record of it; exit 3 when the start is not
    certified for that loop."""
    from .implemented import Chain
    from .loop_synthesis import StartError, refine

    sensing = opts.implemented_sensing()
    rounds, tol = opts.implemented_synthesis
    say(f"lmi: implemented-loop synthesis (P-F alternation, at most {rounds} rounds) from the "
        f"{'scheduled' if opts.scheduled_gain is not None else 'fixed'} gains")
    try:
        out = refine(ar["A"], ar["E_lmi"], ar["B"], ar["D"], start, Chain.of(sensing, sensing["dt"]),
                     opts.implemented_rho, effort_weight=opts.effort_weight, iterations=rounds, tolerance=tol,
                     progress=say)
    except StartError as exc:
        raise DesignError(f"{exc}. Start from gains the implemented-loop "
                          f"certificate accepts (lower them, or raise [design].implemented_rho, now "
                          f"{opts.implemented_rho}).", where="[design].method") from None
    except np.linalg.LinAlgError as exc:
        raise _numerical(opts, f"the implemented-loop synthesis failed numerically ({exc})") from None
    record = {k: v for k, v in out.items() if k != "gains"}
    record["start"] = "scheduled_gain" if opts.scheduled_gain is not None else "fixed_gain"
    record["method"] = ("P-F alternation (lmi.loop_synthesis): the implemented-loop certificate's least gamma and "
                        "analytic-centre P for fixed gains, then per vertex pair the least gamma of the decay and "
                        "bounded-real LMIs in F for that P and the centre of those gains; the best round's gains")
    return out["gains"], record


class _Laps:
    """Wall time of each step since the previous one, for design.json's ``times`` (not a result)."""

    def __init__(self):
        self.times: dict[str, float] = {}
        self._last = time.perf_counter()

    def lap(self, name: str) -> None:
        now = time.perf_counter()
        self.times[name] = round(now - self._last, 4)
        self._last = now


def design(model: Mapping[str, Any], overrides: Mapping[str, Any] | None = None, *, workers: int = 1) -> dict:
    """Solve, certify and check a design for ``model`` (a model.json value). Pure: returns a new dict.

    ``overrides`` replaces keys of ``model["design"]`` (same validation). ``workers`` > 1 runs the delays of
    each certificate over the set side by side in spawned processes (the same result; the command line
    uses every core, a caller's script then needs the ``if __name__ == "__main__"`` guard that spawning
    asks for). Raises ModelError (exit 2) for bad input and DesignError (exit 3) when the LMIs are
    infeasible, the solver fails, the certificate does not hold or the sampled loop is not stable with
    margin.
    """
    ar, opts = _design_options(model, overrides)
    laps = _Laps()
    robust = None
    if opts.method == "robust":
        # the size guard first, on the family's structure (any ω): a design too large to certify is refused
        # before the search, not after it
        import dataclasses

        one = (1.0,) * ar["n"]
        premises = premise_set(model, ar, opts)
        size_guard(premises[0], dataclasses.replace(opts, scheduled_gain=(one, one, True, None)))
        opts, robust = _robust_gains(model, opts, premises, workers)
        laps.lap("robust_design")
    ar, pset, fixed, refined, prob, info, vals, centring, Cz, cert, samp, est = _ideal_checks(model, ar, opts, laps)
    K = integral_gains(ar, opts)
    G = loop_gains(vals["F"], K)   # the gains the implemented loop runs (with the integral gains)
    impl = _implemented_certificate(ar, opts, G)
    laps.lap("implemented_certificate")
    if robust is not None:  # the search certified these gains over the set already
        over_set = robust.pop("set_certificate")
    else:
        # the verdict and a 2-digit gamma (no analytic centre: it costs more than the proof, and its P is
        # not used downstream; certify_over_set(..., centre=True) gives the centred P)
        over_set = certify_over_set(ar, model.get("uncertainty"), opts.implemented_sensing(), G,
                                    polytope=pset["used"] == "polytope", rho=opts.implemented_rho, centre=False,
                                    lyapunov=opts.set_lyapunov, workers=workers, log=say)
    laps.lap("set_certificate")
    rounding = _rounding(model, ar, opts, pset, G)
    laps.lap("quantization_bound")
    region = _region(model, ar, opts, G, impl)
    laps.lap("certified_region")
    gains = _design_gains(ar, opts, vals, pset)
    out = _design_json(model, opts, vals, gains, cert, info, centring, samp, est, pset, laps.times, impl, refined, Cz)
    if K is not None:   # at the box corners, like gains
        Kb = K if pset["used"] == "box" else integral_gains(ar, opts, "E")
        out["integral_gains"] = [[np.asarray(Kk).tolist() for Kk in row] for row in Kb]
    if over_set is not None:
        out["set_certificate"] = over_set
    if rounding is not None:
        out["quantization_bound"] = rounding
    if region is not None:
        out["certified_region"] = region
    if robust is not None:
        out["robust_design"] = robust
    if impl is not None and "P_scaled" in impl:
        out["sampled_blend"] = _sampled_blend(model, out)
        laps.lap("sampled_blend")
        out["measured_premises"] = _measured_premises(model, out)
        laps.lap("measured_premises")
    out["not_proven"] = not_proven(out)
    return out


# What the checks of the implemented-loop certificate (blend, measured premises, region) raise on a design
# they do not cover: it is recorded in design.json as not bounded, and the design itself stands.
NOT_COVERED = (ValueError, KeyError, IndexError, ZeroDivisionError, np.linalg.LinAlgError)


def _measured_premises(model: Mapping[str, Any], design: dict) -> dict:
    """design.json's ``measured_premises``: :func:`lmi.premise_mismatch.premise_mismatch` of the implemented-loop
    certificate, or ``{"holds": false, "reason"}`` for a design it does not cover."""
    from .premise_mismatch import premise_mismatch

    try:
        return premise_mismatch(model, design)
    except (ModelError, DesignError) + NOT_COVERED as exc:
        return {"holds": False, "reason": f"not bounded: {exc}"}


def not_proven(d: Mapping[str, Any]) -> list[str]:
    """design.json's ``not_proven``: what no certificate of this design covers, in words, with the verdicts of
    the records that bound a part of it (README and docs/lmi.md say the same)."""
    out = []
    if d.get("implemented_certificate") is None:
        out.append("the loop as implemented (sampling, velocity estimate, delay): only the continuous-time loop "
                   "with exact state and the frozen ZOH vertex loops are checked")
    sb = d.get("sampled_blend")
    if sb is None or not sb.get("holds"):
        why = ("" if sb is None else f" ({sb['reason']})" if "reason" in sb else
               f" (sampled_blend: the bound of the distance from the hull is {sb['ratio']:.3g} times what P tolerates)")
        out.append("the time-varying blend: one Lyapunov matrix for the frozen vertex loops, not for the loop whose "
                   "premises move" + why)
    mp = d.get("measured_premises")
    if mp is None or not mp.get("holds"):
        why = ("" if mp is None else f" ({mp['reason']})" if "reason" in mp else
               f" (measured_premises: the gain mismatch is {mp['ratio']:.3g} times what P tolerates, "
               f"{mp['rounding_only']['ratio']:.3g} times from the rounding alone; the feedforward's error is up to "
               f"{', '.join(f'{v:.3g}' for v in mp['feedforward_mismatch']['while_acting'])} N m)")
        out.append("memberships and feedforward computed from the measured (rounded, filtered, delayed) state instead "
                   "of the true one" + why)
    cr = d.get("certified_region")
    out.append("torque saturation " + ("everywhere: no certified region" if not cr or not cr.get("holds") else
               "outside certified_region (a warm start without disturbance or rounding)"
               + ("" if cr["cold_start"]["admitted"] else "; the harness's cold start is outside it")
               + ("" if cr["with_inputs"]["invariant"] else "; with the preset's disturbance and rounding the "
                  "region is not proved invariant")))
    out.append("the encoder's rounding beyond quantization_bound (each frozen loop) and certified_region's "
               "ultimate_e_q (any blend, loose)" if cr and cr.get("holds") else
               "the encoder's rounding beyond quantization_bound (each frozen loop)")
    out.append("plants other than the nominal one" if not d.get("set_certificate") else
               "plants inside the parameter box other than its vertices and the nominal one")
    out.append("the feedforward's one-period lag under a delay with the sample's reference (the split form removes "
               "it), and the reference's motion within a period")
    return out


def _sampled_blend(model: Mapping[str, Any], design: dict) -> dict:
    """design.json's ``sampled_blend``: :func:`lmi.blend.blend_bound` of the implemented-loop certificate, or
    ``{"holds": false, "reason"}`` for a design it does not cover (E polytope, no inertia-following gains)."""
    from .blend import blend_bound

    try:
        return blend_bound(model, design)
    except (ModelError, DesignError) + NOT_COVERED as exc:
        return {"holds": False, "reason": f"not bounded: {exc}"}


def _rounding(model: Mapping[str, Any], ar: dict, opts: DesignOptions, pset: dict, gains) -> dict | None:
    """The bound of :func:`lmi.quantization.rounding_bound` for the coarsest encoder of the set (else of the
    implemented loop's preset), over the set's frozen loops; None without an implemented loop or an encoder."""
    sensing = opts.implemented_sensing()
    counts = _coarsest_encoder(model, opts)
    if sensing is None or not counts:
        return None
    from .quantization import rounding_bound

    return rounding_bound(ar, model.get("uncertainty"), sensing, gains, counts, polytope=pset["used"] == "polytope")


def _region(model: Mapping[str, Any], ar: dict, opts: DesignOptions, gains, impl: dict | None) -> dict | None:
    """design.json's ``certified_region`` (:func:`lmi.region.certified_region`) for the implemented loop and its
    preset's torque limit, disturbance and encoder, over the task's placements; None without an implemented
    loop, a recorded P or a finite torque limit; ``{"holds": false, "reason"}`` when no region exists."""
    if impl is None or "P_scaled" not in impl:
        return None
    from .implemented import Chain
    from .region import certified_region, reference_samples

    from tsfuzzy.defaults import DEFAULT_DISTURBANCE_AMPLITUDE, DEFAULT_TORQUE_LIMIT

    scenario = model.get("scenario") or {}
    preset = (scenario.get("presets") or {}).get((opts.implemented_loop or ("",))[0] or "") or {}
    value = lambda key, default: preset.get(key, scenario.get(key, default))  # noqa: E731
    n = int(ar["n"])
    per_joint = lambda v: [float(x) for x in np.broadcast_to(np.asarray(v, float), (n,))]  # noqa: E731
    limit = per_joint(value("torque_limit", DEFAULT_TORQUE_LIMIT))   # the harness's defaults
    if not all(math.isfinite(v) for v in limit):
        return None
    sensing = opts.implemented_sensing()
    offsets = (model.get("uncertainty") or {}).get("reference_offsets")
    disturbance = [a + b for a, b in zip(per_joint(value("disturbance_amplitude", DEFAULT_DISTURBANCE_AMPLITUDE)),
                                          per_joint(value("noise_amplitude", 0.0)))]
    chain = {**(scenario.get("sensing") or {}), **(preset.get("sensing") or {})}   # merged key by key, as the harness
    try:
        out = certified_region(ar, gains, Chain.of(sensing, sensing["dt"]), impl, torque_limit=limit,
                               references=reference_samples(model, offsets), domain=model["domain"],
                               state=model["state"], disturbance=disturbance,
                               counts=int(chain.get("encoder_counts") or 0) or None)
    except NOT_COVERED as exc:
        return {"holds": False, "reason": f"{type(exc).__name__}: {exc}" if isinstance(exc, KeyError) else str(exc)}
    return {"holds": True, "preset": opts.implemented_loop[0] or None, **out}


def _coarsest_encoder(model: Mapping[str, Any], opts: DesignOptions) -> int | None:
    """The low end of ``[uncertainty.sensing].encoder_counts``, else the implemented loop's preset's encoder."""
    scenario = model.get("scenario") or {}
    preset = ((scenario.get("presets") or {}).get((opts.implemented_loop or ("",))[0] or "") or {})
    chain_counts = (preset.get("sensing") or scenario.get("sensing") or {}).get("encoder_counts") or None
    counts = (((model.get("uncertainty") or {}).get("sensing") or {}).get("encoder_counts") or [chain_counts])[0]
    return int(counts) if counts else None


def _robust_gains(model: Mapping[str, Any], opts: DesignOptions, premises: tuple[dict, dict],
                  workers: int = 1) -> tuple[DesignOptions, dict]:
    """``method = "robust"``: the inertia-scheduled gains :func:`lmi.robust_design.choose` picks over the set
    of ``[uncertainty]``; the options from here on are those of ``scheduled`` with them."""
    import dataclasses

    from .robust_design import choose, static_load

    from tsfuzzy.defaults import DEFAULT_DISTURBANCE_AMPLITUDE, DEFAULT_TORQUE_LIMIT, default_disturbance_frequency

    ar2, pset = premises   # premise_set's (arrays, record)
    margins, dampings, share, integrals, rate = opts.robust
    unc = model.get("uncertainty") or {}
    scenario = model.get("scenario") or {}
    preset = ((scenario.get("presets") or {}).get(opts.implemented_loop[0] or "") or {})
    counts = _coarsest_encoder(model, opts)
    limit = preset.get("torque_limit", scenario.get("torque_limit", DEFAULT_TORQUE_LIMIT))
    limit = [float(limit)] * ar2["n"] if not isinstance(limit, list) else [float(v) for v in limit]
    # the torque disturbance the score weighs: the preset's, else [scenario]'s, else the defaults
    amp = preset.get("disturbance_amplitude", scenario.get("disturbance_amplitude", DEFAULT_DISTURBANCE_AMPLITUDE))
    freq = preset.get("disturbance_frequency", scenario.get("disturbance_frequency",
                                                            default_disturbance_frequency(ar2["n"])))
    per = lambda v: [float(v)] * ar2["n"] if not isinstance(v, list) else [float(x) for x in v]  # noqa: E731

    base = _arrays(model)

    def ideal_loop(omega, zeta, beta) -> str | None:
        """What the rest of the stage proves first for the candidate (Theorem 1 for the ideal loop at the
        file's ζ and α, the sampled check): None when it holds, else why not (the search then tries the
        next candidate instead of ending with exit 3 after its set certificate)."""
        cand = dataclasses.replace(opts, scheduled_gain=(tuple(omega), tuple(zeta), True, beta),
                                   velocity_lowpass=(0.0,))
        try:
            _ideal_checks(model, dict(base), cand)
        except DesignError as exc:
            return f"the ideal loop (Theorem 1, the sampled check): {exc}"
        return None

    omega, zeta, beta, record = choose(ar2, unc or None, opts.implemented_sensing(), opts.implemented_rho,
                                       polytope=pset["used"] == "polytope", margin=margins, damping=dampings,
                                       counts=counts, torque_limit=limit,
                                       quantization_torque=share, integral=integrals,
                                       disturbance=(per(amp), per(freq)),
                                       torque_rate=None if rate is None else (rate * ar2["n"] if len(rate) == 1 else rate),
                                       load=static_load(model, model.get("uncertainty")), lyapunov=opts.set_lyapunov,
                                       nominal_counts=(preset.get("sensing") or {}).get("encoder_counts"),
                                       lowpass=opts.velocity_lowpass, accept=ideal_loop, workers=workers,
                                       log=say)
    return dataclasses.replace(opts, scheduled_gain=(tuple(omega), tuple(zeta), True, beta),
                               velocity_lowpass=(record["chosen"]["velocity_lowpass_hz"],)), record


def _ideal_checks(model: Mapping[str, Any], ar: dict, opts: DesignOptions, laps: "_Laps | None" = None) -> tuple:
    """The design's proofs of the ideal loop, in order: the premise set and the gains, the size guard,
    Theorem 1's LMIs solved, their certificate, the sampled check. Returns ``(ar, premise set, fixed
    gains, refinement record, problem, solver info, values, centring, C_z, certificate, sampled check,
    size estimate)``;
    DesignError (exit 3) where one fails."""
    laps = laps or _Laps()
    ar, pset, fixed, refined = _premises_and_start(model, ar, opts, laps)
    distinct = distinct_pairs(ar, opts, fixed)
    est = size_guard(ar, opts, distinct)
    laps.lap("size_guard")
    prob = _Problem(ar, opts, fixed, distinct)
    laps.lap("lmi_assembly")
    x, info = _solved(prob, opts, est)
    laps.lap("solve")
    vals, centring = _central_values(prob, opts, x, laps)
    Cz = opts.cz_matrix(ar["n"])
    cert = _certified(ar, opts, prob, vals, Cz, info["status"], pset["used"])
    laps.lap("certificate")
    samp = _sampled_checked(ar, opts, vals, Cz)
    laps.lap("sampled_check")
    return ar, pset, fixed, refined, prob, info, vals, centring, Cz, cert, samp, est


def _design_options(model: Mapping[str, Any], overrides: Mapping[str, Any] | None) -> tuple[dict, DesignOptions]:
    """The model's arrays and its ``[design]`` (with ``overrides``) parsed; ModelError for a bad option."""
    ar = _arrays(model)
    raw = dict(model.get("design") or {})
    raw.update(overrides or {})
    opts = parse_design(raw, model.get("scenario"), ar["n"], **set_arguments(model))
    return ar, opts


def _premises_and_start(model: Mapping[str, Any], ar: dict, opts: DesignOptions, laps: _Laps) -> tuple:
    """The premise set (box or E polytope) and, in analysis mode, the gains the LMIs are built for (refined
    for the implemented loop by method = "refine"). Returns ``(ar, premise set,
    fixed gains or None, the refinement's record or None)``; ModelError for an option the premise set
    refuses."""
    ar, pset = premise_set(model, ar, opts)
    # premise_set = "auto" chose the polytope for this model (an explicit "polytope" is refused by the
    # option rules already): the same rule as lmi.options._cross_rules, decided by the model
    if pset["used"] == "polytope" and opts.method in ("theorem1", "refine"):
        raise ModelError(f"method = \"{opts.method}\": premise_set = \"auto\" chose the E polytope (E is "
                         "indefinite at a corner of the box), and this method's gains are not affine in the E "
                         "premises, so the polytope's vertex conditions would not cover them: use method = "
                         "\"scheduled\" (or \"certify\")", where="[design].premise_set with [design].method")
    fixed = None if opts.mode == "synthesis" else fixed_gains(ar, opts)
    refined = None
    if opts.implemented_synthesis is not None:
        fixed, refined = _refined_gains(ar, opts, fixed)
        laps.lap("implemented_synthesis")
    return ar, pset, fixed, refined


def _solved(prob: _Problem, opts: DesignOptions, est: theorem1.SizeEstimate) -> tuple[np.ndarray, dict]:
    """The solver's solution ``(x, info)``, trying ``[design].solver``'s list in order, with the solver's ζ
    in ``info["zeta"]``; DesignError when no solver ends optimal with finite numbers."""
    solvers = list(opts.solvers)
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
    info["zeta"] = math.sqrt(max(prob.values(x)["gamma"], 0.0)) if prob.minimize else opts.zeta
    return x, info


def _central_values(prob: _Problem, opts: DesignOptions, x: np.ndarray, laps: _Laps) -> tuple[dict, dict]:
    """The design's numbers: the central point of the LMIs from the solver's ``x``, rounded
    (``[design].gain_digits``), and the centring's record. The solver's optimum is flat and its last
    digits follow the BLAS kernel: the design is instead the unique central point, rounded, and the
    certificate is of exactly the rounded numbers. Analysis mode without a central point keeps the
    solver's numbers, unrounded."""
    xc, centring = _central(prob, x)
    laps.lap("centring")
    vals = prob.values(xc)
    if "error" in centring:  # analysis mode without a central point: the solver's numbers, unrounded
        vals = {**vals, "zeta": math.sqrt(max(vals["gamma"], 0.0))}
    else:
        vals = _rounded(vals, opts)
    return vals, centring


def _certified(ar: dict, opts: DesignOptions, prob: _Problem, vals: dict, Cz: np.ndarray, status: str,
               premise_set_used: str) -> dict:
    """The independent certificate (:func:`lmi.certificate.check`) of exactly the rounded numbers, with
    the solver's status, the premise set and the number of distinct closed loops; DesignError when it
    does not hold."""
    try:
        cert = certificate.check(ar["A"], ar["E_lmi"], ar["B"], ar["D"], vals["F"], vals["P1"], vals["P3"],
                                 vals["P4"], opts.alpha, vals["zeta"], Cz, opts.variant)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise _numerical(opts, f"the certificate check could not evaluate it ({exc})") from None
    cert["solver_status"] = status
    cert["premise_set"] = premise_set_used
    cert["distinct_closed_loops"] = len(prob.distinct)
    if not cert["holds"]:
        raise DesignError(f"{_describe(opts)}: the solver says '{status}' but the independent certificate "
                          f"does not hold (worst margin {cert.get('worst_margin')} at pair "
                          f"{cert.get('worst_pair')}, Lyapunov part {cert.get('lyapunov')}) for the numbers rounded to "
                          f"[design].gain_digits = {opts.gain_digits}. Raise gain_digits or [design].strictness "
                          f"(now {opts.strictness}), or relax: {_relax_hint(opts)}.",
                          where="lmi certificate")
    return cert


def _sampled_checked(ar: dict, opts: DesignOptions, vals: dict, Cz: np.ndarray) -> dict:
    """The sampled-loop checks (:func:`lmi.sampled.sampled_check`: every frozen vertex loop under a ZOH
    at dt, and with ``sampled_hinf`` its l2 gain against ζ) and their record; DesignError when the
    sampled loop is not stable with margin or its gain exceeds ζ."""
    zeta = vals["zeta"]
    try:
        samp = sampled.sampled_check(ar["A"], ar["E_lmi"], ar["B"], vals["F"], opts.dt, opts.zoh_rho_max,
                                     D=ar["D"], C1=Cz[:, :ar["N"]],
                                     zeta=zeta if opts.sampled_hinf else None)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise _numerical(opts, f"the sampled-loop check could not evaluate it ({exc})") from None
    samp["dt_source"] = ("[scenario].dt" if opts.dt_source == "[scenario].dt" else
                         f"default (no [scenario].dt in the model: tsfuzzy.defaults.DEFAULT_DT = {opts.dt} s)")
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
    return samp


def _design_gains(ar: dict, opts: DesignOptions, vals: dict, pset: dict) -> list:
    """design.json's ``gains``: at the box corners (the controller's product memberships interpolate
    them); over a polytope the same affine gains the certificate checked at its vertices, whose affinity
    is checked (``pset["gain_affinity_defect"]``; DesignError above 1e-9)."""
    box_gains = vals["F"] if pset["used"] == "box" else fixed_gains(ar, opts, "E")
    if pset["used"] == "polytope":
        defect = max(affinity_defect(np.array([row[k] for row in box_gains for k in range(len(ar["E"]))])
                                     .reshape(len(ar["A"]) * len(ar["E"]), -1)), 0.0)
        pset["gain_affinity_defect"] = defect
        if defect > 1e-9:
            raise DesignError(f"the gains are not affine in the premises (relative second difference {defect:.3g}): "
                              "the polytope's vertex conditions would not cover them", where="lmi premise set")
    return [[np.asarray(F).tolist() for F in row] for row in box_gains]


def _design_json(model, opts, vals, gains, cert, info, centring, samp, est, pset, times, impl, refined, Cz) -> dict:
    """design.json's value: the model plus every step's result (the keys the README lists)."""
    fmax = max(float(np.linalg.norm(np.asarray(F), 2)) for row in vals["F"] for F in row)
    out = dict(model)
    out.update({
        "gains": gains,
        "P1": vals["P1"].tolist(), "P3": vals["P3"].tolist(), "P4": vals["P4"].tolist(),
        "alpha": opts.alpha,
        "zeta": vals["zeta"],
        "variant": opts.variant,
        "method": opts.method,
        "mode": opts.mode,
        "certificate": cert,
        "solver": info,
        "centring": centring,
        "sampled": samp,
        "gain_norm_max": fmax,
        "size": est.as_dict(),
        "premise_set": pset,
        "times": times,
        "design_options": opts.as_dict(),
        "certified_loop": certified_loop(opts, impl),
    })
    if impl is not None:
        out["implemented_certificate"] = impl
    if refined is not None:
        out["implemented_synthesis"] = refined
    if opts.C_z is not None:
        out["C_z"] = Cz.tolist()
    return out
