"""``python -m codegen DESIGN.json --out generated/<name>``: write the C folder of a design.

Builds the CasADi functions (:func:`codegen.functions.build_functions`), generates every file
(:func:`codegen.export.generate`), compiles each ``.c`` with ``gcc -std=c99 -O2 -Wall -Wextra
-Werror`` in a scratch folder unless ``--no-compile`` (a compiler that is not installed is reported
and skipped), and only then moves the files into place (a failed run leaves the folder intact).

Exit codes: 0 success, 2 bad ``[scenario.reference]`` / ``[scenario.baselines]`` option or
unreadable design file, 4 code generation or compilation failed.
"""
from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

from modelgen.cli import run, say
from modelgen.errors import CodegenError, ModelError
from modelgen.fileio import staged_files

from .export import generate
from .functions import build_functions

CFLAGS = ["-std=c99", "-O2", "-Wall", "-Wextra", "-Werror"]


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        raise ModelError(message, where="command line")


def load_design(path: str | Path) -> dict:
    """Read design.json (or model.json); a missing or malformed file is a ModelError (exit 2)."""
    path = Path(path)
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ModelError("no such design file", where=str(path)) from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ModelError(f"not a readable JSON design: {exc}", where=str(path)) from None


def compile_check(folder: Path, cc: str = "gcc") -> None:
    """Compile every .c file of ``folder`` (double and float builds); CodegenError on failure."""
    if shutil.which(cc) is None:
        say(f"  warning: {cc} not found, generated C not compiled")
        return
    for src in sorted(folder.glob("*.c")):
        for extra in ([], ["-Dcasadi_real=float"]):
            cmd = [cc, *CFLAGS, *extra, "-c", str(src), "-o", "/dev/null"]
            proc = subprocess.run(cmd, capture_output=True, text=True)
            if proc.returncode != 0:
                raise CodegenError(f"{' '.join(cmd)} failed:\n{proc.stderr.strip()}")


def main(argv) -> int:
    parser = _Parser(prog="python -m codegen", description=__doc__.splitlines()[0])
    parser.add_argument("design", help="build/<name>/design.json")
    parser.add_argument("--out", help="output folder (default generated/<name>)")
    parser.add_argument("--substeps", type=int, default=1, help="RK4 substeps inside <name>_plant_step (1)")
    parser.add_argument("--no-compile", action="store_true", help="skip the gcc check of the generated C")
    args = parser.parse_args(argv)
    t0 = time.perf_counter()
    design = load_design(args.design)
    fns = build_functions(design, substeps=args.substeps)
    say(f"codegen: {args.design} ({fns.name}, n = {fns.n}); controller "
        f"{fns.controller.n_instructions()} CasADi instructions")
    files = generate(design, fns)
    out = Path(args.out or f"generated/{fns.name}")
    with staged_files(out) as tmp:
        for fname, text in files.items():
            (tmp / fname).write_text(text, encoding="utf-8")
        if not args.no_compile:
            compile_check(tmp)
    say(f"  wrote {len(files)} files to {out}/  [{time.perf_counter() - t0:.2f} s]")
    return 0


if __name__ == "__main__":
    sys.exit(run(main))
