"""``[uncertainty]``: the set of plants and sensing chains a design is certified and measured over.

A model file may declare, besides its nominal robot, the set a real robot meets::

    [uncertainty]
    parameters = { m2 = [0.8, 1.3], I2 = [0.8, 1.3] }   # factors on the model's values
    tied = [["m2", "I2"]]                               # move together (a payload)

    [uncertainty.sensing]
    velocity_filter_hz = [150.0, 300.0]                  # Hz, the filter's cutoff range
    delay_steps = [0, 1]                                 # every delay in the set
    encoder_counts = [65536, 1048576]                    # counts/rev range (measured, not certified)

and where the task goes: ``reference_offsets = [[0.0, 0.0], [0.0, 1.5]]`` (rad), joint-space offsets of
the reference (``[scenario].reference_offset``), each a placement of the same task that the
experiment's tuning and Monte Carlo run (the certificate covers the whole domain, so every placement
whose reference stays inside it).

:func:`parse_uncertainty` validates the table (the parameter names are the plant parameters, the
names of ``[scenario].mismatch``). :func:`plant_vertices` gives, for every vertex of the parameter box
(a tied group is one coordinate), the plant's T-S vertices **in the model's premises**: the
plant ``E(x; θ) ẋ = A(x; θ) x + B u`` at parameters θ has the model's nonlinear terms with other
coefficients, and modelgen chooses its premises so that they span every plant of the set as well
(:func:`set_split`: the nominal premises when they already do, as for the planar two-link arm; one
more premise per term whose coefficient ratio the set changes otherwise), each plant's entries an
exact affine function of them. The controller's memberships h(x) are then the plant's too, and the plant at state x is
``Σ_i h_i(x) A_i(θ)`` with the vertices below: a certificate over these vertices (and, since E and A
are affine in masses, inertias and frictions, over the box between them) covers every plant of the set
at every state of the domain, in the frozen-loop sense of the certificate that uses it. A factor that
changes a term the nominal premises do not span thus adds a premise (and doubles the rules).
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np
import sympy as sp

from tsfuzzy import check, sensing
from tsfuzzy.errors import ModelError

from .ts import digits

KEYS = ("parameters", "tied", "reference_offsets", "sensing")
SENSING_KEYS = ("velocity_filter_hz", "delay_steps", "encoder_counts")


@dataclass(frozen=True)
class Uncertainty:
    """A validated ``[uncertainty]`` table.

    ``parameters`` are ``(name, lo, hi)`` factor ranges in the plant parameter order; ``tied`` the
    groups that move together (every other parameter is its own group); the sensing ranges are
    ``None`` when the table does not give them (the certified chain's own value is then the set's).
    """

    parameters: tuple[tuple[str, float, float], ...] = ()
    tied: tuple[tuple[str, ...], ...] = ()
    velocity_filter_hz: tuple[float, float] | None = None   # Hz
    delay_steps: tuple[int, ...] | None = None               # periods
    encoder_counts: tuple[int, int] | None = None            # counts/rev
    reference_offsets: tuple[tuple[float, ...], ...] = ()   # rad, per placement, one per joint

    @property
    def groups(self) -> tuple[tuple[str, ...], ...]:
        """The parameter box's coordinates: each tied group, then every untied parameter alone."""
        tied = {p for g in self.tied for p in g}
        return tuple(self.tied) + tuple((p,) for p, _, _ in self.parameters if p not in tied)

    def parameter_vertices(self) -> list[dict[str, float]]:
        """Every vertex of the parameter box as ``{name: factor}`` (a group at its low or high end
        together), the first group most significant, low before high."""
        rng = {p: (lo, hi) for p, lo, hi in self.parameters}
        out = []
        for ends in itertools.product((0, 1), repeat=len(self.groups)):
            out.append({p: rng[p][e] for g, e in zip(self.groups, ends) for p in g})
        return out or [{}]

    def to_json(self) -> dict:
        return {"parameters": {p: [lo, hi] for p, lo, hi in self.parameters},
                "tied": [list(g) for g in self.tied],
                "reference_offsets": [list(o) for o in self.reference_offsets],
                "sensing": {"velocity_filter_hz": None if self.velocity_filter_hz is None else list(self.velocity_filter_hz),
                            "delay_steps": None if self.delay_steps is None else list(self.delay_steps),
                            "encoder_counts": None if self.encoder_counts is None else list(self.encoder_counts)}}


def _range(value: Any, where: str, *, integer: bool = False, minimum: float | None = None,
           above: float | None = None, below: float | None = None) -> tuple:
    if not isinstance(value, (list, tuple)) or len(value) != 2:
        raise ModelError(f"must be a range [lo, hi], got {check.got(value)}", where=where)
    if integer:
        lo, hi = (check.integer(v, f"{where}[{i}]", None if minimum is None else int(minimum)) for i, v in enumerate(value))
    else:
        lo, hi = (check.number(v, f"{where}[{i}]", minimum=minimum, above=above, below=below)
                  for i, v in enumerate(value))
    if lo > hi:
        raise ModelError(f"must have lo <= hi, got [{lo}, {hi}]: swap them", where=where)
    return lo, hi


def parse_uncertainty(raw: Mapping[str, Any] | None, params: Sequence[str], *, dt: float,
                      file: str = "", n: int | None = None) -> Uncertainty | None:
    """Validate ``[uncertainty]``; ``None`` when the model file has none.

    Parameters
    ----------
    raw : mapping or None
        The table as read from the model file.
    params : sequence of str
        The plant parameter names (model.json ``dynamics.params``), which ``parameters`` may use.
    dt : float
        The sample period ([scenario].dt): a filter cutoff must stay below its Nyquist frequency.
    file : str
        The model file, for messages.
    n : int or None
        The joint count: each of ``reference_offsets`` needs one angle per joint (not checked without it).

    Returns
    -------
    Uncertainty or None

    Raises
    ------
    ModelError
        A bad key or value, naming ``<file>: [uncertainty].<key>`` (exit 2).

    Examples
    --------
    >>> u = parse_uncertainty({"parameters": {"m2": [0.8, 1.3], "I2": [0.8, 1.3]}, "tied": [["m2", "I2"]]},
    ...                       ["m1", "m2", "I2"], dt=1e-3)
    >>> u.parameter_vertices()
    [{'m2': 0.8, 'I2': 0.8}, {'m2': 1.3, 'I2': 1.3}]
    """
    if not raw:
        return None
    top = f"{file}: [uncertainty]" if file else "[uncertainty]"
    check.table(raw, top)
    check.no_unknown(raw, KEYS, top)
    ranges = check.table(raw.get("parameters", {}), f"{top}.parameters", "a table of factor ranges such as "
                         "{ m2 = [0.8, 1.3] }")
    order = [p for p in params if p in ranges]
    for name in ranges:
        if name not in params:
            raise check.unknown_key(name, params, f"{top}.parameters", extra="; the plant parameters")
    parameters = tuple((p, *_range(ranges[p], f"{top}.parameters.{p}", above=0)) for p in order)
    tied_raw = raw.get("tied", [])
    if not isinstance(tied_raw, list) or not all(isinstance(g, list) and g for g in tied_raw):
        raise ModelError(f"must be a list of groups of parameter names such as [[\"m2\", \"I2\"]], got "
                         f"{check.got(tied_raw)}", where=f"{top}.tied")
    seen: set[str] = set()
    rng = {p: (lo, hi) for p, lo, hi in parameters}
    tied = []
    for i, group in enumerate(tied_raw):
        for p in group:
            if p not in rng:
                raise ModelError(f"{p!r} has no range in [uncertainty].parameters: give it one or remove it",
                                 where=f"{top}.tied[{i}]")
            if p in seen:
                raise ModelError(f"{p!r} is in two groups: a parameter moves with one group only", where=f"{top}.tied[{i}]")
            seen.add(p)
        if len({rng[p] for p in group}) != 1:
            raise ModelError(f"the tied parameters move together, so they need one range: got "
                             f"{ {p: list(rng[p]) for p in group} }", where=f"{top}.tied[{i}]")
        tied.append(tuple(group))
    sens = check.table(raw.get("sensing", {}), f"{top}.sensing")
    where = f"{file}: [uncertainty.sensing]" if file else "[uncertainty.sensing]"
    check.no_unknown(sens, SENSING_KEYS, where)
    f_rng = d_set = c_rng = None
    if "velocity_filter_hz" in sens:
        f_rng = _range(sens["velocity_filter_hz"], f"{where}.velocity_filter_hz", above=0)
        for f in f_rng:
            try:
                sensing.filter_cutoff(f, dt)
            except sensing.SensingValueError as exc:
                raise ModelError(str(exc), where=f"{where}.velocity_filter_hz") from None
    if "delay_steps" in sens:
        d = sens["delay_steps"]
        if not isinstance(d, list) or not d:
            raise ModelError(f"must be a list of the delays in the set, such as [0, 1], got {check.got(d)}",
                             where=f"{where}.delay_steps")
        vals = []
        for i, v in enumerate(d):
            try:
                vals.append(sensing.delay_periods(v))
            except sensing.SensingValueError as exc:
                raise ModelError(str(exc), where=f"{where}.delay_steps[{i}]") from None
        d_set = tuple(sorted(set(vals)))
    if "encoder_counts" in sens:
        c_rng = _range(sens["encoder_counts"], f"{where}.encoder_counts", integer=True, minimum=1)
    return Uncertainty(parameters, tuple(tied), f_rng, d_set, c_rng, _offsets(raw.get("reference_offsets", []),
                                                                            f"{top}.reference_offsets", n))


def _offsets(value: Any, where: str, n: int | None) -> tuple[tuple[float, ...], ...]:
    """``reference_offsets``: a list of placements, each a list of one angle per joint (rad)."""
    if not isinstance(value, list) or not all(isinstance(o, list) and o for o in value):
        raise ModelError(f"must be a list of joint-angle offsets such as [[0.0, 0.0], [0.0, 1.5]] (rad), got "
                         f"{check.got(value)}", where=where)
    out = []
    for i, o in enumerate(value):
        if n is not None and len(o) != n:
            raise ModelError(f"must have one angle per joint ({n}), got {len(o)}", where=f"{where}[{i}]")
        out.append(tuple(check.number(v, f"{where}[{i}][{j}]") for j, v in enumerate(o)))
    return tuple(dict.fromkeys(out))


# ---------------------------------------------------------------------------------------------------
def _values(dyn, factors: Mapping[str, float]) -> dict:
    """The parameter values of the plant with ``factors`` (exact rationals of the factors' decimals)."""
    names = {s.name: s for s, _ in dyn.params}
    values = dict(dyn.values)
    for name, f in factors.items():
        values[names[name]] = values[names[name]] * sp.Rational(repr(float(f)))
    return values


def set_split(X_nominal: sp.Matrix, X_symbolic: sp.Matrix, dyn, unc: "Uncertainty | None", states):
    """The affine split of the nominal matrix with premises that also span every plant of the set.

    The nominal matrix and the plant's at every parameter vertex are stacked and split at once
    (:func:`modelgen.premises.affine_split`, which takes its premises in entry order: the nominal
    entries first, so a set whose plants the nominal premises already span keeps exactly the nominal
    model). Returns ``(nominal AffineSplit, [(X0, [X_j]) per parameter vertex])``, the plants' affine
    forms in the same premises (exact rationals); ``[]`` without a set.
    """
    from .premises import AffineSplit, affine_split

    if unc is None or not unc.parameters:
        split = affine_split(X_nominal, states)
        return split, ([] if unc is None else [(split.X0, list(split.terms))])
    plants = [X_symbolic.subs(_values(dyn, f)) for f in unc.parameter_vertices()]
    rows = X_nominal.shape[0]
    full = affine_split(sp.Matrix.vstack(X_nominal, *plants), states)
    block = lambda M, v: M[v * rows:(v + 1) * rows, :]  # noqa: E731
    nominal = AffineSplit(full.premises, block(full.X0, 0), tuple(block(T, 0) for T in full.terms),
                          tuple((r % rows, c) for r, c in full.where))
    forms = [(block(full.X0, v + 1), [block(T, v + 1) for T in full.terms]) for v in range(len(plants))]
    return nominal, forms


def _vertices(X0, Xj: Sequence, points: Sequence[Sequence[float]]) -> list[list]:
    X0 = np.array(X0.tolist(), dtype=float)
    Xj = [np.array(T.tolist(), dtype=float) for T in Xj]
    return [(X0 + sum(z * T for z, T in zip(pt, Xj))).tolist() if Xj else X0.tolist() for pt in points]


def box_points(bounds: Sequence[tuple[float, float]]) -> list[tuple[float, ...]]:
    """The premise values at every box vertex, in rule order (premise 1 the most significant digit)."""
    p = len(bounds)
    return [tuple(hi if d else lo for d, (lo, hi) in zip(digits(i, p), bounds)) for i in range(2 ** p)]


def plant_vertices(model, unc: Uncertainty, A_forms: Sequence, E_forms: Sequence) -> list[dict]:
    """For every parameter vertex of ``unc``: the plant's T-S vertices in the model's premises.

    Parameters
    ----------
    model : modelgen.model.TSModel
        The model, whose premises span every plant of the set (:func:`set_split`).
    unc : Uncertainty
    A_forms, E_forms : sequence
        The plants' affine forms ``(X0, [X_j])`` from :func:`set_split`, one per parameter vertex.

    Returns
    -------
    list of dict
        ``{"factors", "A_vertices", "E_vertices"[, "E_polytope_vertices"]}`` per parameter vertex, the
        vertices in the model's rule order (and at its E polytope's vertices when it has one).
    """
    A_pts = box_points([(p.zmin, p.zmax) for p in model.A_ts.premises])
    E_pts = box_points([(p.zmin, p.zmax) for p in model.E_ts.premises])
    out = []
    for factors, (A0, Aj), (E0, Ej) in zip(unc.parameter_vertices(), A_forms, E_forms):
        rec = {"factors": dict(factors), "A_vertices": _vertices(A0, Aj, A_pts), "E_vertices": _vertices(E0, Ej, E_pts)}
        if model.E_polytope is not None:
            rec["E_polytope_vertices"] = _vertices(E0, Ej, [tuple(v) for v in model.E_polytope.vertices])
        out.append(rec)
    return out
