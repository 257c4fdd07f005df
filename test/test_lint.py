"""ruff (line length 99, single quotes; pyproject.toml) is clean on the whole workspace."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_ruff_clean():
    ruff = Path(sys.executable).parent / 'ruff'
    r = subprocess.run([str(ruff), 'check', 'src', 'test', 'bench', 'scripts', 'conftest.py'],
                       cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-2000:]
