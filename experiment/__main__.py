"""``python -m experiment build/<name>/design.json``: the certified design against both baselines, any arm.

Runs the C closed-loop harness (:mod:`harness`) on the model's ``[scenario]`` and around it,
and writes, together and only when everything succeeded (``tsfuzzy.fileio.staged_files``; earlier
outputs stay intact otherwise), into ``build/<name>/``:

* ``REPORT.md``, titled by the model's name and description: Tab. 1 (RMSE of q, dq) of the certified
  design beside both baselines, and beside the seed paper's published numbers only for the seed's arm
  (:func:`experiment.report.seed_arm`: the shipped seed model's robot parameters and the seed's path;
  any other arm's report says why not), what to try next when a target is missed, the figures, the H∞
  check, the robustness table, the Monte Carlo summary and the design summary;
* the figures of :mod:`experiment.figures` (``path.png``, ``joint_angles.png``, ``angle_errors.png``,
  ``joint_velocities.png``, ``velocity_errors.png``, ``torques.png``, ``memberships.png``,
  ``eigenvalues.png``);
* ``experiment.json``: every number of the tables (schema ``tsfuzzy.experiment/1``).

It never writes ``report.json`` or the trajectory CSVs of the harness stage; its own runs go to
temporary folders.

Options
-------
--out DIR        where REPORT.md, the figures and experiment.json go (default: the folder of design.json)
--generated DIR  the generated C (default: generated/<name>)
--set KEY=VALUE  override a [scenario] key for every run, VALUE in TOML (repeatable), e.g. --set duration=2
--runs N         Monte Carlo runs (default 200; 0 skips the stage)
--seed S         seed of the Monte Carlo draws (default 0)
--workers W      processes running the harness (default 2)
--scheduler ADDRESS
                 run the batches of harness runs (tuning, sweeps, robustness, Monte Carlo) on the Dask
                 distributed scheduler at ADDRESS (tcp://HOST:PORT; "local": a LocalCluster of W
                 processes) instead of the local pool; the scheduler and every worker need this package
                 (same version) and `distributed` (pip install 'tsfuzzy-codegen[cluster]'); the compiled
                 harness is shipped to the workers, no shared filesystem is needed; exit 2 when the
                 cluster cannot be reached or a worker lacks the package, within about 10 s
--no-tune        skip the baseline tuning (grid + local search per baseline, on the scenario and on each
                 [scenario.presets] table) and the presets' tables
--docs DIR       also write DIR/<name>_REPORT.md and DIR/<name>_path.png (the committed example, docs/)

Exit codes: 0 success; 2 bad design.json or option, or an unreachable --scheduler (nothing written);
4 the C does not compile or the harness fails (nothing written).

What each stage runs: ``docs/experiment.md``. Python API: :mod:`experiment` (``run_experiment``,
``monte_carlo_cases`` + ``run_cases`` for any batch of scenario overrides, ``vertex_analysis``).
"""
from __future__ import annotations

import sys
from typing import Sequence

from harness import parse_overrides
from tsfuzzy.cli import Parser, run
from tsfuzzy.errors import ModelError

from .run import run_experiment


def main(argv: Sequence[str]) -> int:
    ap = Parser(prog="python -m experiment", description=__doc__.split("\n")[0])
    ap.add_argument("design", help="build/<name>/design.json")
    ap.add_argument("--out", help="output folder (default: the folder of design.json)")
    ap.add_argument("--generated", help="generated C folder (default: generated/<name>)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a [scenario] key")
    ap.add_argument("--runs", type=int, default=200, help="Monte Carlo runs (0 = skip)")
    ap.add_argument("--seed", type=int, default=0, help="Monte Carlo seed")
    ap.add_argument("--workers", type=int, default=2, help="harness processes")
    ap.add_argument("--scheduler", metavar="ADDRESS",
                    help="Dask distributed scheduler (tcp://HOST:PORT, or 'local') instead of the process pool")
    ap.add_argument("--no-tune", action="store_true", help="skip the baseline tuning and the presets' tables")
    ap.add_argument("--docs", help="also copy REPORT.md and the path figure to DIR/<name>_REPORT.md, <name>_path.png")
    args = ap.parse_args(argv)
    # the options' own errors before any work, each with its fix
    if args.runs < 0:
        raise ModelError(f"must be >= 0, got {args.runs}; give 0 to skip the Monte Carlo runs, or the number of "
                         "runs (default 200)", where="command line: --runs")
    if args.workers < 1:
        raise ModelError(f"must be >= 1, got {args.workers}; give the number of harness processes (default 2, "
                         "at most the cores you can use)", where="command line: --workers")
    if args.seed < 0:
        raise ModelError(f"must be >= 0, got {args.seed}; give any non-negative integer (default 0)",
                         where="command line: --seed")
    run_experiment(args.design, out_dir=args.out, gen_dir=args.generated, overrides=parse_overrides(args.set),
                   runs=args.runs, seed=args.seed, workers=args.workers, scheduler=args.scheduler,
                   set_args=args.set, docs_dir=args.docs, tune=not args.no_tune)
    return 0


if __name__ == "__main__":
    sys.exit(run(main))
