"""The sampled blend: how far the time-varying implemented loop is from the hull of the frozen vertex loops.

:mod:`lmi.loop_certificate` proves one Lyapunov matrix P for the frozen implemented loop at every vertex
pair of the T-S box. The loop a robot runs is neither: between two samples the premises z(t) move, and at
a frozen premise value z inside the box the ZOH loop ``f(z)`` is not the convex combination of the vertex
loops with the memberships of z. This module bounds, rigorously, the one-step map of the time-varying
loop as

    ξ̃_{k+1} = (Ā_k + Δ_k) ξ̃_k,   Ā_k ∈ conv{vertex loops},   ‖Δ_k‖ ≤ δ_interp + δ_rate,

in the certificate's coordinates (the delayed command as an acceleration of the inertia at the sample,
``ξ̃_k = T(z_k) ξ_k``), and asks whether the certificate's P tolerates that Δ by the S-procedure. The
whole argument, what it assumes and the two-link numbers: docs/lmi.md, "The sampled blend".

The bound works with *block-norm majorants*: for a matrix X cut into n×n blocks (n joints), a nonnegative
matrix ``x`` with ``‖X_IJ‖₂ ≤ x_IJ``. Products and exponentials of majorants majorise the products and
exponentials of the matrices (every term of the power series is a product of blocks), and for diagonal
coordinates ``‖S⁻¹XS‖₂ ≤ ‖[x_IJ max s_J / min s_I]‖₂`` (the largest scale of block J over the least of
block I; ``s_J / s_I`` where the scale is constant on each block). Every floating-point norm,
eigenvalue and exponential that enters a bound is padded upward by the relative :data:`PAD` (their
rounding errors are below 1e-13 relative at these sizes).
"""
from __future__ import annotations

import hashlib
import itertools
import math
import time
from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

from tsfuzzy.errors import DesignError, ModelError

from .implemented import Chain, has_integral, layout, loop_gains, loop_matrices
from .loop_certificate import REL_TOL, follows_inertia, certified_loops
from .rounding import ceil_significant

PAD = 1e-9          # relative upward padding of every floating-point norm, eigenvalue bound and exponential
TAYLOR = 24         # terms of the Taylor polynomial of the majorant exponentials (after scaling to ‖·‖∞ ≤ 1/4)
GOLDEN = 30         # golden-section steps on log μ

COVERS = [
    "every premise value in the premise box (not only its corners): the frozen implemented loop at z, in the "
    "certificate's coordinates, lies within delta_interp of the convex hull of the (sub-box corner) frozen loops "
    "(multilinear interpolation error, second derivatives bounded rigorously)",
    "the change within one sample: premises moving at the rates the domain's velocity limits and the "
    "acceleration bound (torque limit, disturbance amplitude, dynamics over the domain) allow, the plant's step "
    "map against the frozen one (variation of constants), and the coordinates T(z_k) -> T(z_k+1) of the "
    "delayed command",
    "the decay of V = xi' P xi with the certificate's P (S-procedure, one multiplier for every vertex)",
]
ASSUMES = [
    "the state stays in the model's domain during the motion (the T-S model is exact there) and the "
    "applied torque is within the torque limit (saturated), the disturbance within the scenario's amplitude",
    "the controller's memberships are evaluated at the true premise value at the sample (the measured state's "
    "error in the memberships is not covered)",
    "the held torque disturbance and the reference are exogenous inputs: only the homogeneous loop (w = 0) is "
    "bounded; the l2-gain bound gamma of the certificate is not extended to the blend",
]


@dataclass(frozen=True)
class Structure:
    """The T-S box of a model.json value, as this module uses it (see :func:`structure`)."""

    n: int
    A0: np.ndarray
    E0: np.ndarray
    A_coeff: np.ndarray        # (pA, N, N): A(z) = A0 + Σ z_p A_coeff[p]
    E_coeff: np.ndarray        # (pE, N, N)
    A_box: np.ndarray          # (pA, 2): [min, max] of each A premise
    E_box: np.ndarray          # (pE, 2)
    A_exprs: tuple             # the premises' expressions in the state
    E_exprs: tuple
    names: tuple               # premise names, A premises first

    @property
    def box(self) -> np.ndarray:
        return np.vstack([self.A_box, self.E_box])

    def A(self, zA: np.ndarray) -> np.ndarray:
        return self.A0 + np.tensordot(np.asarray(zA, float), self.A_coeff, axes=([-1], [0]))

    def E(self, zE: np.ndarray) -> np.ndarray:
        return self.E0 + np.tensordot(np.asarray(zE, float), self.E_coeff, axes=([-1], [0]))


def _matrix(value, where: str) -> np.ndarray:
    try:
        return np.asarray(value, float)
    except (TypeError, ValueError):
        raise ModelError("must be a numeric matrix", where=where) from None


def structure(model: Mapping) -> Structure:
    """The premise box of a model.json value, checked against its vertices and the shape this bound needs.

    Parameters
    ----------
    model : mapping
        A model.json value (``premises``, ``A0``, ``E0``, ``A_vertices``, ``E_vertices``, ``B``, ``n``).

    Returns
    -------
    Structure
        Premises split by the matrix they enter, with their boxes and coefficient matrices.

    Raises
    ------
    ModelError
        When a field is missing, the vertices are not the box corners in ``rule_order``, or the model is not
        of the form this bound assumes: ``E = blkdiag(I, M(z))`` with M symmetric, the first n rows of A
        constant ``[0 I]``, and ``B = [0; I]``.
    """
    try:
        n = int(model["n"])
        A0, E0 = _matrix(model["A0"], "A0"), _matrix(model["E0"], "E0")
        AV, EV = _matrix(model["A_vertices"], "A_vertices"), _matrix(model["E_vertices"], "E_vertices")
        B = _matrix(model["B"], "B")
        premises = list(model["premises"])
    except KeyError as exc:
        raise ModelError(f"missing field {exc}", where="model.json") from None
    N = 2 * n
    if A0.shape != (N, N) or E0.shape != (N, N) or B.shape != (N, n):
        raise ModelError(f"A0, E0 must be {N}x{N} and B {N}x{n}", where="model.json")
    if not np.array_equal(B, np.vstack([np.zeros((n, n)), np.eye(n)])):
        raise ModelError("the blend bound needs B = [0; I] (torques enter the acceleration rows)", where="B")
    parts = {"A": [], "E": []}
    for j, p in enumerate(premises):
        try:
            c = _matrix(p["coeff"], f"premises[{j}].coeff")
            lo, hi = float(p["min"]), float(p["max"])
            kind = p["matrix"]
        except KeyError as exc:
            raise ModelError(f"missing field {exc}", where=f"premises[{j}]") from None
        if kind not in parts or c.shape != (N, N) or not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise ModelError("needs matrix A or E, an NxN coeff and finite min < max", where=f"premises[{j}]")
        parts[kind].append((c, lo, hi, str(p.get("expr", "")), str(p.get("name", f"z{j + 1}"))))
    Ac = np.array([c for c, *_ in parts["A"]]).reshape(-1, N, N)
    Ec = np.array([c for c, *_ in parts["E"]]).reshape(-1, N, N)
    s = Structure(n=n, A0=A0, E0=E0, A_coeff=Ac, E_coeff=Ec,
                  A_box=np.array([[lo, hi] for _, lo, hi, *_ in parts["A"]]).reshape(-1, 2),
                  E_box=np.array([[lo, hi] for _, lo, hi, *_ in parts["E"]]).reshape(-1, 2),
                  A_exprs=tuple(e for *_, e, _ in parts["A"]), E_exprs=tuple(e for *_, e, _ in parts["E"]),
                  names=tuple(nm for *_, nm in parts["A"]) + tuple(nm for *_, nm in parts["E"]))
    # the form the bound uses
    top = np.hstack([np.zeros((n, n)), np.eye(n)])
    if not np.array_equal(A0[:n], top) or np.any(Ac[:, :n]):
        raise ModelError("the blend bound needs the first n rows of A to be the constant [0 I]", where="premises")
    if not np.array_equal(E0[:n], np.hstack([np.eye(n), np.zeros((n, n))])) or np.any(E0[n:, :n]) \
            or np.any(Ec[:, :n]) or np.any(Ec[:, :, :n]):
        raise ModelError("the blend bound needs E = blkdiag(I, M(z))", where="premises")
    if not (np.array_equal(E0, E0.T) and all(np.array_equal(c, c.T) for c in Ec)):
        raise ModelError("the blend bound needs a symmetric inertia M(z)", where="premises")
    # the vertices are the box corners in rule_order (premise 1 the most significant digit, 0 = min)
    if len(AV) != 2 ** len(Ac) or len(EV) != 2 ** len(Ec):
        raise ModelError("the vertices are not the corners of the premise box (E polytope?)", where="A_vertices")
    for V, kind in ((AV, "A"), (EV, "E")):
        for i, corner in enumerate(_corners(s.A_box if kind == "A" else s.E_box)):
            want = s.A(corner) if kind == "A" else s.E(corner)
            if not np.allclose(V[i], want, rtol=1e-12, atol=1e-12):
                raise ModelError(f"vertex {i} is not the box corner of rule_order", where=f"{kind}_vertices")
    return s


def _corners(box: np.ndarray) -> np.ndarray:
    """The 2^p corners of a box ``(p, 2)`` in rule order (premise 1 the most significant, 0 = min)."""
    box = np.asarray(box, float).reshape(-1, 2)
    return np.array([[box[j, d] for j, d in enumerate(dig)]
                     for dig in itertools.product((0, 1), repeat=len(box))]).reshape(-1, len(box))


def memberships(box: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Multilinear interpolation weights (the T-S memberships, rule order) of ``z`` in ``box`` ``(p, 2)``;
    ``z`` may be a stack ``(m, p)``: then ``(m, 2^p)``."""
    box = np.asarray(box, float).reshape(-1, 2)
    z = np.atleast_2d(np.asarray(z, float))
    h = np.ones((len(z), 1))
    for j in range(len(box)):
        w0 = (box[j, 1] - z[:, j]) / (box[j, 1] - box[j, 0])
        h = (h[:, :, None] * np.stack([w0, 1.0 - w0], axis=1)[:, None, :]).reshape(len(z), -1)
    return h


def blended_gains(s: Structure, gains, z: np.ndarray) -> np.ndarray:
    """The PDC gains ``Σ h_i(z) v_k(z) F_ik`` at premise values ``z`` ``(m, pA + pE)``: ``(m, n, cols)``."""
    G = np.asarray(gains, float)
    z = np.atleast_2d(z)
    pA = len(s.A_box)
    h, v = memberships(s.A_box, z[:, :pA]), memberships(s.E_box, z[:, pA:])
    return np.einsum("mi,mk,ikab->mab", h, v, G)


def frozen_loops(s: Structure, design: Mapping, chain: Chain, z, gains=None) -> np.ndarray:
    """The frozen implemented loop at premise values ``z`` ``(m, p)`` (A premises first) in the
    certificate's coordinates: the plant ``A(z), E(z)`` discretised exactly (:func:`lmi.sampled.zoh`), the
    blended gains, the delayed command written as ``M(z)⁻¹u``. At a box corner it is the certificate's
    vertex loop. Returns ``(m, size, size)``."""
    z = np.atleast_2d(np.asarray(z, float))
    G = loop_gains(design["gains"], design.get("integral_gains")) if gains is None else np.asarray(gains, float)
    pA = len(s.A_box)
    A, E = s.A(z[:, :pA]), s.E(z[:, pA:])
    B, D = np.asarray(design["B"], float), np.asarray(design["D"], float)
    Acal, Bcal, _, H = loop_matrices(A, E, B, D, chain, has_integral(G, s.n))
    F = blended_gains(s, G, z)
    Acl = Acal - Bcal @ F @ H
    n = s.n
    M = E[:, n:, n:]
    out = Acl.copy()
    out[:, -n:, :] = np.linalg.solve(M, Acl[:, -n:, :])        # T(z) ·
    out[:, :, -n:] = out[:, :, -n:] @ M                         # · T(z)⁻¹
    return out


# ---------------------------------------------------------------------------------------------------
# majorants
# ---------------------------------------------------------------------------------------------------

def pad_up(x):
    """``x`` raised by the relative pad :data:`PAD` (a floating-point upper bound of a computed magnitude)."""
    return np.asarray(x, float) * (1.0 + PAD)


def norm_up(X) -> float:
    """An upper bound of ‖X‖₂ (numpy's value padded)."""
    X = np.asarray(X, float)
    return float(pad_up(np.linalg.norm(X, 2))) if X.size else 0.0


def _blocks(X: np.ndarray, n: int) -> np.ndarray:
    """Block-norm majorant of X in n×n blocks."""
    r, c = X.shape[0] // n, X.shape[1] // n
    return np.array([[norm_up(X[i * n:(i + 1) * n, j * n:(j + 1) * n]) for j in range(c)] for i in range(r)])


def majorant_expm(X: np.ndarray) -> np.ndarray:
    """An entrywise upper bound of ``exp(X)`` for a nonnegative matrix X: scaling to ‖·‖∞ ≤ 1/4, a Taylor
    polynomial of :data:`TAYLOR` terms plus its tail bound added to every entry, squaring (monotone on
    nonnegative matrices), padded by :data:`PAD` per squaring."""
    X = np.asarray(X, float)
    if np.any(X < 0):
        raise ValueError("majorant_expm needs a nonnegative matrix")
    norm = float(np.max(np.sum(X, axis=1))) if X.size else 0.0
    s = max(0, math.ceil(math.log2(norm / 0.25))) if norm > 0 else 0
    Y = X / 2.0 ** s
    I = np.eye(len(X))
    R, term = I.copy(), I.copy()
    for j in range(1, TAYLOR + 1):
        term = term @ Y / j
        R = R + term
    y = norm / 2.0 ** s
    tail = y ** (TAYLOR + 1) / math.factorial(TAYLOR + 1) / (1.0 - y)   # ‖Σ_{j>TAYLOR} Y^j/j!‖∞
    R = pad_up(R + tail)
    for _ in range(s):
        R = pad_up(R @ R)
    return R


def _second_derivative_exp(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Majorant of ``d²/dt² exp(Y(t))`` where a, b, c majorise Y, Y' and Y'' (block norms): the (1,3)
    block of ``exp([[a, b, c/2], [0, a, b], [0, 0, a]])`` times 2 (it is ``D exp(a)[c] + D²exp(a)[b, b]``
    of the majorants)."""
    k = len(a)
    Z = np.zeros((k, k))
    big = np.block([[a, b, c / 2.0], [Z, a, b], [Z, Z, a]])
    return pad_up(2.0 * majorant_expm(big)[:k, 2 * k:])


def _variation_exp(ybar: np.ndarray, r: np.ndarray, dt: float) -> np.ndarray:
    """Majorant of ``U(dt) − exp(dt Y_k)`` for ``U' = Y(t) U``, ``‖Y(t)‖ ≤ ybar``, ``‖Y(t) − Y_k‖ ≤ r t``:
    ``∫₀^dt e^{ȳ(dt−s)} r s e^{ȳs} ds``, the (1,3) block of ``exp(dt [[ȳ, r, 0], [0, ȳ, I], [0, 0, ȳ]])``."""
    k = len(ybar)
    Z, I = np.zeros((k, k)), np.eye(k)
    big = dt * np.block([[ybar, r, Z], [Z, ybar, I], [Z, Z, ybar]])
    return majorant_expm(big)[:k, 2 * k:]


@dataclass(frozen=True)
class _Loop:
    """The pieces of the implemented loop the bound needs: block layout and the measurement map."""

    chain: Chain
    nb: int                   # blocks of n in the loop state
    e_blocks: tuple           # block indices of q, v
    a_block: int              # the delayed command (acceleration coordinates)
    H: np.ndarray             # measurement map (rows [e_q; ê_v (; z)]), loop columns
    integral: bool


def _loop_layout(s: Structure, chain: Chain, G) -> _Loop:
    integral = has_integral(G, s.n)
    at, size = layout(chain, 2 * s.n, s.n, integral)
    A = np.zeros((1, 2 * s.n, 2 * s.n))
    E = np.eye(2 * s.n)[None]
    B = np.vstack([np.zeros((s.n, s.n)), np.eye(s.n)])
    _, _, _, H = loop_matrices(A, E, B, B, chain, integral)
    return _Loop(chain, size // s.n, (0, 1), at["u"].start // s.n, H, integral)


def sup_inv_M(s: Structure, Ebox: np.ndarray) -> float:
    """An upper bound of ‖M(z)⁻¹‖₂ over an E box: 1/λ_min(M), λ_min concave in z so least at a corner,
    each corner's value lowered by PAD·‖M‖ (and by 1e-15 absolutely) for the eigenvalue's rounding."""
    n = s.n
    lam = []
    for c in _corners(Ebox) if len(Ebox) else np.zeros((1, 0)):
        M = s.E(c)[n:, n:]
        lam.append(np.linalg.eigvalsh(M)[0] - PAD * np.linalg.norm(M, 2) - 1e-15)
    low = min(lam)
    if not low > 0:
        raise ModelError("the inertia M(z) is not positive definite on the premise box", where="premises")
    return float(pad_up(1.0 / low))


def _sup_over_corners(fn, corners) -> np.ndarray:
    """Entrywise max over the corners of a majorant valued function (a norm of a function affine in each
    premise is convex in each, so its sup over a box is at a corner)."""
    return np.max(np.array([fn(c) for c in corners]), axis=0)


def gain_split(s: Structure, G: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(K̂, R)``: the vertex gains written exactly as ``F_ik = M_k K̂ + R_ik`` (K̂ the least-squares fit over
    the vertices, R the rest), so that the command row ``M(z)⁻¹F(z) = K̂ + M(z)⁻¹R(z)`` shows the part that
    follows the inertia (constant) apart from the part that does not (R multilinear in z, like F)."""
    n = s.n
    Gf = G.reshape((-1, G.shape[1]) + G.shape[-2:])
    EV = np.array([s.E(c)[n:, n:] for c in _corners(s.E_box)])
    MtM = sum(EV[k].T @ EV[k] for k in range(len(EV))) * Gf.shape[0]
    MtF = sum(EV[k].T @ Gf[i, k] for i in range(Gf.shape[0]) for k in range(len(EV)))
    K = np.linalg.solve(MtM, MtF)
    R = Gf - np.einsum("kab,bc->kac", EV, K)[None]
    return K, R.reshape(G.shape)


def _products(s: Structure, lo: np.ndarray, hi: np.ndarray):
    """``sup(k, p, Ys)``: for matrices ``Y(z)`` given at the corners of the cell [lo, hi] (``Ys``, each
    multilinear in z), a block-norm bound (a row over the column blocks) of ``sup ‖X_k(z) Y(z)‖`` over the
    cell, ``X_k = (M⁻¹ M_p)^k M⁻¹`` (p an E premise index, or None for k = 0). Mean-value form: ``‖X_k(c)Y(z)‖``
    (convex in z, so largest at a corner; X_k(c) at the cell's centre c) plus ``Σ_q r_q sup‖∂_q X_k‖ ‖Y(z)‖``,
    ``sup‖∂_q X_k‖ ≤ (k + 1) m^{k+2} ‖M_p‖^k ‖M_q‖`` (each of the k + 1 factors M⁻¹ differentiates to
    ``−M⁻¹M_qM⁻¹``), m the cell's bound of ‖M⁻¹‖; or, where smaller, ``m^{k+1}‖M_p‖^k ‖Y(z)‖``. Returns
    ``(sup, m)``."""
    n = s.n
    pA = len(s.A_box)
    m = sup_inv_M(s, np.stack([lo, hi], axis=1)[pA:])
    cE, rE = (lo[pA:] + hi[pA:]) / 2.0, (hi[pA:] - lo[pA:]) / 2.0
    Mi = np.linalg.inv(s.E(cE)[n:, n:])
    dM = [norm_up(c[n:, n:]) for c in s.E_coeff]

    def sup(k: int, p: int | None, Ys) -> np.ndarray:
        X = Mi
        for _ in range(k):
            X = Mi @ s.E_coeff[p][n:, n:] @ X
        lip = sum(float(rE[q]) * (k + 1) * m ** (k + 2) * (dM[p] ** k if k else 1.0) * dM[q] for q in range(len(rE)))
        crude = m ** (k + 1) * (dM[p] ** k if k else 1.0)      # ‖X_k‖ ≤ m^{k+1} ‖M_p‖^k: the other bound
        return np.max(np.array([np.minimum(_blocks(X @ Y, n)[0] + pad_up(lip) * _blocks(Y, n)[0],
                                           pad_up(crude) * _blocks(Y, n)[0]) for Y in Ys]), axis=0)

    return sup, m


def _cell_bound(s: Structure, R: np.ndarray, lp: _Loop, lo: np.ndarray, hi: np.ndarray,
                h: np.ndarray) -> np.ndarray:
    """Per premise p, the block majorant of ``sup ‖∂²f/∂t_p²‖`` over the cell [lo, hi] (loop blocks), with
    ``t_p = (z_p − z_p,lo)/h_p`` the premise normalised to the hull sub-box of width ``h_p`` that holds the cell.

    The plant rows: ``exp(dt Y)``, ``Y = [[N, B], [0, 0]]``, ``N = E⁻¹A``: ``N_t = h M⁻¹A_p`` and ``N_tt = 0``
    for an A premise; ``N_t = −h M⁻¹M_pN``, ``N_tt = 2h²(M⁻¹M_p)²N`` for an E premise; then
    :func:`_second_derivative_exp`. The command row ``−(K̂ + M⁻¹R)H`` (:func:`gain_split`): zero for an A
    premise (affine), ``∂²(M⁻¹R) = 2h²(M⁻¹M_p)²M⁻¹R − 2h M⁻¹M_pM⁻¹R_t`` for an E premise (R_t per unit t).
    Products by :func:`_products`. Returns ``(p, nb, nb)``."""
    n, dt = s.n, lp.chain.dt
    pA = len(s.A_box)
    corners = _corners(np.stack([lo, hi], axis=1))
    sup, m = _products(s, lo, hi)
    Av = [s.A(c[:pA])[n:] for c in corners]                                              # acceleration rows of A
    nN = sup(0, None, Av)                                                                # ‖N_vJ‖, J = q, v
    a = dt * np.array([[0.0, 1.0, 0.0], [nN[0], nN[1], 1.0], [0.0, 0.0, 0.0]])
    Rc = blended_gains(s, R, corners)                                                    # R multilinear
    nH = _blocks(lp.H, n)                                                                # (cols of F, nb)
    out = np.zeros((len(lo), lp.nb, lp.nb))
    for p in range(len(lo)):
        if p < pA:
            Nt = h[p] * sup(0, None, [s.A_coeff[p][n:]])
            Ntt = np.zeros(2)
        else:
            q = p - pA
            Nt = h[p] * sup(1, q, Av)
            Ntt = 2.0 * h[p] ** 2 * sup(2, q, Av)
        b = dt * np.array([[0.0, 0.0, 0.0], [Nt[0], Nt[1], 0.0], [0.0, 0.0, 0.0]])
        c = dt * np.array([[0.0, 0.0, 0.0], [Ntt[0], Ntt[1], 0.0], [0.0, 0.0, 0.0]])
        d2 = _second_derivative_exp(a, b, c)          # rows/cols q, v, a of exp(dt [[N, B], [0, 0]])
        for ii, I in enumerate(lp.e_blocks):
            for jj, J in enumerate(lp.e_blocks + (lp.a_block,)):
                out[p, I, J] = d2[ii, jj]
        if p >= pA:
            q = p - pA
            c_lo, c_hi = corners.copy(), corners.copy()
            c_lo[:, p], c_hi[:, p] = lo[p], hi[p]
            Rt = (blended_gains(s, R, c_hi) - blended_gains(s, R, c_lo)) * (h[p] / (hi[p] - lo[p]))
            g = 2.0 * h[p] ** 2 * sup(2, q, Rc) + 2.0 * h[p] * sup(1, q, Rt)
            out[p, lp.a_block] = pad_up(g @ nH)
    return pad_up(out)


def interpolation_bound(s: Structure, design: Mapping, chain: Chain, split: Sequence[int],
                        cells: Sequence[int] | None = None) -> np.ndarray:
    """Block majorant of ``sup_z ‖f(z) − I f(z)‖`` over the premise box cut into ``split[p]`` equal pieces
    along premise p, ``I f`` the multilinear interpolant of the corner loops of the sub-box holding z:
    ``Σ_p (1/8) sup ‖∂²f/∂t_p²‖`` (t_p normalised to the sub-box; the 1-D error of linear interpolation,
    ``h²/8 sup|g''|`` in any norm, applied one premise at a time: the interpolation in the other premises is a
    convex combination). Each sub-box's sup is the max over ``cells[p]`` pieces of it per premise (default:
    8 along the E premises, 1 along the A premises), each bounded by :func:`_cell_bound`."""
    G = loop_gains(design["gains"], design.get("integral_gains"))
    lp = _loop_layout(s, chain, G)
    _, R = gain_split(s, G)
    pA = len(s.A_box)
    cells = tuple([1] * pA + [8] * len(s.E_box)) if cells is None else tuple(int(c) for c in cells)
    box = s.box
    edges = [np.linspace(box[p, 0], box[p, 1], split[p] * cells[p] + 1) for p in range(len(split))]
    width = np.array([(box[p, 1] - box[p, 0]) / split[p] for p in range(len(split))])
    sup = np.zeros((len(split), lp.nb, lp.nb))   # the max over all cells: a bound for every sub-box
    for idx in itertools.product(*[range(split[p] * cells[p]) for p in range(len(split))]):
        lo = np.array([edges[p][i] for p, i in enumerate(idx)])
        hi = np.array([edges[p][i + 1] for p, i in enumerate(idx)])
        sup = np.maximum(sup, _cell_bound(s, R, lp, lo, hi, width))
    return pad_up(np.sum(sup, axis=0) / 8.0)


def second_derivative_bound(s: Structure, design: Mapping, chain: Chain, lo, hi) -> np.ndarray:
    """Per premise p, a block majorant of ``sup ‖∂²f/∂z_p²‖`` over the box [lo, hi] (loop blocks, unnormalised
    premises): :func:`_cell_bound` with ``h = 1``. Returns ``(p, nb, nb)``."""
    G = loop_gains(design["gains"], design.get("integral_gains"))
    _, R = gain_split(s, G)
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    return _cell_bound(s, R, _loop_layout(s, chain, G), lo, hi, np.ones(len(lo)))


# ---------------------------------------------------------------------------------------------------
# within one sample
# ---------------------------------------------------------------------------------------------------

def premise_rates(model: Mapping, s: Structure) -> dict:
    """Upper bounds of ``|dz_p/dt|`` over the domain (1/s), from interval enclosures of the premises'
    gradients (:mod:`modelgen.intervals`) and the state's rates: ``|dq| ≤`` the domain's velocity limits,
    ``|ddq| ≤ ‖M⁻¹‖ ‖τ + w − C(q, dq)dq − G(q) − F_v dq‖`` with ``|τ_i| ≤`` the torque limit and ``|w_i| ≤``
    the scenario's disturbance amplitude (the dynamics enclosed over the domain)."""
    import sympy as sp

    from modelgen.intervals import compile_interval

    try:
        state = list(model["state"])
        dom = model["domain"]
        lo = np.array([[float(dom[x][0]) for x in state]])
        hi = np.array([[float(dom[x][1]) for x in state]])
        dyn = model["dynamics"]
        params = {k: float(v) for k, v in model["params"].items()}
        scen = model.get("scenario") or {}
        tau = float(scen["torque_limit"])
        wamp = np.broadcast_to(np.asarray(scen.get("disturbance_amplitude", 0.0), float), (s.n,))
    except (KeyError, TypeError, ValueError) as exc:
        raise ModelError(f"cannot read the state, domain, dynamics or torque limit ({exc})", where="model.json") from None
    n = s.n
    syms = [sp.Symbol(x) for x in state]
    loc = {x: sym for x, sym in zip(state, syms)} | {"sinc": sp.sinc}
    sub = {sp.Symbol(k): sp.Rational(repr(v)) for k, v in params.items()}

    def mag(expr: str) -> float:
        f = compile_interval(sp.sympify(expr, locals=loc).subs(sub), syms)
        a, b = f(lo, hi)
        return float(max(abs(a[0]), abs(b[0])))

    Fv = dyn.get("Fv") or [["0"] * n for _ in range(n)]
    rhs = np.zeros(n)
    for i in range(n):
        terms = [dyn["Cdq"][i], dyn["G"][i]] + [f"({Fv[i][j]})*({state[n + j]})" for j in range(n)]
        rhs[i] = tau + float(wamp[i]) + sum(mag(t) for t in terms)
    m = sup_inv_M(s, s.E_box)
    acc = pad_up(m * math.sqrt(float(np.sum(pad_up(rhs) ** 2))))                     # |ddq_j| ≤ ‖ddq‖₂
    rate_x = np.concatenate([np.maximum(np.abs(lo[0, n:]), np.abs(hi[0, n:])), np.full(n, acc)])
    rates = []
    for expr in s.A_exprs + s.E_exprs:
        f = compile_interval(sp.sympify(expr, locals=loc), syms)
        _, _, glo, ghi = f.with_gradient(lo, hi)
        g = np.maximum(np.abs(glo[0]), np.abs(ghi[0]))
        rates.append(float(pad_up(np.sum(g * rate_x))))
    return {"premise_rate": rates, "acceleration_bound": float(acc), "velocity_bound": rate_x[:n].tolist()}


def rate_bound(s: Structure, design: Mapping, chain: Chain, rates: Sequence[float]) -> np.ndarray:
    """Block majorant (loop blocks) of the one-step map of the time-varying loop minus the frozen loop at
    the sample's premise, in the certificate's coordinates (``ξ̃_k = T(z_k) ξ_k``): the plant rows by
    variation of constants (:func:`_variation_exp`), the delayed command's row by
    ``(M(z_{k+1})⁻¹ M(z_k) − I)`` times the frozen command row."""
    G = loop_gains(design["gains"], design.get("integral_gains"))
    lp = _loop_layout(s, chain, G)
    n, dt = s.n, chain.dt
    pA = len(s.A_box)
    corners = _corners(s.box)
    m = sup_inv_M(s, s.E_box)
    Mbar = max(norm_up(s.E(c)[n:, n:]) for c in _corners(s.E_box))
    nAJ = _sup_over_corners(lambda c: _blocks(s.A(c[:pA])[n:], n)[0], corners)
    nN = m * nAJ
    ybar = np.array([[0.0, 1.0, 0.0], [nN[0], nN[1], m * Mbar], [0.0, 0.0, 0.0]])
    r = np.zeros((3, 3))
    dMsum = 0.0
    for p, rate in enumerate(rates):
        if p < pA:
            Np = m * _blocks(s.A_coeff[p][n:], n)[0]
            dB = 0.0
        else:
            dM = norm_up(s.E_coeff[p - pA][n:, n:])
            Np = m * dM * nN
            dB = m * m * dM * Mbar                         # ∂(M⁻¹M_k) = −M⁻¹M_pM⁻¹M_k
            dMsum += rate * dM
        r[1, :2] += rate * Np
        r[1, 2] += rate * dB
    dev = _variation_exp(ybar, pad_up(r), dt)
    out = np.zeros((lp.nb, lp.nb))
    for ii, I in enumerate(lp.e_blocks):
        for jj, J in enumerate(lp.e_blocks + (lp.a_block,)):
            out[I, J] = dev[ii, jj]
    eps = m * dMsum * dt                                   # ‖M_{k+1}⁻¹M_k − I‖ ≤ ‖M⁻¹‖ ‖M_k − M_{k+1}‖ (ũ = M⁻¹u)
    K, R = gain_split(s, G)   # the frozen command row is −(K̂ + M⁻¹R) H, R multilinear: sup at the corners
    nQ = _blocks(K, n)[0] + m * np.max(np.array([_blocks(F, n)[0] for F in R.reshape((-1,) + R.shape[-2:])]), axis=0)
    out[lp.a_block] = pad_up(eps * (nQ @ _blocks(lp.H, n)))
    return pad_up(out)


# ---------------------------------------------------------------------------------------------------
# the S-procedure
# ---------------------------------------------------------------------------------------------------

def s_procedure(P, W, loops: Sequence[np.ndarray], rho: float, delta: float, mu: float) -> np.ndarray:
    """The matrices ``[[ρ²P − μδ²W, 0, ĀᵀP], [0, μW, P], [PĀ, P, P]]`` of every loop Ā (a stack). Each
    positive definite (μ ≥ 0) means ``(Ā + Δ)ᵀP(Ā + Δ) ≺ ρ²P`` for every Δ with ``|W^{1/2}Δξ| ≤
    δ|W^{1/2}ξ|``: with d = Δξ, ``ρ²ξᵀPξ − (Āξ + d)ᵀP(Āξ + d) − μ(δ²ξᵀWξ − dᵀWd) > 0`` for (ξ, d) ≠ 0 is
    the Schur complement of the last block (P ≻ 0). Affine in Ā, so the vertices prove the hull."""
    P, W = np.asarray(P, float), np.asarray(W, float)
    return _s_stack(P, W, _p_times(P, loops), rho, delta, mu)


def _p_times(P: np.ndarray, loops: Sequence[np.ndarray]) -> np.ndarray:
    """``PĀ`` of every loop (what :func:`_s_stack` needs of the loops: the same for every δ and μ)."""
    return np.array([P @ A for A in loops])


def _s_stack(P: np.ndarray, W: np.ndarray, PA: np.ndarray, rho: float, delta: float, mu: float) -> np.ndarray:
    """:func:`s_procedure`'s stack from the products ``PA`` (:func:`_p_times`)."""
    N = len(P)
    out = np.zeros((len(PA), 3 * N, 3 * N))
    out[:, :N, :N] = rho ** 2 * P - mu * delta ** 2 * W
    out[:, N:2 * N, N:2 * N] = mu * W
    out[:, N:2 * N, 2 * N:] = P
    out[:, 2 * N:, N:2 * N] = P
    out[:, 2 * N:, 2 * N:] = P
    out[:, 2 * N:, :N] = PA
    out[:, :N, 2 * N:] = np.swapaxes(PA, 1, 2)
    return out


def _least(S: np.ndarray) -> float:
    S = (S + np.swapaxes(S, 1, 2)) / 2
    d = np.sqrt(np.abs(np.diagonal(S, axis1=1, axis2=2)))
    d = np.where(d > 0, 1.0 / d, 1.0)
    return float(np.min(np.linalg.eigvalsh(S * d[:, :, None] * d[:, None, :])[:, 0]))


def proves(P, W, loops, rho: float, delta: float, mu: float) -> bool:
    """Whether every S-procedure matrix (:func:`s_procedure`) is positive definite with the margin the
    loop certificate's proof asks (least eigenvalue after diagonal normalisation > REL_TOL)."""
    return _least(s_procedure(P, W, loops, rho, delta, mu)) > REL_TOL


def best_mu(P, W, loops, rho, delta) -> tuple[float, float]:
    """The multiplier with the largest least normalised eigenvalue (golden section on log μ, :data:`GOLDEN`
    steps over 24 e-folds either side of trace P / trace W)."""
    P, W = np.asarray(P, float), np.asarray(W, float)
    centre = math.log(float(np.trace(P) / np.trace(W)))
    a, b = centre - 24.0, centre + 24.0
    g = (math.sqrt(5.0) - 1.0) / 2.0
    PA = _p_times(P, loops)
    f = lambda lm: _least(_s_stack(P, W, PA, rho, delta, math.exp(lm)))  # noqa: E731
    x1, x2 = b - g * (b - a), a + g * (b - a)
    f1, f2 = f(x1), f(x2)
    for _ in range(GOLDEN):
        if f1 >= f2:
            b, x2, f2 = x2, x1, f1
            x1 = b - g * (b - a)
            f1 = f(x1)
        else:
            a, x1, f1 = x1, x2, f2
            x2 = a + g * (b - a)
            f2 = f(x2)
    return (math.exp(x1), f1) if f1 >= f2 else (math.exp(x2), f2)


_TOLERANCES: dict = {}   # tolerance()'s answers in this process, by the bytes of its arguments (a pure function)


def tolerance(P, W, loops, rho: float, upper: float = 1.0) -> dict:
    """The largest δ for which the S-procedure proves decay ρ for every ``Ā + Δ``, Ā in the hull of
    ``loops`` and ``|W^{1/2}Δξ| ≤ δ|W^{1/2}ξ|``: bisection on log δ in [1e-12 upper, upper] to 0.1 %
    (each δ with its best μ, :func:`best_mu`, and proved by :func:`proves`). Returns ``{"delta", "mu"}``
    of the largest δ proved; δ = 0 and μ None when not even 1e-12 · upper is. Remembered within the
    process (the blend and the measured premises ask for the same ones)."""
    P, W, loops = np.asarray(P, float), np.asarray(W, float), np.asarray(loops, float)
    key = hashlib.sha256(b"".join(np.ascontiguousarray(x).tobytes() for x in (P, W, loops))
                         + repr((P.shape, W.shape, loops.shape, float(rho), float(upper))).encode()).hexdigest()
    if key not in _TOLERANCES:
        _TOLERANCES[key] = _bisected_tolerance(P, W, loops, rho, upper)
    return dict(_TOLERANCES[key])


def _bisected_tolerance(P, W, loops, rho: float, upper: float) -> dict:
    lo, hi = 1e-12 * upper, upper
    mu_lo = best_mu(P, W, loops, rho, lo)[0]
    if not proves(P, W, loops, rho, lo, mu_lo):
        return {"delta": 0.0, "mu": None}
    mu = best_mu(P, W, loops, rho, hi)[0]
    if proves(P, W, loops, rho, hi, mu):
        return {"delta": hi, "mu": mu}
    while hi / lo > 1.001:
        mid = math.sqrt(lo * hi)
        mu = best_mu(P, W, loops, rho, mid)[0]
        if proves(P, W, loops, rho, mid, mu):
            lo, mu_lo = mid, mu
        else:
            hi = mid
    return {"delta": lo, "mu": mu_lo}


def p_tolerances(P, loops, rhos: Sequence[float]) -> dict:
    """``{"scaled": [...], "P": [...]}``: per ρ of ``rhos``, ``{"rho", "delta", "mu"}``, the tolerance of the
    uncertainty in the certificate's scaled coordinates (W = I, :func:`tolerance`) and in the norm of P (W =
    P: the closed form :func:`p_norm_tolerance` lowered by 0.1 % and proved; the bisection below it when that
    proof fails)."""
    P = np.asarray(P, float)
    out: dict = {"scaled": [], "P": []}
    for rho in rhos:
        t = tolerance(P, np.eye(len(P)), loops, rho)
        out["scaled"].append({"rho": rho, "delta": t["delta"], "mu": t["mu"]})
        top = p_norm_tolerance(P, loops, rho)
        d = top * (1.0 - 1e-3)
        mu = best_mu(P, P, loops, rho, d)[0] if top > 0 else None
        if top > 0 and proves(P, P, loops, rho, d, mu):
            t = {"delta": d, "mu": mu}
        else:
            t = tolerance(P, P, loops, rho, upper=top) if top > 0 else {"delta": 0.0, "mu": None}
        out["P"].append({"rho": rho, "delta": t["delta"], "mu": t["mu"]})
    return out


def p_norm_tolerance(P, loops, rho: float) -> float:
    """``ρ − max_j ‖Lᵀ Ā_j L⁻ᵀ‖₂`` (``P = L Lᵀ``), padded down: the exact tolerance of the uncertainty
    ``|Lᵀ Δ ξ| ≤ δ |Lᵀ ξ|`` (the S-procedure with W = P is lossless: ``‖Â + Δ̂‖ ≤ ‖Â‖ + δ``, attained)."""
    Lt = np.linalg.cholesky(P).T
    Lti = np.linalg.inv(Lt)
    worst = max(norm_up(Lt @ A @ Lti) for A in loops)
    return rho - worst


def norm_in(beta: np.ndarray, scale: np.ndarray, n: int, Lt: np.ndarray | None = None) -> float:
    """An upper bound of ‖V Δ V⁻¹‖₂ from a block majorant ``beta`` of Δ (unscaled loop coordinates): in the
    certificate's scaled coordinates ``ξ = diag(scale) ξ̃`` (``S⁻¹ Δ S``, each block (i, j) at most
    ``β_ij max s_j / min s_i``: exact when the scale is constant on each block), and, given ``Lt = Lᵀ``
    (``P = L Lᵀ`` in those coordinates), in the norm of P: ``‖ |Lᵀ| β_s |L⁻ᵀ| ‖₂``, with the block norms of
    Lᵀ and L⁻ᵀ."""
    blocks = np.asarray(scale, float).reshape(-1, n)
    bs = beta * blocks.max(axis=1)[None, :] / blocks.min(axis=1)[:, None]   # powers of two: exact
    if Lt is not None:
        bs = _blocks(Lt, n) @ bs @ _blocks(np.linalg.inv(Lt), n)
    return norm_up(bs)


# ---------------------------------------------------------------------------------------------------
# the public record
# ---------------------------------------------------------------------------------------------------

def _grid(box: np.ndarray, split: Sequence[int]) -> np.ndarray:
    """The corners of every sub-box (the grid), in rule order of the refined box."""
    axes = [np.linspace(box[p, 0], box[p, 1], k + 1) for p, k in enumerate(split)]
    return np.array(list(itertools.product(*axes)))


def sampled_distance(s: Structure, design: Mapping, chain: Chain, split: Sequence[int], hull_s: np.ndarray,
                     scale: np.ndarray, Lt: np.ndarray, points: int = 256, seed: int = 0) -> dict:
    """``max ‖f(z) − I f(z)‖`` at ``points`` premise values (a fixed seed) and at the sub-box centres, in both
    norms: a *lower* bound of the sup the rigorous bound covers (not a bound of it), to tell a loose bound
    from a certificate that no bound of this form can give."""
    rng = np.random.default_rng(seed)
    box = s.box
    split = np.asarray(split)
    width = (box[:, 1] - box[:, 0]) / split
    z = box[:, 0] + rng.random((points, len(box))) * (box[:, 1] - box[:, 0])
    f = frozen_loops(s, design, chain, z)
    cell = np.minimum((z - box[:, 0]) // width, split - 1).astype(int)
    lo = box[:, 0] + cell * width
    sub = np.stack([lo, lo + width], axis=-1)                                     # (m, p, 2)
    corners = np.array([_corners(b) for b in sub])                                 # (m, 2^p, p)
    fc = frozen_loops(s, design, chain, corners.reshape(-1, len(box))).reshape(corners.shape[:2] + f.shape[1:])
    w = np.array([np.einsum("i,k->ik", memberships(b[:len(s.A_box)], zz[:len(s.A_box)])[0],
                            memberships(b[len(s.A_box):], zz[len(s.A_box):])[0]).ravel() for b, zz in zip(sub, z)])
    diff = f - np.einsum("mj,mjab->mab", w, fc)
    ds = diff * scale[None, None, :] / scale[None, :, None]
    Lti = np.linalg.inv(Lt)
    return {"points": points, "scaled": float(np.max(np.linalg.norm(ds, 2, axis=(1, 2)))),
            "P": float(np.max(np.linalg.norm(Lt[None] @ ds @ Lti[None], 2, axis=(1, 2))))}


def check_design(design: Mapping) -> tuple[dict, Chain]:
    """``(implemented_certificate, its Chain)`` of a design.json value whose certificate holds with its P over
    the E box; a :class:`~tsfuzzy.errors.DesignError` naming what is missing otherwise."""
    cert = design.get("implemented_certificate") if isinstance(design, Mapping) else None
    if not cert or not cert.get("holds") or "P_scaled" not in cert:
        raise DesignError("has no implemented-loop certificate that holds with its P (implemented_certificate)",
                          where="design.json")
    if (design.get("premise_set") or {}).get("used", "box") != "box":
        raise DesignError("the blend bound covers box designs only (this one uses the E polytope)",
                          where="design.json: premise_set")
    lp = cert["loop"]
    chain = Chain(dt=float(lp["dt"]), difference=lp["velocity"] == "difference",
                  pole=float(lp["velocity_filter_pole"]), delay=int(lp["delay_steps"]),
                  lowpass=float(lp.get("velocity_lowpass_pole") or 0.0))
    for key in ("gains", "A_vertices", "E_vertices", "B", "D"):
        if key not in design:
            raise DesignError(f"missing field {key!r}", where="design.json")
    return cert, chain


def blend_bound(model: Mapping, design: Mapping, *, split: Sequence[int] | None = None,
                rhos: Sequence[float] | None = None) -> dict:
    """Bound the time-varying blend of the implemented loop and ask whether the certificate's P tolerates it.

    Parameters
    ----------
    model : mapping
        The model.json value (premises with their boxes and coefficients, the domain, the dynamics, the
        scenario's torque limit and disturbance amplitude).
    design : mapping
        The design.json value: its gains (with ``integral_gains``) and ``implemented_certificate``
        (``P_scaled``, ``scale``, ``rho``, ``loop``), whose loop and coordinates are rebuilt with
        :func:`lmi.loop_certificate.certified_loops`.
    split : sequence of int, optional
        Pieces per premise (A premises first, the order of model.json), default one each: the shipped box.
        With more, the hull is that of the frozen loops at every sub-box corner (proved here with the same P:
        a different certificate from the vertex one, and the record says so).
    rhos : sequence of float, optional
        Decay rates at which the tolerance is computed; default the certificate's ρ and 1 (any decay).

    Returns
    -------
    dict
        JSON-ready: ``delta_interp`` and ``delta_rate`` (upper bounds of ‖Δ‖, in the certificate's scaled
        coordinates and in the norm of P), the tolerance of P in both (per ρ; :func:`p_tolerances`:
        bisection on δ in the scaled coordinates, the closed form lowered by 0.1 % in the norm of P, each
        proved by the S-procedure), ``holds`` (for the first ρ that the bound meets in either norm, else
        false), ``ratio`` (bound / tolerance, the smallest), the premise rates, ``covers``, ``assumes``
        and ``time``. Reported numbers are rounded up to 3
        significant digits (the tolerances rounded down).

    Raises
    ------
    ModelError
        The model is not of the form the bound needs (see :func:`structure`) or lacks a field.
    DesignError
        The design has no certificate with its P, uses the E polytope, or does not write the delayed
        command as an acceleration (one period of delay, gains that follow the inertia).
    ValueError
        ``split`` or ``rhos`` out of range.
    """
    t0 = time.perf_counter()
    s = structure(model)
    cert, chain = check_design(design)
    p = len(s.names)
    split = tuple([1] * p if split is None else (int(k) for k in split))
    if len(split) != p or min(split) < 1:
        raise ValueError(f"split needs {p} integers >= 1 (one per premise: {', '.join(s.names)}), got {split}")
    rhos = [float(cert["rho"]), 1.0] if rhos is None else [float(r) for r in rhos]
    if not rhos or not all(0 < r <= 1 for r in rhos):
        raise ValueError(f"every rho must lie in (0, 1], got {rhos}")
    G = loop_gains(design["gains"], design.get("integral_gains"))
    if not (chain.delay == 1 and follows_inertia(G, chain, len(design["E_vertices"]))):
        raise DesignError("the blend bound needs the certificate's acceleration coordinates (one period of delay, "
                          "gains that follow the inertia)", where="implemented_certificate")
    if not (np.allclose(design["A_vertices"], model["A_vertices"]) and np.allclose(design["E_vertices"], model["E_vertices"])):
        raise DesignError("its vertices are not the model's", where="design.json")
    P = np.asarray(cert["P_scaled"], float)
    scale = np.asarray(cert["scale"], float)
    n = s.n
    # the hull: the certificate's vertex loops, or the frozen loops at every sub-box corner
    if all(k == 1 for k in split):
        loops, _, _ = certified_loops(design["A_vertices"], design["E_vertices"], design["B"], design["D"], G, chain)
        hull = np.array([A for _, A, _ in loops])
        hull_note = f"the certificate's {len(hull)} vertex loops"
    else:
        hull = frozen_loops(s, design, chain, _grid(s.box, split), G)
        hull_note = (f"the frozen loops at the {len(hull)} corners of the {int(np.prod(split))} sub-boxes (split "
                     f"{list(split)}): the hull of finer loops, proved here with the certificate's P (a different "
                     "certificate from the vertex one)")
    hull_s = hull * scale[None, None, :] / scale[None, :, None]
    t1 = time.perf_counter()
    b_int = interpolation_bound(s, design, chain, split)
    rates = premise_rates(model, s)
    b_rate = rate_bound(s, design, chain, rates["premise_rate"])
    t2 = time.perf_counter()
    Lt = np.linalg.cholesky(P).T
    norms = {
        "scaled": {"interp": norm_in(b_int, scale, n), "rate": norm_in(b_rate, scale, n),
                   "total": norm_in(b_int + b_rate, scale, n), "W": np.eye(len(P))},
        "P": {"interp": norm_in(b_int, scale, n, Lt), "rate": norm_in(b_rate, scale, n, Lt),
              "total": norm_in(b_int + b_rate, scale, n, Lt), "W": P},
    }
    tol = p_tolerances(P, hull_s, rhos)
    seen = sampled_distance(s, design, chain, split, hull_s, scale, Lt)
    t3 = time.perf_counter()
    holds, best_ratio, verdict = False, math.inf, None
    for key in norms:
        for t in tol[key]:
            ratio = norms[key]["total"] / t["delta"] if t["delta"] > 0 else math.inf
            if ratio < best_ratio:
                best_ratio = ratio
            if norms[key]["total"] < t["delta"] and not holds:
                # re-prove at the bound itself (not only below the bisection's end)
                mu, _ = best_mu(P, norms[key]["W"], hull_s, t["rho"], norms[key]["total"])
                if proves(P, norms[key]["W"], hull_s, t["rho"], norms[key]["total"], mu):
                    holds, verdict = True, {"norm": key, "rho": t["rho"], "mu": mu}

    def up3(x):
        return ceil_significant(x, 3) if math.isfinite(x) and x > 0 else float(x)

    def down3(x):
        return -ceil_significant(-x, 3) if x < 0 else (0.0 if x == 0 else floor3(x))

    out = {
        "holds": holds,
        "proved_with": verdict and {"norm": verdict["norm"], "rho": verdict["rho"]},
        "split": list(split), "premises": list(s.names),
        "hull": hull_note, "loops_in_hull": int(len(hull)),
        "coordinates": cert.get("coordinates"),
        "delta_interp": {k: up3(v["interp"]) for k, v in norms.items()},
        "delta_rate": {k: up3(v["rate"]) for k, v in norms.items()},
        "delta_total": {k: up3(v["total"]) for k, v in norms.items()},
        "tolerance": {k: [{"rho": t["rho"], "delta": down3(t["delta"])} for t in v] for k, v in tol.items()},
        "ratio": up3(best_ratio),
        "sampled_distance": {"note": "max ||f(z) - I f(z)|| at random premise values: a lower bound of the "
                                     "interpolation error (not an upper bound; not part of the proof)",
                             "points": seen["points"], "scaled": up3(seen["scaled"]), "P": up3(seen["P"])},
        "norms": {"scaled": "Euclidean norm in the certificate's scaled coordinates (P_scaled, scale): the "
                            "S-procedure [[rho^2 P - mu delta^2 I, 0, A'P], [0, mu I, P], [P A, P, P]] > 0",
                  "P": "the norm of P itself (|L' x|, P = L L'): the S-procedure with W = P, lossless there "
                       "(it holds iff max ||L' A L'^-1|| + delta < rho)"},
        "rates": {"premise_rate_per_s": [up3(r) for r in rates["premise_rate"]],
                  "acceleration_bound": up3(rates["acceleration_bound"]),
                  "velocity_bound": rates["velocity_bound"]},
        "method": ("block-norm majorants (n x n blocks): interpolation error sum_p (h_p^2/8) sup ||d2f/dz_p^2|| per "
                   "sub-box, the second derivative of exp(dt [[E^-1 A, B], [0, 0]]) bounded through the majorant "
                   "exponential of [[a, b, c/2], [0, a, b], [0, 0, a]], ||M^-1|| = 1/lambda_min at the corners "
                   "(concave), norms of affine and multilinear maps at the corners (convex); within one sample "
                   "variation of constants with the premise rates, and the change of M^-1 in the command's "
                   f"coordinates; floating-point results padded up by {PAD:g} relative; S-procedure proved by "
                   f"numpy (normalised least eigenvalue > {REL_TOL:g})"),
        "covers": COVERS, "assumes": ASSUMES,
        "time": {"hull": round(t1 - t0, 3), "bounds": round(t2 - t1, 3), "tolerance": round(t3 - t2, 3),
                 "total": round(time.perf_counter() - t0, 3)},
    }
    return out


def floor3(x: float) -> float:
    """``x > 0`` rounded down to 3 significant digits (a tolerance is reported no larger than proved)."""
    import decimal

    d = decimal.Decimal(repr(float(x)))
    q = decimal.Decimal(1).scaleb(d.adjusted() - 2)
    return float(d.quantize(q, rounding=decimal.ROUND_FLOOR))


def main(argv: Sequence[str]) -> int:
    import json

    from tsfuzzy.cli import Parser

    ap = Parser(prog="python -m lmi.blend", description=__doc__.split("\n")[0])
    ap.add_argument("model", help="build/<name>/model.json")
    ap.add_argument("design", help="build/<name>/design.json")
    ap.add_argument("--split", default=None, help="pieces per premise, comma-separated (default 1 each)")
    args = ap.parse_args(argv)
    try:
        with open(args.model, encoding="utf-8") as fh:
            model = json.load(fh)
        with open(args.design, encoding="utf-8") as fh:
            design = json.load(fh)
    except (OSError, ValueError) as exc:
        raise ModelError(f"cannot read ({exc})", where=f"{args.model} / {args.design}") from None
    split = None
    if args.split:
        try:
            split = [int(v) for v in args.split.split(",")]
        except ValueError:
            raise ModelError(f"must be integers separated by commas, got {args.split!r}", where="--split") from None
    out = blend_bound(model, design, split=split)
    print(json.dumps({k: v for k, v in out.items() if k not in ("covers", "assumes", "method", "norms")}, indent=1))
    return 0 if out["holds"] else DesignError.exit_code


if __name__ == "__main__":
    import sys

    from tsfuzzy.cli import run

    sys.exit(run(main))
