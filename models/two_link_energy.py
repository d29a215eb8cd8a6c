"""The seed's two-link arm written as a sympy model: kinetic and potential energy plus friction.

An example of a Python model file. It must define q, dq, params, domain and either T and V or
M, Cdq and G (optionally Fv, name, description, design, scenario). Joint angles from the downward
vertical; link 2's angle q2 is relative to link 1.
"""
import sympy as sp

name = "two_link_energy"
description = "Seed two-link arm from its energies (sympy model file)"

q1, q2 = sp.symbols("theta1 theta2")
dq1, dq2 = sp.symbols("omega1 omega2")
q, dq = [q1, q2], [dq1, dq2]
m1, m2, L1, r1, r2, I1, I2, b1, b2, g = sp.symbols("m1 m2 L1 r1 r2 I1 I2 fv1 fv2 g", positive=True)
params = {m1: 1.0, m2: 1.0, L1: 0.5, r1: 0.25, r2: 0.25,
          I1: 1.0 * 0.5**2 / 12, I2: 1.0 * 0.5**2 / 12, b1: 0.1, b2: 0.1, g: 9.81}

# Centres of mass, then velocities by differentiation along the motion.
t = sp.Symbol("t")
x1, y1 = r1 * sp.sin(q1), -r1 * sp.cos(q1)
x2, y2 = L1 * sp.sin(q1) + r2 * sp.sin(q1 + q2), -L1 * sp.cos(q1) - r2 * sp.cos(q1 + q2)
def speed2(x, y):
    vx = sum(sp.diff(x, qi) * dqi for qi, dqi in zip(q, dq))
    vy = sum(sp.diff(y, qi) * dqi for qi, dqi in zip(q, dq))
    return vx**2 + vy**2

T = (m1 * speed2(x1, y1) + I1 * dq1**2 + m2 * speed2(x2, y2) + I2 * (dq1 + dq2) ** 2) / 2
V = m1 * g * y1 + m2 * g * y2
Fv = [b1, b2]

domain = {"q": [["-pi", "pi"], ["-pi", "pi"]], "dq": [[-4.0, 4.0], [-4.0, 4.0]]}
design = {"sampled_hinf": True}  # as in two_link.toml: zeta also bounds the sampled vertex loops
scenario = {"dt": 0.001}
