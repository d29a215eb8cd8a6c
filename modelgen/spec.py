"""Reading and validating model files.

A model file is either

* a TOML file describing a planar serial chain (``[robot]`` with ``gravity`` and one
  ``[[robot.links]]`` table per link), or
* a Python file that writes the dynamics symbolically with sympy (see :func:`load_python_model`).

Both also carry an operating ``[domain]`` and the ``[design]`` and ``[scenario]`` tables that the
later stages read and validate themselves. Everything is checked here at the boundary: every error
is a :class:`~tsfuzzy.errors.ModelError` naming the file and the field.
"""
from __future__ import annotations

import hashlib
import math
import runpy
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import sympy as sp

from tsfuzzy import check
from tsfuzzy.errors import ModelError
from .robots import Body, ChainRobot, Limit, Link, SpatialRobot  # noqa: F401  (Body, Limit: re-exported)

TOP_LEVEL_KEYS = {"name", "description", "robot", "domain", "design", "scenario", "uncertainty"}
CHAIN_KEYS = {"gravity", "links"}
URDF_KEYS = {"gravity", "urdf", "joints", "locked", "gravity_direction"}
ROBOT_KEYS = CHAIN_KEYS | URDF_KEYS
LINK_KEYS = {"mass", "length", "com", "inertia", "friction"}
DOMAIN_KEYS = {"q", "dq"}


@dataclass(frozen=True)
class SymbolicRobot:
    """Dynamics written by the user with sympy (from a Python model file).

    Exactly one of the two forms is set: energies (``T``, ``V``) or matrices (``M``, ``Cdq``, ``G``).
    ``Fv`` is the viscous friction matrix (n x n), zero when the user gives none.
    """

    q: tuple[sp.Symbol, ...]
    dq: tuple[sp.Symbol, ...]
    params: tuple[tuple[sp.Symbol, float], ...]
    T: sp.Expr | None = None
    V: sp.Expr | None = None
    M: sp.Matrix | None = None
    Cdq: sp.Matrix | None = None
    G: sp.Matrix | None = None
    Fv: sp.Matrix | None = None


@dataclass(frozen=True)
class ModelSpec:
    """A validated model file.

    ``domain`` maps each state name (``q1``..``qn``, ``dq1``..``dqn``) to its interval; speeds may be
    absent (then a premise that needs one is an error later). ``design`` and ``scenario`` are the raw
    tables, validated by the stages that read them.
    """

    name: str
    path: str
    sha256: str
    n: int
    robot: ChainRobot | SymbolicRobot | SpatialRobot
    domain: Mapping[str, tuple[float, float]]
    design: Mapping[str, Any] = field(default_factory=dict)
    scenario: Mapping[str, Any] = field(default_factory=dict)
    description: str = ""
    uncertainty: Mapping[str, Any] = field(default_factory=dict)  # raw [uncertainty] (modelgen.uncertainty)
    urdf: Mapping[str, str] = field(default_factory=dict)  # {"file", "sha256"} of [robot].urdf, else empty


# ----------------------------------------------------------------------------------------------
# field helpers


def _number(value: Any, where: str, *, allow_pi: bool = False) -> float:
    """A finite real number; with ``allow_pi`` also a string such as ``"-pi"`` or ``"pi/2"``."""
    if not (allow_pi and isinstance(value, str)):
        if allow_pi and (isinstance(value, bool) or not isinstance(value, (int, float))):
            raise ModelError(f"must be a number or a string like \"pi/2\", got {check.got(value)}", where=where)
        return check.number(value, where)
    try:
        expr = sp.sympify(value, locals={"pi": sp.pi}, rational=True)
    except (sp.SympifyError, SyntaxError, TypeError) as exc:
        raise ModelError(f"must be a number or a string like \"pi/2\"; cannot read {value!r} ({exc})",
                         where=where) from None
    if expr.free_symbols or not expr.is_real:
        raise ModelError(f"must be a real constant (numbers and pi only), got {value!r}", where=where)
    result = float(expr)
    if not math.isfinite(result):
        raise ModelError(f"must be finite, got {value!r}", where=where)
    return result


def _intervals(value: Any, n: int, where: str) -> list[tuple[float, float]]:
    if not isinstance(value, list) or len(value) != n:
        raise ModelError(f"must be {n} intervals [lo, hi] (one per joint), got {check.got(value)}", where=where)
    out = []
    for j, item in enumerate(value):
        w = f"{where}[{j}]"
        if not isinstance(item, list) or len(item) != 2:
            raise ModelError(f"must be an interval [lo, hi], got {check.got(item)}", where=w)
        lo, hi = (_number(v, w, allow_pi=True) for v in item)
        if not lo < hi:
            raise ModelError(f"empty or inverted interval [{lo}, {hi}]: need lo < hi", where=w)
        out.append((lo, hi))
    return out


def _parse_domain(raw: Any, n: int, file: str, limits: SpatialRobot | None = None) -> dict[str, tuple[float, float]]:
    """``[domain]``; with a URDF, an omitted ``q`` or ``dq`` is taken from the joints' ``<limit>``."""
    where = f"{file}: domain"
    table = check.table(raw, where)
    check.no_unknown(table, DOMAIN_KEYS, where)
    if limits is None:
        check.require(table, ["q"], where)
    if "q" in table:
        domain = {f"q{j + 1}": iv for j, iv in enumerate(_intervals(table["q"], n, f"{where}.q"))}
    else:
        domain = {f"q{j + 1}": iv for j, iv in enumerate(_limit_intervals(limits, "q", where))}
    if "dq" in table:
        domain.update({f"dq{j + 1}": iv for j, iv in enumerate(_intervals(table["dq"], n, f"{where}.dq"))})
    elif limits is not None and all(b.limit.velocity is not None for b in limits.bodies):
        domain.update({f"dq{j + 1}": iv for j, iv in enumerate(_limit_intervals(limits, "dq", where))})
    return domain


def _limit_intervals(robot: SpatialRobot, key: str, where: str) -> list[tuple[float, float]]:
    """The ``[domain]`` default of a URDF model: ``<limit lower upper>`` (q) or ±``velocity`` (dq)."""
    out = []
    for b in robot.bodies:
        lim = b.limit
        if key == "q" and lim.lower is None:
            raise ModelError(f"missing key q: joint {b.joint!r} of {robot.urdf} has no <limit lower upper> "
                             "(continuous, or not given) to take it from", where=where)
        out.append((lim.lower, lim.upper) if key == "q" else (-lim.velocity, lim.velocity))
    return out


def _parse_link(raw: Any, where: str) -> Link:
    table = check.table(raw, where)
    check.no_unknown(table, LINK_KEYS, where)
    check.require(table, sorted(LINK_KEYS), where)
    values = {k: _number(table[k], f"{where}.{k}") for k in LINK_KEYS}
    for k in ("mass", "length", "inertia"):
        if values[k] <= 0:
            raise ModelError(f"must be positive, got {values[k]}", where=f"{where}.{k}")
    if values["friction"] < 0:
        raise ModelError(f"must be non-negative, got {values['friction']}", where=f"{where}.friction")
    if not 0 <= values["com"] <= values["length"]:
        raise ModelError(
            f"centre of mass {values['com']} m lies outside its link [0, {values['length']}] m",
            where=f"{where}.com",
        )
    return Link(**values)


def _parse_robot(raw: Any, path: Path) -> tuple[ChainRobot | SpatialRobot, SpatialRobot | None]:
    """``[robot]``: a chain of ``[[robot.links]]``, or a URDF.

    Returns the robot and, for a URDF, the chain as read (its joint limits give the ``[domain]``
    defaults). A URDF that is a planar chain of the TOML route becomes that :class:`ChainRobot`
    (:func:`modelgen.urdf.planar_chain`), so that both routes give the same model.
    """
    file = str(path)
    where = f"{file}: robot"
    table = check.table(raw, where)
    if "urdf" not in table:
        return _parse_chain(table, file), None
    if "links" in table:
        raise ModelError("the robot is either [[robot.links]] (a planar chain) or a URDF ([robot].urdf), not both",
                         where=f"{where}.links")
    check.no_unknown(table, URDF_KEYS, where)
    check.require(table, ["gravity"], where)
    gravity = _number(table["gravity"], f"{where}.gravity")
    if gravity < 0:
        raise ModelError(f"must be non-negative (it acts along gravity_direction), got {gravity}",
                         where=f"{where}.gravity")
    name = table["urdf"]
    if not isinstance(name, str) or not name:
        raise ModelError(f"must be a path (relative to the model file), got {check.got(name)}", where=f"{where}.urdf")
    joints = table.get("joints")
    if joints is not None and (not isinstance(joints, list) or not joints
                               or not all(isinstance(j, str) for j in joints)):
        raise ModelError(f"must be a non-empty list of joint names, got {check.got(joints)}", where=f"{where}.joints")
    locked = check.table(table.get("locked", {}), f"{where}.locked")
    angles = {k: _number(v, f"{where}.locked.{k}", allow_pi=True) for k, v in locked.items()}
    direction = table.get("gravity_direction", [0.0, 0.0, -1.0])
    if not isinstance(direction, list) or len(direction) != 3:
        raise ModelError(f"must be 3 numbers (a direction in the URDF's root frame), got {check.got(direction)}",
                         where=f"{where}.gravity_direction")
    direction = [_number(v, f"{where}.gravity_direction[{k}]") for k, v in enumerate(direction)]
    if not any(direction):
        raise ModelError("must not be the zero vector", where=f"{where}.gravity_direction")
    from .urdf import planar_chain, read_urdf

    spatial = read_urdf(path.parent / name, joints=joints, locked=angles, gravity=gravity,
                        direction=direction, where=f"{where}.urdf")
    return planar_chain(spatial) or spatial, spatial


def _parse_chain(table: Mapping, file: str) -> ChainRobot:
    where = f"{file}: robot"
    check.no_unknown(table, CHAIN_KEYS, where)
    check.require(table, ["gravity", "links"], where)
    gravity = _number(table["gravity"], f"{where}.gravity")
    if gravity < 0:
        raise ModelError(f"must be non-negative (it acts along -y), got {gravity}", where=f"{where}.gravity")
    links_raw = table["links"]
    if not isinstance(links_raw, list) or not links_raw:
        raise ModelError("must be at least one [[robot.links]] table", where=f"{where}.links")
    links = tuple(_parse_link(item, f"{where}.links[{j}]") for j, item in enumerate(links_raw))
    return ChainRobot(gravity=gravity, links=links)


def _name(raw: Any, path: Path, where: str) -> str:
    """The model's name: the file's stem, a C identifier (it prefixes the generated C symbols).

    A ``name`` field may repeat it but not differ, so that ``make`` can find every output from the
    file name alone (``build/<name>/``, ``generated/<name>/``).
    """
    name = path.stem if raw is None else raw
    if not isinstance(name, str) or not name.isidentifier():
        raise ModelError(f"must be a C identifier (letters, digits, _), got {name!r}", where=where)
    if name != path.stem:
        raise ModelError(f"{name!r} differs from the file name {path.name!r}; rename one of them", where=where)
    return name


def _sections(table: Mapping, file: str) -> tuple[dict, dict]:
    design = check.table(table.get("design", {}), f"{file}: design")
    scenario = check.table(table.get("scenario", {}), f"{file}: scenario")
    return dict(design), dict(scenario)


# ----------------------------------------------------------------------------------------------
# loaders


def load_model(path: str | Path) -> ModelSpec:
    """Read and validate a model file (``.toml`` chain or ``.py`` symbolic model).

    Parameters
    ----------
    path : str or Path
        The model file.

    Returns
    -------
    ModelSpec
        The validated model.

    Raises
    ------
    ModelError
        The file is missing, unreadable, or a field is wrong; the message names file and field.

    Examples
    --------
    >>> spec = load_model("models/two_link.toml")
    >>> spec.n, spec.domain["dq1"]
    (2, (-4.0, 4.0))
    """
    path = Path(path)
    if not path.is_file():
        raise ModelError("no such model file", where=str(path))
    data = path.read_bytes()
    digest = hashlib.sha256(data).hexdigest()
    if path.suffix == ".toml":
        return _load_toml(path, data, digest)
    if path.suffix == ".py":
        return load_python_model(path, digest)
    raise ModelError("model files end in .toml (planar chain) or .py (sympy model)", where=str(path))


def _load_toml(path: Path, data: bytes, digest: str) -> ModelSpec:
    file = str(path)
    try:
        table = tomllib.loads(data.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ModelError(f"not valid TOML: {exc}", where=file) from None
    check.no_unknown(table, TOP_LEVEL_KEYS, f"{file}:")
    check.require(table, ["robot"], f"{file}: top level")
    robot, urdf = _parse_robot(table["robot"], path)
    if urdf is None:
        check.require(table, ["domain"], f"{file}: top level")
    n = len(robot.links) if isinstance(robot, ChainRobot) else len(robot.bodies)
    design, scenario = _sections(table, file)
    return ModelSpec(
        name=_name(table.get("name"), path, f"{file}: name"),
        path=file,
        sha256=digest,
        n=n,
        robot=robot,
        domain=_parse_domain(table.get("domain", {}), n, file, urdf),
        design=design,
        scenario=scenario,
        description=str(table.get("description", "")),
        uncertainty=dict(check.table(table.get("uncertainty", {}), f"{file}: uncertainty")),
        urdf={} if urdf is None else {"file": urdf.urdf, "sha256": urdf.urdf_sha256},
    )


PY_NAMES_ENERGY = ("q", "dq", "params", "T", "V")
PY_NAMES_MATRIX = ("q", "dq", "params", "M", "Cdq", "G")


def load_python_model(path: Path, digest: str = "") -> ModelSpec:
    """Read a Python model file that writes the dynamics with sympy.

    The file defines, at module level:

    * ``q``, ``dq``: lists of n sympy Symbols (joint angles in rad, speeds in rad/s);
    * ``params``: dict mapping parameter Symbols to their values (SI units);
    * either ``T`` and ``V`` (kinetic and potential energy) or ``M`` (n x n), ``Cdq`` (n x 1, the
      Coriolis/centrifugal vector C(q, dq) dq) and ``G`` (n x 1);
    * optionally ``Fv`` (viscous friction, n x n or a list of n diagonal values);
    * ``domain``: dict like the TOML table (``{"q": [[lo, hi], ...], "dq": [[lo, hi], ...]}``);
    * optionally ``name``, ``description``, ``design`` and ``scenario`` dicts.
    """
    file = str(path)
    try:
        ns = runpy.run_path(file, run_name="__model__")
    except Exception as exc:  # the user's code: report whatever it raised
        raise ModelError(f"running the model file failed: {type(exc).__name__}: {exc}", where=file) from None
    has_energy = "T" in ns and "V" in ns
    has_matrix = all(k in ns for k in ("M", "Cdq", "G"))
    if not (has_energy or has_matrix):
        raise ModelError(
            "a Python model must define q, dq, params and either T and V (energies) or M, Cdq and G; "
            f"missing: {', '.join(k for k in ('T', 'V', 'M', 'Cdq', 'G') if k not in ns)}",
            where=file,
        )
    needed = PY_NAMES_ENERGY if has_energy else PY_NAMES_MATRIX
    missing = [k for k in (*needed, "domain") if k not in ns]
    if missing:
        raise ModelError(f"the model file does not define {', '.join(missing)}", where=file)

    def symbols(key: str) -> tuple[sp.Symbol, ...]:
        value = ns[key]
        if not isinstance(value, (list, tuple)) or not value or not all(isinstance(s, sp.Symbol) for s in value):
            raise ModelError("must be a non-empty list of sympy Symbols", where=f"{file}: {key}")
        return tuple(value)

    q, dq = symbols("q"), symbols("dq")
    n = len(q)
    if len(dq) != n:
        raise ModelError(f"has {len(dq)} symbols but q has {n}", where=f"{file}: dq")
    if not isinstance(ns["params"], dict):
        raise ModelError("must be a dict {Symbol: value}", where=f"{file}: params")
    params = []
    for sym, val in ns["params"].items():
        if not isinstance(sym, sp.Symbol):
            raise ModelError(f"key {sym!r} is not a sympy Symbol", where=f"{file}: params")
        params.append((sym, _number(val, f"{file}: params[{sym}]")))
    allowed = set(q) | set(dq) | {s for s, _ in params}

    def matrix(key: str, shape: tuple[int, int]) -> sp.Matrix:
        try:
            m = sp.Matrix(ns[key])
        except Exception as exc:
            raise ModelError(f"not a matrix: {exc}", where=f"{file}: {key}") from None
        if m.shape != shape:
            if shape[1] == 1 and m.shape == (1, shape[0]):
                m = m.T
            elif key == "Fv" and m.shape in ((n, 1), (1, n)):
                m = sp.diag(*list(m))
            else:
                raise ModelError(f"has shape {m.shape}, expected {shape}", where=f"{file}: {key}")
        _check_symbols(m, allowed, f"{file}: {key}")
        return m

    def scalar(key: str) -> sp.Expr:
        expr = sp.sympify(ns[key])
        _check_symbols(sp.Matrix([expr]), allowed, f"{file}: {key}")
        return expr

    Fv = matrix("Fv", (n, n)) if "Fv" in ns else sp.zeros(n, n)
    if has_energy:
        robot = SymbolicRobot(q=q, dq=dq, params=tuple(params), T=scalar("T"), V=scalar("V"), Fv=Fv)
    else:
        robot = SymbolicRobot(
            q=q, dq=dq, params=tuple(params),
            M=matrix("M", (n, n)), Cdq=matrix("Cdq", (n, 1)), G=matrix("G", (n, 1)), Fv=Fv,
        )
    design = ns.get("design", {})
    scenario = ns.get("scenario", {})
    uncertainty = ns.get("uncertainty", {})
    for key, val in (("design", design), ("scenario", scenario), ("uncertainty", uncertainty)):
        if not isinstance(val, dict):
            raise ModelError("must be a dict", where=f"{file}: {key}")
    return ModelSpec(
        name=_name(ns.get("name"), path, f"{file}: name"),
        path=file,
        sha256=digest,
        n=n,
        robot=robot,
        domain=_parse_domain(ns["domain"], n, file),
        design=dict(design),
        scenario=dict(scenario),
        description=str(ns.get("description", "")),
        uncertainty=dict(uncertainty),
    )


def _check_symbols(m: sp.Matrix, allowed: set, where: str) -> None:
    extra = sorted(map(str, m.free_symbols - allowed))
    if extra:
        raise ModelError(f"uses symbols that are neither states nor params: {', '.join(extra)}", where=where)
