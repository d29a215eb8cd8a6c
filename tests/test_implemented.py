"""lmi.implemented: the frozen implemented loop (ZOH plant, measurement chain, delay) as one matrix.

Held to the documented chain step by step (the recurrences of harness/scenario.py's Sensing, written
out here), and to the sampled check of the ideal loop.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from lmi.implemented import Chain, closed_loop, loop_matrices, worst_radius
from lmi.sampled import sampled_check, zoh

RNG = np.random.default_rng(5)
n = 2
A = np.block([[np.zeros((n, n)), np.eye(n)], [np.array([[-9.0, 1.0], [2.0, -3.0]]), -0.1 * np.eye(n)]])
E = np.block([[np.eye(n), np.zeros((n, n))], [np.zeros((n, n)), np.array([[0.4, 0.1], [0.1, 0.2]])]])
B = np.vstack([np.zeros((n, n)), np.eye(n)])
D = B.copy()
F = np.hstack([np.diag([300.0, 200.0]), np.diag([8.0, 5.0])])


K = np.diag([4000.0, 2500.0])   # on the integral of the measured angle error


@pytest.mark.parametrize("difference", [False, True])
@pytest.mark.parametrize("f_hz", [0.0, 150.0])
@pytest.mark.parametrize("delay", [0, 1])
@pytest.mark.parametrize("integral", [False, True])
@pytest.mark.parametrize("lowpass_hz", [0.0, 60.0])
def test_the_matrix_runs_the_documented_chain(difference, f_hz, delay, integral, lowpass_hz):
    dt = 1e-3
    chain = Chain.of({"velocity": "difference" if difference else "exact", "velocity_filter_hz": f_hz,
                      "delay_steps": delay, "velocity_lowpass_hz": lowpass_hz}, dt)
    Acal, Bcal, G, H = loop_matrices(A, E, B, D, chain, integral)
    FK = np.hstack([F, K]) if integral else F
    Acl = Acal - Bcal @ FK @ H
    np.testing.assert_array_equal(Acl, closed_loop(A, E, B, D, FK, chain))
    Phi, Gam = zoh(A, B, E, dt)
    _, Gw = zoh(A, D, E, dt)
    a = math.exp(-2 * math.pi * f_hz * dt) if f_hz else 0.0
    ac = math.exp(-2 * math.pi * lowpass_hz * dt) if lowpass_hz else 0.0   # the controller's own low-pass
    e = RNG.normal(size=2 * n) * 1e-2
    w = RNG.normal(size=(30, n))
    q_prev, v_f, pending = e[:n].copy(), None, np.zeros(n)
    # the state the matrix starts from: at k = 0 the previous angle is q itself and the filter is at v_0
    xi = [e]
    if difference:
        xi.append(q_prev)
    v0 = (e[:n] - q_prev) / dt if difference else e[n:]
    if a:
        xi.append(v0)
    w_c = RNG.normal(size=n) * 1e-2     # the low-pass's previous output: any value
    if ac:
        xi.append(w_c)
    z = RNG.normal(size=n) * 1e-4
    if integral:
        xi.append(z)
    if delay:
        xi.append(pending)
    xi = np.concatenate(xi)
    v_f = v0.copy()
    for k in range(30):
        v = (e[:n] - q_prev) / dt if difference else e[n:]
        v_f = a * v_f + (1 - a) * v if a else v
        w_c = ac * w_c + (1 - ac) * v_f if ac else v_f
        c = -F @ np.concatenate([e[:n], w_c]) - (K @ z if integral else 0.0)
        z = z + dt * e[:n]                 # the integral of the measured angle error, after the command
        u = pending if delay else c
        pending = c
        q_prev = e[:n].copy()
        e = Phi @ e + Gam @ u + Gw @ w[k]
        xi = Acl @ xi + G @ w[k]
        np.testing.assert_allclose(xi[:2 * n], e, rtol=1e-9, atol=1e-12, err_msg=f"step {k}")


def test_the_ideal_chain_is_the_sampled_check():
    As, Es = [A, A * 1.1], [E, E * 0.9]
    gains = [[F, F * 1.2], [F * 0.8, F]]
    ideal = Chain.of({}, 2e-3)
    assert ideal.ideal
    radius, pair = worst_radius(As, Es, B, D, gains, ideal)
    check = sampled_check(np.array(As), np.array(Es), B, np.array(gains), 2e-3, 0.999)
    assert radius == pytest.approx(check["worst_modulus"], rel=1e-12)
    assert pair == list(check["worst_pair"])


def test_integral_action_removes_the_static_disturbance_gain():
    """With the integral state fed back, a constant torque disturbance leaves no steady angle error
    (the static gain from w to e_q is zero); without it the same PD leaves one."""
    chain = Chain.of({"velocity": "difference", "velocity_filter_hz": 200.0, "delay_steps": 1}, 1e-3)
    for FK, zero in ((np.hstack([F, K]), True), (F, False)):
        Acal, Bcal, G, H = loop_matrices(A, E, B, D, chain, FK.shape[1] == 3 * n)
        Acl = Acal - Bcal @ FK @ H
        assert np.max(np.abs(np.linalg.eigvals(Acl))) < 1
        static = np.linalg.solve(np.eye(Acl.shape[0]) - Acl, G)[:n]
        assert (np.abs(static).max() < 1e-12) == zero, static
    with pytest.raises(ValueError, match="columns"):
        closed_loop(A, E, B, D, F[:, :3], chain)


def test_a_period_of_delay_costs_margin():
    dt = 1e-3
    r0 = np.max(np.abs(np.linalg.eigvals(closed_loop(A, E, B, D, F, Chain.of({}, dt)))))
    r1 = np.max(np.abs(np.linalg.eigvals(closed_loop(A, E, B, D, F, Chain.of({"delay_steps": 1}, dt)))))
    assert closed_loop(A, E, B, D, F, Chain.of({"delay_steps": 1}, dt)).shape == (3 * n, 3 * n)
    assert r1 > r0


@pytest.mark.parametrize("lowpass_hz", [0.0, 60.0])
def test_the_rounding_enters_where_the_chain_reads_the_angle(lowpass_hz):
    """``measurement_noise_input``: an error n_k on the measured angles, stepped through the documented
    chain (difference, filter, the controller's low-pass, integral, delay), moves the true error as the
    matrix loop ``ξ⁺ = (𝒜 − ℬFH) ξ + (J − ℬFHn) n`` does."""
    from lmi.implemented import measurement_noise_input

    dt = 1e-3
    chain = Chain.of({"velocity": "difference", "velocity_filter_hz": 150.0, "delay_steps": 1,
                      "velocity_lowpass_hz": lowpass_hz}, dt)
    Acal, Bcal, _, H = loop_matrices(A, E, B, D, chain, True)
    FK = np.hstack([F, K])
    J, Hn = measurement_noise_input(chain, 2 * n, n, True)
    Acl, Nn = Acal - Bcal @ FK @ H, J - Bcal @ FK @ Hn
    Phi, Gam = zoh(A, B, E, dt)
    a, ac = chain.pole, chain.lowpass
    noise = RNG.uniform(-1e-4, 1e-4, size=(40, n))
    e, q_prev, v_f, w_c, z, pending = np.zeros(2 * n), np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n)
    xi = np.zeros(Acl.shape[0])
    for k in range(40):
        qm = e[:n] + noise[k]
        v_f = a * v_f + (1 - a) * (qm - q_prev) / dt
        w_c = ac * w_c + (1 - ac) * v_f if ac else v_f
        c = -FK @ np.concatenate([qm, w_c, z])
        z = z + dt * qm
        u, pending, q_prev = pending, c, qm
        e = Phi @ e + Gam @ u
        xi = Acl @ xi + Nn @ noise[k]
        np.testing.assert_allclose(xi[:2 * n], e, rtol=1e-9, atol=1e-15, err_msg=f"step {k}")
