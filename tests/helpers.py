"""Helpers the test files share (fixtures live in tests/conftest.py)."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TWO_LINK = "models/two_link.toml"
THREE_LINK = "models/three_link.toml"


def run_cli(*args, cwd=None, timeout=None) -> subprocess.CompletedProcess:
    """``python *args`` with this checkout on the path and a headless matplotlib."""
    env = {**os.environ, "PYTHONPATH": str(Path.cwd()), "MPLBACKEND": "Agg"}
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, env=env, cwd=cwd,
                          timeout=timeout)
