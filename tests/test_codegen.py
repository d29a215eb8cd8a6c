"""Tests of the codegen stage's CasADi functions and C export (issue 4: functions, export, reliability).

The design is built as a user would: ``models/two_link.toml`` → modelgen → ``python -m lmi``. While the
lmi stage is not there, the design-dependent tests skip with that reason. ``TSFUZZY_DESIGN=path`` runs
them against a given design.json instead (a development aid; the committed-folder test then skips,
because that folder belongs to the real design).

Tolerances (relative to the size of u: |Δu| ≤ tol · (1 + |u|), u in N·m):
C vs CasADi VM 1e-12; C vs the independent numpy implementation 1e-10 (10,000 points); float build vs
double 8 eps_float (1 + ‖F‖∞‖x‖∞ + 10‖dxr‖∞ + |u|) (input rounding times the gains); plant step C vs VM 1e-12; sinc ≤ 1 ulp against mpmath (50 digits).
"""
from __future__ import annotations

import copy
import ctypes
import json
import os
import re
import shutil
import subprocess
import sys
from functools import lru_cache
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
PY = sys.executable
CFLAGS = ["-std=c99", "-O2", "-Wall", "-Wextra", "-Werror"]
HAVE_GCC = shutil.which("gcc") is not None
needs_gcc = pytest.mark.skipif(not HAVE_GCC, reason="gcc not installed")


# ----------------------------------------------------------------------------------------------
# inputs, built through the stages (helpers shared with tests/bench_controller.py)


@lru_cache(maxsize=None)
def model_json(model: str = "models/two_link.toml") -> dict:
    """model.json of a model file, straight from modelgen (in-process)."""
    from modelgen.model import build, to_json
    from modelgen.spec import load_model

    here = os.getcwd()
    os.chdir(ROOT)  # model_file is recorded as given, relative to the repository like `make` does
    try:
        return json.loads(json.dumps(to_json(build(load_model(model)))))
    finally:
        os.chdir(here)


def design_source() -> tuple[str | None, str]:
    """('env'|'lmi'|None, reason)."""
    if os.environ.get("TSFUZZY_DESIGN"):
        return "env", os.environ["TSFUZZY_DESIGN"]
    if (ROOT / "lmi" / "__main__.py").is_file():
        return "lmi", "python -m lmi"
    return None, "the lmi stage (lmi/__main__.py) is not there yet: no design.json with certified gains"


@lru_cache(maxsize=None)
def design_json(tmp: str = "") -> dict:
    """design.json for models/two_link.toml: TSFUZZY_DESIGN, else modelgen + ``python -m lmi``."""
    kind, info = design_source()
    if kind is None:
        pytest.skip(info)
    if kind == "env":
        return json.loads(Path(info).read_text())
    import tempfile

    out = Path(tempfile.mkdtemp(prefix="codegen_design_"))
    (out / "model.json").write_text(json.dumps(model_json(), indent=1))
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.run([PY, "-m", "lmi", str(out / "model.json"), "--out", str(out)],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    if proc.returncode != 0:
        pytest.fail(f"python -m lmi failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}")
    return json.loads((out / "design.json").read_text())


def write_generated(design: dict, folder: Path, **kw) -> dict:
    from codegen.export import generate
    from codegen.functions import build_functions

    files = generate(design, build_functions(design, **kw))
    folder.mkdir(parents=True, exist_ok=True)
    for name, text in files.items():
        (folder / name).write_text(text)
    return files


def compile_shared(folder: Path, name: str, extra=(), out: str = "lib.so") -> Path:
    srcs = sorted(str(p) for p in folder.glob("*.c"))
    lib = folder / out
    cmd = ["gcc", *CFLAGS, "-fPIC", "-shared", *extra, "-o", str(lib), *srcs, "-lm"]
    subprocess.run(cmd, check=True, capture_output=True, text=True)
    return lib


class CLib:
    """ctypes view of the generated API."""

    def __init__(self, lib: Path, name: str, n: int, npar: int):
        self.dll = ctypes.CDLL(str(lib))
        self.n, self.nx, self.np = n, 2 * n, npar
        D = ctypes.POINTER(ctypes.c_double)
        for fn in ("controller", "pd_controller", "ct_controller"):
            f = getattr(self.dll, f"{name}_{fn}")
            f.argtypes, f.restype = [D, D, D, D], ctypes.c_int
            setattr(self, fn, self._ctrl(f))
        for fn in ("integral_controller", "pid_controller", "ctpid_controller"):
            f = getattr(self.dll, f"{name}_{fn}")
            f.argtypes, f.restype = [D, D, D, D, D], ctypes.c_int
            setattr(self, fn, self._ctrl_z(f))
        f = getattr(self.dll, f"{name}_integrate")
        f.argtypes, f.restype = [D, D, D, D, ctypes.c_double, D], None
        self._integrate = f
        f = getattr(self.dll, f"{name}_reference")
        f.argtypes, f.restype = [ctypes.c_double, D, D], ctypes.c_int
        self._ref = f
        f = getattr(self.dll, f"{name}_plant_step")
        f.argtypes, f.restype = [D, D, D, D, ctypes.c_double, D], ctypes.c_int
        self._step = f

    @staticmethod
    def _p(a):
        return a.ctypes.data_as(ctypes.POINTER(ctypes.c_double))

    def _ctrl(self, f):
        def call(x, xr, dxr):
            x, xr, dxr = (np.ascontiguousarray(a, dtype=float) for a in (x, xr, dxr))
            u = np.zeros(self.n)
            s = f(self._p(x), self._p(xr), self._p(dxr), self._p(u))
            return u, s
        return call

    def _ctrl_z(self, f):
        def call(x, xr, dxr, z):
            x, xr, dxr, z = (np.ascontiguousarray(a, dtype=float) for a in (x, xr, dxr, z))
            u = np.zeros(self.n)
            s = f(self._p(x), self._p(xr), self._p(dxr), self._p(z), self._p(u))
            return u, s
        return call

    def integrate(self, y, xr, c, limit, dt, z):
        """z after one ``<name>_integrate`` (a new array; ``z`` is not changed)."""
        y, xr, c, limit = (np.ascontiguousarray(a, dtype=float) for a in (y, xr, c, limit))
        out = np.array(z, dtype=float)
        self._integrate(self._p(y), self._p(xr), self._p(c), self._p(limit), float(dt), self._p(out))
        return out

    def reference(self, t):
        xr, dxr = np.zeros(self.nx), np.zeros(self.nx)
        s = self._ref(float(t), self._p(xr), self._p(dxr))
        return xr, dxr, s

    def plant_step(self, x, u, w, p, dt):
        x, u, w, p = (np.ascontiguousarray(a, dtype=float) for a in (x, u, w, p))
        xn = np.zeros(self.nx)
        s = self._step(self._p(x), self._p(u), self._p(w), self._p(p), float(dt), self._p(xn))
        return xn, s


def random_points(design: dict, count: int, seed: int, *, inside: bool = True):
    """x uniform in the domain box (or a 1.5x-wider box), xr near x, dxr moderate."""
    rng = np.random.default_rng(seed)
    dom = design["domain"]
    lo = np.array([dom[s][0] for s in design["state"]])
    hi = np.array([dom[s][1] for s in design["state"]])
    if not inside:
        mid, half = (lo + hi) / 2, (hi - lo) / 2
        lo, hi = mid - 1.5 * half, mid + 1.5 * half
    X = rng.uniform(lo, hi, size=(count, lo.size))
    XR = np.clip(X + rng.normal(0, 0.05, size=X.shape), lo, hi) if inside else X + rng.normal(0, 0.05, X.shape)
    DXR = rng.normal(0, 2.0, size=X.shape)
    return X, XR, DXR


# ----------------------------------------------------------------------------------------------
# fixtures


@pytest.fixture(scope="module")
def design(two_link_build):
    """The shipped two-link design, built once per session (tests/conftest.py; TSFUZZY_DESIGN honoured)."""
    return two_link_build[0]


@pytest.fixture(scope="module")
def fns(design):
    from codegen.functions import build_functions

    return build_functions(design)


@pytest.fixture(scope="module")
def gen(design, tmp_path_factory):
    folder = tmp_path_factory.mktemp("generated")
    files = write_generated(design, folder)
    return folder, files


@pytest.fixture(scope="module")
def clib(gen, fns):
    if not HAVE_GCC:
        pytest.skip("gcc not installed")
    folder, _ = gen
    return CLib(compile_shared(folder, fns.name), fns.name, fns.n, len(fns.p_nominal))


@pytest.fixture(scope="module")
def clib_float(gen, fns, tmp_path_factory):
    if not HAVE_GCC:
        pytest.skip("gcc not installed")
    folder = tmp_path_factory.mktemp("generated_float")
    for f in gen[0].glob("*.[ch]"):
        shutil.copy(f, folder / f.name)
    lib = compile_shared(folder, fns.name, extra=["-Dcasadi_real=float"], out="libf.so")
    return CLib(lib, fns.name, fns.n, len(fns.p_nominal))


def _vm(f, *args):
    out = f(*args)
    out = [out] if isinstance(out, ca.DM) else out
    return [np.array(o, dtype=float).ravel() for o in out]


# ----------------------------------------------------------------------------------------------
# sinc and the translator (need no design)


SINC_POINTS = [0.0, -0.0, 5e-324, 1e-300, -1e-300, 1e-8, -1e-8, 1e-4, -1e-4, 1e-3, -1e-3, 0.5, 3.0,
               4.4934094579, -4.4934094579, 10.0, 1e3]


def _sinc_points():
    sw = 1e-3
    near = [np.nextafter(sw, 0), np.nextafter(sw, 1), -np.nextafter(sw, 0), sw * (1 - 1e-9), sw * (1 + 1e-9)]
    return SINC_POINTS + near + list(np.linspace(-3e-3, 3e-3, 601)) + list(np.geomspace(1e-20, 10, 400))


def _sinc_exact(x):
    import mpmath as mp

    with mp.workdps(50):
        return 1.0 if x == 0 else float(mp.sin(mp.mpf(x)) / mp.mpf(x))


def _ulps(got, want):
    return abs(got - want) / np.spacing(abs(want))


def test_sinc_vm_accuracy_and_no_nan():
    from codegen.translate import sinc

    x = ca.SX.sym("x")
    f = ca.Function("sinc", [x], [sinc(x)])
    for p in _sinc_points():
        got = float(f(p))
        assert np.isfinite(got), p
        assert _ulps(got, _sinc_exact(p)) <= 1.0, (p, got)
    assert float(f(0.0)) == 1.0 and float(f(1e-300)) == 1.0 and float(f(-1e-300)) == 1.0


@needs_gcc
def test_sinc_c_accuracy_and_no_nan(tmp_path):
    """The generated C of sinc (both if_else branches are evaluated) at 0, ±1e-300, ±1e-8, ±1e-4,
    around the switch point and beyond: never NaN, at most 1 ulp from mpmath."""
    from codegen.translate import sinc

    x = ca.SX.sym("x")
    f = ca.Function("t_sinc", [x], [sinc(x)])
    cg = ca.CodeGenerator("t_sinc_cg", {"with_header": False, "verbose": False})
    cg.add(f)
    cg.generate(str(tmp_path) + "/")
    lib = tmp_path / "sinc.so"
    subprocess.run(["gcc", "-std=c99", "-O2", "-fPIC", "-shared", "-o", str(lib),
                    str(tmp_path / "t_sinc_cg.c"), "-lm"], check=True)
    dll = ctypes.CDLL(str(lib))
    D, DP = ctypes.c_double, ctypes.POINTER(ctypes.c_double)
    dll.t_sinc.argtypes = [ctypes.POINTER(DP), ctypes.POINTER(DP), ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int]
    for p in _sinc_points():
        xin, yout = D(p), D(np.nan)
        arg, res = (DP * 1)(ctypes.pointer(xin)), (DP * 1)(ctypes.pointer(yout))
        assert dll.t_sinc(arg, res, None, None, 0) == 0
        assert np.isfinite(yout.value), p
        assert _ulps(yout.value, _sinc_exact(p)) <= 1.0, (p, yout.value)


def test_angle_sums_are_expanded_and_stay_accurate():
    """sin, cos and sinc of a sum of joint angles are translated through sin a cos b + cos a sin b (one
    sine and cosine per angle; SINC_SWITCH's bound). Against mpmath: |sin, cos error| <= 8e-16 for two
    angles (the angles' sines and cosines, two products and a sum, each rounding ~1.1e-16 of a term of
    size <= 1) and 1.5e-15 for three (nested); the sinc of a two-angle sum x within 8e-16/|x| plus its
    rounding above the Taylor switch and within 2 ulps below it (x ~ 0 included); and the sum's own
    sine is not computed: only each angle's sine and cosine."""
    import mpmath as mp
    import sympy as sp

    from codegen.translate import SINC_SWITCH, to_sx

    q1, q2, q3 = sp.symbols("q1 q2 q3")
    syms = {n: ca.SX.sym(n) for n in ("q1", "q2", "q3")}
    exprs = [sp.sinc(q1 + q2), sp.sin(q1 + q2), sp.cos(q1 - q2 + q3), sp.sin(-q1 + q2 + q3)]
    f = ca.Function("f", [syms["q1"], syms["q2"], syms["q3"]], [to_sx(e, syms) for e in exprs])
    rng = np.random.default_rng(5)
    for j in range(3000):
        v = rng.uniform(-np.pi, np.pi, 3)
        if j % 3 == 0:   # the sum near 0 and around the switch
            v[1] = -v[0] + rng.choice([-1, 1]) * rng.choice([1e-9, 1e-4, SINC_SWITCH * 0.999,
                                                             SINC_SWITCH * 1.001, 0.3])
        got = [float(t) for t in f(*v)]
        with mp.workdps(40):
            a, b, c = (mp.mpf(float(t)) for t in v)
            s12 = mp.mpf(float(v[0] + v[1]))       # the sum as the double the code forms
            want = [mp.mpf(1) if s12 == 0 else mp.sin(s12) / s12, mp.sin(a + b), mp.cos(a - b + c),
                    mp.sin(-a + b + c)]
            err = [float(abs(mp.mpf(x) - y)) for x, y in zip(got, want)]
        ws = abs(float(want[0]))
        if abs(float(s12)) < SINC_SWITCH:          # the Taylor branch: a couple of ulps
            assert err[0] <= 2 * np.spacing(ws), (v, got[0])
        else:   # the expanded sine's absolute error over |x|, plus the quotient's own rounding
            assert err[0] <= 8e-16 / abs(float(s12)) + 2.3e-16 * ws, (v, got[0])
        assert err[1] <= 8e-16
        assert err[2] <= 1.5e-15 and err[3] <= 1.5e-15   # three angles: two nested expansions
    g = ca.Function("g", [syms["q1"], syms["q2"]], [to_sx(sp.sinc(q1 + q2) + sp.cos(q2), syms)])
    trig = [g.instruction_id(k) for k in range(g.n_instructions())
            if g.instruction_id(k) in (ca.OP_SIN, ca.OP_COS)]
    # sin q1, cos q1, sin q2, cos q2 (gcc pairs them into sincos); unexpanded it would be sin(q1 + q2), cos q2
    assert sorted(trig) == sorted([ca.OP_SIN, ca.OP_COS] * 2)


def test_translator_matches_sympy():
    """Every descriptor and dynamics string of model.json: translate() vs sympy at random points."""
    import sympy as sp

    from codegen.translate import translate

    m = model_json()
    names = m["state"] + m["dynamics"]["params"]
    rng = np.random.default_rng(3)
    texts = [t for row in m["descriptor"]["E"] + m["descriptor"]["A"] for t in row]
    texts += [p["expr"] for p in m["premises"]] + [t for row in m["dynamics"]["M"] for t in row]
    texts += m["dynamics"]["Cdq"] + m["dynamics"]["G"]
    syms = {n: ca.SX.sym(n) for n in names}
    for text in texts:
        e = sp.sympify(text, locals={"sinc": sp.Function("sinc"), **{n: sp.Symbol(n) for n in names}})
        f_sp = sp.lambdify([sp.Symbol(n) for n in names], e, modules=[{"sinc": lambda v: np.sinc(v / np.pi)}, "numpy"])
        f_ca = ca.Function("f", [syms[n] for n in names], [translate(text, syms)])
        for _ in range(20):
            vals = rng.uniform(-3, 3, len(names))
            want = float(f_sp(*vals))
            assert abs(float(f_ca(*vals)) - want) <= 1e-13 * (1 + abs(want)), text
    from tsfuzzy.errors import CodegenError

    with pytest.raises(CodegenError):
        translate("foo(q1)", {"q1": ca.SX.sym("q1")})
    with pytest.raises(CodegenError):
        translate("q1 + zz", {"q1": ca.SX.sym("q1")})


# ----------------------------------------------------------------------------------------------
# C controller vs CasADi VM vs numpy


@needs_gcc
def test_c_controller_equals_vm(fns, clib, design):
    X, XR, DXR = random_points(design, 2000, seed=1)
    for which, cf in (("controller", clib.controller), ("pd", clib.pd_controller),
                      ("computed_torque", clib.ct_controller)):
        f = getattr(fns, which)
        for x, xr, dxr in zip(X, XR, DXR):
            u_vm, s_vm = _vm(f, x, xr, dxr)
            u_c, s_c = cf(x, xr, dxr)
            assert s_c == int(s_vm[0]) == 0
            assert np.all(np.abs(u_c - u_vm) <= 1e-12 * (1 + np.abs(u_vm))), (which, x, u_c, u_vm)
    Z = np.random.default_rng(11).normal(0, 0.01, (len(X), fns.n))  # rad s
    for which, cf in (("integral_controller", clib.integral_controller), ("pid", clib.pid_controller),
                      ("ct_pid", clib.ctpid_controller)):
        f = getattr(fns, which)
        for x, xr, dxr, z in zip(X[:500], XR, DXR, Z):
            u_vm, s_vm = _vm(f, x, xr, dxr, z)
            u_c, s_c = cf(x, xr, dxr, z)
            assert s_c == int(s_vm[0]) == 0
            assert np.all(np.abs(u_c - u_vm) <= 1e-12 * (1 + np.abs(u_vm))), (which, x, u_c, u_vm)


@needs_gcc
def test_integral_controller_at_z_zero_is_the_controller(design, fns, clib):
    """<name>_integral_controller gives <name>_controller's u bit for bit at z = 0, and at any z exactly
    when the design has no integral gains (<NAME>_INTEGRAL 0; the shipped design has them, so a z moves
    u); the baselines with integral action at z = 0 are their PD parts: pid is the PD with pid_kp,
    pid_kd, and a z moves u by -Ki z."""
    integral = bool(np.any(design.get("integral_gains") or 0))
    assert fns.integral == integral
    X, XR, DXR = random_points(design, 300, seed=12)
    n = fns.n
    z = np.array([0.02, -0.01][:n] + [0.0] * (n - 2))
    for x, xr, dxr in zip(X, XR, DXR):
        u0, s0 = clib.controller(x, xr, dxr)
        u, s = clib.integral_controller(x, xr, dxr, np.zeros(n))
        assert s == s0 and np.array_equal(u, u0)
        u, s = clib.integral_controller(x, xr, dxr, z)
        assert s == s0 and np.array_equal(u, u0) != integral
        u_pid0, _ = clib.pid_controller(x, xr, dxr, np.zeros(n))
        u_pid, _ = clib.pid_controller(x, xr, dxr, z)
        np.testing.assert_allclose(u_pid0 - u_pid, np.asarray(fns.baselines["pid_ki"]) * z, rtol=1e-9)
        e = x - xr
        u_pd, _ = clib.pd_controller(x, xr, dxr)
        kp, kd = (np.asarray(fns.baselines[k]) for k in ("pd_kp", "pd_kd"))
        pkp, pkd = (np.asarray(fns.baselines[k]) for k in ("pid_kp", "pid_kd"))
        np.testing.assert_allclose(u_pid0, u_pd + (kp - pkp) * e[:n] + (kd - pkd) * e[n:], rtol=1e-9, atol=1e-9)


@needs_gcc
def test_integral_gains_of_a_hand_made_design(design, tmp_path):
    """A design with nonzero integral_gains: <NAME>_INTEGRAL = 1, and <name>_integral_controller (VM and C)
    equals u_ff - F e - K z with the rule weights, F and K blended in numpy (codegen.reference_np);
    a wrong shape is exit 4 naming integral_gains."""
    from codegen.functions import build_functions
    from codegen.reference_np import NumpyController
    from tsfuzzy.errors import CodegenError

    n = int(design["n"])
    F = np.array(design["gains"], dtype=float)
    rng = np.random.default_rng(13)
    K = rng.uniform(-1.0, 1.0, F.shape[:2] + (n, n)) * 1e4  # differs at every rule pair: the full blend
    mine = {**design, "integral_gains": K.tolist()}
    fns = build_functions(mine)
    assert fns.integral
    files = write_generated(mine, tmp_path / "gen")
    assert f"#define {fns.name.upper()}_INTEGRAL 1\n" in files[f"{fns.name}.h"]
    lib = CLib(compile_shared(tmp_path / "gen", fns.name), fns.name, n, len(fns.p_nominal))
    ref = NumpyController(design)
    X, XR, DXR = random_points(design, 300, seed=14)
    Z = rng.normal(0, 0.01, (len(X), n))
    for x, xr, dxr, z in zip(X, XR, DXR, Z):
        u_pd, s = ref(x, xr, dxr)  # u_ff - F e
        h, v = ref.memberships(x)
        want = u_pd - np.einsum("i,k,ikrc->rc", h, v, K) @ z
        u_vm, s_vm = _vm(fns.integral_controller, x, xr, dxr, z)
        assert int(s_vm[0]) == s == 0
        assert np.all(np.abs(u_vm - want) <= 1e-10 * (1 + np.abs(want))), (x, u_vm, want)
        u_c, s_c = lib.integral_controller(x, xr, dxr, z)
        assert s_c == 0 and np.all(np.abs(u_c - u_vm) <= 1e-12 * (1 + np.abs(u_vm)))
        u0, _ = lib.controller(x, xr, dxr)  # <name>_controller is the law at z = 0, K plays no part
        assert np.all(np.abs(u0 - u_pd) <= 1e-10 * (1 + np.abs(u_pd)))
    with pytest.raises(CodegenError, match="integral_gains"):
        build_functions({**design, "integral_gains": K[..., :1].tolist()})


@needs_gcc
def test_integrate_holds_while_saturated(clib, fns):
    """<name>_integrate: z_j += dt (y_j - xr_j) where |c_j| < limit_j, else held (at the limit, beyond
    it, a NaN command); inf = no limit; operation for operation the Python twin's."""
    from harness.simulate import integrate

    n, nx = fns.n, 2 * fns.n
    rng = np.random.default_rng(15)
    for _ in range(200):
        y, xr = rng.normal(0, 1, nx), rng.normal(0, 1, nx)
        z = rng.normal(0, 0.1, n)
        lim = rng.choice([5.0, 50.0, np.inf], n)
        c = rng.choice([-60.0, -50.0, -5.0, -4.0, 0.0, 4.0, 5.0, 50.0, 60.0, np.nan], n)
        dt = float(rng.choice([1e-3, 2e-3]))
        got = clib.integrate(y, xr, c, lim, dt, z)
        assert np.array_equal(got, integrate(y, xr, c, lim, dt, z))
        free = np.abs(c) < lim
        assert np.array_equal(got[~free], z[~free])  # held: at or beyond the limit, or NaN
        assert np.array_equal(got[free], z[free] + dt * (y[:n] - xr[:n])[free])


@needs_gcc
def numpy_gap(design: dict, clib, count: int, seed: int) -> float:
    """Largest relative difference ``|u_C − u_numpy| / (1 + |u_numpy|)`` of the compiled controller and
    the numpy twin of design.json (:class:`codegen.reference_np.NumpyController`) over ``count`` random
    points inside the domain, where both must report status 0."""
    from codegen.reference_np import NumpyController

    ref = NumpyController(design)
    X, XR, DXR = random_points(design, count, seed=seed)
    worst = 0.0
    for x, xr, dxr in zip(X, XR, DXR):
        u_np, s_np = ref(x, xr, dxr)
        u_c, s_c = clib.controller(x, xr, dxr)
        assert s_c == s_np == 0
        worst = max(worst, float(np.max(np.abs(u_c - u_np) / (1 + np.abs(u_np)))))
    return worst


def test_c_controller_equals_numpy_reference(design, clib):
    from codegen.reference_np import NumpyController

    worst = numpy_gap(design, clib, 10_000, seed=2)
    assert worst <= 1e-10, worst
    ref = NumpyController(design)
    # outside the domain both clamp the same way
    X, XR, DXR = random_points(design, 500, seed=5, inside=False)
    for x, xr, dxr in zip(X, XR, DXR):
        u_np, s_np = ref(x, xr, dxr)
        u_c, s_c = clib.controller(x, xr, dxr)
        assert s_c == s_np
        assert np.all(np.abs(u_c - u_np) <= 1e-10 * (1 + np.abs(u_np)))


@needs_gcc
def test_status_nonfinite_and_outside(design, clib, fns):
    X, XR, DXR = random_points(design, 50, seed=4)
    rng = np.random.default_rng(9)
    fcs = (clib.controller, clib.pd_controller, clib.ct_controller)
    fzs = (clib.integral_controller, clib.pid_controller, clib.ctpid_controller)
    for x, xr, dxr in zip(X, XR, DXR):
        for bad in (np.nan, np.inf, -np.inf, 1e39):
            args = [x.copy(), xr.copy(), dxr.copy()]
            args[rng.integers(3)][rng.integers(x.size)] = bad
            for cf in fcs:
                u, s = cf(*args)
                assert s == 2 and np.all(u == 0.0)
            for cf in fzs:
                u, s = cf(*args, np.zeros(fns.n))
                assert s == 2 and np.all(u == 0.0)
            zbad = np.zeros(fns.n)
            zbad[rng.integers(fns.n)] = bad
            for cf in fzs:  # the integral state is an input like the others
                u, s = cf(x, xr, dxr, zbad)
                assert s == 2 and np.all(u == 0.0)
            u, s = _vm(fns.controller, *args)
            assert s[0] == 2 and np.all(u == 0.0)
    lo = np.array([design["domain"][s][0] for s in design["state"]])
    hi = np.array([design["domain"][s][1] for s in design["state"]])
    for j in range(lo.size):
        for edge, sign in ((hi, 1), (lo, -1)):
            x = (lo + hi) / 2
            x[j] = edge[j] + sign * 0.3 * (hi[j] - lo[j])
            for cf in fcs:
                u, s = cf(x, x, np.zeros_like(x))
                assert s == 1 and np.all(np.isfinite(u))
            x[j] = edge[j]  # on the boundary: inside
            assert clib.controller(x, x, np.zeros_like(x))[1] == 0


@needs_gcc
def test_float_build_within_tolerance(design, clib, clib_float):
    """Tolerance: float rounds every input to eps = 2^-24 relative, so u moves by about
    eps (‖F‖∞ ‖(x, xr)‖∞ + ‖E‖ ‖dxr‖ + |u|) even with exact arithmetic; allow 8x that."""
    X, XR, DXR = random_points(design, 2000, seed=6)
    eps = 2.0 ** -24
    gain = np.abs(np.array(design["gains"])).sum(axis=-1).max()  # max row sum over all F_ik
    worst = 0.0
    for x, xr, dxr in zip(X, XR, DXR):
        ud, sd = clib.controller(x, xr, dxr)
        uf, sf = clib_float.controller(x, xr, dxr)
        assert sd == sf
        scale = eps * (1 + gain * max(np.abs(x).max(), np.abs(xr).max()) + 10 * np.abs(dxr).max()
                       + np.abs(ud).max())
        worst = max(worst, float(np.abs(uf - ud).max() / scale))
    assert worst <= 8.0, worst
    for t in np.linspace(0, 20, 50):
        a, b = clib.reference(t)[0], clib_float.reference(t)[0]
        assert np.max(np.abs(a - b)) <= 2e-5
    # beyond FLT_MAX is tested on the double inputs before the conversion: the same status, u = 0
    for bad in (np.nan, np.inf, -np.inf, 1e39, -3.5e38, 1e300):
        for k in range(3 * x.size):
            args = [x.copy(), xr.copy(), dxr.copy()]
            args[k // x.size][k % x.size] = bad
            for lib in (clib, clib_float):
                u, s = lib.controller(*args)
                assert s == 2 and np.all(u == 0.0)
        assert clib_float.reference(bad)[2] == 2
        ubad = np.zeros(clib_float.n)
        ubad[0] = bad
        for lib in (clib, clib_float):
            xn, s = lib.plant_step(x, ubad, np.zeros(lib.n), np.ones(lib.np), 1e-3)
            assert s == 2 and np.all(np.isnan(xn))


# ----------------------------------------------------------------------------------------------
# plant and reference


@needs_gcc
def test_plant_step_c_equals_vm_and_mismatch(fns, clib, design):
    rng = np.random.default_rng(7)
    p0 = np.array(fns.p_nominal)
    X, _, _ = random_points(design, 300, seed=8)
    for x in X:
        u, w = rng.normal(0, 5, fns.n), rng.normal(0, 0.5, fns.n)
        p = p0 * rng.uniform(0.5, 1.5, p0.size)
        xn_vm = _vm(fns.plant_step, x, u, w, p, 1e-3)[0]
        xn_c, s = clib.plant_step(x, u, w, p, 1e-3)
        assert s == 0 and np.all(np.abs(xn_c - xn_vm) <= 1e-12 * (1 + np.abs(xn_vm)))
    # the plant is the exact dynamics: M q̈ = u + w − C·dq − G − Fv·dq
    x, u, w = X[0], np.array([1.0, -2.0]), np.array([0.3, 0.1])
    xd = _vm(fns.plant_rhs, x, u, w, p0)[0]
    assert np.allclose(xd[:fns.n], x[fns.n:], rtol=0, atol=0)
    # RK4 is 4th order: halving dt shrinks the one-step error (against 16 substeps) towards 2^5 = 32x
    fine = fns.plant_step  # 1 substep
    from codegen.functions import build_functions

    ref16 = build_functions(design, substeps=16).plant_step
    e1 = np.abs(_vm(fine, x, u, w, p0, 0.005)[0] - _vm(ref16, x, u, w, p0, 0.005)[0]).max()
    e2 = np.abs(_vm(fine, x, u, w, p0, 0.0025)[0] - _vm(ref16, x, u, w, p0, 0.0025)[0]).max()
    assert e1 / e2 > 20


def test_reference_consistency_and_kinematics(fns, design):
    """ẋ_r[1..n] = x_r[n+1..2n] exactly; ẋ_r matches finite differences of x_r; the path is the
    forward kinematics of q_r; the reference stays inside the domain."""
    info = fns.reference_info
    n = fns.n
    ts = np.linspace(-0.5, info.get("t_end", 20.0) + 1.0, 1500)
    h = 1e-5
    lo = np.array([design["domain"][s][0] for s in design["state"]])
    hi = np.array([design["domain"][s][1] for s in design["state"]])
    for t in ts:
        xr, dxr = _vm(fns.reference, t)
        assert np.array_equal(dxr[:n], xr[n:])
        xp, xm = _vm(fns.reference, t + h)[0], _vm(fns.reference, t - h)[0]
        assert np.allclose((xp - xm) / (2 * h), dxr, atol=1e-6)
        assert np.all(xr >= lo) and np.all(xr <= hi)
    assert np.allclose(_vm(fns.reference, 0.0)[1], 0.0)  # starts at rest (zero initial error possible)
    if info["kind"] == "path":
        L1, L2 = info["link_lengths"]
        from codegen.reference import path_point

        t = ca.SX.sym("t")
        P = ca.Function("P", [t], [ca.vertcat(*path_point(info, t))])
        for tk in ts[::10]:
            q = _vm(fns.reference, tk)[0][:2]
            fk = np.array([L1 * np.sin(q[0]) + L2 * np.sin(q[0] + q[1]),
                           -L1 * np.cos(q[0]) - L2 * np.cos(q[0] + q[1])])
            assert np.allclose(fk, np.array(P(tk)).ravel(), atol=1e-12)
            assert (q[1] < 0) == (info["elbow"] == "up")


@needs_gcc
def test_reference_c_equals_vm(fns, clib):
    for t in np.linspace(-1, 21, 400):
        xr, dxr = _vm(fns.reference, t)
        cx, cd, s = clib.reference(t)
        assert s == 0 and np.allclose(cx, xr, rtol=1e-12, atol=1e-12) and np.allclose(cd, dxr, rtol=1e-12, atol=1e-12)
        assert np.array_equal(cd[:fns.n], cx[fns.n:])  # consistent, as the controller header requires
    for bad in (np.nan, np.inf, -np.inf, 1e39, -1e300):
        cx, cd, s = clib.reference(bad)
        assert s == 2 and np.all(cx == 0.0) and np.all(cd == 0.0)


def test_feedforward_drops_only_the_vanishing_upper_rows(design, fns):
    """DESIGN item 5: the upper rows of E ẋ_r − A x_r are ẋ_r[1..n] − x_r[n+1..2n] (E = diag(I, M),
    A = [0 I; A21 A22] at every vertex), so the controller may and does ignore them: with the
    reference consistent at 1500 t (test above) nothing is lost, and dxr[0..n-1] is never read. A
    design.json of another structure is refused (exit 4)."""
    from codegen.functions import build_functions
    from tsfuzzy.errors import CodegenError

    n = fns.n
    E, A = np.array(design["E_vertices"]), np.array(design["A_vertices"])
    I, Z = np.eye(n), np.zeros((n, n))
    assert np.array_equal(E[:, :n, :], np.broadcast_to(np.hstack([I, Z]), E[:, :n, :].shape))
    assert np.array_equal(A[:, :n, :], np.broadcast_to(np.hstack([Z, I]), A[:, :n, :].shape))
    X, XR, DXR = random_points(design, 200, seed=11)
    rng = np.random.default_rng(12)
    for f in (fns.controller, fns.pd, fns.computed_torque):
        for x, xr, dxr in zip(X, XR, DXR):
            other = dxr.copy()
            other[:n] += rng.normal(0, 1.0, n)  # inconsistent upper half
            u1, s1 = _vm(f, x, xr, dxr)
            u2, s2 = _vm(f, x, xr, other)
            assert np.array_equal(u1, u2) and s1[0] == s2[0]
    bad = copy.deepcopy(design)
    bad["E_vertices"][0][0][1] = 0.5
    with pytest.raises(CodegenError, match="upper rows"):
        build_functions(bad)


@pytest.mark.slow
def test_sines_reference_for_three_links():
    """n ≠ 2: the joint-space sines reference; consistent and differentiated by CasADi."""
    from codegen.reference import reference_function

    m3 = copy.deepcopy(model_json("models/three_link.toml"))
    m3["scenario"]["reference"] = {"amplitude": [0.3, 0.2, 0.1], "frequency": 0.25, "phase": [0, 1, 2]}
    f, info = reference_function(m3)
    assert info["kind"] == "sines"
    for t in np.linspace(0, 5, 30):
        xr, dxr = _vm(f, t)
        assert np.array_equal(dxr[:3], xr[3:])
        assert np.isclose(xr[0], 0.3 * np.sin(2 * np.pi * 0.25 * t))
        assert np.isclose(dxr[3], -0.3 * (2 * np.pi * 0.25) ** 2 * np.sin(2 * np.pi * 0.25 * t))


def _run_cli(design: dict, tmp_path: Path, *extra):
    (tmp_path / "d.json").write_text(json.dumps(design))
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run([PY, "-m", "codegen", str(tmp_path / "d.json"), "--out", str(tmp_path / "out"), *extra],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)


def _with_scenario(design: dict, table: str, values: dict) -> dict:
    d = copy.deepcopy(design)
    d.setdefault("scenario", {})[table] = {**d["scenario"].get(table, {}), **values}
    return d


def test_bad_reference_and_baseline_options_exit_2(tmp_path):
    """Unreachable path, a path through the singularity, unknown keys, bad values: exit 2, named.
    Checked on a model.json with placeholder zero gains (the options are read before any C)."""
    m = copy.deepcopy(model_json())
    m["gains"] = np.zeros((m["rules"]["A"], m["rules"]["E"], m["n"], 2 * m["n"])).tolist()
    cases = [
        (_with_scenario(m, "reference", {"start": [0.9, -0.6]}), r"t = 0\.000 s, point \(0\.9, -0\.6\) m, is unreachable"),
        (_with_scenario(m, "reference", {"start": [0.0, -0.01], "sideways": 0.0, "perpendicular": 0.0,
                                         "radius": 0.0}), r"singularity"),
        (_with_scenario(m, "reference", {"radius": 0.6}), r"unreachable|singularity"),
        (_with_scenario(m, "reference", {"bogus": 1}), r"\[scenario\.reference\]\.bogus"),
        (_with_scenario(m, "reference", {"elbow": "left"}), r"\[scenario\.reference\]\.elbow"),
        (_with_scenario(m, "reference", {"durations": [1, 0, 1]}), r"\[scenario\.reference\]\.durations"),
        (_with_scenario(m, "baselines", {"pd_kq": 3}), r"\[scenario\.baselines\]\.pd_kq"),
        (_with_scenario(m, "baselines", {"pd_kp": "a lot"}), r"\[scenario\.baselines\]\.pd_kp"),
        (_with_scenario(m, "baselines", {"pid_ki": -1.0}), r"\[scenario\.baselines\]\.pid_ki"),
        (_with_scenario(m, "baselines", {"ctpid_kd": [1.0, 2.0, 3.0]}), r"\[scenario\.baselines\]\.ctpid_kd"),
    ]
    from codegen.functions import build_functions
    from tsfuzzy.errors import ModelError

    for d, pattern in cases:
        with pytest.raises(ModelError, match=pattern):
            build_functions(d)
    proc = _run_cli(cases[0][0], tmp_path, "--no-compile")
    assert proc.returncode == 2 and "unreachable" in proc.stderr and "t = 0.000 s" in proc.stderr
    assert not (tmp_path / "out").exists()
    proc = _run_cli(m | {"gains": [[[[0.0]]]]}, tmp_path, "--no-compile")
    assert proc.returncode == 4 and "gains" in proc.stderr


def test_bad_options_and_files_exit_2(tmp_path):
    """--substeps 0, a design without gains (a model.json), a missing or unreadable design file: all
    exit 2 (bad option or file), writing nothing; load_design is one function, public in functions."""
    import codegen.__main__ as cli_main
    from codegen.functions import build_functions, load_design
    from tsfuzzy.errors import ModelError

    assert cli_main.load_design is load_design
    m = copy.deepcopy(model_json())
    m.pop("gains", None)
    with pytest.raises(ModelError, match="gains"):
        build_functions(m)
    proc = _run_cli(m, tmp_path, "--no-compile")
    assert proc.returncode == 2 and "gains" in proc.stderr, proc.stderr
    m["gains"] = np.zeros((m["rules"]["A"], m["rules"]["E"], m["n"], 2 * m["n"])).tolist()
    with pytest.raises(ModelError, match="substeps"):
        build_functions(m, substeps=0)
    for bad in ("0", "-1", "two"):
        proc = _run_cli(m, tmp_path, "--no-compile", "--substeps", bad)
        assert proc.returncode == 2 and "substeps" in proc.stderr, proc.stderr
    assert not (tmp_path / "out").exists()
    (tmp_path / "broken.json").write_text("{ not json")
    (tmp_path / "list.json").write_text("[1, 2]")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    for path, pattern in ((tmp_path / "nothere.json", "no such design file"),
                          (tmp_path / "broken.json", "not a readable JSON"),
                          (tmp_path / "list.json", "not an object")):
        with pytest.raises(ModelError, match=pattern):
            load_design(path)
        proc = subprocess.run([PY, "-m", "codegen", str(path), "--out", str(tmp_path / "out"), "--no-compile"],
                              cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
        assert proc.returncode == 2 and pattern in proc.stderr, proc.stderr
    assert not (tmp_path / "out").exists()


# ----------------------------------------------------------------------------------------------
# the generated folder


def _snapshot(folder: Path) -> dict:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _cli_in_process(argv) -> int:
    from codegen.__main__ import main
    from tsfuzzy.cli import run

    return run(main, [str(a) for a in argv])


def test_cli_replaces_the_whole_folder(design, tmp_path):
    """A successful run swaps generated/<name>/ as a whole: a stale file of an earlier run is gone.
    A non-empty --out that is not an earlier generation of the model is refused (exit 2, untouched)."""
    (tmp_path / "d.json").write_text(json.dumps(design))
    out = tmp_path / "gen" / design["name"]
    assert _cli_in_process([tmp_path / "d.json", "--out", out, "--no-compile"]) == 0
    first = _snapshot(out)
    (out / f"{design['name']}_cg_old_function.c").write_text("/* from an earlier run */\n")
    (out / "sub").mkdir()
    (out / "sub" / "stale.o").write_bytes(b"\0")
    assert _cli_in_process([tmp_path / "d.json", "--out", out, "--no-compile"]) == 0
    assert _snapshot(out) == first
    assert sorted(p.name for p in out.parent.iterdir()) == [design["name"]]  # no temporary folder left
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("not generated")
    assert _cli_in_process([tmp_path / "d.json", "--out", foreign, "--no-compile"]) == 2
    assert _snapshot(foreign) == {"notes.txt": b"not generated"}


@needs_gcc
def test_failed_compilation_leaves_the_folder_untouched(design, tmp_path, monkeypatch, capsys):
    """The gcc check fails (a compiler flag that breaks every compile is injected): exit 4, and the
    existing generated folder keeps exactly its files and bytes; no temporary folder is left."""
    import codegen.__main__ as cli_main

    (tmp_path / "d.json").write_text(json.dumps(design))
    out = tmp_path / "gen" / design["name"]
    assert _cli_in_process([tmp_path / "d.json", "--out", out, "--no-compile"]) == 0
    (out / "extra.txt").write_text("kept on failure\n")
    before = _snapshot(out)
    monkeypatch.setattr(cli_main, "CFLAGS", [*cli_main.CFLAGS, "-include", str(tmp_path / "missing.h")])
    capsys.readouterr()
    assert _cli_in_process([tmp_path / "d.json", "--out", out, "--substeps", "2"]) == 4
    assert "missing.h" in capsys.readouterr().err
    assert _snapshot(out) == before
    assert sorted(p.name for p in out.parent.iterdir()) == [design["name"]]


def test_generation_is_deterministic(design, gen, tmp_path):
    """A second generation in a fresh process (other hash seed) gives byte-identical files."""
    _, files = gen
    env = {**os.environ, "PYTHONPATH": str(ROOT), "PYTHONHASHSEED": "12345"}
    (tmp_path / "d.json").write_text(json.dumps(design))
    proc = subprocess.run([PY, "-m", "codegen", str(tmp_path / "d.json"), "--out", str(tmp_path / "out"),
                           "--no-compile"], cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    fresh = {p.name: p.read_text() for p in sorted((tmp_path / "out").iterdir())}
    assert fresh == files
    text = "".join(files.values())
    assert not re.search(r"20\d\d-\d\d-\d\d|\d\d:\d\d:\d\d", text)  # no timestamps


def test_committed_generated_folder_is_fresh(design, tmp_path):
    """generated/two_link/ (committed) equals a fresh generation from models/two_link.toml."""
    kind, info = design_source()
    if kind != "lmi":
        pytest.skip(info if kind is None else "TSFUZZY_DESIGN set: the committed folder is of the real design")
    committed = ROOT / "generated" / "two_link"
    assert committed.is_dir(), "generated/two_link/ is not committed; run make pipeline"
    files = write_generated(design, tmp_path / "fresh")
    have = {p.name: p.read_text() for p in committed.iterdir() if p.is_file()}
    assert sorted(have) == sorted(files)
    for name in files:
        assert have[name] == files[name], f"{name} differs from a fresh generation"


@needs_gcc
def test_every_file_compiles_cleanly_without_mutable_state(gen, tmp_path):
    folder, files = gen
    for src in sorted(folder.glob("*.c")):
        for extra in ([], ["-Dcasadi_real=float"]):
            obj = tmp_path / (src.stem + ("_f" if extra else "") + ".o")
            proc = subprocess.run(["gcc", *CFLAGS, *extra, "-c", str(src), "-o", str(obj)],
                                  capture_output=True, text=True)
            assert proc.returncode == 0, proc.stderr
            assert proc.stderr == ""
            syms = subprocess.run(["nm", str(obj)], capture_output=True, text=True, check=True).stdout
            writable = [ln for ln in syms.splitlines() if re.search(r" [BbDdCc] ", ln)]
            assert not writable, f"mutable static data in {src.name}: {writable}"
            undefined = {ln.split()[-1] for ln in syms.splitlines() if " U " in ln}
            assert not undefined & {"malloc", "calloc", "realloc", "free"}, f"heap use in {src.name}"
            # external linkage only for the API (<name>.c) and CasADi's exported entry points
            defined = {ln.split()[-1] for ln in syms.splitlines() if re.search(r" [TRDB] ", ln)}
            exported = set(re.findall(r"^(?:CASADI_SYMBOL_EXPORT |int |void )[^(=;]*?\b(\w+)\(", src.read_text(), re.M))
            assert defined <= exported, f"external symbols in {src.name} beyond the API: {defined - exported}"
            if "_cg_" in src.name:
                assert not any(re.search(r"_cg_\w+_(fabs|sq|fmin|fmax|sign|f\d+|s\d+)$", d) for d in defined)
    # every internal CasADi symbol carries its file's name: the objects link together
    objs = [str(p) for p in tmp_path.glob("*.o") if not p.stem.endswith("_f")]
    main = tmp_path / "main.c"
    name = next(f for f in files if f.endswith(".h") and "_cg_" not in f)[:-2]
    main.write_text(f'#include "{name}.h"\nint main(void) {{ double t = 0.0, xr[{name.upper()}_NX], '
                    f'dxr[{name.upper()}_NX]; return {name}_reference(t, xr, dxr); }}\n')
    proc = subprocess.run(["gcc", *CFLAGS, f"-I{folder}", str(main), *objs, "-lm", "-o", str(tmp_path / "m")],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert subprocess.run([str(tmp_path / "m")]).returncode == 0


def stack_usage(folder: Path, tmp: Path, name: str) -> dict[str, int]:
    """Bytes of stack per API function (gcc -O2 -fstack-usage): wrapper frame + CasADi frames."""
    su: dict[str, int] = {}
    for src in sorted(folder.glob("*.c")):
        subprocess.run(["gcc", *CFLAGS, "-fstack-usage", "-c", str(src), "-o", str(tmp / (src.stem + ".o"))],
                       check=True, cwd=tmp)
        for line in (tmp / (src.stem + ".su")).read_text().splitlines():
            loc, size, kind = line.rsplit("\t", 2)
            su[loc.rsplit(":", 1)[-1]] = int(size)
    out = {}
    for fn in ("controller", "pd_controller", "ct_controller", "reference", "plant_step"):
        cg = f"{name}_cg_{fn}"
        out[fn] = su.get(f"{name}_{fn}", 0) + su.get(cg, 0) + su.get(f"{cg}_f0", 0)
    return out


@needs_gcc
def test_stack_and_work_sizes_under_4k(gen, fns, tmp_path):
    folder, files = gen
    sizes = stack_usage(folder, tmp_path, fns.name)
    work = int(re.search(rf"#define {fns.name.upper()}_WORK_BYTES (\d+)", files[f"{fns.name}.h"]).group(1))
    assert work < 4096
    for fn, b in sizes.items():
        assert b < 4096, (fn, b)


@needs_gcc
@pytest.mark.slow
def test_asan_ubsan_fuzz(gen, fns, design, tmp_path):
    """The C API under -fsanitize=address,undefined with 3000 random inputs (in and far outside the
    domain, huge, tiny, NaN, Inf): no sanitizer report, status and finiteness as documented."""
    folder, _ = gen
    name, N, nx, n = fns.name, fns.name.upper(), 2 * fns.n, fns.n
    lo = [design["domain"][s][0] for s in design["state"]]
    hi = [design["domain"][s][1] for s in design["state"]]
    fuzz = tmp_path / "fuzz.c"
    fuzz.write_text(f"""
#include "{name}.h"
#include <math.h>
#include <stdio.h>
#include <stdint.h>
static uint64_t s = 88172645463325252ULL;
static double rnd(void) {{ s ^= s << 13; s ^= s >> 7; s ^= s << 17; return (double)(s >> 11) / 9007199254740992.0; }}
static double pick(double lo, double hi, int mode) {{
  double r = rnd();
  switch (mode) {{
    case 0: return lo + (hi - lo) * r;
    case 1: return 10.0 * (lo + (hi - lo) * r);
    case 2: return r < 0.5 ? (r - 0.25) * 4e30 : (r - 0.75) * 4e300;  /* also beyond FLT_MAX */
    case 3: return (r - 0.5) * 1e-300;
    default: return r < 0.3 ? NAN : (r < 0.6 ? INFINITY : -INFINITY);
  }}
}}
int main(void) {{
  static const double lo[{nx}] = {{ {", ".join(map(repr, lo))} }}, hi[{nx}] = {{ {", ".join(map(repr, hi))} }};
  const double p[{N}_NP] = {N}_P_NOMINAL;
  int k, j, bad = 0;
  for (k = 0; k < 3000; ++k) {{
    double x[{nx}], xr[{nx}], dxr[{nx}], u[{n}], xn[{nx}], t;
    int mode = k % 5, nonfinite = 0, outside = 0, st, f;
    for (j = 0; j < {nx}; ++j) {{
      int mj = (mode == 4 && rnd() < 0.7) ? 0 : mode;
      x[j] = pick(lo[j], hi[j], mj); xr[j] = pick(lo[j], hi[j], mj); dxr[j] = pick(-5, 5, mj);
      if (!(fabs(x[j]) <= 3.4028234663852886e38) || !(fabs(xr[j]) <= 3.4028234663852886e38)
          || !(fabs(dxr[j]) <= 3.4028234663852886e38)) nonfinite = 1;
      if (!(x[j] >= lo[j] && x[j] <= hi[j])) outside = 1;
    }}
    for (f = 0; f < 3; ++f) {{
      st = f == 0 ? {name}_controller(x, xr, dxr, u) : f == 1 ? {name}_pd_controller(x, xr, dxr, u)
                                                             : {name}_ct_controller(x, xr, dxr, u);
      for (j = 0; j < {n}; ++j) if (!isfinite(u[j])) {{ printf("non-finite u at %d\\n", k); bad = 1; }}
      if (nonfinite && st != {N}_STATUS_NONFINITE) {{ printf("status %d for non-finite input at %d\\n", st, k); bad = 1; }}
      if (!nonfinite && mode <= 1 && st != (outside ? {N}_STATUS_OUTSIDE : 0)) {{ printf("status %d at %d\\n", st, k); bad = 1; }}
      if (st == {N}_STATUS_NONFINITE) for (j = 0; j < {n}; ++j) if (u[j] != 0.0) bad = 1;
    }}
    t = pick(-5, 25, mode);
    st = {name}_reference(t, xr, dxr);
    if (fabs(t) <= 3.4028234663852886e38 && st != 0) bad = 1;
    if (!(fabs(t) <= 3.4028234663852886e38) && st != {N}_STATUS_NONFINITE) bad = 1;
    {name}_plant_step(x, u, u, p, 1e-3, xn);
  }}
  return bad;
}}
""")
    srcs = sorted(str(p) for p in folder.glob("*.c"))
    # the float build too, with float-cast-overflow (not part of `undefined`): a double beyond FLT_MAX
    # must never be converted to float (ISO C 6.3.1.5), the wrappers test it first
    for tag, extra in (("double", []), ("float", ["-Dcasadi_real=float", "-fsanitize=float-cast-overflow"])):
        exe = tmp_path / f"fuzz_{tag}"
        proc = subprocess.run(["gcc", "-std=c99", "-O1", "-g", "-Wall", "-Wextra", "-Werror",
                               "-fsanitize=address,undefined", *extra, "-fno-sanitize-recover=all",
                               "-fno-omit-frame-pointer", f"-I{folder}", str(fuzz), *srcs, "-lm", "-o", str(exe)],
                              capture_output=True, text=True)
        assert proc.returncode == 0, proc.stderr
        env = {**os.environ, "ASAN_OPTIONS": "detect_leaks=1:abort_on_error=0", "UBSAN_OPTIONS": "print_stacktrace=1"}
        run = subprocess.run([str(exe)], capture_output=True, text=True, env=env, timeout=120)
        assert run.returncode == 0, tag + ": " + run.stdout + run.stderr
        assert "runtime error" not in run.stderr and "AddressSanitizer" not in run.stderr, tag + ": " + run.stderr


@needs_gcc
def test_cmake_and_makefile_fragment(gen, fns, tmp_path):
    folder, _ = gen
    name, N = fns.name, fns.name.upper()
    main = tmp_path / "app.c"
    main.write_text(f'#include "{name}.h"\n#include <stdio.h>\nint main(void) {{ double x[{N}_NX] = {{0}}, '
                    f'u[{N}_N]; int s = {name}_controller(x, x, x, u); printf("%d %g\\n", s, u[0]); return s; }}\n')
    mk = tmp_path / "Makefile"
    mk.write_text(f"include {folder}/{name}.mk\nCFLAGS += $({N}_CFLAGS) -O2 -Wall -Wextra -Werror\n"
                  f"app: app.o $({N}_OBJS)\n\t$(CC) -o $@ $^ $({N}_LDLIBS)\n")
    proc = subprocess.run(["make", "-s", "-C", str(tmp_path), "app"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert subprocess.run([str(tmp_path / "app")], capture_output=True).returncode == 0
    for o in folder.glob("*.o"):
        o.unlink()
    if shutil.which("cmake") is None:
        pytest.skip("cmake not installed (the Makefile fragment was checked)")
    proj = tmp_path / "cm"
    proj.mkdir()
    shutil.copy(main, proj / "app.c")
    (proj / "CMakeLists.txt").write_text(f"cmake_minimum_required(VERSION 3.10)\nproject(app C)\n"
                                         f"add_subdirectory({folder} gen)\nadd_executable(app app.c)\n"
                                         f"target_link_libraries(app PRIVATE {name})\n")
    for opt in ("OFF", "ON"):
        b = proj / f"build_{opt}"
        r = subprocess.run(["cmake", "-S", str(proj), "-B", str(b), f"-D{N}_FLOAT={opt}", "-DCMAKE_BUILD_TYPE=Release"],
                           capture_output=True, text=True)
        assert r.returncode == 0, r.stdout + r.stderr
        r = subprocess.run(["cmake", "--build", str(b)], capture_output=True, text=True)
        assert r.returncode == 0, r.stdout + r.stderr
        assert subprocess.run([str(b / "app")], capture_output=True).returncode == 0


@needs_gcc
def test_gain_table_above_the_blend_budget(design, fns, tmp_path, monkeypatch):
    """Gains too many for straight-line code (here forced by BLEND_MAX_TERMS = 0; the three-link chain's
    4096 pairs of a synthesis need 73,000 multiply-adds) are blended from a constant table: the
    controller becomes an MX function, its C a static const array and loops, strict-clean in the double
    and float builds, and equal to the nested form (the CasADi VM of the shipped controller) to 1e-10."""
    import codegen.functions as cf

    monkeypatch.setattr(cf, "BLEND_MAX_TERMS", 0)
    tab = cf.build_functions(design)
    assert tab.controller_blend == "table" and fns.controller_blend == "nested"
    assert tab.controller.is_a("MXFunction")
    files = write_generated(design, tmp_path / "gen")
    src = files[f"{tab.name}_cg_controller.c"]
    assert re.search(r"static const casadi_real casadi_c\d+\[\d+\]", src)
    lib = CLib(compile_shared(tmp_path / "gen", tab.name), tab.name, tab.n, len(tab.p_nominal))
    float_dir = tmp_path / "gen_float"
    float_dir.mkdir()
    for f in (tmp_path / "gen").glob("*.[ch]"):
        shutil.copy(f, float_dir / f.name)
    compile_shared(float_dir, tab.name, extra=[f"-D{tab.name.upper()}_FLOAT", "-Wdouble-promotion", "-Wconversion"],
                   out="libf.so")
    X, XR, DXR = random_points(design, 300, seed=5)
    Xo, XRo, DXRo = random_points(design, 100, seed=6, inside=False)
    for x, xr, dxr in zip(np.vstack([X, Xo]), np.vstack([XR, XRo]), np.vstack([DXR, DXRo])):
        u, s = lib.controller(x, xr, dxr)
        u0, s0 = fns.controller(x, xr, dxr)
        u0 = np.array(u0).ravel()
        assert s == int(s0)
        assert np.all(np.abs(u - u0) <= 1e-10 * (1 + np.abs(u0))), (x, u, u0)
    u, s = lib.controller(np.full(2 * tab.n, np.nan), XR[0], DXR[0])
    assert s == 2 and not np.any(u)
    # the designed law with its integral state blends [F K] from the same kind of table
    assert tab.integral_controller.is_a("MXFunction")
    Z = np.random.default_rng(7).normal(0, 0.01, (len(X), tab.n))
    for x, xr, dxr, z in zip(X, XR, DXR, Z):
        u, s = lib.integral_controller(x, xr, dxr, z)
        u0, s0 = fns.integral_controller(x, xr, dxr, z)
        u0 = np.array(u0).ravel()
        assert s == int(s0) and np.all(np.abs(u - u0) <= 1e-10 * (1 + np.abs(u0))), (x, u, u0)
    u, s = lib.integral_controller(XR[0], XR[0], DXR[0], np.array([np.nan] * tab.n))
    assert s == 2 and not np.any(u)


@pytest.mark.parametrize("start,relation", [([0.0, -0.2199999], "below"), ([0.0, -0.7800001], "exceeds")])
def test_the_reach_message_prints_a_comparison_that_reads_true(start, relation):
    """A path point a hair inside the singular annulus (|L1 - L2| + margin = 0.22 m) or outside the reach
    (L1 + L2 - margin = 0.78 m): the distance and its bound are printed with enough digits that the
    printed numbers compare as the words say (at 4 digits both read 0.22, or 0.78)."""
    import re

    from codegen.reference import check_path
    from tsfuzzy.errors import ModelError

    o = {"kind": "path", "start": start, "sideways": 0.0, "perpendicular": 0.0, "radius": 0.0,
         "t_start": 0.0, "durations": [1.0, 1.0, 1.0], "elbow": "up", "singularity_margin": 0.22,
         "link_lengths": [0.5, 0.5]}
    with pytest.raises(ModelError) as info:
        check_path({"model_file": "m.toml"}, o, 3.0)
    text = str(info.value)
    found = re.search(rf"distance (\S+) m from the shoulder (?:is )?{relation} .* = (\S+) m", text)
    assert found, text
    dist, bound = float(found[1]), float(found[2])
    assert (dist < bound) if relation == "below" else (dist > bound), text
