"""Symbolic derivation checks a user runs on a model (``make check``, ``python -m modelgen check``).

Each check proves an identity symbolically (or, for bounds, compares with an independent sampling)
and returns a :class:`Check` with what it proved. The vertex identities are proved in a way that
scales with the number of premises p (no 2^p-term sum is ever expanded): with
``A(x) = A0 + Σ_j z_j A_j``,

1. ``A0 + Σ_j z_j A_j − A(x) ≡ 0``;
2. per premise, ``w_j^0 + w_j^1 ≡ 1`` and ``w_j^0 z_j^min + w_j^1 z_j^max − z_j ≡ 0``;
3. each vertex equals ``A0 + Σ_j z_j^{(i_j)} A_j`` (to rounding of the stored floats).

Since ``h_i = Π_j w_j^{i_j}`` and the vertices are affine in the premise values, 1–3 give
``Σ_i h_i A_i ≡ A(x)`` by summing one premise at a time.

:func:`compare_descriptor` compares a hand-written E and A (e.g. typed from a paper) with the
derived ones, entry by entry.
"""
from __future__ import annotations

import runpy
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
import sympy as sp

from tsfuzzy.errors import ModelError
from .model import TSModel
from .ts import TSPart, digits


@dataclass(frozen=True)
class Check:
    """One proved (or failed) property."""

    name: str
    ok: bool
    detail: str


def sinc_to_sin(expr):
    """Replace ``sinc(a)`` by ``sin(a)/a`` (valid away from a = 0, where both sides are continuous)."""
    return expr.replace(sp.sinc, lambda a: sp.sin(a) / a)


def is_zero(expr) -> bool:
    """Symbolic zero test: expand, cancel, then trigonometric simplification if needed."""
    e = sp.expand(sinc_to_sin(expr))
    if e == 0:
        return True
    e = sp.cancel(sp.together(e))
    if e == 0:
        return True
    return sp.simplify(sp.expand_trig(e)) == 0


def check_descriptor(model: TSModel) -> Check:
    """``E(x) ẋ − A(x) x − B u − D w`` equals Lagrange's equations (parameters symbolic)."""
    dyn, desc = model.dynamics, model.descriptor
    n = dyn.n
    qdd = sp.Matrix(sp.symbols(f"ddq1:{n + 1}", real=True))
    tau = sp.Matrix(sp.symbols(f"tau1:{n + 1}", real=True))
    w = sp.Matrix(sp.symbols(f"w1:{n + 1}", real=True))
    x = sp.Matrix(dyn.q + dyn.dq)
    xdot = sp.Matrix.vstack(sp.Matrix(dyn.dq), qdd)
    residual_desc = desc.E * xdot - desc.A * x - desc.B * tau - desc.D * w
    lagr = dyn.M * qdd + dyn.Cdq + dyn.G + dyn.Fv * sp.Matrix(dyn.dq) - tau - w
    bad = [r + 1 for r in range(n) if not is_zero(residual_desc[r])]  # kinematic rows: ẋ_q = dq
    bad += [n + r + 1 for r in range(n) if not is_zero(residual_desc[n + r] - lagr[r])]
    return Check("descriptor form ≡ Lagrange's equations", not bad,
                 "all 2n rows identical" if not bad else f"rows {bad} differ")


def _check_part(part: TSPart, X: sp.Matrix, label: str) -> list[Check]:
    out = []
    rebuilt = part.X0
    for p in part.premises:
        rebuilt = rebuilt + p.expr * p.coeff
    diff = [(r, c) for r in range(X.shape[0]) for c in range(X.shape[1]) if not is_zero(rebuilt[r, c] - X[r, c])]
    out.append(Check(f"{label}0 + Σ z_j {label}_j ≡ {label}(x)", not diff,
                     f"{len(part.premises)} premises, all entries identical" if not diff else f"entries {diff} differ"))
    bad = []
    for p in part.premises:
        w0, w1 = p.memberships()
        if not (is_zero(w0 + w1 - 1) and is_zero(w0 * sp.Rational(p.zmin) + w1 * sp.Rational(p.zmax) - p.expr)):
            bad.append(p.name)
    out.append(Check(f"memberships of the {label} premises reproduce each z_j", not bad,
                     "w0 + w1 ≡ 1 and w0 z_min + w1 z_max ≡ z for each" if not bad else f"fails for {bad}"))
    X0 = np.array(part.X0.tolist(), float)
    coeffs = [np.array(p.coeff.tolist(), float) for p in part.premises]
    worst = 0.0
    for i, V in enumerate(part.vertices):
        ref = X0 + sum((p.zmax if d else p.zmin) * Xj
                       for d, p, Xj in zip(digits(i, len(part.premises)), part.premises, coeffs))
        worst = max(worst, float(np.max(np.abs(V - ref))) / max(1.0, float(np.max(np.abs(ref)))))
    out.append(Check(f"{part.rules} {label} vertices follow the rule order", worst <= 1e-14,
                     f"largest relative deviation {worst:.1e}"))
    return out


def check_bounds(model: TSModel) -> list[Check]:
    """Every certified bound contains the sampled range, so memberships lie in [0, 1] on the domain."""
    out = []
    for p in model.premises:
        b = p.bound
        ok = b.lo <= b.sampled_lo <= b.sampled_hi <= b.hi
        out.append(Check(
            f"{p.name} ∈ [{b.lo:.6g}, {b.hi:.6g}]", ok,
            f"{b.method}; sampled [{b.sampled_lo:.6g}, {b.sampled_hi:.6g}], gaps {b.gap_lo:.1e} / {b.gap_hi:.1e}",
        ))
    return out


def run_checks(model: TSModel) -> list[Check]:
    """All symbolic checks of a derived model (see module docstring)."""
    checks = [check_descriptor(model)]
    checks += _check_part(model.A_ts, model.A_num, "A")
    checks += _check_part(model.E_ts, model.E_num, "E")
    pA, lbA = model.minimal["A"]
    pE, lbE = model.minimal["E"]
    checks.append(Check("premise set is minimal", pA == lbA and pE == lbE,
                        f"A: {pA} premises, functional rank {lbA}; E: {pE} premises, functional rank {lbE}"))
    checks += check_bounds(model)
    return checks


# ----------------------------------------------------------------------------------------------
# hand-written descriptor models


@dataclass(frozen=True)
class Mismatch:
    """One entry where a hand-written matrix differs from the derived one."""

    matrix: str
    row: int  # 1-based
    col: int  # 1-based
    given: sp.Expr
    derived: sp.Expr
    difference: sp.Expr  # simplified (given − derived), symbolic in the parameters
    vanishes_here: bool  # the difference is 0 at the model file's parameter values


def load_hand_model(path: str | Path) -> dict:
    """A hand-written descriptor model: a Python file defining ``E`` and ``A`` (sympy matrices).

    Symbols are matched by name with the derived model: states ``q1…, dq1…``, parameters
    ``m1, L1, r1, I1, fv1, …, g``. Optional ``premises``: dict name → expression, substituted into
    E and A first (so the file can be typed with the paper's z's).
    """
    path = Path(path)
    if not path.is_file():
        raise ModelError("no such file", where=str(path))
    try:
        ns = runpy.run_path(str(path), run_name="__hand_model__")
    except Exception as exc:
        raise ModelError(f"running the file failed: {type(exc).__name__}: {exc}", where=str(path)) from None
    missing = [k for k in ("E", "A") if k not in ns]
    if missing:
        raise ModelError(f"the file does not define {', '.join(missing)}", where=str(path))
    subs = {sp.Symbol(k) if isinstance(k, str) else k: sp.sympify(v) for k, v in ns.get("premises", {}).items()}
    return {k: sp.Matrix(ns[k]).xreplace(subs) for k in ("E", "A")}


def _by_name(expr, symbols: Sequence[sp.Symbol]):
    names = {s.name: s for s in symbols}
    return expr.xreplace({s: names[s.name] for s in expr.free_symbols if s.name in names})


def compare_descriptor(model: TSModel, hand: dict) -> list[Mismatch]:
    """Entries where a hand-written E or A differs from the derived descriptor form.

    Parameters
    ----------
    model : TSModel
    hand : dict
        ``{"E": Matrix, "A": Matrix}`` as from :func:`load_hand_model`.

    Returns
    -------
    list of Mismatch
        Empty when every entry agrees symbolically.
    """
    dyn, desc = model.dynamics, model.descriptor
    symbols = list(dyn.q + dyn.dq) + [s for s, _ in dyn.params]
    out = []
    for label, derived in (("E", desc.E), ("A", desc.A)):
        given = hand[label]
        if given.shape != derived.shape:
            raise ModelError(f"{label} has shape {given.shape}, the derived one {derived.shape}", where=label)
        for r in range(derived.shape[0]):
            for c in range(derived.shape[1]):
                g = _by_name(given[r, c], symbols)
                d = sp.expand(sinc_to_sin(g - derived[r, c]))
                if is_zero(d):
                    continue
                diff = sp.factor(sp.simplify(d))
                out.append(Mismatch(label, r + 1, c + 1, g, derived[r, c], diff,
                                    is_zero(diff.subs(dyn.values))))
    return out
