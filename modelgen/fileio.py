"""Writing outputs so that a failed run leaves earlier outputs intact.

Everything a stage writes goes to a temporary file or folder next to the destination and is moved
into place with :func:`os.replace` only once it is complete.
"""
from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any, Iterator


def dumps_json(value: Any) -> str:
    """Deterministic JSON text (sorted keys off: the writer's order is the documented order)."""
    return json.dumps(value, indent=1, allow_nan=False) + "\n"


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` to ``path`` via a temporary file in the same folder, then rename it into place."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    return path


def atomic_write_json(path: str | os.PathLike, value: Any) -> Path:
    """:func:`atomic_write_text` of :func:`dumps_json` ``(value)``."""
    return atomic_write_text(path, dumps_json(value))


@contextlib.contextmanager
def staged_files(dest: str | os.PathLike) -> Iterator[Path]:
    """Yield a fresh temporary folder; on success move every file in it into ``dest``.

    Files are moved one by one with :func:`os.replace` (each rename is atomic), so ``dest`` keeps its
    other files. On an exception nothing in ``dest`` changes and the temporary folder is removed.
    """
    dest = Path(dest)
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{dest.name}.", dir=dest.parent))
    try:
        yield tmp
        dest.mkdir(parents=True, exist_ok=True)
        for src in sorted(tmp.rglob("*")):
            if src.is_file():
                target = dest / src.relative_to(tmp)
                target.parent.mkdir(parents=True, exist_ok=True)
                os.replace(src, target)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
