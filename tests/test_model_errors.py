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
