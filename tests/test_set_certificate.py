"""The implemented-loop certificate over the set of ``[uncertainty]`` (lmi.set_certificate).

Properties, checked with loops rebuilt here from model.json's plant vertices (not the certificate's
own): a certified delay's Lyapunov matrix decreases along every frozen loop of every plant and filter
end, and also at filter cutoffs inside the range (the pole enters affinely); a refused set names a loop
whose spectral radius, computed independently, is at least ρ; design.json records the set it covers.
"""
from __future__ import annotations

import json

import numpy as np
import pytest

from lmi.implemented import Chain, closed_loop


@pytest.fixture(scope="module")
def shipped(two_link_build):
    return two_link_build[0]


def _plants(design):
    unc = design["uncertainty"]
    return ([(np.array(design["A_vertices"]), np.array(design["E_vertices"]))]
            + [(np.array(v["A_vertices"]), np.array(v["E_vertices"])) for v in unc["vertices"]])


def _chain(design, delay, cutoff):
    s = design["design_options"]["implemented_loop"]
    return Chain.of({"velocity": s["velocity"], "velocity_filter_hz": cutoff, "delay_steps": delay}, s["dt"])


def test_design_json_records_the_set_and_what_it_covers(shipped):
    st = shipped["set_certificate"]
    assert st["set"]["parameters"] == {"m2": [0.8, 1.3], "I2": [0.8, 1.3]}
    assert st["plants"] == [{}, {"m2": 0.8, "I2": 0.8}, {"m2": 1.3, "I2": 1.3}]
    assert set(st["per_delay"]) == {"0", "1"} and st["covers"] and st["does_not_cover"]
    for c in st["per_delay"].values():
        assert c["pairs"] == 3 * 2 * 16 * 2  # plants x filter ends x A rules x E rules


def _loop_gains(design):
    from experiment.analysis import own_loop_gains   # the gains the design's loop runs, integral ones included

    return own_loop_gains(design)


def test_the_shipped_design_is_certified_over_the_whole_set(shipped):
    """The shipped design (method = "robust") holds over the set at both delays, with its integral gains."""
    st = shipped["set_certificate"]
    assert st["holds"] and all(c["holds"] for c in st["per_delay"].values())
    assert "integral_gains" in shipped and "z_k" in st["per_delay"]["1"]["coordinates"]


def test_gains_searched_on_the_nominal_preset_are_refused_at_delay_1_by_a_loop_that_really_is_unstable(shipped):
    """The gains 0.6 shipped (an inertia-scheduled PD searched on the nominal preset) are not certified over
    the set: at 0.8x payload a frozen loop's spectral radius is at least rho, which this test recomputes
    from the plant vertex."""
    from lmi.loop_certificate import inertia_scheduled
    from lmi.set_certificate import certify_over_set

    old = inertia_scheduled(shipped["A_vertices"], shipped["E_vertices"], [220.0, 300.0], [0.552632, 0.55])
    ar = {"A": shipped["A_vertices"], "E_lmi": shipped["E_vertices"], "B": shipped["B"], "D": shipped["D"]}
    loop = shipped["design_options"]["implemented_loop"]
    sensing = {k: loop[k] for k in ("delay_steps", "velocity", "velocity_filter_hz", "dt")}
    record = {**shipped["uncertainty"], "sensing": {**shipped["uncertainty"]["sensing"], "delay_steps": [1]}}
    st = certify_over_set(ar, record, sensing, old, polytope=False, rho=0.995, centre=False)
    c = st["per_delay"]["1"]
    assert not st["holds"] and not c["holds"] and c["why"] == "radius"
    i, k, v, ch = c["worst_radius_pair"]
    A, E = _plants(shipped)[v]
    F = old[i][k]
    cutoff = c["loop"]["velocity_filter_hz"][ch]
    Acl = closed_loop(A[i], E[k], shipped["B"], shipped["D"], F, _chain(shipped, 1, cutoff))
    radius = max(abs(np.linalg.eigvals(Acl)))
    assert radius >= c["rho"] and radius == pytest.approx(c["worst_radius"], rel=1e-9)
    assert st["plants"][v] == {"m2": 0.8, "I2": 0.8}


def _set_problem(design, delays):
    """``(arrays, sensing, record)`` of ``certify_over_set`` for the design's set with these delays."""
    ar = {"A": design["A_vertices"], "E_lmi": design["E_vertices"], "B": design["B"], "D": design["D"]}
    loop = design["design_options"]["implemented_loop"]
    sensing = {k: loop[k] for k in ("delay_steps", "velocity", "velocity_filter_hz", "dt")}
    return ar, sensing, {**design["uncertainty"], "sensing": {**design["uncertainty"]["sensing"], "delay_steps": delays}}


def _release_06_gains(design):
    """The gains 0.6 shipped (an inertia-scheduled PD searched on the nominal preset): refused over the set."""
    from lmi.loop_certificate import inertia_scheduled

    return inertia_scheduled(design["A_vertices"], design["E_vertices"], [220.0, 300.0], [0.552632, 0.55])


def _untimed(record) -> str:
    """The record as JSON (key order kept) without its run times."""
    def strip(x):
        if isinstance(x, dict):
            return {k: strip(v) for k, v in x.items() if k != "time"}
        return [strip(v) for v in x] if isinstance(x, list) else x
    return json.dumps(strip(record))


def test_a_search_gets_the_verdict_from_the_longest_delay_first(shipped):
    """``verdict_only`` certifies the longest delay first and stops at its refusal: the same verdict and the
    same record of that delay as the full certificate of that delay alone, and no other delay computed."""
    from lmi.set_certificate import certify_over_set

    ar, sensing, both = _set_problem(shipped, [0, 1])
    one = _set_problem(shipped, [1])[2]
    old = _release_06_gains(shipped)
    quick = certify_over_set(ar, both, sensing, old, polytope=False, rho=0.995, centre=False, verdict_only=True)
    full = certify_over_set(ar, one, sensing, old, polytope=False, rho=0.995, centre=False)
    assert list(quick["per_delay"]) == ["1"] and not quick["holds"] and quick["reason"] == full["reason"]
    assert _untimed(quick["per_delay"]["1"]) == _untimed(full["per_delay"]["1"])


@pytest.mark.slow
@pytest.mark.parametrize("verdict_only", [True, False])
def test_the_delays_side_by_side_give_what_they_give_one_after_the_other(shipped, verdict_only):
    """``workers = 2`` runs each delay in its own process: the record is the one of ``workers = 1`` (times
    aside, key order included), also when the search stops at the first refusal."""
    from lmi.set_certificate import certify_over_set

    ar, sensing, record = _set_problem(shipped, [0, 1])
    one, two = (certify_over_set(ar, record, sensing, _release_06_gains(shipped), polytope=False, rho=0.995,
                                 centre=False, verdict_only=verdict_only, workers=w) for w in (1, 2))
    assert _untimed(one) == _untimed(two) and not two["holds"]
    assert list(two["per_delay"]) == (["1"] if verdict_only else ["0", "1"])


@pytest.mark.slow
def test_when_every_delay_holds_the_quick_verdict_is_the_whole_certificate(shipped):
    """The search's certificate (``verdict_only``, the delays side by side) of the shipped gains is design.json's
    ``set_certificate``, every delay with its γ, in the set's order (times and label aside)."""
    from lmi.set_certificate import certify_over_set

    ar, sensing, record = _set_problem(shipped, shipped["uncertainty"]["sensing"]["delay_steps"])
    got = certify_over_set(ar, record, sensing, _loop_gains(shipped), polytope=False, rho=0.995, centre=False,
                           label=shipped["set_certificate"]["per_delay"]["0"]["label"], verdict_only=True, workers=2)
    assert got["holds"] and list(got["per_delay"]) == ["0", "1"]
    assert _untimed(got) == _untimed(shipped["set_certificate"])


@pytest.mark.slow
def test_a_certified_delay_decreases_along_every_loop_of_the_set(shipped):
    """Delay 0 is certified for the shipped gains with their integral action (design.json says so, without
    P); the centred certificate's P (in the balanced coordinates) gives A'PA - rho^2 P < 0 for every plant,
    vertex pair and filter end, and for cutoffs between the ends."""
    from lmi.set_certificate import certify_over_set

    rec = shipped["set_certificate"]["per_delay"]["0"]
    assert rec["holds"] and "P_scaled" not in rec and rec["gamma"] == float(f"{rec['gamma']:.2g}")
    ar = {"A": shipped["A_vertices"], "E_lmi": shipped["E_vertices"], "B": shipped["B"], "D": shipped["D"]}
    loop = shipped["design_options"]["implemented_loop"]
    sensing = {k: loop[k] for k in ("delay_steps", "velocity", "velocity_filter_hz", "dt")}
    record = {**shipped["uncertainty"], "sensing": {**shipped["uncertainty"]["sensing"], "delay_steps": [0]}}
    c = certify_over_set(ar, record, sensing, _loop_gains(shipped), polytope=False, rho=0.995,
                         keep_p=True)["per_delay"]["0"]
    assert c["holds"] and "P_scaled" in c   # the centre, or the solver's P where the centring stops
    P = np.array(c["P_scaled"])
    Si = np.diag(1.0 / np.array(c["scale"]))
    Pw = Si @ P @ Si  # in the loop's own coordinates: the certificate's are xi = diag(scale) xi~
    rho = c["rho"]
    lo, hi = c["loop"]["velocity_filter_hz"]
    G = _loop_gains(shipped)
    worst = -np.inf
    for A, E in _plants(shipped):
        for cutoff in (lo, hi, 0.5 * (lo + hi), lo + 0.1 * (hi - lo)):
            chain = _chain(shipped, 0, cutoff)
            for i in range(len(A)):
                for k in range(len(E)):
                    Acl = closed_loop(A[i], E[k], shipped["B"], shipped["D"], G[i][k], chain)
                    M = Acl.T @ Pw @ Acl - rho ** 2 * Pw
                    worst = max(worst, max(np.linalg.eigvalsh((M + M.T) / 2)) / max(np.linalg.eigvalsh(Pw)))
    assert worst < 0, worst


def test_a_model_without_uncertainty_has_no_set_certificate():
    from lmi.set_certificate import certify_over_set

    assert certify_over_set({}, None, None, [], polytope=False, rho=0.995) is None


def test_one_lyapunov_matrix_per_plant_and_filter_piece(shipped):
    """[design].set_lyapunov: with one matrix per plant and per half of the filter range, the shipped gains
    hold (a common P is one of the solutions); every piece's own P decreases along its plant's frozen
    loops at its two ends and at a cutoff inside its half, which this test rebuilds; the record merges the
    pieces and says what it no longer covers."""
    from lmi.set_certificate import PER_PART_DOES_NOT_COVER, certify_over_set
    from lmi.loop_certificate import acceleration_similarity, certify_set
    from lmi.set_certificate import plant_sets, set_chains

    ar = {"A": shipped["A_vertices"], "E_lmi": shipped["E_vertices"], "B": shipped["B"], "D": shipped["D"]}
    loop = shipped["design_options"]["implemented_loop"]
    sensing = {k: loop[k] for k in ("delay_steps", "velocity", "velocity_filter_hz", "dt")}
    record = {**shipped["uncertainty"], "sensing": {**shipped["uncertainty"]["sensing"], "delay_steps": [1]}}
    G = _loop_gains(shipped)
    st = certify_over_set(ar, record, sensing, G, polytope=False, rho=0.995, centre=False, lyapunov=(True, 2))
    c = st["per_delay"]["1"]
    assert st["holds"] and c["holds"] and c["lyapunov_matrices"] == 3 * 2 == len(c["parts"])
    assert st["lyapunov"] == {"per_plant": True, "filter_segments": 2}
    assert PER_PART_DOES_NOT_COVER in st["does_not_cover"] and "per delay, plant and piece" in st["covers"]
    lo, hi = shipped["uncertainty"]["sensing"]["velocity_filter_hz"]
    assert c["loop"]["velocity_filter_hz"] == pytest.approx([lo, 0.5 * (lo + hi), hi], rel=1e-12)
    assert c["pairs"] == 3 * 2 * 2 * 16 * 2                 # plants x pieces x their ends x A rules x E rules
    assert c["gamma"] == max(p["gamma"] for p in c["parts"])
    assert sorted((p["plants"][0], tuple(p["velocity_filter_hz"])) for p in c["parts"])[0][0] == 0
    # each piece's own P, recomputed with keep_p, against loops built here
    A_sets, E_sets = plant_sets(ar, record, False)
    ends = set_chains(sensing, record, 2)[1]
    rho, worst = 0.995, -np.inf
    for v, (A, E) in enumerate(_plants(shipped)):
        for s in range(2):
            piece = certify_set([A_sets[v]], [E_sets[v]], ar["B"], ar["D"], G, ends[s:s + 2], rho,
                                E_schedule=ar["E_lmi"], centre=False, keep_p=True)
            assert piece["holds"] and "P_scaled" in piece
            Si = np.diag(1.0 / np.array(piece["scale"]))
            Pw = Si @ np.array(piece["P_scaled"]) @ Si
            a, b = piece["loop"]["velocity_filter_hz"]
            for cutoff in (a, b, 0.5 * (a + b)):
                chain = _chain(shipped, 1, cutoff)
                for i in range(len(A)):
                    for k in range(len(E)):
                        Acl = closed_loop(A[i], E[k], shipped["B"], shipped["D"], G[i][k], chain)
                        # with one period of delay the certificate's state carries the delayed command as
                        # the acceleration of the nominal inertia M_k: the similarity of that vertex
                        T, Ti = acceleration_similarity(shipped["E_vertices"][k], Acl.shape[0], 2)
                        Acl = T @ Acl @ Ti
                        M = Acl.T @ Pw @ Acl - rho ** 2 * Pw
                        worst = max(worst, max(np.linalg.eigvalsh((M + M.T) / 2)) / max(np.linalg.eigvalsh(Pw)))
    assert worst < 0, worst


def test_a_refused_piece_refuses_the_delay_and_names_a_loop_of_the_whole_set(shipped):
    """The gains 0.6 shipped, per plant: the first plant whose piece refuses (a frozen loop with spectral
    radius at least rho, recomputed here) refuses the delay, named by the plant and chain indices of the
    whole set; the pieces after it are not computed."""
    from lmi.loop_certificate import inertia_scheduled
    from lmi.set_certificate import certify_over_set

    old = inertia_scheduled(shipped["A_vertices"], shipped["E_vertices"], [220.0, 300.0], [0.552632, 0.55])
    ar = {"A": shipped["A_vertices"], "E_lmi": shipped["E_vertices"], "B": shipped["B"], "D": shipped["D"]}
    loop = shipped["design_options"]["implemented_loop"]
    sensing = {k: loop[k] for k in ("delay_steps", "velocity", "velocity_filter_hz", "dt")}
    record = {**shipped["uncertainty"], "sensing": {**shipped["uncertainty"]["sensing"], "delay_steps": [1]}}
    st = certify_over_set(ar, record, sensing, old, polytope=False, rho=0.995, centre=False, lyapunov=(True, 1))
    c = st["per_delay"]["1"]
    assert not st["holds"] and not c["holds"] and c["why"] == "radius"
    assert [p["holds"] for p in c["parts"]][-1] is False and all(p["holds"] for p in c["parts"][:-1])
    i, k, v, ch = c["refused_pair"]
    assert c["parts"][-1]["plants"] == [v] and f"plant {st['plants'][v] or 'nominal'}" in st["reason"]
    A, E = _plants(shipped)[v]
    Acl = closed_loop(A[i], E[k], shipped["B"], shipped["D"], old[i][k],
                      _chain(shipped, 1, c["loop"]["velocity_filter_hz"][ch]))
    assert max(abs(np.linalg.eigvals(Acl))) >= c["rho"]


class _ExitOnArrival:
    """Unpickled in a delay's process, it ends that process at once (exit code 3), before any result."""

    def __reduce__(self):
        import os

        return (os._exit, (3,))


def test_a_delay_process_that_fails_or_dies_is_an_error_not_a_hang(shipped):
    """The delays side by side (``_in_parallel``): an exception in a delay's process is raised here as the
    same exception the delay raises in this process, and a process that ends without a result is a
    RuntimeError naming its delay; neither waits for ever."""
    from lmi.set_certificate import _in_parallel, _one_delay, plant_sets, set_chains

    ar, sensing, record = _set_problem(shipped, [0, 1])
    A_sets, E_sets = plant_sets(ar, record, False)
    chains = set_chains(sensing, record)
    arrays = {k: ar[k] for k in ("B", "D", "E_lmi")}
    bad = (A_sets, E_sets, arrays, np.zeros((1, 1)), chains[1], 0.995, "bad", False, False, False, False)
    with pytest.raises(Exception) as here:
        _one_delay(*bad, None)
    with pytest.raises(type(here.value)):
        _in_parallel({1: bad, 0: bad}, [1, 0], False, False, 2)
    dies = (_ExitOnArrival(),) + bad[1:]
    with pytest.raises(RuntimeError, match="delay 1 ended without a result"):
        _in_parallel({1: dies, 0: bad}, [1, 0], True, False, 2)
