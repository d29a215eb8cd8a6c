"""The package layout of DESIGN.md: five stage packages, each importing only the stages before it.

The order is modelgen → lmi → codegen → harness → experiment; ``tsfuzzy`` (errors, CLI, atomic
output) imports no stage, and every stage may import it. Imports are read from the source with
``ast`` (lazy imports inside functions included), so a violation is caught without running anything.
``tsfuzzy/__main__.py`` (the ``tsfuzzy`` command) is the one exception, importing stages only inside
functions.
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

STAGES = ("modelgen", "lmi", "codegen", "harness", "experiment")
PLUMBING = "tsfuzzy"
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
        extra = _first_party_imports(path) - allowed
        if extra:
            bad[path.relative_to(ROOT).as_posix()] = sorted(extra)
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
