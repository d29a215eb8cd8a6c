"""Linear analysis of the frozen loops: eigenvalues and w → p gains, at the vertices and along a run.

Inputs: a design.json dict and the sample period. Outputs: plain dicts (numpy arrays inside) for the
H∞ check and the eigenvalue figure of the report. Nothing here runs the harness.
"""
from __future__ import annotations

import math
from typing import Mapping

import numpy as np


def _pairs(design: Mapping):
    A = np.asarray(design["A_vertices"], float)
    E = np.asarray(design["E_vertices"], float)
    B = np.asarray(design["B"], float)
    D = np.asarray(design["D"], float)
    F = design["gains"]
    for i in range(A.shape[0]):
        for k in range(E.shape[0]):
            yield i, k, A[i], E[k], B, D, np.asarray(F[i][k], float)


def default_cz(nx: int) -> np.ndarray:
    """The default performance output ``C_z = [I_nx 0]`` on ``e* = [e; ė]``: ``p = e``."""
    return np.hstack([np.eye(nx), np.zeros((nx, nx))])


def performance_output(design: Mapping) -> np.ndarray:
    """``C_z`` as a p×4n matrix on ``e* = [e; ė]`` (design.json ``C_z``; None = :func:`default_cz`)."""
    nx = 2 * int(design["n"])
    cz = design.get("C_z")
    if cz is None:
        cz = (design.get("design_options") or {}).get("C_z")
    if cz is None:
        return default_cz(nx)
    cz = np.asarray(cz, float)
    if cz.shape[1] == nx:
        cz = np.hstack([cz, np.zeros_like(cz)])
    return cz


def _is_default_cz(cz: np.ndarray, nx: int) -> bool:
    return cz.shape == (nx, 2 * nx) and np.array_equal(cz, default_cz(nx))


class _Frozen:
    """One frozen loop ``E ẋ = A x + B u + D w``, ``u = −F e``: continuous and ZOH-sampled at dt."""

    def __init__(self, A, E, B, D, F, dt, cz):
        from lmi.sampled import zoh

        nx = A.shape[0]
        self.dt, self.nx = dt, nx
        self.c1, self.c2 = cz[:, :nx], cz[:, nx:]
        self.Acl = np.linalg.solve(E, A - B @ F)
        self.Dc = np.linalg.solve(E, D)
        Ad, Bd = zoh(A, B, E, dt)
        _, self.Dd = zoh(A, D, E, dt)
        self.Phi = Ad - Bd @ F

    def response(self, om: np.ndarray, sampled: bool) -> np.ndarray:
        """``G(jω)`` from w to p, shape (len(om), p, n)."""
        I = np.eye(self.nx)[None]
        if sampled:
            z = np.exp(1j * om * self.dt)[:, None, None]
            G = np.linalg.solve(z * I - self.Phi[None], np.broadcast_to(self.Dd, (len(om),) + self.Dd.shape))
            return (self.c1[None] + (z - 1) / self.dt * self.c2[None]) @ G
        s = 1j * om[:, None, None]
        G = np.linalg.solve(s * I - self.Acl[None], np.broadcast_to(self.Dc, (len(om),) + self.Dc.shape))
        return (self.c1[None] + s * self.c2[None]) @ G

    def peak(self, grid: np.ndarray, sampled: bool) -> tuple[float, float, np.ndarray]:
        """Largest singular value over the grid, refined between the neighbours: (gain, ω, input direction)."""
        g = np.linalg.norm(self.response(grid, sampled), ord=2, axis=(1, 2))
        j = int(np.argmax(g))
        fine = np.linspace(grid[max(j - 1, 0)], grid[min(j + 1, len(grid) - 1)], 41)
        gf = np.linalg.norm(self.response(fine, sampled), ord=2, axis=(1, 2))
        om = float(fine[int(np.argmax(gf))]) if gf.max() >= g[j] else float(grid[j])
        _, s, vh = np.linalg.svd(self.response(np.array([om]), sampled)[0])
        return float(s[0]), om, vh[0].conj()


def _grid(dt: float, points: int) -> np.ndarray:
    return np.logspace(-1, math.log10(math.pi / dt), points)


def vertex_analysis(design: Mapping, dt: float, *, points: int = 400) -> dict:
    """Eigenvalues and disturbance gains of every frozen vertex loop (i, k).

    Continuous: ``E_k ė = (A_i − B F_ik) e + D w``; sampled: the ZOH discretisation at ``dt`` of
    ``E_k ẋ = A_i x + B u + D w`` with ``u = −F_ik e`` and ``w`` held. The gain is the largest singular
    value from ``w`` to ``p = C_z [e; ė]`` over a log frequency grid up to the Nyquist frequency π/dt,
    refined around the peak; the worst pair's input direction is returned too. Vertex pairs combine
    premise extremes that no state may reach at once, so these numbers are pessimistic;
    :func:`path_analysis` freezes the loop at states a run visits instead.
    """
    cz = performance_output(design)
    nx = 2 * int(design["n"])
    grid = _grid(dt, points)
    cont, disc = [], []
    best = {False: (-1.0, None, None, None), True: (-1.0, None, None, None)}
    for i, k, A, E, B, D, F in _pairs(design):
        fr = _Frozen(A, E, B, D, F, dt, cz)
        cont.append(np.linalg.eigvals(fr.Acl))
        disc.append(np.linalg.eigvals(fr.Phi))
        for sampled in (False, True):
            g, om, v = fr.peak(grid, sampled)
            if g > best[sampled][0]:
                best[sampled] = (g, om, [i, k], v)
    cont_a, disc_a = np.concatenate(cont), np.concatenate(disc)
    out = {"dt": dt, "pairs": len(cont), "continuous": cont_a, "sampled": disc_a,
           "slowest_real_part": float(np.max(cont_a.real)), "fastest_real_part": float(np.min(cont_a.real)),
           "largest_sampled_modulus": float(np.max(np.abs(disc_a))),
           "performance_output_default": _is_default_cz(cz, nx)}
    for sampled, tag in ((False, "continuous"), (True, "sampled")):
        g, om, pair, v = best[sampled]
        out.update({f"peak_gain_{tag}": g, f"peak_frequency_{tag}": om, f"peak_pair_{tag}": pair,
                    f"peak_direction_{tag}": v})
    return out


def memberships_at(design: Mapping, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rule weights ``h`` (rows, A rules) and ``v`` (rows, E rules) at states X, clamped to the domain.

    The rule order of DESIGN.md: premise 1 of each matrix is the most significant binary digit, digit 0
    the premise at its minimum, ``w⁰ = (z_max − z)/(z_max − z_min)``. Computed by the independent
    numpy controller (:class:`codegen.reference_np.NumpyController`), the one the tests hold the
    generated C to.
    """
    from codegen.reference_np import NumpyController

    X = np.atleast_2d(np.asarray(X, float))
    ref = NumpyController(dict(design))
    h = np.array([ref._weights(ref._zA, ref.A_prem, x) for x in X])
    v = np.array([ref._weights(ref._zE, ref.E_prem, x) for x in X])
    return h.reshape(len(X), -1), v.reshape(len(X), -1)


def path_analysis(design: Mapping, X: np.ndarray, dt: float, *, samples: int = 100, points: int = 300) -> dict:
    """The frozen blended loop at states X along a run: largest w→p gain, continuous and ZOH-sampled.

    At each of ``samples`` states (evenly spaced rows of X) the memberships freeze the T-S loop
    ``E(v) ė = (A(h) − B F(h, v)) e + D w``; its peak gain over frequency (up to π/dt) is computed as
    in :func:`vertex_analysis`. The worst over the states is returned, with its input direction.
    """
    A = np.asarray(design["A_vertices"], float)
    E = np.asarray(design["E_vertices"], float)
    B = np.asarray(design["B"], float)
    D = np.asarray(design["D"], float)
    F = np.asarray(design["gains"], float)  # (i, k, n, 2n)
    cz = performance_output(design)
    rows = np.unique(np.linspace(0, len(X) - 1, min(samples, len(X))).astype(int))
    h, v = memberships_at(design, X[rows])
    grid = _grid(dt, points)
    best = {False: (-1.0, None, None, None), True: (-1.0, None, None, None)}
    for r in range(len(rows)):
        fr = _Frozen(np.einsum("i,iab->ab", h[r], A), np.einsum("k,kab->ab", v[r], E), B, D,
                     np.einsum("i,k,ikab->ab", h[r], v[r], F), dt, cz)
        for sampled in (False, True):
            g, om, d = fr.peak(grid, sampled)
            if g > best[sampled][0]:
                best[sampled] = (g, om, int(rows[r]), d)
    out = {"samples": len(rows)}
    for sampled, tag in ((False, "continuous"), (True, "sampled")):
        g, om, row, d = best[sampled]
        out.update({f"peak_gain_{tag}": g, f"peak_frequency_{tag}": om, f"peak_row_{tag}": row,
                    f"peak_direction_{tag}": d})
    return out
