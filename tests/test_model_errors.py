"""Bad model files: a message naming file and field, exit code 2, and no file written or changed."""
from __future__ import annotations

import re
from pathlib import Path

import pytest

from modelgen.__main__ import main
from tsfuzzy.cli import run

BASE = Path("models/two_link.toml").read_text()


def _edit(text: str, old: str, new: str, count: int = 1) -> str:
    assert old in text, old
    return text.replace(old, new, count)


def _line(text: str, key: str, new: str, link: int = 0) -> str:
    """``text`` with the line ``key = …`` of ``[[robot.links]]`` number ``link`` (its comment included)
    replaced by ``new``: independent of the template's comments and alignment."""
    lines = text.splitlines(keepends=True)
    seen = -1
    for i, line in enumerate(lines):
        if line.startswith("[[robot.links]]"):
            seen += 1
        elif seen == link and re.match(rf"^{key}\s*=", line):
            lines[i] = new + "\n"
            return "".join(lines)
    raise AssertionError(f"no {key} in link {link}")


CASES = {
    "unknown top-level key": (lambda t: "colour = 'red'\n" + t, r": colour: unknown key"),
    "unknown link key": (lambda t: _line(t, "friction", "colour = 1\nfriction = 0.1"),
                         r"robot\.links\[0\]\.colour: unknown key"),
    "link key typo": (lambda t: _line(t, "friction", "fricton = 0.1"),
                      r"robot\.links\[0\]\.fricton: unknown key \(did you mean friction\?"),
    "missing inertia": (lambda t: _line(t, "inertia", ""),
                        r"robot\.links\[0\]: missing key inertia"),
    "zero mass": (lambda t: _line(t, "mass", "mass = 0.0"),
                  r"robot\.links\[0\]\.mass: must be positive"),
    "negative length": (lambda t: _line(t, "length", "length = -0.5", link=1),
                        r"robot\.links\[1\]\.length: must be positive"),
    "zero inertia": (lambda t: _line(t, "inertia", "inertia = 0", link=1),
                     r"robot\.links\[1\]\.inertia: must be positive"),
    "com outside link": (lambda t: _line(t, "com", "com = 0.7"),
                         r"robot\.links\[0\]\.com: centre of mass 0\.7 m lies outside its link"),
    "inverted domain": (lambda t: _edit(t, 'q = [["-pi", "pi"], ["-pi", "pi"]]', 'q = [["pi", "-pi"], ["-pi", "pi"]]'),
                        r"domain\.q\[0\]: empty or inverted interval"),
    "empty domain": (lambda t: _edit(t, "dq = [[-4.0, 4.0], [-4.0, 4.0]]", "dq = [[-4.0, 4.0], [2.0, 2.0]]"),
                     r"domain\.dq\[1\]: empty or inverted interval"),
    "wrong interval count": (lambda t: _edit(t, "dq = [[-4.0, 4.0], [-4.0, 4.0]]", "dq = [[-4.0, 4.0]]"),
                             r"domain\.dq: must be 2 intervals"),
    "no speed bound": (lambda t: _edit(t, "dq = [[-4.0, 4.0], [-4.0, 4.0]]", ""),
                       r"premise z3 = .* depends on dq2, which has no bound"),
    "name differs from file": (lambda t: _edit(t, 'name = "two_link"', 'name = "arm"'),
                               r"name: 'arm' differs from the file name 'two_link.toml'"),
    "not a number": (lambda t: _edit(t, "gravity = 9.81", 'gravity = "lots"'),
                     r"robot\.gravity: must be a number, got 'lots'"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_toml(case, tmp_path, capsys):
    edit, pattern = CASES[case]
    model = tmp_path / "two_link.toml"
    model.write_text(edit(BASE))
    out = tmp_path / "out"
    out.mkdir()
    earlier = out / "model.json"
    earlier.write_text("earlier output\n")
    code = run(main, ["build", str(model), "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2, err
    assert str(model) in err and re.search(pattern, err), err
    assert sorted(p.name for p in out.iterdir()) == ["model.json"]  # nothing new, nothing half-written
    assert earlier.read_text() == "earlier output\n"
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


PY_CASES = {
    "missing names": ("import sympy as sp\nq = list(sp.symbols('a b'))\n", r"must define q, dq, params and either T and V"),
    "gravity not zero at 0": (
        "import sympy as sp\n"
        "a, b = sp.symbols('a b')\n"
        "q, dq = [a], [b]\n"
        "params = {}\n"
        "M = [[1]]\nCdq = [0]\nG = [sp.cos(a)]\n"
        "domain = {'q': [[-1, 1]], 'dq': [[-1, 1]]}\n",
        r"G\(0\) = \[1\] ≠ 0",
    ),
    "stray symbol": (
        "import sympy as sp\n"
        "a, b, k = sp.symbols('a b k')\n"
        "q, dq = [a], [b]\n"
        "params = {}\n"
        "M = [[1]]\nCdq = [0]\nG = [k * sp.sin(a)]\n"
        "domain = {'q': [[-1, 1]], 'dq': [[-1, 1]]}\n",
        r"G: uses symbols that are neither states nor params: k",
    ),
}


@pytest.mark.parametrize("case", sorted(PY_CASES))
def test_bad_python_model(case, tmp_path, capsys):
    text, pattern = PY_CASES[case]
    model = tmp_path / "bad.py"
    model.write_text(text)
    out = tmp_path / "out"
    code = run(main, ["build", str(model), "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2, err
    assert re.search(pattern, err), err
    assert not out.exists()


def test_unknown_option_is_exit_2(capsys):
    assert run(main, ["build", "models/two_link.toml", "--colour"]) == 2
    assert "--colour" in capsys.readouterr().err


# ------------------------------------------------------------------------------------------------
# bad URDFs (`[robot] urdf = …`): the message names the model file, the URDF and its element

ROD = 'ixx="0.02" iyy="0.02" izz="0.001" ixy="0" ixz="0" iyz="0"'


def _link(name: str, mass: str = "1.0", inertia: str = ROD) -> str:
    return (f'<link name="{name}"><inertial><origin xyz="0 0 -0.25"/><mass value="{mass}"/>'
            f'<inertia {inertia}/></inertial></link>')


def _joint(name: str, parent: str, child: str, kind: str = "revolute", z: str = "-0.5") -> str:
    return (f'<joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>'
            f'<origin xyz="0 0 {z}"/><axis xyz="0 -1 0"/>'
            '<limit lower="-3" upper="3" velocity="4" effort="50"/></joint>')


ARM = {"base": '<link name="base"/>', "l1": _link("l1"), "l2": _link("l2"),
       "shoulder": _joint("shoulder", "base", "l1", z="0"), "elbow": _joint("elbow", "l1", "l2")}


def _arm(**parts: str) -> str:
    """The two-link URDF with some of its elements replaced (or removed: ``""``) or added."""
    return '<robot name="arm">' + "".join({**ARM, **parts}.values()) + "</robot>"


URDF_CASES = {
    "prismatic joint": (_arm(elbow=_joint("elbow", "l1", "l2", kind="prismatic")), "",
                        r"arm\.urdf: joint 'elbow': type 'prismatic' is not supported"),
    "closed chain": (_arm(extra=_joint("strut", "base", "l2")), "",
                     r"arm\.urdf: link 'l2' is the child of joints 'elbow' and 'strut': a closed chain"),
    "branched chain": (_arm(l3=_link("l3"), wrist=_joint("wrist", "l1", "l3")), "",
                       r"arm\.urdf: joint 'wrist' does not hang below joint 'elbow' .*a branched chain; name the "
                       r"actuated serial path in \[robot\]\.joints"),
    "missing inertial": (_arm(l2='<link name="l2"/>'), "",
                         r"arm\.urdf: link 'l2' <inertial> missing: joint 'elbow' moves links l2"),
    "zero mass": (_arm(l2=_link("l2", mass="0")), "",
                  r"arm\.urdf: link 'l2' <inertial>: <mass value> must be positive, got 0\.0"),
    "negative mass": (_arm(l1=_link("l1", mass="-1.5")), "",
                      r"arm\.urdf: link 'l1' <inertial>: <mass value> must be positive, got -1\.5"),
    "inertia not positive definite": (
        _arm(l2=_link("l2", inertia='ixx="0.02" iyy="0.02" izz="0.001" ixy="0.03" ixz="0" iyz="0"')), "",
        r"arm\.urdf: link 'l2' <inertial>: <inertia> is not positive definite"),
    "joint not in the URDF": (_arm(), 'joints = ["shoulder", "wrist"]\n',
                              r"robot\.joints\[1\]: joint 'wrist' is not in .*arm\.urdf \(its joints: shoulder, "
                              r"elbow\)"),
    "joint neither actuated nor locked": (_arm(), 'joints = ["shoulder"]\n',
                                          r"robot: joints 'elbow' of .*arm\.urdf are neither actuated"),
    "missing URDF file": (None, "", r"robot\.urdf: no such URDF file: .*arm\.urdf"),
    "links and urdf": (_arm(), "links = []\n", r"robot\.links: the robot is either \[\[robot\.links\]\] .* not both"),
    "misspelt joint origin": (_arm(elbow=_joint("elbow", "l1", "l2").replace("<origin", "<orign")), "",
                              r"arm\.urdf: Unknown tag \"orign\" in .*joint\[@name='elbow'\] \(this element is read"),
    "misspelt inertial attribute": (_arm(l2=_link("l2").replace('origin xyz', 'origin ryp="0 0 1" xyz')), "",
                                    r"arm\.urdf: Unknown attribute \"ryp\" in .*link\[@name='l2'\]/inertial/origin"),
    "a link defined twice": (_arm(again=_link("l2", mass="2.0")), "",
                             r"arm\.urdf: link name\(s\) 'l2' defined more than once"),
    "not XML": ("<robot name='arm'><link name='base'>", "", r"arm\.urdf: not valid XML"),
    "zero gravity direction": (_arm(), "gravity_direction = [0, 0, 0]\n",
                               r"robot\.gravity_direction: must not be the zero vector"),
}


@pytest.mark.parametrize("case", sorted(URDF_CASES))
def test_bad_urdf(case, tmp_path, capsys):
    urdf, extra, pattern = URDF_CASES[case]
    if urdf is not None:
        (tmp_path / "arm.urdf").write_text(urdf)
    model = tmp_path / "arm.toml"
    model.write_text(f'[robot]\nurdf = "arm.urdf"\ngravity = 9.81\n{extra}')
    out = tmp_path / "out"
    code = run(main, ["build", str(model), "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2, err
    assert str(model) in err and re.search(pattern, err), err
    assert not out.exists()


def test_a_serial_path_through_a_branched_urdf_is_accepted(tmp_path):
    """The branched URDF of the case above, with the path named and the branch locked: a 2-joint chain."""
    from modelgen.spec import load_model

    (tmp_path / "arm.urdf").write_text(URDF_CASES["branched chain"][0])
    model = tmp_path / "arm.toml"
    model.write_text('[robot]\nurdf = "arm.urdf"\ngravity = 9.81\njoints = ["shoulder", "elbow"]\n'
                     'locked = { wrist = 0.5 }\n')
    spec = load_model(model)
    assert spec.n == 2 and [b.joint for b in spec.robot.bodies] == ["shoulder", "elbow"]
    assert spec.robot.bodies[0].mass == 2  # l1 with the locked l3 folded in
