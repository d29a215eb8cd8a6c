"""The example models shipped with the package: where they are, and their one-line descriptions.

Installed, they are package data in ``tsfuzzy/models/``; in a checkout, the repository's ``models/``.
Used by the ``tsfuzzy models`` command and by the experiment's report (which recognises the seed
paper's arm by the shipped ``two_link`` model's parameters).
"""
from __future__ import annotations

from importlib import resources
from pathlib import Path

from tsfuzzy.errors import ModelError

MODEL_SUFFIXES = (".toml", ".py")


def models_dir() -> Path:
    """The folder of the shipped example models.

    Installed: ``tsfuzzy/models/`` inside the package (package data, see pyproject.toml). In a
    checkout (``PYTHONPATH=.``) the package has no such folder; the examples are the repository's
    ``models/`` beside it, recognised by the ``pyproject.toml`` next to it.
    """
    shipped = Path(str(resources.files("tsfuzzy"))) / "models"
    if shipped.is_dir():
        return shipped
    root = Path(__file__).resolve().parent.parent
    if (root / "pyproject.toml").is_file() and (root / "models").is_dir():
        return root / "models"
    raise ModelError("no example models found: this installation of tsfuzzy lacks tsfuzzy/models/",
                     where="tsfuzzy models")


def shipped_models() -> dict[str, Path]:
    """Model name (the file's stem) → path of each shipped example, sorted by name."""
    folder = models_dir()
    files = sorted(p for p in folder.iterdir() if p.is_file() and p.suffix in MODEL_SUFFIXES)
    return {p.stem: p for p in files}


def companions(path: Path) -> list[Path]:
    """The files a model file needs beside it: the URDF that a TOML model's ``[robot].urdf`` names.

    Only a relative path below the model's folder is a companion (it is copied with the model, to the
    same relative place); an absolute one, or one that climbs out with ``..`` (a copy would land outside
    the target folder), is left where it is. Unreadable files have none (``tsfuzzy validate`` says why).
    """
    if path.suffix != ".toml":
        return []
    import tomllib
    try:
        robot = tomllib.loads(path.read_text(encoding="utf-8")).get("robot", {})
    except (tomllib.TOMLDecodeError, UnicodeDecodeError):
        return []
    urdf = robot.get("urdf") if isinstance(robot, dict) else None
    if not isinstance(urdf, str) or Path(urdf).is_absolute() or ".." in Path(urdf).parts:
        return []
    return [path.parent / urdf]


def description_of(path: Path) -> str:
    """The model's one-line description: TOML's ``description`` key; a Python model's first comment
    or docstring line (the file is not run)."""
    text = path.read_text(encoding="utf-8")
    if path.suffix == ".toml":
        import tomllib
        try:
            return str(tomllib.loads(text).get("description", ""))
        except tomllib.TOMLDecodeError:
            return ""
    for line in text.splitlines():
        line = line.strip().strip('"').strip("'").lstrip("#").strip()
        if line:
            return line
    return ""
