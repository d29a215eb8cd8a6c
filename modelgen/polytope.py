"""A certified polytope of the E premises on which E(z) is positive definite.

``E(x) = E0 + Σ_j z_j(x) E_j`` is affine in its premises. The T-S vertices of E are the corners of
the premise box ``Π_j [z_j^min, z_j^max]``, but the premises of one matrix are not independent (for
the three-link arm, z10, z11, z12 are three functions of q2, q3), so most box corners are
combinations no configuration reaches, and E may be indefinite there: any descriptor LMI with
``−He(E_k P4) < 0`` at such a corner is infeasible.

What is needed instead is a polytope ``Z = {z : n_l · z <= d_l}`` that

* **contains** the physical image ``{z(x) : x in the domain}``, *certified*: each offset ``d_l`` is an
  interval-arithmetic upper bound of ``n_l · z(x)`` over the domain (:func:`modelgen.bounds.certify_range`);
* has E positive definite at each of its vertices, hence on all of Z (E is affine, and a convex
  combination of positive definite matrices is positive definite).

Such a Z exists: E(z(x)) = diag(I, M(q)) is positive definite on the image, hence on its convex hull.
:func:`e_polytope` finds one by cutting planes (Kelley's method for the concave function
``λ(z) = λ_min(E(z))``):

1. Start with the premise box (its facets are the certified premise bounds).
2. Take the vertex ``v`` with the smallest ``λ(v)``; stop if ``λ(v) >= τ`` (the margin, below).
3. With ``u`` a unit eigenvector of ``λ(v)``, ``g_j = uᵀ E_j u`` is a supergradient of λ at v:
   ``λ(z) <= λ(v) + g·(z − v)``. Every physical z has ``λ(z) >= λ_phys > τ > λ(v)``, hence
   ``g·z > g·v``: the normal ``n = −g/‖g‖`` (rounded to 12 significant digits, a clean number)
   separates v from the image.
4. The offset ``d = `` a certified upper bound of ``n · z(x)`` over the domain: the supporting plane
   of the image in direction n, so ``d < n·v`` and the cut removes v. Add it, recompute the vertices
   (:class:`scipy.spatial.HalfspaceIntersection`, polished on the active planes), go to 2.

The margin is ``τ = margin_fraction · λ_phys`` with ``λ_phys`` the smallest ``λ_min(E)`` over a seeded
sample of physical states (an estimate; only the stopping rule depends on it, never the proof). The
default fraction, 1/2, keeps every vertex's E at least half as well conditioned as the worst physical
E, so the later LMIs are not near-singular; a smaller fraction needs fewer cuts.

Everything is a pure function of the model: seeded sampling, vertices sorted lexicographically (on
their values rounded to 12 significant digits), ties broken by that order.

:func:`multilinear` and :func:`E_at` are plain numpy for the later stages: importing this module
does not import sympy (nor scipy); the construction imports them when it runs.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Mapping, Sequence

import numpy as np

from tsfuzzy.errors import ModelError
from tsfuzzy.vertices import interpolate, normalized

if TYPE_CHECKING:  # sympy and modelgen.bounds are imported where used: E_at needs numpy only
    import sympy as sp

    from .bounds import PremiseBound

__all__ = ["VertexCheck", "Halfspace", "EPolytope", "lambda_min", "vertex_check", "multilinear",
           "E_at", "affine_E", "enumerate_vertices", "cut_normal", "e_polytope",
           "MARGIN_FRACTION", "MAX_CUTS", "SAMPLES"]

MARGIN_FRACTION = 0.5  # stop when every vertex has λ_min(E) >= this fraction of the physical minimum
MAX_CUTS = 40          # give up (ModelError) after this many cuts
SAMPLES = 20000        # seeded physical states for λ_phys and the interior point
DIGITS = 12            # significant digits of a cut normal, and of the vertices' sort key


# --------------------------------------------------------------------------------------------
# values returned
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class VertexCheck:
    """``λ_min`` of the symmetric E at each T-S box vertex of E (rule order).

    Attributes
    ----------
    lambda_min : tuple of float
        Smallest eigenvalue of E at each box vertex, in rule order.
    positive_definite : bool
        Whether every box vertex has ``λ_min > 0``.
    indefinite_vertices : tuple of int
        Rule indices k with ``λ_min(E_k) <= 0``.
    """

    lambda_min: tuple[float, ...]
    positive_definite: bool
    indefinite_vertices: tuple[int, ...]

    def to_json(self) -> dict:
        return {"lambda_min": list(self.lambda_min), "positive_definite": self.positive_definite,
                "indefinite_vertices": list(self.indefinite_vertices)}


@dataclass(frozen=True)
class Halfspace:
    """One facet ``normal · z <= offset`` of the E polytope, with its certificate.

    Attributes
    ----------
    normal : tuple of float
        Outward normal in premise coordinates (the exact binary value that was certified).
    offset : float
        Certified upper bound of ``normal · z(x)`` over the domain.
    kind : str
        ``"box"`` (a certified premise bound) or ``"cut"``.
    proof : dict
        How the offset was certified: the certified expression, :class:`~modelgen.bounds.PremiseBound`'s
        method and box count, and the sampled maximum (``<= offset``).
    removes : dict or None
        For a cut: the vertex it was made to remove, its ``λ_min(E)``, and ``normal · vertex``
        (``> offset``).
    """

    normal: tuple[float, ...]
    offset: float
    kind: str
    proof: dict
    removes: dict | None = None

    def to_json(self) -> dict:
        return {"normal": list(self.normal), "offset": self.offset, "kind": self.kind,
                "proof": dict(self.proof), "removes": None if self.removes is None else dict(self.removes)}


@dataclass(frozen=True)
class EPolytope:
    """A certified polytope of the E premises with E positive definite at every vertex.

    Attributes
    ----------
    premises : tuple of str
        Premise names, the coordinate order of normals and vertices.
    halfspaces : tuple of Halfspace
        The 2p box facets first (premise by premise: max, then min), then the cuts in order.
    vertices : tuple of tuple of float
        Vertices, sorted lexicographically.
    lambda_min : tuple of float
        ``λ_min(E)`` at each vertex.
    lambda_physical : float
        Smallest ``λ_min(E)`` over the seeded physical sample (not certified; sets the margin).
    margin_fraction : float
        The stopping rule's fraction.
    margin : float
        ``margin_fraction · lambda_physical``: every vertex has ``λ_min(E) >= margin``.
    cuts : int
        Number of cuts.
    time_s : float
        Wall time of the construction.
    """

    premises: tuple[str, ...]
    halfspaces: tuple[Halfspace, ...]
    vertices: tuple[tuple[float, ...], ...]
    lambda_min: tuple[float, ...]
    lambda_physical: float
    margin_fraction: float
    margin: float
    cuts: int
    time_s: float

    @property
    def min_lambda_min(self) -> float:
        return min(self.lambda_min)

    def to_json(self) -> dict:
        return {
            "premises": list(self.premises),
            "halfspaces": [h.to_json() for h in self.halfspaces],
            "vertices": [list(v) for v in self.vertices],
            "E_at_vertices_lambda_min": list(self.lambda_min),
            "min_lambda_min": self.min_lambda_min,
            "lambda_min_physical_sampled": self.lambda_physical,
            "margin_fraction": self.margin_fraction,
            "margin": self.margin,
            "cuts": self.cuts,
            "time_s": round(self.time_s, 4),
        }


# --------------------------------------------------------------------------------------------
# pure numpy helpers (no sympy: usable from the later stages)
# --------------------------------------------------------------------------------------------

def lambda_min(E: np.ndarray) -> float:
    """Smallest eigenvalue of a symmetric matrix (its symmetric part, to be safe against rounding)."""
    E = np.asarray(E, dtype=float)
    return float(np.linalg.eigvalsh(0.5 * (E + E.T))[0])


def vertex_check(vertices: Sequence[np.ndarray]) -> VertexCheck:
    """:class:`VertexCheck` of the box vertices of E (rule order)."""
    lam = tuple(lambda_min(V) for V in vertices)
    bad = tuple(k for k, v in enumerate(lam) if not v > 0.0)
    return VertexCheck(lam, not bad, bad)


def multilinear(vertices, mins, maxs, z) -> np.ndarray:
    """Multilinear interpolation of T-S box vertices at a premise point.

    With the rule order of :mod:`modelgen.ts` (premise 1 the most significant binary digit, digit 0
    the premise at its minimum), this is ``Σ_i h_i(z) X_i`` with the unclamped memberships, which
    equals ``X0 + Σ_j z_j X_j`` exactly when X is affine in its premises (as A and E are), also
    outside the box.

    Parameters
    ----------
    vertices : array_like, shape (2**p, r, c)
        Vertex matrices in rule order (e.g. model.json ``E_vertices``, ``A_vertices``, or gains).
    mins, maxs : array_like, shape (p,)
        Premise bounds (``min`` / ``max`` of model.json ``premises``).
    z : array_like, shape (p,)
        Premise values.

    Returns
    -------
    ndarray, shape (r, c)

    Examples
    --------
    >>> V = np.array([[[0.0]], [[1.0]], [[10.0]], [[11.0]]])  # X = 10 z1 + z2 on [0, 1]^2
    >>> float(multilinear(V, [0, 0], [1, 1], [0.5, 0.25])[0, 0])
    5.25
    """
    V = np.asarray(vertices, dtype=float)
    lo, hi, z = (np.atleast_1d(np.asarray(a, dtype=float)) for a in (mins, maxs, z))
    p = lo.size
    if V.ndim != 3 or V.shape[0] != 2**p or hi.size != p or z.size != p:
        raise ValueError(f"multilinear: {V.shape[0] if V.ndim else 0} vertices of shape {V.shape[1:]} "
                         f"need 2**p vertices of shape (r, c) for p = {p} premises and a point of length p")
    return interpolate(V, normalized(z, lo, hi))


def E_at(model: Mapping, z) -> np.ndarray:
    """E at a point of its premises, from a model.json dictionary (numpy only).

    Parameters
    ----------
    model : mapping
        model.json (or design.json) content: ``premises`` (those with ``matrix == "E"`` in order)
        and ``E_vertices``.
    z : array_like, shape (p_E,)
        Values of the E premises, in their model.json order.

    Returns
    -------
    ndarray
        ``E0 + Σ_j z_j E_j``.

    Raises
    ------
    ModelError
        ``E_vertices`` is not 2**p_E matrices, or ``z`` does not have p_E values.
    """
    prem = [p for p in model["premises"] if p["matrix"] == "E"]
    n_v, n_z = len(model["E_vertices"]), np.size(z)
    if n_v != 2 ** len(prem) or n_z != len(prem):
        raise ModelError(f"E_at: {len(prem)} E premises ({', '.join(p['name'] for p in prem)}) need "
                         f"{2 ** len(prem)} E_vertices and {len(prem)} premise values; got {n_v} and {n_z}",
                         where="model.json: E_vertices")
    return multilinear(model["E_vertices"], [p["min"] for p in prem], [p["max"] for p in prem], z)


def affine_E(E0: np.ndarray, terms: Sequence[np.ndarray], z) -> np.ndarray:
    """``E0 + Σ_j z_j E_j``."""
    out = np.array(E0, dtype=float)
    for zj, Ej in zip(np.asarray(z, dtype=float), terms):
        out = out + zj * np.asarray(Ej, dtype=float)
    return out


# --------------------------------------------------------------------------------------------
# geometry
# --------------------------------------------------------------------------------------------

def _sort_key_order(points: np.ndarray) -> np.ndarray:
    """Indices sorting points lexicographically on their values rounded to DIGITS significant digits."""
    rounded = np.array([[float(f"{x:.{DIGITS}g}") for x in row] for row in points]).reshape(points.shape)
    return np.lexsort(rounded.T[::-1]) if len(points) else np.arange(0)


def enumerate_vertices(normals: np.ndarray, offsets: np.ndarray, interior: np.ndarray) -> np.ndarray:
    """Vertices of ``{z : normals @ z <= offsets}``, sorted lexicographically.

    Qhull's halfspace intersection gives one point per dual facet; each is polished by least
    squares on the planes active there (and set exactly to the bound on an active box facet
    ``±z_j <= d``), and points closer than ``1e-9`` (relative) are merged.

    Parameters
    ----------
    normals : ndarray, shape (m, p)
    offsets : ndarray, shape (m,)
    interior : ndarray, shape (p,)
        A point strictly inside.

    Returns
    -------
    ndarray, shape (nv, p)
    """
    from scipy.spatial import HalfspaceIntersection

    A, b = np.asarray(normals, float), np.asarray(offsets, float)
    hs = HalfspaceIntersection(np.column_stack([A, -b]), np.asarray(interior, float))
    scale = max(1.0, float(np.max(np.abs(b))))
    tol = 1e-9 * scale
    out: list[np.ndarray] = []
    for v in hs.intersections:
        active = np.abs(A @ v - b) <= 1e-7 * scale
        if active.sum() >= A.shape[1] and np.linalg.matrix_rank(A[active]) == A.shape[1]:
            v = np.linalg.lstsq(A[active], b[active], rcond=None)[0]
        for a, d in zip(A[active], b[active]):  # on a box facet: that coordinate is the bound exactly
            j = np.flatnonzero(a)
            if j.size == 1 and abs(a[j[0]]) == 1.0:
                v[j[0]] = d * a[j[0]]
        if not any(np.max(np.abs(v - w)) <= tol for w in out):
            out.append(v)
    pts = np.array(out).reshape(-1, A.shape[1])
    return pts[_sort_key_order(pts)]


def cut_normal(E0: np.ndarray, terms: Sequence[np.ndarray], v) -> tuple[np.ndarray, float]:
    """Normal of the cut at v and ``λ_min(E(v))``.

    ``n = −g/‖g‖₂`` with ``g_j = uᵀ E_j u`` (u the unit eigenvector of the smallest eigenvalue), a
    supergradient of the concave ``λ_min(E(z))``, rounded to DIGITS significant digits.
    """
    Ev = affine_E(E0, terms, v)
    w, U = np.linalg.eigh(0.5 * (Ev + Ev.T))
    u = U[:, 0]
    g = np.array([u @ np.asarray(Ej, float) @ u for Ej in terms])
    norm = float(np.linalg.norm(g))
    if not norm > 0:
        raise ModelError("E polytope: E does not depend on its premises in the direction of its smallest "
                         "eigenvalue at a box vertex (zero supergradient); the premises cannot be cut")
    n = np.array([float(f"{x:.{DIGITS}g}") for x in -g / norm])
    return n + 0.0, float(w[0])  # + 0.0: no negative zeros


# --------------------------------------------------------------------------------------------
# certified cuts
# --------------------------------------------------------------------------------------------

def _box_halfspaces(names: Sequence[str], bounds: Sequence[PremiseBound]) -> list[Halfspace]:
    p = len(names)
    out = []
    for j, (name, b) in enumerate(zip(names, bounds)):
        e = [0.0] * p
        e[j] = 1.0
        out.append(Halfspace(tuple(e), float(b.hi), "box",
                             {"expr": name, "method": b.method, "boxes": b.boxes, "sampled_max": b.sampled_hi}))
        e = [0.0] * p
        e[j] = -1.0
        out.append(Halfspace(tuple(e), -float(b.lo), "box",
                             {"expr": f"-{name}", "method": b.method, "boxes": b.boxes,
                              "sampled_max": -b.sampled_lo}))
    return out


def _linear_text(normal: np.ndarray, names: Sequence[str]) -> str:
    terms = [f"{float(c)!r}*{name}" for c, name in zip(normal, names) if c != 0.0]
    return " + ".join(terms).replace("+ -", "- ") or "0"


def _certified_cut(normal: np.ndarray, exprs: Sequence[sp.Expr], names: Sequence[str], box: Mapping,
                   label: str) -> tuple[float, dict]:
    """Certified upper bound of ``normal · z(x)`` over the domain and its proof record.

    The coefficients enter the certified expression as the exact rationals of their binary values,
    so the offset is proved for exactly the normal written to model.json.
    """
    import sympy as sp

    from .bounds import certify_range

    expr = sp.Add(*[sp.Rational(float(c)) * e for c, e in zip(normal, exprs) if c != 0.0])
    b = certify_range(expr, box, name=label)
    return float(b.hi), {"expr": _linear_text(normal, names), "method": b.method, "boxes": b.boxes,
                         "sampled_max": b.sampled_hi}


def _physical_images(exprs: Sequence[sp.Expr], box: Mapping, samples: int, seed: int) -> np.ndarray:
    """Premise vectors of ``samples`` seeded uniform states of the domain, shape (samples, p)."""
    from .bounds import numpy_function

    syms = sorted(set().union(*(e.free_symbols for e in exprs)), key=lambda s: s.name)
    by_name = {str(k): v for k, v in box.items()}
    rng = np.random.default_rng(seed)
    pts = np.column_stack([rng.uniform(*map(float, by_name[s.name]), size=samples) for s in syms])
    cols = []
    for e in exprs:
        f = numpy_function(e, syms)
        cols.append(np.broadcast_to(np.asarray(f(*pts.T), dtype=float), (samples,)))
    return np.column_stack(cols)


def e_polytope(E0, terms: Sequence, exprs: Sequence[sp.Expr], names: Sequence[str],
               bounds: Sequence[PremiseBound], box: Mapping, *, margin_fraction: float = MARGIN_FRACTION,
               max_cuts: int = MAX_CUTS, samples: int = SAMPLES, seed: int = 0) -> EPolytope:
    """Certified polytope of the E premises with E positive definite at its vertices (module docstring).

    Parameters
    ----------
    E0 : array_like, shape (r, r)
        Constant part of E.
    terms : sequence of array_like, shape (r, r)
        ``E_j`` of ``E(z) = E0 + Σ z_j E_j``.
    exprs : sequence of sympy.Expr
        The premises ``z_j(x)`` (numeric coefficients, in the state symbols).
    names : sequence of str
        Premise names.
    bounds : sequence of PremiseBound
        Their certified bounds (the facets of the starting box).
    box : mapping
        The domain box the premise bounds were certified on (symbol or name -> (lo, hi)).
    margin_fraction : float
        Stop when every vertex has ``λ_min(E) >= margin_fraction · λ_phys``; in (0, 1).
    max_cuts : int
        Cap on the number of cuts.
    samples, seed : int
        Seeded physical sample (λ_phys and the interior point).

    Returns
    -------
    EPolytope

    Raises
    ------
    ModelError
        E is not positive definite on the physical sample, a cut does not remove its vertex, or
        ``max_cuts`` cuts do not make every vertex positive definite with the margin.
    """
    t0 = time.perf_counter()
    names = tuple(names)
    where = f"E premises {', '.join(names)}"
    if not 0.0 < margin_fraction < 1.0:
        raise ModelError(f"{where}: margin_fraction must lie in (0, 1), got {margin_fraction!r}")
    E0 = np.asarray(E0, dtype=float)
    terms = [np.asarray(T, dtype=float) for T in terms]
    Z = _physical_images(exprs, box, samples, seed)
    Es = E0 + np.einsum("sj,jrc->src", Z, np.array(terms))
    lam_phys = float(np.min(np.linalg.eigvalsh(0.5 * (Es + np.swapaxes(Es, 1, 2)))[:, 0]))
    if not lam_phys > 0.0:
        raise ModelError(f"{where}: E(x) is not positive definite at a sampled state of the domain "
                         f"(smallest eigenvalue {lam_phys:.3g}); the mass matrix must be positive definite")
    margin = margin_fraction * lam_phys
    interior = Z.mean(axis=0)
    halfspaces = _box_halfspaces(names, bounds)

    def polytope_vertices():
        A = np.array([h.normal for h in halfspaces])
        b = np.array([h.offset for h in halfspaces])
        slack = b - A @ interior
        if not np.min(slack) > 1e-9 * max(1.0, float(np.max(np.abs(b)))):
            raise ModelError(f"{where}: the mean of the sampled premise vectors is not strictly inside "
                             f"the polytope (slack {np.min(slack):.3g}); the premises' image is flat")
        V = enumerate_vertices(A, b, interior)
        return V, np.array([lambda_min(affine_E(E0, terms, v)) for v in V])

    V, lam = polytope_vertices()
    cuts = 0
    while np.min(lam) < margin:
        k = int(np.argmin(lam))  # first in the sorted order on ties
        v = V[k]
        if cuts >= max_cuts:
            raise ModelError(
                f"{where}: cannot enclose the E premises in a polytope with E positive definite: after "
                f"{cuts} cuts the vertex {[float(f'{x:.6g}') for x in v]} still has lambda_min(E) = "
                f"{lam[k]:.3g} < margin {margin:.3g} ({margin_fraction:g} x sampled physical minimum "
                f"{lam_phys:.3g}); raise max_cuts or lower margin_fraction")
        normal, lam_v = cut_normal(E0, terms, v)
        offset, proof = _certified_cut(normal, exprs, names, box, f"E-polytope cut {cuts + 1}")
        nv = float(normal @ v)
        if not nv > offset:
            raise ModelError(f"{where}: cut {cuts + 1} (normal {list(normal)}) does not remove the vertex "
                             f"{list(v)} with lambda_min(E) = {lam_v:.3g}: normal.v = {nv!r} <= certified "
                             f"offset {offset!r}; the certified bound is too loose")
        halfspaces.append(Halfspace(tuple(float(c) for c in normal), offset, "cut", proof,
                                    {"vertex": [float(x) for x in v], "lambda_min": lam_v, "normal_dot_vertex": nv}))
        cuts += 1
        V, lam = polytope_vertices()
    return EPolytope(names, tuple(halfspaces), tuple(tuple(float(x) for x in v) for v in V),
                     tuple(float(x) for x in lam), float(lam_phys), float(margin_fraction), float(margin), cuts,
                     time.perf_counter() - t0)
