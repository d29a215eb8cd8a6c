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


CASES = {
    "unknown top-level key": (lambda t: "colour = 'red'\n" + t, r"top level: unknown key 'colour'"),
    "unknown link key": (lambda t: _edit(t, "friction = 0.1   ", "colour = 1\nfriction = 0.1   "),
                         r"robot\.links\[0\]: unknown key 'colour'"),
    "missing inertia": (lambda t: _edit(t, "inertia = 0.020833333333333332   #", "#"),
                        r"robot\.links\[0\]: missing field inertia"),
    "zero mass": (lambda t: _edit(t, "mass = 1.0                       # kg", "mass = 0.0"),
                  r"robot\.links\[0\]\.mass: must be positive"),
    "negative length": (lambda t: _edit(t, "length = 0.5\n", "length = -0.5\n"),
                        r"robot\.links\[1\]\.length: must be positive"),
    "zero inertia": (lambda t: _edit(t, "inertia = 0.020833333333333332\n", "inertia = 0\n"),
                     r"robot\.links\[1\]\.inertia: must be positive"),
    "com outside link": (lambda t: _edit(t, "com = 0.25 ", "com = 0.7 "),
                         r"robot\.links\[0\]\.com: centre of mass 0\.7 m lies outside its link"),
    "inverted domain": (lambda t: _edit(t, 'q = [["-pi", "pi"], ["-pi", "pi"]]', 'q = [["pi", "-pi"], ["-pi", "pi"]]'),
                        r"domain\.q\[0\]: empty or inverted interval"),
    "empty domain": (lambda t: _edit(t, "dq = [[-4.0, 4.0], [-4.0, 4.0]]", "dq = [[-4.0, 4.0], [2.0, 2.0]]"),
                     r"domain\.dq\[1\]: empty or inverted interval"),
    "wrong interval count": (lambda t: _edit(t, "dq = [[-4.0, 4.0], [-4.0, 4.0]]", "dq = [[-4.0, 4.0]]"),
                             r"domain\.dq: expected 2 intervals"),
    "no speed bound": (lambda t: _edit(t, "dq = [[-4.0, 4.0], [-4.0, 4.0]]", ""),
                       r"premise z3 = .* depends on dq2, which has no bound"),
    "name differs from file": (lambda t: _edit(t, 'name = "two_link"', 'name = "arm"'),
                               r"name: 'arm' differs from the file name 'two_link.toml'"),
    "not a number": (lambda t: _edit(t, "gravity = 9.81", 'gravity = "lots"'),
                     r"robot\.gravity: expected a number"),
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
