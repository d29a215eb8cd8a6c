"""The ``[design]`` section of a model file: the design method and every key it reads, validated.

``[design] method`` names a recipe (:data:`METHODS`): ``"theorem1"`` (the default) synthesizes PDC
gains by Theorem 1; ``"certify"`` certifies given constant gains (``fixed_gain``); ``"scheduled"``
certifies the inertia-scheduled gains (``scheduled_gain``); ``"refine"`` refines given gains for the
implemented loop (``implemented_loop``) by P–F LMI alternation. Each method reads :data:`SHARED_KEYS`
and its own keys; any other key is an error naming the method. :func:`parse_design` checks every
key and every rule between keys (:func:`_cross_rules`, the one place they live) and returns a frozen
:class:`DesignOptions` whose fields are the method's expanded options (what design.json records).
Errors are :class:`~tsfuzzy.errors.ModelError` (exit 2) naming ``[design].<key>`` (or
``[scenario].dt``), after ``<file>: `` when ``file`` is given (:func:`in_file`).

The deprecated spellings of 0.5 (``mode``, ``implemented_synthesis``, ``fallback_scs``, ``solver`` as a
string) are translated with a warning each (:attr:`DesignOptions.deprecations`) until
:data:`LEGACY_REMOVED_IN`. Every key with its type, unit and default: docs/model-file.md.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from typing import Any, Mapping

import numpy as np

from tsfuzzy import check, sensing
from tsfuzzy.errors import ModelError, ToolchainError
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
    method: str = "theorem1"           # the recipe (METHODS); the fields below are its expanded options
    mode: str = "synthesis"            # the method's LMIs: gains as variables, or given and certified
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
    scheduled_gain: tuple | None = None  # (omega n-tuple 1/s, damping n-tuple, cancel_matched, integral
    #                                      n-tuple or None) (analysis mode)
    implemented_loop: tuple | None = None  # (preset name or "", sorted (key, value) of the chain) to certify
    implemented_rho: float = 0.995
    effort_weight: float = 0.0         # rad/(N m): the implemented-loop certificate bounds [e_q; W u]
    velocity_lowpass: tuple = (0.0,)   # Hz: the controller's own low-pass on the velocity estimate (0 = none);
    #                                    method = "robust" chooses among several
    set_lyapunov: tuple = (False, 1)   # (per_plant, filter_segments): the Lyapunov matrices of the set
    #                                    certificate (lmi.set_certificate; SET_LYAPUNOV_DEFAULTS's order)
    implemented_synthesis: tuple | None = None  # (rounds, tolerance): refine the start gains for that loop
    robust: tuple | None = None        # (margins, dampings, quantization_torque, integrals, torque_rate): method =
    #                                    "robust"'s search (lmi.robust_design; ROBUST_DEFAULTS's order)
    multiplier_bound: float | None = None
    strictness: float = 1e-6
    central_gap: float = 1.0
    gain_digits: int = 7
    solvers: tuple = ("clarabel",)     # tried in this order
    solver: str = "clarabel"           # solvers[0]
    fallback_scs: bool = False         # "scs" in solvers[1:]
    premise_set: str = "auto"          # E premises over their box, or modelgen's certified polytope
    max_rule_pairs: int = 1024
    max_lmi_rows: int = 40000
    deprecations: tuple = field(default=(), compare=False)  # warnings for deprecated keys (not recorded)

    def cz_matrix(self, n: int) -> np.ndarray:
        """C_z as a p×4n array (the default is ``[I_2n 0]``)."""
        if self.C_z is None:
            return np.hstack([np.eye(2 * n), np.zeros((2 * n, 2 * n))])
        return np.array(self.C_z, dtype=float)

    def as_dict(self) -> dict:
        """The resolved options, JSON-ready (ζ ``None`` becomes ``"minimize"``)."""
        out = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "deprecations"}
        out["solvers"] = list(self.solvers)
        out["zeta"] = "minimize" if self.zeta is None else self.zeta
        for key in ("C_z", "fixed_gain"):
            if out[key] is not None:
                out[key] = [list(r) for r in out[key]]
        if self.scheduled_gain is not None:
            om, ze, cancel, beta = self.scheduled_gain
            out["scheduled_gain"] = {"omega": list(om), "damping": list(ze), "cancel_matched": cancel,
                                     "integral": None if beta is None else list(beta)}
        if self.implemented_loop is not None:
            out["implemented_loop"] = {"preset": self.implemented_loop[0] or None, **dict(self.implemented_loop[1])}
        out["velocity_lowpass"] = list(self.velocity_lowpass)
        if self.implemented_synthesis is not None:
            out["implemented_synthesis"] = dict(zip(SYNTHESIS_DEFAULTS, self.implemented_synthesis))
        out["set_lyapunov"] = dict(zip(SET_LYAPUNOV_DEFAULTS, self.set_lyapunov))
        if self.robust is not None:
            out["robust"] = {k: list(v) if isinstance(v, tuple) else v for k, v in zip(ROBUST_DEFAULTS, self.robust)}
        return out

    def implemented_sensing(self) -> dict | None:
        """The ``[scenario.sensing]`` keys of the loop to certify (``implemented_loop``) with the
        controller's low-pass (``velocity_lowpass_hz``; absent while ``method = "robust"`` still has several
        to choose from), or ``None``."""
        if self.implemented_loop is None:
            return None
        out = dict(self.implemented_loop[1])
        if len(self.velocity_lowpass) == 1:
            out["velocity_lowpass_hz"] = float(self.velocity_lowpass[0])
        return out


def _where(key: str) -> str:
    return f"[design].{key}"


def in_file(exc: ToolchainError, file: str) -> ToolchainError:
    """``exc`` located in the model file: ``<file>: [design].<key>: …`` like every other stage.

    An error located at a model-file section (``[design]…`` or ``[scenario]…``) gets the prefix; one of
    the lmi stage's own steps (``lmi solve``, ``lmi certificate``, …: the design as a whole) becomes
    ``<file>: [design] (lmi solve)``; one that already names a file (``model.json: B``) or none is
    returned unchanged. The type (exit code) is kept.
    """
    where = exc.where or ""
    if not file or not (where.startswith("[") or where.startswith("lmi")):
        return exc
    message = str(exc)[len(where) + 2:]
    located = type(exc)(message, where=f"{file}: {where if where.startswith('[') else f'[design] ({where})'}")
    located.__cause__ = exc.__cause__
    return located


CHAIN_KEYS = ("delay_steps", "velocity", "velocity_filter_hz")  # of [scenario.sensing] that the loop model uses


def _chain(where: str, raw: Any, dt: float) -> dict:
    """The loop-model keys of a ``[scenario.sensing]``-like table, checked (the rest of it is ignored)."""
    check.table(raw, where)
    out = {}
    for key, fn, default, args in (("delay_steps", sensing.delay_periods, 0, ()),
                                   ("velocity", sensing.velocity_kind, "exact", ()),
                                   ("velocity_filter_hz", sensing.filter_cutoff, 0.0, (dt,))):
        try:   # the checks the harness applies to [scenario.sensing] (one definition, tsfuzzy.sensing)
            out[key] = fn(raw.get(key, default), *args)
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
            names = list(presets) if isinstance(presets, Mapping) else []
            hint = check.closest(value, names)
            raise ModelError(f"must name a [scenario.presets] table (the model file has: "
                             f"{', '.join(names) or 'none'}), got {value!r}"
                             f"{f' (did you mean {hint!r}?)' if hint else ''}", where=where)
        pr = presets[value]
        pdt = pr.get("dt", dt)
        if isinstance(pdt, bool) or not isinstance(pdt, (int, float)) or not pdt > 0:
            raise ModelError(f"the preset's dt must be a positive number, got {pdt!r}", where=where)
        chain = pr.get("sensing", scenario.get("sensing", {}))
        return value, tuple(sorted(_chain(f"{where} = {value!r}: [scenario.presets.{value}.sensing]", chain,
                                          float(pdt)).items()))
    if isinstance(value, Mapping):
        check.no_unknown(value, CHAIN_KEYS, where)
        return "", tuple(sorted(_chain(where, value, dt).items()))
    raise ModelError(f"must be a [scenario.presets] name or a table of {', '.join(CHAIN_KEYS)}, "
                     f"got {check.got(value)}", where=where)


def preset_chain(name: str, scenario: Mapping[str, Any] | None) -> dict:
    """The loop-model keys (``delay_steps``, ``velocity``, ``velocity_filter_hz``, ``dt``) of the
    ``[scenario.presets.<name>]`` table, checked as ``[design].implemented_loop = "<name>"`` is."""
    scenario = dict(scenario or {})
    dt = scenario.get("dt", DEFAULT_DT)
    return dict(_implemented(name, scenario, float(dt))[1])


# [design].refine = true: these P–F rounds at most, stopping when one lowers γ by less than this
# fraction (lmi.loop_synthesis)
SYNTHESIS_DEFAULTS = {"iterations": 6, "tolerance": 0.01}


def _refine(value: Any, key: str) -> tuple:
    """``[design].refine``: ``true`` (the defaults of :mod:`lmi.loop_synthesis`) or a table of
    ``iterations`` (P–F rounds, ≥ 1) and ``tolerance`` (stop when a round lowers γ by less than this
    fraction, in [0, 1))."""
    where = _where(key)
    if value is True:
        return tuple(SYNTHESIS_DEFAULTS.values())
    check.table(value, where, f"true or a table of {', '.join(SYNTHESIS_DEFAULTS)}")
    check.no_unknown(value, SYNTHESIS_DEFAULTS, where)
    rounds = check.integer(value.get("iterations", SYNTHESIS_DEFAULTS["iterations"]), f"{where}.iterations", 1)
    tol = check.number(value.get("tolerance", SYNTHESIS_DEFAULTS["tolerance"]), f"{where}.tolerance",
                       minimum=0, below=1)
    return rounds, tol


# lmi.robust_design's settings, in the order of DesignOptions.robust
ROBUST_DEFAULTS = {"margin": (0.8, 0.6, 0.45), "damping": (0.2, 0.3, 0.5, 0.7), "quantization_torque": 0.3,
                   "integral": (0.0, 0.5, 1.0, 2.0), "torque_rate": None}


# method = "robust" without [design].velocity_lowpass_hz tries these cutoffs, as fractions of the Nyquist
# frequency of the implemented loop (0: none; dt = 1 ms gives 0, 50 and 100 Hz)
ROBUST_LOWPASS = (0.0, 0.1, 0.2)

SET_LYAPUNOV_DEFAULTS = {"per_plant": False, "filter_segments": 1}
MAX_FILTER_SEGMENTS = 16


def _set_lyapunov(value: Any) -> tuple:
    """``[design].set_lyapunov = {per_plant, filter_segments}``: one Lyapunov matrix of the set
    certificate per plant of the set (``per_plant``) and per piece of the filter-cutoff range
    (``filter_segments`` equal pieces in Hz, 1 to :data:`MAX_FILTER_SEGMENTS`); the defaults are one
    matrix for the whole set (:mod:`lmi.set_certificate`)."""
    where = _where("set_lyapunov")
    check.table(value, where, f"a table of {', '.join(SET_LYAPUNOV_DEFAULTS)}")
    check.no_unknown(value, SET_LYAPUNOV_DEFAULTS, where)
    per_plant = check.boolean(value.get("per_plant", False), f"{where}.per_plant")
    segments = check.integer(value.get("filter_segments", 1), f"{where}.filter_segments", 1, MAX_FILTER_SEGMENTS)
    return per_plant, segments


def _lowpass(value: Any) -> tuple:
    """``[design].velocity_lowpass_hz``: one cutoff (Hz, ≥ 0, 0 = none) or a list of them for
    ``method = "robust"`` to choose from (the Nyquist bound is a cross rule: it needs the loop's dt)."""
    where = _where("velocity_lowpass_hz")
    if isinstance(value, list):
        return _number_list(value, where, "cutoffs in Hz (0 = no low-pass)", minimum=0)
    return (check.number(value, where, minimum=0),)


def _number_list(value: Any, where: str, what: str, **bounds) -> tuple:
    if not isinstance(value, list) or not value:
        raise ModelError(f"must be a non-empty list of {what}, got {check.got(value)}", where=where)
    return tuple(check.number(v, f"{where}[{i}]", **bounds) for i, v in enumerate(value))


def _robust(value: Any, n: int | None = None) -> tuple:
    """``[design].robust``: ``true`` (the defaults) or ``{margin, damping, quantization_torque, integral}``:
    the fractions of the edge bandwidth tried (a number or a list, each in (0, 1)), the dampings tried
    (numbers > 0), the share of the torque limit the encoder's rounding may cause as RMS command, in
    (0, 1], the integral ratios β tried (numbers ≥ 0; 0 = no integral action), and the largest RMS
    command rate the rounding may cause (N·m/s, one number or one per joint; none by default)."""
    where = _where("robust")
    if value is True:
        value = {}
    check.table(value, where, f"true or a table of {', '.join(ROBUST_DEFAULTS)}")
    check.no_unknown(value, ROBUST_DEFAULTS, where)
    get = lambda k: value.get(k, list(ROBUST_DEFAULTS[k]) if isinstance(ROBUST_DEFAULTS[k], tuple) else ROBUST_DEFAULTS[k])  # noqa: E731
    m = get("margin")
    margin = (_number_list(m, f"{where}.margin", "fractions of the edge", above=0, below=1) if isinstance(m, list)
              else (check.number(m, f"{where}.margin", above=0, below=1),))
    damp = _number_list(get("damping"), f"{where}.damping", "dampings", above=0)
    share = check.number(get("quantization_torque"), f"{where}.quantization_torque", above=0, maximum=1)
    integral = _number_list(get("integral"), f"{where}.integral", "integral ratios", minimum=0)
    rate = value.get("torque_rate")
    if rate is not None:
        rate = (_number_list(rate, f"{where}.torque_rate", "rates", above=0) if isinstance(rate, list)
                else (check.number(rate, f"{where}.torque_rate", above=0),))
        if n is not None and len(rate) not in (1, n):
            raise ModelError(f"must be one number or one per joint ({n}), got {len(rate)}", where=f"{where}.torque_rate")
    return margin, damp, share, integral, rate


def _scheduled(value: Any, n: int) -> tuple:
    """``[design].scheduled_gain = {omega, damping, cancel_matched, integral}``."""
    where = _where("scheduled_gain")
    check.table(value, where, "a table with omega, damping and optionally cancel_matched")
    check.no_unknown(value, SUBKEYS["scheduled_gain"], where)
    check.require(value, ("omega", "damping"), where)
    om = check.per_joint(value["omega"], n, f"{where}.omega", "1/s per joint", above=0)
    ze = check.per_joint(value["damping"], n, f"{where}.damping", "per joint", above=0)
    cancel = check.boolean(value.get("cancel_matched", True), f"{where}.cancel_matched")
    beta = (None if "integral" not in value else
            check.per_joint(value["integral"], n, f"{where}.integral", "integral ratio per joint", minimum=0))
    return om, ze, cancel, beta


def _fixed(value: Any, n: int) -> tuple:
    """``[design].fixed_gain``: an n×2n matrix ``F`` (u = −F e), or ``{kp, kd}`` per joint."""
    where = _where("fixed_gain")
    if isinstance(value, Mapping):
        check.no_unknown(value, SUBKEYS["fixed_gain"], where)
        check.require(value, ("kp", "kd"), where)
        F = np.hstack([np.diag(check.per_joint(value["kp"], n, f"{where}.kp", "N m/rad per joint")),
                       np.diag(check.per_joint(value["kd"], n, f"{where}.kd", "N m s/rad per joint"))])
    else:
        F = np.array(check.matrix(value, where, n, (2 * n,)))
    return tuple(tuple(r) for r in F.tolist())


def _zeta(value: Any) -> float | None:
    if value == "minimize":
        return None
    if isinstance(value, str):
        raise ModelError(f"must be a number > 0 or \"minimize\", got {value!r}", where=_where("zeta"))
    return check.number(value, _where("zeta"), above=0)


def _C_z(value: Any, n: int) -> tuple:
    cz = np.array(check.matrix(value, _where("C_z"), None, (2 * n, 4 * n)))
    if cz.shape[1] == 2 * n:
        cz = np.hstack([cz, np.zeros_like(cz)])
    return tuple(tuple(r) for r in cz.tolist())


def _solvers(value: Any) -> tuple:
    where = _where("solver")
    if not isinstance(value, (list, tuple)) or not value:
        raise ModelError(f"must be a non-empty list of solvers to try in order, each of "
                         f"{', '.join(map(repr, SOLVERS))}, e.g. [\"clarabel\", \"scs\"]; got {check.got(value)}",
                         where=where)
    out = tuple(check.choice(v, f"{where}[{i}]", SOLVERS) for i, v in enumerate(value))
    if len(set(out)) != len(out):
        raise ModelError(f"names a solver twice: {list(out)}", where=where)
    return out


def _multiplier_bound(value: Any) -> float:
    if value is False:
        raise ModelError("must be a number > 0; false is not accepted (the analytic centring needs a bounded "
                         "set): omit the key for the default (1e4 in theorem1; in the other methods no bound "
                         "in the solve and a 1e4 box for the centring only)", where=_where("multiplier_bound"))
    return check.number(value, _where("multiplier_bound"), above=0)


# Each [design] key: its parser (raw value, n, scenario, dt) -> the DesignOptions field value.
# The field is the key's own name except for `refine` (field implemented_synthesis) and `solver` (solvers).
_KEY_PARSERS: dict[str, Any] = {
    "variant": lambda v, n, s, dt: check.choice(v, _where("variant"), VARIANTS),
    "alpha": lambda v, n, s, dt: check.number(v, _where("alpha"), minimum=0),
    "zeta": lambda v, n, s, dt: _zeta(v),
    "C_z": lambda v, n, s, dt: _C_z(v, n),
    "shaping": lambda v, n, s, dt: check.choice(v, _where("shaping"), SHAPINGS),
    "zoh_radius": lambda v, n, s, dt: check.number(v, _where("zoh_radius"), above=0, below=1),
    "zoh_rho_max": lambda v, n, s, dt: check.number(v, _where("zoh_rho_max"), above=0, below=1),
    "sampled_hinf": lambda v, n, s, dt: check.boolean(v, _where("sampled_hinf")),
    "gain_structure": lambda v, n, s, dt: check.choice(v, _where("gain_structure"), STRUCTURES),
    "fixed_gain": lambda v, n, s, dt: _fixed(v, n),
    "scheduled_gain": lambda v, n, s, dt: _scheduled(v, n),
    "implemented_loop": lambda v, n, s, dt: _implemented(v, s, dt),
    "implemented_rho": lambda v, n, s, dt: check.number(v, _where("implemented_rho"), above=0, maximum=1),
    "effort_weight": lambda v, n, s, dt: check.number(v, _where("effort_weight"), minimum=0),
    "set_lyapunov": lambda v, n, s, dt: _set_lyapunov(v),
    "velocity_lowpass_hz": lambda v, n, s, dt: _lowpass(v),
    "refine": lambda v, n, s, dt: _refine(v, "refine"),
    "robust": lambda v, n, s, dt: _robust(v, n),
    "multiplier_bound": lambda v, n, s, dt: _multiplier_bound(v),
    "strictness": lambda v, n, s, dt: check.number(v, _where("strictness"), above=0),
    "central_gap": lambda v, n, s, dt: check.number(v, _where("central_gap"), above=0),
    "gain_digits": lambda v, n, s, dt: check.integer(v, _where("gain_digits"), 3, 15),
    "solver": lambda v, n, s, dt: _solvers(v),
    "premise_set": lambda v, n, s, dt: check.choice(v, _where("premise_set"), PREMISE_SETS),
    "max_rule_pairs": lambda v, n, s, dt: check.integer(v, _where("max_rule_pairs"), 1),
    "max_lmi_rows": lambda v, n, s, dt: check.integer(v, _where("max_lmi_rows"), 1),
}
_FIELD = {"refine": "implemented_synthesis", "solver": "solvers", "velocity_lowpass_hz": "velocity_lowpass"}

# The keys every method reads, then each method's own (docs/model-file.md lists them with their meaning).
SHARED_KEYS = ("variant", "alpha", "zeta", "C_z", "zoh_rho_max", "sampled_hinf", "multiplier_bound",
               "strictness", "central_gap", "gain_digits", "solver", "premise_set", "max_rule_pairs",
               "max_lmi_rows", "implemented_loop", "implemented_rho", "effort_weight", "set_lyapunov",
               "velocity_lowpass_hz")


@dataclass(frozen=True)
class Method:
    """A named design recipe of ``[design] method``: what it does and the keys it reads."""

    name: str
    summary: str
    mode: str                  # the LMIs it builds: "synthesis" (gains are variables) or "analysis"
    own_keys: tuple            # read by this method only (with SHARED_KEYS)
    required: tuple = ()       # of own_keys: must be given

    @property
    def keys(self) -> tuple:
        return ("method",) + SHARED_KEYS + self.own_keys


METHODS = {m.name: m for m in (
    Method("theorem1", "Theorem 1 synthesis of the PDC gains (ideal continuous loop, ZOH-disk shaping)",
           "synthesis", ("shaping", "zoh_radius", "gain_structure")),
    Method("certify", "certify the given constant gains fixed_gain", "analysis", ("fixed_gain",), ("fixed_gain",)),
    Method("scheduled", "certify the inertia-scheduled gains scheduled_gain (the matched premises cancelled)",
           "analysis", ("scheduled_gain",), ("scheduled_gain",)),
    Method("refine", "refine scheduled_gain or fixed_gain for the implemented loop by P–F LMI alternation",
           "analysis", ("scheduled_gain", "fixed_gain", "refine"), ("implemented_loop",)),
    Method("robust", "choose inertia-scheduled gains certified over the set of [uncertainty] for the implemented "
           "loop, with no start (lmi.robust_design)", "analysis", ("robust",)),
)}
DEFAULT_METHOD = "theorem1"

# Deprecated keys (accepted with a warning until this version, then refused: tests/test_lmi.py fails
# once pyproject's version reaches it, so that they are removed on time).
LEGACY_KEYS = ("mode", "implemented_synthesis", "fallback_scs")
LEGACY_REMOVED_IN = (0, 7)
# `false` switches these off, as if absent (so that --set can undo a model file's key)
UNSETTABLE = ("scheduled_gain", "fixed_gain", "implemented_loop", "implemented_synthesis", "refine",
              "implemented_rho", "effort_weight")


def _deprecated(key: str, fix: str) -> str:
    return (f"{_where(key)}: deprecated in 0.6 and refused from {'.'.join(map(str, LEGACY_REMOVED_IN))}: {fix}")


def _modernize(design: dict) -> tuple[dict, list[str]]:
    """The deprecated spelling of a ``[design]`` table in the current one, and one warning per key.

    ``mode`` becomes ``method`` (``"synthesis"`` → theorem1; ``"analysis"`` → refine, certify or
    scheduled by the keys given), ``implemented_synthesis`` becomes ``refine``, ``solver`` as a string
    with ``fallback_scs`` becomes the ordered list ``solver``.
    """
    notes = []
    legacy = [k for k in LEGACY_KEYS if k in design]
    if "method" in design and legacy:
        raise ModelError(f"give method alone: {', '.join(legacy)} {'is' if len(legacy) == 1 else 'are'} its "
                         f"deprecated spelling", where=_where(legacy[0]))
    out = dict(design)
    if "mode" in out or "implemented_synthesis" in out:
        mode = out.pop("mode", "synthesis" if "implemented_synthesis" not in out else "analysis")
        check.choice(mode, _where("mode"), MODES)
        refine = out.pop("implemented_synthesis", None)
        if mode == "synthesis":
            if refine is not None:
                raise ModelError("starts from given gains, which Theorem 1 synthesis does not have: write "
                                 "method = \"refine\" with scheduled_gain or fixed_gain",
                                 where=_where("implemented_synthesis"))
            method = "theorem1"
        elif refine is not None:
            method, out["refine"] = "refine", refine
        else:
            method = "certify" if "fixed_gain" in out else "scheduled"
            if "fixed_gain" not in out and "scheduled_gain" not in out:
                raise ModelError("certifies given gains: write method = \"certify\" with fixed_gain (an n×2n "
                                 "matrix or {kp = .., kd = ..}) or method = \"scheduled\" with scheduled_gain",
                                 where=_where("fixed_gain"))
        out["method"] = method
        for key in ("mode", "implemented_synthesis"):
            if key in design:
                notes.append(_deprecated(key, f"write method = \"{method}\""
                                         + (" with refine = …" if key == "implemented_synthesis" else "")))
    if "fallback_scs" in out or isinstance(out.get("solver"), str):
        first = out.get("solver", "clarabel")
        first = check.choice(first, _where("solver"), SOLVERS) if isinstance(first, str) else first
        fallback = check.boolean(out.pop("fallback_scs", False), _where("fallback_scs"))
        out["solver"] = [first, "scs"] if fallback and first != "scs" else [first]
        fix = f"write solver = {_toml_list(out['solver'])}"
        for key in ("solver", "fallback_scs"):
            if key in design and (key != "solver" or isinstance(design[key], str)):
                notes.append(_deprecated(key, fix))
    return out, notes


def _first_preset(scenario: Mapping[str, Any]) -> str:
    """method = "robust" without ``implemented_loop``: the loop of the model file's first preset."""
    presets = scenario.get("presets") or {}
    if not isinstance(presets, Mapping) or not presets:
        raise ModelError("method = \"robust\" designs for the loop a robot runs: set [design].implemented_loop "
                         "(a [scenario.presets] name or a table of delay_steps, velocity, velocity_filter_hz), or "
                         "add a [scenario.presets.<name>] with its sensing", where=_where("implemented_loop"))
    return next(iter(presets))


def _toml_list(items) -> str:
    return "[" + ", ".join(f'"{x}"' for x in items) + "]"


# The sub-keys of the [design] keys that are tables.
SUBKEYS = {"scheduled_gain": ("omega", "damping", "cancel_matched", "integral"), "fixed_gain": ("kp", "kd"),
           "refine": tuple(SYNTHESIS_DEFAULTS), "implemented_synthesis": tuple(SYNTHESIS_DEFAULTS),
           "robust": tuple(ROBUST_DEFAULTS), "set_lyapunov": tuple(SET_LYAPUNOV_DEFAULTS),
           "implemented_loop": CHAIN_KEYS}


def design_keys() -> set[str]:
    """Every key the ``[design]`` parser accepts (deprecated ones included), sub-keys dotted
    (``scheduled_gain.omega``): what docs/model-file.md must list (tests/test_model_file.py)."""
    keys = set(_KEY_PARSERS) | {"method"} | set(LEGACY_KEYS)
    return keys | {f"{k}.{sub}" for k, subs in SUBKEYS.items() for sub in subs}


def _parse_keys(design: Mapping[str, Any], method: Method, scenario: Mapping[str, Any], dt: float,
                n: int, notes: list[str], legacy: bool) -> dict:
    """Each key given, checked against the method's list and parsed: the DesignOptions fields.

    A known key the method does not read is an error, except in a file of the deprecated spelling
    (``legacy``), where 0.5 ignored it: there it is dropped with a warning appended to ``notes``.
    """
    allowed = set(method.keys)
    every = set(_KEY_PARSERS) | {"method"}
    kw: dict[str, Any] = {}
    for key, value in design.items():
        if key == "method":
            continue
        if key not in allowed:
            if key not in every:
                raise check.unknown_key(key, every | set(LEGACY_KEYS), "[design]")
            readers = " or ".join(f'"{m.name}"' for m in METHODS.values() if key in m.keys)
            text = f"is not read by method = \"{method.name}\" (it is read by method = {readers})"
            if legacy:  # 0.5 ignored it silently
                notes.append(f"{_where(key)}: ignored, it {text[3:]}; refused from "
                             f"{'.'.join(map(str, LEGACY_REMOVED_IN))}: remove it")
                continue
            raise ModelError(f"{text}: remove it or change the method", where=_where(key))
        kw[_FIELD.get(key, key)] = _KEY_PARSERS[key](value, n, scenario, dt)
    return kw


def _cross_rules(opts: DesignOptions, given: set, n: int, notes: list[str], legacy: bool) -> None:
    """Every rule between ``[design]`` keys, in one place (``tsfuzzy validate`` runs them before any
    solve; the lmi stage checks nothing of the options after this)."""
    m = METHODS[opts.method]
    missing = [k for k in m.required if k not in given]
    if missing:
        raise ModelError(f"method = \"{m.name}\" ({m.summary}) needs {', '.join(missing)}", where=_where(missing[0]))
    if m.name == "refine" and ("scheduled_gain" in given) == ("fixed_gain" in given):
        raise ModelError("method = \"refine\" starts from the gains of scheduled_gain or of fixed_gain: give "
                         "exactly one of them", where=_where("scheduled_gain"))
    if opts.scheduled_gain is not None and opts.scheduled_gain[3] is not None:
        if m.name == "refine":
            raise ModelError("method = \"refine\" refines gains without integral action: remove "
                             "scheduled_gain.integral, or use method = \"scheduled\"", where=_where("scheduled_gain.integral"))
        if "implemented_loop" not in given:
            raise ModelError("integral action is certified on the loop as implemented only (Theorem 1's loop has "
                             "no integral state): set [design].implemented_loop too", where=_where("scheduled_gain.integral"))
    if "velocity_lowpass_hz" in given and opts.implemented_loop is not None:
        where, dt = _where("velocity_lowpass_hz"), float(dict(opts.implemented_loop[1])["dt"])
        if len(opts.velocity_lowpass) > 1 and m.name != "robust":
            raise ModelError(f"a list of cutoffs is for method = \"robust\" to choose from; method = \"{m.name}\" "
                             "runs one: give one number", where=where)
        for i, f in enumerate(opts.velocity_lowpass):
            try:   # the rule of every velocity filter (tsfuzzy.sensing), at the implemented loop's dt
                sensing.filter_cutoff(f, dt)
            except sensing.SensingValueError as exc:
                raise ModelError(f"{exc} (the implemented loop's dt is {dt:g} s)",
                                 where=where if len(opts.velocity_lowpass) == 1 else f"{where}[{i}]") from None
    for key in ("implemented_rho", "effort_weight", "set_lyapunov", "velocity_lowpass_hz"):
        if key in given and "implemented_loop" not in given:
            if legacy:  # 0.5 ignored it silently
                notes.append(f"{_where(key)}: ignored without [design].implemented_loop; refused from "
                             f"{'.'.join(map(str, LEGACY_REMOVED_IN))}: remove it")
                continue
            raise ModelError("belongs to the implemented-loop certificate: set [design].implemented_loop too, "
                             "or remove it", where=_where(key))
    if opts.premise_set == "polytope" and m.name in ("theorem1", "refine"):
        why = ("its PDC gains are not affine in the E premises" if m.name == "theorem1" else
               "the refined gains are per vertex pair, not affine in the E premises")
        raise ModelError(f"method = \"{m.name}\" cannot use the E polytope ({why}, so the polytope's vertex "
                         f"conditions would not cover them): use premise_set = \"box\", or method = "
                         f"\"scheduled\"", where=f"{_where('premise_set')} with {_where('method')}")
    if opts.variant == "as_printed" and "C_z" in given:
        raise ModelError("the printed eq. 29 has its own output rows; C_z applies to variant = \"corrected\" "
                         "only: remove C_z or use the corrected variant", where=f"{_where('C_z')} with "
                         f"{_where('variant')}")
    # The sampled loop's state is e at the sampling instants; ė there is not a state of the ZOH model
    # (it has a feedthrough from the held u and w), so the sampled bound supports p = C_z1 e only.
    if opts.sampled_hinf and np.any(opts.cz_matrix(n)[:, 2 * n:] != 0):
        raise ModelError("the sampled-loop H-infinity LMI bounds p_k = C_z1 e_k only: C_z must have its "
                         "C_z2 part (the columns acting on de/dt) zero, or set sampled_hinf = false",
                         where=f"{_where('sampled_hinf')} with {_where('C_z')}")
    if m.name == "theorem1" and opts.shaping == "none" and "zoh_radius" in given:
        raise ModelError("is the design disk of shaping = \"zoh_disk\"; with shaping = \"none\" remove it",
                         where=_where("zoh_radius"))
    # The design disk must lie inside the acceptance limit of the sampled check.
    if m.name == "theorem1" and opts.shaping == "zoh_disk" and opts.zoh_radius > opts.zoh_rho_max:
        named = [key for key in ("zoh_radius", "zoh_rho_max") if key in given] or ["zoh_radius"]
        raise ModelError(f"the design disk zoh_radius ({opts.zoh_radius}"
                         f"{'' if 'zoh_radius' in given else ', the default'}) must not be wider than the "
                         f"acceptance limit zoh_rho_max ({opts.zoh_rho_max}"
                         f"{'' if 'zoh_rho_max' in given else ', the default'})",
                         where=" and ".join(_where(key) for key in named))


def parse_design(design: Mapping[str, Any] | None, scenario: Mapping[str, Any] | None,
                 n: int, *, file: str = "", has_set: bool = False,
                 set_filter_hz: Any = None) -> DesignOptions:
    """Validate the raw ``[design]`` table (and ``[scenario].dt``) of a model with ``n`` joints.

    Parameters
    ----------
    design : mapping or None
        The ``[design]`` table as read from TOML (with any ``--set`` overrides applied).
    scenario : mapping or None
        The ``[scenario]`` table: its ``dt`` and, for ``implemented_loop = "<preset>"``, its presets.
    n : int
        The number of joints.
    file : str, optional
        The model file, prefixed to every error's location: ``<file>: [design].<key>``.
    has_set : bool, optional
        The model file declares ``[uncertainty]``: then a ``[design]`` without ``method`` and without
        gains means ``method = "robust"`` (the pipeline designs), else ``"theorem1"``.
    set_filter_hz : optional
        ``[uncertainty.sensing].velocity_filter_hz`` when the file gives it (the set's cutoff range):
        ``set_lyapunov.filter_segments`` > 1 needs a range of two different positive cutoffs to cut.

    Returns
    -------
    DesignOptions
        Every field filled in; ``deprecations`` holds one warning per deprecated key used.

    Raises
    ------
    ModelError
        An unknown key (the closest known one named), a key the method does not read, a bad value,
        or keys that cannot work together (exit 2).

    Examples
    --------
    >>> o = parse_design({"method": "certify", "fixed_gain": {"kp": 1000, "kd": 30}}, {"dt": 0.001}, 2)
    >>> o.method, o.mode, o.fixed_gain[0]
    ('certify', 'analysis', (1000.0, 0.0, 30.0, 0.0))
    """
    try:
        opts = _parse_design(design, scenario, n, has_set)
        _segments_need_a_range(opts, set_filter_hz)
        return opts
    except ModelError as exc:
        raise in_file(exc, file) from None


def set_arguments(model: Mapping[str, Any]) -> dict[str, Any]:
    """The keyword arguments of :func:`parse_design` that model.json's ``uncertainty`` (or the file's part of
    it) decides: ``has_set`` and ``set_filter_hz``."""
    record = model.get("uncertainty")
    sensing = (record or {}).get("sensing") if isinstance(record, Mapping) else None
    return {"has_set": bool(record),
            "set_filter_hz": sensing.get("velocity_filter_hz") if isinstance(sensing, Mapping) else None}


def _segments_need_a_range(opts: DesignOptions, set_filter_hz: Any) -> None:
    """``set_lyapunov.filter_segments`` > 1 cuts the set's filter-cutoff range: refuse it where there is
    none to cut (it would be ignored)."""
    segments = opts.set_lyapunov[1]
    if segments == 1:
        return
    if sensing.filter_range(set_filter_hz) is None:
        raise ModelError(f"{segments} pieces of the filter-cutoff range need [uncertainty.sensing]."
                         f"velocity_filter_hz = [lo, hi] with 0 < lo < hi (got "
                         f"{'none' if set_filter_hz is None else repr(set_filter_hz)}): give the range, or "
                         f"filter_segments = 1", where=f"{_where('set_lyapunov')}.filter_segments")


GAIN_KEYS = ("fixed_gain", "scheduled_gain", "refine")  # keys that give (or refine) gains: no automatic design


def _default_method(design: Mapping[str, Any], has_set: bool) -> str:
    """The method of a ``[design]`` without ``method`` (and without the 0.5 ``mode``)."""
    return "robust" if has_set and not any(k in design for k in GAIN_KEYS) else DEFAULT_METHOD


def _parse_design(design: Mapping[str, Any] | None, scenario: Mapping[str, Any] | None,
                  n: int, has_set: bool = False) -> DesignOptions:
    scenario = dict(scenario or {})
    # [scenario].dt is optional (README, harness): the same default as every other stage.
    dt_given = "dt" in scenario
    dt = check.number(scenario["dt"], "[scenario].dt", above=0) if dt_given else DEFAULT_DT
    design = {k: v for k, v in dict(design or {}).items() if not (k in UNSETTABLE and v is False)}
    design, notes = _modernize(design)
    method = METHODS[check.choice(design.get("method", _default_method(design, has_set)), _where("method"), METHODS)]
    if method.name == "robust" and "implemented_loop" not in design:
        design = {**design, "implemented_loop": _first_preset(scenario)}
    legacy = bool(notes)
    kw = _parse_keys(design, method, scenario, float(dt), n, notes, legacy)
    design = {k: v for k, v in design.items() if k in method.keys}
    kw.update(dt=float(dt), dt_source="[scenario].dt" if dt_given else "default", method=method.name,
              mode=method.mode, deprecations=tuple(notes))
    if "solvers" in kw:
        kw["solver"], kw["fallback_scs"] = kw["solvers"][0], "scs" in kw["solvers"][1:]
    if "multiplier_bound" not in kw and method.mode == "synthesis":
        kw["multiplier_bound"] = 1e4
    if method.name == "refine" and "implemented_synthesis" not in kw:
        kw["implemented_synthesis"] = tuple(SYNTHESIS_DEFAULTS.values())
    if method.name == "robust" and "robust" not in kw:
        kw["robust"] = _robust(True)
    if method.name == "robust" and "velocity_lowpass" not in kw:   # the search tries a low-pass of its own
        nyquist = 0.5 / float(dict(kw["implemented_loop"][1])["dt"])
        kw["velocity_lowpass"] = tuple(float(f"{share * nyquist:.6g}") for share in ROBUST_LOWPASS)
    opts = DesignOptions(**kw)
    _cross_rules(opts, set(design) - {"method"}, n, notes, legacy)
    return replace(opts, deprecations=tuple(notes))
