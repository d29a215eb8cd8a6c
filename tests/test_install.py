"""The installed package: ``pip install .`` into a fresh virtual environment, then ``tsfuzzy`` run
outside the repository.

The fixture builds the package from this checkout the way a user does (``pip install .``: an in-tree
build) into a temporary venv, with ``--no-deps --no-build-isolation --no-index``; the venv reaches the
dependencies already installed for this interpreter (``.venv`` after ``make setup``) through a
``.pth`` file, so nothing is downloaded and the test runs offline. ``make setup`` pins the build
backend (setuptools ≥ 70.1, which builds wheels without the ``wheel`` package).

Every command then runs from a temporary folder, with ``PYTHONPATH`` removed, so only the installed
copy can be imported: the shipped example is copied out, the whole pipeline runs on it (a 0.5 s
scenario, no Monte Carlo runs), outputs must land under ``--out`` and nowhere else, the stages' exit
codes must come back through the console command, every file written must have the umask's mode, and
``git status`` of the checkout must be what it was before the build.
"""
from __future__ import annotations

import os
import stat
import subprocess
import sys
import sysconfig
import time
import tomllib
from pathlib import Path

import pytest

from tsfuzzy import fileio

pytestmark = pytest.mark.slow  # pip install into a fresh venv and the whole pipeline: `make test`, not `make test-fast`

ROOT = Path(__file__).resolve().parent.parent
MODEL_FILES = ("*.toml", "*.py", "*.urdf")  # the URDFs: models the .toml files name
SCENARIO = ["--set-scenario", "duration=0.5", "--runs", "0"]


def _git_status() -> set[str]:
    try:
        res = subprocess.run(["git", "status", "--porcelain", "--untracked-files=all"], cwd=ROOT,
                             capture_output=True, text=True, timeout=120)
    except OSError as exc:
        pytest.fail(f"git is needed to check that the build leaves the checkout clean: {exc}")
    if res.returncode != 0:
        pytest.fail(f"`git status` failed in {ROOT} (the test needs a git checkout): {res.stderr}")
    return set(res.stdout.splitlines())


class Installed:
    """A temporary venv with the package installed, and how to run its commands outside the tree."""

    def __init__(self, root: Path):
        self.root = root
        self.venv = root / "venv"
        self.python = self.venv / "bin" / "python"
        self.tsfuzzy = self.venv / "bin" / "tsfuzzy"
        env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV")}
        self.env = {**env, "MPLBACKEND": "Agg", "PIP_NO_INDEX": "1", "PIP_DISABLE_PIP_VERSION_CHECK": "1"}
        self.git_before: set[str] = set()
        self.install_seconds = 0.0

    def site_packages(self) -> Path:
        out = self.run_python("import sysconfig; print(sysconfig.get_paths()['purelib'])", cwd=self.root)
        assert out.returncode == 0, out.stderr
        return Path(out.stdout.strip())

    def run(self, *args, cwd: Path, umask: int | None = None) -> subprocess.CompletedProcess:
        """``tsfuzzy *args`` (the console script) in ``cwd``."""
        pre = (lambda: os.umask(umask)) if umask is not None else None
        return subprocess.run([str(self.tsfuzzy), *map(str, args)], cwd=cwd, env=self.env,
                              capture_output=True, text=True, timeout=900, preexec_fn=pre)

    def run_python(self, *args, cwd: Path) -> subprocess.CompletedProcess:
        """``python -c CODE`` or ``python -m …`` of the venv in ``cwd``."""
        argv = ["-c", args[0]] if len(args) == 1 and not args[0].startswith("-") else list(args)
        return subprocess.run([str(self.python), *map(str, argv)], cwd=cwd, env=self.env,
                              capture_output=True, text=True, timeout=900)


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Installed:
    inst = Installed(tmp_path_factory.mktemp("install"))
    assert ROOT not in inst.root.parents, "the scratch folder must lie outside the repository"
    inst.git_before = _git_status()
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(inst.venv)], check=True, timeout=300)
    # The dependencies (and pip, setuptools) come from this interpreter's site-packages, after the
    # venv's own: the package installed below is found first.
    deps = dict.fromkeys(sysconfig.get_paths()[k] for k in ("purelib", "platlib"))
    (inst.site_packages() / "_tsfuzzy_test_deps.pth").write_text("".join(f"{d}\n" for d in deps))
    probe = inst.run_python("import setuptools; print(setuptools.__version__)", cwd=inst.root)
    version = tuple(int(x) for x in probe.stdout.strip().split(".")[:2] if x.isdigit()) if probe.returncode == 0 else ()
    if version < (70, 1):
        pytest.fail(f"the build backend is setuptools {probe.stdout.strip() or '(missing)'} in "
                    f"{sys.prefix}; building offline needs setuptools >= 70.1: run `make setup` "
                    f"(it installs the Makefile's BUILD_PINS). {probe.stderr.strip()}")
    res = inst.run_python("-m", "pip", "install", "--no-deps", "--no-build-isolation", "--no-index",
                          "--no-cache-dir", "-q", str(ROOT), cwd=inst.root)
    assert res.returncode == 0, f"pip install . failed:\n{res.stdout}\n{res.stderr}"
    inst.install_seconds = time.perf_counter() - t0
    assert inst.tsfuzzy.is_file(), "no console script `tsfuzzy` installed"
    return inst


@pytest.fixture(scope="module")
def pipeline_run(installed, tmp_path_factory):
    """From an empty folder: copy the shipped example out, run the whole pipeline into ``out/``."""
    work = tmp_path_factory.mktemp("work")
    copied = installed.run("models", "copy", "two_link", cwd=work, umask=0o022)
    assert copied.returncode == 0, copied.stderr
    t0 = time.perf_counter()
    res = installed.run("pipeline", "two_link.toml", "--out", "out", *SCENARIO, cwd=work, umask=0o022)
    assert res.returncode == 0, res.stdout[-4000:] + res.stderr
    return work, res, time.perf_counter() - t0


def test_the_installed_commands_import_the_installed_copy(installed):
    res = installed.run_python("import tsfuzzy, modelgen, lmi, codegen, harness, experiment as e; "
                               "print(e.__file__); print(tsfuzzy.__file__)", cwd=installed.root)
    assert res.returncode == 0, res.stderr
    site = installed.site_packages()
    for line in res.stdout.split():
        assert Path(line).is_relative_to(site), f"{line} is not the installed copy in {site}"
    version = installed.run("--version", cwd=installed.root)
    declared = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]
    assert version.returncode == 0 and version.stdout.split() == ["tsfuzzy", declared], \
        version.stdout + version.stderr


def test_the_package_ships_harness_c_and_the_example_models(installed):
    site = installed.site_packages()
    assert (site / "harness" / "harness.c").read_bytes() == (ROOT / "harness" / "harness.c").read_bytes()
    expected = {p.name for pattern in MODEL_FILES for p in (ROOT / "models").glob(pattern)}
    shipped = {p.name for pattern in MODEL_FILES for p in (site / "tsfuzzy" / "models").glob(pattern)}
    assert shipped == expected, ("the wheel's tsfuzzy/models/ differs from models/ (a stale build/lib? "
                                 f"rm -rf build/lib): {sorted(shipped ^ expected)}")
    for name in expected:
        assert (site / "tsfuzzy" / "models" / name).read_bytes() == (ROOT / "models" / name).read_bytes(), name
    listed = installed.run("models", cwd=installed.root)
    assert listed.returncode == 0, listed.stderr
    assert all(name in listed.stdout for name in expected if not name.endswith(".urdf")), listed.stdout  # models
    path = installed.run("models", "path", "two_link", cwd=installed.root)
    assert path.returncode == 0 and Path(path.stdout.strip()) == site / "tsfuzzy" / "models" / "two_link.toml"


def test_the_build_and_install_leave_git_status_unchanged(installed):
    after = _git_status()
    assert after - installed.git_before == set(), f"new in `git status`: {sorted(after - installed.git_before)}"


def test_help_lists_every_stage_and_forwards_to_the_stage(installed):
    res = installed.run("--help", cwd=installed.root)
    assert res.returncode == 0, res.stderr
    for cmd in ("model", "check", "compare", "design", "code", "harness", "experiment", "pipeline", "models"):
        assert f"\n  {cmd} " in res.stdout, cmd
    stage = installed.run("harness", "--help", cwd=installed.root)
    assert stage.returncode == 0 and "--generated" in stage.stdout, stage.stdout + stage.stderr
    same = installed.run_python("-m", "tsfuzzy", "--help", cwd=installed.root)
    assert same.returncode == 0 and same.stdout == res.stdout


def test_the_pipeline_runs_on_a_shipped_example_outside_the_tree(installed, pipeline_run):
    work, res, seconds = pipeline_run
    build, gen = work / "out" / "build" / "two_link", work / "out" / "generated" / "two_link"
    for f in ("model.json", "model.md", "model.tex", "design.json", "report.json", "tracking.png",
              "REPORT.md", "experiment.json", "path.png"):
        assert (build / f).is_file(), f"no {f} in {build}: {sorted(p.name for p in build.iterdir())}"
    assert (gen / "two_link.h").is_file() and (gen / "two_link.c").is_file()
    # nothing outside --out: the folder holds the copied model and out/ only
    assert sorted(p.name for p in work.iterdir()) == ["out", "two_link.toml"]
    assert sorted(p.name for p in (work / "out").iterdir()) == ["build", "generated"]
    assert sorted(p.name for p in (work / "out" / "build").iterdir()) == ["two_link"]
    assert "tsfuzzy pipeline [5/5] python -m experiment" in res.stdout
    after = _git_status()
    assert after - installed.git_before == set(), f"new in `git status`: {sorted(after - installed.git_before)}"
    print(f"\ninstall {installed.install_seconds:.1f} s, pipeline {seconds:.1f} s")


def test_every_file_the_pipeline_writes_has_the_umask_mode(pipeline_run):
    """Under umask 022: files 0644 (the compiled harness 0755), folders 0755 (design.json was 0600)."""
    work, _, _ = pipeline_run
    bad = {}
    for path in [work / "out", *(work / "out").rglob("*")]:
        mode = stat.S_IMODE(path.lstat().st_mode)
        want = 0o755 if path.is_dir() or path.name == "harness" else 0o644
        if mode != want:
            bad[str(path.relative_to(work))] = oct(mode)
    assert not bad, f"modes other than 0644 / 0755: {bad}"


def test_fileio_respects_the_umask(tmp_path):
    """Each way tsfuzzy.fileio writes, under umask 027: files 0640, folders 0750."""
    old = os.umask(0o027)
    try:
        assert fileio.file_mode() == 0o640 and fileio.dir_mode() == 0o750
        fileio.atomic_write_json(tmp_path / "a" / "design.json", {"x": 1})
        fileio.atomic_write_text(tmp_path / "a" / "design.json", "{}\n")  # replacing keeps the mode rule
        with fileio.staged_files(tmp_path / "b", last="z.txt") as stage:
            (stage / "sub").mkdir()
            (stage / "sub" / "y.txt").write_text("y")
            (stage / "z.txt").write_text("z")
        with fileio.replaced_dir(tmp_path / "c") as stage:
            (stage / "x.h").write_text("x")
        with fileio.replaced_dir(tmp_path / "c") as stage:  # a second swap, over an existing folder
            (stage / "x.h").write_text("x")
    finally:
        os.umask(old)
    modes = {str(p.relative_to(tmp_path)): stat.S_IMODE(p.stat().st_mode) for p in tmp_path.rglob("*")}
    want = {p: 0o750 if (tmp_path / p).is_dir() else 0o640 for p in modes}
    assert modes == want, {p: oct(m) for p, m in modes.items() if m != want[p]}
    assert set(modes) == {"a", "a/design.json", "b", "b/sub", "b/sub/y.txt", "b/z.txt", "c", "c/x.h"}


def _bad_model(folder: Path) -> Path:
    folder.mkdir()
    model = folder / "two_link.toml"
    text = (ROOT / "models" / "two_link.toml").read_text(encoding="utf-8")
    assert "mass = 1.0                       # kg" in text
    model.write_text(text.replace("mass = 1.0                       # kg", "mass = 0.0", 1), encoding="utf-8")
    return model


def _failed(res: subprocess.CompletedProcess, code: int, needle: str) -> None:
    assert res.returncode == code, f"exit {res.returncode}, expected {code}:\n{res.stdout[-3000:]}\n{res.stderr}"
    assert "error:" in res.stderr and needle in res.stderr, res.stderr
    assert "Traceback" not in res.stderr, res.stderr


def test_a_bad_model_file_is_exit_2_and_writes_nothing(installed, tmp_path):
    model = _bad_model(tmp_path / "bad")
    _failed(installed.run("pipeline", model, "--out", tmp_path / "out", cwd=tmp_path), 2, "mass: must be positive")
    assert not (tmp_path / "out" / "build" / "two_link" / "model.json").exists()
    assert not (tmp_path / "out" / "generated").exists()
    _failed(installed.run("model", model, "--out", tmp_path / "m", cwd=tmp_path), 2, "mass: must be positive")
    _failed(installed.run_python("-m", "tsfuzzy", "model", model, "--out", tmp_path / "m", cwd=tmp_path), 2,
            "mass: must be positive")
    _failed(installed.run("pipeline", "two_link.toml", cwd=tmp_path), 2, "tsfuzzy models copy two_link")
    _failed(installed.run("no-such-command", cwd=tmp_path), 2, "unknown command")
    _failed(installed.run("design", "--no-such-option", cwd=tmp_path), 2, "command line")


def test_design_and_codegen_failures_keep_their_exit_codes(installed, pipeline_run, tmp_path):
    work, _, _ = pipeline_run
    build = work / "out" / "build" / "two_link"
    # 3: the design is refused (the size guard, before any solve)
    _failed(installed.run("design", build / "model.json", "--out", tmp_path / "d", "--set", "max_rule_pairs=1",
                          cwd=tmp_path), 3, "max_rule_pairs")
    assert not (tmp_path / "d" / "design.json").exists()
    # 3 through the pipeline, which stops at the failed stage
    res = installed.run("pipeline", work / "two_link.toml", "--out", tmp_path / "p", "--set-design",
                        "max_rule_pairs=1", cwd=tmp_path)
    _failed(res, 3, "stage 2/5 (design) failed")
    assert not (tmp_path / "p" / "build").exists() or not any((tmp_path / "p" / "build").iterdir())  # all or nothing
    assert not (tmp_path / "p" / "generated").exists() or not any((tmp_path / "p" / "generated").iterdir())
    # 4: the harness finds no generated C
    (tmp_path / "empty").mkdir()
    _failed(installed.run("harness", build / "design.json", "--generated", tmp_path / "empty", "--out",
                          tmp_path / "h", cwd=tmp_path), 4, "no two_link.h")
    assert not (tmp_path / "h" / "report.json").exists()
