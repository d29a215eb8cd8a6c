"""The implemented-loop certificate (lmi.loop_certificate): its inequalities, its proof and its verdicts."""
from __future__ import annotations

import numpy as np
import pytest

from lmi.implemented import Chain
from lmi.loop_certificate import ANGLE_SCALE, certified_loops, certify, inertia_scheduled, prove, solve_common_lyapunov
from lmi.sampled import hinf_sweep

from tests.helpers import run_cli

REALISTIC = {"velocity": "difference", "velocity_filter_hz": 200.0, "delay_steps": 1}
DT = 1e-3


def test_bounded_real_inequality_gives_the_l2_gain():
    """One stable loop: the least γ of the inequality equals the frequency sweep's peak (to 1 %)."""
    rng = np.random.default_rng(3)
    A = rng.normal(size=(4, 4))
    A *= 0.9 / np.max(np.abs(np.linalg.eigvals(A)))
    Gw = rng.normal(size=(4, 2))
    C = rng.normal(size=(2, 4))
    P, g, status = solve_common_lyapunov([([0, 0], A, Gw)], C, np.ones(4), 0.999)
    assert P is not None, status
    peak = hinf_sweep(A, Gw, C)[0]
    assert peak <= g * (1 + 1e-6)
    assert g <= 1.01 * peak


@pytest.fixture(scope="module")
def scheduled(two_link_build):
    design = two_link_build[0]
    gains = inertia_scheduled(design["A_vertices"], design["E_vertices"], 60.0, 0.8, cancel_matched=False)
    chain = Chain.of(REALISTIC, DT)
    return design, gains, chain, certify(design["A_vertices"], design["E_vertices"], design["B"], design["D"],
                                         gains, chain)


def test_scheduled_pd_is_certified_and_the_bound_contains_every_vertex(scheduled):
    """The certificate holds, and what it implies is checked independently at every frozen vertex loop:
    spectral radius below ρ and the ℓ2 gain (frequency sweep) below γ."""
    design, gains, chain, cert = scheduled
    assert cert["holds"], cert.get("reason")
    assert cert["loop"]["delay_steps"] == 1 and cert["loop"]["velocity"] == "difference"
    assert abs(cert["loop"]["velocity_filter_hz"] - 200.0) < 1e-9
    loops, C, _ = certified_loops(design["A_vertices"], design["E_vertices"], design["B"], design["D"], gains, chain)
    assert len(loops) == cert["pairs"] == len(design["A_vertices"]) * len(design["E_vertices"])
    for _, Acl, Gw in loops:
        assert np.max(np.abs(np.linalg.eigvals(Acl))) < cert["rho"]
        assert hinf_sweep(Acl, Gw, C / ANGLE_SCALE)[0] <= cert["gamma"]


def test_a_clarabel_without_faer_solves_with_its_default(scheduled, monkeypatch):
    """The certificate asks Clarabel for faer's LDLᵀ; a build that refuses that setting falls back to its
    default solver, with the same verdict and γ (P is the solver's here: these gains' centre is not
    reached in 200 Newton steps, so its last digits follow the solver)."""
    import lmi.loop_certificate as lc

    design, gains, chain, cert = scheduled
    monkeypatch.setattr(lc, "CLARABEL_SETTINGS", {"direct_solve_method": "no_such_solver"})
    again = certify(design["A_vertices"], design["E_vertices"], design["B"], design["D"], gains, chain)
    assert again["holds"] and again["gamma"] == cert["gamma"]


def test_effort_weight_bounds_the_torque_too(scheduled):
    """With W > 0 the performance output is [e_q; W u], u = −F_ik H ξ the command computed at the sample:
    the certificate's γ contains the swept ℓ2 gain of that output at every frozen vertex loop (computed
    here from the loop matrices, not from the certificate's rows), and it is no smaller than without W."""
    from lmi.implemented import loop_matrices

    design, gains, chain, cert = scheduled
    W = 1e-3
    cw = certify(design["A_vertices"], design["E_vertices"], design["B"], design["D"], gains, chain,
                 cert["rho"], effort_weight=W)
    assert cw["holds"], cw.get("reason")
    assert cw["loop"]["effort_weight"] == W and "W u" in cw["performance_output"]
    assert cw["gamma"] >= cert["gamma"]
    n = int(design["n"])
    G = np.asarray(gains, float)
    for i, A in enumerate(design["A_vertices"]):
        for k, E in enumerate(design["E_vertices"]):
            Acal, Bcal, Gw, H = loop_matrices(A, E, design["B"], design["D"], chain)
            F = G if G.ndim == 2 else G[i][k]
            Cq = np.zeros((n, Acal.shape[0]))
            Cq[:, :n] = np.eye(n)
            out = np.vstack([Cq, -W * (F @ H)])
            assert hinf_sweep(Acal - Bcal @ F @ H, Gw, out)[0] <= cw["gamma"]


def test_the_proof_is_not_vacuous(scheduled):
    """The same P fails the numpy proof with γ far below the sweep's peak, or with a much faster decay."""
    design, gains, chain, cert = scheduled
    loops, C, _ = certified_loops(design["A_vertices"], design["E_vertices"], design["B"], design["D"], gains, chain)
    P, s = np.array(cert["P_scaled"]), np.array(cert["scale"])
    assert prove(P, s, loops, C, cert["rho"], cert["gamma"] * ANGLE_SCALE)["holds"]
    peak = max(hinf_sweep(Acl, Gw, C)[0] for _, Acl, Gw in loops)
    assert not prove(P, s, loops, C, cert["rho"], 0.5 * peak)["holds"]
    assert not prove(P, s, loops, C, 0.5, cert["gamma"] * ANGLE_SCALE)["holds"]


def test_a_radius_above_rho_rules_the_certificate_out(two_link_build):
    """PD 1000/30 with one period of delay and the filtered difference: a frozen vertex loop grows, so no
    common Lyapunov matrix exists and none is claimed."""
    design = two_link_build[0]
    F = np.hstack([1000.0 * np.eye(2), 30.0 * np.eye(2)])
    cert = certify(design["A_vertices"], design["E_vertices"], design["B"], design["D"], F, Chain.of(REALISTIC, DT))
    assert not cert["holds"] and cert["why"] == "radius" and cert["gamma"] is None
    assert cert["worst_radius"] >= cert["rho"]


def test_the_shipped_design_is_certified_for_its_preset(two_link_build):
    """The lmi stage certified the shipped gains for the loop of the preset `realistic` (and refuses a
    design whose loop it cannot certify, exit 3): design.json says which loop, and the proof holds again
    here from design.json's numbers alone."""
    design = two_link_build[0]
    cert = design["implemented_certificate"]
    assert cert["holds"] and cert["gamma"] > 0
    impl = design["certified_loop"]["implemented"]
    assert impl["preset"] == "realistic" and impl["delay_steps"] == 1 and impl["velocity"] == "difference"
    assert abs(impl["velocity_filter_hz"] - 200.0) < 1e-9 and impl["dt"] == DT
    from experiment.analysis import own_loop_gains

    loops, C, coords = certified_loops(design["A_vertices"], design["E_vertices"], design["B"], design["D"],
                                       own_loop_gains(design), Chain.of(REALISTIC, DT))
    assert coords == cert["coordinates"]
    again = prove(np.array(cert["P_scaled"]), np.array(cert["scale"]), loops, C, cert["rho"],
                  cert["gamma"] * ANGLE_SCALE)
    assert again["holds"]


def test_command_line_exit_codes(two_link_build):
    path = str(two_link_build[1])
    r = run_cli("-m", "lmi.loop_certificate", path, "--preset", "realistic", "--pd", "1000,30")
    assert r.returncode == 3, r.stdout + r.stderr
    assert "no certificate" in r.stdout
    r = run_cli("-m", "lmi.loop_certificate", path, "--preset", "nope")
    assert r.returncode == 2 and "--preset" in r.stderr
    r = run_cli("-m", "lmi.loop_certificate", path, "--preset", "realistic", "--pd", "1000")
    assert r.returncode == 2 and "--pd" in r.stderr
    r = run_cli("-m", "lmi.loop_certificate", path, "--preset", "realistic", "--rho", "1.5")
    assert r.returncode == 2 and "--rho" in r.stderr
