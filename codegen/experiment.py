"""``python -m codegen.experiment build/<name>/design.json``: the seed's experiment, reproduced and extended.

Runs the C closed-loop harness (:mod:`codegen.harness`) on the model's ``[scenario]`` and around it,
and writes, together and only when everything succeeded (``modelgen.fileio.staged_files``; earlier
outputs stay intact otherwise), into ``build/<name>/``:

* ``REPORT.md``: the design summary, the seed's Tab. 1 (RMSE of q, dq) for the certified design beside
  the seed's published numbers and both baselines, the figures, the H∞ check, the robustness table
  and the Monte Carlo summary;
* the figures of :mod:`codegen.figures` (``path.png``, ``joint_angles.png``, ``angle_errors.png``,
  ``joint_velocities.png``, ``velocity_errors.png``, ``torques.png``, ``memberships.png``,
  ``eigenvalues.png``);
* ``experiment.json``: every number of the tables (schema ``tsfuzzy.experiment/1``).

It never writes ``report.json`` or the trajectory CSVs of the harness stage; its own runs go to
temporary folders.

Stages
------
1. **Scenario** (seed Sec. 5, Tab. 1): the model's ``[scenario]`` (with ``--set`` overrides), every
   controller, trajectories recorded for the figures. Target: the certified design's RMSE of every
   joint angle at most the seed's published value (only for n = 2; the seed's robot parameters are not
   published, so that comparison is against literature, not the same plant) and at most the better
   baseline's under identical conditions.
2. **H∞ check**: zero initial error, the nominal plant, disturbances of several shapes (the scenario's
   own, sinusoids over frequency, the worst direction at the peak frequency of the frozen vertex loops,
   one joint alone, a constant (a step at t = 0: ``disturbance_frequency = 0``, phase π/2), the seeded
   band-limited noise at several bandwidths). Measured ``‖p‖₂ / ‖w‖₂`` with ``p = C_z e*`` (default
   ``C_z = [I 0]``, so ``p = e = x − x_r``, all 2n states), both norms as ``dt Σ_k`` over the recorded
   rows, beside the certified ζ. The theorem is for the continuous-time loop; the harness samples the
   controller (ZOH), so the table also gives the largest frozen-vertex gain continuous and ZOH-sampled.
3. **Robustness**: the plant's payload mass (the last link's ``m<n>``) and the viscous frictions
   (every ``fv<j>`` together) off by ±10, ±20, ±30 %; RMSE per controller.
4. **Monte Carlo**: ``--runs`` runs (default 200) with mass, inertia and friction factors uniform in
   [0.7, 1.3] each, sinusoid amplitudes uniform in [0, 1] N·m and phases in [0, 2π) per joint, noise
   amplitude uniform in [0, 0.5] N·m with a random noise seed; all drawn up front from
   ``numpy.random.default_rng(--seed)``, so the result does not depend on ``--workers``. Median and
   worst case per controller.
5. Figures and ``REPORT.md``.

Every run is a call of the C harness without CSVs (except stage 1), in a process pool of
``--workers`` processes.

Options
-------
--out DIR        where REPORT.md, the figures and experiment.json go (default: the folder of design.json)
--generated DIR  the generated C (default: generated/<name>)
--set KEY=VALUE  override a [scenario] key for every run, VALUE in TOML (repeatable), e.g. --set duration=2
--runs N         Monte Carlo runs (default 200; 0 skips the stage)
--seed S         seed of the Monte Carlo draws (default 0)
--workers W      processes running the harness (default 2)
--docs DIR       also write DIR/<name>_REPORT.md and DIR/<name>_path.png (the committed example, docs/)

Exit codes: 0 success; 2 bad design.json or option (nothing written); 4 the C does not compile or
the harness fails (nothing written).

Python API: :func:`run_experiment` (everything; returns the experiment.json dict),
:func:`monte_carlo_cases` + :func:`run_cases` (any batch of scenario overrides), :func:`vertex_analysis`.
"""
from __future__ import annotations

import concurrent.futures as cf
import copy
import math
import multiprocessing as mp
import re
import shutil
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from modelgen.cli import Parser, merge, run, say
from modelgen.errors import ModelError
from modelgen.fileio import dumps_json, staged_files

from .functions import load_design
from .harness import CONTROLLERS, compile_harness, parse_overrides, read_trajectory, run_harness, scenario_with

SCHEMA = "tsfuzzy.experiment/1"
#: The seed paper's Tab. 1 (its own robot, parameters not printed): literature values, quoted.
SEED_TAB1 = {"rmse_q": [4.6657e-4, 4.8859e-4], "rmse_dq": [0.0176, 0.0361],
             "source": "seed paper, Sec. 5, Tab. 1 (Root Mean Square Errors)"}
ROBUST_FACTORS = (0.7, 0.8, 0.9, 1.1, 1.2, 1.3)
MC_SPREAD = 0.3          # parameter factors uniform in [1 - s, 1 + s]
MC_AMPLITUDE = 1.0       # N m, sinusoid amplitude uniform in [0, this] per joint
MC_NOISE = 0.5           # N m, noise amplitude uniform in [0, this] per joint
BASELINES = ("pd", "computed_torque")


# ----------------------------------------------------------------------------------------------
# linear analysis of the frozen loops


def _pairs(design: Mapping):
    A = np.asarray(design["A_vertices"], float)
    E = np.asarray(design["E_vertices"], float)
    B = np.asarray(design["B"], float)
    D = np.asarray(design["D"], float)
    F = design["gains"]
    for i in range(A.shape[0]):
        for k in range(E.shape[0]):
            yield i, k, A[i], E[k], B, D, np.asarray(F[i][k], float)


def default_cz(nx: int) -> np.ndarray:
    """The default performance output ``C_z = [I_nx 0]`` on ``e* = [e; ė]``: ``p = e``."""
    return np.hstack([np.eye(nx), np.zeros((nx, nx))])


def performance_output(design: Mapping) -> np.ndarray:
    """``C_z`` as a p×4n matrix on ``e* = [e; ė]`` (design.json ``C_z``; None = :func:`default_cz`)."""
    nx = 2 * int(design["n"])
    cz = design.get("C_z")
    if cz is None:
        cz = (design.get("design_options") or {}).get("C_z")
    if cz is None:
        return default_cz(nx)
    cz = np.asarray(cz, float)
    if cz.shape[1] == nx:
        cz = np.hstack([cz, np.zeros_like(cz)])
    return cz


def _is_default_cz(cz: np.ndarray, nx: int) -> bool:
    return cz.shape == (nx, 2 * nx) and np.array_equal(cz, default_cz(nx))


class _Frozen:
    """One frozen loop ``E ẋ = A x + B u + D w``, ``u = −F e``: continuous and ZOH-sampled at dt."""

    def __init__(self, A, E, B, D, F, dt, cz):
        from lmi.sampled import zoh

        nx = A.shape[0]
        self.dt, self.nx = dt, nx
        self.c1, self.c2 = cz[:, :nx], cz[:, nx:]
        self.Acl = np.linalg.solve(E, A - B @ F)
        self.Dc = np.linalg.solve(E, D)
        Ad, Bd = zoh(A, B, E, dt)
        _, self.Dd = zoh(A, D, E, dt)
        self.Phi = Ad - Bd @ F

    def response(self, om: np.ndarray, sampled: bool) -> np.ndarray:
        """``G(jω)`` from w to p, shape (len(om), p, n)."""
        I = np.eye(self.nx)[None]
        if sampled:
            z = np.exp(1j * om * self.dt)[:, None, None]
            G = np.linalg.solve(z * I - self.Phi[None], np.broadcast_to(self.Dd, (len(om),) + self.Dd.shape))
            return (self.c1[None] + (z - 1) / self.dt * self.c2[None]) @ G
        s = 1j * om[:, None, None]
        G = np.linalg.solve(s * I - self.Acl[None], np.broadcast_to(self.Dc, (len(om),) + self.Dc.shape))
        return (self.c1[None] + s * self.c2[None]) @ G

    def peak(self, grid: np.ndarray, sampled: bool) -> tuple[float, float, np.ndarray]:
        """Largest singular value over the grid, refined between the neighbours: (gain, ω, input direction)."""
        g = np.linalg.norm(self.response(grid, sampled), ord=2, axis=(1, 2))
        j = int(np.argmax(g))
        fine = np.linspace(grid[max(j - 1, 0)], grid[min(j + 1, len(grid) - 1)], 41)
        gf = np.linalg.norm(self.response(fine, sampled), ord=2, axis=(1, 2))
        om = float(fine[int(np.argmax(gf))]) if gf.max() >= g[j] else float(grid[j])
        _, s, vh = np.linalg.svd(self.response(np.array([om]), sampled)[0])
        return float(s[0]), om, vh[0].conj()


def _grid(dt: float, points: int) -> np.ndarray:
    return np.logspace(-1, math.log10(math.pi / dt), points)


def vertex_analysis(design: Mapping, dt: float, *, points: int = 400) -> dict:
    """Eigenvalues and disturbance gains of every frozen vertex loop (i, k).

    Continuous: ``E_k ė = (A_i − B F_ik) e + D w``; sampled: the ZOH discretisation at ``dt`` of
    ``E_k ẋ = A_i x + B u + D w`` with ``u = −F_ik e`` and ``w`` held. The gain is the largest singular
    value from ``w`` to ``p = C_z [e; ė]`` over a log frequency grid up to the Nyquist frequency π/dt,
    refined around the peak; the worst pair's input direction is returned too. Vertex pairs combine
    premise extremes that no state may reach at once, so these numbers are pessimistic;
    :func:`path_analysis` freezes the loop at states a run visits instead.
    """
    cz = performance_output(design)
    nx = 2 * int(design["n"])
    grid = _grid(dt, points)
    cont, disc = [], []
    best = {False: (-1.0, None, None, None), True: (-1.0, None, None, None)}
    for i, k, A, E, B, D, F in _pairs(design):
        fr = _Frozen(A, E, B, D, F, dt, cz)
        cont.append(np.linalg.eigvals(fr.Acl))
        disc.append(np.linalg.eigvals(fr.Phi))
        for sampled in (False, True):
            g, om, v = fr.peak(grid, sampled)
            if g > best[sampled][0]:
                best[sampled] = (g, om, [i, k], v)
    cont_a, disc_a = np.concatenate(cont), np.concatenate(disc)
    out = {"dt": dt, "pairs": len(cont), "continuous": cont_a, "sampled": disc_a,
           "slowest_real_part": float(np.max(cont_a.real)), "fastest_real_part": float(np.min(cont_a.real)),
           "largest_sampled_modulus": float(np.max(np.abs(disc_a))),
           "performance_output_default": _is_default_cz(cz, nx)}
    for sampled, tag in ((False, "continuous"), (True, "sampled")):
        g, om, pair, v = best[sampled]
        out.update({f"peak_gain_{tag}": g, f"peak_frequency_{tag}": om, f"peak_pair_{tag}": pair,
                    f"peak_direction_{tag}": v})
    return out


def memberships_at(design: Mapping, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rule weights ``h`` (rows, A rules) and ``v`` (rows, E rules) at states X, clamped to the domain.

    The rule order of DESIGN.md: premise 1 of each matrix is the most significant binary digit, digit 0
    the premise at its minimum, ``w⁰ = (z_max − z)/(z_max − z_min)``. Computed by the independent
    numpy controller (:class:`codegen.reference_np.NumpyController`), the one the tests hold the
    generated C to.
    """
    from .reference_np import NumpyController

    X = np.atleast_2d(np.asarray(X, float))
    ref = NumpyController(dict(design))
    h = np.array([ref._weights(ref._zA, ref.A_prem, x) for x in X])
    v = np.array([ref._weights(ref._zE, ref.E_prem, x) for x in X])
    return h.reshape(len(X), -1), v.reshape(len(X), -1)


def path_analysis(design: Mapping, X: np.ndarray, dt: float, *, samples: int = 100, points: int = 300) -> dict:
    """The frozen blended loop at states X along a run: largest w→p gain, continuous and ZOH-sampled.

    At each of ``samples`` states (evenly spaced rows of X) the memberships freeze the T-S loop
    ``E(v) ė = (A(h) − B F(h, v)) e + D w``; its peak gain over frequency (up to π/dt) is computed as
    in :func:`vertex_analysis`. The worst over the states is returned, with its input direction.
    """
    A = np.asarray(design["A_vertices"], float)
    E = np.asarray(design["E_vertices"], float)
    B = np.asarray(design["B"], float)
    D = np.asarray(design["D"], float)
    F = np.asarray(design["gains"], float)  # (i, k, n, 2n)
    cz = performance_output(design)
    rows = np.unique(np.linspace(0, len(X) - 1, min(samples, len(X))).astype(int))
    h, v = memberships_at(design, X[rows])
    grid = _grid(dt, points)
    best = {False: (-1.0, None, None, None), True: (-1.0, None, None, None)}
    for r in range(len(rows)):
        fr = _Frozen(np.einsum("i,iab->ab", h[r], A), np.einsum("k,kab->ab", v[r], E), B, D,
                     np.einsum("i,k,ikab->ab", h[r], v[r], F), dt, cz)
        for sampled in (False, True):
            g, om, d = fr.peak(grid, sampled)
            if g > best[sampled][0]:
                best[sampled] = (g, om, int(rows[r]), d)
    out = {"samples": len(rows)}
    for sampled, tag in ((False, "continuous"), (True, "sampled")):
        g, om, row, d = best[sampled]
        out.update({f"peak_gain_{tag}": g, f"peak_frequency_{tag}": om, f"peak_row_{tag}": row,
                    f"peak_direction_{tag}": d})
    return out


# ----------------------------------------------------------------------------------------------
# batches of harness runs


@dataclass(frozen=True)
class Case:
    """One harness run: a key, a human label, and [scenario] overrides (on top of the base ones)."""

    key: str
    label: str
    overrides: Mapping[str, Any] = field(default_factory=dict)
    group: str = ""


_W: dict = {}  # the worker's context (set by _init)


def _init(design: Mapping, gen_dir: str, binary: str, base: Mapping, performance: bool) -> None:
    _W.clear()
    _W.update(design=design, gen_dir=gen_dir, binary=binary, base=dict(base), performance=performance)


def _merged(*tables: Mapping) -> dict:
    """A new dict: ``tables`` merged left to right with :func:`modelgen.cli.merge`; none is modified."""
    out: dict = {}
    for t in tables:
        merge(out, copy.deepcopy(dict(t)))
    return out


def _run_case(case: Case) -> dict:
    """Run one case in the worker context; the compact result (no trajectories)."""
    design = _W["design"]
    over = _merged(_W["base"], case.overrides)
    scn = scenario_with(design, over)
    t0 = time.perf_counter()
    tmp = Path(tempfile.mkdtemp(prefix="tsfuzzy-exp-"))
    try:
        need_csv = bool(_W["performance"]) and not _W.get("default_cz", True)
        res = run_harness(design, scn, out_dir=tmp / "run", gen_dir=_W["gen_dir"], binary=_W["binary"],
                          csv=need_csv, compile=False)  # compiled once by run_cases, in the parent
        w = scn.disturbance()
        out = {"key": case.key, "label": case.label, "group": case.group, "overrides": dict(case.overrides),
               "controllers": {}}
        for e in res.report["controllers"]:
            c = e["controller"]
            rows = int(e["steps"])
            d = {k: e.get(k) for k in ("rmse_q", "rmse_dq", "max_abs_u", "domain_exits", "saturated_steps",
                                       "diverged", "diverged_at")}
            if _W["performance"]:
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
              workers: int = 2, performance: bool = False, label: str = "runs") -> list[dict]:
    """Run every case (harness without CSVs), in a pool of ``workers`` processes; results in order.

    The harness is compiled (or found up to date) here, in the calling process, before any worker
    starts; the workers only run ``binary``, so they never race on writing it.
    """
    binary = compile_harness(str(design["name"]), Path(gen_dir), Path(binary))
    perf_default = _is_default_cz(performance_output(design), 2 * int(design["n"])) if performance else True
    args = (dict(design), str(gen_dir), str(binary), dict(base or {}), performance)
    t0 = time.perf_counter()
    results: list[dict | None] = [None] * len(cases)
    last = [t0]

    def progress(done):
        now = time.perf_counter()
        if now - last[0] >= 5.0 or done == len(cases):
            last[0] = now
            el = now - t0
            eta = el / done * (len(cases) - done)
            say(f"    {label}: {done}/{len(cases)} runs, {el:6.1f} s elapsed, ~{eta:5.1f} s to go")

    if workers <= 1 or len(cases) <= 1:
        _init(*args)
        _W["default_cz"] = perf_default
        for i, c in enumerate(cases):
            results[i] = _run_case(c)
            progress(i + 1)
        return results  # type: ignore[return-value]
    ctx = mp.get_context("spawn")
    with cf.ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init_with_cz,
                                initargs=(*args, perf_default)) as ex:
        futs = {ex.submit(_run_case, c): i for i, c in enumerate(cases)}
        for done, fut in enumerate(cf.as_completed(futs), 1):
            results[futs[fut]] = fut.result()
            progress(done)
    return results  # type: ignore[return-value]


def _init_with_cz(design, gen_dir, binary, base, performance, default_cz) -> None:
    _init(design, gen_dir, binary, base, performance)
    _W["default_cz"] = default_cz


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
    cases = [Case("scenario", "the scenario's own disturbance " + _wdesc(scn), {}, "scenario")]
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


def _wdesc(scn) -> str:
    """``w = [0.5 sin(2 t), 0.5 cos(3 t)] N m`` for a Scenario or its ``to_json()`` dict."""
    get = (lambda k: scn[k]) if isinstance(scn, Mapping) else (lambda k: getattr(scn, k))  # noqa: E731
    parts = []
    for a, om, ph in zip(get("disturbance_amplitude"), get("disturbance_frequency"), get("disturbance_phase")):
        fn = "cos" if abs(ph - math.pi / 2) < 1e-12 else "sin"
        sh = "" if fn == "cos" or ph == 0 else f" + {ph:.4g}"
        parts.append(f"{a:g} {fn}({om:g} t{sh})")
    s = "w = [" + ", ".join(parts) + "] N m"
    if any(get("noise_amplitude")):
        s += (f" + band-limited noise |w_j| <= {list(get('noise_amplitude'))} N m up to "
              f"{get('noise_bandwidth'):g} Hz (seed {get('noise_seed')})")
    return s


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


# ----------------------------------------------------------------------------------------------
# the experiment


def _tab1(entries: Mapping[str, Mapping], n: int) -> dict:
    """The headline numbers and the target's verdict."""
    ts = entries["ts_pdc"]
    base = {c: entries[c] for c in BASELINES if c in entries and not entries[c]["diverged"]}
    out: dict[str, Any] = {"controllers": {c: {k: e[k] for k in ("rmse_q", "rmse_dq", "max_abs_u",
                                                                   "saturated_steps", "domain_exits", "diverged")}
                                           for c, e in entries.items()}}
    if n == 2:
        out["seed"] = SEED_TAB1
    if ts["diverged"] or ts["rmse_q"] is None:
        out.update(target_met=False, reason="the certified design's loop diverged")
        return out
    q = np.asarray(ts["rmse_q"])
    reasons = []
    if n == 2:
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


def _entries(report: Mapping) -> dict:
    return {e["controller"]: e for e in report["controllers"]}


def run_experiment(design_path: str | Path, *, out_dir: str | Path | None = None, gen_dir: str | Path | None = None,
                   overrides: Mapping | None = None, runs: int = 200, seed: int = 0, workers: int = 2,
                   set_args: Sequence[str] = (), docs_dir: str | Path | None = None) -> dict:
    """Every stage of the module docstring; writes REPORT.md, the figures and experiment.json."""
    from . import figures

    t_all = time.perf_counter()
    design_path = Path(design_path)
    design = load_design(design_path)
    for key in ("premises", "E_vertices", "A_vertices", "B", "D", "gains", "alpha", "zeta"):
        if key not in design:
            raise ModelError(f"missing key {key!r} (a design.json from the lmi stage is needed)", where=str(design_path))
    name = str(design["name"])
    n = int(design["n"])
    out_dir = Path(out_dir) if out_dir else design_path.parent
    gen_dir = Path(gen_dir or f"generated/{name}")
    overrides = dict(overrides or {})
    scn = scenario_with(design, overrides)  # validates the overrides before anything runs
    if runs < 0:
        raise ModelError(f"must be >= 0, got {runs}", where="command line: --runs")
    if workers < 1:
        raise ModelError(f"must be >= 1, got {workers}", where="command line: --workers")
    if seed < 0:
        raise ModelError(f"must be >= 0, got {seed}", where="command line: --seed")
    timings: dict[str, float] = {}
    say(f"experiment: {name} (n = {n}), {scn.duration:g} s at dt = {scn.dt * 1e3:g} ms, {workers} worker(s)")

    t0 = time.perf_counter()
    binary = compile_harness(name, gen_dir, out_dir / "harness")
    timings["compile"] = time.perf_counter() - t0

    with tempfile.TemporaryDirectory(prefix="tsfuzzy-exp-nominal-") as tmp:
        # 1. the scenario, with trajectories
        t0 = time.perf_counter()
        nom = run_harness(design, scn, out_dir=Path(tmp) / "nominal", gen_dir=gen_dir, binary=binary, csv=True,
                          compile=False)
        trajs = {c: read_trajectory(Path(tmp) / "nominal" / f"trajectory_{c}.csv") for c in CONTROLLERS}
        timings["scenario"] = time.perf_counter() - t0
        entries = _entries(nom.report)
        tab1 = _tab1(entries, n)
        tab1["matches_report_json"] = _compare_report(design_path.parent / "report.json", nom.report)
        say(f"  scenario         {timings['scenario']:6.2f} s  ts_pdc rmse q = "
            + " ".join(f"{v:.3e}" for v in entries["ts_pdc"]["rmse_q"] or [])
            + f" rad; target {'met' if tab1['target_met'] else 'MISSED'}")

        # 2. H-infinity check
        t0 = time.perf_counter()
        va = vertex_analysis(design, scn.dt)
        pa = path_analysis(design, trajs["ts_pdc"]["x"], scn.dt)
        timings["frozen_loop_analysis"] = time.perf_counter() - t0
        hbase = {"initial_error": 0.0, "mismatch": {}}
        hcases = hinf_cases(design, scenario_with(design, _merged(overrides, hbase)), va, pa)
        t0 = time.perf_counter()
        hres = run_cases(design, hcases, gen_dir=gen_dir, binary=binary, base=_merged(overrides, hbase),
                         workers=workers, performance=True, label="H-infinity")
        timings["hinf"] = time.perf_counter() - t0
        zeta = float(design["zeta"])
        worst = max((r["controllers"]["ts_pdc"]["ratio"] or 0.0) for r in hres)
        say(f"  H-infinity       {timings['hinf']:6.2f} s  {len(hcases)} disturbances, largest ratio "
            f"{worst:.4g} vs zeta = {zeta:.4g} ({'ok' if worst <= zeta else 'EXCEEDED'})")

        # 3. robustness
        t0 = time.perf_counter()
        rcases = robustness_cases(design)
        rres = run_cases(design, rcases, gen_dir=gen_dir, binary=binary, base=overrides, workers=workers,
                         label="robustness")
        timings["robustness"] = time.perf_counter() - t0
        say(f"  robustness       {timings['robustness']:6.2f} s  {len(rcases)} plants")

        # 4. Monte Carlo
        mres, msum = [], {}
        if runs:
            t0 = time.perf_counter()
            mcases = monte_carlo_cases(design, runs, seed)
            mres = run_cases(design, mcases, gen_dir=gen_dir, binary=binary, base=overrides, workers=workers,
                             label="Monte Carlo")
            timings["monte_carlo"] = time.perf_counter() - t0
            msum = summarize_mc(mres, list(CONTROLLERS))
            say(f"  Monte Carlo      {timings['monte_carlo']:6.2f} s  {runs} runs "
                f"({timings['monte_carlo'] / runs * 1e3:.0f} ms/run with {workers} worker(s))")

        # 5. figures and the report
        with staged_files(out_dir, last="REPORT.md") as stage:  # the make target moves last
            t0 = time.perf_counter()
            eig = {"continuous": va["continuous"], "sampled": va["sampled"], "dt": scn.dt, "pairs": va["pairs"],
                   "radius": (design.get("design_options") or {}).get("zoh_radius"),
                   "rho_max": (design.get("sampled") or {}).get("rho_max")}
            figs = figures.make_all(design, trajs, stage, eig=eig, scenario=nom.report["scenario"])
            timings["figures"] = time.perf_counter() - t0
            say(f"  figures          {timings['figures']:6.2f} s  {len(figs)} PNG")
            timings["total"] = time.perf_counter() - t_all
            exp = {
                "schema": SCHEMA, "name": name, "model_sha256": design.get("model_sha256"),
                "design_file": str(design_path), "overrides": overrides, "set": list(set_args),
                "scenario": nom.report["scenario"], "plant_params": nom.report["plant_params"],
                "tab1": tab1,
                "hinf": {"zeta": zeta, "alpha": float(design["alpha"]),
                         "performance_output": "p = e = x - x_r (C_z = [I 0])" if va["performance_output_default"]
                         else "p = C_z [e; de/dt] (design.json C_z; de/dt by finite differences)",
                         "norms": "||v||_2 = sqrt(dt * sum_k |v_k|^2) over the recorded rows k = 0..steps-1",
                         "base": hbase, "largest_ratio": worst, "holds": bool(worst <= zeta),
                         "frozen_vertex": {k: va[k] for k in ("peak_gain_continuous", "peak_frequency_continuous",
                                                              "peak_pair_continuous", "peak_gain_sampled",
                                                              "peak_frequency_sampled", "peak_pair_sampled")},
                         "frozen_path": pa,
                         "cases": hres},
                "eigenvalues": {k: va[k] for k in ("dt", "pairs", "slowest_real_part", "fastest_real_part",
                                                   "largest_sampled_modulus")},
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
                "timings": timings, "workers": workers,
            }
            (stage / "experiment.json").write_text(dumps_json(_jsonable(exp)), encoding="utf-8")
            (stage / "REPORT.md").write_text(render_report(design, exp), encoding="utf-8")
    say(f"  wrote {out_dir}/REPORT.md, experiment.json, {len(figs)} figures  ({timings['total']:.1f} s in all)")
    if docs_dir is not None:
        written = export_docs(out_dir, docs_dir, name)
        say(f"  wrote {', '.join(str(p) for p in written)}")
    return exp


def export_docs(out_dir: str | Path, docs_dir: str | Path, name: str) -> list[Path]:
    """The committed example: ``<docs>/<name>_REPORT.md`` and ``<docs>/<name>_path.png`` (the headline
    figure). The other figures stay in ``build/<name>/``; their links in the copy say so."""
    from .figures import FIGURES

    out_dir, docs_dir = Path(out_dir), Path(docs_dir)
    text = (out_dir / "REPORT.md").read_text(encoding="utf-8")
    head = FIGURES["path"]
    for key, fname in FIGURES.items():
        if fname == head:
            text = text.replace(f"]({fname})", f"]({name}_{fname})")
        else:
            text = text.replace(f"![{key}]({fname})", f"*(`build/{name}/{fname}` after `make pipeline`)*")
    with staged_files(docs_dir, last=f"{name}_REPORT.md") as stage:
        (stage / f"{name}_REPORT.md").write_text(text, encoding="utf-8")
        shutil.copyfile(out_dir / head, stage / f"{name}_{head}")
    return [docs_dir / f"{name}_REPORT.md", docs_dir / f"{name}_{head}"]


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


# ----------------------------------------------------------------------------------------------
# REPORT.md


def _e(v, d=3) -> str:
    if v is None:
        return "—"
    if isinstance(v, float) and not math.isfinite(v):
        return "∞"
    return f"{v:.{d}e}"


def _row(cells) -> str:
    return "| " + " | ".join(str(c).replace("|", "\\|") for c in cells) + " |"


def _label(c: str) -> str:
    return {"ts_pdc": "certified T-S PDC", "pd": "feedforward + PD", "computed_torque": "computed torque"}.get(c, c)


def render_report(design: Mapping, exp: Mapping) -> str:
    """REPORT.md from the experiment dict (relative links to the figures beside it)."""
    from .figures import CAPTIONS

    n = int(design["n"])
    name = exp["name"]
    sc = exp["scenario"]
    t1 = exp["tab1"]
    cs = list(t1["controllers"])
    L = []
    L.append(f"# {name}: the seed's experiment, reproduced and extended")
    L.append("")
    L.append(f"Generated by `python -m codegen.experiment {exp['design_file']}`"
             + (f" {' '.join('--set ' + s for s in exp['set'])}" if exp["set"] else "")
             + f" (model sha256 `{str(exp.get('model_sha256'))[:12]}…`). Every run is the generated C "
             "(`generated/" + name + "/`) in the C closed-loop harness (`codegen/harness.c`).")
    L.append("")
    L.append(_scenario_text(sc, exp, n))
    L.append("")
    # ---- Tab. 1
    L.append("## Tab. 1: tracking RMSE, certified design vs the seed and both baselines")
    L.append("")
    head = ["", *(_label(c) for c in cs)]
    if "seed" in t1:
        head.insert(1, "seed paper Tab. 1 †")
    L.append(_row(head))
    L.append(_row(["---"] * len(head)))
    for kind, unit, sym in (("rmse_q", "rad", "q"), ("rmse_dq", "rad/s", "dq")):
        for j in range(n):
            row = [f"RMSE {sym}{j + 1} [{unit}]"]
            if "seed" in t1:
                row.append(_e(t1["seed"][kind][j], 4))
            for c in cs:
                v = t1["controllers"][c][kind]
                row.append("diverged" if v is None else _e(v[j]))
            L.append(_row(row))
    for j in range(n):
        row = [f"max abs u{j + 1} [N m]"] + (["not printed"] if "seed" in t1 else []) + \
              [f"{t1['controllers'][c]['max_abs_u'][j]:.3f}" for c in cs]
        L.append(_row(row))
    row = ["saturated steps / domain exits"] + (["—"] if "seed" in t1 else []) + \
          [f"{t1['controllers'][c]['saturated_steps']} / {t1['controllers'][c]['domain_exits']}" for c in cs]
    L.append(_row(row))
    L.append("")
    if "seed" in t1:
        L.append("† Literature values quoted from the seed paper (its Sec. 5, Tab. 1). The seed cites its robot "
                 "parameters from a reference it does not reproduce and prints neither its disturbance nor its "
                 "torque limit, so that column is a different plant under unknown conditions; the three columns "
                 "on the right are the same plant, disturbance, torque limit, sample period and initial state.")
        L.append("")
    ok = t1["target_met"]
    verdict = ("**Target met**" if ok else "**Target missed**")
    parts = []
    if "vs_seed" in t1:
        parts.append("RMSE q / seed = " + ", ".join(f"{r:.3g}" for r in t1["vs_seed"]))
    if "better_baseline" in t1:
        parts.append(f"RMSE q / better baseline ({_label(t1['better_baseline'])}) = "
                     + ", ".join(f"{r:.3g}" for r in t1["vs_better_baseline"]))
    L.append(f"{verdict} (RMSE q of every joint at most the seed's and at most the better baseline's): "
             + "; ".join(parts) + "." + (f" Reason: {t1['reason']}." if t1.get("reason") else ""))
    L.append(f"Max torque of the certified design: "
             + ", ".join(f"{v:.3f}" for v in t1["controllers"]["ts_pdc"]["max_abs_u"])
             + f" N m (limit {sc['torque_limit']} N m). Cross-check: {t1['matches_report_json']}.")
    L.append("")
    # ---- figures
    L.append("## Figures")
    L.append("")
    for key, fname in exp["figures"].items():
        L.append(f"**{CAPTIONS.get(key, key)}** — `{fname}`")
        L.append("")
        L.append(f"![{key}]({fname})")
        L.append("")
    # ---- H-infinity
    h = exp["hinf"]
    fv = h["frozen_vertex"]
    L.append("## H∞ check: measured ‖p‖₂/‖w‖₂ beside the certified ζ")
    L.append("")
    fp = h["frozen_path"]
    L.append(f"Zero initial error, nominal plant, the scenario's path, {sc['duration']:g} s at dt = "
             f"{sc['dt'] * 1e3:g} ms; {h['performance_output']}; {h['norms']}. Certified: ζ = {h['zeta']:.5g} "
             f"(α = {h['alpha']:g}).")
    L.append("")
    L.append("For scale, the largest w → p gain over frequency (up to the Nyquist frequency) of frozen loops:")
    L.append("")
    L.append(_row(["frozen loop", "continuous time", "ZOH-sampled at dt"]))
    L.append(_row(["---"] * 3))
    L.append(_row([f"worst of the {exp['eigenvalues']['pairs']} vertex pairs (i, k)",
                   f"{fv['peak_gain_continuous']:.4g} at {fv['peak_frequency_continuous']:.4g} rad/s, pair "
                   f"{tuple(fv['peak_pair_continuous'])}",
                   f"{fv['peak_gain_sampled']:.4g} at {fv['peak_frequency_sampled']:.4g} rad/s, pair "
                   f"{tuple(fv['peak_pair_sampled'])}"]))
    L.append(_row([f"worst of {fp['samples']} states along the certified design's run (blended memberships)",
                   f"{fp['peak_gain_continuous']:.4g} at {fp['peak_frequency_continuous']:.4g} rad/s",
                   f"{fp['peak_gain_sampled']:.4g} at {fp['peak_frequency_sampled']:.4g} rad/s"]))
    L.append("")
    L.append("The worst-direction cases below use the sampled path peak's frequency and input direction.")
    L.append("")
    L.append(_row(["disturbance", "‖w‖₂", "‖p‖₂ T-S", "ratio T-S", "ratio / ζ", "ratio PD", "ratio CT", "sat. T-S"]))
    L.append(_row(["---"] * 8))
    for r in h["cases"]:
        t = r["controllers"]["ts_pdc"]
        pd = r["controllers"].get("pd", {})
        ct = r["controllers"].get("computed_torque", {})
        L.append(_row([r["label"], f"{t['w_l2']:.4g}", _e(t["p_l2"]), _e(t["ratio"]),
                       f"{t['ratio'] / h['zeta']:.3g}" if t["ratio"] is not None else "—",
                       _e(pd.get("ratio")), _e(ct.get("ratio")), t.get("saturated_steps", 0)]))
    L.append("")
    L.append(f"Largest measured ratio of the certified design: {h['largest_ratio']:.4g} "
             f"{'≤' if h['holds'] else '>'} ζ = {h['zeta']:.4g} "
             f"({'holds' if h['holds'] else 'EXCEEDED'}). Theorem 1 bounds the L2 gain of the "
             "continuous-time T-S loop inside the domain"
             + (" and, with [design].sampled_hinf, of every ZOH-sampled frozen vertex loop"
                if (design.get("sampled") or {}).get("hinf_designed") else "")
             + "; the harness runs the controller sampled with a "
             "zero-order hold, integrates the plant with RK4 and measures the norms as sums over the samples, "
             "so this table is evidence for the implemented loop, not a proof. "
             + ("ζ is an upper bound over all disturbances and all membership histories at once, so a ratio "
                "below it, even well below, is expected. " if h["holds"] else
                "A ratio above ζ means the sampled implementation does not have the certified continuous-time "
                "L2 gain for that disturbance. ")
             + "The baselines have no certified bound (their ratios are for comparison).")
    if fv["peak_gain_sampled"] > h["zeta"] or fp["peak_gain_sampled"] > h["zeta"]:
        L.append("")
        txt = ("**Sampling caveat.** The ZOH-sampled frozen loop has a gain above ζ "
               f"(vertex pair {tuple(fv['peak_pair_sampled'])}: {fv['peak_gain_sampled']:.3g} at "
               f"{fv['peak_frequency_sampled']:.4g} rad/s), from a lightly damped mode that exists only because "
               "the controller is sampled (the continuous-time frozen gains stay at "
               f"{max(fv['peak_gain_continuous'], fp['peak_gain_continuous']):.3g}"
               f"{' < ζ' if max(fv['peak_gain_continuous'], fp['peak_gain_continuous']) < h['zeta'] else ''}). "
               "So the certified ζ does not carry over to the sampled loop at every membership state. ")
        if fp["peak_gain_sampled"] <= h["zeta"]:
            txt += ("That corner combines premise extremes this run does not visit: along it the sampled frozen gain "
                    f"is at most {fp['peak_gain_sampled']:.3g} ≤ ζ")
        else:
            txt += ("This run visits such states: along it the sampled frozen gain reaches "
                    f"{fp['peak_gain_sampled']:.3g} at {fp['peak_frequency_sampled']:.4g} rad/s")
        txt += (", and " + ("every measured ratio, including the Nyquist-frequency and vertex-direction cases, "
                            "stays below ζ. " if h["holds"] else
                            f"the largest measured ratio is {h['largest_ratio']:.3g} > ζ. ")
                + "A smaller dt, or [design].sampled_hinf = true (the same ζ then bounds every sampled frozen "
                  "vertex loop), is what would address it.")
        L.append(txt)
    L.append("")
    # ---- robustness
    R = exp["robustness"]
    L.append("## Robustness: plant parameters off (controller unchanged)")
    L.append("")
    L.append(f"The scenario as in Tab. 1 with the plant's parameters multiplied by the factor; RMSE q per joint [rad].")
    L.append("")
    head = ["plant"] + [f"{_label(c)} q{j + 1}" for c in cs for j in range(n)] + ["max abs u T-S [N m]"]
    L.append(_row(head))
    L.append(_row(["---"] * len(head)))
    for r in R["cases"]:
        row = [r["label"]]
        for c in cs:
            e = r["controllers"][c]
            row += ["diverged"] * n if e["diverged"] else [_e(v) for v in e["rmse_q"]]
        row.append(", ".join(f"{v:.2f}" for v in r["controllers"]["ts_pdc"]["max_abs_u"]))
        L.append(_row(row))
    L.append("")
    # ---- Monte Carlo
    M = exp["monte_carlo"]
    if M["runs"]:
        s = M["summary"]
        d = M["draws"]
        L.append(f"## Monte Carlo: {M['runs']} runs, seed {M['seed']}")
        L.append("")
        L.append(f"Per run, independently: plant factors on {', '.join(M['params'])} uniform in "
                 f"[{d['factor'][0]:g}, {d['factor'][1]:g}]; sinusoid amplitude per joint uniform in "
                 f"[0, {d['disturbance_amplitude'][1]:g}] N m at the scenario's frequencies with phase uniform in "
                 f"[0, 2π); band-limited noise amplitude per joint uniform in [0, {d['noise_amplitude'][1]:g}] N m "
                 f"with a random noise seed; the scenario's path, torque limit and initial error. "
                 f"Drawn from numpy's default_rng({M['seed']}), so the runs are reproducible.")
        L.append("")
        head = ["controller"] + [f"median q{j + 1}" for j in range(n)] + [f"worst q{j + 1}" for j in range(n)] + \
               ["median dq (norm)", "worst max abs u [N m]", "diverged", "runs with domain exits / saturation"]
        L.append(_row(head))
        L.append(_row(["---"] * len(head)))
        for c in cs:
            e = s[c]
            if "median_rmse_q" not in e:
                L.append(_row([_label(c)] + ["—"] * (len(head) - 3) + [e["diverged"], "—"]))
                continue
            L.append(_row([_label(c)] + [_e(v) for v in e["median_rmse_q"]] + [_e(v) for v in e["worst_rmse_q"]]
                          + [_e(float(np.linalg.norm(e["median_rmse_dq"])))]
                          + [", ".join(f"{v:.2f}" for v in e["worst_max_abs_u"])]
                          + [e["diverged"], f"{e['runs_with_domain_exits']} / {e['runs_saturated']}"]))
        L.append("")
        if "ts_pdc_best_runs" in s:
            L.append(f"The certified design has the smallest ‖RMSE q‖ of the three controllers in "
                     f"{s['ts_pdc_best_runs']} of {M['runs']} runs. RMSE in rad; worst = the largest over the runs.")
            L.append("")
    # ---- design summary
    L.append("## Design summary")
    L.append("")
    L.extend(_design_summary(design))
    L.append("")
    # ---- timings
    tm = exp["timings"]
    L.append("## Run times")
    L.append("")
    L.append(", ".join(f"{k.replace('_', ' ')} {v:.2f} s" for k, v in tm.items())
             + f" ({exp['workers']} worker process(es)).")
    L.append("")
    return "\n".join(L)


def _scenario_text(sc: Mapping, exp: Mapping, n: int) -> str:
    mism = sc.get("mismatch") or {}
    return (f"**Scenario** (the model file's `[scenario]`{', with ' + ', '.join(exp['set']) if exp['set'] else ''}): "
            f"{sc['duration']:g} s at dt = {sc['dt'] * 1e3:g} ms (zero-order hold, {sc['substeps']} RK4 substep(s) "
            f"of the plant), initial error {sc['initial_error']}, torque limit ±{sc['torque_limit']} N m, "
            f"disturbance {_wdesc(sc)}, plant "
            + ("equal to the model" if not mism else f"mismatch {mism}") + ".")


def _design_summary(design: Mapping) -> list[str]:
    L = []
    rules = design.get("rules", {})
    L.append(_row(["premise", "matrix", "expression", "certified min", "certified max", "method"]))
    L.append(_row(["---"] * 6))
    for p in design["premises"]:
        L.append(_row([p["name"], p.get("matrix", ""), f"`{p['expr']}`", f"{p['min']:.6g}", f"{p['max']:.6g}",
                       p.get("method", "")]))
    L.append("")
    na, ne = rules.get("A"), rules.get("E")
    L.append(f"- Rules: descriptor form {na} (A) × {ne} (E) = {na * ne if na and ne else '?'} vertex pairs; "
             f"standard form ẋ = E⁻¹A x: {rules.get('standard_form', '?')} rules "
             f"({rules.get('standard_form_premises', '?')} premises).")
    cert = design.get("certificate", {})
    lyap = cert.get("lyapunov", {})
    L.append(f"- Theorem 1 variant `{design.get('variant')}`, mode `{design.get('mode', '')}`: α = {design['alpha']:g}, "
             f"ζ = {float(design['zeta']):.6g} (proven for the true channel: "
             f"{cert.get('zeta_proven_true_channel', float('nan')):.6g}).")
    L.append(f"- Certificate (independent of the solver): holds = {cert.get('holds')}; worst margin "
             f"{cert.get('worst_margin', float('nan')):.3g} at pair {tuple(cert.get('worst_pair') or ())}, "
             f"LMI worst max eig {cert.get('lmi_worst_max_eig', float('nan')):.3g}; P1 min eig "
             f"{lyap.get('P1_min_eig', float('nan')):.3g}, E*P⁻¹ min eig {lyap.get('EP_min_eig', float('nan')):.3g}, "
             f"cond P {lyap.get('P_condition', float('nan')):.3g}.")
    smp = design.get("sampled", {})
    if smp:
        L.append(f"- Sampled-loop check at dt = {smp.get('dt', 0) * 1e3:g} ms: largest ZOH vertex eigenvalue modulus "
                 f"{smp.get('worst_modulus', float('nan')):.4f} ≤ ρ_max = {smp.get('rho_max')} "
                 f"(passes: {smp.get('passes')}); slowest continuous mode Re s = "
                 f"{smp.get('worst_continuous_real_part', float('nan')):.4g}; static disturbance gain "
                 f"{smp.get('static_disturbance_gain', float('nan')):.3g} rad per N m.")
    sol = design.get("solver", {})
    L.append(f"- Solver: {sol.get('name')} ({sol.get('status')}), {sol.get('time', float('nan')):.3f} s "
             f"(solver {sol.get('solver_time', float('nan')):.3f} s, {sol.get('iterations', '?')} iterations); "
             f"size {design.get('size', {})}; largest gain norm {design.get('gain_norm_max', float('nan')):.4g}.")
    opts = design.get("design_options") or {}
    if opts:
        keep = {k: opts[k] for k in ("shaping", "zoh_radius", "zoh_rho_max", "gain_structure", "zeta") if k in opts}
        L.append(f"- Design options: {keep}.")
    return L


# ----------------------------------------------------------------------------------------------
# command line



def main(argv: Sequence[str]) -> int:
    ap = Parser(prog="python -m codegen.experiment", description=__doc__.split("\n")[0])
    ap.add_argument("design", help="build/<name>/design.json")
    ap.add_argument("--out", help="output folder (default: the folder of design.json)")
    ap.add_argument("--generated", help="generated C folder (default: generated/<name>)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a [scenario] key")
    ap.add_argument("--runs", type=int, default=200, help="Monte Carlo runs (0 = skip)")
    ap.add_argument("--seed", type=int, default=0, help="Monte Carlo seed")
    ap.add_argument("--workers", type=int, default=2, help="harness processes")
    ap.add_argument("--docs", help="also copy REPORT.md and the path figure to DIR/<name>_REPORT.md, <name>_path.png")
    args = ap.parse_args(argv)
    run_experiment(args.design, out_dir=args.out, gen_dir=args.generated, overrides=parse_overrides(args.set),
                   runs=args.runs, seed=args.seed, workers=args.workers, set_args=args.set, docs_dir=args.docs)
    return 0


if __name__ == "__main__":
    sys.exit(run(main))
