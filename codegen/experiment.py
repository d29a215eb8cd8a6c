"""Deprecated alias: ``python -m codegen.experiment`` is ``python -m experiment`` (kept in 0.2, removed in 0.3)."""
import sys

from experiment.__main__ import main
from tsfuzzy.cli import run

if __name__ == "__main__":
    print("note: `python -m codegen.experiment` is now `python -m experiment`; the alias is removed in 0.3",
          file=sys.stderr)
    sys.exit(run(main))
