"""Tuning the baselines: a grid, then a local search per joint, on one scenario or over a set.

:func:`tune` takes a design, the scenario overrides of the run being reported and a baseline
(``"pd"``: feedforward + PD, ``"computed_torque"``, ``"pid"``: feedforward + PID, ``"ct_pid"``: computed
torque with integral action), and returns the gains with the smallest score: the worst joint's RMSE
of q after ``settle_time``, among runs that did not diverge and did not saturate after
``settle_time`` (otherwise the score is infinite). With ``members`` (scenario overrides, e.g. a
fixed sample of the set of ``[uncertainty]``) one evaluation runs every member and scores the worst
of them. Stage 1 tries the same gains on every joint over a logarithmic grid; stage 2 is a
coordinate search on each joint's gains with multiplicative steps 2, √2, 2^¼, keeping a step only
when it lowers the score, until the steps stop helping or the ``budget`` of evaluations is spent.
Every evaluation is a C harness run through :func:`experiment.cases.run_cases` (the gains change at
run time, see ``harness/harness.c``), so the result does not depend on the worker count nor on the
executor.
"""
from __future__ import annotations

import itertools
import math
from typing import Any, Mapping, Sequence

from tsfuzzy.cli import say
from tsfuzzy.progress import group

from .cases import Case, run_cases
from .executor import shared_executor

#: Stage 1 grids (Kp in 1/s², Kd in 1/s, Ki in 1/s³ for computed torque; N·m/rad, N·m·s/rad and
#: N·m/(rad·s) for the PD and PID).
GRIDS = {
    "pd": ((250.0, 500.0, 1000.0, 2000.0, 4000.0, 6000.0, 8000.0, 12000.0, 16000.0),
           (5.0, 10.0, 20.0, 30.0, 50.0, 80.0)),
    "computed_torque": ((100.0, 400.0, 900.0, 2500.0, 6400.0, 10000.0, 25000.0),
                        (10.0, 20.0, 40.0, 60.0, 100.0, 160.0, 250.0)),
}
#: The grids of the set tuning: the same number of points (36) for every baseline, so that an equal
#: evaluation budget is an equal search.
SET_GRIDS = {
    "pd": ((500.0, 1000.0, 2000.0, 4000.0, 8000.0, 16000.0), (10.0, 20.0, 30.0, 50.0, 80.0, 130.0)),
    "computed_torque": ((400.0, 900.0, 2500.0, 6400.0, 16000.0, 40000.0), (20.0, 40.0, 60.0, 100.0, 160.0, 250.0)),
    "pid": ((300.0, 1000.0, 3000.0, 8000.0), (10.0, 30.0, 80.0), (1e3, 1e4, 1e5)),
    "ct_pid": ((900.0, 2500.0, 6400.0, 16000.0), (40.0, 100.0, 250.0), (1e4, 1e5, 1e6)),
}
STEPS = (2.0, math.sqrt(2.0), 2.0 ** 0.25)   # stage 2 step factors, coarse to fine
KEYS = {"pd": ("pd_kp", "pd_kd"), "computed_torque": ("ct_kp", "ct_kd"),
        "pid": ("pid_kp", "pid_kd", "pid_ki"), "ct_pid": ("ctpid_kp", "ctpid_kd", "ctpid_ki")}
MAX_BATCHES = 12                             # stage 2 batches per step size
SET_BUDGET = 96                              # gain evaluations per baseline in the set tuning


def score(entry: Mapping) -> float:
    """Worst joint's RMSE q after settling; inf if the run diverged or saturated after settling."""
    late = entry.get("after_settle") or {}
    rq = late.get("rmse_q")
    if entry.get("diverged") or not rq or any(v is None for v in rq) or late.get("saturated_steps"):
        return math.inf
    return float(max(rq))


def _gains(controller: str, point: Sequence[Sequence[float]]) -> dict:
    return {k: [float(v) for v in g] for k, g in zip(KEYS[controller], point)}


def _case(controller: str, point: Sequence[Sequence[float]], tag: str, member: Mapping | None = None) -> Case:
    gains = _gains(controller, point)
    return Case(f"{controller}:{tag}", f"{controller} {gains}", {**(member or {}), "baselines": gains},
                "tuning", (controller,))


def tune(design: Mapping, controller: str, *, gen_dir, binary, base: Mapping, workers: int = 2,
         label: str = "", scheduler: Any = None, members: Sequence[Mapping] | None = None,
         budget: int | None = None) -> dict[str, Any]:
    """The best gains for ``controller`` on the scenario ``base`` (see the module docstring).

    Parameters
    ----------
    design
        The design (design.json as a dict).
    controller
        ``"pd"``, ``"computed_torque"``, ``"pid"`` or ``"ct_pid"``.
    gen_dir, binary, base, workers, label, scheduler
        As for :func:`experiment.cases.run_cases`, which runs every evaluation (``scheduler``: the
        local pool by default, or a Dask cluster).
    members : sequence of mapping or None
        Scenario overrides laid over ``base``, one run each per evaluation; the score is the worst
        member's (None: ``base`` alone). With members the grid is :data:`SET_GRIDS`' (the same size for
        every baseline), else :data:`GRIDS`' (two-gain baselines only).
    budget : int or None
        The most gain evaluations (grid included); None: until the steps stop helping.

    Returns
    -------
    dict
        ``{"controller", "gains": {<kp key>: [..], <kd key>: [..], (<ki key>: [..])}, "score", "entry",
        "evaluations", "runs", "grid_best": {...}, "criterion"}``; ``entry`` is the compact harness result of
        the best point's worst member.
    """
    grids = SET_GRIDS if members is not None else GRIDS
    if controller not in grids:
        raise ValueError(f"no tuning grid for {controller!r} (known: {', '.join(grids)})")
    # one pool or client for every batch of the search, and one progress summary for all of them
    with shared_executor(scheduler, workers) as sched, group(f"tuning {controller}{label}", indent="    "):
        return _search(design, controller, grids[controller], gen_dir=gen_dir, binary=binary, base=base,
                       workers=workers, label=label, scheduler=sched, members=members, budget=budget)


def _search(design: Mapping, controller: str, grid: Sequence[Sequence[float]], *, gen_dir, binary, base: Mapping,
            workers: int, label: str, scheduler: Any, members: Sequence[Mapping] | None,
            budget: int | None) -> dict[str, Any]:
    """The grid and the local search of :func:`tune` (its arguments, ``scheduler`` possibly a client)."""
    n = int(design["n"])
    seen: dict[tuple, tuple[float, dict]] = {}
    group_of = list(members) if members is not None else [None]
    runs = [0]

    def evaluate(points: list[tuple], what: str) -> None:
        new = [p for p in dict.fromkeys(points) if p not in seen]
        if budget is not None:
            new = new[:max(budget - len(seen), 0)]
        if not new:
            return
        cases = [_case(controller, p, f"{len(seen) + i}:{m}", member)
                 for i, p in enumerate(new) for m, member in enumerate(group_of)]
        res = run_cases(design, cases, gen_dir=gen_dir, binary=binary, base=base, workers=workers,
                        label=f"tuning {controller}{label} ({what})", scheduler=scheduler)
        runs[0] += len(cases)
        for i, p in enumerate(new):
            entries = [r["controllers"][controller] for r in res[i * len(group_of):(i + 1) * len(group_of)]]
            worst = max(entries, key=score)
            failed = sum(not math.isfinite(score(e)) for e in entries)
            # over members, a point where some fail is ranked by how many, then by the others' worst
            # RMSE, so that the search can walk out of a region where nothing is admissible
            rest = max((score(e) for e in entries if math.isfinite(score(e))), default=0.0)
            seen[p] = (score(worst), worst, (failed, rest if members is not None or not failed else math.inf))

    def key(q: tuple) -> tuple:
        return seen[q][2], q

    def best() -> tuple[tuple, float]:
        p = min(seen, key=key)
        return p, seen[p][0]

    evaluate([tuple((v,) * n for v in combo) for combo in itertools.product(*grid)], "grid")
    grid_point, grid_score = best()
    point, current = grid_point, seen[grid_point][2]
    if math.isfinite(grid_score) or members is not None:
        for step in STEPS:
            for _ in range(MAX_BATCHES):
                trials = []
                for which in range(len(grid)):   # each gain in turn: Kp, Kd (, Ki)
                    for j in range(n):
                        for f in (step, 1.0 / step):
                            g = [list(v) for v in point]
                            g[which][j] = round(g[which][j] * f, 6)
                            trials.append(tuple(tuple(v) for v in g))
                evaluate(trials, f"step {step:.3g}")
                scored = [t for t in trials if t in seen]
                if not scored:
                    break   # the budget is spent
                cand = min(scored, key=key)
                if not seen[cand][2] < current:
                    break
                point, current = cand, seen[cand][2]
    gains = _gains(controller, point)
    final = seen[point][0]
    where = f" over {len(group_of)} members" if members is not None else ""
    found = (f"worst RMSE q after settling{where} {final:.3e} rad" if math.isfinite(final) else
             f"NOTHING ADMISSIBLE FOUND: the best point still fails (saturates after settling or diverges) in "
             f"{current[0]} of {len(group_of)} member(s)")
    say(f"    tuned {controller}{label}: {', '.join(f'{k} {v}' for k, v in gains.items())}, {found} "
        f"({len(seen)} evaluations, {runs[0]} runs)")
    return {"controller": controller, "gains": gains, "score": final, "failed_members": current[0],
            "entry": seen[point][1], "evaluations": len(seen), "runs": runs[0],
            "grid_best": {"gains": _gains(controller, grid_point), "score": grid_score},
            "criterion": ("smallest worst-joint RMSE q after settle_time" + (", worst over the members" if members
                                                                             is not None else "")
                          + "; runs that diverge or saturate after settle_time are excluded")}
