"""The robots a model file describes, as plain data: a planar chain of links, or a URDF's serial chain.

:mod:`modelgen.spec` reads them from the model file (and :mod:`modelgen.urdf` from a URDF);
:mod:`modelgen.dynamics` derives their equations of motion. Numbers that enter the dynamics are kept
as exact rationals (:func:`exact`).
"""
from __future__ import annotations

from dataclasses import dataclass

import sympy as sp


def exact(value: float) -> sp.Rational:
    """The simplest rational whose double is exactly ``value`` (so 0.1 → 1/10, 1/48 stays 1/48)."""
    simple = sp.nsimplify(value, rational=True)
    return simple if float(simple) == value else sp.Rational(repr(value))


@dataclass(frozen=True)
class Link:
    """One link of a planar chain (SI units)."""

    mass: float  # kg
    length: float  # m
    com: float  # m, centre of mass along the link, from its joint
    inertia: float  # kg m^2, about the centre of mass
    friction: float  # N m s/rad, viscous


@dataclass(frozen=True)
class ChainRobot:
    """A planar serial chain; joint angles from the downward vertical, gravity along -y."""

    gravity: float  # m/s^2
    links: tuple[Link, ...]


@dataclass(frozen=True)
class Limit:
    """``<limit>`` of an actuated joint (None: not given, or a continuous joint's angles)."""

    lower: float | None  # rad
    upper: float | None  # rad
    velocity: float | None  # rad/s


@dataclass(frozen=True)
class Body:
    """One rigid body of the chain: what actuated joint ``joint`` moves, fixed and locked links folded in.

    Attributes
    ----------
    joint : str
        The actuated joint's name in the URDF.
    link : str
        Its child link, whose frame is the body's frame.
    origin : Matrix (4 x 4)
        Homogeneous transform from the previous body's frame (the root link's frame for the first
        body) to this body's frame at this joint's angle 0, locked joints at their angles.
    axis : Matrix (3 x 1)
        Unit joint axis in the body's frame.
    mass : Rational
        Total mass (kg).
    com : Matrix (3 x 1)
        Centre of mass in the body's frame (m).
    inertia : Matrix (3 x 3)
        Inertia about the centre of mass in the body's frame (kg m²).
    damping : Rational
        ``<dynamics damping>`` of the joint (N m s/rad), 0 when not given.
    limit : Limit
    """

    joint: str
    link: str
    origin: sp.Matrix
    axis: sp.Matrix
    mass: sp.Rational
    com: sp.Matrix
    inertia: sp.Matrix
    damping: sp.Rational
    limit: Limit


@dataclass(frozen=True)
class SpatialRobot:
    """A serial chain of revolute joints read from a URDF.

    ``direction`` is the unit vector of gravity in the root link's frame; ``tip`` the position, in
    the last body's frame, of its one leaf link attached by fixed joints (a tool frame), None when it
    has none or several; ``urdf`` and ``urdf_sha256`` are the provenance recorded in model.json.
    """

    gravity: float  # m/s^2
    direction: tuple[sp.Rational, sp.Rational, sp.Rational]
    bodies: tuple[Body, ...]
    tip: sp.Matrix | None
    urdf: str
    urdf_sha256: str
