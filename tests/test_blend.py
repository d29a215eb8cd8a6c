"""lmi.blend: the bound of the sampled blend and the S-procedure tolerance of the loop certificate's P.

Properties only: the rigorous bounds are compared with the quantities they bound, computed directly (the
frozen loop of the interpolated plant discretised exactly, finite differences, random perturbations).
"""
from __future__ import annotations

import copy
import json

import numpy as np
import pytest

from lmi import blend as bl
from lmi.implemented import loop_gains
from lmi.loop_certificate import certified_loops
from tsfuzzy.errors import DesignError, ModelError


@pytest.fixture(scope="module")
def shipped(two_link_model, two_link_build):
    model = json.loads((two_link_model / "model.json").read_text())
    design = two_link_build[0]
    s = bl.structure(model)
    cert, chain = bl.check_design(design)
    return model, design, s, cert, chain


@pytest.fixture(scope="module")
def record(shipped):
    model, design = shipped[:2]
    return bl.blend_bound(model, design)


def _block_norms(X, n):
    return bl._blocks(X, n) / (1.0 + bl.PAD)


def _hull_points(s, design, chain, z, split):
    """f(z) and its multilinear interpolant over the sub-box of the grid ``split`` holding z."""
    box = s.box
    split = np.asarray(split)
    width = (box[:, 1] - box[:, 0]) / split
    cell = np.minimum((z - box[:, 0]) // width, split - 1).astype(int)
    lo = box[:, 0] + cell * width
    sub = np.stack([lo, lo + width], axis=1)
    corners = bl._corners(sub)
    fc = bl.frozen_loops(s, design, chain, corners)
    pA = len(s.A_box)
    w = np.outer(bl.memberships(sub[:pA], z[:pA])[0], bl.memberships(sub[pA:], z[pA:])[0]).ravel()
    return bl.frozen_loops(s, design, chain, z[None])[0], np.einsum("j,jab->ab", w, fc)


def test_frozen_loops_at_the_corners_are_the_certificates_vertex_loops(shipped):
    model, design, s, cert, chain = shipped
    G = loop_gains(design["gains"], design.get("integral_gains"))
    loops, _, _ = certified_loops(design["A_vertices"], design["E_vertices"], design["B"], design["D"], G, chain)
    pA = len(s.A_box)
    zA, zE = bl._corners(s.A_box), bl._corners(s.E_box)
    z = np.array([np.concatenate([a, e]) for a in zA for e in zE])     # pair (i, k) -> i * nE + k
    f = bl.frozen_loops(s, design, chain, z)
    ref = np.array([A for _, A, _ in loops])
    assert np.max(np.abs(f - ref)) <= 1e-9 * np.max(np.abs(ref))
    assert len(z) == len(loops) and z.shape[1] == pA + len(s.E_box)


@pytest.mark.parametrize("split", [None, "E4"])
def test_interpolation_bound_is_above_the_true_distance(shipped, split):
    """At random premise values, every block of f(z) − I f(z) (f discretised exactly at the interpolated
    plant) is within the block majorant, for the shipped box and for sub-boxes."""
    model, design, s, cert, chain = shipped
    p = len(s.names)
    sp = [1] * p if split is None else [1] * len(s.A_box) + [4] * len(s.E_box)
    beta = bl.interpolation_bound(s, design, chain, sp)
    rng = np.random.default_rng(7)
    box = s.box
    worst = 0.0
    for _ in range(150):
        z = box[:, 0] + rng.random(p) * (box[:, 1] - box[:, 0])
        f, If = _hull_points(s, design, chain, z, sp)
        d = _block_norms(f - If, s.n) - _block_norms(1e-13 * (np.abs(f) + np.abs(If)), s.n)  # rounding of the test
        assert np.all(d <= beta), (z, np.max(d - beta))
        worst = max(worst, float(np.max(d / np.where(beta > 0, beta, np.inf))))
    assert worst > 0          # the comparison is not vacuous: the blend differs from the hull


def test_second_derivative_bound_is_above_finite_differences(shipped):
    """The second difference along premise p is an average of ∂²f/∂z_p² over the stencil (Peano kernel),
    so it never exceeds a bound of the sup over a box that holds the stencil."""
    model, design, s, cert, chain = shipped
    box = s.box
    rng = np.random.default_rng(3)
    for trial in range(4):
        c = box[:, 0] + rng.random(len(box)) * (box[:, 1] - box[:, 0])
        r = 0.1 * (box[:, 1] - box[:, 0])
        lo, hi = np.maximum(c - r, box[:, 0]), np.minimum(c + r, box[:, 1])
        bound = bl.second_derivative_bound(s, design, chain, lo, hi)
        z = (lo + hi) / 2
        for p in range(len(box)):
            h = 0.4 * (hi[p] - lo[p])
            e = np.zeros(len(box))
            e[p] = h
            f = bl.frozen_loops(s, design, chain, np.array([z - e, z, z + e]))
            fd = (f[0] - 2 * f[1] + f[2]) / h ** 2
            noise = 1e-12 * np.max(np.abs(f), axis=0) / h ** 2        # rounding of the second difference
            d = _block_norms(fd, s.n) - _block_norms(noise, s.n)
            assert np.all(d <= bound[p]), (trial, p, np.max(d - bound[p]))


def test_within_sample_bound_covers_the_coordinate_change(shipped):
    """The command row of the within-sample bound covers (M(z')⁻¹M(z) − I) times the frozen command row for
    z' one sample of premise motion away from z."""
    model, design, s, cert, chain = shipped
    rates = bl.premise_rates(model, s)["premise_rate"]
    beta = bl.rate_bound(s, design, chain, rates)
    n = s.n
    pA = len(s.A_box)
    rng = np.random.default_rng(5)
    box = s.box
    for _ in range(50):
        z = box[:, 0] + rng.random(len(box)) * (box[:, 1] - box[:, 0])
        step = np.clip(z + rng.choice([-1.0, 1.0], len(box)) * np.array(rates) * chain.dt, box[:, 0], box[:, 1])
        f = bl.frozen_loops(s, design, chain, z[None])[0]
        M, M1 = s.E(z[pA:])[n:, n:], s.E(step[pA:])[n:, n:]
        dev = np.zeros_like(f)
        dev[-n:] = (np.linalg.solve(M1, M) - np.eye(n)) @ f[-n:]
        assert np.all(_block_norms(dev, n) <= beta)


def test_s_procedure_agrees_with_a_direct_check(shipped, record):
    """Below the tolerance, random Δ with ‖Δ‖ ≤ δ at random hull points decrease V by ρ²; above it, the
    S-procedure refuses δ, and in the norm of P (where it is lossless) a rank-one Δ of norm 1.02 δ aligned
    with the worst vertex's top singular vectors breaks the decay."""
    model, design, s, cert, chain = shipped
    P = np.asarray(cert["P_scaled"])
    scale = np.asarray(cert["scale"])
    G = loop_gains(design["gains"], design.get("integral_gains"))
    loops, _, _ = certified_loops(design["A_vertices"], design["E_vertices"], design["B"], design["D"], G, chain)
    hull = np.array([A * scale[None, :] / scale[:, None] for _, A, _ in loops])
    rng = np.random.default_rng(11)
    Lt = np.linalg.cholesky(P).T
    Lti = np.linalg.inv(Lt)
    for key, W in (("scaled", np.eye(len(P))), ("P", P)):
        rho = record["tolerance"][key][0]["rho"]
        delta = record["tolerance"][key][0]["delta"]
        assert delta > 0
        mu, _ = bl.best_mu(P, W, hull, rho, delta)
        assert bl.proves(P, W, hull, rho, delta, mu)
        assert not bl.proves(P, W, hull, rho, 2.0 * delta, bl.best_mu(P, W, hull, rho, 2.0 * delta)[0])
        for _ in range(200):
            w = rng.dirichlet(np.ones(len(hull)) * 0.3)
            A = np.einsum("j,jab->ab", w, hull)
            X = rng.standard_normal(P.shape)
            D = X / np.linalg.norm(X, 2) if key == "scaled" else Lti @ (X / np.linalg.norm(X, 2)) @ Lt
            D *= delta * rng.random()
            S = rho ** 2 * P - (A + D).T @ P @ (A + D)
            assert np.linalg.eigvalsh((S + S.T) / 2)[0] > 0
    # the P norm: a perturbation just above the tolerance that breaks the decay
    rho = record["tolerance"]["P"][0]["rho"]
    delta = record["tolerance"]["P"][0]["delta"]
    norms = [np.linalg.norm(Lt @ A @ Lti, 2) for A in hull]
    j = int(np.argmax(norms))
    U, sv, Vt = np.linalg.svd(Lt @ hull[j] @ Lti)
    D = Lti @ (1.02 * delta * np.outer(U[:, 0], Vt[0])) @ Lt
    S = rho ** 2 * P - (hull[j] + D).T @ P @ (hull[j] + D)
    assert np.linalg.eigvalsh((S + S.T) / 2)[0] < 0


def test_the_record(shipped, record):
    """JSON-serialisable; the verdict is the comparison of bound and tolerance; the sampled distance (a lower
    bound of the interpolation error) stays below the rigorous bound; the shipped design in well under 30 s."""
    json.dumps(record)
    tot, tol = record["delta_total"], record["tolerance"]
    meets = any(tot[k] < t["delta"] for k in tot for t in tol[k])
    if not meets:       # bounds rounded up, tolerances down: a verdict that holds meets them after rounding
        assert not record["holds"] and record["ratio"] >= 1.0
    if record["holds"]:
        assert record["ratio"] < 1.0
    for k in ("scaled", "P"):
        assert record["sampled_distance"][k] <= record["delta_interp"][k]
        assert record["delta_total"][k] >= max(record["delta_interp"][k], record["delta_rate"][k])
        assert tol[k][0]["delta"] <= tol[k][-1]["delta"]          # any decay tolerates more than rho's
    assert record["time"]["total"] < 30.0
    assert record["covers"] and record["assumes"]


def test_argument_checks(shipped):
    model, design = shipped[:2]
    with pytest.raises(DesignError, match="implemented_certificate"):
        bl.blend_bound(model, {k: v for k, v in design.items() if k != "implemented_certificate"})
    with pytest.raises(ValueError, match="split"):
        bl.blend_bound(model, design, split=[1, 1])
    with pytest.raises(ValueError, match="rho"):
        bl.blend_bound(model, design, rhos=[1.5])
    bad = copy.deepcopy(model)
    bad["B"][2][1] = 0.5
    with pytest.raises(ModelError, match="B"):
        bl.structure(bad)
    bad = copy.deepcopy(model)
    bad["A_vertices"][1] = bad["A_vertices"][0]
    with pytest.raises(ModelError, match="vertex"):
        bl.structure(bad)
    with pytest.raises(ValueError, match="nonnegative"):
        bl.majorant_expm(-np.eye(2))


def test_majorant_exponential_is_above_the_exponential():
    """exp of a nonnegative matrix majorises exp of every matrix it majorises entrywise, and the majorant of
    d²/dt² exp(Y + tB + t²C/2) at t = 0 is above the finite difference."""
    from scipy.linalg import expm

    rng = np.random.default_rng(2)
    for _ in range(20):
        X = rng.standard_normal((5, 5)) * rng.random() * 3
        assert np.all(np.abs(expm(X)) <= bl.majorant_expm(np.abs(X)))
        Y, B, C = (rng.standard_normal((3, 3)) * 0.5 for _ in range(3))
        h = 1e-3
        fd = (expm(Y - h * B + h * h * C / 2) - 2 * expm(Y) + expm(Y + h * B + h * h * C / 2)) / h ** 2
        assert np.all(np.abs(fd) <= bl._second_derivative_exp(np.abs(Y), np.abs(B), np.abs(C)) + 1e-5)


@pytest.mark.parametrize("constant", [True, False])
def test_the_scaled_norm_bound_holds_for_any_diagonal_scale(constant):
    """``norm_in`` bounds ‖S⁻¹ΔS‖ and ‖Lᵀ S⁻¹ΔS L⁻ᵀ‖ for every Δ with the block majorant β, whether the
    certificate's scale (powers of two) is constant on each joint block or, as on an arm whose joints differ,
    not."""
    rng = np.random.default_rng(11)
    n, blocks = 2, 5
    N = n * blocks
    for _ in range(50):
        exps = rng.integers(-6, 7, size=blocks if constant else N)
        scale = np.exp2(np.repeat(exps, n) if constant else exps).astype(float)
        D = rng.standard_normal((N, N)) * np.exp2(rng.integers(-3, 4, size=(N, N)))
        beta = bl._blocks(D, n)
        S = np.diag(scale)
        Ds = np.linalg.inv(S) @ D @ S
        R = rng.standard_normal((N, N))
        Lt = np.linalg.cholesky(R @ R.T + N * np.eye(N)).T
        assert np.linalg.norm(Ds, 2) <= bl.norm_in(beta, scale, n)
        assert np.linalg.norm(Lt @ Ds @ np.linalg.inv(Lt), 2) <= bl.norm_in(beta, scale, n, Lt)
