"""Fixtures shared by the test files.

``two_link_build`` runs the shipped two-link model through the real command lines once per test
session (``python -m modelgen build``, ``python -m lmi``, ``python -m codegen``) into a scratch folder,
so the harness and experiment tests exercise exactly what ``make pipeline`` runs.
``TSFUZZY_DESIGN=path/to/design.json`` tests another design instead (its C is regenerated).
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

TWO_LINK = "models/two_link.toml"


def run_cli(*args, cwd=None) -> subprocess.CompletedProcess:
    """``python *args`` with this checkout on the path and a headless matplotlib."""
    env = {**os.environ, "PYTHONPATH": str(Path.cwd()), "MPLBACKEND": "Agg"}
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, env=env, cwd=cwd)


@pytest.fixture(scope="session")
def two_link_build(tmp_path_factory):
    """(design dict, design.json path, generated C folder) of the shipped two-link model."""
    tmp = tmp_path_factory.mktemp("two_link_pipeline")
    given = os.environ.get("TSFUZZY_DESIGN")
    if given:
        design_path = Path(given)
    else:
        r = run_cli("-m", "modelgen", "build", TWO_LINK, "--out", str(tmp / "build"))
        assert r.returncode == 0, r.stdout + r.stderr
        r = run_cli("-m", "lmi", str(tmp / "build" / "model.json"), "--out", str(tmp / "build"))
        assert r.returncode == 0, r.stdout + r.stderr
        design_path = tmp / "build" / "design.json"
    gen = tmp / "generated"
    r = run_cli("-m", "codegen", str(design_path), "--out", str(gen))
    assert r.returncode == 0, r.stdout + r.stderr
    return json.loads(design_path.read_text()), design_path, gen
