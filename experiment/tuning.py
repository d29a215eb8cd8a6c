"""Tuning the baselines on the scenario being reported: a grid, then a local search per joint.

:func:`tune` takes a design, the scenario overrides of the run being reported and a baseline
(``"pd"``: feedforward + PD, ``"computed_torque"``), and returns the gains with the smallest score:
the worst joint's RMSE of q after ``settle_time``, among runs that did not diverge and did not
saturate after ``settle_time`` (otherwise the score is infinite). Stage 1 tries the same (Kp, Kd) on
every joint over a logarithmic grid; stage 2 is a coordinate search on each joint's Kp and Kd with
multiplicative steps 2, √2, 2^¼, keeping a step only when it lowers the score. Every evaluation is a
C harness run through :func:`experiment.cases.run_cases` (the gains change at run time, see
``harness/harness.c``), so the result does not depend on the worker count nor on the executor.
"""
from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

from tsfuzzy.cli import say
from tsfuzzy.progress import group

from .cases import Case, run_cases
from .executor import shared_executor

#: Stage 1 grids (Kp in 1/s², Kd in 1/s for computed torque; N·m/rad and N·m·s/rad for the PD).
GRIDS = {
    "pd": ((250.0, 500.0, 1000.0, 2000.0, 4000.0, 6000.0, 8000.0, 12000.0, 16000.0),
           (5.0, 10.0, 20.0, 30.0, 50.0, 80.0)),
    "computed_torque": ((100.0, 400.0, 900.0, 2500.0, 6400.0, 10000.0, 25000.0),
                        (10.0, 20.0, 40.0, 60.0, 100.0, 160.0, 250.0)),
}
STEPS = (2.0, math.sqrt(2.0), 2.0 ** 0.25)   # stage 2 step factors, coarse to fine
KEYS = {"pd": ("pd_kp", "pd_kd"), "computed_torque": ("ct_kp", "ct_kd")}
MAX_BATCHES = 12                             # stage 2 batches per step size


def score(entry: Mapping) -> float:
    """Worst joint's RMSE q after settling; inf if the run diverged or saturated after settling."""
    late = entry.get("after_settle") or {}
    rq = late.get("rmse_q")
    if entry.get("diverged") or not rq or any(v is None for v in rq) or late.get("saturated_steps"):
        return math.inf
    return float(max(rq))


def _case(controller: str, kp: Sequence[float], kd: Sequence[float], tag: str) -> Case:
    k_p, k_d = KEYS[controller]
    gains = {k_p: [float(v) for v in kp], k_d: [float(v) for v in kd]}
    return Case(f"{controller}:{tag}", f"{controller} Kp {list(kp)} Kd {list(kd)}", {"baselines": gains},
                "tuning", (controller,))


def tune(design: Mapping, controller: str, *, gen_dir, binary, base: Mapping, workers: int = 2,
         label: str = "", scheduler: Any = None) -> dict[str, Any]:
    """The best gains for ``controller`` on the scenario ``base`` (see the module docstring).

    Parameters
    ----------
    design
        The design (design.json as a dict).
    controller
        ``"pd"`` or ``"computed_torque"``.
    gen_dir, binary, base, workers, label, scheduler
        As for :func:`experiment.cases.run_cases`, which runs every evaluation (``scheduler``: the
        local pool by default, or a Dask cluster).

    Returns
    -------
    dict
        ``{"controller", "gains": {<kp key>: [..], <kd key>: [..]}, "score", "entry", "evaluations",
        "grid_best": {...}, "criterion"}``; ``entry`` is the compact harness result of the best run.
    """
    if controller not in GRIDS:
        raise ValueError(f"no tuning grid for {controller!r} (known: {', '.join(GRIDS)})")
    # one pool or client for every batch of the search, and one progress summary for all of them
    with shared_executor(scheduler, workers) as sched, group(f"tuning {controller}{label}", indent="    "):
        return _search(design, controller, gen_dir=gen_dir, binary=binary, base=base, workers=workers, label=label,
                       scheduler=sched)


def _search(design: Mapping, controller: str, *, gen_dir, binary, base: Mapping, workers: int, label: str,
            scheduler: Any) -> dict[str, Any]:
    """The grid and the local search of :func:`tune` (its arguments, ``scheduler`` possibly a client)."""
    n = int(design["n"])
    seen: dict[tuple, dict] = {}

    def evaluate(points: list[tuple[tuple, tuple]], what: str) -> None:
        new = [p for p in dict.fromkeys(points) if p not in seen]
        if not new:
            return
        cases = [_case(controller, kp, kd, f"{len(seen) + i}") for i, (kp, kd) in enumerate(new)]
        res = run_cases(design, cases, gen_dir=gen_dir, binary=binary, base=base, workers=workers,
                        label=f"tuning {controller}{label} ({what})", scheduler=scheduler)
        for p, r in zip(new, res):
            seen[p] = r["controllers"][controller]

    def best() -> tuple[tuple, float]:
        p = min(seen, key=lambda q: (score(seen[q]), q))
        return p, score(seen[p])

    kps, kds = GRIDS[controller]
    evaluate([((kp,) * n, (kd,) * n) for kp in kps for kd in kds], "grid")
    grid_point, grid_score = best()
    point, current = grid_point, grid_score
    if math.isfinite(current):
        for step in STEPS:
            for _ in range(MAX_BATCHES):
                trials = []
                for which in range(2):        # 0: Kp, 1: Kd
                    for j in range(n):
                        for f in (step, 1.0 / step):
                            g = [list(point[0]), list(point[1])]
                            g[which][j] = round(g[which][j] * f, 6)
                            trials.append((tuple(g[0]), tuple(g[1])))
                evaluate(trials, f"step {step:.3g}")
                cand, s = min(((t, score(seen[t])) for t in trials), key=lambda ts: (ts[1], ts[0]))
                if not s < current:
                    break
                point, current = cand, s
    k_p, k_d = KEYS[controller]
    say(f"    tuned {controller}{label}: Kp {list(point[0])}, Kd {list(point[1])}, worst RMSE q after settling "
        f"{current:.3e} rad ({len(seen)} runs)")
    return {"controller": controller, "gains": {k_p: list(point[0]), k_d: list(point[1])}, "score": current,
            "entry": seen[point], "evaluations": len(seen),
            "grid_best": {"gains": {k_p: list(grid_point[0]), k_d: list(grid_point[1])}, "score": grid_score},
            "criterion": "smallest worst-joint RMSE q after settle_time; runs that diverge or saturate after "
                         "settle_time are excluded"}
