"""lmi.quantization: the worst effect of a bounded rounding error, for frozen implemented loops.

Properties, on one frozen loop of the shipped arm with integral action: no rounding sequence with
|n_j| <= Δ/2 drives |e_q| or the command rate above the bound (random sequences and the worst one,
the signs of the impulse response reversed in time), and that worst sequence comes within 2 % of it
(the bound is the ℓ1 norm, attained by it). A coarser encoder scales the bound with Δ.
"""
from __future__ import annotations

import json
import math

import numpy as np
import pytest


@pytest.fixture(scope="module")
def one_loop(two_link_model):
    from lmi.implemented import Chain, loop_matrices
    from lmi.loop_certificate import inertia_scheduled
    from lmi.synthesis import _arrays

    model = json.loads((two_link_model / "model.json").read_text())
    ar = _arrays(model)
    A, E = np.asarray(ar["A"])[:1], np.asarray(ar["E"])[:1]
    ar1 = {"A": A, "E_lmi": E, "B": ar["B"], "D": ar["D"]}
    sensing = {"velocity": "difference", "velocity_filter_hz": 200.0, "delay_steps": 1, "dt": 0.001}
    F = inertia_scheduled(A, E, (120.0, 120.0), (0.3, 0.3), integral=(1.0, 1.0))
    Acal, Bcal, _, H = loop_matrices(A[0], E[0], np.asarray(ar["B"]), np.asarray(ar["D"]), Chain.of(sensing, 0.001), True)
    return ar1, sensing, F, (Acal, Bcal, H)


def _run(F, mats, noise, dt=0.001):
    """Per row k: e_q and the command rate of the loop driven by the rounding sequence ``noise`` alone,
    stepped from its definition (the measured angle carries n_k; e_q is the state before step k)."""
    from lmi.implemented import Chain, measurement_noise_input

    Acal, Bcal, H = mats
    n = F.shape[2]
    J, Hn = measurement_noise_input(Chain.of({"velocity": "difference", "velocity_filter_hz": 200.0, "delay_steps": 1}, dt),
                         2 * n, n, True)
    K = F[0][0]
    xi, u_prev, eq, rate = np.zeros(Acal.shape[0]), np.zeros(n), [], []
    for nk in noise:
        u = -K @ (H @ xi + Hn @ nk)
        eq.append(xi[:n].copy())
        rate.append((u - u_prev) / dt)
        xi = (Acal - Bcal @ K @ H) @ xi + (J - Bcal @ K @ Hn) @ nk
        u_prev = u
    return np.array(eq), np.array(rate)


def test_no_rounding_sequence_exceeds_the_bound_and_the_worst_one_attains_it(one_loop):
    from lmi.quantization import rounding_bound

    ar1, sensing, F, mats = one_loop
    counts = 65536
    b = rounding_bound(ar1, None, sensing, F, counts, polytope=False)
    half = math.pi / counts
    rng = np.random.default_rng(2)
    for _ in range(3):
        e, r = (np.abs(v).max(axis=0) for v in _run(F, mats, rng.uniform(-half, half, (3000, 2))))
        assert np.all(e <= np.array(b["e_q"])) and np.all(r <= np.array(b["torque_rate"]))
    # the worst sequence for |e_q1| at step T: n_{T-k} = half * sign(h_k) per input, h the impulse response
    T = 3000
    h = np.zeros((T, 2))
    for i in range(2):
        impulse = np.zeros((T, 2))
        impulse[0, i] = 1.0
        h[:, i] = _run(F, mats, impulse)[0][:, 0]
    worst = np.zeros((T + 1, 2))
    worst[1:T] = half * np.sign(h[T - 1:0:-1])      # n_j = (Δ/2) sign(h_{T-j}): e_q1 at T is Σ |h| Δ/2
    eq = _run(F, mats, worst)[0]
    assert abs(eq[T, 0]) <= b["e_q"][0]
    assert abs(eq[T, 0]) >= 0.98 * b["e_q"][0]
    coarse = rounding_bound(ar1, None, sensing, F, counts // 4, polytope=False)
    np.testing.assert_allclose(coarse["e_q"], 4 * np.array(b["e_q"]), rtol=1e-12)
