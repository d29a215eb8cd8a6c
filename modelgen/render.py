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
    out += _e_polytope_section(model)
    return "\n".join(out)


def _e_polytope_section(model: TSModel) -> list[str]:
    """The E box-vertex check and, if built, the certified E polytope (model.json ``E_polytope``)."""
    check, poly = model.E_check, model.E_polytope
    if check is None:
        return []
    bad, total = len(check.indefinite_vertices), len(check.lambda_min)
    lam = ", ".join(f"{v:.4g}" for v in check.lambda_min)
    out = ["## E at its box vertices", "",
           f"$\\lambda_{{\\min}}(E_k)$ at the {total} box vertices (rule order): {lam}.", ""]
    if check.positive_definite:
        out += ["Every box vertex of E is positive definite: the box vertices serve the LMIs as they are.", ""]
        return out
    out += [
        f"**{bad} of {total} box vertices are not positive definite** (k = "
        f"{', '.join(str(k) for k in check.indefinite_vertices)}): these premise combinations are not reached "
        "by any configuration, and an LMI with $-\\mathrm{He}(E_k P_4) < 0$ there is infeasible.",
        "",
    ]
    if poly is None:
        return out
    n_cut = sum(h.kind == "cut" for h in poly.halfspaces)
    out += [
        "### Certified E polytope",
        "",
        f"The premise box cut by {poly.cuts} certified planes $n \\cdot z \\le d$ ($d$ an interval upper "
        f"bound of $n \\cdot z(x)$ over the domain, $n$ from the eigenvector of the worst vertex): "
        f"{len(poly.halfspaces) - n_cut} box facets + {n_cut} cuts, {len(poly.vertices)} vertices, "
        f"$\\min_v \\lambda_{{\\min}}(E(v)) = {poly.min_lambda_min:.4g}$ (margin {poly.margin:.4g} = "
        f"{poly.margin_fraction:g} x the sampled physical minimum {poly.lambda_physical:.4g}), {poly.time_s:.2f} s. "
        "E is affine in z, so it is positive definite on the whole polytope, which contains every "
        "premise vector of the domain.",
        "",
        "| cut | normal (" + ", ".join(poly.premises) + ") | offset | sampled max | removed vertex's "
        "$\\lambda_{\\min}$ |",
        "| --- | --- | --- | --- | --- |",
    ]
    for j, h in enumerate((h for h in poly.halfspaces if h.kind == "cut"), start=1):
        normal = ", ".join(f"{c:.6g}" for c in h.normal)
        out.append(f"| {j} | {normal} | {h.offset:.9g} | {h.proof['sampled_max']:.9g} | "
                   f"{h.removes['lambda_min']:.4g} |")
    out.append("")
    return out
