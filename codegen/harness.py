"""``python -m codegen.harness build/<name>/design.json``: the C closed loop for every controller.

Compiles ``codegen/harness.c`` against ``generated/<name>/`` into ``build/<name>/harness`` (cached:
rebuilt only when a source, the flags or the compiler change), writes the scenario for it (a small
text file and the disturbance samples, see :mod:`codegen.scenario`), runs it, and writes, together
and only when everything succeeded (earlier outputs stay intact otherwise):

* ``build/<name>/report.json``: ``{"schema", "name", "model_sha256", "scenario", "plant_params",
  "harness", "controllers": [entry, ...]}`` with one entry per controller (``ts_pdc`` the certified
  T-S design, ``pd`` feedforward + PD, ``computed_torque``), each with the keys of DESIGN.md
  (``controller``, ``dt``, ``duration``, ``steps``, ``rmse_q``, ``rmse_dq``, ``max_abs_u``,
  ``domain_exits``, ``wall_s``; ``rmse_*`` and ``max_abs_u`` per joint) plus ``saturated_steps``,
  ``nonfinite_steps``, ``diverged``, ``diverged_at``, ``repeats``, ``wall_s_min``;
* ``build/<name>/trajectory_<controller>.csv``: ``t, q.., dq.., q_r.., dq_r.., u.., status``;
* ``build/<name>/tracking.png``: the reference, the tracking error per joint and the torques.

The loop itself is documented at the top of ``codegen/harness.c``; ``codegen/simulate.py`` is the
same loop in Python.

Options
-------
--out DIR            where report.json and the CSVs go (default: the folder of design.json)
--generated DIR      the generated C (default: generated/<name>)
--set KEY=VALUE      override a [scenario] key, VALUE in TOML syntax (repeatable), e.g.
                     --set duration=2 --set 'initial_error=[0.1,0,0,0]' --set mismatch.m2=1.5
--controllers LIST   comma-separated subset of ts_pdc,pd,computed_torque (default: all)
--repeats R          run each loop R times and report the median wall time (default 1)
--no-csv             skip the trajectory files (and the plot)
--no-plot            skip build/<name>/tracking.png (reference, error per joint, torques)
--cflags FLAGS       compiler flags instead of -O2 (e.g. "-O2 -fsanitize=address,undefined")

Exit codes: 0 success; 2 bad design.json or scenario option (nothing written); 4 the C does not
compile, or the harness fails (nothing written).
"""
from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import re
import shlex
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from modelgen import cli
from modelgen.cli import run, say
from modelgen.errors import CodegenError, ModelError
from modelgen.fileio import atomic_write_text, dumps_json, staged_files

from .functions import load_design
from .scenario import Scenario, scenario_of

HERE = Path(__file__).resolve().parent
HARNESS_C = HERE / "harness.c"
#: Report name -> (Functions field, C function suffix, description).
CONTROLLERS = {
    "ts_pdc": ("controller", "_controller", "certified T-S descriptor H-infinity PDC + feedforward"),
    "pd": ("pd", "_pd_controller", "feedforward + PD baseline"),
    "computed_torque": ("computed_torque", "_ct_controller", "computed-torque baseline"),
}
CC = os.environ.get("CC", "gcc")
STRICT = ["-std=c99", "-Wall", "-Wextra", "-Werror"]
DEFAULT_CFLAGS = "-O2"
REPORT_SCHEMA = "tsfuzzy.report/1"
ENTRY_KEYS = ("controller", "dt", "duration", "steps", "rmse_q", "rmse_dq", "max_abs_u", "domain_exits", "wall_s")


# ----------------------------------------------------------------------------------------------
# inputs


def parse_overrides(items: Sequence[str]) -> dict:
    """``--set KEY=VALUE`` strings (TOML values, dotted keys allowed) -> a nested dict of [scenario] keys."""
    return cli.parse_overrides(items, "[scenario]")


def scenario_with(design: Mapping, overrides: Mapping | None) -> Scenario:
    """:func:`scenario_of` with dotted overrides merged into the design's table first."""
    raw = json.loads(json.dumps(design.get("scenario") or {}))
    cli.merge(raw, overrides or {})
    return scenario_of({**design, "scenario": raw})


def nominal_params(design: Mapping) -> tuple[list[str], list[float]]:
    """Names and values of the plant parameter vector ``p``, in the order of ``dynamics.params``."""
    names = list(design["dynamics"]["params"])
    try:
        return names, [float(design["params"][k]) for k in names]
    except KeyError as exc:
        raise ModelError(f"dynamics.params names {exc} which params does not give", where="design.json") from None


# ----------------------------------------------------------------------------------------------
# compiling


def _listed_sources(gen_dir: Path, name: str) -> list[str] | None:
    """The ``.c`` file names the generated build files list (``<name>.mk``, else ``CMakeLists.txt``).

    ``<name>.mk`` has one line ``<NAME>_SRCS := $(<NAME>_DIR)a.c $(<NAME>_DIR)b.c ...``;
    ``CMakeLists.txt`` lists ``${CMAKE_CURRENT_LIST_DIR}/a.c`` one a line inside
    ``add_library(<name> STATIC ... )`` (both written by :mod:`codegen.export`). None when neither
    file exists.
    """
    mk, cmake = gen_dir / f"{name}.mk", gen_dir / "CMakeLists.txt"
    if mk.is_file():
        prefix = f"$({name.upper()}_DIR)"
        for line in mk.read_text(encoding="utf-8", errors="replace").splitlines():
            key, sep, value = line.partition(":=")
            if sep and key.strip() == f"{name.upper()}_SRCS":
                files = value.split()
                if not all(f.startswith(prefix) for f in files):
                    raise CodegenError(f"{name.upper()}_SRCS names a file outside $({name.upper()}_DIR)",
                                       where=str(mk))
                return [f[len(prefix):] for f in files]
        raise CodegenError(f"no {name.upper()}_SRCS line: regenerate the C (make code)", where=str(mk))
    if cmake.is_file():
        text = cmake.read_text(encoding="utf-8", errors="replace")
        m = re.search(rf"add_library\(\s*{re.escape(name)}\s+STATIC\s+([^)]*)\)", text)
        if not m:
            raise CodegenError(f"no add_library({name} STATIC ...): regenerate the C (make code)", where=str(cmake))
        prefix = "${CMAKE_CURRENT_LIST_DIR}/"
        files = m.group(1).split()
        if not all(f.startswith(prefix) for f in files):
            raise CodegenError("add_library names a file outside ${CMAKE_CURRENT_LIST_DIR}", where=str(cmake))
        return [f[len(prefix):] for f in files]
    return None


def generated_sources(gen_dir: Path, name: str) -> list[Path]:
    """The generated C files to link: those ``<name>.mk`` (else ``CMakeLists.txt``) lists.

    A stray ``.c`` in the folder is never compiled in. Every listed file must be a plain file name of
    the folder and exist.
    """
    if not (gen_dir / f"{name}.h").is_file():
        raise CodegenError(f"no {name}.h: generate the C first (make code)", where=str(gen_dir))
    names = _listed_sources(gen_dir, name)
    if names is None:
        raise CodegenError(f"neither {name}.mk nor CMakeLists.txt lists the sources: regenerate the C (make code)",
                           where=str(gen_dir))
    srcs = []
    for f in names:
        if not f.endswith(".c") or "/" in f or "\\" in f or f.startswith("."):
            raise CodegenError(f"the source list names {f!r}, not a .c file of the folder", where=str(gen_dir))
        if not (gen_dir / f).is_file():
            raise CodegenError(f"{f} is listed but missing: regenerate the C (make code)", where=str(gen_dir))
        srcs.append(gen_dir / f)
    if not srcs:
        raise CodegenError("the source list is empty", where=str(gen_dir))
    return srcs


def _compiler_id() -> str:
    try:
        out = subprocess.run([CC, "--version"], capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise CodegenError(f"no C compiler {CC!r}: {exc}", where="harness") from None
    return out.stdout.splitlines()[0] if out.stdout else CC


def compile_harness(name: str, gen_dir: Path, dest: Path, cflags: str = DEFAULT_CFLAGS) -> Path:
    """Compile ``harness.c`` + the generated C into ``dest`` (skipped when its key file matches).

    ``harness.c`` is compiled with ``-std=c99 -Wall -Wextra -Werror``; the generated files with
    ``-std=c99 -Wall -Wextra`` (their own tests hold them to -Werror; a warning there should not stop
    a simulation). Raises :class:`CodegenError` with the compiler's message on failure.

    The binary is linked under a temporary name in ``dest``'s folder and renamed into place; only then
    is the key file written, atomically too. So a reader never sees a half-written binary or key, and
    an interrupted build leaves at worst a stale key, which makes the next call rebuild. Processes
    that run the binary in parallel should still not compile it: compile once before starting them.
    """
    gen_dir = Path(gen_dir)
    srcs = generated_sources(gen_dir, name)
    flags = shlex.split(cflags)
    defs = [f"-DHARNESS_MODEL={name}", f"-DHARNESS_MODEL_UC={name.upper()}", f"-I{gen_dir.resolve()}"]
    digest = hashlib.sha256()
    inputs = sorted(set(srcs) | set(gen_dir.glob("*.h")))
    for part in [_compiler_id(), " ".join(flags + defs), HARNESS_C.read_bytes()] + \
            [p.name.encode() + b"\0" + p.read_bytes() for p in inputs]:
        digest.update(part if isinstance(part, bytes) else part.encode())
        digest.update(b"\0")
    key = digest.hexdigest()
    key_file = dest.with_name(dest.name + ".key")
    if dest.is_file() and key_file.is_file() and key_file.read_text().strip() == key:
        return dest
    dest.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix=".harness.", dir=dest.parent) as tmp:
        tmp = Path(tmp)
        steps = [[CC, *STRICT, *flags, *defs, "-c", str(HARNESS_C), "-o", str(tmp / "harness.o")]]
        objs = [tmp / "harness.o"]
        for i, src in enumerate(srcs):
            obj = tmp / f"g{i}_{src.stem}.o"
            steps.append([CC, "-std=c99", "-Wall", "-Wextra", *flags, f"-I{gen_dir.resolve()}", "-c", str(src), "-o", str(obj)])
            objs.append(obj)
        steps.append([CC, *flags, *map(str, objs), "-lm", "-o", str(tmp / "harness")])
        for cmd in steps:
            try:
                res = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
            except (OSError, subprocess.TimeoutExpired) as exc:
                raise CodegenError(f"{shlex.join(cmd)}: {exc}", where="harness: compile") from None
            if res.returncode != 0:
                raise CodegenError(f"{shlex.join(cmd)}\n{res.stderr.strip()}", where="harness: compile")
        os.replace(tmp / "harness", dest)  # tmp is in dest's folder: an atomic rename
    atomic_write_text(key_file, key + "\n")  # after the binary: a key never describes an older one
    return dest


# ----------------------------------------------------------------------------------------------
# running


def _hex(v: float) -> str:
    return float(v).hex() if math.isfinite(v) else ("inf" if v > 0 else "-inf")


def write_config(path: Path, scn: Scenario, p_plant: Sequence[float], wpath: Path, *,
                 controllers: Sequence[str], repeats: int = 1, csv: bool = True) -> None:
    """The harness's configuration file (format: the comment at the top of harness.c)."""
    n = scn.n
    lines = [
        "# written by codegen/harness.py; numbers are C99 hexadecimal floats (exact)",
        f"nx {2 * n}", f"nu {n}", f"np {len(p_plant)}",
        f"steps {scn.steps}", f"dt {_hex(scn.dt)}", f"substeps {scn.substeps}",
        f"repeats {int(repeats)}", f"csv {1 if csv else 0}",
        "torque_limit " + " ".join(map(_hex, scn.torque_limit)),
        "initial_error " + " ".join(map(_hex, scn.initial_error)),
        "params " + " ".join(map(_hex, p_plant)),
        f"disturbance {wpath}",
        "controllers " + " ".join(controllers),
    ]
    path.write_text("\n".join(lines) + "\n", encoding="ascii")


@dataclass(frozen=True)
class HarnessRun:
    """The outcome of :func:`run_harness`: the report and where it was written."""

    report: dict
    out_dir: Path
    binary: Path


def run_harness(design: Mapping, scn: Scenario, *, out_dir: str | os.PathLike,
                gen_dir: str | os.PathLike | None = None, controllers: Sequence[str] = tuple(CONTROLLERS),
                repeats: int = 1, csv: bool = True, cflags: str = DEFAULT_CFLAGS,
                binary: str | os.PathLike | None = None, timeout: float = 600.0, plot: bool = False,
                compile: bool = True) -> HarnessRun:
    """Compile (if needed) and run the C harness; write report.json (+ CSVs) into ``out_dir``.

    Everything is written to a temporary folder first and moved into ``out_dir`` only on success,
    ``report.json`` (the make target) last. ``plot`` also writes ``tracking.png`` (needs the CSVs).

    On success, the outputs this stage owns that the run does not produce (``trajectory_<c>.csv`` of
    a controller not run or with ``csv=False``, ``tracking.png`` without ``plot``) are removed from
    ``out_dir``, so a report.json never sits beside the files of an earlier run.

    ``compile=False`` runs ``binary`` as it is (it must exist): for worker processes, after the
    parent compiled it once.
    """
    name = str(design["name"])
    out_dir = Path(out_dir)
    gen_dir = Path(gen_dir or f"generated/{name}")
    for c in controllers:
        if c not in CONTROLLERS:
            raise ModelError(f"unknown controller {c!r} (known: {', '.join(CONTROLLERS)})", where="command line: --controllers")
    names, nominal = nominal_params(design)
    p_plant = scn.plant_params(names, nominal)
    if compile:
        exe = compile_harness(name, gen_dir, Path(binary or out_dir / "harness"), cflags)
    else:
        if binary is None or not Path(binary).is_file():
            raise CodegenError(f"no harness binary {binary} (compile it first)", where="harness: run")
        exe = Path(binary)
    w = scn.disturbance()
    with staged_files(out_dir, last="report.json") as stage, tempfile.TemporaryDirectory(prefix=".harness-in.", dir=out_dir.parent) as tin:
        tin = Path(tin)
        wpath = tin / "disturbance.bin"
        w.astype(np.float64).tofile(wpath)  # native byte order, row-major (step, joint)
        cfg = tin / "scenario.cfg"
        write_config(cfg, scn, p_plant, wpath, controllers=controllers, repeats=repeats, csv=csv)
        t0 = time.perf_counter()
        try:
            res = subprocess.run([str(exe), str(cfg), str(stage)], capture_output=True, text=True, timeout=timeout)
        except (OSError, subprocess.TimeoutExpired) as exc:
            raise CodegenError(f"{exe}: {exc}", where="harness: run") from None
        if res.returncode != 0:
            raise CodegenError(f"{exe} exited with {res.returncode}: {res.stderr.strip()}", where="harness: run")
        try:
            raw = json.loads((stage / "report.json").read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as exc:
            raise CodegenError(f"the harness wrote no readable report.json: {exc}", where="harness: run") from None
        entries = raw.get("controllers", [])
        if [e.get("controller") for e in entries] != list(controllers) or \
                any(k not in e for e in entries for k in ENTRY_KEYS):
            raise CodegenError("report.json from the harness lacks entries or keys", where="harness: run")
        for e in entries:
            e["description"] = CONTROLLERS[e["controller"]][2]
        report = {
            "schema": REPORT_SCHEMA,
            "name": name,
            "model_sha256": design.get("model_sha256"),
            "scenario": scn.to_json(),
            "plant_params": dict(zip(names, p_plant)),
            "harness": {"binary": str(exe), "cc": _compiler_id(), "cflags": cflags,
                        "process_wall_s": round(time.perf_counter() - t0, 6)},
            "controllers": entries,
        }
        (stage / "report.json").write_text(dumps_json(report), encoding="utf-8")
        if plot and csv:
            plot_trajectories(report, {c: read_trajectory(stage / f"trajectory_{c}.csv") for c in controllers},
                              stage / "tracking.png")
        # everything succeeded: drop the owned outputs of an earlier run that this run does not replace
        # (before staged_files moves the new files in, report.json last)
        for stale in owned_outputs():
            if not (stage / stale).exists():
                with contextlib.suppress(FileNotFoundError):
                    (out_dir / stale).unlink()
    return HarnessRun(report, out_dir, exe)


def owned_outputs() -> list[str]:
    """The files of ``out_dir`` this stage writes besides report.json (any of them may be absent)."""
    return [f"trajectory_{c}.csv" for c in CONTROLLERS] + ["tracking.png"]


def plot_trajectories(report: Mapping, trajs: Mapping[str, Mapping[str, np.ndarray]], path: Path) -> None:
    """``tracking.png``: the reference, the tracking error per joint and the torques per controller."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    first = next(iter(trajs.values()))
    n = first["u"].shape[1]
    fig, axes = plt.subplots(1 + 2 * n, 1, figsize=(9, 2.0 * (1 + 2 * n)), sharex=True, constrained_layout=True)
    ax = axes[0]
    for j in range(n):
        ax.plot(first["t"], first["xr"][:, j], label=f"$q_{{r,{j + 1}}}$")
    ax.set_ylabel("reference [rad]")
    ax.legend(loc="upper right", fontsize=8, ncol=n)
    ax.set_title(f"{report['name']}: {report['scenario']['duration']:g} s at dt = {report['scenario']['dt'] * 1e3:g} ms")
    for c, tr in trajs.items():
        e = tr["x"][:, :n] - tr["xr"][:, :n]
        for j in range(n):
            axes[1 + j].plot(tr["t"], e[:, j], lw=0.8, label=c)
            axes[1 + n + j].plot(tr["t"], tr["u"][:, j], lw=0.8, label=c)
    for j in range(n):
        axes[1 + j].set_ylabel(f"$q_{j + 1} - q_{{r,{j + 1}}}$ [rad]")
        axes[1 + n + j].set_ylabel(f"$u_{j + 1}$ [N m]")
    axes[1].legend(loc="upper right", fontsize=8, ncol=len(trajs))
    axes[-1].set_xlabel("t [s]")
    for a in axes:
        a.grid(True, lw=0.3)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def read_trajectory(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """A trajectory CSV as columns ``t, x (steps x 2n), xr, u (steps x n), status``."""
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    nu = (data.shape[1] - 2) // 5
    nx = 2 * nu
    return {"t": data[:, 0], "x": data[:, 1:1 + nx], "xr": data[:, 1 + nx:1 + 2 * nx],
            "u": data[:, 1 + 2 * nx:1 + 2 * nx + nu], "status": data[:, -1].astype(int)}


# ----------------------------------------------------------------------------------------------
# command line


def _fmt_vec(v) -> str:
    return " ".join("    null" if x is None else f"{x:8.2e}" for x in v)


def print_report(report: Mapping) -> None:
    sc = report["scenario"]
    say(f"harness: {report['name']}, {sc['duration']:g} s at dt = {sc['dt'] * 1e3:g} ms "
        f"({sc['steps']} steps, {sc['substeps']} RK4 substep(s)), torque limit {['inf' if v is None else v for v in sc['torque_limit']]} N m, "
        f"|w| <= {sc['disturbance_bound']} N m" + (f", mismatch {sc['mismatch']}" if sc["mismatch"] else ""))
    n = len(report["controllers"][0]["rmse_q"]) if report["controllers"] else 0
    w = 9 * n
    say(f"  {'controller':<16} {'rmse q [rad]':<{w}} {'rmse dq [rad/s]':<{w}} {'max|u| [N m]':<{w}} "
        f"{'exits':>6} {'sat':>6} {'wall [ms]':>9}")
    for e in report["controllers"]:
        flag = f"  DIVERGED at t = {e['diverged_at']:g} s" if e.get("diverged") else ""
        say(f"  {e['controller']:<16} {_fmt_vec(e['rmse_q']):<{w}} {_fmt_vec(e['rmse_dq']):<{w}} "
            f"{_fmt_vec(e['max_abs_u']):<{w}} {e['domain_exits']:>6} {e.get('saturated_steps', 0):>6} "
            f"{e['wall_s'] * 1e3:9.2f}{flag}")



def main(argv: Sequence[str]) -> int:
    ap = cli.Parser(prog="python -m codegen.harness", description=__doc__.split("\n")[0])
    ap.add_argument("design", help="build/<name>/design.json")
    ap.add_argument("--out", help="output folder (default: the folder of design.json)")
    ap.add_argument("--generated", help="generated C folder (default: generated/<name>)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a [scenario] key")
    ap.add_argument("--controllers", default=",".join(CONTROLLERS))
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--no-csv", action="store_true")
    ap.add_argument("--cflags", default=DEFAULT_CFLAGS)
    ap.add_argument("--no-plot", action="store_true", help="skip tracking.png")
    args = ap.parse_args(argv)
    if args.repeats < 1:
        raise ModelError("must be at least 1", where="command line: --repeats")
    design = load_design(args.design)
    scn = scenario_with(design, parse_overrides(args.set))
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
