"""The float build of the generated C (``-D<NAME>_FLOAT``, issue 8 item 3) and the Makefile fragment's
object folder (issue 8 item 2).

* Host gcc: the float build (``<name>_f.c`` and every ``<name>_cg_*.c``, and ``<name>.c`` over it)
  compiles with ``-std=c99 -O2 -Wall -Wextra -Werror -Wdouble-promotion -Wconversion``, and the float
  API's outputs equal the double API's, at the same (float) inputs, to the tolerance below: 20,000
  random states of the domain for the certified controller, 5,000 for each baseline, 3,000 for each
  controller with an integral state (z among the inputs), 3,000 plant steps, the whole reference;
  statuses are equal and NaN/Inf behave as documented; ``<name>_integrate_f`` holds z exactly where
  the double one does.
* Cortex-M4F (``arm-none-eabi-gcc``, skipped with the reason when it is not installed): the float
  objects reference no double symbol (no ``__aeabi_d*``/``__aeabi_f2d``, no double libm), only the
  float libm; linked with newlib, the image has none either.
* The double build is unchanged: the float additions to CasADi's C are insertions only, and every
  CasADi file compiles (double and ``-Dcasadi_real=float``) to the same object bytes without them.
* ``<name>.mk`` builds its objects into the consumer's folder, never into the generated one.

Tolerance (componentwise, relative to the conditioning): with u = 2^-24 the float unit roundoff and
v the inputs,

    |y_float,j - y_double,j| <= K u (|y_j| + sum_i |dy_j/dv_i| |v_i|),   K = 4 (controllers).

u times the bracket is the first-order change of y_j when every input and the result are rounded
once to float: float epsilon times (1 + the componentwise relative condition number of y_j at that
state), large where the feedforward and the ~1e4 N m/rad feedback nearly cancel (then |u| is small
and its relative error is large, as it must be in any float implementation). The float evaluation
rounds at every operation as well, but each rounding is a relative perturbation of an intermediate
(sinf/cosf within 1 ulp, premises, memberships, the blend of the gains, the product with x - xr)
that the same sensitivities weigh; K = 4 allows three such roundings at full weight on top of the
inputs'. The double build is exact to ~1e-16 here, so the difference is the float build's error.
Measured worst: 0.98 (controller, 20,000 states; 1.2 in 200,000), 0.74 (PD), 0.39 (computed torque).
The plant step has K = 8: one RK4 step evaluates the dynamics four times, each summing five force
terms before a 2x2 solve, twice the controller's chain of roundings, and the sensitivities to the
inputs do not see those sums' partial cancellations; measured 2.5 (3,000 steps; 4.0 in 200,000).
The reference, a function of time, has the sensitivities of the path over the whole run (a float
clock at |t| <= T resolves y_j to u (Y_j + T max|dy_j/dt|), Y_j = max |y_j|), K = 4; measured 2.1.
"""
from __future__ import annotations

import ctypes
import re
import shutil
import subprocess
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

HOST_CC = shutil.which("gcc")
ARM_CC = shutil.which("arm-none-eabi-gcc")
ARM_NM = shutil.which("arm-none-eabi-nm")
ARM_SIZE = shutil.which("arm-none-eabi-size")
needs_gcc = pytest.mark.skipif(HOST_CC is None, reason="gcc not installed")
needs_arm = pytest.mark.skipif(
    ARM_CC is None or ARM_NM is None,
    reason="arm-none-eabi-gcc/-nm not installed (Debian: apt-get install gcc-arm-none-eabi): "
           "the Cortex-M4F check of the float build is skipped")

STRICT = ["-std=c99", "-O2", "-Wall", "-Wextra", "-Werror"]
FLOAT_WARNINGS = [*STRICT, "-Wdouble-promotion", "-Wconversion"]
M4F = ["-mcpu=cortex-m4", "-mthumb", "-mfloat-abi=hard", "-mfpu=fpv4-sp-d16"]
EPS = 2.0 ** -24  # float unit roundoff
K = 4.0        # controllers and reference (see the module docstring)
K_PLANT = 8.0  # the RK4 plant step
CONTROLLERS = (("controller", "controller", 20_000), ("pd_controller", "pd", 5_000),
               ("ct_controller", "computed_torque", 5_000))
#: The controllers with the integral state z (rad s) as a fourth argument.
Z_CONTROLLERS = (("integral_controller", "integral_controller", 3_000), ("pid_controller", "pid", 3_000),
                 ("ctpid_controller", "ct_pid", 3_000))


# ----------------------------------------------------------------------------------------------
# fixtures


@pytest.fixture(scope="module")
def built(two_link_build):
    """(design, Functions, generated folder) of the shipped model, through the real command lines."""
    from codegen.functions import build_functions

    design, _, gen = two_link_build
    return design, build_functions(design), Path(gen)


def _mk_list(gen: Path, name: str, key: str) -> list[str]:
    """The file names of one ``<NAME>_SRCS...`` line of ``<name>.mk``."""
    N = name.upper()
    for line in (gen / f"{name}.mk").read_text().splitlines():
        k, sep, value = line.partition(":=")
        if sep and k.strip() == f"{N}_{key}":
            prefix = f"$({N}_DIR)"
            assert all(f.startswith(prefix) for f in value.split()), line
            return [f[len(prefix):] for f in value.split()]
    raise AssertionError(f"no {N}_{key} line in {name}.mk")


@pytest.fixture(scope="module")
def libs(built, tmp_path_factory):
    """(double library, float library): the double build as the harness links it (<NAME>_SRCS),
    the float build (<NAME>_SRCS_F, -D<NAME>_FLOAT) under the float build's warnings."""
    if HOST_CC is None:
        pytest.skip("gcc not installed")
    design, fns, gen = built
    name = fns.name
    tmp = tmp_path_factory.mktemp("float_libs")
    out = []
    for tag, key, flags in (("double", "SRCS", STRICT), ("float", "SRCS_F", [*FLOAT_WARNINGS, f"-D{name.upper()}_FLOAT"])):
        lib = tmp / f"lib_{tag}.so"
        srcs = [str(gen / f) for f in _mk_list(gen, name, key)]
        proc = subprocess.run([HOST_CC, *flags, "-fPIC", "-shared", "-o", str(lib), *srcs, "-lm"],
                              capture_output=True, text=True)
        assert proc.returncode == 0 and proc.stderr == "", proc.stderr
        out.append(ctypes.CDLL(str(lib)))
    return tuple(out)


F32 = ctypes.POINTER(ctypes.c_float)
F64 = ctypes.POINTER(ctypes.c_double)


def _p32(a):
    return a.ctypes.data_as(F32)


def _p64(a):
    return a.ctypes.data_as(F64)


def _states(design: dict, count: int, seed: int, *, inside: bool = True):
    """x uniform in the domain box (or the 1.5x box around it), xr near x, dxr moderate, all
    float-representable (float32 values), so both builds see exactly the same inputs."""
    rng = np.random.default_rng(seed)
    lo = np.array([design["domain"][s][0] for s in design["state"]])
    hi = np.array([design["domain"][s][1] for s in design["state"]])
    if not inside:
        mid, half = (lo + hi) / 2, (hi - lo) / 2
        lo, hi = mid - 1.5 * half, mid + 1.5 * half
    X = rng.uniform(lo, hi, size=(count, lo.size))
    XR = np.clip(X + rng.normal(0, 0.05, size=X.shape), lo, hi)
    DXR = rng.normal(0, 2.0, size=X.shape)
    return tuple(a.astype(np.float32) for a in (X, XR, DXR))


def _with_jacobian(f: ca.Function, out: int = 0) -> ca.Function:
    """(inputs...) -> (output ``out``, its Jacobian with respect to all inputs stacked)."""
    ins = [ca.SX.sym(f"v{k}", f.size1_in(k)) for k in range(f.n_in())]
    y = f.call(ins)[out]
    return ca.Function("with_jac", ins, [y, ca.jacobian(y, ca.vertcat(*ins))])


def _scale(fj: ca.Function, args: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """(y, |y| + |dy/dv| |v|) per point (rows), from the CasADi VM, batched."""
    count = args[0].shape[0]
    y, J = fj.map(count)(*[a.astype(float).T for a in args])
    y = np.array(y).T
    J = np.array(J).reshape(y.shape[1], count, -1).transpose(1, 0, 2)  # the points side by side
    v = np.hstack([a.astype(float).reshape(count, -1) for a in args])
    return y, np.abs(y) + np.einsum("kji,ki->kj", np.abs(J), np.abs(v))


# ----------------------------------------------------------------------------------------------
# host


@needs_gcc
def test_float_build_compiles_clean_with_float_warnings(built, tmp_path):
    """Every file of the float build, <name>.c (the double API over float) included, and every file of
    the double build: no warning under -Wdouble-promotion -Wconversion; <name>_f.c is empty without
    the macro."""
    _, fns, gen = built
    name = fns.name
    for src in sorted(gen.glob("*.c")):
        for extra in ([f"-D{name.upper()}_FLOAT"], []):
            proc = subprocess.run([HOST_CC, *FLOAT_WARNINGS, *extra, "-c", str(src), "-o", str(tmp_path / "x.o")],
                                  capture_output=True, text=True)
            assert proc.returncode == 0 and proc.stderr == "", (src.name, extra, proc.stderr)
            if src.name == f"{name}_f.c" and not extra:
                syms = subprocess.run(["nm", str(tmp_path / "x.o")], capture_output=True, text=True).stdout
                assert syms.strip() == "", syms
    assert _mk_list(gen, name, "SRCS_F") == sorted(f.name for f in gen.glob("*.c") if f.name != f"{name}.c")


@needs_gcc
def test_float_controllers_equal_double_within_tolerance(built, libs):
    design, fns, _ = built
    lib_d, lib_f = libs
    name, n = fns.name, fns.n
    for suffix, field, count in CONTROLLERS:
        cd, cf = getattr(lib_d, f"{name}_{suffix}"), getattr(lib_f, f"{name}_{suffix}_f")
        cd.argtypes, cf.argtypes = [F64] * 4, [F32] * 4
        X, XR, DXR = _states(design, count, seed=20 + len(suffix))
        ud, uf = np.zeros((count, n)), np.zeros((count, n), np.float32)
        for k in range(count):
            x, xr, dxr = X[k], XR[k], DXR[k]
            sd = cd(_p64(x.astype(float)), _p64(xr.astype(float)), _p64(dxr.astype(float)), _p64(ud[k]))
            row = np.zeros(n, np.float32)
            sf = cf(_p32(x), _p32(xr), _p32(dxr), _p32(row))
            uf[k] = row
            assert sd == sf == 0, (suffix, k, sd, sf)
        y, scale = _scale(_with_jacobian(getattr(fns, field)), [X, XR, DXR])
        assert np.all(np.abs(ud - y) <= 1e-12 * (1 + np.abs(y)))  # the double build is the VM's u
        ratio = np.abs(uf.astype(float) - ud) / (EPS * scale)
        print(f"{suffix}: worst |du| / (u scale) = {ratio.max():.3g} over {count} states")
        assert ratio.max() <= K, (suffix, float(ratio.max()), np.unravel_index(ratio.argmax(), ratio.shape))
    # outside the domain: the same status (memberships clamped the same way) and the same tolerance
    cd, cf = getattr(lib_d, f"{name}_controller"), getattr(lib_f, f"{name}_controller_f")
    X, XR, DXR = _states(design, 2000, seed=31, inside=False)
    ud, uf = np.zeros((len(X), n)), np.zeros((len(X), n), np.float32)
    outside = 0
    for k in range(len(X)):
        sd = cd(_p64(X[k].astype(float)), _p64(XR[k].astype(float)), _p64(DXR[k].astype(float)), _p64(ud[k]))
        row = np.zeros(n, np.float32)
        sf = cf(_p32(X[k]), _p32(XR[k]), _p32(DXR[k]), _p32(row))
        uf[k] = row
        assert sd == sf, (k, sd, sf)
        outside += sd == 1
    assert outside > 1000
    _, scale = _scale(_with_jacobian(fns.controller), [X, XR, DXR])
    assert (np.abs(uf.astype(float) - ud) / (EPS * scale)).max() <= K


@needs_gcc
def test_float_integral_controllers_and_integrate_equal_double(built, libs):
    """The controllers with an integral state: the float API equals the double one to the same
    tolerance, z included among the inputs of the sensitivities; a non-finite z is NONFINITE, u = 0.
    <name>_integrate_f takes the same hold decisions as the double one and rounds once per update."""
    design, fns, _ = built
    lib_d, lib_f = libs
    name, n, nx = fns.name, fns.n, 2 * fns.n
    rng = np.random.default_rng(60)
    for suffix, field, count in Z_CONTROLLERS:
        cd, cf = getattr(lib_d, f"{name}_{suffix}"), getattr(lib_f, f"{name}_{suffix}_f")
        cd.argtypes, cf.argtypes = [F64] * 5, [F32] * 5
        X, XR, DXR = _states(design, count, seed=60 + len(suffix))
        Z = rng.normal(0, 0.01, (count, n)).astype(np.float32)
        ud, uf = np.zeros((count, n)), np.zeros((count, n), np.float32)
        for k in range(count):
            sd = cd(*[_p64(a[k].astype(float)) for a in (X, XR, DXR, Z)], _p64(ud[k]))
            row = np.zeros(n, np.float32)
            sf = cf(*[_p32(np.ascontiguousarray(a[k])) for a in (X, XR, DXR, Z)], _p32(row))
            uf[k] = row
            assert sd == sf == 0, (suffix, k, sd, sf)
        y, scale = _scale(_with_jacobian(getattr(fns, field)), [X, XR, DXR, Z])
        assert np.all(np.abs(ud - y) <= 1e-12 * (1 + np.abs(y)))
        ratio = np.abs(uf.astype(float) - ud) / (EPS * scale)
        print(f"{suffix}: worst |du| / (u scale) = {ratio.max():.3g} over {count} states")
        assert ratio.max() <= K, (suffix, float(ratio.max()))
        for bad in (np.nan, np.inf, -np.inf):
            z = Z[0].copy()
            z[0] = bad
            u = np.full(n, 7.0, np.float32)
            assert cf(_p32(X[0]), _p32(XR[0]), _p32(DXR[0]), _p32(z), _p32(u)) == 2 and np.all(u == 0.0)
    idd, idf = getattr(lib_d, f"{name}_integrate"), getattr(lib_f, f"{name}_integrate_f")
    idd.argtypes, idd.restype = [F64, F64, F64, F64, ctypes.c_double, F64], None
    idf.argtypes, idf.restype = [F32, F32, F32, F32, ctypes.c_float, F32], None
    for _ in range(500):
        y, xr = (rng.normal(0, 1, nx).astype(np.float32) for _ in range(2))
        lim = rng.choice([5.0, 50.0, np.inf], n).astype(np.float32)
        c = rng.choice([-60.0, -50.0, -5.0, -1.0, 0.0, 3.0, 5.0, 60.0, np.nan], n).astype(np.float32)
        z0 = rng.normal(0, 0.1, n).astype(np.float32)
        zd, zf = z0.astype(float), z0.copy()
        idd(*[_p64(a.astype(float)) for a in (y, xr, c, lim)], 1e-3, _p64(zd))
        idf(_p32(y), _p32(xr), _p32(c), _p32(lim), 1e-3, _p32(zf))
        held = ~(np.abs(c) < lim)
        assert np.array_equal(zf[held], z0[held]) and np.array_equal(zd[held], z0[held].astype(float))
        step = 1e-3 * np.abs((y[:n] - xr[:n]).astype(float))
        assert np.all(np.abs(zf.astype(float) - zd) <= 3 * EPS * (np.abs(zd) + step))


@needs_gcc
def test_float_plant_and_reference_equal_double_within_tolerance(built, libs):
    design, fns, _ = built
    lib_d, lib_f = libs
    name, n, nx = fns.name, fns.n, 2 * fns.n
    sd_, sf_ = getattr(lib_d, f"{name}_plant_step"), getattr(lib_f, f"{name}_plant_step_f")
    sd_.argtypes = [F64, F64, F64, F64, ctypes.c_double, F64]
    sf_.argtypes = [F32, F32, F32, F32, ctypes.c_float, F32]
    rng = np.random.default_rng(40)
    count = 3000
    X = _states(design, count, seed=41)[0]
    U = rng.normal(0, 5, (count, n)).astype(np.float32)
    W = rng.normal(0, 0.5, (count, n)).astype(np.float32)
    P = (np.array(fns.p_nominal) * rng.uniform(0.7, 1.3, (count, len(fns.p_nominal)))).astype(np.float32)
    DT = np.full((count, 1), 1e-3, np.float32)
    xd, xf = np.zeros((count, nx)), np.zeros((count, nx), np.float32)
    for k in range(count):
        row = np.zeros(nx, np.float32)
        a = sd_(*[_p64(v[k].astype(float)) for v in (X, U, W, P)], float(DT[k, 0]), _p64(xd[k]))
        b = sf_(*[_p32(np.ascontiguousarray(v[k])) for v in (X, U, W, P)], float(DT[k, 0]), _p32(row))
        xf[k] = row
        assert a == b == 0
    _, scale = _scale(_with_jacobian(fns.plant_step), [X, U, W, P, DT])
    ratio = np.abs(xf.astype(float) - xd) / (EPS * scale)
    print(f"plant_step: worst |dx| / (u scale) = {ratio.max():.3g} over {count} steps")
    assert ratio.max() <= K_PLANT, float(ratio.max())

    rd, rf = getattr(lib_d, f"{name}_reference"), getattr(lib_f, f"{name}_reference_f")
    rd.argtypes, rf.argtypes = [ctypes.c_double, F64, F64], [ctypes.c_float, F32, F32]
    t_end = float(fns.reference_info.get("t_end", 20.0))
    ts = np.linspace(-1.0, t_end + 1.0, 20001).astype(np.float32)
    yd, yf = np.zeros((ts.size, 2 * nx)), np.zeros((ts.size, 2 * nx), np.float32)
    for k, t in enumerate(ts):
        a, b = np.zeros(nx), np.zeros(nx)
        c, d = np.zeros(nx, np.float32), np.zeros(nx, np.float32)
        assert rd(float(t), _p64(a), _p64(b)) == 0 == rf(float(t), _p32(c), _p32(d))
        assert np.array_equal(d[:n], c[n:])  # consistent in float too, as the header promises
        yd[k], yf[k] = np.concatenate([a, b]), np.concatenate([c, d])
    t = ca.SX.sym("t")
    y = ca.vertcat(*fns.reference.call([t]))
    fj = ca.Function("ref_jac", [t], [y, ca.jacobian(y, t)])
    _, J = fj.map(ts.size)(ts.astype(float).reshape(1, -1))
    scale = np.abs(yd).max(axis=0) + np.abs(ts.astype(float)).max() * np.abs(np.array(J)).max(axis=1)
    ratio = np.abs(yf.astype(float) - yd) / (EPS * scale)
    print(f"reference: worst |dy| / (u scale) = {ratio.max():.3g} over {ts.size} times")
    assert ratio.max() <= K, float(ratio.max())


@needs_gcc
def test_float_api_nonfinite_status(built, libs):
    """NaN and +-Inf in any input: status NONFINITE, u = 0 (plant: NaN), as in the double API."""
    design, fns, _ = built
    _, lib_f = libs
    name, n, nx = fns.name, fns.n, 2 * fns.n
    X, XR, DXR = _states(design, 5, seed=50)
    for suffix, _, _ in CONTROLLERS:
        cf = getattr(lib_f, f"{name}_{suffix}_f")
        cf.argtypes = [F32] * 4
        for bad in (np.nan, np.inf, -np.inf):
            for k in range(3 * nx):
                args = [X[0].copy(), XR[0].copy(), DXR[0].copy()]
                args[k // nx][k % nx] = bad
                u = np.full(n, 7.0, np.float32)
                assert cf(*[_p32(a) for a in args], _p32(u)) == 2 and np.all(u == 0.0)
    rf = getattr(lib_f, f"{name}_reference_f")
    rf.argtypes = [ctypes.c_float, F32, F32]
    sf = getattr(lib_f, f"{name}_plant_step_f")
    sf.argtypes = [F32, F32, F32, F32, ctypes.c_float, F32]
    p = np.array(fns.p_nominal, np.float32)
    for bad in (np.nan, np.inf, -np.inf):
        xr, dxr = np.full(nx, 7.0, np.float32), np.full(nx, 7.0, np.float32)
        assert rf(bad, _p32(xr), _p32(dxr)) == 2 and np.all(xr == 0.0) and np.all(dxr == 0.0)
        ubad = np.zeros(n, np.float32)
        ubad[0] = bad
        xn = np.zeros(nx, np.float32)
        assert sf(_p32(X[0]), _p32(ubad), _p32(np.zeros(n, np.float32)), _p32(p), 1e-3, _p32(xn)) == 2
        assert np.all(np.isnan(xn))
        assert sf(_p32(X[0]), _p32(np.zeros(n, np.float32)), _p32(np.zeros(n, np.float32)), _p32(p),
                  bad, _p32(xn)) == 2


@needs_gcc
def test_double_build_unchanged_by_the_float_additions(built, tmp_path):
    """The float additions to CasADi's C are insertions only (the prelude and the macro names around
    constants and math calls): removing them gives CasADi's C back, and both compile to the same
    object bytes in the double build and with -Dcasadi_real=float."""
    from codegen.export import GENERATED, _casadi_c

    _, fns, gen = built
    name, N = fns.name, fns.name.upper()
    for suffix, field in GENERATED:
        cname = f"{name}_cg_{suffix}"
        raw_c, raw_h = _casadi_c(getattr(fns, field), cname)
        for raw, final in ((raw_c, (gen / f"{cname}.c").read_text()), (raw_h, (gen / f"{cname}.h").read_text())):
            stripped = re.sub(rf"{N}_REAL\(([0-9.eE+-]+)\)", r"\1", final)
            stripped = re.sub(rf"{N}_MATH\((\w+)\)", r"\1", stripped)
            stripped = re.sub(r"(/\* Precision\..*?\*/\n)?#(ifdef {0}_FLOAT|if defined\({0}_FLOAT\)).*?\n#endif\n\n"
                              .format(N), "", stripped, count=1, flags=re.S)
            assert stripped == raw, cname
        for extra in ([], ["-Dcasadi_real=float"]):
            objs = []
            for tag, text in (("raw", raw_c), ("final", (gen / f"{cname}.c").read_text())):
                d = tmp_path / tag
                d.mkdir(exist_ok=True)
                (d / f"{cname}.c").write_text(text)
                subprocess.run([HOST_CC, *STRICT, *extra, "-c", f"{cname}.c", "-o", f"{cname}.o"], cwd=d, check=True)
                objs.append((d / f"{cname}.o").read_bytes())
            assert objs[0] == objs[1], (cname, extra)
    header = (gen / f"{name}.h").read_text()
    block = re.search(rf"\n#ifdef {N}_FLOAT\n.*?\n#endif /\* {N}_FLOAT \*/\n", header, re.S)
    assert block and f"{name}_controller_f(" in block.group(0)
    assert "_f(" not in header.replace(block.group(0), "\n")  # the float API exists only with the macro


# ----------------------------------------------------------------------------------------------
# Cortex-M4F


@needs_arm
def test_m4f_float_build_references_no_double(built, tmp_path):
    """arm-none-eabi-gcc -mcpu=cortex-m4 -mfloat-abi=hard -mfpu=fpv4-sp-d16 -O2 (and the float build's
    warnings): the undefined symbols of every float object are the float libm and the CasADi entry
    points only; linked with newlib (when its specs are there), the image holds no double helper."""
    from codegen.export import GENERATED, _MATH

    _, fns, gen = built
    name = fns.name
    flags = [*M4F, *FLOAT_WARNINGS, f"-D{name.upper()}_FLOAT"]
    allowed = {f"{name}_cg_{s}" for s, _ in GENERATED} | {f + "f" for f in _MATH} | {"memset", "memcpy"}
    objs = []
    for f in _mk_list(gen, name, "SRCS_F"):
        obj = tmp_path / f.replace(".c", ".o")
        proc = subprocess.run([ARM_CC, *flags, "-fstack-usage", "-c", str(gen / f), "-o", str(obj)],
                              capture_output=True, text=True, cwd=tmp_path)
        assert proc.returncode == 0 and proc.stderr == "", (f, proc.stderr)
        undefined = set(subprocess.run([ARM_NM, "-u", str(obj)], capture_output=True, text=True,
                                       check=True).stdout.split()) - {"U"}
        double = {s for s in undefined if re.match(r"__aeabi_(d|\w*2d$|cd)", s) or s in _MATH}
        assert not double, f"{f} references double symbols: {sorted(double)}"
        assert undefined <= allowed, f"{f}: unexpected undefined symbols {sorted(undefined - allowed)}"
        objs.append(obj)
    if ARM_SIZE:  # the README's figures (pytest -s shows them)
        print(subprocess.run([ARM_SIZE, *map(str, objs)], capture_output=True, text=True).stdout)
    su = dict(line.split("\t")[0].rsplit(":", 1)[-1:] + line.split("\t")[1:2]
              for p in sorted(tmp_path.glob("*.su")) for line in p.read_text().splitlines())
    for fn in ("controller", "pd_controller", "ct_controller", "reference", "plant_step"):
        print(f"stack {name}_{fn}_f: {int(su[f'{name}_{fn}_f'])} + {int(su.get(f'{name}_cg_{fn}', 0))} "
              f"+ {int(su.get(f'{name}_cg_{fn}_f0', 0))} bytes (wrapper + CasADi frames, libm not counted)")
    main = tmp_path / "main.c"
    N = name.upper()
    main.write_text(f'#include "{name}.h"\nvolatile float vin[{N}_NX];\nvolatile float vout[{N}_N];\n'
                    f"int main(void) {{\n  float x[{N}_NX], u[{N}_N];\n  int i, s;\n"
                    f"  for (i = 0; i < {N}_NX; ++i) x[i] = vin[i];\n"
                    f"  s = {name}_controller_f(x, x, x, u);\n"
                    f"  for (i = 0; i < {N}_N; ++i) vout[i] = u[i];\n  return s;\n}}\n")
    elf = tmp_path / "app.elf"
    proc = subprocess.run([ARM_CC, *M4F, "-O2", "-std=c99", f"-D{N}_FLOAT", f"-I{gen}", "--specs=nano.specs",
                           "--specs=nosys.specs", "-ffunction-sections", "-fdata-sections", "-Wl,--gc-sections",
                           str(main), *map(str, objs), "-lm", "-o", str(elf)], capture_output=True, text=True)
    if proc.returncode != 0:
        pytest.skip(f"the objects are clean; linking with newlib failed (newlib not installed?): {proc.stderr[-300:]}")
    syms = set(subprocess.run([ARM_NM, str(elf)], capture_output=True, text=True, check=True).stdout.split())
    double = {s for s in syms if re.match(r"__aeabi_(d|\w*2d$|cd)", s) or s in _MATH}
    assert not double, f"the linked image holds double code: {sorted(double)}"
    assert {"sinf", "cosf"} <= syms


# ----------------------------------------------------------------------------------------------
# the Makefile fragment


@needs_gcc
def test_makefile_fragment_builds_into_the_consumers_folder(built, tmp_path):
    """<name>.mk: the objects go to $(BUILD_DIR) (or <NAME>_BUILD_DIR, else the current folder), the
    generated folder stays as it was; <NAME>_FLOAT = 1 builds the float set with the float API."""
    _, fns, gen = built
    name, N = fns.name, fns.name.upper()
    if shutil.which("make") is None:
        pytest.skip("make not installed")
    before = sorted(p.name for p in gen.iterdir())
    app_d = (f'#include "{name}.h"\nint main(void) {{ double x[{N}_NX] = {{0}}, u[{N}_N]; '
             f"return {name}_controller(x, x, x, u); }}\n")
    app_f = (f'#include "{name}.h"\nint main(void) {{ float x[{N}_NX] = {{0}}, u[{N}_N]; '
             f"return {name}_controller_f(x, x, x, u); }}\n")
    cases = (("double", app_d, "BUILD_DIR = out/objs\n", "out/objs", False),
             ("own", app_d, f"{N}_BUILD_DIR = objs_here/\n", "objs_here", False),
             ("cwd", app_d, "", ".", False),
             ("float", app_f, f"BUILD_DIR = build_f\n{N}_FLOAT = 1\n", "build_f", True))
    for tag, app, pre, objdir, is_float in cases:
        proj = tmp_path / tag
        proj.mkdir()
        (proj / "app.c").write_text(app)
        extra = " -Wdouble-promotion -Wconversion" if is_float else ""
        (proj / "Makefile").write_text(f"{pre}include {gen}/{name}.mk\n"
                                       f"CFLAGS += $({N}_CFLAGS) -O2 -Wall -Wextra -Werror{extra}\n"
                                       f"app: app.o $({N}_OBJS)\n\t$(CC) -o $@ $^ $({N}_LDLIBS)\n")
        proc = subprocess.run(["make", "-s", "-C", str(proj), "app"], capture_output=True, text=True)
        assert proc.returncode == 0, tag + ": " + proc.stdout + proc.stderr
        assert subprocess.run([str(proj / "app")]).returncode == 0
        objs = sorted(p.name for p in (proj / objdir).glob(f"{name}*.o"))
        want = _mk_list(gen, name, "SRCS_F" if is_float else "SRCS")
        assert objs == sorted(f.replace(".c", ".o") for f in want), (tag, objs)
        assert sorted(p.name for p in gen.iterdir()) == before, f"{tag}: the generated folder changed"
