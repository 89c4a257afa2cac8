import os

import pytest

os.environ.setdefault("NUMBA_CACHE_DIR", os.path.join(os.path.dirname(__file__), "..",
                                                      ".numba_cache"))


def pytest_addoption(parser):
    parser.addoption("--run-long", action="store_true", help="run the long stress tests")


def pytest_collection_modifyitems(config, items):
    if config.getoption("--run-long"):
        return
    skip = pytest.mark.skip(reason="long stress test: run with `make stress`")
    for item in items:
        if "long" in item.keywords:
            item.add_marker(skip)
