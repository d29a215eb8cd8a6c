"""Command line: ``python -m lmi MODEL_JSON --out DIR [--set KEY=VALUE ...]``.

Reads ``model.json`` (from ``python -m modelgen build``), designs and certifies the gains, checks the
sampled loop, and writes ``DIR/design.json`` atomically (nothing is written on failure, so an earlier
design stays). ``--set`` overrides one ``[design]`` key (the value is parsed as TOML, e.g.
``--set alpha=2``, ``--set variant='"as_printed"'`` or ``--set variant=as_printed``), for experiments
without editing the model file. Exit codes: 0 ok, 2 bad input or option (``error: <model file>: [design].<key>: …``,
the model file being model.json's ``model_file``), 3 infeasible / certificate or sampled check
failed / solver failure.
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from tsfuzzy.cli import Parser, parse_overrides, run
from tsfuzzy.errors import ModelError, ToolchainError
from tsfuzzy.fileio import atomic_write_json


def summary(d: dict) -> str:
    c, s, sol = d["certificate"], d["sampled"], d["solver"]
    lines = [
        f"lmi: {d.get('name', '?')}: {d['variant']} Theorem 1, {d['mode']}, "
        f"{c['rule_pairs']} rule pairs — certificate holds",
        f"  zeta = {d['zeta']:.6g}   alpha = {d['alpha']:.6g}   max ||F_ik|| = {d['gain_norm_max']:.6g}",
        f"  worst certificate margin = {c['worst_margin']:.3g} (pair {c['worst_pair']}, scaled "
        f"eigenvalue; raw {c['worst_max_eig_unscaled']:.3g})",
        f"  worst sampled-loop |eig| = {s['worst_modulus']:.6f} at dt = {s['dt']} s"
        f"{' (default: no [scenario].dt)' if s.get('dt_source', '[scenario].dt') != '[scenario].dt' else ''} "
        f"(pair {s['worst_pair']}, "
        f"limit {s['rho_max']}); static disturbance gain {s['static_disturbance_gain']:.3g} rad/(N m)",
        *([f"  worst sampled-loop l2 gain (frequency sweep) = {s['hinf_worst']:.6g} (pair "
           f"{s['hinf_worst_pair']}, {s['hinf_worst_frequency']:.4g} rad/s); "
           + ("bounded by zeta ([design].sampled_hinf)" if s.get("hinf_designed") else
              f"{'above' if s['hinf_worst'] > d['zeta'] else 'below'} zeta, not designed for "
              f"([design].sampled_hinf = false)")] if "hinf_worst" in s else []),
        f"  solver {sol['name']} ({sol.get('interface', '')}): {sol['status']}, build {sol['build_time']:.3f} s, "
        f"setup {sol.get('setup_time', 0.0):.3f} s, solve {sol.get('solve_time', sol['time']):.3f} s"
        + (f", {sol['iterations']} iterations" if sol.get('iterations') is not None else ""),
    ]
    impl = d.get("implemented_certificate")
    if impl:
        lp = impl["loop"]
        lines.append(f"  loop as implemented ([design].implemented_loop): delay {lp['delay_steps']}, velocity "
                     f"{lp['velocity']}, filter {lp['velocity_filter_hz']:g} Hz"
                     + (f", the controller's own low-pass {lp['velocity_lowpass_hz']:g} Hz" if lp.get("velocity_lowpass_hz") else "")
                     + f", {impl['pairs']} frozen vertex loops, "
                     f"one Lyapunov matrix: decay {impl['rho']:g} per sample, l2 gain <= "
                     + ("(not proved)" if impl["gamma"] is None else
                        f"{impl['gamma']:.4g} from w [N m] to {impl.get('performance_output', 'e_q')}")
                     + f" (worst frozen radius {impl['worst_radius']:.4f}, proof margin {impl['worst_margin']:.3g}, "
                       f"{impl['time']:.1f} s)")
    rd = d.get("robust_design")
    if rd:
        ch = rd["chosen"]
        lines.append(f"  robust design (method = \"robust\"): omega {', '.join(f'{w:g}' for w in ch['omega'])} 1/s, "
                     f"damping {ch['damping'][0]:g}, integral ratio {(ch.get('integral') or [0])[0]:g}"
                     + (f", velocity low-pass {ch['velocity_lowpass_hz']:g} Hz" if ch.get("velocity_lowpass_hz") else "")
                     + f", from {len(rd['candidates'])} candidates ({rd['time']:.1f} s)")
    st = d.get("set_certificate")
    if st:
        lines.append(set_line(st))
    qb = d.get("quantization_bound")
    if qb:
        lines.append(f"  encoder rounding ({qb['counts']} counts/rev, +-{qb['step'] / 2:.3g} rad): adds at most |e_q| "
                     f"{', '.join(f'{v:.3g}' for v in qb['e_q'])} rad and |command rate| "
                     f"{', '.join(f'{v:.3g}' for v in qb['torque_rate'])} N m/s over the set's frozen loops")
    sb = d.get("sampled_blend")
    if sb:
        lines.append("  sampled blend (the premises moving): " + (
            f"not bounded ({sb['reason']})" if "reason" in sb else
            ("the certificate's P holds for it" if sb["holds"] else
             f"the certificate's P does NOT hold for it: |Delta| <= {sb['delta_total']['P']:.3g} in the norm of P, "
             f"tolerated {max(t['delta'] for t in sb['tolerance']['P']):.3g} (ratio {sb['ratio']:.3g})")
            + (f" ({sb['time']['total']:.1f} s)" if isinstance(sb.get("time"), dict) else "")))
    mp = d.get("measured_premises")
    if mp:
        lines.append("  measured premises (memberships of the measured state): " + (
            f"not bounded ({mp['reason']})" if "reason" in mp else
            ("the certificate's P holds for the gain mismatch" if mp["holds"] else
             f"the certificate's P does NOT hold for the gain mismatch (ratio {mp['ratio']:.3g}; the rounding alone "
             f"{mp['rounding_only']['ratio']:.3g})")
            + f"; feedforward error <= {', '.join(f'{v:.3g}' for v in mp['feedforward_mismatch']['while_acting'])} N m"))
    cr = d.get("certified_region")
    if cr:
        lines.append(region_line(cr))
    syn = d.get("implemented_synthesis")
    if syn:
        lines.append(f"  implemented-loop synthesis (method = \"refine\", from {syn['start']}): least gamma "
                     f"(before the certificate's rounding) {syn['gamma_start']:.4g} -> {syn['gamma']:.4g} rad/(N m) "
                     f"in {syn['rounds']} rounds "
                     f"({syn['stopped']}; {syn['time']:.1f} s)")
    if d["variant"] == "as_printed":
        h = c["hinf_true_channel"]
        lines.append(f"  as printed: the H-inf bound for the real disturbance channel "
                     f"{'holds' if h['holds_at_zeta'] else 'does NOT hold'} at this zeta; "
                     f"smallest zeta proven for it: {h['smallest_zeta']}")
    return "\n".join(lines)


def region_line(cr: dict) -> str:
    """One line on the certified region under the torque limit."""
    if not cr["holds"]:
        return f"  certified region under the torque limit: none ({cr['reason']})"
    return (f"  certified region under the torque limit (preset {cr['preset']}): initial angle errors up to "
            f"{', '.join(f'{v:.3g}' for v in cr['max_angle_error'])} rad alone never saturate (warm start; "
            f"feedforward <= {', '.join(f'{v:.3g}' for v in cr['feedforward'])} N m; "
            + ("the cold start, no torque in the first period, leaves a smaller ellipse" if cr["cold_start"]["admitted"]
               else "the cold start, no torque in the first period, is outside: sqrt V "
                    f"{cr['cold_start']['sqrt_V']:.3g} of {cr['cold_start']['sqrt_level']:.3g}")
            + ")")


def set_line(st: dict) -> str:
    """One line on the certificate over the set of [uncertainty]."""
    head = f"  over the set ([uncertainty]: {len(st['plants'])} plants"
    if "per_delay" not in st:
        return f"{head}): NOT certified: {st['reason']}"
    parts = []
    for delay, c in st["per_delay"].items():
        f = c["loop"]["velocity_filter_hz"]
        parts.append(f"delay {delay}, filter {min(f):g}-{max(f):g} Hz: "
                     + (f"certified, l2 gain <= {c['gamma']:.4g}" if c["holds"] and c["gamma"] is not None else
                        "decay certified" if c["holds"] else f"NOT certified (worst frozen radius {c['worst_radius']:.4f})")
                     + f" ({c['pairs']} loops"
                     + (f", {c['lyapunov_matrices']} Lyapunov matrices" if c.get("parts") else "")
                     + f", {c['time']:.1f} s)")
    verdict = "" if st["holds"] else f"; {st['reason']}"
    return f"{head}) " + "; ".join(parts) + verdict


def warn_deprecated(model: dict, overrides: dict, model_file: str) -> None:
    """One ``warning: <file>: [design].<key>: …`` line on stderr per deprecated key of the design."""
    from .options import parse_design, set_arguments
    raw = {**(model.get("design") or {}), **overrides}
    opts = parse_design(raw, model.get("scenario"), len(model.get("state") or ()) // 2,
                        **set_arguments(model))
    for note in opts.deprecations:
        print(f"warning: {model_file}: {note}", file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    ap = Parser(prog="python -m lmi", description=__doc__.splitlines()[0])
    ap.add_argument("model", help="model.json written by `python -m modelgen build`")
    ap.add_argument("--out", required=True, help="folder for design.json")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override a [design] key (TOML value)")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    path = Path(args.model)
    try:
        model = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise ModelError(f"cannot read: {exc}", where=str(path)) from None
    if not isinstance(model, dict):
        raise ModelError("not a JSON object", where=str(path))
    from .options import in_file
    from .set_certificate import local_workers
    from .synthesis import design  # imports cvxpy: after the cheap checks
    # errors name the model file like every other stage: `<file>: [design].alpha: …` (model.json's
    # model_file, the path modelgen was given; this model.json when it has none)
    model_file = str(model.get("model_file") or path)
    overrides = parse_overrides(args.set, "[design]")
    try:
        warn_deprecated(model, overrides, model_file)
        d = design(model, overrides, workers=local_workers())
    except ToolchainError as exc:  # exit 2 or 3: located in the model file when it names a [design] key
        raise in_file(exc, model_file) from None
    dest = atomic_write_json(Path(args.out) / "design.json", d)
    print(summary(d))
    print(f"  wrote {dest} ({time.perf_counter() - t0:.2f} s in total)")
    return 0


if __name__ == "__main__":
    # tsfuzzy.cli.run: a ToolchainError prints `error: …` on stderr and returns its exit code, as in
    # every other stage (numerical failures of a solution are DesignErrors, see lmi.synthesis).
    sys.exit(run(main))
