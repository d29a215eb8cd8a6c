"""Linear analysis of the frozen loops: eigenvalues and w → p gains, at the vertices and along a run.

Inputs: a design.json dict and the sample period. Outputs: plain dicts (numpy arrays inside) for the
H∞ check and the eigenvalue figure of the report. Nothing here runs the harness.
"""
from __future__ import annotations

import math
from typing import Mapping

import numpy as np


def frozen_pairs(design: Mapping, gains=None) -> dict:
    """The vertex pairs the design's certificate ranges over, as stacks: ``{"A", "E", "F"}`` (P, …) and
    ``"pairs"`` (P × 2 indices (i, k), i-major), ``"set"`` (``"box"`` or ``"polytope"``), and per vertex
    ``"E_vertices"`` and ``"gains"`` (nA, nE, n, 2n) in design.json's layout.

    ``i`` is an A box corner. ``k`` is an E box corner, or, when the lmi stage used modelgen's E polytope
    (design.json ``premise_set.used``: some box corners have an indefinite E, combinations no
    configuration reaches), a vertex of ``E_polytope``; E and the gains there are the multilinear
    interpolation of the box corners (:func:`tsfuzzy.vertices.interpolate`), exact for the gains affine
    in the premises that such a design has. ``gains``: other gains than the design's, in its layout (at
    the box corners), or one n × 2n matrix for every pair.
    """
    from tsfuzzy.vertices import interpolate, normalized

    A = np.asarray(design["A_vertices"], float)
    E = np.asarray(design["E_vertices"], float)
    F = np.asarray(design["gains"] if gains is None else gains, float)
    if F.ndim == 2:
        F = np.broadcast_to(F, (A.shape[0], E.shape[0]) + F.shape)
    used = (design.get("premise_set") or {}).get("used", "box")
    poly = design.get("E_polytope") or {}
    if used == "polytope" and poly.get("vertices"):
        prem = {p["name"]: p for p in design["premises"] if p.get("matrix") == "E"}
        names = list(poly.get("premises") or prem)
        lo, hi = [float(prem[q]["min"]) for q in names], [float(prem[q]["max"]) for q in names]
        T = [normalized(z, lo, hi) for z in poly["vertices"]]
        E = np.array([interpolate(E, t) for t in T])
        F = np.stack([np.array([interpolate(F[i], t) for t in T]) for i in range(A.shape[0])])
    else:
        used = "box"
    ii, kk = np.meshgrid(np.arange(A.shape[0]), np.arange(E.shape[0]), indexing="ij")
    ii, kk = ii.ravel(), kk.ravel()
    return {"A": A[ii], "E": E[kk], "F": F[ii, kk], "pairs": np.stack([ii, kk], axis=1), "set": used,
            "E_count": E.shape[0], "E_vertices": E, "gains": F}


def own_loop_gains(design: Mapping) -> np.ndarray:
    """The design's gains as its implemented loop runs them: ``F[i][k]`` (n×2n), or ``[F_ik, K_ik]`` (n×3n)
    with design.json's ``integral_gains`` (docs/design.md §11)."""
    from lmi.implemented import loop_gains

    return loop_gains(design["gains"], design.get("integral_gains"))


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


def is_default_cz(cz: np.ndarray, nx: int) -> bool:
    """Whether ``cz`` is the default performance output ``C_z = [I 0]`` of :func:`default_cz`.

    Parameters
    ----------
    cz : numpy.ndarray
        A performance output matrix (as :func:`performance_output` returns it).
    nx : int
        The state dimension 2n.

    Returns
    -------
    bool
        True when ``cz`` has the shape and the entries of ``default_cz(nx)``; then ‖p‖₂ follows from
        the RMSEs and no trajectory CSV is needed.
    """
    return cz.shape == (nx, 2 * nx) and np.array_equal(cz, default_cz(nx))


#: Largest condition number of a loop's eigenvector matrix for which :meth:`_Frozen.response` uses the
#: modal form (relative error about this times the unit roundoff); above it, a linear solve per point.
MODAL_COND = 1e6


class _Frozen:
    """A stack of P frozen loops ``E ẋ = A x + B u + D w``, ``u = −F e``: continuous and ZOH-sampled at dt.

    ``A``, ``E`` are (P, nx, nx), ``F`` is (P, n, nx), ``B``, ``D`` are nx × n. The frequency responses
    use each loop's eigendecomposition ``M = V Λ V⁻¹``, ``G(s) = C(s) V (s − Λ)⁻¹ V⁻¹ D`` as a sum of
    residues over the modes (one matrix product per loop for the whole grid; a linear solve per point
    for a loop whose V is ill-conditioned): the three-link chain's 18,432 vertex pairs take about 16 s,
    a linear solve and an SVD per point took minutes.
    """

    def __init__(self, A, E, B, D, F, dt, cz):
        from lmi.sampled import zoh

        A, E, F = (np.asarray(a, float) for a in (A, E, F))
        nx = A.shape[-1]
        self.dt, self.nx = dt, nx
        self.c1, self.c2 = cz[:, :nx], cz[:, nx:]
        self.Acl = np.linalg.solve(E, A - B @ F)
        self.Dc = np.linalg.solve(E, np.broadcast_to(D, A.shape[:-2] + D.shape))
        Ad, Bd = zoh(A, B, E, dt)
        _, self.Dd = zoh(A, D, E, dt)
        self.Phi = Ad - Bd @ F
        self._modes: dict = {}

    def __len__(self) -> int:
        return self.Acl.shape[0]

    def eigenvalues(self, sampled: bool) -> np.ndarray:
        """The eigenvalues of every loop (loops, nx): of ``E⁻¹(A − B F)``, or of the ZOH ``Ad − Bd F``."""
        return self._modal(sampled)[0]

    def _modal(self, sampled: bool):
        """(λ, Y₁, Y₂, ok) of every loop: its eigenvalues, the residues ``Y[m] = (C V)[:, m] (V⁻¹D)[m, :]``
        of the output's e and ė parts, flattened to (nx, p·n), and ``ok`` where V is well conditioned."""
        if sampled not in self._modes:
            M, D = (self.Phi, self.Dd) if sampled else (self.Acl, self.Dc)
            lam, V = np.linalg.eig(M)
            ok = np.linalg.cond(V) <= MODAL_COND
            Vs = np.where(ok[:, None, None], V, np.eye(self.nx))  # keep the solve below regular
            W = np.linalg.solve(Vs, D.astype(complex))
            P, p, n = len(M), self.c1.shape[0], D.shape[-1]
            res = [np.einsum("ram,rmb->rmab", c @ V, W).reshape(P, self.nx, p * n) for c in (self.c1, self.c2)]
            self._modes[sampled] = (lam, res[0], res[1], ok)
        return self._modes[sampled]

    def response(self, om: np.ndarray, sampled: bool, rows: slice = slice(None)) -> np.ndarray:
        """``G(jω)`` from w to p of the loops ``rows`` at the frequencies ``om`` (one row of
        frequencies per loop, shape (loops, points)): shape (loops, points, p, n)."""
        lam, Y1, Y2, ok = (a[rows] for a in self._modal(sampled))
        s = np.exp(1j * om * self.dt) if sampled else 1j * om          # z, or s = jω
        coef = (s - 1) / self.dt if sampled else s                      # d/dt of the output's ė part
        inv = 1.0 / (s[..., None] - lam[:, None, :])                    # (loops, points, nx)
        shape = om.shape + (self.c1.shape[0], -1)
        G = (inv @ Y1).reshape(shape)                                   # Σ_m Y[m] / (s − λ_m), one GEMM a loop
        if np.any(self.c2):
            G = G + coef[..., None, None] * (inv @ Y2).reshape(shape)
        if not np.all(ok):
            bad = np.nonzero(~ok)[0]
            G[bad] = self._solved(om[bad], sampled, np.arange(len(self))[rows][bad])
        return G

    def _solved(self, om: np.ndarray, sampled: bool, idx: np.ndarray) -> np.ndarray:
        """:meth:`response` by a linear solve per point, for the loops ``idx``."""
        I = np.eye(self.nx)[None, None]
        if sampled:
            Phi, Dd = self.Phi[idx], self.Dd[idx]
            z = np.exp(1j * om * self.dt)[..., None, None]
            G = np.linalg.solve(z * I - Phi[:, None], np.broadcast_to(Dd[:, None], om.shape + Dd.shape[1:]))
            return (self.c1[None, None] + (z - 1) / self.dt * self.c2[None, None]) @ G
        Acl, Dc = self.Acl[idx], self.Dc[idx]
        sj = 1j * om[..., None, None]
        G = np.linalg.solve(sj * I - Acl[:, None], np.broadcast_to(Dc[:, None], om.shape + Dc.shape[1:]))
        return (self.c1[None, None] + sj * self.c2[None, None]) @ G

    def peaks(self, grid: np.ndarray, sampled: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per loop, the largest singular value over the grid, refined between the neighbours:
        (gain, ω, input direction), arrays over the loops (directions (loops, n))."""
        P, points = len(self), len(grid)
        # loops per chunk: the complex intermediates stay below 2^22 entries (64 MB) each
        chunk = max(1, 2 ** 22 // (points * self.nx * self.nx))
        gain, omega, direction = np.empty(P), np.empty(P), []
        for a in range(0, P, chunk):
            rows = slice(a, min(a + chunk, P))
            m = rows.stop - rows.start
            g = _sigma_max_where_needed(self.response(np.broadcast_to(grid, (m, points)), sampled, rows))
            j = np.argmax(g, axis=1)
            gj = g[np.arange(m), j]
            fine = np.linspace(grid[np.maximum(j - 1, 0)], grid[np.minimum(j + 1, points - 1)], 41, axis=1)
            gf = _sigma_max_where_needed(self.response(fine, sampled, rows))
            om = np.where(gf.max(axis=1) >= gj, fine[np.arange(m), np.argmax(gf, axis=1)], grid[j])
            _, sv, vh = np.linalg.svd(self.response(om[:, None], sampled, rows)[:, 0])
            gain[rows], omega[rows] = sv[:, 0], om
            direction.append(vh[:, 0].conj())
        return gain, omega, np.concatenate(direction)


def _sigma_max_where_needed(G: np.ndarray) -> np.ndarray:
    """Per row of a stack (rows, points, p, n): the largest singular value at every point that can hold
    the row's maximum, −1 elsewhere. Since ``‖G‖_F / √min(p, n) ≤ σ_max(G) ≤ ‖G‖_F``, a point whose
    Frobenius norm is below the row's largest divided by √min(p, n) cannot; so the maximum and where it
    is are exactly those of :func:`_sigma_max` at every point, at a fraction of the cost."""
    f2 = np.sum(G.real ** 2 + G.imag ** 2, axis=(-2, -1))
    need = f2 >= f2.max(axis=1, keepdims=True) / min(G.shape[-2:])
    out = np.full(f2.shape, -1.0)
    out[need] = _sigma_max(G[need])
    return out


def _sigma_max(G: np.ndarray) -> np.ndarray:
    """The largest singular value of each matrix of a stack (..., p, n): the square root of the largest
    eigenvalue of its smaller Gram matrix (Hermitian, positive semidefinite), in closed form for a
    Gram matrix of size 1 to 3 (elementwise over the stack; the same as the SVD to a few ulps), else by
    ``numpy.linalg.eigvalsh``."""
    Gh = np.conj(np.swapaxes(G, -1, -2))
    H = Gh @ G if G.shape[-1] <= G.shape[-2] else G @ Gh
    m = H.shape[-1]
    if m == 1:
        lam = H[..., 0, 0].real
    elif m == 2:
        a, d, b = H[..., 0, 0].real, H[..., 1, 1].real, H[..., 0, 1]
        lam = 0.5 * (a + d) + np.sqrt((0.5 * (a - d)) ** 2 + np.abs(b) ** 2)
    elif m == 3:
        lam = _lambda_max3(H)
    else:
        lam = np.linalg.eigvalsh(H)[..., -1]
    return np.sqrt(np.maximum(lam, 0.0))


def _lambda_max3(H: np.ndarray) -> np.ndarray:
    """Largest eigenvalue of each 3×3 Hermitian matrix of a stack: ``q + 2 p cos(acos(det(B/p)/2)/3)``
    with ``q = tr H / 3``, ``B = H − q I``, ``p² = ‖B‖_F² / 6`` (the trigonometric solution of the
    characteristic cubic; ``q`` when ``p = 0``)."""
    q = (H[..., 0, 0].real + H[..., 1, 1].real + H[..., 2, 2].real) / 3.0
    b00, b11, b22 = H[..., 0, 0].real - q, H[..., 1, 1].real - q, H[..., 2, 2].real - q
    b01, b02, b12 = H[..., 0, 1], H[..., 0, 2], H[..., 1, 2]
    a01, a02, a12 = np.abs(b01) ** 2, np.abs(b02) ** 2, np.abs(b12) ** 2
    p = np.sqrt((b00 ** 2 + b11 ** 2 + b22 ** 2 + 2.0 * (a01 + a02 + a12)) / 6.0)
    det = (b00 * b11 * b22 + 2.0 * np.real(b01 * b12 * np.conj(b02)) - b00 * a12 - b11 * a02 - b22 * a01)
    safe = np.where(p > 0, p, 1.0)
    r = np.where(p > 0, det / (2.0 * safe ** 3), 0.0)
    return q + 2.0 * p * np.cos(np.arccos(np.clip(r, -1.0, 1.0)) / 3.0)


def _grid(dt: float, points: int) -> np.ndarray:
    return np.logspace(-1, math.log10(math.pi / dt), points)


def vertex_analysis(design: Mapping, dt: float, *, points: int = 400) -> dict:
    """Eigenvalues and disturbance gains of every frozen vertex loop (i, k) of :func:`frozen_pairs` (the
    box corners, or the E polytope's vertices when the design's certificate used it).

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
    fp = frozen_pairs(design)
    fr = _Frozen(fp["A"], fp["E"], np.asarray(design["B"], float), np.asarray(design["D"], float), fp["F"], dt, cz)
    ii, kk = fp["pairs"][:, 0], fp["pairs"][:, 1]
    cont_a, disc_a = fr.eigenvalues(False).ravel(), fr.eigenvalues(True).ravel()
    out = {"dt": dt, "pairs": len(fr), "premise_set": fp["set"], "E_count": fp["E_count"],
           "continuous": cont_a, "sampled": disc_a,
           "slowest_real_part": float(np.max(cont_a.real)), "fastest_real_part": float(np.min(cont_a.real)),
           "largest_sampled_modulus": float(np.max(np.abs(disc_a))),
           "performance_output_default": is_default_cz(cz, nx)}
    for sampled, tag in ((False, "continuous"), (True, "sampled")):
        g, om, v = fr.peaks(grid, sampled)
        w = int(np.argmax(g))  # the first pair of the largest gain
        out.update({f"peak_gain_{tag}": float(g[w]), f"peak_frequency_{tag}": float(om[w]),
                    f"peak_pair_{tag}": [int(ii[w]), int(kk[w])], f"peak_direction_{tag}": v[w]})
    return out


def memberships_at(design: Mapping, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rule weights ``h`` (rows, A rules) and ``v`` (rows, E rules) at states X, clamped to the domain.

    The rule order of docs/design.md §4: premise 1 of each matrix is the most significant binary digit, digit 0
    the premise at its minimum, ``w⁰ = (z_max − z)/(z_max − z_min)``. Computed by the independent
    numpy controller (:class:`codegen.reference_np.NumpyController`), the one the tests hold the
    generated C to.
    """
    from codegen.reference_np import NumpyController

    X = np.atleast_2d(np.asarray(X, float))
    ref = NumpyController(dict(design))
    hv = [ref.memberships(x) for x in X]
    h = np.array([h for h, _ in hv])
    v = np.array([v for _, v in hv])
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
    blended = [(np.einsum("i,iab->ab", h[r], A), np.einsum("k,kab->ab", v[r], E),
                np.einsum("i,k,ikab->ab", h[r], v[r], F)) for r in range(len(rows))]
    fr = _Frozen(np.array([b[0] for b in blended]), np.array([b[1] for b in blended]), B, D,
                 np.array([b[2] for b in blended]), dt, cz)
    best = {}
    for sampled in (False, True):
        g, om, d = fr.peaks(grid, sampled)
        w = int(np.argmax(g))  # the first state of the largest gain
        best[sampled] = (float(g[w]), float(om[w]), int(rows[w]), d[w])
    out = {"samples": len(rows)}
    for sampled, tag in ((False, "continuous"), (True, "sampled")):
        g, om, row, d = best[sampled]
        out.update({f"peak_gain_{tag}": g, f"peak_frequency_{tag}": om, f"peak_row_{tag}": row,
                    f"peak_direction_{tag}": d})
    return out
