"""The URDF route (``[robot].urdf``): its dynamics against Pinocchio, and the planar URDF = the TOML chain.

Pinocchio (PyPI ``pin``, pinned in requirements.lock) reads the same URDF with its own parser and
computes M by CRBA and C(q, v)·v + G(q) by RNEA; the sympy model must agree to 1e-12 at random states.
"""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import sympy as sp

from modelgen.dynamics import derive, spatial_dynamics
from modelgen.spec import ChainRobot, SpatialRobot, load_model
from modelgen.urdf import read_urdf
from tests.helpers import run_cli

ROOT = Path(__file__).resolve().parents[1]
BRANCH = ROOT / "tests" / "fixtures" / "spatial_branch.urdf"
BRANCH_LOCKED = {"camera_tilt": 0.4, "wrist_offset": -0.6}
BRANCH_GRAVITY = (0.1, 0.0, -1.0)
PROVENANCE = ("name", "description", "model_file", "model_sha256", "urdf", "timings")


@pytest.fixture(scope="module")
def pinocchio():
    import pinocchio   # a test dependency (requirements.lock): a missing one is a failure, not a skip

    return pinocchio


def _pinocchio_terms(pin, urdf: Path, joints, locked, gravity: np.ndarray):
    """(M(q), C(q, v) v + G(q), G(q)) of Pinocchio's model of ``urdf``, q and v in the order of ``joints``."""
    full = pin.buildModelFromUrdf(str(urdf))
    q_ref = pin.neutral(full)
    lock = []
    for name, angle in locked.items():
        jid = full.getJointId(name)
        lock.append(jid)
        q_ref[full.joints[jid].idx_q] = angle
    model = pin.buildReducedModel(full, lock, q_ref) if lock else full
    model.gravity.linear = gravity
    data = model.createData()
    joint = [model.joints[model.getJointId(name)] for name in joints]
    assert sorted(j.idx_v for j in joint) == list(range(model.nv)) == list(range(len(joints)))
    order = [j.idx_v for j in joint]

    def config(q):
        x = np.zeros(model.nq)
        for j, angle in zip(joint, q):
            if j.nq == 2:  # a continuous joint: (cos, sin)
                x[j.idx_q:j.idx_q + 2] = np.cos(angle), np.sin(angle)
            else:
                x[j.idx_q] = angle
        return x

    def terms(q, v):
        x, vel = config(q), np.zeros(model.nv)
        vel[order] = v
        M = pin.crba(model, data, x)
        M = np.triu(M) + np.triu(M, 1).T  # crba fills the upper triangle
        tau = pin.rnea(model, data, x, vel, np.zeros(model.nv)).copy()
        G = pin.rnea(model, data, x, np.zeros(model.nv), np.zeros(model.nv)).copy()
        return M[np.ix_(order, order)], tau[order], G[order]

    return terms


def _assert_equal_to_pinocchio(pin, dyn, urdf, joints, locked, gravity, samples=20):
    terms = _pinocchio_terms(pin, urdf, joints, locked, np.asarray(gravity, dtype=float))
    states = list(dyn.q + dyn.dq)
    vals = dyn.values
    fM, fCdq, fG = (sp.lambdify(states, X.subs(vals), modules="numpy") for X in (dyn.M, dyn.Cdq, dyn.G))
    rng = np.random.default_rng(22)
    n = dyn.n
    for _ in range(samples):
        q, v = rng.uniform(-np.pi, np.pi, n), rng.uniform(-3.0, 3.0, n)
        M, tau, G = terms(q, v)
        x = [*q, *v]
        np.testing.assert_allclose(np.array(fM(*x), float), M, rtol=0, atol=1e-12)
        np.testing.assert_allclose(np.array(fCdq(*x), float).ravel() + np.array(fG(*x), float).ravel(), tau,
                                   rtol=0, atol=1e-12)
        np.testing.assert_allclose(np.array(fG(*x), float).ravel(), G, rtol=0, atol=1e-12)


def _urdf_chain(urdf: Path, joints=None, locked=None, direction=(0.0, 0.0, -1.0), gravity=9.81) -> SpatialRobot:
    return read_urdf(urdf, joints=joints, locked=locked or {}, gravity=gravity, direction=direction, where="test")


def test_planar_urdf_is_the_toml_chain():
    """models/two_link.urdf becomes exactly the chain of models/two_link.toml."""
    urdf, toml = load_model(ROOT / "models" / "two_link_urdf.toml"), load_model(ROOT / "models" / "two_link.toml")
    assert isinstance(urdf.robot, ChainRobot) and urdf.robot == toml.robot
    assert dict(urdf.domain) == dict(toml.domain)


def test_planar_urdf_gives_the_same_model_json(two_link_model, tmp_path):
    """`modelgen build` of models/two_link_urdf.toml writes models/two_link.toml's model.json, provenance aside."""
    r = run_cli("-m", "modelgen", "build", "models/two_link_urdf.toml", "--out", str(tmp_path))
    assert r.returncode == 0, r.stdout + r.stderr
    ours = json.loads((tmp_path / "model.json").read_text())
    theirs = json.loads((two_link_model / "model.json").read_text())
    assert ours["urdf"]["file"] == "models/two_link.urdf" and len(ours["urdf"]["sha256"]) == 64
    assert "urdf" not in theirs
    for key in PROVENANCE:
        ours.pop(key, None)
        theirs.pop(key, None)
    assert ours == theirs


@pytest.mark.parametrize("edit", [("<origin xyz=\"0 0 -0.25\" rpy=\"0 0 0\"/>\n      <mass value=\"1.0\"/>",
                                   "<origin xyz=\"0.01 0 -0.25\" rpy=\"0 0 0\"/>\n      <mass value=\"1.0\"/>"),
                                  ('<joint name="hand_joint"', '<joint name="hand_joint" type="fixed"><parent '
                                   'link="forearm"/><child link="camera"/></joint><link name="camera"/>\n  <joint '
                                   'name="hand_joint2"'),
                                  ('<axis xyz="0 -1 0"/>', '<axis xyz="0 1 0"/>')],
                         ids=["com off the link line", "two tip frames", "one axis reversed"])
def test_a_urdf_that_is_not_the_chain_takes_the_spatial_route(edit, tmp_path):
    text = (ROOT / "models" / "two_link.urdf").read_text()
    assert edit[0] in text
    (tmp_path / "arm.urdf").write_text(text.replace(edit[0], edit[1], 1))
    model = tmp_path / "arm.toml"
    model.write_text('[robot]\nurdf = "arm.urdf"\ngravity = 9.81\n')
    assert isinstance(load_model(model).robot, SpatialRobot)


def test_two_link_urdf_against_pinocchio(pinocchio):
    """Both the planar chain it maps to and the spatial derivation of the same URDF."""
    urdf = ROOT / "models" / "two_link.urdf"
    g = [0.0, 0.0, -9.81]
    chain = derive(load_model(ROOT / "models" / "two_link_urdf.toml"))
    _assert_equal_to_pinocchio(pinocchio, chain, urdf, ["shoulder", "elbow"], {}, g)
    _assert_equal_to_pinocchio(pinocchio, spatial_dynamics(_urdf_chain(urdf)), urdf, ["shoulder", "elbow"], {}, g)


def test_spatial_arm_against_pinocchio(pinocchio):
    spec = load_model(ROOT / "models" / "spatial_arm.toml")
    assert isinstance(spec.robot, SpatialRobot)
    _assert_equal_to_pinocchio(pinocchio, derive(spec), ROOT / "models" / "spatial_arm.urdf",
                               ["base_yaw", "shoulder", "elbow"], {}, [0.0, 0.0, -9.81])


@pytest.mark.slow  # about a minute: general rotations make M a sum of ~3000 harmonics (docs/model-file.md)
def test_irregular_spatial_chain_against_pinocchio(pinocchio):
    """Rotated joint origins and inertial frames, skewed axes, full inertia tensors, a continuous joint,
    a massive fixed link, a locked joint inside the chain, a locked branch, gravity off the z axis."""
    robot = _urdf_chain(BRANCH, joints=["j1", "j2", "j3"], locked=BRANCH_LOCKED, direction=BRANCH_GRAVITY)
    assert [b.joint for b in robot.bodies] == ["j1", "j2", "j3"]
    d = np.array(BRANCH_GRAVITY) / np.linalg.norm(BRANCH_GRAVITY)
    _assert_equal_to_pinocchio(pinocchio, spatial_dynamics(robot), BRANCH, ["j1", "j2", "j3"], BRANCH_LOCKED,
                               9.81 * d, samples=8)


ROLLED = """<robot name="rolled">
  <link name="base"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="a"/><axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="10" velocity="2"/></joint>
  <link name="a"><inertial><origin xyz="0.1 0 0.05"/><mass value="1.5"/>
    <inertia ixx="0.01" iyy="0.02" izz="0.015" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <joint name="j2" type="revolute"><parent link="a"/><child link="b"/><origin xyz="0.2 0 0.1" rpy="ROLL 0 0"/>
    <axis xyz="0 1 0"/><limit lower="-3" upper="3" effort="10" velocity="2"/></joint>
  <link name="b"><inertial><origin xyz="0.15 0 0"/><mass value="0.8"/>
    <inertia ixx="0.002" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial></link>
</robot>
"""


@pytest.mark.parametrize("roll", ["0", "0.3"])
def test_a_rotated_joint_frame_leaves_no_rounding_harmonics(roll, tmp_path, pinocchio):
    """A joint origin rolled by 0.3 rad: its rotation is exact only to ~1e-17 in rationals of doubles, and
    the harmonics that cancel in exact arithmetic must not survive (each would be a premise): the last
    joint's own inertia M[1,1] is a constant, as it is without the roll, and the model equals Pinocchio's."""
    urdf = tmp_path / "rolled.urdf"
    urdf.write_text(ROLLED.replace("ROLL", roll))
    dyn = spatial_dynamics(_urdf_chain(urdf))
    assert not (dyn.M[1, 1].free_symbols & set(dyn.q)), dyn.M[1, 1]
    assert len(sp.Add.make_args(sp.expand(dyn.M[0, 0].subs(dyn.values)))) <= 3   # constant, cos 2q2, sin 2q2
    _assert_equal_to_pinocchio(pinocchio, dyn, urdf, ["j1", "j2"], {}, [0.0, 0.0, -9.81])


def test_spatial_parameters_are_named_and_valued():
    """m<i> (mass), I<i> (a factor on the inertia tensor, 1 = the URDF's), fv<i> (damping), g."""
    spec = load_model(ROOT / "models" / "spatial_arm.toml")
    dyn = derive(spec)
    values = {s.name: float(v) for s, v in dyn.params}
    assert values == {"m1": 1.2, "I1": 1.0, "fv1": 0.05, "m2": 1.5, "I2": 1.0, "fv2": 0.05,
                      "m3": 1.0, "I3": 1.0, "fv3": 0.05, "g": 9.81}
    assert list(values) == ["m1", "I1", "fv1", "m2", "I2", "fv2", "m3", "I3", "fv3", "g"]
    assert spec.robot.bodies[1].inertia == sp.diag(*(sp.Rational(v) for v in ("0.0114", "0.0114", "0.000675")))
    assert dyn.Fv == sp.diag(*sp.symbols("fv1 fv2 fv3", nonnegative=True))
    # the yaw joint's inertia: the bodies' Izz at the upright pose, times their factors
    upright = dyn.M[0, 0].subs({dyn.q[1]: 0, dyn.q[2]: 0})
    I1, I2, I3 = sp.symbols("I1 I2 I3", positive=True)
    assert sp.expand(upright - (sp.Rational("0.0015") * I1 + sp.Rational("0.000675") * I2
                                + sp.Rational("0.0003125") * I3)) == 0


def test_domain_defaults_from_the_limits(tmp_path):
    shutil.copy(ROOT / "models" / "spatial_arm.urdf", tmp_path)
    model = tmp_path / "arm.toml"
    model.write_text('[robot]\nurdf = "spatial_arm.urdf"\ngravity = 9.81\n')
    spec = load_model(model)
    assert spec.domain == {"q1": (-np.pi, np.pi), "q2": (-np.pi / 2, np.pi / 2), "q3": (-2.0, 2.0),
                           "dq1": (-2.0, 2.0), "dq2": (-2.0, 2.0), "dq3": (-2.0, 2.0)}
    model.write_text('[robot]\nurdf = "spatial_arm.urdf"\ngravity = 9.81\n[domain]\ndq = [[-1, 1], [-1, 1], [-1, 1]]\n')
    assert load_model(model).domain["dq2"] == (-1.0, 1.0) and load_model(model).domain["q3"] == (-2.0, 2.0)


def test_fixed_links_fold_into_their_body():
    """A fixed link's mass joins its parent body: mass sum, centre of mass, parallel-axis inertia."""
    robot = _urdf_chain(BRANCH, joints=["j1", "j2", "j3"], locked=BRANCH_LOCKED)
    last = robot.bodies[-1]
    assert last.mass == sp.Rational(11, 10)  # 0.7 + 0.4 (the payload)
    com_x = (0.7 * 0.09 + 0.4 * (0.2 + 0.01 * np.cos(0.7) - 0.02 * np.sin(0.7))) / 1.1
    assert float(last.com[0]) == pytest.approx(com_x, rel=1e-15)
    body2 = robot.bodies[1]  # l2 with the camera and l2b (both locked) folded in
    assert body2.mass == sp.Rational(16, 10)


def test_a_urdf_outside_the_model_folder_is_not_a_companion(tmp_path):
    from tsfuzzy.examples import companions

    for name, expected in (("arm.urdf", ["arm.urdf"]), ("sub/arm.urdf", ["sub/arm.urdf"]), ("../arm.urdf", []),
                           ("/abs/arm.urdf", [])):
        model = tmp_path / "m.toml"
        model.write_text(f'[robot]\nurdf = "{name}"\n')
        assert [str(p.relative_to(tmp_path)) for p in companions(model)] == expected


def test_copying_a_urdf_model_copies_its_urdf(tmp_path):
    r = run_cli("-m", "tsfuzzy", "models", "copy", "spatial_arm", "--to", str(tmp_path))
    assert r.returncode == 0, r.stdout + r.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["spatial_arm.toml", "spatial_arm.urdf"]
    assert load_model(tmp_path / "spatial_arm.toml").n == 3


@pytest.mark.slow  # about 25 s: modelgen and the lmi stage on the shipped spatial arm
def test_spatial_arm_is_certified(tmp_path):
    """models/spatial_arm.toml through modelgen and lmi: 6 A and 2 E premises, the certificate holds."""
    for args in (("-m", "modelgen", "build", "models/spatial_arm.toml", "--out", str(tmp_path)),
                 ("-m", "lmi", str(tmp_path / "model.json"), "--out", str(tmp_path))):
        r = run_cli(*args)
        assert r.returncode == 0, r.stdout + r.stderr
    design = json.loads((tmp_path / "design.json").read_text())
    assert design["rules"] == {"A": 64, "E": 4, "standard_form": 8192, "standard_form_premises": 13}
    assert design["certificate"]["holds"] is True and design["certificate"]["worst_margin"] > 0
    assert design["urdf"]["file"] == "models/spatial_arm.urdf"


def test_uncertainty_names_the_spatial_parameters():
    """[uncertainty].parameters takes the URDF chain's names: a payload {m3, I3} gives its plant vertices."""
    import dataclasses

    from modelgen.model import build

    spec = load_model(ROOT / "models" / "spatial_arm.toml")
    payload = {"parameters": {"m3": [0.8, 1.3], "I3": [0.8, 1.3]}, "tied": [["m3", "I3"]]}
    model = build(dataclasses.replace(spec, uncertainty=payload))
    assert len(model.uncertainty["vertices"]) == 2  # one coordinate, two ends
    assert (len(model.A_split.premises), len(model.E_split.premises)) == (7, 3)  # the payload moves a ratio
