"""An independent numpy implementation of the controller (docs/design.md §7–§8), from design.json alone.

It shares no code with :mod:`codegen.translate` / :mod:`codegen.functions`: premises go through
``sympy.lambdify`` with ``sinc(x) = numpy.sinc(x/π)``, the rule weights are a Kronecker product of
the premise memberships (premise 1 the most significant factor), blending is ``tensordot``/``einsum``
over every vertex, and ``B₂`` is applied with ``numpy.linalg.solve``. The tests compare the generated C
against it.

    ctrl = NumpyController(design)
    u, status = ctrl(x, xr, dxr)              # one point
    U, S = ctrl.batch(X, XR, DXR)             # rows are points
"""
from __future__ import annotations

import numpy as np
import sympy as sp


def _np_sinc(x):
    return np.sinc(np.asarray(x, dtype=float) / np.pi)


class NumpyController:
    """``u = B₂⁻¹[E_v ẋ_r − A_h x_r]_{n+1..2n} − Σ_i Σ_k h_i v_k F_ik (x − x_r)`` and its status."""

    def __init__(self, design: dict):
        self.n = n = int(design["n"])
        self.state = list(design["state"])
        syms = [sp.Symbol(s) for s in self.state]
        local = {s.name: s for s in syms}
        local["sinc"] = sp.Function("sinc")
        prem = design["premises"]
        self.A_prem = [p for p in prem if p["matrix"] == "A"]
        self.E_prem = [p for p in prem if p["matrix"] == "E"]
        mods = [{"sinc": _np_sinc}, "numpy"]
        #: The premise functions ``z(*x)`` of :attr:`A_prem` and :attr:`E_prem`, in the same order.
        self.zA = [sp.lambdify(syms, sp.sympify(p["expr"], locals=local), modules=mods) for p in self.A_prem]
        self.zE = [sp.lambdify(syms, sp.sympify(p["expr"], locals=local), modules=mods) for p in self.E_prem]
        self.Av = np.array(design["A_vertices"], dtype=float)
        self.Ev = np.array(design["E_vertices"], dtype=float)
        self.F = np.array(design["gains"], dtype=float)
        self.B2 = np.array(design["B"], dtype=float)[n:, :]
        dom = design["domain"]
        self.lo = np.array([dom[s][0] if s in dom else -np.inf for s in self.state])
        self.hi = np.array([dom[s][1] if s in dom else np.inf for s in self.state])

    @staticmethod
    def _weights(fz, prem, x):
        h = np.ones(1)
        for f, p in zip(fz, prem):
            z = float(f(*x))
            w0 = min(max((p["max"] - z) / (p["max"] - p["min"]), 0.0), 1.0)
            h = np.kron(h, np.array([w0, 1.0 - w0]))
        return h

    def memberships(self, x) -> tuple[np.ndarray, np.ndarray]:
        """The rule weights at one state, clamped to the premise ranges.

        Parameters
        ----------
        x : array_like
            The state (2n values in design["state"] order).

        Returns
        -------
        tuple of numpy.ndarray
            ``(h, v)``: the weights of the A rules and of the E rules (premise 1 the most significant
            factor, digit 0 weighing ``(z_max − z)/(z_max − z_min)``).
        """
        return self._weights(self.zA, self.A_prem, x), self._weights(self.zE, self.E_prem, x)

    def __call__(self, x, xr, dxr):
        x, xr, dxr = (np.asarray(a, dtype=float).ravel() for a in (x, xr, dxr))
        big = np.finfo(np.float32).max  # same non-finite test as the generated code
        if not all(np.all(np.abs(a) <= big) for a in (x, xr, dxr)):
            return np.zeros(self.n), 2
        status = 0 if np.all((x >= self.lo) & (x <= self.hi)) else 1
        h, v = self.memberships(x)
        A = np.tensordot(h, self.Av, axes=1)
        E = np.tensordot(v, self.Ev, axes=1)
        Fb = np.einsum("i,k,ikrc->rc", h, v, self.F)
        uff = np.linalg.solve(self.B2, (E @ dxr - A @ xr)[self.n:])
        u = uff - Fb @ (x - xr)
        if not np.all(np.abs(u) <= big):
            return np.zeros(self.n), 2
        return u, status

    def batch(self, X, XR, DXR):
        """Rows of X, XR, DXR are points; returns (U, statuses)."""
        out = [self(x, xr, dxr) for x, xr, dxr in zip(X, XR, DXR)]
        return np.array([u for u, _ in out]), np.array([s for _, s in out])
