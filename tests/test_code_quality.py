"""The habits that keep the code in shape: the linter and the type checker, clean.

Both read their settings from ``pyproject.toml`` (``[tool.ruff]``, ``[tool.mypy]``: strict on
``control``, ``rover``, ``api`` and ``vocabulary``), so running them by hand gives the same answer.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _run(*argv: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", *argv], cwd=ROOT, capture_output=True, text=True, timeout=600)


def test_ruff_finds_nothing() -> None:
    proc = _run("ruff", "check", "rover_agent", "tests", "deploy", "docker")
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_mypy_finds_nothing() -> None:
    proc = _run("mypy")
    assert proc.returncode == 0, proc.stdout + proc.stderr
