"""Batches of harness runs: the cases of the H∞ check, the robustness table and the Monte Carlo.

A :class:`Case` is a key, a label and ``[scenario]`` overrides; :func:`run_cases` runs a list of them
through the C harness (no CSVs) in a process pool, or on a Dask cluster (:mod:`experiment.executor`),
and returns one compact result dict per case, in order. The Monte Carlo draws come from
``numpy.random.default_rng(seed)`` up front, so results do not depend on the number of workers nor
on the executor.
"""
from __future__ import annotations

import hashlib
import math
import re
import shutil
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from harness import compile_harness, disturbance_text, read_trajectory, run_harness, scenario_with
from tsfuzzy.cli import merged
from tsfuzzy.progress import batch

from .analysis import is_default_cz as _is_default_cz, performance_output
from .executor import LocalPool, current_context, local_file, platform_tag, run_batch, set_context as _set_context

ROBUST_FACTORS = (0.7, 0.8, 0.9, 1.1, 1.2, 1.3)
MC_SPREAD = 0.3          # parameter factors uniform in [1 - s, 1 + s]
MC_AMPLITUDE = 1.0       # N m, sinusoid amplitude uniform in [0, this] per joint
MC_NOISE = 0.5           # N m, noise amplitude uniform in [0, this] per joint
BASELINES = ("pd", "computed_torque", "pd_tuned", "computed_torque_tuned")


@dataclass(frozen=True)
class Case:
    """One harness run: a key, a human label, and [scenario] overrides (on top of the base ones)."""

    key: str
    label: str
    overrides: Mapping[str, Any] = field(default_factory=dict)
    group: str = ""
    controllers: tuple[str, ...] = ()  # the controllers to run (empty = all)


@dataclass(frozen=True)
class CaseContext:
    """What every case of a batch shares; sent once to each worker (see :mod:`experiment.executor`).

    ``gen_dir`` and ``binary`` are absolute paths on the calling machine. A run reads only the binary
    (the generated C is compiled into it; ``gen_dir`` is not read at run time). For a Dask cluster,
    :func:`run_cases` also ships the binary's bytes (``binary_bytes``, ``binary_sha256``, and the
    platform it was compiled on, ``binary_platform``): a worker without the file at that path runs a
    private copy (:func:`experiment.executor.local_file`), so no shared filesystem is needed. The
    local pool ships no bytes (``binary_bytes`` is ``None``) and runs ``binary`` itself.
    """

    design: Mapping
    gen_dir: str
    binary: str
    base: Mapping
    performance: bool = False
    default_cz: bool = True   # C_z = [I 0]: ‖p‖₂ from the RMSEs, no CSV needed
    binary_bytes: bytes | None = field(default=None, repr=False)
    binary_sha256: str | None = None
    binary_platform: str | None = None


def _init(design: Mapping, gen_dir: str, binary: str, base: Mapping, performance: bool,
          default_cz: bool = True) -> None:
    """Set this process's context for :func:`_run_case` (one case run by hand, e.g. in a test)."""
    _set_context(CaseContext(dict(design), str(gen_dir), str(binary), dict(base), performance, default_cz))


def _run_case(case: Case) -> dict:
    """:func:`_run_case_with` in this process's context (set by :func:`_init`)."""
    return _run_case_with(current_context(), case)


def _run_case_with(ctx: CaseContext, case: Case) -> dict:
    """Run one case in context ``ctx``; the compact result (no trajectories). A pure task."""
    design = ctx.design
    over = merged(ctx.base, case.overrides)
    scn = scenario_with(design, over)
    t0 = time.perf_counter()
    binary = local_file(ctx.binary, ctx.binary_bytes, ctx.binary_sha256, built_on=ctx.binary_platform)
    tmp = Path(tempfile.mkdtemp(prefix="tsfuzzy-exp-"))
    try:
        need_csv = bool(ctx.performance) and not ctx.default_cz
        res = run_harness(design, scn, out_dir=tmp / "run", gen_dir=ctx.gen_dir, binary=binary,
                          csv=need_csv, compile=False, **({"controllers": case.controllers} if case.controllers else {}))  # compiled once by run_cases, in the parent
        w = scn.disturbance() if ctx.performance else None  # the harness made its own copy
        out = {"key": case.key, "label": case.label, "group": case.group, "overrides": dict(case.overrides),
               "controllers": {}}
        for e in res.report["controllers"]:
            c = e["controller"]
            rows = int(e["steps"])
            d = {k: e.get(k) for k in ("rmse_q", "rmse_dq", "max_abs_u", "domain_exits", "saturated_steps",
                                       "diverged", "diverged_at", "rms_torque_rate", "after_settle")}
            if ctx.performance:
                w_l2 = math.sqrt(scn.dt * float(np.sum(w[:rows] ** 2)))
                if e.get("diverged") or e["rmse_q"] is None or any(v is None for v in e["rmse_q"] + e["rmse_dq"]):
                    p_l2 = math.inf
                elif need_csv:
                    p_l2 = _performance_l2(design, read_trajectory(tmp / "run" / f"trajectory_{c}.csv"), scn.dt)
                else:
                    p_l2 = math.sqrt(rows * scn.dt * float(np.sum(np.square(e["rmse_q"] + e["rmse_dq"]))))
                d.update(w_l2=w_l2, p_l2=p_l2, ratio=(p_l2 / w_l2 if w_l2 > 0 else None))
            out["controllers"][c] = d
        out["wall_s"] = time.perf_counter() - t0
        return out
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _performance_l2(design: Mapping, tr: Mapping, dt: float) -> float:
    """``‖C_z [e; ė]‖₂`` from a trajectory (ė by finite differences: only for a non-default C_z)."""
    cz = performance_output(design)
    e = tr["x"] - tr["xr"]
    ed = np.gradient(e, dt, axis=0)
    p = np.hstack([e, ed]) @ cz.T
    return math.sqrt(dt * float(np.sum(p ** 2)))


def run_cases(design: Mapping, cases: Sequence[Case], *, gen_dir, binary, base: Mapping | None = None,
              workers: int = 2, performance: bool = False, label: str = "runs", scheduler: Any = None) -> list[dict]:
    """Run every case (harness without CSVs) and return the compact results, in case order.

    The harness is compiled (or found up to date) here, in the calling process, before any worker
    starts; the workers only run ``binary``, so they never race on writing it.

    Parameters
    ----------
    design
        The design (design.json as a dict).
    cases
        The cases; each one's overrides go on top of ``base``.
    gen_dir, binary
        The generated C folder and where the harness binary is (or goes).
    base
        ``[scenario]`` overrides of every case.
    workers
        Processes of the local pool (1: in this process), or of the LocalCluster for ``"local"``.
    performance
        Also measure ``‖w‖₂``, ``‖p‖₂`` and their ratio (the H∞ check).
    label
        What the batch is called in its progress bar or summary line (:mod:`tsfuzzy.progress`).
    scheduler
        ``None`` (the local pool), ``"local"`` (a Dask LocalCluster for this call), a Dask scheduler
        address (``tcp://HOST:PORT``, ``--scheduler``) or a ``distributed.Client``; see
        :mod:`experiment.executor`. A cluster's scheduler and workers need this package (same
        version) installed; the binary's bytes travel with the batch (:class:`CaseContext`), so they
        need no shared filesystem.

    Returns
    -------
    list of dict
        One per case: ``key``, ``label``, ``group``, ``overrides``, ``controllers`` and ``wall_s``.

    Raises
    ------
    ModelError
        ``scheduler`` is an address that cannot be reached, or a cluster that cannot run the cases
        (:func:`experiment.executor.check_cluster`).
    """
    binary = compile_harness(str(design["name"]), Path(gen_dir), Path(binary))
    perf_default = _is_default_cz(performance_output(design), 2 * int(design["n"])) if performance else True
    shipped: dict = {}
    if scheduler is not None and not isinstance(scheduler, LocalPool):  # a Dask cluster: the bytes go along
        data = Path(binary).read_bytes()
        shipped = {"binary_bytes": data, "binary_sha256": hashlib.sha256(data).hexdigest(),
                   "binary_platform": platform_tag()}
    ctx = CaseContext(dict(design), str(Path(gen_dir).resolve()), str(Path(binary).resolve()), dict(base or {}),
                      performance, perf_default, **shipped)
    with batch(label, len(cases), indent="    ") as progress:  # a bar on a terminal, else one summary line
        return run_batch(_run_case_with, ctx, list(cases), workers=workers, scheduler=scheduler, progress=progress)


# ----------------------------------------------------------------------------------------------
# the cases of each stage


def _direction(v: np.ndarray, amp: float) -> tuple[list[float], list[float]]:
    """Amplitudes and phases of ``w_j = amp |v_j| sin(ω t + φ_j)`` along the complex direction v.

    The global phase is chosen so that the largest component is a cosine: at the Nyquist frequency
    (where v is real) the samples are then ``±amp |v_j| (−1)^k`` instead of zero.
    """
    v = np.asarray(v)
    mag = np.abs(v) / np.linalg.norm(v)
    big = int(np.argmax(np.abs(v)))
    ph = [float(np.angle(x) - np.angle(v[big]) + math.pi / 2) % (2 * math.pi) for x in v]
    return [amp * float(m) for m in mag], ph


def hinf_cases(design: Mapping, scn, va: Mapping, pa: Mapping | None = None) -> list[Case]:
    """Disturbance shapes and amplitudes for the H∞ check (all from the plain [scenario] keys).

    ``va`` is :func:`vertex_analysis`, ``pa`` (optional) :func:`path_analysis` of the nominal run: the
    worst-direction sinusoids use the sampled path peak (else the vertex one).
    """
    n = scn.n
    nyq = math.pi / scn.dt
    quad = [0.0 if j % 2 == 0 else math.pi / 2 for j in range(n)]
    off = {"noise_amplitude": 0.0}
    cases = [Case("scenario", "the scenario's own disturbance " + disturbance_text(scn), {}, "scenario")]
    for om in (1.0, 10.0, 30.0, 100.0, 300.0, 1000.0):
        if om < 0.5 * nyq:
            cases.append(Case(f"sin{om:g}", f"0.5 sin/cos({om:g} t), every joint",
                              {**off, "disturbance_amplitude": 0.5, "disturbance_frequency": om,
                               "disturbance_phase": quad}, "sinusoid"))
    src = pa if pa is not None else va
    where = "the frozen loop along the path" if pa is not None else "the frozen vertex loops"
    om_p = float(src["peak_frequency_sampled"])
    for amp in (0.05, 0.5, 5.0):
        a, ph = _direction(src["peak_direction_sampled"], amp)
        cases.append(Case(f"peak{amp:g}", f"worst direction of {where} at its peak {om_p:.4g} rad/s, |w| = {amp:g} N m",
                          {**off, "disturbance_amplitude": a, "disturbance_frequency": om_p, "disturbance_phase": ph},
                          "peak"))
    for j in range(n):
        a = [0.0] * n
        a[j] = 0.5
        cases.append(Case(f"peak_joint{j + 1}", f"joint {j + 1} alone, 0.5 cos({om_p:.4g} t)",
                          {**off, "disturbance_amplitude": a, "disturbance_frequency": om_p,
                           "disturbance_phase": math.pi / 2}, "peak"))
    for frac in (0.8, 1.0):
        cases.append(Case(f"nyquist{frac:g}", f"0.5 cos({frac:g} x Nyquist = {frac * nyq:.4g} rad/s t), every joint",
                          {**off, "disturbance_amplitude": 0.5, "disturbance_frequency": frac * nyq,
                           "disturbance_phase": math.pi / 2}, "sampling"))
    a, ph = _direction(va["peak_direction_sampled"], 0.5)
    cases.append(Case("vertex_peak", f"worst direction of the worst sampled vertex pair {tuple(va['peak_pair_sampled'])} "
                      f"at {float(va['peak_frequency_sampled']):.4g} rad/s, |w| = 0.5 N m",
                      {**off, "disturbance_amplitude": a, "disturbance_frequency": float(va["peak_frequency_sampled"]),
                       "disturbance_phase": ph}, "sampling"))
    for amp in (0.5, 2.0):
        cases.append(Case(f"step{amp:g}", f"constant {amp:g} N m on every joint from t = 0 (a step)",
                          {**off, "disturbance_amplitude": amp, "disturbance_frequency": 0.0,
                           "disturbance_phase": math.pi / 2}, "step"))
    for bw, seed in ((5.0, 0), (50.0, 1), (200.0, 2)):
        bw = min(bw, 0.5 / scn.dt)
        cases.append(Case(f"noise{bw:g}", f"band-limited noise only, |w_j| <= 0.5 N m, up to {bw:g} Hz, seed {seed}",
                          {"disturbance_amplitude": 0.0, "noise_amplitude": 0.5, "noise_bandwidth": bw,
                           "noise_seed": seed}, "noise"))
    cases.append(Case("scenario+noise", "the scenario's disturbance + noise 0.25 N m up to 5 Hz, seed 3",
                      {"noise_amplitude": 0.25, "noise_bandwidth": min(5.0, 0.5 / scn.dt), "noise_seed": 3}, "noise"))
    return cases


def robustness_groups(design: Mapping) -> list[tuple[str, list[str]]]:
    """``[(label, parameter names)]``: the payload (last link's mass) and every viscous friction."""
    names = list(design["dynamics"]["params"])
    n = int(design["n"])
    groups = []
    if f"m{n}" in names:
        groups.append((f"payload m{n}", [f"m{n}"]))
    fv = [p for p in names if re.fullmatch(r"fv\d+", p)]
    if fv:
        groups.append(("friction " + "/".join(fv), fv))
    return groups


def robustness_cases(design: Mapping) -> list[Case]:
    cases = [Case("nominal", "nominal plant", {}, "nominal")]
    for label, params in robustness_groups(design):
        for f in ROBUST_FACTORS:
            cases.append(Case(f"{'+'.join(params)}x{f:g}", f"{label} x {f:g} ({(f - 1) * 100:+.0f} %)",
                              {"mismatch": {p: f for p in params}}, label))
    return cases


def mc_params(design: Mapping) -> list[str]:
    """The plant parameters the Monte Carlo perturbs: masses, inertias, frictions (not geometry, g)."""
    names = list(design["dynamics"]["params"])
    pick = [p for p in names if re.fullmatch(r"(m|I|fv)\d+", p)]
    return pick or [p for p in names if p != "g" and not re.fullmatch(r"(L|r)\d+", p)]


def monte_carlo_cases(design: Mapping, runs: int, seed: int) -> list[Case]:
    """``runs`` random cases, drawn in order from ``numpy.random.default_rng(seed)`` (see module doc)."""
    rng = np.random.default_rng(seed)
    n = int(design["n"])
    params = mc_params(design)
    cases = []
    for r in range(runs):
        mism = {p: float(rng.uniform(1 - MC_SPREAD, 1 + MC_SPREAD)) for p in params}
        amp = rng.uniform(0.0, MC_AMPLITUDE, n).tolist()
        ph = rng.uniform(0.0, 2 * math.pi, n).tolist()
        namp = rng.uniform(0.0, MC_NOISE, n).tolist()
        nseed = int(rng.integers(0, 2**62))
        cases.append(Case(f"mc{r:04d}", f"run {r}", {
            "mismatch": mism, "disturbance_amplitude": amp, "disturbance_phase": ph,
            "noise_amplitude": namp, "noise_seed": nseed}, "mc"))
    return cases


def summarize_mc(results: Sequence[dict], controllers: Sequence[str]) -> dict:
    """Median and worst (max) per controller of the RMSEs (per joint and their norm) and max |u|."""
    out = {}
    for c in controllers:
        rq, rdq, u, div, exits, sat = [], [], [], 0, 0, 0
        for r in results:
            e = r["controllers"][c]
            if e["diverged"] or e["rmse_q"] is None:
                div += 1
                continue
            rq.append(e["rmse_q"])
            rdq.append(e["rmse_dq"])
            u.append(e["max_abs_u"])
            exits += int(e["domain_exits"] > 0)
            sat += int((e.get("saturated_steps") or 0) > 0)
        rq_a, rdq_a, u_a = np.array(rq), np.array(rdq), np.array(u)
        if rq:
            nq = np.linalg.norm(rq_a, axis=1)
            worst = int(np.argmax(nq))
            ok_idx = [i for i, r in enumerate(results) if not r["controllers"][c]["diverged"]]
            out[c] = {
                "runs": len(results), "diverged": div, "runs_with_domain_exits": exits, "runs_saturated": sat,
                "median_rmse_q": np.median(rq_a, axis=0).tolist(), "worst_rmse_q": rq_a.max(axis=0).tolist(),
                "median_rmse_dq": np.median(rdq_a, axis=0).tolist(), "worst_rmse_dq": rdq_a.max(axis=0).tolist(),
                "median_rmse_q_norm": float(np.median(nq)), "worst_rmse_q_norm": float(nq.max()),
                "median_max_abs_u": np.median(u_a, axis=0).tolist(), "worst_max_abs_u": u_a.max(axis=0).tolist(),
                "worst_run": results[ok_idx[worst]]["key"],
            }
        else:
            out[c] = {"runs": len(results), "diverged": div}
    if "ts_pdc" in controllers and any(b in controllers for b in BASELINES):
        wins = 0
        for r in results:
            t = r["controllers"]["ts_pdc"]
            if t["diverged"]:
                continue
            others = [np.linalg.norm(r["controllers"][b]["rmse_q"]) for b in BASELINES
                      if b in r["controllers"] and not r["controllers"][b]["diverged"]]
            if not others or np.linalg.norm(t["rmse_q"]) <= min(others):
                wins += 1
        out["ts_pdc_best_runs"] = wins
    return out
