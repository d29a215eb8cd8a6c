"""lmi.premise_mismatch: the measured premises' error bound, the gain and feedforward mismatch it causes, and
the S-procedure verdict of the certificate's P.

Properties only: every rigorous bound is compared with the quantity it bounds, computed directly (the
measurement chain of harness.scenario.Sensing on simulated closed-loop runs and on adversarial synthetic
sequences, the blended gains and the feedforward at random premise pairs, the decay of V for perturbations).
"""
from __future__ import annotations

import copy
import json
import math

import numpy as np
import pytest
import sympy as sp

from lmi import blend as bl
from lmi import premise_mismatch as pm
from lmi.implemented import Chain, has_integral, layout, loop_gains, loop_matrices
from lmi.loop_certificate import certified_loops
from tests.helpers import run_cli
from tsfuzzy.errors import DesignError


@pytest.fixture(scope="module")
def shipped(two_link_model, two_link_build):
    model = json.loads((two_link_model / "model.json").read_text())
    design = two_link_build[0]
    s = bl.structure(model)
    cert, chain = bl.check_design(design)
    return model, design, s, cert, chain


@pytest.fixture(scope="module")
def record(shipped):
    return pm.premise_mismatch(*shipped[:2])


@pytest.fixture(scope="module")
def bounds(shipped, record):
    """The unrounded premise error bounds of the record's encoder."""
    model, design, s, cert, chain = shipped
    return pm.premise_error_bounds(model, s, chain, record["encoder_counts"], record["start_samples"])


def _premise_fn(model, s):
    """The premises (A then E) as a numpy function of the state ``(m, 2n) -> (m, p)`` (sympy's sinc is
    sin(x)/x, not numpy's normalised one)."""
    syms = [sp.Symbol(x) for x in model["state"]]
    loc = {x: v for x, v in zip(model["state"], syms)} | {"sinc": sp.sinc}
    exprs = [sp.sympify(e, locals=loc) for e in s.A_exprs + s.E_exprs]
    fs = [sp.lambdify(syms, e, modules="numpy") for e in exprs]
    fn = lambda X: np.stack([np.broadcast_to(f(*np.asarray(X, float).T), (len(X),)) for f in fs], axis=1)  # noqa: E731
    x = np.array([[0.3, -1.1, 0.7, -2.0]])[:, :len(syms)]
    want = [float(e.subs(dict(zip(syms, x[0])))) for e in exprs]
    np.testing.assert_allclose(fn(x)[0], want, rtol=1e-12, atol=1e-14)
    return fn


def _measure(x, chain: Chain, step: float):
    """The chain of harness.scenario.Sensing on true states ``x`` ``(K, 2n)`` at the samples: rounded angles,
    the difference quotient (0 at k = 0) through the filter (``v_f,0 = v_0``)."""
    n = x.shape[1] // 2
    q = np.floor(x[:, :n] / step + 0.5) * step if step > 0 else x[:, :n].copy()
    a = chain.pole
    v = np.zeros_like(q)
    vf = np.zeros_like(q)
    for k in range(len(x)):
        v[k] = ((q[k] - q[k - 1]) / chain.dt if k > 0 else 0.0) if chain.difference else x[k, n:]
        vf[k] = a * vf[k - 1] + (1.0 - a) * v[k] if k > 0 else v[k]
    return np.concatenate([q, vf], axis=1)


def _filter(qm, dt, a):
    """The filtered difference of the measured angles ``qm`` ``(K,)`` (v_0 = 0, v_f,0 = v_0)."""
    vf = np.zeros(len(qm))
    for k in range(1, len(qm)):
        vf[k] = a * vf[k - 1] + (1.0 - a) * (qm[k] - qm[k - 1]) / dt
    return vf


def _exact_motion(acc, dt, q0, v0):
    """Angles and velocities at the samples of a motion with piecewise constant acceleration ``acc[k]`` on
    ``[t_k, t_k+1)`` (exact)."""
    q, v = [q0], [v0]
    for a in acc:
        q.append(q[-1] + v[-1] * dt + 0.5 * a * dt * dt)
        v.append(v[-1] + a * dt)
    return np.array(q), np.array(v)


def _random_motion(rng, trial, dt, step, acc, vbar, K=400):
    """``(q, v, rounding)``: a bang-bang motion of K periods (|q̈| = ā on 90 % of them) from a start at ±v̄ or
    inside, kept within |q̇| ≤ v̄ as the bound assumes, and a rounding sequence in [−Δ/2, Δ/2] (uniform on odd
    trials, ±Δ/2 on even ones)."""
    v0 = vbar * rng.choice([-1.0, 1.0, rng.uniform(-1, 1)])
    a = acc * rng.choice([-1.0, 1.0], size=K) * (rng.random(K) < 0.9)
    vel = v0
    for k in range(K):
        if abs(vel + a[k] * dt) > vbar:
            a[k] = -a[k] if abs(vel - a[k] * dt) <= vbar else 0.0
        vel += a[k] * dt
    q, v = _exact_motion(a, dt, rng.uniform(-1, 1), v0)
    nn = rng.uniform(-step / 2, step / 2, size=K + 1) if trial % 2 else step / 2 * rng.choice([-1.0, 1.0], K + 1)
    return q, v, nn


# ---------------------------------------------------------------------------------------------------
# the velocity estimate
# ---------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("pole", [0.0, 0.2846095433360293, 0.8])
def test_velocity_error_bound_is_reached_and_never_exceeded(pole):
    """A constant acceleration with the worst rounding sequence (the newest error +Δ/2, every earlier one −Δ/2)
    reaches the bound to 0.1 % (it is exact); random bang-bang accelerations with random roundings in
    [−Δ/2, Δ/2] and starts at ±v̄ never exceed it from sample ``start`` on."""
    dt, step, acc, vbar, start = 1e-3, 2 * math.pi / 4096, 800.0, 4.0, 6
    chain = Chain(dt=dt, difference=True, pole=pole, delay=1)
    b = pm.velocity_error_bound(chain, step, acc, vbar, start)
    assert b["total"] >= b["lag"] + b["rounding"] + b["start"]
    # the worst case: q̈ = -ā (the estimate lags above), the rounding pushing the same way
    q, v = _exact_motion(np.full(100, -acc), dt, 0.0, 0.2)
    n = np.full(101, -step / 2)
    n[-1] = step / 2
    err = _filter(q + n, dt, pole)[-1] - v[-1]
    assert err <= b["total"]
    assert err >= 0.999 * (b["lag"] + b["rounding"])
    rng = np.random.default_rng(3)
    worst = 0.0
    for trial in range(300):
        q, v, nn = _random_motion(rng, trial, dt, step, acc, vbar)
        e = np.abs(_filter(q + nn, dt, pole) - v)[start:]
        assert np.all(e <= b["total"]), (trial, e.max(), b)
        worst = max(worst, e.max())
    assert worst > 0.3 * b["total"]


@pytest.mark.parametrize("lowpass", [0.7, 0.93])
def test_the_controllers_lowpass_is_inside_the_velocity_bound(lowpass):
    """With the controller's own low-pass after the filter (w_0 = v_m,0, w = b w + (1 − b) v_m): random
    bang-bang accelerations, roundings and starts at ±v̄ never exceed the bound from sample ``start`` on,
    and a constant acceleration reaches its lag to 0.1 %."""
    dt, step, acc, vbar, start, pole = 1e-3, 2 * math.pi / 4096, 800.0, 4.0, 10, 0.2846095433360293
    chain = Chain(dt=dt, difference=True, pole=pole, delay=1, lowpass=lowpass)
    b = pm.velocity_error_bound(chain, step, acc, vbar, start)
    plain = pm.velocity_error_bound(Chain(dt=dt, difference=True, pole=pole, delay=1), step, acc, vbar, start)
    assert b["lag"] > plain["lag"] and b["rounding"] == plain["rounding"]

    def lowpassed(qm):
        w = _filter(qm, dt, pole)
        for k in range(1, len(w)):
            w[k] = lowpass * w[k - 1] + (1.0 - lowpass) * w[k]
        return w

    q, v = _exact_motion(np.full(3000, -acc), dt, 0.0, 2.0)
    lag = (lowpassed(q) - v)[-1]
    assert b["lag"] * 0.999 <= lag <= b["total"]
    rng = np.random.default_rng(4)
    for trial in range(200):
        q, v, nn = _random_motion(rng, trial, dt, step, acc, vbar)
        e = np.abs(lowpassed(q + nn) - v)[start:]
        assert np.all(e <= b["total"]), (trial, e.max(), b)


def test_exact_velocity_through_the_filter():
    """Exact velocity with a filter: only the lag ā dt a/(1 − a), reached by a constant acceleration."""
    dt, acc, a = 1e-3, 500.0, 0.5
    chain = Chain(dt=dt, difference=False, pole=a, delay=1)
    b = pm.velocity_error_bound(chain, 1e-3, acc, 4.0)
    assert b["rounding"] == 0.0 and b["start"] == 0.0
    _, v = _exact_motion(np.full(300, acc), dt, 0.0, -0.5)
    vf = np.zeros_like(v)
    vf[0] = v[0]
    for k in range(1, len(v)):
        vf[k] = a * vf[k - 1] + (1 - a) * v[k]
    e = np.abs(vf - v)
    assert e.max() <= b["total"] and e[-1] >= 0.999 * b["lag"]


# ---------------------------------------------------------------------------------------------------
# the premise errors
# ---------------------------------------------------------------------------------------------------

def _dynamics(model):
    """``ddq(x, u, w)`` of the model's dynamics (numpy)."""
    st = [sp.Symbol(x) for x in model["state"]]
    loc = {x: v for x, v in zip(model["state"], st)}
    par = {sp.Symbol(k): float(v) for k, v in model["params"].items()}
    dyn = model["dynamics"]
    n = int(model["n"])
    f = lambda e: sp.lambdify(st, sp.sympify(e, locals=loc).subs(par), "numpy")  # noqa: E731
    M = [[f(e) for e in row] for row in dyn["M"]]
    h = [f(f"({dyn['Cdq'][i]}) + ({dyn['G'][i]}) + " + " + ".join(f"({dyn['Fv'][i][j]})*({model['state'][n + j]})"
                                                               for j in range(n))) for i in range(n)]

    def ddq(x, u, w):
        Mx = np.array([[float(e(*x)) for e in row] for row in M])
        return np.linalg.solve(Mx, u + w - np.array([float(e(*x)) for e in h]))

    return ddq


def test_premise_bound_contains_the_simulated_mismatch(shipped, record, bounds, two_link_build):
    """The implemented loop run by harness.simulate (the preset's chain, its 0.05 rad start that saturates,
    the path): |ẑ_p − z_p(t_k)| <= at_sample and |ẑ_p − z_p(t_k+1)|, |ẑ_p − z_p(t_k+2)| <= while_acting from
    sample ``start`` on; and the velocity estimate's error is within the bound of the run's own acceleration
    (from the dynamics at both ends of every period, 10 % room for the motion within it), which it approaches."""
    from codegen.functions import build_functions
    from harness.run import preset, scenario_with
    from harness.simulate import simulate

    model, design, s, cert, chain = shipped
    fns = build_functions(design)
    over = preset(design, record["preset"])
    over["duration"] = 3.0
    scn = scenario_with(design, over)
    assert scn.chain.encoder_counts == record["encoder_counts"]
    tr = simulate(fns, scn, "ts_pdc")
    assert tr.diverged_at is None
    step = scn.chain.encoder_step
    y = _measure(tr.x, chain, step)
    z = _premise_fn(model, s)
    box = s.box
    zhat = np.clip(z(y), box[:, 0], box[:, 1])              # the memberships clamp to the box
    zt = z(tr.x)
    k0 = record["start_samples"]
    # the bound assumes the state in the domain: the saturated start leaves it (|dq2| near 6 rad/s), so only
    # the samples k with x_k, x_k+1, x_k+2 inside count (and there must be most of them)
    lo = np.array([model["domain"][x][0] for x in model["state"]])
    hi = np.array([model["domain"][x][1] for x in model["state"]])
    inside = np.all((tr.x >= lo) & (tr.x <= hi), axis=1)
    ok = inside[k0:-2] & inside[k0 + 1:-1] & inside[k0 + 2:]
    assert ok.mean() > 0.95
    d0 = np.abs(zhat - zt)[k0:-2][ok]
    d1 = np.maximum(np.abs(zhat[k0:-2] - zt[k0 + 1:-1]), np.abs(zhat[k0:-2] - zt[k0 + 2:]))[ok]
    assert np.all(d0 <= np.asarray(bounds["at_sample"])[None, :])
    assert np.all(np.maximum(d0, d1) <= np.asarray(bounds["while_acting"])[None, :])
    # the state errors
    n = s.n
    assert np.all(np.abs(y[:, :n] - tr.x[:, :n]) <= bounds["state"]["angle"][0])
    verr = np.abs(y[k0:, n:] - tr.x[k0:, n:])[inside[k0:]]
    assert np.all(verr <= np.asarray(bounds["state"]["velocity"])[None, :])
    ddq = _dynamics(model)
    W = scn.disturbance()
    acc = max(max(np.abs(ddq(tr.x[k], tr.u[k], W[k])).max(), np.abs(ddq(tr.x[k + 1], tr.u[k], W[k])).max())
              for k in range(len(tr.x) - 1))
    assert acc <= bounds["acceleration_bound"]
    own = pm.velocity_error_bound(chain, step, 1.1 * acc, float(np.abs(tr.x[:, n:]).max()), k0)
    assert verr.max() <= own["total"]
    assert verr.max() >= 0.05 * own["total"]


def test_more_counts_less_rounding(shipped):
    model, design, s, cert, chain = shipped
    coarse, fine, exact = (pm.premise_error_bounds(model, s, chain, c) for c in (4096, 1 << 20, 0))
    assert all(a > b > c for a, b, c in zip(coarse["rounding"][2:4], fine["rounding"][2:4], exact["rounding"][2:4]))
    assert exact["rounding"] == [0.0] * len(s.names)
    assert all(a <= b for a, b in zip(exact["at_sample"], coarse["at_sample"]))


# ---------------------------------------------------------------------------------------------------
# the gain mismatch
# ---------------------------------------------------------------------------------------------------

def _loop_pieces(design, s, chain, cert):
    n = s.n
    G = loop_gains(design["gains"], design.get("integral_gains"))
    integral = has_integral(G, n)
    at, size = layout(chain, 2 * n, n, integral)
    _, _, _, H = loop_matrices(np.zeros((2 * n, 2 * n)), np.eye(2 * n), design["B"], design["D"], chain, integral)
    return G, at, H, np.asarray(cert["P_scaled"], float), np.asarray(cert["scale"], float)


def test_gain_mismatch_bound_covers_random_premise_pairs(shipped, bounds):
    """At random z in the box and ẑ within the premise error bound (clamped to the box; half of them at the
    bound's corners), ‖F(ẑ) − F(z)‖ and the one-step map's change −e_u M(z')⁻¹ (F(ẑ) − F(z)) H, in the scaled
    coordinates and in the norm of P, stay below the bounds."""
    model, design, s, cert, chain = shipped
    G, at, H, P, scale = _loop_pieces(design, s, chain, cert)
    dz = np.asarray(bounds["at_sample"])
    b = pm.gain_mismatch_bound(s, G, dz, H, scale, P, at["u"])
    rng = np.random.default_rng(5)
    box = s.box
    m = 400
    z = box[:, 0] + rng.random((m, len(box))) * (box[:, 1] - box[:, 0])
    u = np.where(rng.random((m, 1)) < 0.5, rng.choice([-1.0, 1.0], z.shape), rng.uniform(-1, 1, z.shape))
    zh = np.clip(z + u * dz, box[:, 0], box[:, 1])
    dF = bl.blended_gains(s, G, zh) - bl.blended_gains(s, G, z)
    zE = box[len(s.A_box):, 0] + rng.random((m, len(s.E_box))) * (box[len(s.A_box):, 1] - box[len(s.A_box):, 0])
    Minv = np.linalg.inv(s.E(zE)[:, s.n:, s.n:])
    Lt = np.linalg.cholesky(P).T
    Lti = np.linalg.inv(Lt)
    seen = {"gain": 0.0, "scaled": 0.0, "P": 0.0}
    for j in range(m):
        D = np.zeros((len(P), len(P)))
        D[at["u"]] = -Minv[j] @ dF[j] @ H
        Ds = D * scale[None, :] / scale[:, None]
        seen["gain"] = max(seen["gain"], np.linalg.norm(dF[j], 2))
        seen["scaled"] = max(seen["scaled"], np.linalg.norm(Ds, 2))
        seen["P"] = max(seen["P"], np.linalg.norm(Lt @ Ds @ Lti, 2))
    for key in seen:
        assert seen[key] <= b[key], key
        assert seen[key] >= 0.05 * b[key], (key, seen[key], b[key])


def test_s_procedure_verdict_agrees_with_a_direct_check(shipped, record):
    """The verdict is the comparison of the (rounded-up) bound with the (rounded-down) tolerance; where it does
    not hold the S-procedure refuses the bound directly; at the tolerance it proves it, and random Δ of that
    norm at random hull points keep V decreasing; in the norm of P (lossless) a rank-one Δ of the size of the
    gain-mismatch bound aligned with the worst vertex breaks the decay."""
    model, design, s, cert, chain = shipped
    G = loop_gains(design["gains"], design.get("integral_gains"))
    P, scale = np.asarray(cert["P_scaled"]), np.asarray(cert["scale"])
    loops, _, _ = certified_loops(design["A_vertices"], design["E_vertices"], design["B"], design["D"], G, chain)
    hull = np.array([A * scale[None, :] / scale[:, None] for _, A, _ in loops])
    Lt = np.linalg.cholesky(P).T
    Lti = np.linalg.inv(Lt)
    Ws = {"scaled": np.eye(len(P)), "P": P}
    gm = record["gain_mismatch"]["at_sample"]
    meets = any(gm[k] < t["delta"] for k in Ws for t in record["tolerance"][k])
    if not meets:      # bounds rounded up, tolerances down: a verdict that holds meets them after rounding
        assert not record["holds"]
    rng = np.random.default_rng(2)
    for key, W in Ws.items():
        for t in record["tolerance"][key]:
            rho, delta = t["rho"], t["delta"]
            assert delta > 0
            assert bl.proves(P, W, hull, rho, delta, bl.best_mu(P, W, hull, rho, delta)[0])
            for _ in range(50):
                w = rng.dirichlet(np.ones(len(hull)) * 0.3)
                A = np.einsum("j,jab->ab", w, hull)
                X = rng.standard_normal(P.shape)
                D = X / np.linalg.norm(X, 2) if key == "scaled" else Lti @ (X / np.linalg.norm(X, 2)) @ Lt
                D *= delta * rng.random()
                S = rho ** 2 * P - (A + D).T @ P @ (A + D)
                assert np.linalg.eigvalsh((S + S.T) / 2)[0] > 0
            if not record["holds"]:
                b = gm[key]
                assert b >= delta
                assert not bl.proves(P, W, hull, rho, b, bl.best_mu(P, W, hull, rho, b)[0])
    if not record["holds"]:
        rho = record["tolerance"]["P"][-1]["rho"]
        norms = [np.linalg.norm(Lt @ A @ Lti, 2) for A in hull]
        j = int(np.argmax(norms))
        U, _, Vt = np.linalg.svd(Lt @ hull[j] @ Lti)
        D = Lti @ (gm["P"] * np.outer(U[:, 0], Vt[0])) @ Lt
        S = rho ** 2 * P - (hull[j] + D).T @ P @ (hull[j] + D)
        assert np.linalg.eigvalsh((S + S.T) / 2)[0] < 0


# ---------------------------------------------------------------------------------------------------
# the feedforward
# ---------------------------------------------------------------------------------------------------

def test_feedforward_bound_contains_sampled_values(shipped, record, bounds, two_link_build):
    """u_ff(ẑ) − u_ff(z) at random task samples and premise pairs within the bound stays below the per-joint
    bound, which the worst sample with the worst signs reaches; the formula is the generated controller's (at
    y = x_r, no integral, the command is u_ff at the memberships of x_r)."""
    from codegen.functions import build_functions
    from lmi.region import reference_samples

    model, design, s, cert, chain = shipped
    n = s.n
    refs = reference_samples(model, (model.get("uncertainty") or {}).get("reference_offsets"))
    B2inv = np.linalg.inv(np.asarray(design["B"], float)[n:])
    pA = len(s.A_box)

    def uff(z, xr, dxr):
        return B2inv @ (s.E(z[pA:]) @ dxr - s.A(z[:pA]) @ xr)[n:]

    fns = build_functions(design)
    zfn = _premise_fn(model, s)
    xr, dxr = refs[0]
    for k in (0, 4000, 12000):
        u, _ = fns.integral_controller(xr[:, k], xr[:, k], dxr[:, k], np.zeros(n))
        zk = np.clip(zfn(xr[:, k][None])[0], s.box[:, 0], s.box[:, 1])
        np.testing.assert_allclose(np.asarray(u).ravel(), uff(zk, xr[:, k], dxr[:, k]), rtol=1e-9, atol=1e-9)
    for key in ("while_acting", "at_sample"):
        dz = np.asarray(bounds[key])
        bound, per = pm.feedforward_mismatch(s, design["B"], refs, dz)
        assert np.all(np.asarray(record["feedforward_mismatch"][key]) >= bound * (1 - 1e-12))
        rng = np.random.default_rng(7)
        box = s.box
        seen = np.zeros(n)
        for xr, dxr in refs:
            ks = rng.integers(0, xr.shape[1], 300)
            for k in ks:
                z = box[:, 0] + rng.random(len(box)) * (box[:, 1] - box[:, 0])
                zh = np.clip(z + rng.uniform(-1, 1, len(box)) * dz, box[:, 0], box[:, 1])
                seen = np.maximum(seen, np.abs(uff(zh, xr[:, k], dxr[:, k]) - uff(z, xr[:, k], dxr[:, k])))
            # the worst sample per joint with the worst signs: z at the box's end, ẑ = z ± dz (dz <= width)
            for j in range(n):
                c = np.stack([(B2inv @ ((-(C @ xr)) if p < pA else C @ dxr)[n:])[j]
                              for p, C in enumerate(list(s.A_coeff) + list(s.E_coeff))])      # (p, samples)
                k = int(np.argmax(dz @ np.abs(c)))
                sign = np.sign(c[:, k])
                z = np.where(sign > 0, box[:, 0], box[:, 1])
                zh = z + sign * dz
                seen[j] = max(seen[j], abs((uff(zh, xr[:, k], dxr[:, k]) - uff(z, xr[:, k], dxr[:, k]))[j]))
        assert np.all(seen <= bound)
        assert np.all(seen >= 0.999 * bound), (key, seen, bound)


# ---------------------------------------------------------------------------------------------------
# the record and the command line
# ---------------------------------------------------------------------------------------------------

def test_the_record(shipped, record, bounds):
    """JSON-serialisable and deterministic; bounds rounded up; the parts add up; the blend's bound is lmi.blend's;
    the verdict with the blend needs the verdict alone; under 15 s for the shipped design (30 s on a loaded
    machine)."""
    model, design = shipped[:2]
    json.dumps(record)
    pe = record["premise_error"]
    for key in ("at_sample", "while_acting", "rounding", "velocity_estimate", "delay"):
        assert all(r >= b for r, b in zip(pe[key], bounds[key]))
    for p in range(len(pe["at_sample"])):
        assert bounds["at_sample"][p] <= bounds["while_acting"][p] <= bounds["width"][p]
        assert bounds["at_sample"][p] <= (bounds["rounding"][p] + bounds["velocity_estimate"][p]) * (1 + 1e-8)
        assert bounds["while_acting"][p] <= (bounds["at_sample"][p] + bounds["delay"][p]) * (1 + 1e-8)
    gm = record["gain_mismatch"]
    for k in ("gain", "scaled", "P"):
        assert gm["at_sample"][k] <= gm["while_acting"][k]
        assert record["rounding_only"]["gain_mismatch"][k] <= gm["at_sample"][k]
    for k in ("scaled", "P"):
        assert record["with_blend"][k] >= max(record["blend"][k], gm["at_sample"][k])
    sb = design.get("sampled_blend")
    if sb and "delta_total" in sb:
        for k in ("scaled", "P"):
            assert record["blend"][k] == pytest.approx(sb["delta_total"][k], rel=0.02)
    if record["holds_with_blend"]:
        assert record["holds"]
    if record["holds"]:
        assert record["ratio"] < 1.0
    else:
        assert record["ratio"] >= 1.0 and record["proved_with"] is None
    if record["break_even_acceleration"]:
        assert record["break_even_acceleration"]["value"] > 0
    elif not record["rounding_only"]["holds"]:
        assert record["rounding_only"]["ratio"] >= 1.0
    assert record["time"]["total"] < 30.0
    assert record["covers"] and record["assumes"]
    again = pm.premise_mismatch(model, design)
    assert {k: v for k, v in again.items() if k != "time"} == {k: v for k, v in record.items() if k != "time"}


def test_given_acceleration(shipped, record):
    """A smaller acceleration bound gives smaller errors (the part it drives), and the record says it is given."""
    model, design = shipped[:2]
    acc = record["state_error"]["acceleration_bound"] / 100.0
    small = pm.premise_mismatch(model, design, acceleration=acc)
    assert small["acceleration_given"] and any("given" in a for a in small["assumes"])
    assert small["state_error"]["velocity_parts"]["lag"][0] < record["state_error"]["velocity_parts"]["lag"][0]
    assert small["gain_mismatch"]["at_sample"]["P"] <= record["gain_mismatch"]["at_sample"]["P"]
    assert small["gain_mismatch"]["at_sample"]["P"] >= small["rounding_only"]["gain_mismatch"]["P"]
    with pytest.raises(ValueError, match="acceleration"):
        pm.premise_mismatch(model, design, acceleration=-1.0)


def test_argument_checks(shipped):
    model, design = shipped[:2]
    with pytest.raises(DesignError, match="implemented_certificate"):
        pm.premise_mismatch(model, {k: v for k, v in design.items() if k != "implemented_certificate"})
    with pytest.raises(DesignError, match="polytope"):
        pm.premise_mismatch(model, {**design, "premise_set": {"used": "polytope"}})
    noisy = copy.deepcopy(model)
    name = design["design_options"]["implemented_loop"]["preset"]
    noisy["scenario"]["presets"][name]["sensing"]["noise_q"] = 1e-5
    with pytest.raises(DesignError, match="noise"):
        pm.premise_mismatch(noisy, design)
    with pytest.raises(ValueError, match="counts"):
        pm.premise_mismatch(model, design, counts=-1)
    with pytest.raises(ValueError, match="start"):
        pm.premise_mismatch(model, design, start=0)
    with pytest.raises(ValueError):
        pm.velocity_error_bound(Chain(dt=1e-3, difference=True, pole=1.0, delay=1), 0.0, 1.0, 1.0)


def test_command_line(shipped, record, two_link_model, two_link_build, tmp_path):
    """Exit 0 when it holds, 3 when not, 2 for unreadable input; the printed record is the function's."""
    r = run_cli("-m", "lmi.premise_mismatch", str(two_link_model / "model.json"), str(two_link_build[1]))
    assert r.returncode == (0 if record["holds"] else 3), r.stderr
    out = json.loads(r.stdout)
    assert out["gain_mismatch"] == record["gain_mismatch"] and out["holds"] == record["holds"]
    bad = tmp_path / "bad.json"
    bad.write_text("{")
    r = run_cli("-m", "lmi.premise_mismatch", str(bad), str(two_link_build[1]))
    assert r.returncode == 2
