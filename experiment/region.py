"""The harness's check of design.json's ``certified_region``: initial errors on its boundary, and outside it.

:func:`region_cases` puts initial tracking errors ``ε₀`` on the boundary ``ε₀ᵀ R ε₀ = 1`` (the ± axes of
every state and fixed-seed random directions) and runs the designed controller from each on the
loop the region certifies (the implemented loop's preset, no disturbance, exact angles, the
feedforward acting in the first period: ``[scenario.sensing].first_command = "feedforward"``, and
under a delay the split form, ``delay_reference = "split"``); then
the same points as the preset runs them (disturbance, encoder, no torque in the first period), the
axis points scaled by :data:`OUTSIDE` (outside the region), and the preset's own initial error.
:func:`region_summary` says, per group, how many runs saturated and whether the certified ones
converged (RMSE q after :data:`SETTLE` s below :data:`CONVERGED` of the largest admitted angle
error, per joint).
"""
from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from .cases import Case

RANDOM = 8           # random boundary directions besides the ± axes
ONSET_RANGE = (1.0, 256.0)  # the scale of an axis point at which saturation first shows is looked for in here
ONSET_STEPS = 8      # bisection rounds (on the log of the scale: a factor 2^(8/2^8) ≈ 1.02 at the end)
SEED = 20261222      # their generator's seed (fixed: the same points on every machine)
OUTSIDE = (2.0, 5.0, 20.0)  # the axis points scaled by these: outside the region
DURATION = 3.0       # s of each run
SETTLE = 2.0         # s: RMSE q after this is the "converged" measure
CONVERGED = 0.01     # ... which must be below this fraction of max_angle_error, per joint


def boundary_points(R) -> list[tuple[str, np.ndarray]]:
    """``[(label, ε₀)]`` on ``ε₀ᵀ R ε₀ = 1``: ± each axis, then :data:`RANDOM` directions of a fixed seed."""
    R = np.asarray(R, float)
    m = R.shape[0]
    dirs = [(f"{'+' if s > 0 else '-'}axis {j + 1}", s * np.eye(m)[j]) for j in range(m) for s in (1.0, -1.0)]
    rng = np.random.default_rng(SEED)
    dirs += [(f"random {r + 1}", rng.standard_normal(m)) for r in range(RANDOM)]
    return [(label, d / np.sqrt(d @ R @ d)) for label, d in dirs]


def region_cases(design: Mapping[str, Any], preset_overrides: Mapping[str, Any]) -> list[Case]:
    """The harness runs of the check (see the module docstring), designed controller only."""
    cr = design["certified_region"]
    certified = _certified(preset_overrides, int(design["n"]))
    as_run = {**dict(preset_overrides), "duration": DURATION, "settle_time": SETTLE}
    pts = boundary_points(cr["R"])
    cases = []
    for label, e0 in pts:
        cases.append(Case(f"boundary {label}", label, {**certified, "initial_error": e0.tolist()}, "boundary",
                          ("ts_pdc",)))
    for label, e0 in pts:
        cases.append(Case(f"as run {label}", label, {**as_run, "initial_error": e0.tolist()}, "as run", ("ts_pdc",)))
    axes = pts[:2 * len(cr["R"])]
    for k in OUTSIDE:
        for label, e0 in axes:
            cases.append(Case(f"outside x{k:g} {label}", f"{k:g} x {label}",
                              {**certified, "initial_error": (k * e0).tolist()}, f"outside x{k:g}", ("ts_pdc",)))
    start = preset_overrides.get("initial_error", (design.get("scenario") or {}).get("initial_error"))
    if start is not None:
        cases.append(Case("preset start", "the preset's initial error", {**certified, "initial_error": start},
                          "preset start", ("ts_pdc",)))
    return cases


def _certified(preset_overrides: Mapping[str, Any], n: int) -> dict:
    """The overrides of the loop the region certifies: no disturbance, exact angles, the warm start."""
    sensing = dict(preset_overrides.get("sensing") or {})
    return {"duration": DURATION, "settle_time": SETTLE, "disturbance_amplitude": [0.0] * n,
            "noise_amplitude": [0.0] * n, "mismatch": {},
            "sensing": {**sensing, "encoder_counts": 0, "noise_q": [0.0] * n, "noise_dq": [0.0] * n,
                        "first_command": "feedforward",
                        **({"delay_reference": "split"} if sensing.get("delay_steps") else {})}}


def saturation_onset(design: Mapping[str, Any], preset_overrides: Mapping[str, Any], run) -> list[dict]:
    """Per ± axis point of R's boundary, the least scale (within :data:`ONSET_RANGE`, to about 2 %) at which
    the certified loop's run saturates: how far the region is from the measured edge. ``run(cases)`` returns
    the compact results (experiment.cases.run_cases); every round runs all the directions at once."""
    cr = design["certified_region"]
    base = _certified(preset_overrides, int(design["n"]))
    axes = boundary_points(cr["R"])[:2 * len(cr["R"])]
    lo = np.full(len(axes), np.log(ONSET_RANGE[0]))
    hi = np.full(len(axes), np.log(ONSET_RANGE[1]))

    def saturates(scales):
        cases = [Case(f"onset {label} x{k:.4g}", label, {**base, "initial_error": (k * e0).tolist()}, "onset",
                      ("ts_pdc",)) for (label, e0), k in zip(axes, scales)]
        return [bool((r["controllers"]["ts_pdc"].get("saturated_steps") or 0) > 0) for r in run(cases)]

    top = saturates(np.exp(hi))
    for _ in range(ONSET_STEPS):
        mid = 0.5 * (lo + hi)
        for j, sat in enumerate(saturates(np.exp(mid))):
            if sat:
                hi[j] = mid[j]
            else:
                lo[j] = mid[j]
    n = int(design["n"])
    return [{"direction": label, "scale": float(np.exp(h)) if t else None,
             "angle_error": (np.exp(h) * e0[:n]).tolist() if t else None} for (label, e0), h, t in zip(axes, hi, top)]


def region_summary(design: Mapping[str, Any], cases, results, preset: str, start) -> dict:
    """experiment.json's ``certified_region``: per group the runs, how many saturated (after saturation
    steps counted from the first row), how many stayed in the domain and how many converged."""
    cr = design["certified_region"]
    R = np.asarray(cr["R"], float)
    tol = CONVERGED * np.asarray(cr["max_angle_error"], float)
    groups: dict[str, dict] = {}
    for case, res in zip(cases, results):
        c = res["controllers"]["ts_pdc"]
        late = (c.get("after_settle") or {}).get("rmse_q")
        ok = bool(not c.get("diverged") and late is not None and all(v <= t for v, t in zip(late, tol)))
        if case.group == "as run":   # with the disturbance the error does not go to zero: not this measure
            ok = None
        g = groups.setdefault(case.group, {"runs": 0, "saturated": 0, "domain_exits": 0, "converged": 0,
                                           "worst_saturated_steps": 0, "worst_late_rmse_q": [0.0] * len(tol)})
        g["runs"] += 1
        g["saturated"] += int((c.get("saturated_steps") or 0) > 0)
        g["domain_exits"] += int((c.get("domain_exits") or 0) > 0)
        g["converged"] = None if ok is None else g["converged"] + int(ok)
        g["worst_saturated_steps"] = max(g["worst_saturated_steps"], int(c.get("saturated_steps") or 0))
        if late is not None:
            g["worst_late_rmse_q"] = [max(a, b) for a, b in zip(g["worst_late_rmse_q"], late)]
        peak = (c.get("after_settle") or {}).get("max_abs_e_q")
        if peak is not None and None not in peak:
            g["worst_late_max_e_q"] = [max(a, b) for a, b in zip(g.get("worst_late_max_e_q", [0.0] * len(tol)), peak)]
    e0 = None if start is None else np.asarray(start, float)
    return {"preset": preset, "groups": groups, "converged_below": tol.tolist(),
            "start": None if e0 is None else {"initial_error": e0.tolist(), "eRe": float(e0 @ R @ e0),
                                             "inside": bool(e0 @ R @ e0 <= 1.0)},
            "cases": [{"key": c.key, "group": c.group, "initial_error": c.overrides["initial_error"],
                       "saturated_steps": r["controllers"]["ts_pdc"].get("saturated_steps"),
                       "after_settle_rmse_q": (r["controllers"]["ts_pdc"].get("after_settle") or {}).get("rmse_q")}
                      for c, r in zip(cases, results)]}
