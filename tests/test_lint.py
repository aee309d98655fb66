"""The code passes ruff (style, imports, common bugs)."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_ruff_clean():
    ruff = shutil.which("ruff") or str(Path(sys.executable).with_name("ruff"))
    if not Path(ruff).exists():
        pytest.skip("ruff is not installed (pip install -e '.[dev]')")
    res = subprocess.run([ruff, "check", "broccoli_jax", "tests", "experiments", "scripts"],
                         cwd=ROOT, capture_output=True,
                         text=True)
    assert res.returncode == 0, res.stdout + res.stderr


def test_library_comments_carry_no_dates_hashes_or_history():
    """Comments and docstrings say why the code is as it is, not when it changed."""
    import re
    from pathlib import Path

    root = Path(__file__).resolve().parents[1] / "broccoli_jax"
    bad = []
    pattern = re.compile(r"20\d\d-\d\d-\d\d|\bcommit [0-9a-f]{7}|tried at|left in place|"
                         r"\bsitting\b", re.I)
    for path in sorted(root.rglob("*.py")):
        for n, line in enumerate(path.read_text().splitlines(), 1):
            if pattern.search(line):
                bad.append(f"{path.relative_to(root)}:{n}: {line.strip()}")
    assert not bad, "\n".join(bad)
