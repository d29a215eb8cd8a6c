"""The ``[design]`` section of a model file: every key the ``lmi`` stage reads, parsed and validated.

:func:`parse_design` takes the raw ``[design]`` and ``[scenario]`` tables and the joint count n and
returns a frozen :class:`DesignOptions`, every default filled in. Of ``[scenario]`` it reads only
``dt``, which is optional but must be a positive number when given. An unknown key, a wrong type or
range, or keys that cannot work together raise :class:`~tsfuzzy.errors.ModelError` (exit 2) whose
``where`` names ``[design].<key>`` (or ``[scenario].dt``), after ``<file>: `` when ``file`` is given
(:func:`in_file`).

Every key with its default and meaning, and why the defaults are what they are: docs/lmi.md,
"The [design] keys".
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any, Mapping

import numpy as np

from tsfuzzy.errors import ModelError
from tsfuzzy import sensing
from tsfuzzy.defaults import DEFAULT_DT

VARIANTS = ("corrected", "as_printed")
MODES = ("synthesis", "analysis")
SHAPINGS = ("zoh_disk", "none")
STRUCTURES = ("pdc", "E_rules", "common")
SOLVERS = ("clarabel", "scs")
PREMISE_SETS = ("auto", "box", "polytope")


@dataclass(frozen=True)
class DesignOptions:
    """Validated ``[design]`` options plus the sample period ``dt`` of ``[scenario]`` (optional there:
    :data:`tsfuzzy.defaults.DEFAULT_DT` when absent, recorded in ``dt_source``)."""

    dt: float
    dt_source: str = "[scenario].dt"   # or "default" (tsfuzzy.defaults.DEFAULT_DT, no dt in the model)
    mode: str = "synthesis"
    variant: str = "corrected"
    alpha: float = 0.5
    zeta: float | None = None          # None = minimize
    C_z: tuple | None = None           # p×4n as nested tuples; None = default [I 0]
    shaping: str = "zoh_disk"
    zoh_radius: float = 0.95
    zoh_rho_max: float = 0.99
    sampled_hinf: bool = False
    gain_structure: str = "pdc"
    fixed_gain: tuple | None = None    # n×2n nested tuples (analysis mode)
    scheduled_gain: tuple | None = None  # (omega n-tuple 1/s, damping n-tuple, cancel_matched) (analysis mode)
    implemented_loop: tuple | None = None  # (preset name or "", sorted (key, value) of the chain) to certify
    implemented_rho: float = 0.995
    effort_weight: float = 0.0         # rad/(N m): the implemented-loop certificate bounds [e_q; W u]
    implemented_synthesis: tuple | None = None  # (rounds, tolerance): refine the start gains for that loop
    multiplier_bound: float | None = None
    strictness: float = 1e-6
    central_gap: float = 1.0
    gain_digits: int = 7
    solver: str = "clarabel"
    fallback_scs: bool = False
    premise_set: str = "auto"          # E premises over their box, or modelgen's certified polytope
    max_rule_pairs: int = 1024
    max_lmi_rows: int = 40000

    def cz_matrix(self, n: int) -> np.ndarray:
        """C_z as a p×4n array (the default is ``[I_2n 0]``)."""
        if self.C_z is None:
            return np.hstack([np.eye(2 * n), np.zeros((2 * n, 2 * n))])
        return np.array(self.C_z, dtype=float)

    def as_dict(self) -> dict:
        """The resolved options, JSON-ready (ζ ``None`` becomes ``"minimize"``)."""
        out = {f.name: getattr(self, f.name) for f in fields(self)}
        out["zeta"] = "minimize" if self.zeta is None else self.zeta
        for key in ("C_z", "fixed_gain"):
            if out[key] is not None:
                out[key] = [list(r) for r in out[key]]
        if self.scheduled_gain is not None:
            om, ze, cancel = self.scheduled_gain
            out["scheduled_gain"] = {"omega": list(om), "damping": list(ze), "cancel_matched": cancel}
        if self.implemented_loop is not None:
            out["implemented_loop"] = {"preset": self.implemented_loop[0] or None, **dict(self.implemented_loop[1])}
        if self.implemented_synthesis is not None:
            out["implemented_synthesis"] = dict(zip(SYNTHESIS_DEFAULTS, self.implemented_synthesis))
        return out

    def implemented_sensing(self) -> dict | None:
        """The ``[scenario.sensing]`` keys of the loop to certify (``implemented_loop``), or ``None``."""
        return None if self.implemented_loop is None else dict(self.implemented_loop[1])


def _where(key: str) -> str:
    return f"[design].{key}"


def _number(key: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ModelError(f"must be a number, got {type(value).__name__} {value!r}", where=_where(key))
    value = float(value)
    if not math.isfinite(value):
        raise ModelError(f"must be finite, got {value!r}", where=_where(key))
    return value


def _int(key: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ModelError(f"must be an integer, got {type(value).__name__} {value!r}", where=_where(key))
    if value < 1:
        raise ModelError(f"must be ≥ 1, got {value}", where=_where(key))
    return value


def _choice(key: str, value: Any, choices: tuple) -> str:
    if not isinstance(value, str) or value not in choices:
        raise ModelError(f"must be one of {', '.join(map(repr, choices))}, got {value!r}",
                         where=_where(key))
    return value


def _matrix(key: str, value: Any, rows: int | None, cols: tuple[int, ...]) -> np.ndarray:
    bad = ModelError(f"must be a matrix (list of equal-length lists of numbers) with "
                     f"{'' if rows is None else f'{rows} rows and '}"
                     f"{' or '.join(map(str, cols))} columns, got {value!r}", where=_where(key))
    if not isinstance(value, (list, tuple)) or not value:
        raise bad
    out = []
    for row in value:
        if not isinstance(row, (list, tuple)):
            raise bad
        out.append([_number(key, v) for v in row])
    if len({len(r) for r in out}) != 1 or len(out[0]) not in cols or (rows is not None and len(out) != rows):
        raise bad
    return np.array(out, dtype=float)


def _diag_entries(key: str, value: Any, n: int) -> list[float]:
    if isinstance(value, (list, tuple)):
        if len(value) != n:
            raise ModelError(f"must be a number or a list of {n} numbers, got {value!r}", where=_where(key))
        return [_number(key, v) for v in value]
    return [_number(key, value)] * n


def in_file(exc: ModelError, file: str) -> ModelError:
    """``exc`` located in the model file: ``<file>: [design].<key>: …`` like every other stage.

    Only an error whose location is a bare model-file section (``[design]…`` or ``[scenario]…``) gets
    the prefix; one that already names a file (``model.json: B``) or none is returned unchanged.
    """
    where = exc.where or ""
    if not file or not where.startswith("["):
        return exc
    message = str(exc)[len(where) + 2:]
    located = ModelError(message, where=f"{file}: {where}")
    located.__cause__ = exc.__cause__
    return located


CHAIN_KEYS = ("delay_steps", "velocity", "velocity_filter_hz")  # of [scenario.sensing] that the loop model uses


def _chain(where: str, raw: Any, dt: float) -> dict:
    """The loop-model keys of a ``[scenario.sensing]``-like table, checked (the rest of it is ignored)."""
    if not isinstance(raw, Mapping):
        raise ModelError(f"must be a table, got {raw!r}", where=where)
    out = {}
    for key, check, default, args in (("delay_steps", sensing.delay_periods, 0, ()),
                                      ("velocity", sensing.velocity_kind, "exact", ()),
                                      ("velocity_filter_hz", sensing.filter_cutoff, 0.0, (dt,))):
        try:   # the checks the harness applies to [scenario.sensing] (one definition, tsfuzzy.sensing)
            out[key] = check(raw.get(key, default), *args)
        except sensing.SensingValueError as exc:
            raise ModelError(f"{key}: {exc}", where=where) from None
    out["dt"] = float(dt)
    return out


def _implemented(value: Any, scenario: Mapping[str, Any], dt: float) -> tuple:
    """``[design].implemented_loop``: a ``[scenario.presets]`` name (its sensing and dt) or a table."""
    where = _where("implemented_loop")
    if isinstance(value, str):
        presets = scenario.get("presets") or {}
        if not isinstance(presets, Mapping) or value not in presets or not isinstance(presets[value], Mapping):
            raise ModelError(f"names no [scenario.presets] table (the model file has: "
                             f"{', '.join(presets) if isinstance(presets, Mapping) else 'none'}), got {value!r}",
                             where=where)
        pr = presets[value]
        pdt = pr.get("dt", dt)
        if isinstance(pdt, bool) or not isinstance(pdt, (int, float)) or not pdt > 0:
            raise ModelError(f"the preset's dt must be a positive number, got {pdt!r}", where=where)
        sensing = pr.get("sensing", scenario.get("sensing", {}))
        return value, tuple(sorted(_chain(f"{where} = {value!r}: [scenario.presets.{value}.sensing]", sensing,
                                          float(pdt)).items()))
    if isinstance(value, Mapping):
        extra = set(value) - set(CHAIN_KEYS)
        if extra:
            raise ModelError(f"unknown key(s) {sorted(extra)} (known: {', '.join(CHAIN_KEYS)})", where=where)
        return "", tuple(sorted(_chain(where, value, dt).items()))
    raise ModelError(f"must be a [scenario.presets] name or a table of {', '.join(CHAIN_KEYS)}, got {value!r}",
                     where=where)


def preset_chain(name: str, scenario: Mapping[str, Any] | None) -> dict:
    """The loop-model keys (``delay_steps``, ``velocity``, ``velocity_filter_hz``, ``dt``) of the
    ``[scenario.presets.<name>]`` table, checked as ``[design].implemented_loop = "<name>"`` is."""
    scenario = dict(scenario or {})
    dt = scenario.get("dt", DEFAULT_DT)
    return dict(_implemented(name, scenario, float(dt))[1])


# [design].implemented_synthesis = true: these P–F rounds at most, stopping when one lowers γ by less
# than this fraction (lmi.loop_synthesis)
SYNTHESIS_DEFAULTS = {"iterations": 6, "tolerance": 0.01}


def _synthesis(value: Any) -> tuple:
    """``[design].implemented_synthesis``: ``true`` (the defaults of :mod:`lmi.loop_synthesis`) or a
    table of ``iterations`` (P–F rounds, ≥ 1) and ``tolerance`` (stop when a round lowers γ by less than
    this fraction, in [0, 1))."""
    where = _where("implemented_synthesis")
    if value is True:
        return tuple(SYNTHESIS_DEFAULTS.values())
    if not isinstance(value, Mapping):
        raise ModelError(f"must be true, false or a table of {', '.join(SYNTHESIS_DEFAULTS)}, got {value!r}",
                         where=where)
    extra = set(value) - set(SYNTHESIS_DEFAULTS)
    if extra:
        raise ModelError(f"unknown key(s) {sorted(extra)} (known: {', '.join(SYNTHESIS_DEFAULTS)})", where=where)
    rounds = value.get("iterations", SYNTHESIS_DEFAULTS["iterations"])
    if isinstance(rounds, bool) or not isinstance(rounds, int) or rounds < 1:
        raise ModelError(f"iterations: must be an integer >= 1, got {rounds!r}", where=where)
    tol = value.get("tolerance", SYNTHESIS_DEFAULTS["tolerance"])
    if isinstance(tol, bool) or not isinstance(tol, (int, float)) or not 0 <= tol < 1:
        raise ModelError(f"tolerance: must be a number in [0, 1), got {tol!r}", where=where)
    return (rounds, float(tol))


def _scheduled(value: Any, n: int) -> tuple:
    """``[design].scheduled_gain = {omega, damping, cancel_matched}``."""
    where = _where("scheduled_gain")
    if not isinstance(value, Mapping) or not {"omega", "damping"} <= set(value) \
            or set(value) - {"omega", "damping", "cancel_matched"}:
        raise ModelError(f"must be a table with omega, damping and optionally cancel_matched, got {value!r}",
                         where=where)
    om = _diag_entries("scheduled_gain", value["omega"], n)
    ze = _diag_entries("scheduled_gain", value["damping"], n)
    if any(v <= 0 for v in om + ze):
        raise ModelError(f"omega and damping must be > 0, got {om} and {ze}", where=where)
    cancel = value.get("cancel_matched", True)
    if not isinstance(cancel, bool):
        raise ModelError(f"cancel_matched must be true or false, got {cancel!r}", where=where)
    return tuple(om), tuple(ze), cancel


def parse_design(design: Mapping[str, Any] | None, scenario: Mapping[str, Any] | None,
                 n: int, *, file: str = "") -> DesignOptions:
    """Validate the raw ``[design]`` table (and ``[scenario].dt``) of a model with ``n`` joints.

    ``file``, the model file (model.json's ``model_file``), prefixes every error's location:
    ``<file>: [design].<key>`` (without it: ``[design].<key>``).
    """
    try:
        return _parse_design(design, scenario, n)
    except ModelError as exc:
        raise in_file(exc, file) from None


def _parse_design(design: Mapping[str, Any] | None, scenario: Mapping[str, Any] | None,
                  n: int) -> DesignOptions:
    design = dict(design or {})
    scenario = dict(scenario or {})
    # [scenario].dt is optional (README, harness): the same default as every other stage.
    dt_given = "dt" in scenario
    dt = scenario["dt"] if dt_given else DEFAULT_DT
    if isinstance(dt, bool) or not isinstance(dt, (int, float)) or not math.isfinite(dt) or dt <= 0:
        raise ModelError(f"must be a positive number of seconds, got {dt!r}", where="[scenario].dt")

    known = {f.name for f in fields(DesignOptions)} - {"dt", "dt_source"}
    for key in design:
        if key not in known:
            raise ModelError(f"unknown option (known: {', '.join(sorted(known))})", where=_where(str(key)))

    kw: dict[str, Any] = {"dt": float(dt), "dt_source": "[scenario].dt" if dt_given else "default"}
    if "mode" in design:
        kw["mode"] = _choice("mode", design["mode"], MODES)
    if "variant" in design:
        kw["variant"] = _choice("variant", design["variant"], VARIANTS)
    if "alpha" in design:
        kw["alpha"] = _number("alpha", design["alpha"])
        if kw["alpha"] < 0:
            raise ModelError(f"the decay rate must be ≥ 0, got {kw['alpha']}", where=_where("alpha"))
    if "zeta" in design:
        z = design["zeta"]
        if z != "minimize":
            z = _number("zeta", z) if not isinstance(z, str) else None
            if z is None:
                raise ModelError(f"must be a number > 0 or \"minimize\", got {design['zeta']!r}",
                                 where=_where("zeta"))
            if z <= 0:
                raise ModelError(f"the attenuation must be > 0, got {z}", where=_where("zeta"))
            kw["zeta"] = z
    if "C_z" in design:
        cz = _matrix("C_z", design["C_z"], None, (2 * n, 4 * n))
        if cz.shape[1] == 2 * n:
            cz = np.hstack([cz, np.zeros_like(cz)])
        kw["C_z"] = tuple(tuple(r) for r in cz.tolist())
    if "shaping" in design:
        kw["shaping"] = _choice("shaping", design["shaping"], SHAPINGS)
    for key in ("zoh_radius", "zoh_rho_max"):
        if key in design:
            v = _number(key, design[key])
            if not 0 < v < 1:
                raise ModelError(f"must lie in (0, 1), got {v}", where=_where(key))
            kw[key] = v
    if "gain_structure" in design:
        kw["gain_structure"] = _choice("gain_structure", design["gain_structure"], STRUCTURES)
    if "multiplier_bound" in design:
        v = design["multiplier_bound"]
        if v is False:
            kw["multiplier_bound"] = None
        else:
            v = _number("multiplier_bound", v)
            if v <= 0:
                raise ModelError(f"must be > 0 (or false), got {v}", where=_where("multiplier_bound"))
            kw["multiplier_bound"] = v
    if "strictness" in design:
        v = _number("strictness", design["strictness"])
        if v <= 0:
            raise ModelError(f"must be > 0, got {v}", where=_where("strictness"))
        kw["strictness"] = v
    if "central_gap" in design:
        v = _number("central_gap", design["central_gap"])
        if v <= 0:
            raise ModelError(f"must be > 0, got {v}", where=_where("central_gap"))
        kw["central_gap"] = v
    if "gain_digits" in design:
        v = _int("gain_digits", design["gain_digits"])
        if not 3 <= v <= 15:
            raise ModelError(f"must lie in 3 … 15, got {v}", where=_where("gain_digits"))
        kw["gain_digits"] = v
    if "solver" in design:
        kw["solver"] = _choice("solver", design["solver"], SOLVERS)
    if "premise_set" in design:
        kw["premise_set"] = _choice("premise_set", design["premise_set"], PREMISE_SETS)
    for key in ("fallback_scs", "sampled_hinf"):
        if key in design:
            if not isinstance(design[key], bool):
                raise ModelError(f"must be true or false, got {design[key]!r}", where=_where(key))
            kw[key] = design[key]
    for key in ("max_rule_pairs", "max_lmi_rows"):
        if key in design:
            kw[key] = _int(key, design[key])
    if "fixed_gain" in design:
        g = design["fixed_gain"]
        if isinstance(g, Mapping):
            extra = set(g) - {"kp", "kd"}
            if extra or not {"kp", "kd"} <= set(g):
                raise ModelError(f"a table must have exactly the keys kp and kd, got {sorted(g)}",
                                 where=_where("fixed_gain"))
            F = np.hstack([np.diag(_diag_entries("fixed_gain", g["kp"], n)),
                           np.diag(_diag_entries("fixed_gain", g["kd"], n))])
        else:
            F = _matrix("fixed_gain", g, n, (2 * n,))
        kw["fixed_gain"] = tuple(tuple(r) for r in F.tolist())

    if design.get("scheduled_gain") is False:  # false = none (so that --set can switch a model file's off)
        del design["scheduled_gain"]
    if design.get("implemented_loop") is False:
        del design["implemented_loop"]
    if design.get("implemented_synthesis") is False:
        del design["implemented_synthesis"]
    if "scheduled_gain" in design:
        if "fixed_gain" in design:
            raise ModelError("give fixed_gain or scheduled_gain, not both", where=_where("scheduled_gain"))
        kw["scheduled_gain"] = _scheduled(design["scheduled_gain"], n)
    if "implemented_loop" in design:
        kw["implemented_loop"] = _implemented(design["implemented_loop"], scenario, float(dt))
    if "implemented_synthesis" in design:
        kw["implemented_synthesis"] = _synthesis(design["implemented_synthesis"])
    if "effort_weight" in design:
        v = _number("effort_weight", design["effort_weight"])
        if v < 0:
            raise ModelError(f"must be >= 0 (rad per N m), got {v}", where=_where("effort_weight"))
        kw["effort_weight"] = v
    if "implemented_rho" in design:
        v = _number("implemented_rho", design["implemented_rho"])
        if not 0 < v <= 1:
            raise ModelError(f"must lie in (0, 1], got {v}", where=_where("implemented_rho"))
        kw["implemented_rho"] = v

    if "multiplier_bound" not in design and kw.get("mode", "synthesis") == "synthesis":
        kw["multiplier_bound"] = 1e4
    opts = DesignOptions(**kw)
    if opts.mode == "analysis" and opts.fixed_gain is None and opts.scheduled_gain is None:
        raise ModelError("analysis mode certifies a given gain: set fixed_gain (an n×2n matrix or "
                         "{kp = .., kd = ..}) or scheduled_gain", where=_where("fixed_gain"))
    for key in ("fixed_gain", "scheduled_gain"):
        if opts.mode == "synthesis" and getattr(opts, key) is not None:
            raise ModelError("only used with mode = \"analysis\"", where=_where(key))
    if opts.implemented_synthesis is not None:
        # it refines given gains for the implemented loop: it needs that loop and gains to start from
        if opts.implemented_loop is None:
            raise ModelError("refines the gains for the loop of [design].implemented_loop: set it too",
                             where=_where("implemented_synthesis"))
        if opts.mode != "analysis":
            raise ModelError("starts from the gains of mode = \"analysis\" (scheduled_gain or fixed_gain), "
                             "which its result then replaces; Theorem 1 synthesis has no implemented-loop "
                             "certificate to start from", where=_where("implemented_synthesis"))
    # The sampled loop's state is e at the sampling instants; ė there is not a state of the ZOH model
    # (it has a feedthrough from the held u and w), so the sampled bound supports p = C_z1 e only.
    if opts.sampled_hinf and np.any(opts.cz_matrix(n)[:, 2 * n:] != 0):
        raise ModelError("the sampled-loop H-infinity LMI bounds p_k = C_z1 e_k only: C_z must have its "
                         "C_z2 part (the columns acting on de/dt) zero, or set sampled_hinf = false",
                         where=f"{_where('sampled_hinf')} with {_where('C_z')}")
    # The design disk only exists in synthesis with the ZOH-disk shaping; elsewhere zoh_radius is unused
    # and zoh_rho_max alone is the acceptance limit, so there is nothing to compare.
    if opts.mode == "synthesis" and opts.shaping == "zoh_disk" and opts.zoh_radius > opts.zoh_rho_max:
        given = [key for key in ("zoh_radius", "zoh_rho_max") if key in design] or ["zoh_radius"]
        raise ModelError(f"the design disk zoh_radius ({opts.zoh_radius}"
                         f"{'' if 'zoh_radius' in design else ', the default'}) must not be wider than the "
                         f"acceptance limit zoh_rho_max ({opts.zoh_rho_max}"
                         f"{'' if 'zoh_rho_max' in design else ', the default'})",
                         where=" and ".join(_where(key) for key in given))
    return opts
