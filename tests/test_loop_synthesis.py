"""Gains refined for the implemented loop (lmi.loop_synthesis, [design].implemented_synthesis)."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from lmi.implemented import Chain
from lmi.loop_certificate import ANGLE_SCALE, certified_loops, certify
from lmi.loop_synthesis import refine
from lmi.sampled import hinf_sweep
from tsfuzzy.errors import DesignError

REALISTIC = {"velocity": "difference", "velocity_filter_hz": 200.0, "delay_steps": 1}
DT = 1e-3
# the start: the inertia-scheduled PD two_link.toml shipped until it was designed by method = "robust"
# (a PD start is what refine takes: it refines gains without integral action)
START = {"omega": [220.0, 300.0], "damping": [0.552632, 0.55]}


def _start(design):
    from lmi.loop_certificate import inertia_scheduled

    return inertia_scheduled(design["A_vertices"], design["E_vertices"], START["omega"], START["damping"])


@pytest.fixture(scope="module")
def refined(two_link_build):
    """One P–F round from the scheduled gains of :data:`START`, for the loop of the preset ``realistic``."""
    design = {**two_link_build[0]}
    design["gains"] = _start(design)
    chain = Chain.of(REALISTIC, DT)
    args = (design["A_vertices"], design["E_vertices"], design["B"], design["D"])
    out = refine(*args, design["gains"], chain, 0.995, iterations=1)
    return design, chain, args, out


@pytest.mark.slow
def test_one_round_lowers_the_certified_gamma(refined):
    """The refined gains are certified by the independent certificate (a fresh solve and numpy proof),
    with a γ below the start's, and what the certificate implies holds at every frozen vertex loop:
    radius below ρ and the ℓ2 gain (frequency sweep) below γ."""
    design, chain, args, out = refined
    start = certify(*args, design["gains"], chain, 0.995)
    cert = certify(*args, out["gains"], chain, 0.995)
    assert start["holds"] and cert["holds"], cert.get("reason")
    assert out["gamma"] < out["gamma_start"]
    assert cert["gamma"] < start["gamma"]
    assert out["gains"].shape == np.asarray(design["gains"]).shape
    loops, C, _ = certified_loops(*args, out["gains"], chain)
    for _, Acl, Gw in loops:
        assert np.max(np.abs(np.linalg.eigvals(Acl))) < cert["rho"]
        assert hinf_sweep(Acl, Gw, C / ANGLE_SCALE)[0] <= cert["gamma"]
    assert out["rounds"] == 1 and len(out["history"]) == 1 and out["history"][0]["pairs_kept"] == 0


REFINE = """
import hashlib, json, sys
import numpy as np
from lmi.implemented import Chain
from lmi.loop_synthesis import refine
from lmi.loop_certificate import inertia_scheduled
d = json.load(open(sys.argv[1]))
chain = Chain.of({"velocity": "difference", "velocity_filter_hz": 200.0, "delay_steps": 1}, 1e-3)
start = inertia_scheduled(d["A_vertices"], d["E_vertices"], [220.0, 300.0], [0.552632, 0.55])
out = refine(d["A_vertices"], d["E_vertices"], d["B"], d["D"], start, chain, 0.995, iterations=2,
             tolerance=0.0)
print(hashlib.sha256(np.ascontiguousarray(out["gains"]).tobytes()).hexdigest(), out["rounds"])
"""


@pytest.mark.skipif(sys.platform != "linux" or os.uname().machine != "x86_64",
                    reason="the OpenBLAS x86-64 kernel names")
@pytest.mark.slow
def test_refined_gains_are_identical_for_every_blas_kernel(two_link_build):
    """Two P–F rounds give bit-identical gains under every OpenBLAS kernel this CPU runs (and the default
    with two threads): each step's output is an analytic centre, found in coordinates where it is well
    scaled and rounded to 7 digits, never a solver's last iterate. (Before the centres were given enough
    Newton steps, the Prescott kernel's P-step centre stopped at 200 steps, fell back to the solver's P
    and ended at γ 0.0014 where the others ended at 0.0034.)"""
    from tests.test_reproducible import KERNELS, _cpu_flags

    flags = _cpu_flags()
    kernels = [k for k, need in KERNELS.items() if need is None or need in flags]

    def one(kernel):
        env = {**os.environ, "PYTHONPATH": str(Path.cwd()), "OPENBLAS_NUM_THREADS": "2" if not kernel else "1"}
        env.pop("OPENBLAS_CORETYPE", None)
        if kernel:
            env["OPENBLAS_CORETYPE"] = kernel
        r = subprocess.run([sys.executable, "-c", REFINE, str(two_link_build[1])], capture_output=True, text=True,
                           env=env, timeout=600)
        assert r.returncode == 0, r.stderr
        return r.stdout.split()

    with ThreadPoolExecutor(max_workers=2) as pool:
        results = list(pool.map(one, kernels))
    assert all(r == results[0] for r in results), dict(zip(kernels, results))
    assert results[0][1] == "2"


@pytest.mark.slow
def test_a_start_that_is_not_certified_is_refused(refined):
    """Gains whose frozen implemented loop grows cannot start the alternation (there is no P)."""
    design, chain, args, _ = refined
    big = np.asarray(design["gains"]) * 3.0
    with pytest.raises(ValueError, match="spectral radius"):
        refine(*args, big, chain, 0.995)
    for bad in ({"rho": 1.5}, {"iterations": 0}, {"tolerance": 1.0}, {"effort_weight": -1.0}):
        with pytest.raises(ValueError):
            refine(*args, design["gains"], chain, **({"rho": 0.995} | bad))


@pytest.mark.slow
def test_the_lmi_stage_writes_and_certifies_the_refined_gains(two_link_build, tmp_path):
    """``[design].implemented_synthesis`` in the lmi stage: design.json's gains are the refined ones,
    certified by Theorem 1 (ideal loop), the sampled check and the implemented-loop certificate, with
    γ below the start's, and design.json records the rounds."""
    from lmi import design as lmi_design
    from lmi.loop_certificate import certify

    shipped = two_link_build[0]
    model = json.loads((two_link_build[1].parent / "model.json").read_text())
    model.pop("uncertainty", None)  # the set certificate is not what this test is about (seconds)
    d = lmi_design(model, {"method": "refine", "refine": {"iterations": 1}, "scheduled_gain": START})
    start = certify(shipped["A_vertices"], shipped["E_vertices"], shipped["B"], shipped["D"], _start(shipped),
                    Chain.of(REALISTIC, DT), 0.995)
    syn = d["implemented_synthesis"]
    assert syn["start"] == "scheduled_gain" and syn["rounds"] == 1 and syn["gamma"] < syn["gamma_start"]
    assert d["certificate"]["holds"] and d["sampled"]["passes"]
    assert d["implemented_certificate"]["holds"]
    assert d["implemented_certificate"]["gamma"] < start["gamma"]
    assert d["design_options"]["implemented_synthesis"] == {"iterations": 1, "tolerance": 0.01}
    assert not np.array_equal(np.asarray(d["gains"]), np.asarray(_start(shipped)))


def test_the_lmi_stage_refuses_a_start_it_cannot_certify(two_link_build):
    """Exit 3 naming the option when the start gains' implemented loop is not certifiable."""
    from lmi import design as lmi_design

    model = json.loads((two_link_build[1].parent / "model.json").read_text())
    with pytest.raises(DesignError) as exc:
        lmi_design(model, {"method": "refine",
                           "scheduled_gain": {"omega": [900.0, 900.0], "damping": [0.55, 0.55]},
                           "implemented_loop": "realistic", "zeta": "minimize"})
    assert exc.value.exit_code == 3
    assert "[design].method" in str(exc.value) or "[design].implemented_loop" in str(exc.value)
