"""Shared fixtures and markers."""

from __future__ import annotations

from pathlib import Path
import sys

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


def pytest_configure(config):  # type: ignore[no-untyped-def]
    config.addinivalue_line('markers', 'soak: long run; CI runs a reduced form by default')
    config.addinivalue_line('markers', 'ros: needs rclpy and DDS')
