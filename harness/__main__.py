"""``python -m harness build/<name>/design.json``: the C closed loop for every controller.

Compiles ``harness/harness.c`` against ``generated/<name>/`` into ``build/<name>/harness`` (cached:
rebuilt only when a source, the flags or the compiler change), writes the scenario for it (a small
text file and the disturbance samples, see :mod:`harness.scenario`), runs it, and writes, together
and only when everything succeeded (earlier outputs stay intact otherwise):

* ``build/<name>/report.json``: ``{"schema", "name", "model_sha256", "scenario", "plant_params",
  "harness", "controllers": [entry, ...]}`` with one entry per controller (``ts_pdc`` the certified
  T-S design with its integral state, ``pd`` feedforward + PD, ``computed_torque``, ``pid`` feedforward +
  PID, ``ct_pid`` computed torque with integral action), each with the keys of docs/design.md §14
  (``controller``, ``dt``, ``duration``, ``steps``, ``rmse_q``, ``rmse_dq``, ``max_abs_u``,
  ``domain_exits``, ``wall_s``; ``rmse_*`` and ``max_abs_u`` per joint) plus ``saturated_steps``,
  ``nonfinite_steps``, ``diverged``, ``diverged_at``, ``repeats``, ``wall_s_min``;
* ``build/<name>/trajectory_<controller>.csv``: ``t, q.., dq.., q_r.., dq_r.., u.., status``;
* ``build/<name>/tracking.png``: the reference, the tracking error per joint and the torques.

The loop itself is documented at the top of ``harness/harness.c``; ``harness/simulate.py`` is the
same loop in Python.

Options
-------
--out DIR            where report.json and the CSVs go (default: the folder of design.json)
--generated DIR      the generated C (default: generated/<name>)
--preset NAME        start from the model file's [scenario.presets.NAME] (e.g. realistic)
--set KEY=VALUE      override a [scenario] key, VALUE in TOML syntax (repeatable), e.g.
                     --set duration=2 --set 'initial_error=[0.1,0,0,0]' --set mismatch.m2=1.5
                     --set sensing.encoder_counts=131072 --set sensing.delay_steps=1
--controllers LIST   comma-separated subset of ts_pdc,pd,computed_torque,pid,ct_pid (default: all)
--repeats R          run each loop R times and report the median wall time (default 1)
--no-csv             skip the trajectory files (and the plot)
--no-plot            skip build/<name>/tracking.png (reference, error per joint, torques)
--cflags FLAGS       compiler flags instead of -O2 (e.g. "-O2 -fsanitize=address,undefined")

Exit codes: 0 success; 2 bad design.json or scenario option (nothing written); 4 the C does not
compile, or the harness fails (nothing written).
"""
from __future__ import annotations

import sys
from pathlib import Path
from typing import Mapping, Sequence

from codegen.functions import load_design
from tsfuzzy import cli
from tsfuzzy.cli import merge, run, say
from tsfuzzy.errors import ModelError

from .build import DEFAULT_CFLAGS
from .describe import sensing_text
from .run import CONTROLLERS, parse_overrides, preset, run_harness, scenario_with


def _fmt_vec(v) -> str:
    return " ".join("    null" if x is None else f"{x:8.2e}" for x in v)


def print_report(report: Mapping) -> None:
    sc = report["scenario"]
    chain = sc.get("sensing") or {}
    say(f"harness: {report['name']}, {sc['duration']:g} s at dt = {sc['dt'] * 1e3:g} ms "
        f"({sc['steps']} steps, {sc['substeps']} RK4 substep(s)), torque limit {['inf' if v is None else v for v in sc['torque_limit']]} N m, "
        f"|w| <= {sc['disturbance_bound']} N m" + (f", mismatch {sc['mismatch']}" if sc["mismatch"] else ""))
    say(f"  measurement: {sensing_text(chain)}")
    if any(sc.get("reference_offset") or []):
        say(f"  reference offset: {sc['reference_offset']} rad on q_r")
    n = len(report["controllers"][0]["rmse_q"]) if report["controllers"] else 0
    w = 9 * n
    settle = f"after {sc.get('settle_time', 0):g} s"
    say(f"  {'controller':<16} {'rmse q [rad]':<{w}} {'rmse dq [rad/s]':<{w}} {'max|u| [N m]':<{w}} "
        f"{'exits':>6} {'sat':>6} {'wall [ms]':>9}   {'rmse q ' + settle:<{w}} {'sat':>6}")
    for e in report["controllers"]:
        flag = f"  DIVERGED at t = {e['diverged_at']:g} s" if e.get("diverged") else ""
        late = e.get("after_settle") or {}
        say(f"  {e['controller']:<16} {_fmt_vec(e['rmse_q']):<{w}} {_fmt_vec(e['rmse_dq']):<{w}} "
            f"{_fmt_vec(e['max_abs_u']):<{w}} {e['domain_exits']:>6} {e.get('saturated_steps', 0):>6} "
            f"{e['wall_s'] * 1e3:9.2f}   {_fmt_vec(late.get('rmse_q') or [None] * n):<{w}} "
            f"{late.get('saturated_steps', 0):>6}{flag}")


def main(argv: Sequence[str]) -> int:
    ap = cli.Parser(prog="python -m harness", description=__doc__.split("\n")[0])
    ap.add_argument("design", help="build/<name>/design.json")
    ap.add_argument("--out", help="output folder (default: the folder of design.json)")
    ap.add_argument("--generated", help="generated C folder (default: generated/<name>)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a [scenario] key")
    ap.add_argument("--preset", help="start from [scenario.presets.NAME] (then --set)")
    ap.add_argument("--controllers", default=",".join(CONTROLLERS))
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--no-csv", action="store_true")
    ap.add_argument("--cflags", default=DEFAULT_CFLAGS)
    ap.add_argument("--no-plot", action="store_true", help="skip tracking.png")
    args = ap.parse_args(argv)
    if args.repeats < 1:
        raise ModelError("must be at least 1", where="command line: --repeats")
    design = load_design(args.design)
    over = merge(preset(design, args.preset), parse_overrides(args.set)) if args.preset else parse_overrides(args.set)
    scn = scenario_with(design, over)
    out = Path(args.out) if args.out else Path(args.design).parent
    result = run_harness(design, scn, out_dir=out, gen_dir=args.generated,
                         controllers=[c.strip() for c in args.controllers.split(",") if c.strip()],
                         repeats=args.repeats, csv=not args.no_csv, cflags=args.cflags,
                         plot=not (args.no_plot or args.no_csv))
    checked = (design.get("sampled") or {}).get("dt")
    if isinstance(checked, (int, float)) and abs(checked - scn.dt) > 1e-12 * checked:
        say(f"  note: dt = {scn.dt:g} s, but the design's sampled loop was checked at dt = {checked:g} s")
    print_report(result.report)
    files = "report.json" + ("" if args.no_csv else ", trajectory_<controller>.csv") + \
        ("" if args.no_plot or args.no_csv else ", tracking.png")
    say(f"  wrote {out}/{files}")
    return 0


if __name__ == "__main__":
    sys.exit(run(main))
