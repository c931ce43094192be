import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# numba wherever it is installed, for every run however short (the tests of the numba paths rely on it; the default,
# numba only for runs long enough to be worth its start-up, has its own test in tests/test_fastloop.py)
os.environ.setdefault("TSFNN_NUMBA", "1")
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


def pytest_collection_modifyitems(config, items):
    """Under pytest-xdist (the test command's ``-n 2 --dist loadgroup``): every Ray test in one worker, so that one
    Ray runs at a time."""
    if not config.pluginmanager.hasplugin("xdist"):
        return
    import pytest

    for item in items:
        if item.get_closest_marker("ray") is not None:
            item.add_marker(pytest.mark.xdist_group("ray"))
