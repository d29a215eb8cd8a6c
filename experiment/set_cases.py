"""The Monte Carlo over the set of ``[uncertainty]``: every controller on members of the set.

A member is a plant (a factor per parameter group of the set, tied parameters together), a sensing
chain (filter cutoff, delay, encoder counts) and a placement of the task (``reference_offsets``), laid
over the preset whose loop the design certifies. :func:`set_cases` gives the vertices of the set (every
group, the filter and the encoder at an end, every delay, every placement) and then ``runs`` members
drawn from ``numpy.random.default_rng(seed)``: factors and the cutoff uniform in their ranges, the
encoder counts log-uniform (rounded), the delay and the placement uniform over the set's. The
baselines run twice: with the gains tuned on that preset, and with the gains tuned over the set
(:func:`tuning_members`, the same budget for every baseline; rows ``<controller>_set``).
:func:`summarize_set` gives, per row, the statistics over the members after ``settle_time``: saturated
or diverged runs, domain exits, median and worst RMSE q per joint, median and worst RMS torque rate
per joint, and which members failed (and how many of them the row's set certificate covers:
quantization and saturation are outside it).
"""
from __future__ import annotations

import itertools
import math
from typing import Any, Mapping, Sequence

import numpy as np

from .cases import Case

CONTROLLERS = ("ts_pdc", "pd", "computed_torque")   # the baselines with the preset's tuned gains
SET_TUNED = ("pd", "computed_torque", "pid", "ct_pid")   # the baselines tuned over the set
ROWS = CONTROLLERS + tuple(f"{c}_set" for c in SET_TUNED)
LABELS = {"ts_pdc": "certified T-S PDC", "pd": "PD\n(tuned on the preset)",
          "computed_torque": "computed torque\n(tuned on the preset)",
          "pd_set": "PD\n(tuned over the set)", "computed_torque_set": "computed torque\n(tuned over the set)",
          "pid_set": "PID\n(tuned over the set)", "ct_pid_set": "computed torque + I\n(tuned over the set)"}
RUNS = 100   # random members beside the vertices
DISCRETE = ("delay_steps", "reference_offset")   # axes whose values are a list, not a range


def _axes(record: Mapping[str, Any], sensing: Mapping[str, Any]) -> list[tuple[str, list]]:
    """``[(name, [low, high] or the values)]`` of every coordinate of the set, in a fixed order."""
    par = record.get("parameters") or {}
    tied = [tuple(g) for g in record.get("tied") or []]
    in_tied = {p for g in tied for p in g}
    groups = tied + [(p,) for p in par if p not in in_tied]
    axes: list[tuple[str, list]] = [("+".join(g), list(par[g[0]])) for g in groups]
    sens = record.get("sensing") or {}
    if sens.get("velocity_filter_hz"):
        axes.append(("velocity_filter_hz", list(sens["velocity_filter_hz"])))
    if sens.get("delay_steps"):
        axes.append(("delay_steps", list(sens["delay_steps"])))
    if sens.get("encoder_counts"):
        axes.append(("encoder_counts", list(sens["encoder_counts"])))
    if record.get("reference_offsets"):
        axes.append(("reference_offset", [tuple(o) for o in record["reference_offsets"]]))
    return axes


def _ends(name: str, vals: list) -> list:
    """The vertex values of an axis: both ends of a range, every value of a discrete axis."""
    return list(dict.fromkeys(vals)) if name == "reference_offset" else sorted(set(vals))


def _overrides(point: Mapping[str, Any], sensing: Mapping[str, Any]) -> dict:
    mismatch = {p: float(v) for name, v in point.items() if name not in ("velocity_filter_hz", "delay_steps",
                                                                          "encoder_counts", "reference_offset")
                for p in name.split("+")}
    sens = dict(sensing)
    for key in ("velocity_filter_hz", "delay_steps", "encoder_counts"):
        if key in point:
            sens[key] = point[key]
    out = {"mismatch": mismatch, "sensing": sens}
    if "reference_offset" in point:
        out["reference_offset"] = [float(v) for v in point["reference_offset"]]
    return out


def tuning_members(record: Mapping[str, Any], preset: Mapping[str, Any]) -> list[dict]:
    """The fixed sample of the set the baselines are tuned over: its vertices at the largest delay and the
    coarsest encoder (the hardest chain), every parameter vertex, filter end and placement; as scenario
    overrides laid over the preset."""
    sensing = dict(preset.get("sensing") or {})
    axes = _axes(record, sensing)
    pick = {"delay_steps": max, "encoder_counts": min}
    vals = [[pick[name](v)] if name in pick else _ends(name, v) for name, v in axes]
    return [_overrides(dict(zip([a for a, _ in axes], ends)), sensing) for ends in itertools.product(*vals)]


def set_cases(record: Mapping[str, Any], preset: Mapping[str, Any], tuned_gains: Mapping[str, Any], runs: int,
              seed: int) -> list[Case]:
    """The set's vertices, then ``runs`` random members (see the module docstring).

    Parameters
    ----------
    record : mapping
        design.json's ``uncertainty`` (modelgen's resolved set).
    preset : mapping
        The overrides of the preset the members are laid over (its ``sensing`` is the chain's base).
    tuned_gains : mapping
        The ``[scenario.baselines]`` keys tuned on that preset.
    runs, seed : int

    Returns
    -------
    list of Case
        Each with ``overrides`` = the tuned gains, the member's ``mismatch`` and ``sensing``, and the
        member itself in ``label``; the group ``"vertex"`` or ``"random"``.
    """
    sensing = dict(preset.get("sensing") or {})
    axes = _axes(record, sensing)
    base = {"baselines": dict(tuned_gains)}
    cases = []
    for idx, ends in enumerate(itertools.product(*[_ends(name, v) for name, v in axes])):
        point = dict(zip([a for a, _ in axes], ends))
        cases.append(Case(f"vertex{idx:03d}", _label(point), {**base, **_overrides(point, sensing)}, "vertex",
                          CONTROLLERS))
    rng = np.random.default_rng(seed)
    for r in range(runs):
        point: dict[str, Any] = {}
        for name, vals in axes:   # every draw in the same order, whatever the ranges
            u = float(rng.random())
            if name in DISCRETE:
                choices = _ends(name, vals)
                point[name] = choices[min(int(u * len(choices)), len(choices) - 1)]
            elif name == "encoder_counts":
                lo, hi = math.log(vals[0]), math.log(vals[1])
                point[name] = int(round(math.exp(lo + u * (hi - lo))))
            else:
                point[name] = float(vals[0] + u * (vals[1] - vals[0]))
        cases.append(Case(f"member{r:03d}", _label(point), {**base, **_overrides(point, sensing)}, "random",
                          CONTROLLERS))
    return cases


def _label(point: Mapping[str, Any]) -> str:
    def fmt(v):
        if isinstance(v, tuple):
            return "[" + ", ".join(f"{x:g}" for x in v) + "]"
        return f"{v:.4g}" if isinstance(v, float) else f"{v}"
    return ", ".join(f"{k} {fmt(v)}" for k, v in point.items())


def covered(case: Case, certificate: Mapping[str, Any] | None) -> bool:
    """Whether the set certificate holds for this member's delay (it covers the filter range and the
    parameter box's vertices; see lmi.set_certificate for what it does not cover)."""
    if not certificate or "per_delay" not in certificate:
        return False
    delay = (case.overrides.get("sensing") or {}).get("delay_steps", 0)
    c = certificate["per_delay"].get(str(int(delay or 0)))
    return bool(c and c["holds"])


def summarize_set(cases: Sequence[Case], results: Sequence[Mapping], certificates: Mapping[str, Mapping | None]) -> dict:
    """Per controller, over the members: the counts and the RMSE and torque-rate statistics after
    settling (saturation after settling, divergence and a non-finite RMSE count as *failed*; their
    RMSEs are left out of the statistics and counted). ``certificates`` holds each controller's set
    certificate (``None`` for one that has none): ``covered`` counts the members it covers."""
    out: dict[str, Any] = {"members": len(results), "vertices": sum(c.group == "vertex" for c in cases),
                           "covered": {k: sum(covered(c, v) for c in cases) for k, v in certificates.items()},
                           "controllers": {}}
    for ctl in ROWS:
        if not any(ctl in res["controllers"] for res in results):
            continue   # a row this run does not have
        cert = certificates.get(ctl)
        rq, rate, failed, sat, exits, keys, bad = [], [], 0, 0, [], [], []
        for case, res in zip(cases, results):
            e = res["controllers"].get(ctl)
            if e is None:
                continue
            late = e.get("after_settle") or {}
            exits.append(int(e.get("domain_exits") or 0))
            saturated = (late.get("saturated_steps") or 0) > 0
            sat += int(saturated)
            q = late.get("rmse_q")
            if e.get("diverged") or saturated or not q or any(v is None for v in q):
                failed += 1
                bad.append(case.key)
                continue
            rq.append(q)
            rate.append(late.get("rms_torque_rate") or [math.nan] * len(q))
            keys.append(case.key)
        bad_keys, ok_keys = set(bad), set(keys)
        rec: dict[str, Any] = {"runs": len(results), "failed": failed, "saturated_after_settle": sat,
                               "median_domain_exit_steps": float(np.median(exits)) if exits else 0.0,
                               "failed_members": bad, "certificate": cert is not None,
                               "failed_covered": sum(covered(c, cert) for c in cases if c.key in bad_keys)}
        if rq:
            a, t = np.array(rq), np.array(rate, dtype=float)
            worst = int(np.argmax(a.max(axis=1)))
            rec.update(median_rmse_q=np.median(a, axis=0).tolist(), worst_rmse_q=a.max(axis=0).tolist(),
                       median_torque_rate=np.median(t, axis=0).tolist(), worst_torque_rate=t.max(axis=0).tolist(),
                       worst_member=keys[worst], rmse_q=a.tolist(),
                       rmse_covered=[covered(c, cert) for c in cases if c.key in ok_keys])
        out["controllers"][ctl] = rec
    return out


TIE = 0.05   # relative: a difference under 5 % is a tie


def set_targets(summary: Mapping[str, Any], rate_factor: float = 2.0) -> dict:
    """The targets over the set, from :func:`summarize_set`'s summary: the certified design (``ts_pdc``)
    never fails (saturates after settling or diverges) in any member; its worst RMSE q on every joint is at
    most every baseline tuned over the set's (``<c>_set`` rows) or within :data:`TIE` of it; and its worst
    RMS torque rate per joint is at most ``rate_factor`` times the PD tuned over the set's. Each target is
    ``{"met": bool, "detail": str}``; a baseline row with failed members still counts (its worst is over
    the members it did not fail)."""
    rows = summary["controllers"]
    ts = rows.get("ts_pdc") or {}
    out: dict[str, Any] = {}
    out["never_saturates"] = {"met": ts.get("failed", 1) == 0,
                              "detail": f"failed in {ts.get('failed')} of {ts.get('runs')} members"}
    worst = ts.get("worst_rmse_q")
    verdicts, met = [], worst is not None
    for c in SET_TUNED:
        other = (rows.get(f"{c}_set") or {}).get("worst_rmse_q")
        if worst is None or other is None:
            continue
        for j, (a, b) in enumerate(zip(worst, other)):
            ratio = a / b if b else float("inf")
            ok = ratio <= 1.0 + TIE
            met &= ok
            word = "tie" if abs(ratio - 1.0) < TIE else ("better" if ratio < 1 else "worse")
            verdicts.append(f"q{j + 1} vs {c}: {ratio:.3g}x ({word})")
    out["worst_rmse_at_most_every_set_tuned_baseline"] = {"met": bool(met), "detail": "; ".join(verdicts)}
    pd = (rows.get("pd_set") or {}).get("worst_torque_rate")
    rate = ts.get("worst_torque_rate")
    if pd and rate:
        ratios = [a / b if b else float("inf") for a, b in zip(rate, pd)]
        out["torque_rate_within_limit"] = {
            "met": all(r <= rate_factor for r in ratios),
            "detail": (f"worst RMS torque rate {', '.join(f'{v:.4g}' for v in rate)} N m/s = "
                       f"{', '.join(f'{r:.3g}' for r in ratios)}x the PD tuned over the set's (limit {rate_factor:g}x)")}
    return out
