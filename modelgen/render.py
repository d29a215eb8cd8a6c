"""Human-readable renderings of a derived model: Markdown (with LaTeX math) and a LaTeX fragment."""
from __future__ import annotations

import sympy as sp

from .model import TSModel


def _premise_symbols(model: TSModel) -> dict:
    return {p.name: sp.Symbol(p.name) for p in model.premises}


def _affine_latex(model: TSModel, part) -> str:
    """``X(x)`` written with the premise symbols: ``X0 + Σ z_j X_j``."""
    zs = _premise_symbols(model)
    X = part.X0
    for p in part.premises:
        X = X + zs[p.name] * p.coeff
    return sp.latex(X)


def latex(model: TSModel) -> str:
    """A LaTeX fragment: E(x), A(x), the premises with their bounds, and the rule counts."""
    d = model.descriptor
    lines = [
        f"% {model.spec.name}: derived by modelgen from {model.spec.path}",
        r"\begin{align*}",
        rf"E(x) &= {sp.latex(d.E)} \\",
        rf"A(x) &= {sp.latex(d.A)} \\",
        rf"E(x) &= {_affine_latex(model, model.E_ts)} \\",
        rf"A(x) &= {_affine_latex(model, model.A_ts)}",
        r"\end{align*}",
        r"\begin{align*}",
    ]
    rows = [rf"{p.name} &= {sp.latex(p.expr)} \in [{p.zmin:.6g},\ {p.zmax:.6g}]" for p in model.premises]
    lines.append(" \\\\\n".join(rows))
    lines.append(r"\end{align*}")
    return "\n".join(lines) + "\n"


def markdown(model: TSModel) -> str:
    """A Markdown page (math in ``$…$``) describing the derived model."""
    spec, d, dyn = model.spec, model.descriptor, model.dynamics
    pA, pE = len(model.A_ts.premises), len(model.E_ts.premises)
    out = [
        f"# {spec.name}: derived T-S descriptor model",
        "",
        f"From `{spec.path}` (sha256 `{spec.sha256[:12]}`). {spec.description}".rstrip(),
        "",
        "## Dynamics (Lagrange)",
        "",
        f"$M(q) = {sp.latex(dyn.M)}$",
        "",
        rf"$C(q,\dot q)\,\dot q = {sp.latex(dyn.Cdq)}$, $G(q) = {sp.latex(dyn.G)}$, $F_v = {sp.latex(dyn.Fv)}$",
        "",
        "Parameters: " + ", ".join(f"{s} = {float(v):g}" for s, v in dyn.params),
        "",
        r"## Descriptor form $E(x)\dot x = A(x)x + Bu + Dw$",
        "",
        f"Gravity: {d.gravity}. Coriolis: {d.coriolis}.",
        "",
        f"$$E(x) = {_affine_latex(model, model.E_ts)}$$",
        "",
        f"$$A(x) = {_affine_latex(model, model.A_ts)}$$",
        "",
        "## Premises and certified bounds",
        "",
        "| premise | matrix, entry | expression | min | max | method | gap to sampled (min / max) |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for p in model.premises:
        b = p.bound
        out.append(
            f"| {p.name} | {p.matrix}({p.entry[0] + 1},{p.entry[1] + 1}) | ${sp.latex(p.expr)}$ | {b.lo:.6g} | "
            f"{b.hi:.6g} | {b.method} | {b.gap_lo:.1e} / {b.gap_hi:.1e} |"
        )
    out += [
        "",
        f"Rules: {model.A_ts.rules} in A ({pA} premises) × {model.E_ts.rules} in E ({pE} premises) for the "
        f"descriptor form; the standard form ẋ = E⁻¹A x would need {model.standard.premises} premises, "
        f"{model.standard.rules} rules.",
        "",
    ]
    return "\n".join(out)
