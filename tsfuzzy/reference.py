"""The reference trajectory of the generated C: ``[scenario.reference]`` parsed, the seed's Cartesian
path through analytic inverse kinematics with quintic time scaling, or joint-space sines.

:func:`reference_options` resolves the table (defaults :data:`PATH_DEFAULTS`, :data:`SINES_DEFAULTS`);
:func:`reference_function` builds the CasADi function ``(t) -> (xr, dxr)`` that
:mod:`codegen.functions` compiles with the controller. Both read only the design's ``name``, ``n``,
``params`` and ``[scenario]`` (:func:`reference_inputs`), so a model file's tables can be checked
before anything is derived (``tsfuzzy validate``). Bad keys raise
:class:`~tsfuzzy.errors.ModelError` (exit 2). It lives in the shared plumbing because the lmi stage
evaluates it too (:mod:`lmi.region` bounds the feedforward along the task); :mod:`codegen.reference`
re-exports it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from tsfuzzy import check
from tsfuzzy.errors import CodegenError, ModelError

# Defaults of [scenario.reference] for a planar two-link arm (see reference_options()).
PATH_DEFAULTS = {
    "kind": "path",
    "start": [-0.25, -0.6],      # m, end-effector start (base at the origin, y up, arm hanging down)
    "sideways": 0.5,             # m, segment 1: move along +x by this much
    "perpendicular": 0.25,       # m, segment 2: then along +y
    "radius": 0.15,              # m, segment 3: one counter-clockwise circle, centre `radius` to -x
    "t_start": 1.0,              # s, hold at the start before moving
    "durations": [5.0, 3.0, 10.0],  # s, of the three segments (quintic time scaling each), then hold
    "elbow": "up",               # "up" or "down": which inverse-kinematics branch
    "singularity_margin": 0.02,  # m, minimum distance from the workspace boundaries |L1-L2|, L1+L2
}
SINES_DEFAULTS = {"kind": "sines", "offset": 0.0, "amplitude": 0.3, "frequency": 0.2, "phase": 0.0}


@dataclass(frozen=True)
class ReferenceInputs:
    """What the reference reads of a design besides its ``params``: the name, the joint count and the
    ``[scenario]`` table (codegen's parsed design has the same attributes)."""

    name: str
    n: int
    scenario: dict


def reference_inputs(design: dict) -> ReferenceInputs:
    """The :class:`ReferenceInputs` of a design, without parsing its vertices or gains.

    Parameters
    ----------
    design : dict
        design.json, model.json or the part of it a model file gives.

    Returns
    -------
    ReferenceInputs

    Raises
    ------
    ModelError
        ``[scenario]`` is not a table.
    CodegenError
        ``name`` or ``n`` is missing or malformed.
    """
    scen = design.get("scenario") or {}
    if not isinstance(scen, dict):
        raise ModelError("must be a table", where=f"{design.get('model_file')}: [scenario]")
    try:
        return ReferenceInputs(str(design["name"]), int(design["n"]), scen)
    except (KeyError, TypeError, ValueError) as exc:
        raise CodegenError(f"design.json: missing or malformed key {exc}") from None


def scenario_where(design: dict, table: str, key: str | None = None) -> str:
    """Where an error in ``[scenario.<table>]`` is: ``<model file>: [scenario.<table>].<key>``.

    Parameters
    ----------
    design : dict
        The design (its ``model_file`` is read).
    table : str
        The sub-table of ``[scenario]``, e.g. ``"reference"``.
    key : str, optional
        The key in it.

    Returns
    -------
    str
        The location for :class:`~tsfuzzy.errors.ModelError`'s ``where``.
    """
    f = design.get("model_file", "model file")
    return f"{f}: [scenario.{table}]" + (f".{key}" if key else "")


def _apart(value: float, bound: float) -> tuple[str, str]:
    """``value`` and ``bound`` with the same, least number of significant digits (at least 4) that tells
    them apart, so that a printed comparison reads as the true one (rounding is monotonic)."""
    for digits in range(4, 18):
        a, b = f"{value:.{digits}g}", f"{bound:.{digits}g}"
        if a != b:
            break
    return a, b


def quintic(t, t0: float, T: float):
    """Smooth 0→1 time scaling ``10τ³ − 15τ⁴ + 6τ⁵``, τ = clamp((t − t0)/T): C² (zero speed and
    acceleration at both ends), so q̈_r exists and is continuous everywhere.

    Parameters
    ----------
    t : casadi.SX
        Time (s).
    t0 : float
        Start of the segment (s).
    T : float
        Its duration (s), positive.

    Returns
    -------
    casadi.SX
        The scaling s(t): 0 before ``t0``, 1 after ``t0 + T``.
    """
    tau = ca.fmin(ca.fmax((t - t0) / T, 0.0), 1.0)
    return tau ** 3 * (10.0 + tau * (-15.0 + 6.0 * tau))


def _num(design, val, key, *, positive=False, nonneg=False) -> float:
    return check.number(val, scenario_where(design, "reference", key), above=0 if positive else None,
                        minimum=0 if nonneg else None)


def _nums(design, val, key, length, **kw) -> list[float]:
    if not isinstance(val, (list, tuple)):
        val = [val] * length
    if len(val) != length:
        raise ModelError(f"must be {length} numbers, got {check.got(val)}", where=scenario_where(design, "reference", key))
    return [_num(design, v, key, **kw) for v in val]


def reference_options(design: dict, m: ReferenceInputs | None = None) -> dict:
    """The resolved ``[scenario.reference]`` table (defaults filled in, validated).

    ``kind = "path"`` (default for n = 2): the seed's Cartesian path through analytic inverse
    kinematics — keys ``start`` [x, y] m, ``sideways`` m (+x), ``perpendicular`` m (+y), ``radius`` m
    (one counter-clockwise circle whose centre lies ``radius`` to −x of its start), ``t_start`` s,
    ``durations`` [3] s, ``elbow`` ("up": the elbow above the shoulder–hand line, "down"),
    ``singularity_margin`` m, and ``link_lengths`` [L1, L2] m (default: the model's ``L1``, ``L2``).

    ``kind = "sines"`` (default otherwise): ``q_r,j(t) = offset_j + amplitude_j sin(2π frequency_j t +
    phase_j)`` (rad, rad, Hz, rad; scalars or lists of n).

    Parameters
    ----------
    design : dict
        design.json, model.json or the part of it a model file gives (``name``, ``n``, ``params``,
        ``scenario``, ``model_file``).
    m : ReferenceInputs, optional
        What is read of ``design`` (anything with ``n`` and ``scenario``, such as codegen's parsed
        design); default :func:`reference_inputs` of ``design``.

    Returns
    -------
    dict
        The table with every key resolved (``kind`` and that kind's keys).

    Raises
    ------
    ModelError
        A bad key or value, naming ``<file>: [scenario.reference].<key>``.
    """
    m = m or reference_inputs(design)
    raw = m.scenario.get("reference", {})
    check.table(raw, scenario_where(design, "reference"))
    have_lengths = "L1" in design.get("params", {}) and "L2" in design.get("params", {})
    kind = raw.get("kind", "path" if m.n == 2 and (have_lengths or "link_lengths" in raw) else "sines")
    check.choice(kind, scenario_where(design, "reference", "kind"), ("path", "sines"))
    if kind == "path":
        if m.n != 2:
            raise ModelError(f"'path' needs a two-link arm, this model has n = {m.n}",
                             where=scenario_where(design, "reference", "kind"))
        known = set(PATH_DEFAULTS) | {"link_lengths"}
    else:
        known = set(SINES_DEFAULTS)
    check.no_unknown(raw, known, scenario_where(design, "reference"), extra=f"; for kind = {kind!r}")
    if kind == "sines":
        o = {**SINES_DEFAULTS, **raw}
        return {"kind": "sines",
                "offset": _nums(design, o["offset"], "offset", m.n),
                "amplitude": _nums(design, o["amplitude"], "amplitude", m.n),
                "frequency": _nums(design, o["frequency"], "frequency", m.n, nonneg=True),
                "phase": _nums(design, o["phase"], "phase", m.n)}
    o = {**PATH_DEFAULTS, **raw}
    if "link_lengths" in raw:
        lengths = _nums(design, raw["link_lengths"], "link_lengths", 2, positive=True)
    elif have_lengths:
        lengths = [float(design["params"]["L1"]), float(design["params"]["L2"])]
    else:
        raise ModelError("the model has no parameters L1, L2; give link_lengths = [L1, L2]",
                         where=scenario_where(design, "reference", "link_lengths"))
    check.choice(o["elbow"], scenario_where(design, "reference", "elbow"), ("up", "down"))
    return {"kind": "path",
            "start": _nums(design, o["start"], "start", 2),
            "sideways": _num(design, o["sideways"], "sideways"),
            "perpendicular": _num(design, o["perpendicular"], "perpendicular"),
            "radius": _num(design, o["radius"], "radius", nonneg=True),
            "t_start": _num(design, o["t_start"], "t_start", nonneg=True),
            "durations": _nums(design, o["durations"], "durations", 3, positive=True),
            "elbow": o["elbow"],
            "singularity_margin": _num(design, o["singularity_margin"], "singularity_margin", nonneg=True),
            "link_lengths": lengths}


def path_point(o: dict, t):
    """End-effector point P(t) = start + s1·sideways·e_x + s2·perpendicular·e_y + circle(s3).

    Parameters
    ----------
    o : dict
        A resolved ``kind = "path"`` table (:func:`reference_options`).
    t : casadi.SX
        Time (s).

    Returns
    -------
    tuple
        ``(px, py)`` in m, the shoulder at the origin and y up.
    """
    t1 = o["t_start"]
    d1, d2, d3 = o["durations"]
    s1, s2, s3 = quintic(t, t1, d1), quintic(t, t1 + d1, d2), quintic(t, t1 + d1 + d2, d3)
    R, th = o["radius"], 2 * math.pi * s3
    px = o["start"][0] + o["sideways"] * s1 + R * (ca.cos(th) - 1.0)
    py = o["start"][1] + o["perpendicular"] * s2 + R * ca.sin(th)
    return px, py


def inverse_kinematics(o: dict, px, py):
    """Analytic inverse kinematics, angles from the downward vertical (a = x, b = −y frame).

    Parameters
    ----------
    o : dict
        A resolved ``kind = "path"`` table: ``link_lengths`` and ``elbow`` are read.
    px, py : casadi.SX
        The end-effector point (m).

    Returns
    -------
    casadi.SX
        ``[q1; q2]`` (rad) on the ``elbow`` branch (``"up"``: q2 < 0).
    """
    L1, L2 = o["link_lengths"]
    a, b = px, -py
    c2 = (a * a + b * b - L1 * L1 - L2 * L2) / (2 * L1 * L2)
    sgn = -1.0 if o["elbow"] == "up" else 1.0
    s2 = sgn * ca.sqrt(ca.fmax(1.0 - c2 * c2, 0.0))
    q2 = ca.atan2(s2, c2)
    q1 = ca.atan2(a, b) - ca.atan2(L2 * s2, L1 + L2 * c2)
    return ca.vertcat(q1, q2)


def check_path(design: dict, o: dict, t_end: float) -> None:
    """Dense check: every point reachable and away from singularities, joint path continuous.

    Parameters
    ----------
    design : dict
        The design (only ``model_file`` is read, for the error's location).
    o : dict
        A resolved ``kind = "path"`` table.
    t_end : float
        The end of the path (s); it is sampled every millisecond from 0.

    Raises
    ------
    ModelError
        At the first point out of reach, too near a singularity, or where the joint path jumps. The
        distance and its bound are printed with as many digits as it takes to tell them apart.
    """
    L1, L2 = o["link_lengths"]
    margin = o["singularity_margin"]
    rmin, rmax = abs(L1 - L2) + margin, L1 + L2 - margin
    t = ca.SX.sym("t")
    px, py = path_point(o, t)
    f = ca.Function("path", [t], [ca.vertcat(px, py, inverse_kinematics(o, px, py))])
    ts = np.arange(0.0, t_end + 5e-4, 1e-3)
    vals = np.array(f.map(len(ts))(ts.reshape(1, -1)))
    r = np.hypot(vals[0], vals[1])
    bad = np.nonzero((r < rmin) | (r > rmax))[0]
    if bad.size:
        k = bad[0]
        if r[k] > rmax:
            dist, bound = _apart(r[k], rmax)
            why = f"unreachable: distance {dist} m from the shoulder exceeds L1 + L2 - margin = {bound} m"
        else:
            dist, bound = _apart(r[k], rmin)
            why = (f"at or near the singularity: distance {dist} m from the shoulder is below "
                   f"|L1 - L2| + margin = {bound} m")
        raise ModelError(f"the path at t = {ts[k]:.3f} s, point ({vals[0, k]:.4g}, {vals[1, k]:.4g}) m, is {why}",
                         where=scenario_where(design, "reference"))
    jump = np.nonzero(np.abs(np.diff(vals[2:4], axis=1)).max(axis=0) > 0.5)[0]
    if jump.size:
        k = jump[0] + 1
        raise ModelError(f"the joint path jumps at t = {ts[k]:.3f} s, point ({vals[0, k]:.4g}, "
                         f"{vals[1, k]:.4g}) m (it crosses the branch cut straight above the shoulder)",
                         where=scenario_where(design, "reference"))


def reference_function(design: dict, m: ReferenceInputs | None = None) -> tuple[ca.Function, dict]:
    """The reference ``<name>_reference(t) -> (xr, dxr)`` of a design, and its resolved table.

    ``kind = "path"``: the Cartesian path (:func:`path_point`, :func:`quintic` per segment) through
    :func:`inverse_kinematics`, checked densely first (:func:`check_path`); ``kind = "sines"``: the
    joint-space sines. ``dxr`` and the accelerations are CasADi's exact derivatives.

    Parameters
    ----------
    design : dict
        As for :func:`reference_options`.
    m : ReferenceInputs, optional
        What is read of ``design`` (``name``, ``n``, ``scenario``); default :func:`reference_inputs`.

    Returns
    -------
    tuple
        ``(function, info)``: the SX function ``(t[1]) -> (xr[2n], dxr[2n])`` and the resolved table
        (with ``t_end`` for a path).

    Raises
    ------
    ModelError
        A bad ``[scenario.reference]`` key, or a path that is unreachable or crosses a singularity.
    """
    m = m or reference_inputs(design)
    o = reference_options(design, m)
    n = m.n
    t = ca.SX.sym("t")
    if o["kind"] == "path":
        t_end = o["t_start"] + sum(o["durations"])
        check_path(design, o, t_end)
        q = inverse_kinematics(o, *path_point(o, t))
        o = {**o, "t_end": t_end}
    else:
        q = ca.vertcat(*[o["offset"][j] + o["amplitude"][j] *
                         ca.sin(2 * math.pi * o["frequency"][j] * t + o["phase"][j]) for j in range(n)])
    dq = ca.jacobian(q, t)
    ddq = ca.jacobian(dq, t)
    f = ca.Function(f"{m.name}_reference", [t], [ca.vertcat(q, dq), ca.vertcat(dq, ddq)],
                    ["t"], ["xr", "dxr"])
    return f, o
