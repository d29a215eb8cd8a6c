"""The sampled-loop check: every vertex loop, with the controller held over ``dt`` (ZOH).

For each rule pair (i, k) the frozen vertex plant ``E_k ẋ = A_i x + B u`` is discretised exactly at the
controller's sample period (``Ad = e^{E_k⁻¹A_i dt}``, ``Bd = ∫₀^dt e^{E_k⁻¹A_i s} ds E_k⁻¹B``) and closed
with the held state feedback ``u[k] = −F_ik e[k]``. The spectral radius of ``Ad − Bd F_ik`` must not exceed
``zoh_rho_max`` (< 1). This is what DESIGN.md asks before any code is written; it is a check of the
frozen vertex loops, not a proof for the time-varying blended sampled loop (see
:mod:`lmi.certificate`).
"""
from __future__ import annotations

import numpy as np
import scipy.linalg as sla


def zoh(A: np.ndarray, B: np.ndarray, E: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold discretisation of ``E ẋ = A x + B u`` at ``dt``: ``(Ad, Bd)``."""
    N, m = B.shape
    Z = np.zeros((N + m, N + m))
    Z[:N, :N] = np.linalg.solve(E, A)
    Z[:N, N:] = np.linalg.solve(E, B)
    X = sla.expm(Z * dt)
    return X[:N, :N], X[:N, N:]


def sampled_check(A_vertices, E_vertices, B, gains, dt: float, rho_max: float) -> dict:
    """Largest ZOH eigenvalue modulus over all vertex pairs, and the slowest continuous mode.

    ``gains[i][k]`` is F_ik (n×2n). Returns a JSON-ready dict (``passes`` is the verdict).
    """
    B = np.asarray(B, float)
    worst, worst_pair = -1.0, None
    worst_re, worst_re_pair = -np.inf, None
    n = B.shape[1]
    static = 0.0
    for i, A in enumerate(A_vertices):
        A = np.asarray(A, float)
        for k, E in enumerate(E_vertices):
            E = np.asarray(E, float)
            F = np.asarray(gains[i][k], float)
            Ad, Bd = zoh(A, B, E, dt)
            rho = float(np.max(np.abs(np.linalg.eigvals(Ad - Bd @ F))))
            if rho > worst:
                worst, worst_pair = rho, [i, k]
            re = float(np.max(np.linalg.eigvals(np.linalg.solve(E, A - B @ F)).real))
            # steady state of E ė = (A − BF) e + B w: how far a constant unit torque pushes the angles
            static = max(static, float(np.linalg.norm(np.linalg.solve(A - B @ F, B)[:n], 2)))
            if re > worst_re:
                worst_re, worst_re_pair = re, [i, k]
    return {
        "dt": dt,
        "method": "zero-order hold, exact discretisation of each frozen vertex loop E_k^-1(A_i - B F_ik)",
        "worst_modulus": worst,
        "worst_pair": worst_pair,
        "rho_max": rho_max,
        "passes": bool(worst <= rho_max),
        "worst_continuous_real_part": worst_re,
        "worst_continuous_pair": worst_re_pair,
        "static_disturbance_gain": static,
        "static_disturbance_gain_meaning": "max over vertex pairs of ||angle error|| per N m of constant "
                                           "torque disturbance (the PD baseline [1000 I, 30 I] has 1.0e-3)",
    }
