"""All or nothing: a pipeline whose stage fails leaves build/<name>/ and generated/<name>/ as they were.

One good ``make pipeline`` (``EXPERIMENT_ARGS=--runs 0``) of the shipped two-link model runs in a copy
of the sources in a temporary folder (``make``'s paths are relative to the folder it runs in, so the
repository's own ``build/`` is never touched). Then each later stage is made to fail, through
``tsfuzzy pipeline`` into that same output root (the layout is the same) and once through ``make``,
each time with a model file whose ``description`` differs (model.json, the C header's model hash and
everything after them would differ, so any file that moved would show), and every file of both
folders is hashed before and after. How each stage fails, honestly and cheaply:

* lmi (exit 3): ``[design] implemented_rho = 0.3`` in the model file, which validate accepts and the
  robust design refuses (no bandwidth makes every frozen loop of the set decay that fast);
* codegen (exit 4): a ``gcc`` first on ``PATH`` that fails (codegen compiles the C with ``gcc``);
* harness (exit 4): ``CC`` = gcc whose link step fails (the harness compiles and links with ``$CC``;
  codegen's compile-only check passes, with gcc or with that ``$CC``);
* experiment (exit 2): ``--runs -1``, an option only the experiment stage reads. After validation and
  the harness stage (which compiled the binary the experiment reuses) nothing in the data makes the
  experiment fail: a diverging loop is a result, not an error;
* and a run killed (SIGKILL) during the lmi stage, after which the next run still works.

About a minute and a half (the good run ~35 s, each failing run 5–15 s).
"""
from __future__ import annotations

import hashlib
import os
import re
import shutil
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow  # whole pipelines: make test, not make test-fast

ROOT = Path(__file__).resolve().parent.parent
NAME = "two_link"
SOURCES = ("tsfuzzy", "modelgen", "lmi", "codegen", "harness", "experiment", "models")


def _env(root: Path, **extra) -> dict:
    env = {**os.environ, "PYTHONPATH": str(root), "MPLBACKEND": "Agg", **extra}
    env.pop("TSFUZZY_STAGE", None)
    env.pop("MAKEFLAGS", None)
    env.pop("MFLAGS", None)
    return env


def _tree(out: Path) -> dict[str, str]:
    """sha256 of every file of build/<name>/ and generated/<name>/ (symlinks by their target)."""
    files = {}
    for top in (out / "build" / NAME, out / "generated" / NAME):
        for p in sorted(top.rglob("*")):
            if p.is_symlink():
                files[str(p.relative_to(out))] = "-> " + os.readlink(p)
            elif p.is_file():
                files[str(p.relative_to(out))] = hashlib.sha256(p.read_bytes()).hexdigest()
    return files


def _without_set(text: str) -> str:
    """The model file without its [uncertainty] tables: the set certificate (seconds per lmi run) is not
    what these tests are about."""
    return re.sub(r"^\[uncertainty(\.sensing)?\]\n(?:(?!\[).*\n)*", "", text, flags=re.M)


def _variant(folder: Path, tag: str, edit: tuple[str, str] | None = None) -> Path:
    """The shipped two_link.toml (without its set) with another description (and ``edit``), as
    folder/<tag>/two_link.toml."""
    text = _without_set((ROOT / "models" / f"{NAME}.toml").read_text(encoding="utf-8"))
    text, count = re.subn(r'^description = ".*"$', f'description = "atomic test variant {tag}"', text, count=1,
                          flags=re.M)
    assert count == 1
    if edit:
        text, count = re.subn(edit[0], edit[1], text, count=1, flags=re.M)
        assert count == 1, edit
    path = folder / tag / f"{NAME}.toml"
    path.parent.mkdir(parents=True)
    path.write_text(text, encoding="utf-8")
    return path


@pytest.fixture(scope="module")
def good(tmp_path_factory):
    """(output root: a copy of the sources after one good `make pipeline`, its files' hashes, scratch)."""
    work = tmp_path_factory.mktemp("atomic")
    out = work / "repo"
    out.mkdir()
    for d in SOURCES:
        shutil.copytree(ROOT / d, out / d, ignore=shutil.ignore_patterns("__pycache__"))
    for f in ("Makefile", "requirements.lock", "pyproject.toml"):
        shutil.copy2(ROOT / f, out / f)
    shipped = out / "models" / f"{NAME}.toml"
    shipped.write_text(_without_set(shipped.read_text(encoding="utf-8")), encoding="utf-8")
    assert "uncertainty" not in tomllib.loads(shipped.read_text(encoding="utf-8"))
    os.utime(out / "requirements.lock", (0, 0))  # older than .venv/.installed: `make` does not run setup
    (out / ".venv").symlink_to((ROOT / ".venv").resolve())
    t0 = time.perf_counter()
    r = subprocess.run(["make", "--no-print-directory", "pipeline", "EXPERIMENT_ARGS=--runs 0 --no-tune"], cwd=out,
                       env=_env(out), capture_output=True, text=True)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr
    print(f"\ngood make pipeline: {time.perf_counter() - t0:.1f} s")
    before = _tree(out)
    assert f"build/{NAME}/REPORT.md" in before and f"generated/{NAME}/{NAME}.h" in before
    return out, before, work


def _pipeline(out: Path, model: Path, *args, **env) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "tsfuzzy", "pipeline", str(model), "--out", str(out), "--runs", "0",
                           *args], cwd=model.parent, env=_env(out, **env), capture_output=True, text=True)


def _unchanged(out: Path, before: dict, res: subprocess.CompletedProcess, code: int, needle: str) -> None:
    msg = f"exit {res.returncode}:\n{res.stdout[-2500:]}\n{res.stderr[-2500:]}"
    assert res.returncode == code, msg
    assert needle in res.stderr + res.stdout, msg
    assert "Traceback" not in res.stderr, msg
    after = _tree(out)
    changed = sorted(k for k in before.keys() | after.keys() if before.get(k) != after.get(k))
    assert not changed, f"changed by the failed run: {changed}"
    assert sorted(p.name for p in (out / "build").iterdir()) == [NAME], "a staging folder or lock was left"
    assert sorted(p.name for p in (out / "generated").iterdir()) == [NAME]


def test_lmi_failure_through_tsfuzzy_pipeline(good):
    out, before, work = good
    model = _variant(work, "lmi", (r"^implemented_rho = 0\.995", "implemented_rho = 0.3"))
    res = _pipeline(out, model)
    _unchanged(out, before, res, 3, "stage 2/5 (design) failed")
    assert "implemented_rho" in res.stderr


def test_lmi_failure_through_make_pipeline(good):
    out, before, work = good
    model = _variant(work, "lmi-make", (r"^implemented_rho = 0\.995", "implemented_rho = 0.3"))
    res = subprocess.run(["make", "--no-print-directory", "pipeline", f"MODEL={model}", "EXPERIMENT_ARGS=--runs 0 --no-tune"],
                         cwd=out, env=_env(out), capture_output=True, text=True)
    # make itself always exits 2 on a failed recipe; the stage's code is the staging helper's
    _unchanged(out, before, res, 2, "a stage failed (exit 3)")
    assert "Error 3" in res.stderr
    # the helper alone returns the stage's code
    res = subprocess.run([sys.executable, "-m", "tsfuzzy.staging", NAME, "--model", str(model), "--",
                          "make", "--no-print-directory", "staged-pipeline", f"MODEL={model}"],
                         cwd=out, env=_env(out), capture_output=True, text=True)
    _unchanged(out, before, res, 3, "a stage failed (exit 3)")


def test_codegen_failure(good):
    out, before, work = good
    fake = work / "fakebin"
    fake.mkdir()
    (fake / "gcc").write_text("#!/bin/sh\necho 'gcc: failing on purpose (tests/test_atomic.py)' >&2\nexit 1\n")
    (fake / "gcc").chmod(0o755)
    res = _pipeline(out, _variant(work, "code"), PATH=f"{fake}{os.pathsep}{os.environ['PATH']}")
    _unchanged(out, before, res, 4, "stage 3/5 (code) failed")
    assert "failing on purpose" in res.stderr


def test_harness_failure(good):
    out, before, work = good
    cc = work / "link-fails-cc"  # gcc, except that linking (the harness binary: -lm) fails
    cc.write_text("#!/bin/sh\n"
                  "case \"$1\" in --version) echo 'link-fails-cc 1 (tests/test_atomic.py)'; exit 0;; esac\n"
                  "case \" $* \" in *' -lm '*) echo 'cc: failing the link on purpose' >&2; exit 1;; esac\n"
                  "exec gcc \"$@\"\n")
    cc.chmod(0o755)
    res = _pipeline(out, _variant(work, "harness"), CC=str(cc))
    _unchanged(out, before, res, 4, "stage 4/5 (harness) failed")
    assert "failing the link on purpose" in res.stderr


def test_experiment_failure(good):
    out, before, work = good
    res = _pipeline(out, _variant(work, "experiment"), "--runs", "-1")
    _unchanged(out, before, res, 2, "stage 5/5 (experiment) failed")
    assert "--runs" in res.stderr


def test_a_killed_run_changes_nothing_and_the_next_run_works(good):
    out, before, work = good
    model = _variant(work, "killed")
    proc = subprocess.Popen([sys.executable, "-m", "tsfuzzy", "pipeline", str(model), "--out", str(out), "--runs", "0"],
                            cwd=model.parent, env=_env(out), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)
    seen = []
    for line in proc.stdout:  # kill it once the lmi stage started (model.json is new in the staging copy)
        seen.append(line)
        if "[2/5]" in line:
            proc.send_signal(signal.SIGKILL)
            break
    proc.wait(timeout=60)
    assert proc.returncode == -signal.SIGKILL, "".join(seen)
    assert (out / "build" / f".{NAME}.staging").is_dir()  # what a killed run leaves
    after = _tree(out)
    assert after == before
    # the next run removes it and works (up to the lmi stage, to stay short): both stages' files are new
    res = _pipeline(out, model, "--stop-after", "design")
    assert res.returncode == 0, res.stdout[-2500:] + res.stderr
    assert sorted(p.name for p in (out / "build").iterdir()) == [NAME]
    now = _tree(out)
    assert now[f"build/{NAME}/model.json"] != before[f"build/{NAME}/model.json"]
    assert now[f"build/{NAME}/design.json"] != before[f"build/{NAME}/design.json"]
    assert now[f"build/{NAME}/REPORT.md"] == before[f"build/{NAME}/REPORT.md"]  # --stop-after: the rest as it was
