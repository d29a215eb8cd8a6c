"""``python -m codegen DESIGN.json --out generated/<name>``: write the C folder of a design.

Builds the CasADi functions (:func:`codegen.functions.build_functions`), generates every file
(:func:`codegen.export.generate`), compiles each ``.c`` with ``gcc -std=c99 -O2 -Wall -Wextra
-Werror`` in a scratch folder unless ``--no-compile`` (a compiler that is not installed is reported
and skipped), and only then swaps the whole output folder into place
(:func:`tsfuzzy.fileio.replaced_dir`): no file of an earlier run survives a successful run, and a
failed run leaves the folder exactly as it was. The folder belongs to this stage: an existing
``--out`` that is neither empty nor an earlier generation for the same model is refused (exit 2).

Exit codes: 0 success, 2 bad option (``--substeps``, ``[scenario.reference]``,
``[scenario.baselines]``), unreadable design file or a design without ``gains``, 4 code generation
or compilation failed.

``load_design`` is :func:`codegen.functions.load_design` (re-exported here).
"""
from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import time
from pathlib import Path

from tsfuzzy.cli import Parser, run, say
from tsfuzzy.errors import CodegenError, ModelError
from tsfuzzy.fileio import replaced_dir

from .export import GENERATED_MARK, generate
from .functions import BLEND_MAX_TERMS, build_functions, load_design

__all__ = ["CFLAGS", "compile_check", "load_design", "main"]

CFLAGS = ["-std=c99", "-O2", "-Wall", "-Wextra", "-Werror"]



def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text!r}")
    return value


def check_out_folder(out: Path, name: str) -> None:
    """ModelError (exit 2) unless ``out`` is absent, an empty folder, or an earlier generation of
    ``name`` (its ``<name>.h`` carries the generator's mark): the whole folder is replaced."""
    if not out.exists():
        return
    if not out.is_dir():
        raise ModelError("exists and is not a folder", where=f"--out {out}")
    if not any(out.iterdir()):
        return
    header = out / f"{name}.h"
    try:
        ours = header.is_file() and GENERATED_MARK in header.read_text(encoding="utf-8")[:2000]
    except (OSError, UnicodeDecodeError):
        ours = False
    if not ours:
        raise ModelError(f"is not a folder generated for {name!r} (no {name}.h from python -m codegen); "
                         "refusing to replace it", where=f"--out {out}")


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
    parser = Parser(prog="python -m codegen", description=__doc__.splitlines()[0])
    parser.add_argument("design", help="build/<name>/design.json")
    parser.add_argument("--out", help="output folder (default generated/<name>)")
    parser.add_argument("--substeps", type=_positive_int, default=1, help="RK4 substeps inside <name>_plant_step (1)")
    parser.add_argument("--no-compile", action="store_true", help="skip the gcc check of the generated C")
    args = parser.parse_args(argv)
    t0 = time.perf_counter()
    design = load_design(args.design)
    fns = build_functions(design, substeps=args.substeps)
    blend = ("" if fns.controller_blend == "nested" else
             f", gains blended from a table ({len(design['A_vertices']) * len(design['E_vertices'])} rule pairs: "
             f"more than {BLEND_MAX_TERMS} multiply-adds as straight-line code)")
    say(f"codegen: {args.design} ({fns.name}, n = {fns.n}); controller "
        f"{fns.controller.n_instructions()} CasADi instructions{blend}")
    files = generate(design, fns)
    out = Path(args.out or f"generated/{fns.name}")
    check_out_folder(out, fns.name)
    with replaced_dir(out) as tmp:
        for fname, text in files.items():
            (tmp / fname).write_text(text, encoding="utf-8")
        if not args.no_compile:
            compile_check(tmp)
    say(f"  wrote {len(files)} files to {out}/  [{time.perf_counter() - t0:.2f} s]")
    return 0


if __name__ == "__main__":
    sys.exit(run(main))
