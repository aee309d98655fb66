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


def test_experiments_are_a_package_without_path_edits_or_backend_switches():
    """Experiments import each other as a package (``python -m experiments.NAME``), share
    what they share through ``experiments.protocol`` and ``report`` (no other
    experiment's private names), and leave matplotlib's backend alone (a notebook that
    calls ``run`` keeps its inline plots); so does the library."""
    import re

    bad = []
    for path in sorted((ROOT / "experiments").glob("*.py")) + sorted(
            (ROOT / "broccoli_jax").rglob("*.py")):
        text = path.read_text()
        rel = path.relative_to(ROOT)
        if "sys.path" in text:
            bad.append(f"{rel}: edits sys.path")
        if re.search(r"matplotlib\.use\(", text):
            bad.append(f"{rel}: switches matplotlib's backend")
        if path.parent.name == "experiments":
            bad += [f"{rel}: uses {m.group(0)}" for m in re.finditer(
                r"\b(?!protocol\b|report\b)(?:table_\w+|fig_\w+|[a-z]+_[a-z_]+)\._\w+", text)
                if m.group(0).split(".")[0] in {p.stem for p in path.parent.glob("*.py")}]
    assert (ROOT / "experiments" / "__init__.py").is_file()
    assert not bad, "\n".join(bad)
