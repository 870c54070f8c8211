"""Linters in the suite: ruff with ament_flake8/ament_pep257 settings, and mypy on the core."""

from __future__ import annotations

from pathlib import Path
import shutil
import subprocess
import sys

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _tool(name: str) -> list[str]:
    exe = Path(sys.executable).parent / name
    if exe.exists():
        return [str(exe)]
    found = shutil.which(name)
    if found is None:
        pytest.fail(f'{name} is not installed: pip install -r requirements-test.txt')
    return [found]


def test_ruff_flake8_and_pep257_settings() -> None:
    """99 columns, single quotes, Google import order, pep257 docstrings (pyproject.toml)."""
    proc = subprocess.run(_tool('ruff') + ['check', 'formation_keeper', 'test', 'benchmarks',
                                           'setup.py'],
                          cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_mypy_core() -> None:
    """The core type-checks."""
    proc = subprocess.run(_tool('mypy') + ['formation_keeper/core'], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
