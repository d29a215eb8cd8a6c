"""Independent certificate check of a Theorem 1 solution, with plain numpy (no cvxpy, no solver).

:func:`check` takes the vertex matrices and a solution's numbers (``P1, P3, P4``, the gains ``F_ik``,
α, ζ, C_z, the variant) and proves, for every rule pair, that ``V = e*ᵀ E* P⁻¹ e*`` is a Lyapunov
function and that ``Ω_ik ≺ 0`` holds (``V̇ + 2αV + pᵀp − ζ²wᵀw < 0``; for ``"as_printed"`` the printed
eq. 29), with margin ``REL_TOL`` after an exact diagonal scaling. It returns a JSON-ready dict:
``holds`` (the verdict), the worst margins and pairs, what is and is not proved and, for
``"as_printed"``, what the solution proves for the real disturbance (``hinf_true_channel``). A failed
proof or a singular ``P`` is reported in the dict, never raised.

Why these checks prove Theorem 1, and the numerics: docs/lmi.md, "The independent certificate".
"""
from __future__ import annotations

import numpy as np

REL_TOL = 1e-9  # margin the diagonally scaled matrix must show (its diagonal is of magnitude ~1)
SYM_TOL = 1e-9  # relative asymmetry (and negative eigenvalue) allowed in E* inv(P), Frobenius norms

PROVES_CORRECTED = [
    "E*P^-1 >= 0: V = e^T P1^-1 e is a Lyapunov function of the descriptor error system",
    "for every rule pair, V' + 2 alpha V + |C_z e*|^2 - zeta^2 |w|^2 < 0, so for the blended T-S loop "
    "(any memberships) the tracking error decays with rate alpha and the L2 gain from w to C_z e* is < zeta",
]
PROVES_AS_PRINTED = [
    "E*P^-1 >= 0: V = e^T P1^-1 e is a Lyapunov function of the descriptor error system",
    "the printed eq. 29 holds at every rule pair; its leading principal block gives V' + 2 alpha V < 0 "
    "for w = 0: exponential stability with rate alpha of the blended T-S loop",
]
DOES_NOT_PROVE = [
    "anything outside the modelled domain (the sector bounds and the T-S model are exact only inside it)",
    "the sampled-data loop: the controller runs with zero-order hold at dt; only the frozen vertex loops "
    "are checked for that (see 'sampled'), which is evidence, not a proof, for the time-varying blend",
    "robustness to plant parameters other than the model's, torque saturation, or feedforward errors",
]
NOT_PROVED_AS_PRINTED = [
    "the H-infinity bound for the robot's disturbance: eq. 29 puts D^T under the first block column "
    "(a disturbance entering e' = v + D w), adds a -zeta^2 I row coupled to nothing and a [0 P4 ... -I] "
    "row that matches no output; see hinf_true_channel for what this solution proves for D* = [0; D]",
]


def _lam_max(S: np.ndarray) -> float:
    return float(np.linalg.eigvalsh((S + S.T) / 2)[-1])


def _scaled_lam_max(S: np.ndarray) -> float:
    """λ_max of S·diag(d)·S with d powers of two normalising the diagonal (exact congruence)."""
    S = (S + S.T) / 2
    dg = np.abs(np.diag(S))
    d = np.exp2(-np.round(np.log2(np.sqrt(np.where(dg > 0, dg, 1.0)))))
    return float(np.linalg.eigvalsh(S * d[:, None] * d[None, :])[-1])


def _omega_parts(A, E, B, D, F, Pinv, EP, Cz, alpha):
    """(Q, R) with Ω = [[Q, R], [Rᵀ, −ζ²I]]."""
    N, n = B.shape
    Astar = np.block([[np.zeros((N, N)), np.eye(N)], [A - B @ F, -E]])
    Dstar = np.vstack([np.zeros((N, n)), D])
    Q = Astar.T @ Pinv + Pinv.T @ Astar + alpha * (EP + EP.T) + Cz.T @ Cz
    R = Pinv.T @ Dstar
    return (Q + Q.T) / 2, R


def _zeta_min(Q, R) -> float | None:
    """Smallest ζ with [[Q, R], [Rᵀ, −ζ²I]] ≺ 0, or None when Q is not negative definite."""
    if _lam_max(Q) >= 0:
        return None
    S = R.T @ np.linalg.solve(-Q, R)
    return float(np.sqrt(max(_lam_max(S), 0.0)))


def _xi_phi_pi(A, E, B, P1, P3, P4, M, alpha):
    """The blocks Ξ, Φ, Π shared by both LMIs, typed here again on purpose (not imported from
    :mod:`lmi.theorem1`: the certificate must not reuse the code it checks)."""
    Xi = -P3 - P3.T + 2 * alpha * P1
    Phi = A @ P1 - B @ M + E @ P3 + P4.T
    Pi = -E @ P4 - (E @ P4).T
    return Xi, Phi, Pi


def _printed(A, E, B, D, P1, P3, P4, M, alpha, zeta):
    N, n = B.shape
    Xi, Phi, Pi = _xi_phi_pi(A, E, B, P1, P3, P4, M, alpha)
    z = np.zeros
    g = zeta ** 2 * np.eye(n)
    return np.block([
        [Xi, Phi.T, D, z((N, n)), P1, z((N, N))],
        [Phi, Pi, z((N, n)), z((N, n)), z((N, N)), P4.T],
        [D.T, z((n, N)), -g, z((n, n)), z((n, N)), z((n, N))],
        [z((n, N)), z((n, N)), z((n, n)), -g, z((n, N)), z((n, N))],
        [P1, z((N, N)), z((N, n)), z((N, n)), -np.eye(N), z((N, N))],
        [z((N, N)), P4, z((N, n)), z((N, n)), z((N, N)), -np.eye(N)]])


def _congruenced(A, E, B, D, P1, P3, P4, M, alpha, zeta, Cz):
    N, n = B.shape
    p = Cz.shape[0]
    Cz1, Cz2 = Cz[:, :N], Cz[:, N:]
    Xi, Phi, Pi = _xi_phi_pi(A, E, B, P1, P3, P4, M, alpha)
    Z1, Z2 = Cz1 @ P1 - Cz2 @ P3, Cz2 @ P4
    return np.block([[Xi, Phi.T, np.zeros((N, n)), Z1.T],
                     [Phi, Pi, D, Z2.T],
                     [np.zeros((n, N)), D.T, -zeta ** 2 * np.eye(n), np.zeros((n, p))],
                     [Z1, Z2, np.zeros((p, n)), -np.eye(p)]])


def _T(X: np.ndarray) -> np.ndarray:
    return np.swapaxes(X, -1, -2)


def _lam_max_stack(S: np.ndarray) -> np.ndarray:
    return np.linalg.eigvalsh((S + _T(S)) / 2)[..., -1]


def _scaled_lam_max_stack(S: np.ndarray) -> np.ndarray:
    """:func:`_scaled_lam_max` of each matrix of a stack."""
    S = (S + _T(S)) / 2
    dg = np.abs(np.diagonal(S, axis1=-2, axis2=-1))
    d = np.exp2(-np.round(np.log2(np.sqrt(np.where(dg > 0, dg, 1.0)))))
    return np.linalg.eigvalsh(S * d[..., :, None] * d[..., None, :])[..., -1]


def _corrected_stack(A, Es, B, D, Fs, P1, P3, P4, Pinv, EP, Cz, alpha, zeta):
    """One A corner against a stack of E vertices and gains (the corrected variant), vectorised:
    per pair the scaled λ_max of Ω, its unscaled λ_max, the least ζ of the true channel (NaN: Q is not
    negative definite) and λ_max of the congruenced LMI. The same matrices as the per-pair helpers
    above, assembled by slicing instead of np.block."""
    K = len(Es)
    N, n = B.shape
    p = Cz.shape[0]
    Astar = np.zeros((K, 2 * N, 2 * N))
    Astar[:, :N, N:] = np.eye(N)
    Astar[:, N:, :N] = A[None] - B[None] @ Fs
    Astar[:, N:, N:] = -Es
    Dstar = np.vstack([np.zeros((N, n)), D])
    Q = _T(Astar) @ Pinv + Pinv.T[None] @ Astar + (alpha * (EP + EP.T) + Cz.T @ Cz)[None]
    Q = (Q + _T(Q)) / 2
    R = Pinv.T @ Dstar
    qmax = _lam_max_stack(Q)
    zt = np.full(K, np.nan)
    neg = qmax < 0
    if np.any(neg):
        Sz = R.T[None] @ np.linalg.solve(-Q[neg], np.broadcast_to(R, (int(neg.sum()),) + R.shape))
        zt[neg] = np.sqrt(np.maximum(_lam_max_stack(Sz), 0.0))
    Om = np.zeros((K, 2 * N + n, 2 * N + n))
    Om[:, :2 * N, :2 * N] = Q
    Om[:, :2 * N, 2 * N:] = R
    Om[:, 2 * N:, :2 * N] = R.T
    Om[:, 2 * N:, 2 * N:] = -zeta ** 2 * np.eye(n)
    M = Fs @ P1
    Cz1, Cz2 = Cz[:, :N], Cz[:, N:]
    Xi = -P3 - P3.T + 2 * alpha * P1
    Phi = A[None] @ P1 - B[None] @ M + Es @ P3 + P4.T[None]
    EP4 = Es @ P4
    Pi = -EP4 - _T(EP4)
    Z1, Z2 = Cz1 @ P1 - Cz2 @ P3, Cz2 @ P4
    a, b, c = N, 2 * N, 2 * N + n
    L = np.zeros((K, c + p, c + p))
    L[:, :a, :a] = Xi
    L[:, :a, a:b] = _T(Phi)
    L[:, :a, c:] = Z1.T
    L[:, a:b, :a] = Phi
    L[:, a:b, a:b] = Pi
    L[:, a:b, b:c] = D
    L[:, a:b, c:] = Z2.T
    L[:, b:c, a:b] = D.T
    L[:, b:c, b:c] = -zeta ** 2 * np.eye(n)
    L[:, c:, :a] = Z1
    L[:, c:, a:b] = Z2
    L[:, c:, c:] = -np.eye(p)
    return _scaled_lam_max_stack(Om), _lam_max_stack(Om), zt, _lam_max_stack(L)


def check(A_vertices, E_vertices, B, D, gains, P1, P3, P4, alpha: float, zeta: float,
          Cz: np.ndarray, variant: str = "corrected") -> dict:
    """Check a solution; returns a JSON-ready dict whose ``holds`` is the verdict."""
    B, D = np.asarray(B, float), np.asarray(D, float)
    P1, P3, P4 = (np.asarray(X, float) for X in (P1, P3, P4))
    Cz = np.asarray(Cz, float)
    N, n = B.shape
    P = np.block([[P1, np.zeros((N, N))], [-P3, P4]])
    Estar = np.diag([1.0] * N + [0.0] * N)
    out: dict = {"variant": variant}
    try:
        # Independent part: the plain inverse of the rebuilt P, no structure assumed.
        Pinv_direct = np.linalg.inv(P)
        # For the margins: the structured inverse (better conditioned, E*P⁻¹ exactly symmetric).
        P1inv = np.linalg.inv((P1 + P1.T) / 2)
        P1inv = (P1inv + P1inv.T) / 2
        P4inv = np.linalg.inv(P4)
        Pinv = np.block([[P1inv, np.zeros((N, N))], [P4inv @ P3 @ P1inv, P4inv]])
        cond = float(np.linalg.cond(P))
    except np.linalg.LinAlgError:
        out.update(holds=False, reason="P = [P1 0; -P3 P4] is singular")
        return out
    if not (np.all(np.isfinite(Pinv_direct)) and np.all(np.isfinite(Pinv))):
        out.update(holds=False, reason="P = [P1 0; -P3 P4] is numerically singular (non-finite inverse)")
        return out
    # 1. E* P⁻¹ symmetric and PSD, judged on the direct inverse (this can fail: a P whose inverse does
    #    not have the structure above, or one too ill-conditioned to invert, is refused here).
    EPd = Estar @ Pinv_direct
    ep_norm = max(float(np.linalg.norm(EPd)), 1e-300)
    asym = float(np.linalg.norm(EPd - EPd.T) / ep_norm)
    EPd_sym = (EPd + EPd.T) / 2
    psd_min = float(np.linalg.eigvalsh(EPd_sym)[0])
    ep_min = float(np.linalg.eigvalsh(EPd_sym[:N, :N])[0])  # V = eᵀ (E*P⁻¹)₁₁ e must be positive definite
    p1_min = float(np.linalg.eigvalsh((P1 + P1.T) / 2)[0])
    inv_gap = float(np.linalg.norm(Pinv - Pinv_direct) / max(np.linalg.norm(Pinv_direct), 1e-300))
    lyap_ok = bool(p1_min > 0 and ep_min > 0 and asym <= SYM_TOL and psd_min >= -SYM_TOL * ep_norm
                   and np.isfinite(cond))
    EP = Estar @ Pinv  # the multiplier used for the margins below
    out["lyapunov"] = {"P1_min_eig": p1_min, "EP_min_eig": ep_min, "EP_psd_min_eig": psd_min,
                       "EP_asymmetry": asym, "sym_tol": SYM_TOL,
                       "check": "E* inv(P) with inv(P) the plain numpy inverse of P: relative asymmetry "
                                "||EP - EP^T||_F / ||EP||_F <= sym_tol, eigenvalues of its symmetric part "
                                ">= -sym_tol ||EP||_F, and its leading N x N block positive definite",
                       "structured_inverse_rel_gap": inv_gap,
                       "P_condition": cond, "holds": lyap_ok}

    worst = {"scaled": -np.inf, "max_eig": -np.inf, "pair": None}
    worst_lmi, worst_lmi_pair = -np.inf, None
    zeta_true = 0.0
    true_ok = True
    all_ok = True
    Es = np.asarray(E_vertices, float)
    for i, A in enumerate(A_vertices if variant == "corrected" else []):
        A = np.asarray(A, float)
        Fs = np.asarray(gains[i], float)
        scaled, lam, zt, lam_L = _corrected_stack(A, Es, B, D, Fs, P1, P3, P4, Pinv, EP, Cz, alpha, zeta)
        if zeta_true is not None:
            zeta_true = None if np.any(np.isnan(zt)) else max(zeta_true, float(np.max(zt)))
        true_ok &= bool(np.all(scaled < -REL_TOL))
        all_ok &= bool(np.all(scaled < -REL_TOL))
        k = int(np.argmax(scaled))
        if scaled[k] > worst["scaled"]:
            worst = {"scaled": float(scaled[k]), "max_eig": float(lam[k]), "pair": [i, k]}
        k = int(np.argmax(lam_L))
        if lam_L[k] > worst_lmi:
            worst_lmi, worst_lmi_pair = float(lam_L[k]), [i, k]
    for i, A in enumerate(A_vertices if variant != "corrected" else []):
        A = np.asarray(A, float)
        for k, E in enumerate(E_vertices):
            E = np.asarray(E, float)
            F = np.asarray(gains[i][k], float)
            Q, R = _omega_parts(A, E, B, D, F, Pinv, EP, Cz, alpha)
            zt = _zeta_min(Q, R)
            zeta_true = None if (zt is None or zeta_true is None) else max(zeta_true, zt)
            Omega = np.block([[Q, R], [R.T, -zeta ** 2 * np.eye(n)]])
            true_ok &= _scaled_lam_max(Omega) < -REL_TOL
            M = F @ P1
            if variant == "corrected":
                S = Omega
                L = _congruenced(A, E, B, D, P1, P3, P4, M, alpha, zeta, Cz)
            else:
                # The inequality the printed Theorem claims (stability part), un-congruenced:
                Qs, _ = _omega_parts(A, E, B, D, F, Pinv, EP, np.zeros((0, 2 * N)), alpha)
                S = Qs
                L = _printed(A, E, B, D, P1, P3, P4, M, alpha, zeta)
            lam = _lam_max(S)
            scaled = _scaled_lam_max(S)
            ok = scaled < -REL_TOL
            lam_L = _lam_max(L)
            if variant != "corrected":
                ok &= _scaled_lam_max(L) < -REL_TOL
            all_ok &= bool(ok)
            if scaled > worst["scaled"]:
                worst = {"scaled": scaled, "max_eig": lam, "pair": [i, k]}
            if lam_L > worst_lmi:
                worst_lmi, worst_lmi_pair = lam_L, [i, k]

    out["inequality"] = ("un-congruenced eq. 36 with the H-infinity terms (Omega_ik < 0)"
                         if variant == "corrected" else
                         "printed eq. 29 (Psi_iik < 0) and its un-congruenced stability part "
                         "(A*^T P^-1 + P^-T A* + 2 alpha E* P^-1 < 0)")
    out["rule_pairs"] = len(A_vertices) * len(E_vertices)
    out["worst_margin"] = -worst["scaled"]  # > REL_TOL means proven; from the scaled matrix
    out["worst_pair"] = worst["pair"]
    out["worst_max_eig_unscaled"] = worst["max_eig"]
    out["lmi_worst_max_eig"] = worst_lmi
    out["lmi_worst_pair"] = worst_lmi_pair
    out["rel_tol"] = REL_TOL
    out["alpha"] = alpha
    out["zeta"] = zeta
    out["zeta_proven_true_channel"] = zeta_true
    out["holds"] = bool(lyap_ok and all_ok)
    if variant == "corrected":
        out["proves"] = PROVES_CORRECTED if out["holds"] else []
        out["does_not_prove"] = DOES_NOT_PROVE
    else:
        out["hinf_true_channel"] = {
            "holds_at_zeta": bool(true_ok),
            "smallest_zeta": zeta_true,
            "meaning": "the corrected inequality Omega_ik < 0 evaluated with this P, F: "
                       "the L2 gain from the robot's torque disturbance to C_z e* that this solution proves "
                       "(null: it proves none)",
        }
        proves = list(PROVES_AS_PRINTED) if out["holds"] else []
        if out["holds"] and true_ok:
            proves.append("with the same P and F, the corrected inequality also holds at this zeta: "
                          "an L2 gain < zeta from the real disturbance")
        out["proves"] = proves
        out["does_not_prove"] = DOES_NOT_PROVE + ([] if true_ok else NOT_PROVED_AS_PRINTED)
    return out
