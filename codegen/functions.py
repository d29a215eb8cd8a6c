"""The CasADi functions behind the generated C: controller, baselines, plant and reference.

:func:`build_functions` takes a design dict (:func:`load_design` reads design.json) and returns
:class:`Functions`, SX ``casadi.Function`` objects (the controller MX when its gains need a table,
:data:`BLEND_MAX_TERMS`) on dense SI column vectors: ``controller``, ``pd``,
``computed_torque`` ``(x[2n], xr[2n], dxr[2n]) -> (u[n], status[1])``; ``integral_controller``,
``pid``, ``ct_pid`` ``(x, xr, dxr, z[n]) -> (u, status)`` with the integral state ``z`` (rad s);
each with its split form ``split_<field>`` ``(x, xfb[2n], xff[2n], dxff[2n][, z]) -> (u, status)``
(:data:`SPLIT`: the feedforward at ``(xff, dxff)``, the feedback at ``x − xfb``; the plain form is the
split form at ``xfb = xff``, bit for bit);
``plant_rhs`` ``(x, u[n], w[n], p[np]) -> xdot``; ``plant_step`` ``(x, u, w, p, dt[1]) -> x_next`` (``substeps`` RK4 steps of
``dt/substeps``, default 1); ``reference`` ``(t[1]) -> (xr, dxr)``. ``status`` is 0, ``STATUS_OUTSIDE``
(1: a state outside the domain; memberships clamped, u finite) or ``STATUS_NONFINITE`` (2: an input or
u not finite or beyond ±``FINITE_MAX``; u = 0). Bad options, a bad ``substeps``, an unreadable design
or one without ``gains`` raise :class:`~tsfuzzy.errors.ModelError` (exit 2); an inconsistent
design.json raises :class:`~tsfuzzy.errors.CodegenError` (exit 4).

What each function computes, the options and ``substeps``: docs/codegen.md.
"""
from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca
import numpy as np

from tsfuzzy import check
from tsfuzzy.errors import CodegenError, ModelError

# reference_options is re-exported: codegen.functions is the stable API (docs/codegen.md)
from .reference import reference_function, reference_options, scenario_where  # noqa: F401
from .translate import translate, translate_matrix

STATUS_OUTSIDE = 1
STATUS_NONFINITE = 2
#: |value| above this counts as non-finite: FLT_MAX, exactly representable in float and double.
FINITE_MAX = float(np.finfo(np.float32).max)

BASELINE_DEFAULTS = {"pd_kp": 1000.0, "pd_kd": 30.0, "ct_kp": 900.0, "ct_kd": 60.0,
                     # PID: N m/rad, N m s/rad, N m/(rad s); computed torque + I: 1/s^2, 1/s, 1/s^3, a
                     # triple pole at 20 rad/s ((s + 20)^3 = s^3 + 60 s^2 + 1200 s + 8000)
                     "pid_kp": 1000.0, "pid_kd": 30.0, "pid_ki": 10000.0,
                     "ctpid_kp": 1200.0, "ctpid_kd": 60.0, "ctpid_ki": 8000.0}

#: The largest gain blend written as straight-line code (multiply-adds of the nested multilinear form,
#: :func:`_blend`). Gains affine in the premises (the inertia-scheduled PDC) need a few hundred even for
#: 4096 rule pairs; gains that differ at every pair (a synthesis) need (pairs − 1) per gain entry, and
#: the three-link chain's 4096 × 18 gave 295,000 CasADi instructions in one C function that gcc -O2
#: did not compile in 4 minutes and 6 GB. Above this budget the blend is a table (:func:`_pdc_table`).
BLEND_MAX_TERMS = 10_000

#: The controller fields of :class:`Functions` that have a split form ``split_<field>``: the feedforward
#: takes the reference of the period the command is applied in (``xff``, ``dxff``), the feedback, the
#: integral and the memberships the sample's (``xfb``, and the measured state ``x``); docs/codegen.md.
SPLIT = ("controller", "pd", "computed_torque", "integral_controller", "pid", "ct_pid")



@dataclass(frozen=True)
class Functions:
    """The CasADi functions of one design (see the module docstring for signatures)."""

    controller: ca.Function
    pd: ca.Function
    computed_torque: ca.Function
    #: The designed law with its integral state: ``u = u_ff − Σ h_i v_k (F_ik (x − xr) + K_ik z)``.
    integral_controller: ca.Function
    #: The PD baseline's feedforward with PID feedback ``−Kp e_q − Kd e_dq − Ki z``.
    pid: ca.Function
    #: Computed torque with integral action, ``−Ki z`` inside the commanded acceleration.
    ct_pid: ca.Function
    plant_rhs: ca.Function
    plant_step: ca.Function
    reference: ca.Function
    p_nominal: list[float]
    name: str = ""
    n: int = 0
    param_names: list[str] = field(default_factory=list)
    substeps: int = 1
    reference_info: dict = field(default_factory=dict)
    baselines: dict = field(default_factory=dict)
    #: How the controller blends its gains: ``"nested"`` (straight-line multilinear form) or ``"table"``
    #: (rule weights times a constant table, above :data:`BLEND_MAX_TERMS`).
    controller_blend: str = "nested"
    #: True when design.json has nonzero ``integral_gains`` (``<NAME>_INTEGRAL`` of the header): then
    #: ``integral_controller`` is the certified law and ``controller`` (its value at z = 0) is not.
    integral: bool = False
    #: The split forms (:data:`SPLIT`): each controller above with the feedforward's reference apart
    #: from the feedback's, ``(x, xfb, xff, dxff[, z]) -> (u, status)``; built from the same expressions,
    #: so that ``split_<f>(x, xr, xr, dxr[, z])`` is ``<f>(x, xr, dxr[, z])`` bit for bit.
    split_controller: ca.Function | None = None
    split_pd: ca.Function | None = None
    split_computed_torque: ca.Function | None = None
    split_integral_controller: ca.Function | None = None
    split_pid: ca.Function | None = None
    split_ct_pid: ca.Function | None = None


# ----------------------------------------------------------------------------------------------
# helpers


def load_design(path: str | os.PathLike) -> dict:
    """Read a design.json (or a model.json-shaped file) as a dict.

    A missing, unreadable or malformed file, a file that is not a JSON object, or one without the keys
    ``name``, ``n``, ``params``, ``dynamics`` is a :class:`~tsfuzzy.errors.ModelError` (exit 2)
    naming the file. Whether ``gains`` are there is checked by :func:`build_functions` (also exit 2).
    """
    path = Path(path)
    try:
        design = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ModelError("no such design file (run the lmi stage first: make design)", where=str(path)) from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ModelError(f"not a readable JSON design file: {exc}", where=str(path)) from None
    if not isinstance(design, dict):
        raise ModelError("not a design file: the JSON value is not an object", where=str(path))
    for key in ("name", "n", "params", "dynamics"):
        if key not in design:
            raise ModelError(f"not a design file: missing key {key!r}", where=str(path))
    return design


def _mat(value, shape, what) -> np.ndarray:
    try:
        a = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise CodegenError(f"design.json: {what} is not a numeric array") from None
    if a.shape != tuple(shape):
        raise CodegenError(f"design.json: {what} has shape {a.shape}, expected {tuple(shape)}")
    if not np.all(np.isfinite(a)):
        raise CodegenError(f"design.json: {what} is not finite")
    return a


def _const(a) -> ca.SX:
    return ca.SX(ca.DM(np.asarray(a, dtype=float)))


class _BlendTooLarge(Exception):
    """Raised by :func:`_blend` when the nested form needs more multiply-adds than its budget."""


def _blend(t: list, vertices: np.ndarray, max_terms: int | None = None) -> ca.SX:
    """``Σ_i h_i(t) V_i`` for rule weights ``h_i = Π_j w_j^{i_j}`` (premise 1 the most significant
    digit; digit 0 weighs ``w_j^0 = 1 − t_j``, digit 1 weighs ``w_j^1 = t_j``), evaluated exactly as
    the nested multilinear form ``B(V) = B(V_{0…}) + t_1 · B(V_{1…} − V_{0…})``.

    The differences are constants computed here from the vertices, so each entry costs one
    multiply-add per non-zero difference: an entry that depends on one premise only is ``a + t·b``,
    an entry equal at every vertex is a constant. Mathematically identical to the rule sum (the
    weights sum to one); rounding differs by a few ulps.

    ``max_terms``: raise :class:`_BlendTooLarge` as soon as the form needs more multiply-adds than that.
    """
    p = len(t)
    nv, r, c = vertices.shape
    if nv != 2 ** p:
        raise CodegenError(f"design.json: {nv} vertices for {p} premises")
    V = vertices.reshape((2,) * p + (r, c))
    terms = [0]

    def rec(j, T):
        if j == p:
            return float(T)
        if not np.any(T):
            return 0.0
        a, d = rec(j + 1, T[0]), T[1] - T[0]
        if not np.any(d):
            return a
        terms[0] += 1
        if max_terms is not None and terms[0] > max_terms:
            raise _BlendTooLarge
        return a + t[j] * rec(j + 1, d)

    out = ca.SX(r, c)
    for a in range(r):
        for b in range(c):
            out[a, b] = rec(0, V[(slice(None),) * p + (a, b)])
    return out


class _Model:
    """design.json parsed once: sizes, state symbols, vertices, gains (numbers only from the file)."""

    def __init__(self, design: dict):
        try:
            self.name = str(design["name"])
            self.n = n = int(design["n"])
            self.state = list(design["state"])
            premises = list(design["premises"])
            self.domain = {k: (float(v[0]), float(v[1])) for k, v in design["domain"].items()}
            Ev, Av = design["E_vertices"], design["A_vertices"]
            B = design["B"]
            dyn = design["dynamics"]
        except (KeyError, TypeError, ValueError) as exc:
            raise CodegenError(f"design.json: missing or malformed key {exc}") from None
        if len(self.state) != 2 * n:
            raise CodegenError(f"design.json: state has {len(self.state)} names, expected 2n = {2 * n}")
        self.premA = [p for p in premises if p.get("matrix") == "A"]
        self.premE = [p for p in premises if p.get("matrix") == "E"]
        if len(self.premA) + len(self.premE) != len(premises):
            raise CodegenError("design.json: every premise needs matrix 'A' or 'E'")
        nA, nE = 2 ** len(self.premA), 2 ** len(self.premE)
        self.Av = _mat(Av, (nA, 2 * n, 2 * n), "A_vertices")
        self.Ev = _mat(Ev, (nE, 2 * n, 2 * n), "E_vertices")
        self.B = _mat(B, (2 * n, n), "B")
        B2 = self.B[n:, :]
        if abs(np.linalg.det(B2)) < 1e-12 * max(1.0, np.abs(B2).max() ** n):
            raise CodegenError("design.json: the actuated rows B[n+1..2n] are singular")
        self.B2inv = np.linalg.inv(B2)
        # DESIGN item 5: the feedforward evaluates only the rows n+1..2n of E x'_r - A x_r. That is
        # exact only for the descriptor form E = diag(I, M), A = [0 I; A21 A22] of modelgen, whose
        # upper rows are x'_r[1..n] - x_r[n+1..2n]: zero for a consistent reference.
        I, Z = np.eye(n), np.zeros((n, n))
        if not (np.array_equal(self.Ev[:, :n, :], np.broadcast_to(np.hstack([I, Z]), (nE, n, 2 * n)))
                and np.array_equal(self.Av[:, :n, :], np.broadcast_to(np.hstack([Z, I]), (nA, n, 2 * n)))):
            raise CodegenError("design.json: the upper rows of E_vertices, A_vertices are not [I 0], [0 I] "
                               "(the feedforward drops them, DESIGN item 5)")
        for p in premises:
            lo, hi = float(p["min"]), float(p["max"])
            if not (math.isfinite(lo) and math.isfinite(hi) and hi > lo):
                raise CodegenError(f"design.json: premise {p.get('name')} has bounds [{lo}, {hi}]")
        self.gains = None
        if "gains" in design:
            self.gains = _mat(design["gains"], (nA, nE, n, 2 * n), "gains")
        # integral action: K[i][k] (n x n) on z = ∫(q_m − q_r) dt, the same pairs as gains; absent = 0
        self.integral_gains = np.zeros((nA, nE, n, n))
        if design.get("integral_gains") is not None:
            self.integral_gains = _mat(design["integral_gains"], (nA, nE, n, n), "integral_gains")
        self.params = list(dyn["params"])
        try:
            self.p_nominal = [float(design["params"][k]) for k in self.params]
        except KeyError as exc:
            raise CodegenError(f"design.json: params has no value for {exc}") from None
        self.dyn = dyn
        scen = design.get("scenario") or {}
        if not isinstance(scen, dict):
            raise ModelError("must be a table", where=f"{design.get('model_file')}: [scenario]")
        self.scenario = scen


# ----------------------------------------------------------------------------------------------
# controller and baselines


@dataclass(frozen=True)
class _Refs:
    """The reference inputs of one controller: the feedback's ``fb`` and the feedforward's ``ff``,
    ``dff``. The plain form has one pair, ``fb is ff`` (the inputs ``xr, dxr``); the split form three
    symbols (``xfb, xff, dxff``). Every expression is written once in terms of these, so the plain
    form is the split form at ``xfb = xff``, operation for operation."""

    fb: object
    ff: object
    dff: object

    @classmethod
    def of(cls, m: _Model, split: bool, mx: bool = False) -> "_Refs":
        """New reference symbols for one controller.

        Parameters
        ----------
        m : _Model
            The parsed design (for n).
        split : bool
            True: three symbols ``xfb, xff, dxff``; False: ``xr, dxr``, with ``xr`` both ``fb`` and ``ff``.
        mx : bool
            MX symbols (the gain table's outer function) instead of SX.

        Returns
        -------
        _Refs
        """
        sym, n2 = (ca.MX.sym if mx else ca.SX.sym), 2 * m.n
        if split:
            return cls(sym("xfb", n2), sym("xff", n2), sym("dxff", n2))
        xr = sym("xr", n2)
        return cls(xr, xr, sym("dxr", n2))

    @property
    def split(self) -> bool:
        """True for the split form (the feedback's and the feedforward's references are distinct)."""
        return self.fb is not self.ff

    @property
    def inputs(self) -> list:
        """The function inputs after x: ``[xr, dxr]`` or ``[xfb, xff, dxff]``."""
        return [self.fb, self.ff, self.dff] if self.split else [self.ff, self.dff]

    @property
    def names(self) -> list[str]:
        """The input names matching :attr:`inputs`."""
        return ["xfb", "xff", "dxff"] if self.split else ["xr", "dxr"]


def _status(m: _Model, x, refs: _Refs, u, z=None):
    """(ok, status): ok = 1 when every input (``z`` too, when given) and u are finite; status per the
    module docstring."""
    allin = ca.vertcat(x, *refs.inputs, u) if z is None else ca.vertcat(x, *refs.inputs, z, u)
    finite = 1
    for j in range(allin.shape[0]):
        finite = ca.logic_and(finite, ca.fabs(allin[j]) <= FINITE_MAX)
    outside = 0
    for j, s in enumerate(m.state):
        if s in m.domain:
            lo, hi = m.domain[s]
            outside = ca.logic_or(outside, ca.logic_not(ca.logic_and(x[j] >= lo, x[j] <= hi)))
    status = ca.if_else(finite, ca.if_else(outside, STATUS_OUTSIDE, 0), STATUS_NONFINITE)
    return finite, status


def _memberships(m: _Model, x):
    """(tA, tE): per premise ``t_j = w_j^1 = 1 − w_j^0 = (z − z_min)/(z_max − z_min)`` at the
    measured state, clamped to [0, 1] (outside the domain), for the A and the E premises."""
    sym = {s: x[j] for j, s in enumerate(m.state)}
    cache: dict = {}

    def t1(p):
        z = translate(p["expr"], sym, cache)
        lo, hi = float(p["min"]), float(p["max"])
        r = (z - lo) * (1.0 / (hi - lo))
        # clamp with comparisons (branch-free selects in C) rather than fmin/fmax, which are libm
        # calls at -O2; a NaN r stays NaN and is caught by the finiteness test of u
        return ca.if_else(r < 0.0, 0.0, ca.if_else(r > 1.0, 1.0, r))

    return [t1(p) for p in m.premA], [t1(p) for p in m.premE]


def _feedforward(m: _Model, tA, tE, xr, dxr):
    """``u_ff = B₂⁻¹ [E_v ẋ_r − A_h x_r]_{n+1..2n}`` (DESIGN item 5), blended at the measured state."""
    n = m.n
    Eb, Ab = _blend(tE, m.Ev), _blend(tA, m.Av)
    r = (ca.mtimes(Eb, dxr) - ca.mtimes(Ab, xr))[n:]
    return ca.mtimes(_const(m.B2inv), r)


def _finished(m: _Model, x, refs: _Refs, u, z=None):
    """(u, status): u zeroed when an input or u is not finite, the status word (:func:`_status`)."""
    ok, status = _status(m, x, refs, u, z)
    return ca.if_else(ok, u, ca.SX.zeros(m.n)), status  # (c ? u : 0) + (!c ? 0 : 0): a NaN in u is dropped


def _finish(m: _Model, fname, x, refs: _Refs, u, z=None):
    """The function ``(x, xr, dxr[, z]) -> (u, status)`` (split: ``(x, xfb, xff, dxff[, z])``) of the
    expression u (z: the integral state)."""
    u, status = _finished(m, x, refs, u, z)
    ins, names = [x, *refs.inputs], ["x", *refs.names]
    if z is not None:
        ins, names = ins + [z], names + ["z"]
    return ca.Function(fname, ins, [u, status], names, ["u", "status"])


def _pdc(m: _Model, fname: str, gains: np.ndarray, integral: np.ndarray | None = None,
         split: bool = False) -> ca.Function:
    """u = u_ff − Σ_i Σ_k h_i v_k F_ik (x − x_r) with gains[i][k] (n × 2n).

    With ``integral`` (K[i][k], n × n) the function takes the integral state z as a fourth input and
    u = u_ff − Σ_i Σ_k h_i v_k (F_ik (x − x_r) + K_ik z): the concatenated [F_ik, K_ik] (n × 3n) is
    blended like F alone and multiplied by [x − x_r; z]. The blend is the nested multilinear form
    (:func:`_blend`) up to :data:`BLEND_MAX_TERMS` multiply-adds, else a table (:func:`_pdc_table`).

    ``split``: the inputs are ``(x, xfb, xff, dxff[, z])``; u_ff is evaluated at (xff, dxff), the
    feedback at x − xfb; the memberships of both stay at the measured x. The same expressions as the
    plain form, whose xr is both xfb and xff."""
    x = ca.SX.sym("x", 2 * m.n)
    refs = _Refs.of(m, split)
    z = None if integral is None else ca.SX.sym("z", m.n)
    if integral is not None:
        gains = np.concatenate([gains, integral], axis=3)
    e = x - refs.fb if z is None else ca.vertcat(x - refs.fb, z)
    tA, tE = _memberships(m, x)
    nA, nE, _, width = gains.shape
    # pair (i, k) = digits of i (A premises) then of k (E premises): weight h_i v_k
    try:
        F = _blend(tA + tE, gains.reshape(nA * nE, m.n, width), BLEND_MAX_TERMS)
    except _BlendTooLarge:
        return _pdc_table(m, fname, x, refs, tA, tE, _feedforward(m, tA, tE, refs.ff, refs.dff), gains, z)
    u = _feedforward(m, tA, tE, refs.ff, refs.dff) - ca.mtimes(F, e)
    return _finish(m, fname, x, refs, u, z)


def _rule_weights(t: list) -> ca.SX:
    """The weights ``Π_j w_j^{i_j}`` of all ``2^p`` rules of premises ``t`` in the rule order (premise 1
    the most significant digit; digit 0 weighs ``1 − t_j``, digit 1 ``t_j``): a column of 2^p entries,
    by Kronecker products (2^(p+1) − 4 multiplications)."""
    w = None
    for tj in t:
        lo = 1.0 - tj
        w = [lo, tj] if w is None else [wi * f for wi in w for f in (lo, tj)]
    return ca.vertcat(*w) if w else ca.SX(1.0)  # no premise: one rule of weight 1


def _pdc_table(m: _Model, fname: str, x, refs: _Refs, tA: list, tE: list, uff, gains: np.ndarray,
               z=None) -> ca.Function:
    """The PDC of :func:`_pdc` for gains whose nested form is too large for straight-line code.

    With the rule weights ``h`` (A rules) and ``v`` (E rules) of :func:`_rule_weights` (SX) and the
    gains as a constant table ``T[k·n·w + e, i] = F_ik[e]`` (``e`` the row-major entry of F, n × w:
    w = 2n, or 3n for [F_ik, K_ik] with the integral state ``z``, a fourth input), the blend
    is two CasADi MX products, ``G = T h`` (all A rules at once, for every E rule) and ``F = G v``, which
    the C export writes as ``static const`` arrays and loops. Code size and compile time then grow
    with the table, not with the gains' structure (the three-link chain's 4096 pairs: 16 s of codegen,
    6 s of gcc -O2, 0.67 MB of object code); a call costs (pairs × n × 2n) multiply-adds in CasADi's
    dense product, each output one dependent chain of 2^pA additions (about 130 µs for those 4096
    pairs, against about 0.35 µs for gains affine in the premises), and keeps
    ``2^pA + (2^pE + 1) n 2n`` numbers in its work array. Mathematically the same blend as the
    nested form (the weights are ≥ 0 and sum to one; rounding differs by a few ulps). ``refs``: the
    reference inputs (:class:`_Refs`; the split form has three)."""
    n, (nA, nE, _, w) = m.n, gains.shape
    nF = n * w
    rules = ca.Function(f"{fname}_rules", [x, *refs.inputs], [uff, _rule_weights(tA), _rule_weights(tE)])
    us = ca.SX.sym("u", n)
    zs = [] if z is None else [z]
    finish = ca.Function(f"{fname}_finish", [x, *refs.inputs, *zs, us], list(_finished(m, x, refs, us, z)))
    X, R = ca.MX.sym("x", 2 * n), _Refs.of(m, refs.split, mx=True)
    Z = [] if z is None else [ca.MX.sym("z", n)]
    uffm, h, v = rules(X, *R.inputs)
    table = ca.DM(np.ascontiguousarray(gains.reshape(nA, nE * nF).T))
    G = ca.reshape(ca.mtimes(table, h), nF, nE)   # column-major: G[e, k] = Σ_i h_i F_ik[e]
    F = ca.reshape(ca.mtimes(G, v), w, n).T       # Σ_k v_k G[:, k], entries row-major -> F (n × w)
    e = X - R.fb if z is None else ca.vertcat(X - R.fb, Z[0])
    u, status = finish(X, *R.inputs, *Z, uffm - ca.mtimes(F, e))
    names = ["x", *R.names] + (["z"] if Z else [])
    return ca.Function(fname, [X, *R.inputs, *Z], [u, status], names, ["u", "status"])


@dataclass(frozen=True)
class _Sizes:
    """What :func:`baseline_options` reads of a design: the joint count and the [scenario] table."""

    n: int
    scenario: dict


def _gain_option(design, m: _Model | _Sizes, opts: dict, key: str) -> np.ndarray:
    val = opts.get(key, BASELINE_DEFAULTS[key])
    if isinstance(val, (list, tuple)) and len(val) == 1:
        val = val[0]  # one entry: every joint's
    return np.array(check.per_joint(val, m.n, scenario_where(design, "baselines", key), minimum=0), dtype=float)


def baseline_options(design: dict, m: _Model | None = None) -> dict:
    """The resolved ``[scenario.baselines]`` gains (lists of n floats), validated.

    Without ``m`` only ``n`` and ``scenario`` of the design are read (the harness calls this for every
    run: parsing the vertices and gains of a large design each time would cost more than the run).
    """
    if m is None:
        scen = design.get("scenario") or {}
        if not isinstance(scen, dict):
            raise ModelError("must be a table", where=f"{design.get('model_file')}: [scenario]")
        try:
            n = int(design["n"])
        except (KeyError, TypeError, ValueError) as exc:
            raise CodegenError(f"design.json: missing or malformed key {exc}") from None
        m = _Sizes(n, scen)
    opts = m.scenario.get("baselines", {})
    check.table(opts, scenario_where(design, "baselines"))
    check.no_unknown(opts, BASELINE_DEFAULTS, scenario_where(design, "baselines"))
    return {k: _gain_option(design, m, opts, k).tolist() for k in BASELINE_DEFAULTS}


def _dynamics_sx(m: _Model, q, dq, p):
    """M, C·dq, G, Fv as SX in (q, dq, p) from the ``dynamics`` strings (one translator)."""
    n = m.n
    sym = {s: (q[j] if j < n else dq[j - n]) for j, s in enumerate(m.state)}
    sym.update({name: p[j] for j, name in enumerate(m.params)})
    cache: dict = {}
    try:
        M = translate_matrix(m.dyn["M"], sym, cache)
        Cdq = translate_matrix(m.dyn["Cdq"], sym, cache)
        G = translate_matrix(m.dyn["G"], sym, cache)
        Fv = translate_matrix(m.dyn["Fv"], sym, cache)
    except KeyError as exc:
        raise CodegenError(f"design.json: dynamics has no {exc}") from None
    if M.shape != (n, n) or Cdq.shape != (n, 1) or G.shape != (n, 1) or Fv.shape != (n, n):
        raise CodegenError("design.json: dynamics M, Cdq, G, Fv have the wrong sizes")
    return M, Cdq, G, Fv


def _computed_torque(m: _Model, fname: str, kp, kd, ki=None, split: bool = False) -> ca.Function:
    """u = M(q)(q̈_r + Kd(dq_r − dq) + Kp(q_r − q)) + C·dq + G + Fv dq, nominal parameters.

    With ``ki`` the function takes the integral state z (rad s) as a fourth input and the commanded
    acceleration has ``− Ki z`` as well. ``split``: the inputs are ``(x, xfb, xff, dxff[, z])``, q̈_r
    (the feedforward) from dxff and q_r, dq_r (the feedback) from xfb; xff is an input (the common
    signature) that computed torque does not read."""
    n = m.n
    x = ca.SX.sym("x", 2 * n)
    refs = _Refs.of(m, split)
    q, dq = x[:n], x[n:]
    M, Cdq, G, Fv = _dynamics_sx(m, q, dq, _const(m.p_nominal))
    a = refs.dff[n:] + _const(np.diag(kd)) @ (refs.fb[n:] - dq) + _const(np.diag(kp)) @ (refs.fb[:n] - q)
    z = None
    if ki is not None:
        z = ca.SX.sym("z", n)
        a = a - _const(np.diag(ki)) @ z
    u = ca.mtimes(M, a) + Cdq + G + ca.mtimes(Fv, dq)
    return _finish(m, fname, x, refs, u, z)


# ----------------------------------------------------------------------------------------------
# plant


def _plant(m: _Model, substeps: int):
    n = m.n
    x, u, w = ca.SX.sym("x", 2 * n), ca.SX.sym("u", n), ca.SX.sym("w", n)
    p = ca.SX.sym("p", len(m.params))
    q, dq = x[:n], x[n:]
    M, Cdq, G, Fv = _dynamics_sx(m, q, dq, p)
    ddq = ca.solve(M, u + w - Cdq - G - ca.mtimes(Fv, dq))
    rhs = ca.Function(f"{m.name}_plant_rhs", [x, u, w, p], [ca.vertcat(dq, ddq)],
                      ["x", "u", "w", "p"], ["xdot"])
    dt = ca.SX.sym("dt")
    hstep = dt / substeps
    xk = x
    for _ in range(substeps):
        k1 = rhs(xk, u, w, p)
        k2 = rhs(xk + hstep / 2 * k1, u, w, p)
        k3 = rhs(xk + hstep / 2 * k2, u, w, p)
        k4 = rhs(xk + hstep * k3, u, w, p)
        xk = xk + hstep / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    step = ca.Function(f"{m.name}_plant_step", [x, u, w, p, dt], [xk],
                       ["x", "u", "w", "p", "dt"], ["x_next"])
    return rhs, step


# ----------------------------------------------------------------------------------------------


def build_functions(design: dict, *, substeps: int | None = None) -> Functions:
    """All CasADi functions of one design.json (``design`` is the parsed dict).

    ``substeps``: RK4 substeps inside one ``plant_step`` call (default 1; see the module docstring).
    Without ``gains`` in ``design`` (a bare model.json), or with a ``substeps`` that is not a positive
    integer, it raises ModelError (exit 2).
    """
    substeps = 1 if substeps is None else substeps
    if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
        raise ModelError(f"must be a positive integer, got {substeps!r}", where="substeps")
    m = _Model(design)
    if m.gains is None:
        raise ModelError("the design has no 'gains': a model.json given for a design.json? "
                         "(run the lmi stage first: make design)")
    base = baseline_options(design, m)
    n = m.n
    pd_gain = np.hstack([np.diag(base["pd_kp"]), np.diag(base["pd_kd"])])
    nA, nE = m.gains.shape[:2]
    pd_gains = np.broadcast_to(pd_gain, (nA, nE, n, 2 * n)).copy()
    pid_gain = np.hstack([np.diag(base["pid_kp"]), np.diag(base["pid_kd"])])
    pid_gains = np.broadcast_to(pid_gain, (nA, nE, n, 2 * n)).copy()
    pid_ki = np.broadcast_to(np.diag(base["pid_ki"]), (nA, nE, n, n)).copy()

    def laws(split: bool) -> dict:
        """Every controller, plain or split (the same builders, hence the same expressions)."""
        pre = "split_" if split else ""
        return {
            "controller": _pdc(m, f"{m.name}_{pre}controller", m.gains, split=split),
            "pd": _pdc(m, f"{m.name}_{pre}pd_controller", pd_gains, split=split),
            "computed_torque": _computed_torque(m, f"{m.name}_{pre}ct_controller", base["ct_kp"], base["ct_kd"],
                                                split=split),
            "integral_controller": _pdc(m, f"{m.name}_{pre}integral_controller", m.gains, m.integral_gains,
                                        split=split),
            "pid": _pdc(m, f"{m.name}_{pre}pid_controller", pid_gains, pid_ki, split=split),
            "ct_pid": _computed_torque(m, f"{m.name}_{pre}ctpid_controller", base["ctpid_kp"], base["ctpid_kd"],
                                       base["ctpid_ki"], split=split),
        }

    plain, split = laws(False), laws(True)
    controller = plain["controller"]
    rhs, step = _plant(m, substeps)
    ref, info = reference_function(design, m)
    return Functions(**plain, plant_rhs=rhs, plant_step=step,
                     reference=ref, p_nominal=list(m.p_nominal), name=m.name, n=n,
                     param_names=list(m.params), substeps=substeps, reference_info=info, baselines=base,
                     controller_blend="table" if controller.is_a("MXFunction") else "nested",
                     integral=bool(np.any(m.integral_gains)),
                     **{f"split_{k}": f for k, f in split.items()})
