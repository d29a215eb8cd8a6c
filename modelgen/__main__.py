"""``python -m modelgen``: build, check and compare T-S descriptor models.

Commands
--------
build MODEL --out DIR    derive the model, write DIR/model.json, DIR/model.md, DIR/model.tex
check MODEL              prove the derivation identities and print each check
compare MODEL HAND.py    compare a hand-written E, A with the derived ones, entry by entry
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

from . import render
from .checks import compare_descriptor, load_hand_model, run_checks
from tsfuzzy.cli import Parser, run, say
from tsfuzzy.fileio import dumps_json, staged_files
from .model import build, to_json
from .spec import load_model



def _summary(model) -> None:
    pA, pE = len(model.A_ts.premises), len(model.E_ts.premises)
    say(f"  premises: {pA} in A, {pE} in E -> {model.A_ts.rules} x {model.E_ts.rules} rules "
        f"(standard form x' = E^-1 A x: {model.standard.premises} premises, {model.standard.rules} rules)")
    for p in model.premises:
        b = p.bound
        say(f"    {p.name} [{p.matrix}({p.entry[0] + 1},{p.entry[1] + 1})] = {p.expr}")
        say(f"        in [{b.lo:.6g}, {b.hi:.6g}]  ({b.method}; gap to sampled {b.gap_lo:.1e} / {b.gap_hi:.1e})")


def cmd_build(args) -> int:
    t0 = time.perf_counter()
    spec = load_model(args.model)
    say(f"modelgen: {spec.path} ({spec.name}, n = {spec.n})")
    model = build(spec, progress=say)
    _summary(model)
    out = Path(args.out or f"build/{spec.name}")
    with staged_files(out, last="model.json") as tmp:
        (tmp / "model.json").write_text(dumps_json(to_json(model)), encoding="utf-8")
        (tmp / "model.md").write_text(render.markdown(model), encoding="utf-8")
        (tmp / "model.tex").write_text(render.latex(model), encoding="utf-8")
    say(f"  wrote {out}/model.json, model.md, model.tex  [{time.perf_counter() - t0:.2f} s]")
    return 0


def cmd_check(args) -> int:
    spec = load_model(args.model)
    say(f"modelgen check: {spec.path}")
    model = build(spec)
    checks = run_checks(model)
    for c in checks:
        say(f"  [{'ok' if c.ok else 'FAIL'}] {c.name}: {c.detail}")
    failed = [c for c in checks if not c.ok]
    say(f"  {len(checks) - len(failed)}/{len(checks)} checks proved")
    return 1 if failed else 0


def cmd_compare(args) -> int:
    spec = load_model(args.model)
    model = build(spec)
    hand = load_hand_model(args.hand)
    mismatches = compare_descriptor(model, hand)
    say(f"modelgen compare: {args.hand} against the model derived from {spec.path}")
    if not mismatches:
        say("  every entry of E and A agrees symbolically")
        return 0
    for m in mismatches:
        here = "vanishes" if m.vanishes_here else "does not vanish"
        say(f"  {m.matrix}({m.row},{m.col}): given {m.given}, derived {m.derived}")
        say(f"      given - derived = {m.difference}  ({here} at this model's parameter values)")
    say(f"  {len(mismatches)} mismatching entr{'y' if len(mismatches) == 1 else 'ies'}")
    return 1


def main(argv) -> int:
    parser = Parser(prog="python -m modelgen", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="cmd", required=True)
    b = sub.add_parser("build", help="derive the T-S model and write model.json")
    b.add_argument("model")
    b.add_argument("--out", help="output folder (default build/<name>)")
    c = sub.add_parser("check", help="prove the derivation identities")
    c.add_argument("model")
    m = sub.add_parser("compare", help="compare a hand-written descriptor model")
    m.add_argument("model")
    m.add_argument("hand")
    args = parser.parse_args(argv)
    return {"build": cmd_build, "check": cmd_check, "compare": cmd_compare}[args.cmd](args)


if __name__ == "__main__":
    sys.exit(run(main))
