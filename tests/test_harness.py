"""The C closed-loop harness, its scenario options and the Python reference simulation.

Everything is built fresh in a temporary folder through the stages' command lines (modelgen → lmi →
codegen), so the tests see the committed sources, not whatever lies in build/. Set
``TSFUZZY_DESIGN=path/to/design.json`` to test another design (its C is regenerated; tests/conftest.py).
Runs are 2 s (2000 steps at 1 ms) to keep the suite short.
"""
from __future__ import annotations

import json
import math
import shutil

import numpy as np
import pytest

from harness import CONTROLLERS, ENTRY_KEYS, read_trajectory, run_harness, scenario_with
from harness.__main__ import main
from harness.scenario import DEFAULTS, noise_samples, parse_scenario, splitmix64
from tsfuzzy.cli import run
from tests.helpers import run_cli

MODEL = "models/two_link.toml"
SHORT = {"duration": 2.0}
TOL = 1e-9  # C vs Python, max abs over the whole run


_cli = run_cli


@pytest.fixture(scope="module")
def built(two_link_build, tmp_path_factory):
    """(design dict, design.json path, generated C folder, shared harness binary path)."""
    design, design_path, gen = two_link_build
    return design, design_path, gen, tmp_path_factory.mktemp("harness_bin") / "harness"


@pytest.fixture(scope="module")
def fns(built):
    from codegen.functions import build_functions
    return build_functions(built[0])


def _run(built, out, overrides=None, **kw):
    design, _, gen, binary = built
    scn = scenario_with(design, {**SHORT, **(overrides or {})})
    return scn, run_harness(design, scn, out_dir=out, gen_dir=gen, binary=binary, **kw)


def _entry(report, controller):
    return next(e for e in report["controllers"] if e["controller"] == controller)


# ----------------------------------------------------------------------------------------------
# C equals the Python reference simulation


@pytest.fixture(scope="module")
def default_run(built, tmp_path_factory):
    return _run(built, tmp_path_factory.mktemp("default"))


@pytest.mark.parametrize("controller", list(CONTROLLERS))
def test_c_matches_python(controller, built, fns, default_run):
    from harness.simulate import metrics, simulate
    scn, res = default_run
    c = read_trajectory(res.out_dir / f"trajectory_{controller}.csv")
    py = simulate(fns, scn, controller)
    assert len(c["t"]) == scn.steps == len(py.t)
    for key in ("t", "x", "xr", "u"):
        err = float(np.abs(c[key] - getattr(py, key)).max())
        assert err <= TOL, f"{controller}: {key} differs by {err:.3e} between C and Python"
    assert np.array_equal(c["status"], py.status)
    ce, pe = _entry(res.report, controller), metrics(py)
    for key in ("rmse_q", "rmse_dq", "max_abs_u"):
        np.testing.assert_allclose(ce[key], pe[key], rtol=1e-9, atol=1e-12, err_msg=key)
    for key in ("steps", "domain_exits", "saturated_steps", "nonfinite_steps", "diverged"):
        assert ce[key] == pe[key], key


def test_c_matches_python_off_nominal(built, fns, tmp_path):
    """Initial error, saturation, noise, mismatch and RK4 substeps: still the same loop to 1e-9."""
    from harness.simulate import simulate
    over = {"initial_error": [0.05, -0.05, 0.0, 0.2], "torque_limit": [8.0, 3.0], "substeps": 2,
            "noise_amplitude": 0.3, "noise_seed": 7, "mismatch": {"m2": 1.3, "fv1": 2.0}}
    scn, res = _run(built, tmp_path, over, controllers=["ts_pdc", "pd", "pid", "ct_pid"])
    for controller in ("ts_pdc", "pd", "pid", "ct_pid"):
        assert _entry(res.report, controller)["saturated_steps"] > 0  # the limit is exercised
        c = read_trajectory(tmp_path / f"trajectory_{controller}.csv")
        py = simulate(fns, scn, controller)
        for key in ("x", "xr", "u"):
            err = float(np.abs(c[key] - getattr(py, key)).max())
            assert err <= TOL, f"{controller}: {key} differs by {err:.3e}"


#: The realistic measurement chain of issue 10: a 2^17-count encoder, the velocity by difference through
#: a 200 Hz filter, measurement noise, one period of computation delay.
REALISTIC = {"encoder_counts": 2**17, "velocity": "difference", "velocity_filter_hz": 200.0,
             "noise_q": 2e-6, "noise_dq": [1e-3, 2e-3], "noise_seed": 3, "delay_steps": 1}


@pytest.mark.parametrize("reference, first", [("sample", "none"), ("applied", "none"), ("split", "none"),
                                              ("sample", "feedforward"), ("split", "feedforward")])
def test_c_matches_python_with_the_measurement_chain(built, fns, tmp_path, reference, first):
    """Encoder, velocity filter, noise and delay: the C loop and the Python twin still agree to 1e-9."""
    from harness.simulate import metrics, simulate
    over = {"initial_error": [0.05, -0.05, 0.0, 0.0], "settle_time": 1.0,
            "sensing": {**REALISTIC, "delay_reference": reference, "first_command": first}}
    scn, res = _run(built, tmp_path, over)
    for controller in CONTROLLERS:
        c = read_trajectory(tmp_path / f"trajectory_{controller}.csv")
        py = simulate(fns, scn, controller)
        if first == "feedforward":   # the first period carries the command at the reference, not zero
            xr0, dxr0 = (np.asarray(v, float).ravel() for v in fns.reference(0.0))
            ctrl = getattr(fns, CONTROLLERS[controller][0])
            args = (xr0, xr0, dxr0) + ((np.zeros(2),) if ctrl.n_in() == 4 else ())
            want = np.clip(np.asarray(ctrl(*args)[0], float).ravel(), -scn.torque_limit[0], scn.torque_limit[0])
            assert np.any(want != 0) and np.array_equal(c["u"][0], want), (controller, c["u"][0], want)
        else:
            assert not np.any(c["u"][0])
        for key in ("x", "xr", "u"):
            err = float(np.abs(c[key] - getattr(py, key)).max())
            assert err <= TOL, f"{controller}: {key} differs by {err:.3e}"
        ce, pe = _entry(res.report, controller), metrics(py)
        for key in ("rmse_q", "rmse_dq", "max_abs_u", "rms_torque_rate"):
            np.testing.assert_allclose(ce[key], pe[key], rtol=1e-9, atol=1e-12, err_msg=key)
        for key in ("rmse_q", "rmse_dq", "max_abs_u", "rms_torque_rate", "max_abs_e_q"):
            np.testing.assert_allclose(ce["after_settle"][key], pe["after_settle"][key], rtol=1e-9, atol=1e-12,
                                       err_msg=f"after_settle.{key}")
        assert ce["after_settle"]["rows"] == pe["after_settle"]["rows"] == 1000
        assert ce["after_settle"]["saturated_steps"] == pe["after_settle"]["saturated_steps"]


def _measured(x, n, dt, counts, a):
    """The chain of Sensing (no noise) applied to recorded true states, written out independently."""
    step = 2 * math.pi / counts
    q = np.floor(x[:, :n] / step + 0.5) * step
    assert np.all(np.abs(q - x[:, :n]) <= step / 2 + 1e-15)  # an encoder reads to half a count
    v = np.vstack([np.zeros((1, n)), np.diff(q, axis=0) / dt])
    vf = np.empty_like(v)
    vf[0] = v[0]
    for k in range(1, len(v)):
        vf[k] = a * vf[k - 1] + (1.0 - a) * v[k]
    return np.hstack([q, vf])


@pytest.mark.parametrize("delay", [0, 1])
def test_the_c_loop_runs_the_documented_chain(built, fns, tmp_path, delay):
    """From the C trajectory alone: u[k] is the controller at the measured state of row k − delay
    (saturated), the first delayed period has no torque, and the metrics are those of the rows."""
    sens = {"encoder_counts": 2**14, "velocity": "difference", "velocity_filter_hz": 100.0, "delay_steps": delay}
    scn, res = _run(built, tmp_path, {"duration": 0.5, "settle_time": 0.2, "initial_error": [0.02, 0, 0, 0],
                                      "sensing": sens}, controllers=["pd"])
    tr = read_trajectory(tmp_path / "trajectory_pd.csv")
    n, dt = scn.n, scn.dt
    assert scn.chain.filter_pole(dt) == pytest.approx(math.exp(-2 * math.pi * 100.0 * dt), rel=1e-15)
    y = _measured(tr["x"], n, dt, 2**14, scn.chain.filter_pole(dt))
    lim = np.asarray(scn.torque_limit)
    for k in range(0, len(tr["t"]) - delay, 7):
        xr, dxr = fns.reference(tr["t"][k])
        cmd = np.clip(np.asarray(fns.pd(y[k], xr, dxr)[0], float).ravel(), -lim, lim)
        np.testing.assert_allclose(tr["u"][k + delay], cmd, rtol=1e-9, atol=1e-9, err_msg=f"row {k}")
    if delay:
        assert np.all(tr["u"][0] == 0.0)
    e = res.report["controllers"][0]
    k0 = scn.settle_row
    assert k0 == 200 and e["after_settle"]["rows"] == len(tr["t"]) - k0
    err = tr["x"][k0:, :n] - tr["xr"][k0:, :n]
    np.testing.assert_allclose(e["after_settle"]["rmse_q"], np.sqrt((err ** 2).mean(axis=0)), rtol=1e-12)
    rate = np.diff(tr["u"], axis=0) / dt
    np.testing.assert_allclose(e["rms_torque_rate"], np.sqrt((rate ** 2).mean(axis=0)), rtol=1e-12)


def _with_lowpass(design, hz):
    """The design as if its certified implemented loop had the controller's own low-pass at ``hz``."""
    loop = (design.get("certified_loop") or {}).get("implemented") or {"velocity": "difference"}
    return {**design, "certified_loop": {**(design.get("certified_loop") or {}),
                                         "implemented": {**loop, "velocity_lowpass_hz": hz}}}


def test_the_controller_lowpass_runs_as_documented_in_c_and_python(built, fns, tmp_path):
    """The design's own velocity low-pass, the designed controller's only: the C loop, the Python twin and
    the recurrence written out here (w_0 = v_m,0, w = b w + (1 − b) v_m, then the integral controller and
    the conditional integration) agree; the baselines run as without it."""
    from harness.simulate import simulate
    design, _, gen, binary = built
    lowpassed = _with_lowpass(design, 60.0)
    sens = {"encoder_counts": 2**14, "velocity": "difference", "velocity_filter_hz": 200.0, "delay_steps": 1}
    over = {"duration": 0.5, "initial_error": [0.02, -0.01, 0.0, 0.0], "sensing": sens}
    scn = scenario_with(lowpassed, over)
    b = scn.chain.lowpass_pole(scn.dt)
    assert b == pytest.approx(math.exp(-2 * math.pi * 60.0 * scn.dt), rel=1e-15)
    res = run_harness(lowpassed, scn, out_dir=tmp_path / "lp", gen_dir=gen, binary=binary)
    assert res.report["scenario"]["sensing"]["velocity_lowpass_hz"] == 60.0
    plain = run_harness(design, scenario_with(design, over), out_dir=tmp_path / "plain", gen_dir=gen, binary=binary)
    assert "velocity_lowpass_hz" not in plain.report["scenario"]["sensing"]
    n, dt, lim = scn.n, scn.dt, np.asarray(scn.torque_limit)
    for controller in CONTROLLERS:
        c = read_trajectory(tmp_path / "lp" / f"trajectory_{controller}.csv")
        py = simulate(fns, scn, controller)
        for key in ("x", "u"):
            err = float(np.abs(c[key] - getattr(py, key)).max())
            assert err <= TOL, f"{controller}: {key} differs by {err:.3e}"
        same = np.array_equal(c["u"], read_trajectory(tmp_path / "plain" / f"trajectory_{controller}.csv")["u"])
        assert same == (controller != "ts_pdc"), controller   # the baselines do not have it; it is not a no-op
    tr = read_trajectory(tmp_path / "lp" / "trajectory_ts_pdc.csv")
    y = _measured(tr["x"], n, dt, 2**14, scn.chain.filter_pole(dt))
    for k in range(1, len(y)):
        y[k, n:] = b * y[k - 1, n:] + (1.0 - b) * y[k, n:]
    z = np.zeros(n)
    for k in range(len(tr["t"]) - 1):
        xr, dxr = (np.asarray(v, float).ravel() for v in fns.reference(tr["t"][k]))
        cmd = np.asarray(fns.integral_controller(y[k], xr, dxr, z)[0], float).ravel()
        np.testing.assert_allclose(tr["u"][k + 1], np.clip(cmd, -lim, lim), rtol=1e-9, atol=1e-9, err_msg=f"row {k}")
        z = np.where(np.abs(cmd) < lim, z + dt * (y[k, :n] - xr[:n]), z)


def test_measurement_noise_is_seeded_gaussian():
    s = parse_scenario({"sensing": {"noise_q": [1e-4, 2e-4], "noise_dq": 0.01, "noise_seed": 11}}, n=2, params=[])
    a, b = s.chain.noise(20000), s.chain.noise(20000)
    assert np.array_equal(a, b) and a.shape == (20000, 4)
    np.testing.assert_allclose(a.std(axis=0), [1e-4, 2e-4, 0.01, 0.01], rtol=0.03)
    assert abs(np.corrcoef(a.T)[0, 1]) < 0.05
    assert parse_scenario({"sensing": {"noise_seed": 11}}, n=2, params=[]).chain.noise(10) is None


def test_the_ideal_chain_changes_nothing(built, tmp_path, default_run):
    """An explicit all-default [scenario.sensing] table runs exactly the loop without one."""
    _, res0 = default_run
    _, res1 = _run(built, tmp_path, {"sensing": {"encoder_counts": 0, "velocity": "exact", "delay_steps": 0}})
    for c in CONTROLLERS:
        a = read_trajectory(res0.out_dir / f"trajectory_{c}.csv")
        b = read_trajectory(tmp_path / f"trajectory_{c}.csv")
        for key in ("x", "u"):
            assert np.array_equal(a[key], b[key])


def test_divergence_reported_alike(built, fns, tmp_path):
    """At 10x the design's dt the high-gain loops blow up: both sides stop at the same step."""
    from harness.simulate import metrics, simulate
    scn, res = _run(built, tmp_path, {"dt": 0.01, "duration": 1.0, "torque_limit": math.inf},
                    controllers=["ts_pdc"])
    ce, pe = _entry(res.report, "ts_pdc"), metrics(simulate(fns, scn, "ts_pdc"))
    assert ce["diverged"] and pe["diverged"]
    assert ce["steps"] == pe["steps"] < scn.steps
    assert ce["diverged_at"] == pytest.approx(pe["diverged_at"], abs=1e-12)
    assert ce["rmse_q"] == [None, None] == pe["rmse_q"]


# ----------------------------------------------------------------------------------------------
# report.json and the CSVs


def test_report_keys_and_csv(default_run):
    scn, res = default_run
    rep = json.loads((res.out_dir / "report.json").read_text())
    assert [e["controller"] for e in rep["controllers"]] == list(CONTROLLERS)
    n = scn.n
    for e in rep["controllers"]:
        assert set(ENTRY_KEYS) <= set(e)
        assert e["dt"] == scn.dt and e["duration"] == pytest.approx(2.0) and e["steps"] == scn.steps
        assert len(e["rmse_q"]) == len(e["rmse_dq"]) == len(e["max_abs_u"]) == n
        assert e["wall_s"] > 0
    assert rep["scenario"]["steps"] == scn.steps
    header = (res.out_dir / "trajectory_pd.csv").read_text().splitlines()[0].split(",")
    assert header == ["t", "q1", "q2", "dq1", "dq2", "q1_r", "q2_r", "dq1_r", "dq2_r", "u1", "u2", "status"]


def test_tracking_default_design(default_run):
    """Every controller tracks the default 2 s run. (The certified ‖e‖₂ ≤ ζ‖w‖₂ over all 2n error
    states is asserted by tests/test_experiment.py on the same 2 s scenario.)"""
    scn, res = default_run
    for e in res.report["controllers"]:
        assert not e["diverged"] and e["domain_exits"] == 0 and e["saturated_steps"] == 0, e
        # bound scaled to the run: 1e-2 rad over 2 s (the reference barely starts moving at 1 s)
        assert max(e["rmse_q"]) < 1e-2, e
        assert max(e["max_abs_u"]) < min(scn.torque_limit)


# ----------------------------------------------------------------------------------------------
# noise and mismatch


def test_splitmix64_reference_vector():
    gen = splitmix64(0)  # the published first outputs of SplitMix64 seeded with 0
    assert [next(gen) for _ in range(2)] == [0xE220A8397B1DCDAF, 0x6E789E6AA1B965F4]


def test_noise_reproducible_bounded_band_limited():
    t = np.arange(20000) * 1e-3
    a = noise_samples(t, [0.3, 0.2], 5.0, seed=11)
    assert np.array_equal(a, noise_samples(t, [0.3, 0.2], 5.0, seed=11))
    assert not np.allclose(a, noise_samples(t, [0.3, 0.2], 5.0, seed=12))
    assert np.all(np.abs(a) <= np.array([0.3, 0.2]) + 1e-15)
    assert a.std() > 0.02
    spec = np.abs(np.fft.rfft(a[:, 0] * np.hanning(len(t)))) ** 2
    f = np.fft.rfftfreq(len(t), 1e-3)
    assert spec[f > 6.0].sum() < 1e-6 * spec.sum()  # nothing beyond the 5 Hz band (window leakage)


def test_noise_same_seed_same_c_run(built, tmp_path):
    over = {"noise_amplitude": 0.4, "noise_seed": 3}
    _run(built, tmp_path / "a", over, controllers=["pd"])
    _run(built, tmp_path / "b", over, controllers=["pd"])
    _run(built, tmp_path / "c", {**over, "noise_seed": 4}, controllers=["pd"])
    a, b, c = (read_trajectory(tmp_path / d / "trajectory_pd.csv")["x"] for d in "abc")
    assert np.array_equal(a, b)
    assert np.abs(a - c).max() > 1e-7


def test_mismatch_changes_plant_not_controller(built, default_run, tmp_path):
    design = built[0]
    _, nominal = default_run
    binary = built[3]
    stamp = binary.stat().st_mtime_ns
    _, res = _run(built, tmp_path, {"mismatch": {"m2": 1.5, "I2": 1.5}})
    assert binary.stat().st_mtime_ns == stamp  # same compiled controller and plant, new p only
    names = design["dynamics"]["params"]
    pp = res.report["plant_params"]
    assert pp["m2"] == 1.5 * design["params"]["m2"] and pp["m1"] == design["params"]["m1"]
    assert list(pp) == names
    for controller in CONTROLLERS:
        a = read_trajectory(nominal.out_dir / f"trajectory_{controller}.csv")
        b = read_trajectory(tmp_path / f"trajectory_{controller}.csv")
        assert np.array_equal(a["u"][0], b["u"][0])  # same state, same controller -> same torque
        assert np.abs(a["x"] - b["x"]).max() > 1e-6  # but the plant moves differently


def test_mismatch_does_not_touch_controller_python(fns, built):
    """In Python too: the controller function is built from design.json alone, the plant gets p."""
    from harness.simulate import simulate
    design = built[0]
    scn = scenario_with(design, {"duration": 0.2, "mismatch": {"g": 1.2}})
    tr = simulate(fns, scn, "ts_pdc")
    k = 100
    u, _ = fns.integral_controller(tr.x[k], tr.xr[k], fns.reference(tr.t[k])[1], tr.z[k])
    np.testing.assert_array_equal(np.asarray(u).ravel(), tr.u[k])


# ----------------------------------------------------------------------------------------------
# scenario validation: exit 2 naming the key, nothing written


def test_defaults_are_design_md_default_scenario():
    from modelgen.spec import load_model
    spec = load_model(MODEL)
    names = ["m1", "L1", "r1", "I1", "fv1", "m2", "L2", "r2", "I2", "fv2", "g"]
    from_file = parse_scenario(spec.scenario, n=2, params=names)
    import dataclasses
    # [scenario.baselines] is codegen's (the defaults of docs/design.md §1, spelled out): kept as given, not defaulted here
    assert dict(from_file.baselines) == {"pd_kp": 1000.0, "pd_kd": 30.0, "ct_kp": 900.0, "ct_kd": 60.0}
    assert dataclasses.replace(from_file, baselines=()) == parse_scenario({}, n=2, params=names)
    s = from_file
    assert (s.duration, s.dt, s.steps, s.substeps) == (20.0, 0.001, 20000, 1)
    assert s.initial_error == (0.0,) * 4 and s.torque_limit == (50.0, 50.0) and s.mismatch == ()
    t = s.times()
    w = s.disturbance()
    np.testing.assert_allclose(w[:, 0], 0.5 * np.sin(2 * t), atol=1e-15)
    np.testing.assert_allclose(w[:, 1], 0.5 * np.cos(3 * t), atol=1e-15)
    assert DEFAULTS["torque_limit"] == 50.0


BAD = {
    "unknown key": ("colour", "'red'", r"[scenario].colour"),
    "dt zero": ("dt", "0", r"[scenario].dt"),
    "dt text": ("dt", "'fast'", r"[scenario].dt"),
    "dt nan": ("dt", "nan", r"[scenario].dt"),
    "duration negative": ("duration", "-1", r"[scenario].duration"),
    "duration not whole steps": ("duration", "0.0015", r"[scenario].duration"),
    "substeps zero": ("substeps", "0", r"[scenario].substeps"),
    "substeps fraction": ("substeps", "1.5", r"[scenario].substeps"),
    "initial error length": ("initial_error", "[0.1, 0.0]", r"[scenario].initial_error"),
    "torque limit zero": ("torque_limit", "0", r"[scenario].torque_limit"),
    "torque limit length": ("torque_limit", "[1, 2, 3]", r"[scenario].torque_limit"),
    "amplitude negative": ("disturbance_amplitude", "-0.5", r"[scenario].disturbance_amplitude"),
    "frequency length": ("disturbance_frequency", "[1, 2, 3]", r"[scenario].disturbance_frequency"),
    "phase text": ("disturbance_phase", "['a', 'b']", r"[scenario].disturbance_phase[0]"),
    "noise negative": ("noise_amplitude", "-0.1", r"[scenario].noise_amplitude"),
    "bandwidth beyond nyquist": ("noise_bandwidth", "600.0", r"[scenario].noise_bandwidth"),
    "seed negative": ("noise_seed", "-1", r"[scenario].noise_seed"),
    "seed float": ("noise_seed", "1.5", r"[scenario].noise_seed"),
    "mismatch not a table": ("mismatch", "2.0", r"[scenario].mismatch"),
    "mismatch unknown param": ("mismatch", "{ payload = 1.5 }", r"[scenario].mismatch.payload"),
    "mismatch zero": ("mismatch", "{ m2 = 0.0 }", r"[scenario].mismatch.m2"),
    "settle time negative": ("settle_time", "-1.0", r"[scenario].settle_time"),
    "sensing not a table": ("sensing", "3", r"[scenario].sensing"),
    "sensing unknown key": ("sensing.latency", "1", r"[scenario.sensing].latency"),
    "encoder counts negative": ("sensing.encoder_counts", "-1", r"[scenario.sensing].encoder_counts"),
    "encoder counts fraction": ("sensing.encoder_counts", "1000.5", r"[scenario.sensing].encoder_counts"),
    "velocity unknown": ("sensing.velocity", "'observer'", r"[scenario.sensing].velocity"),
    "filter at nyquist": ("sensing.velocity_filter_hz", "500.0", r"[scenario.sensing].velocity_filter_hz"),
    "filter negative": ("sensing.velocity_filter_hz", "-1.0", r"[scenario.sensing].velocity_filter_hz"),
    "angle noise negative": ("sensing.noise_q", "-1e-4", r"[scenario.sensing].noise_q"),
    "velocity noise length": ("sensing.noise_dq", "[0.1, 0.1, 0.1]", r"[scenario.sensing].noise_dq"),
    "two periods of delay": ("sensing.delay_steps", "2", r"[scenario.sensing].delay_steps"),
    "delay reference unknown": ("sensing.delay_reference", "'late'", r"[scenario.sensing].delay_reference"),
    "delay reference not text": ("sensing.delay_reference", "['split']", r"[scenario.sensing].delay_reference"),
    "first command unknown": ("sensing.first_command", "'gravity'", r"[scenario.sensing].first_command"),
    "reference offset length": ("reference_offset", "[0.1, 0.2, 0.3]", r"[scenario].reference_offset"),
    "reference offset text": ("reference_offset", "'elbow'", r"[scenario].reference_offset"),
    "reference offset inf": ("reference_offset", "[0.0, inf]", r"[scenario].reference_offset[1]"),
}


@pytest.fixture(scope="module")
def earlier(built, tmp_path_factory):
    """A build folder holding design.json (scenario editable) and an earlier report.json."""
    d = tmp_path_factory.mktemp("earlier")
    shutil.copy(built[1], d / "design.json")
    (d / "report.json").write_text('{"earlier": true}\n')
    return d


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_scenario_option(case, earlier, capsys):
    key, value, where = BAD[case]
    design = json.loads((earlier / "design.json").read_text())
    import tomllib
    design["scenario"] = {**design.get("scenario", {}), **tomllib.loads(f"{key} = {value}")}
    bad = earlier / f"bad_{key}"
    bad.mkdir(exist_ok=True)
    (bad / "design.json").write_text(json.dumps(design))
    shutil.copy(earlier / "report.json", bad / "report.json")
    before = sorted(p.name for p in bad.parent.rglob("*"))
    # in the model file (design.json's scenario) ...
    assert run(main, [str(bad / "design.json")]) == 2
    err = capsys.readouterr().err
    assert where in err, err
    # ... and as a command-line override of a valid scenario
    assert run(main, [str(earlier / "design.json"), "--set", f"{key}={value}"]) == 2
    err = capsys.readouterr().err
    assert where in err, err
    assert sorted(p.name for p in bad.parent.rglob("*")) == before  # nothing written anywhere
    assert (bad / "report.json").read_text() == '{"earlier": true}\n'
    assert (earlier / "report.json").read_text() == '{"earlier": true}\n'


def test_sub_tables_are_not_ours():
    """[scenario.reference] is codegen's; [scenario.baselines] is kept as given for the harness to apply
    (codegen.functions.baseline_options validates it)."""
    import dataclasses
    s = parse_scenario({"reference": {"elbow": "down"}, "baselines": {"pd_kp": 500}}, n=2, params=[])
    assert s.baselines == (("pd_kp", 500),)
    assert dataclasses.replace(s, baselines=()) == parse_scenario({}, n=2, params=[])


def test_bad_run_time_baseline_gains_are_exit_2(earlier, capsys):
    assert run(main, [str(earlier / "design.json"), "--set", "baselines.pd_kp=-5"]) == 2
    assert "baselines" in capsys.readouterr().err
    assert (earlier / "report.json").read_text() == '{"earlier": true}\n'



# ----------------------------------------------------------------------------------------------
# failures of the C side: exit 4, nothing written


def test_compile_failure_is_exit_4_and_keeps_outputs(built, earlier, tmp_path, capsys):
    broken = tmp_path / "gen"
    shutil.copytree(built[2], broken)
    name = built[0]["name"]
    with open(broken / f"{name}.c", "a") as fh:
        fh.write("\n#error deliberately broken\n")
    before = sorted(p.name for p in earlier.iterdir())
    rc = run(main, [str(earlier / "design.json"), "--generated", str(broken), "--set", "duration=0.1"])
    assert rc == 4
    assert "deliberately broken" in capsys.readouterr().err
    assert sorted(p.name for p in earlier.iterdir()) == before
    assert (earlier / "report.json").read_text() == '{"earlier": true}\n'
    rc = run(main, [str(earlier / "design.json"), "--generated", str(tmp_path / "none")])
    assert rc == 4
    assert "generate the C first" in capsys.readouterr().err


def test_rerun_removes_outputs_it_does_not_replace(built, tmp_path):
    """--no-csv, --no-plot or a subset of controllers: no report.json beside an earlier run's files."""
    design, design_path, gen, binary = built
    shutil.copy(design_path, tmp_path / "design.json")
    common = [str(tmp_path / "design.json"), "--generated", str(gen), "--set", "duration=0.2"]
    assert run(main, common) == 0
    assert all((tmp_path / f"trajectory_{c}.csv").is_file() for c in CONTROLLERS)
    assert (tmp_path / "tracking.png").is_file()
    (tmp_path / "notes.txt").write_text("not ours\n")
    assert run(main, [*common, "--controllers", "pd", "--no-plot"]) == 0
    assert (tmp_path / "trajectory_pd.csv").is_file()
    assert not (tmp_path / "trajectory_ts_pdc.csv").exists()
    assert not (tmp_path / "trajectory_computed_torque.csv").exists()
    assert not (tmp_path / "tracking.png").exists()
    assert [e["controller"] for e in json.loads((tmp_path / "report.json").read_text())["controllers"]] == ["pd"]
    assert run(main, [*common, "--no-csv"]) == 0
    assert not list(tmp_path.glob("trajectory_*.csv")) and not (tmp_path / "tracking.png").exists()
    assert (tmp_path / "notes.txt").read_text() == "not ours\n"  # only the stage's own outputs go
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no staging leftovers


def test_only_listed_sources_are_compiled(built, tmp_path):
    """The sources come from <name>.mk (else CMakeLists.txt), never a glob: a stray .c is not linked."""
    from harness import compile_harness, generated_sources
    design, _, gen, _ = built
    name = design["name"]
    mine = tmp_path / "gen"
    shutil.copytree(gen, mine)
    listed = generated_sources(mine, name)
    (mine / "stray.c").write_text("#error a stray file must not be compiled\n")
    assert generated_sources(mine, name) == listed and mine / "stray.c" not in listed
    compile_harness(name, mine, tmp_path / "bin" / "harness")  # would fail if stray.c were compiled
    key = (tmp_path / "bin" / "harness.key").read_text()
    assert len(key.strip()) == 64 and not list((tmp_path / "bin").glob(".*"))  # no temp files left
    (mine / f"{name}.mk").unlink()
    assert generated_sources(mine, name) == listed  # the CMake list says the same
    (mine / "CMakeLists.txt").unlink()
    with pytest.raises(Exception, match=r"neither .*\.mk nor CMakeLists\.txt"):
        generated_sources(mine, name)


def test_cli_prints_table_and_writes(built, tmp_path):
    design, design_path, gen, _ = built
    shutil.copy(design_path, tmp_path / "design.json")
    r = _cli("-m", "harness", str(tmp_path / "design.json"), "--generated", str(gen),
             "--set", "duration=0.5")
    assert r.returncode == 0, r.stderr
    for c in CONTROLLERS:
        assert any(line.split()[:1] == [c] for line in r.stdout.splitlines()), r.stdout
        assert (tmp_path / f"trajectory_{c}.csv").is_file()
    rep = json.loads((tmp_path / "report.json").read_text())
    assert rep["scenario"]["duration"] == 0.5
    assert (tmp_path / "tracking.png").stat().st_size > 10_000


@pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")
@pytest.mark.slow
def test_harness_under_sanitizers(built, tmp_path):
    """The harness and the generated C under AddressSanitizer + UBSan: a clean short run."""
    design, _, gen, _ = built
    scn = scenario_with(design, {"duration": 0.2, "noise_amplitude": 0.2, "torque_limit": 2.0,
                                 "initial_error": [0.1, 0, 0, 0], "substeps": 2})
    try:
        res = run_harness(design, scn, out_dir=tmp_path, gen_dir=gen,
                          cflags="-O1 -g -fsanitize=address,undefined -fno-sanitize-recover=all")
    except Exception as exc:  # a toolchain without the sanitizer runtimes
        if "asan" in str(exc).lower() and "cannot find" in str(exc).lower():
            pytest.skip(f"no sanitizer runtime: {exc}")
        raise
    assert all(not e["diverged"] for e in res.report["controllers"])


TOY_H = """#ifndef TOY_H
#define TOY_H
#define TOY_N 1
#define TOY_NX 2
#define TOY_NP 2
#define TOY_STATUS_OUTSIDE 1
#define TOY_STATUS_NONFINITE 2
int toy_controller(const double x[2], const double xr[2], const double dxr[2], double u[1]);
int toy_pd_controller(const double x[2], const double xr[2], const double dxr[2], double u[1]);
int toy_ct_controller(const double x[2], const double xr[2], const double dxr[2], double u[1]);
int toy_integral_controller(const double x[2], const double xr[2], const double dxr[2], const double z[1], double u[1]);
int toy_pid_controller(const double x[2], const double xr[2], const double dxr[2], const double z[1], double u[1]);
int toy_ctpid_controller(const double x[2], const double xr[2], const double dxr[2], const double z[1], double u[1]);
int toy_split_pd_controller(const double x[2], const double xfb[2], const double xff[2], const double dxff[2],
                            double u[1]);
int toy_split_ct_controller(const double x[2], const double xfb[2], const double xff[2], const double dxff[2],
                            double u[1]);
int toy_split_integral_controller(const double x[2], const double xfb[2], const double xff[2],
                                  const double dxff[2], const double z[1], double u[1]);
int toy_split_pid_controller(const double x[2], const double xfb[2], const double xff[2], const double dxff[2],
                             const double z[1], double u[1]);
int toy_split_ctpid_controller(const double x[2], const double xfb[2], const double xff[2], const double dxff[2],
                               const double z[1], double u[1]);
void toy_integrate(const double y[2], const double xr[2], const double c[1], const double limit[1], double dt,
                   double z[1]);
int toy_reference(double t, double xr[2], double dxr[2]);
int toy_plant_step(const double x[2], const double u[1], const double w[1], const double p[2], double dt,
                   double x_next[2]);
void toy_velocity_estimate(const double q[1], double a, double dt, double state[2], double y[2]);
void toy_measure_init(const double q[1], double state[2]);
void toy_velocity_lowpass(double a, double w[1], double y[2]);
#endif
"""
TOY_C = """#include <math.h>
#include "toy.h"
/* a unit point mass with friction p[1], mass p[0]; semi-implicit Euler */
static int pd(const double *x, const double *xr, const double *dxr, double *u, double kp, double kd) {
  u[0] = dxr[1] + kp * (xr[0] - x[0]) + kd * (xr[1] - x[1]);
  return fabs(x[0]) > 1.0 ? TOY_STATUS_OUTSIDE : 0;
}
int toy_controller(const double x[2], const double xr[2], const double dxr[2], double u[1]) { return pd(x, xr, dxr, u, 100, 20); }
int toy_pd_controller(const double x[2], const double xr[2], const double dxr[2], double u[1]) { return pd(x, xr, dxr, u, 50, 10); }
int toy_ct_controller(const double x[2], const double xr[2], const double dxr[2], double u[1]) { return pd(x, xr, dxr, u, 25, 10); }
int toy_integral_controller(const double x[2], const double xr[2], const double dxr[2], const double z[1], double u[1]) {
  (void)z; return pd(x, xr, dxr, u, 100, 20);
}
int toy_pid_controller(const double x[2], const double xr[2], const double dxr[2], const double z[1], double u[1]) {
  int s = pd(x, xr, dxr, u, 50, 10); u[0] -= 40 * z[0]; return s;
}
int toy_ctpid_controller(const double x[2], const double xr[2], const double dxr[2], const double z[1], double u[1]) {
  int s = pd(x, xr, dxr, u, 25, 10); u[0] -= 20 * z[0]; return s;
}
/* the split forms: the feedforward dxff[1] (xff unused), the feedback at xfb */
static int spd(const double *x, const double *xfb, const double *dxff, double *u, double kp, double kd) {
  u[0] = dxff[1] + kp * (xfb[0] - x[0]) + kd * (xfb[1] - x[1]);
  return fabs(x[0]) > 1.0 ? TOY_STATUS_OUTSIDE : 0;
}
int toy_split_pd_controller(const double x[2], const double xfb[2], const double xff[2], const double dxff[2],
                            double u[1]) { (void)xff; return spd(x, xfb, dxff, u, 50, 10); }
int toy_split_ct_controller(const double x[2], const double xfb[2], const double xff[2], const double dxff[2],
                            double u[1]) { (void)xff; return spd(x, xfb, dxff, u, 25, 10); }
int toy_split_integral_controller(const double x[2], const double xfb[2], const double xff[2],
                                  const double dxff[2], const double z[1], double u[1]) {
  (void)xff; (void)z; return spd(x, xfb, dxff, u, 100, 20);
}
int toy_split_pid_controller(const double x[2], const double xfb[2], const double xff[2], const double dxff[2],
                             const double z[1], double u[1]) {
  int s = spd(x, xfb, dxff, u, 50, 10); (void)xff; u[0] -= 40 * z[0]; return s;
}
int toy_split_ctpid_controller(const double x[2], const double xfb[2], const double xff[2], const double dxff[2],
                               const double z[1], double u[1]) {
  int s = spd(x, xfb, dxff, u, 25, 10); (void)xff; u[0] -= 20 * z[0]; return s;
}
void toy_integrate(const double y[2], const double xr[2], const double c[1], const double limit[1], double dt,
                   double z[1]) {
  if (fabs(c[0]) < limit[0]) z[0] += dt * (y[0] - xr[0]);
}
int toy_reference(double t, double xr[2], double dxr[2]) {
  xr[0] = sin(t); xr[1] = cos(t); dxr[0] = cos(t); dxr[1] = -sin(t); return 0;
}
int toy_plant_step(const double x[2], const double u[1], const double w[1], const double p[2], double dt,
                   double x_next[2]) {
  double v = x[1] + dt * (u[0] + w[0] - p[1] * x[1]) / p[0];
  x_next[0] = x[0] + dt * v; x_next[1] = v; return 0;
}
void toy_velocity_estimate(const double q[1], double a, double dt, double state[2], double y[2]) {
  double v = (q[0] - state[0]) / dt;
  state[1] = y[1] = a * state[1] + (1.0 - a) * v; state[0] = y[0] = q[0];
}
void toy_measure_init(const double q[1], double state[2]) { state[0] = q[0]; state[1] = 0.0; }
void toy_velocity_lowpass(double a, double w[1], double y[2]) { w[0] = a * w[0] + (1.0 - a) * y[1]; y[1] = w[0]; }
"""


def test_one_harness_source_serves_any_model(tmp_path):
    """The model's name and size come from the generated header alone: a hand-written 1-joint toy."""
    gen = tmp_path / "generated" / "toy"
    gen.mkdir(parents=True)
    (gen / "toy.h").write_text(TOY_H)
    (gen / "toy.c").write_text(TOY_C)
    (gen / "toy.mk").write_text("TOY_DIR := $(dir $(lastword $(MAKEFILE_LIST)))\nTOY_SRCS := $(TOY_DIR)toy.c\n")
    design = {"name": "toy", "n": 1, "params": {"m": 1.0, "c": 0.5}, "dynamics": {"params": ["m", "c"]},
              "scenario": {"duration": 3.0, "dt": 0.01, "initial_error": [0.5, 0.0], "torque_limit": 20.0,
                           "mismatch": {"m": 2.0}}}
    scn = scenario_with(design, None)
    res = run_harness(design, scn, out_dir=tmp_path / "out", gen_dir=gen)
    assert [e["controller"] for e in res.report["controllers"]] == list(CONTROLLERS)
    e = _entry(res.report, "ts_pdc")
    assert len(e["rmse_q"]) == 1 and e["steps"] == 300 and e["domain_exits"] > 0  # q_r = sin t reaches the toy domain edge 1
    assert res.report["plant_params"] == {"m": 2.0, "c": 0.5}
    tr = read_trajectory(tmp_path / "out" / "trajectory_ts_pdc.csv")
    assert tr["x"].shape == (300, 2) and tr["u"].shape == (300, 1)
    assert (tmp_path / "out" / "trajectory_pd.csv").read_text().startswith("t,q1,dq1,q1_r,dq1_r,u1,status\n")
    # replay the toy loop in numpy from the documented semantics: same numbers
    w = scn.disturbance()
    tp = read_trajectory(tmp_path / "out" / "trajectory_pid.csv")
    for traj, kp, kd, ki in ((tr, 100, 20, 0), (tp, 50, 10, 40)):
        x = np.array([np.sin(0.0) + 0.5, np.cos(0.0)])
        z = 0.0
        for k in range(300):
            t = k * 0.01
            assert np.array_equal(traj["x"][k], x), k
            c = -np.sin(t) + kp * (np.sin(t) - x[0]) + kd * (np.cos(t) - x[1])
            c -= ki * z
            if abs(c) < 20.0:  # anti-windup: integrate the angle error only while unsaturated
                z += 0.01 * (x[0] - np.sin(t))
            u = min(max(c, -20.0), 20.0)
            v = x[1] + 0.01 * (u + w[k, 0] - 0.5 * x[1]) / 2.0
            x = np.array([x[0] + 0.01 * v, v])


def test_baseline_gains_change_at_run_time(built, fns, tmp_path):
    """--set baselines.pd_kp=... runs the PD (and computed torque) with those gains on the same C: equal to
    a C generated with them, and to the Python twin."""
    from codegen.functions import build_functions
    from harness.simulate import simulate
    design = built[0]
    new = {"pd_kp": [6000.0, 4000.0], "pd_kd": 22.0, "ct_kp": 2500.0, "ct_kd": [90.0, 70.0],
           "pid_kp": [3000.0, 2000.0], "pid_ki": 30000.0, "ctpid_kd": 80.0, "ctpid_ki": [4000.0, 12000.0]}
    over = {"duration": 0.5, "initial_error": [0.02, -0.01, 0.0, 0.0], "baselines": new,
            "sensing": {"velocity": "difference", "velocity_filter_hz": 150.0, "delay_steps": 1}}
    controllers = ["pd", "computed_torque", "pid", "ct_pid"]
    scn, res = _run(built, tmp_path, over, controllers=controllers)
    assert res.report["baselines"]["pd_kp"] == [6000.0, 4000.0] and res.report["baselines"]["pd_kd"] == [22.0, 22.0]
    assert res.report["baselines"]["pid_ki"] == [30000.0, 30000.0] and res.report["baselines"]["pid_kd"] == [30.0, 30.0]
    regenerated = build_functions({**design, "scenario": {**design["scenario"], "baselines": new}})
    for c in controllers:
        tr = read_trajectory(tmp_path / f"trajectory_{c}.csv")
        twin = simulate(fns, scn, c, design=design)
        np.testing.assert_allclose(tr["u"], twin.u, rtol=0, atol=TOL)
        direct = simulate(regenerated, scn, c)  # the gains compiled in (no change left to apply at run time)
        np.testing.assert_allclose(tr["u"], direct.u, rtol=1e-9, atol=1e-8)
        np.testing.assert_allclose(tr["x"], direct.x, rtol=0, atol=1e-9)
        np.testing.assert_array_equal(simulate(fns, scn, c).u, twin.u)  # design= only validates


def test_baseline_delta_covers_every_baseline(built):
    """baseline_gains/baseline_delta: one change per run-time baseline, in harness.c's <prefix>_delta
    order (Kp of every joint, then Kd, then Ki); zeros without a table, as the experiment's tuning relies on."""
    from harness.run import BASELINE_KEYS, baseline_gains

    design = built[0]
    from codegen.functions import BASELINE_DEFAULTS

    gains, delta = baseline_gains(design, scenario_with(design, SHORT))  # the compiled gains: no change
    assert set(gains) == set(BASELINE_DEFAULTS) and delta == {c: [0.0] * (len(k) * 2) for c, k in BASELINE_KEYS.items()}
    scn = scenario_with(design, {**SHORT, "baselines": {"pid_ki": [11000.0, 9000.0], "ctpid_kp": 1300.0,
                                                       "pd_kd": 40.0}})
    gains, delta = baseline_gains(design, scn)
    assert delta["pid"] == [0.0, 0.0, 0.0, 0.0, 1000.0, -1000.0]
    assert delta["ctpid"] == [100.0, 100.0, 0.0, 0.0, 0.0, 0.0]
    assert delta["pd"] == [0.0, 0.0, 10.0, 10.0] and delta["ct"] == [0.0] * 4
    assert gains["ctpid_ki"] == [8000.0, 8000.0]  # the compiled default where the run asks nothing


def test_integral_state_holds_while_saturated(built, fns):
    """The anti-windup of every controller, from the Python twin (which the C equals, above): a row
    whose command has |c_j| >= limit_j leaves z_j as it was; every other row adds dt (q_m - q_c); the
    integral of a PID at a tight limit differs from plain integration (the property is exercised)."""
    from harness.simulate import simulate

    design = built[0]
    scn = scenario_with(design, {"duration": 0.6, "initial_error": [0.05, -0.05, 0.0, 0.0], "torque_limit": [8.0, 3.0]})
    lim, dt, n = np.asarray(scn.torque_limit), scn.dt, scn.n
    for controller in ("pid", "ct_pid", "ts_pdc"):
        tr = simulate(fns, scn, controller)
        assert np.all(tr.z[0] == 0.0)
        held = np.abs(tr.command[:-1]) >= lim
        assert held.any() and (~held).any(), controller  # both branches happen
        dz = tr.z[1:] - tr.z[:-1]
        assert np.all(dz[held] == 0.0), controller
        e = tr.x[:-1, :n] - tr.xr[:-1, :n]  # exact angles (no encoder): q_m = q
        np.testing.assert_allclose(dz[~held], (dt * e)[~held], rtol=1e-9, atol=1e-18)
        if controller == "pid":  # the command is the PID's: -Ki z is in it
            assert np.abs(tr.z[-1] - dt * e.sum(axis=0)).max() > 1e-6


def test_reference_offset_moves_the_task(built, fns, default_run, tmp_path):
    """reference_offset adds exactly the offset to q_r (the recorded x_r, the controllers' reference, x(0)),
    dq_r unchanged, the torques those of another placement; C equals Python for the integral baselines."""
    from harness.simulate import simulate

    _, base = default_run
    off = [0.0, 1.5]  # the elbow toward the stretched arm
    scn, res = _run(built, tmp_path, {"reference_offset": off}, controllers=list(CONTROLLERS))
    assert res.report["scenario"]["reference_offset"] == off
    n = scn.n
    for c in CONTROLLERS:
        a = read_trajectory(base.out_dir / f"trajectory_{c}.csv")
        b = read_trajectory(tmp_path / f"trajectory_{c}.csv")
        assert np.array_equal(b["xr"][:, :n], a["xr"][:, :n] + np.array(off))
        assert np.array_equal(b["xr"][:, n:], a["xr"][:, n:])
        assert np.array_equal(b["x"][0], b["xr"][0])  # x(0) = x_r(0) + initial_error (0)
        assert not np.array_equal(b["u"], a["u"])  # another placement: other torques (gravity)
    for c in ("pid", "ct_pid"):
        py = simulate(fns, scn, c)
        tr = read_trajectory(tmp_path / f"trajectory_{c}.csv")
        for key in ("x", "xr", "u"):
            assert float(np.abs(tr[key] - getattr(py, key)).max()) <= TOL, (c, key)
