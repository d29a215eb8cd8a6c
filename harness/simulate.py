"""The Python reference simulation of the C harness's closed loop.

The same loop as ``harness/harness.c`` (its header comment is the specification), with the CasADi
functions of :func:`codegen.functions.build_functions` evaluated in Python through the CasADi VM
instead of the generated C:

* ``x(0) = x_r(0) + initial_error``;
* at step k, ``t = k * dt``: ``(x_r, dx_r) = reference(t)``; ``u = controller(x, x_r, dx_r)``,
  evaluated once per dt and held (zero-order hold); ``u`` saturated to ``±torque_limit``; the
  disturbance sample ``w[k]`` (the very array the C harness reads, from
  :meth:`harness.scenario.Scenario.disturbance`), held over the step; then ``substeps`` calls of
  ``plant_step(x, u, w, p_plant, dt / substeps)`` — the same RK4 the C plant runs;
* row k records ``t, x, x_r, u, status`` before the plant step; a non-finite state stops the run.

Its trajectories equal the C harness's to 1e-9 (``tests/test_harness.py``); :func:`metrics` gives the
report.json entry computed the same way.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Sequence

import casadi as ca
import numpy as np

from codegen.functions import STATUS_NONFINITE, STATUS_OUTSIDE
from .run import CONTROLLERS
from .scenario import Scenario


@dataclass(frozen=True)
class Trajectory:
    """One closed-loop run: arrays over the recorded rows k = 0 … rows−1."""

    controller: str
    t: np.ndarray  # (rows,)
    x: np.ndarray  # (rows, 2n)
    xr: np.ndarray  # (rows, 2n)
    u: np.ndarray  # (rows, n), applied (after saturation)
    status: np.ndarray  # (rows,) int
    saturated: np.ndarray  # (rows,) bool
    diverged_at: float | None
    wall_s: float
    dt: float
    steps: int  # planned


def simulate(fns, scn: Scenario, controller: str = "ts_pdc", *, p_plant: Sequence[float] | None = None,
             w: np.ndarray | None = None) -> Trajectory:
    """Run the closed loop of ``controller`` (``ts_pdc``, ``pd`` or ``computed_torque``).

    Parameters
    ----------
    fns : codegen.functions.Functions
        The CasADi functions of the design.
    scn : Scenario
        The scenario (duration, dt, substeps, limits, initial error).
    p_plant : sequence of float, optional
        The plant's parameter vector (default: ``fns.p_nominal`` with the scenario's mismatch).
    w : array (steps, n), optional
        Disturbance samples (default: ``scn.disturbance()``, the same samples the C harness reads).
    """
    ctrl = getattr(fns, CONTROLLERS[controller][0])  # the Functions field of the report name
    n = scn.n
    if p_plant is None:
        names = list(getattr(fns, "param_names", []) or [])
        p_plant = scn.plant_params(names, fns.p_nominal) if names else list(fns.p_nominal)
    p = ca.DM(np.asarray(p_plant, dtype=float))
    W = scn.disturbance() if w is None else np.asarray(w, dtype=float)
    steps, dt, h, ns = scn.steps, scn.dt, scn.h, scn.substeps
    lim = np.asarray(scn.torque_limit, dtype=float)
    e0 = np.asarray(scn.initial_error, dtype=float)
    T = np.empty(steps)
    X = np.empty((steps, 2 * n))
    XR = np.empty((steps, 2 * n))
    U = np.empty((steps, n))
    S = np.empty(steps, dtype=int)
    SAT = np.zeros(steps, dtype=bool)
    ref, step = fns.reference, fns.plant_step
    diverged_at = None
    t0 = time.perf_counter()
    xr0, _ = ref(0.0)
    x = np.asarray(xr0, dtype=float).ravel() + e0
    rows = 0
    for k in range(steps):
        t = k * dt
        xr_dm, dxr_dm = ref(t)
        u_dm, st = ctrl(x, xr_dm, dxr_dm)
        u = np.asarray(u_dm, dtype=float).ravel()
        hi, lo = u > lim, u < -lim
        u = np.where(hi, lim, np.where(lo, -lim, u))
        T[k] = t
        X[k] = x
        XR[k] = np.asarray(xr_dm, dtype=float).ravel()
        U[k] = u
        S[k] = int(float(st))
        SAT[k] = bool(hi.any() or lo.any())
        rows = k + 1
        wk = W[k]
        xc = ca.DM(x)
        for _ in range(ns):
            xc = step(xc, u, wk, p, h)
        x = np.asarray(xc, dtype=float).ravel()
        if not np.all(np.isfinite(x)):
            diverged_at = t + dt
            break
    wall = time.perf_counter() - t0
    sl = slice(0, rows)
    return Trajectory(controller, T[sl], X[sl], XR[sl], U[sl], S[sl], SAT[sl], diverged_at, wall, dt, steps)


def metrics(tr: Trajectory) -> dict:
    """The report.json entry of a trajectory (the same definitions as harness.c)."""
    n = tr.u.shape[1]
    rows = len(tr.t)
    e = tr.x - tr.xr
    div = tr.diverged_at is not None
    rms = lambda a: [None if div else float(math.sqrt(v)) for v in (a ** 2).sum(axis=0) / rows]  # noqa: E731
    return {
        "controller": tr.controller, "dt": tr.dt, "duration": tr.steps * tr.dt, "steps": rows,
        "rmse_q": rms(e[:, :n]), "rmse_dq": rms(e[:, n:]),
        "max_abs_u": [float(v) for v in np.abs(tr.u).max(axis=0)],
        "domain_exits": int(np.count_nonzero(tr.status & STATUS_OUTSIDE)),
        "wall_s": tr.wall_s,
        "saturated_steps": int(np.count_nonzero(tr.saturated)),
        "nonfinite_steps": int(np.count_nonzero(tr.status & STATUS_NONFINITE)),
        "diverged": div, "diverged_at": tr.diverged_at,
    }
