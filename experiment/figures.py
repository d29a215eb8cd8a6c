"""The figures of the experiment report (matplotlib, headless Agg), one PNG each.

Every function takes plain data (trajectories as returned by :func:`harness.run.read_trajectory`,
the design dict, numpy arrays) and a destination path, writes one PNG and returns the path. Nothing
here runs a simulation; :mod:`experiment.run` does that and calls :func:`make_all`, which writes the
files of :data:`FIGURES` with the captions of :data:`CAPTIONS`.

What each figure shows, and the kinematic convention of :func:`planar_fk`: docs/experiment.md, "Figures".
"""
from __future__ import annotations

import math
import os
import re
from pathlib import Path
from typing import Mapping, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

#: Controller -> (label, colour, line width, z-order): the certified design drawn on top.
STYLE = {
    "ts_pdc": ("certified T-S PDC", "tab:blue", 1.1, 3),
    "pd": ("feedforward + PD", "tab:orange", 0.9, 2),
    "computed_torque": ("computed torque", "tab:green", 0.9, 1),
    "pid": ("feedforward + PID", "tab:red", 0.9, 1),
    "ct_pid": ("computed torque + I", "tab:purple", 0.9, 1),
}
REF_STYLE = {"color": "k", "ls": "--", "lw": 1.0, "label": "reference"}
DPI = 110

FIGURES = {
    "path": "path.png",
    "joint_angles": "joint_angles.png",
    "angle_errors": "angle_errors.png",
    "joint_velocities": "joint_velocities.png",
    "velocity_errors": "velocity_errors.png",
    "torques": "torques.png",
    "memberships": "memberships.png",
    "eigenvalues": "eigenvalues.png",
}
CAPTIONS = {
    "path": "End-effector path against the reference (seed Fig. 2) and the Cartesian tracking error",
    "joint_angles": "Joint angles and their references (seed Figs. 3–4)",
    "angle_errors": "Joint-angle tracking errors, one column per controller (seed Figs. 5–6)",
    "joint_velocities": "Joint velocities and their references (seed Figs. 7–8)",
    "velocity_errors": "Joint-velocity tracking errors, one column per controller (seed Figs. 9–10)",
    "torques": "Applied joint torques (seed Fig. 11)",
    "memberships": "Membership functions w⁰, w¹ of each premise over its certified range, and along the run",
    "eigenvalues": "Vertex closed-loop eigenvalues: continuous time with the −α line, and ZOH-sampled in the unit disc",
}


def _style(c: str):
    """(label, colour, line width, z-order) of a controller; a row tuned over the set (``<c>_set``) has its
    controller's colour."""
    return STYLE.get(c) or STYLE.get(c.removesuffix("_set"), (c, None, 0.9, 1))


def _save(fig, path: str | os.PathLike) -> Path:
    path = Path(path)
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


# ----------------------------------------------------------------------------------------------
# kinematics and premises


def link_lengths(design: Mapping) -> list[float] | None:
    """``[L1, ..., Ln]`` from design.json's params (else ``[scenario.reference].link_lengths``), or None."""
    n = int(design["n"])
    params = design.get("params", {})
    try:
        return [float(params[f"L{i + 1}"]) for i in range(n)]
    except (KeyError, TypeError, ValueError):
        pass
    ref = ((design.get("scenario") or {}).get("reference") or {}).get("link_lengths")
    if isinstance(ref, (list, tuple)) and len(ref) == n:
        try:
            return [float(v) for v in ref]
        except (TypeError, ValueError):
            return None
    return None


def planar_fk(q: np.ndarray, lengths: Sequence[float]) -> np.ndarray:
    """Hand position of a planar chain, shape (rows, 2), for joint angles ``q`` (rows, n)."""
    q = np.atleast_2d(np.asarray(q, dtype=float))
    th = np.cumsum(q, axis=1)
    L = np.asarray(lengths, dtype=float)[None, :]
    return np.stack([(L * np.sin(th)).sum(axis=1), (-L * np.cos(th)).sum(axis=1)], axis=1)


def premise_functions(design: Mapping):
    """``[(premise dict, f(X) -> z)]`` with X of shape (rows, 2n) in design["state"] order.

    The premise expressions are those of the independent numpy controller
    (:class:`codegen.reference_np.NumpyController`: ``sympy.lambdify`` with ``sinc(x) = numpy.sinc(x/π)``),
    evaluated here on whole trajectories at once.
    """
    from codegen.reference_np import NumpyController

    ref = NumpyController(dict(design))
    lam = {id(p): f for prem, fz in ((ref.A_prem, ref.zA), (ref.E_prem, ref.zE)) for p, f in zip(prem, fz)}
    out = []
    for p in design["premises"]:
        if id(p) not in lam:
            continue  # neither an A nor an E premise: no membership of the controller

        def fn(X, f=lam[id(p)]):
            X = np.asarray(X, dtype=float)
            return np.broadcast_to(np.asarray(f(*X.T), dtype=float), X.shape[:1]).copy()
        out.append((p, fn))
    return out


# ----------------------------------------------------------------------------------------------
# figures


def fig_path(trajs: Mapping[str, Mapping], lengths: Sequence[float] | None, path, *, title: str = "") -> Path | None:
    """Seed Fig. 2: the hand path of every controller over the reference, and |p − p_r| over time."""
    first = next(iter(trajs.values()))
    n = first["u"].shape[1]
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(11, 4.8), constrained_layout=True,
                                  gridspec_kw={"width_ratios": [1.0, 1.25]})
    if lengths is None or n < 2:
        return _joint_space_path(fig, ax, ax2, trajs, path, title)
    pr = planar_fk(first["xr"][:, :n], lengths)
    ax.plot(pr[:, 0], pr[:, 1], **{**REF_STYLE, "lw": 2.4, "color": "0.75", "ls": "-"})
    for c, tr in trajs.items():
        lab, col, lw, z = _style(c)
        p = planar_fk(tr["x"][:, :n], lengths)
        ax.plot(p[:, 0], p[:, 1], color=col, lw=lw, zorder=z, label=lab, ls=":" if c != "ts_pdc" else "-")
        err = np.linalg.norm(p - planar_fk(tr["xr"][:, :n], lengths), axis=1)
        ax2.semilogy(tr["t"], np.maximum(err, 1e-12), color=col, lw=0.8, zorder=z,
                     label=f"{lab} (RMS {np.sqrt(np.mean(err ** 2)):.2e} m)")
    # the arm at the start, to show the geometry
    q0 = first["xr"][0, :n]
    joints = np.vstack([[0.0, 0.0]] + [planar_fk(q0[None, :k + 1], lengths[:k + 1])[0] for k in range(n)])
    ax.plot(joints[:, 0], joints[:, 1], "-o", color="0.4", lw=2, ms=4, zorder=0, label="arm at t = 0")
    ax.plot([pr[0, 0]], [pr[0, 1]], "k>", ms=7, label="start of path")
    ax.plot([0], [0], "ks", ms=6)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title("end-effector path (shoulder at the origin)")
    ax.legend(loc="best", fontsize=8)
    ax.grid(True, lw=0.3)
    med = [float(np.median(np.linalg.norm(planar_fk(tr["x"][:, :n], lengths) - planar_fk(tr["xr"][:, :n], lengths),
                                          axis=1))) for tr in trajs.values()]
    pos = [m for m in med if m > 0]
    if pos:
        ax2.set_ylim(bottom=10 ** (math.floor(math.log10(min(pos))) - 2))
    ax2.set_xlabel("t [s]")
    ax2.set_ylabel("|p − p_r| [m]")
    ax2.set_title("Cartesian tracking error")
    ax2.legend(loc="lower right", fontsize=8)
    ax2.grid(True, which="both", lw=0.3)
    if title:
        fig.suptitle(title)
    return _save(fig, path)


def _joint_space_path(fig, ax, ax2, trajs, path, title):
    """Fallback of :func:`fig_path` without link lengths: the path in (q1, q2) and |q − q_r|."""
    first = next(iter(trajs.values()))
    n = first["u"].shape[1]
    j2 = 1 if n > 1 else 0
    ax.plot(first["xr"][:, 0], first["xr"][:, j2], lw=2.4, color="0.75", label="reference")
    for c, tr in trajs.items():
        lab, col, lw, z = _style(c)
        ax.plot(tr["x"][:, 0], tr["x"][:, j2], color=col, lw=lw, zorder=z, label=lab, ls=":" if c != "ts_pdc" else "-")
        err = np.linalg.norm(tr["x"][:, :n] - tr["xr"][:, :n], axis=1)
        ax2.semilogy(tr["t"], np.maximum(err, 1e-12), color=col, lw=0.8, zorder=z,
                     label=f"{lab} (RMS {np.sqrt(np.mean(err ** 2)):.2e} rad)")
    ax.set_xlabel("$q_1$ [rad]")
    ax.set_ylabel(f"$q_{j2 + 1}$ [rad]")
    ax.set_title("joint-space path (the model names no link lengths L1..Ln)", fontsize=9)
    ax.legend(loc="best", fontsize=8)
    ax.grid(True, lw=0.3)
    med = [float(np.median(np.linalg.norm(tr["x"][:, :n] - tr["xr"][:, :n], axis=1))) for tr in trajs.values()]
    pos = [m for m in med if m > 0]
    if pos:
        ax2.set_ylim(bottom=10 ** (math.floor(math.log10(min(pos))) - 2))
    ax2.set_xlabel("t [s]")
    ax2.set_ylabel("|q − q_r| [rad]")
    ax2.set_title("joint-angle tracking error")
    ax2.legend(loc="lower right", fontsize=8)
    ax2.grid(True, which="both", lw=0.3)
    if title:
        fig.suptitle(title)
    return _save(fig, path)


def fig_joint(trajs: Mapping[str, Mapping], path, *, velocity: bool = False, title: str = "") -> Path:
    """Seed Figs. 3–4 (angles) or 7–8 (velocities): one panel per joint, reference dashed."""
    first = next(iter(trajs.values()))
    n = first["u"].shape[1]
    off = n if velocity else 0
    unit = "rad/s" if velocity else "rad"
    sym = r"\dot q" if velocity else "q"
    fig, axes = plt.subplots(n, 1, figsize=(9, 2.4 * n + 0.6), sharex=True, constrained_layout=True, squeeze=False)
    for j in range(n):
        ax = axes[j, 0]
        for c, tr in trajs.items():
            lab, col, lw, z = _style(c)
            ax.plot(tr["t"], tr["x"][:, off + j], color=col, lw=lw + 0.6 if c == "ts_pdc" else lw, zorder=z, label=lab)
        ax.plot(first["t"], first["xr"][:, off + j], zorder=5, **REF_STYLE)
        ax.set_ylabel(f"${sym}_{j + 1}$ [{unit}]")
        ax.grid(True, lw=0.3)
    axes[0, 0].legend(loc="lower center", bbox_to_anchor=(0.5, 1.0), fontsize=8, ncol=len(trajs) + 1, frameon=False)
    axes[-1, 0].set_xlabel("t [s]")
    if title:
        fig.suptitle(title)
    return _save(fig, path)


def fig_errors(trajs: Mapping[str, Mapping], path, *, velocity: bool = False, title: str = "") -> Path:
    """Seed Figs. 5–6 / 9–10: rows = joints, columns = controllers, each with its own scale and RMSE."""
    first = next(iter(trajs.values()))
    n = first["u"].shape[1]
    off = n if velocity else 0
    unit = "rad/s" if velocity else "rad"
    sym = r"\dot q" if velocity else "q"
    cs = list(trajs)
    fig, axes = plt.subplots(n, len(cs), figsize=(4.2 * len(cs), 2.3 * n + 0.8), sharex=True,
                             constrained_layout=True, squeeze=False)
    for col_i, c in enumerate(cs):
        tr = trajs[c]
        lab, col, lw, _ = _style(c)
        for j in range(n):
            e = tr["x"][:, off + j] - tr["xr"][:, off + j]
            ax = axes[j, col_i]
            ax.plot(tr["t"], e, color=col, lw=0.7)
            ax.axhline(0.0, color="k", lw=0.4)
            ax.set_title(f"{lab}: RMSE {np.sqrt(np.mean(e ** 2)):.3e} {unit}", fontsize=9)
            # a short initial transient (the first ZOH steps) would squash the rest: clip it, say so
            body = np.abs(e[len(e) // 50:]) if len(e) >= 100 else np.abs(e)
            top = 1.15 * float(np.max(body)) if body.size else 0.0
            peak = float(np.max(np.abs(e)))
            if top > 0 and peak > 1.5 * top:
                ax.set_ylim(-top, top)
                ax.text(0.99, 0.03, f"initial transient clipped (peak {peak:.2e})", transform=ax.transAxes,
                        ha="right", va="bottom", fontsize=7, color="0.3")
            ax.ticklabel_format(axis="y", style="sci", scilimits=(-2, 2))
            ax.grid(True, lw=0.3)
            if col_i == 0:
                ax.set_ylabel(f"${sym}_{j + 1} - {sym}_{{r,{j + 1}}}$ [{unit}]")
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    if title:
        fig.suptitle(title)
    return _save(fig, path)


def fig_torques(trajs: Mapping[str, Mapping], path, *, limits: Sequence[float | None] | None = None,
                title: str = "") -> Path:
    """Seed Fig. 11: applied torques per joint for every controller (after saturation); below, each
    baseline's torque minus the certified design's (the feedforward is common, so the curves above
    coincide at plotting scale)."""
    first = next(iter(trajs.values()))
    n = first["u"].shape[1]
    ref = trajs.get("ts_pdc")
    rows = n + (n if ref is not None and len(trajs) > 1 else 0)
    ncol = min(len(trajs), 3)   # five controllers' labels do not fit one row
    fig, axes = plt.subplots(rows, 1, figsize=(11, (2.2 + 0.25 * math.ceil(len(trajs) / ncol)) * rows + 0.8),
                             sharex=True, constrained_layout=True, squeeze=False)
    for j in range(n):
        ax = axes[j, 0]
        for c, tr in trajs.items():
            lab, col, lw, z = _style(c)
            ax.plot(tr["t"], tr["u"][:, j], color=col, lw=lw, zorder=z,
                    label=f"{lab} (max |u{j + 1}| {np.max(np.abs(tr['u'][:, j])):.2f} N m)")
        lim = None if limits is None else limits[j]
        ylab = f"$u_{j + 1}$ [N m]"
        if lim is not None and math.isfinite(lim):
            ylab += f"\n(limit ±{lim:g})"
        ax.set_ylabel(ylab)
        ax.grid(True, lw=0.3)
        ax.legend(loc="lower center", bbox_to_anchor=(0.5, 1.0), fontsize=8, ncol=ncol, frameon=False)
    if rows > n:
        for j in range(n):
            ax = axes[n + j, 0]
            for c, tr in trajs.items():
                if c == "ts_pdc":
                    continue
                lab, col, lw, z = _style(c)
                m = min(len(tr["u"]), len(ref["u"]))
                ax.plot(tr["t"][:m], tr["u"][:m, j] - ref["u"][:m, j], color=col, lw=0.8, label=lab)
            ax.axhline(0.0, color="k", lw=0.4)
            ax.set_ylabel(f"$u_{j + 1}$ − certified's\n[N m]")
            ax.grid(True, lw=0.3)
            if j == 0:
                ax.legend(loc="upper right", fontsize=8)
    axes[-1, 0].set_xlabel("t [s]")
    if title:
        fig.suptitle(title)
    return _save(fig, path)


def fig_memberships(design: Mapping, traj: Mapping, path, *, title: str = "") -> Path:
    """Per premise: w⁰(z), w¹(z) over [z_min, z_max] with the range the run visited, and w⁰(t), w¹(t)."""
    prem = premise_functions(design)
    p = len(prem)
    fig, axes = plt.subplots(p, 2, figsize=(11, 1.9 * p + 0.8), constrained_layout=True, squeeze=False,
                             gridspec_kw={"width_ratios": [1.0, 1.8]})
    for r, (pd, fn) in enumerate(prem):
        lo, hi = float(pd["min"]), float(pd["max"])
        z = fn(traj["x"])
        zz = np.linspace(lo, hi, 200)
        w0 = (hi - zz) / (hi - lo)
        ax = axes[r, 0]
        ax.plot(zz, w0, color="tab:purple", label="$w^0$")
        ax.plot(zz, 1 - w0, color="tab:red", label="$w^1$")
        ax.axvspan(float(np.min(z)), float(np.max(z)), color="0.85", zorder=0, label="visited")
        ax.set_xlim(lo, hi)
        ax.set_ylim(-0.05, 1.05)
        ax.set_ylabel(f"{pd['name']} [{pd.get('matrix', '?')}]")
        ax.set_title(_short(pd["expr"]), fontsize=8)
        ax.grid(True, lw=0.3)
        zt0 = np.clip((hi - z) / (hi - lo), 0.0, 1.0)
        ax = axes[r, 1]
        ax.plot(traj["t"], zt0, color="tab:purple", lw=0.9, label="$w^0(z(t))$")
        ax.plot(traj["t"], 1 - zt0, color="tab:red", lw=0.9, label="$w^1(z(t))$")
        ax.set_ylim(-0.05, 1.05)
        ax.grid(True, lw=0.3)
        ax.set_title(f"along the run: z in [{np.min(z):.3g}, {np.max(z):.3g}] of [{lo:.3g}, {hi:.3g}]", fontsize=8)
    axes[0, 0].legend(loc="center left", fontsize=7)
    axes[0, 1].legend(loc="center right", fontsize=7)
    axes[-1, 0].set_xlabel("premise value z")
    axes[-1, 1].set_xlabel("t [s] (certified design's run)")
    if title:
        fig.suptitle(title)
    return _save(fig, path)


def _short(expr: str, limit: int = 60) -> str:
    s = re.sub(r"\s+", " ", str(expr))
    return s if len(s) <= limit else s[:limit - 1] + "…"


def fig_eigenvalues(cont: np.ndarray, disc: np.ndarray, alpha: float, path, *, dt: float,
                    radius: float | None = None, rho_max: float | None = None, title: str = "") -> Path:
    """Left: eig E_k⁻¹(A_i − B F_ik) for all pairs with the −α line (symlog real axis);
    right: the ZOH-sampled eigenvalues eig(Ad − Bd F_ik) in the unit disc."""
    cont = np.asarray(cont).ravel()
    disc = np.asarray(disc).ravel()
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(12, 5), constrained_layout=True)
    ax.plot(cont.real, cont.imag, "x", color="tab:blue", ms=5, label=f"vertex eigenvalues ({cont.size})")
    ax.axvline(-alpha, color="tab:red", lw=1.2, label=f"Re s = −α = {-alpha:g}")
    ax.axvline(0.0, color="k", lw=0.6)
    right = max(2.0, 2.0 * float(np.max(cont.real)))
    ax.axvspan(-alpha, right, color="tab:red", alpha=0.08, label="decay slower than α")
    ax.set_xscale("symlog", linthresh=1.0)
    ax.set_xlim(min(-10.0, 2.0 * float(np.min(cont.real))), right)
    ax.set_xlabel("Re s [1/s]  (symlog: linear in [−1, 1])")
    ax.set_ylabel("Im s [rad/s]")
    ax.set_title(f"continuous time: slowest Re s = {np.max(cont.real):.4g} (certified decay rate α = {alpha:g})",
                 fontsize=9)
    ax.grid(True, which="both", lw=0.3)
    ax.legend(loc="center right", fontsize=8)

    th = np.linspace(0, 2 * np.pi, 400)
    ax2.plot(np.cos(th), np.sin(th), "k", lw=0.8, label="unit circle")
    if radius is not None:
        ax2.plot(radius * np.cos(th), radius * np.sin(th), color="tab:gray", ls="--", lw=0.8,
                 label=f"design shaping radius {radius:g}")
    if rho_max is not None:
        ax2.plot(rho_max * np.cos(th), rho_max * np.sin(th), color="tab:red", ls=":", lw=0.8,
                 label=f"check limit ρ_max = {rho_max:g}")
    ax2.plot(disc.real, disc.imag, "x", color="tab:blue", ms=5, label="sampled vertex eigenvalues")
    ax2.set_aspect("equal")
    ax2.set_xlim(-1.1, 1.1)
    ax2.set_ylim(-1.1, 1.1)
    ax2.set_xlabel("Re z")
    ax2.set_ylabel("Im z")
    ax2.set_title(f"ZOH at dt = {dt * 1e3:g} ms: largest |z| = {np.max(np.abs(disc)):.4f}", fontsize=9)
    ax2.grid(True, lw=0.3)
    ax2.legend(loc="upper left", fontsize=8)
    # inset: the cluster near z = 1 (the slow modes)
    ins = ax2.inset_axes([0.58, 0.04, 0.4, 0.4])
    ins.plot(np.cos(th), np.sin(th), "k", lw=0.8)
    if radius is not None:
        ins.plot(radius * np.cos(th), radius * np.sin(th), color="tab:gray", ls="--", lw=0.8)
    ins.plot(disc.real, disc.imag, "x", color="tab:blue", ms=4)
    near = disc[np.abs(disc - 1) < 0.5]
    if near.size:
        span = max(0.02, float(np.max(np.abs(near - 1))) * 1.3)
        ins.set_xlim(1 - span, 1 + 0.2 * span)
        ins.set_ylim(-0.6 * span, 0.6 * span)
    ins.text(0.03, 0.95, "near z = 1", transform=ins.transAxes, fontsize=7, va="top")
    ins.tick_params(labelsize=6)
    ins.grid(True, lw=0.3)
    if title:
        fig.suptitle(title)
    return _save(fig, path)


def fig_sensitivity(summary: Mapping[str, Sequence[Mapping]], path, *, title: str = "") -> Path:
    """One panel per swept factor (delay, sample rate, encoder): the worst joint's RMSE q after settling
    per controller (log scale); a run that diverged or saturated after settling is an × on the top edge;
    a point the certificate's loop covers has a dotted vertical line."""
    labels = {"ts_pdc": "certified T-S PDC", "pd": "PD (tuned on the preset)",
              "computed_torque": "computed torque (tuned on the preset)"}
    axes_of = {"delay": ("computation delay [periods]", False), "rate": ("sample rate [Hz]", True),
               "encoder": ("encoder [counts/rev]", True)}
    groups = [g for g in ("delay", "rate", "encoder") if g in summary]
    fig, axes = plt.subplots(1, len(groups), figsize=(4.2 * len(groups), 4.0), constrained_layout=True, squeeze=False)
    finite = [v for g in groups for p in summary[g] for v in p["rmse_q_worst"].values() if v is not None]
    top = 10 ** math.ceil(math.log10(max(finite))) if finite else 1.0
    for ax, g in zip(axes[0], groups):
        pts = summary[g]
        xs = [p["x"] for p in pts]
        for c in labels:
            _, color, lw, _ = _style(c)
            ys = [p["rmse_q_worst"].get(c) for p in pts]
            ax.plot([x for x, y in zip(xs, ys) if y is not None], [y for y in ys if y is not None], marker="o",
                    ms=4, color=color, lw=lw, label=labels[c])
            bad = [x for x, y in zip(xs, ys) if y is None]
            if bad:
                ax.plot(bad, [top] * len(bad), "x", color=color, ms=8, clip_on=False)
        for p in pts:
            if p["covered"]:
                ax.axvline(p["x"], color="k", lw=0.8, ls=":")
        ax.set_yscale("log")
        name, logx = axes_of[g]
        if logx:
            ax.set_xscale("log", base=2)
        ax.set_xticks(xs)
        ax.set_xticklabels([f"{x:g}" if g != "encoder" else f"2^{int(round(math.log2(x)))}" for x in xs], fontsize=8)
        ax.set_xlabel(name)
        ax.set_ylabel("worst-joint RMSE q after settling [rad]")
        ax.grid(True, which="both", lw=0.3)
    axes[0][0].legend(fontsize=7, loc="upper left")
    covered = any(p["covered"] for g in groups for p in summary[g])
    fig.suptitle((title + "\n" if title else "") + "× = diverged or saturated after settling; dotted line = the "
                 "certificate's loop" + ("" if covered else " (none here: it has exact state and no delay)"),
                 fontsize=9)
    return _save(fig, path)


def make_all(design: Mapping, trajs: Mapping[str, Mapping], out_dir, *, eig: Mapping, scenario: Mapping) -> dict:
    """Write every figure of :data:`FIGURES` into ``out_dir``; returns ``{key: file name}``."""
    out_dir = Path(out_dir)
    name = design["name"]
    sub = f"{name}: {scenario['duration']:g} s at dt = {scenario['dt'] * 1e3:g} ms"
    fig_path(trajs, link_lengths(design), out_dir / FIGURES["path"], title=sub)
    fig_joint(trajs, out_dir / FIGURES["joint_angles"], title=sub)
    fig_errors(trajs, out_dir / FIGURES["angle_errors"], title=sub)
    fig_joint(trajs, out_dir / FIGURES["joint_velocities"], velocity=True, title=sub)
    fig_errors(trajs, out_dir / FIGURES["velocity_errors"], velocity=True, title=sub)
    fig_torques(trajs, out_dir / FIGURES["torques"], limits=scenario.get("torque_limit"), title=sub)
    main = trajs.get("ts_pdc") or next(iter(trajs.values()))
    fig_memberships(design, main, out_dir / FIGURES["memberships"], title=f"{name}: premises and memberships")
    fig_eigenvalues(eig["continuous"], eig["sampled"], float(design["alpha"]), out_dir / FIGURES["eigenvalues"],
                    dt=float(eig["dt"]), radius=eig.get("radius"), rho_max=eig.get("rho_max"),
                    title=f"{name}: closed-loop eigenvalues of the {eig['pairs']} vertex pairs (i, k)"
                    + (" (k: a vertex of the E premises' polytope)" if eig.get("premise_set") == "polytope" else ""))
    return dict(FIGURES)


def fig_set(summary: Mapping, path, *, title: str = "") -> Path:
    """One panel per joint: the distribution of the RMSE q after settling over the members of the set
    (a box per controller, every member a dot, filled when the set certificate covers it, log scale), with the count of members in which the
    controller failed (saturated after settling or diverged) under its name; the title says how many
    members the set certificate covers."""
    from .set_cases import LABELS

    ctl = [c for c in LABELS if c in summary["controllers"]]
    n = max((len(summary["controllers"][c].get("median_rmse_q") or []) for c in ctl), default=0)
    fig, axes = plt.subplots(max(n, 1), 1, figsize=(1.25 * len(ctl) + 2.0, 3.6 * max(n, 1)), constrained_layout=True,
                             squeeze=False)
    for j, ax in enumerate(axes[:, 0]):
        data, names = [], []
        for i, c in enumerate(ctl):
            rec = summary["controllers"][c]
            vals = [row[j] for row in rec.get("rmse_q") or []]
            cov = rec.get("rmse_covered") or [False] * len(vals)
            data.append(vals if vals else [math.nan])
            names.append(f"{LABELS[c]}\nfailed {rec['failed']}/{rec['runs']}")
            _, color, _, _ = _style(c)
            if vals:
                x = np.full(len(vals), i + 1.0) + np.linspace(-0.18, 0.18, len(vals))
                for flag, face in ((True, color), (False, "none")):
                    pick = [k for k, f in enumerate(cov) if f == flag]
                    ax.plot(x[pick], [vals[k] for k in pick], "o", ms=3, mec=color, mfc=face, alpha=0.7,
                            label=("covered by its set certificate" if flag else "not covered") if i == 0 and j == 0 else None)
        ax.boxplot(data, widths=0.5, showfliers=False)
        ax.set_xticks(range(1, len(names) + 1))
        ax.set_xticklabels(names, fontsize=7)
        ax.set_yscale("log")
        ax.set_ylabel(f"RMSE q{j + 1} after settling [rad]")
        ax.grid(True, which="both", axis="y", lw=0.3)
    axes[0][0].legend(fontsize=7, loc="upper right")
    cov = summary.get("covered") or {}
    fig.suptitle((title + "\n" if title else "") + f"{summary['members']} members ({summary['vertices']} vertices of "
                 f"the set); filled: the controller's own set certificate covers the member (T-S PDC "
                 f"{cov.get('ts_pdc', 0)})", fontsize=9)
    return _save(fig, path)


def fig_tradeoff(robust: Mapping, path, *, measured: Mapping | None = None, title: str = "") -> Path:
    """The trade-off of the family ``method = "robust"`` searched: for every candidate (design.json
    ``robust_design.candidates``) its predicted RMSE q on the nominal plant of the designed loop against its
    predicted worst RMSE q over the set (the worse joint of each, log scales), one colour per integral
    ratio and, when the search tried several, one marker per cutoff of the controller's own velocity
    low-pass; the chosen gains ringed, and, with ``measured`` (``{"nominal": [...], "worst": [...]}`` per
    joint, the preset's RMSE after settling and the worst over the set), the chosen gains as measured."""
    cands = [c for c in robust.get("candidates") or [] if "predicted_nominal_rmse_q" in c]
    fig, ax = plt.subplots(figsize=(6.4, 4.6), constrained_layout=True)
    betas = sorted({c["integral"] for c in cands})
    cutoffs = sorted({float(c.get("velocity_lowpass_hz") or 0.0) for c in cands})
    cmap = plt.get_cmap("viridis", max(len(betas), 1))
    markers = "o^sDv<>"
    for i, b in enumerate(betas):
        for j, f in enumerate(cutoffs):
            pts = [(max(c["predicted_nominal_rmse_q"]), c["score"]) for c in cands
                   if c["integral"] == b and float(c.get("velocity_lowpass_hz") or 0.0) == f]
            if not pts:
                continue
            label = f"integral ratio {b:g}" if b else "no integral action"
            if len(cutoffs) > 1:
                label += f", low-pass {f:g} Hz" if f else ", no low-pass"
            ax.plot(*zip(*pts), markers[j % len(markers)], ms=5, color=cmap(i), alpha=0.8, label=label)
    ch = robust.get("chosen_candidate")
    if ch and "predicted_nominal_rmse_q" in ch:
        lp = float(ch.get("velocity_lowpass_hz") or 0.0)
        ax.plot(max(ch["predicted_nominal_rmse_q"]), ch["score"], "o", ms=13, mfc="none", mec="k", mew=1.5,
                label=f"chosen: omega {', '.join(f'{w:g}' for w in ch['omega'])}, damping {ch['damping']:g}, "
                      f"integral {ch['integral']:g}" + (f", low-pass {lp:g} Hz" if lp else "") + " (predicted)")
    if measured:
        ax.plot(max(measured["nominal"]), max(measured["worst"]), "*", ms=14, color="tab:red",
                label="chosen, measured (preset; worst over the set's members)")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("RMSE q on the nominal plant, designed loop [rad] (worse joint)")
    ax.set_ylabel("worst RMSE q over the set [rad] (worse joint)")
    ax.grid(True, which="both", lw=0.3)
    ax.legend(fontsize=6 if len(cutoffs) > 1 else 7, loc="lower right" if len(cutoffs) > 1 else "upper left")
    ax.set_title(title or "the robust design's family: nominal against worst case", fontsize=9)
    return _save(fig, path)
