"""REPORT.md from design.json and the experiment dict: one renderer per section.

Each ``_<section>_section(design, exp)`` returns its Markdown lines; :func:`render_report` joins the
sections of :data:`SECTIONS` in order. No file is written; two are read, each once per process: the
model file's ``description`` for the title when design.json has none (:func:`model_description`), and
the shipped seed model, whose robot parameters :func:`seed_arm` compares with the design's.

Any arm: the title is the model's name and description. The seed paper's Tab. 1 is shown, and is part
of the target, only for the seed's arm (:func:`seed_arm`: the robot parameters of the shipped seed model
``models/two_link.toml``, the one place they are written, and the seed's Cartesian path,
``codegen.reference.PATH_DEFAULTS``); every other arm's report says why it is not. A missed target
says what to try next (:func:`tab1_advice`, :func:`preset_advice`): which ``[design]`` key or command.
"""
from __future__ import annotations

import functools
import math
from pathlib import Path
from typing import Mapping

import numpy as np

from . import sweeps
from harness import disturbance_text as _wdesc


def _e(v, d=3) -> str:
    if v is None:
        return "—"
    if isinstance(v, float) and not math.isfinite(v):
        return "∞"
    return f"{v:.{d}e}"


def _row(cells) -> str:
    return "| " + " | ".join(str(c).replace("|", "\\|") for c in cells) + " |"


def _label(c: str) -> str:
    return {"ts_pdc": "certified T-S PDC", "pd": "feedforward + PD", "computed_torque": "computed torque",
            "pid": "feedforward + PID", "ct_pid": "computed torque + I",
            "pd_tuned": "PD, tuned", "computed_torque_tuned": "computed torque, tuned"}.get(c, c)


def _set_label(row: str) -> str:
    """A row of the Monte Carlo over the set (experiment.set_cases.ROWS) on one line."""
    from .set_cases import LABELS

    return LABELS.get(row, row).replace("\n", " ")


def _gains(tuned: Mapping) -> str:
    """``PD, tuned: Kp = .., Kd = ..; ...`` from experiment.json's tuning entry."""
    out = []
    for c, r in tuned.items():
        kp, kd = (r["gains"][k] for k in sorted(r["gains"], key=lambda k: not k.endswith("kp")))
        out.append(f"{_label(c + '_tuned')}: Kp = {', '.join(f'{v:.4g}' for v in kp)}, Kd = "
                   f"{', '.join(f'{v:.4g}' for v in kd)} ({r['evaluations']} runs)")
    return "; ".join(out)


def _polytope_note(exp: Mapping) -> str:
    """`` (k: …)`` when the vertex pairs are over the E polytope rather than the E box (else empty)."""
    eig = exp.get("eigenvalues") or {}
    if eig.get("premise_set") != "polytope":
        return ""
    return (f" (i: an A box corner, k: one of the {eig.get('E_count')} vertices of the E premises' certified "
            "polytope, where the certificate holds: some E box corners have an indefinite E)")


def _loop_cert(c) -> str:
    """One cell: the implemented-loop certificate's verdict (γ in rad per N m of torque disturbance)."""
    if not c:
        return "—"
    if c.get("holds"):
        return f"yes, γ = {c['gamma']:.3g} rad/(N m)"
    if c.get("why") == "size":
        return "not attempted (too many vertex pairs for the experiment)"
    return {"radius": "no (radius ≥ ρ)", "infeasible": "no (LMIs infeasible)"}.get(c.get("why"), "no (proof failed)")


# --------------------------------------------------------------------------------------------------
# which arm this is, and what to try when a target is missed

#: The shipped model whose robot is the seed paper's (its Sec. 5): its file is the one place the seed
#: arm's robot parameters are written (`tsfuzzy models path two_link`).
SEED_MODEL = "two_link"


def model_description(design: Mapping) -> str:
    """The model's one-line ``description``: design.json's, else the model file's (``model_file``, read
    if it is there; a Python model's first comment line), else empty."""
    if design.get("description"):
        return str(design["description"])
    file = design.get("model_file")
    if not file or not Path(str(file)).is_file():
        return ""
    from tsfuzzy.examples import description_of

    try:
        return description_of(Path(str(file)))
    except (OSError, UnicodeDecodeError):
        return ""


@functools.lru_cache(maxsize=None)
def _seed_model() -> tuple[str, dict[str, float]] | None:
    """(path, robot parameters by name) of the shipped seed model, as model.json's ``params`` holds
    them (:func:`modelgen.model.file_part`: the energies only, no Lagrange); None when the
    installation has no such model or it does not load."""
    from modelgen.model import file_part
    from modelgen.spec import load_model
    from tsfuzzy.errors import ToolchainError
    from tsfuzzy.examples import shipped_models

    try:
        path = shipped_models().get(SEED_MODEL)
        if path is None:
            return None
        return str(path), dict(file_part(load_model(path))["params"])
    except (ToolchainError, OSError):
        return None


def _same(a, b) -> bool:
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(a, bool):
        return math.isclose(float(a), float(b), rel_tol=1e-12, abs_tol=1e-15)
    return a == b


def seed_arm(design: Mapping, reference_kind: str | None = None) -> tuple[bool, str]:
    """Whether the design is the seed paper's arm, and why (a clause for the report).

    The seed's arm: two links, the robot parameters of the shipped seed model (:data:`SEED_MODEL`,
    compared with design.json's ``params``) and the seed's Cartesian path (``[scenario.reference]``
    with every key at ``codegen.reference.PATH_DEFAULTS``, the link lengths the model's). Nothing of
    the seed is typed here: the parameters are the model file's, the path codegen's defaults. The
    scenario's other keys (disturbance, torque limit, sensing) do not enter: the seed prints neither
    its disturbance nor its torque limit, which Tab. 1's footnote says. ``reference_kind``: the kind
    codegen resolved (experiment.json ``tab1.reference_kind``), else read from the table as codegen does.
    """
    from codegen.reference import PATH_DEFAULTS

    n = int(design.get("n", 0))
    if n != 2:
        return False, f"n = {n}, the seed's arm has two links"
    params = design.get("params") or {}
    ref = dict((design.get("scenario") or {}).get("reference") or {})
    kind = reference_kind or ref.get("kind", "path" if "L1" in params and "L2" in params or "link_lengths" in ref
                                     else "sines")
    if kind != "path":
        return False, f"the reference is joint-space (`[scenario.reference]` kind `{kind}`), not the seed's Cartesian path"
    for key, value in PATH_DEFAULTS.items():
        if key in ref and not _same(ref[key], value):
            return False, (f"the reference is not the seed's path: `[scenario.reference].{key}` = {ref[key]!r} "
                           f"(the seed's {value!r})")
    if "link_lengths" in ref and not _same(ref["link_lengths"], [params.get("L1"), params.get("L2")]):
        return False, "the reference is not the seed's path: `[scenario.reference].link_lengths` differs from the arm's"
    seed = _seed_model()
    if seed is None:
        return False, f"the shipped seed model {SEED_MODEL!r} was not found to compare the robot with"
    file, sp = seed
    shown = f"`models/{Path(file).name}`"
    if set(sp) != set(params):
        return False, f"the robot is not the seed's (parameters {', '.join(params)}; the seed model {shown} has {', '.join(sp)})"
    diff = [k for k in sp if not _same(params[k], sp[k])]
    if diff:
        return False, ("the robot parameters differ from the seed model's " + shown + ": "
                       + ", ".join(f"{k} = {params[k]:g} (seed {sp[k]:g})" for k in diff))
    return True, f"the robot parameters of the seed model {shown} and the seed's Cartesian path"


def _joints(text: str) -> list[int]:
    """The joint numbers of a verdict's reason, ``joint(s) 1 (…), 2 (…)`` → [1, 2]."""
    import re

    m = re.search(r"joint\(s\) (.*)", text)
    return [int(j) for j in re.findall(r"(?:^|, )(\d+) \(", m.group(1))] if m else []


def _gain_knobs(design: Mapping, joints: list[int], raise_: bool, preset: str | None,
                relative: list[float] | None = None, max_rate: list[float] | None = None) -> list[str]:
    """What changes the certified design's gains at ``joints`` (1-based), by the design's mode;
    ``relative`` / ``max_rate``: the search's per-joint targets, when known."""
    name = design.get("name", "<name>")
    opts = design.get("design_options") or {}
    sg = opts.get("scheduled_gain") or (design.get("design") or {}).get("scheduled_gain")
    which = f"joint(s) {', '.join(map(str, joints))}" if joints else "the joints concerned"
    presets = list(((design.get("scenario") or {}).get("presets") or {}))
    p = preset or (opts.get("implemented_loop") or {}).get("preset") or (presets[0] if presets else None)
    out = []
    if design.get("method") == "robust":
        out.append("the gains were chosen by `method = \"robust\"` for the worst case over `[uncertainty]`, not for "
                   "this table's scenario: narrow the set (`[uncertainty]`) where it is wider than the robot's, widen "
                   "the search (`[design].robust.margin`, `.damping`, `.integral`), or give gains yourself "
                   "(`method = \"scheduled\"` with `scheduled_gain`, the robust choice's values are in design.json "
                   "`robust_design.chosen`)")
        return out
    if sg:
        omega, damping = list(sg.get("omega") or []), list(sg.get("damping") or [])
        now = f" (now omega = {omega}, damping = {damping})" if omega else ""
        out.append(f"{'raise' if raise_ else 'lower'} `[design].scheduled_gain` omega at {which}{now}: "
                   + ("a stiffer loop tracks closer; " if raise_ else "a softer loop saturates less and moves its "
                      "torque less; ")
                   + "the lmi stage re-checks every change and exits 3 when the sampled loop exceeds "
                     "`[design].zoh_rho_max`"
                   + (" or the implemented loop cannot be certified at `[design].implemented_rho`"
                      if opts.get("implemented_loop") else ""))
        start = ",".join(f"{v:g}" for v in omega + damping) if omega and damping else "W1,..,Z1,.."
        cmd = (f"python -m experiment.schedule_search build/{name}/design.json --preset {p or '<preset>'} "
               f"--start {start}"
               + (f" --relative-to {','.join(f'{v:.4g}' for v in relative)}" if relative else "")
               + (f" --max-torque-rate {','.join(f'{v:.4g}' for v in max_rate)}" if max_rate else ""))
        out.append(f"search omega and damping on the harness instead: `{cmd}` (several minutes; it prints the "
                   "values to put in the model file"
                   + (f"; it scores the loop of the preset `{p}`, not this table's scenario" if p and not preset else "")
                   + ("" if p else "; it searches on a `[scenario.presets.<name>]` table, which this model has none of")
                   + ")")
    else:
        out.append(("lower `[design].zeta` (or `zeta = \"minimize\"`) and raise `[design].alpha`, or narrow "
                    "`[design].zoh_radius` (faster sampled vertex loops)" if raise_ else
                    "raise `[design].zoh_radius` (slower, gentler sampled vertex loops) or `[design].zeta`")
                   + " in synthesis mode; or use the inertia-scheduled gain (`mode = \"analysis\"`, "
                   "`scheduled_gain = { omega = [...], damping = [...] }`) and tune it with "
                   "`python -m experiment.schedule_search`")
    return out


def tab1_advice(design: Mapping, exp: Mapping, reasons: list[str], seed: bool) -> list[str]:
    """What to try next when Tab. 1's target is missed: one item per reason (empty when met)."""
    sc = exp.get("scenario") or {}
    out: list[str] = []
    for r in reasons:
        if r.startswith("the certified design's loop diverged"):
            out.append("the loop diverged: check `[scenario].dt` against the dt the lmi stage checked the sampled loop "
                       f"at (design.json `sampled.dt` = {(design.get('sampled') or {}).get('dt')}), and lower the gains:")
            out.extend(_gain_knobs(design, [], False, None))
        elif r.startswith("RMSE q above the better baseline"):
            # the search runs on a preset's loop, not on this scenario: no per-joint targets from this table
            out.extend(_gain_knobs(design, _joints(r), True, None))
        elif r.startswith("RMSE q above the seed's") and seed:
            out.append("the seed's values are for its own robot parameters and an unknown disturbance and torque limit "
                       "(†); closing the gap is the same knob: a stiffer certified loop at "
                       f"joint(s) {', '.join(map(str, _joints(r)))}, as above")
            if not any(x.startswith("RMSE q above the better baseline") for x in reasons):
                out.extend(_gain_knobs(design, _joints(r), True, None))
        elif r.startswith("the torque limit was hit"):
            out.append(f"{r}: lower the gains (the items above, the other way), lower `[scenario].initial_error`, or "
                       f"raise `[scenario].torque_limit` (now {sc.get('torque_limit')} N m) if the actuator allows it")
        elif "outside the certified domain" in r:
            out.append(f"{r}: the guarantee holds inside `[domain]` only: widen its `q` / `dq` bounds in the model file "
                       "(wider premise bounds, a harder design) or lower `[scenario].initial_error`")
    return list(dict.fromkeys(out))


def preset_advice(design: Mapping, name: str, pr: Mapping) -> list[str]:
    """What to try next when a preset's target is missed (empty when met)."""
    v = pr.get("verdict") or {}
    if v.get("target_met"):
        return []
    ent = pr.get("entries") or {}
    late = {c: (ent.get(c) or {}).get("after_settle") or {} for c in ("pd_tuned", "computed_torque_tuned")}
    tuned_q = [late[c]["rmse_q"] for c in late if late[c].get("rmse_q") and None not in late[c]["rmse_q"]]
    rel = [min(v) for v in zip(*tuned_q)] if tuned_q else None  # the better tuned baseline's, per joint
    pd_rate = late["pd_tuned"].get("rms_torque_rate")
    rate = [2 * v for v in pd_rate] if pd_rate and None not in pd_rate else None
    out: list[str] = []
    for r in [x for x in str(v.get("reason") or "").split("; ") if x]:
        if "diverged or the run ends before settling" in r:
            out.append(f"the loop diverged or `[scenario.presets.{name}].settle_time` is not below `duration`: "
                       "check that, then lower the gains:")
            out.extend(_gain_knobs(design, [], False, name))
        elif r.startswith("RMSE q after settling above"):
            out.extend(_gain_knobs(design, _joints(r), True, name, relative=rel, max_rate=rate))
        elif r.startswith("the torque limit was hit"):
            out.append(f"{r}: lower the gains at the saturating joint, or raise `[scenario].torque_limit` if the actuator "
                       "allows it")
            out.extend(_gain_knobs(design, [], False, name))
        elif r.startswith("RMS torque rate"):
            out.append(f"{r}: lower `[design].scheduled_gain` damping (the derivative gain amplifies the measured "
                       "velocity's noise), or cap it in the search:")
            out.extend(_gain_knobs(design, [], False, name, relative=rel, max_rate=rate)[1:])
    cert = ((pr.get("frozen_vertex_radius") or {}).get("ts_pdc") or {}).get("certificate") or {}
    impl = (design.get("design_options") or {}).get("implemented_loop") or {}
    if cert and not cert.get("holds") and cert.get("why") in ("radius", "infeasible"):
        out.append(("a frozen vertex loop's spectral radius reaches ρ = 0.995: lower the gains until it is below"
                    if cert.get("why") == "radius" else "the loop's LMIs are infeasible at ρ = 0.995")
                   + (f"; `[design].implemented_loop = \"{name}\"` makes the lmi stage certify this loop (exit 3 when it "
                      "cannot), and `[design].implemented_rho` (closer to 1) asks for less decay per sample"
                      if impl.get("preset") != name else ""))
    return list(dict.fromkeys(out))


def _advice_lines(items: list[str]) -> list[str]:
    if not items:
        return []
    return ["", "What to try next:", "", *(f"- {a[0].upper() + a[1:]}" for a in items)]


def _presets_section(design: Mapping, exp: Mapping) -> list[str]:
    """The loop a robot runs (each [scenario.presets] table): the headline comparison, after settling."""
    from harness import sensing_text as _chain_text

    n = int(design["n"])
    L: list[str] = []
    for name, pr in (exp.get("presets") or {}).items():
        sc, ent, v = pr["scenario"], pr["entries"], pr["verdict"]
        cs = list(ent)
        L.append(f"## The loop a robot runs (preset `{name}`): certified design vs tuned baselines")
        L.append("")
        L.append(f"The scenario above with `[scenario.presets.{name}]`: measurement {_chain_text(sc['sensing'])}; "
                 f"initial error {sc['initial_error']}. Every controller gets the same measurement; the RMSEs are "
                 f"of the true state over t ≥ {sc['settle_time']:g} s.")
        L.append("")
        L.append(_row(["", *(_label(c) for c in cs)]))
        L.append(_row(["---"] * (len(cs) + 1)))
        late = {c: ent[c].get("after_settle") or {} for c in cs}
        for key, unit, sym in (("rmse_q", "rad", "q"), ("rmse_dq", "rad/s", "dq")):
            for j in range(n):
                L.append(_row([f"RMSE {sym}{j + 1} after settling [{unit}]"]
                              + ["diverged" if ent[c].get("diverged") or not late[c].get(key) else _e(late[c][key][j])
                                 for c in cs]))
        for j in range(n):
            L.append(_row([f"RMS torque rate u{j + 1} after settling [N m/s]"]
                          + [_e((late[c].get("rms_torque_rate") or [None] * n)[j]) for c in cs]))
        L.append(_row(["saturated steps after settling / in all"]
                      + [f"{late[c].get('saturated_steps', '—')} / {ent[c].get('saturated_steps')}" for c in cs]))
        rad = pr.get("frozen_vertex_radius") or {}
        if rad:
            L.append(_row(["worst frozen vertex spectral radius, this loop ‡"]
                          + [f"{rad[c]['radius']:.4f} at {tuple(rad[c]['pair'])}" if c in rad else "—" for c in cs]))
            L.append(_row(["this loop certified (one Lyapunov matrix, ρ = 0.995) ‡"]
                          + [_loop_cert(rad[c].get("certificate")) if c in rad else "—" for c in cs]))
        L.append("")
        if rad:
            L.append("‡ The loop with this chain (ZOH plant, velocity estimate and filter, delay; not the encoder's "
                     "rounding) frozen at each vertex pair (i, k) of the T-S model" + _polytope_note(exp)
                     + ", by `lmi.implemented`. Above 1 "
                     "the frozen loop grows at that vertex, so no common Lyapunov matrix proves those gains over the "
                     "whole box; vertex pairs combine premise extremes no state reaches at once, so a controller "
                     "can still run well along the path. The certificate (`lmi.loop_certificate`) asks one Lyapunov "
                     "matrix to decrease at every frozen vertex loop; a radius ≥ ρ rules it out at once. "
                     "(Computed torque is not a linear feedback: —.)")
            L.append("")
        tuned = (exp.get("tuning") or {}).get(name) or {}
        if tuned:
            L.append(f"Tuned on this preset ({next(iter(tuned.values()))['criterion']}): {_gains(tuned)}. "
                     "The PD column uses the model file's `[scenario.baselines]`.")
            L.append("")
        L.append(("**Target met**" if v["target_met"] else "**Target missed**")
                 + " (no saturation after settling; RMSE q after settling at most both tuned baselines' on every "
                   "joint; RMS torque rate at most twice the tuned PD's)"
                 + (f": {v['reason']}." if v.get("reason") else "."))
        L.extend(_advice_lines(preset_advice(design, name, pr)))
        sens = pr.get("sensitivity") or {}
        if sens:
            L.append("")
            L.append("One factor of the preset varied at a time (the baselines at the gains tuned above); the worst "
                     "joint's RMSE q after settling [rad], — = diverged or saturated after settling:")
            L.append("")
            L.append(_row(["point", *(_label(c) for c in ("ts_pdc", "pd_tuned", "computed_torque_tuned"))]))
            L.append(_row(["---"] * 4))
            for g in ("delay", "rate", "encoder"):
                for pt in sens.get(g, []):
                    v = pt["rmse_q_worst"]
                    L.append(_row([pt["label"] + (" (certified loop)" if pt["covered"] else ""),
                                   _e(v.get("ts_pdc")), _e(v.get("pd")), _e(v.get("computed_torque"))]))
            L.append("")
            if pr.get("sensitivity_figure"):
                L.append(f"![sensitivity]({pr['sensitivity_figure']})")
        cl = design.get("certified_loop") or {}
        L.append("")
        if sweeps.covered({"sensing": sc["sensing"], "dt": sc["dt"]}, cl) and cl.get("implemented"):
            L.append("The certificate covers this loop, apart from the encoder's rounding and measurement noise "
                     "(bounded measurement errors it leaves out): " + cl["implemented"]["summary"] + ".")
            ratios = pr.get("l2_ratio_after_settle") or {}
            gamma = (design.get("implemented_certificate") or {}).get("gamma")
            if ratios.get("ts_pdc") is not None and gamma:
                others = ", ".join(f"{_label(c)} {v:.3g}" for c, v in ratios.items()
                                   if c != "ts_pdc" and v is not None)
                verdict = "below" if ratios["ts_pdc"] <= gamma else "ABOVE"
                L.append("")
                L.append(f"Measured ‖e_q‖₂ / ‖w‖₂ over t ≥ {sc['settle_time']:g} s: certified T-S PDC "
                         f"{ratios['ts_pdc']:.3g} rad/(N m), {verdict} the certified γ = {gamma:g} (the angle error "
                         f"also carries the initial error's tail and the encoder's rounding, so this over-states "
                         f"w's share; evidence, not a proof); {others} (no bound).")
        else:
            L.append("The certificate does not cover this loop: it is for "
                     + (cl.get("summary") or "the ideal sampled loop (exact state, no delay)")
                     + ("; " + cl["implemented"]["summary"] if cl.get("implemented") else "") + ".")
        L.append("")
    return L


def _header_section(design: Mapping, exp: Mapping) -> list[str]:
    """The title (the model's name and description), what the report compares, the command that made
    it and the scenario."""
    n = int(design["n"])
    name = exp["name"]
    desc = model_description(design)
    seed, why = seed_arm(design, (exp.get("tab1") or {}).get("reference_kind"))
    L = [f"# {name}: {desc}" if desc else f"# {name}", ""]
    L.append("The certified T-S PDC design against both baselines (feedforward + PD, computed torque) in the C "
             "closed loop" + ("; this is the seed paper's arm (" + why + "), so its Tab. 1 is quoted beside them."
                              if seed else "; the seed paper's Tab. 1 is not quoted, as this is not its arm (" + why + ")."))
    L.append("")
    L.append(f"Generated by `python -m experiment {exp['design_file']}`"
             + (f" {' '.join('--set ' + s for s in exp['set'])}" if exp["set"] else "")
             + f" (model sha256 `{str(exp.get('model_sha256'))[:12]}…`). Every run is the generated C "
             "(`generated/" + name + "/`) in the C closed-loop harness (`harness/harness.c`).")
    L.append("")
    L.append(_scenario_text(exp["scenario"], exp, n))
    L.append("")
    return L


def _tab1_section(design: Mapping, exp: Mapping) -> list[str]:
    """Tab. 1: RMSE of the certified design beside both baselines and, for the seed's arm only
    (:func:`seed_arm`), the seed paper's published values; the verdict, and what to try when missed."""
    n = int(design["n"])
    sc = exp["scenario"]
    t1 = exp["tab1"]
    cs = list(exp["tab1"]["controllers"])
    is_seed, why = seed_arm(design, t1.get("reference_kind"))
    published = t1.get("seed")
    if is_seed and published is None:
        from .seed import SEED_TAB1  # an experiment.json from before the seed's arm was recognised here
        published = SEED_TAB1
    show = is_seed and published is not None
    ts = t1["controllers"].get("ts_pdc") or {}
    reasons = [r for r in str(t1.get("reason") or "").split("; ") if r]
    if not show:  # run.py compared with the seed on any Cartesian path: not this arm's target
        reasons = [r for r in reasons if not r.startswith("RMSE q above the seed's")]
    ok = bool(t1["target_met"]) if show or "seed" not in t1 else \
        not (ts.get("diverged") or ts.get("rmse_q") is None) and not any(r.startswith("RMSE") for r in reasons)
    if show and "vs_seed" not in t1 and ts.get("rmse_q") is not None:
        t1 = {**t1, "vs_seed": [q / s for q, s in zip(ts["rmse_q"], published["rmse_q"])]}
    L: list[str] = []
    L.append("## Tab. 1: tracking RMSE, certified design vs the seed and both baselines" if show else
             "## Tab. 1: tracking RMSE, certified design vs both baselines")
    L.append("")
    head = ["", *(_label(c) for c in cs)]
    if show:
        head.insert(1, "seed paper Tab. 1 †")
    L.append(_row(head))
    L.append(_row(["---"] * len(head)))
    for kind, unit, sym in (("rmse_q", "rad", "q"), ("rmse_dq", "rad/s", "dq")):
        for j in range(n):
            row = [f"RMSE {sym}{j + 1} [{unit}]"]
            if show:
                row.append(_e(published[kind][j], 4))
            for c in cs:
                v = t1["controllers"][c][kind]
                row.append("diverged" if v is None else _e(v[j]))
            L.append(_row(row))
    for j in range(n):
        row = [f"max abs u{j + 1} [N m]"] + (["not printed"] if show else []) + \
              [f"{t1['controllers'][c]['max_abs_u'][j]:.3f}" for c in cs]
        L.append(_row(row))
    row = ["saturated steps / domain exits"] + (["—"] if show else []) + \
          [f"{t1['controllers'][c]['saturated_steps']} / {t1['controllers'][c]['domain_exits']}" for c in cs]
    L.append(_row(row))
    L.append("")
    if show:
        L.append(f"This is the seed paper's arm ({why}), so the seed's Tab. 1 is shown beside the other columns "
                 "and is part of the target.")
        L.append("")
        L.append("† Literature values quoted from the seed paper (its Sec. 5, Tab. 1). The seed cites its robot "
                 "parameters from a reference it does not reproduce and prints neither its disturbance nor its "
                 "torque limit, so that column is a different plant under unknown conditions; the other columns "
                 "are the same plant, disturbance, torque limit, sample period and initial state.")
        L.append("")
    else:
        L.append(f"Not the seed paper's arm ({why}), so the seed's published Tab. 1, measured on its own robot, is "
                 "not comparable: it is not shown and not part of the target.")
        L.append("")
    verdict = ("**Target met**" if ok else "**Target missed**")
    parts = []
    if show and "vs_seed" in t1:
        parts.append("RMSE q / seed = " + ", ".join(f"{r:.3g}" for r in t1["vs_seed"]))
    if "better_baseline" in t1:
        parts.append(f"RMSE q / better baseline ({_label(t1['better_baseline'])}) = "
                     + ", ".join(f"{r:.3g}" for r in t1["vs_better_baseline"]))
    target = "at most the seed's and at most the better baseline's" if show else "at most the better baseline's"
    L.append(f"{verdict} (RMSE q of every joint {target}): "
             + ("; ".join(parts) or "no baseline to compare with") + "."
             + (f" Reason: {'; '.join(reasons)}." if reasons else ""))
    if not ok:
        L.extend(_advice_lines(tab1_advice(design, exp, reasons, show)))
        L.append("")
    tuned = (exp.get("tuning") or {}).get("scenario")
    if tuned:
        L.append(f"Tuned on this scenario: {_gains(tuned)}.")
    L.append("Max torque of the certified design: "
             + ", ".join(f"{v:.3f}" for v in t1["controllers"]["ts_pdc"]["max_abs_u"])
             + f" N m (limit {sc['torque_limit']} N m). Cross-check: {t1['matches_report_json']}.")
    L.append("")
    return L


def _figures_section(design: Mapping, exp: Mapping) -> list[str]:
    """Every figure with its caption."""
    from .figures import CAPTIONS

    L: list[str] = []
    L.append("## Figures")
    L.append("")
    for key, fname in exp["figures"].items():
        L.append(f"**{CAPTIONS.get(key, key)}** — `{fname}`")
        L.append("")
        L.append(f"![{key}]({fname})")
        L.append("")
    return L


def _hinf_section(design: Mapping, exp: Mapping) -> list[str]:
    """The H∞ check: the frozen-loop gains and the measured ratios beside the certified ζ."""
    sc = exp["scenario"]
    L: list[str] = []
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
    L.append(_row([f"worst of the {exp['eigenvalues']['pairs']} vertex pairs (i, k)" + _polytope_note(exp),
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
    L.extend(_sampling_caveat(h))
    L.append("")
    return L


def _sampling_caveat(h: Mapping) -> list[str]:
    """A paragraph when a ZOH-sampled frozen loop has a gain above ζ (nothing otherwise)."""
    fv, fp = h["frozen_vertex"], h["frozen_path"]
    if not (fv["peak_gain_sampled"] > h["zeta"] or fp["peak_gain_sampled"] > h["zeta"]):
        return []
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
    return ["", txt]


def _robustness_section(design: Mapping, exp: Mapping) -> list[str]:
    """Robustness: RMSE q per controller with the plant parameters off."""
    n = int(design["n"])
    R = exp["robustness"]
    cs = [c for c in exp["tab1"]["controllers"] if R["cases"] and c in R["cases"][0]["controllers"]]
    L: list[str] = []
    L.append("## Robustness: plant parameters off (controller unchanged)")
    L.append("")
    L.append("The scenario as in Tab. 1 with the plant's parameters multiplied by the factor; RMSE q per joint [rad].")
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
    return L


def _monte_carlo_section(design: Mapping, exp: Mapping) -> list[str]:
    """The Monte Carlo summary (nothing when no runs were made)."""
    n = int(design["n"])
    L: list[str] = []
    M = exp["monte_carlo"]
    if M["runs"]:
        s = M["summary"]
        cs = [c for c in exp["tab1"]["controllers"] if c in s]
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
    return L


def _design_section(design: Mapping, exp: Mapping) -> list[str]:
    """The design summary: premises, rules, certificate, sampled-loop check, solver."""
    L: list[str] = []
    L.append("## Design summary")
    L.append("")
    L.extend(_design_summary(design))
    L.append("")
    return L


def _timings_section(design: Mapping, exp: Mapping) -> list[str]:
    """The run times of the stages."""
    L: list[str] = []
    tm = exp["timings"]
    L.append("## Run times")
    L.append("")
    L.append(", ".join(f"{k.replace('_', ' ')} {v:.2f} s" for k, v in tm.items())
             + f" ({exp['workers']} worker process(es)).")
    L.append("")
    return L


def _region_section(design: Mapping, exp: Mapping) -> list[str]:
    """design.json's ``certified_region`` (the torque limit) and the harness's check of it."""
    cr = design.get("certified_region")
    if not cr:
        return []
    L = ["## Certified region under the torque limit", ""]
    if not cr["holds"]:
        return L + [f"No region: {cr['reason']}.", ""]
    n = len(cr["max_angle_error"])
    wi, ult, cold = cr["with_inputs"], cr["ultimate_e_q"], cr["cold_start"]
    L.append(f"From any initial tracking error ε₀ = [e_q; e_dq] with ε₀ᵀ R ε₀ ≤ 1 (design.json `certified_region`, "
             f"preset `{cr['preset']}`), the frozen vertex loops of the implemented-loop certificate never command "
             f"more than the torque limit, stay in `[domain]` and converge (√V by ρ = {cr['rho']:.4g} per sample), "
             f"with no disturbance, exact angles and the feedforward acting in the first period. The feedforward "
             f"takes at most {', '.join(f'{v:.3g}' for v in cr['feedforward'])} N m over the task's placements; "
             f"the feedback has the rest. Largest initial angle error it admits, per joint alone: "
             f"{', '.join(f'{v:.3g}' for v in cr['max_angle_error'])} rad.")
    L.append("")
    L.append(f"- **Cold start** (the harness's default: no torque before the first command): the missing first "
             f"feedforward is worth √V = {cold['sqrt_V']:.3g} against the region's {cold['sqrt_level']:.3g}: "
             + ("a smaller ellipse is left to it (`cold_start.R`)." if cold["admitted"] else
                "**outside** — the region argument covers no cold start."))
    L.append(f"- **With the preset's inputs** (disturbance ±{', '.join(f'{v:g}' for v in wi['disturbance'])} N m, "
             f"{wi['encoder_counts']} counts/rev): they add up to {wi['per_sample']['disturbance']:.3g} + "
             f"{wi['per_sample']['rounding']:.3g} to √V per sample, against the {wi['room']:.3g} the decay leaves: "
             + ("a level set stays invariant with them, and the ultimate bound of |e_q| (any blend of the vertex "
                f"loops) is {', '.join(f'{v:.3g}' for v in ult['rounding'])} rad from the rounding alone, "
                f"{', '.join(f'{v:.3g}' for v in ult['rounding_and_disturbance'])} rad with the disturbance"
                if wi["invariant"] else "**no** level set is proved invariant with them, so no ultimate bound of "
                "|e_q| is proved for the time-varying loop")
             + (_quantization_beside(design, exp, n)))
    ex = exp.get("certified_region")
    if ex:
        L.append("")
        L.append(_row(["initial errors", "runs", "saturated", "left the domain", "converged", "most saturated steps",
                       "worst RMSE q after settling (rad)", "worst max abs e_q after settling (rad)"]))
        L.append(_row(["---"] * 8))
        for g, v in ex["groups"].items():
            L.append(_row([g, v["runs"], v["saturated"], v["domain_exits"],
                           "—" if v["converged"] is None else v["converged"], v["worst_saturated_steps"],
                           " / ".join(_e(x) for x in v["worst_late_rmse_q"]),
                           " / ".join(_e(x) for x in v.get("worst_late_max_e_q") or []) or "—"]))
        L.append("")
        st = ex.get("start")
        L.append("*boundary*: on ε₀ᵀ R ε₀ = 1 (± each axis and random directions), the loop the region certifies; "
                 "*as run*: the same points with the preset's disturbance, encoder and cold start; *outside xk*: the "
                 "axis points times k; converged = RMSE q after settling below "
                 f"{', '.join(_e(v) for v in ex['converged_below'])} rad."
                 + (f" The preset's initial error {st['initial_error'][:n]} rad has ε₀ᵀ R ε₀ = {st['eRe']:.3g}: "
                    + ("inside." if st["inside"] else "outside the region.") if st else ""))
        on = ex.get("saturation_onset") or []
        if on:
            found = [o for o in on if o["scale"]]
            L.append("")
            L.append("Where saturation really begins (the certified loop, bisection on the scale of each ± axis point of "
                     "the boundary): " + "; ".join(f"{o['direction']} at {o['scale']:.3g}×" if o["scale"] else
                                                  f"{o['direction']} beyond the range searched" for o in on)
                     + (f". The region is conservative by a factor {min(o['scale'] for o in found):.3g} or more in "
                        "these directions." if found else "."))
    L.append("")
    L.append("The region assumes: " + "; ".join(cr["assumes"]) + ".")
    L.append("")
    return L


def _not_proven_section(design: Mapping, exp: Mapping) -> list[str]:
    """design.json's ``not_proven``: what no certificate of this design covers, with the bounds' verdicts."""
    items = design.get("not_proven")
    if not items:
        return []
    return ["## What is not proven", "", "No certificate of this design covers (design.json `not_proven`):", ""] \
        + [f"- {s}" for s in items] + [""]


def _quantization_beside(design: Mapping, exp: Mapping, n: int) -> str:
    """The per-loop rounding bound of design.json beside the region's, when there is one."""
    qb = design.get("quantization_bound")
    if not qb:
        return "."
    out = (f"; the per-frozen-loop l1 bound of `quantization_bound` ({qb['counts']} counts/rev) is "
           f"{', '.join(f'{v:.3g}' for v in qb['e_q'])} rad, far tighter but only for each frozen loop")
    pr = ((exp.get("realistic") or {}).get((design.get("certified_region") or {}).get("preset") or "") or {})
    peak = ((((pr.get("entries") or {}).get("ts_pdc") or {}).get("after_settle")) or {}).get("max_abs_e_q")
    if peak and None not in peak:
        out += (f"; measured on the preset after settling (disturbance and rounding together): max |e_q| "
                f"{', '.join(f'{v:.3g}' for v in peak)} rad")
    return out + "."


#: The sections of REPORT.md, in order; each renders its lines from (design.json, experiment.json).
def _set_section(design: Mapping, exp: Mapping) -> list[str]:
    """The certificate over the set of ``[uncertainty]`` and the Monte Carlo over its members (nothing
    when the model declares no set)."""
    st, ov = design.get("set_certificate"), exp.get("over_set")
    if not st and not ov:
        return []
    n = int(design["n"])
    L = ["## Over the set of `[uncertainty]`", ""]
    rec = (ov or {}).get("set") or st.get("set") or {}
    par = rec.get("parameters") or {}
    sens = {k: v for k, v in (rec.get("sensing") or {}).items() if v}
    L.append("The set: " + (", ".join(f"{p} × [{lo:g}, {hi:g}]" for p, (lo, hi) in par.items()) or "the nominal plant")
             + (f" (tied: {', '.join('+'.join(g) for g in rec.get('tied') or [])})" if rec.get("tied") else "")
             + ("; " + ", ".join(f"{k} {v}" for k, v in sens.items()) if sens else "") + ".")
    L.append("")
    if st:
        if "per_delay" not in st:
            L.append(f"- **Certificate over the set: not made** ({st.get('reason')}).")
        for d, c in (st.get("per_delay") or {}).items():
            f = c["loop"]["velocity_filter_hz"]
            matrices = ("one Lyapunov matrix" if not c.get("parts") else
                        f"{c['lyapunov_matrices']} Lyapunov matrices, one per "
                        + ("plant and " if (st.get("lyapunov") or {}).get("per_plant") else "") + "piece of the filter range")
            verdict = (f"**certified** ({matrices}, decay {c['rho']:g} per sample"
                       + (f", ℓ2 gain from w to e_q ≤ {c['gamma']:.4g} rad/(N·m)" if c.get("gamma") else "") + ")"
                       if c["holds"] else f"**not certified**: {c.get('reason')}")
            L.append(f"- Delay {d}, filter {min(f):g}–{max(f):g} Hz, {len(st['plants'])} plants (nominal and the "
                     f"parameter box's vertices), {c['pairs']} frozen loops: {verdict}.")
        L.append(f"- Covers: {st['covers']}. Does not cover: {st['does_not_cover']}.")
        L.append("")
    if ov:
        s = ov["summary"]
        L.append(f"Monte Carlo over the set, laid over preset `{ov['preset']}`: {s['members']} members "
                 f"({s['vertices']} vertices of the set, then {ov['random_members']} drawn with seed {ov['seed']}); "
                 f"the design's set certificate covers {s['covered'].get('ts_pdc', 0)} of them. Each baseline runs "
                 "twice: with the gains tuned on the nominal preset, and with the gains tuned for the worst case "
                 "over a fixed sample of the set (below). RMSE and torque rate after settling; a run that "
                 "saturates after settling or diverges counts as failed and is left out of the statistics.")
        L.append("")
        tuned = ov.get("set_tuning") or {}
        if tuned:
            any_t = next(iter(tuned.values()))
            L.append(f"Tuned over the set: every baseline with the same search (a 36-point grid, then a coordinate "
                     f"search per joint) and the same budget of {any_t['evaluations']} or fewer gain evaluations, each "
                     f"scored by the worst member of the same sample (the set's vertices at the largest delay and the "
                     f"coarsest encoder, every placement):")
            L.append("")
            for c, t in tuned.items():
                g = ", ".join(f"{k} [{', '.join(f'{v:.4g}' for v in vals)}]" for k, vals in t["gains"].items())
                found = (f"worst RMSE q over the sample {t['score']:.3e} rad" if t.get("score") is not None
                         and math.isfinite(t["score"]) else
                         f"**nothing admissible found**: the best point still saturates after settling or diverges in "
                         f"{t.get('failed_members')} member(s) of the sample")
                L.append(f"- {_set_label(c + '_set')}: {g}; {found} ({t['evaluations']} evaluations, {t['runs']} runs).")
            L.append("")
        certs = ov.get("set_certificates") or {}
        if certs:
            L.append("The same set certificate run on each baseline (the PD and the PID as constant-gain PDCs on the "
                     "measured error and its integral; computed torque, with and without integral action, as the "
                     "inertia-scheduled PDC that cancels the model's A premises):")
            L.append("")
            for c, cert in certs.items():
                if not cert or "per_delay" not in cert:
                    L.append(f"- {_set_label(c)}: not made.")
                    continue
                L.append(f"- {_set_label(c)}: " + "; ".join(
                    f"delay {d}: " + ("certified" if v["holds"] else f"not certified (worst frozen radius "
                                                                     f"{v['worst_radius']:.4f})")
                    for d, v in cert["per_delay"].items()) + f"; covers {s['covered'].get(c, 0)} members.")
            L.append("")
        head = (["controller", "failed (of them covered)", "saturated after settling", "median domain-exit steps"]
                + [f"median q{j + 1}" for j in range(n)] + [f"worst q{j + 1}" for j in range(n)]
                + [f"median torque rate {j + 1}" for j in range(n)])
        L.append(_row(head))
        L.append(_row(["---"] * len(head)))
        for c, e in s["controllers"].items():
            cells = [_set_label(c),
                     f"{e['failed']} ({e['failed_covered']})", e["saturated_after_settle"],
                     f"{e['median_domain_exit_steps']:g}"]
            if "median_rmse_q" in e:
                cells += ([_e(v) for v in e["median_rmse_q"]] + [_e(v) for v in e["worst_rmse_q"]]
                          + [f"{v:.3g}" for v in e["median_torque_rate"]])
            else:
                cells += ["—"] * (3 * n)
            L.append(_row(cells))
        L.append("")
        targets = s.get("targets") or {}
        if targets:
            names = {"never_saturates": "never saturates after settling in any member",
                     "worst_rmse_at_most_every_set_tuned_baseline": "worst RMSE q per joint at most every baseline "
                                                                     "tuned over the set's (a difference under 5 % "
                                                                     "is a tie)",
                     "torque_rate_within_limit": "worst RMS torque rate within twice the PD tuned over the set's"}
            L.append("**Targets over the set** (the certified design):")
            L.append("")
            for key, t in targets.items():
                L.append(f"- {names.get(key, key)}: **{'met' if t['met'] else 'MISSED'}** ({t['detail']}).")
            L.append("")
        qb = design.get("quantization_bound")
        ts = s["controllers"].get("ts_pdc") or {}
        if qb and "worst_rmse_q" in ts:
            L.append(f"Encoder rounding, certified beside measured: the rounding of the coarsest encoder of the set "
                     f"({qb['counts']} counts/rev, ±{qb['step'] / 2:.3g} rad on every measured angle) adds at most "
                     f"|e_q| ≤ {', '.join(_e(v) for v in qb['e_q'])} rad and |command rate| ≤ "
                     f"{', '.join(f'{v:.3g}' for v in qb['torque_rate'])} N·m/s per joint, over every frozen loop of "
                     f"the set and every rounding sequence (lmi.quantization); measured over the members, the "
                     f"certified design's worst RMSE q is {', '.join(_e(v) for v in ts['worst_rmse_q'])} rad and its "
                     f"worst RMS torque rate {', '.join(f'{v:.3g}' for v in ts['worst_torque_rate'])} N·m/s "
                     "(disturbance and tracking included).")
            L.append("")
        if ov.get("figure"):
            L.append(f"![RMSE over the set]({ov['figure']})")
            L.append("")
        if ov.get("tradeoff_figure"):
            L.append("The family the robust design searched (every candidate's predicted RMSE on the nominal plant "
                     "against its predicted worst over the set; the chosen one ringed, and as measured):")
            L.append("")
            L.append(f"![nominal against worst case]({ov['tradeoff_figure']})")
            L.append("")
    return L


SECTIONS = (_header_section, _presets_section, _tab1_section, _figures_section, _hinf_section, _robustness_section,
            _monte_carlo_section, _set_section, _region_section, _not_proven_section, _design_section,
            _timings_section)


def render_report(design: Mapping, exp: Mapping) -> str:
    """REPORT.md from the design and the experiment dict (relative links to the figures beside it)."""
    return "\n".join(line for section in SECTIONS for line in section(design, exp))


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