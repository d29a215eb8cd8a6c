"""Reading a URDF: the serial chain of revolute joints that a model file's ``[robot].urdf`` names.

The URDF is parsed by ``urdf_parser_py`` (PyPI ``urdfdom-py``); this module checks it and reduces it
to the rigid bodies of a serial chain (docs/model-file.md, "The URDF route"):

* every joint is ``revolute``, ``continuous`` or ``fixed``; the actuated ones (``[robot].joints``, by
  default every revolute or continuous joint) lie on one path from the root, base outwards, and every
  other movable joint is held at its ``[robot].locked`` angle;
* body k is everything that joint k moves relative to joint k+1: the child link of joint k and every
  link attached to it by fixed or locked joints (branches included), its inertials folded into one
  mass, centre of mass and inertia (parallel-axis theorem) in the frame of joint k's child link;
* every number is kept as the exact rational of the double the URDF gives; rotation entries within
  ``SNAP`` of -1, 0 or 1 (what ``rpy = "1.5707963267948966"`` gives) are taken as those integers.

:func:`planar_chain` recognises a URDF that is a planar chain of the TOML route (parallel joint axes,
each link hanging along gravity at q = 0) and returns the same :class:`~modelgen.spec.ChainRobot`,
so that the two routes give the same model.
"""
from __future__ import annotations

import hashlib
import math
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np
import sympy as sp

from tsfuzzy.errors import ModelError
from .robots import Body, ChainRobot, Limit, Link, SpatialRobot, exact

MOVABLE = ("revolute", "continuous")
SUPPORTED = (*MOVABLE, "fixed")
SNAP = 1e-12  # rotation entries this close to -1, 0, 1 are those integers (a double's pi/2)


def _exact_vector(values: Sequence[float]) -> sp.Matrix:
    return sp.Matrix([exact(float(v)) for v in values])


def _snap(value: float) -> sp.Rational:
    for k in (-1, 0, 1):
        if abs(value - k) < SNAP:
            return sp.Integer(k)
    return exact(float(value))


def rpy_matrix(rpy: Sequence[float]) -> sp.Matrix:
    """URDF's fixed-axis roll, pitch, yaw: ``Rz(yaw) Ry(pitch) Rx(roll)``, entries exact (snapped)."""
    r, p, y = (float(v) for v in rpy)
    cr, sr, cp, sp_, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    R = [[cy * cp, cy * sp_ * sr - sy * cr, cy * sp_ * cr + sy * sr],
         [sy * cp, sy * sp_ * sr + cy * cr, sy * sp_ * cr - cy * sr],
         [-sp_, cp * sr, cp * cr]]
    return sp.Matrix(3, 3, lambda i, j: _snap(R[i][j]))


def skew(axis: sp.Matrix) -> sp.Matrix:
    """The cross-product matrix K of ``axis`` (K v = axis × v)."""
    return sp.Matrix([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])


def axis_rotation(axis: sp.Matrix, angle: float) -> sp.Matrix:
    """Rodrigues: the rotation by ``angle`` (rad, a number) about the unit ``axis``, entries exact (snapped).

    :func:`modelgen.dynamics.spatial_dynamics` builds the same formula with the joint angle symbolic.
    """
    K = skew(axis)
    c, s = _snap(math.cos(angle)), _snap(math.sin(angle))
    return sp.eye(3) + s * K + (1 - c) * K * K


def transform(R: sp.Matrix, p: sp.Matrix) -> sp.Matrix:
    """The 4 x 4 homogeneous transform of rotation ``R`` and translation ``p``."""
    T = sp.eye(4)
    T[:3, :3] = R
    T[:3, 3] = p
    return T


def _origin(pose) -> sp.Matrix:
    if pose is None:
        return sp.eye(4)
    return transform(rpy_matrix(pose.rpy or (0, 0, 0)), _exact_vector(pose.xyz or (0, 0, 0)))


def _parse(data: bytes, path: Path, where: str):
    """The parsed URDF (``data``, the bytes of ``path``); XML and URDF errors (with their element path) as
    ModelError, and so is an unknown tag or attribute inside a joint or an inertial (a misspelt
    ``<origin>`` would silently read as the identity); elsewhere (visuals, simulator tags) they are not ours
    to judge."""
    from lxml import etree
    from urdf_parser_py import urdf as U
    from urdf_parser_py.xml_reflection import core

    warnings: list[str] = []
    saved = core.on_error
    core.on_error = warnings.append
    try:
        robot = U.URDF.from_xml_string(data)
        ours = [w for w in warnings if "/joint[" in w or "/inertial" in w]
        if ours:
            raise ModelError(f"{path}: {ours[0]} (this element is read by modelgen; check its spelling)", where=where)
        return robot
    except ModelError:
        raise
    except etree.XMLSyntaxError as exc:
        raise ModelError(f"{path}: not valid XML: {exc}", where=where) from None
    except core.ParseError as exc:
        raise ModelError(f"{path}: {' '.join(str(exc).split())}", where=where) from None
    except Exception as exc:  # the parser raises plain Exceptions for some malformed elements
        raise ModelError(f"{path}: cannot read the URDF: {type(exc).__name__}: {exc}", where=where) from None
    finally:
        core.on_error = saved


def _inertial(link, urdf: str, where: str) -> tuple[sp.Rational, sp.Matrix, sp.Matrix] | None:
    """Mass, centre of mass and inertia about it, in the link's frame; checked."""
    inertial = link.inertial
    if inertial is None:
        return None
    elem = f"{urdf}: link {link.name!r} <inertial>"
    mass = float(inertial.mass)
    if not math.isfinite(mass) or mass <= 0:
        raise ModelError(f"{elem}: <mass value> must be positive, got {mass}", where=where)
    if inertial.inertia is None:
        raise ModelError(f"{elem}: has no <inertia>", where=where)
    I_raw = np.array(inertial.inertia.to_matrix(), dtype=float)
    eig = np.linalg.eigvalsh(I_raw) if np.all(np.isfinite(I_raw)) else np.array([np.nan])
    if not np.all(eig > 0):
        raise ModelError(f"{elem}: <inertia> is not positive definite (eigenvalues {np.round(eig, 12).tolist()} "
                         "kg m^2)", where=where)
    T = _origin(inertial.origin)
    R = T[:3, :3]
    inertia = R * sp.Matrix(3, 3, lambda i, j: exact(float(I_raw[i, j]))) * R.T
    return exact(mass), T[:3, 3], inertia


def _fold(parts: list[tuple[sp.Rational, sp.Matrix, sp.Matrix]]) -> tuple[sp.Rational, sp.Matrix, sp.Matrix]:
    """One rigid body from several (mass, centre of mass, inertia about it) in one frame."""
    mass = sum((m for m, _, _ in parts), sp.Integer(0))
    com = sum((m * c for m, c, _ in parts), sp.zeros(3, 1)) / mass
    inertia = sp.zeros(3, 3)
    for m, c, I in parts:
        d = c - com
        inertia += I + m * ((d.T * d)[0, 0] * sp.eye(3) - d * d.T)
    return mass, com, inertia


def read_urdf(path: Path, *, joints: Sequence[str] | None, locked: Mapping[str, float],
              gravity: float, direction: Sequence[float], where: str) -> SpatialRobot:
    """Read a URDF and reduce it to the bodies of its actuated serial chain.

    Parameters
    ----------
    path : Path
        The URDF file.
    joints : sequence of str or None
        The actuated joints, base outwards; None: every revolute or continuous joint not in
        ``locked``, in tree order.
    locked : mapping
        Joint name → its fixed angle (rad), for the movable joints that are not actuated.
    gravity : float
        Acceleration of gravity (m/s²).
    direction : sequence of 3 floats
        Direction of gravity in the root link's frame (normalised here).
    where : str
        File and field for the errors (``<model file>: robot.urdf``).

    Returns
    -------
    SpatialRobot

    Raises
    ------
    ModelError
        The URDF is missing or unreadable; a joint type other than revolute, continuous or fixed; a
        mimic joint; a link with two parents or unreachable from the root (a closed chain); more than
        one root; actuated joints that are not one serial path (a branched chain: name the path in
        ``[robot].joints``); a joint of ``joints`` or ``locked`` that the URDF lacks; a movable joint
        neither actuated nor locked; a moving body without an inertial; a mass that is not positive;
        an inertia that is not positive definite. Each message names the URDF and the element.
    """
    if not path.is_file():
        raise ModelError(f"no such URDF file: {path}", where=where)
    data = path.read_bytes()
    robot = _parse(data, path, where)
    urdf = str(path)
    for kind, items in (("link", robot.links), ("joint", robot.joints)):
        names = [x.name for x in items]
        twice = sorted({x for x in names if names.count(x) > 1})
        if twice:
            raise ModelError(f"{urdf}: {kind} name(s) {', '.join(map(repr, twice))} defined more than once", where=where)
    links = {link.name: link for link in robot.links}
    by_name = {}
    for j in robot.joints:
        elem = f"{urdf}: joint {j.name!r}"
        if j.type not in SUPPORTED:
            raise ModelError(f"{elem}: type {j.type!r} is not supported (revolute, continuous and fixed "
                             "joints only)", where=where)
        if j.mimic is not None:
            raise ModelError(f"{elem}: <mimic> is not supported: actuate it ([robot].joints) or lock it "
                             "([robot].locked)", where=where)
        for role, name in (("parent", j.parent), ("child", j.child)):
            if name not in links:
                raise ModelError(f"{elem}: its {role} link {name!r} is not in the URDF", where=where)
        by_name[j.name] = j
    parent_of: dict[str, object] = {}
    children: dict[str, list] = {name: [] for name in links}
    for j in robot.joints:
        if j.child in parent_of:
            raise ModelError(f"{urdf}: link {j.child!r} is the child of joints {parent_of[j.child].name!r} and "
                             f"{j.name!r}: a closed chain; a serial chain is needed", where=where)
        parent_of[j.child] = j
        children[j.parent].append(j)
    roots = [name for name in links if name not in parent_of]
    if len(roots) != 1:
        raise ModelError(f"{urdf}: {len(roots)} root links ({', '.join(roots) or 'none'}): a URDF is one tree; "
                         "a closed chain or a loose part is not a serial chain", where=where)
    movable = [j.name for j in robot.joints if j.type in MOVABLE]
    for name in locked:
        if name not in by_name:
            raise ModelError(f"joint {name!r} is not in {urdf} (its joints: {', '.join(by_name)})",
                             where=f"{where}: robot.locked.{name}")
        if by_name[name].type not in MOVABLE:
            raise ModelError(f"joint {name!r} of {urdf} is {by_name[name].type}, not revolute or continuous",
                             where=f"{where}: robot.locked.{name}")
    if joints is not None:
        for k, name in enumerate(joints):
            w = f"{where}: robot.joints[{k}]"
            if name not in by_name:
                raise ModelError(f"joint {name!r} is not in {urdf} (its joints: {', '.join(by_name)})", where=w)
            if by_name[name].type not in MOVABLE:
                raise ModelError(f"joint {name!r} of {urdf} is {by_name[name].type}: only revolute or continuous "
                                 "joints are actuated", where=w)
            if name in locked:
                raise ModelError(f"joint {name!r} is both actuated and in [robot].locked", where=w)
        if len(set(joints)) != len(joints):
            raise ModelError("names a joint twice", where=f"{where}: robot.joints")
        loose = [name for name in movable if name not in joints and name not in locked]
        if loose:
            raise ModelError(f"joints {', '.join(map(repr, loose))} of {urdf} are neither actuated "
                             "([robot].joints) nor locked ([robot].locked = {{ name = angle }})",
                             where=f"{where}: robot")
    # walk the tree from the root: every link's body (index of the actuated joint that moves it, -1: the
    # base) and its transform in that body's frame
    body_of: dict[str, int] = {roots[0]: -1}
    frame: dict[str, sp.Matrix] = {roots[0]: sp.eye(4)}
    origins: dict[str, sp.Matrix] = {}
    seen_actuated: list[str] = []
    stack = [roots[0]]
    actuated = set(joints) if joints is not None else {name for name in movable if name not in locked}
    while stack:
        link = stack.pop()
        for j in reversed(children[link]):
            T = frame[link] * _origin(j.origin)
            axis = _axis(j, urdf, where)
            if j.name in actuated:
                seen_actuated.append(j.name)
                origins[j.name] = T
                body_of[j.child] = len(seen_actuated) - 1
                frame[j.child] = sp.eye(4)
            else:
                angle = float(locked.get(j.name, 0.0))
                body_of[j.child] = body_of[link]
                frame[j.child] = T * transform(axis_rotation(axis, angle), sp.zeros(3, 1))
            stack.append(j.child)
    unreachable = sorted(set(links) - set(body_of))
    if unreachable:
        raise ModelError(f"{urdf}: links {', '.join(unreachable)} are not reachable from the root "
                         f"{roots[0]!r}: a closed chain", where=where)
    # the actuated joints in tree order; each must hang below the previous one
    chain = list(joints) if joints is not None else _tree_order(roots[0], children, actuated)
    if not chain:
        raise ModelError(f"{urdf}: no revolute or continuous joint to actuate", where=where)
    index = {name: k for k, name in enumerate(chain)}
    # re-index the bodies by the chain order (the walk's numbering is depth-first, not chain order)
    walk_to_chain = {k: index[name] for k, name in enumerate(seen_actuated)}
    body_of = {link: (walk_to_chain[b] if b >= 0 else -1) for link, b in body_of.items()}
    for k, name in enumerate(chain):
        j = by_name[name]
        above = body_of[j.parent]
        if above != k - 1:
            w = f"{where}: robot.joints" if joints is not None else where
            if joints is None:
                raise ModelError(
                    f"{urdf}: joint {name!r} does not hang below joint {chain[k - 1]!r} "
                    f"(its parent link {j.parent!r} is moved by "
                    f"{'no joint' if above < 0 else repr(chain[above])}): a branched chain; name the actuated "
                    "serial path in [robot].joints and lock the other joints in [robot].locked", where=w)
            raise ModelError(
                f"joint {name!r} does not hang below {'the base' if k == 0 else repr(chain[k - 1])} in {urdf} "
                f"(its parent link {j.parent!r} is moved by {'no joint' if above < 0 else repr(chain[above])}): "
                "list the actuated joints as one serial path, base outwards", where=w)
    bodies = []
    for k, name in enumerate(chain):
        j = by_name[name]
        parts = []
        for link_name, b in body_of.items():
            if b != k:
                continue
            part = _inertial(links[link_name], urdf, where)
            if part is not None:
                m, c, I = part
                T = frame[link_name]
                R = T[:3, :3]
                parts.append((m, R * c + T[:3, 3], R * I * R.T))
        if not parts:
            moved = sorted(link for link, b in body_of.items() if b == k)
            raise ModelError(f"{urdf}: link {j.child!r} <inertial> missing: joint {name!r} moves links "
                             f"{', '.join(moved)} and none has an <inertial>", where=where)
        mass, com, inertia = _fold(parts)
        limit = j.limit
        lower = upper = velocity = None
        if limit is not None:
            if j.type == "revolute" and limit.lower is not None and limit.upper is not None \
                    and float(limit.lower) < float(limit.upper):
                lower, upper = float(limit.lower), float(limit.upper)
            if limit.velocity is not None and float(limit.velocity) > 0:
                velocity = float(limit.velocity)
        damping = j.dynamics.damping if j.dynamics is not None and j.dynamics.damping is not None else 0.0
        if not math.isfinite(float(damping)) or float(damping) < 0:
            raise ModelError(f"{urdf}: joint {name!r} <dynamics damping> must be non-negative, got {damping}",
                             where=where)
        bodies.append(Body(joint=name, link=j.child, origin=origins[name], axis=_axis(j, urdf, where),
                           mass=mass, com=com, inertia=inertia, damping=exact(float(damping)),
                           limit=Limit(lower, upper, velocity)))
    leaves = [link for link, b in body_of.items()
              if b == len(chain) - 1 and not children[link] and link != bodies[-1].link]
    tip = frame[leaves[0]][:3, 3] if len(leaves) == 1 else None
    d = np.array([float(v) for v in direction])
    unit = tuple(exact(float(v)) for v in d / np.linalg.norm(d))
    return SpatialRobot(gravity=float(gravity), direction=unit, bodies=tuple(bodies), tip=tip, urdf=urdf,
                        urdf_sha256=hashlib.sha256(data).hexdigest())


def _axis(joint, urdf: str, where: str) -> sp.Matrix:
    xyz = np.array(joint.axis if joint.axis is not None else (1.0, 0.0, 0.0), dtype=float)
    norm = float(np.linalg.norm(xyz))
    if not math.isfinite(norm) or norm == 0:
        raise ModelError(f"{urdf}: joint {joint.name!r} <axis xyz> must be a nonzero vector, got {xyz.tolist()}",
                         where=where)
    return sp.Matrix([_snap(v) for v in xyz / norm])


def _tree_order(root: str, children: Mapping[str, list], actuated: set[str]) -> list[str]:
    """The actuated joints breadth first from the root (parents before children)."""
    out, queue = [], [root]
    while queue:
        link = queue.pop(0)
        for j in children[link]:
            if j.name in actuated:
                out.append(j.name)
            queue.append(j.child)
    return out


def planar_chain(robot: SpatialRobot) -> ChainRobot | None:
    """The :class:`~modelgen.spec.ChainRobot` of a URDF that is one, else None.

    A URDF is a chain of the TOML route when, at q = 0: every joint axis is the same unit vector a
    (in the root's frame), gravity is perpendicular to a, and each body's next joint and its centre of
    mass lie, in the plane normal to a, on the downward line through its own joint (distances ``length``
    and ``com``, 0 ≤ com ≤ length; offsets along a do not enter the planar dynamics). The last body's
    ``length`` is the distance to the one link attached to it by fixed joints that has no child (a
    tool or tip frame); a last body without one is not a chain. The link inertia is aᵀ I a.
    """
    d = sp.Matrix(robot.direction)
    world = sp.eye(4)
    frames, axes = [], []
    for b in robot.bodies:
        world = world * b.origin
        frames.append(world)
        axes.append(world[:3, :3] * b.axis)
    a = axes[0]
    if any(ax != a for ax in axes) or (a.T * d)[0, 0] != 0:
        return None
    tip = robot.tip
    if tip is None:
        return None
    links = []
    for k, b in enumerate(robot.bodies):
        T = frames[k]
        here = T[:3, 3]
        nxt = frames[k + 1][:3, 3] if k + 1 < len(robot.bodies) else T[:3, :3] * tip + here
        com = T[:3, :3] * b.com + here

        def along(p):
            v = p - here
            v = v - (a.T * v)[0, 0] * a  # drop the offset along the axis
            s = (d.T * v)[0, 0]
            return s if v == s * d else None

        length, r = along(nxt), along(com)
        if length is None or r is None or not length > 0 or not 0 <= r <= length:
            return None
        R = T[:3, :3]
        inertia = (a.T * R * b.inertia * R.T * a)[0, 0]
        links.append(Link(mass=float(b.mass), length=float(length), com=float(r), inertia=float(inertia),
                          friction=float(b.damping)))
    return ChainRobot(gravity=robot.gravity, links=tuple(links))

