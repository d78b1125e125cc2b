"""Make the repository importable from any working directory (the package is not pip-installed)."""
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import pytest  # noqa: E402

DEFAULT_TIMEOUT_S = 300


def pytest_collection_modifyitems(items):
    """Every test gets a timeout, so an infinite loop fails that test only."""
    for item in items:
        if item.get_closest_marker("timeout") is None:
            item.add_marker(pytest.mark.timeout(DEFAULT_TIMEOUT_S))


def pytest_addoption(parser):
    parser.addoption("--notebook", default=None, metavar="PATH",
                     help="tests/chapters: grade the exercises of this saved notebook instead of the references")
