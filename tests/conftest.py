"""Shared pytest settings (racelab itself is installed by requirements.txt: ``-e .``)."""
import os

import pytest

# pytest-xdist runs one worker per core (pyproject.toml): each worker, and every process a test starts
# (notebook kernels, graders, sweeps), computes on one thread, so that workers do not fight for the cores.
os.environ.setdefault("OMP_NUM_THREADS", "1")

DEFAULT_TIMEOUT_S = 300


def pytest_collection_modifyitems(items):
    """Every test gets a timeout, so an infinite loop fails that test only; the tests marked slow go first,
    so that the workers share them out and finish together."""
    for item in items:
        if item.get_closest_marker("timeout") is None:
            item.add_marker(pytest.mark.timeout(DEFAULT_TIMEOUT_S))
    items.sort(key=lambda item: item.get_closest_marker("slow") is None)  # stable: the rest keep their order


def pytest_xdist_auto_num_workers(config):
    """`-n auto`: one worker more than the cores, since many tests wait (on kernels, graders and sweeps they
    start, or a sleep) and a worker to spare keeps every core busy."""
    return (os.cpu_count() or 1) + 1


def pytest_addoption(parser):
    parser.addoption("--notebook", default=None, metavar="PATH",
                     help="tests/chapters: grade the exercises of this saved notebook instead of the references")
    parser.addoption("--grading-seed", type=int, default=None, metavar="SEED",
                     help="tests/chapters: the seed of the hidden cases (default: RACELAB_GRADING_SEED, else a fresh one)")
