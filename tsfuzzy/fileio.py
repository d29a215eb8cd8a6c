"""Writing outputs so that a failed run leaves earlier outputs intact.

Everything a stage writes goes to a temporary file or folder next to the destination and is moved
into place with :func:`os.replace` only once it is complete.

Modes: what ends up in place has the mode of a plain ``open()`` / ``mkdir()`` under the process's
umask (0644 files and 0755 folders under the usual 022), not the private 0600 / 0700 that
:func:`tempfile.mkstemp` and :func:`tempfile.mkdtemp` give their temporary files.
"""
from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any, Iterator


def current_umask() -> int:
    """The process's umask, read without changing it where the system tells it (Linux
    ``/proc/self/status``); elsewhere set and restored at once."""
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def file_mode() -> int:
    """The mode ``open(path, "w")`` gives a new file: 0o666 less the umask (0o644 under 022)."""
    return 0o666 & ~current_umask()


def dir_mode() -> int:
    """The mode ``mkdir`` gives a new folder: 0o777 less the umask (0o755 under 022)."""
    return 0o777 & ~current_umask()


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
            os.fchmod(fh.fileno(), file_mode())  # mkstemp's 0600 -> what open() would have given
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
def staged_files(dest: str | os.PathLike, *, last: str | None = None) -> Iterator[Path]:
    """Yield a fresh temporary folder; on success move every file in it into ``dest``.

    Files are moved one by one with :func:`os.replace` (each rename is atomic), so ``dest`` keeps its
    other files. ``last`` names the file moved after all the others: the stage's make target, so that
    an interrupted move never leaves a new target beside stale siblings. On an exception nothing in
    ``dest`` changes and the temporary folder is removed.
    """
    dest = Path(dest)
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{dest.name}.", dir=dest.parent))
    try:
        yield tmp
        dest.mkdir(parents=True, exist_ok=True)
        files = sorted(p for p in tmp.rglob("*") if p.is_file())
        files.sort(key=lambda p: p.relative_to(tmp).as_posix() == last)  # stable: `last` goes last
        for src in files:
            target = dest / src.relative_to(tmp)
            target.parent.mkdir(parents=True, exist_ok=True)
            os.replace(src, target)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


@contextlib.contextmanager
def replaced_dir(dest: str | os.PathLike) -> Iterator[Path]:
    """Yield a fresh temporary folder that replaces the whole of ``dest`` on success.

    For a folder one stage owns entirely (``generated/<name>/``): no file of an earlier run survives,
    and the swap is two renames (the old folder is moved aside, the new one into place, then the old
    one deleted). On an exception ``dest`` is untouched.
    """
    dest = Path(dest)
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{dest.name}.new.", dir=dest.parent))
    old = None
    try:
        os.chmod(tmp, dir_mode())  # it becomes ``dest``: mkdtemp's 0700 -> what mkdir would have given
        yield tmp
        if dest.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{dest.name}.old.", dir=dest.parent))
            os.replace(dest, old / dest.name)
        os.replace(tmp, dest)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
