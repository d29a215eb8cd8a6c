"""The package layout of DESIGN.md: five stage packages, each importing only the stages before it.

The order is modelgen → lmi → codegen → harness → experiment; ``tsfuzzy`` (errors, CLI, atomic
output) imports no stage, and every stage may import it. Imports are read from the source with
``ast`` (lazy imports inside functions included), so a violation is caught without running anything.
The two deprecated aliases ``codegen/harness.py`` and ``codegen/experiment.py`` are one exception,
and only as a thin ``main`` re-export; ``tsfuzzy/__main__.py`` (the ``tsfuzzy`` command) the other,
importing stages only inside functions.
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

from tests.conftest import run_cli

ROOT = Path(__file__).resolve().parent.parent

STAGES = ("modelgen", "lmi", "codegen", "harness", "experiment")
PLUMBING = "tsfuzzy"
ALIASES = {"codegen/harness.py": "harness", "codegen/experiment.py": "experiment"}
UMBRELLA = "__main__.py"  # tsfuzzy/__main__.py, the `tsfuzzy` command: stage imports inside functions only


def _first_party_imports(path: Path) -> set[str]:
    """Top-level first-party package names that ``path`` imports (absolute imports only)."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            names |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return names & {*STAGES, PLUMBING}


def _modules(package: str) -> list[Path]:
    files = sorted((ROOT / package).glob("*.py"))
    assert files, f"no package {package}/"
    return files


@pytest.mark.parametrize("stage", STAGES)
def test_a_stage_imports_only_earlier_stages_and_the_plumbing(stage):
    allowed = {*STAGES[:STAGES.index(stage) + 1], PLUMBING}
    bad = {}
    for path in _modules(stage):
        rel = path.relative_to(ROOT).as_posix()
        extra = _first_party_imports(path) - allowed - ({ALIASES[rel]} if rel in ALIASES else set())
        if extra:
            bad[rel] = sorted(extra)
    assert not bad, f"later stages imported: {bad}"


def test_the_plumbing_imports_no_stage():
    """Except ``tsfuzzy/__main__.py``, the ``tsfuzzy`` command, which forwards to every stage's command
    line: it may import stages, but only inside functions (checked below), never when imported."""
    bad = {p.name: sorted(_first_party_imports(p) - {PLUMBING}) for p in _modules(PLUMBING)
           if p.name != UMBRELLA and _first_party_imports(p) - {PLUMBING}}
    assert not bad, bad


def test_the_umbrella_command_imports_stages_only_inside_functions():
    tree = ast.parse((ROOT / PLUMBING / UMBRELLA).read_text(encoding="utf-8"))
    inside = set()
    for fn in ast.walk(tree):
        if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
            inside |= {id(n) for n in ast.walk(fn)}
    stage_imports = [n for n in ast.walk(tree)
                     if isinstance(n, ast.Import) and {a.name.split(".")[0] for a in n.names} & set(STAGES)
                     or isinstance(n, ast.ImportFrom) and n.level == 0 and (n.module or "").split(".")[0] in STAGES]
    assert stage_imports, f"{PLUMBING}/{UMBRELLA} imports no stage: the test no longer checks anything"
    outside = [f"line {n.lineno}" for n in stage_imports if id(n) not in inside]
    assert not outside, f"{PLUMBING}/{UMBRELLA} imports a stage at module level: {outside}"


def test_the_deprecated_aliases_only_forward_to_the_new_commands():
    for rel, target in ALIASES.items():
        tree = ast.parse((ROOT / rel).read_text(encoding="utf-8"))
        defs = [n for n in tree.body if isinstance(n, (ast.FunctionDef, ast.ClassDef))]
        assert not defs, f"{rel} defines {[d.name for d in defs]}: an alias must not grow code of its own"
        froms = {n.module for n in tree.body if isinstance(n, ast.ImportFrom)}
        assert f"{target}.__main__" in froms


@pytest.mark.parametrize("old,new", [("codegen.harness", "harness"), ("codegen.experiment", "experiment")])
def test_the_old_commands_still_run_and_say_what_replaced_them(old, new):
    """``python -m codegen.harness --help`` works for one release and names ``python -m harness``."""
    r = run_cli("-m", old, "--help")
    assert r.returncode == 0, r.stderr
    assert f"python -m {new}" in r.stderr
    direct = run_cli("-m", new, "--help")
    assert direct.returncode == 0 and r.stdout == direct.stdout


@pytest.mark.parametrize("old", ["codegen.harness", "codegen.experiment"])
def test_the_old_commands_keep_the_exit_codes(old, tmp_path):
    r = run_cli("-m", old, str(tmp_path / "missing" / "design.json"))
    assert r.returncode == 2, r.stderr
    assert "error:" in r.stderr and "Traceback" not in r.stderr
