"""How the loop a robot runs degrades: one factor of a preset varied at a time, every controller.

:func:`sensitivity_cases` varies, around a preset, the computation delay (0, 1 period), the sample
rate (250 … 2000 Hz; the velocity filter lowered to 0.4 × the rate where it would reach the Nyquist
frequency) and the encoder resolution (2¹⁴ … 2²⁰ counts/rev); each case runs the certified
design and both baselines with the gains tuned on the preset. :func:`summarize` reduces the results to
the worst joint's RMSE q after settling per controller and point (None when the run diverged or
saturated after settling), and says which points the certificate's loop covers.
"""
from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

from .cases import Case
from .tuning import score

DELAYS = (0, 1)
RATES_HZ = (250.0, 500.0, 1000.0, 2000.0)
ENCODER_BITS = (14, 16, 17, 18, 20)
CONTROLLERS = ("ts_pdc", "pd", "computed_torque")  # the baselines run with the preset's tuned gains


def sensitivity_cases(preset: Mapping[str, Any], tuned_gains: Mapping[str, Any]) -> list[Case]:
    """One :class:`Case` per point; ``preset`` is the preset's overrides, ``tuned_gains`` the union of the
    tuned ``[scenario.baselines]`` keys (the certified design ignores them)."""
    sensing = dict(preset.get("sensing") or {})
    base = {"baselines": dict(tuned_gains)}
    cases = []
    for d in DELAYS:
        cases.append(Case(f"delay{d}", f"{d} period(s) of delay", {**base, "sensing": {**sensing, "delay_steps": d}},
                          "delay", CONTROLLERS))
    f_filter = float(sensing.get("velocity_filter_hz") or 0.0)
    for f in RATES_HZ:
        over = {**base, "dt": 1.0 / f}
        label = f"{f:g} Hz"
        if f_filter > 0.4 * f:  # the filter must stay below the Nyquist frequency f/2: 0.4 f there
            over["sensing"] = {**sensing, "velocity_filter_hz": 0.4 * f}
            label += f" (filter {0.4 * f:g} Hz)"
        cases.append(Case(f"rate{f:g}", label, over, "rate", CONTROLLERS))
    for b in ENCODER_BITS:
        cases.append(Case(f"enc{b}", f"2^{b} counts/rev", {**base, "sensing": {**sensing, "encoder_counts": 2 ** b}},
                          "encoder", CONTROLLERS))
    return cases


def covered(point: Mapping[str, Any], certified: Mapping[str, Any]) -> bool:
    """Whether a loop the certificate covers (design.json ``certified_loop``: the ideal sampled loop, and
    its ``implemented`` loop when there is one) is the loop of this run. For the implemented loop the
    encoder's rounding and measurement noise are not compared: the certificate leaves them out (bounded
    measurement errors) and says so."""
    s, dt = point["sensing"], float(point["dt"])
    ideal = (not s.get("delay_steps") and not s.get("encoder_counts") and s.get("velocity") == "exact"
             and not s.get("velocity_filter_hz") and not s.get("velocity_lowpass_hz")
             and not any(s.get("noise_q") or []) and not any(s.get("noise_dq") or [])
             and math.isclose(dt, float(certified.get("dt", -1)), rel_tol=1e-12))
    imp = certified.get("implemented")
    return bool(ideal or (imp and int(s.get("delay_steps") or 0) == int(imp["delay_steps"])
                          and (s.get("velocity") or "exact") == imp["velocity"]
                          and math.isclose(float(s.get("velocity_filter_hz") or 0.0), float(imp["velocity_filter_hz"]),
                                           rel_tol=1e-12, abs_tol=1e-12)
                          and math.isclose(float(s.get("velocity_lowpass_hz") or 0.0),
                                           float(imp.get("velocity_lowpass_hz") or 0.0), rel_tol=1e-12, abs_tol=1e-12)
                          and math.isclose(dt, float(imp["dt"]), rel_tol=1e-12)))


def summarize(cases: Sequence[Case], results: Sequence[Mapping], scenarios: Sequence[Mapping],
              certified: Mapping[str, Any]) -> dict:
    """``{group: [{"key", "label", "x", "covered", "rmse_q_worst": {controller: value or None}}]}``."""
    out: dict[str, list] = {}
    for case, res, scn in zip(cases, results, scenarios):
        s = scn["sensing"]
        x = {"delay": s.get("delay_steps", 0), "rate": 1.0 / scn["dt"], "encoder": s.get("encoder_counts")}[case.group]
        vals = {}
        for c in CONTROLLERS:
            v = score(res["controllers"][c])
            vals[c] = v if math.isfinite(v) else None
        out.setdefault(case.group, []).append({"key": case.key, "label": case.label, "x": x,
                                               "covered": covered(scn, certified), "rmse_q_worst": vals})
    return out
