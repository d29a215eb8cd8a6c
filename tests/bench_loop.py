"""``python -m tests.bench_loop`` (also part of ``make bench``): the closed loop and the pipeline.

1. The whole pipeline for a model, stage by stage through its command lines into a fresh temporary
   folder (modelgen → lmi → codegen → harness, the harness stage including its cold compile):
   wall time per stage and in total; target under 30 s for two links.
2. The C closed loop, 20 s at 1 kHz (20,000 steps: reference, controller, saturation, disturbance,
   RK4 plant step), per controller: median and minimum over repeated runs of the loop alone
   (``wall_s`` of report.json, -O2); target under 20 ms.
3. The Python reference simulation of the same loop (``harness/simulate.py``, the CasADi VM), and
   the ratio Python / C.

Nothing is asserted; the figures are printed beside their targets.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

PIPELINE_TARGET_S = 30.0
LOOP_TARGET_MS = 20.0


def _stage(args: list[str]) -> float:
    env = {**os.environ, "PYTHONPATH": str(Path.cwd())}
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, *args], capture_output=True, text=True, env=env)
    dt = time.perf_counter() - t0
    if r.returncode != 0:
        raise SystemExit(f"bench_loop: {' '.join(args)} failed ({r.returncode}):\n{r.stdout}{r.stderr}")
    return dt


def bench_pipeline(model: str, tmp: Path) -> tuple[Path, Path]:
    """Run every stage into ``tmp``; print the wall times; return (design.json, generated folder)."""
    name = Path(model).stem
    build, gen = tmp / "build" / name, tmp / "generated" / name
    stages = [
        ("modelgen", ["-m", "modelgen", "build", model, "--out", str(build)]),
        ("lmi", ["-m", "lmi", str(build / "model.json"), "--out", str(build)]),
        ("codegen", ["-m", "codegen", str(build / "design.json"), "--out", str(gen)]),
        ("harness", ["-m", "harness", str(build / "design.json"), "--generated", str(gen)]),
    ]
    print(f"pipeline ({model}, fresh folder, each stage through its command line): wall time")
    total = 0.0
    for label, args in stages:
        dt = _stage(args)
        total += dt
        print(f"  {label:<10} {dt:7.2f} s")
    print(f"  {'total':<10} {total:7.2f} s   (target < {PIPELINE_TARGET_S:g} s; includes 4 interpreter starts"
          " and the harness's cold compile)")
    return build / "design.json", gen


def bench_loop(design_path: Path, gen: Path, tmp: Path, repeats: int, python_controllers: list[str]) -> None:
    from codegen.functions import build_functions
    from harness import CONTROLLERS, run_harness, scenario_with
    from harness.simulate import simulate

    design = json.loads(design_path.read_text())
    scn = scenario_with(design, {"duration": 20.0, "dt": 0.001})
    res = run_harness(design, scn, out_dir=tmp / "loop", gen_dir=gen, repeats=repeats, csv=False)
    fns = build_functions(design)
    print()
    print(f"closed loop, {scn.duration:g} s at {1 / scn.dt:g} Hz ({scn.steps} steps), C -O2 "
          f"(median / min of {repeats} runs) beside the Python reference simulation")
    print(f"  {'controller':<16} {'C median [ms]':>13} {'C min [ms]':>10} {'per step [us]':>13} "
          f"{'Python [s]':>10} {'Python/C':>9} {'target C [ms]':>13}")
    for e in res.report["controllers"]:
        c = e["controller"]
        med, mn = e["wall_s"], e["wall_s_min"]
        if c in python_controllers:
            py = simulate(fns, scn, c).wall_s
            pys, ratio = f"{py:10.2f}", f"{py / med:8.0f}x"
        else:
            pys, ratio = f"{'-':>10}", f"{'-':>9}"
        print(f"  {c:<16} {med * 1e3:13.2f} {mn * 1e3:10.2f} {med / scn.steps * 1e6:13.3f} {pys} {ratio} "
              f"{LOOP_TARGET_MS:13g}")
    print(f"  (C: the loop alone, recording into memory; Python: the same loop through the CasADi VM; "
          f"controllers: {', '.join(CONTROLLERS)})")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tests.bench_loop", description=__doc__.split("\n")[0])
    ap.add_argument("--model", default="models/two_link.toml")
    ap.add_argument("--repeats", type=int, default=21, help="C loop runs per controller (median)")
    ap.add_argument("--python", default="ts_pdc",
                    help="comma-separated controllers to time in Python too (about 8 s each for 20 s)")
    args = ap.parse_args(argv if argv is not None else [])
    with tempfile.TemporaryDirectory(prefix="bench_loop.") as tmp:
        tmp = Path(tmp)
        design, gen = bench_pipeline(args.model, tmp)
        bench_loop(design, gen, tmp, args.repeats, [c for c in args.python.split(",") if c])
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
