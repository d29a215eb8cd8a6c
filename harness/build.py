"""Compiling the C closed loop: ``harness.c`` + the generated C of one model → a cached binary.

Input: a generated folder (``<name>.h`` and the sources its ``<name>.mk`` or ``CMakeLists.txt``
lists). Output: the binary at ``dest`` and ``dest.key``, a digest of the compiler, the flags and every
input; a matching key skips the build. Failures raise :class:`~tsfuzzy.errors.CodegenError` (exit 4).
"""
from __future__ import annotations

import functools
import hashlib
import os
import re
import shlex
import subprocess
import tempfile
from pathlib import Path

from tsfuzzy.errors import CodegenError
from tsfuzzy.fileio import atomic_write_text

HARNESS_C = Path(__file__).resolve().parent / "harness.c"
CC = os.environ.get("CC", "gcc")
STRICT = ["-std=c99", "-Wall", "-Wextra", "-Werror"]
DEFAULT_CFLAGS = "-O2"

def _listed_sources(gen_dir: Path, name: str) -> list[str] | None:
    """The ``.c`` file names the generated build files list (``<name>.mk``, else ``CMakeLists.txt``).

    ``<name>.mk`` has one line ``<NAME>_SRCS := $(<NAME>_DIR)a.c $(<NAME>_DIR)b.c ...``;
    ``CMakeLists.txt`` lists ``${CMAKE_CURRENT_LIST_DIR}/a.c`` one a line inside
    ``add_library(<name> STATIC ... )`` (both written by :mod:`codegen.export`). None when neither
    file exists.
    """
    mk, cmake = gen_dir / f"{name}.mk", gen_dir / "CMakeLists.txt"
    if mk.is_file():
        prefix = f"$({name.upper()}_DIR)"
        for line in mk.read_text(encoding="utf-8", errors="replace").splitlines():
            key, sep, value = line.partition(":=")
            if sep and key.strip() == f"{name.upper()}_SRCS":
                files = value.split()
                if not all(f.startswith(prefix) for f in files):
                    raise CodegenError(f"{name.upper()}_SRCS names a file outside $({name.upper()}_DIR)",
                                       where=str(mk))
                return [f[len(prefix):] for f in files]
        raise CodegenError(f"no {name.upper()}_SRCS line: regenerate the C (make code)", where=str(mk))
    if cmake.is_file():
        text = cmake.read_text(encoding="utf-8", errors="replace")
        m = re.search(rf"add_library\(\s*{re.escape(name)}\s+STATIC\s+([^)]*)\)", text)
        if not m:
            raise CodegenError(f"no add_library({name} STATIC ...): regenerate the C (make code)", where=str(cmake))
        prefix = "${CMAKE_CURRENT_LIST_DIR}/"
        files = m.group(1).split()
        if not all(f.startswith(prefix) for f in files):
            raise CodegenError("add_library names a file outside ${CMAKE_CURRENT_LIST_DIR}", where=str(cmake))
        return [f[len(prefix):] for f in files]
    return None


def generated_sources(gen_dir: Path, name: str) -> list[Path]:
    """The generated C files to link: those ``<name>.mk`` (else ``CMakeLists.txt``) lists.

    A stray ``.c`` in the folder is never compiled in. Every listed file must be a plain file name of
    the folder and exist.
    """
    if not (gen_dir / f"{name}.h").is_file():
        raise CodegenError(f"no {name}.h: generate the C first (make code)", where=str(gen_dir))
    names = _listed_sources(gen_dir, name)
    if names is None:
        raise CodegenError(f"neither {name}.mk nor CMakeLists.txt lists the sources: regenerate the C (make code)",
                           where=str(gen_dir))
    srcs = []
    for f in names:
        if not f.endswith(".c") or "/" in f or "\\" in f or f.startswith("."):
            raise CodegenError(f"the source list names {f!r}, not a .c file of the folder", where=str(gen_dir))
        if not (gen_dir / f).is_file():
            raise CodegenError(f"{f} is listed but missing: regenerate the C (make code)", where=str(gen_dir))
        srcs.append(gen_dir / f)
    if not srcs:
        raise CodegenError("the source list is empty", where=str(gen_dir))
    return srcs


def compiler_id() -> str:
    """The first line of ``$CC --version`` (:data:`CC`): the compiler's identity in the build key and
    in report.json.

    Returns
    -------
    str
        That line (cached per compiler command).
    """
    return _version_line(CC)


@functools.lru_cache(maxsize=None)
def _version_line(cc: str) -> str:
    """``cc --version``'s first line, asked once per process and compiler (every harness run records
    it, and a batch of the experiment makes hundreds of runs)."""
    try:
        out = subprocess.run([cc, "--version"], capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise CodegenError(f"no C compiler {cc!r}: {exc}", where="harness") from None
    return out.stdout.splitlines()[0] if out.stdout else cc


def compile_harness(name: str, gen_dir: Path, dest: Path, cflags: str = DEFAULT_CFLAGS) -> Path:
    """Compile ``harness.c`` + the generated C into ``dest`` (skipped when its key file matches).

    ``harness.c`` is compiled with ``-std=c99 -Wall -Wextra -Werror``; the generated files with
    ``-std=c99 -Wall -Wextra`` (their own tests hold them to -Werror; a warning there should not stop
    a simulation). Raises :class:`CodegenError` with the compiler's message on failure.

    The binary is linked under a temporary name in ``dest``'s folder and renamed into place; only then
    is the key file written, atomically too. So a reader never sees a half-written binary or key, and
    an interrupted build leaves at worst a stale key, which makes the next call rebuild. Processes
    that run the binary in parallel should still not compile it: compile once before starting them.
    """
    gen_dir = Path(gen_dir)
    srcs = generated_sources(gen_dir, name)
    flags = shlex.split(cflags)
    defs = [f"-DHARNESS_MODEL={name}", f"-DHARNESS_MODEL_UC={name.upper()}", f"-I{gen_dir.resolve()}"]
    if not HARNESS_C.is_file():
        raise CodegenError(f"the harness source {HARNESS_C} is missing: reinstall the package", where="harness")
    digest = hashlib.sha256()
    inputs = sorted(set(srcs) | set(gen_dir.glob("*.h")))
    for part in [compiler_id(), " ".join(flags + defs), HARNESS_C.read_bytes()] + \
            [p.name.encode() + b"\0" + p.read_bytes() for p in inputs]:
        digest.update(part if isinstance(part, bytes) else part.encode())
        digest.update(b"\0")
    key = digest.hexdigest()
    key_file = dest.with_name(dest.name + ".key")
    if dest.is_file() and key_file.is_file() and key_file.read_text().strip() == key:
        return dest
    dest.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix=".harness.", dir=dest.parent) as tmp:
        tmp = Path(tmp)
        steps = [[CC, *STRICT, *flags, *defs, "-c", str(HARNESS_C), "-o", str(tmp / "harness.o")]]
        objs = [tmp / "harness.o"]
        for i, src in enumerate(srcs):
            obj = tmp / f"g{i}_{src.stem}.o"
            steps.append([CC, "-std=c99", "-Wall", "-Wextra", *flags, f"-I{gen_dir.resolve()}", "-c", str(src), "-o", str(obj)])
            objs.append(obj)
        steps.append([CC, *flags, *map(str, objs), "-lm", "-o", str(tmp / "harness")])
        for cmd in steps:
            try:
                res = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
            except (OSError, subprocess.TimeoutExpired) as exc:
                raise CodegenError(f"{shlex.join(cmd)}: {exc}", where="harness: compile") from None
            if res.returncode != 0:
                raise CodegenError(f"{shlex.join(cmd)}\n{res.stderr.strip()}", where="harness: compile")
        os.replace(tmp / "harness", dest)  # tmp is in dest's folder: an atomic rename
    atomic_write_text(key_file, key + "\n")  # after the binary: a key never describes an older one
    return dest
