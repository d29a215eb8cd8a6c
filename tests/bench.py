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


def bench_three_link_controller() -> None:
    """The three-link controller (issue 11 target: <= 1 us per call at -O2), on its model file's own
    design: modelgen and lmi into a scratch folder, then tests.bench_controller on that design.json."""
    import os

    print("three-link controller (target <= 1000 ns per call; the two-link target below does not apply)")
    with tempfile.TemporaryDirectory() as tmp:
        for args in (["-m", "modelgen", "build", "models/three_link.toml", "--out", tmp],
                     ["-m", "lmi", f"{tmp}/model.json", "--out", tmp]):
            subprocess.run([sys.executable, *args], check=True, stdout=subprocess.DEVNULL)
        subprocess.run([sys.executable, "-m", "tests.bench_controller"], check=True,
                       env={**os.environ, "TSFUZZY_DESIGN": f"{tmp}/design.json"})


def main() -> int:
    bench_modelgen()
    print()
    bench_three_link_controller()
    import tests
    for mod in sorted(m.name for m in pkgutil.iter_modules(tests.__path__) if m.name.startswith("bench_")):
        print()
        module = importlib.import_module(f"tests.{mod}")
        if hasattr(module, "main"):
            module.main()
    return 0


if __name__ == "__main__":
    sys.exit(main())
