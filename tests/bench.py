"""``make bench``: speed figures of every stage. Nothing here is asserted; targets are printed beside.

Each stage's benchmark lives in its own module (``tests/bench_*.py``); this runs the model stage's
and then every other one that exists.
"""
from __future__ import annotations

import importlib
import pkgutil
import statistics
import subprocess
import sys
import tempfile
import time

TARGETS = {"two_link": 2.0, "three_link": 30.0}  # s, wall time of the model stage on 2 cores


def bench_modelgen(repeats: int = 3) -> None:
    from modelgen.model import build
    from modelgen.spec import load_model

    print("model stage (modelgen build): wall time")
    print(f"  {'model':<12} {'CLI wall [s]':>13} {'in-process [s]':>15} {'target [s]':>11}")
    for name, target in TARGETS.items():
        path = f"models/{name}.toml"
        cli = []
        with tempfile.TemporaryDirectory() as tmp:
            for _ in range(repeats):
                t0 = time.perf_counter()
                subprocess.run([sys.executable, "-m", "modelgen", "build", path, "--out", tmp],
                               check=True, stdout=subprocess.DEVNULL)
                cli.append(time.perf_counter() - t0)
        inproc = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            build(load_model(path))
            inproc.append(time.perf_counter() - t0)
        print(f"  {name:<12} {statistics.median(cli):13.2f} {statistics.median(inproc):15.2f} {target:11.1f}")
    print(f"  (median of {repeats}; CLI includes interpreter start and imports)")


def main() -> int:
    bench_modelgen()
    import tests
    for mod in sorted(m.name for m in pkgutil.iter_modules(tests.__path__) if m.name.startswith("bench_")):
        print()
        module = importlib.import_module(f"tests.{mod}")
        if hasattr(module, "main"):
            module.main()
    return 0


if __name__ == "__main__":
    sys.exit(main())
