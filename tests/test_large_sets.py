"""Certificates and searches over sets with many frozen loops (three links: 184,320 per delay).

Above :data:`lmi.loop_certificate.ACTIVE_LIMIT` loops the certificate solves its LMIs on a subset grown by
the loops the proof refutes (constraint generation), and proves every loop; above
:data:`lmi.robust_design.SCREEN_LIMIT` the robust search screens vertex pairs; above
:data:`lmi.quantization.LOOP_LIMIT` the rounding bound is computed at the pairs of largest radius. Each is
forced here on the two-link set by lowering its limit, and checked against what the full computation
gives: the Lyapunov matrix of the subset decreases along every loop (recomputed here from the plant
vertices), the quick Cholesky proof agrees with the eigenvalues, the screened search returns gains its
set certificate accepts, the partial rounding bound says it is partial and stays below the full one.
"""
from __future__ import annotations

import numpy as np
import pytest

from lmi.implemented import Chain, closed_loop, loop_matrices


@pytest.fixture(scope="module")
def shipped(two_link_build):
    return two_link_build[0]


def _setup(design, delay):
    from experiment.analysis import own_loop_gains

    ar = {"A": design["A_vertices"], "E_lmi": design["E_vertices"], "B": design["B"], "D": design["D"]}
    loop = design["design_options"]["implemented_loop"]
    sensing = {k: loop[k] for k in ("delay_steps", "velocity", "velocity_filter_hz", "dt")}
    record = {**design["uncertainty"], "sensing": {**design["uncertainty"]["sensing"], "delay_steps": [delay]}}
    return ar, record, sensing, own_loop_gains(design)


def test_stacked_loop_matrices_equal_one_at_a_time(shipped):
    A, E = np.array(shipped["A_vertices"]), np.array(shipped["E_vertices"])
    for chain in (Chain(1e-3, True, 0.4, 1), Chain(1e-3, True, 0.4, 0), Chain(1e-3, False, 0.0, 0)):
        stacked = loop_matrices(A, E[1], shipped["B"], shipped["D"], chain, True)
        for i in range(len(A)):
            one = loop_matrices(A[i], E[1], shipped["B"], shipped["D"], chain, True)
            for X, Y in zip(stacked, one):
                Xi = X[i] if X.ndim == 3 else X
                assert np.allclose(Xi, Y, rtol=1e-13, atol=0.0)


def test_constraint_generation_proves_every_loop_of_the_set(shipped, monkeypatch):
    """With the LMIs limited to 40 loops at once, the delay-0 set certificate of the shipped gains still
    holds, says it was solved on a subset, and its P decreases along every one of the 192 frozen loops."""
    import lmi.loop_certificate as lc
    from lmi.set_certificate import certify_over_set

    monkeypatch.setattr(lc, "ACTIVE_LIMIT", 40)
    ar, record, sensing, G = _setup(shipped, 0)
    c = certify_over_set(ar, record, sensing, G, polytope=False, rho=0.995, keep_p=True)["per_delay"]["0"]
    assert c["holds"] and c["constraint_generation"]["solved_on"] < c["pairs"] == 192
    assert "largest_radius_pairs" in c and len(c["largest_radius_pairs"]) == lc.LARGEST_KEPT
    Si = np.diag(1.0 / np.array(c["scale"]))
    Pw = Si @ np.array(c["P_scaled"]) @ Si
    unc = shipped["uncertainty"]
    plants = [(np.array(shipped["A_vertices"]), np.array(shipped["E_vertices"]))] + [
        (np.array(v["A_vertices"]), np.array(v["E_vertices"])) for v in unc["vertices"]]
    worst = -np.inf
    for A, E in plants:
        for cutoff in c["loop"]["velocity_filter_hz"]:
            chain = Chain.of({"velocity": sensing["velocity"], "velocity_filter_hz": cutoff, "delay_steps": 0},
                             sensing["dt"])
            for i in range(len(A)):
                for k in range(len(E)):
                    Acl = closed_loop(A[i], E[k], shipped["B"], shipped["D"], G[i][k], chain)
                    M = Acl.T @ Pw @ Acl - c["rho"] ** 2 * Pw
                    worst = max(worst, max(np.linalg.eigvalsh((M + M.T) / 2)) / max(np.linalg.eigvalsh(Pw)))
    assert worst < 0, worst


def test_the_quick_proof_and_the_compact_ranking_agree_with_the_eigenvalues(shipped):
    """For a P that proves some loops and refutes others: the Cholesky pass of a chunk implies every
    margin in it is positive, the subset-first proof gives the full proof's verdict, and the compact
    inequalities are negative exactly where the Schur forms are."""
    import lmi.loop_certificate as lc

    ar, record, sensing, G = _setup(shipped, 1)
    chain = Chain.of({**sensing, "delay_steps": 1}, sensing["dt"])
    loops, C, _ = lc.certified_loops(ar["A"], ar["E_lmi"], ar["B"], ar["D"], G, chain)
    scale = lc.balancing(loops[0][1])
    scaled, _ = lc._scaled(loops[:1], C, scale)
    import scipy.linalg as sla

    for rho in (0.999, 0.99):   # a P from one loop: it proves many at 0.999 and fewer at 0.99
        P = sla.solve_discrete_lyapunov((scaled[0][1] / 0.9995).T, np.eye(len(scale)))
        full = lc.margins(P, scale, loops, C, rho, None)
        quick = lc.margins(P, scale, loops, C, rho, None, quick=True)
        assert np.all(full[np.isinf(quick)] > lc.REL_TOL)
        assert np.array_equal(full[~np.isinf(quick)], quick[~np.isinf(quick)])
        assert np.array_equal(lc.violations(P, scale, loops, C, rho, None) <= 0, full <= 0)
        tight = list(range(0, len(loops), 5))
        assert lc.prove(P, scale, loops, C, rho, None, tight=tight)["holds"] == lc.prove(P, scale, loops, C, rho, None)["holds"]


@pytest.mark.slow
def test_a_screened_search_returns_gains_certified_over_every_loop(two_link_model, monkeypatch):
    import json

    import lmi.robust_design as rd
    from lmi.options import parse_design
    from lmi.synthesis import _arrays, premise_set

    monkeypatch.setattr(rd, "SCREEN_LIMIT", 50)
    model = json.loads((two_link_model / "model.json").read_text())
    record = {**model["uncertainty"], "sensing": {**model["uncertainty"]["sensing"], "delay_steps": [0]}}
    opts = parse_design(model["design"], model["scenario"], 2)
    ar, _ = premise_set(model, _arrays(model), opts)
    omega, zeta, beta, rec = rd.choose(ar, record, opts.implemented_sensing(), 0.995, polytope=False,
                                       damping=(0.5,), integral=(1.0,), margin=(0.6,))
    assert rec["set_certificate"]["holds"]
    sc = rec["screen"]
    assert sc["pairs_screened"] < sc["pairs_of_the_set"] == 32 and sc["loops_of_the_set"] > 50


def test_a_partial_rounding_bound_says_so_and_stays_below_the_full_one(shipped, monkeypatch):
    import lmi.quantization as q

    ar, record, sensing, G = _setup(shipped, 1)
    full = q.rounding_bound(ar, record, sensing, G, 65536, polytope=False, horizon=500)
    monkeypatch.setattr(q, "LOOP_LIMIT", 10)
    monkeypatch.setattr(q, "PAIRS_KEPT", 4)
    part = q.rounding_bound(ar, record, sensing, G, 65536, polytope=False, horizon=500)
    assert "NOT a bound over every loop" in part["covers"] and len(part["pairs"]) == 4
    assert "pairs" not in full and "NOT" not in full["covers"]
    assert np.all(np.array(part["e_q"]) <= np.array(full["e_q"]))
    assert np.all(np.array(part["e_q"]) > 0)
