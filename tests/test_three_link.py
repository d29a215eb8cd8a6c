"""The three-link arm through every stage (issue 11), on the model file's own design.

modelgen → lmi (certified over the E polytope, the matched premises cancelled) → codegen → the C
controller against the numpy twin built from design.json alone → the C harness against its Python twin,
ideal and with the realistic preset's measurement chain (a 3 s run: the experiment's full report is
`make pipeline MODEL=models/three_link.toml`). Properties only: the certificate holds at every pair, C
equals numpy to 1e-10, C equals the Python loop to 1e-9, the certified loop runs without saturation or
domain exits along the joint-space reference.
"""
from __future__ import annotations

import numpy as np
import pytest

from tests.test_codegen import HAVE_GCC, CLib, compile_shared, numpy_gap

pytestmark = pytest.mark.slow  # the three-link arm: `make test`, not `make test-fast`

TOL = 1e-9


@pytest.fixture(scope="module")
def three(three_link_build):
    """(design, design.json path, generated C folder): the session's three-link build (tests/conftest.py)."""
    return three_link_build[:3]


def test_design_is_certified_over_the_polytope(three):
    design, _, _ = three
    assert design["certificate"]["holds"] and design["premise_set"]["used"] == "polytope"
    assert design["certificate"]["rule_pairs"] == 512 * len(design["E_polytope"]["vertices"])
    assert design["sampled"]["passes"]


@pytest.mark.skipif(not HAVE_GCC, reason="gcc not installed")
def test_c_controller_equals_numpy_reference(three):
    from codegen.functions import build_functions

    design, _, gen = three
    fns = build_functions(design)
    clib = CLib(compile_shared(gen, fns.name), fns.name, fns.n, len(fns.p_nominal))
    worst = numpy_gap(design, clib, 3000, seed=11)
    assert worst <= 1e-10, worst


@pytest.mark.skipif(not HAVE_GCC, reason="gcc not installed")
@pytest.mark.parametrize("preset", [None, "realistic"])
def test_harness_c_equals_python_and_the_certified_loop_runs(three, tmp_path, preset):
    from codegen.functions import build_functions
    from harness import read_trajectory, run_harness, scenario_with
    from harness.simulate import simulate

    design, _, gen = three
    over = {"duration": 3.0}
    if preset:
        p = design["scenario"]["presets"][preset]
        over = {**p, **over, "settle_time": 1.0}
    scn = scenario_with(design, over)
    res = run_harness(design, scn, out_dir=tmp_path, gen_dir=gen, binary=tmp_path / "harness")
    fns = build_functions(design)
    for controller in ("ts_pdc", "pd"):
        c = read_trajectory(tmp_path / f"trajectory_{controller}.csv")
        py = simulate(fns, scn, controller)
        for key in ("x", "xr", "u"):
            err = float(np.abs(c[key] - getattr(py, key)).max())
            assert err <= TOL, f"{controller}: {key} differs by {err:.3e}"
        if controller == "ts_pdc":
            late = np.asarray(py.t) >= (1.0 if preset else 0.0)
            # the 0.05 rad initial error of the preset drives dq outside the domain box for a few ms;
            # after settling the state stays inside (status 0 at every step)
            assert np.all(np.asarray(py.status)[late] == 0)
    e = next(e for e in res.report["controllers"] if e["controller"] == "ts_pdc")
    assert not e["diverged"] and (preset or e["domain_exits"] == 0)
    after = e.get("after_settle") or e
    assert after["saturated_steps"] == 0 and max(after["rmse_q"]) < 1e-2, (e, after)
