"""Running the C closed loop for every controller and writing report.json.

:func:`run_harness` takes a design.json dict and a :class:`~harness.scenario.Scenario`, runs the
binary of :mod:`harness.build`, and writes into ``out_dir``, together and only on success:
``report.json`` (schema ``tsfuzzy.report/1``, the entry keys of docs/design.md §14 plus ``saturated_steps``,
``nonfinite_steps``, ``diverged``, ``diverged_at``, ``repeats``, ``wall_s_min``), the trajectory CSVs
``t, q.., dq.., q_r.., dq_r.., u.., status`` and ``tracking.png``. The loop itself is specified at the
top of ``harness/harness.c``.
"""
from __future__ import annotations

import contextlib
import json
import math
import os
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from tsfuzzy import cli
from tsfuzzy.errors import CodegenError, ModelError
from tsfuzzy.fileio import dumps_json, staged_files

from .build import DEFAULT_CFLAGS, compile_harness, compiler_id
from .scenario import FIRST_COMMAND, Scenario, scenario_of

#: Report name -> (Functions field, C function suffix, description). ts_pdc runs the designed law with
#: its integral state (the same u as ``<name>_controller`` when the design has no integral gains).
CONTROLLERS = {
    "ts_pdc": ("integral_controller", "_integral_controller", "certified T-S descriptor H-infinity PDC + feedforward"),
    "pd": ("pd", "_pd_controller", "feedforward + PD baseline"),
    "computed_torque": ("computed_torque", "_ct_controller", "computed-torque baseline"),
    "pid": ("pid", "_pid_controller", "feedforward + PID baseline (integral action, anti-windup)"),
    "ct_pid": ("ct_pid", "_ctpid_controller", "computed-torque baseline with integral action (anti-windup)"),
}
#: The baselines whose gains change at run time: the prefix of harness.c's ``<prefix>_delta`` key ->
#: its ``[scenario.baselines]`` keys, in the order of that key's numbers (each n of them).
BASELINE_KEYS = {
    "pd": ("pd_kp", "pd_kd"),
    "ct": ("ct_kp", "ct_kd"),
    "pid": ("pid_kp", "pid_kd", "pid_ki"),
    "ctpid": ("ctpid_kp", "ctpid_kd", "ctpid_ki"),
}
#: Report name of a baseline -> its prefix in :data:`BASELINE_KEYS`.
BASELINE_OF = {"pd": "pd", "computed_torque": "ct", "pid": "pid", "ct_pid": "ctpid"}
REPORT_SCHEMA = "tsfuzzy.report/1"
ENTRY_KEYS = ("controller", "dt", "duration", "steps", "rmse_q", "rmse_dq", "max_abs_u", "domain_exits", "wall_s")


def parse_overrides(items: Sequence[str]) -> dict:
    """``--set KEY=VALUE`` strings (TOML values, dotted keys allowed) -> a nested dict of [scenario] keys."""
    return cli.parse_overrides(items, "[scenario]")


def preset(design: Mapping, name: str) -> dict:
    """The overrides of ``[scenario.presets.<name>]`` (a named set of ``[scenario]`` keys), validated.

    Raises :class:`ModelError` (exit 2) naming the preset when it is missing or one of its keys is bad.
    """
    presets = (design.get("scenario") or {}).get("presets") or {}
    file = str(design.get("model_file", "")) or "design.json"
    if not isinstance(presets, Mapping) or not all(isinstance(v, Mapping) for v in presets.values()):
        raise ModelError("must be a table of named tables of [scenario] keys", where=f"{file}: [scenario.presets]")
    if name not in presets:
        raise ModelError(f"no preset {name!r} (the model file has: {', '.join(presets) or 'none'})",
                         where=f"{file}: [scenario.presets]")
    over = json.loads(json.dumps(presets[name]))
    if "presets" in over:
        raise ModelError("a preset cannot hold presets", where=f"{file}: [scenario.presets.{name}]")
    scenario_with(design, over)  # every key checked now, before any work
    return over


def scenario_with(design: Mapping, overrides: Mapping | None) -> Scenario:
    """:func:`scenario_of` with dotted overrides merged into the design's table first."""
    raw = json.loads(json.dumps(design.get("scenario") or {}))
    cli.merge(raw, overrides or {})
    return scenario_of({**design, "scenario": raw})


def baseline_gains(design: Mapping, scn: Scenario) -> tuple[dict | None, dict]:
    """The baseline gains to run and their change from those compiled into the generated C.

    Parameters
    ----------
    design : mapping
        The design.json whose ``[scenario.baselines]`` the C was generated with (the compiled gains).
    scn : Scenario
        The run's scenario; its ``[scenario.baselines]`` (any keys of any baseline, the rest as
        compiled) are the gains to run, without recompiling.

    Returns
    -------
    tuple
        ``(gains, delta)``: ``gains`` every resolved ``[scenario.baselines]`` key (lists of n), or None
        when the scenario has no such table (the compiled gains run unchanged); ``delta`` per prefix
        of :data:`BASELINE_KEYS` (``"pd"``, ``"ct"``, ``"pid"``, ``"ctpid"``) the wanted minus the
        compiled gains in the order of harness.c's ``<prefix>_delta`` (:func:`baseline_delta`).

    Raises
    ------
    ModelError
        A bad ``[scenario.baselines]`` key or value, naming it (exit 2).
    """
    from codegen.functions import baseline_options

    if not scn.baselines:  # the compiled gains as they are (also for a design without a model, e.g. a test toy)
        return None, {c: [0.0] * (len(keys) * scn.n) for c, keys in BASELINE_KEYS.items()}
    compiled = baseline_options(dict(design))
    table = {k: list(v) if isinstance(v, tuple) else v for k, v in scn.baselines}
    if "" in table:
        table = table[""]
    wanted = baseline_options({**design, "scenario": {**(design.get("scenario") or {}), "baselines": table}})
    return wanted, baseline_delta(compiled, wanted)


def baseline_delta(compiled: Mapping, wanted: Mapping) -> dict:
    """Wanted minus compiled gains per baseline, in the order of harness.c's ``<prefix>_delta``.

    Parameters
    ----------
    compiled, wanted : mapping
        ``[scenario.baselines]`` keys -> lists of n gains (:func:`codegen.functions.baseline_options`).

    Returns
    -------
    dict
        ``{"pd": [dKp.., dKd..], "ct": [...], "pid": [dKp.., dKd.., dKi..], "ctpid": [...]}``, each
        gain's n joints in a row (:data:`BASELINE_KEYS`).
    """
    return {c: [float(w) - float(k) for key in keys for w, k in zip(wanted[key], compiled[key], strict=True)]
            for c, keys in BASELINE_KEYS.items()}


def nominal_params(design: Mapping) -> tuple[list[str], list[float]]:
    """Names and values of the plant parameter vector ``p``, in the order of ``dynamics.params``."""
    names = list(design["dynamics"]["params"])
    try:
        return names, [float(design["params"][k]) for k in names]
    except KeyError as exc:
        raise ModelError(f"dynamics.params names {exc} which params does not give", where="design.json") from None


def _hex(v: float) -> str:
    return float(v).hex() if math.isfinite(v) else ("inf" if v > 0 else "-inf")


def write_config(path: Path, scn: Scenario, p_plant: Sequence[float], wpath: Path, *,
                 controllers: Sequence[str], repeats: int = 1, csv: bool = True,
                 npath: Path | None = None, delta: Mapping | None = None) -> None:
    """The harness's configuration file (format: the comment at the top of harness.c).

    ``npath`` is the measurement noise file (:meth:`Sensing.noise`), when the chain has noise.
    ``[scenario.sensing].delay_reference`` becomes ``reference_ahead`` (:attr:`Sensing.reference_ahead`):
    ``"sample"`` 0, ``"applied"`` 1 (the reference at t + dt for the whole controller), ``"split"`` 2
    (the controllers' split forms ``<name>_split_*``: the feedforward at t + dt, the feedback and the
    integral at t); a preset selects it with ``sensing.delay_reference``, ``--set
    sensing.delay_reference='"split"'`` on the command line.
    """
    n = scn.n
    chain = scn.chain
    lines = [
        "# written by harness/run.py; numbers are C99 hexadecimal floats (exact)",
        f"nx {2 * n}", f"nu {n}", f"np {len(p_plant)}",
        f"steps {scn.steps}", f"dt {_hex(scn.dt)}", f"substeps {scn.substeps}",
        f"repeats {int(repeats)}", f"csv {1 if csv else 0}",
        "torque_limit " + " ".join(map(_hex, scn.torque_limit)),
        "initial_error " + " ".join(map(_hex, scn.initial_error)),
        "params " + " ".join(map(_hex, p_plant)),
        f"disturbance {wpath}",
        "controllers " + " ".join(controllers),
        "reference_offset " + " ".join(map(_hex, scn.q_offset)),
        f"encoder_step {_hex(chain.encoder_step)}",
        f"velocity_difference {int(chain.velocity == 'difference')}",
        f"velocity_filter_pole {_hex(chain.filter_pole(scn.dt))}",
        *([f"velocity_lowpass_pole {_hex(chain.lowpass_pole(scn.dt))}"] if chain.velocity_lowpass_hz else []),
        f"delay_steps {chain.delay_steps}",
        f"reference_ahead {chain.reference_ahead}",
        *([f"first_command {FIRST_COMMAND[chain.first_command]}"] if chain.first_command != "none" else []),
        f"settle_row {scn.settle_row}",
    ]
    if npath is not None:
        lines.append(f"meas_noise {npath}")
    for c, d in (delta or {}).items():
        if any(d):
            lines.append(f"{c}_delta " + " ".join(map(_hex, d)))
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
    gains, delta = baseline_gains(design, scn)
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
        noise = scn.chain.noise(scn.steps)
        npath = None
        if noise is not None:
            npath = tin / "measurement_noise.bin"
            noise.tofile(npath)  # row-major (step, state)
        cfg = tin / "scenario.cfg"
        write_config(cfg, scn, p_plant, wpath, controllers=controllers, repeats=repeats, csv=csv, npath=npath,
                     delta=delta)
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
            "baselines": gains,
            "harness": {"binary": str(exe), "cc": compiler_id(), "cflags": cflags,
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
