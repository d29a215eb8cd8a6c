"""The experiment: every stage in order, then experiment.json and REPORT.md, written together.

:func:`run_experiment` takes a design.json (and the generated C beside it), runs the C harness on the
model's ``[scenario]`` (with overrides) and around it — the scenario with trajectories, the H∞ check,
the robustness table, the Monte Carlo — and writes ``REPORT.md``, the figures and ``experiment.json``
(schema ``tsfuzzy.experiment/1``) into the output folder only when everything succeeded. What each
stage runs, and why, is in ``docs/experiment.md``.
"""
from __future__ import annotations

import dataclasses
import math
import re
import shutil
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from codegen.functions import baseline_options, load_design
from codegen.reference import reference_options
from harness import CONTROLLERS, compile_harness, preset, read_trajectory, run_harness, scenario_with
from tsfuzzy.cli import merged, say
from tsfuzzy.errors import ModelError
from tsfuzzy.fileio import dumps_json, staged_files

from . import sweeps
from .analysis import path_analysis, vertex_analysis
from .cases import (BASELINES, MC_AMPLITUDE, MC_NOISE, MC_SPREAD, ROBUST_FACTORS, Case, hinf_cases, mc_params,
                    monte_carlo_cases, robustness_cases, robustness_groups, run_cases, summarize_mc)
from .executor import run_batch, shared_executor
from .seed import SEED_TAB1
from .set_cases import RUNS as SET_RUNS, SET_TUNED, covered, set_cases, set_targets, summarize_set, tuning_members
from .report import render_report
from .tuning import SET_BUDGET, tune

SCHEMA = "tsfuzzy.experiment/1"


def _tab1(entries: Mapping[str, Mapping], reference_kind: str) -> dict:
    """The headline numbers and the target's verdict.

    The seed's Tab. 1 is compared only when the reference is the seed's Cartesian path
    (``reference_kind == "path"``, what codegen resolved from ``[scenario.reference]``); for a
    joint-space reference (``"sines"``, e.g. a model without link lengths) the seed's numbers measure
    a different experiment, so only the baselines count.
    """
    ts = entries["ts_pdc"]
    base = {c: entries[c] for c in BASELINES if c in entries and not entries[c]["diverged"]}
    out: dict[str, Any] = {"controllers": {c: {k: e[k] for k in ("rmse_q", "rmse_dq", "max_abs_u",
                                                                   "saturated_steps", "domain_exits", "diverged")}
                                           for c, e in entries.items()},
                           "reference_kind": reference_kind}
    seed_path = reference_kind == "path"
    if seed_path:
        out["seed"] = SEED_TAB1
    if ts["diverged"] or ts["rmse_q"] is None:
        out.update(target_met=False, reason="the certified design's loop diverged")
        return out
    q = np.asarray(ts["rmse_q"])
    reasons = []
    if seed_path:
        sq = np.asarray(SEED_TAB1["rmse_q"])
        out["vs_seed"] = (q / sq).tolist()
        if np.any(q > sq):
            reasons.append("RMSE q above the seed's published value at joint(s) " +
                           ", ".join(f"{j + 1} ({q[j]:.3e} > {sq[j]:.3e} rad)" for j in np.nonzero(q > sq)[0]))
    if base:
        better = min(base, key=lambda c: float(np.linalg.norm(base[c]["rmse_q"])))
        bq = np.asarray(base[better]["rmse_q"])
        out["better_baseline"] = better
        out["vs_better_baseline"] = (q / bq).tolist()
        if np.any(q > bq):
            reasons.append(f"RMSE q above the better baseline ({better}) at joint(s) " +
                           ", ".join(f"{j + 1} ({q[j]:.3e} > {bq[j]:.3e} rad)" for j in np.nonzero(q > bq)[0]))
    if ts.get("saturated_steps"):
        reasons.append(f"the torque limit was hit in {ts['saturated_steps']} steps")
    if ts.get("domain_exits"):
        reasons.append(f"{ts['domain_exits']} steps outside the certified domain")
    out["target_met"] = not any(r.startswith("RMSE") for r in reasons)
    out["reason"] = "; ".join(reasons)
    return out


TUNED = ("pd", "computed_torque")


def _tuned(design, overrides, gen_dir, binary, workers, label, scheduler=None) -> dict:
    """Both baselines tuned on the scenario ``overrides`` (:func:`experiment.tuning.tune`)."""
    return {c: tune(design, c, gen_dir=gen_dir, binary=binary, base=overrides, workers=workers, label=label,
                    scheduler=scheduler) for c in TUNED}


def _preset_table(design, name, overrides, tuned, gen_dir, binary, workers, scheduler=None) -> dict:
    """The certified design, the PD with the model file's gains and both tuned baselines on a preset."""
    cases = [Case("ts_pdc", "certified T-S PDC", {}, name, ("ts_pdc",)),
             Case("pd", "PD, the model file's gains", {}, name, ("pd",))]
    res = run_cases(design, cases, gen_dir=gen_dir, binary=binary, base=overrides, workers=workers, label=name,
                    scheduler=scheduler)
    entries = {"ts_pdc": res[0]["controllers"]["ts_pdc"], "pd": res[1]["controllers"]["pd"]}
    for c, r in tuned.items():
        entries[f"{c}_tuned"] = r.pop("entry")
    scn = scenario_with(design, overrides)
    return {"overrides": overrides, "scenario": scn.to_json(), "entries": entries,
            "verdict": preset_verdict(entries), "frozen_vertex_radius": _loop_certificates(design, scn, tuned),
            "l2_ratio_after_settle": l2_ratios(entries, scn.disturbance(), scn.settle_row)}


def l2_ratios(entries: Mapping[str, Mapping], w: np.ndarray, first: int) -> dict:
    """``‖e_q‖₂ / ‖w‖₂`` over the rows after settling, per controller (``None`` when it diverged): the
    measured counterpart of the implemented-loop certificate's γ. The angle error also carries the
    initial error's tail and the encoder's rounding, which are not w's doing, so the ratio over-states
    the disturbance's share; below γ it is consistent with the bound, it cannot prove it. ``None`` also
    when the disturbance is zero after settling."""
    out = {}
    for c, e in entries.items():
        late = e.get("after_settle") or {}
        rq, rows = late.get("rmse_q"), late.get("rows") or 0
        if e.get("diverged") or not rows or not rq or any(v is None for v in rq):
            out[c] = None
            continue
        w2 = float(np.sum(np.asarray(w, float)[first:first + rows] ** 2))
        ratio = math.sqrt(rows * float(np.sum(np.square(rq)))) / math.sqrt(w2) if w2 > 0 else math.inf
        out[c] = ratio if math.isfinite(ratio) else None   # no disturbance after settling: no ratio
    return out


def _sensitivity(design, overrides, tuned, gen_dir, binary, workers, name, scheduler=None) -> dict:
    """The preset with one factor varied at a time (experiment.sweeps), the baselines at their tuned gains."""
    gains = {k: v for r in tuned.values() for k, v in r["gains"].items()}
    cases = sweeps.sensitivity_cases(overrides, gains)
    res = run_cases(design, cases, gen_dir=gen_dir, binary=binary, base=overrides, workers=workers,
                    label=f"sensitivity ({name})", scheduler=scheduler)
    scns = [scenario_with(design, merged(overrides, c.overrides)).to_json() for c in cases]
    return sweeps.summarize(cases, res, scns, design.get("certified_loop") or {})


#: Most vertex pairs for which the experiment solves the implemented-loop certificate of a preset itself
#: (:func:`lmi.loop_certificate.certify`, once per linear controller). Its LMIs grow with the pairs:
#: the two-link model's 32 take about 15 s; the three-link chain's 4096 box pairs (state 15 with the
#: preset's chain) ran out of 23 GB. Above it only the frozen spectral radii are computed (which alone
#: can rule a certificate out), and the design's own loop takes the certificate of design.json when the
#: lmi stage made one for this chain (``[design].implemented_loop``).
MAX_CERTIFY_PAIRS = 256
LOOP_RHO = 0.995  #: the decay per sample the preset's loop certificates ask for (certify's default)


def _loop_certificates(design: Mapping, scn, tuned: Mapping) -> dict:
    """For the controllers that are linear feedback on the measured error (the design and both PDs): the
    worst spectral radius of the frozen implemented loop over the vertex pairs and the common-Lyapunov
    certificate of that loop (:func:`loop_certificates`)."""
    from lmi.implemented import Chain

    chain = Chain.of(scn.to_json()["sensing"], scn.dt)
    base = baseline_options(dict(design))
    pd = {"pd": base, "pd_tuned": {**base, **tuned["pd"]["gains"]}} if "pd" in tuned else {"pd": base}
    gains = {"ts_pdc": None}
    for key, g in pd.items():
        gains[key] = np.hstack([np.diag(g["pd_kp"]), np.diag(g["pd_kd"])])
    return loop_certificates(design, chain, gains)


def loop_certificates(design: Mapping, chain, gains: Mapping[str, Any]) -> dict:
    """``{key: {"radius", "pair", "certificate"}}`` for the implemented loop ``chain``
    (:class:`lmi.implemented.Chain`) of each gain set: None (the design's own), gains in design.json's
    layout (at the box corners) or one n×2n matrix for every pair.

    The vertex pairs are those of the design's certificate (:func:`experiment.analysis.frozen_pairs`: the
    box, or the E polytope). Up to :data:`MAX_CERTIFY_PAIRS` pairs, :func:`lmi.loop_certificate.certify`
    (the worst frozen spectral radius, then the LMIs unless it is ≥ ρ); above, the radius alone
    (``why = "size"``), from the loop matrices computed once for every gain set, or for the design's own
    gains the certificate design.json holds for that chain."""
    from lmi.implemented import has_integral, loop_matrices
    from lmi.loop_certificate import certify

    from .analysis import frozen_pairs, own_loop_gains

    keys = ("holds", "why", "rho", "gamma", "reason", "worst_margin")
    # None: the design's own gains, with its integral gains when it has them (the loop it runs)
    sets = {key: frozen_pairs(design, own_loop_gains(design) if F is None else F) for key, F in gains.items()}
    first = next(iter(sets.values()))
    A, E, B, D = (np.asarray(design["A_vertices"], float), first["E_vertices"], np.asarray(design["B"], float),
                  np.asarray(design["D"], float))
    pairs = len(first["pairs"])
    out = {}
    # the design's own low-pass is part of its controller: the baselines' loops are the chain without it
    chains = {key: chain if F is None else dataclasses.replace(chain, lowpass=0.0) for key, F in gains.items()}
    if pairs <= MAX_CERTIFY_PAIRS:
        for key, fp in sets.items():
            c = certify(A, E, B, D, fp["gains"], chains[key], LOOP_RHO, label=key)
            out[key] = {"radius": c["worst_radius"], "pair": c["worst_radius_pair"],
                        "certificate": {k: c.get(k) for k in keys}}
        return out
    mats: dict[tuple, tuple] = {}  # the loop matrices, once per flavour (integral state or not) and chain
    n = B.shape[1]
    own = design.get("implemented_certificate") or {}
    for key, fp in sets.items():
        integral, ch = has_integral(fp["F"], n), chains[key]
        if (integral, ch) not in mats:
            ms = [loop_matrices(A[i], E[k], B, D, ch, integral) for i, k in first["pairs"]]
            mats[integral, ch] = (np.array([m[0] for m in ms]), np.array([m[1] for m in ms]), ms[0][3])
        Acal, Bcal, H = mats[integral, ch]
        radii = np.max(np.abs(np.linalg.eigvals(Acal - Bcal @ fp["F"] @ H)), axis=1)
        worst = int(np.argmax(radii))
        radius, pair = float(radii[worst]), [int(v) for v in first["pairs"][worst]]
        if radius >= LOOP_RHO:
            cert = {"holds": False, "why": "radius", "rho": LOOP_RHO, "gamma": None, "worst_margin": None,
                    "reason": f"the frozen loop at vertex pair {pair} has spectral radius {radius:.4g} >= rho = "
                              f"{LOOP_RHO}: no common Lyapunov matrix exists"}
        elif gains[key] is None and own and _same_loop(own.get("loop") or {}, chain) and own.get("rho") == LOOP_RHO:
            cert = {**{k: own.get(k) for k in keys}, "source": "design.json implemented_certificate (the lmi stage's)"}
        else:
            cert = {"holds": None, "why": "size", "rho": LOOP_RHO, "gamma": None, "worst_margin": None,
                    "reason": f"not attempted: {pairs} vertex pairs, above the experiment's limit of "
                              f"{MAX_CERTIFY_PAIRS} for this LMI solve (experiment.run.MAX_CERTIFY_PAIRS)"}
        out[key] = {"radius": radius, "pair": pair, "certificate": cert}
    return out


def _same_loop(loop: Mapping, chain) -> bool:
    """Whether a certificate's ``loop`` (design.json ``implemented_certificate.loop``) is ``chain``'s."""
    try:
        return (math.isclose(float(loop["dt"]), chain.dt, rel_tol=1e-12) and int(loop["delay_steps"]) == chain.delay
                and (loop["velocity"] == "difference") == chain.difference
                and math.isclose(float(loop["velocity_filter_pole"]), chain.pole, rel_tol=1e-12, abs_tol=1e-15)
                and math.isclose(float(loop.get("velocity_lowpass_pole") or 0.0), chain.lowpass, rel_tol=1e-12,
                                 abs_tol=1e-15))
    except (KeyError, TypeError, ValueError):
        return False


def preset_verdict(entries: Mapping[str, Mapping]) -> dict:
    """The realistic loop's targets: no saturation after settling, RMSE q after settling at most both tuned
    baselines' on every joint, RMS torque rate after settling at most twice the tuned PD's."""
    ts = entries["ts_pdc"]
    late = ts.get("after_settle") or {}
    reasons = []
    if ts.get("diverged") or not late.get("rows"):
        return {"target_met": False, "reason": "the certified design's loop diverged or the run ends before settling"}
    if late.get("saturated_steps"):
        reasons.append(f"the torque limit was hit in {late['saturated_steps']} steps after settling")
    q = np.asarray(late["rmse_q"], float)
    for c in ("pd_tuned", "computed_torque_tuned"):
        other = (entries.get(c) or {}).get("after_settle") or {}
        if other.get("rmse_q") and all(v is not None for v in other["rmse_q"]):
            oq = np.asarray(other["rmse_q"], float)
            if np.any(q > oq):
                reasons.append(f"RMSE q after settling above the {c.replace('_', ' ')} baseline's at joint(s) "
                               + ", ".join(f"{j + 1} ({q[j]:.3e} > {oq[j]:.3e} rad)" for j in np.nonzero(q > oq)[0]))
    pd = (entries.get("pd_tuned") or {}).get("after_settle") or {}
    if pd.get("rms_torque_rate") and late.get("rms_torque_rate") and None not in late["rms_torque_rate"]:
        r, rp = np.asarray(late["rms_torque_rate"], float), np.asarray(pd["rms_torque_rate"], float)
        if np.any(r > 2 * rp):
            reasons.append("RMS torque rate after settling above twice the tuned PD's ("
                           + ", ".join(f"{a:.3g} vs {b:.3g} N m/s" for a, b in zip(r, rp)) + ")")
    return {"target_met": not reasons, "reason": "; ".join(reasons)}


def _entries(report: Mapping) -> dict:
    return {e["controller"]: e for e in report["controllers"]}


def run_experiment(design_path: str | Path, *, out_dir: str | Path | None = None, gen_dir: str | Path | None = None,
                   overrides: Mapping | None = None, runs: int = 200, seed: int = 0, workers: int = 2,
                   set_args: Sequence[str] = (), docs_dir: str | Path | None = None, tune: bool = True,
                   scheduler: Any = None) -> dict:
    """Every stage of the module docstring; writes REPORT.md, the figures and experiment.json.

    ``tune=False`` skips the baseline tuning (and with it the tuned columns and the presets' tables).
    ``scheduler`` (:mod:`experiment.executor`): ``None`` for the local pool of ``workers`` processes,
    ``"local"`` or a Dask scheduler address; it is connected (or started, the local pool too) once for
    every batch, and the results do not depend on it.
    """
    if workers < 1:
        raise ModelError(f"must be >= 1, got {workers}", where="command line: --workers")
    with shared_executor(scheduler, workers) as sched:
        return _experiment(design_path, out_dir=out_dir, gen_dir=gen_dir, overrides=overrides, runs=runs, seed=seed,
                           workers=workers, set_args=set_args, docs_dir=docs_dir, tune=tune, scheduler=sched)


@dataclass
class _Run:
    """What every step of one experiment reads: the design, where its C and harness are, how batches run,
    and the wall times measured so far (experiment.json ``timings``, in the order the steps ran)."""

    design: dict
    design_path: Path
    name: str
    out_dir: Path
    gen_dir: Path
    overrides: dict
    scn: Any
    workers: int
    scheduler: Any
    binary: Path | None = None
    timings: dict = field(default_factory=dict)


def _experiment(design_path, *, out_dir, gen_dir, overrides, runs, seed, workers, set_args, docs_dir, tune,
                scheduler) -> dict:
    """:func:`run_experiment`'s work once the executor is up: the steps below, in order."""
    from . import figures  # noqa: F401 (matplotlib: only once the work starts, but before any of it)

    t_all = time.perf_counter()
    run, presets = _prepared(design_path, out_dir, gen_dir, overrides, runs, seed, workers, tune, scheduler)
    _compiled(run)
    with tempfile.TemporaryDirectory(prefix="tsfuzzy-exp-nominal-") as tmp:
        nom, trajs, tuning, tab1 = _nominal_scenario(run, Path(tmp), tune)
        realistic = _preset_runs(run, presets, tuning)
        hinf, va = _hinf_check(run, trajs)
        rres = _robustness(run)
        mres, msum = _monte_carlo(run, runs, seed)
        over_set = _set_monte_carlo(run, presets, tuning, runs, seed)
        region = _region_check(run)
        with staged_files(run.out_dir, last="REPORT.md") as stage:  # the make target moves last
            figs = _figures(run, stage, trajs, va, nom.report["scenario"], realistic)
            if over_set is not None:
                from . import figures
                figures.fig_set(over_set["summary"], stage / "set_rmse.png", title=f"{run.name}: over the set of "
                                f"[uncertainty] (preset {over_set['preset']})")
                over_set["figure"] = "set_rmse.png"
                rd = run.design.get("robust_design")
                ts = over_set["summary"]["controllers"].get("ts_pdc") or {}
                entry = ((realistic.get(over_set["preset"]) or {}).get("entries") or {}).get("ts_pdc") or {}
                if rd and rd.get("candidates"):
                    late = (entry.get("after_settle") or {}).get("rmse_q")
                    measured = ({"nominal": late, "worst": ts["worst_rmse_q"]}
                                if late and "worst_rmse_q" in ts else None)
                    figures.fig_tradeoff(rd, stage / "tradeoff.png", measured=measured,
                                         title=f"{run.name}: the robust design's candidates, nominal against "
                                               f"worst over the set (preset {over_set['preset']})")
                    over_set["tradeoff_figure"] = "tradeoff.png"
            run.timings["total"] = time.perf_counter() - t_all
            exp = _experiment_json(run, set_args, nom.report, tab1, tuning, realistic, hinf, va, rres,
                                   (runs, seed, msum, mres), figs)
            if over_set is not None:
                exp["over_set"] = over_set
            if region is not None:
                exp["certified_region"] = region
            (stage / "experiment.json").write_text(dumps_json(_jsonable(exp)), encoding="utf-8")
            (stage / "REPORT.md").write_text(render_report(run.design, exp), encoding="utf-8")
    say(f"  wrote {run.out_dir}/REPORT.md, experiment.json, {len(figs)} figures  "
        f"({run.timings['total']:.1f} s in all)")
    if docs_dir is not None:
        written = export_docs(run.out_dir, docs_dir, run.name)
        say(f"  wrote {', '.join(str(p) for p in written)}")
    return exp


def _prepared(design_path, out_dir, gen_dir, overrides, runs, seed, workers, tune, scheduler) -> tuple[_Run, dict]:
    """Step 0: read design.json and check every argument before anything runs; the :class:`_Run` and
    the presets' merged overrides (none without tuning). ModelError (exit 2) for a bad one."""
    design_path = Path(design_path)
    design = load_design(design_path)
    for key in ("premises", "E_vertices", "A_vertices", "B", "D", "gains", "alpha", "zeta"):
        if key not in design:
            raise ModelError(f"missing key {key!r} (a design.json from the lmi stage is needed)", where=str(design_path))
    name = str(design["name"])
    n = int(design["n"])
    overrides = dict(overrides or {})
    scn = scenario_with(design, overrides)  # validates the overrides before anything runs
    presets = {p: merged(preset(design, p), overrides) for p in sorted(((design.get("scenario") or {})
                                                                       .get("presets") or {}))} if tune else {}
    for p, over in presets.items():
        scenario_with(design, over)
    if runs < 0:
        raise ModelError(f"must be >= 0, got {runs}", where="command line: --runs")
    if workers < 1:
        raise ModelError(f"must be >= 1, got {workers}", where="command line: --workers")
    if seed < 0:
        raise ModelError(f"must be >= 0, got {seed}", where="command line: --seed")
    run = _Run(design=design, design_path=design_path, name=name,
               out_dir=Path(out_dir) if out_dir else design_path.parent, gen_dir=Path(gen_dir or f"generated/{name}"),
               overrides=overrides, scn=scn, workers=workers, scheduler=scheduler)
    say(f"experiment: {name} (n = {n}), {scn.duration:g} s at dt = {scn.dt * 1e3:g} ms, {workers} worker(s)")
    return run, presets


def _compiled(run: _Run) -> None:
    """Step 0b: the harness binary of the generated C, once for every batch (``run.binary``)."""
    t0 = time.perf_counter()
    run.binary = compile_harness(run.name, run.gen_dir, run.out_dir / "harness")
    run.timings["compile"] = time.perf_counter() - t0


def _nominal_scenario(run: _Run, tmp: Path, tune: bool) -> tuple:
    """Step 1: the scenario itself, with trajectories, and (``tune``) the baselines tuned on it; the
    headline table against them and the seed. Returns ``(harness run, trajectories, tuning, tab1)``."""
    design = run.design
    t0 = time.perf_counter()
    nom = run_harness(design, run.scn, out_dir=tmp / "nominal", gen_dir=run.gen_dir, binary=run.binary, csv=True,
                      compile=False)
    trajs = {c: read_trajectory(tmp / "nominal" / f"trajectory_{c}.csv") for c in CONTROLLERS}
    run.timings["scenario"] = time.perf_counter() - t0
    entries = _entries(nom.report)
    tuning: dict[str, Any] = {}
    if tune:  # 1b. the baselines tuned on this scenario
        t0 = time.perf_counter()
        tuning["scenario"] = _tuned(design, run.overrides, run.gen_dir, run.binary, run.workers, " (scenario)",
                                    run.scheduler)
        for c, r in tuning["scenario"].items():
            entries[f"{c}_tuned"] = r.pop("entry")
        run.timings["tuning"] = time.perf_counter() - t0
    tab1 = _tab1(entries, reference_options(design)["kind"])
    tab1["matches_report_json"] = _compare_report(run.design_path.parent / "report.json", nom.report)
    say(f"  scenario         {run.timings['scenario']:6.2f} s  ts_pdc rmse q = "
        + " ".join(f"{v:.3e}" for v in entries["ts_pdc"]["rmse_q"] or [])
        + f" rad; target {'met' if tab1['target_met'] else 'MISSED'}")
    return nom, trajs, tuning, tab1


def _preset_runs(run: _Run, presets: Mapping[str, dict], tuning: dict) -> dict:
    """Step 1c: every preset of the model file (the loop a robot runs): the baselines tuned again for it,
    the comparison after settling and the one-factor sensitivity. Adds each preset's tuning to
    ``tuning``; returns the presets' tables."""
    design, gen_dir, binary, workers, scheduler = run.design, run.gen_dir, run.binary, run.workers, run.scheduler
    realistic: dict[str, Any] = {}
    for p, pover in presets.items():
        t0 = time.perf_counter()
        tuning[p] = _tuned(design, pover, gen_dir, binary, workers, f" ({p})", scheduler)
        realistic[p] = _preset_table(design, p, pover, tuning[p], gen_dir, binary, workers, scheduler)
        realistic[p]["sensitivity"] = _sensitivity(design, pover, tuning[p], gen_dir, binary, workers, p, scheduler)
        run.timings[f"preset {p}"] = time.perf_counter() - t0
        v = realistic[p]["verdict"]
        say(f"  preset {p:<9} {run.timings[f'preset {p}']:6.2f} s  ts_pdc rmse q after settling = "
            + " ".join(f"{x:.3e}" if x is not None else "null"
                       for x in realistic[p]["entries"]["ts_pdc"]["after_settle"]["rmse_q"])
            + f" rad; target {'met' if v['target_met'] else 'MISSED'}")
    return realistic


def _hinf_check(run: _Run, trajs: Mapping) -> tuple[dict, dict]:
    """Step 2: the frozen loops' gains (at the vertices and along the design's run) and the measured
    ratio ‖p‖₂/‖w‖₂ for every disturbance case against ζ. Returns experiment.json's ``hinf`` and the
    vertex analysis (the eigenvalue figure and ``eigenvalues`` read it)."""
    design, scn, overrides = run.design, run.scn, run.overrides
    t0 = time.perf_counter()
    va = vertex_analysis(design, scn.dt)
    pa = path_analysis(design, trajs["ts_pdc"]["x"], scn.dt)
    run.timings["frozen_loop_analysis"] = time.perf_counter() - t0
    hbase = {"initial_error": 0.0, "mismatch": {}}
    hcases = hinf_cases(design, scenario_with(design, merged(overrides, hbase)), va, pa)
    t0 = time.perf_counter()
    hres = run_cases(design, hcases, gen_dir=run.gen_dir, binary=run.binary, base=merged(overrides, hbase),
                     workers=run.workers, performance=True, label="H-infinity", scheduler=run.scheduler)
    run.timings["hinf"] = time.perf_counter() - t0
    zeta = float(design["zeta"])
    worst = max((r["controllers"]["ts_pdc"]["ratio"] or 0.0) for r in hres)
    say(f"  H-infinity       {run.timings['hinf']:6.2f} s  {len(hcases)} disturbances, largest ratio "
        f"{worst:.4g} vs zeta = {zeta:.4g} ({'ok' if worst <= zeta else 'EXCEEDED'})")
    hinf = {"zeta": zeta, "alpha": float(design["alpha"]),
            "performance_output": "p = e = x - x_r (C_z = [I 0])" if va["performance_output_default"]
            else "p = C_z [e; de/dt] (design.json C_z; de/dt by finite differences)",
            "norms": "||v||_2 = sqrt(dt * sum_k |v_k|^2) over the recorded rows k = 0..steps-1",
            "base": hbase, "largest_ratio": worst, "holds": bool(worst <= zeta),
            "frozen_vertex": {k: va[k] for k in ("peak_gain_continuous", "peak_frequency_continuous",
                                                 "peak_pair_continuous", "peak_gain_sampled",
                                                 "peak_frequency_sampled", "peak_pair_sampled")},
            "frozen_path": pa,
            "cases": hres}
    return hinf, va


def _region_check(run: _Run) -> dict | None:
    """Step 3b: design.json's ``certified_region`` checked in the harness (:mod:`experiment.region`): initial
    errors on its boundary, as the preset runs them, outside it, and the preset's start; None without a region."""
    from .region import region_cases, region_summary, saturation_onset

    cr = run.design.get("certified_region") or {}
    if not cr.get("holds"):
        return None
    t0 = time.perf_counter()
    over = merged(preset(run.design, cr["preset"]), run.overrides) if cr.get("preset") else dict(run.overrides)
    cases = region_cases(run.design, over)
    res = run_cases(run.design, cases, gen_dir=run.gen_dir, binary=run.binary, base={}, workers=run.workers,
                    label="certified region", scheduler=run.scheduler)
    out = region_summary(run.design, cases, res, cr.get("preset"), over.get("initial_error"))
    out["saturation_onset"] = saturation_onset(
        run.design, over, lambda cs: run_cases(run.design, cs, gen_dir=run.gen_dir, binary=run.binary, base={},
                                               workers=run.workers, label="saturation onset", scheduler=run.scheduler))
    run.timings["certified_region"] = time.perf_counter() - t0
    b = out["groups"]["boundary"]
    say(f"  certified region {run.timings['certified_region']:6.2f} s  {b['runs']} initial errors on its boundary: "
        f"{b['saturated']} saturated, {b['converged']} converged; saturation first at "
        f"{min((o['scale'] for o in out['saturation_onset'] if o['scale']), default=float('nan')):.3g}x the boundary "
        "along an axis; the preset's start is "
        + ("inside" if (out["start"] or {}).get("inside") else "outside"))
    return out


def _robustness(run: _Run) -> list:
    """Step 3: every controller on the plants with the parameters scaled (experiment.cases.robustness_cases)."""
    t0 = time.perf_counter()
    rcases = robustness_cases(run.design)
    rres = run_cases(run.design, rcases, gen_dir=run.gen_dir, binary=run.binary, base=run.overrides,
                     workers=run.workers, label="robustness", scheduler=run.scheduler)
    run.timings["robustness"] = time.perf_counter() - t0
    say(f"  robustness       {run.timings['robustness']:6.2f} s  {len(rcases)} plants")
    return rres


def _monte_carlo(run: _Run, runs: int, seed: int) -> tuple[list, dict]:
    """Step 4: ``runs`` random plants and disturbances from ``seed`` (none for ``runs = 0``); the results
    and their summary."""
    mres, msum = [], {}
    if runs:
        t0 = time.perf_counter()
        mcases = monte_carlo_cases(run.design, runs, seed)
        mres = run_cases(run.design, mcases, gen_dir=run.gen_dir, binary=run.binary, base=run.overrides,
                         workers=run.workers, label="Monte Carlo", scheduler=run.scheduler)
        run.timings["monte_carlo"] = time.perf_counter() - t0
        msum = summarize_mc(mres, list(CONTROLLERS))
        say(f"  Monte Carlo      {run.timings['monte_carlo']:6.2f} s  {runs} runs "
            f"({run.timings['monte_carlo'] / runs * 1e3:.0f} ms/run with {run.workers} worker(s))")
    return mres, msum


def _set_monte_carlo(run: _Run, presets: Mapping[str, dict], tuning: Mapping, runs: int, seed: int) -> dict | None:
    """Step 4b: every controller on the members of the set of ``[uncertainty]`` (:mod:`experiment.set_cases`),
    laid over the preset whose loop the design certifies (``[design].implemented_loop``, else the first):
    the baselines at the gains tuned on that preset, and at the gains tuned over the set
    (:func:`_set_tuning`: PD, computed torque, PID, computed torque + I, one budget), each row with its
    own set certificate. ``None`` without a set, presets or runs."""
    record = run.design.get("uncertainty")
    if not record or not runs or not presets:
        return None
    name = ((run.design.get("design_options") or {}).get("implemented_loop") or {}).get("preset")
    name = name if name in presets else sorted(presets)[0]
    gains = {k: v for r in tuning[name].values() for k, v in r["gains"].items()}
    set_tuned = _set_tuning(run, record, presets[name])
    set_gains = {k: v for r in set_tuned.values() for k, v in r["gains"].items()}
    t0 = time.perf_counter()
    cases = set_cases(record, presets[name], gains, SET_RUNS, seed)
    res = run_cases(run.design, cases, gen_dir=run.gen_dir, binary=run.binary, base=presets[name],
                    workers=run.workers, label="over the set", scheduler=run.scheduler)
    again = [dataclasses.replace(c, overrides={**c.overrides, "baselines": set_gains}, controllers=SET_TUNED)
             for c in cases]
    res2 = run_cases(run.design, again, gen_dir=run.gen_dir, binary=run.binary, base=presets[name],
                     workers=run.workers, label="over the set (baselines tuned over the set)", scheduler=run.scheduler)
    merged = [{**r, "controllers": {**r["controllers"], **{f"{k}_set": v for k, v in r2["controllers"].items()}}}
              for r, r2 in zip(res, res2)]
    certs = {"ts_pdc": run.design.get("set_certificate"),
             **_baseline_set_certificates(run, {"": gains, "_set": set_gains})}
    summary = summarize_set(cases, merged, certs)
    summary["targets"] = set_targets(summary)
    run.timings["over_set"] = time.perf_counter() - t0
    ts = summary["controllers"]["ts_pdc"]
    say(f"  over the set     {run.timings['over_set']:6.2f} s  {len(cases)} members ({summary['vertices']} vertices); "
        f"ts_pdc failed in {ts['failed']}, worst rmse q after settling "
        + (" ".join(f"{x:.3e}" for x in ts["worst_rmse_q"]) if "worst_rmse_q" in ts else "-") + " rad")
    return {"preset": name, "random_members": SET_RUNS, "seed": seed, "set": {k: record.get(k) for k in
            ("parameters", "tied", "sensing", "reference_offsets")}, "summary": summary,
            "set_tuning": {k: {kk: vv for kk, vv in v.items() if kk != "entry"} for k, v in set_tuned.items()},
            "set_certificates": {k: _brief(v) for k, v in certs.items() if k != "ts_pdc"},
            "members": [{"key": c.key, "group": c.group, "label": c.label,
                         "covered": {k: covered(c, v) for k, v in certs.items()}} for c in cases]}


def _set_tuning(run: _Run, record: Mapping, preset: Mapping) -> dict:
    """Every baseline of :data:`experiment.set_cases.SET_TUNED` tuned for the worst case over the same fixed
    sample of the set (:func:`experiment.set_cases.tuning_members`) with the same budget
    (:data:`experiment.tuning.SET_BUDGET` gain evaluations)."""
    members = tuning_members(record, preset)
    t0 = time.perf_counter()
    out = {c: tune(run.design, c, gen_dir=run.gen_dir, binary=run.binary, base=preset, workers=run.workers,
                   label=" (over the set)", scheduler=run.scheduler, members=members, budget=SET_BUDGET)
           for c in SET_TUNED}
    run.timings["set_tuning"] = time.perf_counter() - t0
    say(f"  set tuning       {run.timings['set_tuning']:6.2f} s  {len(SET_TUNED)} baselines, {len(members)} members, "
        f"{SET_BUDGET} evaluations each")
    return out


def _baseline_set_certificates(run: _Run, gains_by_suffix: Mapping[str, Mapping]) -> dict:
    """The set certificate of each baseline at each set of gains (for the loop of ``[design].implemented_loop``):
    the PD and the PID as constant-gain PDCs on the measured error ``[e_q; ê_v]`` (and its integral), computed
    torque with and without integral action as the inertia-scheduled PDC ``M_k [Kp, Kd, (Ki)] + (A_i)₂`` (its
    exact cancellation of the model's A premises, read in the T-S model). ``None`` entries over the E polytope or
    without that loop; keys ``<controller><suffix>``. The certificates are independent: one batch on the
    run's executor (:func:`_baseline_certificate`)."""
    design = run.design
    opts = design.get("design_options") or {}
    loop = opts.get("implemented_loop")
    rows = {"pd": ("pd_kp", "pd_kd"), "pid": ("pid_kp", "pid_kd", "pid_ki"),
            "computed_torque": ("ct_kp", "ct_kd"), "ct_pid": ("ctpid_kp", "ctpid_kd", "ctpid_ki")}
    out: dict[str, Any] = {}
    jobs = []
    A, E = np.asarray(design["A_vertices"], float), np.asarray(design["E_vertices"], float)
    n = int(design["n"])
    for suffix, gains in gains_by_suffix.items():
        for ctl, keys in rows.items():
            if not all(k in gains for k in keys):
                continue
            out[ctl + suffix] = None
            if (design.get("premise_set") or {}).get("used") == "polytope" or not loop:
                continue
            diag = [np.diag(gains[k]) for k in keys]
            if ctl in ("pd", "pid"):
                F = np.hstack(diag)
            else:   # M_k [Kp, Kd, (Ki)] plus the actuated rows of A_i on [e_q; e_v]
                M = E[:, n:, n:]
                FE = np.concatenate([M @ d for d in diag], axis=2)
                F = np.broadcast_to(FE[None], (len(A),) + FE.shape).copy()
                F[..., :2 * n] += A[:, None, n:, :]
            jobs.append((ctl + suffix, F))
    if jobs:
        context = ({"A": design["A_vertices"], "E_lmi": design["E_vertices"], "B": design["B"], "D": design["D"]},
                   design["uncertainty"], {k: loop[k] for k in ("delay_steps", "velocity", "velocity_filter_hz", "dt")},
                   float(opts.get("implemented_rho", LOOP_RHO)))
        certs = run_batch(_baseline_certificate, context, jobs, workers=run.workers, scheduler=run.scheduler)
        out.update({label: cert for (label, _), cert in zip(jobs, certs)})
    return out


def _baseline_certificate(context: tuple, job: tuple) -> dict | None:
    """One task of :func:`_baseline_set_certificates`: ``job = (label, F)`` certified over the set of ``context
    = (arrays, uncertainty, sensing, rho)``."""
    from lmi.set_certificate import certify_over_set

    ar, uncertainty, sensing, rho = context
    label, F = job
    return certify_over_set(ar, uncertainty, sensing, F, polytope=False, rho=rho, label=label, centre=False)


def _brief(cert: Mapping | None) -> dict | None:
    """A set certificate without its matrices (experiment.json keeps the verdicts)."""
    if cert is None:
        return None
    drop = ("P_scaled", "scale", "proves", "does_not_prove")
    return {**{k: v for k, v in cert.items() if k != "per_delay"},
            "per_delay": {d: {k: v for k, v in c.items() if k not in drop} for d, c in (cert.get("per_delay") or {}).items()}}


def _figures(run: _Run, stage: Path, trajs: Mapping, va: Mapping, scenario: Mapping, realistic: dict) -> list:
    """Step 5: every figure into ``stage`` (:mod:`experiment.figures`; ``scenario`` is report.json's), a
    sensitivity figure per preset (its file name added to the preset's table). Returns the figures' list."""
    from . import figures

    design, scn = run.design, run.scn
    t0 = time.perf_counter()
    eig = {"continuous": va["continuous"], "sampled": va["sampled"], "dt": scn.dt, "pairs": va["pairs"],
           "premise_set": va["premise_set"],
           "radius": (design.get("design_options") or {}).get("zoh_radius"),
           "rho_max": (design.get("sampled") or {}).get("rho_max")}
    figs = figures.make_all(design, trajs, stage, eig=eig, scenario=scenario)
    for p, pr in realistic.items():
        fname = f"sensitivity_{p}.png"
        figures.fig_sensitivity(pr["sensitivity"], stage / fname, title=f"{run.name}: preset {p}, one factor "
                                "varied at a time")
        pr["sensitivity_figure"] = fname
    run.timings["figures"] = time.perf_counter() - t0
    say(f"  figures          {run.timings['figures']:6.2f} s  {len(figs)} PNG")
    return figs


def _experiment_json(run: _Run, set_args, report: Mapping, tab1, tuning, realistic, hinf, va, rres, mc,
                     figs) -> dict:
    """Step 6: experiment.json's value from every step's results (``mc``: runs, seed, summary, results)."""
    design = run.design
    runs, seed, msum, mres = mc
    return {
        "schema": SCHEMA, "name": run.name, "model_sha256": design.get("model_sha256"),
        "design_file": str(run.design_path), "overrides": run.overrides, "set": list(set_args),
        "scenario": report["scenario"], "plant_params": report["plant_params"],
        "tab1": tab1,
        "tuning": tuning,
        "presets": realistic,
        "hinf": hinf,
        "eigenvalues": {k: va[k] for k in ("dt", "pairs", "premise_set", "E_count", "slowest_real_part",
                                           "fastest_real_part", "largest_sampled_modulus")},
        "robustness": {"factors": list(ROBUST_FACTORS),
                       "groups": [{"label": g, "params": p} for g, p in robustness_groups(design)],
                       "cases": rres},
        "monte_carlo": {"runs": runs, "seed": seed, "params": mc_params(design),
                        "draws": {"factor": [1 - MC_SPREAD, 1 + MC_SPREAD],
                                  "disturbance_amplitude": [0.0, MC_AMPLITUDE],
                                  "disturbance_phase": [0.0, 2 * math.pi],
                                  "noise_amplitude": [0.0, MC_NOISE], "noise_seed": "integers in [0, 2^62)"},
                        "summary": msum, "cases": mres},
        "figures": figs,
        "timings": run.timings, "workers": run.workers,
    }


def export_docs(out_dir: str | Path, docs_dir: str | Path, name: str) -> list[Path]:
    """The committed example: ``<docs>/<name>_REPORT.md``, ``<docs>/<name>_path.png`` (the headline
    figure) and, with a set, ``<docs>/<name>_set_rmse.png`` (and ``_tradeoff.png`` for a robust design). The
    other figures stay in ``build/<name>/``;
    their links in the copy say so."""
    from . import figures

    out_dir, docs_dir = Path(out_dir), Path(docs_dir)
    text = (out_dir / "REPORT.md").read_text(encoding="utf-8")
    head = figures.FIGURES["path"]
    for key, fname in figures.FIGURES.items():
        if fname == head:
            text = text.replace(f"]({fname})", f"]({name}_{fname})")
        else:
            text = text.replace(f"![{key}]({fname})", f"*(`build/{name}/{fname}` after `make pipeline`)*")
    text = re.sub(r"!\[([^\]]*)\]\((sensitivity_[^)]+\.png)\)", rf"*(`build/{name}/\2` after `make pipeline`)*", text)
    extra = [f for f in ("set_rmse.png", "tradeoff.png") if (out_dir / f).is_file()]
    for f in extra:
        text = text.replace(f"]({f})", f"]({name}_{f})")
    with staged_files(docs_dir, last=f"{name}_REPORT.md") as stage:
        (stage / f"{name}_REPORT.md").write_text(text, encoding="utf-8")
        for f in (head, *extra):
            shutil.copyfile(out_dir / f, stage / f"{name}_{f}")
    return [docs_dir / f"{name}_REPORT.md"] + [docs_dir / f"{name}_{f}" for f in (head, *extra)]


def _compare_report(path: Path, report: Mapping) -> str:
    """Whether the harness stage's report.json (same scenario) holds the same RMSEs as this run."""
    import json
    try:
        old = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return "no report.json beside design.json"
    if old.get("scenario") != report["scenario"] or old.get("model_sha256") != report.get("model_sha256"):
        return "report.json is for another scenario or model; not compared"
    a, b = _entries(old), _entries(report)
    for c in b:
        if c in a and (a[c]["rmse_q"] != b[c]["rmse_q"] or a[c]["rmse_dq"] != b[c]["rmse_dq"]):
            return f"DIFFERS from report.json for {c} (a stale generated folder or harness?)"
    return "identical to report.json"


def _jsonable(v):
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, np.ndarray):
        return _jsonable(v.tolist())
    if isinstance(v, (complex, np.complexfloating)):
        return [float(v.real), float(v.imag)]
    if isinstance(v, (np.floating, float)):
        return float(v) if math.isfinite(v) else None
    if isinstance(v, np.integer):
        return int(v)
    return v
