"""The model stage: model file → dynamics → descriptor form → premises → bounds → T-S model.

:func:`build` is a pure function from a :class:`~modelgen.spec.ModelSpec` to a :class:`TSModel`;
:func:`to_json` gives the model part of ``design.json`` (the keys of docs/design.md §14, plus what the later
stages need to regenerate every expression without typing it again).
"""
from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import sympy as sp

from .bounds import PremiseBound, certify_range
from .descriptor import Descriptor, descriptor_form
from .dynamics import Dynamics, derive
from tsfuzzy.defaults import DEFAULT_DT
from tsfuzzy.errors import ModelError
from .polytope import EPolytope, VertexCheck, e_polytope, vertex_check
from .premises import AffineSplit, affine_split, functional_rank
from .spec import ModelSpec
from .uncertainty import parse_uncertainty, plant_vertices, set_split
from .ts import RULE_ORDER, TSPart, ts_part

SCHEMA = "tsfuzzy-model/1"


@dataclass(frozen=True)
class StandardForm:
    """Premise and rule counts of the standard (non-descriptor) form ``ẋ = E⁻¹A x``."""

    premises: int
    rules: int


@dataclass(frozen=True)
class TSModel:
    """Everything the model stage derives from one model file."""

    spec: ModelSpec
    dynamics: Dynamics
    descriptor: Descriptor
    E_split: AffineSplit
    A_split: AffineSplit
    E_ts: TSPart
    A_ts: TSPart
    standard: StandardForm
    minimal: dict  # {"A": (premises, functional lower bound), "E": (...)}
    timings: dict = field(default_factory=dict)
    E_check: VertexCheck | None = None  # λ_min(E) at the E box vertices
    E_polytope: EPolytope | None = None  # certified E premise polytope, when a box vertex is not PD
    uncertainty: dict | None = None  # [uncertainty] resolved, with the plant vertices of its parameter box

    @property
    def states(self) -> tuple[sp.Symbol, ...]:
        return self.dynamics.q + self.dynamics.dq

    @property
    def premises(self):
        """A premises first (``z1 … z_pA``), then E premises, as numbered in design.json."""
        return self.A_ts.premises + self.E_ts.premises

    @property
    def E_num(self) -> sp.Matrix:
        """E(x) with the model file's parameter values (exact rationals)."""
        return self.descriptor.E.subs(self.dynamics.values)

    @property
    def A_num(self) -> sp.Matrix:
        """A(x) with the model file's parameter values (exact rationals)."""
        return self.descriptor.A.subs(self.dynamics.values)


def _box(spec: ModelSpec, states) -> dict[sp.Symbol, tuple[float, float]]:
    return {s: spec.domain[s.name] for s in states if s.name in spec.domain}


def standard_form_count(dyn: Dynamics, desc: Descriptor, box, *, samples: int = 300) -> StandardForm:
    """Premises of ``ẋ = E⁻¹A x``: the functional rank of the entries of ``M⁻¹[A21 A22]``.

    Evaluated numerically at seeded points of the domain (speeds in [-3, 3] where unbounded), so no
    symbolic inverse of M is needed.
    """
    n, states = dyn.n, dyn.q + dyn.dq
    vals = dyn.values
    fM = sp.lambdify(states, dyn.M.subs(vals), modules="numpy")
    lower = desc.A[n:, :].subs(vals)
    fA = sp.lambdify(states, lower, modules="numpy")
    rng = np.random.default_rng(1)
    rows = []
    for _ in range(samples):
        x = [rng.uniform(*box.get(s, (-3.0, 3.0))) for s in states]
        rows.append(np.linalg.solve(np.array(fM(*x), float), np.array(fA(*x), float)).ravel())
    p = functional_rank([], states, values=np.array(rows))
    return StandardForm(premises=p, rules=2 ** p)


def build(spec: ModelSpec, *, progress: Callable[[str], None] | None = None) -> TSModel:
    """Derive the certified T-S descriptor model of a model file.

    Then checks E at its box vertices and, when one is not positive definite, encloses the E premises
    in a certified polytope with E positive definite at its vertices (:mod:`modelgen.polytope`).

    Parameters
    ----------
    spec : ModelSpec
        A validated model (:func:`modelgen.spec.load_model`).
    progress : callable, optional
        Called with one line per finished step (name and seconds).

    Returns
    -------
    TSModel

    Raises
    ------
    ModelError
        A premise without a bound on the domain, G(0) ≠ 0, unsupported expressions, E premises
        that no polytope with E positive definite at its vertices encloses within the cut budget.

    Examples
    --------
    >>> from modelgen.spec import load_model
    >>> m = build(load_model("models/two_link.toml"))
    >>> m.A_ts.rules, m.E_ts.rules
    (16, 2)
    """
    timings: dict[str, float] = {}
    clock = [time.perf_counter()]

    def step(name: str, detail: str = "") -> None:
        now = time.perf_counter()
        timings[name] = now - clock[0]
        clock[0] = now
        if progress:
            progress(f"  {name:<12} {timings[name]:6.2f} s  {detail}")

    dyn = derive(spec)
    step("lagrange", f"M, C·dq, G for n = {dyn.n}")
    desc = descriptor_form(dyn, spec.path)
    step("descriptor", f"gravity: {desc.gravity}; Coriolis: {desc.coriolis}")
    states = dyn.q + dyn.dq
    box = _box(spec, states)
    E_num, A_num = desc.E.subs(dyn.values), desc.A.subs(dyn.values)
    unc = parse_uncertainty(spec.uncertainty, [s.name for s, _ in dyn.params],
                            dt=float(spec.scenario.get("dt", DEFAULT_DT)), file=spec.path, n=dyn.n)
    # premises that span every plant of [uncertainty] too (the nominal ones when they already do)
    A_split, A_plants = set_split(A_num, desc.A, dyn, unc, states)
    E_split, E_plants = set_split(E_num, desc.E, dyn, unc, states)
    pA, pE = len(A_split.premises), len(E_split.premises)
    # the least premise count: of the nominal entries, and with a set of every plant's entries too
    plants_A = [e for X0, Xj in A_plants for e in (X0 + sum((z * T for z, T in zip(A_split.premises, Xj)),
                                                                   sp.zeros(*X0.shape)))] if unc else []
    plants_E = [e for X0, Xj in E_plants for e in (X0 + sum((z * T for z, T in zip(E_split.premises, Xj)),
                                                                   sp.zeros(*X0.shape)))] if unc else []
    minimal = {
        "A": (pA, functional_rank(list(A_num) + plants_A, states, box)),
        "E": (pE, functional_rank(list(E_num) + plants_E, states, box)),
    }
    step("premises", f"{pA} in A, {pE} in E")
    names = [f"z{j + 1}" for j in range(pA + pE)]
    try:
        bounds: list[PremiseBound] = [
            certify_range(expr, box, name=name)
            for name, expr in zip(names, A_split.premises + E_split.premises)
        ]
    except ModelError as exc:
        raise ModelError(str(exc), where=f"{spec.path}: domain") from None
    step("bounds", f"{len(bounds)} premises certified")
    A_ts = ts_part(A_split, bounds[:pA], names[:pA], "A")
    E_ts = ts_part(E_split, bounds[pA:], names[pA:], "E")
    std = standard_form_count(dyn, desc, box)
    step("vertices", f"{A_ts.rules} A rules x {E_ts.rules} E rules; standard form {std.rules} rules")
    E_check = vertex_check(E_ts.vertices)  # instantaneous: no entry in timings
    if progress:
        progress(f"  {'E check':<12} {time.perf_counter() - clock[0]:6.2f} s  {e_vertex_line(E_check)}")
    E_poly = None
    if not E_check.positive_definite:
        E_poly = certified_e_polytope(E_split, E_ts, box, where=f"{spec.path}: E premises")
        step("E polytope", f"{E_poly.cuts} cuts -> {len(E_poly.vertices)} vertices, all E positive definite "
                           f"(min lambda_min {E_poly.min_lambda_min:.4g} >= margin {E_poly.margin:.4g})")
    model = TSModel(spec, dyn, desc, E_split, A_split, E_ts, A_ts, std, minimal, timings, E_check, E_poly)
    if unc is None:
        return model
    record = {**unc.to_json(), "vertices": plant_vertices(model, unc, A_plants, E_plants)}
    step("uncertainty", f"{len(record['vertices'])} parameter vertices of the set, the plant's T-S vertices in the "
                        "nominal premises")
    return dataclasses.replace(model, uncertainty=record, timings=timings)


def e_vertex_line(check: VertexCheck) -> str:
    """One line saying plainly how many E box vertices are not positive definite."""
    bad, total, worst = len(check.indefinite_vertices), len(check.lambda_min), min(check.lambda_min)
    if check.positive_definite:
        return f"all {total} E box vertices positive definite (min lambda_min {worst:.4g})"
    return (f"{bad} of {total} E box vertices are NOT positive definite (min lambda_min {worst:.4g}): "
            "building a certified E polytope")


def certified_e_polytope(E_split: AffineSplit, E_ts: TSPart, box, *, where: str) -> EPolytope:
    """:func:`modelgen.polytope.e_polytope` of the model's E premises.

    Parameters
    ----------
    E_split : AffineSplit
        ``E = E0 + Σ z_j E_j`` (exact).
    E_ts : TSPart
        Its premises with their certified bounds.
    box : mapping
        The domain box the premise bounds were certified on.
    where : str
        Prefix of a :class:`ModelError` (file and field).

    Returns
    -------
    EPolytope
    """
    try:
        return e_polytope(
            np.array(E_split.X0.tolist(), dtype=float),
            [np.array(T.tolist(), dtype=float) for T in E_split.terms],
            [p.expr for p in E_ts.premises], [p.name for p in E_ts.premises],
            [p.bound for p in E_ts.premises], box,
        )
    except ModelError as exc:
        raise ModelError(str(exc), where=where) from None


def _mat(M) -> list:
    return [[float(v) for v in row] for row in np.asarray(M, dtype=float)]


def _smat(M: sp.Matrix) -> list:
    return [[str(M[r, c]) for c in range(M.shape[1])] for r in range(M.shape[0])]


def to_json(model: TSModel) -> dict:
    """The model part of ``design.json`` (keys of docs/design.md first, then the stage's extras)."""
    spec, dyn, desc = model.spec, model.dynamics, model.descriptor
    n = dyn.n
    prem = []
    for p in model.premises:
        b = p.bound
        prem.append({
            "name": p.name, "expr": str(p.expr), "min": b.lo, "max": b.hi, "matrix": p.matrix,
            "entry": [p.entry[0] + 1, p.entry[1] + 1],
            "coeff": _mat(np.array(p.coeff.tolist(), dtype=float)),
            "method": b.method, "sampled_min": b.sampled_lo, "sampled_max": b.sampled_hi,
        })
    return {
        "schema": SCHEMA,
        "name": spec.name,
        "description": spec.description,
        "model_file": spec.path,
        "model_sha256": spec.sha256,
        **({"urdf": dict(spec.urdf)} if spec.urdf else {}),
        "n": n,
        "state": [s.name for s in model.states],
        "inputs": [f"tau{j + 1}" for j in range(n)],
        "disturbances": [f"w{j + 1}" for j in range(n)],
        "params": {s.name: float(v) for s, v in dyn.params},
        "domain": {s.name: list(spec.domain[s.name]) for s in model.states if s.name in spec.domain},
        "premises": prem,
        "rule_order": RULE_ORDER,
        "E_vertices": [_mat(V) for V in model.E_ts.vertices],
        "A_vertices": [_mat(V) for V in model.A_ts.vertices],
        "B": _mat(np.array(desc.B.tolist(), dtype=float)),
        "D": _mat(np.array(desc.D.tolist(), dtype=float)),
        "E0": _mat(np.array(model.E_split.X0.tolist(), dtype=float)),
        "A0": _mat(np.array(model.A_split.X0.tolist(), dtype=float)),
        "E_vertex_check": None if model.E_check is None else model.E_check.to_json(),
        "E_polytope": None if model.E_polytope is None else model.E_polytope.to_json(),
        "rules": {"A": model.A_ts.rules, "E": model.E_ts.rules,
                  "standard_form": model.standard.rules, "standard_form_premises": model.standard.premises},
        "descriptor": {"E": _smat(model.E_num), "A": _smat(model.A_num),
                       "coriolis": desc.coriolis, "gravity": desc.gravity},
        # Symbolic in the parameters, for the generated plant (its parameter vector p in this order).
        "dynamics": {"params": [s.name for s, _ in dyn.params], "M": _smat(dyn.M),
                     "Cdq": [str(v) for v in dyn.Cdq], "G": [str(v) for v in dyn.G], "Fv": _smat(dyn.Fv)},
        "design": dict(spec.design),
        "scenario": dict(spec.scenario),
        "timings": {k: round(v, 4) for k, v in model.timings.items()},
        **({} if model.uncertainty is None else {"uncertainty": model.uncertainty}),
    }


def file_part(spec) -> dict:
    """The part of model.json that comes from the model file alone, without deriving anything.

    ``name``, ``model_file``, ``n``, ``params`` (name → value), ``dynamics.params`` (their order) and the
    raw ``design`` / ``scenario`` tables, as :func:`modelgen.model.to_json` writes them: the parameters
    are those :func:`modelgen.dynamics.derive` takes, a chain's from
    :func:`modelgen.dynamics.chain_energies` (the energies only, no Lagrange), a URDF chain's from
    :func:`modelgen.dynamics.spatial_parameters`, a sympy model's as written. That is every key the stages' parsers of ``[design]`` and ``[scenario]`` read.
    """
    from .dynamics import chain_energies, exact, spatial_parameters
    from .spec import ChainRobot, SpatialRobot

    if isinstance(spec.robot, ChainRobot):
        params = chain_energies(spec.robot)[4]
    elif isinstance(spec.robot, SpatialRobot):
        params = spatial_parameters(spec.robot)[0]
    else:
        params = tuple((s, exact(v)) for s, v in spec.robot.params)
    return {"name": spec.name, "model_file": spec.path, "n": spec.n,
            "params": {s.name: float(v) for s, v in params},
            "dynamics": {"params": [s.name for s, _ in params]},
            "design": dict(spec.design), "scenario": dict(spec.scenario),
            "uncertainty": dict(spec.uncertainty)}
