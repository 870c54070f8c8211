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


def pytest_addoption(parser):  # type: ignore[no-untyped-def]
    parser.addoption('--run-soak', action='store_true', default=False,
                     help='also run the long soak tests (marked soak)')


def pytest_collection_modifyitems(config, items):  # type: ignore[no-untyped-def]
    import os

    import pytest
    if config.getoption('--run-soak') or os.environ.get('FK_SOAK') == '1':
        return
    skip = pytest.mark.skip(reason='soak test: run with --run-soak (a reduced form runs always)')
    for item in items:
        if 'soak' in item.keywords:
            item.add_marker(skip)
