"""Fixtures shared by the test files (shared helpers such as ``run_cli`` are in tests/helpers.py).

Each shipped model is built once per test session, through the real command lines, into a scratch
folder, so that the tests exercise exactly what ``make pipeline`` runs:

* ``two_link_model``: ``python -m modelgen build models/two_link.toml`` → the folder with model.json;
* ``two_link_build``: then ``python -m lmi`` and ``python -m codegen`` → (design dict, design.json
  path, generated C folder). ``TSFUZZY_DESIGN=path/to/design.json`` tests another design instead
  (its C is regenerated);
* ``three_link_model`` and ``three_link_build``: the same for models/three_link.toml (the model
  file's own design, over the E polytope); ``three_link_build`` also gives the lmi stage's stdout.

``two_link_modelgen`` and ``three_link_modelgen`` are modelgen's in-process ``build(load_model(…))``
of each model file (the derived model object), for the tests of modelgen itself; treat them as
read-only, every test of the session shares them.
"""
from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from tests.helpers import THREE_LINK, TWO_LINK, run_cli  # noqa: F401  (run_cli: older `from tests.conftest import run_cli`)


def _modelgen(model: str, out: Path) -> Path:
    r = run_cli("-m", "modelgen", "build", model, "--out", str(out))
    assert r.returncode == 0, r.stdout + r.stderr
    return out


def _codegen(design_path: Path, gen: Path) -> Path:
    r = run_cli("-m", "codegen", str(design_path), "--out", str(gen))
    assert r.returncode == 0, r.stdout + r.stderr
    return gen


@pytest.fixture(scope="session")
def two_link_model(tmp_path_factory) -> Path:
    """The folder holding model.json of the shipped two-link model (``python -m modelgen build``)."""
    return _modelgen(TWO_LINK, tmp_path_factory.mktemp("two_link_pipeline") / "build")


@pytest.fixture(scope="session")
def two_link_build(request, tmp_path_factory):
    """(design dict, design.json path, generated C folder) of the shipped two-link model."""
    given = os.environ.get("TSFUZZY_DESIGN")
    if given:
        design_path = Path(given)
        gen = tmp_path_factory.mktemp("two_link_given") / "generated"
    else:
        build = request.getfixturevalue("two_link_model")  # only without TSFUZZY_DESIGN
        r = run_cli("-m", "lmi", str(build / "model.json"), "--out", str(build))
        assert r.returncode == 0, r.stdout + r.stderr
        design_path, gen = build / "design.json", build.parent / "generated"
    _codegen(design_path, gen)
    return json.loads(design_path.read_text()), design_path, gen


@pytest.fixture(scope="session")
def three_link_model(tmp_path_factory) -> Path:
    """The folder holding model.json of the shipped three-link model (``python -m modelgen build``)."""
    return _modelgen(THREE_LINK, tmp_path_factory.mktemp("three_link_pipeline") / "build")


@pytest.fixture(scope="session")
def three_link_build(three_link_model):
    """(design dict, design.json path, generated C folder, the lmi stage's stdout) of the three-link
    model, on the model file's own [design]."""
    r = run_cli("-m", "lmi", str(three_link_model / "model.json"), "--out", str(three_link_model), timeout=900)
    assert r.returncode == 0, r.stdout + r.stderr
    design_path = three_link_model / "design.json"
    gen = _codegen(design_path, three_link_model.parent / "generated")
    return json.loads(design_path.read_text()), design_path, gen, r.stdout


@pytest.fixture(scope="session")
def two_link_modelgen():
    """modelgen's in-process model object of models/two_link.toml (read-only)."""
    from modelgen.model import build
    from modelgen.spec import load_model

    return build(load_model(TWO_LINK))


@pytest.fixture(scope="session")
def three_link_modelgen():
    """modelgen's in-process model object of models/three_link.toml (read-only)."""
    from modelgen.model import build
    from modelgen.spec import load_model

    return build(load_model(THREE_LINK))
