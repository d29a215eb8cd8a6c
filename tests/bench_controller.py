"""Speed of the controller: generated C (-O2) vs the CasADi VM from Python vs the numpy implementation.

    python -m tests.bench_controller [--calls 5000] [--repeats 201]

Builds the design as the tests do (models/two_link.toml → modelgen → ``python -m lmi``, or the
design.json named by TSFUZZY_DESIGN), generates the C into a scratch folder, and prints ns per call
(every repeat cycles over 64 random in-domain points), the ratios, and the work-array and stack sizes.
For the C it prints the fastest repeat and the median: on a shared virtual machine other tenants add
time to some repeats (the same binary measured 150 and 300 ns medians minutes apart), never take it
away, so the fastest of many short repeats is the estimate of what the code costs, and the median
says how noisy the machine was. The target is compared with the fastest. Targets (issue 4): C <
150 ns per call, ≥ 500x faster than numpy. Nothing is asserted here.
"""
from __future__ import annotations

import argparse
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


from tests.test_codegen import CFLAGS, design_json, design_source, random_points, stack_usage, write_generated

BENCH_C = r"""
#define _POSIX_C_SOURCE 199309L
#include "{name}.h"
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#define K 64
static double now(void) {{ struct timespec t; clock_gettime(CLOCK_MONOTONIC, &t); return t.tv_sec * 1e9 + t.tv_nsec; }}
static int cmp(const void *a, const void *b) {{ double d = *(const double *)a - *(const double *)b; return (d > 0) - (d < 0); }}
int main(int argc, char **argv) {{
  static double x[K][{N}_NX], xr[K][{N}_NX], dxr[K][{N}_NX];
  long calls = atol(argv[1]); int reps = atoi(argv[2]), r, k, j; long c;
  double times[1000], u[{N}_N]; volatile double sink = 0;
  FILE *f = fopen(argv[3], "rb");
  if (!f || fread(x, sizeof x, 1, f) != 1 || fread(xr, sizeof xr, 1, f) != 1 || fread(dxr, sizeof dxr, 1, f) != 1) return 1;
  fclose(f);
  (void)argc;
  for (r = 0; r < reps && r < 1000; ++r) {{
    double t0 = now();
    for (c = 0, k = 0; c < calls; ++c, k = (k + 1) & (K - 1)) {{
      sink += {name}_{fn}(x[k], xr[k], dxr[k], u);
      for (j = 0; j < {N}_N; ++j) sink += u[j];
    }}
    times[r] = (now() - t0) / calls;
  }}
  qsort(times, reps, sizeof times[0], cmp);
  printf("%.2f %.2f\n", times[0], times[reps / 2]);
  return sink == 12345.678;
}}
"""


def _median_ns(fn, args_list, repeats: int, calls: int) -> float:
    per = []
    for _ in range(repeats):
        t0 = time.perf_counter_ns()
        for i in range(calls):
            fn(*args_list[i % len(args_list)])
        per.append((time.perf_counter_ns() - t0) / calls)
    return statistics.median(per)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=5000, help="C calls per repeat")
    ap.add_argument("--repeats", type=int, default=201, help="C repeats (at most 1000)")
    args = ap.parse_args(argv)
    kind, info = design_source()
    if kind is None:
        print(f"bench_controller: skipped: {info}")
        return 0
    design = design_json()
    from codegen.functions import build_functions
    from codegen.reference_np import NumpyController

    fns = build_functions(design)
    name, N = fns.name, fns.name.upper()
    X, XR, DXR = random_points(design, 64, seed=11)
    with tempfile.TemporaryDirectory(prefix="bench_ctrl_") as tmp:
        tmp = Path(tmp)
        files = write_generated(design, tmp / "gen")
        (tmp / "pts.bin").write_bytes(X.tobytes() + XR.tobytes() + DXR.tobytes())
        c_ns = {}
        for fn in ("controller", "pd_controller", "ct_controller"):
            src = tmp / f"bench_{fn}.c"
            src.write_text(BENCH_C.format(name=name, N=N, fn=fn))
            exe = tmp / f"bench_{fn}"
            srcs = sorted(str(p) for p in (tmp / "gen").glob("*.c"))
            subprocess.run(["gcc", *CFLAGS, f"-I{tmp / 'gen'}", str(src), *srcs, "-lm", "-o", str(exe)], check=True)
            out = subprocess.run([str(exe), str(args.calls), str(args.repeats), str(tmp / "pts.bin")],
                                 capture_output=True, text=True, check=True).stdout
            c_ns[fn] = tuple(float(v) for v in out.split())   # (fastest, median)
        stack = stack_usage(tmp / "gen", tmp, name)
        work = {m.group(1): int(m.group(2)) for m in
                re.finditer(rf"#define {N}_WORK_BYTES_(\w+) (\d+)", files[f"{name}.h"])}
    pts = list(zip(X, XR, DXR))
    vm_ns = _median_ns(fns.controller, pts, 7, 2000)
    ref = NumpyController(design)
    np_ns = _median_ns(ref, pts, 7, 500)
    ctrl = c_ns["controller"][0]
    print(f"controller of {name} ({fns.controller.n_instructions()} CasADi instructions), "
          f"gcc {' '.join(CFLAGS[:2])}, ns per call, C: fastest / median of {args.repeats} repeats of "
          f"{args.calls} calls; Python: median:")
    for fn, label, note in (("controller", "T-S PDC + feedforward", "   (target < 150 ns)"),
                            ("pd_controller", "PD + feedforward     ", ""),
                            ("ct_controller", "computed torque      ", "")):
        fast, med = c_ns[fn]
        print(f"  C  {label}  {fast:8.1f} / {med:8.1f} ns{note}")
    print(f"  CasADi VM from Python     {vm_ns:10.1f} ns   ({vm_ns / ctrl:7.0f}x the fastest C)")
    print(f"  numpy implementation      {np_ns:10.1f} ns   ({np_ns / ctrl:7.0f}x the fastest C; target >= 500x)")
    print("memory per call (bytes): wrapper work arrays (header <NAME>_WORK_BYTES_*) / "
          "measured stack, gcc -O2 -fstack-usage (wrapper + CasADi frames)")
    for fn, b in stack.items():
        print(f"  {fn:<14} work {work.get(fn.upper(), 0):5d}   stack {b:5d}   (target < 4096)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
