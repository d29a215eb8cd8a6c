"""The split forms of the controllers (issue 21, item 5: feedforward under delay).

``<name>_split_<fn>(x, x_fb, x_ff, dx_ff[, z], u)`` takes the feedforward's reference (x_ff, dx_ff: the
period the command is applied in) apart from the feedback's (x_fb: the sample's). Properties checked:

* at x_fb = x_ff the split form IS the plain form, bit for bit (CasADi VM and C): both are built by
  the same builders from one set of expressions, so they run the same floating-point operations;
* at x_fb != x_ff the PDC forms (ts_pdc, its integral form, PD, PID) equal the feedforward at
  (x_ff, dx_ff) minus the feedback at x − x_fb, both blended at the measured x, computed independently
  in numpy (:class:`codegen.reference_np.NumpyController`'s memberships and vertices) to 1e-10
  (1 + |u|), the tolerance of the other numpy comparisons (tests/test_codegen.py); computed torque takes
  q̈_r from dx_ff and q_r, dq_r from x_fb and does not read x_ff (exact);
* the C split forms equal their CasADi VM to 1e-12 (1 + |u|), codegen's C-vs-VM tolerance, and test
  every input for NONFINITE;
* the harness's split mode (``delay_reference = "split"``, C ``reference_ahead 2``): the C loop equals
  the Python twin to 1e-9 (also with run-time baseline gain changes), equals the sample form byte for
  byte without a delay, differs from both other forms with one, and a bad ``reference_ahead`` is exit 1
  naming the key.
"""
from __future__ import annotations

import ctypes
import shutil
import subprocess

import numpy as np
import pytest

from tests.test_codegen import HAVE_GCC, compile_shared, random_points

TOL = 1e-9  # C vs Python closed loop, max abs over the whole run (tests/test_harness.py)
SHORT = {"duration": 2.0}
#: The realistic chain of tests/test_harness.py (encoder, filtered difference, noise, one period of delay).
REALISTIC = {"encoder_counts": 2**17, "velocity": "difference", "velocity_filter_hz": 200.0,
             "noise_q": 2e-6, "noise_dq": [1e-3, 2e-3], "noise_seed": 3, "delay_steps": 1}
#: Functions field -> (C suffix, takes z)
C_OF = {"controller": ("controller", False), "pd": ("pd_controller", False),
        "computed_torque": ("ct_controller", False), "integral_controller": ("integral_controller", True),
        "pid": ("pid_controller", True), "ct_pid": ("ctpid_controller", True)}


@pytest.fixture(scope="module")
def design(two_link_build):
    return two_link_build[0]


@pytest.fixture(scope="module")
def fns(design):
    from codegen.functions import build_functions
    return build_functions(design)


def _vm(f, *args):
    u, s = f(*args)
    return np.array(u, dtype=float).ravel(), int(float(s))


def _points(design, seed):
    """x, x_fb, x_ff, dx_ff, z: inside and outside the domain, x_ff a period-sized step from x_fb."""
    X, XFB, DXR = random_points(design, 200, seed)
    Xo, XFBo, DXRo = random_points(design, 60, seed + 1, inside=False)
    X, XFB, DX = np.vstack([X, Xo]), np.vstack([XFB, XFBo]), np.vstack([DXR, DXRo])
    rng = np.random.default_rng(seed + 2)
    XFF = XFB + rng.normal(0, 0.01, XFB.shape)
    Z = rng.normal(0, 0.01, (len(X), X.shape[1] // 2))
    return X, XFB, XFF, DX, Z


def test_split_at_equal_references_is_the_plain_form_bit_for_bit(design, fns):
    from codegen.functions import SPLIT

    assert set(SPLIT) == set(C_OF)
    X, XR, _, DX, Z = _points(design, 31)
    bad = np.array([np.nan, np.inf, -np.inf, 1e39])
    for field in SPLIT:
        plain, split = getattr(fns, field), getattr(fns, f"split_{field}")
        with_z = plain.n_in() == 4
        assert split.n_in() == plain.n_in() + 1 and split.name_in()[:4] == ["x", "xfb", "xff", "dxff"]
        statuses = set()
        for x, xr, dx, z in zip(X, XR, DX, Z):
            zs = [z] if with_z else []
            u0, s0 = _vm(plain, x, xr, dx, *zs)
            u1, s1 = _vm(split, x, xr, xr, dx, *zs)
            assert np.array_equal(u0, u1) and s0 == s1, (field, x, u0, u1)
            statuses.add(s0)
        assert statuses == {0, 1}, field  # inside and outside the domain both exercised
        for b in bad:  # a non-finite reference: the same status and u = 0 in both forms
            xr = XR[0].copy()
            xr[1] = b
            zs = [Z[0]] if with_z else []
            u0, s0 = _vm(plain, X[0], xr, DX[0], *zs)
            u1, s1 = _vm(split, X[0], xr, xr, DX[0], *zs)
            assert s0 == s1 == 2 and not u0.any() and not u1.any()


def _pdc_gains(design, fns, field):
    """(F, K) of a PDC form per rule pair: the design's gains or the baseline's diagonal ones."""
    n = int(design["n"])
    F = np.array(design["gains"], dtype=float)
    K = np.zeros(F.shape[:2] + (n, n))
    if field == "integral_controller" and design.get("integral_gains") is not None:
        K = np.array(design["integral_gains"], dtype=float)
    if field in ("pd", "pid"):
        b = fns.baselines
        kp, kd = (b["pd_kp"], b["pd_kd"]) if field == "pd" else (b["pid_kp"], b["pid_kd"])
        F = np.broadcast_to(np.hstack([np.diag(kp), np.diag(kd)]), F.shape)
        if field == "pid":
            K = np.broadcast_to(np.diag(b["pid_ki"]), K.shape)
    return F, K


@pytest.mark.parametrize("field", ["controller", "integral_controller", "pd", "pid"])
def test_split_pdc_is_the_feedforward_at_x_ff_minus_the_feedback_at_x_fb(design, fns, field):
    """u = B2^-1 [E_v(x) dx_ff - A_h(x) x_ff]_lower - sum h_i v_k (F_ik (x - x_fb) + K_ik z), in numpy;
    and the two parts separately: at x_fb = x and z = 0 the feedback vanishes (u = the feedforward at
    x_ff), at x_ff = dx_ff = 0 the feedforward does (u = minus the feedback at x_fb)."""
    from codegen.reference_np import NumpyController

    ref = NumpyController(design)
    n = ref.n
    F, K = _pdc_gains(design, fns, field)
    split = getattr(fns, f"split_{field}")
    with_z = split.n_in() == 5
    X, XFB, XFF, DX, Z = _points(design, 41)
    zero = np.zeros(2 * n)
    for x, xfb, xff, dx, z in zip(X, XFB, XFF, DX, Z):
        z = z if with_z else np.zeros(n)
        zs = [z] if with_z else []
        h, v = ref.memberships(x)
        A, E = np.tensordot(h, ref.Av, axes=1), np.tensordot(v, ref.Ev, axes=1)
        uff = np.linalg.solve(ref.B2, (E @ dx - A @ xff)[n:])
        ufb = np.einsum("i,k,ikrc->rc", h, v, F) @ (x - xfb) + np.einsum("i,k,ikrc->rc", h, v, K) @ z
        for args, want in (((x, xfb, xff, dx, *zs), uff - ufb),
                           ((x, x, xff, dx, *([0 * z] if with_z else [])), uff),
                           ((x, xfb, zero, zero, *zs), -ufb)):
            u, _ = _vm(split, *args)
            assert np.all(np.abs(u - want) <= 1e-10 * (1 + np.abs(want))), (field, args, u, want)
        assert abs(uff - ufb).max() > 0 and np.abs(xff - xfb).max() > 0  # the two references do differ


@pytest.mark.parametrize("field", ["computed_torque", "ct_pid"])
def test_split_computed_torque_takes_the_acceleration_from_dx_ff_and_the_error_from_x_fb(design, fns, field):
    plain, split = getattr(fns, field), getattr(fns, f"split_{field}")
    with_z = plain.n_in() == 4
    X, XFB, XFF, DX, Z = _points(design, 51)
    for x, xfb, xff, dx, z in zip(X, XFB, XFF, DX, Z):
        zs = [z] if with_z else []
        u0, s0 = _vm(plain, x, xfb, dx, *zs)   # plain form: q_r, dq_r from its xr, ddq_r from its dxr
        u1, s1 = _vm(split, x, xfb, xff, dx, *zs)
        u2, s2 = _vm(split, x, xfb, 0.5 * xff, dx, *zs)  # x_ff is not read
        assert np.array_equal(u0, u1) and np.array_equal(u1, u2) and s0 == s1 == s2


def test_split_forms_of_a_gain_table_are_its_plain_forms_and_the_nested_split(design, fns, monkeypatch):
    """Above the blend budget (forced: BLEND_MAX_TERMS = 0) the split forms are MX functions over the
    same gain table: at x_fb = x_ff equal to the table's plain forms bit for bit, otherwise to the nested
    split forms to 1e-10 (1 + |u|) (the table and the nested blend round differently)."""
    import codegen.functions as cf

    monkeypatch.setattr(cf, "BLEND_MAX_TERMS", 0)
    tab = cf.build_functions(design)
    X, XFB, XFF, DX, Z = _points(design, 71)
    for field in ("controller", "integral_controller"):
        plain, split = getattr(tab, field), getattr(tab, f"split_{field}")
        assert plain.is_a("MXFunction") and split.is_a("MXFunction")
        nested = getattr(fns, f"split_{field}")
        assert nested.is_a("SXFunction")
        for x, xfb, xff, dx, z in zip(X[::4], XFB[::4], XFF[::4], DX[::4], Z[::4]):
            zs = [z] if field == "integral_controller" else []
            u0, s0 = _vm(plain, x, xfb, dx, *zs)
            u1, s1 = _vm(split, x, xfb, xfb, dx, *zs)
            assert np.array_equal(u0, u1) and s0 == s1, (field, x)
            u, s = _vm(split, x, xfb, xff, dx, *zs)
            un, sn = _vm(nested, x, xfb, xff, dx, *zs)
            assert s == sn and np.all(np.abs(u - un) <= 1e-10 * (1 + np.abs(un))), (field, u, un)


class SplitLib:
    """ctypes view of the generated split forms and their plain forms."""

    def __init__(self, lib, name: str, n: int):
        self.dll, self.n = ctypes.CDLL(str(lib)), n
        D = ctypes.POINTER(ctypes.c_double)
        self.fn = {}
        for field, (suffix, with_z) in C_OF.items():
            plain, split = getattr(self.dll, f"{name}_{suffix}"), getattr(self.dll, f"{name}_split_{suffix}")
            plain.argtypes, plain.restype = [D] * (5 if with_z else 4), ctypes.c_int
            split.argtypes, split.restype = [D] * (6 if with_z else 5), ctypes.c_int
            self.fn[field] = (plain, split)

    def call(self, field, split: bool, *args):
        arrays = [np.ascontiguousarray(a, dtype=float) for a in args]
        u = np.zeros(self.n)
        ptr = [a.ctypes.data_as(ctypes.POINTER(ctypes.c_double)) for a in (*arrays, u)]
        s = self.fn[field][1 if split else 0](*ptr)
        return u, s


@pytest.fixture(scope="module")
def splitlib(two_link_build, fns, tmp_path_factory):
    if not HAVE_GCC:
        pytest.skip("gcc not installed")
    folder = tmp_path_factory.mktemp("split_c")
    for f in two_link_build[2].glob("*.[ch]"):
        shutil.copy(f, folder / f.name)
    return SplitLib(compile_shared(folder, fns.name), fns.name, fns.n)


def test_split_c_is_the_plain_c_at_equal_references_and_the_vm_otherwise(design, fns, splitlib):
    X, XFB, XFF, DX, Z = _points(design, 61)
    for field, (_, with_z) in C_OF.items():
        vm = getattr(fns, f"split_{field}")
        for x, xfb, xff, dx, z in zip(X, XFB, XFF, DX, Z):
            zs = [z] if with_z else []
            u0, s0 = splitlib.call(field, False, x, xfb, dx, *zs)
            u1, s1 = splitlib.call(field, True, x, xfb, xfb, dx, *zs)
            assert np.array_equal(u0, u1) and s0 == s1, (field, x, u0, u1)
            u, s = splitlib.call(field, True, x, xfb, xff, dx, *zs)
            uv, sv = _vm(vm, x, xfb, xff, dx, *zs)
            assert s == sv and np.all(np.abs(u - uv) <= 1e-12 * (1 + np.abs(uv))), (field, u, uv)
        for j in range(4 + with_z):  # every input, the new x_ff and dx_ff included, is tested
            args = [X[0], XFB[0], XFF[0], DX[0], *([Z[0]] if with_z else [])]
            args[j] = args[j].copy()
            args[j][0] = np.nan
            u, s = splitlib.call(field, True, *args)
            assert s == 2 and not u.any(), (field, j)


# ----------------------------------------------------------------------------------------------
# the harness's split mode


@pytest.fixture(scope="module")
def built(two_link_build, tmp_path_factory):
    design, design_path, gen = two_link_build
    return design, gen, tmp_path_factory.mktemp("split_harness_bin") / "harness"


def _run(built, out, overrides, **kw):
    from harness import run_harness, scenario_with

    design, gen, binary = built
    scn = scenario_with(design, {**SHORT, **overrides})
    return scn, run_harness(design, scn, out_dir=out, gen_dir=gen, binary=binary, **kw)


def test_harness_split_mode_matches_python_with_gain_changes(built, fns, tmp_path):
    """reference_ahead 2 with one period of delay and run-time baseline gains (pd_delta ... ctpid_delta,
    feedback changes at x_fb): C and the Python twin agree to 1e-9 for every controller."""
    from harness import CONTROLLERS, read_trajectory
    from harness.simulate import simulate

    over = {"initial_error": [0.05, -0.05, 0.0, 0.0], "sensing": {**REALISTIC, "delay_reference": "split"},
            "baselines": {"pd_kp": 1500.0, "ct_kd": 50.0, "pid_ki": 5000.0, "ctpid_kp": 1000.0}}
    scn, res = _run(built, tmp_path, over)
    assert scn.chain.reference_ahead == 2
    assert res.report["scenario"]["sensing"]["delay_reference"] == "split"
    for controller in CONTROLLERS:
        c = read_trajectory(tmp_path / f"trajectory_{controller}.csv")
        py = simulate(fns, scn, controller, design=built[0])
        assert len(c["t"]) == scn.steps == len(py.t)
        for key in ("x", "xr", "u"):
            err = float(np.abs(c[key] - getattr(py, key)).max())
            assert err <= TOL, f"{controller}: {key} differs by {err:.3e}"
        assert np.array_equal(c["status"], py.status)


def test_harness_split_mode_differs_with_a_delay_and_is_the_sample_form_without(built, tmp_path):
    from harness import CONTROLLERS

    runs = {}
    for delay in (0, 1):
        for form in ("sample", "applied", "split"):
            out = tmp_path / f"{form}_{delay}"
            _run(built, out, {"initial_error": [0.05, -0.05, 0.0, 0.0],
                              "sensing": {**REALISTIC, "delay_steps": delay, "delay_reference": form}})
            runs[form, delay] = {c: (out / f"trajectory_{c}.csv").read_bytes() for c in CONTROLLERS}
    for c in CONTROLLERS:
        assert runs["split", 0][c] == runs["sample", 0][c] == runs["applied", 0][c], c
        assert runs["split", 1][c] != runs["sample", 1][c] and runs["split", 1][c] != runs["applied", 1][c], c


@pytest.mark.parametrize("value", ["3", "-1", "1.5", ""])
def test_harness_rejects_a_bad_reference_ahead(built, tmp_path, value):
    """harness CONFIG OUTDIR with reference_ahead outside 0|1|2: exit 1, the message names the key."""
    from harness.run import nominal_params, write_config
    from harness import scenario_with

    design, gen, binary = built
    if not binary.is_file():
        _run(built, tmp_path / "first", {"duration": 0.01})
    scn = scenario_with(design, {**SHORT, "sensing": {**REALISTIC, "delay_reference": "split"}})
    w = tmp_path / "w.bin"
    scn.disturbance().tofile(w)
    cfg = tmp_path / "scenario.cfg"
    write_config(cfg, scn, scn.plant_params(*nominal_params(design)), w, controllers=["ts_pdc"], csv=False)
    good = cfg.read_text()
    assert "\nreference_ahead 2\n" in good
    (tmp_path / "out").mkdir()
    assert subprocess.run([str(binary), str(cfg), str(tmp_path / "out")], capture_output=True).returncode == 0
    cfg.write_text(good.replace("\nreference_ahead 2\n", f"\nreference_ahead {value}\n"))
    proc = subprocess.run([str(binary), str(cfg), str(tmp_path / "out")], capture_output=True, text=True)
    assert proc.returncode == 1 and "reference_ahead" in proc.stderr, proc.stderr


def test_delay_reference_values_map_to_reference_ahead():
    from harness.scenario import parse_sensing
    from tsfuzzy.errors import ModelError

    got = {r: parse_sensing({"delay_steps": 1, "delay_reference": r}, n=2, dt=1e-3).reference_ahead
           for r in ("sample", "applied", "split")}
    assert got == {"sample": 0, "applied": 1, "split": 2}
    for bad in ("late", ["split"], 2):
        with pytest.raises(ModelError, match=r"\[scenario.sensing\].delay_reference"):
            parse_sensing({"delay_reference": bad}, n=2, dt=1e-3)
