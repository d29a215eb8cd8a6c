"""The Python reference simulation of the C harness's closed loop.

The same loop as ``harness/harness.c`` (its header comment is the specification), with the CasADi
functions of :func:`codegen.functions.build_functions` evaluated in Python through the CasADi VM
instead of the generated C:

* every reference is ``reference(t)`` with the scenario's ``reference_offset`` added to its angles;
* ``x(0) = x_r(0) + initial_error``, the integral state ``z = 0``; at step k, ``t = k * dt``: the
  reference at t, the measurement ``y_k`` of the true state through the scenario's chain
  (:class:`harness.scenario.Sensing`), the command ``c = controller(y_k, x_c, dx_c, z)`` (ts_pdc is the
  ``integral_controller``; pd and computed_torque take no z), or with ``delay_reference = "split"`` its
  split form ``c = split_controller(y_k, x_fb, x_ff, dx_ff, z)`` (``x_c = x_fb`` the reference at t, the
  feedforward's at t + dt when delayed), then :func:`integrate` of z with x_c and that
  unsaturated c (anti-windup: a joint whose |c_j| reaches its limit holds z_j), then c saturated to
  ``±torque_limit``, applied at once or one period later (``delay_steps``) and held; the disturbance
  sample ``w[k]`` (the very array the C harness reads); then ``substeps`` calls of ``plant_step`` —
  the same RK4 the C plant runs;
* row k records ``t, x, x_r, u (applied), status`` before the plant step; a non-finite state stops
  the run.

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
from .run import BASELINE_OF, CONTROLLERS, baseline_delta, baseline_gains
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
    settle_row: int = 0  # first row of the "after settling" metrics
    z: np.ndarray | None = None  # (rows, n), the integral state the controller was given at row k
    command: np.ndarray | None = None  # (rows, n), the command computed at row k, before saturation


def integrate(y: np.ndarray, xr: np.ndarray, c: np.ndarray, limit: np.ndarray, dt: float,
              z: np.ndarray) -> np.ndarray:
    """The integral state after one sample: the twin of the generated ``<name>_integrate``.

    Parameters
    ----------
    y, xr : array (2n,)
        The measurement and the reference the controller was given (rad, rad/s; angles read).
    c : array (n,)
        The command before saturation (N m).
    limit : array (n,)
        The torque limits (N m, inf = none).
    dt : float
        The sample period (s).
    z : array (n,)
        The integral state (rad s).

    Returns
    -------
    numpy.ndarray
        ``z_j + dt (y_j − xr_j)`` where ``|c_j| < limit_j``, else ``z_j`` (held), operation for
        operation as the C.
    """
    n = len(z)
    return np.where(np.abs(c) < limit, z + dt * (y[:n] - xr[:n]), z)


def simulate(fns, scn: Scenario, controller: str = "ts_pdc", *, p_plant: Sequence[float] | None = None,
             w: np.ndarray | None = None, design: dict | None = None) -> Trajectory:
    """Run the closed loop of ``controller`` (a name of :data:`harness.run.CONTROLLERS`).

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
    design : dict, optional
        The design.json the functions were built from, to validate the scenario's
        ``[scenario.baselines]`` as the harness does; the gains are applied as in harness.c either way.
    """
    split = scn.chain.delay_reference == "split"
    # the Functions field of the report name (its split form split_<field> with delay_reference "split")
    ctrl = getattr(fns, ("split_" if split else "") + CONTROLLERS[controller][0])
    if design is not None:
        delta = baseline_gains(design, scn)[1]
    else:  # the scenario's table over the gains compiled into fns (validated where the harness runs)
        table = dict(scn.baselines)
        wanted = {k: (list(v) if isinstance(v, tuple) else [float(v)] * scn.n) for k, v in table.items()}
        delta = baseline_delta(fns.baselines, {**fns.baselines, **wanted})
    d = np.asarray(delta.get(BASELINE_OF.get(controller), []), dtype=float)  # this baseline's change
    n = scn.n
    off = np.asarray(scn.q_offset, dtype=float)

    shifted = bool(off.any())

    def reference(t):
        """reference() in harness.c, the angles offset: (xr, dxr) as CasADi DM for the controller (no
        conversion when there is no offset) and xr as an array."""
        xr_dm, dxr_dm = fns.reference(t)
        xr = np.asarray(xr_dm, dtype=float).ravel()
        if shifted:
            xr[:n] += off
            xr_dm = ca.DM(xr)
        return xr_dm, dxr_dm, xr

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
    Z = np.empty((steps, n))
    C = np.empty((steps, n))
    S = np.empty(steps, dtype=int)
    SAT = np.zeros(steps, dtype=bool)
    step = fns.plant_step
    chain = scn.chain
    D, a = chain.encoder_step, chain.filter_pole(dt)
    b = chain.lowpass_pole(dt) if controller == "ts_pdc" else 0.0   # the design's own low-pass: its controller only
    N = chain.noise(steps)
    ahead = chain.delay_steps == 1 and chain.delay_reference == "applied"
    ff_ahead = chain.delay_steps == 1 and split  # the split form's feedforward reference at t + dt
    diverged_at = None
    t0 = time.perf_counter()
    x = reference(0.0)[2] + e0
    z = np.zeros(n)
    with_z = ctrl.n_in() == (5 if split else 4)
    qm_last = np.zeros(n)
    vf = np.zeros(n)
    pending, pending_sat = np.zeros(n), False
    if chain.delay_steps and chain.first_command == "feedforward":   # the command at the reference itself
        xr0_dm, dxr0_dm, xr0 = reference(0.0)
        refs0 = (xr0_dm, xr0_dm, dxr0_dm) if split else (xr0_dm, dxr0_dm)
        c0 = np.asarray((ctrl(xr0, *refs0, z) if with_z else ctrl(xr0, *refs0))[0], dtype=float).ravel()
        pending = np.clip(c0, -lim, lim)
        pending_sat = bool(np.any(np.abs(c0) > lim))
    rows = 0
    for k in range(steps):
        t = k * dt
        xr_dm, dxr_dm, xr_t = reference(t)
        # the measurement chain, operation for operation as measure() in harness.c
        q = np.floor(x[:n] / D + 0.5) * D if D > 0 else x[:n].copy()
        if N is not None:
            q = q + N[k, :n]
        v = ((q - qm_last) / dt if k > 0 else np.zeros(n)) if chain.velocity == "difference" else x[n:].copy()
        vf = a * vf + (1.0 - a) * v if k > 0 else v
        qm_last = q
        y = np.concatenate([q, vf + N[k, n:] if N is not None else vf])
        if b > 0:   # the design's own low-pass, as in harness.c (<name>_velocity_lowpass)
            lp = y[n:].copy() if k == 0 else b * lp + (1.0 - b) * y[n:]
            y[n:] = lp
        xc_dm, dxc, xc = reference(t + dt) if ahead else (xr_dm, dxr_dm, xr_t)
        if split:  # x_c is the feedback's reference x_fb (the sample's); dx_c the feedforward's dx_ff
            xff_dm, dxc, _ = reference(t + dt) if ff_ahead else (xr_dm, dxr_dm, xr_t)
        zk = z
        # command() in harness.c, operation for operation: gain_change() on the acceleration of computed
        # torque (with and without integral action) or on the command of the PD and PID
        if d.any():
            change = d[:n] * (y[:n] - xc[:n]) + d[n:2 * n] * (y[n:] - xc[n:])
            if controller in ("ct_pid", "pid"):
                change = change + d[2 * n:] * zk
        if controller in ("computed_torque", "ct_pid") and d.any():
            dxc = np.asarray(dxc, dtype=float).ravel()
            dxc[n:] -= change
        refs = (xc_dm, xff_dm, dxc) if split else (xc_dm, dxc)
        c_dm, st = ctrl(y, *refs, zk) if with_z else ctrl(y, *refs)
        c = np.asarray(c_dm, dtype=float).ravel()
        if controller in ("pd", "pid") and d.any():
            c = c - change
        z = integrate(y, xc, c, lim, dt, zk)
        Z[k], C[k] = zk, c
        hi, lo = c > lim, c < -lim
        c = np.where(hi, lim, np.where(lo, -lim, c))
        sat = bool(hi.any() or lo.any())
        if chain.delay_steps:
            u, pending = pending, c
            sat, pending_sat = pending_sat, sat
        else:
            u = c
        T[k] = t
        X[k] = x
        XR[k] = xr_t
        U[k] = u
        S[k] = int(float(st))
        SAT[k] = sat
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
    return Trajectory(controller, T[sl], X[sl], XR[sl], U[sl], S[sl], SAT[sl], diverged_at, wall, dt, steps,
                      scn.settle_row, Z[sl], C[sl])


def _sums(tr: Trajectory, first: int) -> dict:
    """RMSEs, max |u|, saturated rows and RMS torque rate over rows ``first`` … (as rms_of() in harness.c)."""
    n = tr.u.shape[1]
    div = tr.diverged_at is not None
    e = (tr.x - tr.xr)[first:]
    u = tr.u[first:]
    rows = len(e)
    none = [None] * n
    if div or rows == 0:
        rq = rdq = none
    else:
        rq = [float(math.sqrt(v)) for v in (e[:, :n] ** 2).sum(axis=0) / rows]
        rdq = [float(math.sqrt(v)) for v in (e[:, n:] ** 2).sum(axis=0) / rows]
    du = np.diff(tr.u, axis=0)[max(first, 1) - 1:] / tr.dt  # rows k >= max(first, 1)
    rdu = none if div or len(du) == 0 else [float(math.sqrt(v)) for v in (du ** 2).sum(axis=0) / len(du)]
    return {"rows": rows, "rmse_q": rq, "rmse_dq": rdq,
            "max_abs_u": [float(v) for v in np.abs(u).max(axis=0)] if rows else none,
            "saturated_steps": int(np.count_nonzero(tr.saturated[first:])), "rms_torque_rate": rdu,
            "max_abs_e_q": none if div or rows == 0 else [float(v) for v in np.abs(e[:, :n]).max(axis=0)]}


def metrics(tr: Trajectory) -> dict:
    """The report.json entry of a trajectory (the same definitions as harness.c)."""
    whole, settled = _sums(tr, 0), _sums(tr, tr.settle_row)
    return {
        "controller": tr.controller, "dt": tr.dt, "duration": tr.steps * tr.dt, "steps": whole["rows"],
        "rmse_q": whole["rmse_q"], "rmse_dq": whole["rmse_dq"], "max_abs_u": whole["max_abs_u"],
        "domain_exits": int(np.count_nonzero(tr.status & STATUS_OUTSIDE)),
        "wall_s": tr.wall_s,
        "saturated_steps": whole["saturated_steps"],
        "nonfinite_steps": int(np.count_nonzero(tr.status & STATUS_NONFINITE)),
        "diverged": tr.diverged_at is not None, "diverged_at": tr.diverged_at,
        "rms_torque_rate": whole["rms_torque_rate"],
        "after_settle": {"settle_time": tr.settle_row * tr.dt, **settled},
    }
