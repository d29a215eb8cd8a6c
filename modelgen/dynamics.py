"""Rigid-body dynamics by Lagrange's equations.

``M(q) q̈ + C(q, dq) dq + G(q) + Fv dq = τ + w``

Everything stays symbolic in the physical parameters (``m1, L1, r1, I1, fv1, …, g``) so that the
checks can compare with closed forms and hand-written models for any parameter values, and the
generated plant can take the parameters as an input vector. :func:`numeric` substitutes the model
file's values (as exact rationals, so that symbolic identities stay exact).
"""
from __future__ import annotations

import random
from dataclasses import dataclass
from fractions import Fraction

import sympy as sp

from tsfuzzy.errors import ModelError
from .robots import exact
from .spec import ChainRobot, ModelSpec, SpatialRobot, SymbolicRobot



def state_symbols(n: int) -> tuple[tuple[sp.Symbol, ...], tuple[sp.Symbol, ...]]:
    """The canonical state symbols ``q1..qn`` (rad) and ``dq1..dqn`` (rad/s), real-valued."""
    q = tuple(sp.Symbol(f"q{j + 1}", real=True) for j in range(n))
    dq = tuple(sp.Symbol(f"dq{j + 1}", real=True) for j in range(n))
    return q, dq


@dataclass(frozen=True)
class Dynamics:
    """``M q̈ + Cdq + G + Fv dq = τ + w`` with symbolic parameters.

    Attributes
    ----------
    q, dq : tuple of Symbol
        Joint angles and speeds, ``q1..qn``, ``dq1..dqn``.
    params : tuple of (Symbol, Rational)
        Physical parameters in the order of the generated plant's parameter vector ``p``, with the
        model file's values as exact rationals.
    M : Matrix (n x n)
        Inertia matrix M(q).
    Cdq : Matrix (n x 1)
        Coriolis and centrifugal torques C(q, dq) dq.
    G : Matrix (n x 1)
        Gravity torques G(q) = ∂V/∂q.
    Fv : Matrix (n x n)
        Viscous friction.
    """

    q: tuple[sp.Symbol, ...]
    dq: tuple[sp.Symbol, ...]
    params: tuple[tuple[sp.Symbol, sp.Rational], ...]
    M: sp.Matrix
    Cdq: sp.Matrix
    G: sp.Matrix
    Fv: sp.Matrix

    @property
    def n(self) -> int:
        return len(self.q)

    @property
    def values(self) -> dict[sp.Symbol, sp.Rational]:
        """Parameter symbol → value, for ``expr.subs(dyn.values)``."""
        return dict(self.params)

    def christoffel_C(self, dM: list[sp.Matrix] | None = None) -> sp.Matrix:
        """The Christoffel-symbol factorization C(q, dq) of ``Cdq`` (Ṁ − 2C skew-symmetric).

        ``C_kj = Σ_i ½ (∂M_kj/∂q_i + ∂M_ki/∂q_j − ∂M_ij/∂q_k) dq_i``. ``dM``, the matrices ∂M/∂q_i,
        may be given when the caller has them cheaper than sympy's ``diff`` (a URDF chain's, exactly).
        """
        n, q, dq, M = self.n, self.q, self.dq, self.M
        if dM is None:
            dM = [M.diff(qi) for qi in q]  # each entry differentiated once
        C = sp.zeros(n, n)
        for k in range(n):
            for j in range(n):
                C[k, j] = sp.expand(sum(
                    sp.Rational(1, 2) * (dM[i][k, j] + dM[j][k, i] - dM[k][i, j]) * dq[i]
                    for i in range(n)
                ))
        return C


def lagrange(T: sp.Expr, V: sp.Expr, q, dq) -> tuple[sp.Matrix, sp.Matrix, sp.Matrix]:
    """M, C·dq and G from the kinetic energy ``T(q, dq)`` and the potential ``V(q)``.

    With ``p = ∂T/∂dq = M dq``: ``d/dt p − ∂T/∂q = M q̈ + (Σ_j ∂p/∂q_j dq_j − ∂T/∂q)``, so
    ``Cdq = Σ_j ∂(M dq)/∂q_j dq_j − ∂T/∂q``, and ``G = ∂V/∂q``.
    """
    n = len(q)
    M = sp.Matrix(n, n, lambda a, b: sp.expand(T.diff(dq[a], dq[b])))
    p = M * sp.Matrix(dq)
    Cdq = sp.Matrix(n, 1, lambda k, _: sp.expand(
        sum(p[k].diff(q[j]) * dq[j] for j in range(n)) - T.diff(q[k])
    ))
    G = sp.Matrix(n, 1, lambda k, _: sp.expand(V.diff(q[k])))
    return M, Cdq, G


def energy_dynamics(T: sp.Expr, V: sp.Expr, q, dq, where: str):
    """:func:`lagrange` for user-written energies, with the trigonometry of M simplified.

    Users write positions with products such as ``sin q1 sin(q1+q2) + cos q1 cos(q1+q2)``; ``trigsimp``
    turns M into ``cos q2`` form so that premises stay few and their bounds tight. C·dq is then
    rebuilt from the simplified M by Christoffel symbols, which equals Lagrange's C·dq because T is
    ``½ dqᵀ M dq`` (checked; otherwise the model is rejected).
    """
    n = len(q)
    M, _, G = lagrange(T, V, q, dq)
    M = M.applyfunc(lambda e: sp.expand(sp.trigsimp(e)))
    dqv = sp.Matrix(dq)
    residual = sp.lambdify(list(q) + list(dq) + sorted(T.free_symbols - set(q) - set(dq), key=str),
                           T - (dqv.T * M * dqv)[0, 0] / 2, modules="math")
    rng = random.Random(0)
    nargs = residual.__code__.co_argcount
    if any(abs(residual(*[rng.uniform(0.2, 2.0) for _ in range(nargs)])) > 1e-9 for _ in range(20)):
        raise ModelError("T must be a quadratic form ½ dqᵀ M(q) dq in the joint speeds", where=f"{where}: T")
    dyn = Dynamics(tuple(q), tuple(dq), (), M, sp.zeros(n, 1), G, sp.zeros(n, n))
    Cdq = (dyn.christoffel_C() * dqv).applyfunc(sp.expand)
    return M, Cdq, G.applyfunc(lambda e: sp.expand(sp.trigsimp(e)))


def chain_energies(robot: ChainRobot) -> tuple[sp.Expr, sp.Expr, tuple, tuple, tuple]:
    """Kinetic and potential energy of a planar chain, with its parameter symbols.

    Link i has absolute angle ``θ_i = q1 + … + qi`` from the downward vertical; its unit vector is
    ``e(θ) = (sin θ, −cos θ)``. The centre of mass of link i is ``Σ_{a<i} L_a e(θ_a) + r_i e(θ_i)``,
    so its velocity is ``Σ_a c_a θ̇_a e'(θ_a)`` with ``c_a = L_a`` (a < i) or ``r_i`` (a = i), and
    ``e'(θ_a)·e'(θ_b) = cos(θ_a − θ_b)``. Then
    ``T = Σ_i ½ m_i |v_i|² + ½ I_i θ̇_i²`` and ``V = −g Σ_i m_i (Σ_{a<i} L_a cos θ_a + r_i cos θ_i)``.
    """
    n = len(robot.links)
    q, dq = state_symbols(n)
    sym = lambda base: tuple(sp.Symbol(f"{base}{i + 1}", positive=True) for i in range(n))  # noqa: E731
    m, L, r, I = sym("m"), sym("L"), sym("r"), sym("I")
    fv = tuple(sp.Symbol(f"fv{i + 1}", nonnegative=True) for i in range(n))
    g = sp.Symbol("g", nonnegative=True)
    theta = [sum(q[: i + 1]) for i in range(n)]
    omega = [sum(dq[: i + 1]) for i in range(n)]
    T = sp.Integer(0)
    V = sp.Integer(0)
    for i in range(n):
        lever = [L[a] for a in range(i)] + [r[i]]
        speed2 = sum(
            lever[a] * lever[b] * omega[a] * omega[b] * sp.cos(theta[a] - theta[b])
            for a in range(i + 1) for b in range(i + 1)
        )
        T += sp.Rational(1, 2) * m[i] * speed2 + sp.Rational(1, 2) * I[i] * omega[i] ** 2
        V += -g * m[i] * sum(lever[a] * sp.cos(theta[a]) for a in range(i + 1))
    links = robot.links
    params = tuple(
        [(s, exact(getattr(links[i], attr))) for i in range(n)
         for s, attr in ((m[i], "mass"), (L[i], "length"), (r[i], "com"), (I[i], "inertia"), (fv[i], "friction"))]
        + [(g, exact(robot.gravity))]
    )
    return T, V, q, dq, params


def spatial_parameters(robot: SpatialRobot):
    """The parameters of a URDF chain: per body i ``m<i>``, ``I<i>``, ``fv<i>``; then ``g``.

    ``m<i>`` is body i's mass (kg); ``I<i>`` a factor on its inertia tensor about its centre of mass
    (1: the URDF's, so that ``{ m3 = 1.3, I3 = 1.3 }`` is a payload 30 % heavier, as for a planar
    chain); ``fv<i>`` its joint's ``<dynamics damping>`` (N m s/rad); ``g`` gravity (m/s²). The
    centres of mass, inertia tensors and joint placements stay numbers (exact rationals of the
    URDF's values): each M entry is then a few harmonics per parameter.

    Returns
    -------
    params : tuple of (Symbol, Rational)
        In the order of the generated plant's parameter vector.
    masses, inertias, friction : tuple of Symbol
        ``m<i>``, ``I<i>``, ``fv<i>``.
    g : Symbol
    """
    params, masses, inertias, friction = [], [], [], []
    for i, b in enumerate(robot.bodies, start=1):
        m, I, fv = (sp.Symbol(f"m{i}", positive=True), sp.Symbol(f"I{i}", positive=True),
                    sp.Symbol(f"fv{i}", nonnegative=True))
        params += [(m, b.mass), (I, sp.Integer(1)), (fv, b.damping)]
        masses.append(m)
        inertias.append(I)
        friction.append(fv)
    g = sp.Symbol("g", nonnegative=True)
    params.append((g, exact(robot.gravity)))
    return tuple(params), tuple(masses), tuple(inertias), tuple(friction), g


RESIDUE = Fraction(1, 10 ** 12)  # harmonics of M and V at most this fraction of their largest coefficient: rounding residue


def spatial_dynamics(robot: SpatialRobot) -> Dynamics:
    """M, C·dq and G of a serial chain of revolute joints in space (a URDF's).

    Body i's rotation and position are ``R_i = R_{i-1} R_oi Rot(a_i, q_i)``, ``p_i = p_{i-1} + R_{i-1} p_oi``
    (its joint's origin ``(R_oi, p_oi)`` and unit axis ``a_i``); its centre of mass ``c_i = p_i + R_i com_i``.
    With the linear Jacobian ``Jv_i = ∂c_i/∂q`` and the angular one ``Jω_i`` (column j ≤ i: joint j's
    axis in the root frame, ``R_j a_j``), ``M = Σ_i m_i Jv_iᵀ Jv_i + Jω_iᵀ R_i I_i R_iᵀ Jω_i``;
    C·dq from M by Christoffel symbols (:meth:`Dynamics.christoffel_C`); ``V = −g Σ_i m_i dᵀc_i`` with
    d the unit direction of gravity, and ``G = ∂V/∂q``. The kinematics are exact trigonometric
    polynomials (:class:`modelgen.trig.Trig`), so every entry is a sum of distinct harmonics
    ``c·cos(kᵀq)``, ``c·sin(kᵀq)`` (one premise each at most), linear in the parameters of
    :func:`spatial_parameters`.
    """
    from .trig import Trig, const_matrix, matmul, transpose

    n = len(robot.bodies)
    q, dq = state_symbols(n)
    params, masses, inertias, friction, g = spatial_parameters(robot)
    zero = Trig(n)
    R = const_matrix(n, sp.eye(3).tolist())
    p = [[zero] for _ in range(3)]
    axes: list[list[Trig]] = []  # joint j's axis in the root frame, 3 entries
    # M's upper triangle, each entry by parameter: {m_i: Trig, I_i: Trig}
    M: dict[tuple[int, int], dict[sp.Symbol, Trig]] = {(r, s): {} for r in range(n) for s in range(r, n)}
    V: dict[sp.Symbol, Trig] = {}  # V = Σ g m_i · V[m_i]
    d = const_matrix(n, [list(robot.direction)])
    for i, b in enumerate(robot.bodies):
        p = [[p[r][0] + x[0]] for r, x in enumerate(matmul(R, const_matrix(n, b.origin[:3, 3].tolist())))]
        R = matmul(matmul(R, const_matrix(n, b.origin[:3, :3].tolist())), _rotation(b.axis, i, n))
        axes.append([x[0] for x in matmul(R, const_matrix(n, b.axis.tolist()))])
        c = [[p[r][0] + x[0]] for r, x in enumerate(matmul(R, const_matrix(n, b.com.tolist())))]
        Jv = [[c[r][0].diff(j) for j in range(n)] for r in range(3)]  # 3 x n
        Jw = [[axes[j][r] if j <= i else zero for j in range(n)] for r in range(3)]
        W = matmul(transpose(R), Jw)  # the joint axes in body i's frame: Rᵀ Jω
        JvJv = matmul(transpose(Jv), Jv)
        WIW = matmul(transpose(W), matmul(const_matrix(n, b.inertia.tolist()), W))
        for (r, s), entry in M.items():
            entry[masses[i]] = JvJv[r][s]
            entry[inertias[i]] = WIW[r][s]
        V[masses[i]] = matmul(d, c)[0][0].scale(-1)

    # The URDF's rotations are doubles, so their exact rationals are orthogonal only to ~1e-17: harmonics
    # that cancel in exact arithmetic survive with such coefficients, and each would be a premise. Those at
    # most RESIDUE of the largest coefficient of M (of V) are that residue, and are dropped.
    top_M = max((t.largest() for e in M.values() for t in e.values()), default=Fraction(0))
    top_V = max((t.largest() for t in V.values()), default=Fraction(0))
    for e in M.values():
        for sym in e:
            e[sym] = e[sym].pruned(top_M * RESIDUE)
    for sym in V:
        V[sym] = V[sym].pruned(top_V * RESIDUE)

    def expr(terms: dict[sp.Symbol, Trig]) -> sp.Expr:
        return sp.Add(*(t.to_sympy(q, sym) for sym, t in terms.items()))

    def matrix(derivative: int | None) -> sp.Matrix:
        pick = (lambda t: t) if derivative is None else (lambda t: t.diff(derivative))  # noqa: E731
        return sp.Matrix(n, n, lambda r, s: expr({sym: pick(t) for sym, t in M[min(r, s), max(r, s)].items()}))

    Mm = matrix(None)
    dyn = Dynamics(q, dq, params, Mm, sp.zeros(n, 1), sp.zeros(n, 1), sp.diag(*friction))
    Cdq = (dyn.christoffel_C([matrix(j) for j in range(n)]) * sp.Matrix(dq)).applyfunc(sp.expand)
    G = sp.Matrix([expr({g * m: t.diff(j) for m, t in V.items()}) for j in range(n)])
    return Dynamics(q, dq, params, Mm, Cdq, G, dyn.Fv)


def _rotation(axis: sp.Matrix, j: int, n: int):
    """Rot(axis, q_j) = I + sin q_j K + (1 − cos q_j) K² (Rodrigues) as a matrix of :class:`Trig`."""
    from .trig import COS, SIN, Trig, fraction
    from .urdf import skew

    K = skew(axis)
    K2 = K * K
    c, s = Trig.harmonic(n, COS, j), Trig.harmonic(n, SIN, j)
    one = Trig.constant(n, 1)
    return [[Trig.constant(n, int(r == e)) + s.scale(fraction(K[r, e])) + (one + c.scale(-1)).scale(fraction(K2[r, e]))
             for e in range(3)] for r in range(3)]


def derive(spec: ModelSpec) -> Dynamics:
    """Lagrange's equations for the model file's robot.

    Parameters
    ----------
    spec : ModelSpec
        A validated model (chain or sympy model).

    Returns
    -------
    Dynamics
        M, C·dq, G and Fv, symbolic in the parameters.

    Examples
    --------
    >>> from modelgen.spec import load_model
    >>> dyn = derive(load_model("models/two_link.toml"))
    >>> dyn.M[1, 1]
    I2 + m2*r2**2
    """
    robot = spec.robot
    if isinstance(robot, ChainRobot):
        T, V, q, dq, params = chain_energies(robot)
        M, Cdq, G = lagrange(T, V, q, dq)
        fv = [s for s, _ in params if s.name.startswith("fv")]
        return Dynamics(q, dq, params, M, Cdq, G, sp.diag(*fv))
    if isinstance(robot, SpatialRobot):
        return spatial_dynamics(robot)
    assert isinstance(robot, SymbolicRobot)
    q, dq = state_symbols(spec.n)
    rename = {**dict(zip(robot.q, q)), **dict(zip(robot.dq, dq))}
    params = tuple((s, exact(v)) for s, v in robot.params)
    Fv = robot.Fv.xreplace(rename)
    if robot.T is not None:
        M, Cdq, G = energy_dynamics(robot.T.xreplace(rename), robot.V.xreplace(rename), q, dq, spec.path)
    else:
        M, Cdq, G = (sp.expand(x.xreplace(rename)) for x in (robot.M, robot.Cdq, robot.G))
    return Dynamics(q, dq, params, M, Cdq, G, Fv)
