"""The generated velocity estimate (<name>_measure, <name>_velocity_estimate): the certified chain in C.

The C is compared with the measurement chain of the Python twin (harness.scenario.Sensing, the
definition harness.c and harness/simulate.py share) on a random angle sequence: equal bit for bit, and
its constants are the certified loop's of design.json.
"""
from __future__ import annotations

import ctypes
import math
import shutil

import numpy as np
import pytest

from tests.test_codegen import compile_shared

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc not installed")


def _python_chain(q: np.ndarray, a: float, dt: float) -> np.ndarray:
    """[q; vf] per sample, as Sensing defines it: v = 0 at k = 0, then the difference, filtered."""
    out, vf, last = [], np.zeros(q.shape[1]), q[0]
    for k, qk in enumerate(q):
        v = (qk - last) / dt if k > 0 else np.zeros_like(qk)
        vf = a * vf + (1.0 - a) * v if k > 0 else v
        last = qk
        out.append(np.concatenate([qk, vf]))
    return np.array(out)


def test_measure_is_the_certified_chain_bit_for_bit(two_link_build, tmp_path):
    design, _, gen = two_link_build
    loop = design["certified_loop"]["implemented"]
    folder = tmp_path / "c"
    shutil.copytree(gen, folder)
    lib = ctypes.CDLL(str(compile_shared(folder, "two_link")))
    header = (folder / "two_link.h").read_text()
    dt = float(header.split("#define TWO_LINK_MEASURE_DT ")[1].split()[0])
    pole = float(header.split("#define TWO_LINK_MEASURE_POLE ")[1].split()[0])
    assert dt == loop["dt"]
    assert pole == math.exp(-2.0 * math.pi * loop["velocity_filter_hz"] * loop["dt"])
    rng = np.random.default_rng(5)
    q = np.cumsum(rng.normal(scale=1e-3, size=(500, 2)), axis=0)
    arr = ctypes.c_double * 2
    st, y = (ctypes.c_double * 4)(), (ctypes.c_double * 4)()
    got = []
    for k, qk in enumerate(q):
        if k == 0:
            lib.two_link_measure_init(arr(*qk), st)
        lib.two_link_measure(arr(*qk), st, y)
        got.append(list(y))
    assert np.array_equal(np.array(got), _python_chain(q, pole, dt))


def test_the_designs_lowpass_is_the_certified_one_bit_for_bit(two_link_build, tmp_path):
    """<name>_velocity_lowpass and <NAME>_VELOCITY_LOWPASS_POLE: a design whose certified loop has the
    controller's own low-pass (here 60 Hz, written into design.json) gets the certificate's pole in the
    header, and the C recurrence equals the Python twin's (harness/simulate.py) bit for bit."""
    import json

    from lmi.implemented import Chain
    from tests.conftest import _codegen

    design, _, _ = two_link_build
    loop = dict(design["certified_loop"]["implemented"])
    chain = Chain.of({**loop, "velocity_lowpass_hz": 60.0}, loop["dt"])   # as the certificate builds it
    loop.update(velocity_lowpass_hz=60.0, velocity_lowpass_pole=chain.lowpass)
    lowpassed = {**design, "certified_loop": {**design["certified_loop"], "implemented": loop}}
    (tmp_path / "design.json").write_text(json.dumps(lowpassed))
    folder = _codegen(tmp_path / "design.json", tmp_path / "c")
    header = (folder / "two_link.h").read_text()
    b = float(header.split("#define TWO_LINK_VELOCITY_LOWPASS_POLE ")[1].split()[0])
    assert b == chain.lowpass and b == pytest.approx(math.exp(-2.0 * math.pi * 60.0 * loop["dt"]), rel=1e-15)
    lib = ctypes.CDLL(str(compile_shared(folder, "two_link")))
    lib.two_link_velocity_lowpass.argtypes = [ctypes.c_double, ctypes.POINTER(ctypes.c_double),
                                              ctypes.POINTER(ctypes.c_double)]
    rng = np.random.default_rng(6)
    v = rng.normal(size=(300, 2))
    w, y = (ctypes.c_double * 2)(*v[0]), (ctypes.c_double * 4)()
    lp, got, want = v[0].copy(), [list(v[0])], [v[0].copy()]
    for vk in v[1:]:
        y[2], y[3] = vk
        lib.two_link_velocity_lowpass(b, w, y)
        got.append([y[2], y[3]])
        lp = b * lp + (1.0 - b) * vk            # harness/simulate.py's low-pass
        want.append(lp.copy())
    assert np.array_equal(np.array(got), np.array(want))
