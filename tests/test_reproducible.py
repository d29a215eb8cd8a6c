"""The design and the generated C are a pure function of the model file, whatever BLAS kernel runs.

OpenBLAS picks its kernel from the CPU (``OPENBLAS_CORETYPE`` overrides it); the kernels round
differently, and the first release's LMI solution followed those last bits into the gains. The lmi
stage now writes the unique central point of its LMIs rounded to ``[design].gain_digits``, so every
kernel (and thread count) must give byte-identical gains and byte-identical generated C.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PY = sys.executable

# kernel -> the CPU flag it needs (None: the kernel OpenBLAS picks for this CPU, two threads)
KERNELS = {"Prescott": None, "Sandybridge": "avx", "Haswell": "avx2", "": None}


def _cpu_flags() -> set[str]:
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return set()
    return {f for line in text.splitlines() if line.startswith("flags") for f in line.split(":")[1].split()}


def _run(args, env, cwd=ROOT):
    proc = subprocess.run([PY, *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, f"{args} failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}"
    return proc


def _design_and_c(kernel: str, model_json: Path, out: Path) -> tuple[dict, dict]:
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OPENBLAS_NUM_THREADS": "2" if not kernel else "1"}
    env.pop("OPENBLAS_CORETYPE", None)
    if kernel:
        env["OPENBLAS_CORETYPE"] = kernel
    _run(["-m", "lmi", str(model_json), "--out", str(out)], env)
    _run(["-m", "codegen", str(out / "design.json"), "--out", str(out / "gen"), "--no-compile"], env)
    d = json.loads((out / "design.json").read_text())
    c = {p.name: p.read_bytes() for p in sorted((out / "gen").iterdir())}
    return d, c


@pytest.mark.skipif(sys.platform != "linux" or os.uname().machine != "x86_64",
                    reason="the OpenBLAS x86-64 kernel names")
@pytest.mark.slow
def test_design_and_c_identical_for_every_blas_kernel(tmp_path):
    flags = _cpu_flags()
    kernels = [k for k, need in KERNELS.items() if need is None or need in flags]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    _run(["-m", "modelgen", "build", "models/two_link.toml", "--out", str(tmp_path / "model")], env)
    model_json = tmp_path / "model" / "model.json"
    with ThreadPoolExecutor(max_workers=2) as pool:
        results = list(pool.map(lambda k: _design_and_c(k, model_json, tmp_path / (k or "default")), kernels))
    ref_d, ref_c = results[0]
    keys = ("gains", "P1", "P3", "P4", "zeta")
    for kernel, (d, c) in zip(kernels, results):
        for key in keys:
            assert json.dumps(d[key]) == json.dumps(ref_d[key]), f"{key} differs under {kernel or 'default'}"
        assert sorted(c) == sorted(ref_c)
        for name in c:
            assert c[name] == ref_c[name], f"{name} differs under OPENBLAS_CORETYPE={kernel or '(unset)'}"
        # what the solver itself returned does differ between kernels; the written design does not
        assert d["certificate"]["holds"]
        if "implemented_certificate" in ref_d:  # the loop certificate's verdict and gamma (2 digits) too; its P
            # is the analytic centre to 9 digits, and its last digits may follow the kernel (docs/lmi.md)
            assert d["implemented_certificate"]["holds"]
            for key in ("scale", "gamma"):
                assert json.dumps(d["implemented_certificate"][key]) == json.dumps(ref_d["implemented_certificate"][key]), \
                    f"implemented_certificate.{key} differs under {kernel or 'default'}"
        if "certified_region" in ref_d:   # from that P, reported to 3 digits rounded down
            assert d["certified_region"]["max_angle_error"] == ref_d["certified_region"]["max_angle_error"], \
                f"certified_region differs under {kernel or 'default'}"
    # the certificate was proved on exactly the written numbers: they are the rounded ones (synthesis) or
    # the model file's own gains (analysis: computed from the vertices elementwise, so already the same)
    from lmi.rounding import round_matrix
    digits = ref_d["design_options"]["gain_digits"]
    rounded = [ref_d[k] for k in ("P1", "P3", "P4")]
    if ref_d["mode"] == "synthesis":
        rounded += [F for row in ref_d["gains"] for F in row]
    for F in rounded:
        assert round_matrix(F, digits).tolist() == F
