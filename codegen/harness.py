"""Deprecated alias: ``python -m codegen.harness`` is ``python -m harness`` (kept in 0.2, removed in 0.3)."""
import sys

from harness.__main__ import main
from tsfuzzy.cli import run

if __name__ == "__main__":
    print("note: `python -m codegen.harness` is now `python -m harness`; the alias is removed in 0.3",
          file=sys.stderr)
    sys.exit(run(main))
