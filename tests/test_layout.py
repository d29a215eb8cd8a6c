"""The package layout (README, "Development"): five stage packages, each importing only the stages before it.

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


# ----------------------------------------------------------------------------------------------
# module boundaries inside the packages: no import cycle, no private name across modules

PACKAGES = (PLUMBING, *STAGES)


def _module_name(path: Path) -> str:
    """``lmi/conic.py`` → ``lmi.conic``; ``lmi/__init__.py`` → ``lmi``."""
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {_module_name(p): p for pkg in PACKAGES for p in _modules(pkg)}


def _imported_from(module: str, node: ast.ImportFrom) -> str:
    """The absolute module name of ``from <...> import`` inside ``module`` (relative levels resolved)."""
    if node.level == 0:
        return node.module or ""
    package = module if MODULES[module].name == "__init__.py" else module.rpartition(".")[0]
    base = package.split(".")
    base = base[:len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _imports(module: str) -> list[tuple[ast.AST, str, str | None]]:
    """Every first-party import of ``module``, anywhere in it (function-level ones included), as
    ``(node, source module, imported name or None)``: ``import a.b`` gives ``("a.b", None)``,
    ``from a import b`` gives ``("a", "b")``."""
    out = []
    for node in ast.walk(ast.parse(MODULES[module].read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out += [(node, a.name, None) for a in node.names if a.name.split(".")[0] in PACKAGES]
        elif isinstance(node, ast.ImportFrom):
            src = _imported_from(module, node)
            if src.split(".")[0] in PACKAGES:
                out += [(node, src, a.name) for a in node.names]
    return out


def import_graph(package: str) -> dict[str, set[str]]:
    """The modules of ``package`` and, for each, the modules of the same package it imports.

    ``from . import x`` and ``from pkg import x`` (x a module) are edges to ``pkg.x``; ``from .x import y``
    and ``import pkg.x`` to ``pkg.x``; ``from pkg import y`` (y not a module) to ``pkg`` itself, the
    ``__init__``. The implicit import of a parent package is not an edge (it would make every module a
    cycle with its ``__init__``)."""
    graph: dict[str, set[str]] = {m: set() for m in MODULES if m.split(".")[0] == package}
    for module in graph:
        for _, src, name in _imports(module):
            target = f"{src}.{name}" if name and f"{src}.{name}" in MODULES else src
            if target in graph and target != module:
                graph[module].add(target)
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle of ``graph`` as ``[a, b, …, a]``, or None when the graph is a DAG."""
    state: dict[str, int] = {}  # 1 on the current path, 2 done
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        path.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                return path[path.index(nxt):] + [nxt]
            if nxt not in state and (cycle := visit(nxt)):
                return cycle
        path.pop()
        state[node] = 2
        return None

    for start in sorted(graph):
        if start not in state and (cycle := visit(start)):
            return cycle
    return None


def test_the_cycle_finder_finds_a_cycle_and_passes_a_dag():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b", "c"}, "b": {"c"}, "c": set()}) is None


def test_the_import_graph_sees_relative_absolute_and_lazy_imports():
    """A check that the graph is not vacuous: edges this package is known to have, of each form."""
    lmi, codegen = import_graph("lmi"), import_graph("codegen")
    assert "lmi.options" in lmi["lmi.synthesis"]      # from .options import ... (module level)
    assert "lmi.conic" in lmi["lmi.synthesis"]        # from . import conic
    assert "lmi.synthesis" in lmi["lmi.__main__"]     # from .synthesis import design (inside main)
    assert "codegen.functions" in codegen["codegen.export"]


@pytest.mark.parametrize("package", PACKAGES)
def test_no_import_cycle_inside_a_package(package):
    """The modules of one package import each other as a DAG, lazy (function-level) imports included:
    a cycle hidden by an import inside a function is still a cycle."""
    cycle = find_cycle(import_graph(package))
    assert cycle is None, f"import cycle in {package}: {' → '.join(cycle)}"


def _private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def _defined_privates(tree: ast.AST) -> set[str]:
    """The private names a module defines itself: functions, classes, assignments, attributes it
    sets (``self._x = …``) — what its own code may read on its own objects."""
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            names.add(node.name)
        elif isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store):
            names.add(node.id)
        elif isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Store):
            names.add(node.attr)
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            names.add(node.target.id)
    return {n for n in names if _private(n)}


def private_crossings(module: str) -> list[str]:
    """Where ``module`` uses a private name (``_x``, not a dunder) of another first-party module:
    ``from other import _x``, ``other._x`` on an imported module, or ``obj._x`` on an object when no
    code of this module defines ``_x`` (the attribute belongs to a class of another module)."""
    tree = ast.parse(MODULES[module].read_text(encoding="utf-8"))
    found, aliases = [], {}
    for node, src, name in _imports(module):
        if name is None:
            for a in node.names:
                if a.name == src and a.asname:
                    aliases[a.asname] = src
            if _private(src.rpartition(".")[2]):
                found.append(f"line {node.lineno}: import {src}")
            continue
        asname = next(a.asname or a.name for a in node.names if a.name == name)
        if f"{src}.{name}" in MODULES:
            aliases[asname] = f"{src}.{name}"
        elif _private(name) and src != module:
            found.append(f"line {node.lineno}: from {src} import {name}")
    own = _defined_privates(tree)
    for node in ast.walk(tree):
        if not (isinstance(node, ast.Attribute) and _private(node.attr)):
            continue
        base = node.value
        while isinstance(base, ast.Attribute):
            base = base.value
        if not isinstance(base, ast.Name) or base.id in ("self", "cls"):
            continue
        target = aliases.get(base.id) or (base.id if base.id in PACKAGES else None)
        if target and target != module:
            found.append(f"line {node.lineno}: {ast.unparse(node)} (module {target})")
        elif not target and node.attr not in own:
            found.append(f"line {node.lineno}: {ast.unparse(node)} (an attribute this module never defines)")
    return found


def test_the_private_name_check_sees_each_form(tmp_path, monkeypatch):
    """The checker on a made-up module: every form of crossing is reported, the allowed ones are not."""
    src = ("from lmi.conic import _hidden, public\n"
           "from . import conic as cn\n"
           "import lmi.center\n"
           "from lmi import __version__\n"
           "def f(obj, self):\n"
           "    from .sampled import _inner\n"
           "    cn._x(); lmi.center._y; obj._z; obj._own; self._fine\n"
           "    obj._own = 1\n")
    path = tmp_path / "probe.py"
    path.write_text(src, encoding="utf-8")
    monkeypatch.setitem(MODULES, "lmi.probe", path)
    found = "\n".join(private_crossings("lmi.probe"))
    for what in ("import _hidden", "import _inner", "cn._x", "lmi.center._y", "obj._z"):
        assert what in found, (what, found)
    for allowed in ("__version__", "_own", "_fine", "public"):
        assert allowed not in found, (allowed, found)


def test_no_private_name_crosses_a_module_boundary():
    """A name starting with ``_`` is its module's own: no other first-party module imports it or reads
    it as an attribute. What another module needs is public and documented."""
    bad = {m: found for m in sorted(MODULES) if (found := private_crossings(m))}
    assert not bad, "private names used across modules:\n" + "\n".join(
        f"  {MODULES[m].relative_to(ROOT).as_posix()}: {', '.join(f)}" for m, f in bad.items())
