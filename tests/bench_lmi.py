"""Benchmark of the lmi stage: ``python -m tests.bench_lmi [--scs-time-limit S] [--skip-scs]``.

For each shipped model (two-link; three-link if present) it builds the model through modelgen's CLI,
then runs the design with Clarabel and with SCS and prints build time (LMI assembly + conic build),
Clarabel's setup and solve times, status, ζ, max ‖F‖, the certificate margin and the worst sampled-loop modulus. Nothing is
asserted: a failed certificate or a size-guard refusal is printed as the outcome.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _model(toml: str, out: Path) -> dict | None:
    if not (ROOT / toml).exists():
        return None
    r = subprocess.run([sys.executable, "-m", "modelgen", "build", toml, "--out", str(out)], cwd=ROOT,
                       capture_output=True, text=True)
    if r.returncode:
        print(f"{toml}: modelgen failed: {r.stderr.strip()[:300]}")
        return None
    return json.loads((out / "model.json").read_text())


def _row(label: str, fn) -> None:
    from tsfuzzy.errors import ToolchainError

    t0 = time.perf_counter()
    try:
        d = fn()
    except ToolchainError as exc:
        print(f"  {label:<34} -> exit {exc.exit_code} after {time.perf_counter() - t0:.2f} s: "
              f"{str(exc)[:220]}")
        return
    s, c, sol = d["solver"], d["certificate"], d["sampled"]
    print(f"  {label:<34} build {s['build_time']:6.3f} s  setup {s.get('setup_time', 0.0):6.3f} s  "
          f"solve {s.get('solve_time', s['time']):7.3f} s  {s['status']:<18} "
          f"zeta {d['zeta']:.4g}  max|F| {d['gain_norm_max']:.4g}  cert margin {c['worst_margin']:.3g}  "
          f"ZOH |eig| {sol['worst_modulus']:.4f}")
    steps = "  ".join(f"{k} {v:.2f} s" for k, v in (d.get("times") or {}).items())
    print(f"  {'':<34} {d['certificate']['rule_pairs']} pairs checked, {d['size']['lmis']} LMIs built; {steps}; "
          f"whole stage {time.perf_counter() - t0:.1f} s")
    impl = d.get("implemented_certificate")
    if impl:
        print(f"  {'':<34} + implemented-loop certificate {impl['time']:.1f} s (gamma {impl['gamma']}); "
              f"whole stage {time.perf_counter() - t0:.1f} s (target for two_link: 5 s)")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scs-time-limit", type=float, default=30.0)
    ap.add_argument("--skip-scs", action="store_true")
    args = ap.parse_args()
    from lmi import synthesis
    from lmi.synthesis import design

    synthesis.SCS_TIME_LIMIT = args.scs_time_limit
    with tempfile.TemporaryDirectory() as tmp:
        for name in ("two_link", "three_link"):
            m = _model(f"models/{name}.toml", Path(tmp) / name)
            if m is None:
                print(f"{name}: no model")
                continue
            print(f"{name}: {len(m['A_vertices'])} A rules x {len(m['E_vertices'])} E rules")
            # the Theorem 1 synthesis (the shipped two-link file certifies a scheduled gain instead)
            synth = {"method": "theorem1", "scheduled_gain": False, "implemented_loop": False,
                     "implemented_rho": False, "sampled_hinf": True, "zeta": "minimize"}
            runs = [("the model file's own design", {}),
                    ("clarabel synthesis", synth),
                    ("clarabel, continuous H-inf only", {**synth, "sampled_hinf": False}),
                    ("clarabel as_printed", {**synth, "variant": "as_printed"}),
                    ("clarabel analysis PD[1000,30]", {**synth, "method": "certify",
                                                       "fixed_gain": {"kp": 1000.0, "kd": 30.0}})]
            if not args.skip_scs:
                runs.append((f"scs synthesis (<= {args.scs_time_limit:g} s)", {**synth, "solver": ["scs"]}))
            if name == "three_link":  # its file's own design; the synthesis variants are refused over
                runs = [runs[0],          # the polytope, and over the box by its indefinite E corners
                        ("full PDC synthesis on the box", {**synth, "premise_set": "box"})]
            for label, ov in runs:
                _row(label, lambda: design(m, ov))
        print("three_link target: the whole stage (model file's design) well under the pipeline's 5 min; "
              "build < 10 % of setup + solve")


if __name__ == "__main__":
    main()
