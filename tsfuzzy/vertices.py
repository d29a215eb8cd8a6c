"""Values at a premise point from values at the premise box's corners (numpy only, no sympy).

A T-S matrix family ``V(z) = Σ_i h_i(z) V_i`` over the box of p premises, with the product memberships
of docs/design.md §4 (premise 1 the most significant binary digit of the vertex index; digit 0 weighs
``1 − t_j``, digit 1 weighs ``t_j``, ``t_j = (z_j − min_j)/(max_j − min_j)``), is the multilinear
interpolation of its corners. For a family affine in z (E and A of modelgen, the inertia-scheduled
gains) that interpolation is the affine map itself, also at points outside the box: this is how the lmi
stage evaluates E, A and gains at the vertices of a premise polytope.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np


def normalized(z: Sequence[float], mins: Sequence[float], maxs: Sequence[float]) -> np.ndarray:
    """``t_j = (z_j − min_j)/(max_j − min_j)`` for a premise point ``z``."""
    z, lo, hi = (np.asarray(a, float) for a in (z, mins, maxs))
    width = hi - lo
    return np.where(width > 0, (z - lo) / np.where(width > 0, width, 1.0), 0.0)  # a constant premise: t = 0


def interpolate(vertices, t: Sequence[float]) -> np.ndarray:
    """``Σ_i h_i(t) V_i`` for corner values ``vertices`` (shape ``(2^p, …)``) at normalised point ``t``.

    Parameters
    ----------
    vertices : array_like, shape (2**p, ...)
        Values at the box corners, in rule order.
    t : sequence of p floats
        Normalised premise point (not clamped: an affine family extends linearly).

    Returns
    -------
    numpy.ndarray of shape ``vertices.shape[1:]``

    Examples
    --------
    >>> interpolate([[0.0], [1.0], [10.0], [11.0]], [0.5, 0.25])   # V = 10 t1 + t2
    array([5.25])
    """
    V = np.asarray(vertices, float)
    t = np.asarray(t, float).ravel()
    p = t.size
    if V.shape[0] != 2 ** p:
        raise ValueError(f"{V.shape[0]} corner values for {p} premises (expected {2 ** p})")
    V = V.reshape((2,) * p + V.shape[1:])
    for tj in t:  # contract the most significant premise first; exact at the corners (t = 0 or 1)
        V = (1.0 - tj) * V[0] + tj * V[1]
    return V


def affinity_defect(vertices) -> float:
    """Largest second difference of the corner values across two premises, relative to their scale:
    0 (to rounding) exactly when the family is affine in the premises, the condition under which vertex
    conditions over any polytope that contains the premise image are exact."""
    V = np.asarray(vertices, float)
    p = int(round(np.log2(V.shape[0])))
    V = V.reshape((2,) * p + V.shape[1:])
    scale = max(float(np.max(np.abs(V))), 1e-300)
    worst = 0.0
    for a in range(p):
        for b in range(a + 1, p):
            D = np.take(np.take(V, 1, a), 1, b - 1) - np.take(np.take(V, 0, a), 1, b - 1) \
                - np.take(np.take(V, 1, a), 0, b - 1) + np.take(np.take(V, 0, a), 0, b - 1)
            worst = max(worst, float(np.max(np.abs(D))) / scale)
    return worst
